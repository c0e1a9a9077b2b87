"""Record keyboard demonstrations in a pygame window.

Hold the arrow keys or WASD to push the agent (gold) to the goal (red) around the
obstacles (black); two orthogonal keys give a diagonal, no key is the no-op. Each
episode starts with your first direction key and runs at a fixed step rate. Space
pauses, R restarts the episode (not saved), Backspace discards the last saved episode,
Esc, Q or closing the window quits. Every finished episode is on disk before the next
starts; running the command again appends to the same dataset and continues the layout
sequence. It needs a display (a desktop, DISPLAY or WAYLAND_DISPLAY, or a
virtual X server such as `xvfb-run -a mixreplay record ...`): SDL's headless drivers,
which show no window, are refused.

With `--env ID` it plays a Gymnasium task that declares a key map instead
(`task_recorder.KEY_MAPS`: LunarLanderContinuous, MountainCarContinuous, PointMaze) and
saves a Minari dataset, rebuilt and renamed into place after every finished episode.
"""

from __future__ import annotations

import argparse
import os
import sys

from mixreplay.fileio import check_dir_writable, os_error_line
from mixreplay.tasks.obstacle_nav.datasets import (
    DatasetError,
    EpisodeWriter,
    dataset_path,
    default_data_dir,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `mixreplay record`."""
    parser.add_argument("--operator", required=True,
                        help="your name; stored with every episode")
    parser.add_argument("--dataset", default=None,
                        help="dataset id, [namespace/]name-vN "
                        "(default: mixreplay/human-OPERATOR-v0)")
    parser.add_argument("--target", type=int, default=100_000,
                        help="transitions to collect in the dataset (default: 100000)")
    parser.add_argument("--fps", type=float, default=None,
                        help="environment steps per second (default: 10; with --env, the "
                        "task's render rate)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the layout sequence (default: 0)")
    parser.add_argument("--data-dir", default=None,
                        help="data directory (default: $MIXREPLAY_DATA_DIR or ./data)")
    parser.add_argument("--env", default=None, metavar="ID",
                        help="play a Gymnasium task with a key map instead of ObstacleNav "
                        "(LunarLanderContinuous-v3, MountainCarContinuous-v0, "
                        "PointMaze_*-v3), recorded as a Minari dataset (default dataset: "
                        "mixreplay/human-OPERATOR-TASK-v0; episode i is reset with seed "
                        "SEED + i)")


def run(args: argparse.Namespace) -> int:
    """Open the window and record until the target or quit; print where the data went."""
    from mixreplay.demos.recorder import (
        HEADLESS_ENV,
        NoDisplayError,
        Recorder,
        open_window,
        operator_slug,
        run_window,
    )

    operator = (args.operator or "").strip()
    if not operator:
        print("error: --operator: give a non-empty name", file=sys.stderr)
        return 2
    if args.env is not None:
        return _run_task(args, operator)
    if args.fps is None:
        args.fps = 10.0
    if not args.fps > 0 or args.fps > 240:
        print(f"error: --fps: must be in (0, 240], got {args.fps}", file=sys.stderr)
        return 2
    if args.target < 1:
        print(f"error: --target: must be >= 1, got {args.target}", file=sys.stderr)
        return 2
    dataset = args.dataset or f"mixreplay/human-{operator_slug(operator)}-v0"
    data_dir = args.data_dir if args.data_dir is not None else default_data_dir()
    try:
        check_dir_writable(dataset_path(dataset, data_dir))
    except DatasetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"error: --data-dir: {os_error_line(e)}", file=sys.stderr)
        return 2
    title = f"mixreplay record: {operator}"
    try:  # the window first: no dataset is created for a window nobody can see
        screen = open_window(title, allow_headless=os.environ.get(HEADLESS_ENV) == "1")
    except NoDisplayError as e:
        print(f"error: record needs a display to show its window: {e}. Run it in a desktop "
              "desktop, set DISPLAY (X11) or WAYLAND_DISPLAY to a running display, or start "
              "it under a virtual X server: xvfb-run -a mixreplay record ...", file=sys.stderr)
        return 2
    try:
        writer = EpisodeWriter(
            dataset, source="human", data_dir=data_dir,
            metadata={"operator": operator, "layout_sequence_seed": args.seed},
        )
    except (DatasetError, OSError) as e:
        _close_window()
        line = os_error_line(e) if isinstance(e, OSError) else str(e)
        print(f"error: {line}", file=sys.stderr)
        return 2
    try:
        recorder = Recorder(writer, operator=operator, seed=args.seed, target=args.target,
                            fps=args.fps)
        if recorder.target_reached:
            _close_window()
            print(f"dataset {dataset} already holds {writer.num_steps} >= {args.target} "
                  "transitions; raise --target to record more")
        else:
            print(f"recording into {writer.path} ({writer.num_steps} transitions so far)",
                  flush=True)
            run_window(recorder, title=title, screen=screen)
        print(recorder.summary(), flush=True)
    except OSError as e:  # a full disk while saving: the episodes saved before stay
        _close_window()
        print(f"error: {os_error_line(e)}", file=sys.stderr)
        return 1
    finally:
        writer.close()
    return 0


def _close_window() -> None:
    import pygame

    pygame.display.quit()


def _run_task(args: argparse.Namespace, operator: str) -> int:
    """`record --env ID`: the keyboard recorder on a Gymnasium task with a key map."""
    from mixreplay.demos.recorder import (
        HEADLESS_ENV,
        NoDisplayError,
        open_window,
        operator_slug,
        run_window,
    )
    from mixreplay.demos.task_recorder import KEY_MAPS, TaskRecorder, default_dataset
    from mixreplay.tasks import demonstrators

    extra = demonstrators.missing_extra(args.env)
    if extra is not None:
        print(f"error: --env {args.env}: needs the {extra} extra, which is not installed: "
              f"pip install 'mixreplay[{extra}]'", file=sys.stderr)
        return 2
    if args.env not in KEY_MAPS:
        print(f"error: --env {args.env}: no key map; tasks with one: "
              + ", ".join(k for k in KEY_MAPS if "Dense" not in k), file=sys.stderr)
        return 2
    fps = args.fps
    if fps is not None and not 0 < fps <= 240:
        print(f"error: --fps: must be in (0, 240], got {args.fps}", file=sys.stderr)
        return 2
    if args.target < 1:
        print(f"error: --target: must be >= 1, got {args.target}", file=sys.stderr)
        return 2
    dataset = args.dataset or default_dataset(args.env, operator_slug(operator))
    data_dir = args.data_dir if args.data_dir is not None else default_data_dir()
    try:
        check_dir_writable(dataset_path(dataset, data_dir))
    except DatasetError as e:
        print(f"error: --dataset: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"error: --data-dir: {os_error_line(e)}", file=sys.stderr)
        return 2
    title = f"mixreplay record: {operator} on {args.env}"
    try:
        screen = open_window(title, allow_headless=os.environ.get(HEADLESS_ENV) == "1")
    except NoDisplayError as e:
        print(f"error: record needs a display to show its window: {e}. Set DISPLAY (X11) "
              "or WAYLAND_DISPLAY, or run it under a virtual X server: xvfb-run -a "
              "mixreplay record ...", file=sys.stderr)
        return 2
    try:
        recorder = TaskRecorder(args.env, dataset, operator=operator, data_dir=data_dir,
                                seed=args.seed, target=args.target, fps=fps)
    except (DatasetError, OSError) as e:
        _close_window()
        print(f"error: {os_error_line(e) if isinstance(e, OSError) else e}", file=sys.stderr)
        return 2
    try:
        if recorder.target_reached:
            _close_window()
            print(f"dataset {dataset} already holds {recorder.steps_saved} >= {args.target} "
                  "transitions; raise --target to record more")
        else:
            print(f"recording into {recorder.path} ({recorder.steps_saved} transitions so "
                  "far)", flush=True)
            run_window(recorder, title=title, screen=screen)
        print(recorder.summary(), flush=True)
    except OSError as e:
        _close_window()
        print(f"error: {os_error_line(e)}", file=sys.stderr)
        return 1
    finally:
        recorder.close()
    return 0
