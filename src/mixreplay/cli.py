"""`mixreplay` command line: one subcommand per stage of the study."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from mixreplay.errors import MixreplayError

# name -> (module, one-line summary). Each module defines `add_arguments(parser)`
# and `run(args) -> int`.
COMMANDS: dict[str, tuple[str, str]] = {
    "rollout": ("mixreplay.env.rollout",
                "Random-policy rollout over fixed layouts, with the oracle's bounds."),
    "record": ("mixreplay.demos.record_cli", "Record keyboard demonstrations in a pygame window."),
    "serve": ("mixreplay.demos.web.cli_serve",
              "Collect demonstrations in the browser: a page many people play at once."),
    "export-demos": ("mixreplay.demos.web.cli_export",
                     "Export the browser demonstrations as a Minari dataset."),
    "demos": ("mixreplay.demos.demos_cli", "Scripted demonstrations along the oracle's paths."),
    "explore": ("mixreplay.tasks.obstacle_nav.self_exploration",
                "Self-exploration: train online, save what it collected."),
    "study": ("mixreplay.study.cli", "The demonstration-ratio study, end to end."),
    "report": ("mixreplay.study.report.cli", "Figures, tables and claims from a study's results."),
    "episodes": ("mixreplay.tasks.obstacle_nav.episodes_cli",
                 "A checkpoint's evaluation episodes replayed, classified and drawn."),
}


def build_parser() -> argparse.ArgumentParser:
    """The full parser, every subcommand included."""
    parser = argparse.ArgumentParser(
        prog="mixreplay",
        description="Mix human demonstrations with self-exploration in experience replay.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module_name, summary) in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=summary, description=module.__doc__ or summary,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


INTERRUPTED = 130
"""Exit status after Ctrl-C (128 + SIGINT)."""


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `mixreplay` command."""
    from mixreplay.study.backends.pinned_workers import set_numerics_env

    set_numerics_env()  # before JAX starts: results do not depend on the caller's shell
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except MixreplayError as e:  # bad input or a refused state; anything else is a bug
        print(f"mixreplay {args.command}: error: {e}", file=sys.stderr)
        return 1
    except OSError as e:  # a folder or file the OS refuses: one line naming it
        where = f"{e.filename}: " if e.filename else ""
        print(f"mixreplay {args.command}: error: {where}{e.strerror or e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted; finished work is saved", file=sys.stderr)
        return INTERRUPTED


def entry() -> None:
    """The `mixreplay` command: `main`, then exit with its status."""
    status = main()
    if status == INTERRUPTED:
        # Exit now, with the conventional status: a normal interpreter shutdown with
        # XLA's threads still running can crash (SIGSEGV) after the work was saved.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(INTERRUPTED)
    sys.exit(status)


if __name__ == "__main__":
    entry()
