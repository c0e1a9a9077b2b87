"""Learning parity on the same data: our TD3 vs Stable-Baselines3 TD3 vs d3rlpy TD3, offline.

LunarLanderContinuous-v3. The data, made once per run:

- demonstrations: the `heuristic` demonstrator (Gymnasium's own lander heuristic),
  recorded with `demos.record_task.record` into a temporary data directory (whole
  episodes until at least `--demos` transitions) and loaded back with
  `load_minari_transitions`;
- self-exploration: `--explore` transitions of uniformly random actions (whole
  episodes through `run_host_episode`), standing in for the agent's own experience;
- one mixed buffer of `--size` slots per demonstration ratio p (1 and 0.5), drawn with
  `data.mixing.mix_buffers`; the same buffer for all three learners.

Each learner trains offline on it (no environment step), `--seeds` seeds, the same
`--updates` gradient updates, with the same networks (actor and two critics of 256 x
256 ReLU), batch 256, Adam lr 3e-4 (eps 1e-8), gamma 0.99, tau 0.005, TD3's policy
delay 2 and target smoothing noise 0.2 clipped at 0.5, no gradient clipping:

- ours: `agent.ddpg.update` steps in a jitted `lax.scan` over batches drawn with
  `buffer_sample` (`LearnerConfig(twin_critics=True, policy_delay=2,
  box_target_noise=0.2, logit_penalty=0, grad_clip=1e9)`: the clip never acts);
- Stable-Baselines3 TD3: its replay buffer's arrays written with the same
  transitions, then `model.train(gradient_steps=updates, batch_size=256)` alone;
- d3rlpy 2.8.1 TD3: in its own virtual environment (d3rlpy pins gymnasium 1.0.0 and
  the old gym), made on first use at `--d3rlpy-venv` (torch 2.13.0 then d3rlpy
  2.8.1), fed the transitions as .npz by `benchmarks/d3rlpy_td3_runner.py`, which
  returns the trained actor's weights (.npz); the weights' forward pass here is
  checked against d3rlpy's own actions on probe observations.

Every trained policy is evaluated deterministically with `evaluate_host` on the same
`--eval-seeds` episodes (seeds 900000 + i): success is the task's rule (terminated
with return >= 200), and the mean return. CPU seconds are `time.process_time` of the
training alone (ours after its one compilation, which is given apart), one core each:
every learner runs in its own process pinned to one core (ours and SB3 per ratio in
`map_pinned` workers, d3rlpy per ratio in its venv, `os.sched_setaffinity`), all at
the same time, with one XLA / torch thread.

    python benchmarks/parity_lunar.py [--updates 5000] [--seeds 3] [--data-dir DIR]

Prints one table per p (mean over seeds with a 95 % t interval; a success rate's
interval is clipped to [0, 100]); last line: one JSON object with every run.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false "
                      "intra_op_parallelism_threads=1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ENV_ID = "LunarLanderContinuous-v3"
HERE = Path(__file__).resolve().parent
D3RLPY = "d3rlpy==2.8.1"
TORCH = "torch==2.13.0"
D3RLPY_ENVS = ("box2d==2.3.10", "pygame>=2.1.3")  # Gymnasium 1.0's lander, online cells
HIDDEN = (256, 256)
BATCH = 256
LR = 3e-4
GAMMA = 0.99
TAU = 0.005
POLICY_DELAY = 2
TARGET_NOISE = 0.2
TARGET_NOISE_CLIP = 0.5
EVAL_SEED0 = 900_000
EXPLORE_SEED0 = 500_000
SCAN = 500  # updates per jitted call of ours


def learner_cfg():
    from mixreplay.agent.ddpg import LearnerConfig

    return LearnerConfig(hidden=HIDDEN, lr=LR, gamma=GAMMA, batch_size=BATCH, tau=TAU,
                         grad_clip=1e9, logit_penalty=0.0, twin_critics=True,
                         policy_delay=POLICY_DELAY, box_target_noise=TARGET_NOISE,
                         box_target_noise_clip=TARGET_NOISE_CLIP)


# ---------------------------------------------------------------------------- data


def make_data(data_dir: Path, n_demos: int, n_explore: int):
    """(demonstrations, self-exploration, info) as Transitions."""
    import numpy as np

    from mixreplay.data.datasets.minari_source import load_minari_transitions
    from mixreplay.demos.record_task import record
    from mixreplay.tasks.gymnasium_task import GymnasiumTask, run_host_episode

    task = GymnasiumTask(ENV_ID)
    rec = record(ENV_ID, "heuristic", "bench/lunar-heuristic-v0", count=n_demos,
                 data_dir=data_dir)
    demos, _ = load_minari_transitions("bench/lunar-heuristic-v0", task, source="demos",
                                       data_dir=data_dir)
    env = task.make()
    parts, total, episodes, rng = [], 0, 0, np.random.default_rng(EXPLORE_SEED0)
    low, high = task.action_space.low, task.action_space.high
    try:
        while total < n_explore:
            ep = run_host_episode(env, task, EXPLORE_SEED0 + episodes,
                                  lambda obs, t: rng.uniform(low, high))
            parts.append(ep.transitions.take(np.flatnonzero(ep.active)))
            total += ep.steps
            episodes += 1
    finally:
        env.close()
    from mixreplay.data.transition import Transition

    explore = Transition.concatenate(parts).to_numpy()
    info = {"demo_episodes": rec.episodes, "demo_transitions": rec.transitions,
            "demo_successes": rec.successes, "explore_episodes": episodes,
            "explore_transitions": explore.size,
            "demo_mean_reward": float(np.mean(demos.reward)),
            "explore_mean_reward": float(np.mean(explore.reward))}
    return task, demos, explore, info


# ----------------------------------------------------------------------------- ours


def ours_trainer(task):
    """(train(seed, buffer, updates) -> (actor params, CPU s), compile CPU s, policy_fn)."""
    import jax

    from mixreplay.agent.ddpg import init_learner, policy_action, update
    from mixreplay.data.replay import buffer_sample

    cfg, spec = learner_cfg(), task.spec

    def one(carry, key):
        state, buf = carry
        key_sample, key_update = jax.random.split(key)
        state, metrics = update(state, buffer_sample(key_sample, buf, BATCH), key_update)
        return (state, buf), metrics["critic_loss"]

    @jax.jit
    def chunk(state, buf, key):
        (state, _), losses = jax.lax.scan(one, (state, buf), jax.random.split(key, SCAN))
        return state, losses

    def train(seed: int, buf, updates: int):
        key_init, key = jax.random.split(jax.random.PRNGKey(seed))
        state = init_learner(key_init, spec.obs_dim, cfg, spec.action)
        cpu = time.process_time()
        for i in range(updates // SCAN):
            state, losses = chunk(state, buf, jax.random.fold_in(key, i))
        jax.block_until_ready(state)
        return state.actor_params, time.process_time() - cpu

    act = jax.jit(lambda params, obs: policy_action(cfg, params, obs, spec.action))

    def policy_fn(params):
        import numpy as np

        return lambda obs: np.asarray(act(params, obs))

    return train, chunk, policy_fn


def compile_ours(chunk, task, buf) -> float:
    import jax

    from mixreplay.agent.ddpg import init_learner

    spec = task.spec
    state = init_learner(jax.random.PRNGKey(0), spec.obs_dim, learner_cfg(), spec.action)
    cpu = time.process_time()
    chunk.lower(state, buf, jax.random.PRNGKey(0)).compile()
    jax.block_until_ready(chunk(state, buf, jax.random.PRNGKey(0)))
    return time.process_time() - cpu


# ------------------------------------------------------------------------------ SB3


def sb3_train(task, tr, seed: int, updates: int):
    """(SB3 TD3 model, training CPU s) trained on the transitions `tr` alone."""
    import numpy as np
    import torch
    from stable_baselines3 import TD3

    torch.set_num_threads(1)
    env = task.make()
    model = TD3("MlpPolicy", env, learning_rate=LR, buffer_size=tr.size, learning_starts=0,
                batch_size=BATCH, tau=TAU, gamma=GAMMA, policy_delay=POLICY_DELAY,
                target_policy_noise=TARGET_NOISE, target_noise_clip=TARGET_NOISE_CLIP,
                policy_kwargs={"net_arch": list(HIDDEN)}, device="cpu", seed=seed,
                verbose=0)
    rb = model.replay_buffer
    rb.observations[:, 0] = tr.obs
    rb.next_observations[:, 0] = tr.next_obs
    rb.actions[:, 0] = tr.action
    rb.rewards[:, 0] = tr.reward
    rb.dones[:, 0] = tr.terminated  # a time limit is no termination: bootstrap
    rb.timeouts[:, 0] = np.zeros(tr.size, np.float32)
    rb.full, rb.pos = True, 0
    model._setup_learn(total_timesteps=1)  # the logger train() writes to
    cpu = time.process_time()
    model.train(gradient_steps=updates, batch_size=BATCH)
    cpu = time.process_time() - cpu
    env.close()
    return model, cpu


def sb3_policy(model):
    import numpy as np

    return lambda obs: np.asarray(model.predict(obs, deterministic=True)[0])


# --------------------------------------------------------------------------- d3rlpy


def ensure_d3rlpy_venv(venv: Path) -> Path:
    """The python of the d3rlpy venv, made (torch from the local CPU wheel first) if missing."""
    py = venv / "bin" / "python"
    stamp = venv / ".installed"
    want = " ".join((TORCH, D3RLPY, *D3RLPY_ENVS))
    if stamp.exists() and stamp.read_text() == want:
        return py
    print(f"making the d3rlpy venv at {venv} ...", file=sys.stderr, flush=True)
    subprocess.run([shutil.which("python3") or "python3", "-m", "venv", str(venv)],
                   check=True)
    for pkg in (TORCH, D3RLPY, *D3RLPY_ENVS):
        subprocess.run([str(py), "-m", "pip", "install", "-q", pkg], check=True)
    stamp.write_text(want)
    return py


def run_d3rlpy(py: Path, tr, probe, out: Path, seeds, updates: int, core: int) -> None:
    """Run the d3rlpy runner on the transitions `tr`, pinned to `core`, into `out`."""
    import numpy as np

    out.mkdir(parents=True, exist_ok=True)
    data = out / "data.npz"
    np.savez(data, obs=tr.obs, action=tr.action, reward=tr.reward, next_obs=tr.next_obs,
             terminated=tr.terminated, probe=probe)
    cmd = [str(py), str(HERE / "d3rlpy_td3_runner.py"), str(data), str(out),
           "--seeds", *map(str, seeds), "--steps", str(updates),
           "--hidden", *map(str, HIDDEN), "--batch", str(BATCH), "--lr", str(LR),
           "--gamma", str(GAMMA), "--tau", str(TAU), "--policy-delay", str(POLICY_DELAY),
           "--target-noise", str(TARGET_NOISE), "--target-noise-clip", str(TARGET_NOISE_CLIP),
           "--core", str(core)]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    with open(out / "log.txt", "w") as log:
        proc = subprocess.run(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        raise SystemExit(f"d3rlpy runner failed:\n{(out / 'log.txt').read_text()[-3000:]}")


def d3rlpy_actor(path: Path):
    """(policy_fn, max |forward - d3rlpy's actions| on the probe) of a saved actor."""
    import numpy as np

    with np.load(path, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files}
    layers = [(arrays[f"w{i}"], arrays[f"b{i}"]) for i in range(len(arrays) // 2)
              if f"w{i}" in arrays]

    def forward(obs):
        x = np.asarray(obs, np.float32)
        for i, (w, b) in enumerate(layers):
            x = x @ w.T + b
            x = np.maximum(x, 0) if i < len(layers) - 1 else np.tanh(x)
        return x

    err = float(np.max(np.abs(forward(arrays["probe"]) - arrays["probe_actions"])))
    return forward, err


# ---------------------------------------------------------------------------- stats


def t_interval(values) -> tuple[float, float]:
    """(mean, half-width of the 95 % t interval) over seeds."""
    import numpy as np
    from scipy import stats

    v = np.asarray(values, np.float64)
    if len(v) < 2:
        return float(v.mean()), float("nan")
    return float(v.mean()), float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1)
                                  / np.sqrt(len(v)))


def evaluate(task, policy, n: int) -> dict:
    import numpy as np

    from mixreplay.tasks.gymnasium_task import evaluate_host

    res = evaluate_host(task, policy, EVAL_SEED0 + np.arange(n))
    return {"mean_return": float(np.mean(res["episode_return"])),
            "success": float(np.mean(res["success"]))}


def table(p: float, runs: dict[str, list[dict]]) -> str:
    rows = [f"p = {p}",
            "| learner | seeds | mean return [95 % CI] | success % [95 % CI] | "
            "CPU s per run [95 % CI] |",
            "| --- | ---: | ---: | ---: | ---: |"]
    cpu = {}
    for name, rs in runs.items():
        if not rs:
            continue
        ret, ret_h = t_interval([r["mean_return"] for r in rs])
        suc, suc_h = t_interval([100 * r["success"] for r in rs])
        c, c_h = t_interval([r["cpu_s"] for r in rs])
        cpu[name] = c
        rows.append(f"| {name} | {len(rs)} | {ret:.1f} [{ret - ret_h:.1f}, {ret + ret_h:.1f}] "
                    f"| {suc:.1f} [{max(suc - suc_h, 0):.1f}, {min(suc + suc_h, 100):.1f}] "
                    f"| {c:.1f} [{c - c_h:.1f}, {c + c_h:.1f}] |")
    ratios = [f"{other} / ours {cpu[other] / cpu['ours']:.1f}x"
              for other in ("SB3", "d3rlpy") if other in cpu and "ours" in cpu]
    if ratios:
        rows.append("CPU time " + ", ".join(ratios) + " (ours is that many times faster)")
    return "\n".join(rows)


# ----------------------------------------------------------------------------- jobs


def save_transitions(path: Path, tr) -> None:
    import numpy as np

    np.savez(path, **{k: np.asarray(v) for k, v in zip(tr._fields, tr, strict=True)})


def load_transitions(path: Path):
    import numpy as np

    from mixreplay.data.transition import Transition

    with np.load(path, allow_pickle=False) as f:
        return Transition(*(f[k] for k in Transition._fields))


def learner_job(item: dict, report) -> dict:
    """Train and evaluate `item['learner']` ('ours' or 'SB3') on one buffer, every seed."""
    import torch

    from mixreplay.data.replay import buffer_from_transitions
    from mixreplay.tasks.gymnasium_task import GymnasiumTask

    torch.set_num_threads(1)
    task = GymnasiumTask(ENV_ID)
    tr = load_transitions(Path(item["data"]))
    out: dict = {"runs": []}
    if item["learner"] == "ours":
        train, chunk, policy_fn = ours_trainer(task)
        buf = buffer_from_transitions(tr)
        out["compile_cpu_s"] = compile_ours(chunk, task, buf)
    for seed in item["seeds"]:
        if item["learner"] == "ours":
            params, cpu = train(seed, buf, item["updates"])
            policy = policy_fn(params)
        else:
            model, cpu = sb3_train(task, tr, seed, item["updates"])
            policy = sb3_policy(model)
        out["runs"].append({"seed": seed, "cpu_s": cpu,
                            **evaluate(task, policy, item["eval_seeds"])})
        report({"done": f"p={item['p']} {item['learner']} {out['runs'][-1]}"})
    return out


def _keep_error(errors: list, fn, *args) -> None:
    """fn(*args), its exception appended to `errors` (a thread's, for the caller)."""
    try:
        fn(*args)
    except BaseException as e:  # noqa: BLE001 (SystemExit too: raised again by the caller)
        errors.append(e)


# ----------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    import importlib

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=5_000,
                        help="gradient updates per run (a multiple of 500)")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--demos", type=int, default=50_000,
                        help="demonstration transitions to record (whole episodes)")
    parser.add_argument("--explore", type=int, default=50_000,
                        help="uniform-random self-exploration transitions")
    parser.add_argument("--size", type=int, default=50_000, help="slots of a mixed buffer")
    parser.add_argument("--ratios", type=float, nargs="+", default=[1.0, 0.5])
    parser.add_argument("--eval-seeds", type=int, default=50)
    parser.add_argument("--skip-d3rlpy", action="store_true")
    parser.add_argument("--d3rlpy-venv", type=Path, default=HERE / ".venv-d3rlpy",
                        help="where d3rlpy's own venv lives (made on first use)")
    parser.add_argument("--data-dir", type=Path, default=None,
                        help="keep the recorded demonstrations here (default: a temporary "
                        "directory); a second run finds them recorded")
    args = parser.parse_args(argv)
    if args.updates % SCAN:
        parser.error(f"--updates must be a multiple of {SCAN}")

    sys.path.insert(0, str(HERE))
    bench = importlib.import_module("parity_lunar")  # importable by name in workers
    d3_py = None if args.skip_d3rlpy else ensure_d3rlpy_venv(args.d3rlpy_venv)

    import jax
    import numpy as np
    import torch

    from mixreplay.data.mixing import mix_buffers
    from mixreplay.study.backends.pinned_workers import available_cores, map_pinned

    cores = available_cores()
    load = os.getloadavg()
    seeds = list(range(args.seeds))
    res: dict = {"env": ENV_ID, "updates": args.updates, "seeds": args.seeds,
                 "eval_episodes": args.eval_seeds, "hidden": list(HIDDEN), "batch": BATCH,
                 "lr": LR, "gamma": GAMMA, "tau": TAU, "loadavg_start": load,
                 "torch": torch.__version__, "jax": jax.__version__, "runs": {}}
    log = lambda i, m: print(f"  {m['done']}", file=sys.stderr, flush=True)  # noqa: E731
    with tempfile.TemporaryDirectory(prefix="parity_lunar_") as tmp:
        tmp = Path(tmp)
        task, demos, explore, info = make_data(args.data_dir or tmp / "data", args.demos,
                                               args.explore)
        res["data"] = info
        print(f"data: {info}", file=sys.stderr, flush=True)
        probe = np.asarray(explore.obs[:64], np.float32)
        items, d3_threads, d3_outs, d3_errors = [], [], {}, []
        for i, p in enumerate(args.ratios):
            tr = mix_buffers(jax.random.PRNGKey(0), demos, explore, p, args.size).transitions
            save_transitions(tmp / f"buffer_{p}.npz", tr)
            for learner in ("ours", "SB3"):
                items.append({"learner": learner, "p": p, "data": str(tmp / f"buffer_{p}.npz"),
                              "seeds": seeds, "updates": args.updates,
                              "eval_seeds": args.eval_seeds})
            if d3_py is not None:  # one process per ratio, meanwhile, one core each
                d3_outs[p] = tmp / f"d3rlpy_{p}"
                th = threading.Thread(target=_keep_error, args=(
                    d3_errors, run_d3rlpy, d3_py, tr, probe, d3_outs[p], seeds,
                    args.updates, cores[(i + 1) % len(cores)]))
                th.start()
                d3_threads.append(th)
        results = map_pinned(bench.learner_job, items, workers=len(items), on_message=log)
        for item, out in zip(items, results, strict=True):
            runs = res["runs"].setdefault(str(item["p"]), {"ours": [], "SB3": [], "d3rlpy": []})
            runs[item["learner"]] = out["runs"]
            if "compile_cpu_s" in out:
                res["ours_compile_cpu_s"] = out["compile_cpu_s"]
        for th in d3_threads:
            th.join()
        if d3_errors:
            raise d3_errors[0]
        for p, out_dir in d3_outs.items():
            out = json.loads((out_dir / "result.json").read_text())
            res["d3rlpy"], res["d3rlpy_torch"] = out["d3rlpy"], out["torch"]
            for run in out["runs"]:
                forward, err = d3rlpy_actor(out_dir / f"actor_{run['seed']}.npz")
                if err > 1e-4:
                    raise SystemExit(f"d3rlpy actor export: forward pass differs by {err}")
                res["runs"][str(p)]["d3rlpy"].append(
                    {**run, **evaluate(task, forward, args.eval_seeds)})
                print(f"  p={p} d3rlpy {res['runs'][str(p)]['d3rlpy'][-1]}", file=sys.stderr,
                      flush=True)
    res["loadavg_end"] = os.getloadavg()
    print(f"{ENV_ID}, offline TD3, {args.updates} updates per run, {args.eval_seeds} "
          f"evaluation episodes per run; demonstrations {info['demo_transitions']} "
          f"({info['demo_episodes']} episodes), self-exploration "
          f"{info['explore_transitions']} uniform random ({info['explore_episodes']} "
          f"episodes), mixed buffers of {args.size}; ours compiles once per process in "
          f"{res['ours_compile_cpu_s']:.1f} CPU s; load average {load[0]:.1f} at the start, "
          f"{res['loadavg_end'][0]:.1f} at the end")
    for p in args.ratios:
        print(table(p, res["runs"][str(p)]))
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
