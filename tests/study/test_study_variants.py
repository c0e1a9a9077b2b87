"""A tiny study with two variants end to end through the CLI: the run folder's layout,
what the variants share, identical cells run once, resume, the report; and the same
settings without variants give today's results."""

import json
from pathlib import Path

import pytest
from _tiny import THREE_RATIOS, shared_run

from mixreplay.cli import main
from mixreplay.study.config import load_study_config

TINY = THREE_RATIOS + """
[[variant]]
name = "path"
demonstrator = "path"

[[variant]]
name = "random-keys"
demonstrator = "random-keys"
"""


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("variants")
    toml = base / "tiny.toml"
    toml.write_text(TINY)
    argv = ["study", "--preset", "quick", "--config", str(toml), "--out", str(base / "run")]
    assert main(argv) == 0
    return base, argv


def _toml(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _results(folder: Path) -> dict[str, str]:
    return {p.parent.name: p.read_text() for p in sorted((folder / "cells").glob("*/result.json"))}


def test_variant_run_folder_layout_and_sharing(runs):
    base, _ = runs
    run = base / "run"
    study = json.loads((run / "study.json").read_text())
    assert [v["name"] for v in study["variants"]] == ["path", "random-keys"]
    # shared at the top: one self-exploration, one set of layouts, one dataset per
    # demonstrator, one folder of mixed buffers per set of mixing inputs
    assert sorted(p.name for p in (run / "stages").glob("*.json")) == [
        "demos-random-keys.json", "demos.json", "eval_layouts.json",
        "eval_layouts_certificates.json", "exploration.json"]
    assert sorted(p.name for p in (run / "datasets" / "mixreplay").iterdir()) == [
        "study-exploration-s0-v0", "study-random-keys-s0-v0", "study-scripted-s0-v0"]
    mixed = sorted((run / "mixed").iterdir())
    assert len(mixed) == 2 and all(len(list(m.glob("*.safetensors"))) == 3 for m in mixed)
    assert not (run / "cells").exists()
    explo = json.loads((run / "stages" / "exploration.json").read_text())
    for name, demos in (("path", "demos"), ("random-keys", "demos-random-keys")):
        v = run / "variants" / name
        cfg = json.loads((v / "study.json").read_text())
        assert cfg["config"]["demonstrator"] == name and cfg["variant"]["name"] == name
        rec = json.loads((v / "stages" / "demos.json").read_text())
        assert rec["shared_record"] == demos and 0 <= rec["quality"]["success_rate"] <= 100
        assert json.loads((v / "stages" / "exploration.json").read_text())["digest"] == \
            explo["digest"]
        cells = sorted(c.name for c in (v / "cells").iterdir())
        assert cells == ["p0.0000_s0", "p0.0000_s1", "p0.5000_s0", "p0.5000_s1",
                         "p1.0000_s0", "p1.0000_s1"]
    path_q = json.loads((run / "stages" / "demos.json").read_text())["quality"]
    rand_q = json.loads((run / "stages" / "demos-random-keys.json").read_text())["quality"]
    assert path_q["success_rate"] > rand_q["success_rate"]


def test_identical_cells_run_once(runs):
    run = runs[0] / "run"
    path, rand = (_results(run / "variants" / n) for n in ("path", "random-keys"))
    for cell in path:
        a, b = json.loads(path[cell]), json.loads(rand[cell])
        if cell.startswith("p0.0000"):
            # p=0 draws no demonstration: the same buffer under every demonstrator, so
            # the cell was trained once (in the first variant) and copied
            assert b["same_cell_as"] == f"../../../path/cells/{cell}"
            assert a["evaluation"] == b["evaluation"]
            assert a["fingerprint"] != b["fingerprint"]  # each names its own datasets
        else:
            assert "same_cell_as" not in b
            assert a["evaluation"][-1]["checkpoint_sha256"] != \
                b["evaluation"][-1]["checkpoint_sha256"]


def test_rerun_reuses_and_report_covers_variants(runs, capsys):
    base, argv = runs
    run = base / "run"
    before = {p: p.stat().st_mtime_ns for p in run.rglob("result.json")}
    assert main([*argv, "--no-report"]) == 0
    assert before == {p: p.stat().st_mtime_ns for p in run.rglob("result.json")}
    text = (run / "report" / "report.md").read_text()
    assert "# Study with variants" in text
    assert "demonstration quality drives the speed-up of p=1" in text
    assert "action mismatch explains the mixed-ratio dip" in text
    claims = json.loads((run / "report" / "claims_variants.json").read_text())
    cross = {c["claim"]: c for c in claims["cross_variant"]}
    assert cross["demonstration quality drives the speed-up of p=1"]["numbers"]["best"] == "path"
    assert cross["action mismatch explains the mixed-ratio dip"]["verdict"] == "not testable"
    for name in ("path", "random-keys"):
        assert (run / "variants" / name / "report" / "success.png").stat().st_size > 0
    # a changed variant is refused before anything runs, naming it
    toml = Path(argv[argv.index("--config") + 1])
    toml.write_text(TINY.replace('demonstrator = "random-keys"',
                                 'demonstrator = "random-keys"\nalignment = "canonical"'))
    try:
        assert main([*argv, "--no-report"]) == 1
    finally:
        toml.write_text(TINY)
    assert before == {p: p.stat().st_mtime_ns for p in run.rglob("result.json")}
    # ... and so is the folder run without its variants
    bare = toml.with_name("bare.toml")
    bare.write_text(TINY.split("[[variant]]")[0])
    assert main(["study", "--preset", "quick", "--config", str(bare), "--out", str(run),
                 "--no-report"]) == 1
    assert "holds a study with variants" in capsys.readouterr().err
    assert not (run / "cells").exists()


def test_without_variants_the_results_are_unchanged(runs, tmp_path_factory, capsys):
    """The `path` variant is the study's own settings: a study without variants gives
    its cells' result.json byte for byte (the plain run folder keeps today's layout)."""
    base, _ = runs
    assert load_study_config("quick", base / "tiny.toml") == load_study_config(
        "quick", _toml(base / "plain.toml", THREE_RATIOS))  # the study's own settings
    # the plain study, made once per pytest run (test_docs_page.py reads it too)
    plain = shared_run(tmp_path_factory, THREE_RATIOS)
    assert sorted(p.name for p in plain.iterdir()) == [
        ".lock", "cells", "datasets", "mixed", "report", "stages", "study.json", "timing.json",
        "work"]
    assert sorted(p.name for p in (plain / "mixed").iterdir()) == [
        "p0.0000.json", "p0.0000.safetensors", "p0.5000.json", "p0.5000.safetensors",
        "p1.0000.json", "p1.0000.safetensors"]
    ours = _results(plain)
    theirs = _results(base / "run" / "variants" / "path")
    assert ours.keys() == theirs.keys()
    for cell in ours:
        assert ours[cell] == theirs[cell].replace(str(base / "run" / "variants" / "path"),
                                                  str(plain)), cell
    fp = json.loads(next(iter(ours.values())))["fingerprint"]
    assert not {"demonstrator", "demo_budget", "alignment"} & set(fp)
    # a plain run folder is not turned into one with variants
    assert main(["study", "--preset", "quick", "--config", str(base / "tiny.toml"),
                 "--out", str(plain), "--no-report"]) == 1
    assert "holds a study without variants" in capsys.readouterr().err
    assert not (plain / "variants").exists()
