"""Physics planner: key sequences that reach the goal under the real soft-contact physics.

The hard-disk oracle (`hard_disk_oracle.py`) treats obstacles as rigid, but `core.step`'s
contact is a stiff spring (stiffness 100, softplus margin 0.001): a pushing agent sinks
into an obstacle and slides along it. This module searches the real dynamics instead.

Method: beam search over the 9 keyboard force combinations (binary keys, as `demos/`
presses them), one depth per env step, all candidates advanced with the real
`core.step`. After each expansion the candidates are de-duplicated on a quantised
(position, velocity) grid (keep the best of each cell) and the best `beam` are kept,
ranked by a cost-to-go: the free-flight steps-to-go bound from the candidate's position
and velocity (`_steps_to_go`), made continuous by how much of the last step's reach it
needs, plus `detour_weight` times the extra length of the shortest path around
obstacles shrunk by `shrink` (a grid geodesic distance, computed per layout in JAX).
Vmapped over layouts; a `lax.while_loop` over depth stops when every layout of the
batch has reached its goal or its horizon. The first depth at which any candidate hits
the success disk is the answer; its action sequence is the certificate (`replay`).

The beam is a heuristic: "not solved" means "not found within this budget", never
"impossible". `lower_bound` is a proven bound (see `lower_bound_steps`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mixreplay.env import core
from mixreplay.env.core import EnvParams, EnvState

KEY_PRESSES = np.array(
    [(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)], np.int32
)
"""The 9 keyboard combinations as axis presses (ax, ay); index = planner action id."""


def _press_to_action(press: np.ndarray) -> np.ndarray:
    ax, ay = press[..., 0], press[..., 1]
    return np.stack([(ax == 0) & (ay == 0), ax < 0, ax > 0, ay < 0, ay > 0], -1).astype(
        np.float32
    )


ACTIONS = _press_to_action(KEY_PRESSES)
"""(9, 5) binary action vectors [no-op, left, right, down, up] of KEY_PRESSES."""

_HORIZON_CAP = 256  # steps-to-go beyond this are reported as this (never for max_steps <= 256)


@dataclass(frozen=True)
class PlannerSettings:
    """Search budget and ranking of the physics planner."""

    beam: int = 64
    """Candidates kept per depth and layout (each expanded into 9)."""
    retry_beam: int = 256
    """Beam of a second search of the layouts the first did not solve (<= beam: none)."""
    pos_cell: float = 0.02
    """Grid cell (world units) of the position de-duplication."""
    vel_cell: float = 0.1
    """Grid cell (world units per time) of the velocity de-duplication."""
    detour_weight: float = 1.0
    """Weight of the shrunk-obstacle detour length in the ranking (0: pure free flight)."""
    shrink: float = 0.06
    """How much the obstacles' contact radius is shrunk for the detour distance field."""
    grid: int = 48
    """Cells per axis of the detour distance field over [-1.5, 1.5]^2."""

    def validate(self) -> None:
        """Raise ValueError naming the first out-of-range field."""
        if not isinstance(self.beam, int) or self.beam < 1:
            raise ValueError(f"beam: must be an integer >= 1, got {self.beam!r}")
        for name in ("pos_cell", "vel_cell"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)!r}")
        if not self.detour_weight >= 0:
            raise ValueError(f"detour_weight: must be >= 0, got {self.detour_weight!r}")
        if not self.shrink >= 0:
            raise ValueError(f"shrink: must be >= 0, got {self.shrink!r}")
        if not isinstance(self.retry_beam, int) or self.retry_beam < 0:
            raise ValueError(f"retry_beam: must be an integer >= 0, got {self.retry_beam!r}")
        if not isinstance(self.grid, int) or self.grid < 8:
            raise ValueError(f"grid: must be an integer >= 8, got {self.grid!r}")


@struct.dataclass
class PhysicsPlan:
    """The planner's answer per layout (arrays with a leading layout axis)."""

    solved: jax.Array  # (B,) bool: a certificate reaching the success disk was found
    steps: jax.Array  # (B,) int32: its length (steps from the given state); -1 if not solved
    actions: jax.Array  # (B, T) int32 action ids (KEY_PRESSES); the best attempt if unsolved
    lower_bound: jax.Array  # (B,) int32: proven lower bound on steps (lower_bound_steps)
    free_flight_bound: jax.Array  # (B,) int32: bound if contacts never help (see below)


# ----------------------------------------------------------------------------- bounds


def _reach_tables(params: EnvParams, n: int, accel: float):
    """A_j, B_j for j = 0..n: from velocity v, j steps at thrust |a| <= accel move the agent
    by p_j - p_0 = A_j v + w with |w| <= B_j (the damping/dt recurrence of core.step)."""
    keep, dt = 1.0 - params.damping, params.dt
    j = np.arange(n + 1, dtype=np.float64)
    geo = np.where(j > 0, keep * (1.0 - keep**j) / (1.0 - keep), 0.0)  # sum_{i=1..j} keep^i
    a_j = dt * geo
    b_j = accel * dt * dt * (j - geo) / (1.0 - keep)  # sum_{i=1..j} (1 - keep^i)/(1 - keep)
    return a_j.astype(np.float32), b_j.astype(np.float32)


def _max_accel(params: EnvParams) -> float:
    return float(params.sensitivity) * math.sqrt(2.0) / float(params.agent_mass)


def _steps_to_go(pos, vel, goal, params: EnvParams, n: int):
    """(free-flight steps-to-go bound, continuous version) for one state.

    Free flight (no contact force): after j steps the agent lies within B_j of
    pos + A_j vel, so reaching the success disk needs |pos + A_j vel - goal| <= rho + B_j.
    The continuous score is j - 1 plus the fraction of the last step's reach still missing.
    """
    a_j, b_j = _reach_tables(params, n, _max_accel(params))
    rho = params.success_radius
    gap = jnp.linalg.norm(pos[None] + a_j[:, None] * vel[None] - goal[None], axis=-1)
    r = gap - rho - b_j  # r[j] <= 0: reachable in j steps (free flight)
    ok = (r < 0) & (jnp.arange(n + 1) >= 1)
    j = jnp.where(jnp.any(ok), jnp.argmax(ok), n)
    prev = r[jnp.maximum(j - 1, 0)]
    frac = jnp.clip(prev / jnp.maximum(prev - r[j], 1e-9), 0.0, 1.0)
    return j.astype(jnp.int32), (j - 1).astype(jnp.float32) + frac


def reach_bound(state: EnvState, params: EnvParams, n: int = _HORIZON_CAP) -> jax.Array:
    """(n,) D_j: no action sequence moves the agent farther than D_j from `state` in j steps.

    Assumptions (all hold for `core.step`): mass m, thrust |u| <= sensitivity * sqrt(2)
    (any action in [0, 1]^5, binary or not); v <- (1 - damping) v + dt (u + F_c(p)) / m,
    p <- p + dt v. Contact forces are NOT assumed harmless: they may push toward the goal.
    Each obstacle i pushes with |F_i| = c * pen(d_i), pen(d) = k softplus((d_min - d) / k),
    decreasing in d. After a path of length at most D from the start, d_i >= d_i(0) - D,
    so |F_c| <= sum_i c pen(max(d_i(0) - D, 0)) =: F(D). Hence the speed bound V and the
    path length bound D obey V' = (1 - damping) V + dt (a + F(D) / m), D' = D + dt V'
    (V_0 = |v_0|, D_0 = 0), a = sensitivity * sqrt(2) / m.
    """
    keep, dt, m = 1.0 - params.damping, params.dt, params.agent_mass
    a = _max_accel(params)
    d0 = jnp.linalg.norm(state.obstacle_pos - state.agent_pos, axis=-1)
    d_min = params.agent_radius + params.obstacle_radius
    k = params.contact_margin

    def force_bound(path):
        closest = jnp.maximum(d0 - path, 0.0)  # nearest each obstacle can be after `path`
        return jnp.sum(params.contact_force * k * jax.nn.softplus((d_min - closest) / k))

    def body(carry, _):
        v, d = carry
        v = keep * v + dt * (a + force_bound(d) / m)
        d = d + dt * v
        return (v, d), d

    v0 = jnp.linalg.norm(state.agent_vel)
    _, reach = jax.lax.scan(body, (v0, jnp.float32(0.0)), None, length=n)
    return reach


def lower_bound_steps(state: EnvState, params: EnvParams) -> jax.Array:
    """Proven lower bound on the steps any action sequence needs to reach the success disk.

    Success needs |p - goal| < rho after a step, so after j steps D_j >= |p_0 - goal| - rho
    (`reach_bound`, whose docstring lists the assumptions); the bound is the first such j
    (>= 1: success is checked after a step; capped at 256).
    """
    need = jnp.linalg.norm(state.agent_pos - state.goal_pos) - params.success_radius
    reach = reach_bound(state, params)
    ok = reach >= need
    return jnp.where(jnp.any(ok), jnp.argmax(ok) + 1, _HORIZON_CAP).astype(jnp.int32)


def free_flight_bound_steps(state: EnvState, params: EnvParams) -> jax.Array:
    """Steps-to-go bound from `state` if contact forces never help (`_steps_to_go`).

    NOT proven under the soft contact (a spring can in principle return speed toward the
    goal); a tighter reference, checked against every solution found (tests, benchmark).
    """
    j, _ = _steps_to_go(state.agent_pos, state.agent_vel, state.goal_pos, params, _HORIZON_CAP)
    return j


# ----------------------------------------------------------------------------- detour field


def _detour_field(state: EnvState, params: EnvParams, settings: PlannerSettings):
    """Grid geodesic distance to the success disk around obstacles shrunk by `shrink`.

    8-neighbour Bellman-Ford relaxation on a `grid` x `grid` lattice over [-1.5, 1.5]^2;
    blocked cells stay at a large finite value so the ranking still orders them.
    """
    g = settings.grid
    lo, hi = -1.5, 1.5
    h = (hi - lo) / (g - 1)
    xs = jnp.linspace(lo, hi, g)
    pts = jnp.stack(jnp.meshgrid(xs, xs, indexing="ij"), -1)  # (g, g, 2)
    r = params.agent_radius + params.obstacle_radius - settings.shrink
    dobs = jnp.linalg.norm(pts[:, :, None, :] - state.obstacle_pos[None, None], axis=-1)
    free = jnp.all(dobs >= r, axis=-1) if state.obstacle_pos.shape[0] else jnp.ones((g, g), bool)
    dgoal = jnp.linalg.norm(pts - state.goal_pos, axis=-1)
    big = 1e3
    init = jnp.where(dgoal <= params.success_radius + h, jnp.maximum(dgoal - params.success_radius,
                                                                     0.0), big)
    init = jnp.where(free, init, big)
    shifts = [(1, 0, h), (-1, 0, h), (0, 1, h), (0, -1, h), (1, 1, h * math.sqrt(2)),
              (1, -1, h * math.sqrt(2)), (-1, 1, h * math.sqrt(2)), (-1, -1, h * math.sqrt(2))]

    def relax(dist, _):
        padded = jnp.pad(dist, 1, constant_values=big)
        best = dist
        for dx, dy, w in shifts:
            nb = padded[1 + dx : 1 + dx + g, 1 + dy : 1 + dy + g]
            best = jnp.minimum(best, nb + w)
        return jnp.where(free, best, big), None

    dist, _ = jax.lax.scan(relax, init, None, length=2 * g)
    return dist, dgoal


def _field_lookup(field, pos, g: int):
    lo, hi = -1.5, 1.5
    u = (pos - lo) / (hi - lo) * (g - 1)
    i = jnp.clip(jnp.round(u).astype(jnp.int32), 0, g - 1)
    return field[i[..., 0], i[..., 1]]


# ----------------------------------------------------------------------------- search


def _detour_fn(state: EnvState, field, params: EnvParams, settings: PlannerSettings):
    """Ranking term: extra length of the shrunk-obstacle detour, in top-speed steps."""
    top_speed_step = params.dt * params.dt * _max_accel(params) / params.damping

    def detour(pos):
        if settings.detour_weight == 0:
            return jnp.zeros(pos.shape[:-1])
        geo = _field_lookup(field, pos, settings.grid)
        straight = jnp.maximum(jnp.linalg.norm(pos - state.goal_pos, axis=-1)
                               - params.success_radius, 0.0)
        return settings.detour_weight * jnp.maximum(geo - straight, 0.0) / top_speed_step

    return detour


def _init_one(state: EnvState, params: EnvParams, settings: PlannerSettings) -> dict:
    """Search carry of one layout: the beam holds the start alone."""
    w, t_max = settings.beam, params.max_steps
    if settings.detour_weight > 0:
        field, _ = _detour_field(state, params, settings)
    else:
        field = jnp.zeros((settings.grid, settings.grid))
    return dict(t=jnp.int32(0), pos=jnp.broadcast_to(state.agent_pos, (w, 2)),
                vel=jnp.broadcast_to(state.agent_vel, (w, 2)), valid=jnp.arange(w) == 0,
                hist=jnp.zeros((w, t_max), jnp.int32), done=jnp.bool_(False),
                best=jnp.zeros(t_max, jnp.int32), steps=jnp.int32(-1), field=field,
                g_pos=state.agent_pos, g_vel=state.agent_vel,
                g_hist=jnp.zeros(t_max, jnp.int32))


def _advance_one(c: dict, state: EnvState, depths: int, params: EnvParams,
                 settings: PlannerSettings) -> dict:
    """Up to `depths` more beam-search depths (fewer once solved or at the horizon)."""
    w, t_max = settings.beam, params.max_steps
    n_act = ACTIONS.shape[0]
    actions = jnp.asarray(ACTIONS)
    horizon = params.max_steps - state.time
    stop = c["t"] + depths
    key = jax.random.PRNGKey(0)  # core.step is deterministic; the key is not consumed
    detour = _detour_fn(state, c["field"], params, settings)

    def expand(pos, vel):
        s = state.replace(agent_pos=pos, agent_vel=vel)
        _, s2, _, term, _, _ = jax.vmap(lambda a: core.step(key, s, a, params))(actions)
        return s2.agent_pos, s2.agent_vel, term

    def score_ff(pos, vel):
        return _steps_to_go(pos, vel, state.goal_pos, params, t_max)[1]


    def cond(c):
        return (~c["done"]) & (c["t"] < horizon) & (c["t"] < stop)

    dirs = jnp.asarray(KEY_PRESSES[1:], jnp.float32)
    dirs = dirs / jnp.linalg.norm(dirs, axis=-1, keepdims=True)

    def body(c):
        t = c["t"]
        p2, v2, term = jax.vmap(expand)(c["pos"], c["vel"])  # (w, 9, ...)
        term = (term & c["valid"][:, None]).reshape(-1)
        p2, v2 = p2.reshape(-1, 2), v2.reshape(-1, 2)
        valid = jnp.repeat(c["valid"], n_act)
        hist = jnp.repeat(c["hist"], n_act, axis=0).at[:, t].set(
            jnp.tile(jnp.arange(n_act, dtype=jnp.int32), w))
        # the straight push's lineage (best-aligned keys toward the goal) is always kept,
        # so the planner never does worse than that baseline
        g_act = 1 + jnp.argmax(dirs @ (state.goal_pos - c["g_pos"])).astype(jnp.int32)
        gs = state.replace(agent_pos=c["g_pos"], agent_vel=c["g_vel"])
        _, gs2, _, g_term, _, _ = core.step(key, gs, actions[g_act], params)
        g_hist = c["g_hist"].at[t].set(g_act)
        p2 = jnp.concatenate([p2, gs2.agent_pos[None]])
        v2 = jnp.concatenate([v2, gs2.agent_vel[None]])
        term = jnp.concatenate([term, g_term[None]])
        valid = jnp.concatenate([valid, jnp.array([True])])
        hist = jnp.concatenate([hist, g_hist[None]])
        hit = jnp.any(term)
        first = jnp.argmax(term)
        ffv = jax.vmap(score_ff)(p2, v2)
        sc_a = jnp.where(valid, ffv + detour(p2), jnp.inf).at[-1].set(-jnp.inf)
        # de-duplicate: the best candidate of each (position, velocity) cell survives
        qp = jnp.floor(p2 / settings.pos_cell).astype(jnp.int32)
        qv = jnp.floor(v2 / settings.vel_cell).astype(jnp.int32)
        order = jnp.lexsort((sc_a, qv[:, 1], qv[:, 0], qp[:, 1], qp[:, 0]))
        qs = jnp.concatenate([qp, qv], axis=1)[order]
        new_cell = jnp.concatenate([jnp.array([True]), jnp.any(qs[1:] != qs[:-1], axis=1)])
        sc_sorted = jnp.where(new_cell, sc_a[order], jnp.inf)
        # half the beam by the full ranking, half by free flight alone (no detour term):
        # the second half keeps the lines that push through soft contacts
        half = w // 2
        neg_a, top_a = jax.lax.top_k(-sc_sorted, w - half)
        ff_sorted = jnp.where(jnp.isfinite(sc_sorted), ffv[order], jnp.inf)
        ff_sorted = ff_sorted.at[top_a].set(jnp.inf)
        neg_b, top_b = jax.lax.top_k(-ff_sorted, half)
        top = jnp.concatenate([top_a, top_b])
        ok = jnp.concatenate([jnp.isfinite(neg_a) | (neg_a > 0), jnp.isfinite(neg_b)])
        pick = order[top]
        # unsolved so far: the best-ranked line other than the straight push
        best = jnp.where(hit, hist[first], hist[pick[1] if w - half > 1 else pick[0]])
        return dict(t=t + 1, pos=p2[pick], vel=v2[pick], valid=ok, hist=hist[pick],
                    done=hit, best=best, steps=jnp.where(hit, t + 1, jnp.int32(-1)),
                    field=c["field"], g_pos=gs2.agent_pos, g_vel=gs2.agent_vel, g_hist=g_hist)

    return jax.lax.while_loop(cond, body, c)


@partial(jax.jit, static_argnums=(1, 2))
def _init_batch(states: EnvState, params: EnvParams, settings: PlannerSettings):
    carry = jax.vmap(lambda s: _init_one(s, params, settings))(states)
    lb = jax.vmap(lambda s: lower_bound_steps(s, params))(states)
    ff = jax.vmap(lambda s: free_flight_bound_steps(s, params))(states)
    return carry, lb, ff


@partial(jax.jit, static_argnums=(2, 3, 4))
def _advance_batch(carry, states, depths: int, params: EnvParams, settings: PlannerSettings):
    carry = jax.vmap(lambda c, s: _advance_one(c, s, depths, params, settings))(carry, states)
    finished = carry["done"] | (carry["t"] >= params.max_steps - states.time)
    return carry, finished


@partial(jax.jit, static_argnums=1)
def _layouts(seeds, params: EnvParams):
    return jax.vmap(lambda s: core.layout_from_seed(s, params))(seeds)


def _bucket(n: int) -> int:
    """Padded batch size: 8, 32, 128, ... (few shapes, so few compilations)."""
    size = 8
    while size < n:
        size *= 4
    return size


def _take(tree, idx):
    return jax.tree.map(lambda x: x[idx], tree)


def _cat(a, b):
    return jax.tree.map(lambda x, y: np.concatenate([x, y]), a, b)


def _search(states: EnvState, n: int, params: EnvParams, settings: PlannerSettings,
            chunk: int, depths: int):
    """Run the beam search on n layouts; finished layouts leave the batch every `depths`
    depths and queued ones take their place (vmapped loops pay for the slowest lane, so
    this keeps one hard layout from slowing its whole chunk). Batches are compacted on the
    host and padded to `_bucket` sizes, so only a few shapes are ever compiled."""
    t_max = params.max_steps
    states = jax.device_get(states)
    solved = np.zeros(n, bool)
    steps = np.full(n, -1, np.int32)
    acts = np.zeros((n, t_max), np.int32)
    lbs = np.zeros(n, np.int32)
    ffs = np.zeros(n, np.int32)
    next_fresh = 0
    lanes = np.zeros(0, np.int64)  # layout index per live lane
    carry = sub = None
    while next_fresh < n or len(lanes):
        room = chunk - len(lanes)
        fresh = np.arange(next_fresh, min(n, next_fresh + max(room, 0)))
        next_fresh += len(fresh)
        if len(fresh):
            size = _bucket(len(fresh))
            idx = np.concatenate([fresh, np.full(size - len(fresh), fresh[-1])])
            new_states = _take(states, idx)
            new_carry, lb, ff = jax.device_get(_init_batch(new_states, params, settings))
            k = len(fresh)
            lbs[fresh], ffs[fresh] = lb[:k], ff[:k]
            new_carry, new_states = _take(new_carry, slice(0, k)), _take(new_states, slice(0, k))
            if carry is None or not len(lanes):
                carry, sub, lanes = new_carry, new_states, fresh
            else:
                carry, sub = _cat(carry, new_carry), _cat(sub, new_states)
                lanes = np.concatenate([lanes, fresh])
        live = len(lanes)
        pad = np.minimum(np.arange(_bucket(live)), live - 1)
        carry, finished = jax.device_get(
            _advance_batch(_take(carry, pad), _take(sub, pad), depths, params, settings))
        carry = _take(carry, slice(0, live))
        finished = finished[:live]
        if finished.any():
            ids = lanes[finished]
            solved[ids] = carry["done"][finished]
            steps[ids] = carry["steps"][finished]
            acts[ids] = carry["best"][finished]
        keep = ~finished
        lanes = lanes[keep]
        carry, sub = _take(carry, keep), _take(sub, keep)
    return solved, steps, acts, lbs, ffs


def plan_physics(
    layouts: Any,
    params: EnvParams | None = None,
    settings: PlannerSettings | None = None,
    *,
    chunk: int = 128,
    depths: int = 4,
) -> PhysicsPlan:
    """Plan many layouts: `layouts` is a 1-D array of layout seeds or a batched EnvState.

    Seeds plan from the layout's start at rest; a state plans from its position, velocity
    and time (horizon max_steps - time). At most `chunk` layouts search at once; finished
    ones are replaced every `depths` depths. Returns host (NumPy) arrays.
    """
    params = EnvParams.from_dict((params or EnvParams()).to_dict())  # hashable for jit
    settings = settings or PlannerSettings()
    settings.validate()
    if isinstance(layouts, EnvState):
        states = jax.tree.map(jnp.asarray, layouts)
    else:
        seeds = np.asarray(layouts)
        if seeds.ndim != 1 or not np.issubdtype(seeds.dtype, np.integer):
            raise ValueError(f"plan_physics: layouts must be a 1-D integer array of layout seeds "
                             f"or a batched EnvState, got {seeds.dtype} shape {seeds.shape}")
        states = _layouts(jnp.asarray(seeds, jnp.int32), params)
    n = int(states.agent_pos.shape[0])
    if n == 0:
        z = np.zeros(0, np.int32)
        return PhysicsPlan(np.zeros(0, bool), z, np.zeros((0, params.max_steps), np.int32), z, z)
    solved, steps, acts, lb, ff = _search(states, n, params, settings, chunk, depths)
    if settings.retry_beam > settings.beam and not solved.all():
        again = np.nonzero(~solved)[0]
        wide = dataclasses.replace(settings, beam=settings.retry_beam)
        sub = jax.tree.map(lambda x: np.asarray(x)[again], states)
        r = _search(sub, len(again), params, wide, max(8, chunk // 4), depths)
        solved[again], steps[again] = r[0], r[1]
        acts[again] = np.where(r[0][:, None], r[2], acts[again])
    return PhysicsPlan(solved=solved, steps=steps, actions=acts, lower_bound=lb,
                       free_flight_bound=ff)


def action_vectors(action_ids: Any) -> np.ndarray:
    """(..., 5) binary action vectors of planner action ids."""
    return ACTIONS[np.asarray(action_ids)]


@partial(jax.jit, static_argnums=2)
def _replay_batch(states: EnvState, action_ids, params: EnvParams):
    acts = jnp.asarray(ACTIONS)[action_ids]  # (B, T, 5)
    key = jax.random.PRNGKey(0)

    def one(s, a):
        def body(carry, act):
            st, done, steps = carry
            _, st2, _, term, _, _ = core.step(key, st, act, params)
            st2 = jax.tree.map(lambda x, y: jnp.where(done, x, y), st, st2)
            steps = steps + (~done).astype(jnp.int32)
            return (st2, done | term, steps), None

        (_, done, steps), _ = jax.lax.scan(body, (s, jnp.bool_(False), jnp.int32(0)), a)
        return done, steps

    return jax.vmap(one)(states, acts)


def replay(states: EnvState, action_ids: Any, params: EnvParams | None = None):
    """Replay action-id sequences with `core.step`: (success (B,), steps taken (B,))."""
    params = EnvParams.from_dict((params or EnvParams()).to_dict())
    done, steps = _replay_batch(states, jnp.asarray(action_ids, jnp.int32), params)
    return np.asarray(done), np.asarray(steps)


def layout_states(layout_seeds: Any, params: EnvParams | None = None) -> EnvState:
    """Batched start states of layout seeds (device arrays)."""
    params = EnvParams.from_dict((params or EnvParams()).to_dict())
    return _layouts(jnp.asarray(np.asarray(layout_seeds), jnp.int32), params)


# ----------------------------------------------------------------------------- baseline


@partial(jax.jit, static_argnums=1)
def _straight_push(states: EnvState, params: EnvParams):
    acts = jnp.asarray(ACTIONS[1:])  # the 8 directions (no-op never helps here)
    dirs = jnp.asarray(KEY_PRESSES[1:], jnp.float32)
    dirs = dirs / jnp.linalg.norm(dirs, axis=-1, keepdims=True)
    key = jax.random.PRNGKey(0)

    def one(s):
        def body(carry, _):
            st, done, steps = carry
            a = acts[jnp.argmax(dirs @ (st.goal_pos - st.agent_pos))]
            _, st2, _, term, _, _ = core.step(key, st, a, params)
            st2 = jax.tree.map(lambda x, y: jnp.where(done, x, y), st, st2)
            steps = steps + (~done).astype(jnp.int32)
            return (st2, done | term, steps), None

        (_, done, steps), _ = jax.lax.scan(
            body, (s, jnp.bool_(False), jnp.int32(0)), None, length=params.max_steps)
        return done, steps

    return jax.vmap(one)(states)


def straight_push(states: EnvState, params: EnvParams | None = None):
    """Baseline: each step press the key combination best aligned with goal - agent.

    Returns (success (B,), steps (B,)) within max_steps (a competitor the planner must beat).
    """
    params = EnvParams.from_dict((params or EnvParams()).to_dict())
    done, steps = _straight_push(states, params)
    return np.asarray(done), np.asarray(steps)
