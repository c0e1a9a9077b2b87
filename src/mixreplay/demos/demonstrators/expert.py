"""The expert demonstrator: plays the physics planner's key sequences with binary keys.

Each layout is planned from its start with `env.physics_planner` (beam search on the real
soft-contact physics), then the plan's keys are pressed one per step, with the same
human-like imperfections as the path follower (`path_follower.DemoSettings`, each off
at 0):

* slip: with probability `slip` per step a random key combination instead;
* hold: a key combination stays pressed at least `hold` steps, so a plan that changes
  keys sooner is not followed exactly;
* reaction delay: a deviation from the plan (slip or hold) is noticed `reaction_delay`
  steps late; meanwhile the stale plan's keys go on being pressed.

Once a deviation is noticed the expert re-plans from the current state (position,
velocity, remaining steps) and plays the new plan. Re-planning on deviation rather than
every k steps: without a deviation the plan replays exactly (the dynamics are
deterministic), so re-planning then could only repeat it, and at the default slip
(0.01) about 1 episode in 12 needs one, so this costs ~10% over planning once.
A layout the planner did not solve is played with its best attempt (the line ranked
best at the horizon), as a person heading for the goal would.

Many layouts are played at once (vmap over layouts, `lax.scan` over steps with
`core.step`); the initial plans of the next batches can be made in worker processes
meanwhile (planning is the slow part).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mixreplay.demos.demonstrators.path_follower import DemoSettings, Episode, save_until
from mixreplay.demos.keyboard import layout_seeds_at
from mixreplay.env import core, physics_planner
from mixreplay.env.core import EnvParams

MAX_ROUNDS = 64
"""Re-plans per layout at most (each round plays >= 1 step, so 25 would do at max_steps 25)."""


def _action(press: jax.Array) -> jax.Array:
    ax, ay = press[0], press[1]
    return jnp.stack([(ax == 0) & (ay == 0), ax < 0, ax > 0, ay < 0, ay > 0]).astype(jnp.float32)


def _segment(key, state, plan_ids, keys, held, settings: DemoSettings, params: EnvParams):
    """Play one layout along `plan_ids` until the episode ends or a deviation is noticed.

    Returns per-step outputs (max_steps long, `mask` marks played steps), the last state,
    the held keys and their age, and whether the layout needs a new plan.
    """
    presses = jnp.asarray(physics_planner.KEY_PRESSES)
    t_len = params.max_steps
    carry0 = (state, jnp.int32(0), keys, held, jnp.int32(-1), jnp.bool_(False),
              jnp.bool_(False))

    def body(carry, step_key):
        st, i, keys, held, dev, stopped, replan = carry
        key_slip, key_pick, key_env = jax.random.split(step_key, 3)
        planned = presses[plan_ids[jnp.minimum(i, t_len - 1)]]
        change = held >= settings.hold
        keys_new = jnp.where(change, planned, keys)
        held2 = jnp.where(jnp.all(keys_new == keys), held + 1, 1)
        slipped = jax.random.uniform(key_slip) < settings.slip
        pressed = jnp.where(slipped, jax.random.randint(key_pick, (2,), -1, 2), keys_new)
        action = _action(pressed)
        obs = core.get_obs(st)
        obs2, st2, reward, term, trunc, _ = core.step(key_env, st, action, params)
        active = ~stopped
        dev2 = jnp.where(dev >= 0, dev + 1, jnp.where(jnp.any(pressed != planned), 0, -1))
        noticed = (dev2 >= settings.reaction_delay) & ~(term | trunc)
        keep = lambda a, b: jax.tree.map(lambda x, y: jnp.where(active, y, x), a, b)  # noqa: E731
        st_out = keep(st, st2)
        out = (obs, action, reward, obs2, term, trunc, active)
        carry = (st_out, i + active.astype(jnp.int32), keep(keys, keys_new), keep(held, held2),
                 keep(dev, dev2), stopped | term | trunc | noticed,
                 replan | (active & noticed))
        return carry, out

    (st, _, keys, held, _, _, replan), out = jax.lax.scan(
        body, carry0, jax.random.split(key, t_len))
    return out, st, keys, held, replan


@partial(jax.jit, static_argnums=(6, 7))
def _segments(seed, layout_index, rounds, states, plan_ids, kh, settings, params):
    root = jax.random.PRNGKey(seed)
    keys = jax.vmap(lambda i, r: jax.random.fold_in(jax.random.fold_in(root, i), r))(
        layout_index, rounds)
    return jax.vmap(lambda k, s, p, kk, hh: _segment(k, s, p, kk, hh, settings, params))(
        keys, states, plan_ids, kh[0], kh[1])


def _take(tree, idx):
    return jax.tree.map(lambda x: np.asarray(x)[idx], tree)


def play_planned(
    seed: int,
    indices: np.ndarray,
    seeds: np.ndarray,
    states: core.EnvState,
    plan: physics_planner.PhysicsPlan,
    settings: DemoSettings,
    params: EnvParams,
    planner_settings: physics_planner.PlannerSettings,
) -> list[Episode]:
    """Play layouts from their start states given their initial plans (host arrays).

    The randomness of layout i, round r comes from fold_in(fold_in(PRNGKey(seed), i), r),
    so a layout's play does not depend on its batch.
    """
    settings.validate()
    n = len(indices)
    states = jax.tree.map(np.asarray, states)
    cur = states
    plan_ids = np.asarray(plan.actions, np.int32).copy()
    keys = np.zeros((n, 2), np.int32)
    held = np.full(n, settings.hold, np.int32)
    rounds = np.zeros(n, np.int32)
    pieces: list[list[tuple]] = [[] for _ in range(n)]
    live = np.arange(n)
    while len(live):
        size = physics_planner._bucket(len(live))
        lane = np.concatenate([live, np.full(size - len(live), live[-1])])
        sub = _take(cur, lane)
        out, st, k2, h2, replan = jax.device_get(_segments(
            np.uint32(seed % 2**32), np.asarray(indices, np.int64)[lane].astype(np.uint32),
            rounds[lane], sub, plan_ids[lane], (keys[lane], held[lane]), settings, params))
        out = [np.asarray(x)[: len(live)] for x in out]
        replan = np.asarray(replan)[: len(live)] & (rounds[live] < MAX_ROUNDS - 1)
        for j, lid in enumerate(live):
            m = out[-1][j]
            pieces[lid].append(tuple(x[j][m] for x in out[:-1]))
        cur = jax.tree.map(lambda full, part, lv=live: _set(full, lv, part[: len(lv)]), cur, st)
        keys[live], held[live] = np.asarray(k2)[: len(live)], np.asarray(h2)[: len(live)]
        live = live[replan]
        rounds[live] += 1
        if len(live):
            again = physics_planner.plan_physics(_take(cur, live), params, planner_settings)
            plan_ids[live] = again.actions
    episodes = []
    for j in range(n):
        obs, action, reward, obs2, term, trunc = (np.concatenate(x) for x in zip(*pieces[j],
                                                                                strict=True))
        steps = len(reward)
        episodes.append(Episode(
            obs=np.concatenate([obs, obs2[-1:]]), actions=action, rewards=reward,
            terminations=term, truncations=trunc,
            info={
                "layout_index": int(indices[j]),
                "layout_seed": int(seeds[j]),
                "success": bool(term[-1]),
                "steps": steps,
                "physics_solved": bool(plan.solved[j]),
                "planner_steps": int(plan.steps[j]),
                "lower_bound": int(plan.lower_bound[j]),
                "replans": int(rounds[j]),
            },
        ))
    return episodes


def _set(full: np.ndarray, idx: np.ndarray, part: Any) -> np.ndarray:
    full = np.array(full)
    full[idx] = np.asarray(part)
    return full


@partial(jax.jit, static_argnums=1)
def _layouts(layout_seed, params: EnvParams):
    return jax.vmap(lambda s: core.layout_from_seed(s, params))(layout_seed)


def plan_layouts(seed: int, indices: np.ndarray, params_dict: dict[str, Any],
                 planner_dict: dict[str, Any]) -> tuple:
    """(seeds, states, plan) of layouts `indices` of the sequence `seed` (host arrays).

    A plain function of plain arguments, so it also runs in worker processes.
    """
    params = EnvParams.from_dict(params_dict)
    psettings = physics_planner.PlannerSettings(**planner_dict)
    seeds = layout_seeds_at(seed, indices)
    states = jax.device_get(_layouts(jnp.asarray(seeds), params))
    plan = physics_planner.plan_physics(states, params, psettings)
    return seeds, states, plan


def play_layouts(
    seed: int,
    layout_indices: np.ndarray,
    settings: DemoSettings,
    params: EnvParams,
    planner_settings: physics_planner.PlannerSettings | None = None,
) -> list[Episode]:
    """Demonstrate layouts `layout_indices` of the sequence named by `seed`."""
    settings.validate()
    params = EnvParams.from_dict(params.to_dict())
    psettings = planner_settings or physics_planner.PlannerSettings()
    indices = np.asarray(layout_indices, np.int64).reshape(-1)
    seeds, states, plan = plan_layouts(seed, indices, params.to_dict(), _pdict(psettings))
    return play_planned(seed, indices, seeds, states, plan, settings, params, psettings)


def _pdict(psettings: physics_planner.PlannerSettings) -> dict[str, Any]:
    import dataclasses

    return dataclasses.asdict(psettings)


def quality(episodes: list[Episode]) -> dict[str, float]:
    """Success among planner-solved layouts, and mean steps over the planner's steps."""
    solved = [e for e in episodes if e.info["physics_solved"]]
    wins = [e for e in solved if e.info["success"]]
    steps = np.array([e.info["steps"] for e in wins], float)
    plan = np.array([e.info["planner_steps"] for e in wins], float)
    return {
        "layouts": len(episodes),
        "physics_solved": len(solved),
        "success_rate": len(wins) / max(len(solved), 1),
        "step_ratio": float(steps.mean() / plan.mean()) if len(wins) else float("nan"),
        "mean_steps": float(steps.mean()) if len(wins) else float("nan"),
        "success_all": float(np.mean([e.info["success"] for e in episodes])) if episodes else 0.0,
        "replans": int(sum(e.info["replans"] for e in episodes)),
    }


def generate(
    writer: Any,
    count: int,
    seed: int,
    settings: DemoSettings,
    params: EnvParams,
    *,
    batch: int = 256,
    workers: int = 0,
    planner_settings: physics_planner.PlannerSettings | None = None,
    progress: Callable[[int], None] | None = None,
) -> int:
    """Append expert episodes to `writer` until it holds at least `count` transitions.

    Continues the layout sequence at `writer.next_layout_index`; each batch is saved
    before the next is played (resumable). With `workers` > 0 the initial plans of the
    next batches are made in that many processes meanwhile. Returns transitions added.
    """
    settings.validate()
    params = EnvParams.from_dict(params.to_dict())
    psettings = planner_settings or physics_planner.PlannerSettings()
    psettings.validate()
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
        args = (seed, indices, params.to_dict(), _pdict(psettings))
        job = pool.submit(plan_layouts, *args) if pool is not None else args
        pending.append((indices, job))

    try:
        while writer.num_steps < count:
            while len(pending) < (workers + 1 if pool is not None else 1):
                submit()
            indices, job = pending.pop(0)
            seeds, states, plan = job.result() if pool is not None else plan_layouts(*job)
            episodes = play_planned(seed, indices, seeds, states, plan, settings, params,
                                    psettings)
            n = save_until(writer, episodes, count)
            added += n
            if progress is not None:
                progress(n)
    finally:
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
    return added
