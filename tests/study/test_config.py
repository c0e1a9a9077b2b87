"""StudyConfig: presets, TOML and command-line values, refused before anything runs."""

import argparse

import pytest

from mixreplay.options import ConfigError
from mixreplay.study import cli as study_cli
from mixreplay.study.config import PRESETS, StudyConfig, load_study_config


def test_presets():
    paper = load_study_config("paper")
    assert paper.ratios == (0.0, 0.5, 1.0) and paper.seeds == 10 and len(paper.cells()) == 30
    default = load_study_config("default")
    assert default.ratios == (0.0, 0.25, 0.5, 0.75, 1.0) and default.seeds == 5
    assert default.episodes == 1000 and len(default.checkpoint_episodes()) == 10
    quick = load_study_config("quick")
    assert len(quick.ratios) == 2 and quick.seeds == 2 and quick.episodes < 1000
    assert set(PRESETS) == {"paper", "default", "quick", "mountaincar", "lunar", "pointmaze"}
    for name, task in (("mountaincar", "gymnax/MountainCarContinuous-v0"),
                       ("lunar", "LunarLanderContinuous-v3"), ("pointmaze", "PointMaze_UMaze-v3")):
        cfg = load_study_config(name)
        assert cfg.env == task and cfg.learner.twin_critics and cfg.learner.policy_delay == 2
        assert cfg.learner.box_target_noise == 0.2 and cfg.learner.logit_penalty == 0.0
        # ObstacleNav's presets name no task: their fingerprints are the paper's
        assert "env" not in load_study_config("paper").fingerprint()
    # the paper's protocol (openai/maddpg): one update per 100 env steps, learning from
    # batch x episode length in self-exploration, per-variable clip, sampled acting
    assert (paper.update_schedule, paper.update_every_steps, paper.learning_starts) == (
        "every_steps", 100, 1024 * 25)
    assert paper.learner.grad_clip_mode == "per_variable" and paper.eval_policy == "sampled"
    assert paper.checkpoint_every == paper.evaluation_interval() == 100
    assert default.update_schedule == "per_episode" and default.learner.grad_clip_mode == "global"
    per_seed = StudyConfig(seeds=3, first_seed=2, data_seeds="per-seed", data_seed=10)
    assert per_seed.data_seed_list() == [12, 13, 14]
    assert StudyConfig(seeds=3).data_seed_list() == [0]


def test_precedence_and_round_trip(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("seeds = 3\nratios = [0, 1]\n[learner]\nlr = 0.001\nhidden = [32, 32]\n")
    cfg = load_study_config("paper", f, {"seeds": 4})
    assert cfg.ratios == (0.0, 1.0) and cfg.seeds == 4
    assert cfg.learner.lr == 0.001 and cfg.learner.hidden == (32, 32)
    assert cfg.learner_config().batch_size == cfg.batch_size
    assert StudyConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize(
    "text, message",
    [
        ("ratio = [0, 1]\n", r"s\.toml: ratio: unknown key"),
        ("ratios = [0, 1.5]\n", r"s\.toml: ratios: 1\.5 is outside \[0, 1\]"),
        ("ratios = [-0.1]\n", r"ratios: -0\.1 is outside"),
        ("seeds = 0\n", r"s\.toml: seeds: must be at least 1"),
        ("episodes = 0\n", r"episodes: must be at least 1"),
        ("buffer_size = -5\n", r"buffer_size: must be at least 1"),
        ("seeds = 2.5\n", r"s\.toml: seeds: expected an integer"),
        ("seeds = \"two\"\n", r"seeds: expected an integer"),
        ("ratios = \"abc\"\n", r"ratios"),
        ("mode = \"offline\"\n", r"mode: 'offline' is not one of"),
        ("checkpoint_every = 300\n", r"checkpoint_every: 300 does not divide episodes=1000"),
        ("[learner]\nlr = -1.0\n", r"s\.toml: learner\.lr: invalid value"),
        ("[learner]\nwidth = 3\n", r"s\.toml: learner\.width: unknown key"),
        ("seeds = [\n", r"s\.toml: not valid TOML"),
        ("update_every_steps = 0\n", r"s\.toml: update_every_steps: must be at least 1"),
        ("update_schedule = \"often\"\n", r"update_schedule: 'often' is not one of"),
        ("learning_starts = 0\n", r"learning_starts: must be at least 1"),
        ("eval_every = 30\n", r"eval_every: 30 does not divide checkpoint_every=100"),
        ("eval_every = 0\n", r"eval_every: must be at least 1"),
        ("data_seeds = \"each\"\n", r"data_seeds: 'each' is not one of"),
        ("eval_policy = \"greedy\"\n", r"eval_policy: 'greedy' is not one of"),
        ("[learner]\ngrad_clip_mode = \"leaf\"\n", r"learner\.grad_clip_mode: 'leaf' is not one"),
    ],
)
def test_bad_toml_is_refused_naming_the_key(tmp_path, text, message):
    f = tmp_path / "s.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_study_config("default", f)


def _parse(argv):
    parser = argparse.ArgumentParser()
    study_cli.add_arguments(parser)
    return parser.parse_args(argv)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--ratios", "0,1.5"], "--ratios: 1.5 is outside [0, 1]"),
        (["--seeds", "0"], "--seeds: must be at least 1"),
        (["--eval-layouts", "0"], "--eval-layouts: must be at least 1"),
        (["--address", "127.0.0.1:6379"], "--address: only meaningful with backend = 'ray'"),
        (["--update-every-steps", "0"], "--update-every-steps: must be at least 1"),
        (["--eval-every", "7"], "--eval-every: 7 does not divide checkpoint_every=100"),
        (["--ratios", "0.50001,0.50002", "--seeds", "1"],
         "--ratios: 0.50001 and 0.50002 share the folder name p0.5000 (cells/p0.5000_s*, "
         "mixed/p0.5000.*: a ratio's folders name it to 4 decimals); give ratios that "
         "differ within 4 decimals"),
    ],
)
def test_bad_command_line_writes_nothing(tmp_path, capsys, argv, message):
    out = tmp_path / "run"
    assert study_cli.run(_parse([*argv, "--out", str(out)])) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_missing_config_file(tmp_path, capsys):
    out = tmp_path / "run"
    assert study_cli.run(_parse(["--config", str(tmp_path / "nope.toml"), "--out", str(out)])) == 2
    assert "config file not found" in capsys.readouterr().err
    assert not out.exists()


def test_ratios_that_name_the_same_folders_are_refused():
    from mixreplay.study.run_folder import cell_name, mixed_path

    with pytest.raises(ConfigError, match=r"^ratios: 0\.5 and 0\.50004 share the folder name "
                       r"p0\.5000 "):
        StudyConfig(ratios=(0.0, 0.5, 0.50004)).validate()
    with pytest.raises(ConfigError, match=r"^ratios: 0\.33333 and 0\.33334 share .* p0\.3333 "):
        StudyConfig(ratios=(0.33333, 1.0, 0.33334)).validate()
    # ratios apart within 4 decimals keep their folder names (run folders stay valid)
    StudyConfig(ratios=(0.0, 0.5, 0.5001, 0.25, 1.0)).validate()
    assert [cell_name(p, 3) for p in (0.0, 0.25, 0.5001, 1.0)] == [
        "p0.0000_s3", "p0.2500_s3", "p0.5001_s3", "p1.0000_s3"]
    assert mixed_path("run", 0.25).as_posix() == "run/mixed/p0.2500.safetensors"
