"""The study end to end on tiny settings: every file of the run folder, the report, resume."""

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from _tiny import STUDY, shared_run

from mixreplay.study.config import StudyConfig, load_study_config
from mixreplay.study.run_folder import StudyError
from mixreplay.study.runner import run_study

TINY = STUDY  # p in {0, 1}, 2 seeds, 24 episodes, a checkpoint every 2


def _results(run: Path) -> dict[str, str]:
    return {p.parent.name: p.read_text() for p in sorted((run / "cells").glob("*/result.json"))}


@dataclass(frozen=True)
class TinyStudy:
    """A finished tiny study: its scratch folder, settings file, config and run folder."""

    base: Path
    toml: Path
    cfg: StudyConfig
    run: Path


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> TinyStudy:
    base = tmp_path_factory.mktemp("study")
    toml = base / "tiny.toml"
    toml.write_text(TINY)
    cfg = load_study_config("quick", toml)
    # made once per pytest run: test_ray_backend.py compares the Ray cluster's cells with it
    return TinyStudy(base, toml, cfg, shared_run(tmp_path_factory, TINY))


def test_quick_run_folder_is_complete_and_readable(tiny):
    from safetensors.numpy import load_file

    from mixreplay.agent.checkpoint import load_checkpoint
    from mixreplay.data.mixing import load_mixed
    from mixreplay.tasks.obstacle_nav.datasets import load_transitions

    cfg = tiny.cfg
    run = tiny.run
    assert json.loads((run / "study.json").read_text())["config"]["seeds"] == 2
    stages = {n: json.loads((run / "stages" / f"{n}.json").read_text())
              for n in ("exploration", "demos", "eval_layouts")}
    demos, _ = load_transitions(stages["demos"]["dataset_id"], data_dir=stages["demos"]["data_dir"])
    expl, _ = load_transitions(stages["exploration"]["dataset_id"],
                               data_dir=stages["exploration"]["data_dir"])
    assert demos.size >= 200 and expl.size == 200
    assert len(stages["eval_layouts"]["seeds"]) == 4
    for p in (0.0, 1.0):
        path = run / "mixed" / f"p{p:.4f}.safetensors"
        assert set(load_file(str(path))) == {"slot_source", "slot_index"}
        mixed = load_mixed(path, demos, expl)
        assert mixed.demo_fraction == p
    cells = sorted((run / "cells").iterdir())
    assert [c.name for c in cells] == ["p0.0000_s0", "p0.0000_s1", "p1.0000_s0", "p1.0000_s1"]
    for c in cells:
        res = json.loads((c / "result.json").read_text())
        assert [e["episode"] for e in res["evaluation"]] == list(range(2, 25, 2))
        for e in res["evaluation"]:
            assert 0 <= e["success_rate"] <= 100
            assert (c / e["checkpoint"]).stat().st_size > 0
        assert (c / "training.csv").read_text().count("\n") == 25  # header + 24 episodes
        assert (c / "evaluation.csv").read_text().count("\n") == 13
        assert not (c / "train_state.msgpack").exists()
        assert len(list((c / "chunks").glob("*.json"))) == 12
    # checkpoints load into the learner's structure (C's format, hash checked)
    import jax

    from mixreplay.agent.ddpg import init_learner

    learner = init_learner(jax.random.PRNGKey(0), 22, cfg.learner_config())
    params, meta = load_checkpoint(cells[0] / "checkpoints" / "ep000024.msgpack",
                                   {"actor": learner.actor_params,
                                    "critic": learner.critic_params})
    assert meta["episode"] == 24
    # different seeds give different results
    r = _results(run)
    ev = {k: json.loads(v)["evaluation"][-1]["checkpoint_sha256"] for k, v in r.items()}
    assert ev["p0.0000_s0"] != ev["p0.0000_s1"]
    report = run / "report"
    for name in ("report.md", "table.csv", "table.md", "claims.json", "success.png",
                 "steps.png"):
        assert (report / name).stat().st_size > 0


def test_rerun_reuses_everything(tiny, tmp_path):
    cfg = tiny.cfg
    run = _copy_run(tiny, tmp_path)  # the shared run folder stays as it is (others read it)
    before = {p: p.stat().st_mtime_ns for p in run.rglob("result.json")}
    t0 = time.time()
    run_study(cfg, run, show_progress=False, make_report=False)
    assert time.time() - t0 < 30
    assert before == {p: p.stat().st_mtime_ns for p in run.rglob("result.json")}


def test_mismatching_config_is_refused(tiny):
    cfg = tiny.cfg
    run = tiny.run
    import dataclasses

    other = dataclasses.replace(cfg, batch_size=32)
    before = sorted(str(p) for p in run.rglob("*"))
    with pytest.raises(StudyError, match="batch_size: was 16, now 32"):
        run_study(other, run, show_progress=False)
    assert before == sorted(str(p) for p in run.rglob("*"))


def _wait_until_unlocked(run: Path, timeout: float = 30.0) -> None:
    """Wait until no process holds the run folder's lock (killed workers may take a
    moment to exit after their driver)."""
    import fcntl

    from mixreplay.study.run_folder import LOCK_FILE

    deadline = time.time() + timeout
    with open(run / LOCK_FILE, "a") as fh:
        while True:
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                assert time.time() < deadline, "the killed study's lock was never released"
                time.sleep(0.01)
                continue
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
            return


def test_killed_study_resumes_to_the_same_results(tiny):
    base = tiny.base
    toml = tiny.toml
    run = tiny.run
    run2 = base / "run2"
    stages = {n: json.loads((run / "stages" / f"{n}.json").read_text())
              for n in ("exploration", "demos")}
    # Reuse run1's datasets (given by id) so only the sweep is repeated.
    data_dir = stages["demos"]["data_dir"]
    args = [sys.executable, "-m", "mixreplay.study.cli", "--preset", "quick",
            "--config", str(toml), "--out", str(run2), "--data-dir", data_dir,
            "--demos", stages["demos"]["dataset_id"],
            "--exploration", stages["exploration"]["dataset_id"]]
    env = {**os.environ, "MIXREPLAY_PROGRESS": "0"}
    proc = subprocess.Popen(args, env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    target = run2 / "cells" / "p0.0000_s1" / "chunks" / "ep000002.json"
    deadline = time.time() + 240
    while not target.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.002)
    assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
    os.killpg(proc.pid, signal.SIGKILL)  # the driver and its workers, mid-cell
    proc.wait()
    _wait_until_unlocked(run2)  # the workers hold the folder's lock until they are gone
    assert not (run2 / "cells" / "p0.0000_s1" / "result.json").exists()
    assert (run2 / "cells" / "p0.0000_s0" / "result.json").exists()
    kept = (run2 / "cells" / "p0.0000_s0" / "result.json").stat().st_mtime_ns
    cfg2 = load_study_config("quick", toml, {
        "data_dir": data_dir, "demos": stages["demos"]["dataset_id"],
        "exploration": stages["exploration"]["dataset_id"]})
    run_study(cfg2, run2, show_progress=False, make_report=False)
    assert (run2 / "cells" / "p0.0000_s0" / "result.json").stat().st_mtime_ns == kept
    a, b = _results(run), _results(run2)
    assert list(a) == list(b)
    for k in a:
        ra, rb = json.loads(a[k]), json.loads(b[k])
        assert ra == rb, k  # the fingerprint holds dataset digests, not ids
        assert ra["train_success_last_100"] == rb["train_success_last_100"]
        assert (run / "cells" / k / "training.csv").read_text() == \
            (run2 / "cells" / k / "training.csv").read_text()


def test_per_batch_and_online_cells(tiny, tmp_path):
    import dataclasses

    from mixreplay.study.cell import train_cell
    from mixreplay.study.run_folder import DatasetRef
    from mixreplay.study.runner import cell_jobs
    from mixreplay.study.setup_stages import stage_mixing
    from mixreplay.study.stage_records import SourceDataset

    cfg = tiny.cfg
    run = tiny.run
    st = {n: json.loads((run / "stages" / f"{n}.json").read_text())
          for n in ("exploration", "demos", "eval_layouts")}
    demos = DatasetRef(st["demos"]["dataset_id"], st["demos"]["data_dir"], st["demos"]["digest"])
    expl = DatasetRef(st["exploration"]["dataset_id"], st["exploration"]["data_dir"],
                      st["exploration"]["digest"])
    short = dict(ratios=(0.5,), seeds=1, episodes=4, checkpoint_every=2)
    exact = dataclasses.replace(cfg, batch_mixing="exact", **short)
    res = train_cell(cell_jobs(exact, tmp_path / "exact", demos, expl, st["eval_layouts"])[0])
    assert res["train_demo_fraction"] == 0.5  # batch 16: exactly 8 demonstrations each
    assert res["mixed_demo_fraction"] is None
    online = dataclasses.replace(cfg, mode="online", **short)
    stage_mixing(online, tmp_path / "online", SourceDataset(demos), SourceDataset(expl))
    job = cell_jobs(online, tmp_path / "online", demos, expl, st["eval_layouts"])[0]
    res = train_cell(job)
    assert 0 < res["mixed_demo_fraction"] < 1
    assert [e["episode"] for e in res["evaluation"]] == [2, 4]
    assert (job.cell_dir / "result.json").exists()


PAPER_LIKE = TINY.replace("episodes = 24", "episodes = 4").replace(
    "updates_per_episode = 2", """update_schedule = "every_steps"
update_every_steps = 10
learning_starts = 50
data_seeds = "per-seed"
eval_every = 1
eval_policy = "sampled"
""").replace("[learner]", "[learner]\ngrad_clip_mode = \"per_variable\"")


def test_paper_protocol_per_seed_data_both_policies_and_provenance(tmp_path):
    """Per-seed data, the step schedule, evaluations between checkpoints, both policies
    in results and report; a folder made by other code is reused only on request."""
    toml = tmp_path / "paper.toml"
    toml.write_text(PAPER_LIKE)
    cfg = load_study_config("paper", toml)
    assert (cfg.data_seeds, cfg.eval_every, cfg.ratios) == ("per-seed", 1, (0.0, 1.0))
    run = run_study(cfg, tmp_path / "run", show_progress=False)
    stages = {n: json.loads((run / "stages" / f"{n}.json").read_text())
              for n in ("exploration-d0", "exploration-d1", "demos-d0", "demos-d1")}
    assert stages["exploration-d0"]["digest"] != stages["exploration-d1"]["digest"]
    assert stages["demos-d0"]["digest"] != stages["demos-d1"]["digest"]
    assert stages["exploration-d0"]["settings"]["train"]["update_every_steps"] == 10
    assert (run / "mixed" / "d1" / "p1.0000.safetensors").exists()
    r0 = json.loads((run / "cells" / "p0.0000_s0" / "result.json").read_text())
    r1 = json.loads((run / "cells" / "p0.0000_s1" / "result.json").read_text())
    assert r0["fingerprint"]["exploration_digest"] == stages["exploration-d0"]["digest"]
    assert r1["fingerprint"]["exploration_digest"] == stages["exploration-d1"]["digest"]
    ev = r0["evaluation"]
    assert [e["episode"] for e in ev] == [1, 2, 3, 4]
    assert [e["checkpoint"] is None for e in ev] == [True, False, True, False]
    assert all({"success_rate_sampled", "mean_steps_sampled"} <= set(e) for e in ev)
    # K = 10 env steps per update: after episode 4, floor(steps / 10) updates in total
    steps = sum(int(r) for r in _column(run / "cells" / "p0.0000_s0" / "training.csv", "steps"))
    assert ev[-1]["updates"] == steps // 10
    report = run / "report"
    text = (report / "report.md").read_text()
    assert "## Headline: sampled policy" in text and "## deterministic policy" in text
    assert "**per-seed**" in text and "n/a" not in (report / "table.md").read_text()
    assert (report / "claims_sampled.json").exists() and (report / "success_sampled.png").exists()
    study = json.loads((run / "study.json").read_text())
    prov = study["provenance"]
    assert prov["source_files"]["study/training_loop.py"] and prov["versions"]["jax"]
    assert prov["machine"]["cpu_count"] >= 1 and prov["machine"]["cpu_model"]

    # The folder as if made by other code: refused, naming what changed, nothing touched.
    prov["source_files"]["study/training_loop.py"] = "0" * 64
    prov["source_digest"] = "old"
    prov["versions"]["jax"] = "0.0.1"
    from mixreplay.fileio import write_json

    write_json(run / "study.json", study)
    before = {p: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file()}
    with pytest.raises(StudyError, match=r"changed study/training_loop\.py.*jax 0\.0\.1 -> .*"
                                         r"--reuse-changed"):
        run_study(cfg, run, show_progress=False)
    assert before == {p: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file()}
    results = _results(run)
    run_study(cfg, run, show_progress=False, make_report=False, reuse_changed=True)
    assert _results(run) == results  # reused as asked
    again = json.loads((run / "study.json").read_text())
    assert again["provenance_history"][-1]["versions"]["jax"] == "0.0.1"
    assert again["provenance"]["source_digest"] != "old"


def _column(path: Path, name: str) -> list[str]:
    import csv

    with path.open() as f:
        return [row[name] for row in csv.DictReader(f)]


def test_metrics_recomputed_from_saved_per_layout_outcomes(tiny):
    """result.json's metrics from the chunks' per-layout outcomes and the stored layouts,
    and the last checkpoint's outcomes replayed in the Gymnasium env, step by step."""
    import jax
    import numpy as np

    from mixreplay.agent.checkpoint import load_checkpoint
    from mixreplay.agent.ddpg import actor_logits, init_learner
    from mixreplay.env.gym_env import ObstacleNavEnv

    run, cfg = tiny.run, tiny.cfg
    layouts = json.loads((run / "stages" / "eval_layouts.json").read_text())
    seeds = layouts["seeds"]
    env = ObstacleNavEnv()
    for i, s in enumerate(seeds):  # the stored oracle verdicts are the oracle's
        _, info = env.reset(options={"layout_seed": s})
        assert info["solvable"] == layouts["solvable"][i]
        assert info["min_steps"] == layouts["min_steps"][i]
    solvable = [i for i, ok in enumerate(layouts["solvable"]) if ok]
    learner = init_learner(jax.random.PRNGKey(0), env.params.obs_dim, cfg.learner_config())
    template = {"actor": learner.actor_params, "critic": learner.critic_params}
    for cell in sorted((run / "cells").iterdir()):
        result = json.loads((cell / "result.json").read_text())
        for e in result["evaluation"]:
            chunk = json.loads((cell / "chunks" / f"ep{e['episode']:06d}.json").read_text())
            ok, steps = chunk["eval_layouts"]["success"], chunk["eval_layouts"]["steps"]
            assert len(ok) == len(steps) == len(seeds)
            won = [i for i in range(len(seeds)) if ok[i]]
            assert e["success_rate"] == pytest.approx(100 * len(won) / len(seeds))
            assert e["successes"] == len(won) and e["solvable_layouts"] == len(solvable)
            if solvable:
                assert e["success_rate_solvable"] == pytest.approx(
                    100 * sum(ok[i] for i in solvable) / len(solvable))
            ratio = [steps[i] / layouts["min_steps"][i] for i in won
                     if layouts["min_steps"][i] > 0]
            if won:
                assert e["mean_steps"] == pytest.approx(sum(steps[i] for i in won) / len(won))
                assert e["steps_over_min"] == pytest.approx(sum(ratio) / len(ratio))
            else:
                assert e["mean_steps"] is None and e["steps_over_min"] is None
            for i in range(len(seeds)):
                assert steps[i] == env.params.max_steps or ok[i]  # an unsolved one runs out
        # the last checkpoint, replayed one layout at a time in the Gymnasium env
        last = result["evaluation"][-1]
        params, _ = load_checkpoint(cell / last["checkpoint"], template)
        logits = jax.jit(lambda o, params=params: actor_logits(cfg.learner_config(),
                                                               params["actor"], o))
        chunk = json.loads((cell / "chunks" / f"ep{last['episode']:06d}.json").read_text())
        for i, s in enumerate(seeds):
            obs, _ = env.reset(options={"layout_seed": s})
            n, solved, truncated = 0, False, False
            while not (solved or truncated):
                z = np.asarray(logits(obs), np.float64)
                action = np.exp(z - z.max()) / np.exp(z - z.max()).sum()
                obs, _, solved, truncated, _ = env.step(action)
                n += 1
            assert (solved, n) == (chunk["eval_layouts"]["success"][i],
                                   chunk["eval_layouts"]["steps"][i]), (cell.name, s)


def test_evaluation_layouts_carry_the_physics_planners_certified_verdicts(tiny):
    """Every physics-solvable evaluation layout has a plan whose keys
    replay to success in core.step within its steps; the report states the ceiling."""
    import numpy as np

    from mixreplay.env.core import EnvParams
    from mixreplay.env.physics_planner import layout_states, plan_physics, replay

    run = tiny.run
    layouts = json.loads((run / "stages" / "eval_layouts.json").read_text())
    seeds = np.asarray(layouts["seeds"], np.int64)
    plan = plan_physics(seeds, EnvParams())
    np.testing.assert_array_equal(plan.solved, layouts["physics_solved"])
    ok, steps = replay(layout_states(seeds), plan.actions, EnvParams())
    solved = np.asarray(layouts["physics_solved"])
    assert ok[solved].all() and (np.asarray(steps)[solved]
                                 == np.asarray(layouts["physics_steps"])[solved]).all()
    assert (np.asarray(layouts["physics_lower_bound"])[solved]
            <= np.asarray(layouts["physics_steps"])[solved]).all()
    # at least what the hard-disk oracle solves is solvable under the physics
    assert solved.sum() >= sum(layouts["solvable"])
    result = json.loads(next((run / "cells").glob("*/result.json")).read_text())
    assert all(e["physics_solvable_layouts"] == int(solved.sum()) for e in result["evaluation"])
    text = (run / "report" / "report.md").read_text()
    assert f"{int(solved.sum())} (" in text and "solvable under the env's own physics" in text


def test_demonstration_layouts_are_never_evaluation_layouts(tiny):
    import numpy as np

    from mixreplay.demos.keyboard import layout_seeds
    from mixreplay.env.core import MAX_LAYOUT_SEED
    from mixreplay.study.evaluate import eval_layout_seeds
    from mixreplay.tasks.obstacle_nav.datasets import load_transitions

    run = tiny.run
    demos = json.loads((run / "stages" / "demos.json").read_text())
    evals = set(json.loads((run / "stages" / "eval_layouts.json").read_text())["seeds"])
    _, meta = load_transitions(demos["dataset_id"], data_dir=demos["data_dir"])
    used = {ep["layout_seed"] for ep in meta["episodes"]}
    assert len(used) == len(meta["episodes"]) > 1 and not used & evals
    # and by construction: every demonstration sequence lies in [0, MAX_LAYOUT_SEED), every
    # evaluation seed below 0
    many = np.concatenate([layout_seeds(s, 0, 20_000) for s in (0, 1, 2**40, -5)])
    assert many.min() >= 0 and many.max() < MAX_LAYOUT_SEED
    assert eval_layout_seeds(10_000).max() < 0


def _copy_run(tiny, tmp_path) -> Path:
    import shutil

    run = tmp_path / "run"
    shutil.copytree(tiny.run, run, ignore=shutil.ignore_patterns(".lock"))
    return run


def _report_cli(run: Path, capsys) -> tuple[int, str]:
    import argparse

    from mixreplay.study.report import cli as report_cli

    parser = argparse.ArgumentParser()
    report_cli.add_arguments(parser)
    code = report_cli.run(parser.parse_args([str(run)]))
    return code, capsys.readouterr().err


def _edit_json(path: Path, edit) -> None:
    from mixreplay.fileio import write_json

    data = json.loads(path.read_text())
    edit(data)
    write_json(path, data)


def _files(run: Path) -> dict[str, bytes]:
    return {str(p.relative_to(run)): p.read_bytes() for p in sorted(run.rglob("*"))
            if p.is_file() and p.name != ".lock"}


def test_untouched_run_folder_reports_the_same_numbers(tiny, tmp_path, capsys):
    run = _copy_run(tiny, tmp_path)
    assert _report_cli(run, capsys)[0] == 0
    for name in ("table.csv", "table.md", "claims.json", "claims_sampled.json"):
        assert (run / "report" / name).read_bytes() == (tiny.run / "report" / name).read_bytes()


@pytest.mark.parametrize("where, edit, named", [
    # every evaluation's success rate of one finished cell set to 90
    ("result.json", lambda r: [e.update(success_rate=90.0) for e in r["evaluation"]],
     r"evaluation at episode 2: success_rate is 90\.0 in result\.json, [0-9.]+ from "
     r"chunks/ep000002\.json's per-layout outcomes"),
    ("result.json", lambda r: r.update(train_success_last_100=0.5),
     r"train_success_last_100 is 0\.5 in result\.json, [0-9.]+ from the chunks' training "
     r"logs"),
    ("result.json", lambda r: r["evaluation"].pop(),
     r"result\.json evaluates episodes \[2, .*, 22\], its settings \(episodes 24, every 2\) "
     r"give \[2, .*, 24\]"),
    ("chunks/ep000024.json", lambda c: c["eval_layouts"].update(
        success=[not s for s in c["eval_layouts"]["success"]]),
     r"evaluation at episode 24: success_rate is [0-9.]+ in result\.json, [0-9.]+ from "
     r"chunks/ep000024\.json's per-layout outcomes"),
    ("chunks/ep000010.json", lambda c: c["eval_sampled"].update(mean_steps=3.0),
     r"chunks/ep000010\.json: eval_sampled mean_steps is 3\.0, ([0-9.]+|None) from its "
     r"per-layout outcomes"),
])
def test_a_cell_whose_files_disagree_is_named_and_refused(tiny, tmp_path, capsys, where,
                                                          edit, named):
    """A hand-edited or corrupted result.json or chunk: the report and a rerun of the
    study name the cell and what disagrees, and change nothing saved."""
    run = _copy_run(tiny, tmp_path)
    cell = run / "cells" / "p1.0000_s0"
    _edit_json(cell / where, edit)
    before = _files(run)
    code, err = _report_cli(run, capsys)
    assert code == 1, err
    lines = err.strip().split("\n")
    assert len(lines) == 1 and lines[0].startswith(f"mixreplay report: error: {cell}: "), err
    import re

    assert re.search(named, lines[0]), lines[0]
    assert lines[0].endswith("(the cell's files were edited or corrupted: delete the cell "
                             "folder to recompute it)"), lines[0]
    assert _files(run) == before  # nothing written, nothing destroyed
    with pytest.raises(StudyError) as e:
        run_study(tiny.cfg, run, show_progress=False)
    assert str(e.value) == lines[0].removeprefix("mixreplay report: error: ")
    assert _files(run) == before  # refused before anything ran


def test_an_edited_evaluation_csv_is_named(tiny, tmp_path, capsys):
    run = _copy_run(tiny, tmp_path)
    cell = run / "cells" / "p0.0000_s1"
    text = (cell / "evaluation.csv").read_text().split("\n")
    row = text[3].split(",")
    header = text[0].split(",")
    row[header.index("success_rate")] = "90.0"
    text[3] = ",".join(row)
    (cell / "evaluation.csv").write_text("\n".join(text))
    code, err = _report_cli(run, capsys)
    assert code == 1
    assert (f"{cell}: evaluation.csv disagrees with result.json: row 3 (episode 6) "
            "success_rate is '90.0' there, ") in err, err


def test_report_describes_what_the_cells_ran_when_study_json_was_edited(tiny, tmp_path,
                                                                       capsys):
    """study.json edited while the cells ran (more episodes, a third seed): the report
    describes the cells from their own fingerprints, says study.json disagrees, and its
    numbers are those of the untouched folder."""
    run = _copy_run(tiny, tmp_path)

    def edit(study):
        study["config"].update(episodes=48, seeds=3, batch_size=32)
        study["config"]["learner"]["lr"] = 0.5

    _edit_json(run / "study.json", edit)
    assert _report_cli(run, capsys)[0] == 0
    lines = (run / "report" / "report.md").read_text().split("\n")
    assert lines[2] == f"Run folder `{run}`; 4 of 6 cells finished."
    assert lines[4].startswith("- ratios p: 0, 1; seeds: 3 (from 0); 24 episodes per cell, a "
                               "checkpoint every 2, an evaluation every 2"), lines[4]
    assert lines[5].startswith("- mixed buffer: 200 slots; mode fixed; batch mixing none; "
                               "batch 16, 2 updates per episode;"), lines[5]
    warning = [line for line in lines if line.startswith("- **warning**: study.json")]
    assert warning == [
        "- **warning**: study.json does not describe what the finished cells ran (batch_size: "
        "study.json 32, the cells 16; episodes: study.json 48, the cells 24; learner.lr: "
        "study.json 0.5, the cells 0.01): this report describes the cells, from their "
        "result.json fingerprints"]
    for name in ("table.csv", "table.md", "claims.json", "claims_sampled.json"):
        assert (run / "report" / name).read_bytes() == (tiny.run / "report" / name).read_bytes()
    untouched = (tiny.run / "report" / "report.md").read_text().split("\n")
    assert "- **warning**" not in "\n".join(untouched)
    assert [line for line in lines if line not in warning][5:] == [
        line.replace(str(tiny.run), str(run)) for line in untouched][5:]
