"""`mixreplay demos --env`: real Minari datasets of the task demonstrators, equal to a
replay of the same seeds; refusals before anything is written; the same command again,
--overwrite, and an interrupted recording."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _require import require_import

minari = require_import("minari", "needs Minari")
require_import("Box2D", "needs Box2D (pip install -e '.[box2d]')")
require_import("gymnasium_robotics", "needs gymnasium-robotics (pip install -e '.[robotics]')")

from mixreplay.cli import main  # noqa: E402
from mixreplay.demos import record_task  # noqa: E402
from mixreplay.tasks import demonstrators  # noqa: E402

CAR = "MountainCarContinuous-v0"
CAR_ID = "mixreplay/mountaincarcontinuous-energy-v0"


def _demos(tmp_path: Path, *args: str) -> int:
    return main(["demos", "--data-dir", str(tmp_path / "data"), *args])


def _load(tmp_path: Path, dataset_id: str, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "data"))
    return minari.load_dataset(dataset_id)


def _replay(task_id: str, name: str, seed: int, noise: float) -> dict[str, np.ndarray]:
    env = demonstrators.make_env(task_id)
    policy = demonstrators.make(task_id, name, env, noise=noise)
    obs, _ = env.reset(seed=seed)
    policy.reset(seed)
    out: dict[str, list] = {"obs": [obs], "actions": [], "rewards": [], "terms": [],
                            "truncs": []}
    while True:
        a = policy(obs)
        obs, r, terminated, truncated, _ = env.step(a)
        for key, value in (("obs", obs), ("actions", a), ("rewards", r),
                           ("terms", terminated), ("truncs", truncated)):
            out[key].append(value)
        if terminated or truncated:
            env.close()
            return out


def _stack(observations: list) -> np.ndarray | dict[str, np.ndarray]:
    if isinstance(observations[0], dict):
        return {k: np.stack([o[k] for o in observations]) for k in observations[0]}
    return np.stack(observations)


@pytest.mark.parametrize(("task_id", "name", "dataset_id", "count", "noise"), [
    (CAR, "energy", CAR_ID, 200, "0"),
    ("PointMaze_UMaze-v3", "waypoint", "mixreplay/pointmaze_umaze-waypoint-v0", 300, "0.2"),
    ("LunarLanderContinuous-v3", "heuristic", "mixreplay/lunar-test-v0", 150, "0.1"),
])
def test_dataset_equals_a_replay_of_its_seeds(tmp_path, monkeypatch, capsys, task_id, name,
                                              dataset_id, count, noise) -> None:
    args = ["--env", task_id, "--count", str(count), "--seed", "7", "--noise", noise]
    if "lunar-test" in dataset_id:
        args += ["--dataset", dataset_id]
    assert _demos(tmp_path, *args) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    ds = _load(tmp_path, dataset_id, monkeypatch)
    assert ds.total_steps == summary["transitions"] >= count
    episodes = list(ds.iterate_episodes())
    assert len(episodes) == summary["episodes"]
    assert sum(len(e.actions) for e in episodes[:-1]) < count  # whole episodes, no more
    for i, episode in enumerate(episodes):
        want = _replay(task_id, name, 7 + i, float(noise))
        np.testing.assert_array_equal(episode.actions, np.stack(want["actions"]))
        np.testing.assert_array_equal(episode.rewards, np.array(want["rewards"]))
        np.testing.assert_array_equal(episode.terminations, np.array(want["terms"]))
        np.testing.assert_array_equal(episode.truncations, np.array(want["truncs"]))
        obs = _stack(want["obs"])
        if isinstance(obs, dict):
            for key, value in obs.items():
                np.testing.assert_array_equal(episode.observations[key], value)
        else:
            np.testing.assert_array_equal(episode.observations, obs)
    ours = ds.storage.metadata["mixreplay"]
    assert ours["source"] == "scripted" and ours["env_id"] == task_id
    assert ours["demonstrator_name"] == name
    assert ours["demonstrator"] == {"name": name, "noise": float(noise)}
    assert ours["episode_seed"] == 7 and ours["count"] == count
    assert ours["package_version"] and ours["successes"] == summary["successes"]
    assert ds.spec.env_spec.id == task_id
    assert not [p for p in (tmp_path / "data").iterdir() if ".partial-" in p.name]


def test_same_command_again_writes_nothing_and_other_settings_are_refused(
        tmp_path, capsys) -> None:
    assert _demos(tmp_path, "--env", CAR, "--count", "100") == 0
    data = tmp_path / "data" / CAR_ID / "data"
    before = {p.name: p.read_bytes() for p in data.iterdir()}
    capsys.readouterr()
    assert _demos(tmp_path, "--env", CAR, "--count", "100") == 0
    out = capsys.readouterr().out
    assert "complete already" in out and json.loads(out.splitlines()[-1])["added"] == 0
    assert {p.name: p.read_bytes() for p in data.iterdir()} == before
    assert _demos(tmp_path, "--env", CAR, "--count", "100", "--seed", "1") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--dataset" in err and "--overwrite" in err
    assert {p.name: p.read_bytes() for p in data.iterdir()} == before
    assert _demos(tmp_path, "--env", CAR, "--count", "100", "--seed", "1", "--overwrite") == 0
    meta = json.loads((data / "metadata.json").read_text())
    assert meta["mixreplay"]["episode_seed"] == 1
    assert meta["description"].endswith(f"episode seeds 1 to {meta['total_episodes']}")


def _nothing_written(tmp_path: Path) -> bool:
    return not (tmp_path / "data").exists()


@pytest.mark.parametrize(("args", "message"), [
    (["--env", "LunarLanderContinous-v3"],
     "--env LunarLanderContinous-v3: not a registered Gymnasium id (close matches: "
     "LunarLanderContinuous-v3"),
    (["--env", "NoSuchTaskAtAll-v9"], "tasks with a demonstrator: "),
    (["--env", "CartPole-v1"], "--env CartPole-v1: has no demonstrator"),
    (["--env", CAR, "--demonstrator", "heuristic"],
     "--demonstrator heuristic: MountainCarContinuous-v0 has: energy"),
    (["--env", CAR, "--noise", "-0.5"], "--noise: must be a finite number >= 0"),
    (["--env", CAR, "--noise", "nan"], "--noise: must be a finite number >= 0"),
    (["--env", CAR, "--count", "0"], "--count: must be >= 1"),
    (["--env", CAR, "--slip", "0.1"], "--slip: an ObstacleNav demonstrator setting"),
    (["--env", CAR, "--batch", "8"], "--batch: an ObstacleNav option"),
    (["--env", CAR, "--dataset", "bad id"], "--dataset: dataset id 'bad id'"),
    (["--noise", "0.1"], "--noise: adds noise to a task demonstrator's actions; needs --env"),
    (["--demonstrator", "waypoint"], "--demonstrator waypoint: a Gymnasium task's "
     "demonstrator; give its task with --env"),
])
def test_refusals_name_the_option_and_write_nothing(tmp_path, capsys, args, message) -> None:
    assert _demos(tmp_path, *args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
    assert _nothing_written(tmp_path)


@pytest.mark.parametrize(("task_id", "module", "extra"), [
    ("LunarLanderContinuous-v3", "Box2D", "box2d"),
    ("PointMaze_UMaze-v3", "mujoco", "robotics"),
])
def test_a_missing_extra_names_its_install(tmp_path, capsys, monkeypatch, task_id, module,
                                           extra) -> None:
    monkeypatch.setitem(sys.modules, module, None)  # `import module` now raises ImportError
    assert _demos(tmp_path, "--env", task_id) == 2
    err = capsys.readouterr().err
    assert f"pip install 'mixreplay[{extra}]'" in err and f"--env {task_id}" in err
    assert _nothing_written(tmp_path)


def test_an_interrupted_recording_leaves_no_dataset(tmp_path) -> None:
    def stop(_n: int) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        record_task.record(CAR, "energy", CAR_ID, count=1000, data_dir=tmp_path / "data",
                           progress=stop)
    assert not (tmp_path / "data" / CAR_ID).exists()
    assert not [p for p in (tmp_path / "data").iterdir() if ".partial-" in p.name]


def test_a_killed_recording_leaves_no_dataset_and_the_next_run_cleans_up(tmp_path) -> None:
    data = tmp_path / "data"
    env = {**os.environ, "MIXREPLAY_DATA_DIR": str(data)}
    proc = subprocess.Popen([sys.executable, "-m", "mixreplay.cli", "demos", "--env", CAR,
                             "--count", "10000000"], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    # the loop ends as soon as the build folder has content; the bound only stops a
    # recording that never starts (a loaded machine takes tens of seconds to import)
    deadline = time.monotonic() + 240
    partials: list[Path] = []
    while time.monotonic() < deadline and not partials:
        time.sleep(0.2)
        partials = [p for p in data.glob(".*.partial-*") if any(p.iterdir())] \
            if data.exists() else []
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert partials, "the recording never started building"
    assert not (data / CAR_ID).exists()
    assert _demos(tmp_path, "--env", CAR, "--count", "50") == 0
    assert (data / CAR_ID / "data" / "metadata.json").exists()
    assert not [p for p in data.iterdir() if ".partial-" in p.name]


def test_help_describes_every_option() -> None:
    import argparse

    from mixreplay.demos import demos_cli

    parser = argparse.ArgumentParser()
    demos_cli.add_arguments(parser)
    for action in parser._actions:
        assert action.help and action.help.strip(), action.option_strings
    text = parser.format_help()
    for flag in ("--env", "--demonstrator", "--count", "--seed", "--dataset", "--noise",
                 "--data-dir", "--overwrite"):
        assert flag in text


def test_a_recording_of_the_same_dataset_in_progress_is_refused(tmp_path) -> None:
    from mixreplay.data.datasets import DatasetError
    from mixreplay.fileio import locked

    data = tmp_path / "data"
    data.mkdir()
    lock = data / f".{CAR_ID.replace('/', '__')}.lock"
    with locked(lock, "held", error=DatasetError), \
            pytest.raises(DatasetError, match="another process is recording this dataset"):
        record_task.record(CAR, "energy", CAR_ID, count=10, data_dir=data)
    assert not (data / CAR_ID).exists()


def test_a_dataset_set_aside_by_a_killed_replacement_is_put_back(tmp_path) -> None:
    data = tmp_path / "data"
    record_task.record(CAR, "energy", CAR_ID, count=50, data_dir=data)
    before = (data / CAR_ID / "data" / "metadata.json").read_bytes()
    dead = 2 ** 22 + 12345  # above the largest pid Linux allows (2**22): no such process
    aside = data / f".{CAR_ID.replace('/', '__')}{record_task.PARTIAL}{dead}-old"
    os.rename(data / CAR_ID, aside)
    (data / f".{CAR_ID.replace('/', '__')}{record_task.PARTIAL}{dead}").mkdir()
    record_task.remove_stale_partials(data, CAR_ID)
    assert (data / CAR_ID / "data" / "metadata.json").read_bytes() == before
    assert not [p for p in data.iterdir() if ".partial-" in p.name]
