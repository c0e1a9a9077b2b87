"""The training loop: exact episodes, learning, resume, collection, modes, vmapping."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mixreplay.agent.ddpg import LearnerConfig
from mixreplay.data.replay import buffer_from_transitions, buffer_to_transitions
from mixreplay.data.transition import SOURCE_DEMO, Transition
from mixreplay.env.core import EnvParams
from mixreplay.study.evaluate import eval_layout_seeds, evaluate
from mixreplay.study.training_loop import (
    TrainConfig,
    collect_episodes,
    flatten_collected,
    init_train,
    load_train_state,
    run_cell,
    save_train_state,
    train_episodes,
)

EP0 = EnvParams(num_obstacles=0)
LC = LearnerConfig(batch_size=128)
CHUNK = 25
TC = TrainConfig(updates_per_episode=25, learning_starts=256, buffer_capacity=20_000,
                 checkpoint_every=CHUNK)
TC_FIXED = dataclasses.replace(TC, mode="fixed", batch_mixing="exact", updates_per_episode=2)


def _leaves_equal(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(
        np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
        for x, y in zip(la, lb, strict=True)
    )


def test_learns_without_obstacles_and_keeps_every_transition():
    """Fails if learning breaks: the untrained policy solves few of these layouts."""
    state = init_train(jax.random.PRNGKey(0), TC, LC, EP0)
    seeds = eval_layout_seeds(100)
    before = evaluate(state.learner.actor_params, seeds, EP0, LC).success_rate()
    logs, flats = [], []
    for _ in range(3):
        state, log, trs, active = collect_episodes(state, CHUNK)
        logs.append(log)
        flats.append(flatten_collected(trs, active))
    after = evaluate(state.learner.actor_params, seeds, EP0, LC)
    assert before < 50
    assert after.success_rate() >= 90, after.success_rate()
    assert after.mean_steps() < 15
    assert int(state.episode) == 3 * CHUNK
    log = jax.tree.map(lambda *x: np.concatenate(x), *logs)
    assert log.steps.shape == (3 * CHUNK,)
    assert int(state.env_steps) == int(log.steps.sum()) == int(state.buffer.size)
    # no updates until learning_starts transitions, then updates_per_episode per episode
    size_after = np.cumsum(log.steps)
    np.testing.assert_array_equal(log.updates, np.where(size_after >= 256, 25, 0))
    assert np.isnan(log.critic_loss[0]) and np.isfinite(log.critic_loss[-1])

    # Collection: every transition, in order, the same as the buffer holds.
    flat = Transition.concatenate(flats)
    assert flat.size == int(state.env_steps)
    held = buffer_to_transitions(state.buffer)
    for a, b in zip(flat, held, strict=True):
        np.testing.assert_array_equal(a, b)
    # every episode ends with exactly one terminated or truncated flag, and chains obs
    ends = flat.terminated | flat.truncated
    assert int(ends.sum()) == 3 * CHUNK and ends[-1]
    assert not np.any(flat.terminated & flat.truncated)
    cont = ~ends[:-1]
    np.testing.assert_array_equal(flat.next_obs[:-1][cont], flat.obs[1:][cont])
    ep_len = np.diff(np.concatenate([[-1], np.flatnonzero(ends)]))
    np.testing.assert_array_equal(ep_len, log.steps)
    np.testing.assert_array_equal(flat.terminated[ends], log.success)
    assert np.all(log.steps[~log.success] == EP0.max_steps)


def test_resume_equals_uninterrupted(tmp_path):
    key = jax.random.PRNGKey(7)
    state = init_train(key, TC, LC, EP0)
    s1, *out1 = collect_episodes(state, CHUNK)
    s2, *out2 = collect_episodes(s1, CHUNK)

    path = tmp_path / "state.msgpack"
    digest = save_train_state(path, s1)
    assert len(digest) == 64 and not list(tmp_path.glob("*.tmp"))
    template = init_train(jax.random.PRNGKey(123), TC, LC, EP0)
    resumed = load_train_state(path, template)
    assert _leaves_equal(resumed, s1)
    r2, *rout2 = collect_episodes(resumed, CHUNK)
    assert _leaves_equal(r2, s2)
    assert _leaves_equal(rout2, out2)
    # a different seed gives a different run
    other, *_ = collect_episodes(init_train(jax.random.PRNGKey(8), TC, LC, EP0), CHUNK)
    assert not _leaves_equal(other.learner.actor_params, s1.learner.actor_params)
    # a state of another configuration is refused with the file named
    wrong = init_train(key, dataclasses.replace(TC, buffer_capacity=1000), LC, EP0)
    with pytest.raises(ValueError, match="state.msgpack"):
        load_train_state(path, wrong)


def _fixed_buffer(n=600, source=0, seed=0):
    rng = np.random.default_rng(seed)
    tr = Transition(
        obs=rng.normal(size=(n, EP0.obs_dim)).astype(np.float32),
        action=rng.dirichlet(np.ones(5), size=n).astype(np.float32),
        reward=-rng.uniform(size=n).astype(np.float32),
        next_obs=rng.normal(size=(n, EP0.obs_dim)).astype(np.float32),
        terminated=rng.uniform(size=n) < 0.1,
        truncated=np.zeros(n, bool),
        source=np.full(n, source, np.int8),
    )
    return buffer_from_transitions(tr)


def test_fixed_mode_never_appends_and_mixing_logs_demo_fraction():
    own, demo = _fixed_buffer(source=0), _fixed_buffer(source=SOURCE_DEMO, seed=1)
    state = init_train(jax.random.PRNGKey(0), TC_FIXED, LC, EP0, own, demo, p=0.25)
    new, log = train_episodes(state, 4)
    assert _leaves_equal(new.buffer, own)
    assert int(new.updates) == 8 and np.all(log.updates == 2)
    np.testing.assert_array_equal(log.demo_fraction, 0.25)  # round(0.25 * 128) of 128
    tc = TC_FIXED
    assert int(new.env_steps) == int(log.steps.sum()) > 0
    with pytest.raises(ValueError, match="needs a buffer"):
        init_train(jax.random.PRNGKey(0), dataclasses.replace(tc, batch_mixing="none"), LC, EP0)
    with pytest.raises(ValueError, match="demonstration buffer"):
        init_train(jax.random.PRNGKey(0), tc, LC, EP0, buffer=own)
    with pytest.raises(ValueError, match="TrainConfig.epsilon"):
        init_train(jax.random.PRNGKey(0), dataclasses.replace(tc, epsilon=2.0), LC, EP0, own, demo)


def test_run_cell_vmaps_over_seeds_and_ratios():
    tc = TC_FIXED
    own, demo = _fixed_buffer(source=0), _fixed_buffer(source=SOURCE_DEMO, seed=1)
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    ps = jnp.array([0.0, 0.5, 1.0])
    cell = jax.jit(jax.vmap(lambda k, p: run_cell(k, p, tc, LC, EP0, own, demo, num_episodes=4)))
    states, logs = cell(keys, ps)
    assert logs.demo_fraction.shape == (3, 4)
    np.testing.assert_allclose(np.asarray(logs.demo_fraction), np.asarray(ps)[:, None] * np.ones(4))
    a0 = jax.tree.leaves(states.learner.actor_params)[0]
    assert not np.array_equal(a0[0], a0[1])
    # the vmapped cell equals the same cell run alone
    alone, alone_log = run_cell(keys[1], ps[1], tc, LC, EP0, own, demo, num_episodes=4)
    np.testing.assert_allclose(np.asarray(alone_log.episode_return),
                               np.asarray(logs.episode_return[1]), rtol=1e-5, atol=1e-5)


def test_explore_stage_interrupted_equals_uninterrupted(tmp_path, monkeypatch):
    from mixreplay.agent.checkpoint import load_checkpoint
    from mixreplay.study import training_loop
    from mixreplay.tasks.obstacle_nav.datasets import load_transitions
    from mixreplay.tasks.obstacle_nav.self_exploration import run_explore

    tc, lc = TC, LC  # the configs compiled above: no new compilation
    kw = dict(transitions=700, seed=4, train_cfg=tc, learner_cfg=lc, env_params=EP0,
              eval_layouts=100, data_dir=tmp_path / "data", progress=False)
    whole = run_explore(dataset_id="test/explore-a-v0", work_dir=tmp_path / "a", **kw)

    real, calls = training_loop.collect_episodes, []

    def flaky(state, n):
        calls.append(n)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(state, n)

    monkeypatch.setattr(training_loop, "collect_episodes", flaky)
    with pytest.raises(KeyboardInterrupt):
        run_explore(dataset_id="test/explore-b-v0", work_dir=tmp_path / "b", **kw)
    monkeypatch.setattr(training_loop, "collect_episodes", real)
    resumed = run_explore(dataset_id="test/explore-b-v0", work_dir=tmp_path / "b", **kw)

    assert resumed.agent_sha256 == whole.agent_sha256
    assert (resumed.success_rate, resumed.episodes) == (whole.success_rate, whole.episodes)
    assert len(calls) >= 2  # the interruption happened after a saved chunk
    a, meta = load_transitions("test/explore-a-v0", data_dir=tmp_path / "data", env_params=EP0)
    b, _ = load_transitions("test/explore-b-v0", data_dir=tmp_path / "data", env_params=EP0)
    assert a.size == 700
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert meta["source"] == "self-exploration" and meta["agent_sha256"] == whole.agent_sha256
    template = init_train(jax.random.PRNGKey(0), tc, lc, EP0).learner.actor_params
    _, ckpt_meta = load_checkpoint(whole.checkpoint, template)
    assert ckpt_meta["params_sha256"] == whole.agent_sha256
    # an existing dataset is refused before anything runs
    with pytest.raises(FileExistsError, match="explore-a-v0"):
        run_explore(dataset_id="test/explore-a-v0", work_dir=tmp_path / "c", **kw)
    assert not (tmp_path / "c").exists()


def test_explore_rerun_after_its_last_chunk_records_the_same_hash(tmp_path):
    """Killed after the last chunk was saved, run again: the agent is restored from the
    saved state, and its hash must be that of the uninterrupted run."""
    from mixreplay.tasks.obstacle_nav.self_exploration import run_explore

    kw = dict(transitions=300, seed=5, train_cfg=TC, learner_cfg=LC, env_params=EP0,
              eval_layouts=3, data_dir=tmp_path / "data", progress=False,
              dataset_id="test/explore-h-v0", work_dir=tmp_path / "w")
    whole = run_explore(**kw)
    # Every chunk is committed in the work folder: a rerun trains nothing, restores the state.
    again = run_explore(**kw, overwrite=True)
    assert again.episodes == whole.episodes
    assert again.agent_sha256 == whole.agent_sha256


TC_STEPS = dataclasses.replace(TC, update_schedule="every_steps", update_every_steps=30,
                               learning_starts=200)


def test_every_steps_schedule_counts_env_steps_and_resumes_bit_identically(tmp_path):
    """openai/maddpg's schedule: after the episode ending at env step t, floor(t / K)
    update slots have passed; slots before learning_starts are skipped, not deferred."""
    state = init_train(jax.random.PRNGKey(3), TC_STEPS, LC, EP0)
    s1, log1 = train_episodes(state, CHUNK)
    s2, log2 = train_episodes(s1, CHUNK)
    steps = np.concatenate([log1.steps, log2.steps])
    updates = np.concatenate([log1.updates, log2.updates])
    t = np.cumsum(steps)
    slots = np.diff(np.concatenate([[0], t // 30]))
    np.testing.assert_array_equal(updates, np.where(t >= 200, slots, 0))
    assert updates.max() >= 1 and (updates == 0).any()  # fractional per episode
    assert int(s2.steps_since_update) == int(t[-1] % 30)
    assert int(s2.updates) == int(updates.sum())
    # the learner's metrics are NaN exactly where no update ran
    logs = np.concatenate([log1.critic_loss, log2.critic_loss])
    np.testing.assert_array_equal(np.isnan(logs), updates == 0)
    # resumed from a saved state: the same run bit for bit
    path = tmp_path / "state.msgpack"
    save_train_state(path, s1)
    resumed = load_train_state(path, init_train(jax.random.PRNGKey(0), TC_STEPS, LC, EP0))
    r2, rlog2 = train_episodes(resumed, CHUNK)
    assert _leaves_equal(r2, s2) and _leaves_equal(rlog2, log2)


def test_every_steps_in_fixed_mode_and_bad_values_refused():
    own, demo = _fixed_buffer(source=0), _fixed_buffer(source=SOURCE_DEMO, seed=1)
    tc = dataclasses.replace(TC_FIXED, update_schedule="every_steps", update_every_steps=40)
    new, log = train_episodes(init_train(jax.random.PRNGKey(0), tc, LC, EP0, own, demo, 0.5), 6)
    t = np.cumsum(log.steps)
    np.testing.assert_array_equal(log.updates, np.diff(np.concatenate([[0], t // 40])))
    for field, value in (("update_every_steps", 0), ("update_schedule", "per_step")):
        with pytest.raises(ValueError, match=f"TrainConfig.{field}"):
            init_train(jax.random.PRNGKey(0), dataclasses.replace(tc, **{field: value}), LC, EP0,
                       own, demo)
