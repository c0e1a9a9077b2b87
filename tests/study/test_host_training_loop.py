"""The host training loop: its keys and seeds, resume, collection, evaluation, learning."""

import dataclasses

import jax
import numpy as np
import pytest
from _require import require_import

from mixreplay.agent.ddpg import LearnerConfig, act
from mixreplay.data.replay import buffer_to_transitions
from mixreplay.env.core import EnvParams
from mixreplay.study.evaluate import (
    SAMPLED_EVAL_SEED,
    eval_layout_seeds,
    evaluate,
    evaluate_policy,
    host_eval_seeds,
)
from mixreplay.study.host_training_loop import (
    HOST_TRAIN_SEEDS,
    collect_host_episodes,
    train_host_episodes,
)
from mixreplay.study.training_loop import (
    TrainConfig,
    flatten_collected,
    init_train,
    load_train_state,
    save_train_state,
)
from mixreplay.tasks import demonstrators
from mixreplay.tasks.gymnasium_task import evaluate_host, flatten_obs, known_success
from mixreplay.tasks.registry import get_task

LC = LearnerConfig(hidden=(16, 16), batch_size=32)
TC = TrainConfig(update_schedule="every_steps", update_every_steps=5, learning_starts=64,
                 buffer_capacity=2_000)


def _leaves_equal(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(
        np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
        for x, y in zip(la, lb, strict=True)
    )


@pytest.fixture(scope="module")
def lunar():
    require_import("Box2D", "needs Box2D (pip install -e '.[box2d]')")
    return get_task("LunarLanderContinuous-v3", max_steps=50)


def test_chunked_run_with_saved_state_equals_uninterrupted(lunar, tmp_path):
    tc = dataclasses.replace(TC, epsilon=0.2)
    env = lunar.make()
    state = init_train(jax.random.PRNGKey(3), tc, LC, lunar)
    whole, log_whole = train_host_episodes(state, env, 6)
    assert int(whole.episode) == 6 and int(np.sum(log_whole.updates)) > 0
    assert int(whole.env_steps) == int(np.sum(log_whole.steps))

    s1, log1 = train_host_episodes(state, env, 3)
    path = tmp_path / "state.msgpack"
    save_train_state(path, s1)
    template = init_train(jax.random.PRNGKey(99), tc, LC, lunar)
    resumed = load_train_state(path, template)
    s2, log2 = train_host_episodes(resumed, lunar.make(), 3)
    assert _leaves_equal(s2, whole)
    assert _leaves_equal(jax.tree.map(lambda a, b: np.concatenate([a, b]), log1, log2),
                         log_whole)
    # the same state gives the same run; another key another one
    again, log_again = train_host_episodes(state, env, 6)
    assert _leaves_equal(again, whole) and _leaves_equal(log_again, log_whole)
    other, _ = train_host_episodes(init_train(jax.random.PRNGKey(4), tc, LC, lunar), env, 1)
    assert not _leaves_equal(other.buffer, whole.buffer)


def test_collect_gives_the_buffer_and_the_documented_keys(lunar):
    env = lunar.make()
    spec = lunar.spec
    state = init_train(jax.random.PRNGKey(5), TC, LC, lunar)
    s, log, trs, active = collect_host_episodes(state, env, 2)
    assert trs.obs.shape == (2, spec.max_steps, spec.obs_dim) and active.shape == (2, 50)
    np.testing.assert_array_equal(np.sum(active, axis=1), log.steps)
    np.testing.assert_allclose(np.sum(np.where(active, trs.reward, 0.0), axis=1),
                               log.episode_return, rtol=1e-6)
    got = flatten_collected(trs, active)
    kept = buffer_to_transitions(s.buffer)
    for a, b in zip(got, kept, strict=True):
        np.testing.assert_array_equal(a, b)
    # the collection equals train_host_episodes' run
    s_train, log_train = train_host_episodes(state, env, 2)
    assert _leaves_equal(s_train, s) and _leaves_equal(log_train, log)

    # episode 0: keys as the JAX loop splits them, the reset seed and each step's action
    _, key_roll, _ = jax.random.split(state.key, 3)
    key_reset, key_steps = jax.random.split(key_roll)
    seed = int(jax.random.randint(key_reset, (), 0, HOST_TRAIN_SEEDS))
    obs0, _ = lunar.make().reset(seed=seed)
    np.testing.assert_array_equal(trs.obs[0, 0], flatten_obs(lunar.observation_space, obs0))
    step_keys = jax.random.split(key_steps, spec.max_steps)
    params = state.learner.actor_params
    act_jit = jax.jit(act, static_argnums=(3, 4, 5))
    for t in range(int(log.steps[0])):
        key_act = jax.random.split(step_keys[t], 4)[0]
        a = act_jit(params, trs.obs[0, t], key_act, True, LC, spec.action)
        np.testing.assert_array_equal(np.asarray(a), trs.action[0, t])


def test_a_jax_tasks_state_is_refused_by_the_host_loop(lunar):
    state = init_train(jax.random.PRNGKey(0), TC, LC, EnvParams(num_obstacles=0))
    with pytest.raises(TypeError, match="GymnasiumTask"):
        train_host_episodes(state, lunar.make(), 1)


def test_host_eval_seeds_are_disjoint_from_training_resets():
    seeds = host_eval_seeds(5, offset=3)
    np.testing.assert_array_equal(seeds, 2**30 + 3 + np.arange(5))
    assert seeds.min() >= HOST_TRAIN_SEEDS and host_eval_seeds(1, 2**30 - 1)[0] == 2**31 - 1
    for n, offset in ((0, 0), (1, -1), (2, 2**30 - 1)):
        with pytest.raises(ValueError):
            host_eval_seeds(n, offset)


def test_evaluate_policy_dispatches_by_task_kind(lunar):
    # a JAX task: the existing evaluation
    ep = EnvParams(num_obstacles=0)
    jax_state = init_train(jax.random.PRNGKey(1), TC, LearnerConfig(), ep)
    layouts = eval_layout_seeds(4)
    for policy in ("deterministic", "sampled"):
        assert _leaves_equal(
            evaluate_policy(jax_state.learner.actor_params, layouts, ep, LearnerConfig(),
                            policy),
            evaluate(jax_state.learner.actor_params, layouts, ep, LearnerConfig(), policy))

    # a host task: evaluate_host with the actor's action, or with its noise keyed per seed
    spec = lunar.spec
    params = init_train(jax.random.PRNGKey(2), TC, LC, lunar).learner.actor_params
    seeds = host_eval_seeds(3)
    det = evaluate_policy(params, seeds, lunar, LC)
    act_jit = jax.jit(act, static_argnums=(3, 4, 5))
    ref = evaluate_host(lunar, lambda o: np.asarray(act_jit(params, o, None, False, LC,
                                                            spec.action)), seeds)
    np.testing.assert_array_equal(det.layout_seed, seeds)
    np.testing.assert_array_equal(det.steps, ref["steps"])
    np.testing.assert_array_equal(det.success, ref["success"])
    np.testing.assert_allclose(det.episode_return, ref["episode_return"], rtol=1e-6)

    sampled = evaluate_policy(params, seeds, lunar, LC, "sampled")
    assert _leaves_equal(sampled, evaluate_policy(params, seeds, lunar, LC, "sampled"))
    assert not np.array_equal(sampled.episode_return, det.episode_return)
    # seed s's step t acts with split(fold_in(PRNGKey(SAMPLED_EVAL_SEED), s), T)[t]
    root = jax.random.PRNGKey(SAMPLED_EVAL_SEED)
    keys = np.stack([jax.random.split(jax.random.fold_in(root, int(s)), spec.max_steps)
                     for s in seeds])
    act_rows = jax.jit(jax.vmap(act, in_axes=(None, 0, 0, None, None, None)),
                       static_argnums=(3, 4, 5))
    t = iter(range(spec.max_steps))

    def by_hand(o):
        return np.asarray(act_rows(params, o, keys[:, next(t)], True, LC, spec.action))

    ref = evaluate_host(lunar, by_hand, seeds)
    np.testing.assert_array_equal(sampled.steps, ref["steps"])
    np.testing.assert_allclose(sampled.episode_return, ref["episode_return"], rtol=1e-6)

    with pytest.raises(ValueError, match="host_eval_seeds"):
        evaluate_policy(params, [-1], lunar, LC)
    with pytest.raises(ValueError, match="policy"):
        evaluate_policy(params, seeds, lunar, LC, "greedy")


def test_demonstrators_success_rules_are_the_known_ones():
    for task_id, rule in demonstrators.SUCCESS.items():
        assert rule is not None and rule == known_success(task_id)
    assert set(demonstrators.SUCCESS) == set(demonstrators.DEMONSTRATORS)


def test_td3_learns_pendulum_in_30_host_episodes():
    task = get_task("Pendulum-v1")
    lc = LearnerConfig(hidden=(64, 64), lr=1e-3, gamma=0.99, batch_size=128,
                       twin_critics=True, policy_delay=2, box_target_noise=0.2)
    tc = TrainConfig(update_schedule="every_steps", update_every_steps=1, learning_starts=1000,
                     mode="online", buffer_capacity=10_000)
    seeds = host_eval_seeds(10)
    rng = np.random.default_rng(0)
    random_return = evaluate_host(task, lambda o: rng.uniform(-2.0, 2.0, (len(o), 1)),
                                  seeds)["episode_return"].mean()
    state = init_train(jax.random.PRNGKey(1), tc, lc, task)
    before = float(np.mean(evaluate_policy(state.learner.actor_params, seeds, task,
                                           lc).episode_return))
    state, log = train_host_episodes(state, task.make(), 30)
    assert int(state.env_steps) == 30 * 200
    # one update per step, from the episode end at which the buffer holds 1,000 steps
    assert int(state.updates) == 26 * 200
    after = float(np.mean(evaluate_policy(state.learner.actor_params, seeds, task,
                                          lc).episode_return))
    # a random policy scores about -1,200 on these seeds, the fresh actor about -1,500;
    # after 30 episodes the actor swings the pendulum up on most of them
    assert random_return < -1000 and before < -1000
    assert after > random_return + 500, (random_return, before, after)
