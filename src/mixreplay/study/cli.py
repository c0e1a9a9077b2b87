"""`mixreplay study`: the whole demonstration-ratio study into one run folder.

Stages: self-exploration dataset (unless --exploration), scripted demonstrations
(unless --demos, e.g. a human recording from `mixreplay record`), one mixed buffer per
ratio, training of every (p, seed) cell with a checkpoint every --checkpoint-every
episodes, evaluation of every checkpoint, the report. Stages already in the run
folder are reused; a killed study, run again with the same command, resumes where it
stopped and ends with the same results. Settings come from --preset, then --config
FILE.toml, then the options below; all are checked before anything runs.

Study axes besides p (`study.variants`): --variants quality,alignment,budget (or
[[variant]] tables in --config) runs the (p, seed) grid once per variant, each in
variants/NAME/ of the run folder, sharing every stage it can; the report then has one
set of curves per variant, a cross-variant table and two more claims.
"""

from __future__ import annotations

import argparse
import sys

from mixreplay.errors import MixreplayError
from mixreplay.options import ConfigError, cli_overrides
from mixreplay.options import add_arguments as add_config_arguments
from mixreplay.study.config import PRESETS, StudyConfig


def add_arguments_study(parser: argparse.ArgumentParser) -> None:
    """Options of `mixreplay study`."""
    parser.add_argument("--preset", choices=list(PRESETS), default="default",
                        help="Starting settings: paper = p in {0, 0.5, 1} x 10 seeds; default "
                             "= {0, 0.25, 0.5, 0.75, 1} x 5 seeds; quick = 2 ratios x 2 seeds, "
                             "fewer episodes; mountaincar (gymnax's, JAX-native), lunar "
                             "(LunarLanderContinuous-v3), pointmaze (PointMaze_UMaze-v3): the "
                             "study on those tasks with their scripted demonstrator and a "
                             "TD3 learner (default: default)")
    parser.add_argument("--config", metavar="FILE.toml", default=None,
                        help="TOML file of settings (keys as below, with underscores; optional "
                             "[learner] table), applied over the preset")
    parser.add_argument("--out", required=True, help="Run folder, e.g. runs/NAME")
    parser.add_argument("--reuse-changed", action="store_true",
                        help="Resume a run folder made by other code, library versions or "
                             "CPU (named in the warning), reusing its results as they are")
    parser.add_argument("--variants", metavar="ITEM,...", default=None,
                        help="Study axes besides p: run the (p, seed) grid once per variant, "
                             "each in variants/NAME/. Items: an axis (quality = expert, path, "
                             "human-like, noisy, random-keys; alignment = as-recorded, "
                             "nearest-key, canonical; budget = budget-1k, budget-10k, "
                             "budget-100k), a variant's name (preset, or a [[variant]] of "
                             "--config), or names joined by '+' (one variant combining them). "
                             "Default: the --config file's [[variant]] tables, if any")
    parser.add_argument("--no-report", action="store_true",
                        help="Skip the report at the end (make it later with `mixreplay report`)")
    add_config_arguments(parser.add_argument_group("study settings (StudyConfig)"), StudyConfig)


def run_study_cmd(args: argparse.Namespace) -> int:
    """Build the config (refusing bad values before anything runs), then run the study."""
    from mixreplay.study.runner import run_study
    from mixreplay.study.variants import load_study

    try:
        cfg, variants = load_study(args.preset, args.config, cli_overrides(args, StudyConfig),
                                   getattr(args, "variants", None))
    except ConfigError as e:
        print(f"mixreplay study: error: {e}", file=sys.stderr)
        return 2
    try:
        out = run_study(cfg, args.out, make_report=not args.no_report,
                        reuse_changed=args.reuse_changed, variants=variants)
    except MixreplayError as e:  # study, dataset, mixing and checkpoint errors name their file
        print(f"mixreplay study: error: {e}", file=sys.stderr)
        return 1
    except OSError as e:  # e.g. a full disk, in this process or a worker: names the file
        from mixreplay.fileio import os_error_line

        print(f"mixreplay study: error: {os_error_line(e)}", file=sys.stderr)
        return 1
    print(f"study finished: {out}")
    if not args.no_report:
        print(f"report: {out / 'report' / 'report.md'}")
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `mixreplay study` (the cli.COMMANDS entry point)."""
    add_arguments_study(parser)


run = run_study_cmd


def main(argv: list[str] | None = None) -> int:
    """`python -m mixreplay.study.cli ...`: the study command on its own."""
    parser = argparse.ArgumentParser(prog="mixreplay study", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
