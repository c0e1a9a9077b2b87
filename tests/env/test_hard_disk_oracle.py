"""The path oracle on hand-built layouts, against a grid, and its step bound."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from mixreplay.env import core, hard_disk_oracle

P = core.EnvParams()
R = P.obstacle_radius + P.agent_radius  # 0.25
RHO = P.success_radius  # 0.1
NONE = np.zeros((0, 2))


def polyline_length(wp):
    return float(np.sum(np.linalg.norm(np.diff(wp, axis=0), axis=1)))


def assert_valid_path(plan, start, goal, obstacles):
    wp = plan.waypoints
    np.testing.assert_allclose(wp[0], start)
    assert np.linalg.norm(wp[-1] - goal) == pytest.approx(RHO, abs=1e-9)
    if len(obstacles):
        # chords of arcs sampled every 10 degrees cut in by R (1 - cos 5deg) < 1e-3
        free = hard_disk_oracle._segments_free(wp[:-1], wp[1:], np.asarray(obstacles), R - 1e-3)
        assert free.all()
    assert polyline_length(wp) <= plan.length + 1e-9
    assert polyline_length(wp) >= plan.length * 0.998


def test_empty_world_is_a_straight_line():
    plan = hard_disk_oracle.plan([-0.7, 0.2], [0.5, -0.3], NONE, P)
    assert plan.solvable
    assert plan.length == pytest.approx(math.hypot(1.2, 0.5) - RHO, abs=1e-12)
    assert plan.waypoints.shape == (2, 2)
    assert_valid_path(plan, [-0.7, 0.2], [0.5, -0.3], NONE)


def test_detour_around_one_obstacle_is_tangent_arc_tangent():
    start, goal = np.array([-1.0, 0.0]), np.array([0.6, 0.0])
    obstacles = np.array([[0.0, 0.0]])
    plan = hard_disk_oracle.plan(start, goal, obstacles, P)
    d_s, d_g = 1.0, 0.6
    # tangent from the start, arc around the inflated circle, then the tangent line
    # through the goal centre, stopped at the success disk's rim.
    arc = math.pi - math.acos(R / d_s) - math.acos(R / d_g)
    want = math.sqrt(d_s**2 - R**2) + R * arc + math.sqrt(d_g**2 - R**2) - RHO
    assert plan.solvable
    assert plan.length == pytest.approx(want, abs=1e-9)
    assert_valid_path(plan, start, goal, obstacles)
    top = np.max(np.abs(plan.waypoints[:, 1]))  # the arc's waypoints lie on the circle
    assert R * math.cos(hard_disk_oracle.ARC_STEP / 2) - 1e-9 <= top <= R + 1e-9


def test_gap_between_two_obstacles_is_used_when_wide_enough():
    start, goal = np.array([-1.0, 0.0]), np.array([1.0, 0.0])
    wide = np.array([[0.0, 0.26], [0.0, -0.26]])  # gap 0.02 between inflated circles
    closed = np.array([[0.0, 0.24], [0.0, -0.24]])  # overlapping: no gap
    assert hard_disk_oracle.plan(start, goal, wide, P).length == pytest.approx(2.0 - RHO, abs=1e-9)
    detour = hard_disk_oracle.plan(start, goal, closed, P)
    assert detour.solvable and detour.length > 2.0 - RHO + 0.05
    assert_valid_path(detour, start, goal, closed)


def ring(radius, n=9, centre=(0.0, 0.0)):
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.asarray(centre) + radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)


def test_goal_walled_in_by_a_ring_is_unsolvable():
    plan = hard_disk_oracle.plan([1.0, 0.9], [0.0, 0.0], ring(0.4), P)
    assert not plan.solvable
    assert plan.length == math.inf and plan.min_steps == -1 and plan.waypoints.shape == (0, 2)


def test_start_inside_the_ring_reaches_the_goal_inside_it():
    plan = hard_disk_oracle.plan([0.05, 0.0], [-0.03, 0.04], ring(0.4), P)
    assert plan.solvable and plan.length == 0.0 and plan.min_steps == 1


def test_goal_under_an_obstacle_with_part_of_the_success_disk_free_is_solvable():
    # goal 0.2 from the obstacle centre: inside the inflated circle (0.25), but the
    # success disk reaches out to 0.3, so the point (0.3, 0) is reachable.
    plan = hard_disk_oracle.plan([1.0, 0.0], [0.2, 0.0], np.array([[0.0, 0.0]]), P)
    assert plan.solvable
    assert plan.length == pytest.approx(0.7, abs=1e-9)
    np.testing.assert_allclose(plan.waypoints[-1], [0.3, 0.0], atol=1e-9)


def test_buried_goal_reached_where_the_rim_leaves_the_obstacle():
    """The goal is inside the inflated circle; the free part of the success disk is
    entered where its rim crosses that circle, reached straight when visible and by
    tangent plus arc from behind."""
    obstacles = np.array([[0.0, 0.0]])
    goal = np.array([0.2, 0.0])
    a = (RHO**2 - R**2 + 0.2**2) / (2 * 0.2)  # crossing: signed distance from goal to -x
    cross = np.array([0.2 - a, math.sqrt(RHO**2 - a**2)])  # (0.23125, 0.0950)
    assert np.linalg.norm(cross) == pytest.approx(R)

    seen = hard_disk_oracle.plan([0.0, 1.0], goal, obstacles, P)  # the crossing is in view
    assert seen.solvable
    assert seen.length == pytest.approx(np.linalg.norm(cross - [0.0, 1.0]), abs=1e-9)
    np.testing.assert_allclose(seen.waypoints[-1], cross, atol=1e-9)

    behind = hard_disk_oracle.plan([-1.0, 0.0], goal, obstacles, P)
    tangent_angle = math.pi - math.acos(R / 1.0)  # where the start's tangent touches
    arc = tangent_angle - math.atan2(cross[1], cross[0])
    assert behind.length == pytest.approx(math.sqrt(1 - R**2) + R * arc, abs=1e-9)
    end = behind.waypoints[-1]
    np.testing.assert_allclose([end[0], abs(end[1])], cross, atol=1e-9)
    assert_valid_path(behind, [-1.0, 0.0], goal, obstacles)


def test_goal_fully_buried_is_unsolvable():
    plan = hard_disk_oracle.plan([1.0, 0.0], [0.02, 0.0], np.array([[0.0, 0.0]]), P)
    assert not plan.solvable


def test_start_in_contact_is_unsolvable():
    assert not hard_disk_oracle.plan([0.1, 0.0], [1.0, 0.0], np.array([[0.0, 0.0]]), P).solvable


def test_min_steps_is_a_bound_tight_for_a_diagonal_run():
    """Full diagonal thrust from rest along a straight diagonal: the first step where
    the core reports success is min_steps (or one more, at a tie)."""
    step = jax.jit(core.step, static_argnums=3)
    for dist in (0.3, 0.9, 2.0):
        start = np.array([-1.0, -1.0])
        goal = start + dist / math.sqrt(2)
        plan = hard_disk_oracle.plan(start, goal, NONE, P)
        s = core.EnvState(
            agent_pos=jnp.asarray(start, jnp.float32), agent_vel=jnp.zeros(2),
            goal_pos=jnp.asarray(goal, jnp.float32), obstacle_pos=jnp.full((9, 2), 50.0),
            time=jnp.int32(0), layout_seed=jnp.int32(0),
        )
        p = core.EnvParams(max_steps=100)
        n, term = 0, False
        while not term and n < 100:
            _, s, _, term, _, _ = step(jax.random.PRNGKey(0), s, jnp.array([0, 0, 1, 0, 1.0]), p)
            n, term = n + 1, bool(term)
        assert term
        assert plan.min_steps <= n <= plan.min_steps + 1, (dist, plan.min_steps, n)
        # on one axis the thrust is smaller by sqrt(2): never faster than the bound
        assert hard_disk_oracle.min_steps_for_length(dist - RHO, P) <= n


def test_min_steps_for_length_recurrence():
    assert hard_disk_oracle.min_steps_for_length(0.0, P) == 1
    one = 5 * math.sqrt(2) * 0.1 * 0.1  # distance after one step from rest
    assert hard_disk_oracle.min_steps_for_length(one * 0.999, P) == 1
    assert hard_disk_oracle.min_steps_for_length(one * 1.001, P) == 2
    assert hard_disk_oracle.min_steps_for_length(math.inf, P) == -1
    with pytest.raises(ValueError, match="length"):
        hard_disk_oracle.min_steps_for_length(-1.0, P)


GRID_H = 0.02
OFFSETS = [(1, 0), (0, 1), (1, 1), (1, -1), (2, 1), (1, 2), (2, -1), (1, -2)]


def grid_length(start, goal, obstacles, margin, target):
    """16-neighbour grid shortest path; free cells keep `margin` off the circles."""
    xs = np.arange(-1.6, 1.6 + 1e-9, GRID_H)
    n = len(xs)
    gx, gy = np.meshgrid(xs, xs, indexing="ij")
    pts = np.stack([gx.ravel(), gy.ravel()], 1)
    free = np.all(np.sum((pts[:, None] - obstacles[None]) ** 2, -1) >= (R + margin) ** 2, 1)
    idx = np.arange(n * n).reshape(n, n)
    rows, cols, w = [], [], []
    for dx, dy in OFFSETS:
        ii = np.arange(max(0, -dx), n - max(0, dx))
        jj = np.arange(max(0, -dy), n - max(0, dy))
        a, b = idx[np.ix_(ii, jj)].ravel(), idx[np.ix_(ii + dx, jj + dy)].ravel()
        ok = free[a] & free[b]
        rows.append(a[ok])
        cols.append(b[ok])
        w.append(np.full(ok.sum(), GRID_H * math.hypot(dx, dy)))
    g = coo_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))),
                   shape=(n * n, n * n)).tocsr()
    d0 = np.linalg.norm(pts - start, axis=1)
    src = np.argmin(np.where(free, d0, np.inf))
    dist = dijkstra(g, directed=False, indices=src)
    tgt = free & (np.linalg.norm(pts - goal, axis=1) <= target)
    return (dist[tgt].min() if tgt.any() else np.inf), d0[src]


def test_exact_length_and_solvability_agree_with_grids():
    """Against a grid that keeps GRID_H clear (a feasible path: an upper bound) and one
    that may cut GRID_H into the circles (a relaxation: a lower bound up to the 16-
    neighbour grid's 1.3% direction error)."""
    starts, goals, obstacles = hard_disk_oracle.layout_arrays_batch(np.arange(100, 106), P)
    checked = 0
    for s, g, ob in zip(starts, goals, obstacles, strict=True):
        plan = hard_disk_oracle.plan(s, g, ob, P)
        upper, snap_u = grid_length(s, g, ob, GRID_H, RHO)
        lower, snap_l = grid_length(s, g, ob, -GRID_H, RHO + GRID_H)
        if np.isfinite(upper):
            assert plan.solvable
            assert plan.length <= upper + snap_u + 1e-9
        if not np.isfinite(lower):
            assert not plan.solvable
        if plan.solvable:
            assert np.isfinite(lower)
            assert plan.length >= (lower - snap_l - 2 * GRID_H) / 1.0135
            assert_valid_path(plan, s, g, ob)
            checked += 1
    assert checked >= 3


def test_random_layouts_give_valid_paths():
    starts, goals, obstacles = hard_disk_oracle.layout_arrays_batch(np.arange(300), P)
    n_solvable = 0
    for s, g, ob in zip(starts, goals, obstacles, strict=True):
        plan = hard_disk_oracle.plan(s, g, ob, P)
        if plan.solvable:
            n_solvable += 1
            assert plan.length >= max(np.linalg.norm(g - s) - RHO, 0.0) - 1e-9
            if plan.length > 0:
                assert_valid_path(plan, s, g, ob)
            assert plan.min_steps == hard_disk_oracle.min_steps_for_length(plan.length, P)
    # Pinned to what the deterministic layouts and oracle give (a change of either shows):
    # most layouts have a path, some do not.
    assert n_solvable == 259


def test_plan_seed_is_cached_and_matches_layout_and_state():
    a = hard_disk_oracle.plan_seed(12345, P)
    assert hard_disk_oracle.plan_seed(12345, P) is a
    (b,) = hard_disk_oracle.plan_seeds([12345], P)
    assert b is a
    _, state = core.reset_to_seed(12345, P)
    c = hard_disk_oracle.plan_state(state, P)
    assert c.solvable == a.solvable and c.length == pytest.approx(a.length, abs=1e-9)
    start, goal, obstacles = hard_disk_oracle.layout_arrays(12345, P)
    np.testing.assert_allclose(start, np.asarray(state.agent_pos))
    assert obstacles.shape == (9, 2)
    plans = hard_disk_oracle.plan_seeds(np.array([1, 2, 1]), P)
    assert plans[0] is plans[2] and plans[0] is hard_disk_oracle.plan_seed(1, P)
    with pytest.raises(ValueError, match="layout seed"):
        hard_disk_oracle.plan_seed(2**31, P)
    with pytest.raises(ValueError, match="layout seed"):
        hard_disk_oracle.plan_seed(1.5, P)
    with pytest.raises(AttributeError):
        a.length = 0.0  # frozen
    assert not a.waypoints.flags.writeable
