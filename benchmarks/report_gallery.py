"""What the report's episodes section ("Where and how the agent fails": the replays at
every evaluation checkpoint, the tables, the gallery) adds to `mixreplay report`.

Copies a run folder's study.json, stages/ and cells/ twice into a temporary folder
and times `mixreplay report` on them as whole processes (start-up included), the
same report once with the section and once without it (the child process replaces
`episodes_section` and `start_replays` by functions that do nothing; no switch in the
package):

- first: no report/ folder yet (nothing kept in report/episodes/);
- repeat: the report made again over its own report/ folder.

The runs alternate (with, without, without, with, ...) so both see the same machine
load; the ratio is taken pair by pair and its median printed. The persistent
compilation cache is the caller's (JAX_COMPILATION_CACHE_DIR, else the study's
default), warmed by one untimed run of each kind first, as it is after the study ran.
CPU seconds are user + system of the finished child (`resource.getrusage`).

A run folder made by an older version gets, untimed, what the study makes now: the
planner's certificates of the evaluation layouts (stages/eval_layouts_certificates.json,
planned as that stage plans them) and each finished cell's replayed episodes
(cells/CELL/episodes.safetensors, `tasks.obstacle_nav.episodes.write_cell_episodes`, as a
cell writes them when it finishes); `--as-is` times the folder as it is (the report then replays the
checkpoints and plans the gallery's layouts itself).

    python benchmarks/report_gallery.py RUN [--runs 5] [--as-is]

Prints the load average before and after, a markdown table and, last, one JSON line
with every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_CHILD = """
import sys
from mixreplay import cli
if sys.argv[1] == "without":
    from mixreplay.study.report import writing
    writing.episodes_section = lambda *a, **k: []
    writing.start_replays = lambda *a, **k: None
sys.exit(cli.main(["report", sys.argv[2]]))
"""


def _copy(run: Path, dest: Path) -> Path:
    dest.mkdir(parents=True)
    shutil.copy2(run / "study.json", dest / "study.json")
    for name in ("stages", "cells"):
        shutil.copytree(run / name, dest / name)
    return dest


def _add_certificates(folder: Path) -> None:
    import numpy as np

    from mixreplay.env.core import EnvParams
    from mixreplay.env.physics_planner import plan_physics
    from mixreplay.fileio import read_json, write_json
    from mixreplay.study.run_folder import certificates_path
    from mixreplay.tasks.obstacle_nav.episodes import certificates_record

    seeds = read_json(folder / "stages" / "eval_layouts.json")["seeds"]
    plan = plan_physics(np.asarray(seeds, np.int64), EnvParams())
    write_json(certificates_path(folder), certificates_record(seeds, plan, EnvParams()))


def _add_cell_episodes(folder: Path) -> int:
    """Each finished cell's replayed episodes (`write_cell_episodes`, as a cell writes
    them when it finishes) where the cell has none; how many cells got them."""
    from mixreplay.fileio import read_json
    from mixreplay.study.run_folder import read_study_config
    from mixreplay.tasks.obstacle_nav.episodes import CELL_EPISODES_FILE, write_cell_episodes

    cfg = read_study_config(folder)
    seeds = read_json(folder / "stages" / "eval_layouts.json")["seeds"]
    added = 0
    for result in sorted((folder / "cells").glob("*/result.json")):
        if (result.parent / CELL_EPISODES_FILE).exists():
            continue
        r = read_json(result)
        saved = [(e["episode"], e["checkpoint_sha256"]) for e in r["evaluation"]
                 if e.get("checkpoint")]
        added += write_cell_episodes(result.parent, saved, seeds, cfg.learner_config(),
                                     cfg.eval_policy) is not None
    return added


def _timed(mode: str, folder: Path, first: bool) -> tuple[float, float]:
    if first:
        shutil.rmtree(folder / "report", ignore_errors=True)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", _CHILD, mode, str(folder)],
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode:
        raise SystemExit(f"report ({mode}) failed:\n{done.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a study's run folder (read only)")
    parser.add_argument("--runs", type=int, default=5, help="timed pairs per case")
    parser.add_argument("--as-is", action="store_true", help="do not add the planner's "
                        "certificates or the cells' replayed episodes to a run folder "
                        "without them")
    args = parser.parse_args(argv)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="report-gallery-") as tmp:
        folders = {m: _copy(args.run, Path(tmp) / m) for m in ("with", "without")}
        stage_file = Path("stages") / "eval_layouts_certificates.json"
        added = not args.as_is and not (args.run / stage_file).exists()
        if added:
            _add_certificates(folders["with"])
            shutil.copy2(folders["with"] / stage_file, folders["without"] / stage_file)
        cells_added = 0 if args.as_is else _add_cell_episodes(folders["with"])
        for mode, folder in folders.items():  # warm the compilation cache
            _timed(mode, folder, first=True)
        rows, figures = [], {}
        for case, first in (("first", True), ("repeat", False)):
            times: dict[str, list[tuple[float, float]]] = {"with": [], "without": []}
            for i in range(args.runs):
                order = ("with", "without") if i % 2 == 0 else ("without", "with")
                for mode in order:
                    times[mode].append(_timed(mode, folders[mode], first))
            ratios = [a[0] / b[0] for a, b in zip(times["with"], times["without"], strict=True)]
            med = {m: (statistics.median(w for w, _ in t), statistics.median(c for _, c in t))
                   for m, t in times.items()}
            figures[case] = {"without_wall_s": med["without"][0],
                             "without_cpu_s": med["without"][1], "with_wall_s": med["with"][0],
                             "with_cpu_s": med["with"][1],
                             "wall_ratio_median": statistics.median(ratios),
                             "wall_ratio_min": min(ratios), "wall_ratio_max": max(ratios)}
            rows.append(f"| {case} | {med['without'][0]:.2f} / {med['without'][1]:.2f} | "
                        f"{med['with'][0]:.2f} / {med['with'][1]:.2f} | "
                        f"{100 * (statistics.median(ratios) - 1):+.1f} % "
                        f"({100 * (min(ratios) - 1):+.1f} to {100 * (max(ratios) - 1):+.1f}) |")
    load_after = os.getloadavg()
    print(f"load average before {load_before[0]:.2f}, after {load_after[0]:.2f}; "
          f"{args.runs} pairs per case, medians"
          + ("; the planner's certificates added to the copies" if added else "")
          + (f"; {cells_added} cells' replayed episodes added" if cells_added else ""))
    print("| report | without the section, wall s / CPU s | with it | wall, with / without "
          "(min to max) |")
    print("|---|---|---|---|")
    print("\n".join(rows))
    print(json.dumps({"runs": args.runs, "load_before": load_before[0],
                      "load_after": load_after[0], "certificates_added": added,
                      "cell_episodes_added": cells_added, **figures}))


if __name__ == "__main__":
    main()
