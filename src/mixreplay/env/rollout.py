"""Seeded random-policy rollout over fixed layouts, with the path oracle's bounds.

Draws `--layouts` layout seeds from `--seed`, runs one episode per layout in the
batched JAX core with uniform random actions in [0, 1]^5, and asks the oracle about
every layout. Prints the success rate, the mean steps of successful episodes, the
solvable fraction and the oracle's mean step bound over solvable layouts; writes
DIR/summary.json and DIR/layout.png (one solvable layout with its shortest path).
Finished chunks of 1,024 layouts are kept in DIR/chunks/, so an interrupted run
resumes where it stopped when started again with the same options.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import math
import sys
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mixreplay.env import core, hard_disk_oracle
from mixreplay.fileio import (
    atomic_target,
    atomic_write_bytes,
    available_memory,
    check_dir_writable,
    os_error_line,
)

CHUNK = 1024
FIELDS = ("layout_seed", "success", "steps", "solvable", "min_steps", "path_length")


MAX_LAYOUTS = core.MAX_LAYOUT_SEED
"""Most layouts one rollout can draw: every layout is distinct, there are this many."""
MAX_EPISODE_STEPS = 100_000
"""Longest episode a rollout simulates (each chunk plays 1,024 layouts for every step)."""
MAX_SEED = 2**32 - 1
"""Largest --seed: the random actions' key takes 32 bits (2**32 would repeat seed 0)."""


def _int_in(minimum: int, maximum: int, what: str):
    """An argparse type: an integer in [minimum, maximum], else a message naming the rule."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not minimum <= value <= maximum:
            raise argparse.ArgumentTypeError(f"expected {what}, got {value}")
        return value

    parse.__name__ = what  # argparse names the type in some of its messages
    return parse


_layouts = _int_in(1, MAX_LAYOUTS, f"an integer from 1 to {MAX_LAYOUTS} (distinct layouts)")
_max_steps = _int_in(1, MAX_EPISODE_STEPS, f"an integer from 1 to {MAX_EPISODE_STEPS}")
_seed = _int_in(0, MAX_SEED, f"an integer from 0 to {MAX_SEED}")


def memory_needed(layouts: int) -> int:
    """Bytes a rollout of `layouts` layouts holds at once (a cheap, generous estimate):
    the drawn seeds and every per-layout result twice (chunks + the concatenation), plus
    NumPy's full permutation of the seed range when many seeds are drawn without
    replacement."""
    per_layout = 8 + 2 * (8 + 1 + 8 + 1 + 8 + 8)
    draw = 8 * MAX_LAYOUTS if layouts > MAX_LAYOUTS // 50 else 16 * layouts
    return layouts * per_layout + draw


def layouts_that_fit(memory: int) -> int:
    """The most layouts whose `memory_needed` is within `memory` bytes."""
    lo, hi = 0, MAX_LAYOUTS  # memory_needed is non-decreasing in the layout count
    while lo < hi:
        mid = (lo + hi + 1) // 2
        lo, hi = (mid, hi) if memory_needed(mid) <= memory else (lo, mid - 1)
    return lo


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `mixreplay rollout`."""
    parser.add_argument("--out", required=True, type=Path, help="output directory")
    parser.add_argument("--layouts", type=_layouts, default=100,
                        help=f"number of layouts, one episode each, at most {MAX_LAYOUTS} "
                        "(default 100)")
    parser.add_argument("--seed", type=_seed, default=0,
                        help="seed of the layout draw and of the random actions (default 0)")
    parser.add_argument("--max-steps", type=_max_steps, default=None,
                        help=f"episode truncation length, at most {MAX_EPISODE_STEPS} "
                        "(default: EnvParams.max_steps, 25)")


def layout_seeds_for(seed: int, count: int) -> np.ndarray:
    """`count` distinct layout seeds drawn from `seed` (int64)."""
    rng = np.random.default_rng(seed)
    return rng.choice(core.MAX_LAYOUT_SEED, size=count, replace=False).astype(np.int64)


@partial(jax.jit, static_argnums=2)
def rollout_chunk(key: jax.Array, layout_seeds: jax.Array, params: core.EnvParams):
    """One random-policy episode per layout: (success (B,) bool, steps (B,) int32)."""
    states = jax.vmap(lambda sd: core.layout_from_seed(sd, params))(layout_seeds)
    batch = layout_seeds.shape[0]
    step = jax.vmap(core.step, in_axes=(0, 0, 0, None))

    def body(carry, key_t):
        state, done, success, steps = carry
        key_act, key_env = jax.random.split(key_t)
        action = jax.random.uniform(key_act, (batch, core.ACTION_DIM))
        _, new_state, _, term, trunc, _ = step(
            jax.random.split(key_env, batch), state, action, params
        )
        active = ~done
        state = jax.tree.map(
            lambda n, o: jnp.where(active.reshape((-1,) + (1,) * (n.ndim - 1)), n, o),
            new_state,
            state,
        )
        success = success | (active & term)
        steps = jnp.where(active, new_state.time, steps)
        done = done | (active & (term | trunc))
        return (state, done, success, steps), None

    zeros = jnp.zeros(batch, bool)
    init = (states, zeros, zeros, jnp.zeros(batch, jnp.int32))
    (_, _, success, steps), _ = jax.lax.scan(
        body, init, jax.random.split(key, params.max_steps)
    )
    return success, steps


def _atomic_savez(path: Path, arrays: dict[str, np.ndarray]) -> None:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def _run_chunk(index: int, seeds: np.ndarray, key: jax.Array, params: core.EnvParams,
               size: int) -> dict[str, np.ndarray]:
    padded = np.zeros(size, np.int32)
    padded[: len(seeds)] = seeds
    success, steps = rollout_chunk(jax.random.fold_in(key, index), jnp.asarray(padded), params)
    plans = hard_disk_oracle.plan_seeds(seeds, params)
    return {
        "layout_seed": seeds.astype(np.int64),
        "success": np.asarray(success)[: len(seeds)],
        "steps": np.asarray(steps)[: len(seeds)].astype(np.int64),
        "solvable": np.array([p.solvable for p in plans], bool),
        "min_steps": np.array([p.min_steps for p in plans], np.int64),
        "path_length": np.array([p.length for p in plans], np.float64),
    }


def _load_chunk(path: Path, seeds: np.ndarray) -> dict[str, np.ndarray] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in FIELDS}
    except (OSError, ValueError, KeyError):
        return None  # unreadable or partial: recompute it
    if data["layout_seed"].shape != seeds.shape or not np.array_equal(data["layout_seed"], seeds):
        return None
    return data


def summarize(data: dict[str, np.ndarray], options: dict[str, Any]) -> dict[str, Any]:
    """The summary.json content of a finished rollout (None where undefined)."""
    success, solvable = data["success"], data["solvable"]

    def mean(x: np.ndarray) -> float | None:
        return float(np.mean(x)) if len(x) else None

    return {
        **options,
        "success_rate": float(np.mean(success)),
        "success_rate_solvable": mean(success[solvable]),
        "mean_steps_success": mean(data["steps"][success]),
        "solvable_fraction": float(np.mean(solvable)),
        "mean_min_steps_solvable": mean(data["min_steps"][solvable]),
        "mean_path_length_solvable": mean(data["path_length"][solvable]),
        "successes": int(np.sum(success)),
    }


def plot_layout(path: Path, layout_seed: int, params: core.EnvParams) -> None:
    """PNG of one layout: obstacles, their inflated radii, goal, start, shortest path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    start, goal, obstacles = hard_disk_oracle.layout_arrays(layout_seed, params)
    plan = hard_disk_oracle.plan(start, goal, obstacles, params)
    inflated = params.obstacle_radius + params.agent_radius
    fig, ax = plt.subplots(figsize=(6, 6), dpi=120)
    for centre in obstacles:
        ax.add_patch(Circle(centre, inflated, color="0.6", alpha=0.25, lw=0))
        ax.add_patch(Circle(centre, params.obstacle_radius, color="black"))
    ax.add_patch(Circle(goal, params.success_radius, color="tab:red", alpha=0.2, lw=0,
                        label="success disk"))
    ax.add_patch(Circle(goal, params.goal_radius, color="tab:red", label="goal"))
    ax.add_patch(Circle(start, params.agent_radius, color="gold", ec="darkgoldenrod",
                        label="agent start"))
    if plan.solvable:
        wp = plan.waypoints
        ax.plot(wp[:, 0], wp[:, 1], color="tab:blue", lw=2,
                label=f"shortest path ({plan.length:.3f})")
    view = 1.2
    ax.set_xlim(-view, view)
    ax.set_ylim(-view, view)
    ax.set_aspect("equal")
    ax.set_title(f"layout {layout_seed}: min steps >= {plan.min_steps}"
                 if plan.solvable else f"layout {layout_seed}: no path")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    try:
        with atomic_target(path) as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)


def _pick_layout(data: dict[str, np.ndarray], params: core.EnvParams) -> int | None:
    """The solvable layout (among the first 200) whose shortest path bends the most."""
    solvable = np.nonzero(data["solvable"])[0][:200]
    if len(solvable) == 0:
        return None
    seeds = data["layout_seed"][solvable]
    starts, goals, _ = hard_disk_oracle.layout_arrays_batch(seeds, params)
    direct = np.linalg.norm(goals - starts, axis=1) - params.success_radius
    detour = data["path_length"][solvable] - np.maximum(direct, 0.0)
    return int(seeds[int(np.argmax(detour))])


def run(args: argparse.Namespace) -> int:
    """Run the rollout; 0 on success, 2 on bad options, 1 when the output cannot be written."""
    out: Path = args.out
    if out.exists() and not out.is_dir():
        print(f"error: --out {out} exists and is not a directory", file=sys.stderr)
        return 2
    try:
        check_dir_writable(out)
    except OSError as e:
        print(f"error: --out: {os_error_line(e)}", file=sys.stderr)
        return 2
    need, have = memory_needed(int(args.layouts)), available_memory()
    if have is not None and need > have:
        print(f"error: --layouts {args.layouts}: needs about {need / 1e9:.1f} GB of memory, "
              f"{have / 1e9:.1f} GB is available (at most {layouts_that_fit(have)} layouts "
              "fit)", file=sys.stderr)
        return 2
    params = core.EnvParams()
    if args.max_steps is not None:
        params = params.replace(max_steps=int(args.max_steps))
    options = {
        "layouts": int(args.layouts),
        "seed": int(args.seed),
        "max_steps": int(params.max_steps),
        "policy": "uniform random actions in [0, 1]^5",
        "env_params": params.to_dict(),
    }
    tag = hashlib.sha256(json.dumps(options, sort_keys=True).encode()).hexdigest()[:16]
    chunk_dir = out / "chunks" / tag  # created with the first finished chunk

    try:
        return _rollout(args, out, params, options, chunk_dir)
    except OSError as e:  # disk full, file-size limit, folder changed meanwhile
        print(f"error: {os_error_line(e)}", file=sys.stderr)
        return 1


def _rollout(args: argparse.Namespace, out: Path, params: core.EnvParams,
             options: dict[str, Any], chunk_dir: Path) -> int:
    from rich.progress import Progress

    seeds = layout_seeds_for(args.seed, args.layouts)
    key = jax.random.PRNGKey(args.seed)
    size = min(CHUNK, len(seeds))
    n_chunks = math.ceil(len(seeds) / size)
    parts: list[dict[str, np.ndarray]] = []
    with Progress(transient=True) as progress:
        task = progress.add_task("rollout + oracle", total=len(seeds))
        for i in range(n_chunks):
            chunk_seeds = seeds[i * size : (i + 1) * size]
            path = chunk_dir / f"chunk_{i:05d}.npz"
            data = _load_chunk(path, chunk_seeds) if path.exists() else None
            if data is None:
                data = _run_chunk(i, chunk_seeds, key, params, size)
                _atomic_savez(path, data)
            parts.append(data)
            progress.advance(task, len(chunk_seeds))
    data = {k: np.concatenate([p[k] for p in parts]) for k in FIELDS}
    summary = summarize(data, options)

    shown = _pick_layout(data, params)
    summary["plotted_layout_seed"] = shown
    out_png = out / "layout.png"
    if shown is not None:
        plot_layout(out_png, shown, params)
    atomic_write_bytes(out / "summary.json", (json.dumps(summary, indent=2) + "\n").encode())

    def fmt(x: float | None, spec: str, scale: float = 1.0) -> str:
        return "n/a" if x is None else format(x * scale, spec)

    print(f"layouts:                        {summary['layouts']} (seed {summary['seed']}, "
          f"max {summary['max_steps']} steps, random policy)")
    print(f"success rate:                   {fmt(summary['success_rate'], '.1f', 100)}%  "
          f"(over solvable layouts: {fmt(summary['success_rate_solvable'], '.1f', 100)}%)")
    print(f"mean steps (successes):         {fmt(summary['mean_steps_success'], '.2f')}")
    print(f"solvable fraction:              {fmt(summary['solvable_fraction'], '.1f', 100)}%")
    print(f"oracle mean min steps (solv.):  {fmt(summary['mean_min_steps_solvable'], '.2f')}")
    print(f"wrote {out / 'summary.json'}" + (f" and {out_png}" if shown is not None else ""))
    return 0
