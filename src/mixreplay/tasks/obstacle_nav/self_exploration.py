"""Self-exploration stage: train a learner from scratch online and keep what it collected.

Trains a fresh learner online (TrainConfig mode 'online'), keeps every transition it
collected, in order, until --transitions, and saves them as the self-exploration
Minari dataset, with the final agent's checkpoint (and its hash in the dataset's
metadata). Prints the agent's success rate and mean steps on the fixed evaluation
layouts. Interrupt it at any time: the run resumes from its last finished chunk and
ends with the same result as an uninterrupted one.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from mixreplay import options as cfgmod
from mixreplay.agent.checkpoint import save_checkpoint
from mixreplay.agent.ddpg import LearnerConfig
from mixreplay.data.transition import FIELD_DTYPES, Transition
from mixreplay.env.core import EnvParams
from mixreplay.errors import MixreplayError
from mixreplay.fileio import atomic_write_bytes, read_json, to_json_safe, write_json
from mixreplay.study.config import MAX_EVAL_SEEDS, check_learner_memory
from mixreplay.study.metrics import EvalMetrics, eval_metrics
from mixreplay.study.preflight import check_output_dir
from mixreplay.study.training_loop import TrainConfig

DEFAULT_DATASET = "mixreplay/self-exploration-v0"
AGENT_FILE = "agent.msgpack"
PROGRESS_FILE = "progress.json"


@dataclasses.dataclass
class ExploreResult:
    """What the stage produced."""

    dataset_dir: Path
    checkpoint: Path
    agent_sha256: str
    episodes: int
    updates: int
    transitions_collected: int
    success_rate: float  # % of evaluation layouts solved
    mean_steps: float  # over the solved ones (NaN if none; see study.metrics)
    eval_layouts: int
    solvable_layouts: int  # of the evaluation layouts, by the oracle
    success_rate_solvable: float  # % of the solvable ones solved (NaN if none is solvable)


class ExploreError(MixreplayError, ValueError):
    """The exploration stage cannot run as asked; the message says why."""


@dataclasses.dataclass
class _Collected:
    """How far a (possibly resumed) exploration run got: committed chunks, transitions."""

    chunks: int = 0
    collected: int = 0
    history: list[dict[str, Any]] = dataclasses.field(default_factory=list)


def _history_entry(state: Any, log: Any, collected: int) -> dict[str, Any]:
    return {
        "episodes": int(state.episode),
        "updates": int(state.updates),
        "collected": collected,
        "train_success": float(np.mean(log.success)),
        "mean_return": float(np.mean(log.episode_return)),
        "critic_loss": float(np.nanmean(log.critic_loss)) if log.updates.any() else None,
    }


def _state_file(chunks: int) -> str:
    return f"train_state-{chunks:05d}.msgpack"


def _chunk_file(work_dir: Path, index: int) -> Path:
    return work_dir / f"chunk-{index:05d}.safetensors"


def _save_chunk(path: Path, tr: Transition) -> None:
    from safetensors.numpy import save

    arrays = {
        k: np.ascontiguousarray(np.asarray(v, FIELD_DTYPES[k]).astype(
            np.uint8 if FIELD_DTYPES[k] is np.bool_ else FIELD_DTYPES[k]))
        for k, v in zip(Transition._fields, tr, strict=True)
    }
    atomic_write_bytes(path, save(arrays))


def _load_chunk(path: Path) -> Transition:
    from safetensors.numpy import load

    try:
        arrays = load(path.read_bytes())
        return Transition(
            *(arrays[k].astype(FIELD_DTYPES[k]) for k in Transition._fields)
        )
    except Exception as e:
        raise ExploreError(f"{path}: unreadable collected-transitions chunk ({e})") from e


def run_explore(
    *,
    transitions: int = 100_000,
    seed: int = 0,
    train_cfg: TrainConfig | None = None,
    learner_cfg: LearnerConfig | None = None,
    env_params: EnvParams | None = None,
    dataset_id: str = DEFAULT_DATASET,
    data_dir: str | os.PathLike | None = None,
    work_dir: str | os.PathLike = "runs/explore",
    eval_layouts: int = 100,
    overwrite: bool = False,
    progress: bool = True,
) -> ExploreResult:
    """Train online from scratch until `transitions` are collected; save dataset and agent.

    `work_dir` holds the resumable state (training state after each chunk and the
    transitions collected so far); the dataset goes to `data_dir/dataset_id` with the
    final agent's checkpoint saved beside it (and a copy in `work_dir`).
    """
    env_params = env_params or EnvParams()
    train_cfg = train_cfg or TrainConfig()
    learner_cfg = learner_cfg or LearnerConfig()
    _check_settings(transitions, train_cfg, learner_cfg, dataset_id, data_dir, overwrite)

    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    run_key = {
        "transitions": transitions,
        "seed": seed,
        "train_config": train_cfg.to_dict(),
        "learner_config": learner_cfg.to_dict(),
        "env_params": env_params.to_dict(),
    }
    state, done = _start_or_resume(work, run_key, seed, train_cfg, learner_cfg, env_params)
    state = _train_in_chunks(state, done, work, run_key, transitions, train_cfg, progress)
    data = _collected_transitions(work, done.chunks, transitions)
    metrics = _evaluate_agent(state, eval_layouts, env_params, learner_cfg)
    meta = {
        "seed": seed,
        "train_episodes": int(state.episode),
        "train_updates": int(state.updates),
        "transitions_collected": done.collected,
        "train_config": train_cfg.to_dict(),
        "learner_config": learner_cfg.to_dict(),
        "eval_layouts": eval_layouts,
        "eval_success_rate": metrics.success_rate,
        "eval_mean_steps": metrics.mean_steps,
        "eval_solvable_layouts": metrics.solvable_layouts,
        "eval_success_rate_solvable": metrics.success_rate_solvable,
    }
    out_dir, checkpoint, digest = _save_dataset_and_agent(
        work, state, data, meta, dataset_id, env_params, data_dir, overwrite)
    return ExploreResult(
        dataset_dir=out_dir,
        checkpoint=checkpoint,
        agent_sha256=digest,
        episodes=int(state.episode),
        updates=int(state.updates),
        transitions_collected=done.collected,
        success_rate=metrics.success_rate,
        mean_steps=metrics.mean_steps,
        eval_layouts=eval_layouts,
        solvable_layouts=metrics.solvable_layouts,
        success_rate_solvable=metrics.success_rate_solvable,
    )


def _check_settings(transitions: int, train_cfg: TrainConfig, learner_cfg: LearnerConfig,
                    dataset_id: str, data_dir: str | os.PathLike | None,
                    overwrite: bool) -> None:
    """Refuse settings the stage cannot run with, and an existing dataset (unless
    `overwrite`), before anything is trained."""
    from mixreplay.data.datasets import dataset_path

    if transitions < 1:
        raise ValueError(f"--transitions: must be at least 1, got {transitions}")
    if train_cfg.mode != "online":
        raise ValueError("--mode: the self-exploration stage trains online (mode 'online')")
    if train_cfg.batch_mixing != "none":
        raise ValueError("--batch-mixing: self-exploration has no demonstrations to mix ('none')")
    train_cfg.validate()
    learner_cfg.validate()
    final_dir = dataset_path(dataset_id, data_dir)
    if final_dir.exists() and not overwrite:
        raise FileExistsError(
            f"{final_dir}: dataset already exists (pass --overwrite to replace it)"
        )


def _start_or_resume(work: Path, run_key: dict[str, Any], seed: int, train_cfg: TrainConfig,
                     learner_cfg: LearnerConfig, env_params: EnvParams
                     ) -> tuple[Any, _Collected]:
    """The fresh training state of `seed`, or the one `work` holds from an interrupted run
    of the same settings (with how far it got); a run of other settings is refused."""
    import jax

    from mixreplay.study.training_loop import init_train, load_train_state

    template = init_train(jax.random.PRNGKey(seed), train_cfg, learner_cfg, env_params)
    progress_path = work / PROGRESS_FILE
    if not progress_path.exists():
        return template, _Collected()
    saved = read_json(progress_path, "exploration progress", error=ExploreError)
    if saved.get("run") != to_json_safe(run_key):
        raise ExploreError(
            f"{work}: holds a different exploration run (other settings); "
            "use another --out or delete it"
        )
    done = _Collected(int(saved["chunks"]), int(saved["collected"]),
                      list(saved.get("history", [])))
    return load_train_state(work / _state_file(done.chunks), template), done


def _train_in_chunks(state: Any, done: _Collected, work: Path, run_key: dict[str, Any],
                     transitions: int, train_cfg: TrainConfig, progress: bool) -> Any:
    """Train and collect, checkpoint_every episodes per chunk, until `transitions` are
    collected; each chunk's transitions, the state after it and the progress record are
    saved (in that order), so an interrupted run resumes from its last finished chunk.
    Updates `done`; returns the final state."""
    from mixreplay.study.resumable_chunks import check_finite_losses, run_chunks
    from mixreplay.study.training_loop import (
        collect_episodes,
        flatten_collected,
        save_train_state,
    )

    progress_path = work / PROGRESS_FILE

    def write_chunk(state: Any, chunk: tuple[Any, Transition]) -> None:
        _save_chunk(_chunk_file(work, done.chunks), chunk[1])

    def commit(state: Any, chunk: tuple[Any, Transition]) -> None:
        # The state first, then the progress record that commits chunk and state.
        log, flat = chunk
        save_train_state(work / _state_file(done.chunks + 1), state)
        done.chunks += 1
        done.collected += flat.size
        done.history.append(_history_entry(state, log, done.collected))
        write_json(progress_path, {
            "run": run_key, "chunks": done.chunks, "collected": done.collected,
            "episodes": int(state.episode), "updates": int(state.updates),
            "history": done.history}, indent=1, sort_keys=False, trailing_newline=False)
        (work / _state_file(done.chunks - 1)).unlink(missing_ok=True)

    def run_chunk(state: Any) -> tuple[Any, tuple[Any, Transition]]:
        state, log, collected, active = collect_episodes(state, train_cfg.checkpoint_every)
        check_finite_losses(log, int(state.episode), "self-exploration")
        return state, (log, flatten_collected(collected, active))

    bar = _progress(progress, transitions)
    try:
        if bar is not None:
            task = bar.add_task(
                "self-exploration", total=transitions, completed=min(done.collected, transitions)
            )

        def show(state: Any, chunk: tuple[Any, Transition]) -> None:
            if bar is not None:
                bar.update(
                    task,
                    completed=min(done.collected, transitions),
                    description=(
                        f"self-exploration  ep {int(state.episode)}  "
                        f"train success {100 * float(np.mean(chunk[0].success)):.0f}%"
                    ),
                )

        return run_chunks(state, finished=lambda _: done.collected >= transitions,
                          run_chunk=run_chunk, write_chunk=write_chunk, commit=commit,
                          progress=show)
    finally:
        if bar is not None:
            bar.stop()


def _collected_transitions(work: Path, chunks: int, transitions: int) -> Transition:
    """The first `transitions` transitions of the saved chunks, in the order collected."""
    data = Transition.concatenate([_load_chunk(_chunk_file(work, i)) for i in range(chunks)])
    return data.take(np.arange(transitions))


def _evaluate_agent(state: Any, eval_layouts: int, env_params: EnvParams,
                    learner_cfg: LearnerConfig) -> EvalMetrics:
    """The trained agent's metrics on the fixed evaluation layouts (`study.metrics`)."""
    from mixreplay.env.hard_disk_oracle import plan_seeds
    from mixreplay.study.evaluate import eval_layout_seeds, evaluate

    seeds = eval_layout_seeds(eval_layouts)
    result = evaluate(state.learner.actor_params, seeds, env_params, learner_cfg)
    success = np.asarray(result.success, bool)
    plans = plan_seeds(seeds, env_params)
    return eval_metrics(success, np.asarray(result.steps),
                        np.array([p.solvable for p in plans], bool),
                        np.array([p.min_steps for p in plans]))


def _save_dataset_and_agent(work: Path, state: Any, data: Transition, meta: dict[str, Any],
                            dataset_id: str, env_params: EnvParams,
                            data_dir: str | os.PathLike | None, overwrite: bool
                            ) -> tuple[Path, Path, str]:
    """Save the agent's checkpoint in `work`, write the dataset (its metadata naming the
    checkpoint and its hash) and copy the checkpoint beside it; returns (dataset folder,
    checkpoint there, the agent's sha256)."""
    from mixreplay.tasks.obstacle_nav.datasets import write_transitions

    work_ckpt = work / AGENT_FILE
    digest = save_checkpoint(work_ckpt, state.learner.actor_params, {**meta, "kind": "actor"})
    out_dir = write_transitions(
        dataset_id,
        data,
        source="self-exploration",
        metadata={**meta, "agent_sha256": digest, "agent_checkpoint": AGENT_FILE},
        env_params=env_params,
        data_dir=data_dir,
        overwrite=overwrite,
    )
    checkpoint = Path(out_dir) / AGENT_FILE
    atomic_write_bytes(checkpoint, work_ckpt.read_bytes())
    return Path(out_dir), checkpoint, digest


def _progress(enabled: bool, total: int):
    if not enabled:
        return None
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    bar = Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),
    )
    bar.start()
    return bar


# ----------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `mixreplay explore`."""
    parser.add_argument("--transitions", type=int, default=100_000,
                        help="Transitions to collect and keep (default: 100000)")
    parser.add_argument("--seed", type=int, default=0, help="Seed of the run (default: 0)")
    parser.add_argument("--dataset", default=DEFAULT_DATASET,
                        help=f"Minari dataset id to write (default: {DEFAULT_DATASET})")
    parser.add_argument("--data-dir", default=None,
                        help="Datasets folder (default: $MIXREPLAY_DATA_DIR or ./data)")
    parser.add_argument("--out", default=None,
                        help="Folder for the resumable state (default: runs/explore-seedS)")
    parser.add_argument("--eval-layouts", type=int, default=100,
                        help="Fixed evaluation layouts for the final report (default: 100)")
    parser.add_argument("--overwrite", action="store_true",
                        help="Replace an existing dataset of the same id")
    train = parser.add_argument_group("training (TrainConfig)")
    cfgmod.add_arguments(train, TrainConfig)
    learner = parser.add_argument_group("learner (LearnerConfig)")
    cfgmod.add_arguments(learner, LearnerConfig)


def _from_options(cls: type, values: dict[str, Any]) -> Any:
    """`cls` from command-line values; errors name the option (--lr), not the field."""
    try:
        return cfgmod.from_mapping(cls, values, where="--")
    except ValueError as e:
        text = str(e)
        prefix = f"{cls.__name__}."
        if text.startswith(prefix):
            name, _, rest = text[len(prefix):].partition(":")
            text = f"--{name.replace('_', '-')}:{rest}"
        raise cfgmod.ConfigError(text) from None


def run(args: argparse.Namespace) -> int:
    """Run the stage from parsed arguments; prints the evaluation figures."""
    try:
        over = cfgmod.cli_overrides(args, TrainConfig)
        if "episodes" in over:
            raise cfgmod.ConfigError(
                "--episodes: does not apply to explore (it runs until --transitions)"
            )
        train_cfg = _from_options(TrainConfig, over)
        learner_cfg = _from_options(LearnerConfig, cfgmod.cli_overrides(args, LearnerConfig))
        check_learner_memory(learner_cfg, "--hidden")
        if not 1 <= args.eval_layouts <= MAX_EVAL_SEEDS:
            raise cfgmod.ConfigError(f"--eval-layouts: must be in [1, {MAX_EVAL_SEEDS}]")
        out = args.out or f"runs/explore-seed{args.seed}"
        # The outputs before the training: a bad folder is refused now, not after it.
        check_output_dir(out, "--out", error=ExploreError)
        from mixreplay.data.datasets import default_data_dir

        check_output_dir(args.data_dir or default_data_dir(), "--data-dir", error=ExploreError)
        res = run_explore(
            transitions=args.transitions,
            seed=args.seed,
            train_cfg=train_cfg,
            learner_cfg=learner_cfg,
            dataset_id=args.dataset,
            data_dir=args.data_dir,
            work_dir=out,
            eval_layouts=args.eval_layouts,
            overwrite=args.overwrite,
            progress=sys.stderr.isatty() or os.environ.get("MIXREPLAY_PROGRESS") == "1",
        )
    except (MixreplayError, ValueError, FileExistsError) as e:
        print(f"mixreplay explore: error: {e}", file=sys.stderr)
        return 2
    _print_result(res)
    return 0


def _print_result(res: ExploreResult) -> None:
    """Where the dataset and agent went, how long it trained, how well the agent does."""
    print(f"dataset: {res.dataset_dir}")
    print(f"agent checkpoint: {res.checkpoint} (sha256 {res.agent_sha256})")
    print(f"trained: {res.episodes} episodes, {res.updates} updates, "
          f"{res.transitions_collected} transitions collected")
    steps = (f"mean steps to goal {res.mean_steps:.2f}" if math.isfinite(res.mean_steps)
             else "no successes, so no mean steps to goal")
    print(f"evaluation on {res.eval_layouts} fixed layouts: success {res.success_rate:.1f}%, "
          f"{steps}")
    if math.isfinite(res.success_rate_solvable):
        print(f"  on the {res.solvable_layouts} solvable ones (oracle): success "
              f"{res.success_rate_solvable:.1f}%")
