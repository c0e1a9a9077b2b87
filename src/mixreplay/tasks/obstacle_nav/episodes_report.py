"""The report's section on where and how the agent fails, with a gallery of episodes.

At every saved checkpoint of every finished cell, the headline policy's evaluation
episodes are replayed (all checkpoints in one jitted, vmapped call) and checked against
the saved outcomes (`tasks.obstacle_nav.episodes`), and each failure is classified
(`tasks.obstacle_nav.episodes.classify`). The section gives, per p:

- at the final checkpoint, the outcomes (success and each failure class) summed over
  seeds, and the failures split by the layouts' verdicts: the hard-disk oracle's (a
  path for rigid disks, or none: the goal is reachable only by pressing into an
  obstacle) and the physics planner's;
- the outcomes at every checkpoint, summed over seeds (a table and a stacked-area
  figure, one panel per p);
- a gallery: the same layouts for every p (`gallery_layouts`: those whose success
  differs most between the ratios, then the ones solved least often), each drawn for
  one seed with the outcome most of that p's seeds had, and the planner's certificate
  of each layout in the first row (the ones the evaluation layouts stage kept in
  stages/eval_layouts_certificates.json; planned here for a run folder without them).

Files: `episodes.csv` (cell, layout, success, steps, outcome at the final checkpoint),
`episodes_per_checkpoint.csv` and `.png`, and `episodes/*.png`.

Each ObstacleNav cell replays its own checkpoints when it finishes and keeps them in
its folder (`tasks.obstacle_nav.episodes.write_cell_episodes`); the section reads those files
(`_from_cells`), checking every outcome against the saved ones. For a run folder
without them the replays run here, in a background thread while the rest of the
report is made (`start_replays`). The replayed episodes and the planner's certificates
are kept in `episodes/replay.*` and `episodes/certificates.json`, keyed by what decides
them (the checkpoints' content hashes, the policy, the environment's numbers, the
failure rules, the planner's settings): a report made again replays nothing that did
not change (it still checks the kept outcomes against the saved ones).
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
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
CACHE_VERSION = 2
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


@dataclass(frozen=True)
class SectionReplays:
    """What the section draws from: every evaluation checkpoint's outcomes, and the final
    checkpoints' episodes in full."""

    checkpoints: list[Any]
    """Every replayed checkpoint (`tasks.obstacle_nav.episodes.CellCheckpoint`), cell by cell, each
    cell's in ascending order."""
    codes: np.ndarray
    """(checkpoints, layouts) int: index of each episode's outcome in `OUTCOMES`."""
    final: list[Any]
    """`ReplayedCheckpoint` of each cell's final checkpoint."""
    kept: bool = False
    """Read from the kept replays: the files drawn from them before are still right."""


def _eval_checkpoints(run_dir: Path, results: list[dict[str, Any]]
                      ) -> tuple[list[Any], list[str | None], list[bool]]:
    """Every saved checkpoint of each finished cell (result.json), its content hash and
    whether it is the cell's final one."""
    from mixreplay.tasks.obstacle_nav.episodes import CellCheckpoint

    out, hashes, final = [], [], []
    for r in results:
        saved = [e for e in r["evaluation"] if e.get("checkpoint")]
        for k, e in enumerate(saved):
            c = CellCheckpoint(run_dir, float(r["p"]), int(r["seed"]), int(e["episode"]))
            if k < len(saved) - 1 and not c.checkpoint_file.exists():
                continue  # an earlier checkpoint removed: the others still tell
            out.append(c)
            hashes.append(e.get("checkpoint_sha256"))
            final.append(k == len(saved) - 1)
    return out, hashes, final


def _replay_key(checkpoints: list[Any], hashes: list[str | None], final: list[bool],
                policy: str, seeds: np.ndarray) -> dict[str, Any]:
    from mixreplay.tasks.obstacle_nav.episodes import cell_episodes_key

    return {**cell_episodes_key(policy, seeds), "version": CACHE_VERSION,
            "checkpoints": [[c.name, c.episode, h, f] for c, h, f in
                            zip(checkpoints, hashes, final, strict=True)]}


def _check_kept(ckpt: Any, policy: str, seeds: np.ndarray, success: np.ndarray,
                steps: np.ndarray) -> None:
    """`check_outcomes` of kept outcomes (success and steps per layout) against the ones
    the checkpoint's evaluation saved."""
    from mixreplay.tasks.obstacle_nav.episodes import Episodes, check_outcomes, saved_outcomes

    empty = np.zeros((0,))
    check_outcomes(Episodes(seeds, empty, empty, np.asarray(success, bool), steps, empty,
                            empty),
                   saved_outcomes(ckpt, policy),
                   f"cell {ckpt.name}, checkpoint {ckpt.episode}, {policy} policy")


_EPISODE_FIELDS = ("layout_seeds", "positions", "actions", "success", "steps", "goal",
                   "obstacles")


def replayed_checkpoints(run_dir: Path, checkpoints: list[Any], hashes: list[str | None],
                         final: list[bool], policy: str, folder: Path) -> SectionReplays:
    """`replay_checkpoints` of every checkpoint in one call (the final ones kept whole,
    the others' outcomes only), kept in `folder`/replay.* and reused while its key
    matches (every outcome is checked against the saved ones either way)."""
    from safetensors.numpy import load_file, save_file

    from mixreplay.tasks.obstacle_nav.episodes import (
        OUTCOMES,
        Episodes,
        ReplayedCheckpoint,
        eval_layouts,
        replay_checkpoints,
    )

    seeds = eval_layouts(run_dir).seeds
    key = _replay_key(checkpoints, hashes, final, policy, seeds)
    meta, arrays = folder / "replay.json", folder / "replay.safetensors"
    finals = [c for c, f in zip(checkpoints, final, strict=True) if f]
    from_cells = (_from_cells(checkpoints, hashes, final, policy, seeds)
                  if None not in hashes else None)
    if from_cells is not None:
        try:
            drawn = meta.exists() and read_json(meta, "kept replays").get("key") == key
        except Exception:  # a damaged or foreign file: draw again
            drawn = False
        if not drawn:
            folder.mkdir(parents=True, exist_ok=True)
            arrays.unlink(missing_ok=True)  # replays of other checkpoints: not these
            write_json(meta, {"key": key})
        return dataclasses.replace(from_cells, kept=drawn)
    if None not in hashes and meta.exists() and arrays.exists():
        try:
            kept = read_json(meta, "kept replays")
            tensors = load_file(str(arrays)) if kept.get("key") == key else None
        except Exception:  # a damaged or foreign file: replay again
            tensors = None
        if tensors is not None:
            codes = tensors["codes"].astype(np.int64)
            for i, c in enumerate(checkpoints):
                _check_kept(c, policy, seeds, tensors["success_all"][i], tensors["steps_all"][i])
            reps = []
            for i, c in enumerate(finals):
                eps = Episodes(*(tensors[f][i] for f in _EPISODE_FIELDS))
                eps = dataclasses.replace(eps, success=eps.success.astype(bool))
                row = codes[[j for j, f in enumerate(final) if f][i]]
                reps.append(ReplayedCheckpoint(c, policy, eps, [OUTCOMES[k] for k in row]))
            return SectionReplays(checkpoints, codes, reps, kept=True)
    everything = replay_checkpoints(run_dir, checkpoints, policy)
    index = {o: k for k, o in enumerate(OUTCOMES)}
    codes = np.asarray([[index[lab] for lab in r.labels] for r in everything], np.int64)
    reps = [r for r, f in zip(everything, final, strict=True) if f]
    if None not in hashes:
        folder.mkdir(parents=True, exist_ok=True)
        tensors = {f: np.ascontiguousarray(np.stack([getattr(r.episodes, f) for r in reps]))
                   for f in _EPISODE_FIELDS}
        tensors["codes"] = codes.astype(np.int8)
        tensors["success_all"] = np.stack([r.episodes.success for r in everything])
        tensors["steps_all"] = np.stack([r.episodes.steps for r in everything])
        save_file(tensors, str(arrays))
        write_json(meta, {"key": key})
    return SectionReplays(checkpoints, codes, reps)


def _from_cells(checkpoints: list[Any], hashes: list[str], final: list[bool], policy: str,
                seeds: np.ndarray) -> SectionReplays | None:
    """The section's replays from the cells' own files
    (`tasks.obstacle_nav.episodes.read_cell_episodes`, written by each cell when it
    finished), every outcome checked against the saved ones; None unless every checkpoint
    is in its cell's file."""
    from mixreplay.tasks.obstacle_nav.episodes import (
        OUTCOMES,
        ReplayedCheckpoint,
        read_cell_episodes,
    )

    files: dict[str, Any] = {}
    rows, reps = [], []
    for c, h, f in zip(checkpoints, hashes, final, strict=True):
        if c.name not in files:
            files[c.name] = read_cell_episodes(c.cell_dir, policy, seeds)
        cell = files[c.name]
        if cell is None or (c.episode, h) not in cell.checkpoints:
            return None
        i = cell.checkpoints.index((c.episode, h))
        if f and i != len(cell.checkpoints) - 1:
            return None  # the file's whole episodes are of another checkpoint
        _check_kept(c, policy, seeds, cell.success[i], cell.steps[i])
        rows.append(cell.codes[i])
        if f:
            reps.append(ReplayedCheckpoint(c, policy, cell.final,
                                           [OUTCOMES[k] for k in cell.codes[i]]))
    return SectionReplays(checkpoints, np.stack(rows), reps)


def start_replays(run_dir: Path, data: dict[str, Any], policy: str) -> Future | None:
    """Start the section's replays (`replayed_checkpoints`) in a background thread, so
    they run while the rest of the report is made; None when the run folder has no
    checkpoint of its finished cells. `episodes_section` takes the result."""
    checkpoints, hashes, final = _eval_checkpoints(Path(run_dir), data["results"])
    if not any(c.checkpoint_file.exists() for c, f in zip(checkpoints, final, strict=True)
               if f):
        return None
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="episode-replays")
    future = pool.submit(replayed_checkpoints, Path(run_dir), checkpoints, hashes, final,
                         policy, Path(run_dir) / "report" / "episodes")
    pool.shutdown(wait=False)
    return future


def _kept_certificates(seeds: list[int], params: Any, folder: Path
                       ) -> tuple[list[bool], list[np.ndarray]]:
    """The planner's certificates of `seeds`, planned once and kept in
    `folder`/certificates.json (keyed by the environment's and planner's settings)."""
    from mixreplay.env.physics_planner import PlannerSettings
    from mixreplay.tasks.obstacle_nav.episodes import certificates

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


def _gallery_certificates(seeds: list[int], params: Any, folder: Path, run_dir: Path | None
                          ) -> tuple[list[bool], list[np.ndarray]]:
    """The planner's certificates of `seeds`: those the evaluation layouts stage kept
    (`tasks.obstacle_nav.episodes.stage_certificates`), else planned here (`_kept_certificates`)."""
    from mixreplay.tasks.obstacle_nav.episodes import stage_certificates

    kept = stage_certificates(run_dir, params) if run_dir is not None else None
    if kept is not None and all(s in kept for s in seeds):
        return [kept[s][0] for s in seeds], [kept[s][1] for s in seeds]
    return _kept_certificates(seeds, params, folder)


def episodes_section(run_dir: Path, data: dict[str, Any], out: Path, policy: str,
                     certificates: bool = True, replays: Future | None = None) -> list[str]:
    """report.md lines of the section (module docstring), none when the run folder holds
    no checkpoint of its finished cells; writes its files into `out`. `replays`: the
    replays `start_replays` started (None: replayed here)."""
    from mixreplay.agent.checkpoint import CheckpointError
    from mixreplay.study.run_folder import StudyError
    from mixreplay.tasks.obstacle_nav.episodes import eval_layouts

    checkpoints, hashes, final = _eval_checkpoints(run_dir, data["results"])
    finals = [c for c, f in zip(checkpoints, final, strict=True) if f]
    if not any(c.checkpoint_file.exists() for c in finals):
        return []  # results without their checkpoints (copied without them): no section
    head = ["## Where and how the agent fails", ""]
    try:
        layouts = eval_layouts(run_dir)
        section = (replays.result() if replays is not None else replayed_checkpoints(
            run_dir, checkpoints, hashes, final, policy, out / "episodes"))
    except (StudyError, CheckpointError, OSError) as e:
        return head + [f"The episodes could not be replayed: {e}", ""]
    reps = section.final
    episode = finals[0].episode
    _write_csv(section, out / "episodes.csv", lambda: [
        {"cell": r.checkpoint.name, "p": r.checkpoint.p, "seed": r.checkpoint.seed,
         "checkpoint": r.checkpoint.episode, "layout_seed": int(r.episodes.layout_seeds[i]),
         "success": bool(r.episodes.success[i]), "steps": int(r.episodes.steps[i]),
         "outcome": r.labels[i]} for r in reps for i in range(len(r.labels))])
    lines = head + [
        f"Every cell's evaluation episodes at its final checkpoint (episode {episode}), "
        f"{policy} policy, replayed exactly (each replayed outcome equals the saved one) "
        "and each failure classified from its last steps "
        "(`mixreplay.tasks.obstacle_nav.episodes`): "
        "*closing in* (timed out while the distance to the goal still fell), *stuck* "
        "(in contact with an obstacle most of the time), *near goal* (within 0.3 of the "
        "goal throughout, oscillating or hovering), *heading away*, *other*. Per p, "
        "episodes summed over seeds; any episode can be drawn with `mixreplay episodes "
        f"RUN --cell p{finals[0].p:g}_s{finals[0].seed} --checkpoint "
        f"{episode} --out DIR` and played step by step with `--replay` instead of "
        "`--out DIR` (RUN: this run folder).", ""]
    lines += _breakdown(reps, layouts)
    lines += _per_checkpoint(section, out)
    lines += _gallery(reps, layouts, out, certificates, run_dir, section.kept)
    return lines


def _write_csv(section: SectionReplays, path: Path, rows: Any) -> None:
    """Write `rows()` to `path`, unless it is there and the replays are the kept ones
    it was written from."""
    if not (section.kept and path.exists()):
        write_csv(path, rows())


def per_checkpoint_counts(section: SectionReplays) -> dict[tuple[float, int], np.ndarray]:
    """{(p, checkpoint episode): (len(OUTCOMES),) episodes of each outcome, summed over
    seeds}, in the order of p, then episode."""
    from mixreplay.tasks.obstacle_nav.episodes import OUTCOMES

    out: dict[tuple[float, int], np.ndarray] = {}
    for c, row in zip(section.checkpoints, section.codes, strict=True):
        key = (c.p, c.episode)
        counts = np.bincount(np.asarray(row, np.int64), minlength=len(OUTCOMES))
        out[key] = out.get(key, 0) + counts
    return dict(sorted(out.items()))


def _per_checkpoint(section: SectionReplays, out: Path) -> list[str]:
    from mixreplay.tasks.obstacle_nav.episodes import OUTCOMES

    counts = per_checkpoint_counts(section)
    seeds_of: dict[tuple[float, int], int] = Counter((c.p, c.episode)
                                                     for c in section.checkpoints)
    _write_csv(section, out / "episodes_per_checkpoint.csv", lambda: [
        {"p": p, "checkpoint": ep, "cells": seeds_of[(p, ep)],
         **{o: int(n) for o, n in zip(OUTCOMES, v, strict=True)}}
        for (p, ep), v in counts.items()])
    figure = _per_checkpoint_figure(counts, out / "episodes_per_checkpoint.png")
    lines = ["### Outcomes at every checkpoint", "",
             "The same replay at every saved checkpoint of every finished cell: episodes "
             "of each outcome per p and checkpoint, summed over seeds (cells: the seeds "
             "that reached the checkpoint; `episodes_per_checkpoint.csv`).", ""]
    if figure is not None:
        lines += [f"![outcomes per checkpoint]({figure.name})", ""]
    lines += ["| p | checkpoint | cells | " + " | ".join(name for _, name in _COLUMNS) + " |",
              "|" + "---|" * (len(_COLUMNS) + 3)]
    for (p, ep), v in counts.items():
        lines.append(f"| {p:g} | {ep} | {seeds_of[(p, ep)]} | "
                     + " | ".join(str(int(v[OUTCOMES.index(k)])) for k, _ in _COLUMNS) + " |")
    return lines + [""]


OUTCOME_COLORS = {"success": "#4caf50", "closing_in": "#42a5f5", "stuck_contact": "#37474f",
                  "oscillating": "#ff9800", "heading_away": "#e53935", "other": "#9e9e9e"}
"""A colour per outcome in the per-checkpoint figure."""


def _per_checkpoint_figure(counts: dict[tuple[float, int], np.ndarray], path: Path
                           ) -> Path | None:
    """Stacked bars, one group per p: each outcome's share of the episodes at each
    checkpoint. Drawn again only when the counts changed (kept with a key beside it)."""
    from mixreplay.tasks.obstacle_nav.episodes import OUTCOMES

    ratios = sorted({p for p, _ in counts})
    if not any(sum(1 for q, _ in counts if q == p) > 1 for p in ratios):
        return None  # one checkpoint per p: the table says it all
    key = {"version": CACHE_VERSION, "counts": [[p, ep, v.tolist()] for (p, ep), v in
                                                counts.items()]}
    kept = path.parent / "episodes" / "per_checkpoint_figure.json"
    if path.exists() and kept.exists():
        try:
            if read_json(kept, "kept figure key").get("key") == key:
                return path
        except Exception:  # a damaged or foreign file: draw again
            pass
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import to_rgb
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    # The bars as one image (a column per checkpoint, a blank column between the
    # groups): one artist to draw instead of a patch per bar and outcome.
    rows = 400
    columns, centres, first = [], [], None
    for i, p in enumerate(ratios):
        eps = sorted(ep for q, ep in counts if q == p)
        first = first or (eps[0], eps[-1])
        if i:
            columns.append(np.ones((rows, 3)))
        start = len(columns)
        for ep in eps:
            v = counts[(p, ep)]
            edges = np.round(rows * np.cumsum(v) / max(1, v.sum())).astype(int)
            col = np.ones((rows, 3))
            lo = 0
            for o, hi in zip(OUTCOMES, edges, strict=True):
                col[lo:hi] = to_rgb(OUTCOME_COLORS[o])
                lo = hi
            columns.append(col)
        centres.append((start + len(columns) - 1) / 2)
    image = np.stack(columns, axis=1)
    fig = Figure(figsize=(9.0, 2.8))
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.07, 0.2, 0.75, 0.72))
    ax.imshow(image, origin="lower", aspect="auto", interpolation="nearest",
              extent=(-0.5, image.shape[1] - 0.5, 0, 100))
    ax.set_xticks(centres, [f"p = {p:g}" for p in ratios], fontsize=8)
    ax.set_xlabel(f"checkpoints, episode {first[0]} to {first[1]} left to right in each "
                  "group", fontsize=8)
    ax.set_ylabel("% of episodes", fontsize=8)
    ax.tick_params(labelsize=7)
    handles = [Patch(color=OUTCOME_COLORS[o], label=dict(_COLUMNS)[o])
               for o in reversed(OUTCOMES)]
    fig.legend(handles=handles, loc="center right", fontsize=7, frameon=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    kept.parent.mkdir(parents=True, exist_ok=True)
    write_json(kept, {"key": key})
    return path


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


def _gallery(reps: list[Any], layouts: Any, out: Path, certificates: bool,
             run_dir: Path | None = None, kept: bool = False) -> list[str]:
    from mixreplay.env.core import EnvParams
    from mixreplay.tasks.obstacle_nav.episode_figures import render_tile, save_png
    from mixreplay.tasks.obstacle_nav.episodes import DESCRIPTIONS, SUCCESS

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
        solved, paths = _gallery_certificates(seeds, params, folder, run_dir)
        cells = []
        for k, (s, j) in enumerate(zip(seeds, cols, strict=True)):
            png = folder / f"planner_layout{s}.png"
            if not (kept and png.exists()):  # drawn from these replays' layouts before
                save_png(render_tile(paths[k], eps0.goal[j], eps0.obstacles[j], params,
                                     TILE_PX, total=total), png)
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
            if not (kept and (folder / name).exists()):  # drawn from the kept replays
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
