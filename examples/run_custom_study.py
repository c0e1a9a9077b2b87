"""Run the custom study of `custom_study.toml` with `mixreplay study`, then read its results.

The TOML file holds the study's settings (ratios, seeds, episodes, dataset sizes, the
demonstrator, a `[learner]` table); options on the command line override the file.
This script runs

    mixreplay study --config examples/custom_study.toml --out OUT [overrides]

with overrides that shrink it to a few seconds of training (`--tiny`, the default
here), or the file's own sizes with `--full`. It then lists every cell's
`result.json` and the report, and prints one JSON line last.

    python examples/run_custom_study.py --out /tmp/mixreplay-custom          # tiny
    python examples/run_custom_study.py --out runs/custom --full             # the file's sizes
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

TINY = ["--seeds", "1", "--episodes", "4", "--checkpoint-every", "2",
        "--exploration-transitions", "200", "--demo-transitions", "200", "--buffer-size", "200",
        "--eval-layouts", "4", "--batch-size", "16", "--updates-per-episode", "2",
        "--workers", "1"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="run folder of the study")
    parser.add_argument("--config", type=Path, default=HERE / "custom_study.toml")
    parser.add_argument("--full", action="store_true", help="the TOML file's own sizes")
    args = parser.parse_args()
    out = args.out.resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "mixreplay.cli", "study", "--config", str(args.config),
           "--out", str(out), *([] if args.full else TINY)]
    # Run next to the run folder, so nothing is written into the working directory.
    subprocess.run(cmd, check=True, cwd=out.parent, stdout=subprocess.DEVNULL)

    cells = {}
    for result in sorted((out / "cells").glob("*/result.json")):
        cells[result.parent.name] = json.loads(result.read_text())
    config = json.loads((out / "study.json").read_text())["config"]
    report = out / "report" / "report.md"
    print(json.dumps({
        "run": str(out),
        "demonstrator": config["demonstrator"],
        "twin_critics": config["learner"]["twin_critics"],
        "episodes": config["episodes"],
        "cells": sorted(cells),
        "ratios": sorted({c["p"] for c in cells.values()}),
        "mixed_demo_fraction": {name: c["mixed_demo_fraction"] for name, c in cells.items()},
        "report": str(report) if report.exists() else None,
    }))


if __name__ == "__main__":
    main()
