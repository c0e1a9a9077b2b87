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
import os
import shutil
import sys

from mixreplay.data.datasets import (
    DatasetError,
    EpisodeWriter,
    dataset_metadata,
    dataset_path,
    default_data_dir,
)
from mixreplay.demos import cli_demonstrators
from mixreplay.demos.demonstrators import expert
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


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `mixreplay demos`."""
    parser.add_argument("--count", type=int, default=100_000,
                        help="transitions to reach; whole episodes are kept (default: 100000)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the layout sequence and of the slips (default: 0)")
    parser.add_argument("--demonstrator", default=None,
                        choices=("path", "expert", *cli_demonstrators.OTHER_DEMONSTRATORS),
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
    cli_demonstrators.add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Generate (or resume) a scripted demonstration dataset."""
    if cli_demonstrators.handles(args):
        return cli_demonstrators.run(args)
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
    return cli_demonstrators.write_with_progress(
        writer, args, path, kind,
        lambda progress: play(writer, args.count, args.seed, settings, params, batch=args.batch,
                              workers=args.workers, progress=progress))
