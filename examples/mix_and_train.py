"""Two Minari datasets, mixed at p = 0.5, and the learner trained on the mixture.

1. Demonstrations: the project's scripted demonstrator (`mixreplay demos`, the path
   follower pressing binary keys along the oracle's shortest path), written as the
   Minari dataset `mixreplay/scripted-v0`.
2. A second source: a uniform-random policy rolled out in the JAX core
   (`mixreplay.env.core`, vmapped over environments), written with
   `mixreplay.tasks.obstacle_nav.datasets.write_transitions` as `mixreplay/random-v0`, labelled
   `self-exploration` (the agent's own experience in the study is of that kind).
3. Both loaded with `load_transitions` and mixed by `mixreplay.data.mixing.mix_buffers`:
   every slot of the buffer is a demonstration with probability 0.5.
4. `mixreplay.agent.ddpg` updates on uniform batches of that fixed buffer (one jitted
   `lax.scan`), then a deterministic evaluation on layouts training never draws
   (negative layout seeds), before and after training.

    python examples/mix_and_train.py --out /tmp/mixreplay-mix            # small, < 1 min
    MIXREPLAY_EXAMPLE_FULL=1 python examples/mix_and_train.py --out DIR   # the study's sizes

The small run uses at least 2,000 transitions per source (whole episodes), 300 updates
at batch 256 and 20 evaluation layouts; the full one at least 100,000 per source (the
buffer as large as the smaller), 5,000 updates at batch 1024 and 100 layouts. Datasets
go to --out (never into the repository). It prints one JSON line last.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mixreplay.agent.ddpg import LearnerConfig, act, init_learner, update
from mixreplay.data.mixing import mix_buffers
from mixreplay.data.replay import buffer_from_transitions, buffer_sample
from mixreplay.data.transition import SOURCE_SELF, Transition
from mixreplay.env import core
from mixreplay.tasks.obstacle_nav.datasets import load_transitions, write_transitions

SMALL = {"transitions": 2_000, "updates": 300, "batch_size": 256, "eval_layouts": 20}
FULL = {"transitions": 100_000, "updates": 5_000, "batch_size": 1024, "eval_layouts": 100}


def record_demonstrations(count: int, data_dir: Path) -> str:
    """`mixreplay demos`: the scripted path follower's episodes as a Minari dataset."""
    dataset = "mixreplay/scripted-v0"
    subprocess.run([sys.executable, "-m", "mixreplay.cli", "demos", "--count", str(count),
                    "--dataset", dataset, "--data-dir", str(data_dir), "--workers", "1"],
                   check=True, stdout=subprocess.DEVNULL)
    return dataset


def random_transitions(key: jax.Array, count: int, params: core.EnvParams,
                       num_envs: int = 64) -> Transition:
    """At least `count` transitions of whole episodes of a uniform-random policy."""
    steps = -(-count // num_envs) + params.max_steps

    @jax.jit
    def rollout(key):
        key_reset, key_steps = jax.random.split(key)
        obs, state = jax.vmap(core.reset, in_axes=(0, None))(
            jax.random.split(key_reset, num_envs), params)

        def one_step(carry, key_t):
            obs, state = carry
            key_act, key_env = jax.random.split(key_t)
            action = jax.random.uniform(key_act, (num_envs, core.ACTION_DIM))
            nxt, state, reward, term, trunc, info = jax.vmap(
                core.step_auto_reset, in_axes=(0, 0, 0, None))(
                    jax.random.split(key_env, num_envs), state, action, params)
            return (nxt, state), (obs, action, reward, info["final_obs"], term, trunc)

        _, out = jax.lax.scan(one_step, (obs, state), jax.random.split(key_steps, steps))
        return out

    obs, action, reward, next_obs, term, trunc = (np.asarray(x) for x in rollout(key))
    parts = []
    for e in range(num_envs):  # each environment's episodes in order, whole episodes only
        last = np.flatnonzero(term[:, e] | trunc[:, e])[-1]
        sl = slice(0, last + 1)
        parts.append(Transition(obs[sl, e], action[sl, e], reward[sl, e], next_obs[sl, e],
                                term[sl, e], trunc[sl, e],
                                np.full(last + 1, SOURCE_SELF, np.int8)))
    return Transition.concatenate(parts).to_numpy()


def make_train(cfg: LearnerConfig, updates: int):
    """A jitted (state, buffer, key) -> (state, per-update metrics): `updates` updates."""

    @jax.jit
    def train(state, buf, key):
        def one(state, key_u):
            key_batch, key_update = jax.random.split(key_u)
            batch = buffer_sample(key_batch, buf, cfg.batch_size)
            return update(state, batch, key_update)

        return jax.lax.scan(one, state, jax.random.split(key, updates))

    return train


def make_evaluate(cfg: LearnerConfig, params: core.EnvParams):
    """A jitted (actor_params, layout seeds) -> (success, steps): the deterministic policy."""

    @jax.jit
    def evaluate(actor_params, seeds):
        def episode(seed):
            obs, state = core.reset_to_seed(seed, params)
            key = jax.random.PRNGKey(0)  # unused by the deterministic policy and the step

            def body(carry, _):
                obs, state, done, success, steps = carry
                action = act(actor_params, obs, key, explore=False, cfg=cfg)
                obs, state, _, term, trunc, _ = core.step(key, state, action, params)
                success = success | (term & ~done)
                steps = steps + (~done).astype(jnp.int32)
                return (obs, state, done | term | trunc, success, steps), None

            init = (obs, state, jnp.bool_(False), jnp.bool_(False), jnp.int32(0))
            (_, _, _, success, steps), _ = jax.lax.scan(body, init, None, params.max_steps)
            return success, steps

        return jax.vmap(episode)(seeds)

    return evaluate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="data folder of the datasets")
    parser.add_argument("--p", type=float, default=0.5, help="demonstration probability per slot")
    parser.add_argument("--seed", type=int, default=0)
    sizes = FULL if os.environ.get("MIXREPLAY_EXAMPLE_FULL") == "1" else SMALL
    for name, value in sizes.items():
        parser.add_argument("--" + name.replace("_", "-"), type=int, default=value)
    args = parser.parse_args()
    start = time.perf_counter()
    params = core.EnvParams()
    key_data, key_mix, key_init, key_train = jax.random.split(jax.random.PRNGKey(args.seed), 4)

    demos_id = record_demonstrations(args.transitions, args.out)
    write_transitions("mixreplay/random-v0",
                      random_transitions(key_data, args.transitions, params),
                      source="self-exploration", metadata={"policy": "uniform random"},
                      data_dir=args.out, overwrite=True)
    demos, _ = load_transitions(demos_id, data_dir=args.out)
    exploration, _ = load_transitions("mixreplay/random-v0", data_dir=args.out)

    size = min(demos.size, exploration.size)
    mixed = mix_buffers(key_mix, demos, exploration, p=args.p, size=size, exhausted="cycle")
    buf = buffer_from_transitions(mixed.transitions)

    cfg = LearnerConfig(batch_size=args.batch_size)
    state = init_learner(key_init, obs_dim=params.obs_dim, cfg=cfg)
    evaluate = make_evaluate(cfg, params)
    seeds = -jnp.arange(1, args.eval_layouts + 1, dtype=jnp.int32)  # never drawn in training
    before, _ = evaluate(state.actor_params, seeds)
    state, metrics = make_train(cfg, args.updates)(state, buf, key_train)
    success, steps = evaluate(state.actor_params, seeds)
    solved = np.asarray(success)

    print(json.dumps({
        "demo_transitions": demos.size,
        "self_transitions": exploration.size,
        "buffer_slots": int(mixed.slot_source.size),
        "p": args.p,
        "demo_fraction": round(mixed.demo_fraction, 4),
        "batch_demo_fraction": round(float(np.mean(metrics["demo_fraction"])), 4),
        "updates": int(state.step),
        "critic_loss_last": round(float(metrics["critic_loss"][-1]), 6),
        "eval_layouts": args.eval_layouts,
        "success_rate_before": round(float(np.mean(np.asarray(before))), 4),
        "success_rate": round(float(solved.mean()), 4),
        "mean_steps_of_successes": (round(float(np.asarray(steps)[solved].mean()), 2)
                                    if solved.any() else None),
        "seconds": round(time.perf_counter() - start, 1),
    }))


if __name__ == "__main__":
    main()
