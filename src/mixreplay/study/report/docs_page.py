"""A run folder's report as a documentation page: `mixreplay report RUN --docs PAGE.md`.

The page is the report itself (`write_report` runs first), so every table, verdict and
figure on it is what `mixreplay report` computes from the run folder; nothing on it is
typed by hand, and rerunning the command after the code changes brings the page up to
date. What changes on the way:

- a header names the page and what made its results: the run folder's provenance (git
  commit, package version, source digest, library versions, CPU) and the command that
  wrote the page;
- the report's headings move one level down, under the page's title;
- figures are copied into a folder beside the page (`PAGE_STEM/`), and the page links
  the copies; a link to another file of the run folder becomes plain text naming it
  (the documentation does not hold the run folder);
- the run folder's path is written as its name (the page must not carry a machine's
  paths).
"""

from __future__ import annotations

import re
from pathlib import Path

from mixreplay.fileio import atomic_write_bytes, read_json
from mixreplay.study.report.loading import ReportError
from mixreplay.study.report.writing import write_report
from mixreplay.study.run_folder import STUDY_FILE

_LINK = re.compile(r"(!?)\[([^\]\n]*)\]\(([^)\s]+)\)")
"""A Markdown image or link: (bang, text, target)."""

_HEADING = re.compile(r"^(#{1,5}) ", re.MULTILINE)


def made_by_lines(run_dir: Path) -> list[str]:
    """What made the run folder's results, from its study.json provenance."""
    study = read_json(run_dir / STUDY_FILE, "study config", error=ReportError)
    prov = study.get("provenance") if isinstance(study, dict) else None
    if not prov:
        return ["- made by: not recorded (the run folder was made by an older mixreplay)"]
    commit = prov.get("commit") or "not recorded"
    versions = ", ".join(f"{k} {v}" for k, v in prov.get("versions", {}).items())
    machine = prov.get("machine", {})
    return [f"- commit: `{commit}`",
            f"- mixreplay {prov.get('package_version')}, source digest "
            f"`{str(prov.get('source_digest'))[:12]}`",
            f"- libraries: {versions}",
            f"- CPU: {machine.get('cpu_model')}, {machine.get('cpu_count')} cores"]


def _asset_name(source: Path, run_dir: Path) -> str:
    """A flat file name for a copied figure: its path in the run folder, '/' -> '-',
    without the `report` folders (`variants/expert/report/success.png` ->
    `variants-expert-success.png`)."""
    parts = [p for p in source.relative_to(run_dir).parts if p != "report"]
    return "-".join(parts)


def _relink(body: str, report_dir: Path, run_dir: Path, assets: Path
            ) -> tuple[str, dict[str, Path]]:
    """The report's links rewritten for the page, and {asset name: source file}."""
    copies: dict[str, Path] = {}

    def one(m: re.Match[str]) -> str:
        bang, text, target = m.groups()
        if "://" in target or target.startswith("#"):
            return m.group(0)
        source = (report_dir / target).resolve()
        try:
            inside = source.relative_to(run_dir)
        except ValueError:
            inside = Path(target)
        if source.is_file() and source.suffix.lower() in (".png", ".svg"):
            name = _asset_name(source, run_dir)
            copies[name] = source
            return f"{bang}[{text}]({assets.name}/{name})"
        where = f"`{inside.as_posix()}` in the run folder"
        return where if text in (target, inside.as_posix()) else f"{text} ({where})"

    return _LINK.sub(one, body), copies


def write_docs_page(run_dir: str | Path, page: str | Path, *, title: str | None = None,
                    command: str | None = None) -> Path:
    """Write the run folder's report (report/report.md, as `mixreplay report` does), then
    PAGE (a MyST Markdown page) and its figures in PAGE's stem folder; returns PAGE."""
    run_dir = Path(run_dir).resolve()
    page = Path(page)
    if page.suffix != ".md":
        raise ReportError(f"--docs {page}: the page must be a Markdown file (*.md)")
    report_md = write_report(run_dir)
    assets = page.parent / page.stem
    body = report_md.read_text()
    body = body.replace(f"`{run_dir}`", f"`{run_dir.name}`")
    body, copies = _relink(body, report_md.parent, run_dir, assets)
    body = _HEADING.sub(lambda m: "#" + m.group(1) + " ", body)

    assets.mkdir(parents=True, exist_ok=True)
    for stale in assets.iterdir():
        if stale.is_file() and stale.name not in copies:
            stale.unlink()
    for name, source in sorted(copies.items()):
        atomic_write_bytes(assets / name, source.read_bytes())

    title = title or f"Results: {run_dir.name}"
    command = command or f"mixreplay report {run_dir.name} --docs {page.name}"
    lines = [f"# {title}", "",
             "Written from the run folder by `mixreplay report`; every number and figure "
             "below is computed from its saved results. Made by:", "",
             *made_by_lines(run_dir), "",
             f"Regenerate with `{command}`.", "", body.rstrip(), ""]
    atomic_write_bytes(page, "\n".join(lines).encode())
    return page
