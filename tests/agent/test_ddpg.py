"""The learner update against hand-checked cases, clipping, Polyak, seeds, acting."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from mixreplay.agent.ddpg import (
    LearnerConfig,
    act,
    actor_logits,
    init_learner,
    polyak,
    td_target,
)
from mixreplay.agent.ddpg import update as _update
from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF, Transition

OBS_DIM = 4
update = jax.jit(_update)  # eager op-by-op dispatch is much slower than one compile


def _constant_critic(params, value):
    """Critic parameters whose output is `value` for every input (zero kernels)."""

    def leaf(path, x):
        name = jax.tree_util.keystr(path)
        if "kernel" in name:
            return jnp.zeros_like(x)
        if "Dense_1" in name and "bias" in name:  # the output layer of a 1-hidden-layer MLP
            return jnp.full_like(x, value)
        return jnp.zeros_like(x)

    return jax.tree_util.tree_map_with_path(leaf, params)


def _batch(reward, terminated, truncated, source=None):
    n = len(reward)
    rng = np.random.default_rng(0)
    return Transition(
        obs=jnp.asarray(rng.normal(size=(n, OBS_DIM)), jnp.float32),
        action=jnp.asarray(rng.dirichlet(np.ones(5), size=n), jnp.float32),
        reward=jnp.asarray(reward, jnp.float32),
        next_obs=jnp.asarray(rng.normal(size=(n, OBS_DIM)), jnp.float32),
        terminated=jnp.asarray(terminated),
        truncated=jnp.asarray(truncated),
        source=jnp.asarray(source if source is not None else [SOURCE_SELF] * n, jnp.int8),
    )


CFG = LearnerConfig(hidden=(3,), batch_size=3)


def test_defaults_are_openai_maddpg():
    cfg = LearnerConfig()
    assert cfg.hidden == (64, 64)
    assert (cfg.lr, cfg.gamma, cfg.batch_size, cfg.tau, cfg.grad_clip, cfg.logit_penalty) == (
        1e-2, 0.95, 1024, 0.01, 0.5, 1e-3)
    assert not cfg.twin_critics and cfg.policy_delay == 1 and cfg.bc_weight == 0.0


def test_td_target_terminal_mask_and_bootstrap_on_truncation():
    state = init_learner(jax.random.PRNGKey(0), OBS_DIM, CFG)
    q_next = 2.0
    target_critic = _constant_critic(state.target_critic_params, q_next)
    # rows: reached the goal / time limit / mid-episode
    batch = _batch([-0.5, -1.0, -2.0], [True, False, False], [False, True, False])
    target = jax.jit(td_target, static_argnums=0)(
        CFG, state.target_actor_params, target_critic, batch, jax.random.PRNGKey(1)
    )
    np.testing.assert_allclose(
        np.asarray(target), [-0.5, -1.0 + 0.95 * q_next, -2.0 + 0.95 * q_next], rtol=1e-6
    )


def test_update_hand_checked_critic_step():
    state = init_learner(jax.random.PRNGKey(0), OBS_DIM, CFG)
    q_now, q_next = 0.3, 2.0
    state = state.replace(
        critic_params=_constant_critic(state.critic_params, q_now),
        target_critic_params=_constant_critic(state.target_critic_params, q_next),
    )
    state = state.replace(critic_opt_state=optax.chain(
        optax.clip_by_global_norm(CFG.grad_clip), optax.adam(CFG.lr)).init(state.critic_params))
    batch = _batch([-0.5, -1.0, -2.0], [True, False, False], [False, True, False])
    target = np.array([-0.5, -1.0 + 0.95 * q_next, -2.0 + 0.95 * q_next])
    new, metrics = update(state, batch, jax.random.PRNGKey(3))
    expected_loss = np.mean((q_now - target) ** 2)
    np.testing.assert_allclose(float(metrics["critic_loss"]), expected_loss, rtol=1e-5)
    np.testing.assert_allclose(float(metrics["q_mean"]), q_now, rtol=1e-6)
    # d loss / d output bias = 2 * mean(q - target); zero kernels get zero gradient except the
    # output kernel (hidden activations are relu(0) = 0), so only the output bias moves, and
    # Adam's first step moves it by lr against the sign of its gradient.
    grad_bias = 2 * np.mean(q_now - target)
    out_bias = new.critic_params["params"]["MLP_0"]["Dense_1"]["bias"]
    np.testing.assert_allclose(float(out_bias[0]), q_now - CFG.lr * np.sign(grad_bias), rtol=1e-5)
    np.testing.assert_allclose(float(metrics["critic_grad_norm"]), abs(grad_bias), rtol=1e-5)
    assert int(new.step) == 1


def test_gradient_clipping_applies_before_adam():
    cfg = LearnerConfig(hidden=(8,), batch_size=3, grad_clip=0.5)
    state = init_learner(jax.random.PRNGKey(0), OBS_DIM, cfg)
    batch = _batch([-300.0, 100.0, -200.0], [True, True, True], [False, False, False])
    new, metrics = update(state, batch, jax.random.PRNGKey(1))
    raw = float(metrics["critic_grad_norm"])
    assert raw > 10 * cfg.grad_clip
    # After one step Adam's first moment is (1 - b1) * (the gradient it was given).
    mu = new.critic_opt_state[1][0].mu
    np.testing.assert_allclose(float(optax.tree.norm(mu)), 0.1 * cfg.grad_clip, rtol=1e-4)


def test_polyak_targets():
    state = init_learner(jax.random.PRNGKey(0), OBS_DIM, CFG)
    batch = _batch([-0.5, -1.0, -2.0], [True, False, False], [False, True, False])
    new, _ = update(state, batch, jax.random.PRNGKey(1))
    for old_t, online, new_t in (
        (state.target_actor_params, new.actor_params, new.target_actor_params),
        (state.target_critic_params, new.critic_params, new.target_critic_params),
    ):
        expected = jax.tree.map(lambda t, o: 0.99 * t + 0.01 * o, old_t, online)
        for a, b in zip(jax.tree.leaves(expected), jax.tree.leaves(new_t), strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)
        # and the targets did move toward the online networks
        assert any(not np.allclose(a, b) for a, b in zip(
            jax.tree.leaves(old_t), jax.tree.leaves(new_t), strict=True))
    p = polyak({"w": jnp.array(1.0)}, {"w": jnp.array(3.0)}, 0.25)
    assert float(p["w"]) == pytest.approx(1.5)


def test_actor_loss_has_logit_penalty():
    cfg = LearnerConfig(hidden=(3,), batch_size=3, logit_penalty=1e-3)
    state = init_learner(jax.random.PRNGKey(0), OBS_DIM, cfg)
    state = state.replace(critic_params=_constant_critic(state.critic_params, 0.0))
    batch = _batch([-0.5, -1.0, -2.0], [False] * 3, [False] * 3)
    new, metrics = update(state, batch, jax.random.PRNGKey(1))
    # The updated critic is still constant (its kernels get zero gradients), so the actor
    # loss is -(its output bias) + 1e-3 * mean(logits^2) of the pre-update actor.
    q = float(new.critic_params["params"]["MLP_0"]["Dense_1"]["bias"][0])
    logits = actor_logits(cfg, state.actor_params, batch.obs)
    penalty = 1e-3 * float(jnp.mean(logits**2))
    assert penalty > 0
    np.testing.assert_allclose(float(metrics["actor_loss"]), -q + penalty, rtol=1e-5, atol=1e-8)


def test_seeds_differ_and_same_seed_repeats():
    a = init_learner(jax.random.PRNGKey(0), OBS_DIM, CFG)
    b = init_learner(jax.random.PRNGKey(0), OBS_DIM, CFG)
    c = init_learner(jax.random.PRNGKey(1), OBS_DIM, CFG)
    leaves = lambda s: jax.tree.leaves((s.actor_params, s.critic_params))  # noqa: E731
    assert all(np.array_equal(x, y) for x, y in zip(leaves(a), leaves(b), strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(leaves(a), leaves(c), strict=True))
    batch = _batch([-0.5, -1.0, -2.0], [True, False, False], [False, True, False])
    ua, _ = update(a, batch, jax.random.PRNGKey(5))
    ub, _ = update(b, batch, jax.random.PRNGKey(5))
    uc, _ = update(a, batch, jax.random.PRNGKey(6))
    assert all(np.array_equal(x, y) for x, y in zip(leaves(ua), leaves(ub), strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(leaves(ua), leaves(uc), strict=True))


def test_act_deterministic_is_softmax_and_explore_samples():
    state = init_learner(jax.random.PRNGKey(0), OBS_DIM, CFG)
    obs = jnp.ones((2, OBS_DIM))
    det = act(state.actor_params, obs, jax.random.PRNGKey(0), False, CFG)
    det2 = act(state.actor_params, obs, jax.random.PRNGKey(9), False, CFG)
    logits = actor_logits(CFG, state.actor_params, obs)
    np.testing.assert_allclose(np.asarray(det), np.asarray(jax.nn.softmax(logits)), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(det), np.asarray(det2))
    e1 = act(state.actor_params, obs, jax.random.PRNGKey(0), True, CFG)
    e2 = act(state.actor_params, obs, jax.random.PRNGKey(1), True, CFG)
    assert e1.shape == (2, 5)
    assert not np.allclose(e1, e2)
    for a in (det, e1, e2):
        np.testing.assert_allclose(np.asarray(a).sum(-1), 1.0, rtol=1e-5)
        assert np.all(np.asarray(a) >= 0) and np.all(np.asarray(a) <= 1)


def test_options_twin_critics_delay_bc_run():
    cfg = LearnerConfig(hidden=(8,), batch_size=3, twin_critics=True, policy_delay=2,
                        critic_layer_norm=True, bc_weight=1.0)
    state = init_learner(jax.random.PRNGKey(0), OBS_DIM, cfg)
    assert jax.tree.leaves(state.critic_params)[0].shape[0] == 2
    batch = _batch([-0.5, -1.0, -2.0], [True, False, False], [False, True, False],
                   source=[SOURCE_DEMO, SOURCE_SELF, SOURCE_DEMO])
    s1, m1 = update(state, batch, jax.random.PRNGKey(1))
    # first update: actor delayed (step 1 of 2), so actor and targets unchanged
    assert all(np.array_equal(a, b) for a, b in zip(
        jax.tree.leaves(s1.actor_params), jax.tree.leaves(state.actor_params), strict=True))
    s2, m2 = update(s1, batch, jax.random.PRNGKey(2))
    assert not all(np.array_equal(a, b) for a, b in zip(
        jax.tree.leaves(s2.actor_params), jax.tree.leaves(s1.actor_params), strict=True))
    assert np.isnan(float(m1["actor_loss"])) and np.isfinite(float(m2["actor_loss"]))
    assert float(m2["demo_fraction"]) == pytest.approx(2 / 3)


def test_bad_config_names_field():
    with pytest.raises(ValueError, match="LearnerConfig.tau"):
        init_learner(jax.random.PRNGKey(0), OBS_DIM, LearnerConfig(tau=0.0))
    with pytest.raises(ValueError, match="LearnerConfig.hidden"):
        LearnerConfig(hidden=(64.5,))
    assert LearnerConfig(hidden=(32.0, 16.0)).hidden == (32, 16)


def test_per_variable_clip_clips_each_leaf_on_its_own():
    from mixreplay.agent.ddpg import clip_by_norm_per_variable

    grads = {"kernel": jnp.full((2, 2), 3.0), "bias": jnp.array([0.1, 0.2])}  # norms 6, 0.22
    out, _ = clip_by_norm_per_variable(0.5).update(grads, optax.EmptyState())
    np.testing.assert_allclose(float(jnp.linalg.norm(out["kernel"])), 0.5, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(out["kernel"]), 0.5 / 6.0 * 3.0, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(out["bias"]), np.asarray(grads["bias"]))
    # in the learner: every leaf of the first Adam moment within (1 - b1) * clip
    cfg = LearnerConfig(hidden=(8,), batch_size=3, grad_clip=0.5, grad_clip_mode="per_variable")
    state = init_learner(jax.random.PRNGKey(0), OBS_DIM, cfg)
    batch = _batch([-300.0, 100.0, -200.0], [True, True, True], [False, False, False])
    new, metrics = update(state, batch, jax.random.PRNGKey(1))
    norms = [float(jnp.linalg.norm(x)) for x in jax.tree.leaves(new.critic_opt_state[1][0].mu)]
    assert max(norms) <= 0.1 * 0.5 * (1 + 1e-5)
    assert sum(n > 0.1 * 0.5 * 0.999 for n in norms) >= 2  # several leaves were clipped
    glob = update(init_learner(jax.random.PRNGKey(0), OBS_DIM, LearnerConfig(
        hidden=(8,), batch_size=3, grad_clip=0.5)), batch, jax.random.PRNGKey(1))[0]
    assert float(optax.tree.norm(glob.critic_opt_state[1][0].mu)) < float(
        optax.tree.norm(new.critic_opt_state[1][0].mu))
    with pytest.raises(ValueError, match="LearnerConfig.grad_clip_mode"):
        LearnerConfig(grad_clip_mode="leafwise").validate()


def test_q_filter_is_strict_a_critic_that_cannot_tell_the_actions_apart_adds_no_bc():
    """Nair et al.'s filter imitates a demonstration only where the critic prefers it:
    with a constant critic Q(s, demo action) = Q(s, policy action), so no BC term."""
    cfg = LearnerConfig(hidden=(3,), batch_size=3, bc_weight=1.0)
    state = init_learner(jax.random.PRNGKey(0), OBS_DIM, cfg)
    state = state.replace(critic_params=_constant_critic(state.critic_params, 0.0))
    batch = _batch([-0.5, -1.0, -2.0], [False] * 3, [False] * 3,
                   source=[SOURCE_DEMO, SOURCE_DEMO, SOURCE_SELF])
    new, metrics = update(state, batch, jax.random.PRNGKey(1))
    q = float(new.critic_params["params"]["MLP_0"]["Dense_1"]["bias"][0])
    logits = actor_logits(cfg, state.actor_params, batch.obs)
    penalty = 1e-3 * float(jnp.mean(logits**2))
    bc = float(jnp.sum(jnp.square(jax.nn.softmax(logits) - batch.action), axis=-1)[:2].mean())
    assert bc > 0.1  # what the term would add with a non-strict filter
    np.testing.assert_allclose(float(metrics["actor_loss"]), -q + penalty, rtol=1e-5, atol=1e-8)
    assert float(metrics["demo_fraction"]) == pytest.approx(2 / 3)


def test_gumbel_softmax_default_temperature_and_acting_on_any_leading_shape():
    """openai/maddpg's sample at temperature 1 by default; `act` on one observation and on
    a (seeds, envs, obs) block: the softmax runs over the 5 action components."""
    from mixreplay.agent.ddpg import gumbel_softmax

    logits = jnp.array([[0.3, -1.0, 2.0, 0.0, 0.5]])
    key = jax.random.PRNGKey(4)
    g = np.asarray(jax.random.gumbel(key, logits.shape, jnp.float32))
    z = np.asarray(logits) + g
    want = np.exp(z - z.max()) / np.exp(z - z.max()).sum()
    np.testing.assert_allclose(np.asarray(gumbel_softmax(key, logits)), want, rtol=1e-5)
    state = init_learner(jax.random.PRNGKey(0), OBS_DIM, CFG)
    obs = jnp.asarray(np.random.default_rng(3).normal(size=(2, 3, OBS_DIM)), jnp.float32)
    for explore in (False, True):
        block = np.asarray(act(state.actor_params, obs, key, explore, CFG))
        assert block.shape == (2, 3, 5)
        np.testing.assert_allclose(block.sum(-1), 1.0, rtol=1e-5)
        one = np.asarray(act(state.actor_params, obs[0, 0], key, explore, CFG))
        assert one.shape == (5,) and abs(one.sum() - 1) < 1e-5
    det = np.asarray(act(state.actor_params, obs, key, False, CFG))
    np.testing.assert_allclose(det, np.asarray(jax.nn.softmax(actor_logits(
        CFG, state.actor_params, obs), axis=-1)), rtol=1e-6)


@pytest.mark.parametrize(("field", "bad", "edge"), [
    ("hidden", [(), (8, 0)], (1,)),
    ("lr", [0.0, -1e-3], 1e-9),
    ("gamma", [-0.01, 1.01], [0.0, 1.0]),
    ("batch_size", [0], 1),
    ("tau", [0.0, 1.01], 1.0),
    ("grad_clip", [0.0], 1e-9),
    ("grad_clip_mode", ["leafwise"], ["global", "per_variable"]),
    ("logit_penalty", [-1e-9], 0.0),
    ("temperature", [0.0], 1e-3),
    ("policy_delay", [0], 1),
    ("bc_weight", [-0.1], 0.0),
])
def test_validate_names_each_field_and_accepts_its_edges(field, bad, edge):
    """Each field's documented range: the first value outside it is refused with the
    field and the value, its edge values are accepted."""
    for value in bad:
        with pytest.raises(ValueError) as e:
            LearnerConfig(**{field: value}).validate()
        assert str(e.value) == f"LearnerConfig.{field}: invalid value {value!r}"
    for value in edge if isinstance(edge, list) else [edge]:
        LearnerConfig(**{field: value}).validate()


def test_hidden_from_lists_of_numbers_and_to_dict():
    """The CLI and TOML give lists: the config holds a tuple of ints (hashable, as the
    jitted learner needs), to_dict gives a list back; a non-number is refused by name."""
    cfg = LearnerConfig(hidden=[16.0, 8], lr=3e-4, twin_critics=True)
    assert cfg.hidden == (16, 8) and type(cfg.hidden) is tuple
    assert all(type(h) is int for h in cfg.hidden) and hash(cfg) == hash(
        LearnerConfig(hidden=(16, 8), lr=3e-4, twin_critics=True))
    assert cfg.to_dict() == {
        "hidden": [16, 8], "lr": 3e-4, "gamma": 0.95, "batch_size": 1024, "tau": 0.01,
        "grad_clip": 0.5, "grad_clip_mode": "global", "logit_penalty": 1e-3,
        "temperature": 1.0, "twin_critics": True, "policy_delay": 1,
        "critic_layer_norm": False, "bc_weight": 0.0}
    assert LearnerConfig(**cfg.to_dict()) == cfg
    for bad in (("wide",), None, 64):
        with pytest.raises(ValueError) as e:
            LearnerConfig(hidden=bad)
        assert str(e.value) == f"LearnerConfig.hidden: expected layer widths, got {bad!r}"


def test_default_learner_and_layer_norm_critic():
    """init_learner and act without a config: the paper's learner (64-64 ReLU networks);
    critic_layer_norm puts a LayerNorm after each hidden layer of the critic only."""
    key = jax.random.PRNGKey(0)
    state = init_learner(key, OBS_DIM)
    assert state.cfg == LearnerConfig()
    shapes = jax.tree.map(lambda x: x.shape, state.actor_params)["params"]["MLP_0"]
    assert shapes == {"Dense_0": {"bias": (64,), "kernel": (OBS_DIM, 64)},
                      "Dense_1": {"bias": (64,), "kernel": (64, 64)},
                      "Dense_2": {"bias": (5,), "kernel": (64, 5)}}
    obs = jnp.ones((2, OBS_DIM))
    np.testing.assert_allclose(
        np.asarray(act(state.actor_params, obs, key, False)),
        np.asarray(jax.nn.softmax(actor_logits(LearnerConfig(), state.actor_params, obs))),
        rtol=1e-6)
    ln = init_learner(key, OBS_DIM, LearnerConfig(hidden=(8, 8), critic_layer_norm=True))
    critic = ln.critic_params["params"]["MLP_0"]
    assert {k for k in critic if k.startswith("LayerNorm")} == {"LayerNorm_0", "LayerNorm_1"}
    assert critic["LayerNorm_0"]["scale"].shape == (8,)
    assert not any(k.startswith("LayerNorm") for k in ln.actor_params["params"]["MLP_0"])


def test_act_explores_at_the_configured_temperature():
    cfg = LearnerConfig(hidden=(3,), batch_size=3, temperature=0.25)
    state = init_learner(jax.random.PRNGKey(0), OBS_DIM, cfg)
    obs, key = jnp.ones((2, OBS_DIM)), jax.random.PRNGKey(7)
    logits = actor_logits(cfg, state.actor_params, obs)
    g = np.asarray(jax.random.gumbel(key, logits.shape, jnp.float32))
    z = (np.asarray(logits) + g) / 0.25
    want = np.exp(z - z.max(-1, keepdims=True))
    np.testing.assert_allclose(np.asarray(act(state.actor_params, obs, key, True, cfg)),
                               want / want.sum(-1, keepdims=True), rtol=1e-5)


def test_per_variable_clip_below_unit_norm():
    """A gradient of norm 0.8 with a clip of 0.5: scaled to norm 0.5 (by 0.5 / 0.8)."""
    from mixreplay.agent.ddpg import clip_by_norm_per_variable

    g = {"bias": jnp.array([0.48, 0.64])}  # norm 0.8
    out, _ = clip_by_norm_per_variable(0.5).update(g, optax.EmptyState())
    np.testing.assert_allclose(np.asarray(out["bias"]), [0.3, 0.4], rtol=1e-6)


def test_first_q_is_the_first_twin_and_td3_updates_are_those_of_both_twins_bit_for_bit(
        monkeypatch):
    """The actor's loss evaluates the first critic alone (`first_q`): the same values
    bit for bit as evaluating both twins and taking the first, so a TD3 learner's
    parameters after a few updates are exactly those of that longer form."""
    from mixreplay.agent import ddpg
    from mixreplay.tasks.spec import ActionSpec

    box = ActionSpec("box", 2, (-1.0, -2.0), (1.0, 2.0))
    cfg = LearnerConfig(hidden=(64, 64), batch_size=256, lr=3e-4, gamma=0.99, tau=0.005,
                        grad_clip=1e9, logit_penalty=0.0, twin_critics=True,
                        policy_delay=2, box_target_noise=0.2)
    rng = np.random.default_rng(3)
    n = cfg.batch_size
    batch = Transition(
        obs=jnp.asarray(rng.normal(size=(n, 8)), jnp.float32),
        action=jnp.asarray(rng.uniform(-1, 1, size=(n, 2)), jnp.float32),
        reward=jnp.asarray(rng.normal(size=n), jnp.float32),
        next_obs=jnp.asarray(rng.normal(size=(n, 8)), jnp.float32),
        terminated=jnp.asarray(rng.uniform(size=n) < 0.1),
        truncated=jnp.zeros(n, bool),
        source=jnp.full(n, SOURCE_SELF, jnp.int8),
    )
    state = init_learner(jax.random.PRNGKey(0), 8, cfg, box)
    for single in (False, True):
        c = dataclasses.replace(cfg, twin_critics=not single)
        params = init_learner(jax.random.PRNGKey(0), 8, c, box).critic_params
        np.testing.assert_array_equal(
            jax.jit(ddpg.first_q, static_argnums=0)(c, params, batch.obs, batch.action),
            jax.jit(lambda p, o, a, c=c: ddpg.q_values(c, p, o, a)[0])(params, batch.obs,
                                                                      batch.action))

    def run(s):
        step = jax.jit(lambda s, b, k: ddpg.update(s, b, k))  # traced anew each run
        for k in range(4):  # two critic-only updates and two actor steps
            s, _ = step(s, batch, jax.random.PRNGKey(10 + k))
        program = str(jax.make_jaxpr(lambda s: ddpg.update(s, batch, jax.random.PRNGKey(0)))(
            state))
        return s, program

    ours, ours_program = run(state)
    monkeypatch.setattr(ddpg, "first_q", lambda c, p, o, a: ddpg.q_values(c, p, o, a)[0])
    both, both_program = run(state)
    assert ours_program != both_program  # the longer form is another program
    for a, b in zip(jax.tree.leaves(ours), jax.tree.leaves(both), strict=True):
        assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
