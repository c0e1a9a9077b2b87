"""One (p, seed) cell of the study: trained, checkpointed and evaluated, resumably.

`train_cell(job, report=None, *, data=None)` is the unit a backend distributes (in
any process). `data` (a `CellData`) may hand it the source datasets already in
memory (a Ray object store, say); otherwise it loads them from disk, once per
process: a worker running many cells keeps the datasets and mixed buffers it
loaded (checked against the study's digests on loading) for the next cells. The
cell's files are those of `study.run_folder`.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mixreplay.fileio import read_json, write_csv, write_json
from mixreplay.study.config import StudyConfig
from mixreplay.study.metrics import eval_metrics
from mixreplay.study.run_folder import (
    CELL_FILE,
    EVALUATION_CSV,
    RESULT_FILE,
    TIMING_FILE,
    TRAIN_STATE_FILE,
    TRAINING_CSV,
    CellData,
    CellJob,
    DatasetRef,
    StudyError,
    cell_finished,
    checkpoint_name,
    chunk_path,
    read_result,
)

Report = Callable[[dict[str, Any]], None]
"""Receives a cell's progress messages: {cell, episode, episodes, phase[, success_rate]}."""


def load_source(ref: DatasetRef) -> Any:
    """The transitions of a dataset, refusing if its content changed since the study began."""
    from mixreplay.data.mixing import transitions_digest
    from mixreplay.tasks.obstacle_nav.datasets import DatasetError, load_transitions

    if ref.kind != "mixreplay":
        from mixreplay.study.task_stages import load_task_source

        transitions = load_task_source(ref)
    else:
        try:
            transitions, _ = load_transitions(ref.dataset_id, data_dir=ref.data_dir)
        except DatasetError as e:
            raise StudyError(str(e)) from None
    if transitions_digest(transitions) != ref.digest:
        raise StudyError(
            f"dataset {ref.dataset_id!r} in {ref.data_dir}: its content changed since the "
            "study started; start a new run folder (or restore the dataset)"
        )
    return transitions


_LOADED: OrderedDict[tuple[Any, ...], Any] = OrderedDict()
"""What this process loaded for its cells: source datasets by (id, folder, digest),
mixed buffers by (file, its size and time, digests of their sources). Transitions
are never modified."""
_LOADED_MAX = 8  # entries kept (per-seed data: the most recent data seeds' sets)


def _process_cached(key: tuple[Any, ...], load: Callable[[], Any]) -> Any:
    if key in _LOADED:
        _LOADED.move_to_end(key)
        return _LOADED[key]
    value = _LOADED[key] = load()
    while len(_LOADED) > _LOADED_MAX:
        _LOADED.popitem(last=False)
    return value


def _file_id(path: Path) -> tuple[int, int] | None:
    """(size, modification time) of a file, None if missing: a file written again is
    loaded again."""
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_size, st.st_mtime_ns


def loaded_source(ref: DatasetRef) -> Any:
    """`load_source(ref)`, loaded (and digest-checked) once per process."""
    return _process_cached(("source", ref.dataset_id, ref.data_dir, ref.digest),
                           lambda: load_source(ref))


@dataclass
class _Cell:
    """What the steps of one cell's training share."""

    job: CellJob
    cfg: StudyConfig
    env_params: Any  # ObstacleNav's EnvParams, or the study's task (`tasks`)
    learner_cfg: Any  # LearnerConfig
    report: Report

    @property
    def host(self) -> bool:
        """True if the task steps in Python (a Gymnasium task), not in JAX."""
        return getattr(getattr(self.env_params, "spec", None), "kind", "jax") == "host"

    @property
    def dir(self) -> Path:
        return self.job.cell_dir

    def note(self, text: str) -> None:
        """A one-line notice for the user (e.g. what is recomputed, and why)."""
        self.report({"cell": self.job.name, "episode": 0, "episodes": self.cfg.episodes,
                     "phase": "note", "note": text})

    def tell(self, episode: int, phase: str, **extra: Any) -> None:
        self.report({"cell": self.job.name, "episode": episode,
                     "episodes": self.cfg.episodes, "phase": phase, **extra})


def train_cell(job: CellJob, report: Report | None = None, *,
               data: CellData | None = None) -> dict[str, Any]:
    """Train, checkpoint and evaluate one cell; resume from its last chunk; return result.json.

    Deterministic: the same job gives the same result whether run in one go or
    resumed after a kill at any point.
    """

    send = report or (lambda msg: None)
    if cell_finished(job):
        result = read_result(job.cell_dir)
        send({"cell": job.name, "episode": result["episodes"], "episodes": result["episodes"],
              "phase": "done"})
        return result
    started = time.time()
    cfg = StudyConfig.from_dict(job.config)
    cell = _Cell(job, cfg, cfg.cell_env(), cfg.learner_config(), send)
    _prepare_folder(cell)
    buffer, demo_buffer, mixed_fraction = _buffers(cell, data)
    state = _resume(cell, _initial_state(cell, buffer, demo_buffer))
    _train_chunks(cell, state)
    _write_episodes(cell)
    result = finish_cell(job, cfg, mixed_fraction)
    write_json(cell.dir / TIMING_FILE, {"wall_seconds_last_run": time.time() - started})
    (cell.dir / TRAIN_STATE_FILE).unlink(missing_ok=True)
    cell.tell(cfg.episodes, "done")
    return result


def compile_cell_programs(config: dict[str, Any], report: Report | None = None) -> int:
    """Compile the programs every cell of a study with `config` (StudyConfig.to_dict())
    runs: its training chunk, its evaluation with both policies and (ObstacleNav) the
    replay of its checkpoints' episodes, into the persistent compilation cache (nothing
    runs). A cell's process started afterwards with the same settings (and, like this
    one, pinned to one core) loads them instead of compiling them. The programs depend
    on the settings and the array shapes only, not on p, the seed or the data. Returns
    how many it compiled (0 unless mixing is 'buffer': the other mixings' buffer shapes
    are those of the datasets)."""
    import jax

    from mixreplay.data.replay import buffer_from_transitions
    from mixreplay.data.transition import FIELD_DTYPES, Transition
    from mixreplay.study.evaluate import _evaluate_jit
    from mixreplay.study.training_loop import train_episodes

    cfg = StudyConfig.from_dict(config)
    if not cfg.uses_mixed_buffer():
        return 0
    env_params = cfg.cell_env()
    if getattr(env_params, "spec", None) is not None and env_params.spec.kind == "host":
        return 0  # a host task's episodes run in Python: no training program to compile
    action_dim = env_params.spec.action.dim if hasattr(env_params, "spec") else 5
    n, dim = cfg.buffer_size, env_params.obs_dim
    shapes = {"obs": (n, dim), "next_obs": (n, dim), "action": (n, action_dim)}
    zeros = Transition(*(np.zeros(shapes.get(k, (n,)), FIELD_DTYPES[k])
                         for k in Transition._fields))
    room = cfg.episodes * _max_steps_of(env_params) if cfg.mode == "online" else 0
    job = CellJob("", 0.0, 0, config, DatasetRef("", None, ""), DatasetRef("", None, ""),
                  (), (), ())
    cell = _Cell(job, cfg, env_params, cfg.learner_config(), report or (lambda msg: None))
    state = _initial_state(cell, buffer_from_transitions(zeros, n + room), None)
    train_episodes.lower(state, cfg.evaluation_interval()).compile()
    seeds = jax.numpy.zeros(cfg.eval_layouts, jax.numpy.int32)  # as `evaluate` passes them
    for sampled in (False, True):
        _evaluate_jit.lower(state.learner.actor_params, seeds, env_params, cell.learner_cfg,
                            sampled).compile()
    if not (cfg.is_obstacle_nav() and cfg.max_steps is None):
        return 3
    from mixreplay.tasks.obstacle_nav.episodes import compile_replay

    compile_replay(state.learner.actor_params, len(cfg.checkpoint_episodes()),
                   cfg.eval_layouts, env_params,
                   cell.learner_cfg, cfg.eval_policy)
    return 4


def _prepare_folder(cell: _Cell) -> None:
    (cell.dir / "chunks").mkdir(parents=True, exist_ok=True)
    (cell.dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    write_json(cell.dir / CELL_FILE, {"fingerprint": cell.job.fingerprint()})


def _buffers(cell: _Cell, data: CellData | None) -> tuple[Any, Any, float | None]:
    """(replay buffer, demonstration buffer or None, realised demo fraction or None)."""
    from mixreplay.data.alignment import align
    from mixreplay.data.mixing import budgeted, load_mixed
    from mixreplay.data.replay import buffer_from_transitions

    job, cfg = cell.job, cell.cfg
    demos = data.demos if data is not None else loaded_source(job.demos)
    exploration = data.exploration if data is not None else loaded_source(job.exploration)
    demos = budgeted(demos, cfg.demo_budget)  # the study's axes (study.variants)
    if cfg.mixing_mode() == "priority":
        from mixreplay.data.priority import union_transitions

        union = union_transitions(align(demos, cfg.alignment), align(exploration, cfg.alignment))
        return buffer_from_transitions(union), None, None
    if not cfg.uses_mixed_buffer():
        return (buffer_from_transitions(align(exploration, cfg.alignment)),
                buffer_from_transitions(align(demos, cfg.alignment)), None)
    path = job.mixed_file
    mixed = (data.mixed.get(job.p) if data is not None else None) or _process_cached(
        ("mixed", str(path), _file_id(path), job.demos.digest, job.exploration.digest),
        lambda: load_mixed(path, demos, exploration))
    transitions = align(mixed.transitions, cfg.alignment)
    # Online cells append what they collect to the mixed buffer: room for all of it.
    room = cfg.episodes * _max_steps_of(cell.env_params) if cfg.mode == "online" else 0
    buffer = buffer_from_transitions(transitions, transitions.size + room)
    return buffer, None, mixed.demo_fraction


def _initial_state(cell: _Cell, buffer: Any, demo_buffer: Any) -> Any:
    import jax

    from mixreplay.study.training_loop import TrainConfig, init_train

    cfg = cell.cfg
    train_cfg = TrainConfig(
        episodes=cfg.episodes,
        update_schedule=cfg.update_schedule,
        updates_per_episode=cfg.updates_per_episode,
        update_every_steps=cfg.update_every_steps,
        learning_starts=cfg.learning_starts,
        mode=cfg.mode,
        batch_mixing=cfg.per_batch_mixing(),
        checkpoint_every=cfg.evaluation_interval(),
        buffer_capacity=buffer.capacity,
        ratio_schedule=cfg.schedule if cfg.mixing_mode() == "schedule" else None,
        priority=cfg.priority_config() if cfg.mixing_mode() == "priority" else None,
    )
    # Seed s gives the same initial networks at every ratio (common random numbers).
    key = jax.random.fold_in(jax.random.PRNGKey(cell.job.seed), 1)
    return init_train(key, train_cfg, cell.learner_cfg, cell.env_params, buffer, demo_buffer,
                      cell.job.p)


def _saved_part(cell: _Cell, state: Any) -> Any:
    """The part of the state saved after each chunk: fixed buffers never change, so
    they stay out of it."""
    if cell.cfg.mode == "fixed":
        return state.replace(buffer=None, demo_buffer=None)
    return state


def _resume(cell: _Cell, state: Any) -> Any:
    """The state after the last finished chunk (the initial one if none)."""
    from mixreplay.agent.checkpoint import CheckpointError
    from mixreplay.study.training_loop import load_train_state

    path = cell.dir / TRAIN_STATE_FILE
    if path.exists():
        try:
            restored = load_train_state(path, _saved_part(cell, state))
        except CheckpointError as e:
            # The chunks' checkpoints hold no optimiser state or buffer: start the cell
            # again (deterministic, so it ends with the same result).
            cell.note(f"{e}; restarting the cell from episode 0")
            path.unlink()
        else:
            if cell.cfg.mode == "fixed":
                restored = restored.replace(buffer=state.buffer, demo_buffer=state.demo_buffer)
            state = restored
    episodes_done = int(state.episode)
    every = cell.cfg.evaluation_interval()
    for episode in range(every, episodes_done + 1, every):
        if not chunk_path(cell.dir, episode).exists():
            raise StudyError(f"{cell.dir}: chunk {chunk_path(cell.dir, episode).name} missing "
                             "below the saved training state; delete the cell folder to "
                             "recompute it")
    cell.tell(episodes_done, "train")
    return state


def _train_chunks(cell: _Cell, state: Any) -> Any:
    from mixreplay.study.resumable_chunks import check_finite_losses, run_chunks
    from mixreplay.study.training_loop import save_train_state, train_episodes

    cfg = cell.cfg
    eval_layouts = _EvalLayouts.of(cell.job)
    metrics_of_last: dict[str, Any] = {}
    env = cell.env_params.make() if cell.host else None

    def write(state: Any, log: Any) -> None:
        metrics_of_last.update(_write_chunk(cell, state, log, eval_layouts))

    def run_chunk(state: Any) -> tuple[Any, Any]:
        if env is not None:
            from mixreplay.study.host_training_loop import train_host_episodes

            state, log = train_host_episodes(state, env, cfg.evaluation_interval())
        else:
            state, log = train_episodes(state, cfg.evaluation_interval())
        check_finite_losses(log, int(state.episode), f"cell {cell.job.name}")
        return state, log

    try:
        return run_chunks(
            state,
            finished=lambda s: int(s.episode) >= cfg.episodes,
            run_chunk=run_chunk,
            write_chunk=write,
            commit=lambda s, _: save_train_state(cell.dir / TRAIN_STATE_FILE,
                                                 _saved_part(cell, s)),
            progress=lambda s, _: cell.tell(int(s.episode), "train",
                                            success_rate=metrics_of_last["success_rate"]),
        )
    finally:
        if env is not None:
            env.close()


@dataclass(frozen=True)
class _EvalLayouts:
    """The fixed evaluation layouts, the oracle's and the physics planner's verdicts."""

    seeds: np.ndarray
    solvable: np.ndarray
    min_steps: np.ndarray
    physics_solved: np.ndarray | None
    best_steps: np.ndarray | None

    @classmethod
    def of(cls, job: CellJob) -> _EvalLayouts:
        planned = job.eval_physics_solved is not None
        return cls(np.asarray(job.eval_seeds, np.int32), np.asarray(job.eval_solvable, bool),
                   np.asarray(job.eval_min_steps, np.int64),
                   np.asarray(job.eval_physics_solved, bool) if planned else None,
                   np.asarray(job.eval_best_steps, np.int64) if planned else None)


def _write_chunk(cell: _Cell, state: Any, log: Any, layouts: _EvalLayouts) -> dict[str, Any]:
    """Checkpoint (every checkpoint_every episodes) and evaluate the state after a chunk
    with both policies; write the chunk record; return the deterministic metrics."""
    from mixreplay.agent.checkpoint import save_checkpoint
    from mixreplay.study.evaluate import evaluate

    job = cell.job
    episode = int(state.episode)
    checkpoint = digest = None
    if episode % cell.cfg.checkpoint_every == 0:
        checkpoint = checkpoint_name(episode)
        params = {"actor": state.learner.actor_params, "critic": state.learner.critic_params}
        digest = save_checkpoint(cell.dir / checkpoint, params, {
            "p": job.p, "seed": job.seed, "episode": episode, "updates": int(state.updates),
            "learner": cell.learner_cfg.to_dict(),
        })
    record: dict[str, Any] = {"episode": episode, "checkpoint": checkpoint,
                              "checkpoint_sha256": digest, "updates": int(state.updates)}
    for policy, suffix in (("deterministic", ""), ("sampled", "_sampled")):
        if cell.host:
            from mixreplay.study.evaluate import evaluate_policy

            evaluation = evaluate_policy(state.learner.actor_params, layouts.seeds,
                                         cell.env_params, cell.learner_cfg, policy=policy)
        else:
            evaluation = evaluate(state.learner.actor_params, layouts.seeds, cell.env_params,
                                  cell.learner_cfg, policy=policy)
        success = np.asarray(evaluation.success, bool)
        steps = np.asarray(evaluation.steps, np.int64)
        record[f"eval{suffix}"] = eval_metrics(success, steps, layouts.solvable,
                                               layouts.min_steps, layouts.physics_solved,
                                               layouts.best_steps).to_dict()
        record[f"eval_layouts{suffix}"] = {"success": success.tolist(), "steps": steps.tolist()}
        if not cell.cfg.is_obstacle_nav():
            # Mean return beside success and steps (ObstacleNav's records stay as they were).
            returns = np.asarray(evaluation.episode_return, np.float64)
            record[f"eval{suffix}"]["mean_return"] = float(returns.mean())
            record[f"eval_layouts{suffix}"]["return"] = returns.tolist()
    record["train_log"] = {k: np.asarray(v).tolist() for k, v in log._asdict().items()}
    write_json(chunk_path(cell.dir, episode), record)
    return record["eval"]


def _write_episodes(cell: _Cell) -> None:
    """ObstacleNav: the cell's evaluation episodes at every checkpoint, replayed with the
    study's headline policy and classified (`tasks.obstacle_nav.episodes.write_cell_episodes`), for
    the report's section on where and how the agent fails. Written before result.json,
    so a cell killed in between writes them again."""
    from mixreplay.tasks.obstacle_nav.episodes import write_cell_episodes

    if not (cell.cfg.is_obstacle_nav() and cell.cfg.max_steps is None):
        return  # the replays run ObstacleNav's layouts at its own episode limit
    saved = [(episode, str(read_json(chunk_path(cell.dir, episode), "chunk",
                                     error=StudyError)["checkpoint_sha256"]))
             for episode in cell.cfg.checkpoint_episodes()]
    try:
        write_cell_episodes(cell.dir, saved, cell.job.eval_seeds, cell.learner_cfg,
                            cell.cfg.eval_policy)
    except StudyError as e:  # the report replays them itself and says what is wrong
        cell.note(f"evaluation episodes not kept for the report: {e}")


def finish_cell(job: CellJob, cfg: StudyConfig, mixed_fraction: float | None) -> dict[str, Any]:
    """Gather the chunks into training.csv, evaluation.csv and (last) result.json."""
    chunks = [read_json(chunk_path(job.cell_dir, ep), "chunk", error=StudyError)
              for ep in cfg.eval_episodes()]
    evaluation = [{"episode": c["episode"], "checkpoint": c["checkpoint"],
                   "checkpoint_sha256": c["checkpoint_sha256"], "updates": c["updates"],
                   **c["eval"], **{f"{k}_sampled": v for k, v in c["eval_sampled"].items()}}
                  for c in chunks]
    train_rows = [row for c in chunks for row in _training_rows(c)]
    demo_fractions = [r["demo_fraction"] for r in train_rows if r["demo_fraction"] is not None]
    write_csv(job.cell_dir / TRAINING_CSV, train_rows)
    write_csv(job.cell_dir / EVALUATION_CSV,
              [{"p": job.p, "seed": job.seed, **e} for e in evaluation])
    result = {
        "cell": job.name, "p": job.p, "seed": job.seed, "fingerprint": job.fingerprint(),
        "episodes": cfg.episodes, "eval_layouts": len(job.eval_seeds),
        "mixed_demo_fraction": mixed_fraction,
        "train_demo_fraction": float(np.mean(demo_fractions)) if demo_fractions else None,
        "train_success_last_100": float(np.mean([r["success"] for r in train_rows[-100:]])),
        "evaluation": evaluation,
    }
    write_json(job.cell_dir / RESULT_FILE, result)
    return read_result(job.cell_dir)


def _training_rows(chunk: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per episode of a chunk's training log."""
    log = chunk["train_log"]
    n = len(log["episode_return"])
    first = chunk["episode"] - n + 1
    return [{"episode": first + i, **{k: log[k][i] for k in log}} for i in range(n)]


def _max_steps_of(task: Any) -> int:
    """The episode limit of ObstacleNav's EnvParams or of a task."""
    spec = getattr(task, "spec", None)
    return int(spec.max_steps if spec is not None else task.max_steps)
