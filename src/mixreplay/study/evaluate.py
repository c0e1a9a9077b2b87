"""Evaluation of a policy on fixed layouts, vmapped over layouts.

Two acting policies (`POLICIES`): 'deterministic', softmax(logits), no noise; and
'sampled', the actor's Gumbel-softmax sample, how openai/maddpg (the paper's learner)
acts, in training and in its evaluation alike (it has no other acting function). The
sampled policy's noise is seeded: layout seed s draws its noise from
fold_in(PRNGKey(SAMPLED_EVAL_SEED), s), so every checkpoint meets the same noise on the
same layout (common random numbers) and a re-run gives the same numbers.

Evaluation layout seeds are disjoint from every training seed. Training (and every
other stage that draws layouts with `env.core.reset`) draws its layout seeds with
`jax.random.randint(key, (), 0, MAX_LAYOUT_SEED)`, i.e. in [0, 2**31 - 1). The
evaluation seeds of `eval_layout_seeds` are negative int32 values, -1 - offset - i,
which no training draw can produce; as layout keys, `PRNGKey(s)` of a negative s has
the bit pattern s mod 2**32 >= 2**31 in its low word, so the evaluation layouts come
from PRNG keys that no training layout uses.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mixreplay.agent.ddpg import LearnerConfig, act
from mixreplay.study import metrics
from mixreplay.tasks.jax_task import JaxTask
from mixreplay.tasks.obstacle_nav import EnvParams, as_task

MAX_EVAL_SEEDS = 2**31 - 1
HOST_EVAL_SEEDS = (2**30, 2**31)
"""Host tasks' evaluation seeds lie in [2**30, 2**31) (`host_eval_seeds`)."""
POLICIES = ("deterministic", "sampled")
"""The evaluation's acting policies: softmax(logits), or the Gumbel-softmax sample."""
SAMPLED_EVAL_SEED = 20210
"""Root of the sampled policy's noise keys (one per layout seed)."""


class EvalResult(NamedTuple):
    """Per evaluation layout (leading axis: layouts)."""

    layout_seed: jax.Array  # int32
    success: jax.Array  # bool, a success by the task's rule (ObstacleNav: reached the goal)
    steps: jax.Array  # int32, steps until the episode ended (at most max_steps)
    episode_return: jax.Array  # float32, sum of rewards until the episode ended

    def success_rate(self) -> float:
        """Percentage of layouts solved (`study.metrics.success_rate`)."""
        return metrics.success_rate(np.asarray(self.success))

    def mean_steps(self) -> float:
        """Mean steps to the goal over solved layouts, NaN if none (`study.metrics`)."""
        return metrics.mean_steps(np.asarray(self.success), np.asarray(self.steps))


def eval_layout_seeds(n: int = 100, offset: int = 0) -> np.ndarray:
    """The fixed evaluation layout seeds: -1 - offset - arange(n), int32.

    Disjoint from every training seed (which lie in [0, 2**31 - 1)); see the module
    docstring. Different offsets give disjoint sets when the ranges do not overlap.
    """
    if n < 1:
        raise ValueError(f"number of evaluation layouts must be at least 1, got {n}")
    if offset < 0 or offset + n > MAX_EVAL_SEEDS:
        raise ValueError(f"evaluation seed range offset={offset}, n={n} is out of range")
    return (-1 - offset - np.arange(n, dtype=np.int64)).astype(np.int32)


def rollout_one(
    actor_params: Any, layout_seed: jax.Array, env_params: JaxTask | EnvParams,
    learner_cfg: LearnerConfig, sampled: bool,
):
    """One evaluation episode of a JAX task from one evaluation seed (ObstacleNav: a
    layout): its EvalResult, the start state, and each step's trace (ObstacleNav: the
    agent's position) and action (`tasks.obstacle_nav.episodes` draws them; `evaluate` keeps the
    result only, and under jit the unused trace is not computed)."""
    task = as_task(env_params)
    space = task.spec.action
    obs, state = task.reset_to_seed(layout_seed)
    start = state
    # The env key of ObstacleNav is not consumed (deterministic dynamics); every step
    # gets the same one.
    key_env = jax.random.PRNGKey(0)
    noise = jax.random.fold_in(jax.random.PRNGKey(SAMPLED_EVAL_SEED), layout_seed)
    step_keys = jax.random.split(noise, task.max_steps)

    def body(carry, key_act):
        obs, state, active, ret, steps, succeeded, ended = carry
        action = act(actor_params, obs, key_act, sampled, learner_cfg, space)
        obs, state, reward, terminated, truncated, success = task.step(key_env, state, action)
        ret = ret + jnp.where(active, reward, 0.0)
        steps = steps + active.astype(jnp.int32)
        succeeded = succeeded | (active & success)
        ended = ended | (active & terminated)
        active = active & ~(terminated | truncated)
        return (obs, state, active, ret, steps, succeeded, ended), (task.trace(state), action)

    init = (obs, state, jnp.bool_(True), jnp.float32(0.0), jnp.int32(0), jnp.bool_(False),
            jnp.bool_(False))
    (_, _, _, ret, steps, succeeded, ended), (path, actions) = jax.lax.scan(
        body, init, step_keys)
    success = task.spec.success.decide_episode(succeeded, ended, ret)
    return EvalResult(jnp.asarray(layout_seed, jnp.int32), success, steps, ret), start, path, \
        actions


def _evaluate_one(actor_params, layout_seed, env_params, learner_cfg, sampled):
    return rollout_one(actor_params, layout_seed, env_params, learner_cfg, sampled)[0]



def _evaluate(actor_params, layout_seeds, env_params, learner_cfg, sampled):
    return jax.vmap(_evaluate_one, in_axes=(None, 0, None, None, None))(
        actor_params, layout_seeds, env_params, learner_cfg, sampled
    )


_evaluate_jit = jax.jit(_evaluate, static_argnums=(2, 3, 4))


def evaluate(
    actor_params: Any,
    layout_seeds: jax.Array | np.ndarray,
    env_params: JaxTask | EnvParams,
    learner_cfg: LearnerConfig | None = None,
    policy: str = "deterministic",
) -> EvalResult:
    """Run `policy` (one of POLICIES, see the module docstring) once on each layout seed.

    Jitted (configs static) and vmapped over `layout_seeds` (n,) int32; vmap this
    function again over stacked `actor_params` to evaluate many checkpoints at once.
    """
    if policy not in POLICIES:
        raise ValueError(f"policy: {policy!r} is not one of {list(POLICIES)}")
    learner_cfg = LearnerConfig() if learner_cfg is None else learner_cfg
    seeds = jnp.asarray(layout_seeds, jnp.int32)
    return _evaluate_jit(actor_params, seeds, env_params, learner_cfg, policy == "sampled")


def host_eval_seeds(n: int = 100, offset: int = 0) -> np.ndarray:
    """The fixed evaluation seeds of host tasks: 2**30 + offset + arange(n), int64, in
    [2**30, 2**31): disjoint from the host training loop's reset seeds, which lie in
    [0, 2**30) (see the module docstring). Different offsets give disjoint sets when the
    ranges do not overlap."""
    lo, hi = HOST_EVAL_SEEDS
    if n < 1:
        raise ValueError(f"number of evaluation seeds must be at least 1, got {n}")
    if offset < 0 or lo + offset + n > hi:
        raise ValueError(f"host evaluation seed range offset={offset}, n={n} is out of "
                         f"range (offset + n at most {hi - lo})")
    return lo + offset + np.arange(n, dtype=np.int64)


@functools.lru_cache(maxsize=64)
def _host_policy_fns(cfg: LearnerConfig, space: Any):
    """Jitted batch policies of a Box actor: deterministic (params, obs (n, d)), and
    sampled (params, obs (n, d), keys (n, ...)), each row acting as `act` does."""
    deterministic = jax.jit(lambda params, obs: act(params, obs, None, False, cfg, space))
    sampled = jax.jit(jax.vmap(lambda params, obs, key: act(params, obs, key, True, cfg, space),
                               in_axes=(None, 0, 0)))
    return deterministic, sampled


@functools.partial(jax.jit, static_argnums=1)
def _sampled_keys(seeds: jax.Array, max_steps: int) -> jax.Array:
    """(n, max_steps) step keys: split(fold_in(PRNGKey(SAMPLED_EVAL_SEED), seed), max_steps)."""
    root = jax.random.PRNGKey(SAMPLED_EVAL_SEED)
    return jax.vmap(lambda s: jax.random.split(jax.random.fold_in(root, s), max_steps))(seeds)


def evaluate_policy(
    actor_params: Any,
    seeds: jax.Array | np.ndarray,
    task: Any,
    learner_cfg: LearnerConfig | None = None,
    policy: str = "deterministic",
) -> EvalResult:
    """Evaluate the actor once per seed on any task: a JAX task (or `EnvParams`) with
    `evaluate` (seeds from `eval_layout_seeds`), a host task (`GymnasiumTask`) with
    `evaluate_host` (non-negative seeds, from `host_eval_seeds`). `policy`: 'deterministic'
    (the actor's action) or 'sampled' (with its exploration noise, keyed per seed as in
    the module docstring). The EvalResult's `layout_seed` holds the seeds."""
    if policy not in POLICIES:
        raise ValueError(f"policy: {policy!r} is not one of {list(POLICIES)}")
    learner_cfg = LearnerConfig() if learner_cfg is None else learner_cfg
    from mixreplay.tasks.gymnasium_task import GymnasiumTask, evaluate_host

    if not isinstance(task, GymnasiumTask):
        return evaluate(actor_params, seeds, task, learner_cfg, policy)
    seeds = np.asarray(seeds).ravel()
    if seeds.size and (seeds.min() < 0 or seeds.max() >= 2**31):
        raise ValueError("host evaluation seeds must lie in [0, 2**31) (host_eval_seeds)")
    spec = task.spec
    deterministic, sampled = _host_policy_fns(learner_cfg, spec.action)
    if policy == "deterministic":
        def batch_policy(obs: np.ndarray) -> np.ndarray:
            return np.asarray(deterministic(actor_params, obs))
    else:
        keys = _sampled_keys(jnp.asarray(seeds, jnp.int32), spec.max_steps)
        step = iter(range(spec.max_steps))

        def batch_policy(obs: np.ndarray) -> np.ndarray:
            return np.asarray(sampled(actor_params, obs, keys[:, next(step)]))
    out = evaluate_host(task, batch_policy, seeds)
    return EvalResult(jnp.asarray(seeds, jnp.int32), jnp.asarray(out["success"]),
                      jnp.asarray(out["steps"], jnp.int32),
                      jnp.asarray(out["episode_return"], jnp.float32))
