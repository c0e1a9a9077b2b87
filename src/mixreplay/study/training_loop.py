"""The one training loop: episodes in a JAX task, a JAX replay buffer, learner updates.

The task is any `tasks.jax_task.JaxTask` (ObstacleNav's `EnvParams` stand for ObstacleNav).
Each episode is a `lax.scan` over the task's `max_steps` steps with an `active` mask
after the episode ends (so "1,000 episodes" is exact), followed by its learner
updates: `updates_per_episode` of them (schedule 'per_episode'), or one per
`update_every_steps` environment steps (schedule 'every_steps', openai/maddpg's one
update per 100 steps). The step schedule counts the environment steps since the last
update slot in the state and, after each episode, runs floor((since + steps) / K)
updates, carrying the remainder: over a run, the updates after the episode that ends at
step t total floor(t / K), exactly as openai/maddpg's `train_step % 100 == 0` counted
over all env steps, the episode-end step included: its episodes are always 25 steps
(MPE's simple scenario has no `done`), so every 4th episode end is such a step and an
update at the episode end is the same thing. Our episodes end early at the goal, so a
slot that falls inside an episode is taken at that episode's end (the rest of the
episode acts with the pre-update actor) instead of mid-way; the number of updates per
environment step is the same. As in openai/maddpg, a slot reached while the online
buffer holds fewer than `learning_starts` transitions is skipped, not deferred.

`train_episodes` scans over episodes inside one jitted call, so a run advances in
chunks (e.g. 100 episodes = one checkpoint): the caller shows progress and saves a
`TrainState` between chunks, and a resumed run equals an uninterrupted one bit for bit.

Two modes. 'online': the agent appends its own experience to its ring buffer and
samples from it (self-exploration, docs/specification.md §1 step 1). 'fixed': the paper's
study, the agent still acts every episode (its return and success are logged) but
samples only from the buffer it was given and never appends.

The whole run is a pure function of a key and its swept values (`run_cell`), so it
can be vmapped over seeds and ratios.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

import flax.serialization
import jax
import jax.numpy as jnp
from flax import struct

from mixreplay.agent.checkpoint import CheckpointError, atomic_write_bytes, sha256_bytes
from mixreplay.agent.ddpg import LearnerConfig, LearnerState, act, init_learner, update
from mixreplay.data.priority import (
    PriorityConfig,
    PriorityState,
    priority_init,
    priority_sample,
    priority_update,
)
from mixreplay.data.replay import (
    ReplayBuffer,
    buffer_add,
    buffer_init,
    buffer_sample,
    sample_two_sources,
)
from mixreplay.data.schedule import RatioSchedule, schedule_p
from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF, Transition
from mixreplay.tasks.jax_task import JaxTask
from mixreplay.tasks.obstacle_nav import EnvParams, as_task

if TYPE_CHECKING:
    from mixreplay.tasks.gymnasium_task import GymnasiumTask


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """How a learner is trained: episodes, updates, replay and exploration."""

    episodes: int = 1000
    """Training episodes of a run (each at most max_steps environment steps)."""
    update_schedule: Literal["per_episode", "every_steps"] = "per_episode"
    """'per_episode': updates_per_episode updates after every episode; 'every_steps': one
    update per update_every_steps environment steps (openai/maddpg), taken at episode ends."""
    updates_per_episode: int = 1
    """Schedule 'per_episode': learner updates after every episode (25 = one per step of a
    full episode, which over-fits, see the README)."""
    update_every_steps: int = 100
    """Schedule 'every_steps': environment steps per learner update, K (openai/maddpg: 100,
    i.e. one update per 4 full episodes of 25 steps)."""
    learning_starts: int = 1024
    """Online mode: no updates until the agent's own buffer holds this many transitions
    (openai/maddpg: batch x episode length = 25,600)."""
    buffer_capacity: int = 100_000
    """Slots of the agent's own ring buffer (online mode)."""
    mode: Literal["online", "fixed"] = "online"
    """'online': append own experience and learn from it (self-exploration); 'fixed': the
    paper's study, sample only from the given buffer and never append."""
    batch_mixing: Literal["none", "bernoulli", "exact"] = "none"
    """Per-batch two-source mixing with ratio p: 'none' samples one buffer (the paper's
    buffer-level mixture), 'bernoulli' draws each sample from the demonstrations with
    probability p, 'exact' takes round(p * batch) from them."""
    checkpoint_every: int = 100
    """Episodes per chunk: a checkpoint (and saved training state) after each."""
    explore_noise: Literal["gumbel", "none"] = "gumbel"
    """Acting while training: 'gumbel' samples the actor's Gumbel-softmax (MADDPG); 'none'
    acts with the deterministic softmax."""
    epsilon: float = 0.0
    """Probability of pressing one uniformly random key instead of the actor's action, per
    step (0 = MADDPG)."""
    ratio_schedule: RatioSchedule | None = None
    """Per-batch mixing with p changing over training (data.schedule): the updates after
    episode e use p(e) instead of the state's p (needs batch_mixing 'exact' or
    'bernoulli'); None: the constant p."""
    priority: PriorityConfig | None = None
    """Proportional prioritised replay over the given buffer (the union of both sources,
    data.priority), with importance-weighted critic updates; None: uniform sampling.
    Needs mode 'fixed' and batch_mixing 'none'."""

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        checks = {
            "episodes": self.episodes >= 1,
            "update_schedule": self.update_schedule in ("per_episode", "every_steps"),
            "updates_per_episode": self.updates_per_episode >= 0,
            "update_every_steps": self.update_every_steps >= 1,
            "learning_starts": self.learning_starts >= 1,
            "buffer_capacity": self.buffer_capacity >= 1,
            "mode": self.mode in ("online", "fixed"),
            "batch_mixing": self.batch_mixing in ("none", "bernoulli", "exact"),
            "checkpoint_every": self.checkpoint_every >= 1,
            "explore_noise": self.explore_noise in ("gumbel", "none"),
            "epsilon": 0.0 <= self.epsilon <= 1.0,
            "ratio_schedule": self.ratio_schedule is None or self.batch_mixing != "none",
            "priority": self.priority is None or (self.mode == "fixed"
                                                  and self.batch_mixing == "none"),
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"TrainConfig.{name}: invalid value {getattr(self, name)!r}")
        if self.ratio_schedule is not None:
            self.ratio_schedule.check(where="TrainConfig.ratio_schedule.")
        if self.priority is not None:
            self.priority.check(where="TrainConfig.priority.")

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python view (for metadata and JSON); the schedule and the priorities
        only when set."""
        d = dataclasses.asdict(self)
        for name in ("ratio_schedule", "priority"):
            if d[name] is None:
                d.pop(name)
        return d


@struct.dataclass
class TrainState:
    """A run between chunks: learner, buffers, ratio, key and counters (configs static)."""

    learner: LearnerState
    buffer: ReplayBuffer  # online: the agent's own ring; fixed: the given buffer
    demo_buffer: ReplayBuffer | None  # second source for per-batch mixing, else None
    p: jax.Array  # () float32, demonstration ratio of per-batch mixing
    key: jax.Array  # PRNG key of the next episode
    episode: jax.Array  # () int32, episodes done
    env_steps: jax.Array  # () int32, environment steps done (active ones)
    updates: jax.Array  # () int32, learner updates done
    steps_since_update: jax.Array  # () int32, env steps since the last update slot
    train_cfg: TrainConfig = struct.field(pytree_node=False)
    task: JaxTask | GymnasiumTask = struct.field(pytree_node=False)
    priorities: PriorityState | None = None  # prioritised replay: q of every buffer slot


class EpisodeLog(NamedTuple):
    """One entry per episode (leading axis: episodes of the chunk)."""

    episode_return: jax.Array  # float32, sum of rewards of the episode
    success: jax.Array  # bool, a success by the task's rule (ObstacleNav: reached the goal)
    steps: jax.Array  # int32, environment steps of the episode
    updates: jax.Array  # int32, learner updates done after it (0 before learning starts)
    critic_loss: jax.Array  # float32, mean over those updates (NaN if none)
    actor_loss: jax.Array  # float32, mean over those updates (NaN if none)
    q_mean: jax.Array  # float32, mean Q(s, a) of the batches (NaN if none)
    demo_fraction: jax.Array  # float32, realised demo fraction of the batches (NaN if none)


def init_train(
    key: jax.Array,
    train_cfg: TrainConfig,
    learner_cfg: LearnerConfig,
    task: JaxTask | EnvParams | GymnasiumTask,
    buffer: ReplayBuffer | None = None,
    demo_buffer: ReplayBuffer | None = None,
    p: float | jax.Array = 0.0,
) -> TrainState:
    """A fresh run on `task`. Online mode starts from `buffer` or an empty one; fixed mode
    needs it.

    `task` is a JAX task (run with `train_episodes`) or a host task, a
    `tasks.gymnasium_task.GymnasiumTask` (run with `study.host_training_loop`): the state
    needs only its spec (observation width, action space, episode limit, success rule).

    `demo_buffer` and `p` are used only with `batch_mixing` 'bernoulli' or 'exact'.
    Pure and vmappable over `key`, `p` and the buffers.
    """
    train_cfg.validate()
    learner_cfg.validate()
    if train_cfg.mode == "fixed" and buffer is None:
        raise ValueError("TrainConfig.mode 'fixed' needs a buffer to sample from")
    if train_cfg.batch_mixing != "none" and demo_buffer is None:
        raise ValueError(
            f"TrainConfig.batch_mixing {train_cfg.batch_mixing!r} needs a demonstration buffer"
        )
    task = as_task(task)
    action = task.spec.action
    if buffer is None:
        buffer = buffer_init(train_cfg.buffer_capacity, task.obs_dim, action.dim)
    if train_cfg.batch_mixing == "none":
        demo_buffer = None
    key_learner, key_run = jax.random.split(key)
    return TrainState(
        learner=init_learner(key_learner, task.obs_dim, learner_cfg, action),
        buffer=buffer,
        demo_buffer=demo_buffer,
        p=jnp.asarray(p, jnp.float32),
        key=key_run,
        episode=jnp.int32(0),
        env_steps=jnp.int32(0),
        updates=jnp.int32(0),
        steps_since_update=jnp.int32(0),
        train_cfg=train_cfg,
        task=task,
        priorities=None if train_cfg.priority is None else priority_init(buffer.capacity),
    )


def rollout_episode(
    key: jax.Array,
    actor_params: Any,
    learner_cfg: LearnerConfig,
    task: JaxTask | EnvParams,
    explore: bool,
    epsilon: float = 0.0,
) -> tuple[Transition, jax.Array, jax.Array]:
    """One episode from a start drawn from `key`: (transitions (T, ...), active (T,),
    success (T,): the steps the task's rule counts as a success).

    T = the task's max_steps; steps after the episode ended are padding (active False).
    """
    task = as_task(task)
    space = task.spec.action
    key_reset, key_steps = jax.random.split(key)
    obs, env_state = task.reset(key_reset)

    def body(carry, step_key):
        obs, env_state, active = carry
        key_act, key_eps, key_key, key_env = jax.random.split(step_key, 4)
        action = act(actor_params, obs, key_act, explore, learner_cfg, space)
        if epsilon > 0:
            action = jnp.where(jax.random.uniform(key_eps) < epsilon,
                               _random_action(key_key, space), action)
        next_obs, next_state, reward, terminated, truncated, success = task.step(
            key_env, env_state, action
        )
        tr = Transition(
            obs=obs,
            action=action.astype(jnp.float32),
            reward=reward.astype(jnp.float32),
            next_obs=next_obs,
            terminated=terminated,
            truncated=truncated,
            source=jnp.int8(SOURCE_SELF),
        )
        still = active & ~(terminated | truncated)
        return (next_obs, next_state, still), (tr, active, success)

    _, (trs, active, success) = jax.lax.scan(
        body, (obs, env_state, jnp.bool_(True)), jax.random.split(key_steps, task.max_steps)
    )
    return trs, active, success


def _random_action(key: jax.Array, space: Any) -> jax.Array:
    """Epsilon's random action: one key pressed (keys), uniform in the bounds (box)."""
    if space.kind == "keys":
        return jax.nn.one_hot(jax.random.randint(key, (), 0, space.dim), space.dim)
    return jax.random.uniform(key, (space.dim,), jnp.float32, jnp.asarray(space.low),
                              jnp.asarray(space.high))


def _sample(key: jax.Array, state: TrainState, batch_size: int) -> Transition:
    if state.demo_buffer is None:
        return buffer_sample(key, state.buffer, batch_size)
    cfg = state.train_cfg
    p = state.p
    if cfg.ratio_schedule is not None:
        # The updates after episode e (0-based; `episode` counts the episodes before it).
        p = schedule_p(cfg.ratio_schedule, state.episode, cfg.episodes)
    return sample_two_sources(key, state.buffer, state.demo_buffer, p, batch_size,
                              cfg.batch_mixing)


def _update_count(state: TrainState, steps: jax.Array) -> tuple[Any, int, jax.Array]:
    """(updates due after this episode, their static maximum, new steps_since_update).

    The count is a Python int for 'per_episode', a traced int32 for 'every_steps'.
    """
    cfg = state.train_cfg
    if cfg.update_schedule == "per_episode":
        return cfg.updates_per_episode, cfg.updates_per_episode, state.steps_since_update
    k = cfg.update_every_steps
    since = state.steps_since_update + steps
    return since // k, (k - 1 + state.task.spec.max_steps) // k, since % k


def _learn(
    state: TrainState, key: jax.Array, count: Any, n_max: int
) -> tuple[TrainState, dict[str, jax.Array]]:
    """`count` learner updates (an int, or a traced int32 of at most `n_max`)."""
    cfg = state.train_cfg
    n = n_max
    batch_size = state.learner.cfg.batch_size
    metric_names = ("critic_loss", "actor_loss", "q_mean", "demo_fraction")
    nan_metrics = {m: jnp.float32(jnp.nan) for m in metric_names}

    # The carry: the learner and, with prioritised replay, the slots' priorities.
    def one_update(carry, k):
        learner, priorities = carry
        key_sample, key_update = jax.random.split(k)
        if priorities is None:
            batch = _sample(key_sample, state, batch_size)
            learner, metrics = update(learner, batch, key_update)
        else:
            idx, weights = priority_sample(key_sample, priorities, batch_size,
                                           cfg.priority.beta)
            batch = jax.tree.map(lambda a: a[idx], state.buffer.data)
            learner, metrics = update(learner, batch, key_update, weights)
            priorities = priority_update(priorities, idx, metrics["td_abs"],
                                         batch.source == SOURCE_DEMO, cfg.priority)
        return (learner, priorities), {m: metrics[m] for m in metric_names}

    def masked_update(carry, x):
        i, k = x
        return jax.lax.cond(i < count, one_update, lambda c, _: (c, nan_metrics), carry, k)

    def do_updates(carry):
        keys = jax.random.split(key, n)
        if isinstance(count, int):
            carry, metrics = jax.lax.scan(one_update, carry, keys)
        else:
            carry, metrics = jax.lax.scan(masked_update, carry, (jnp.arange(n), keys))
        done = jnp.asarray(count, jnp.int32)
        return carry, {m: jnp.nanmean(v) for m, v in metrics.items()}, done

    def skip(carry):
        return carry, dict(nan_metrics), jnp.int32(0)

    carry = (state.learner, state.priorities)
    if n == 0:
        carry, metrics, done = skip(carry)
    elif cfg.mode == "fixed":
        carry, metrics, done = do_updates(carry)
    else:
        carry, metrics, done = jax.lax.cond(
            state.buffer.size >= cfg.learning_starts, do_updates, skip, carry
        )
    learner, priorities = carry
    state = state.replace(learner=learner, priorities=priorities, updates=state.updates + done)
    return state, {**metrics, "updates": done}


def _episode(state: TrainState, _: Any, collect: bool):
    cfg = state.train_cfg
    key_next, key_roll, key_learn = jax.random.split(state.key, 3)
    trs, active, success = rollout_episode(
        key_roll,
        state.learner.actor_params,
        state.learner.cfg,
        state.task,
        explore=cfg.explore_noise == "gumbel",
        epsilon=cfg.epsilon,
    )
    state, log = finish_episode(state, trs, active, success, key_next, key_learn)
    return state, ((log, trs, active) if collect else log)


def episode_keys(state: TrainState) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The keys of the state's next episode: (the key after it, its rollout's, its
    learner updates')."""
    key_next, key_roll, key_learn = jax.random.split(state.key, 3)
    return key_next, key_roll, key_learn


def finish_episode(state: TrainState, trs: Transition, active: jax.Array, success: jax.Array,
                   key_next: jax.Array, key_learn: jax.Array) -> tuple[TrainState, EpisodeLog]:
    """What follows an episode's rollout: its transitions into the online buffer, the
    updates due, the counters and its log entry. `trs`, `active` and `success` have the
    leading axis max_steps (a host task's episode, padded, goes through here too)."""
    cfg = state.train_cfg
    steps = jnp.sum(active, dtype=jnp.int32)
    buffer = buffer_add(state.buffer, trs, active) if cfg.mode == "online" else state.buffer
    count, n_max, since = _update_count(state, steps)
    state = state.replace(buffer=buffer, key=key_next, env_steps=state.env_steps + steps,
                          steps_since_update=since)
    state, metrics = _learn(state, key_learn, count, n_max)
    state = state.replace(episode=state.episode + 1)
    episode_return = jnp.sum(jnp.where(active, trs.reward, 0.0))
    log = EpisodeLog(
        episode_return=episode_return,
        success=state.task.spec.success.decide_episode(
            jnp.any(active & success), jnp.any(active & trs.terminated), episode_return),
        steps=steps,
        updates=metrics["updates"],
        critic_loss=metrics["critic_loss"],
        actor_loss=metrics["actor_loss"],
        q_mean=metrics["q_mean"],
        demo_fraction=metrics["demo_fraction"],
    )
    return state, log


@functools.partial(jax.jit, static_argnums=1)
def train_episodes(state: TrainState, num_episodes: int) -> tuple[TrainState, EpisodeLog]:
    """Advance `state` by `num_episodes` (static) episodes: (state, EpisodeLog).

    Jitted, one compilation per (configs, num_episodes); vmappable over states.
    """
    return jax.lax.scan(lambda s, x: _episode(s, x, False), state, None, length=num_episodes)


@functools.partial(jax.jit, static_argnums=1)
def collect_episodes(
    state: TrainState, num_episodes: int
) -> tuple[TrainState, EpisodeLog, Transition, jax.Array]:
    """`train_episodes`, also returning every step: (state, log, trs, active).

    `trs` is a Transition with leading axes (num_episodes, max_steps) and `active` (bool,
    same axes) marks the real steps; `flatten_collected` turns them into the collected
    transitions in order.
    """
    state, (log, trs, active) = jax.lax.scan(
        lambda s, x: _episode(s, x, True), state, None, length=num_episodes
    )
    return state, log, trs, active


def flatten_collected(trs: Transition, active: jax.Array) -> Transition:
    """The real transitions of `collect_episodes` output, in collection order (NumPy)."""
    import numpy as np

    mask = np.asarray(active).reshape(-1)
    return Transition(
        *(np.asarray(f).reshape((mask.shape[0],) + np.shape(f)[2:])[mask] for f in trs)
    ).to_numpy()


def run_cell(
    key: jax.Array,
    p: float | jax.Array,
    train_cfg: TrainConfig,
    learner_cfg: LearnerConfig,
    task: JaxTask | EnvParams,
    buffer: ReplayBuffer | None = None,
    demo_buffer: ReplayBuffer | None = None,
    num_episodes: int | None = None,
) -> tuple[TrainState, EpisodeLog]:
    """A whole run as one pure function of (key, p, buffers): vmap it over seeds and ratios.

    Example: `jax.vmap(lambda k, p, b: run_cell(k, p, tc, lc, ep, b))(keys, ps, bufs)`.
    """
    state = init_train(key, train_cfg, learner_cfg, task, buffer, demo_buffer, p)
    return train_episodes(state, train_cfg.episodes if num_episodes is None else num_episodes)


def save_train_state(path: str | Path, state: TrainState) -> str:
    """Save a TrainState (flax msgpack, atomic); returns its sha256."""
    data = flax.serialization.to_bytes(state)
    atomic_write_bytes(path, data)
    return sha256_bytes(data)


def load_train_state(path: str | Path, template: TrainState) -> TrainState:
    """Restore a TrainState saved by `save_train_state` into `template`'s structure.

    `template` is `init_train(...)` with the same configs and buffer shapes.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise CheckpointError(f"{path}: cannot read training state ({e.strerror})") from e
    try:
        state = flax.serialization.from_bytes(template, data)
    except Exception as e:
        raise CheckpointError(f"{path}: training state does not match this run ({e})") from e
    for a, b in zip(jax.tree.leaves(template), jax.tree.leaves(state), strict=True):
        if jnp.shape(a) != jnp.shape(b):
            raise CheckpointError(
                f"{path}: training state has an array of shape {jnp.shape(b)}, expected "
                f"{jnp.shape(a)} (different configuration?)"
            )
    return state
