"""Fit the human-like demonstrator to a keyboard recording (simulated method of moments).

The recording is summarised by statistics of its key presses and outcomes
(`play_statistics`): key-change rate, mean hold length, share of one-step holds, no-op
and diagonal shares, success rate, and mean steps over the oracle's bound. The
simulator plays the recording's own layouts (each `replicas` times, fixed seed: common
random numbers, so the loss is a deterministic function of the parameters) and the
loss is the mean squared difference of the statistics in units of their bootstrap
standard errors on the recording. The search is a grid over the integer parameters and
a coarse grid of the others (all candidates in one vmapped, jitted rollout), then
Nelder-Mead (scipy) over the continuous parameters from the best grid points.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import partial
from itertools import product
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mixreplay.demos.demonstrators import humanlike, path_follower
from mixreplay.demos.demonstrators.humanlike import HumanLikeSettings, Traced
from mixreplay.env import core
from mixreplay.env.core import EnvParams
from mixreplay.options import ConfigError
from mixreplay.tasks.obstacle_nav.datasets import load_transitions

STATISTICS = ("key_change_rate", "mean_hold", "one_step_holds", "noop_share",
              "diagonal_share", "success_rate", "step_ratio")
"""The statistics matched, in order."""
SE_FLOOR = {"key_change_rate": 0.005, "mean_hold": 0.02, "one_step_holds": 0.005,
            "noop_share": 0.005, "diagonal_share": 0.005, "success_rate": 0.01,
            "step_ratio": 0.01}
"""Smallest standard error used per statistic (so a tiny recording cannot divide by 0)."""
FIT_FIELDS = ("delay_min", "min_hold", "overshoot", "stickiness", "wrong_turn")
"""The parameters fitted; delay_max follows delay_min (the width of the base range)."""
CONTINUOUS = ("overshoot", "stickiness", "wrong_turn")
BOUNDS = {"overshoot": (0.0, 1.0), "stickiness": (0.0, 0.9), "wrong_turn": (0.0, 0.2)}


@dataclass(frozen=True)
class FitOptions:
    """How the calibration searches."""

    delays: tuple[float, ...] = (1, 2, 3)
    """Candidate shortest reaction delays (steps)."""
    holds: tuple[float, ...] = (1, 2, 3)
    """Candidate minimum key holds (steps)."""
    overshoot_grid: tuple[float, ...] = (0.0, 0.3, 0.6)
    """Coarse grid of overshoot before Nelder-Mead."""
    stickiness_grid: tuple[float, ...] = (0.0, 0.2, 0.4)
    """Coarse grid of stickiness before Nelder-Mead."""
    wrong_turn_grid: tuple[float, ...] = (0.0, 0.03, 0.08)
    """Coarse grid of the wrong-turn rate before Nelder-Mead."""
    lanes: int = 1024
    """Simulated episodes per candidate (the recording's layouts, repeated)."""
    refine: int = 2
    """Best grid points refined by Nelder-Mead."""
    max_evals: int = 80
    """Nelder-Mead function evaluations per refined point."""
    seed: int = 0
    """Seed of the simulated plays (the CLI uses --seed unless --fit-seed is given)."""
    chunk: int = 64
    """Candidates simulated per vmapped call (memory)."""

    def validate(self) -> None:
        """Raise ConfigError naming the first out-of-range field."""
        for name in ("lanes", "refine", "max_evals", "chunk"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name}: must be >= 1, got {getattr(self, name)!r}")
        for name in ("delays", "holds"):
            v = getattr(self, name)
            if not v or any(x != int(x) or x < (0 if name == "delays" else 1) for x in v):
                raise ConfigError(f"{name}: need integers (>= 1 for holds), got {v!r}")
        for name in CONTINUOUS:
            v = getattr(self, f"{name}_grid")
            lo, hi = BOUNDS[name]
            if not v or any(not lo <= x <= hi for x in v):
                raise ConfigError(f"{name}_grid: need values in [{lo}, {hi}], got {v!r}")


@dataclass
class Calibration:
    """The fit: settings, the statistics of data and fit, the loss."""

    settings: HumanLikeSettings
    data_stats: dict[str, float]
    fit_stats: dict[str, float]
    standard_errors: dict[str, float]
    loss: float
    evaluations: int
    episodes: int
    options: FitOptions

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (dataset metadata)."""
        return {
            "settings": dataclasses.asdict(self.settings),
            "fitted": list(FIT_FIELDS),
            "data_statistics": self.data_stats,
            "fit_statistics": self.fit_stats,
            "standard_errors": self.standard_errors,
            "loss": self.loss,
            "loss_definition": "mean over statistics of ((fit - data) / standard error)^2",
            "evaluations": self.evaluations,
            "recorded_episodes": self.episodes,
            "options": dataclasses.asdict(self.options),
        }


# ----------------------------------------------------------------------------- statistics


def play_statistics(keys: np.ndarray, mask: np.ndarray, success: np.ndarray,
                    min_steps: np.ndarray, max_steps: int) -> dict[str, float]:
    """Statistics of episodes given as padded (E, T) key indices 0..8 (see
    `humanlike.keys_index`; 4 is no key), their (E, T) step mask, success and bound."""
    keys, mask = np.asarray(keys), np.asarray(mask, bool)
    success, min_steps = np.asarray(success, bool), np.asarray(min_steps)
    steps = mask.sum(1)
    valid = mask[:, 1:]
    change = (keys[:, 1:] != keys[:, :-1]) & valid
    n_changes = change.sum()
    runs = len(keys) + n_changes
    start = mask.copy()
    start[:, 1:] &= change
    nxt_differs = np.ones_like(mask)
    nxt_differs[:, :-1] = ~valid | change
    one = start & nxt_differs & mask
    total = max(int(steps.sum()), 1)
    diag = np.isin(keys, (0, 2, 6, 8)) & mask
    fits = (min_steps >= 1) & (min_steps <= max_steps)
    wins = fits & success
    return {
        "key_change_rate": float(n_changes / max(int(valid.sum()), 1)),
        "mean_hold": float(steps.sum() / max(runs, 1)),
        "one_step_holds": float(one.sum() / max(runs, 1)),
        "noop_share": float(((keys == 4) & mask).sum() / total),
        "diagonal_share": float(diag.sum() / total),
        "success_rate": float(success.mean()) if len(success) else math.nan,
        "step_ratio": float(steps[wins].mean() / min_steps[wins].mean()) if wins.any()
        else math.nan,
    }


def bootstrap_se(keys, mask, success, min_steps, max_steps, *, draws: int = 200,
                 seed: int = 0) -> dict[str, float]:
    """Bootstrap (over episodes) standard error of each statistic, floored by SE_FLOOR."""
    rng = np.random.default_rng(seed)
    n = len(keys)
    samples = []
    for _ in range(draws):
        i = rng.integers(0, n, n)
        samples.append(play_statistics(keys[i], mask[i], success[i], min_steps[i], max_steps))
    return {k: max(float(np.nanstd([s[k] for s in samples])), SE_FLOOR[k]) for k in STATISTICS}


def loss(sim: dict[str, float], data: dict[str, float], se: dict[str, float]) -> float:
    """Mean squared standardised difference (a NaN statistic counts as 100 se)."""
    z = []
    for k in STATISTICS:
        d = (sim[k] - data[k]) / se[k]
        z.append(100.0 if not math.isfinite(d) else d)
    return float(np.mean(np.square(z)))


# ----------------------------------------------------------------------------- recording


@dataclass
class Recording:
    """The recorded episodes as padded arrays, with the oracle bound of their layouts."""

    keys: np.ndarray  # (E, T) int
    mask: np.ndarray  # (E, T) bool
    success: np.ndarray  # (E,)
    min_steps: np.ndarray  # (E,)
    layout_seeds: np.ndarray  # (E,) int32
    dataset_id: str


def load_recording(dataset_id: str, data_dir: Any, params: EnvParams,
                   *, workers: int = 0) -> Recording:
    """Load a recording (any keyboard dataset) and plan its layouts with the oracle."""
    tr, meta = load_transitions(dataset_id, data_dir=data_dir, env_params=params)
    infos = meta["episodes"]
    t = params.max_steps
    e = len(infos)
    keys = np.full((e, t), 4, np.int64)
    mask = np.zeros((e, t), bool)
    success = np.zeros(e, bool)
    seeds = np.zeros(e, np.int32)
    pos = 0
    all_keys = humanlike.keys_index(tr.action)
    for j, info in enumerate(infos):
        n = int(info["total_steps"])
        if "layout_seed" not in info:
            raise ConfigError(f"{dataset_id}: episode {j}: no layout_seed in its metadata "
                              "(not made with `mixreplay record` or `mixreplay demos`)")
        if n > t:
            raise ConfigError(f"{dataset_id}: episode {j}: {n} steps > max_steps {t}")
        keys[j, :n] = all_keys[pos:pos + n]
        mask[j, :n] = True
        success[j] = bool(tr.terminated[pos + n - 1])
        seeds[j] = int(info["layout_seed"])
        pos += n
    states = jax.device_get(_layouts(jnp.asarray(seeds), params))
    starts = np.asarray(states.agent_pos, np.float64)
    goals = np.asarray(states.goal_pos, np.float64)
    obstacles = np.asarray(states.obstacle_pos, np.float64)
    if workers > 0:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        parts = np.array_split(np.arange(e), workers)
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as ex:
            futs = [ex.submit(path_follower.plan_batch, starts[p], goals[p], obstacles[p],
                              params.to_dict()) for p in parts]
            min_steps = np.concatenate([f.result()[2] for f in futs])
    else:
        min_steps = path_follower.plan_batch(starts, goals, obstacles, params.to_dict())[2]
    return Recording(keys, mask, success, min_steps, seeds, dataset_id)


@partial(jax.jit, static_argnums=1)
def _layouts(layout_seed, params: EnvParams):
    return jax.vmap(lambda s: core.layout_from_seed(s, params))(layout_seed)


# ----------------------------------------------------------------------------- simulation


def _summarise(out):
    _, action, _, _, term, _, mask = out
    ax = jnp.sign(action[..., 2] - action[..., 1]).astype(jnp.int8)
    ay = jnp.sign(action[..., 4] - action[..., 3]).astype(jnp.int8)
    return (ax + 1) * 3 + (ay + 1), mask, jnp.any(term & mask, axis=-1)


@partial(jax.jit, static_argnums=4)
def _simulate_many(seed, lanes, states, hps: Traced, params: EnvParams):
    """Key indices, masks and successes of every candidate (leading axis of `hps`)."""
    def one(hp):
        root = jax.random.PRNGKey(seed)
        keys = jax.vmap(lambda i: jax.random.fold_in(root, i))(lanes)
        out = jax.vmap(lambda k, s: humanlike.episode(k, s, hp, params))(keys, states)
        return _summarise(out)
    return jax.vmap(one)(hps)


class Simulator:
    """Plays candidate settings on a recording's layouts (fixed seed) and summarises."""

    def __init__(self, rec: Recording, params: EnvParams, lanes: int, seed: int):
        self.params = EnvParams.from_dict(params.to_dict())
        reps = max(1, math.ceil(lanes / len(rec.layout_seeds)))
        seeds = np.tile(rec.layout_seeds, reps)
        self.min_steps = np.tile(rec.min_steps, reps)
        self.states = _layouts(jnp.asarray(seeds), self.params)
        self.lanes = jnp.arange(len(seeds), dtype=jnp.uint32)
        self.seed = np.uint32(seed % 2**32)
        self.evaluations = 0

    def statistics(self, candidates: list[HumanLikeSettings], chunk: int) -> list[dict]:
        """`play_statistics` of each candidate's simulated plays."""
        out: list[dict] = []
        for i in range(0, len(candidates), chunk):
            part = candidates[i:i + chunk]
            padded = part + [part[-1]] * (chunk - len(part)) if len(candidates) > chunk else part
            keys, mask, success = jax.device_get(_simulate_many(
                self.seed, self.lanes, self.states, humanlike.stack(padded), self.params))
            for g in range(len(part)):
                out.append(play_statistics(keys[g], mask[g], success[g], self.min_steps,
                                           self.params.max_steps))
        self.evaluations += len(candidates)
        return out


def _candidate(base: HumanLikeSettings, values: dict[str, float]) -> HumanLikeSettings:
    width = base.delay_max - base.delay_min
    v = dict(values)
    v["delay_min"] = int(v["delay_min"])
    v["min_hold"] = int(v["min_hold"])
    for k in CONTINUOUS:
        lo, hi = BOUNDS[k]
        v[k] = float(min(max(v[k], lo), hi))
    return dataclasses.replace(base, delay_max=min(v["delay_min"] + width, humanlike.MAX_DELAY),
                               **v)


def fit(rec: Recording, params: EnvParams, options: FitOptions = FitOptions(),  # noqa: B008
        base: HumanLikeSettings = HumanLikeSettings()) -> Calibration:  # noqa: B008
    """Fit FIT_FIELDS of `base` to the recording: grid, then Nelder-Mead from the best."""
    from scipy.optimize import minimize

    options.validate()
    if len(rec.keys) < 2:
        raise ConfigError(f"{rec.dataset_id}: need at least 2 recorded episodes to calibrate")
    t = params.max_steps
    data = play_statistics(rec.keys, rec.mask, rec.success, rec.min_steps, t)
    se = bootstrap_se(rec.keys, rec.mask, rec.success, rec.min_steps, t, seed=options.seed)
    sim = Simulator(rec, params, options.lanes, options.seed)
    grid = [
        _candidate(base, dict(zip(FIT_FIELDS, combo, strict=True)))
        for combo in product(options.delays, options.holds, options.overshoot_grid,
                             options.stickiness_grid, options.wrong_turn_grid)
    ]
    stats = sim.statistics(grid, options.chunk)
    losses = [loss(s, data, se) for s in stats]
    best = (losses[int(np.argmin(losses))], grid[int(np.argmin(losses))],
            stats[int(np.argmin(losses))])
    order = np.argsort(losses)
    seen: set[tuple[int, int]] = set()
    starts = []
    for i in order:  # the best grid points of distinct integer parameters
        key = (grid[i].delay_min, grid[i].min_hold)
        if key not in seen:
            seen.add(key)
            starts.append(grid[i])
        if len(starts) >= options.refine:
            break
    for start in starts:
        fixed = {"delay_min": start.delay_min, "min_hold": start.min_hold}
        cache: dict[tuple, tuple[float, HumanLikeSettings, dict]] = {}

        def objective(x, fixed=fixed, cache=cache):
            cand = _candidate(base, {**fixed, **dict(zip(CONTINUOUS, x, strict=True))})
            key = tuple(getattr(cand, k) for k in CONTINUOUS)
            if key not in cache:
                s = sim.statistics([cand], 1)[0]
                cache[key] = (loss(s, data, se), cand, s)
            return cache[key][0]

        x0 = np.array([getattr(start, k) for k in CONTINUOUS])
        steps = np.array([0.25, 0.15, 0.03])
        simplex = np.vstack([x0] + [x0 + np.eye(3)[i] * steps[i] * (1 if x0[i] < 0.5 * sum(
            BOUNDS[k]) else -1) for i, k in enumerate(CONTINUOUS)])
        minimize(objective, x0, method="Nelder-Mead",
                 options={"initial_simplex": simplex, "maxfev": options.max_evals,
                          "xatol": 1e-3, "fatol": 1e-4})
        for value in cache.values():
            if value[0] < best[0]:
                best = value
    return Calibration(settings=best[1], data_stats=data, fit_stats=best[2],
                       standard_errors=se, loss=best[0], evaluations=sim.evaluations,
                       episodes=len(rec.keys), options=options)
