"""`mixreplay report RUN --docs PAGE.md`: the results page of a tiny study holds exactly
what `mixreplay report` computes (tables, verdicts, figures) and names what made it."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest
from _tiny import THREE_RATIOS, shared_run

from mixreplay.cli import main
from mixreplay.study.provenance import git_commit
from mixreplay.study.report import (
    POLICIES,
    check_claims,
    collect,
    markdown_table,
    policy_view,
    summary_table,
)
from mixreplay.study.report.tables import _claim_rows
from mixreplay.study.report.variant_claims import _cross_variant_claims_here

NUMBER = re.compile(r"(?<![\w.])-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    """A tiny study (p in {0, 0.5, 1}, 2 seeds) with its report; shared, read only."""
    return shared_run(tmp_path_factory, THREE_RATIOS)


def _body(page_text: str) -> str:
    """The page below its header: from the report's own title (one level down) on."""
    return page_text[page_text.index("\n## "):]


def test_results_page_equals_what_the_report_computes(tiny_run, tmp_path, capsys):
    run = tmp_path / "tiny"
    shutil.copytree(tiny_run, run)
    page = tmp_path / "docs" / "results" / "tiny.md"
    assert main(["report", str(run), "--docs", str(page), "--title", "Results: tiny"]) == 0
    assert f"documentation page: {page}" in capsys.readouterr().out
    text = page.read_text()
    report_md = (run / "report" / "report.md").read_text()

    # Every table row and claim verdict is the one the report's functions compute.
    data = collect(run)
    for policy in data["policies"]:
        view = policy_view(data, policy)
        for line in markdown_table(summary_table(view)).splitlines():
            assert line in text.splitlines(), line
        claims = check_claims(view) + _cross_variant_claims_here(run)
        for line in _claim_rows(claims):
            assert line in text.splitlines(), line
        verdicts = json.loads((run / "report" / f"claims{POLICIES[policy]}.json").read_text())
        assert [c["verdict"] for c in verdicts] == [c.verdict for c in claims]

    # Every number on the page below its header is report.md's, in the same order.
    page_numbers = NUMBER.findall(_body(text))
    report_numbers = NUMBER.findall(report_md.replace(str(run.resolve()), "tiny"))
    assert page_numbers == report_numbers and len(page_numbers) > 50

    # Headings one level down under the page's title; the run folder by name only.
    assert text.startswith("# Results: tiny\n")
    assert "\n### Headline: deterministic policy" in text and "\n## Demonstration" in text
    assert str(tmp_path) not in text and "Run folder `tiny`" in text
    assert ("Regenerate with `mixreplay report tiny --docs tiny.md --title 'Results: tiny'`."
            in text)

    # The figures: copies of the report's, beside the page, and linked from it.
    linked = re.findall(r"!\[[^\]]*\]\(tiny/([^)]+)\)", text)
    in_report = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report_md)
    assert linked and len(linked) == len(in_report)
    assert sorted(set(linked)) == sorted(p.name for p in (page.parent / "tiny").iterdir())
    for name, source in zip(linked, in_report, strict=True):
        assert ((page.parent / "tiny" / name).read_bytes()
                == (run / "report" / source).read_bytes()), (name, source)

    # What made the results: the run folder's provenance, the commit included.
    prov = json.loads((run / "study.json").read_text())["provenance"]
    assert prov["commit"] == git_commit()
    assert f"- commit: `{prov['commit'] or 'not recorded'}`" in text
    assert f"source digest `{prov['source_digest'][:12]}`" in text
    assert f"jax {prov['versions']['jax']}" in text
    assert f"- CPU: {prov['machine']['cpu_model']}, {prov['machine']['cpu_count']} cores" in text


def test_results_page_rewritten_drops_stale_figures(tiny_run, tmp_path):
    run = tmp_path / "runs" / "tiny"  # a copy: the report is written into the run folder
    shutil.copytree(tiny_run, run)
    page = tmp_path / "tiny.md"
    (tmp_path / "tiny").mkdir()
    (tmp_path / "tiny" / "old.png").write_bytes(b"stale")
    assert main(["report", str(run), "--docs", str(page)]) == 0
    assert not (tmp_path / "tiny" / "old.png").exists()
    assert page.read_text().startswith(f"# Results: {run.name}\n")


def test_results_page_refusals(tiny_run, tmp_path, capsys):
    assert main(["report", str(tiny_run), "--docs", str(tmp_path / "page.txt")]) == 1
    assert "--docs" in capsys.readouterr().err and not (tmp_path / "page.txt").exists()
    assert main(["report", str(tiny_run), "--title", "x"]) == 1
    assert "--title needs --docs" in capsys.readouterr().err
