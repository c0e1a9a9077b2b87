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

from mixreplay.data.datasets import (
    DatasetError,
    EpisodeWriter,
    dataset_metadata,
    dataset_path,
    default_data_dir,
)
from mixreplay.demos import demonstrators
from mixreplay.demos.demonstrators import expert
from mixreplay.demos.demonstrators.humanlike import HumanLikeSettings, RandomKeySettings
from mixreplay.demos.demonstrators.path_follower import DemoSettings, generate, settings_dict
from mixreplay.env.core import EnvParams
from mixreplay.env.physics_planner import PlannerSettings
from mixreplay.fileio import check_dir_writable, disk_problem, memory_problem, os_error_line
from mixreplay.options import ConfigError, cli_overrides
from mixreplay.options import add_arguments as add_config_arguments

DEFAULT_DATASET = "mixreplay/scripted-v0"
DEFAULT_DATASETS = {"path": DEFAULT_DATASET, "expert": "mixreplay/expert-v0"}
BYTES_PER_BATCH_LAYOUT = 1024
"""A low estimate of the memory each layout of a batch takes (4,096 layouts at once
measured about 1 KB each), so only batches that surely cannot fit are refused."""
PREFIX = {"human-like": "human_", "random-keys": "random_"}
"""Option prefix of each demonstrator's own settings (--human-delay-min, ...)."""
OTHER_DEMONSTRATORS = tuple(n for n in demonstrators.DEMONSTRATORS if n != "path")
"""The `--demonstrator` values `_run_named_demonstrator` runs."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `mixreplay demos`."""
    parser.add_argument("--count", type=int, default=100_000,
                        help="transitions to reach; whole episodes are kept (default: 100000)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the layout sequence and of the slips (default: 0)")
    parser.add_argument("--demonstrator", default=None,
                        choices=("path", "expert", *OTHER_DEMONSTRATORS),
                        help="who presses the keys: path follows the hard-disk oracle's path; "
                        "expert plays the physics planner's keys; human-like, noisy, "
                        "random-keys (default: path; human-like with --like)")
    parser.add_argument("--dataset", default=None,
                        help="dataset id, [namespace/]name-vN (default: "
                        + ", ".join(f"{v} for {k}" for k, v in DEFAULT_DATASETS.items())
                        + "; mixreplay/DEMONSTRATOR-v0 for the others)")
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
