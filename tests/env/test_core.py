"""Physics of the pure-JAX core against hand computations (docs/specification.md §2)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mixreplay.env import core

P = core.EnvParams()
FAR = jnp.full((9, 2), 50.0)  # obstacles out of reach: no contact force at all
KEY = jax.random.PRNGKey(0)
step = jax.jit(core.step, static_argnums=3)
batch_reset = jax.jit(jax.vmap(core.reset, in_axes=(0, None)), static_argnums=1)


def make_state(pos, vel=(0.0, 0.0), goal=(5.0, 5.0), obstacles=FAR, time=0):
    return core.EnvState(
        agent_pos=jnp.asarray(pos, jnp.float32),
        agent_vel=jnp.asarray(vel, jnp.float32),
        goal_pos=jnp.asarray(goal, jnp.float32),
        obstacle_pos=jnp.asarray(obstacles, jnp.float32),
        time=jnp.int32(time),
        layout_seed=jnp.int32(0),
    )


def hand_contact(agent, obstacle, p=P):
    dx, dy = agent[0] - obstacle[0], agent[1] - obstacle[1]
    d = math.hypot(dx, dy)
    k = p.contact_margin
    pen = k * math.log1p(math.exp(-(d - (p.agent_radius + p.obstacle_radius)) / k))
    return np.array([p.contact_force * dx / d * pen, p.contact_force * dy / d * pen])


def test_defaults_are_the_spec_table():
    radii = (P.num_obstacles, P.agent_radius, P.goal_radius, P.obstacle_radius)
    assert radii == (9, 0.05, 0.05, 0.2)
    forces = (P.agent_mass, P.sensitivity, P.contact_force, P.contact_margin)
    assert forces == (1.0, 5.0, 100.0, 0.001)
    assert (P.dt, P.damping, P.max_steps, P.success_radius) == (0.1, 0.25, 25, 0.1)
    assert P.obs_dim == 22


def test_contact_force_matches_hand_computation():
    agent = (0.1, -0.05)
    obstacles = np.array([[0.3, 0.05], [-0.1, -0.2], [0.1, 0.3]] + [[50.0, 50.0]] * 6)
    got = np.asarray(core.contact_forces(jnp.asarray(agent), jnp.asarray(obstacles), P))
    want = sum(hand_contact(agent, o) for o in obstacles[:3])
    # first obstacle penetrates (d = 0.2236 < 0.25): a force of about 2.6 units
    assert np.linalg.norm(hand_contact(agent, obstacles[0])) > 2.0
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6)


def test_contact_force_enters_the_velocity_update():
    obstacles = np.array([[0.2, 0.0]] + [[50.0, 50.0]] * 8)
    s = make_state((0.0, 0.0), obstacles=obstacles)
    _, s1, *_ = step(KEY, s, jnp.array([1.0, 0, 0, 0, 0]), P)
    f = hand_contact((0.0, 0.0), (0.2, 0.0))  # pushes -x
    np.testing.assert_allclose(np.asarray(s1.agent_vel), f * P.dt, rtol=1e-4, atol=1e-7)


def test_two_step_order_damping_then_force_then_position():
    s = make_state((0.0, 0.0), vel=(0.4, -0.2))
    _, s, *_ = step(KEY, s, jnp.array([0.0, 0, 1, 0, 0]), P)  # right
    # v = (0.4, -0.2) * 0.75 + (5, 0) * 0.1 = (0.8, -0.15); p = 0 + v * 0.1
    np.testing.assert_allclose(np.asarray(s.agent_vel), [0.8, -0.15], atol=1e-6)
    np.testing.assert_allclose(np.asarray(s.agent_pos), [0.08, -0.015], atol=1e-6)
    _, s, *_ = step(KEY, s, jnp.array([0.0, 0, 0, 0, 1]), P)  # up
    # v = (0.8, -0.15) * 0.75 + (0, 0.5) = (0.6, 0.3875); p = (0.14, 0.02375)
    np.testing.assert_allclose(np.asarray(s.agent_vel), [0.6, 0.3875], atol=1e-6)
    np.testing.assert_allclose(np.asarray(s.agent_pos), [0.14, 0.02375], atol=1e-6)
    assert int(s.time) == 2


@pytest.mark.parametrize(
    "action, direction",
    [([0, 1, 0, 0, 0], (-1, 0)), ([0, 0, 1, 0, 0], (1, 0)), ([0, 0, 0, 1, 0], (0, -1)),
     ([0, 0, 0, 0, 1], (0, 1)), ([1, 0, 0, 0, 0], (0, 0)), ([0, 1, 1, 0, 0], (0, 0))],
)
def test_action_directions(action, direction):
    _, s, *_ = step(KEY, make_state((0.0, 0.0)), jnp.asarray(action, jnp.float32), P)
    np.testing.assert_allclose(np.asarray(s.agent_vel), np.array(direction) * 0.5, atol=1e-7)


def test_actions_are_clipped_to_unit_interval():
    base = make_state((0.0, 0.0))
    _, a, *_ = step(KEY, base, jnp.array([0.0, 1, 0, 0, 1]), P)
    _, b, *_ = step(KEY, base, jnp.array([-3.0, 7, -2, -1, 1.5]), P)
    np.testing.assert_allclose(np.asarray(a.agent_vel), np.asarray(b.agent_vel))
    np.testing.assert_allclose(np.asarray(b.agent_vel), [-0.5, 0.5], atol=1e-7)


def test_steady_speed_is_two():
    s = make_state((0.0, 0.0))
    for _ in range(80):
        _, s, *_ = step(KEY, s, jnp.array([0.0, 0, 1, 0, 0]), P)
    assert float(s.agent_vel[0]) == pytest.approx(2.0, rel=1e-4)


def test_success_radius_terminates_and_reward_is_minus_distance():
    inside = make_state((0.095, 0.0), goal=(0.0, 0.0))
    _, _, r, term, trunc, info = step(KEY, inside, jnp.zeros(5), P)
    assert bool(term) and not bool(trunc) and bool(info["success"])
    assert float(r) == pytest.approx(-0.095, abs=1e-6)
    outside = make_state((0.105, 0.0), goal=(0.0, 0.0))
    _, _, r, term, _, _ = step(KEY, outside, jnp.zeros(5), P)
    assert not bool(term)
    assert float(r) == pytest.approx(-0.105, abs=1e-6)


def test_truncates_after_25_steps_with_reward_minus_distance():
    s = make_state((-0.5, -0.5), goal=(0.9, 0.7))
    rng = np.random.default_rng(0)
    for t in range(1, 26):
        _, s, r, term, trunc, info = step(KEY, s, jnp.asarray(rng.random(5), jnp.float32), P)
        dist = np.linalg.norm(np.asarray(s.agent_pos) - np.asarray(s.goal_pos))
        assert float(r) == pytest.approx(-dist, abs=1e-5)
        assert not bool(term)
        assert bool(trunc) == (t == 25), t
        assert int(info["steps"]) == t


def test_success_on_the_last_step_is_termination_not_truncation():
    s = make_state((0.095, 0.0), goal=(0.0, 0.0), time=24)
    _, _, _, term, trunc, _ = step(KEY, s, jnp.zeros(5), P)
    assert bool(term) and not bool(trunc)


def test_observation_layout_and_signs():
    obstacles = np.array([[1.0, 1.0], [-1.0, 0.0]] + [[0.5 * i, -0.25 * i] for i in range(7)])
    s = make_state((0.1, 0.2), vel=(0.3, -0.4), goal=(0.5, 0.5), obstacles=obstacles)
    obs = np.asarray(core.get_obs(s))
    assert obs.dtype == np.float32 and obs.shape == (22,)
    np.testing.assert_allclose(obs[0:2], [0.3, -0.4], atol=1e-7)
    np.testing.assert_allclose(obs[2:4], [0.4, 0.3], atol=1e-7)
    np.testing.assert_allclose(obs[4:6], [0.9, 0.8], atol=1e-7)
    np.testing.assert_allclose(obs[6:8], [-1.1, -0.2], atol=1e-7)
    np.testing.assert_allclose(obs[4:].reshape(9, 2), obstacles - [0.1, 0.2], atol=1e-6)


def test_coincident_centres_stay_finite():
    obstacles = np.array([[0.3, -0.2]] * 2 + [[50.0, 50.0]] * 7)
    s = make_state((0.3, -0.2), obstacles=obstacles)
    f = np.asarray(core.contact_forces(s.agent_pos, s.obstacle_pos, P))
    assert np.all(np.isfinite(f)) and f[0] > 0 and f[1] == 0
    for _ in range(3):
        obs, s, r, *_ = step(KEY, s, jnp.array([0.0, 1, 0, 1, 0]), P)
        assert np.all(np.isfinite(np.asarray(obs))) and np.isfinite(float(r))
    grad = jax.grad(lambda p: core.contact_forces(p, s.obstacle_pos, P).sum())(s.obstacle_pos[0])
    assert np.all(np.isfinite(np.asarray(grad)))


def test_layout_seed_determinism_and_difference():
    reset_to_seed = jax.jit(core.reset_to_seed, static_argnums=1)
    a = reset_to_seed(7, P)[1]
    b = reset_to_seed(7, P)[1]
    c = reset_to_seed(8, P)[1]
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert not np.allclose(np.asarray(a.obstacle_pos), np.asarray(c.obstacle_pos))
    assert not np.allclose(np.asarray(a.agent_pos), np.asarray(c.agent_pos))
    _, r = batch_reset(jax.random.split(jax.random.PRNGKey(1), 2), P)
    assert int(r.layout_seed[0]) != int(r.layout_seed[1])


def test_start_is_the_first_contact_free_draw():
    """The spawn equals a plain loop over draw(0), draw(1), ... (also beyond the
    candidates drawn at once, with a crowded world)."""
    crowded = core.EnvParams(num_obstacles=24, obstacle_radius=0.3)
    layouts = jax.jit(jax.vmap(lambda sd: core.layout_from_seed(sd, crowded)))
    seeds = np.arange(40)
    states = layouts(seeds)
    clearance = crowded.agent_radius + crowded.obstacle_radius
    tries = crowded.max_spawn_tries + 1

    @jax.jit
    def all_draws(sd):
        _, _, key_agent = jax.random.split(jax.random.PRNGKey(sd), 3)
        return jax.vmap(lambda i: jax.random.uniform(
            jax.random.fold_in(key_agent, i), (2,), minval=-1.0, maxval=1.0))(jnp.arange(tries))

    redraws = []
    for sd in seeds:
        obstacles = np.asarray(states.obstacle_pos[sd])
        draws = np.asarray(all_draws(int(sd)))
        free = ~np.any(np.linalg.norm(draws[:, None] - obstacles[None], axis=-1) <= clearance, 1)
        i = int(np.argmax(free))
        assert free[i]
        redraws.append(i)
        np.testing.assert_array_equal(draws[i], np.asarray(states.agent_pos[sd]))
    assert max(redraws) >= core.SPAWN_CANDIDATES  # the fallback loop was exercised


def test_vmapped_step_equals_single_steps():
    keys = jax.random.split(jax.random.PRNGKey(3), 6)
    _, states = batch_reset(keys, P)
    actions = jax.random.uniform(jax.random.PRNGKey(4), (6, 5))
    batched = jax.jit(jax.vmap(core.step, in_axes=(0, 0, 0, None)), static_argnums=3)(
        keys, states, actions, P
    )
    for i in range(6):
        single = step(keys[i], jax.tree.map(lambda x, i=i: x[i], states), actions[i], P)
        for x, y in zip(jax.tree.leaves(batched), jax.tree.leaves(single), strict=True):
            np.testing.assert_allclose(np.asarray(x)[i], np.asarray(y), rtol=1e-6, atol=1e-6)


def test_step_auto_reset_batch_equals_vmapped_step_auto_reset():
    p = P
    n = 64  # reset rounds of 2: none, one, several, all
    vm = jax.jit(jax.vmap(lambda k, s, a: core.step_auto_reset(k, s, a, p)))
    bt = jax.jit(lambda k, s, a: core.step_auto_reset_batch(k, s, a, p))
    _, state = batch_reset(jax.random.split(jax.random.PRNGKey(5), n), p)
    key = jax.random.PRNGKey(6)
    for t, n_end in enumerate([0, 1, 2, 5, 8, 20, 64, 0]):
        # n_end environments at their last step: they all truncate (or succeed) now
        last = p.max_steps - 1
        state = state.replace(time=jnp.where(jnp.arange(n) < n_end, last, 0).astype(jnp.int32))
        key, k_act, k_env = jax.random.split(key, 3)
        action = jax.random.uniform(k_act, (n, 5))
        keys = jax.random.split(k_env, n)
        want = vm(keys, state, action)
        got = bt(keys, state, action)
        for x, y in zip(jax.tree.leaves(want), jax.tree.leaves(got), strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=f"round {t}")
        done = np.asarray(want[3] | want[4])
        assert done.sum() >= n_end
        assert np.all(np.asarray(want[1].time)[done] == 0)
        state = got[1]
