"""Gymnasium shells: spaces, seeding, check_env, the host step's twin, rendering."""

import warnings

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mixreplay  # noqa: F401  (registers the environment)
from mixreplay.env import core, gym_env, hard_disk_oracle, render

ENV_ID = "mixreplay/ObstacleNav-v0"
P = core.EnvParams()
jax_step = jax.jit(core.step, static_argnums=3)


def test_make_gives_the_spec_spaces():
    env = gym.make(ENV_ID)
    assert env.observation_space.shape == (22,) and env.observation_space.dtype == np.float32
    assert env.action_space == gym.spaces.Box(0.0, 1.0, (5,), np.float32)
    assert env.spec.max_episode_steps is None  # truncation is the env's own
    env.close()


def test_check_env_passes_with_no_warning():
    env = gym.make(ENV_ID, render_mode="rgb_array").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env)
    env.close()


def test_reset_seed_is_reproducible_and_seeds_differ():
    env = gym.make(ENV_ID)
    obs_a, info_a = env.reset(seed=3)
    obs_b, info_b = env.reset(seed=3)
    obs_c, info_c = env.reset(seed=4)
    np.testing.assert_array_equal(obs_a, obs_b)
    assert info_a["layout_seed"] == info_b["layout_seed"] != info_c["layout_seed"]
    assert not np.allclose(obs_a, obs_c)
    assert set(info_a) >= {"success", "layout_seed", "solvable", "shortest_path_length",
                           "min_steps", "steps"}
    rng = np.random.default_rng(0)
    actions = rng.random((10, 5), dtype=np.float32)
    runs = []
    for _ in range(2):
        env.reset(seed=11)
        runs.append([env.step(a)[0] for a in actions])
    np.testing.assert_array_equal(np.array(runs[0]), np.array(runs[1]))
    env.close()


def test_layout_matches_the_core_and_the_oracle():
    env = gym.make(ENV_ID)
    obs, info = env.reset(options={"layout_seed": 777})
    _, state = core.reset_to_seed(777, P)
    np.testing.assert_allclose(obs, np.asarray(core.get_obs(state)), atol=1e-6)
    plan = hard_disk_oracle.plan_seed(777, P)
    u = env.unwrapped
    assert u.plan is plan  # the shell shares the oracle's per-seed cache
    assert u.layout_seed == 777 == info["layout_seed"]
    assert u.plan.solvable == plan.solvable == info["solvable"]
    assert info["shortest_path_length"] == pytest.approx(plan.length)
    assert info["min_steps"] == plan.min_steps
    assert isinstance(u.state, core.EnvState)
    np.testing.assert_allclose(u.state.agent_pos, np.asarray(state.agent_pos), atol=1e-7)
    with pytest.raises(ValueError, match="layout_seed"):
        env.reset(options={"layout_seed": 2**31})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"layuot_seed": 1})
    env.close()


def _rollouts(dtype, resync):
    """Host-step episodes beside core.step; yields (host, jax) per step.

    Actions head for the nearest obstacle with noise, so contact forces act. With
    `resync`, each JAX step starts from the host state (one-step agreement)."""
    env = gym_env.ObstacleNavEnv(max_steps=60)
    p = env.params
    rng = np.random.default_rng(1)

    def to_jax(st):
        return jax.tree.map(lambda x: jnp.asarray(x, dtype if x.dtype.kind == "f" else None), st)

    for episode in range(6):
        env.reset(seed=episode)
        state = to_jax(env.unwrapped.state)
        for _ in range(60):
            rel = np.asarray(state.obstacle_pos) - np.asarray(state.agent_pos)
            near = rel[np.argmin(np.linalg.norm(rel, axis=1))]
            a = rng.random(5) * 0.5
            a[2 if near[0] > 0 else 1] += 0.6
            a[4 if near[1] > 0 else 3] += 0.6
            a = a.astype(np.float32)
            if resync:
                state = to_jax(env.unwrapped.state)
            host = env.step(a)
            j_obs, state, j_reward, j_term, j_trunc, _ = jax_step(
                jax.random.PRNGKey(0), state, jnp.asarray(a, dtype), p)
            yield host, (j_obs, j_reward, j_term, j_trunc, state), env.unwrapped.state, p
            if host[2] or host[3]:
                break


def _compare(dtype, resync, atol):
    contacts = steps = 0
    for host, (j_obs, j_reward, j_term, j_trunc, st), host_state, p in _rollouts(dtype, resync):
        obs, reward, term, trunc, _ = host
        np.testing.assert_allclose(obs, np.asarray(j_obs), atol=max(atol, 1e-6), rtol=0)
        for name in ("agent_pos", "agent_vel"):
            np.testing.assert_allclose(
                getattr(host_state, name), np.asarray(getattr(st, name)), atol=atol, rtol=0
            )
        assert reward == pytest.approx(float(j_reward), abs=atol)
        assert (term, trunc) == (bool(j_term), bool(j_trunc))
        dist = np.linalg.norm(np.asarray(st.obstacle_pos) - np.asarray(st.agent_pos), axis=1)
        contacts += int(np.any(dist < p.agent_radius + p.obstacle_radius))
        steps += 1
    assert contacts > 10 and steps > 100


def test_host_step_agrees_with_the_jax_step_over_random_rollouts():
    """The plain-Python step of the batch-1 shell is core.step: whole float64
    rollouts agree to 1e-7 (contact stiffness amplifies rounding), each float32 step
    to 1e-5 (contacts included)."""
    with jax.enable_x64(True):
        _compare(jnp.float64, resync=False, atol=1e-7)
    _compare(jnp.float32, resync=True, atol=1e-5)


def test_kwargs_override_params_and_bad_ones_are_named():
    env = gym.make(ENV_ID, max_steps=3)
    env.reset(seed=0)
    done = [env.step(np.zeros(5, np.float32))[3] for _ in range(3)]
    assert done == [False, False, True]
    with pytest.raises(TypeError, match="max_stpes"):
        gym.make(ENV_ID, max_stpes=3)
    with pytest.raises(ValueError, match="dt"):
        gym_env.ObstacleNavEnv(dt=0.0)
    with pytest.raises(ValueError, match="render_mode"):
        gym_env.ObstacleNavEnv(render_mode="ascii")
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros(4))
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([0, np.nan, 0, 0, 0]))
    env.close()


def test_solvable_only_draws_solvable_layouts():
    env = gym.make(ENV_ID, solvable_only=True)
    seen = set()
    for seed in range(12):
        _, info = env.reset(seed=seed)
        assert info["solvable"] and np.isfinite(info["shortest_path_length"])
        seen.add(info["layout_seed"])
    assert len(seen) == 12
    env.close()


def test_success_ends_the_episode_in_the_shell():
    env = gym_env.ObstacleNavEnv()
    env.reset(seed=0)
    env._obstacle_list = [(50.0, 50.0)] * 9  # no contact near the goal
    env._pos = (env._goal[0] + 0.12, env._goal[1])  # just outside, drifting in
    env._vel = (-0.5, 0.0)
    _, reward, term, trunc, info = env.step(np.zeros(5, np.float32))
    assert term and info["success"] and not trunc
    assert reward == pytest.approx(-0.0825, abs=1e-9)  # 0.12 - 0.375 * 0.1


def test_rgb_render_draws_the_scene():
    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=5)
    frame = env.render()
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    u = env.unwrapped
    x, y = render.world_to_screen(u.state.agent_pos, 400).astype(int)
    assert tuple(frame[y, x]) == render.AGENT_COLOR
    gx, gy = render.world_to_screen(u.state.goal_pos, 400).astype(int)
    if np.linalg.norm(u.state.goal_pos - u.state.agent_pos) > 0.1:
        assert tuple(frame[gy, gx]) in (render.GOAL_COLOR, render.OBSTACLE_COLOR)
    env.close()


def test_draw_scene_accepts_jax_states_and_paths():
    _, state = core.reset_to_seed(21, P)
    plan = hard_disk_oracle.plan_state(state, P)
    img = render.render_rgb(state, P, size_px=120, path=plan if plan.solvable else None)
    assert img.shape == (120, 120, 3)
    np.testing.assert_allclose(render.world_to_screen([-1.2, 1.2], 120), [0, 0])
    np.testing.assert_allclose(render.world_to_screen([1.2, -1.2], 120), [120, 120])
    with pytest.raises(ValueError, match="one environment"):
        render.render_rgb(jax.tree.map(lambda x: jnp.stack([x, x]), state), P)


def test_human_render_opens_a_window(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    env = gym.make(ENV_ID, render_mode="human")
    env.reset(seed=0)
    env.unwrapped.metadata = {**env.unwrapped.metadata, "render_fps": 1000}
    env.step(np.zeros(5, np.float32))
    import pygame

    assert pygame.display.get_surface().get_size() == (600, 632)
    env.close()


def test_vector_env_matches_the_core():
    n = 8
    venv = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point")
    p = P
    assert venv.single_observation_space.shape == (22,)
    assert venv.observation_space.shape == (n, 22)
    obs, info = venv.reset(seed=9)
    key = jax.random.PRNGKey(9)
    key, key_reset = jax.random.split(key)
    ref_obs, ref_state = jax.jit(jax.vmap(lambda k: core.reset(k, p)))(
        jax.random.split(key_reset, n))
    np.testing.assert_array_equal(obs, np.asarray(ref_obs))
    np.testing.assert_array_equal(info["layout_seed"], np.asarray(ref_state.layout_seed))
    ref_step = jax.jit(jax.vmap(lambda k, s, a: core.step_auto_reset(k, s, a, p)))
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(30):
        actions = rng.random((n, 5), dtype=np.float32)
        obs, reward, term, trunc, info = venv.step(actions)
        key, key_step = jax.random.split(key)
        r_obs, ref_state, r_rew, r_term, r_trunc, r_info = ref_step(
            jax.random.split(key_step, n), ref_state, jnp.asarray(actions))
        np.testing.assert_array_equal(obs, np.asarray(r_obs))
        np.testing.assert_array_equal(reward, np.asarray(r_rew))
        np.testing.assert_array_equal(term, np.asarray(r_term))
        np.testing.assert_array_equal(trunc, np.asarray(r_trunc))
        done = term | trunc
        np.testing.assert_array_equal(info["_final_obs"], done)
        np.testing.assert_array_equal(info["final_obs"], np.asarray(r_info["final_obs"]))
        # SAME_STEP autoreset: ended environments already show a new episode
        assert np.all(np.asarray(venv.unwrapped.state.time)[done] == 0)
        ended += int(done.sum())
    assert ended >= n  # every environment ended (25-step truncation) at least once
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((n + 1, 5)))
    venv.close()
