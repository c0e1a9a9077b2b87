"""The report's section on where and how the agent fails, with a gallery of episodes.

At the final checkpoint of every finished cell, the headline policy's evaluation
episodes are replayed and checked against the saved outcomes (`study.episodes`), and
each failure is classified (`study.episodes.classify`). The section gives, per p:

- the outcomes (success and each failure class) summed over seeds, and the failures
  split by the layouts' verdicts: the hard-disk oracle's (a path for rigid disks, or
  none: the goal is reachable only by pressing into an obstacle) and the physics
  planner's;
- a gallery: the same layouts for every p (`gallery_layouts`: those whose success
  differs most between the ratios, then the ones solved least often), each drawn for
  one seed with the outcome most of that p's seeds had, and the planner's certificate
  of each layout in the first row.

Files: `episodes.csv` (cell, layout, success, steps, outcome) and `episodes/*.png`.

The replayed episodes and the planner's certificates are kept in `episodes/replay.*`
and `episodes/certificates.json`, keyed by what decides them (the checkpoints' content
hashes, the policy, the environment's numbers, the failure rules, the planner's
settings): a report made again replays nothing that did not change (it still checks
the kept outcomes against the saved ones).
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from mixreplay.fileio import read_json, write_csv, write_json

GALLERY_DIFFERENT = 3
"""Gallery layouts whose success differs most between the ratios."""
GALLERY_WORST = 3
"""Gallery layouts solved least often over every cell (after the ones above)."""
TILE_PX = 150
"""Width and height of a gallery tile in pixels."""
CACHE_VERSION = 1
"""Version of the kept replays' format and of the code that makes them."""


def gallery_layouts(success: np.ndarray, p_of_cell: list[float],
                    different: int = GALLERY_DIFFERENT, worst: int = GALLERY_WORST) -> list[int]:
    """Column indices of `success` (cells x layouts, bool) for the gallery: first the
    `different` layouts with the largest spread of success rate between the ratios
    (only layouts with a spread), then the `worst` least solved of the others; ties go
    to the lower index."""
    success = np.asarray(success, bool)
    ratios = sorted(set(p_of_cell))
    per_p = np.stack([success[[i for i, q in enumerate(p_of_cell) if q == p]].mean(0)
                      for p in ratios])
    spread = per_p.max(0) - per_p.min(0)
    total = success.mean(0)
    order = sorted(range(success.shape[1]), key=lambda j: (-spread[j], total[j], j))
    chosen = [j for j in order if spread[j] > 0][:different]
    rest = sorted((j for j in range(success.shape[1]) if j not in chosen),
                  key=lambda j: (total[j], j))
    return chosen + [j for j in rest if total[j] < 1][:worst]


def _final_checkpoints(run_dir: Path, results: list[dict[str, Any]]
                       ) -> tuple[list[Any], list[str | None]]:
    """The final checkpoint of each finished cell and its content hash (result.json)."""
    from mixreplay.study.episodes import CellCheckpoint

    out, hashes = [], []
    for r in results:
        saved = [e for e in r["evaluation"] if e.get("checkpoint")]
        if saved:
            out.append(CellCheckpoint(run_dir, float(r["p"]), int(r["seed"]),
                                      int(saved[-1]["episode"])))
            hashes.append(saved[-1].get("checkpoint_sha256"))
    return out, hashes


def _replay_key(checkpoints: list[Any], hashes: list[str | None], policy: str,
                seeds: np.ndarray) -> dict[str, Any]:
    from mixreplay.env.core import EnvParams
    from mixreplay.study.episodes import FailureRules

    return {"version": CACHE_VERSION, "policy": policy, "env": EnvParams().to_dict(),
            "rules": dataclasses.asdict(FailureRules()), "layouts": [int(x) for x in seeds],
            "checkpoints": [[c.name, c.episode, h] for c, h in zip(checkpoints, hashes,
                                                                   strict=True)]}


_EPISODE_FIELDS = ("layout_seeds", "positions", "actions", "success", "steps", "goal",
                   "obstacles")


def replayed_final(run_dir: Path, checkpoints: list[Any], hashes: list[str | None],
                   policy: str, folder: Path) -> list[Any]:
    """`replay_checkpoints` of the final checkpoints, kept in `folder`/replay.* and
    reused while its key matches (the outcomes are checked against the saved ones
    either way)."""
    from safetensors.numpy import load_file, save_file

    from mixreplay.env.core import EnvParams
    from mixreplay.study.episodes import (
        Episodes,
        ReplayedCheckpoint,
        check_outcomes,
        classify,
        eval_layouts,
        replay_checkpoints,
        saved_outcomes,
    )

    key = _replay_key(checkpoints, hashes, policy, eval_layouts(run_dir).seeds)
    meta, arrays = folder / "replay.json", folder / "replay.safetensors"
    if None not in hashes and meta.exists() and arrays.exists():
        try:
            kept = read_json(meta, "kept replays")
            tensors = load_file(str(arrays)) if kept.get("key") == key else None
        except Exception:  # a damaged or foreign file: replay again
            tensors = None
        if tensors is not None:
            reps = []
            for i, c in enumerate(checkpoints):
                eps = Episodes(*(tensors[f"{f}"][i] for f in _EPISODE_FIELDS))
                eps = dataclasses.replace(eps, success=eps.success.astype(bool))
                check_outcomes(eps, saved_outcomes(c, policy),
                               f"cell {c.name}, checkpoint {c.episode}, {policy} policy")
                reps.append(ReplayedCheckpoint(c, policy, eps, classify(eps, EnvParams())))
            return reps
    reps = replay_checkpoints(run_dir, checkpoints, policy)
    if None not in hashes:
        folder.mkdir(parents=True, exist_ok=True)
        save_file({f: np.ascontiguousarray(np.stack([getattr(r.episodes, f) for r in reps]))
                   for f in _EPISODE_FIELDS}, str(arrays))
        write_json(meta, {"key": key})
    return reps


def _kept_certificates(seeds: list[int], params: Any, folder: Path
                       ) -> tuple[list[bool], list[np.ndarray]]:
    """The planner's certificates of `seeds`, planned once and kept in
    `folder`/certificates.json (keyed by the environment's and planner's settings)."""
    from mixreplay.env.physics_planner import PlannerSettings
    from mixreplay.study.episodes import certificates

    key = {"version": CACHE_VERSION, "env": params.to_dict(),
           "planner": dataclasses.asdict(PlannerSettings())}
    path = folder / "certificates.json"
    kept: dict[str, Any] = {}
    if path.exists():
        try:
            record = read_json(path, "kept certificates")
            kept = record["paths"] if record.get("key") == key else {}
        except Exception:  # a damaged or foreign file: plan again
            kept = {}
    missing = [s for s in seeds if str(s) not in kept]
    if missing:
        solved, paths = certificates(np.asarray(missing), params)
        for s, ok, path_s in zip(missing, solved, paths, strict=True):
            kept[str(s)] = {"solved": bool(ok), "path": np.asarray(path_s).tolist()}
        folder.mkdir(parents=True, exist_ok=True)
        write_json(path, {"key": key, "paths": kept})
    return ([bool(kept[str(s)]["solved"]) for s in seeds],
            [np.asarray(kept[str(s)]["path"], np.float64) for s in seeds])


def episodes_section(run_dir: Path, data: dict[str, Any], out: Path, policy: str,
                     certificates: bool = True) -> list[str]:
    """report.md lines of the section (module docstring), none when the run folder holds
    no checkpoint of its finished cells; writes its files into `out`."""
    from mixreplay.agent.checkpoint import CheckpointError
    from mixreplay.study.episodes import eval_layouts
    from mixreplay.study.run_folder import StudyError

    checkpoints, hashes = _final_checkpoints(run_dir, data["results"])
    if not any(c.checkpoint_file.exists() for c in checkpoints):
        return []  # results without their checkpoints (copied without them): no section
    head = ["## Where and how the agent fails", ""]
    try:
        layouts = eval_layouts(run_dir)
        reps = replayed_final(run_dir, checkpoints, hashes, policy, out / "episodes")
    except (StudyError, CheckpointError, OSError) as e:
        return head + [f"The episodes could not be replayed: {e}", ""]
    episode = checkpoints[0].episode
    write_csv(out / "episodes.csv", [
        {"cell": r.checkpoint.name, "p": r.checkpoint.p, "seed": r.checkpoint.seed,
         "checkpoint": r.checkpoint.episode, "layout_seed": int(r.episodes.layout_seeds[i]),
         "success": bool(r.episodes.success[i]), "steps": int(r.episodes.steps[i]),
         "outcome": r.labels[i]} for r in reps for i in range(len(r.labels))])
    lines = head + [
        f"Every cell's evaluation episodes at its final checkpoint (episode {episode}), "
        f"{policy} policy, replayed exactly (each replayed outcome equals the saved one) "
        "and each failure classified from its last steps (`mixreplay.study.episodes`): "
        "*closing in* (timed out while the distance to the goal still fell), *stuck* "
        "(in contact with an obstacle most of the time), *near goal* (within 0.3 of the "
        "goal throughout, oscillating or hovering), *heading away*, *other*. Per p, "
        "episodes summed over seeds; any episode can be drawn with `mixreplay episodes "
        f"RUN --cell p{checkpoints[0].p:g}_s{checkpoints[0].seed} --checkpoint "
        f"{episode} --out DIR` (RUN: this run folder).", ""]
    lines += _breakdown(reps, layouts)
    lines += _gallery(reps, layouts, out, certificates)
    return lines


_COLUMNS = (("success", "success"), ("closing_in", "closing in"),
            ("stuck_contact", "stuck"), ("oscillating", "near goal"),
            ("heading_away", "heading away"), ("other", "other"))


def _breakdown(reps: list[Any], layouts: Any) -> list[str]:
    hd = np.asarray(layouts.solvable, bool)
    ph = layouts.physics_solved
    n_hd = int(hd.sum())
    lines = ["| p | episodes | " + " | ".join(name for _, name in _COLUMNS)
             + f" | failed, hard-disk path ({n_hd} layouts) | failed, no hard-disk path "
             f"({hd.size - n_hd}) |"
             + (f" failed, physics planner unsolved ({int((~ph).sum())}) |" if ph is not None
                else ""),
             "|" + "---|" * (len(_COLUMNS) + 4 + (ph is not None))]
    for p in sorted({r.checkpoint.p for r in reps}):
        mine = [r for r in reps if r.checkpoint.p == p]
        counts = Counter(lab for r in mine for lab in r.labels)
        total = sum(len(r.labels) for r in mine)
        failed = np.stack([~r.episodes.success for r in mine])  # (seeds, layouts)
        row = [f"{p:g}", str(total)] + [f"{100 * counts.get(k, 0) / total:.1f} %"
                                        for k, _ in _COLUMNS]
        row += [f"{int(failed[:, hd].sum())}", f"{int(failed[:, ~hd].sum())}"]
        if ph is not None:
            row.append(f"{int(failed[:, ~ph].sum())}")
        lines.append("| " + " | ".join(row) + " |")
    return lines + ["", "The last columns count failed episodes (over seeds) on the "
                    "layouts with each verdict of the hard-disk oracle and the physics "
                    "planner (stages/eval_layouts.json).", ""]


def _gallery(reps: list[Any], layouts: Any, out: Path, certificates: bool) -> list[str]:
    from mixreplay.env.core import EnvParams
    from mixreplay.study.episodes import DESCRIPTIONS, SUCCESS
    from mixreplay.study.report.episode_figures import render_tile, save_png

    params = EnvParams()
    success = np.stack([r.episodes.success for r in reps])
    cols = gallery_layouts(success, [r.checkpoint.p for r in reps])
    if not cols:
        return ["Every episode reached the goal: no gallery.", ""]
    folder = out / "episodes"
    eps0 = reps[0].episodes
    seeds = [int(eps0.layout_seeds[j]) for j in cols]
    total = params.max_steps + 1
    header = ["| p | " + " | ".join(
        f"layout {s}: {int(success[:, j].sum())}/{success.shape[0]} cells solve; hard-disk "
        f"{'path' if layouts.solvable[j] else 'no path'}"
        + (f", planner {int(layouts.physics_steps[j])} steps"
           if layouts.physics_solved is not None and layouts.physics_solved[j] else "")
        for s, j in zip(seeds, cols, strict=True)) + " |", "|" + "---|" * (len(cols) + 1)]
    rows = []
    if certificates:
        solved, paths = _kept_certificates(seeds, params, folder)
        cells = []
        for k, (s, j) in enumerate(zip(seeds, cols, strict=True)):
            png = save_png(render_tile(paths[k], eps0.goal[j], eps0.obstacles[j], params,
                                       TILE_PX, total=total), folder / f"planner_layout{s}.png")
            what = f"{len(paths[k]) - 1} steps" if solved[k] else "none found"
            cells.append(f"![planner, layout {s}](episodes/{png.name})<br>{what}")
        rows.append("| planner | " + " | ".join(cells) + " |")
    for p in sorted({r.checkpoint.p for r in reps}):
        mine = [r for r in reps if r.checkpoint.p == p]
        cells = []
        for s, j in zip(seeds, cols, strict=True):
            labels = [r.labels[j] for r in mine]
            common = Counter(labels).most_common(1)[0][0]
            r = mine[labels.index(common)]
            e = r.episodes
            name = f"p{p:g}_s{r.checkpoint.seed}_layout{s}.png"
            save_png(render_tile(e.path(j), e.goal[j], e.obstacles[j], params, TILE_PX,
                                 total=total), folder / name)
            solved_here = sum(lab == SUCCESS for lab in labels)
            what = (f"{e.steps[j]} steps" if common == SUCCESS else DESCRIPTIONS[common])
            cells.append(f"![p={p:g}, layout {s}](episodes/{name})<br>seed "
                         f"{r.checkpoint.seed}: {what}; {solved_here}/{len(labels)} seeds solve")
        rows.append(f"| {p:g} | " + " | ".join(cells) + " |")
    return ["### Gallery", "",
            "The same layouts for every p: first those whose success differs most between "
            "the ratios, then those solved least often. Each tile shows one seed with the "
            "outcome most of that p's seeds had: the agent's path as a dot per step "
            "(dark: start, yellow: step 25), the start ringed"
            + ("; the first row the physics planner's certificate" if certificates else "")
            + ".", "", *header, *rows, ""]
