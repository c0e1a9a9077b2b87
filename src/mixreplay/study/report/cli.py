"""`mixreplay report RUN_DIR`: figures, tables and the paper's claims, from saved results only.

`write_report(run_dir)` reads `study.json`, `stages/*.json` and every finished cell's
`result.json` (format: `study.run_folder`) and writes into `run_dir/report/`:

Every evaluation is made with two acting policies (`study.evaluate`): 'deterministic'
(softmax of the logits) and 'sampled' (the Gumbel-softmax sample, openai/maddpg's only
acting function, hence what the paper's figures show). Everything below is made for
each: unsuffixed files are the deterministic policy's, `_sampled` files the sampled
one's; the config's `eval_policy` names the headline one (first in report.md).

- `success.png`, `steps.png`, `success_solvable.png`, `steps_over_min.png`: the metric
  against training episodes, one line per p (mean over seeds), with a 95% bootstrap
  confidence band over seeds (scipy.stats.bootstrap, percentile method, seeds as the
  resampled unit; no band with one seed).
- `table.csv`, `table.md`: per p, the final value (mean over the last FINAL_WINDOW
  checkpoints of each seed, then over seeds) and the area under the curve (trapezoid
  over checkpoints divided by the episode span, i.e. the curve's mean height), each
  with its 95% bootstrap interval over seeds.
- `claims.json` (`claims_sampled.json`): the paper's four claims, each with its test,
  numbers and verdict.
- `report.md`: all of it, figures embedded.
"""

from __future__ import annotations

import shlex
from pathlib import Path
from typing import Any

from mixreplay.study.report.claims import CLAIM_TESTS
from mixreplay.study.report.docs_page import write_docs_page
from mixreplay.study.report.loading import ReportError
from mixreplay.study.report.writing import write_report

__doc__ = f"{__doc__ or ''}\n{CLAIM_TESTS}"  # the help: the outputs above, then the claims


def add_arguments(parser: Any) -> None:
    """Options of `mixreplay report`."""
    parser.add_argument("run_dir", metavar="RUN_DIR", nargs="+",
                        help="A study's run folder (several with --overview)")
    parser.add_argument("--docs", metavar="PAGE.md", default=None,
                        help="Also write the report as a documentation page (MyST Markdown), "
                             "its figures in the folder beside it named after the page, e.g. "
                             "--docs docs/results/paper.md (figures in docs/results/paper/)")
    parser.add_argument("--title", default=None,
                        help="The page's title with --docs or --overview (default: 'Results: "
                             "RUN_DIR's name', 'The paper's claims on each task')")
    parser.add_argument("--overview", metavar="PAGE.md", default=None,
                        help="Write one page with the verdicts of the paper's four claims in "
                             "every RUN_DIR given (their reports are written first), e.g. "
                             "--overview docs/results/claims.md runs/paper runs/lunar")


def _command(args: Any) -> str:
    """The command that wrote a page, as the page states it: relative paths as given,
    an absolute one by its last part only (a page carries no machine's paths)."""
    def shown(path: str) -> str:
        return Path(path).name if Path(path).is_absolute() else path

    title = f" --title {shlex.quote(args.title)}" if args.title is not None else ""
    return f"mixreplay report {shown(args.run_dir[0])} --docs {shown(args.docs)}{title}"


def run(args: Any) -> int:
    """Write RUN_DIR/report from the saved results (and the --docs page)."""
    import sys

    if args.title is not None and args.docs is None and args.overview is None:
        print("mixreplay report: error: --title needs --docs PAGE.md or --overview PAGE.md",
              file=sys.stderr)
        return 1
    if args.overview is not None:
        if args.docs is not None:
            print("mixreplay report: error: --overview and --docs: give one of them",
                  file=sys.stderr)
            return 1
        from mixreplay.study.report.overview import write_overview

        try:
            page = write_overview(args.run_dir, args.overview, args.title)
        except ReportError as e:
            print(f"mixreplay report: error: {e}", file=sys.stderr)
            return 1
        print(f"overview page: {page}")
        return 0
    if len(args.run_dir) != 1:
        print(f"mixreplay report: error: RUN_DIR: give one run folder (got "
              f"{len(args.run_dir)}; several only with --overview)", file=sys.stderr)
        return 1
    run_dir = args.run_dir[0]
    try:
        if args.docs is None:
            path = write_report(run_dir)
        else:
            page = write_docs_page(run_dir, args.docs, title=args.title,
                                   command=_command(args))
            path = Path(run_dir) / "report" / "report.md"
            print(f"documentation page: {page}")
    except ReportError as e:
        print(f"mixreplay report: error: {e}", file=sys.stderr)
        return 1
    print(f"report: {path}")
    return 0
