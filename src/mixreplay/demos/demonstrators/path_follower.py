"""The path follower: presses the keyboard's binary keys along the hard-disk oracle's path.

Each layout is planned on the host with the exact oracle; the waypoints (then the goal
centre) are padded to a fixed count and a key-pressing policy drives many layouts at once
in JAX (vmap over layouts, lax.scan over steps with `core.step`). Per step it aims at the
first waypoint farther than `lookahead`, asks for the fastest velocity along that
direction that binary keys can hold, and presses, on each axis, the key that closes the
velocity error (none inside a dead band). Human-like imperfections, each off at 0:
reacting to what the screen showed `reaction_delay` steps ago, keeping a key combination
at least `hold` steps, and a random key combination with probability `slip` per step.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mixreplay.demos.keyboard import layout_seeds_at
from mixreplay.env import core, hard_disk_oracle
from mixreplay.env.core import EnvParams
from mixreplay.options import ConfigError

MAX_WAYPOINTS = 64
"""Waypoints per layout after padding (longer paths are resampled, keeping both ends)."""


@dataclass(frozen=True)
class DemoSettings:
    """How the scripted demonstrator plays."""

    reaction_delay: int = 1
    """Steps between what the screen shows and the keys reacting to it; the player
    extrapolates with the keys pressed since, ignoring contacts (0: instant)."""
    hold: int = 1
    """Fewest steps a key combination stays pressed once chosen (1: change any step)."""
    slip: float = 0.01
    """Probability per step of pressing a random key combination instead."""
    lookahead: float = 0.2
    """Aim at the first path waypoint farther than this from the agent (world units)."""
    deadband: float = 0.2
    """Velocity error on an axis below which no key is pressed on it."""

    def validate(self) -> None:
        """Raise ConfigError naming the first out-of-range field."""
        if not isinstance(self.reaction_delay, int) or self.reaction_delay < 0:
            raise ConfigError(
                f"reaction_delay: must be an integer >= 0, got {self.reaction_delay!r}"
            )
        if not isinstance(self.hold, int) or self.hold < 1:
            raise ConfigError(f"hold: must be an integer >= 1, got {self.hold!r}")
        if not 0.0 <= self.slip <= 1.0:
            raise ConfigError(f"slip: must be in [0, 1], got {self.slip!r}")
        # Finite as well: an infinite deadband or lookahead would never press a key.
        if not 0 < self.lookahead < math.inf:
            raise ConfigError(f"lookahead: must be a finite number > 0, got {self.lookahead!r}")
        if not 0 <= self.deadband < math.inf:
            raise ConfigError(f"deadband: must be a finite number >= 0, got {self.deadband!r}")


# ----------------------------------------------------------------------------- planning


def padded_waypoints(
    plan: hard_disk_oracle.Plan, goal: np.ndarray, k: int = MAX_WAYPOINTS
) -> np.ndarray:
    """(k, 2) targets: the plan's waypoints after the start, then the goal centre, padded.

    An unsolvable layout gets the goal centre alone (a person would still head for it).
    """
    goal = np.asarray(goal, np.float64).reshape(1, 2)
    wp = np.asarray(plan.waypoints, np.float64).reshape(-1, 2)[1:]
    if not plan.solvable:
        wp = np.zeros((0, 2))
    pts = np.concatenate([wp, goal])
    if len(pts) > k:
        idx = np.unique(np.round(np.linspace(0, len(pts) - 1, k)).astype(int))
        pts = pts[idx]
    out = np.repeat(pts[-1:], k, axis=0)
    out[: len(pts)] = pts
    return out


# ----------------------------------------------------------------------------- policy


def _decide(pos, vel, goal_pos, waypoints, idx, settings: DemoSettings, params: EnvParams):
    """Axis presses (ax, ay) in {-1, 0, 1} and the new waypoint index for one layout."""
    dist = jnp.linalg.norm(waypoints - pos, axis=-1)
    k = waypoints.shape[0]
    ahead = (jnp.arange(k) >= idx) & (dist >= settings.lookahead)
    idx = jnp.where(jnp.any(ahead), jnp.argmax(ahead), k - 1)
    target = jnp.where(jnp.linalg.norm(goal_pos - pos) < settings.lookahead, goal_pos,
                       waypoints[idx])
    delta = target - pos
    norm = jnp.maximum(jnp.linalg.norm(delta), 1e-9)
    u = delta / norm
    # The fastest velocity along u that binary keys hold: steady speed per axis is
    # sensitivity * dt / (damping * mass) when its key stays down.
    v_axis = params.sensitivity * params.dt / (params.damping * params.agent_mass)
    v_star = u * v_axis / jnp.maximum(jnp.max(jnp.abs(u)), 1e-9)
    err = v_star - vel
    press = jnp.where(jnp.abs(err) > settings.deadband, jnp.sign(err), 0.0)
    return press.astype(jnp.int32), idx


def _action(press: jax.Array) -> jax.Array:
    ax, ay = press[0], press[1]
    return jnp.stack([
        (ax == 0) & (ay == 0), ax < 0, ax > 0, ay < 0, ay > 0
    ]).astype(jnp.float32)


def _predict(pos, vel, presses, params: EnvParams):
    """Roll (pos, vel) forward under remembered presses, without contacts (a mental model)."""
    for i in range(presses.shape[0]):
        force = params.sensitivity * presses[i].astype(jnp.float32)
        vel = vel * (1.0 - params.damping) + force / params.agent_mass * params.dt
        pos = pos + vel * params.dt
    return pos, vel


def _episode(key, state0, waypoints, settings: DemoSettings, params: EnvParams):
    """Play one layout for max_steps steps; the mask marks the steps of the episode.

    With a reaction delay D the person sees the state of D steps ago and extrapolates it
    with the keys they pressed since (ignoring contacts). The layout is on screen before
    the clock starts, so the first keys react to the start state.
    """
    delay = settings.reaction_delay
    hist_pos = jnp.repeat(state0.agent_pos[None], delay + 1, axis=0)
    hist_vel = jnp.repeat(state0.agent_vel[None], delay + 1, axis=0)
    hist_press = jnp.zeros((delay, 2), jnp.int32)
    carry0 = (state0, hist_pos, hist_vel, hist_press, jnp.int32(0), jnp.zeros(2, jnp.int32),
              jnp.int32(settings.hold), jnp.bool_(False))

    def body(carry, step_key):
        state, hpos, hvel, hpress, idx, keys, held, done = carry
        key_slip, key_pick, key_env = jax.random.split(step_key, 3)
        seen_pos, seen_vel = _predict(hpos[0], hvel[0], hpress, params)
        press, idx = _decide(seen_pos, seen_vel, state.goal_pos, waypoints, idx, settings, params)
        change = held >= settings.hold
        keys_new = jnp.where(change & jnp.any(press != keys), press, keys)
        held = jnp.where(jnp.all(keys_new == keys), held + 1, 1)
        slipped = jax.random.uniform(key_slip) < settings.slip
        random_press = jax.random.randint(key_pick, (2,), -1, 2)
        pressed = jnp.where(slipped, random_press, keys_new)
        action = _action(pressed)
        obs = core.get_obs(state)
        obs2, state2, reward, term, trunc, _ = core.step(key_env, state, action, params)
        hpos = jnp.concatenate([hpos[1:], state2.agent_pos[None]])
        hvel = jnp.concatenate([hvel[1:], state2.agent_vel[None]])
        hpress = jnp.concatenate([hpress[1:], keys_new[None]]) if delay > 0 else hpress
        out = (obs, action, reward, obs2, term, trunc, ~done)
        done2 = done | term | trunc
        return (state2, hpos, hvel, hpress, idx, keys_new, held, done2), out

    _, out = jax.lax.scan(body, carry0, jax.random.split(key, params.max_steps))
    return out


@partial(jax.jit, static_argnums=(4, 5))
def _rollout(seed, layout_index, states, waypoints, settings: DemoSettings, params: EnvParams):
    root = jax.random.PRNGKey(seed)
    keys = jax.vmap(lambda i: jax.random.fold_in(root, i))(layout_index)
    return jax.vmap(lambda k, s, w: _episode(k, s, w, settings, params))(keys, states, waypoints)


@partial(jax.jit, static_argnums=1)
def _layouts(layout_seed, params: EnvParams):
    return jax.vmap(lambda s: core.layout_from_seed(s, params))(layout_seed)


# ----------------------------------------------------------------------------- driver


@dataclass
class Episode:
    """One demonstrated episode (host arrays) and its record."""

    obs: np.ndarray  # (T+1, d)
    actions: np.ndarray  # (T, 5)
    rewards: np.ndarray  # (T,)
    terminations: np.ndarray  # (T,)
    truncations: np.ndarray  # (T,)
    info: dict[str, Any]


def plan_batch(
    starts: np.ndarray, goals: np.ndarray, obstacles: np.ndarray, params_dict: dict[str, Any]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Oracle plans of many layouts: (solvable, length, min_steps, padded waypoints (n, K, 2)).

    A plain function of arrays, so it also runs in worker processes.
    """
    params = EnvParams.from_dict(params_dict)
    n = len(starts)
    solvable = np.zeros(n, bool)
    length = np.full(n, np.inf)
    min_steps = np.full(n, -1, np.int64)
    wps = np.zeros((n, MAX_WAYPOINTS, 2))
    for j in range(n):
        pl = hard_disk_oracle.plan(starts[j], goals[j], obstacles[j], params)
        solvable[j], length[j], min_steps[j] = pl.solvable, pl.length, pl.min_steps
        wps[j] = padded_waypoints(pl, goals[j])
    return solvable, length, min_steps, wps


def _layout_batch(seed: int, indices: np.ndarray, size: int, params: EnvParams):
    seeds = np.concatenate([layout_seeds_at(seed, indices), np.zeros(size - len(indices),
                                                                      np.int32)])
    states = jax.device_get(_layouts(jnp.asarray(seeds), params))
    return seeds, states


def _plan_args(states: Any, n: int, params: EnvParams) -> tuple:
    return (np.asarray(states.agent_pos[:n], np.float64), np.asarray(states.goal_pos[:n],
            np.float64), np.asarray(states.obstacle_pos[:n], np.float64), params.to_dict())


def _play(seed, indices, seeds, states, planned, settings, params, size,
          rollout=None) -> list[Episode]:
    n = len(indices)
    solvable, length, min_steps, wps_n = planned
    wps = np.zeros((size, MAX_WAYPOINTS, 2))
    wps[:n] = wps_n
    wps[n:] = wps_n[0] if n else 0.0
    lanes = np.concatenate([indices, np.zeros(size - n, np.int64)]).astype(np.uint32)
    out = jax.device_get((rollout or _rollout)(
        np.uint32(seed % 2**32), lanes, states, jnp.asarray(wps, jnp.float32), settings, params
    ))
    obs, actions, rewards, next_obs, term, trunc, mask = (np.asarray(x) for x in out)
    episodes = []
    for j in range(n):
        steps = int(mask[j].sum())
        episodes.append(Episode(
            obs=np.concatenate([obs[j, :steps], next_obs[j, steps - 1 : steps]]),
            actions=actions[j, :steps],
            rewards=rewards[j, :steps],
            terminations=term[j, :steps],
            truncations=trunc[j, :steps],
            info={
                "layout_index": int(indices[j]),
                "layout_seed": int(seeds[j]),
                "success": bool(term[j, steps - 1]),
                "steps": steps,
                "solvable": bool(solvable[j]),
                "min_steps": int(min_steps[j]),
                "path_length": float(length[j]) if math.isfinite(length[j]) else None,
            },
        ))
    return episodes


def play_layouts(
    seed: int,
    layout_indices: np.ndarray,
    settings: DemoSettings,
    params: EnvParams,
    *,
    batch: int | None = None,
    rollout: Callable | None = None,
) -> list[Episode]:
    """Demonstrate the layouts `layout_indices` of the sequence named by `seed`.

    The keys' randomness of layout i comes from fold_in(PRNGKey(seed), i), so the result
    does not depend on how layouts are batched. Lanes are padded to `batch` (default:
    the number of layouts) so repeated calls reuse one compilation. `rollout` replaces
    the path follower's policy (same signature as `_rollout`; another demonstrator's).
    """
    settings.validate()
    params = EnvParams.from_dict(params.to_dict())  # hashable plain fields for jit
    indices = np.asarray(layout_indices, np.int64).reshape(-1)
    size = max(len(indices), batch or len(indices))
    seeds, states = _layout_batch(seed, indices, size, params)
    planned = plan_batch(*_plan_args(states, len(indices), params))
    return _play(seed, indices, seeds, states, planned, settings, params, size, rollout)


def play_layout_seeds(
    layout_seeds: np.ndarray, settings: DemoSettings, params: EnvParams, *, seed: int = 0
) -> list[Episode]:
    """Demonstrate given layout seeds (e.g. the evaluation layouts); slips keyed by
    fold_in(PRNGKey(seed), i) for the i-th layout of the list."""
    settings.validate()
    params = EnvParams.from_dict(params.to_dict())
    seeds = np.asarray(layout_seeds, np.int32).reshape(-1)
    indices = np.arange(len(seeds))
    states = jax.device_get(_layouts(jnp.asarray(seeds), params))
    planned = plan_batch(*_plan_args(states, len(seeds), params))
    return _play(seed, indices, seeds, states, planned, settings, params, len(seeds))


def quality(episodes: list[Episode], max_steps: int) -> dict[str, float]:
    """The issue's quality figures over episodes whose oracle bound fits in the episode.

    success_rate: successes among layouts with 1 <= min_steps <= max_steps;
    step_ratio: mean steps over mean bound, on those successes; plus mean per-episode ratio.
    """
    fits = [e for e in episodes if 1 <= e.info["min_steps"] <= max_steps]
    wins = [e for e in fits if e.info["success"]]
    steps = np.array([e.info["steps"] for e in wins], float)
    bound = np.array([e.info["min_steps"] for e in wins], float)
    return {
        "layouts": len(episodes),
        "fitting": len(fits),
        "success_rate": len(wins) / max(len(fits), 1),
        "step_ratio": float(steps.mean() / bound.mean()) if len(wins) else math.nan,
        "mean_episode_ratio": float(np.mean(steps / bound)) if len(wins) else math.nan,
        "success_all": float(np.mean([e.info["success"] for e in episodes])) if episodes else 0.0,
    }



def save_until(writer: Any, episodes: list, count: int) -> int:
    """Append the played episodes, in order, until the dataset holds `count` transitions
    (whole episodes); returns the transitions added."""
    take = []
    total = writer.num_steps
    for ep in episodes:
        if total >= count:
            break
        take.append(ep)
        total += len(ep.rewards)
    writer.add_episodes([(e.obs, e.actions, e.rewards, e.terminations, e.truncations, e.info)
                         for e in take])
    return sum(len(e.rewards) for e in take)

def generate(
    writer: Any,
    count: int,
    seed: int,
    settings: DemoSettings,
    params: EnvParams,
    *,
    batch: int = 256,
    workers: int = 0,
    progress: Callable[[int], None] | None = None,
    rollout: Callable | None = None,
) -> int:
    """Append demonstrated episodes to `writer` until it holds at least `count` transitions.

    Continues the layout sequence at `writer.next_layout_index`; each batch is saved
    before the next is played, so an interrupted run resumes where it stopped. With
    `workers` > 0 the oracle plans the next batches in that many processes meanwhile
    (planning is the slow part). `rollout` as in `play_layouts`. Returns the number of
    transitions added.
    """
    settings.validate()
    params = EnvParams.from_dict(params.to_dict())
    pool = None
    if workers > 0:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
    pending: list[tuple] = []
    next_start = writer.next_layout_index
    added = 0

    def submit() -> None:
        nonlocal next_start
        indices = np.arange(next_start, next_start + batch)
        next_start += batch
        seeds, states = _layout_batch(seed, indices, batch, params)
        args = _plan_args(states, batch, params)
        planned = pool.submit(plan_batch, *args) if pool is not None else args
        pending.append((indices, seeds, states, planned))

    try:
        while writer.num_steps < count:
            while len(pending) < (workers + 1 if pool is not None else 1):
                submit()
            indices, seeds, states, planned = pending.pop(0)
            planned = planned.result() if pool is not None else plan_batch(*planned)
            episodes = _play(seed, indices, seeds, states, planned, settings, params, batch,
                             rollout)
            n = save_until(writer, episodes, count)
            added += n
            if progress is not None:
                progress(n)
    finally:
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
    return added


def settings_dict(settings: DemoSettings) -> dict[str, Any]:
    """Plain dict of the settings (dataset metadata)."""
    return dataclasses.asdict(settings)
