"""The paper's four claims across studies: `mixreplay report RUN... --overview PAGE.md`.

One table, a column per run folder (its task, headline policy, ratios and seeds) and a
row per claim of the paper, each cell the verdict that run's own report states
(`report/claims.json` of its headline policy, written by `write_report` first), so the
page shows whether the paper's finding travels from ObstacleNav to the other tasks
without a number typed by hand.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mixreplay.fileio import atomic_write_bytes, read_json
from mixreplay.study.report.loading import POLICIES, ReportError
from mixreplay.study.report.writing import write_report
from mixreplay.study.run_folder import STUDY_FILE

PAPER_CLAIMS = ("p=0 and p=1 reach similar success", "p=1 converges faster",
                "p=1 takes fewer steps", "p=0.5 is the most volatile and the worst")
"""The paper's four claims, as the reports name them."""


def _column(run_dir: Path) -> tuple[str, dict[str, str], dict[str, Any]]:
    """(column heading, claim -> verdict, the study's config) of one run folder."""
    write_report(run_dir)
    config = read_json(run_dir / STUDY_FILE, "study config", error=ReportError)["config"]
    policy = config.get("eval_policy", "deterministic")
    claims = read_json(run_dir / "report" / f"claims{POLICIES[policy]}.json", "claims",
                       error=ReportError)
    verdicts = {c["claim"]: c["verdict"] for c in claims}
    return run_dir.name, verdicts, config


def overview_page(run_dirs: list[str | Path], title: str = "The paper's claims on each task"
                  ) -> str:
    """The overview page's Markdown (each run's report is written first)."""
    columns = [_column(Path(r)) for r in run_dirs]
    lines = [f"# {title}", "",
             "Each column is one run folder's own report (its headline policy), made by "
             "`mixreplay report`; the pages of the runs hold the numbers and tests behind "
             "every verdict.", "",
             "| run | task | headline policy | ratios p | seeds |", "|---|---|---|---|---|"]
    for name, _, cfg in columns:
        lines.append(f"| {name} | {cfg.get('env', 'ObstacleNav-v0')} | "
                     f"{cfg.get('eval_policy', 'deterministic')} | "
                     f"{', '.join(f'{p:g}' for p in cfg['ratios'])} | {cfg['seeds']} |")
    lines += ["", "| claim | " + " | ".join(name for name, _, _ in columns) + " |",
              "|---|" + "---|" * len(columns)]
    for claim in PAPER_CLAIMS:
        cells = [verdicts.get(claim, "not reported") for _, verdicts, _ in columns]
        lines.append(f"| {claim} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_overview(run_dirs: list[str | Path], page: str | Path, title: str | None = None
                   ) -> Path:
    """Write the overview page (atomically); returns its path."""
    page = Path(page)
    text = overview_page(run_dirs, **({"title": title} if title else {}))
    page.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(page, text.encode())
    return page
