"""The set-up stages run in the study's second process record exactly what the study's
own process records (the demonstrations by content digest, the evaluation layouts
byte for byte), and the study's process then reuses those records."""

import json
from pathlib import Path

from rich.console import Console

from mixreplay.agent.ddpg import LearnerConfig
from mixreplay.study.config import StudyConfig
from mixreplay.study.setup_process import SideStages, start_side_stages
from mixreplay.study.setup_stages import stage_demos, stage_eval_layouts

CFG = StudyConfig(ratios=(0.5,), seeds=1, episodes=2, checkpoint_every=2, demo_transitions=150,
                  buffer_size=100, eval_layouts=3, batch_size=16,
                  learner=LearnerConfig(hidden=(16, 16)))


def _records(out: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in sorted((out / "stages").glob("*.json"))}


def test_side_process_records_what_the_study_process_would(tmp_path, monkeypatch):
    serial, side = tmp_path / "serial", tmp_path / "side"
    quiet = Console(quiet=True)
    demos = stage_demos(CFG, serial, quiet)
    stage_eval_layouts(CFG, serial)
    import mixreplay.study.setup_process as side_stages

    monkeypatch.setattr(side_stages, "available_cores", lambda: [0, 1])  # even on one core
    handle = start_side_stages(CFG, side, "ray")  # no compilation step: stages only
    assert handle.wait()
    assert _records(side).keys() == {"demos.json", "eval_layouts.json",
                                     "eval_layouts_certificates.json"}
    a, b = (json.loads(_records(d)["demos.json"]) for d in (serial, side))
    assert a["digest"] == b["digest"] == demos.ref.digest
    assert _records(serial)["eval_layouts.json"] == _records(side)["eval_layouts.json"]
    assert (_records(serial)["eval_layouts_certificates.json"]
            == _records(side)["eval_layouts_certificates.json"])
    # The study's process finds the record: nothing is recorded again.
    import mixreplay.tasks.obstacle_nav.stages as stages

    monkeypatch.setattr(stages, "_record_demos", None)  # would fail if called
    assert stage_demos(CFG, side, quiet).ref == demos.ref.__class__(
        b["dataset_id"], b["data_dir"], b["digest"])


def test_one_core_runs_no_second_process(tmp_path, monkeypatch):
    import mixreplay.study.setup_process as side_stages

    monkeypatch.setattr(side_stages, "available_cores", lambda: [0])
    handle = start_side_stages(CFG, tmp_path, "local")
    assert isinstance(handle, SideStages) and handle.proc is None
    assert handle.wait() is False and not (tmp_path / "stages").exists()
