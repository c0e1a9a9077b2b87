"""One study cell on its own: files, resume after an interruption, refusals."""

import dataclasses
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from mixreplay.agent.ddpg import LearnerConfig
from mixreplay.data.mixing import transitions_digest
from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF, Transition
from mixreplay.env.core import EnvParams
from mixreplay.fileio import read_csv, read_json
from mixreplay.study.cell import train_cell
from mixreplay.study.config import StudyConfig
from mixreplay.study.run_folder import CellJob, DatasetRef, StudyError, chunk_path
from mixreplay.study.runner import cell_jobs
from mixreplay.study.setup_stages import stage_eval_layouts, stage_mixing
from mixreplay.study.stage_records import SourceDataset
from mixreplay.tasks.obstacle_nav.datasets import write_transitions

CFG = StudyConfig(ratios=(0.5,), seeds=1, episodes=4, checkpoint_every=2,
                  updates_per_episode=2, batch_size=16, buffer_size=100, eval_layouts=3,
                  learner=LearnerConfig(hidden=(16, 16)), workers=1)


def _transitions(n: int, source: int, seed: int) -> Transition:
    rng = np.random.default_rng(seed)
    obs_dim = EnvParams().obs_dim
    return Transition(
        obs=rng.normal(size=(n, obs_dim)).astype(np.float32),
        action=rng.dirichlet(np.ones(5), size=n).astype(np.float32),
        reward=-rng.uniform(size=n).astype(np.float32),
        next_obs=rng.normal(size=(n, obs_dim)).astype(np.float32),
        terminated=np.zeros(n, bool),
        truncated=(np.arange(n) % 25) == 24,
        source=np.full(n, source, np.int8),
    )


@dataclass(frozen=True)
class CellSetup:
    """A run folder with its stages done, and the one cell's job."""

    run: Path
    job: CellJob


def _setup(root: Path, data_dir: Path, cfg: StudyConfig = CFG) -> CellSetup:
    refs = {}
    for name, source, flag, seed in (("demos", "scripted", SOURCE_DEMO, 1),
                                     ("exploration", "self-exploration", SOURCE_SELF, 2)):
        tr = _transitions(100, flag, seed)
        dataset_id = f"test/cell-{name}-v0"
        if not (data_dir / dataset_id).exists():
            write_transitions(dataset_id, tr, source=source, data_dir=data_dir)
        refs[name] = DatasetRef(dataset_id, str(data_dir), transitions_digest(tr))
    layouts = stage_eval_layouts(cfg, root)
    stage_mixing(cfg, root, SourceDataset(refs["demos"]), SourceDataset(refs["exploration"]))
    return CellSetup(root, cell_jobs(cfg, root, refs["demos"], refs["exploration"], layouts)[0])


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> CellSetup:
    base = tmp_path_factory.mktemp("cell")
    setup = _setup(base / "run", base / "data")
    train_cell(setup.job)
    return setup


def test_cell_writes_its_files(finished):
    cell = finished.job.cell_dir
    result = read_json(cell / "result.json")
    assert [e["episode"] for e in result["evaluation"]] == [2, 4]
    assert result["fingerprint"] == finished.job.fingerprint()
    assert 0 < result["mixed_demo_fraction"] < 1
    assert len(read_csv(cell / "training.csv")) == 4
    assert [r["episode"] for r in read_csv(cell / "evaluation.csv")] == ["2", "4"]
    assert chunk_path(cell, 2).exists() and chunk_path(cell, 4).exists()
    assert not (cell / "train_state.msgpack").exists()


class _Stop(Exception):
    pass


def test_interrupted_cell_resumes_to_the_same_result(finished, tmp_path):
    setup = _setup(tmp_path / "run", finished.job.cell_dir.parents[2] / "data")

    def stop_after_first_chunk(msg):
        if msg["phase"] == "train" and msg["episode"] == 2:
            raise _Stop

    with pytest.raises(_Stop):
        train_cell(setup.job, stop_after_first_chunk)
    cell = setup.job.cell_dir
    assert (cell / "train_state.msgpack").exists() and not (cell / "result.json").exists()
    messages = []
    train_cell(setup.job, messages.append)
    assert messages[0]["episode"] == 2  # resumed, not restarted
    assert (cell / "result.json").read_bytes() == \
        (finished.job.cell_dir / "result.json").read_bytes()
    # Finished: the saved result, no training.
    again = []
    assert train_cell(setup.job, again.append) == read_json(cell / "result.json")
    assert [m["phase"] for m in again] == ["done"]


def test_missing_chunk_below_the_saved_state_is_refused(finished, tmp_path):
    setup = _setup(tmp_path / "run", finished.job.cell_dir.parents[2] / "data")

    def stop(msg):
        if msg["phase"] == "train" and msg["episode"] == 2:
            raise _Stop

    with pytest.raises(_Stop):
        train_cell(setup.job, stop)
    chunk_path(setup.job.cell_dir, 2).unlink()
    with pytest.raises(StudyError, match="ep000002.json missing"):
        train_cell(setup.job)


def test_changed_dataset_is_refused(finished, tmp_path):
    shutil.copytree(finished.run, tmp_path / "run")
    job = dataclasses.replace(finished.job, run_dir=str(tmp_path / "run"),
                              demos=dataclasses.replace(finished.job.demos, digest="0" * 64))
    with pytest.raises(StudyError, match="content changed"):
        train_cell(job)


def test_diverging_learner_stops_the_cell_naming_cell_and_episode(finished, tmp_path):
    shutil.copytree(finished.run, tmp_path / "run")
    cfg = dataclasses.replace(CFG, learner=LearnerConfig(hidden=(16, 16), lr=1e30))
    job = dataclasses.replace(finished.job, run_dir=str(tmp_path / "run"),
                              config=cfg.to_dict())
    shutil.rmtree(job.cell_dir)
    from mixreplay.errors import MixreplayError

    with pytest.raises(MixreplayError, match=r"cell p0\.5000_s0: the learner diverged at "
                                         r"episode \d+ \(critic_loss"):
        train_cell(job)
    assert not (job.cell_dir / "result.json").exists()


def test_corrupt_train_state_restarts_the_cell_saying_so(finished, tmp_path):
    setup = _setup(tmp_path / "run", finished.job.cell_dir.parents[2] / "data")

    def stop(msg):
        if msg["phase"] == "train" and msg["episode"] == 2:
            raise _Stop

    with pytest.raises(_Stop):
        train_cell(setup.job, stop)
    state = setup.job.cell_dir / "train_state.msgpack"
    state.write_bytes(state.read_bytes()[:100])  # truncated
    messages = []
    train_cell(setup.job, messages.append)
    notes = [m["note"] for m in messages if m["phase"] == "note"]
    assert len(notes) == 1 and str(state) in notes[0] and "restarting" in notes[0]
    assert (setup.job.cell_dir / "result.json").read_bytes() == \
        (finished.job.cell_dir / "result.json").read_bytes()


def test_result_that_is_not_an_object_is_named_and_recomputed(finished, tmp_path):
    from mixreplay.study.run_folder import read_result

    shutil.copytree(finished.run, tmp_path / "run")
    job = dataclasses.replace(finished.job, run_dir=str(tmp_path / "run"))
    result = job.cell_dir / "result.json"
    result.write_text("[1, 2]\n")
    with pytest.raises(StudyError, match=f"{result}: cell result: expected a JSON object"):
        read_result(job.cell_dir)
    train_cell(job)
    assert result.read_bytes() == (finished.job.cell_dir / "result.json").read_bytes()


def test_tampered_mixed_buffer_and_stage_record_are_redone(finished, tmp_path, capsys):
    from mixreplay.study.setup_stages import stage_demos

    run = tmp_path / "run"
    shutil.copytree(finished.run, run)
    demos, exploration = SourceDataset(finished.job.demos), SourceDataset(finished.job.exploration)
    mixed = run / "mixed" / "p0.5000.safetensors"
    good = {p: p.read_bytes() for p in (mixed, mixed.with_suffix(".json"))}
    for path, bad in ((mixed.with_suffix(".json"), b"{not json"), (mixed, good[mixed][:40])):
        path.write_bytes(bad)
        stage_mixing(CFG, run, demos, exploration)
        assert str(path) in capsys.readouterr().err
        assert path.read_bytes() == good[path]
    record = run / "stages" / "demos.json"
    record.parent.mkdir(exist_ok=True)
    record.write_text("[]")
    cfg = dataclasses.replace(CFG, demos=finished.job.demos.dataset_id,
                              data_dir=finished.job.demos.data_dir)
    from rich.console import Console

    got = stage_demos(cfg, run, Console(stderr=True))
    assert got.ref.digest == finished.job.demos.digest
    assert str(record) in capsys.readouterr().err
    assert read_json(record)["digest"] == finished.job.demos.digest


def test_a_process_loads_the_cells_data_once(finished, tmp_path, monkeypatch):
    """Cells run one after another in one process (a local worker) load and digest the
    source datasets and the mixed buffer once, and end as cells that loaded them."""
    from collections import OrderedDict

    import mixreplay.data.mixing as mixing
    import mixreplay.study.cell as cell_module

    monkeypatch.setattr(cell_module, "_LOADED", OrderedDict())
    loads = []
    load_source, load_mixed = cell_module.load_source, mixing.load_mixed
    monkeypatch.setattr(cell_module, "load_source",
                        lambda ref: loads.append(ref.dataset_id) or load_source(ref))
    monkeypatch.setattr(mixing, "load_mixed", lambda *a: loads.append("mixed") or load_mixed(*a))
    shutil.copytree(finished.run, tmp_path / "run")
    job = dataclasses.replace(finished.job, run_dir=str(tmp_path / "run"))
    results = []
    for _ in range(2):
        shutil.rmtree(job.cell_dir)
        results.append(train_cell(job))
    assert loads == ["test/cell-demos-v0", "test/cell-exploration-v0", "mixed"]
    assert results[0] == results[1] == read_json(finished.job.cell_dir / "result.json")


_COMPILE = """
import json, logging, sys
from mixreplay.study.backends.pinned_workers import pin_to_one_core, set_numerics_env
set_numerics_env()
pin_to_one_core(0)  # as the study's workers are
logging.basicConfig(level=logging.WARNING, stream=sys.stdout, format="%(message)s")
logging.getLogger("jax._src.compiler").setLevel(logging.DEBUG)
from mixreplay.study import cell
from mixreplay.study.run_folder import CellJob, DatasetRef
job = json.loads(sys.argv[2])
if sys.argv[1] == "compile":
    print("compiled", cell.compile_cell_programs(job["config"]))
else:
    job = CellJob(**{**job, "demos": DatasetRef(**job["demos"]),
                     "exploration": DatasetRef(**job["exploration"])})
    cell.train_cell(job)
"""


def test_compiled_cell_programs_are_loaded_by_the_cells_process(finished, tmp_path):
    """compile_cell_programs (the study's second process runs it during the set-up)
    leaves a cell's training chunk, both evaluations and the replay of its episodes in
    the persistent compilation cache: a cell's own process then loads them and compiles
    none of them."""
    import json
    import os
    import subprocess
    import sys

    setup = _setup(tmp_path / "run", finished.job.cell_dir.parents[2] / "data")
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "cache"),
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    job = json.dumps(dataclasses.asdict(setup.job))
    logs = {}
    for step in ("compile", "cell"):
        proc = subprocess.run([sys.executable, "-c", _COMPILE, step, job], env=env,
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
        logs[step] = proc.stdout
    assert "compiled 4" in logs["compile"]
    for name in ("jit_train_episodes", "jit__evaluate", "jit__replay_many"):
        assert f"CACHE MISS for '{name}'" in logs["compile"], name
        assert f"CACHE MISS for '{name}'" not in logs["cell"], name
        assert f"cache hit for '{name}'" in logs["cell"], name
    assert (setup.job.cell_dir / "result.json").exists()
