"""Wall-clock of one study cell (1,000 episodes), ours vs Stable-Baselines3 DDPG, side by side.

Both learners get the same pre-filled fixed replay buffer (the study's mode 'fixed':
nothing is appended), the same schedule (one episode in the environment, then
`updates_per_episode` gradient updates of `batch_size` samples), the same network
(two hidden layers of 64, ReLU), Adam lr 1e-2, gamma 0.95, tau 0.01, and one CPU
core each (pinned; one XLA / torch thread). SB3 runs on our Gymnasium env
(`mixreplay/ObstacleNav-v0`), the one its users would pick. Ours is timed twice: the
first cell (including the jit compilation) and a second, warm one; the study's
workers compile once per process and run many cells.

    python benchmarks/study_wallclock.py [--episodes 1000] [--updates 1] [--batch 1024]

Last line: one JSON object with both times and the ratios, also in CPU time (the
process's, one thread each), the figure that compares on a machine shared with
other jobs.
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


def make_buffer(n: int, seed: int = 0):
    """n transitions of the untrained (random-like) Gumbel policy, in collection order."""
    import jax
    import numpy as np

    from mixreplay.agent.ddpg import LearnerConfig, init_learner
    from mixreplay.env.core import EnvParams
    from mixreplay.study.training_loop import flatten_collected, rollout_episode

    params = EnvParams()
    cfg = LearnerConfig()
    learner = init_learner(jax.random.PRNGKey(seed), params.obs_dim, cfg)
    episodes = n // params.max_steps + 200
    keys = jax.random.split(jax.random.PRNGKey(seed + 1), episodes)
    roll = jax.jit(jax.vmap(lambda k: rollout_episode(k, learner.actor_params, cfg, params, True)))
    trs, active, _ = roll(keys)
    tr = flatten_collected(trs, active)
    return tr.take(np.arange(n))


def time_ours(tr, episodes: int, updates: int, batch: int, chunk: int) -> tuple[float, ...]:
    """(first cell incl. compile, warm cell, warm cell's CPU time) seconds."""
    import jax

    from mixreplay.agent.ddpg import LearnerConfig
    from mixreplay.data.replay import buffer_from_transitions
    from mixreplay.env.core import EnvParams
    from mixreplay.study.training_loop import TrainConfig, init_train, train_episodes

    buf = buffer_from_transitions(tr)
    tc = TrainConfig(episodes=episodes, updates_per_episode=updates, mode="fixed",
                     checkpoint_every=chunk)
    lc = LearnerConfig(batch_size=batch)
    times = []
    for seed in (0, 1):
        t0, cpu0 = time.perf_counter(), time.process_time()
        state = init_train(jax.random.PRNGKey(seed), tc, lc, EnvParams(), buf)
        for _ in range(episodes // chunk):
            state, log = train_episodes(state, chunk)
            jax.block_until_ready(state.learner.actor_params)  # the study saves each chunk
        times.append(time.perf_counter() - t0)
    return times[0], times[1], time.process_time() - cpu0


def time_sb3(tr, episodes: int, updates: int, batch: int) -> tuple[float, int, int]:
    """(seconds, CPU seconds, episodes run, gradient updates) of SB3 DDPG on the fixed buffer."""
    import gymnasium as gym
    import numpy as np
    import torch
    from stable_baselines3 import DDPG
    from stable_baselines3.common.callbacks import BaseCallback

    from mixreplay.env.registration import register_envs

    torch.set_num_threads(1)
    register_envs()
    env = gym.make("mixreplay/ObstacleNav-v0")
    n = tr.size
    model = DDPG(
        "MlpPolicy", env, learning_rate=1e-2, buffer_size=n, learning_starts=0,
        batch_size=batch, tau=0.01, gamma=0.95, train_freq=(1, "episode"),
        gradient_steps=updates, policy_kwargs={"net_arch": [64, 64]}, device="cpu",
        seed=0, verbose=0,
    )
    rb = model.replay_buffer
    rb.observations[:n, 0] = tr.obs
    rb.next_observations[:n, 0] = tr.next_obs
    rb.actions[:n, 0] = 2.0 * tr.action - 1.0  # SB3 stores actions scaled to [-1, 1]
    rb.rewards[:n, 0] = tr.reward
    rb.dones[:n, 0] = tr.terminated | tr.truncated
    rb.timeouts[:n, 0] = tr.truncated & ~tr.terminated  # bootstrap on truncation
    rb.pos, rb.full = 0, True

    def keep_fixed(self, replay_buffer, buffer_action, new_obs, reward, dones, infos):
        self._last_original_obs = self._last_obs
        self._last_obs = new_obs

    model._store_transition = keep_fixed.__get__(model)

    class StopAfter(BaseCallback):
        def __init__(self):
            super().__init__()
            self.done = 0

        def _on_step(self) -> bool:
            if self.done >= episodes:  # first step after the last episode's training
                return False
            self.done += int(np.sum(self.locals["dones"]))
            return True

    stop = StopAfter()
    t0, cpu0 = time.perf_counter(), time.process_time()
    max_steps = env.unwrapped.params.max_steps
    model.learn(total_timesteps=episodes * max_steps + 1, callback=stop)
    return (time.perf_counter() - t0, time.process_time() - cpu0, stop.done,
            int(model._n_updates))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--updates", type=int, default=1, help="updates per episode (study default)")
    ap.add_argument("--batch", type=int, default=1024, help="batch size (study default)")
    ap.add_argument("--buffer", type=int, default=100_000)
    ap.add_argument("--chunk", type=int, default=100, help="episodes per jitted chunk")
    args = ap.parse_args()
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    print(f"filling a {args.buffer}-transition buffer", file=sys.stderr)
    tr = make_buffer(args.buffer)
    print("ours ...", file=sys.stderr)
    first, warm, warm_cpu = time_ours(tr, args.episodes, args.updates, args.batch, args.chunk)
    print(f"ours: {first:.1f} s first cell (with compile), {warm:.1f} s warm", file=sys.stderr)
    print("stable-baselines3 DDPG ...", file=sys.stderr)
    sb3, sb3_cpu, sb3_eps, sb3_updates = time_sb3(tr, args.episodes, args.updates, args.batch)
    print(f"sb3: {sb3:.1f} s for {sb3_eps} episodes, {sb3_updates} updates", file=sys.stderr)
    print(json.dumps({
        "episodes": args.episodes, "updates_per_episode": args.updates, "batch_size": args.batch,
        "buffer": args.buffer, "ours_seconds_warm": round(warm, 2),
        "ours_seconds_with_compile": round(first, 2), "sb3_seconds": round(sb3, 2),
        "sb3_episodes": sb3_eps, "sb3_updates": sb3_updates,
        "ours_cpu_seconds_warm": round(warm_cpu, 2), "sb3_cpu_seconds": round(sb3_cpu, 2),
        "ratio_cpu_warm": round(sb3_cpu / warm_cpu, 2),
        "ratio_warm": round(sb3 / warm, 2), "ratio_with_compile": round(sb3 / first, 2),
    }))


if __name__ == "__main__":
    main()
