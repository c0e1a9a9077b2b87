"""Environment throughput, side by side in one run (one command, last line JSON).

1. ours, batched: `core.step_auto_reset_batch` (the batched `step_auto_reset`) over
   1,024 environments, 1,000 steps inside one jitted `lax.scan` (random actions drawn
   inside the scan);
2. ours, Gymnasium shell at batch 1 (`gymnasium.make("mixreplay/ObstacleNav-v0")`,
   random actions, reset when an episode ends; each reset runs the path oracle);
3. the peer: Farama `mpe2`'s `simple` scenario given nine colliding obstacles of
   radius 0.2 (built through mpe2's public Scenario/World API, parallel API, continuous
   actions, reset when the episode ends);
4. (extra) the exact path oracle, layouts per second.

    python benchmarks/env_throughput.py [--seconds 5] [--num-envs 1024] [--steps 1000]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import gymnasium as gym  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import mixreplay  # noqa: E402,F401  (registers the environment)
from mixreplay.env import core  # noqa: E402


def bench_batched(num_envs: int, num_steps: int, repeats: int = 3) -> float:
    """Steps per second of the vmapped core inside one jitted lax.scan."""
    params = core.EnvParams()
    reset = jax.vmap(lambda k: core.reset(k, params))

    def step(keys, state, action):
        return core.step_auto_reset_batch(keys, state, action, params)

    @jax.jit
    def run(key):
        key_reset, key_run = jax.random.split(key)
        _, state = reset(jax.random.split(key_reset, num_envs))

        def body(carry, key_t):
            state, total = carry
            key_act, key_env = jax.random.split(key_t)
            action = jax.random.uniform(key_act, (num_envs, core.ACTION_DIM))
            _, state, reward, _, _, _ = step(jax.random.split(key_env, num_envs), state, action)
            return (state, total + reward.sum()), None

        (state, total), _ = jax.lax.scan(
            body, (state, jnp.float32(0.0)), jax.random.split(key_run, num_steps)
        )
        return total

    run(jax.random.PRNGKey(0)).block_until_ready()  # compile
    best = 0.0
    for i in range(repeats):
        t0 = time.perf_counter()
        run(jax.random.PRNGKey(i + 1)).block_until_ready()
        best = max(best, num_envs * num_steps / (time.perf_counter() - t0))
    return best


def bench_gym(seconds: float) -> float:
    """Steps per second of the Gymnasium shell, random actions, batch 1."""
    env = gym.make("mixreplay/ObstacleNav-v0")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.random((4096, core.ACTION_DIM), dtype=np.float32)
    env.step(actions[0])
    steps = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for a in actions[:256]:
            _, _, terminated, truncated, _ = env.step(a)
            steps += 1
            if terminated or truncated:
                env.reset()
        actions = np.roll(actions, 256, axis=0)
    return steps / (time.perf_counter() - t0)


def bench_oracle(seconds: float) -> float:
    """Layouts per second of the exact path oracle (one core, NumPy + scipy)."""
    from mixreplay.env import hard_disk_oracle

    params = core.EnvParams()
    starts, goals, obstacles = hard_disk_oracle.layout_arrays_batch(np.arange(2000), params)
    done = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        i = done % len(starts)
        hard_disk_oracle.plan(starts[i], goals[i], obstacles[i], params)
        done += 1
    return done / (time.perf_counter() - t0)


def make_mpe2_env():
    """mpe2 `simple` with nine colliding, immovable obstacles of radius 0.2."""
    from mpe2._mpe_utils.core import Landmark
    from mpe2._mpe_utils.simple_env import SimpleEnv, make_env
    from mpe2.simple.simple import Scenario
    from pettingzoo.utils.conversions import parallel_wrapper_fn

    class ObstacleScenario(Scenario):
        def make_world(self):
            world = super().make_world()
            for agent in world.agents:
                agent.collide = True
            for i in range(9):
                obstacle = Landmark()
                obstacle.name = f"obstacle {i}"
                obstacle.collide = True
                obstacle.movable = False
                obstacle.size = 0.2
                world.landmarks.append(obstacle)
            return world

        def reset_world(self, world, np_random):
            super().reset_world(world, np_random)
            for obstacle in world.landmarks[1:]:
                obstacle.color = np.array([0.0, 0.0, 0.0])
                obstacle.state.p_pos = np_random.uniform(-0.9, 0.9, world.dim_p)
                obstacle.state.p_vel = np.zeros(world.dim_p)

    class RawEnv(SimpleEnv):
        def __init__(self, max_cycles=25, continuous_actions=True, render_mode=None):
            scenario = ObstacleScenario()
            world = scenario.make_world()
            super().__init__(
                scenario=scenario,
                world=world,
                render_mode=render_mode,
                max_cycles=max_cycles,
                continuous_actions=continuous_actions,
            )
            self.metadata["name"] = "simple_obstacles"

    return parallel_wrapper_fn(make_env(RawEnv))()


def bench_mpe2(seconds: float) -> float:
    """Steps per second of the mpe2 peer (parallel API, continuous actions)."""
    env = make_mpe2_env()
    obs, _ = env.reset(seed=0)
    (agent,) = env.agents
    assert obs[agent].shape == (22,), obs[agent].shape
    rng = np.random.default_rng(0)
    actions = rng.random((4096, core.ACTION_DIM), dtype=np.float32)
    steps = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for a in actions[:256]:
            _, _, terms, truncs, _ = env.step({agent: a})
            steps += 1
            if terms[agent] or truncs[agent]:
                env.reset()
        actions = np.roll(actions, 256, axis=0)
    return steps / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="time per batch-1 measurement")
    parser.add_argument("--num-envs", type=int, default=1024, help="batched environments")
    parser.add_argument("--steps", type=int, default=1000, help="steps in the lax.scan")
    args = parser.parse_args(argv)
    if args.seconds <= 0 or args.num_envs < 1 or args.steps < 1:
        parser.error("--seconds must be > 0, --num-envs and --steps >= 1")
    try:
        import mpe2  # noqa: F401
    except ImportError:
        print("the peer needs mpe2: pip install -e '.[bench]'", file=sys.stderr)
        return 2

    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} cpus")
    batched = bench_batched(args.num_envs, args.steps)
    print(f"ours batched ({args.num_envs} envs x {args.steps} steps, lax.scan): "
          f"{batched:,.0f} steps/s")
    gym_rate = bench_gym(args.seconds)
    print(f"ours Gymnasium shell, batch 1:               {gym_rate:,.0f} steps/s")
    mpe2_rate = bench_mpe2(args.seconds)
    print(f"mpe2 simple + 9 colliding obstacles:          {mpe2_rate:,.0f} steps/s")
    oracle_rate = bench_oracle(args.seconds)
    print(f"ours path oracle:                            {oracle_rate:,.0f} layouts/s")
    result = {
        "batched_steps_per_s": round(batched, 1),
        "gym_steps_per_s": round(gym_rate, 1),
        "mpe2_steps_per_s": round(mpe2_rate, 1),
        "batched_vs_mpe2": round(batched / mpe2_rate, 1),
        "gym_vs_mpe2": round(gym_rate / mpe2_rate, 2),
        "oracle_layouts_per_s": round(oracle_rate, 1),
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
