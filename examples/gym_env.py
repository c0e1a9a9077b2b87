"""The Gymnasium environment: make, reset on a given layout, step, render, vectorise.

Shows `gym.make("mixreplay/ObstacleNav-v0")`, a reset with a layout seed (the same seed
gives the same layout), random steps to the end of an episode, a frame rendered as an
RGB array (saved as a PNG under --out), and the vector environment, which steps a
batch of layouts in one jitted JAX call and resets finished ones in the same step.

    python examples/gym_env.py --out /tmp/mixreplay-gym [--num-envs 64] [--steps 100]

It prints one JSON line last: the episode's length and outcome, the frame's shape and
the vector run's step count and finished episodes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np

import mixreplay  # noqa: F401  (registers mixreplay/ObstacleNav-v0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="folder for the rendered frame")
    parser.add_argument("--layout-seed", type=int, default=42, help="layout of the episode")
    parser.add_argument("--num-envs", type=int, default=64, help="environments in the vector env")
    parser.add_argument("--steps", type=int, default=100, help="vector env steps")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    # One environment: a given layout, random actions until the episode ends.
    env = gym.make("mixreplay/ObstacleNav-v0", render_mode="rgb_array")
    obs, info = env.reset(seed=0, options={"layout_seed": args.layout_seed})
    layout_seed = int(info["layout_seed"])
    assert obs.shape == env.observation_space.shape == (22,)
    steps, total_reward, done = 0, 0.0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        steps, total_reward, done = steps + 1, total_reward + reward, terminated or truncated
    success = bool(info["success"])
    frame = env.render()  # (400, 400, 3) uint8
    plt.imsave(args.out / "frame.png", frame)
    env.close()

    # The vector environment: NumPy batches in and out, the physics jitted in JAX.
    venv = gym.make_vec("mixreplay/ObstacleNav-v0", num_envs=args.num_envs,
                        vectorization_mode="vector_entry_point")
    obs, _ = venv.reset(seed=0)
    finished = 0
    for _ in range(args.steps):
        obs, reward, terminated, truncated, _ = venv.step(venv.action_space.sample())
        finished += int(np.sum(terminated | truncated))
    venv.close()

    print(json.dumps({
        "layout_seed": layout_seed,
        "success": success,
        "episode_steps": steps,
        "episode_return": round(float(total_reward), 4),
        "frame_shape": list(frame.shape),
        "frame": str(args.out / "frame.png"),
        "vector_envs": args.num_envs,
        "vector_steps": args.steps,
        "vector_episodes_finished": finished,
        "vector_obs_shape": list(obs.shape),
    }))


if __name__ == "__main__":
    main()
