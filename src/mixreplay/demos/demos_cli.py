"""Scripted demonstrations, labelled `scripted` (never `human`), by one of two
demonstrators pressing the keyboard's binary keys with human-like imperfections
(reaction delay, key-hold persistence, random slips):

* `path` (default): follows the hard-disk oracle's shortest path (`demonstrators/path_follower.py`);
* `expert`: plays the physics planner's key sequences, re-planning after a deviation
  (`demonstrators/expert.py`).

The dataset's metadata records which (`demonstrator_kind`).

Episodes are saved batch by batch: interrupt it and run the same command again to
resume; a run with other settings on the same dataset is refused (use --dataset or
--overwrite).

With `--env ID` it records a Gymnasium task instead, as a Minari dataset: one of the
task's own demonstrators (`mixreplay.tasks.demonstrators`: Gymnasium's LunarLander and
BipedalWalker heuristics, a PointMaze waypoint controller, MountainCar energy pumping),
episode i reset with seed --seed + i. The dataset is built in a hidden folder and
renamed into place when complete: an interrupted run leaves none, the same command
again finds it complete, other settings are refused (use --dataset or --overwrite).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import shutil
import sys
import time
from typing import Any

from mixreplay.demos import demonstrators
from mixreplay.demos.demonstrators import expert
from mixreplay.demos.demonstrators.humanlike import HumanLikeSettings, RandomKeySettings
from mixreplay.demos.demonstrators.path_follower import DemoSettings, generate, settings_dict
from mixreplay.env.core import EnvParams
from mixreplay.env.physics_planner import PlannerSettings
from mixreplay.fileio import check_dir_writable, disk_problem, memory_problem, os_error_line
from mixreplay.options import ConfigError, cli_overrides
from mixreplay.options import add_arguments as add_config_arguments
from mixreplay.tasks import demonstrators as task_demonstrators
from mixreplay.tasks.obstacle_nav.datasets import (
    DatasetError,
    EpisodeWriter,
    dataset_metadata,
    dataset_path,
    default_data_dir,
)

DEFAULT_DATASET = "mixreplay/scripted-v0"
DEFAULT_DATASETS = {"path": DEFAULT_DATASET, "expert": "mixreplay/expert-v0"}
BYTES_PER_BATCH_LAYOUT = 1024
"""A low estimate of the memory each layout of a batch takes (4,096 layouts at once
measured about 1 KB each), so only batches that surely cannot fit are refused."""
PREFIX = {"human-like": "human_", "random-keys": "random_"}
"""Option prefix of each demonstrator's own settings (--human-delay-min, ...)."""
OTHER_DEMONSTRATORS = tuple(n for n in demonstrators.DEMONSTRATORS if n != "path")
"""The `--demonstrator` values `_run_named_demonstrator` runs."""
TASK_DEMONSTRATORS = tuple(sorted({name for names in task_demonstrators.DEMONSTRATORS.values()
                                   for name in names}))
"""The `--demonstrator` values of the Gymnasium tasks (with --env)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `mixreplay demos`."""
    parser.add_argument("--count", type=int, default=100_000,
                        help="transitions to reach; whole episodes are kept (default: 100000)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the layout sequence and of the slips; with --env, episode "
                        "i is reset with seed SEED + i (default: 0)")
    parser.add_argument("--env", default=None, metavar="ID",
                        help="a Gymnasium task id to record a Minari dataset on with one of "
                        "its demonstrators (" + "; ".join(
                            f"{name}: {', '.join(ids)}" for name, ids in _task_names().items())
                        + "); without it, ObstacleNav")
    parser.add_argument("--demonstrator", default=None,
                        choices=("path", "expert", *OTHER_DEMONSTRATORS, *TASK_DEMONSTRATORS),
                        help="who demonstrates. ObstacleNav: path follows the hard-disk "
                        "oracle's path; expert plays the physics planner's keys; human-like, "
                        "noisy, random-keys (default: path; human-like with --like). With "
                        "--env: the task's own (heuristic, waypoint, energy; default: the "
                        "task's only one)")
    parser.add_argument("--noise", type=float, default=None, metavar="X",
                        help="with --env: standard deviation of Gaussian noise added to every "
                        "action before it is clipped to the action box (default: 0)")
    parser.add_argument("--dataset", default=None,
                        help="dataset id, [namespace/]name-vN (default: "
                        + ", ".join(f"{v} for {k}" for k, v in DEFAULT_DATASETS.items())
                        + "; mixreplay/DEMONSTRATOR-v0 for the others; with --env, "
                        "mixreplay/TASK-DEMONSTRATOR-v0, e.g. "
                        + task_dataset_id("LunarLanderContinuous-v3", "heuristic") + ")")
    parser.add_argument("--data-dir", default=None,
                        help="data directory (default: $MIXREPLAY_DATA_DIR or ./data)")
    parser.add_argument("--overwrite", action="store_true",
                        help="delete an existing dataset of that id first")
    parser.add_argument("--batch", type=int, default=256,
                        help="layouts played at once (default: 256)")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                        help="processes planning the next layouts (oracle or planner) while this "
                        "one plays and saves; 0 plans in this process (default: min(2, CPUs))")
    add_config_arguments(parser.add_argument_group("demonstrator settings"), DemoSettings)
    _add_named_demonstrator_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Generate (or resume) a scripted demonstration dataset."""
    if args.env is not None:
        return run_task(args)
    if args.noise is not None:
        print("error: --noise: adds noise to a task demonstrator's actions; needs --env",
              file=sys.stderr)
        return 2
    if args.demonstrator in TASK_DEMONSTRATORS:
        print(f"error: --demonstrator {args.demonstrator}: a Gymnasium task's demonstrator; "
              "give its task with --env (ObstacleNav's: "
              + ", ".join(("path", "expert", *OTHER_DEMONSTRATORS)) + ")", file=sys.stderr)
        return 2
    if _runs_named_demonstrator(args):
        return _run_named_demonstrator(args)
    try:
        settings = DemoSettings(**cli_overrides(args, DemoSettings))
        settings.validate()
    except ConfigError as e:
        print(f"error: --{str(e).split(':')[0].replace('_', '-')}: {e}", file=sys.stderr)
        return 2
    if args.count < 1:
        print(f"error: --count: must be >= 1, got {args.count}", file=sys.stderr)
        return 2
    if args.workers < 0:
        print(f"error: --workers: must be >= 0, got {args.workers}", file=sys.stderr)
        return 2
    if args.batch < 1:
        print(f"error: --batch: must be >= 1, got {args.batch}", file=sys.stderr)
        return 2
    problem = memory_problem(args.batch * BYTES_PER_BATCH_LAYOUT)
    if problem:
        print(f"error: --batch {args.batch}: {problem}", file=sys.stderr)
        return 2
    params = EnvParams()
    kind = args.demonstrator or "path"
    if args.dataset is None:
        args.dataset = DEFAULT_DATASETS[kind]
    metadata = {"operator": "scripted" if kind == "path" else "expert",
                "demonstrator": settings_dict(settings), "demonstrator_kind": kind,
                "layout_sequence_seed": args.seed}
    if kind == "expert":
        metadata["planner"] = dataclasses.asdict(PlannerSettings())
    data_dir = args.data_dir if args.data_dir is not None else default_data_dir()
    try:
        path = dataset_path(args.dataset, data_dir)
        have = 0
        if path.exists() and not args.overwrite:
            with contextlib.suppress(DatasetError):
                have = dataset_metadata(args.dataset, data_dir)["total_steps"]
        problem = disk_problem(check_dir_writable(path), args.count - have)
        if problem:
            print(f"error: --count {args.count}: {problem}", file=sys.stderr)
            return 2
        if args.overwrite and path.exists():
            shutil.rmtree(path)
        writer = EpisodeWriter(
            args.dataset, source="scripted", env_params=params, data_dir=data_dir, durable=False,
            metadata=metadata,
        )
    except DatasetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"error: --data-dir: {os_error_line(e)}", file=sys.stderr)
        return 2

    play = expert.generate if kind == "expert" else generate
    return write_with_progress(
        writer, args, path, kind,
        lambda progress: play(writer, args.count, args.seed, settings, params, batch=args.batch,
                              workers=args.workers, progress=progress))

# ------------------------------------------------------------- the named demonstrators
# `--demonstrator noisy|human-like|random-keys [--like ID]`: the demonstrators of the
# `demonstrators` registry other than the path follower. `--like mixreplay/human-NAME-v0`
# fits the human-like demonstrator to that recording first (`calibrate.fit`) and stores
# the fit in the new dataset's metadata under `calibration`.


def _add_named_demonstrator_arguments(parser: argparse.ArgumentParser) -> None:
    """`--like` and the option groups of the human-like and random-keys settings."""
    parser.add_argument("--like", default=None, metavar="ID",
                        help="fit the human-like demonstrator to this recording (a dataset "
                        "made with `mixreplay record`) and demonstrate with the fit")
    add_config_arguments(parser.add_argument_group("human-like settings"), HumanLikeSettings,
                         prefix=PREFIX["human-like"])
    add_config_arguments(parser.add_argument_group("random-keys settings"), RandomKeySettings,
                         prefix=PREFIX["random-keys"])
    from mixreplay.demos.demonstrators.calibrate import FitOptions

    add_config_arguments(parser.add_argument_group("calibration (with --like)"), FitOptions,
                         prefix="fit_")


def _runs_named_demonstrator(args: argparse.Namespace) -> bool:
    """Whether `_run_named_demonstrator` runs the command (another demonstrator, --like, or
    any of its options given; with the path follower or the expert those are then refused
    by name)."""
    from mixreplay.demos.demonstrators.calibrate import FitOptions

    return bool(args.demonstrator not in (None, "path", "expert") or args.like
                or cli_overrides(args, HumanLikeSettings, prefix=PREFIX["human-like"])
                or cli_overrides(args, RandomKeySettings, prefix=PREFIX["random-keys"])
                or cli_overrides(args, FitOptions, prefix="fit_"))


def default_dataset(name: str, like: str | None) -> str:
    """The default dataset id of a demonstrator (and of a fit to recording `like`)."""
    if like:
        base = like.split("/")[-1].rsplit("-v", 1)[0]
        base = base[len("human-"):] if base.startswith("human-") else base
        return f"mixreplay/human-like-{base}-v0"
    return f"mixreplay/{name}-v0"


def _settings(args: argparse.Namespace, name: str) -> Any:
    given = {n: cli_overrides(args, cls, prefix=p) for n, cls, p in (
        ("path", DemoSettings, ""), ("human-like", HumanLikeSettings, PREFIX["human-like"]),
        ("random-keys", RandomKeySettings, PREFIX["random-keys"]))}
    own = "path" if name in ("path", "noisy") else name
    for other, values in given.items():
        if other != own and values:
            field = next(iter(values))
            flag = "--" + (PREFIX.get(other, "") + field).replace("_", "-")
            raise ConfigError(f"{flag}: a {other} setting; not used by --demonstrator {name}")
    return demonstrators.make_settings(name, given[own])


def _calibrate(args, data_dir, path, params: EnvParams, base: HumanLikeSettings):
    """(settings, calibration dict): reused from the dataset when it was fitted to the
    same recording, else fitted now."""
    from mixreplay.demos.demonstrators import calibrate

    given = cli_overrides(args, HumanLikeSettings, prefix=PREFIX["human-like"])
    options = calibrate.FitOptions(**{"seed": args.seed,
                                      **cli_overrides(args, calibrate.FitOptions, prefix="fit_")})
    fitted = set(calibrate.FIT_FIELDS) | {"delay_max"}
    clash = sorted(fitted & set(given))
    if clash:
        flag = "--" + (PREFIX["human-like"] + clash[0]).replace("_", "-")
        raise ConfigError(f"{flag}: fitted by --like; leave it out")
    recorded = dataset_metadata(args.like, data_dir)
    if path.exists():
        stored = dataset_metadata(str(args.dataset), data_dir).get("calibration") or {}
        if (stored.get("like") == args.like
                and stored.get("recorded_episodes") == recorded["total_episodes"]):
            print(f"reusing the fit to {args.like} stored in {path}", flush=True)
            return HumanLikeSettings(**stored["settings"]), stored
    print(f"fitting the human-like demonstrator to {args.like} "
          f"({recorded['total_episodes']} episodes)...", flush=True)
    t0 = time.perf_counter()
    rec = calibrate.load_recording(args.like, data_dir, params, workers=args.workers)
    cal = calibrate.fit(rec, params, options, base)
    out = {"like": args.like, **cal.to_dict(), "seconds": round(time.perf_counter() - t0, 1)}
    print(f"fit: loss {cal.loss:.3g} after {cal.evaluations} simulations; "
          + ", ".join(f"{k}={getattr(cal.settings, k):.3g}" for k in calibrate.FIT_FIELDS),
          flush=True)
    return cal.settings, out


def _run_named_demonstrator(args: argparse.Namespace) -> int:
    """Generate (or resume) a dataset with a named demonstrator (optionally fitted)."""
    name = args.demonstrator or ("human-like" if args.like else "path")
    from mixreplay.demos.demonstrators.calibrate import FitOptions

    if cli_overrides(args, FitOptions, prefix="fit_") and not args.like:
        print("error: --fit-*: calibration options need --like", file=sys.stderr)
        return 2
    if args.like and name != "human-like":
        print(f"error: --like: fits the human-like demonstrator, not --demonstrator {name}",
              file=sys.stderr)
        return 2
    for flag, value, low in (("--count", args.count, 1), ("--workers", args.workers, 0),
                             ("--batch", args.batch, 1)):
        if value < low:
            print(f"error: {flag}: must be >= {low}, got {value}", file=sys.stderr)
            return 2
    params = EnvParams()
    data_dir = args.data_dir if args.data_dir is not None else default_data_dir()
    if args.dataset is None:
        args.dataset = default_dataset(name, args.like)
    try:
        settings = _settings(args, name)
        path = dataset_path(args.dataset, data_dir)
        if args.overwrite and path.exists():
            shutil.rmtree(path)
        meta: dict[str, Any] = {"operator": "scripted", "demonstrator_name": name,
                                "layout_sequence_seed": args.seed}
        if args.like:
            settings, meta["calibration"] = _calibrate(args, data_dir, path, params, settings)
        meta["demonstrator"] = dataclasses.asdict(settings)
        writer = EpisodeWriter(args.dataset, source="scripted", env_params=params,
                               data_dir=data_dir, durable=False, metadata=meta)
    except ConfigError as e:
        msg = str(e).removeprefix(f"demonstrator {name}: ")
        if not msg.startswith("--"):
            field = msg.split(":")[0]
            prefix = PREFIX.get(name, "")
            msg = f"--{(prefix + field).replace('_', '-')}: {msg}"
        print(f"error: {msg}", file=sys.stderr)
        return 2
    except DatasetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2

    return write_with_progress(
        writer, args, path, name,
        lambda progress: demonstrators.generate(name, writer, args.count, args.seed, settings,
                                                params, batch=args.batch,
                                                workers=args.workers, progress=progress))


def write_with_progress(writer: Any, args: argparse.Namespace, path: Any, name: str,
                        play: Any) -> int:
    """Run `play(progress)` into `writer` under a progress bar up to --count, close the
    writer, print the summary; the exit status (1 on an OS error: saved episodes stay)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    start_steps = writer.num_steps
    t0 = time.perf_counter()
    try:
        with Progress("[progress.description]{task.description}", BarColumn(),
                      MofNCompleteColumn(), TimeRemainingColumn(), transient=False) as bar:
            task = bar.add_task(f"{name} demos", total=args.count,
                                completed=min(start_steps, args.count))
            play(lambda n: bar.advance(task, n))
    except OSError as e:  # a full disk or a file-size limit: saved episodes stay
        print(f"error: {os_error_line(e)}", file=sys.stderr)
        return 1
    finally:
        writer.close()
    summary = {"dataset": args.dataset, "path": str(path), "episodes": writer.num_episodes,
               "transitions": writer.num_steps, "added": writer.num_steps - start_steps,
               "seconds": round(time.perf_counter() - t0, 2), "source": "scripted",
               "demonstrator": name}
    print(f"saved {summary['transitions']} transitions ({summary['episodes']} episodes) "
          f"to {path}")
    print(json.dumps(summary))
    return 0


# ------------------------------------------------------------- Gymnasium tasks (--env)
# `--env ID [--demonstrator NAME] [--noise X]`: one of `tasks.demonstrators`' policies
# on a Gymnasium task, recorded as a Minari dataset by `record_task.record`. Every
# refusal comes before anything is written.

OBSTACLE_NAV_ONLY = ("like", "batch", "workers")
"""Options of ObstacleNav's demonstrators that --env refuses when given."""


def _task_names() -> dict[str, list[str]]:
    """Each task demonstrator's name -> the task ids that have it (PointMaze ids shortened)."""
    out: dict[str, list[str]] = {}
    for task_id, names in task_demonstrators.DEMONSTRATORS.items():
        for name in names:
            ids = out.setdefault(name, [])
            if task_id in task_demonstrators.POINT_MAZES:
                if "PointMaze_*-v3" not in ids:
                    ids.append("PointMaze_*-v3")
            else:
                ids.append(task_id)
    return out


def task_dataset_id(task_id: str, name: str) -> str:
    """The default dataset id of demonstrator `name` on `task_id`."""
    base = task_id.rsplit("-v", 1)[0].lower()
    return f"mixreplay/{base}-{name}-v0"


def _task_refusal(args: argparse.Namespace, parser_defaults: dict[str, Any]) -> str | None:
    """Why `--env` cannot run as given (one line naming the option), or None."""
    import difflib

    import gymnasium as gym

    from mixreplay.demos.demonstrators.calibrate import FitOptions

    for cls, prefix in ((DemoSettings, ""), (HumanLikeSettings, PREFIX["human-like"]),
                        (RandomKeySettings, PREFIX["random-keys"]), (FitOptions, "fit_")):
        given = cli_overrides(args, cls, prefix=prefix)
        if given:
            flag = "--" + (prefix + next(iter(given))).replace("_", "-")
            return f"{flag}: an ObstacleNav demonstrator setting; not used with --env"
    for name in OBSTACLE_NAV_ONLY:
        if getattr(args, name) != parser_defaults[name]:
            return f"--{name}: an ObstacleNav option; not used with --env"
    task_id = args.env
    extra = task_demonstrators.missing_extra(task_id)
    if extra is not None:
        return (f"--env {task_id}: needs the {extra} extra, which is not installed: "
                f"pip install 'mixreplay[{extra}]'")
    task_demonstrators.register_robotics()
    if task_id not in gym.registry:
        close = difflib.get_close_matches(task_id, list(gym.registry), n=5, cutoff=0.6)
        hint = (f"close matches: {', '.join(close)}" if close else
                "tasks with a demonstrator: " + ", ".join(_task_names_flat()))
        return f"--env {task_id}: not a registered Gymnasium id ({hint})"
    have = task_demonstrators.demonstrators_for(task_id)
    if not have:
        return (f"--env {task_id}: has no demonstrator (tasks with one: "
                + ", ".join(_task_names_flat()) + ")")
    if args.demonstrator is None:
        if len(have) > 1:
            return f"--demonstrator: {task_id} has several, choose one of {', '.join(have)}"
        args.demonstrator = next(iter(have))
    if args.demonstrator not in have:
        return (f"--demonstrator {args.demonstrator}: {task_id} has: {', '.join(have)}")
    noise = 0.0 if args.noise is None else args.noise
    if not (noise >= 0.0 and noise < float("inf")):
        return f"--noise: must be a finite number >= 0, got {args.noise}"
    if args.count < 1:
        return f"--count: must be >= 1, got {args.count}"
    return None


def _task_names_flat() -> list[str]:
    return [i for ids in _task_names().values() for i in ids]


def _parser_defaults() -> dict[str, Any]:
    parser = argparse.ArgumentParser(add_help=False)
    add_arguments(parser)
    return {name: parser.get_default(name) for name in OBSTACLE_NAV_ONLY}


def run_task(args: argparse.Namespace) -> int:
    """Record a Gymnasium task demonstrator's episodes as a Minari dataset (--env)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from mixreplay.demos import record_task

    problem = _task_refusal(args, _parser_defaults())
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    task_id, name = args.env, args.demonstrator
    noise = 0.0 if args.noise is None else float(args.noise)
    if args.dataset is None:
        args.dataset = task_dataset_id(task_id, name)
    data_dir = args.data_dir if args.data_dir is not None else default_data_dir()
    try:
        path = dataset_path(args.dataset, data_dir)
        if path.exists() and not args.overwrite:
            want = {"env_id": task_id, "demonstrator_name": name, "episode_seed": args.seed,
                    "count": args.count,
                    "demonstrator": task_demonstrators.settings(name, noise)}
            if record_task.stored_settings(path) != want:
                print(f"error: --dataset {args.dataset}: {path} exists with other settings "
                      "(use --overwrite to replace it, or another --dataset)", file=sys.stderr)
                return 2
        problem = disk_problem(check_dir_writable(path), args.count)
        if problem:
            print(f"error: --count {args.count}: {problem}", file=sys.stderr)
            return 2
    except DatasetError as e:
        print(f"error: --dataset: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"error: --data-dir: {os_error_line(e)}", file=sys.stderr)
        return 2
    rule = task_demonstrators.SUCCESS[task_id]
    t0 = time.perf_counter()
    try:
        with Progress("[progress.description]{task.description}", BarColumn(),
                      MofNCompleteColumn(), TimeRemainingColumn(), transient=False) as bar:
            task = bar.add_task(f"{task_id} {name} demos", total=args.count)
            done = record_task.record(
                task_id, name, args.dataset, count=args.count, seed=args.seed, noise=noise,
                data_dir=data_dir, overwrite=args.overwrite, success=rule,
                progress=lambda n: bar.advance(task, n))
            bar.update(task, completed=args.count)
    except DatasetError as e:
        print(f"error: --dataset: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # a full disk or a file-size limit: no dataset is left half-made
        print(f"error: {os_error_line(e)}", file=sys.stderr)
        return 1
    summary = {"dataset": args.dataset, "path": str(done.path), "env": task_id,
               "episodes": done.episodes, "transitions": done.transitions,
               "added": done.added, "successes": done.successes,
               "success_rule": rule.describe(),
               "seconds": round(time.perf_counter() - t0, 2), "source": "scripted",
               "demonstrator": name, "noise": noise}
    if done.added == 0:
        print(f"{done.path} is complete already ({done.transitions} transitions, "
              f"{done.episodes} episodes): nothing to record")
    else:
        print(f"saved {done.transitions} transitions ({done.episodes} episodes, "
              f"{done.successes} successes) to {done.path}")
    print(json.dumps(summary))
    return 0
