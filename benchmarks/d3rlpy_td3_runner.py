"""d3rlpy TD3 trained offline on given transitions; run by benchmarks/parity_lunar.py.

This script runs in its own virtual environment (d3rlpy 2.8.1 pins gymnasium 1.0.0 and
pulls in the old gym, neither of which fit the project's environment), so it imports
neither mixreplay nor anything the project ships: numpy, torch and d3rlpy only.

    python d3rlpy_td3_runner.py DATA.npz OUT_DIR --seeds 0 1 2 --steps 20000 \
        --hidden 256 256 --batch 256 --lr 3e-4 --gamma 0.99 --tau 0.005 [--core 1]
    python d3rlpy_td3_runner.py --online ENV_ID - OUT_DIR --seeds 0 --steps 5000 ...

With `--online ENV_ID` (benchmarks/cell_speed_tasks.py) it trains from scratch on
Gymnasium's ENV_ID instead (`fit_online`, one update per environment step from the
first on, Gaussian exploration noise `--explore-noise`, a FIFO buffer of every step) and
writes only OUT_DIR/result.json with the CPU seconds of `fit_online`.

DATA.npz holds the arrays obs, action, reward, next_obs, terminated (no pickle). Each
transition becomes its own episode of an `MDPDataset`, so d3rlpy's transition picker
returns exactly the stored next observation: a non-terminal transition is the two rows
(obs, action, reward) and (next_obs, zeros, 0) ending in a timeout; a terminal one the
single row (obs, action, reward) ending in a termination (d3rlpy then bootstraps from
nothing, as the other learners do). Sampling is uniform over the transitions.

Per seed it writes OUT_DIR/actor_SEED.npz: the actor's linear layers in order (w0, b0,
w1, b1, ...; torch's (out, in) weights), the probe observations of DATA.npz's `probe`
array and d3rlpy's deterministic actions for them (so the caller can check its own
forward pass of the weights); and OUT_DIR/result.json: per seed the CPU seconds of
`fit` (time.process_time, this process, one torch thread) and the versions.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np


def build_dataset(data):
    import d3rlpy

    obs = data["obs"].astype(np.float32)
    nxt = data["next_obs"].astype(np.float32)
    act = data["action"].astype(np.float32)
    rew = data["reward"].astype(np.float32)
    term = data["terminated"].astype(bool)
    n = len(rew)
    rows = n + int((~term).sum())
    # row of each transition's (obs, action, reward); a non-terminal one is followed by
    # its next observation's row
    start = np.concatenate([[0], np.cumsum(np.where(term, 1, 2))[:-1]])
    o = np.zeros((rows, obs.shape[1]), np.float32)
    a = np.zeros((rows, act.shape[1]), np.float32)
    r = np.zeros((rows, 1), np.float32)
    terminals = np.zeros(rows, np.float32)
    timeouts = np.zeros(rows, np.float32)
    o[start], a[start], r[start, 0] = obs, act, rew
    terminals[start[term]] = 1.0
    follow = start[~term] + 1
    o[follow] = nxt[~term]
    timeouts[follow] = 1.0
    dataset = d3rlpy.dataset.MDPDataset(
        observations=o, actions=a, rewards=r, terminals=terminals, timeouts=timeouts,
        action_space=d3rlpy.constants.ActionSpace.CONTINUOUS)
    if dataset.transition_count != n:
        raise SystemExit(f"d3rlpy dataset holds {dataset.transition_count} transitions, "
                         f"expected {n}")
    return dataset


def actor_layers(algo) -> list[np.ndarray]:
    """The policy's nn.Linear weights and biases in forward order."""
    import torch

    policy = algo.impl.modules.policy
    out = []
    for module in policy.modules():
        if isinstance(module, torch.nn.Linear):
            out += [module.weight.detach().cpu().numpy(), module.bias.detach().cpu().numpy()]
    return out


def make_algo(args):
    import d3rlpy

    encoder = d3rlpy.models.VectorEncoderFactory(hidden_units=list(args.hidden))
    return d3rlpy.algos.TD3Config(
        actor_learning_rate=args.lr, critic_learning_rate=args.lr,
        actor_encoder_factory=encoder, critic_encoder_factory=encoder,
        batch_size=args.batch, gamma=args.gamma, tau=args.tau, n_critics=2,
        target_smoothing_sigma=args.target_noise,
        target_smoothing_clip=args.target_noise_clip,
        update_actor_interval=args.policy_delay,
    ).create(device="cpu:0")


def online(args) -> int:
    """`fit_online` on Gymnasium's `args.online`, every seed; result.json with CPU s."""
    import d3rlpy
    import gymnasium as gym
    import torch

    os.makedirs(args.out, exist_ok=True)
    result = {"d3rlpy": d3rlpy.__version__, "torch": torch.__version__,
              "gymnasium": gym.__version__, "runs": []}
    for seed in args.seeds:
        d3rlpy.seed(seed)
        env = gym.make(args.online)
        d3rlpy.envs.seed_env(env, seed)
        algo = make_algo(args)
        buffer = d3rlpy.dataset.create_fifo_replay_buffer(limit=args.steps, env=env)
        cpu = time.process_time()
        algo.fit_online(env, buffer=buffer,
                        explorer=d3rlpy.algos.NormalNoise(std=args.explore_noise),
                        n_steps=args.steps, n_steps_per_epoch=args.steps,
                        update_interval=1, update_start_step=0, save_interval=args.steps + 1,
                        show_progress=False,
                        logger_adapter=d3rlpy.logging.NoopAdapterFactory())
        cpu = time.process_time() - cpu
        result["runs"].append({"seed": seed, "cpu_s": cpu, "env_steps": args.steps,
                               "updates": int(algo.grad_step)})
        env.close()
        print(f"  d3rlpy online seed {seed}: {cpu:.1f} CPU s", file=sys.stderr, flush=True)
    with open(os.path.join(args.out, "result.json"), "w") as f:
        json.dump(result, f)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data")
    parser.add_argument("out")
    parser.add_argument("--seeds", type=int, nargs="+", required=True)
    parser.add_argument("--steps", type=int, required=True)
    parser.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--gamma", type=float, default=0.99)
    parser.add_argument("--tau", type=float, default=0.005)
    parser.add_argument("--policy-delay", type=int, default=2)
    parser.add_argument("--target-noise", type=float, default=0.2)
    parser.add_argument("--target-noise-clip", type=float, default=0.5)
    parser.add_argument("--core", type=int, default=None, help="pin to this core")
    parser.add_argument("--online", default=None, help="train online on this Gymnasium id")
    parser.add_argument("--explore-noise", type=float, default=0.1)
    args = parser.parse_args(argv)
    if args.core is not None:
        os.sched_setaffinity(0, {args.core})

    import d3rlpy
    import torch

    torch.set_num_threads(1)
    if args.online is not None:
        return online(args)
    with np.load(args.data, allow_pickle=False) as f:
        data = {k: f[k] for k in f.files}
    dataset = build_dataset(data)
    os.makedirs(args.out, exist_ok=True)
    result = {"d3rlpy": d3rlpy.__version__, "torch": torch.__version__, "runs": []}
    for seed in args.seeds:
        d3rlpy.seed(seed)
        algo = make_algo(args)
        cpu = time.process_time()
        algo.fit(dataset, n_steps=args.steps, n_steps_per_epoch=args.steps,
                 show_progress=False, save_interval=args.steps + 1,
                 logger_adapter=d3rlpy.logging.NoopAdapterFactory())
        cpu = time.process_time() - cpu
        probe = data["probe"].astype(np.float32)
        layers = actor_layers(algo)
        np.savez(os.path.join(args.out, f"actor_{seed}.npz"), probe=probe,
                 probe_actions=np.asarray(algo.predict(probe), np.float32),
                 **{f"{'wb'[i % 2]}{i // 2}": a for i, a in enumerate(layers)})
        result["runs"].append({"seed": seed, "cpu_s": cpu})
        print(f"  d3rlpy seed {seed}: {cpu:.1f} CPU s", file=sys.stderr, flush=True)
    with open(os.path.join(args.out, "result.json"), "w") as f:
        json.dump(result, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
