"""The training loop for host tasks: episodes stepped in Python, everything else jitted.

A host task (`tasks.gymnasium_task.GymnasiumTask`) steps its Gymnasium environment in
Python, so its episodes cannot be a `lax.scan` as in `study.training_loop`. The rest of
an episode is the JAX loop's own: `init_train` makes the state, `episode_keys` splits its
key exactly as `train_episodes` does, and one jitted `finish_episode` call per episode
adds the transitions to the buffer, runs the updates due, advances the counters and
gives the log entry.

Per episode, from its rollout key `key_roll` (split as the JAX rollout splits it into a
reset key and a steps key):

- the reset seed: `jax.random.randint(key_reset, (), 0, HOST_TRAIN_SEEDS)`, an int in
  [0, 2**30) (`study.evaluate.host_eval_seeds` lies in [2**30, 2**31), so no training
  episode starts where an evaluation episode does);
- step t's key: `split(key_steps, max_steps)[t]`, split into (act, epsilon, random
  action, unused) keys as the JAX rollout splits its step key; the action is the actor's
  (`ddpg.act`, with exploration noise when `TrainConfig.explore_noise` is 'gumbel': for a
  Box actor, its Gaussian noise), replaced by a uniform action in the bounds with
  probability `TrainConfig.epsilon`.

The environment is reset with that seed every episode, so an episode depends only on the
state: the same state gives the same episodes, and a run advanced in chunks (saving and
loading the `TrainState` between them with `save_train_state` / `load_train_state`)
equals an uninterrupted one bit for bit. The environment (`task.make()`) is the caller's
and can be reused across chunks.

Acting costs one jitted call per step, on the episode's keys and the actor's parameters
already on the device; the observation goes in as a NumPy array.
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from mixreplay.agent.ddpg import LearnerConfig, act
from mixreplay.data.transition import Transition
from mixreplay.study.training_loop import (
    EpisodeLog,
    TrainState,
    _random_action,
    episode_keys,
    finish_episode,
)
from mixreplay.tasks.gymnasium_task import GymnasiumTask, run_host_episode
from mixreplay.tasks.spec import ActionSpec

HOST_TRAIN_SEEDS = 2**30
"""Training episodes' reset seeds lie in [0, HOST_TRAIN_SEEDS)."""


@jax.jit
def _episode_start(state: TrainState):
    """(key_next, key_learn, reset seed, step keys (max_steps, ...)) of the state's next
    episode (`episode_keys`, then the JAX rollout's split of key_roll)."""
    key_next, key_roll, key_learn = episode_keys(state)
    key_reset, key_steps = jax.random.split(key_roll)
    seed = jax.random.randint(key_reset, (), 0, HOST_TRAIN_SEEDS)
    return key_next, key_learn, seed, jax.random.split(key_steps, state.task.spec.max_steps)


@functools.lru_cache(maxsize=64)
def _act_step(cfg: LearnerConfig, space: ActionSpec, explore: bool, epsilon: float):
    """The jitted `(actor_params, obs, step_keys, t) -> step t's action`, drawn as the JAX
    rollout's step body draws it. The configuration is closed over (one jitted function per
    configuration), so a call hashes no static arguments."""

    def step(actor_params: Any, obs: jax.Array, step_keys: jax.Array, t: jax.Array):
        key_act, key_eps, key_key, _ = jax.random.split(step_keys[t], 4)
        action = act(actor_params, obs, key_act, explore, cfg, space)
        if epsilon > 0:
            action = jnp.where(jax.random.uniform(key_eps) < epsilon,
                               _random_action(key_key, space), action)
        return action.astype(jnp.float32)

    return jax.jit(step)


_finish_jit = jax.jit(finish_episode)


def _host_task(state: TrainState) -> GymnasiumTask:
    task = state.task
    if not isinstance(task, GymnasiumTask):
        raise TypeError(f"the host training loop runs host tasks (GymnasiumTask); this "
                        f"state's task is {type(task).__name__}: use "
                        "study.training_loop.train_episodes")
    return task


def host_episode(state: TrainState, env: gym.Env) -> tuple[TrainState, EpisodeLog,
                                                           Transition, np.ndarray]:
    """One episode of the state's host task on `env` (made by `task.make()`): (state, its
    log entry, its transitions (max_steps, ...) and active mask (max_steps,), NumPy)."""
    task = _host_task(state)
    spec = task.spec
    cfg = state.train_cfg
    key_next, key_learn, seed, step_keys = _episode_start(state)
    params = state.learner.actor_params
    lcfg = state.learner.cfg
    step = _act_step(lcfg, spec.action, cfg.explore_noise == "gumbel", float(cfg.epsilon))

    def policy_step(obs: np.ndarray, t: int) -> np.ndarray:
        return np.asarray(step(params, obs, step_keys, t))

    ep = run_host_episode(env, task, int(seed), policy_step)
    trs = ep.transitions
    success = np.full(spec.max_steps, ep.success)
    state, log = _finish_jit(state, trs, ep.active, success, key_next, key_learn)
    # The episode's success as the host decided it (its return summed in float64).
    log = log._replace(success=jnp.bool_(ep.success))
    return state, log, trs, ep.active


def _stack(items: list[Any]) -> Any:
    return jax.tree.map(lambda *xs: jnp.stack(xs), *items)


def collect_host_episodes(
    state: TrainState, env: gym.Env, num_episodes: int
) -> tuple[TrainState, EpisodeLog, Transition, jax.Array]:
    """`train_host_episodes`, also returning every step: (state, log, trs, active), as
    `training_loop.collect_episodes` gives them (leading axes (num_episodes, max_steps);
    `training_loop.flatten_collected` turns them into the collected transitions)."""
    logs, trs, actives = [], [], []
    for _ in range(int(num_episodes)):
        state, log, tr, active = host_episode(state, env)
        logs.append(log)
        trs.append(tr)
        actives.append(active)
    if not logs:
        raise ValueError("num_episodes must be at least 1")
    trs_stacked = Transition(*(jnp.asarray(np.stack(f)) for f in zip(*trs, strict=True)))
    return state, _stack(logs), trs_stacked, jnp.asarray(np.stack(actives))


def train_host_episodes(state: TrainState, env: gym.Env,
                        num_episodes: int) -> tuple[TrainState, EpisodeLog]:
    """Advance `state` (of a host task, `init_train(..., task=GymnasiumTask)`) by
    `num_episodes` episodes on `env` (`task.make()`): (state, EpisodeLog stacked over the
    episodes), as `training_loop.train_episodes` does for JAX tasks."""
    logs = []
    for _ in range(int(num_episodes)):
        state, log, _, _ = host_episode(state, env)
        logs.append(log)
    if not logs:
        raise ValueError("num_episodes must be at least 1")
    return state, _stack(logs)
