"""Gradient updates per second of our learner vs Stable-Baselines3 DDPG, side by side.

Measured in one run, every figure in worker processes pinned one per core with one
XLA / torch thread (mixreplay.study.backends.pinned_workers.map_pinned):

- ours: `agent.update` (critic, actor, Polyak) plus the uniform replay sample, many
  updates inside one jitted `lax.scan`, at batch 1024 and 256; for one process, for
  one process per core (the per-process rates summed), and for 8 seeds vmapped in one
  process;
- Stable-Baselines3 DDPG with the same network (2 x 64 ReLU actor and critic), Adam
  lr 1e-2, gamma 0.95, tau 0.01 and batch, on our Gymnasium env
  `mixreplay/ObstacleNav-v0`, its `train()` on a pre-filled replay buffer; one process
  and one per core summed;
- the reference dot rates of one core, measured in the same process as ours
  (`dot_rates`): XLA's fp32 `jnp.dot` at the update's own layer shapes (batch x 64 x
  64 hidden, batch x obs x 64 inputs) and at 2048 x 2048, and NumPy's (its BLAS, one
  thread) at 2048; the update's FLOPs come from XLA's cost analysis, so its FLOP/s is
  a fraction of each.

Every rate is given twice: per second of wall time and per second of the process's
CPU time (`*_cpu`). On a machine shared with other jobs the CPU-time rate is the one
that says what a core does; the wall-time rate says what this run got.

    python benchmarks/train_throughput.py [--seconds 4]

Last line: one JSON object with the figures and the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

SCAN = 50  # updates per jitted call


def _random_transitions(n: int, obs_dim: int, seed: int):
    import numpy as np

    from mixreplay.data.transition import Transition

    rng = np.random.default_rng(seed)
    return Transition(
        obs=rng.normal(size=(n, obs_dim)).astype(np.float32),
        action=rng.dirichlet(np.ones(5), size=n).astype(np.float32),
        reward=-rng.uniform(0, 2, size=n).astype(np.float32),
        next_obs=rng.normal(size=(n, obs_dim)).astype(np.float32),
        terminated=rng.uniform(size=n) < 0.05,
        truncated=rng.uniform(size=n) < 0.04,
        source=np.zeros(n, np.int8),
    )


def _best_rate(f, args, flops: float, seconds: float) -> float:
    """FLOP/s of the best (CPU time) of repeated calls of f(*args) within `seconds`."""
    import jax

    jax.block_until_ready(f(*args))
    best, start = float("inf"), time.perf_counter()
    while time.perf_counter() - start < seconds:
        t = time.process_time()  # CPU time: the machine may be shared (one thread here)
        jax.block_until_ready(f(*args))
        best = min(best, time.process_time() - t)
    return flops / best


def dot_rates(batch: int, obs_dim: int, seconds: float = 1.0) -> dict[str, float]:
    """GFLOP/s of fp32 dots on this process's core: XLA at the update's shapes and at 2048,
    and NumPy (its BLAS, one thread) at 2048.

    The update's dense layers are (batch, k) @ (k, 64) with k = obs_dim (actor input),
    obs_dim + 5 (critic input) and 64 (hidden), and (batch, 64) @ (64, 5 or 1) outputs;
    each is timed as 50 dependent dots in one jitted scan.
    """
    import jax
    import jax.numpy as jnp
    import numpy as np

    rng = np.random.default_rng(0)
    out: dict[str, float] = {}
    reps = 50
    for name, k, m in (("hidden", 64, 64), ("actor_in", obs_dim, 64),
                       ("critic_in", obs_dim + 5, 64), ("actor_out", 64, 5)):
        x = jnp.asarray(rng.normal(size=(batch, k)), jnp.float32)
        w = jnp.asarray(np.linalg.qr(rng.normal(size=(max(k, m), max(k, m))))[0][:k, :m],
                        jnp.float32)

        def chain(x, w):
            def body(c, _):
                y = jnp.dot(x * c, w)
                return 1.0 + 1e-12 * jnp.sum(y), None
            return jax.lax.scan(body, jnp.float32(1.0), None, length=reps)[0]

        out[f"dot_{name}_{batch}x{k}x{m}_gflops"] = _best_rate(
            jax.jit(chain), (x, w), 2.0 * batch * k * m * reps, seconds) / 1e9
    n = 2048
    a = jnp.asarray(rng.normal(size=(n, n)), jnp.float32)
    b = jnp.asarray(rng.normal(size=(n, n)), jnp.float32)
    out["dot_xla_2048_gflops"] = _best_rate(jax.jit(jnp.dot), (a, b), 2.0 * n**3, seconds) / 1e9
    an, bn = np.asarray(a), np.asarray(b)
    out["numpy_2048_gflops"] = _best_rate(np.dot, (an, bn), 2.0 * n**3, seconds) / 1e9
    return out


def ours_job(item: dict, report) -> dict:
    """Our update rate (optionally `seeds` vmapped) at `batch`, and the reference dot rates."""
    import jax

    from mixreplay.agent.ddpg import LearnerConfig, init_learner, update
    from mixreplay.data.replay import buffer_from_transitions, buffer_sample
    from mixreplay.env.core import EnvParams

    batch, seeds, seconds = item["batch"], item.get("seeds", 1), item["seconds"]
    obs_dim = EnvParams().obs_dim
    cfg = LearnerConfig(batch_size=batch)
    buf = buffer_from_transitions(_random_transitions(100_000, obs_dim, 0))

    def one(state, key):
        key_sample, key_update = jax.random.split(key)
        state, metrics = update(state, buffer_sample(key_sample, buf, batch), key_update)
        return state, metrics["critic_loss"]

    def many(state, key):
        return jax.lax.scan(one, state, jax.random.split(key, SCAN))

    keys = jax.random.split(jax.random.PRNGKey(item.get("seed", 0)), seeds)
    if seeds == 1:
        state = init_learner(keys[0], obs_dim, cfg)
        run = jax.jit(many)
        single_flops = _flops(jax.jit(one), state, keys[0])
    else:
        state = jax.vmap(lambda k: init_learner(k, obs_dim, cfg))(keys)
        run = jax.jit(jax.vmap(many))
        single_flops = None
    key = jax.random.PRNGKey(1)
    step_keys = key if seeds == 1 else jax.random.split(key, seeds)
    state, out = run(state, step_keys)  # compile + warm up
    jax.block_until_ready(out)
    calls, start, cpu = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - start < seconds:
        state, out = run(state, step_keys)
        jax.block_until_ready(out)
        calls += 1
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
    rate, rate_cpu = calls * SCAN * seeds / elapsed, calls * SCAN * seeds / cpu
    dots = dot_rates(batch, obs_dim, min(1.0, seconds)) if item.get("peak") else {}
    report({"done": f"ours batch {batch} x{seeds}"})
    return {"updates_per_s": rate, "updates_per_cpu_s": rate_cpu,
            "flops_per_update": single_flops, "dots": dots}


def _flops(fn, *args) -> float | None:
    try:
        cost = fn.lower(*args).compile().cost_analysis()
        if isinstance(cost, list):
            cost = cost[0]
        return float(cost["flops"])
    except Exception:  # cost analysis is best effort across XLA versions
        return None


def sb3_job(item: dict, report) -> dict:
    """Stable-Baselines3 DDPG `train()` rate at `batch` on our Gymnasium env."""
    import gymnasium as gym
    import torch
    from stable_baselines3 import DDPG

    from mixreplay.env.registration import ENV_ID, register_envs

    torch.set_num_threads(1)
    register_envs()
    env = gym.make(ENV_ID)
    batch, seconds = item["batch"], item["seconds"]
    model = DDPG(
        "MlpPolicy",
        env,
        learning_rate=1e-2,
        buffer_size=100_000,
        batch_size=batch,
        tau=0.01,
        gamma=0.95,
        policy_kwargs={"net_arch": [64, 64], "activation_fn": torch.nn.ReLU},
        device="cpu",
        seed=item.get("seed", 0),
        verbose=0,
    )
    rb = model.replay_buffer
    tr = _random_transitions(rb.buffer_size, env.observation_space.shape[0], 0)
    rb.observations[:, 0] = tr.obs
    rb.next_observations[:, 0] = tr.next_obs
    rb.actions[:, 0] = tr.action
    rb.rewards[:, 0] = tr.reward
    rb.dones[:, 0] = tr.terminated
    rb.timeouts[:, 0] = tr.truncated
    rb.full, rb.pos = True, 0
    model._setup_learn(total_timesteps=1)  # logger and progress bookkeeping train() uses
    steps = 20
    model.train(gradient_steps=steps, batch_size=batch)  # warm up
    calls, start, cpu = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - start < seconds:
        model.train(gradient_steps=steps, batch_size=batch)
        calls += 1
    rate = calls * steps / (time.perf_counter() - start)
    rate_cpu = calls * steps / (time.process_time() - cpu)
    report({"done": f"sb3 batch {batch}"})
    return {"updates_per_s": rate, "updates_per_cpu_s": rate_cpu, "torch": torch.__version__}


def main(argv: list[str] | None = None) -> int:
    import importlib

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=4.0, help="timing per figure")
    parser.add_argument("--skip-sb3", action="store_true", help="only our learner")
    parser.add_argument("--one-process", action="store_true",
                        help="only the one-process figures (no per-core sums, no vmap)")
    args = parser.parse_args(argv)

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    bench = importlib.import_module("train_throughput")  # importable by name in workers
    from mixreplay.study.backends.pinned_workers import available_cores, map_pinned

    cores = len(available_cores())
    t = args.seconds
    log = lambda i, m: print(f"  {m['done']}", file=sys.stderr, flush=True)  # noqa: E731
    res: dict = {"cores": cores, "seconds_per_figure": t}
    for batch in (1024, 256):
        one = map_pinned(bench.ours_job, [{"batch": batch, "seconds": t, "peak": True}],
                         workers=1, on_message=log)[0]
        res[f"ours_{batch}_1proc"] = one["updates_per_s"]
        res[f"ours_{batch}_1proc_cpu"] = one["updates_per_cpu_s"]
        if not args.one_process:
            per_core = map_pinned(bench.ours_job, [{"batch": batch, "seconds": t, "seed": i}
                                                   for i in range(cores)], on_message=log)
            vm = map_pinned(bench.ours_job, [{"batch": batch, "seconds": t, "seeds": 8}],
                            workers=1, on_message=log)[0]
            res[f"ours_{batch}_per_core_total"] = sum(r["updates_per_s"] for r in per_core)
            res[f"ours_{batch}_vmap8_total"] = vm["updates_per_s"]
            res[f"ours_{batch}_vmap8_per_seed_cpu"] = vm["updates_per_cpu_s"] / 8
        flops = one["flops_per_update"]
        res[f"flops_per_update_{batch}"] = flops
        for name, gflops in one["dots"].items():
            res[f"{name}_{batch}run"] = gflops
        if flops:
            achieved = flops * one["updates_per_cpu_s"] / 1e9
            res[f"ours_{batch}_gflops_cpu"] = achieved
            for name, gflops in one["dots"].items():
                res[f"ours_{batch}_fraction_of_{name}"] = achieved / gflops
        if not args.skip_sb3:
            s1 = map_pinned(bench.sb3_job, [{"batch": batch, "seconds": t}], workers=1,
                            on_message=log)[0]
            res[f"sb3_{batch}_1proc"] = s1["updates_per_s"]
            res[f"sb3_{batch}_1proc_cpu"] = s1["updates_per_cpu_s"]
            res["torch"] = s1["torch"]
            res[f"ratio_{batch}_1proc"] = res[f"ours_{batch}_1proc"] / res[f"sb3_{batch}_1proc"]
            res[f"ratio_{batch}_1proc_cpu"] = (
                res[f"ours_{batch}_1proc_cpu"] / res[f"sb3_{batch}_1proc_cpu"])
            if not args.one_process:
                sp = map_pinned(bench.sb3_job, [{"batch": batch, "seconds": t, "seed": i}
                                                for i in range(cores)], on_message=log)
                res[f"sb3_{batch}_per_core_total"] = sum(r["updates_per_s"] for r in sp)
                res[f"ratio_{batch}_per_core_total"] = (
                    res[f"ours_{batch}_per_core_total"] / res[f"sb3_{batch}_per_core_total"])

    def fmt(v):
        if isinstance(v, float):
            return f"{v:,.0f}" if v > 100 else f"{v:.3g}"
        return v

    for k, v in res.items():
        print(f"{k:40s} {fmt(v)}")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
