"""Hard-disk oracle: the exact shortest path to the goal when obstacles are hard disks.

The agent is a disk of radius r_a among obstacle disks of radius r_o, so its centre
moves among circles of radius R = r_o + r_a. The target is the whole success disk
(radius r_a + r_g around the goal) minus those circles: a goal buried under an
obstacle is still reachable if part of its success disk is free.

The shortest path is exact. It is made of straight segments tangent to the circles and
arcs along them, so it lies on a visibility graph whose nodes are the start, the
points where circles cross the success disk's rim, and the tangent points of every
bitangent, of the tangents from the start and from those rim points, and of the
tangents from the goal centre (a path that reaches the rim in free space arrives
heading straight at the goal centre). Segments are kept when no circle cuts them;
arcs join neighbouring nodes on a circle unless another circle covers the arc between
them. scipy's Dijkstra then gives the length and the waypoints.

`min_steps_for_length` turns a length into a lower bound on steps from rest: the
farthest the agent can travel in n steps when pushing at the largest possible thrust
(sensitivity * sqrt(2), on a diagonal) every step, under the same damping and dt
recurrence as the physics (contact forces are not counted as help).
"""

from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import jax
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from mixreplay.env import core

EPS = 1e-9
"""Tolerance (world units) for touching a circle: tangent segments touch exactly."""
ARC_STEP = math.pi / 18
"""Largest angle between consecutive waypoints sampled along an arc."""
_TINY = 1e-12  # added to graph weights so zero-length edges stay edges


@dataclass(frozen=True, eq=False)
class Plan:
    """The oracle's answer for one layout."""

    solvable: bool
    """A collision-free path from the start to the success disk exists."""
    length: float
    """Length of the shortest such path (math.inf if unsolvable)."""
    waypoints: np.ndarray
    """(k, 2) float64 points from the start to where the path reaches the success disk
    (arcs sampled every ARC_STEP); (0, 2) if unsolvable."""
    min_steps: int
    """Lower bound on steps from rest to reach the success disk (-1 if unsolvable)."""


def _unsolvable() -> Plan:
    wp = np.zeros((0, 2))
    wp.setflags(write=False)
    return Plan(False, math.inf, wp, -1)


def min_steps_for_length(length: float, params: Any) -> int:
    """Fewest steps from rest that can cover `length` at full diagonal thrust (>= 1).

    Upper-bounds the distance travelled in n steps with the recurrence
    v <- v (1 - damping) + a dt, p <- p + v dt and |a| = sensitivity * sqrt(2) / mass.
    Success is checked after a step, so even a start inside the success disk needs one.
    """
    length = float(length)
    if math.isnan(length) or length < 0:
        raise ValueError(f"min_steps_for_length: length must be >= 0, got {length}")
    if math.isinf(length):
        return -1
    accel = float(params.sensitivity) * math.sqrt(2.0) / float(params.agent_mass)
    dt, keep = float(params.dt), 1.0 - float(params.damping)
    if accel <= 0 or dt <= 0:
        raise ValueError("min_steps_for_length: sensitivity, agent_mass and dt must be > 0")
    vel = dist = 0.0
    steps = 0
    while steps == 0 or dist < length - 1e-12:
        vel = vel * keep + accel * dt
        dist += vel * dt
        steps += 1
        if steps > 10_000_000:
            raise ValueError(f"min_steps_for_length: length {length} is out of reach")
    return steps


def _segments_free(a: np.ndarray, b: np.ndarray, centres: np.ndarray, r: float) -> np.ndarray:
    """(E,) True where segment a[e]-b[e] stays out of every circle's interior."""
    if len(a) == 0 or len(centres) == 0:
        return np.ones(len(a), dtype=bool)
    ab = b - a
    denom = np.einsum("ei,ei->e", ab, ab)
    ac = centres[None, :, :] - a[:, None, :]
    t = np.einsum("emi,ei->em", ac, ab) / np.where(denom > 0, denom, 1.0)[:, None]
    t = np.clip(t, 0.0, 1.0)
    gap = ac - t[..., None] * ab[:, None, :]
    return np.all(np.einsum("emi,emi->em", gap, gap) >= (r - EPS) ** 2, axis=1)


def _tangent_points(points: np.ndarray, centres: np.ndarray, r: float):
    """Tangent points from each point to each circle it lies outside of.

    Returns (point index, circle index, tangent point) for both tangents, flattened.
    """
    if len(points) == 0 or len(centres) == 0:
        return np.zeros(0, int), np.zeros(0, int), np.zeros((0, 2))
    delta = points[:, None, :] - centres[None, :, :]  # (P, m, 2) circle -> point
    d = np.sqrt(np.einsum("pmi,pmi->pm", delta, delta))
    pi, ci = np.nonzero(d > r + EPS)
    dd = d[pi, ci]
    phi = np.arctan2(delta[pi, ci, 1], delta[pi, ci, 0])
    alpha = np.arccos(r / dd)
    ang = np.concatenate([phi + alpha, phi - alpha])
    cc = np.concatenate([ci, ci])
    tp = centres[cc] + r * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    return np.concatenate([pi, pi]), cc, tp


def _bitangents(centres: np.ndarray, r: float):
    """Outer and inner common tangents of every pair of equal circles.

    Returns (circle_a, circle_b, point_a, point_b) per tangent segment.
    """
    m = len(centres)
    i, j = np.triu_indices(m, 1)
    delta = centres[j] - centres[i]
    d = np.linalg.norm(delta, axis=1)
    keep = d > 1e-12
    i, j, delta, d = i[keep], j[keep], delta[keep], d[keep]
    u = delta / d[:, None]
    n = np.stack([-u[:, 1], u[:, 0]], axis=1)
    ca, cb = centres[i], centres[j]
    seg_i = [i, i]
    seg_j = [j, j]
    pa = [ca + r * n, ca - r * n]
    pb = [cb + r * n, cb - r * n]
    inner = d > 2 * r + EPS
    if np.any(inner):
        ii, jj, uu, di = i[inner], j[inner], u[inner], d[inner]
        beta = np.arccos(2 * r / di)
        phi = np.arctan2(uu[:, 1], uu[:, 0])
        for sign in (1.0, -1.0):
            ta = centres[ii] + r * np.stack(
                [np.cos(phi + sign * beta), np.sin(phi + sign * beta)], axis=1
            )
            seg_i.append(ii)
            seg_j.append(jj)
            pa.append(ta)
            pb.append(centres[ii] + centres[jj] - ta)  # point symmetry about the midpoint
    return (
        np.concatenate(seg_i),
        np.concatenate(seg_j),
        np.concatenate(pa),
        np.concatenate(pb),
    )


def _circle_crossings(centre: np.ndarray, rho: float, centres: np.ndarray, r: float):
    """Points where the circle (centre, rho) crosses each circle (centres, r).

    Returns (circle index, point) for each crossing point.
    """
    delta = centres - centre
    d = np.linalg.norm(delta, axis=1)
    ci = np.nonzero((d < r + rho) & (d > abs(r - rho)) & (d > 1e-12))[0]
    if len(ci) == 0:
        return np.zeros(0, int), np.zeros((0, 2))
    dd = d[ci]
    u = delta[ci] / dd[:, None]
    perp = np.stack([-u[:, 1], u[:, 0]], axis=1)
    a = (rho**2 - r**2 + dd**2) / (2 * dd)
    h = np.sqrt(np.maximum(rho**2 - a**2, 0.0))
    base = centre + a[:, None] * u
    return np.concatenate([ci, ci]), np.concatenate(
        [base + h[:, None] * perp, base - h[:, None] * perp]
    )


def plan(start: Any, goal: Any, obstacles: Any, params: Any) -> Plan:
    """Shortest collision-free path for the agent disk from `start` to the success disk.

    `start` and `goal` are (2,), `obstacles` (n, 2) obstacle centres (NumPy or JAX).
    """
    s = np.asarray(start, dtype=np.float64).reshape(2)
    g = np.asarray(goal, dtype=np.float64).reshape(2)
    centres = np.asarray(obstacles, dtype=np.float64).reshape(-1, 2)
    r = float(params.obstacle_radius) + float(params.agent_radius)
    rho = float(params.agent_radius) + float(params.goal_radius)
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(g)) and np.all(np.isfinite(centres))):
        raise ValueError("plan: start, goal and obstacles must be finite")
    direct = _direct_plan(s, g, centres, r, rho, params)
    if direct is not None:
        return direct
    nodes, lines = _line_edges(s, g, centres, r, rho)
    arcs = _arc_edges(nodes, centres, r)
    edges = _edge_table(nodes, lines, arcs)
    chain = _shortest_chain(edges)
    if chain is None:
        return _unsolvable()
    length, wp = _waypoints(chain, s, nodes, lines, arcs, edges, centres, r)
    return Plan(True, length, wp, min_steps_for_length(length, params))


def _direct_plan(s: np.ndarray, g: np.ndarray, centres: np.ndarray, r: float, rho: float,
                 params: Any) -> Plan | None:
    """The plan without a graph (start in contact, already at the goal, or a free
    straight line), or None if the graph is needed."""
    if len(centres) and np.min(np.linalg.norm(centres - s, axis=1)) < r - EPS:
        return _unsolvable()  # a start in contact has no collision-free path
    if np.linalg.norm(s - g) <= rho:
        wp = s[None].copy()
        wp.setflags(write=False)
        return Plan(True, 0.0, wp, min_steps_for_length(0.0, params))

    # No path is shorter than |start - goal| - rho: if that straight one is free, done.
    to_goal = g - s
    straight = float(np.linalg.norm(to_goal)) - rho
    rim_point = s + to_goal * (straight / (straight + rho))
    if _segments_free(s[None], rim_point[None], centres, r)[0]:
        wp = np.stack([s, rim_point])
        wp.setflags(write=False)
        return Plan(True, straight, wp, min_steps_for_length(straight, params))
    return None


@dataclasses.dataclass
class _Nodes:
    """Graph nodes: 0 = start; then points on circles (rim crossings and tangent points)."""

    pos: np.ndarray  # (n, 2)
    circ: np.ndarray  # (n,) circle of each node (-1: the start)

    @property
    def count(self) -> int:
        return len(self.circ)


@dataclasses.dataclass
class _Lines:
    """Straight edges: node -> node segments, and terminal edges to the goal's rim."""

    seg_u: np.ndarray
    seg_v: np.ndarray
    seg_w: np.ndarray
    rim_ids: np.ndarray  # rim nodes: the path ends there at once
    term_nodes: np.ndarray
    term_to: np.ndarray  # the rim point each terminal edge ends at
    term_w: np.ndarray


@dataclasses.dataclass
class _Arcs:
    """Arc edges between neighbouring nodes on a circle (counter-clockwise from `frm`)."""

    frm: np.ndarray
    to: np.ndarray
    sweep: np.ndarray
    start: np.ndarray
    circle: np.ndarray
    w: np.ndarray


@dataclasses.dataclass
class _Edges:
    """The deduplicated undirected edge table, sorted by (lo, hi)."""

    lo: np.ndarray
    hi: np.ndarray
    w: np.ndarray
    kind: np.ndarray  # 0 segment, 1 arc, 2 terminal, 3 rim node -> target
    extra: np.ndarray  # index into the arcs or terminal edges
    target: int
    n_total: int


def _line_edges(s: np.ndarray, g: np.ndarray, centres: np.ndarray, r: float, rho: float
                ) -> tuple[_Nodes, _Lines]:
    """The nodes and the collision-free straight edges between them (and to the goal)."""
    pos = [s[None]]
    circ = [np.array([-1])]
    n_nodes = 1

    def add(points: np.ndarray, circles: np.ndarray) -> np.ndarray:
        nonlocal n_nodes
        ids = np.arange(n_nodes, n_nodes + len(points))
        pos.append(points)
        circ.append(circles)
        n_nodes += len(points)
        return ids

    def outside_all(points: np.ndarray) -> np.ndarray:
        if len(centres) == 0 or len(points) == 0:
            return np.ones(len(points), dtype=bool)
        d2 = np.sum((points[:, None, :] - centres[None]) ** 2, axis=-1)
        return np.all(d2 >= (r - EPS) ** 2, axis=1)

    rim_c, rim_p = _circle_crossings(g, rho, centres, r)
    ok = outside_all(rim_p)
    rim_c, rim_p = rim_c[ok], rim_p[ok]
    rim_ids = add(rim_p, rim_c)

    # Segment candidates: (node u, node v, point u, point v); validated together below.
    seg_u, seg_v, seg_a, seg_b = [], [], [], []

    # Tangents from the start and from each rim crossing (rim nodes end the path).
    sources = np.concatenate([s[None], rim_p])
    source_ids = np.concatenate([[0], rim_ids]).astype(int)
    src_i, tan_c, tan_p = _tangent_points(sources, centres, r)
    ok = outside_all(tan_p)
    src_i, tan_c, tan_p = src_i[ok], tan_c[ok], tan_p[ok]
    tan_ids = add(tan_p, tan_c)
    seg_u.append(source_ids[src_i])
    seg_v.append(tan_ids)
    seg_a.append(sources[src_i])
    seg_b.append(tan_p)
    # Start straight to a rim crossing.
    seg_u.append(np.zeros(len(rim_ids), int))
    seg_v.append(rim_ids)
    seg_a.append(np.repeat(s[None], len(rim_ids), axis=0))
    seg_b.append(rim_p)

    # Bitangents between obstacle circles.
    bi_a, bi_b, bp_a, bp_b = _bitangents(centres, r)
    ok = outside_all(bp_a) & outside_all(bp_b)
    bi_a, bi_b, bp_a, bp_b = bi_a[ok], bi_b[ok], bp_a[ok], bp_b[ok]
    ids_a = add(bp_a, bi_a)
    ids_b = add(bp_b, bi_b)
    seg_u.append(ids_a)
    seg_v.append(ids_b)
    seg_a.append(bp_a)
    seg_b.append(bp_b)

    # Tangent points of the tangents through the goal centre: leaving a circle there,
    # the path runs straight at the goal and stops on the rim.
    _, gt_c, gt_p = _tangent_points(g[None], centres, r)
    ok = outside_all(gt_p) & (np.linalg.norm(gt_p - g, axis=1) > rho)
    gt_c, gt_p = gt_c[ok], gt_p[ok]
    gt_ids = add(gt_p, gt_c)

    # Terminal edges: node -> rim point straight at the goal; rim nodes end at once.
    term_nodes = np.concatenate([[0], gt_ids]).astype(int)
    term_from = np.concatenate([s[None], gt_p])
    toward = g - term_from
    term_d = np.linalg.norm(toward, axis=1)
    term_to = term_from + toward * ((term_d - rho) / term_d)[:, None]
    ok = _segments_free(term_from, term_to, centres, r)
    term_nodes, term_to, term_w = term_nodes[ok], term_to[ok], (term_d - rho)[ok]

    nodes = _Nodes(np.concatenate(pos), np.concatenate(circ))
    seg_u = np.concatenate(seg_u)
    seg_v = np.concatenate(seg_v)
    seg_a = np.concatenate(seg_a)
    seg_b = np.concatenate(seg_b)
    ok = _segments_free(seg_a, seg_b, centres, r)
    seg_u, seg_v = seg_u[ok], seg_v[ok]
    seg_w = np.linalg.norm(seg_a[ok] - seg_b[ok], axis=1)
    return nodes, _Lines(seg_u, seg_v, seg_w, rim_ids, term_nodes, term_to, term_w)


def _arc_edges(nodes: _Nodes, centres: np.ndarray, r: float) -> _Arcs:
    """Arcs between neighbouring nodes on each circle, unless another circle's crossing
    point (a "barrier") lies between them."""
    all_pos, all_circ = nodes.pos, nodes.circ
    on = np.nonzero(all_circ >= 0)[0]
    ang = np.arctan2(
        all_pos[on, 1] - centres[all_circ[on], 1], all_pos[on, 0] - centres[all_circ[on], 0]
    )
    e_circ, e_ang, e_node = [all_circ[on]], [ang], [on]
    ci, cj = np.triu_indices(len(centres), 1)
    dc = np.linalg.norm(centres[cj] - centres[ci], axis=1) if len(ci) else np.zeros(0)
    cross = (dc < 2 * r) & (dc > 1e-12)
    for a_idx, b_idx in ((ci[cross], cj[cross]), (cj[cross], ci[cross])):
        if len(a_idx) == 0:
            continue
        u = centres[b_idx] - centres[a_idx]
        half = np.arccos(np.clip(np.linalg.norm(u, axis=1) / (2 * r), -1, 1))
        phi = np.arctan2(u[:, 1], u[:, 0])
        for sign in (1.0, -1.0):
            e_circ.append(a_idx)
            e_ang.append(phi + sign * half)
            e_node.append(np.full(len(a_idx), -1))
    e_circ = np.concatenate(e_circ)
    e_ang = np.mod(np.concatenate(e_ang), 2 * np.pi)
    e_node = np.concatenate(e_node)
    order = np.lexsort((e_ang, e_circ))
    e_circ, e_ang, e_node = e_circ[order], e_ang[order], e_node[order]
    idx = np.arange(len(e_circ))
    first = np.r_[True, e_circ[1:] != e_circ[:-1]] if len(e_circ) else np.zeros(0, bool)
    group_start = np.maximum.accumulate(np.where(first, idx, 0)) if len(idx) else idx
    last = np.r_[e_circ[1:] != e_circ[:-1], True] if len(e_circ) else np.zeros(0, bool)
    nxt = np.where(last, group_start, idx + 1)
    arc_ok = (e_node >= 0) & (e_node[nxt] >= 0) & (nxt != idx)
    arc_from, arc_to = e_node[arc_ok], e_node[nxt[arc_ok]]
    arc_sweep = np.mod(e_ang[nxt[arc_ok]] - e_ang[arc_ok], 2 * np.pi)
    arc_start = e_ang[arc_ok]
    arc_c = e_circ[arc_ok]
    arc_w = r * arc_sweep
    return _Arcs(arc_from, arc_to, arc_sweep, arc_start, arc_c, arc_w)


def _edge_table(nodes: _Nodes, lines: _Lines, arcs: _Arcs) -> _Edges:
    """Segments, arcs, then terminal edges to node `target`; the shortest of parallel
    edges kept."""
    seg_u, seg_v, seg_w = lines.seg_u, lines.seg_v, lines.seg_w
    arc_from, arc_to, arc_w = arcs.frm, arcs.to, arcs.w
    term_nodes, term_w = lines.term_nodes, lines.term_w
    target = nodes.count
    eu = np.concatenate([seg_u, arc_from, term_nodes])
    ev = np.concatenate([seg_v, arc_to, np.full(len(term_nodes), target)])
    ew = np.concatenate([seg_w, arc_w, term_w])
    kind = np.concatenate(
        [np.zeros(len(seg_u), int), np.ones(len(arc_from), int), np.full(len(term_nodes), 2)]
    )
    extra = np.concatenate(
        [np.full(len(seg_u), -1), np.arange(len(arc_from)), np.arange(len(term_nodes))]
    )
    rim_term = lines.rim_ids
    eu = np.concatenate([eu, rim_term])
    ev = np.concatenate([ev, np.full(len(rim_term), target)])
    ew = np.concatenate([ew, np.zeros(len(rim_term))])
    kind = np.concatenate([kind, np.full(len(rim_term), 3)])
    extra = np.concatenate([extra, np.full(len(rim_term), -1)])

    lo, hi = np.minimum(eu, ev), np.maximum(eu, ev)
    order = np.lexsort((ew, hi, lo))  # keep the shortest of parallel edges
    lo, hi, ew, kind, extra, eu = lo[order], hi[order], ew[order], kind[order], extra[order], eu[
        order
    ]
    keep = np.r_[True, (lo[1:] != lo[:-1]) | (hi[1:] != hi[:-1])] if len(lo) else lo.astype(bool)
    lo, hi, ew, kind, extra, eu = lo[keep], hi[keep], ew[keep], kind[keep], extra[keep], eu[keep]
    return _Edges(lo, hi, ew, kind, extra, target, target + 1)


def _shortest_chain(edges: _Edges) -> list[int] | None:
    """The node chain of the shortest path from the start to the target (None: no path)."""
    lo, hi, ew, n_total, target = edges.lo, edges.hi, edges.w, edges.n_total, edges.target
    # (lo, hi) is sorted and unique, so the CSR arrays follow directly.
    indptr = np.searchsorted(lo, np.arange(n_total + 1)).astype(np.int32)
    graph = csr_matrix((ew + _TINY, hi.astype(np.int32), indptr), shape=(n_total, n_total))
    dist, pred = dijkstra(graph, directed=False, indices=0, return_predecessors=True)
    if not np.isfinite(dist[target]):
        return None

    chain = [target]
    while chain[-1] != 0:
        chain.append(int(pred[chain[-1]]))
    chain.reverse()
    return chain


def _waypoints(chain: list[int], s: np.ndarray, nodes: _Nodes, lines: _Lines, arcs: _Arcs,
               edges: _Edges, centres: np.ndarray, r: float) -> tuple[float, np.ndarray]:
    """(length, waypoints) along the chain's edges, arcs walked in ARC_STEP steps."""
    lo, hi, ew, kind, extra, n_total = (edges.lo, edges.hi, edges.w, edges.kind, edges.extra,
                                        edges.n_total)
    all_pos, term_to = nodes.pos, lines.term_to
    arc_sweep, arc_start, arc_c, arc_from = arcs.sweep, arcs.start, arcs.circle, arcs.frm
    keys = lo * n_total + hi
    points = [s]
    length = 0.0
    for u, v in zip(chain[:-1], chain[1:], strict=True):
        e = int(np.searchsorted(keys, min(u, v) * n_total + max(u, v)))
        length += float(ew[e])
        if kind[e] == 0:
            points.append(all_pos[v])
        elif kind[e] == 1:
            k = int(extra[e])
            n_pts = max(1, math.ceil(arc_sweep[k] / ARC_STEP))
            angles = arc_start[k] + arc_sweep[k] * np.linspace(0.0, 1.0, n_pts + 1)
            ring = centres[arc_c[k]] + r * np.stack([np.cos(angles), np.sin(angles)], axis=1)
            if arc_from[k] != u:  # stored counter-clockwise from arc_from; walk it backwards
                ring = ring[::-1]
            points.extend(ring[1:])
        elif kind[e] == 2:
            points.append(term_to[int(extra[e])])
        # kind 3: a rim node is already the last point.
    wp = np.asarray(points, dtype=np.float64)
    wp = wp[np.r_[True, np.any(np.abs(np.diff(wp, axis=0)) > 1e-12, axis=1)]]
    wp.setflags(write=False)
    return length, wp


def plan_state(state: Any, params: Any) -> Plan:
    """`plan` for the layout of one environment state (its current agent position)."""
    return plan(state.agent_pos, state.goal_pos, state.obstacle_pos, params)


def _host_params(params: Any) -> core.EnvParams:
    """A hashable EnvParams with plain-Python fields (safe as a jit static argument)."""
    return core.EnvParams.from_dict(params.to_dict())


_reset_jit = jax.jit(core.reset_to_seed, static_argnums=1)
_layouts_jit = jax.jit(
    jax.vmap(lambda seed, params: core.layout_from_seed(seed, params), in_axes=(0, None)),
    static_argnums=1,
)


def layout_arrays(layout_seed: int, params: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(start (2,), goal (2,), obstacles (n, 2)) as float64 NumPy for a layout seed."""
    _check_seed(layout_seed)
    _, state = _reset_jit(np.int32(layout_seed), _host_params(params))
    return (
        np.asarray(state.agent_pos, np.float64),
        np.asarray(state.goal_pos, np.float64),
        np.asarray(state.obstacle_pos, np.float64),
    )


def layout_arrays_batch(
    layout_seeds: Any, params: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched `layout_arrays`: (starts (B, 2), goals (B, 2), obstacles (B, n, 2))."""
    seeds = np.asarray(layout_seeds)
    if seeds.ndim != 1:
        raise ValueError(f"layout_arrays_batch: layout_seeds must be 1-D, got shape {seeds.shape}")
    if not np.issubdtype(seeds.dtype, np.integer):
        raise ValueError(f"layout_arrays_batch: layout_seeds must be integers, got {seeds.dtype}")
    if len(seeds) and (seeds.min() < -(2**31) or seeds.max() > core.MAX_LAYOUT_SEED):
        raise ValueError(f"layout seeds must be int32 in [-2**31, {core.MAX_LAYOUT_SEED}]")
    n = len(seeds)
    padded = np.zeros(max(8, 1 << max(n - 1, 0).bit_length()), np.int32)  # few compiles
    padded[:n] = seeds
    state = _layouts_jit(padded, _host_params(params))
    return (
        np.asarray(state.agent_pos, np.float64)[:n],
        np.asarray(state.goal_pos, np.float64)[:n],
        np.asarray(state.obstacle_pos, np.float64)[:n],
    )


def _check_seed(layout_seed: Any) -> None:
    seed = int(layout_seed)
    # Negative int32 seeds are the evaluation layouts (mixreplay.study.evaluate).
    if seed != layout_seed or not -(2**31) <= seed <= core.MAX_LAYOUT_SEED:
        raise ValueError(
            f"layout seed must be an int32 in [-2**31, {core.MAX_LAYOUT_SEED}], got {layout_seed!r}"
        )


_CACHE: OrderedDict[tuple[int, tuple], Plan] = OrderedDict()
_CACHE_SIZE = 16384  # plans kept (about 1 kB each)


def _cache_put(key: tuple[int, tuple], value: Plan) -> None:
    _CACHE[key] = value
    _CACHE.move_to_end(key)
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)


def plan_seed(layout_seed: int, params: Any) -> Plan:
    """`plan` for the start layout of `layout_seed` (cached per seed and parameters)."""
    _check_seed(layout_seed)
    key = (int(layout_seed), tuple(sorted(params.to_dict().items())))
    hit = _CACHE.get(key)
    if hit is None:
        hit = plan(*layout_arrays(key[0], params), params)
        _cache_put(key, hit)
    return hit


def plan_seed_layout(
    layout_seed: int, start: Any, goal: Any, obstacles: Any, params: Any
) -> Plan:
    """`plan_seed` when the caller already holds the layout's arrays (shares the cache)."""
    _check_seed(layout_seed)
    key = (int(layout_seed), tuple(sorted(params.to_dict().items())))
    hit = _CACHE.get(key)
    if hit is None:
        hit = plan(start, goal, obstacles, params)
        _cache_put(key, hit)
    return hit


def plan_seeds(layout_seeds: Any, params: Any) -> list[Plan]:
    """`plan_seed` for many seeds, generating the missing layouts in one batched call."""
    seeds = [int(x) for x in np.asarray(layout_seeds).reshape(-1)]
    items = tuple(sorted(params.to_dict().items()))
    found = {sd: _CACHE[(sd, items)] for sd in seeds if (sd, items) in _CACHE}
    missing = sorted(set(seeds) - set(found))
    if missing:
        starts, goals, obstacles = layout_arrays_batch(np.asarray(missing), params)
        for sd, st, gl, ob in zip(missing, starts, goals, obstacles, strict=True):
            found[sd] = plan(st, gl, ob, params)
            _cache_put((sd, items), found[sd])
    return [found[sd] for sd in seeds]
