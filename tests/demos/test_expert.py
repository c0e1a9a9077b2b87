"""The expert demonstrator: plays the planner's keys, imperfections, re-plans, CLI."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from mixreplay.demos import demos_cli
from mixreplay.demos.demonstrators import expert
from mixreplay.demos.demonstrators.path_follower import DemoSettings
from mixreplay.demos.keyboard import layout_seeds
from mixreplay.env import physics_planner
from mixreplay.env.core import EnvParams
from mixreplay.tasks.obstacle_nav.datasets import load_transitions

P = EnvParams()
N = 128


@pytest.fixture(scope="module")
def clean():
    return expert.play_layouts(0, np.arange(N), DemoSettings(reaction_delay=0, slip=0.0), P)


@pytest.fixture(scope="module")
def noisy():
    return expert.play_layouts(0, np.arange(N), DemoSettings(slip=0.05), P)


def test_without_imperfections_it_plays_the_plan_exactly(clean):
    plan = physics_planner.plan_physics(layout_seeds(0, 0, N), P)
    for e, s, st, a in zip(clean, plan.solved, plan.steps, plan.actions, strict=True):
        assert e.info["replans"] == 0 and e.info["physics_solved"] == s
        if s:
            assert e.info["success"] and e.info["steps"] == st
            np.testing.assert_array_equal(e.actions, physics_planner.action_vectors(a[:st]))
    q = expert.quality(clean)
    assert q["success_rate"] == 1.0 and q["step_ratio"] == 1.0


def test_slips_make_it_replan_and_it_still_succeeds(clean, noisy):
    q = expert.quality(noisy)
    assert q["replans"] > 0
    assert q["success_rate"] >= 0.95, q
    assert 1.0 <= q["step_ratio"] <= 1.2, q
    assert any(not np.array_equal(a.actions, b.actions) for a, b in zip(clean, noisy,
                                                                       strict=True))
    for e in noisy:  # keyboard vectors, whole episodes, obs chained across re-plans
        a = e.actions
        assert set(np.unique(a)) <= {0.0, 1.0}
        np.testing.assert_array_equal(a[:, 0], a[:, 1:].sum(1) == 0)
        t = len(e.rewards)
        assert e.obs.shape == (t + 1, P.obs_dim) and 1 <= t <= P.max_steps
        assert e.terminations[-1] or e.truncations[-1]
        assert not (e.terminations[:-1] | e.truncations[:-1]).any()


def test_same_layout_same_play_whatever_the_batch(noisy):
    again = expert.play_layouts(0, np.array([9, 4]), DemoSettings(slip=0.05), P)
    for e in again:
        ref = noisy[e.info["layout_index"]]
        np.testing.assert_array_equal(e.actions, ref.actions)
        np.testing.assert_array_equal(e.obs, ref.obs)


def test_hold_keeps_keys_pressed():
    eps = expert.play_layouts(0, np.arange(16), DemoSettings(hold=3, slip=0.0,
                                                               reaction_delay=0), P)
    for e in eps:
        a = e.actions
        runs = np.diff(np.nonzero(np.r_[True, np.any(a[1:] != a[:-1], axis=1), True])[0])
        assert np.all(runs[:-1] >= 3)  # every finished key run lasted >= hold steps


def run_cli(*argv: str) -> int:
    parser = argparse.ArgumentParser()
    demos_cli.add_arguments(parser)
    return demos_cli.run(parser.parse_args(list(argv)))


def test_cli_expert_dataset_records_its_demonstrator_and_resumes(tmp_path, capsys):
    common = ["--data-dir", str(tmp_path), "--batch", "64", "--workers", "0",
              "--demonstrator", "expert"]
    assert run_cli("--count", "200", *common) == 0
    tr, meta = load_transitions("mixreplay/expert-v0", data_dir=tmp_path)
    assert meta["source"] == "scripted" and meta["demonstrator_kind"] == "expert"
    assert meta["operators"] == ["expert"] and meta["planner"]["beam"] >= 1
    assert 200 <= tr.size < 200 + P.max_steps
    assert all(ep["replans"] >= 0 and "physics_solved" in ep for ep in meta["episodes"])
    assert run_cli("--count", "400", *common) == 0  # resume
    tr2, meta2 = load_transitions("mixreplay/expert-v0", data_dir=tmp_path)
    np.testing.assert_array_equal(tr2.obs[: tr.size], tr.obs)
    assert [e["layout_index"] for e in meta2["episodes"]] == list(range(meta2["total_episodes"]))
    capsys.readouterr()
    # the path follower may not append to the expert's dataset
    assert run_cli("--count", "600", "--data-dir", str(tmp_path), "--workers", "0",
                   "--dataset", "mixreplay/expert-v0", "--demonstrator", "path") == 2
    assert "demonstrator_kind" in capsys.readouterr().err
