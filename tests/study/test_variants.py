"""Study variants (axes besides p): TOML [[variant]] tables and --variants, and every
refusal before anything runs, naming the variant and the field."""

import argparse

import pytest

from mixreplay.options import ConfigError
from mixreplay.study import cli as study_cli
from mixreplay.study.config import AXIS_DEFAULTS, StudyConfig, load_study_config
from mixreplay.study.variants import AXES, build_variants, load_study, variant_fields


def _toml(tmp_path, text):
    f = tmp_path / "v.toml"
    f.write_text(text)
    return f


def test_preset_axes_expand_to_their_variants():
    base = load_study_config("default")
    quality = build_variants(base, selection="quality")
    assert [v.name for v in quality] == ["expert", "path", "human-like", "noisy", "random-keys"]
    assert [v.cfg.demonstrator for v in quality] == [v.name for v in quality]
    assert all(v.cfg.ratios == base.ratios and v.cfg.seeds == base.seeds for v in quality)
    align = build_variants(base, selection="alignment")
    assert [v.cfg.alignment for v in align] == ["as-recorded", "nearest-key", "canonical"]
    budget = build_variants(base, selection="budget")
    assert [v.cfg.demo_budget for v in budget] == [1_000, 10_000, 100_000]
    assert set(AXES) == {"quality", "alignment", "budget", "mixing"}
    # no selection, no TOML: a study without variants
    assert build_variants(base) == []


def test_union_of_axes_runs_equal_settings_once():
    base = load_study_config("default")
    vs = build_variants(base, selection="quality,alignment")
    names = [v.name for v in vs]
    assert names == ["expert", "path", "human-like", "noisy", "random-keys", "as-recorded",
                     "nearest-key", "canonical"]
    same = {v.name: v.same_as for v in vs}
    # path and as-recorded are both the study's own settings: the second reuses the first
    assert same["as-recorded"] == "path"
    assert all(same[n] is None for n in names if n != "as-recorded")


def test_combined_variants_and_toml_tables(tmp_path):
    f = _toml(tmp_path, """
seeds = 3
[[variant]]
name = "expert-canonical"
use = ["expert", "canonical"]

[[variant]]
name = "lowlr"
demonstrator = "noisy"
[variant.learner]
lr = 0.001
""")
    cfg, vs = load_study("default", f)
    assert cfg.seeds == 3 and [v.name for v in vs] == ["expert-canonical", "lowlr"]
    ec, low = vs
    assert (ec.cfg.demonstrator, ec.cfg.alignment) == ("expert", "canonical")
    assert ec.axes == ("quality", "alignment") and ec.cfg.seeds == 3
    assert low.cfg.demonstrator == "noisy" and low.cfg.learner.lr == 0.001
    assert low.cfg.learner.hidden == cfg.learner.hidden and cfg.learner.lr != 0.001
    # --variants picks among the TOML's variants and the presets, and combines with '+'
    _, picked = load_study("default", f, None, "lowlr,path+budget-10k")
    assert [v.name for v in picked] == ["lowlr", "path+budget-10k"]
    assert picked[1].cfg.demo_budget == 10_000 and picked[1].cfg.demonstrator == "path"


@pytest.mark.parametrize("selection, message", [
    ("quallity", r"--variants: 'quallity' is not an axis or a variant \(allowed: axes quality,"
                 r" alignment, budget, mixing; variants expert, path"),
    ("expert+noisy", r"variant 'expert\+noisy': demonstrator: set by both 'expert' and "
                     r"'noisy' \(conflicting axes"),
    ("quality,path", r"variant 'path' is chosen twice"),
    ("expert+expert", r"names a variant twice"),
    ("path,,canonical", r"empty item"),
    ("", r"give at least one axis or variant"),
])
def test_bad_selections_are_refused(selection, message):
    with pytest.raises(ConfigError, match=message):
        build_variants(load_study_config("default"), selection=selection)


@pytest.mark.parametrize("text, message", [
    ('[[variant]]\nname = "a"\nratios = [0.0, 1.0]\n',
     r"variant 'a': ratios: cannot be set per variant \(the variants share the \(p, seed\) "
     r"grid.*a variant may set: .*demonstrator"),
    ('[[variant]]\nname = "a"\nseeds = 3\n', r"variant 'a': seeds: cannot be set per variant"),
    ('[[variant]]\nname = "a"\nepisodes = 100\n', r"variant 'a': episodes: cannot be set"),
    ('[[variant]]\nname = "a"\nexploration_transitions = 10\n',
     r"exploration_transitions: cannot be set per variant \(the self-exploration dataset"),
    ('[[variant]]\nname = "a"\nworkers = 2\n', r"variant 'a': workers: cannot be set"),
    ('[[variant]]\nname = "a"\ndemonstartor = "expert"\n',
     r"variant 'a': demonstartor: unknown field \(a variant may set: "),
    ('[[variant]]\nname = "a"\ndemonstrator = "wizard"\n',
     r"variant 'a': demonstrator: 'wizard' is not one of \['path', 'expert', 'noisy', "
     r"'human-like', 'random-keys', 'heuristic', 'waypoint', 'energy'\]"),
    ('[[variant]]\nname = "a"\nalignment = "nearest"\n',
     r"variant 'a': alignment: 'nearest' is not one of \['as-recorded', 'nearest-key', "
     r"'canonical'\]"),
    ('[[variant]]\nname = "a"\ndemo_budget = 0\n', r"variant 'a': demo_budget: must be at least 1"),
    ('[[variant]]\nname = "a"\ndemo_budget = 200000\n',
     r"variant 'a': demo_budget: 200000 is more than the demo_transitions=100000"),
    ('[[variant]]\nname = "a"\n[variant.learner]\nlr = -1.0\n', r"variant 'a': learner\.lr"),
    ('[[variant]]\nname = "a"\ndemonstrator = "expert"\n[[variant]]\nname = "a"\n'
     'alignment = "canonical"\n', r"variant 'a': name: declared twice"),
    ('[[variant]]\nname = "a"\nuse = ["expert"]\ndemonstrator = "noisy"\n',
     r"variant 'a': demonstrator: set by both 'expert' \(axis quality\) and the variant's own"),
    ('[[variant]]\nname = "a"\nuse = ["expert", "human-like"]\n',
     r"demonstrator: set by both 'expert' \(axis quality\) and 'human-like' \(axis quality\)"),
    ('[[variant]]\nname = "a"\nuse = ["wizard"]\n', r"variant 'a': use: 'wizard' is not a preset"),
    ('[[variant]]\nname = "a"\n', r"variant 'a': overrides nothing"),
    ('[[variant]]\ndemonstrator = "expert"\n', r"variant 1: name: None is not a valid"),
    ('[[variant]]\nname = "../x"\ndemonstrator = "expert"\n', r"name: '\.\./x' is not a valid"),
    ('[[variant]]\nname = "quality"\ndemonstrator = "expert"\n', r"'quality' is an axis name"),
    ('variant = 3\n', r"variant: expected \[\[variant\]\] tables"),
])
def test_bad_variant_tables_are_refused_naming_variant_and_field(tmp_path, text, message):
    f = _toml(tmp_path, text)
    with pytest.raises(ConfigError, match=message) as e:
        load_study("default", f)
    assert str(f) in str(e.value) or "variant '" in str(e.value)


def test_demos_and_demonstrator_are_exclusive():
    with pytest.raises(ConfigError, match=r"variant 'expert': demonstrator: 'expert' is not used "
                                          r"when demos names a dataset"):
        build_variants(load_study_config("default", overrides={"demos": "x/human-v0"}),
                       selection="expert")


def test_axis_fields_at_their_defaults_leave_fingerprints_as_before():
    """The results of a study without variants do not change: its cells' fingerprints
    (result.json) hold the keys they held before the axes existed."""
    cfg = StudyConfig()
    assert not set(AXIS_DEFAULTS) & set(cfg.fingerprint())
    assert {"demonstrator": "expert"}.items() <= StudyConfig(demonstrator="expert"
                                                             ).fingerprint().items()
    assert StudyConfig(demo_budget=10).fingerprint()["demo_budget"] == 10
    assert StudyConfig(alignment="canonical").fingerprint()["alignment"] == "canonical"
    assert set(variant_fields()) >= set(AXIS_DEFAULTS)
    # TOML files with [[variant]] tables still load as plain configs
    assert load_study_config("default") == StudyConfig()


def _parse(argv):
    parser = argparse.ArgumentParser()
    study_cli.add_arguments(parser)
    return parser.parse_args(argv)


@pytest.mark.parametrize("argv, message", [
    (["--variants", "qualty"], "--variants: 'qualty' is not an axis or a variant"),
    (["--variants", "expert+noisy"], "demonstrator: set by both 'expert' and 'noisy'"),
    (["--demonstrator", "wizard"], "invalid choice: 'wizard'"),
    (["--demo-budget", "0"], "--demo-budget: must be at least 1"),
])
def test_bad_variants_on_the_command_line_write_nothing(tmp_path, capsys, argv, message):
    out = tmp_path / "run"
    if argv[0] == "--demonstrator":
        with pytest.raises(SystemExit):
            _parse([*argv, "--out", str(out)])
    else:
        assert study_cli.run(_parse([*argv, "--out", str(out)])) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_help_lists_the_axes():
    parser = argparse.ArgumentParser()
    study_cli.add_arguments(parser)
    text = parser.format_help()  # field docstrings are argparse help: no stray '%'
    for word in ("--variants", "budget-10k", "--demonstrator", "--demo-budget", "--alignment",
                 "nearest-key"):
        assert word in text


def test_a_budget_above_a_given_dataset_is_refused_before_any_stage(tmp_path, capsys):
    import numpy as np

    from mixreplay.cli import main
    from mixreplay.data.transition import SOURCE_DEMO, Transition
    from mixreplay.env.core import EnvParams
    from mixreplay.tasks.obstacle_nav.datasets import write_transitions

    n, rng = 30, np.random.default_rng(0)
    obs = rng.normal(size=(n, EnvParams().obs_dim)).astype(np.float32)
    write_transitions("test/demos-v0", Transition(
        obs, rng.dirichlet(np.ones(5), n).astype(np.float32), np.zeros(n, np.float32), obs,
        np.zeros(n, bool), np.arange(n) % 10 == 9, np.full(n, SOURCE_DEMO, np.int8)),
        source="scripted", data_dir=tmp_path / "data")
    out = tmp_path / "run"
    assert main(["study", "--preset", "quick", "--demos", "test/demos-v0", "--data-dir",
                 str(tmp_path / "data"), "--demo-budget", "31", "--out", str(out)]) == 1
    assert "--demo-budget 31: --demos 'test/demos-v0' holds 30 transitions" in \
        capsys.readouterr().err
    assert not (out / "study.json").exists() and not (out / "stages").exists()
