"""Minari datasets: round trips, minari.load_dataset, validation errors, crash safety."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc
import pytest

import mixreplay
from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF, Transition
from mixreplay.env.core import EnvParams
from mixreplay.tasks.obstacle_nav.datasets import (
    DatasetError,
    EpisodeWriter,
    dataset_metadata,
    dataset_path,
    load_transitions,
    write_transitions,
)

P = EnvParams()


def fake_transitions(n_eps: int = 6, steps: int = 7, *, tail: int = 3, source=SOURCE_SELF,
                     obs_dim: int = P.obs_dim, seed: int = 0) -> Transition:
    """Contiguous episodes (next_obs[i] == obs[i+1] inside one) plus an unfinished tail.

    The data depend on the arguments only (not on which test ran first)."""
    rng = np.random.default_rng(seed)
    parts = []
    for e in range(n_eps + 1):
        t = steps if e < n_eps else tail
        o = rng.normal(size=(t + 1, obs_dim)).astype(np.float32)
        term = np.zeros(t, bool)
        trunc = np.zeros(t, bool)
        if e < n_eps:
            (term if e % 2 else trunc)[-1] = True
        parts.append(Transition(
            obs=o[:-1], action=rng.uniform(size=(t, 5)).astype(np.float32),
            reward=-rng.uniform(size=t).astype(np.float32), next_obs=o[1:],
            terminated=term, truncated=trunc, source=np.full(t, source, np.int8),
        ))
    return Transition.concatenate(parts)


def assert_same(a: Transition, b: Transition) -> None:
    for name, x, y in zip(a._fields, a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=name)
        assert np.asarray(y).dtype == np.asarray(x).dtype, name


@pytest.mark.parametrize("fmt", ["arrow", "hdf5"])
def test_round_trip_and_minari_reads_it(tmp_path, monkeypatch, fmt):
    tr = fake_transitions()
    path = write_transitions("mixreplay/self-v0", tr, source="self-exploration",
                             metadata={"agent_hash": "abc123"}, data_dir=tmp_path,
                             data_format=fmt)
    assert path == dataset_path("mixreplay/self-v0", tmp_path)
    back, meta = load_transitions("mixreplay/self-v0", data_dir=tmp_path)
    assert_same(tr, back)
    assert meta["source"] == "self-exploration" and meta["agent_hash"] == "abc123"
    assert meta["env_params"] == P.to_dict()
    assert meta["package_version"] == mixreplay.__version__
    assert meta["total_episodes"] == 7 and meta["total_steps"] == tr.size

    import minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    ds = minari.load_dataset("mixreplay/self-v0")
    assert ds.total_episodes == 7 and ds.total_steps == tr.size
    ep = ds[1]
    np.testing.assert_array_equal(ep.observations[:-1], tr.obs[7:14])
    np.testing.assert_array_equal(ep.actions, tr.action[7:14])
    assert ep.terminations[-1] and not ep.truncations[-1]
    last = ds[6]  # the unfinished tail is kept, with neither flag set
    assert len(last.rewards) == 3 and not last.terminations.any() and not last.truncations.any()
    assert ds.observation_space.shape == (P.obs_dim,)
    assert ds.spec.env_spec.id == "mixreplay/ObstacleNav-v0"


def test_demo_sources_get_the_demo_flag_and_bad_source_is_refused(tmp_path):
    tr = fake_transitions(source=SOURCE_DEMO)
    write_transitions("mixreplay/scripted-v0", tr, source="scripted", data_dir=tmp_path)
    back, meta = load_transitions("mixreplay/scripted-v0", data_dir=tmp_path)
    assert (back.source == SOURCE_DEMO).all() and meta["source"] == "scripted"
    with pytest.raises(DatasetError, match="human, scripted, self-exploration, mixed"):
        write_transitions("mixreplay/x-v0", tr, source="robot", data_dir=tmp_path)
    with pytest.raises(DatasetError, match="source"):  # flags contradict the label
        write_transitions("mixreplay/y-v0", tr, source="self-exploration", data_dir=tmp_path)
    with pytest.raises(DatasetError, match="already exists"):
        write_transitions("mixreplay/scripted-v0", tr, source="scripted", data_dir=tmp_path)
    assert load_transitions("mixreplay/scripted-v0", data_dir=tmp_path)[0].obs.shape == tr.obs.shape


def test_mixed_keeps_per_step_source_even_when_shuffled(tmp_path):
    tr = Transition.concatenate([fake_transitions(3, source=SOURCE_DEMO),
                                 fake_transitions(3, seed=1)])
    shuffled = tr.take(np.random.default_rng(1).permutation(tr.size))
    write_transitions("mixreplay/mixed-v0", shuffled, source="mixed", data_dir=tmp_path)
    back, _ = load_transitions("mixreplay/mixed-v0", data_dir=tmp_path)
    assert_same(shuffled, back)


def test_other_env_params_are_refused_unless_allowed(tmp_path):
    other = EnvParams(max_steps=50)
    tr = fake_transitions()
    write_transitions("mixreplay/long-v0", tr, source="self-exploration", env_params=other,
                      data_dir=tmp_path)
    with pytest.raises(DatasetError, match=r"metadata\.json.*env_params.*max_steps=50"):
        load_transitions("mixreplay/long-v0", data_dir=tmp_path)
    back, meta = load_transitions("mixreplay/long-v0", data_dir=tmp_path, allow_other_params=True)
    assert_same(tr, back)
    assert meta["env_params"]["max_steps"] == 50
    assert load_transitions("mixreplay/long-v0", data_dir=tmp_path, env_params=other)[1]


def test_bad_ids_and_missing_dataset(tmp_path):
    with pytest.raises(DatasetError, match="name-vN"):
        dataset_path("no version", tmp_path)
    with pytest.raises(DatasetError, match="not found"):
        load_transitions("mixreplay/absent-v0", data_dir=tmp_path)


def test_write_is_atomic_when_validation_fails(tmp_path):
    tr = fake_transitions()
    bad = tr._replace(reward=np.where(np.arange(tr.size) == 5, np.nan, tr.reward))
    with pytest.raises(DatasetError, match="reward"):
        write_transitions("mixreplay/bad-v0", bad, source="self-exploration", data_dir=tmp_path)
    assert not dataset_path("mixreplay/bad-v0", tmp_path).exists()
    assert not list(tmp_path.rglob("*.arrow"))  # no staging directory left behind


# ------------------------------------------------------------------ corrupted files


def _arrow_file(tmp_path, dataset_id="mixreplay/c-v0", episode=2):
    write_transitions(dataset_id, fake_transitions(), source="self-exploration", data_dir=tmp_path)
    return dataset_path(dataset_id, tmp_path) / "data" / str(episode) / "part-0.arrow"


def _rewrite_arrow(file, **columns):
    with pa.OSFile(str(file), "rb") as src:
        table = ipc.open_file(src).read_all()
    for name, arr in columns.items():
        table = table.set_column(table.column_names.index(name), name, arr)
    with open(file, "wb") as fh, ipc.new_file(fh, table.schema) as w:
        w.write_table(table)


def test_truncated_hdf5_names_the_file(tmp_path):
    write_transitions("mixreplay/h-v0", fake_transitions(), source="self-exploration",
                      data_dir=tmp_path, data_format="hdf5")
    file = dataset_path("mixreplay/h-v0", tmp_path) / "data" / "main_data.hdf5"
    size = file.stat().st_size
    with open(file, "r+b") as fh:
        fh.truncate(size // 2)
    with pytest.raises(DatasetError, match=r"main_data\.hdf5.*truncated or corrupt"):
        load_transitions("mixreplay/h-v0", data_dir=tmp_path)


def test_truncated_arrow_names_the_file(tmp_path):
    file = _arrow_file(tmp_path)
    with open(file, "r+b") as fh:
        fh.truncate(file.stat().st_size // 2)
    with pytest.raises(DatasetError, match=r"2/part-0\.arrow.*truncated or corrupt"):
        load_transitions("mixreplay/c-v0", data_dir=tmp_path)


def test_wrong_observation_width_names_file_and_field(tmp_path):
    file = _arrow_file(tmp_path)
    obs = np.zeros((8, P.obs_dim - 2), np.float32)
    _rewrite_arrow(file, observations=pa.FixedSizeListArray.from_arrays(
        pa.array(obs.reshape(-1)), list_size=P.obs_dim - 2))
    with pytest.raises(DatasetError, match=r"2/part-0\.arrow: observations: width 20, expected 22"):
        load_transitions("mixreplay/c-v0", data_dir=tmp_path)


def test_wrong_observation_width_in_hdf5(tmp_path):
    write_transitions("mixreplay/h-v0", fake_transitions(), source="self-exploration",
                      data_dir=tmp_path, data_format="hdf5")
    file = dataset_path("mixreplay/h-v0", tmp_path) / "data" / "main_data.hdf5"
    with h5py.File(file, "a") as f:
        del f["episode_1/observations"]
        f["episode_1/observations"] = np.zeros((8, 20), np.float32)
    with pytest.raises(DatasetError, match=r"main_data\.hdf5: episode_1/observations: shape"):
        load_transitions("mixreplay/h-v0", data_dir=tmp_path)


def test_nan_rewards_name_file_and_field(tmp_path):
    file = _arrow_file(tmp_path)
    rewards = np.zeros(8, np.float32)
    rewards[3] = np.nan
    _rewrite_arrow(file, rewards=pa.array(rewards))
    with pytest.raises(DatasetError, match=r"2/part-0\.arrow \(episode 2\): rewards: .*NaN"):
        load_transitions("mixreplay/c-v0", data_dir=tmp_path)


def test_bad_metadata_names_the_field(tmp_path):
    _arrow_file(tmp_path)
    meta_file = dataset_path("mixreplay/c-v0", tmp_path) / "data" / "metadata.json"
    meta = json.loads(meta_file.read_text())
    meta["mixreplay"]["env_params"]["warp"] = 9
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=r"metadata\.json: mixreplay\.env_params: .*warp"):
        load_transitions("mixreplay/c-v0", data_dir=tmp_path)
    meta_file.write_text("{not json")
    with pytest.raises(DatasetError, match=r"metadata\.json.*not valid JSON"):
        dataset_metadata("mixreplay/c-v0", tmp_path)


def test_out_of_range_actions_name_file_episode_and_field(tmp_path):
    """A row like [-1e30, 5, 7, 0, 0] is finite but no key press: refused on load, on
    write and on append."""
    file = _arrow_file(tmp_path)
    actions = np.zeros((8, 5), np.float32)
    actions[:, 0] = 1
    actions[3] = [-1e30, 5, 7, 0, 0]
    _rewrite_arrow(file, actions=pa.FixedSizeListArray.from_arrays(
        pa.array(actions.reshape(-1)), list_size=5))
    with pytest.raises(DatasetError, match=r"2/part-0\.arrow \(episode 2\): actions: step 3 "
                       r"holds \[-1e\+30, 5, 7, 0, 0\], outside \[0, 1\]"):
        load_transitions("mixreplay/c-v0", data_dir=tmp_path)
    tr = fake_transitions()
    bad = tr._replace(action=np.where(np.arange(tr.size)[:, None] == 4, 1.5, tr.action))
    with pytest.raises(DatasetError, match=r"action: step 4 .*outside \[0, 1\]"):
        write_transitions("mixreplay/bad-v0", bad, source="self-exploration", data_dir=tmp_path)
    assert not dataset_path("mixreplay/bad-v0", tmp_path).exists()
    obs, a, r, te, tu = _episode(5, 0)
    a = np.array(a)
    a[0, 2] = -0.5
    with EpisodeWriter("mixreplay/w-v0", source="human", data_dir=tmp_path) as w:
        with pytest.raises(DatasetError, match=r"new episode 0\): actions: step 0"):
            w.add_episode(obs, a, r, te, tu, info={})
        assert w.num_episodes == 0


def _load_or_unblock(fifo, **kw):
    """load_transitions in a thread; if it blocks on the FIFO, open the FIFO's write end
    (so the reader gets EOF and the thread ends) and report the hang."""
    import threading

    out: dict = {}

    def target():
        try:
            load_transitions("mixreplay/c-v0", data_dir=kw["data_dir"])
        except BaseException as e:  # noqa: BLE001 (reported to the test)
            out["error"] = e

    t = threading.Thread(target=target, daemon=True)
    t.start()
    t.join(20)
    if t.is_alive():
        fd = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
        os.close(fd)
        t.join(20)
        pytest.fail(f"the loader blocked on the FIFO {fifo}")
    return out.get("error")


@pytest.mark.parametrize("name", ["part-0.arrow", "metadata.json"])
def test_a_fifo_in_place_of_an_episode_file_is_refused_not_waited_on(tmp_path, name):
    file = _arrow_file(tmp_path).parent / name
    file.unlink()
    os.mkfifo(file)
    err = _load_or_unblock(file, data_dir=tmp_path)
    assert isinstance(err, DatasetError), err
    assert str(file) in str(err) and "FIFO" in str(err) and "regular file" in str(err)


def test_wrong_env_param_types_list_every_difference(tmp_path):
    _arrow_file(tmp_path)
    meta_file = dataset_path("mixreplay/c-v0", tmp_path) / "data" / "metadata.json"
    meta = json.loads(meta_file.read_text())
    meta["mixreplay"]["env_params"].update(max_steps="25", agent_mass="heavy",
                                           num_obstacles=9.0)
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(DatasetError) as info:
        load_transitions("mixreplay/c-v0", data_dir=tmp_path)
    msg = str(info.value)
    assert "metadata.json: mixreplay.env_params: wrong type for 3 field(s)" in msg
    for part in ("max_steps='25' (expected an integer", "agent_mass='heavy' (expected a number",
                 "num_obstacles=9.0 (expected an integer"):
        assert part in msg, msg
    with pytest.raises(DatasetError, match="max_steps='25'"):
        EpisodeWriter("mixreplay/c-v0", source="self-exploration", data_dir=tmp_path)


# ------------------------------------------------------------------ appending


def _episode(t: int, seed: int):
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(t + 1, P.obs_dim)).astype(np.float32)
    term = np.zeros(t, bool)
    term[-1] = True
    return obs, rng.uniform(size=(t, 5)), -rng.uniform(size=t), term, np.zeros(t, bool)


def test_episode_writer_appends_discards_and_resumes(tmp_path):
    meta = {"operator": "ann", "layout_sequence_seed": 3}
    with EpisodeWriter("mixreplay/human-ann-v0", source="human", metadata=meta,
                       data_dir=tmp_path) as w:
        for i in range(3):
            w.add_episode(*_episode(4 + i, i), info={"layout_index": i, "success": True})
        assert (w.num_episodes, w.num_steps, w.next_layout_index) == (3, 15, 3)
        assert w.discard_last_episode()
        assert (w.num_episodes, w.num_steps, w.next_layout_index) == (2, 9, 3)
    with EpisodeWriter("mixreplay/human-ann-v0", source="human",
                       metadata={**meta, "operator": "ben"}, data_dir=tmp_path) as w:
        assert (w.num_episodes, w.next_layout_index) == (2, 3)
        w.add_episode(*_episode(2, 9), info={"layout_index": 3})
    tr, m = load_transitions("mixreplay/human-ann-v0", data_dir=tmp_path)
    assert tr.size == 11 and (tr.source == SOURCE_DEMO).all()
    assert m["operators"] == ["ann", "ben"] and m["source"] == "human"
    assert [e["layout_index"] for e in m["episodes"]] == [0, 1, 3]
    np.testing.assert_array_equal(tr.obs[-2:], _episode(2, 9)[0][:-1])
    # Another source, other params or another layout seed cannot append.
    with pytest.raises(DatasetError, match="source"):
        EpisodeWriter("mixreplay/human-ann-v0", source="scripted", data_dir=tmp_path)
    with pytest.raises(DatasetError, match="env_params"):
        EpisodeWriter("mixreplay/human-ann-v0", source="human", data_dir=tmp_path,
                      env_params=EnvParams(num_obstacles=3))
    with pytest.raises(DatasetError, match="layout_sequence_seed"):
        EpisodeWriter("mixreplay/human-ann-v0", source="human", data_dir=tmp_path,
                      metadata={"layout_sequence_seed": 4})
    with pytest.raises(DatasetError, match="observations"):
        with EpisodeWriter("mixreplay/human-ann-v0", source="human", data_dir=tmp_path) as w:
            obs, *rest = _episode(3, 1)
            w.add_episode(obs[:, :10], *rest, info={})


def test_one_writer_at_a_time(tmp_path):
    with EpisodeWriter("mixreplay/one-v0", source="human", data_dir=tmp_path):
        with pytest.raises(DatasetError, match="another process"):
            EpisodeWriter("mixreplay/one-v0", source="human", data_dir=tmp_path)


KILL_SCRIPT = textwrap.dedent("""
    import sys, numpy as np
    from mixreplay.tasks.obstacle_nav.datasets import EpisodeWriter
    w = EpisodeWriter("mixreplay/kill-v0", source="human", data_dir=sys.argv[1])
    i = w.next_layout_index
    rng = np.random.default_rng(i)
    start, ready = w.num_episodes, False
    while True:
        if not ready and w.num_episodes > start:  # one of this run's: the kill may come now
            print("ready", flush=True)
            ready = True
        t = int(rng.integers(1, 26))
        obs = rng.normal(size=(t + 1, 22)).astype(np.float32)
        term = np.zeros(t, bool); term[-1] = True
        w.add_episode(obs, rng.uniform(size=(t, 5)), -rng.uniform(size=t), term,
                      np.zeros(t, bool), info={"layout_index": i, "steps": t})
        if rng.uniform() < 0.2:
            w.discard_last_episode()
        i += 1
""")


def test_sigkill_at_any_instant_leaves_earlier_episodes_readable(tmp_path):
    """Kill a writer (appending and discarding as fast as it can) at random instants."""
    script = tmp_path / "writer.py"
    script.write_text(KILL_SCRIPT)
    rng = np.random.default_rng(0)
    counts = []
    for _ in range(3):
        proc = subprocess.Popen([sys.executable, str(script), str(tmp_path)],
                                stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(float(rng.uniform(0.3, 0.8)))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        tr, meta = load_transitions("mixreplay/kill-v0", data_dir=tmp_path)
        assert tr.size == meta["total_steps"] > 0
        assert len(meta["episodes"]) == meta["total_episodes"]
        counts.append(meta["total_episodes"])
    assert counts == sorted(counts) and counts[-1] > counts[0]  # every run appended
    with EpisodeWriter("mixreplay/kill-v0", source="human", data_dir=tmp_path) as w:
        data = w.path / "data"
        assert sorted(int(p.name) for p in data.iterdir() if p.name.isdigit()) == list(
            range(w.num_episodes))
        assert not [p for p in data.iterdir() if p.name.startswith((".staging", ".trash"))]
    assert os.path.exists(tmp_path / "mixreplay" / "kill-v0" / "data" / "metadata.json")


def _flip_a_value_byte(file, value: np.ndarray) -> None:
    """Flip one bit of `value`'s bytes where they sit in `file` (the file still parses)."""
    raw = bytearray(file.read_bytes())
    at = bytes(raw).find(value.tobytes())
    assert at > 0
    raw[at] ^= 0x01
    file.write_bytes(bytes(raw))


@pytest.mark.parametrize("fmt", ["arrow", "hdf5"])
def test_a_flipped_byte_is_refused_naming_the_file(tmp_path, fmt):
    tr = fake_transitions()
    write_transitions("mixreplay/f-v0", tr, source="self-exploration", data_dir=tmp_path,
                      data_format=fmt)
    data = dataset_path("mixreplay/f-v0", tmp_path) / "data"
    file = data / ("2/part-0.arrow" if fmt == "arrow" else "main_data.hdf5")
    _flip_a_value_byte(file, tr.obs[16])  # episode 2, step 2: still a finite float
    name = r"2/part-0\.arrow" if fmt == "arrow" else r"main_data\.hdf5"
    with pytest.raises(DatasetError, match=name + r": \(whole file\): its content differs "
                       r"from the sha256 recorded"):
        load_transitions("mixreplay/f-v0", data_dir=tmp_path)


def test_datasets_without_recorded_digests_still_load(tmp_path):
    tr = fake_transitions()
    write_transitions("mixreplay/o-v0", tr, source="self-exploration", data_dir=tmp_path)
    data = dataset_path("mixreplay/o-v0", tmp_path) / "data"
    for meta_file in data.glob("*/metadata.json"):  # as written before digests were recorded
        meta = json.loads(meta_file.read_text())
        meta.pop("sha256", None)
        meta_file.write_text(json.dumps(meta))
    loaded, meta = load_transitions("mixreplay/o-v0", data_dir=tmp_path)
    assert_same(tr, loaded)
    assert all("sha256" not in info for info in meta["episodes"])
