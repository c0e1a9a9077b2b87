"""A vmapped, jitted JAX rollout of the pure environment core (`mixreplay.env.core`).

`core.reset` and `core.step_auto_reset` are pure functions of (key, state, action,
params): `jax.vmap` batches them over environments and `jax.lax.scan` runs the steps,
all inside one `jax.jit`. The policy here pushes straight at the goal with full force
(the observation holds goal - agent), so the success count is far above a random
policy's.

    python examples/jax_rollout.py [--num-envs 1024] [--steps 1000]

It prints one JSON line last: environment steps, finished episodes, successes and
steps per second (compilation excluded).
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp

from mixreplay.env import core


def push_to_goal(obs: jax.Array) -> jax.Array:
    """Action [no-op, left, right, down, up] pressing toward the goal (obs[2:4] = goal - agent)."""
    dx, dy = obs[2], obs[3]
    return jnp.stack([0.0, dx < 0, dx > 0, dy < 0, dy > 0]).astype(jnp.float32)


def make_rollout(num_envs: int, steps: int, params: core.EnvParams):
    """A jitted function key -> (successes, finished episodes, summed reward)."""

    @jax.jit
    def rollout(key):
        key_reset, key_steps = jax.random.split(key)
        obs, state = jax.vmap(core.reset, in_axes=(0, None))(
            jax.random.split(key_reset, num_envs), params)

        def one_step(carry, key_t):
            obs, state = carry
            action = jax.vmap(push_to_goal)(obs)
            keys = jax.random.split(key_t, num_envs)
            obs, state, reward, terminated, truncated, _ = jax.vmap(
                core.step_auto_reset, in_axes=(0, 0, 0, None))(keys, state, action, params)
            out = (jnp.sum(terminated), jnp.sum(terminated | truncated), jnp.sum(reward))
            return (obs, state), out

        _, (succ, ended, reward) = jax.lax.scan(
            one_step, (obs, state), jax.random.split(key_steps, steps))
        return jnp.sum(succ), jnp.sum(ended), jnp.sum(reward)

    return rollout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=1024, help="environments (vmap axis)")
    parser.add_argument("--steps", type=int, default=1000, help="steps (lax.scan length)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    params = core.EnvParams()
    rollout = make_rollout(args.num_envs, args.steps, params)
    key = jax.random.PRNGKey(args.seed)
    jax.block_until_ready(rollout(key))  # compile
    start = time.perf_counter()
    succ, ended, reward = jax.block_until_ready(rollout(key))
    seconds = time.perf_counter() - start
    env_steps = args.num_envs * args.steps
    print(json.dumps({
        "num_envs": args.num_envs,
        "steps": args.steps,
        "env_steps": env_steps,
        "episodes_finished": int(ended),
        "successes": int(succ),
        "success_rate": round(int(succ) / max(int(ended), 1), 4),
        "mean_reward": round(float(reward) / env_steps, 4),
        "steps_per_second": round(env_steps / seconds),
    }))


if __name__ == "__main__":
    main()
