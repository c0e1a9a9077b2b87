"""The physics planner: certificates replay, bounds hold, no policy beats its coverage."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mixreplay.demos.demonstrators.path_follower import DemoSettings, play_layout_seeds
from mixreplay.demos.keyboard import layout_seeds
from mixreplay.env import core, hard_disk_oracle, physics_planner
from mixreplay.env.core import EnvParams

P = EnvParams()
N = 200


@pytest.fixture(scope="module")
def layouts():
    seeds = layout_seeds(0, 0, N)
    return seeds, physics_planner.layout_states(seeds, P), physics_planner.plan_physics(seeds, P)


def test_every_solution_is_a_certificate_core_step_replays(layouts):
    seeds, states, plan = layouts
    assert plan.solved.mean() > 0.95
    ok, steps = physics_planner.replay(states, plan.actions, P)
    np.testing.assert_array_equal(ok[plan.solved], True)
    np.testing.assert_array_equal(steps[plan.solved], plan.steps[plan.solved])
    assert np.all(plan.steps[~plan.solved] == -1)
    a = physics_planner.action_vectors(plan.actions)  # keyboard vectors, as demos/ presses them
    assert set(np.unique(a)) <= {0.0, 1.0}
    assert not (a[..., 1] * a[..., 2]).any() and not (a[..., 3] * a[..., 4]).any()
    np.testing.assert_array_equal(a[..., 0], a[..., 1:].sum(-1) == 0)


def test_bounds_never_exceed_found_steps(layouts):
    _, _, plan = layouts
    s = plan.solved
    assert np.all(plan.lower_bound[s] <= plan.steps[s])
    assert np.all(plan.free_flight_bound[s] <= plan.steps[s])
    assert np.all(plan.lower_bound <= plan.free_flight_bound)  # it assumes strictly less
    assert np.all(plan.lower_bound >= 1)


@jax.jit
def _push_into_nearest(states):
    """Press toward the nearest obstacle centre every step: the deepest contacts."""
    dirs = jnp.asarray(physics_planner.KEY_PRESSES[1:], jnp.float32)
    acts = jnp.asarray(physics_planner.ACTIONS[1:])
    key = jax.random.PRNGKey(0)

    def one(s):
        def body(st, _):
            near = st.obstacle_pos[jnp.argmin(jnp.linalg.norm(st.obstacle_pos - st.agent_pos,
                                                              axis=-1))]
            _, st2, _, _, _, _ = core.step(key, st, acts[jnp.argmax(dirs @ (near - st.agent_pos))],
                                           P)
            return st2, st2.agent_pos

        _, pos = jax.lax.scan(body, s, None, length=P.max_steps)
        return pos

    return jax.vmap(one)(states)


def test_reach_bound_holds_under_deep_contacts_and_random_keys(layouts):
    _, states, _ = layouts
    reach = np.asarray(jax.vmap(lambda s: physics_planner.reach_bound(s, P, P.max_steps))(states))
    start = np.asarray(states.agent_pos)[:, None]
    pos = np.asarray(_push_into_nearest(states))
    moved = np.linalg.norm(pos - start, axis=-1)
    assert np.all(moved <= reach + 1e-5)
    # contacts really were deep (the bound is tested where contact forces are large)
    depth = P.agent_radius + P.obstacle_radius - np.min(np.linalg.norm(
        pos[:, :, None] - np.asarray(states.obstacle_pos)[:, None], axis=-1), axis=-1)
    assert depth.max() > 0.05
    rng = np.random.default_rng(0)
    ids = rng.integers(0, 9, size=(N, P.max_steps))
    acts = jnp.asarray(physics_planner.ACTIONS)[ids]

    def roll(s, a):
        def body(st, act):
            _, st2, _, _, _, _ = core.step(jax.random.PRNGKey(0), st, act, P)
            return st2, st2.agent_pos
        return jax.lax.scan(body, s, a)[1]

    pos = np.asarray(jax.jit(jax.vmap(roll))(states, acts))
    assert np.all(np.linalg.norm(pos - start, axis=-1) <= reach + 1e-5)


def test_solves_every_layout_another_policy_solved(layouts):
    seeds, states, plan = layouts
    push_ok, push_steps = physics_planner.straight_push(states, P)
    assert push_ok.mean() > 0.8
    assert np.all(plan.solved[push_ok])
    assert np.all(plan.steps[push_ok] <= push_steps[push_ok])  # its lineage is kept
    for demo in (DemoSettings(), DemoSettings(reaction_delay=0, slip=0.0)):
        eps = play_layout_seeds(seeds, demo, P)
        ok = np.array([e.info["success"] for e in eps])
        assert ok.mean() > 0.8
        assert np.all(plan.solved[ok])
    hard = np.array([p.solvable for p in hard_disk_oracle.plan_seeds(seeds, P)])
    assert np.all(plan.solved[hard])
    assert plan.solved.sum() > hard.sum()  # soft contact: more layouts solvable


def test_plans_from_a_moving_state_mid_episode(layouts):
    seeds, states, plan = layouts
    sub = jax.tree.map(lambda x: x[:8], states)
    a = jnp.asarray(physics_planner.ACTIONS)[jnp.asarray(plan.actions[:8, :2])]
    key = jax.random.PRNGKey(0)
    for t in range(2):
        sub = jax.vmap(lambda s, act: core.step(key, s, act, P)[1])(sub, a[:, t])
    assert np.all(np.asarray(sub.time) == 2) and np.any(np.asarray(sub.agent_vel) != 0)
    again = physics_planner.plan_physics(sub, P)
    keep = plan.solved[:8] & (plan.steps[:8] > 2)
    assert np.all(again.solved[keep])
    assert np.all(again.steps[keep] <= P.max_steps - 2)
    ok, steps = physics_planner.replay(sub, again.actions, P)
    np.testing.assert_array_equal(ok[again.solved], True)
    np.testing.assert_array_equal(steps[again.solved], again.steps[again.solved])


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="layouts"):
        physics_planner.plan_physics(np.array([[1, 2]]), P)
    with pytest.raises(ValueError, match="layouts"):
        physics_planner.plan_physics(np.array([0.5]), P)
    with pytest.raises(ValueError, match="beam"):
        physics_planner.plan_physics(np.array([1]), P, physics_planner.PlannerSettings(beam=0))
    empty = physics_planner.plan_physics(np.zeros(0, np.int32), P)
    assert empty.solved.shape == (0,) and empty.actions.shape == (0, P.max_steps)
