"""The scripted demonstrator: quality on 500 fixed layouts, keyboard actions, resuming."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

import numpy as np
import pytest

from mixreplay.demos import demos_cli
from mixreplay.demos.demonstrators.path_follower import DemoSettings, play_layouts, quality
from mixreplay.demos.keyboard import layout_seeds
from mixreplay.env.core import EnvParams
from mixreplay.options import ConfigError
from mixreplay.tasks.obstacle_nav.datasets import dataset_path, load_transitions

P = EnvParams()
BATCH = 500  # one compilation shared by every test here


@pytest.fixture(scope="module")
def episodes():
    return play_layouts(0, np.arange(500), DemoSettings(), P, batch=BATCH)


def test_quality_on_500_fixed_layouts(episodes):
    q = quality(episodes, P.max_steps)
    # Pinned to what the deterministic demonstrator does on these layouts (seed 0), so a
    # regression shows; the ratios allow a step or two of float drift across XLA versions.
    assert q["layouts"] == 500 and q["fitting"] == 412, q
    assert q["success_rate"] == 1.0, q  # every layout whose bound fits is solved
    assert q["success_all"] == pytest.approx(476 / 500), q
    # mean steps over mean oracle bound, on successes
    assert q["step_ratio"] == pytest.approx(1.2890, abs=2e-3), q
    assert q["mean_episode_ratio"] == pytest.approx(1.2544, abs=2e-3), q
    for e in episodes:  # never faster than the physical bound
        if e.info["success"]:
            assert e.info["steps"] >= e.info["min_steps"]


def test_actions_are_keyboard_vectors_and_episodes_are_whole(episodes):
    for e in episodes[:100]:
        a = e.actions
        assert set(np.unique(a)) <= {0.0, 1.0}
        assert not (a[:, 1] * a[:, 2]).any() and not (a[:, 3] * a[:, 4]).any()
        np.testing.assert_array_equal(a[:, 0], a[:, 1:].sum(1) == 0)  # no-op iff no key
        t = len(e.rewards)
        assert e.obs.shape == (t + 1, P.obs_dim) and 1 <= t <= P.max_steps
        assert e.terminations[-1] or e.truncations[-1]
        assert not (e.terminations[:-1] | e.truncations[:-1]).any()
        assert e.info["layout_seed"] == int(layout_seeds(0, e.info["layout_index"], 1)[0])


def test_same_layout_same_play_whatever_the_batch_and_seeds_differ(episodes):
    again = play_layouts(0, np.array([7, 3]), DemoSettings(), P, batch=BATCH)
    for e in again:
        ref = episodes[e.info["layout_index"]]
        np.testing.assert_array_equal(e.actions, ref.actions)
        np.testing.assert_array_equal(e.obs, ref.obs)
    other = play_layouts(1, np.array([7]), DemoSettings(), P, batch=BATCH)[0]
    assert other.info["layout_seed"] != episodes[7].info["layout_seed"]


def test_imperfections_change_the_play(episodes):
    # No slips and no delay: a different key sequence somewhere among these layouts.
    clean = play_layouts(0, np.arange(40), DemoSettings(reaction_delay=0, slip=0.0), P,
                         batch=BATCH)
    pairs = zip(clean, episodes[:40], strict=True)
    assert any(not np.array_equal(c.actions, e.actions) for c, e in pairs)
    with pytest.raises(ConfigError, match="slip"):
        DemoSettings(slip=1.5).validate()
    with pytest.raises(ConfigError, match="hold"):
        DemoSettings(hold=0).validate()


def run_cli(*argv: str) -> int:
    parser = argparse.ArgumentParser()
    demos_cli.add_arguments(parser)
    return demos_cli.run(parser.parse_args(list(argv)))


def test_cli_writes_a_scripted_dataset_and_resumes(tmp_path, capsys):
    common = ["--data-dir", str(tmp_path), "--batch", str(BATCH), "--workers", "0"]
    assert run_cli("--count", "300", *common) == 0
    tr, meta = load_transitions("mixreplay/scripted-v0", data_dir=tmp_path)
    assert meta["source"] == "scripted" and meta["operators"] == ["scripted"]
    assert meta["demonstrator_kind"] == "path"
    assert meta["demonstrator"] == {"reaction_delay": 1, "hold": 1, "slip": 0.01,
                                    "lookahead": 0.2, "deadband": 0.2}
    assert 300 <= tr.size < 300 + P.max_steps  # whole episodes up to the count
    first = meta["total_episodes"]
    assert run_cli("--count", "600", *common) == 0  # resume: continue the layout sequence
    tr2, meta2 = load_transitions("mixreplay/scripted-v0", data_dir=tmp_path)
    np.testing.assert_array_equal(tr2.obs[: tr.size], tr.obs)
    assert [e["layout_index"] for e in meta2["episodes"]] == list(range(meta2["total_episodes"]))
    assert meta2["total_episodes"] > first and tr2.size >= 600
    capsys.readouterr()
    # Other settings on the same dataset are refused and nothing is touched.
    assert run_cli("--count", "900", "--slip", "0.2", *common) == 2
    assert "demonstrator" in capsys.readouterr().err
    assert run_cli("--count", "900", "--slip", "7", *common) == 2
    assert "--slip" in capsys.readouterr().err
    assert run_cli("--count", "0", *common) == 2
    after = load_transitions("mixreplay/scripted-v0", data_dir=tmp_path)[1]
    assert after["total_steps"] == tr2.size


@pytest.mark.parametrize("value", ["inf", "nan", "-0.1"])
def test_deadband_must_be_finite_and_not_negative(tmp_path, capsys, value):
    """An infinite deadband never presses a key so it is refused."""
    assert run_cli("--count", "10", "--deadband", value, "--data-dir", str(tmp_path)) == 2
    err = capsys.readouterr().err
    assert "--deadband" in err and "finite" in err
    assert not any(tmp_path.iterdir())
    with pytest.raises(ConfigError, match="lookahead"):
        DemoSettings(lookahead=float("inf")).validate()


def test_data_dir_that_is_a_file_or_too_small_a_disk_is_refused_first(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("keep me")
    assert run_cli("--count", "10", "--data-dir", str(blocker)) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: --data-dir: {blocker}: exists and is not a directory"
    assert blocker.read_text() == "keep me"
    # 10**15 transitions need far more disk than any machine has: refused before work.
    assert run_cli("--count", str(10**15), "--data-dir", str(tmp_path / "d")) == 2
    err = capsys.readouterr().err
    assert "--count" in err and "GB of disk" in err and "transitions fit" in err
    assert not (tmp_path / "d").exists()
    # 10**11 layouts played at once cannot fit in memory: refused before numpy allocates.
    assert run_cli("--count", "10", "--batch", str(10**11), "--data-dir", str(tmp_path / "d")) == 2
    err = capsys.readouterr().err
    assert "--batch" in err and "GB of memory" in err
    assert not (tmp_path / "d").exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_data_dir_is_refused_first(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        assert run_cli("--count", "10", "--data-dir", str(ro)) == 2
    finally:
        ro.chmod(0o755)
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: --data-dir: {ro}: Permission denied") and "\n" not in err


def test_file_size_limit_keeps_the_data_and_names_the_file(tmp_path):
    """`ulimit -f 4` during `demos`: one line naming the file, exit 1, data intact."""
    common = ["--data-dir", str(tmp_path), "--batch", str(BATCH), "--workers", "0"]
    assert run_cli("--count", "100", *common) == 0
    before, meta = load_transitions("mixreplay/scripted-v0", data_dir=tmp_path)

    proc = subprocess.run(  # the shell's ulimit: no fork of this (threaded) process
        ["bash", "-c", 'ulimit -f 4 && exec "$@"', "demos", sys.executable, "-m",
         "mixreplay.cli", "demos", "--count", "3000", *common],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 1, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert "Traceback" not in proc.stderr
    assert last.startswith(f"error: {dataset_path('mixreplay/scripted-v0', tmp_path)}")
    assert "File too large" in last
    after, meta2 = load_transitions("mixreplay/scripted-v0", data_dir=tmp_path)
    assert meta2["total_steps"] >= meta["total_steps"]
    np.testing.assert_array_equal(after.obs[: before.size], before.obs)
