"""`mixreplay episodes RUN --cell p0.5_s3 --out DIR`: a checkpoint's evaluation episodes drawn.

Replays the cell's checkpointed agent on the evaluation layouts exactly as the study's
evaluation ran it (same layouts, policy and noise; `tasks.obstacle_nav.episodes`), checks that
every replayed outcome equals the one the evaluation saved, names each failure
(`tasks.obstacle_nav.episodes.classify`) and writes into DIR, per layout:

- `layout-17.png`: the agent's path (a dot per step, coloured by time) beside the
  physics planner's certificate for the layout, success or the failure class in the
  title;
- `layout-17.gif`: the same two screens animated step by step;

and `episodes.json`: per layout its outcome, steps, failure class and the hard-disk
oracle's and physics planner's verdicts. `--max-steps` replays with another episode
limit (the saved outcomes are of the study's limit, so nothing is checked then).

`--replay` opens the recorder's window on the replayed episodes instead (or as well,
with `--out`) and plays them step by step with the game's drawing
(`demos.episode_player`): Space plays and pauses, Right and Left step, N and P switch
episodes, Esc quits; each step shown is printed as `layout SEED step T/N: agent X Y`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from mixreplay.fileio import write_json
from mixreplay.study.evaluate import POLICIES
from mixreplay.tasks.obstacle_nav.episodes import (
    DESCRIPTIONS,
    SUCCESS,
    certificates,
    eval_layouts,
    outcome_counts,
    replay_checkpoints,
    resolve_checkpoint,
    stage_certificates,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `mixreplay episodes`."""
    parser.add_argument("run_dir", metavar="RUN", help="a study's run folder (for a study with "
                        "variants: RUN/variants/NAME)")
    parser.add_argument("--cell", required=True, help="the cell, e.g. p0.5_s3 (or its folder "
                        "name p0.5000_s3)")
    parser.add_argument("--checkpoint", type=int, default=None, metavar="EPISODE",
                        help="the checkpoint's episode, e.g. 1000 (default: the last)")
    parser.add_argument("--layouts", type=int, nargs="+", default=None, metavar="SEED",
                        help="evaluation layout seeds to draw, e.g. -1 -17 (default: all)")
    parser.add_argument("--policy", choices=POLICIES, default=None,
                        help="acting policy (default: the study's eval_policy)")
    parser.add_argument("--max-steps", type=int, default=None, metavar="N",
                        help="replay with this episode limit instead of the study's")
    parser.add_argument("--failed-only", action="store_true",
                        help="draw (or play) only the episodes that did not reach the goal")
    parser.add_argument("--no-gif", action="store_true", help="PNGs only, no animations")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="folder for the pictures and episodes.json (required "
                        "unless --replay)")
    parser.add_argument("--replay", action="store_true",
                        help="play the episodes step by step in a window (Space: play / "
                        "pause, Right / Left: step, N / P: next / previous episode, Esc: "
                        "quit)")
    parser.add_argument("--fps", type=float, default=4.0, help="steps a second while "
                        "playing (--replay)")


def _episode_rows(rep: Any, layouts: Any, idx: np.ndarray) -> list[dict[str, Any]]:
    eps = rep.episodes
    rows = []
    for j, i in enumerate(idx):
        row: dict[str, Any] = {
            "layout_seed": int(eps.layout_seeds[j]), "success": bool(eps.success[j]),
            "steps": int(eps.steps[j]), "outcome": rep.labels[j],
            "hard_disk_solvable": bool(layouts.solvable[i])}
        if layouts.physics_solved is not None:
            row["physics_solved"] = bool(layouts.physics_solved[i])
            row["physics_steps"] = int(layouts.physics_steps[i])
        rows.append(row)
    return rows


def run(args: Any) -> int:
    """Replay, check, classify and draw (one line per file written) or play."""
    from mixreplay.env.core import EnvParams
    from mixreplay.study.run_folder import StudyError, read_study_config

    if args.out is None and not args.replay:
        raise StudyError("--out DIR is required (or --replay to play the episodes in a "
                         "window)")
    if not args.fps > 0:
        raise StudyError(f"--fps: must be > 0, got {args.fps}")
    ckpt = resolve_checkpoint(args.run_dir, args.cell, args.checkpoint)
    policy = args.policy or read_study_config(args.run_dir).eval_policy
    layouts = eval_layouts(args.run_dir)
    idx = layouts.index(args.layouts)
    if args.max_steps is not None and args.max_steps < 1:
        raise StudyError(f"--max-steps: must be >= 1, got {args.max_steps}")
    (rep,) = replay_checkpoints(args.run_dir, [ckpt], policy,
                                [int(s) for s in layouts.seeds[idx]], args.max_steps)
    params = EnvParams() if args.max_steps is None else EnvParams(max_steps=args.max_steps)
    rows = _episode_rows(rep, layouts, idx)
    if args.out is not None:
        _write(args, ckpt, policy, rep, rows, params)
    if args.replay:
        return _play(ckpt, policy, rep, rows, params, args)
    return 0


def _play(ckpt: Any, policy: str, rep: Any, rows: list[dict[str, Any]], params: Any,
          args: Any) -> int:
    from mixreplay.demos.episode_player import EpisodePlayer, played_episodes, run_player
    from mixreplay.demos.recorder import NoDisplayError, open_window
    from mixreplay.study.run_folder import StudyError

    chosen = [j for j, r in enumerate(rows) if not (args.failed_only and r["success"])]
    if not chosen:
        raise StudyError("--failed-only: every chosen episode reached the goal, none to play")
    title = f"{ckpt.name}, checkpoint {ckpt.episode}, {policy}"
    try:
        screen = open_window(f"mixreplay episodes: {title}")
    except NoDisplayError as e:
        raise StudyError(f"--replay needs a window: {e}") from None
    episodes = played_episodes(rep.episodes.take(np.asarray(chosen)),
                               [rep.labels[j] for j in chosen])
    run_player(EpisodePlayer(episodes, params, title=title, fps=args.fps), screen=screen)
    return 0


def _certificates(run_dir: Any, seeds: list[int], params: Any
                  ) -> tuple[list[bool], list[np.ndarray]]:
    """The planner's certificates of `seeds`: the evaluation layouts stage's, else planned."""
    if not seeds:
        return [], []
    kept = stage_certificates(run_dir, params)
    if kept is not None and all(s in kept for s in seeds):
        return [kept[s][0] for s in seeds], [kept[s][1] for s in seeds]
    solved, paths = certificates(np.asarray(seeds), params)
    return [bool(x) for x in solved], paths


def _write(args: Any, ckpt: Any, policy: str, rep: Any, rows: list[dict[str, Any]],
           params: Any) -> None:
    from mixreplay.env.core import EnvParams
    from mixreplay.tasks.obstacle_nav.episode_figures import episode_gif, episode_png

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "episodes.json", {
        "run_dir": str(args.run_dir), "cell": ckpt.name, "checkpoint": ckpt.episode,
        "policy": policy, "max_steps": params.max_steps,
        "checked_against_saved": args.max_steps in (None, EnvParams().max_steps),
        "outcomes": outcome_counts(rep.labels), "episodes": rows})
    draw = [j for j, r in enumerate(rows) if not (args.failed_only and r["success"])]
    eps = rep.episodes
    solved, cert_paths = _certificates(args.run_dir, [int(s) for s in eps.layout_seeds[draw]],
                                       params)
    for k, j in enumerate(draw):
        r = rows[j]
        seed = r["layout_seed"]
        what = (f"reached the goal in {r['steps']} steps" if r["outcome"] == SUCCESS
                else f"{DESCRIPTIONS[r['outcome']]} ({r['steps']} steps)")
        cert = (f"{len(cert_paths[k]) - 1} steps" if solved[k] else
                "none found (its best attempt)")
        agent = {"path": eps.path(j), "goal": eps.goal[j], "obstacles": eps.obstacles[j],
                 "title": f"agent: {what}"}
        certificate = {"path": cert_paths[k], "title": f"physics planner: {cert}"}
        title = (f"{ckpt.name}, checkpoint {ckpt.episode}, {policy} policy; layout {seed} "
                 f"(hard-disk oracle: {'a path' if r['hard_disk_solvable'] else 'no path'})")
        png = episode_png(out / f"layout{seed}.png", title, agent, certificate, params)
        print(png)
        if not args.no_gif:
            print(episode_gif(out / f"layout{seed}.gif", agent, certificate, params))
    counts = ", ".join(f"{k} {v}" for k, v in outcome_counts(rep.labels).items() if v)
    print(f"{ckpt.name} checkpoint {ckpt.episode} ({policy}): {counts}; {out / 'episodes.json'}",
          file=sys.stderr)
