"""CPU time of one short training cell on a task, ours vs Stable-Baselines3 TD3, side by side.

The cell: `--steps` environment steps from scratch, one gradient update per step
(batch 256), actor and two critics of each `--hidden` size (default 256 x 256, the
TD3 paper's, and 64 x 64, the task presets' `study.config.TD3_LEARNER`, where the
per-step overheads weigh more than the products; the table marks the presets' size),
Adam lr 3e-4, gamma 0.99, tau 0.005, TD3's policy delay 2 and target smoothing 0.2
clipped at 0.5, Gaussian exploration noise 0.1 of the half-range, no gradient
clipping; the replay buffer holds every step. Each learner runs in its own worker
process pinned to one core with one XLA / torch thread (`map_pinned`, one worker at a
time); the figure is the process's CPU time (time.process_time) of the cell, which
compares on a machine shared with other jobs.

- gymnax/MountainCarContinuous-v0 (999 steps an episode): ours is the JAX-native task
  through `study.training_loop.train_episodes` (TrainConfig 'every_steps' with one
  update per step, learning from the first episode on; the updates of an episode run at
  its end, as the study's loop does), `--steps // 999` whole episodes in one jitted
  call, timed warm, its one compilation given apart; Stable-Baselines3's
  `TD3.learn(total_timesteps=steps)` on Gymnasium's MountainCarContinuous-v0
  (`learning_starts=0`, `train_freq=1`, `gradient_steps=1`).
- LunarLanderContinuous-v3 (host, `--host-steps`, at every `--hidden` size too): ours
  through `study.host_training_loop.host_episode` (episodes until the steps are done;
  its first episode, on a throwaway state, compiles and is given apart), SB3's `learn`,
  and d3rlpy 2.8.1 TD3's `fit_online` in its own venv (`--d3rlpy-venv`, as
  parity_lunar.py makes it, with Box2D and pygame for Gymnasium 1.0's lander; it
  updates once its buffer holds more than a batch).

    python benchmarks/cell_speed_tasks.py [--steps 20000] [--host-steps 10000]
        [--hidden 256x256 64x64] [--tasks mountaincar lunar]

Prints a table (a row's network is marked "(presets)" when it is the task presets'
size), then for each MountainCar size how close ours' update comes to this core's
matrix-product rate (`update_rate`) and the ratio it would give if every FLOP ran at
that rate; last line: one JSON object with the figures and the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false "
                      "intra_op_parallelism_threads=1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# The TD3 settings of the parity benchmark (the same learner, measured for speed here).
from parity_lunar import (  # noqa: E402 (a sibling script: benchmarks/ is on sys.path)
    BATCH,
    GAMMA,
    HIDDEN,
    LR,
    POLICY_DELAY,
    TARGET_NOISE,
    TARGET_NOISE_CLIP,
    TAU,
)

EXPLORE_NOISE = 0.1


def learner_cfg(hidden=HIDDEN):
    from mixreplay.agent.ddpg import LearnerConfig

    return LearnerConfig(hidden=tuple(hidden), lr=LR, gamma=GAMMA, batch_size=BATCH, tau=TAU,
                         grad_clip=1e9, logit_penalty=0.0, twin_critics=True,
                         policy_delay=POLICY_DELAY, box_noise=EXPLORE_NOISE,
                         box_target_noise=TARGET_NOISE,
                         box_target_noise_clip=TARGET_NOISE_CLIP)


def ours_jax_job(item: dict, report) -> dict:
    """Our cell on a JAX-native task: compile CPU s, warm cell CPU s, steps, updates."""
    import jax

    from mixreplay.study.training_loop import TrainConfig, init_train, train_episodes
    from mixreplay.tasks.registry import get_task

    task = get_task(item["task"])
    episodes = max(1, item["steps"] // task.spec.max_steps)
    train_cfg = TrainConfig(episodes=episodes, update_schedule="every_steps",
                            update_every_steps=1, learning_starts=1,
                            buffer_capacity=episodes * task.spec.max_steps)
    state = init_train(jax.random.PRNGKey(item.get("seed", 0)), train_cfg,
                       learner_cfg(item["hidden"]), task)
    cpu = time.process_time()
    compiled = train_episodes.lower(state, episodes).compile()
    compile_cpu = time.process_time() - cpu
    jax.block_until_ready(compiled(state))  # warm: the first call's allocations
    cpu = time.process_time()
    out, log = compiled(state)
    jax.block_until_ready(out)
    cell_cpu = time.process_time() - cpu
    batch = jax.tree.map(lambda a: a[:BATCH], out.buffer.data)  # the cell's own steps
    rate = update_rate(item["hidden"], task, batch)
    report({"done": f"ours {item['task']} {item['hidden']}"})
    return {"compile_cpu_s": compile_cpu, "cell_cpu_s": cell_cpu,
            "env_steps": int(out.env_steps), "updates": int(out.updates),
            "episodes": episodes,
            "mean_return_last5": float(log.episode_return[-5:].mean()), **rate}


def update_rate(hidden, task, batch) -> dict:
    """How close ours' update comes to this core's product rate: the update with the
    actor every step (policy delay 1, so XLA's FLOP count holds no branch), its FLOPs by
    XLA's cost analysis, its best CPU time per update in a scan, and the best rate of
    XLA's fp32 dot at the update's largest product (batch x hidden x hidden); timed as
    train_throughput.py times its updates and dots."""
    import dataclasses

    import jax
    import jax.numpy as jnp
    from train_throughput import _best_rate, _flops

    from mixreplay.agent.ddpg import init_learner, update

    cfg = dataclasses.replace(learner_cfg(hidden), policy_delay=1)
    learner = init_learner(jax.random.PRNGKey(0), task.spec.obs_dim, cfg, task.spec.action)
    key = jax.random.PRNGKey(1)
    flops = _flops(jax.jit(update), learner, batch, key)
    n = max(20, int(2e10 // flops))  # about a third of a second at 60 GFLOP/s

    @jax.jit
    def updates(learner):
        step = lambda s, k: (update(s, batch, k)[0], None)  # noqa: E731
        return jax.lax.scan(step, learner, jax.random.split(key, n))[0]

    gflops = _best_rate(updates, (learner,), flops * n, 2.0) / 1e9
    h, m = int(hidden[0]), int(hidden[1])
    a = jax.random.normal(key, (BATCH, h), jnp.float32)
    b = jax.random.normal(key, (h, m), jnp.float32)
    reps = max(50, int(2e9 // (2.0 * BATCH * h * m)))

    @jax.jit
    def dots(a, b):  # each product feeds the next, so none is skipped
        return jax.lax.scan(lambda x, _: (jnp.tanh(x @ b) * 0.5 + a, None), a, None, reps)[0]

    dot_gflops = _best_rate(dots, (a, b), 2.0 * BATCH * h * m * reps, 2.0) / 1e9
    return {"update_flops_delay1": flops, "update_cpu_us_delay1": flops / gflops / 1e3,
            "update_gflops": gflops, "dot_gflops": dot_gflops,
            "fraction_of_dot_rate": gflops / dot_gflops}


def ours_host_job(item: dict, report) -> dict:
    """Our cell on a host task (`study.host_training_loop`): episodes until `steps`
    environment steps are done; the first episode of a throwaway state compiles."""
    import jax

    from mixreplay.study.host_training_loop import host_episode
    from mixreplay.study.training_loop import TrainConfig, init_train
    from mixreplay.tasks.gymnasium_task import GymnasiumTask

    task = GymnasiumTask(item["env"])
    train_cfg = TrainConfig(episodes=item["steps"], update_schedule="every_steps",
                            update_every_steps=1, learning_starts=1,
                            buffer_capacity=item["steps"] + task.spec.max_steps)
    cfg = learner_cfg(item["hidden"])
    env = task.make()
    cpu = time.process_time()
    warm, _, _, _ = host_episode(init_train(jax.random.PRNGKey(99), train_cfg, cfg, task), env)
    jax.block_until_ready(warm)
    compile_cpu = time.process_time() - cpu
    state = init_train(jax.random.PRNGKey(item.get("seed", 0)), train_cfg, cfg, task)
    cpu = time.process_time()
    episodes = 0
    while int(state.env_steps) < item["steps"]:
        state, _, _, _ = host_episode(state, env)
        episodes += 1
    jax.block_until_ready(state)
    cell_cpu = time.process_time() - cpu
    env.close()
    report({"done": f"ours {item['env']} {item['hidden']}"})
    return {"compile_cpu_s": compile_cpu, "cell_cpu_s": cell_cpu,
            "env_steps": int(state.env_steps), "updates": int(state.updates),
            "episodes": episodes}


def d3rlpy_online(item: dict) -> dict:
    """d3rlpy TD3 `fit_online` in its own venv (parity_lunar's), pinned to one core."""
    import subprocess
    import tempfile
    from pathlib import Path

    here = Path(__file__).resolve().parent
    sys.path.insert(0, str(here))
    from parity_lunar import ensure_d3rlpy_venv

    py = ensure_d3rlpy_venv(Path(item["venv"]))
    with tempfile.TemporaryDirectory(prefix="cell_speed_d3rlpy_") as out:
        cmd = [str(py), str(here / "d3rlpy_td3_runner.py"), "--online", item["env"], "-",
               out, "--seeds", "0", "--steps", str(item["steps"]),
               "--hidden", *map(str, item["hidden"]), "--batch", str(BATCH),
               "--lr", str(LR), "--gamma", str(GAMMA), "--tau", str(TAU),
               "--policy-delay", str(POLICY_DELAY), "--target-noise", str(TARGET_NOISE),
               "--target-noise-clip", str(TARGET_NOISE_CLIP),
               "--explore-noise", str(EXPLORE_NOISE),
               "--core", str(min(os.sched_getaffinity(0)))]
        proc = subprocess.run(cmd, capture_output=True, text=True,
                              env={**os.environ, "OMP_NUM_THREADS": "1"})
        if proc.returncode != 0:
            raise SystemExit(f"d3rlpy runner failed:\n{proc.stderr[-3000:]}")
        with open(os.path.join(out, "result.json")) as f:
            res = json.load(f)
    run = res["runs"][0]
    return {"cell_cpu_s": run["cpu_s"], "env_steps": run["env_steps"],
            "updates": run["updates"], "d3rlpy": res["d3rlpy"], "gymnasium": res["gymnasium"]}


def sb3_job(item: dict, report) -> dict:
    """Stable-Baselines3 TD3 `learn(total_timesteps=steps)` on a Gymnasium id."""
    import gymnasium as gym
    import numpy as np
    import torch
    from stable_baselines3 import TD3
    from stable_baselines3.common.noise import NormalActionNoise

    torch.set_num_threads(1)
    env = gym.make(item["env"])
    dim = env.action_space.shape[0]
    half = (env.action_space.high - env.action_space.low) / 2
    model = TD3("MlpPolicy", env, learning_rate=LR, buffer_size=item["steps"],
                learning_starts=0, batch_size=BATCH, tau=TAU, gamma=GAMMA, train_freq=1,
                gradient_steps=1, policy_delay=POLICY_DELAY,
                action_noise=NormalActionNoise(np.zeros(dim), EXPLORE_NOISE * half),
                target_policy_noise=TARGET_NOISE, target_noise_clip=TARGET_NOISE_CLIP,
                policy_kwargs={"net_arch": list(item["hidden"])}, device="cpu",
                seed=item.get("seed", 0), verbose=0)
    cpu = time.process_time()
    model.learn(total_timesteps=item["steps"])
    cell_cpu = time.process_time() - cpu
    report({"done": f"sb3 {item['env']} {item['hidden']}"})
    return {"cell_cpu_s": cell_cpu, "env_steps": int(model.num_timesteps),
            "updates": int(model._n_updates), "torch": torch.__version__}


def main(argv: list[str] | None = None) -> int:
    import importlib

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000, help="environment steps a cell")
    parser.add_argument("--hidden", nargs="+", default=["256x256", "64x64"],
                        help="network sizes, one cell each on every task (the actor's and "
                             "each critic's)")
    parser.add_argument("--tasks", nargs="+", default=["mountaincar", "lunar"],
                        choices=["mountaincar", "lunar"])
    parser.add_argument("--host-steps", type=int, default=10_000,
                        help="environment steps of the LunarLander (host) cell")
    parser.add_argument("--d3rlpy-venv", default=os.path.join(
        os.path.dirname(os.path.abspath(__file__)), ".venv-d3rlpy"),
        help="d3rlpy's own venv (made on first use, as by parity_lunar.py)")
    args = parser.parse_args(argv)

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    bench = importlib.import_module("cell_speed_tasks")  # importable by name in workers
    from mixreplay.study.backends.pinned_workers import map_pinned

    log = lambda i, m: print(f"  {m['done']}", file=sys.stderr, flush=True)  # noqa: E731
    load = os.getloadavg()
    res: dict = {"steps": args.steps, "loadavg_start": load}
    rows, notes = [], []
    from mixreplay.study.config import TD3_LEARNER

    preset = "x".join(str(int(w)) for w in TD3_LEARNER["hidden"])
    for hidden in args.hidden if "mountaincar" in args.tasks else []:
        width = [int(w) for w in hidden.split("x")]
        net = f"{hidden} (presets)" if hidden == preset else hidden
        ours = map_pinned(bench.ours_jax_job, [{"task": "gymnax/MountainCarContinuous-v0",
                                                "steps": args.steps, "hidden": width}],
                          workers=1, on_message=log)[0]
        sb3 = map_pinned(bench.sb3_job, [{"env": "MountainCarContinuous-v0",
                                          "steps": args.steps, "hidden": width}],
                         workers=1, on_message=log)[0]
        res[f"mountain_car_{hidden}"] = m = {
            "ours": ours, "sb3": sb3, "presets_size": hidden == preset,
            "sb3_over_ours_warm": sb3["cell_cpu_s"] / ours["cell_cpu_s"],
            "sb3_over_ours_with_compile": sb3["cell_cpu_s"]
            / (ours["cell_cpu_s"] + ours["compile_cpu_s"])}
        m["sb3_over_ours_at_dot_rate"] = m["sb3_over_ours_warm"] / ours["fraction_of_dot_rate"]
        notes.append(
            f"MountainCar {hidden}: ours' update (policy delay 1, "
            f"{ours['update_flops_delay1'] / 1e6:.1f} MFLOP) takes "
            f"{ours['update_cpu_us_delay1']:.0f} us, {ours['update_gflops']:.0f} GFLOP/s: "
            f"{ours['fraction_of_dot_rate']:.2f} of this core's rate for a "
            f"{BATCH} x {width[0]} x {width[1]} product ({ours['dot_gflops']:.0f} GFLOP/s); "
            f"every FLOP at that rate would make SB3 / ours "
            f"{m['sb3_over_ours_at_dot_rate']:.1f}x")
        rows += [f"| MountainCarContinuous-v0 | {net} | ours (gymnax) | {ours['env_steps']} | "
                 f"{ours['updates']} | {ours['cell_cpu_s']:.1f} | {ours['compile_cpu_s']:.1f} "
                 f"| SB3 {m['sb3_over_ours_warm']:.1f}x "
                 f"({m['sb3_over_ours_with_compile']:.1f}x) |",
                 f"| MountainCarContinuous-v0 | {net} | SB3 TD3 (Gymnasium) | "
                 f"{sb3['env_steps']} | {sb3['updates']} | {sb3['cell_cpu_s']:.1f} | - | 1 |"]
    env_id = "LunarLanderContinuous-v3"
    for hidden in args.hidden if "lunar" in args.tasks else []:
        width = [int(w) for w in hidden.split("x")]
        net = f"{hidden} (presets)" if hidden == preset else hidden
        item = {"env": env_id, "steps": args.host_steps, "hidden": width}
        ours = map_pinned(bench.ours_host_job, [item], workers=1, on_message=log)[0]
        sb3 = map_pinned(bench.sb3_job, [item], workers=1, on_message=log)[0]
        d3 = bench.d3rlpy_online({**item, "venv": str(args.d3rlpy_venv)})
        res[f"lunar_{hidden}"] = m = {
            "ours": ours, "sb3": sb3, "d3rlpy": d3, "presets_size": hidden == preset,
            "sb3_over_ours": sb3["cell_cpu_s"] / ours["cell_cpu_s"],
            "d3rlpy_over_ours": d3["cell_cpu_s"] / ours["cell_cpu_s"],
            "sb3_over_ours_with_compile": sb3["cell_cpu_s"]
            / (ours["cell_cpu_s"] + ours["compile_cpu_s"]),
            "d3rlpy_over_ours_with_compile": d3["cell_cpu_s"]
            / (ours["cell_cpu_s"] + ours["compile_cpu_s"])}
        rows += [f"| {env_id} | {net} | ours (host loop) | {ours['env_steps']} | "
                 f"{ours['updates']} | {ours['cell_cpu_s']:.1f} | "
                 f"{ours['compile_cpu_s']:.1f} (first episode) | "
                 f"SB3 {m['sb3_over_ours']:.1f}x ({m['sb3_over_ours_with_compile']:.1f}x), "
                 f"d3rlpy {m['d3rlpy_over_ours']:.1f}x "
                 f"({m['d3rlpy_over_ours_with_compile']:.1f}x) |",
                 f"| {env_id} | {net} | SB3 TD3 | {sb3['env_steps']} | {sb3['updates']} | "
                 f"{sb3['cell_cpu_s']:.1f} | - | 1 |",
                 f"| {env_id} | {net} | d3rlpy TD3 (fit_online) | {d3['env_steps']} | "
                 f"{d3['updates']} | {d3['cell_cpu_s']:.1f} | - | 1 |"]
    res["loadavg_end"] = os.getloadavg()
    print(f"one cell of {args.steps} (MountainCar) / {args.host_steps} (LunarLander) "
          "environment steps, one update per step; load average "
          f"{load[0]:.1f} at the start, {res['loadavg_end'][0]:.1f} at the end")
    print("| task | network | learner | env steps | updates | CPU s, cell | CPU s, compile | "
          "peer / ours (with the compile) |")
    print("| --- | --- | --- | ---: | ---: | ---: | ---: | ---: |")
    print("\n".join(rows))
    for note in notes:
        print(note)
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
