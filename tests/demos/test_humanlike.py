"""The human-like and random-keys demonstrators, their registry and their CLI."""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import pytest

from mixreplay.demos import demonstrators as D
from mixreplay.demos import demos_cli
from mixreplay.demos.demonstrators import calibrate
from mixreplay.demos.demonstrators.humanlike import HumanLikeSettings, RandomKeySettings, keys_index
from mixreplay.demos.demonstrators.path_follower import DemoSettings, quality
from mixreplay.env.core import EnvParams
from mixreplay.options import ConfigError
from mixreplay.tasks.obstacle_nav.datasets import EpisodeWriter, dataset_metadata, load_transitions

P = EnvParams()
N = 300  # layouts of every play here (one compilation per demonstrator)


def stats(episodes) -> dict[str, float]:
    t = P.max_steps
    keys = np.full((len(episodes), t), 4)
    mask = np.zeros((len(episodes), t), bool)
    for j, e in enumerate(episodes):
        keys[j, : len(e.rewards)] = keys_index(e.actions)
        mask[j, : len(e.rewards)] = True
    return calibrate.play_statistics(
        keys, mask, np.array([e.info["success"] for e in episodes]),
        np.array([e.info["min_steps"] for e in episodes]), t)


@pytest.fixture(scope="module")
def human():
    return D.play_layouts("human-like", HumanLikeSettings(), 0, np.arange(N), P, batch=N)


def test_human_like_plays_keyboard_episodes_worse_than_the_path_and_holds_keys(human):
    for e in human:
        a = e.actions
        assert set(np.unique(a)) <= {0.0, 1.0}
        np.testing.assert_array_equal(a[:, 0], a[:, 1:].sum(1) == 0)
        t = len(e.rewards)
        assert e.obs.shape == (t + 1, P.obs_dim) and (e.terminations[-1] or e.truncations[-1])
    q, s = quality(human, P.max_steps), stats(human)
    assert 0.5 <= q["success_rate"] <= 0.95, q  # a person misses some 25-step layouts
    assert q["step_ratio"] > 1.3, q  # slower than the path follower (1.29)
    assert s["mean_hold"] >= 2.0 and s["one_step_holds"] < 0.2, s  # min_hold 2
    assert s["key_change_rate"] < 0.5, s  # the path follower changes keys on ~60% of steps


def test_imperfections_cost_success_and_seeds_and_batches(human):
    ideal = HumanLikeSettings(delay_min=0, delay_max=0, overshoot=0.0, min_hold=1,
                              stickiness=0.0, wrong_turn=0.0)
    clean = D.play_layouts("human-like", ideal, 0, np.arange(N), P, batch=N)
    assert quality(clean, P.max_steps)["success_rate"] > quality(human, P.max_steps)[
        "success_rate"] + 0.1
    again = D.play_layouts("human-like", HumanLikeSettings(), 0, np.array([5, 2]), P, batch=N)
    for e in again:
        np.testing.assert_array_equal(e.actions, human[e.info["layout_index"]].actions)
    slow = D.play_layouts("human-like", dataclasses.replace(HumanLikeSettings(), delay_min=4,
                                                            delay_max=4), 0, np.arange(N), P,
                          batch=N)
    assert any(not np.array_equal(a.actions, b.actions) for a, b in zip(slow, human,
                                                                         strict=True))


def test_random_keys_and_noisy_are_the_lower_quality_levels(human):
    rnd = D.play_layouts("random-keys", RandomKeySettings(), 0, np.arange(N), P, batch=N)
    s = stats(rnd)
    assert quality(rnd, P.max_steps)["success_rate"] < 0.2
    assert 2.5 < s["mean_hold"] < 3.5, s  # geometric holds of mean 3 (cut at episode ends)
    noisy = D.make_settings("noisy")
    assert noisy == DemoSettings(slip=D.NOISY_SLIP)
    assert D.make_settings("noisy", {"slip": 0.5}).slip == 0.5
    with pytest.raises(ConfigError, match="demonstrator human-like: sight: unknown key"):
        D.make_settings("human-like", {"sight": 1.0})
    with pytest.raises(ConfigError, match="demonstrator: 'expertise' is not one of path"):
        D.get("expertise")
    with pytest.raises(ConfigError, match="delay_min"):
        HumanLikeSettings(delay_min=4, delay_max=3).validate()
    with pytest.raises(ConfigError, match="stickiness"):
        HumanLikeSettings(stickiness=1.0).validate()


KNOWN = HumanLikeSettings(delay_min=3, delay_max=4, min_hold=3, overshoot=0.4, stickiness=0.3,
                          wrong_turn=0.05)
FAST_FIT = calibrate.FitOptions(delays=(2, 3, 4), holds=(2, 3), lanes=600, refine=1,
                                max_evals=40, seed=1)


def _write(episodes, dataset, data_dir, source):
    with EpisodeWriter(dataset, source=source, data_dir=data_dir, durable=False,
                       metadata={"operator": "someone"}) as w:
        w.add_episodes([(e.obs, e.actions, e.rewards, e.terminations, e.truncations,
                         {k: v for k, v in e.info.items() if k in ("layout_seed",
                          "layout_index", "success", "steps")}) for e in episodes])


def test_calibration_recovers_known_parameters(tmp_path):
    # A "recording" made by known parameters (data seed 0); the fit simulates with seed 1.
    eps = D.play_layouts("human-like", KNOWN, 0, np.arange(N), P, batch=N)
    _write(eps, "mixreplay/human-known-v0", tmp_path, "human")
    rec = calibrate.load_recording("mixreplay/human-known-v0", tmp_path, P)
    np.testing.assert_array_equal(rec.min_steps, [e.info["min_steps"] for e in eps])
    cal = calibrate.fit(rec, P, FAST_FIT)
    got = cal.settings
    assert (got.delay_min, got.delay_max, got.min_hold) == (3, 4, 3), got
    assert abs(got.overshoot - KNOWN.overshoot) <= 0.2, got
    assert abs(got.stickiness - KNOWN.stickiness) <= 0.15, got
    assert abs(got.wrong_turn - KNOWN.wrong_turn) <= 0.03, got
    assert cal.loss < 2.0, cal  # the statistics within ~1.4 standard errors on average
    d = cal.to_dict()
    assert set(d["data_statistics"]) == set(calibrate.STATISTICS) == set(d["fit_statistics"])


def run_cli(*argv: str) -> int:
    parser = argparse.ArgumentParser()
    demos_cli.add_arguments(parser)
    return demos_cli.run(parser.parse_args(list(argv)))


def test_cli_demonstrators_and_like(tmp_path, human, capsys):
    common = ["--data-dir", str(tmp_path), "--batch", str(N), "--workers", "0"]
    assert run_cli("--demonstrator", "human-like", "--count", "200", "--human-min-hold", "3",
                   *common) == 0
    tr, meta = load_transitions("mixreplay/human-like-v0", data_dir=tmp_path)
    assert meta["source"] == "scripted" and meta["demonstrator_name"] == "human-like"
    assert meta["demonstrator"]["min_hold"] == 3 and tr.size >= 200
    assert run_cli("--demonstrator", "random-keys", "--count", "100", *common) == 0
    assert dataset_metadata("mixreplay/random-keys-v0", tmp_path)["demonstrator"] == {
        "mean_hold": 3.0}
    capsys.readouterr()
    assert run_cli("--demonstrator", "path", "--human-stickiness", "0.2", *common) == 2
    assert "--human-stickiness: a human-like setting" in capsys.readouterr().err
    assert run_cli("--demonstrator", "human-like", "--human-stickiness", "2", *common) == 2
    assert "--human-stickiness: stickiness: must be in [0, 1]" in capsys.readouterr().err
    assert run_cli("--like", "mixreplay/human-nobody-v0", *common) == 2
    assert "not found" in capsys.readouterr().err
    # --like: fit to a small recording, the fit lands in the new dataset's metadata.
    _write(human[:60], "mixreplay/human-ann-v0", tmp_path, "human")
    fit = ["--fit-delays", "2", "--fit-holds", "2", "--fit-lanes", "60", "--fit-refine", "1",
           "--fit-max-evals", "10"]
    assert run_cli("--like", "mixreplay/human-ann-v0", "--count", "100", *fit, *common) == 0
    m = dataset_metadata("mixreplay/human-like-ann-v0", tmp_path)
    cal = m["calibration"]
    assert cal["like"] == "mixreplay/human-ann-v0" and cal["recorded_episodes"] == 60
    assert m["demonstrator"] == cal["settings"] and cal["settings"]["delay_min"] == 2
    assert set(cal["data_statistics"]) == set(calibrate.STATISTICS) and cal["loss"] >= 0
    capsys.readouterr()
    assert run_cli("--like", "mixreplay/human-ann-v0", "--count", "200", *fit, *common) == 0
    assert "reusing the fit" in capsys.readouterr().out
    assert run_cli("--like", "mixreplay/human-ann-v0", "--human-min-hold", "2", *common) == 2
    assert "--human-min-hold: fitted by --like" in capsys.readouterr().err
