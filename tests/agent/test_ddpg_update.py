"""`update` against the algorithm written out a second time, step by step: the critic's
summed per-critic TD error, the actor's loss with the updated critic (logit penalty and
Nair et al.'s Q-filtered behaviour cloning), the TD3 policy delay, Polyak targets only
on actor steps, and every metric. Several updates in a row, so the step counter and the
optimiser states carry over."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from mixreplay.agent.ddpg import (
    LearnerConfig,
    actor_logits,
    clip_by_norm_per_variable,
    gumbel_softmax,
    init_learner,
    q_values,
    td_target,
    update,
)
from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF, Transition

OBS_DIM = 4
N = 5  # rows per batch; every demonstration pattern of the 5 rows is tried


def _optimizer(cfg):
    clip = (clip_by_norm_per_variable(cfg.grad_clip) if cfg.grad_clip_mode == "per_variable"
            else optax.clip_by_global_norm(cfg.grad_clip))
    return optax.chain(clip, optax.adam(cfg.lr))


def _reference(state, batch, key, acts):
    """One update as the docstring of `ddpg.update` describes it, written separately;
    `acts`: whether this is an actor step (static: the policy delay's schedule)."""
    cfg = state.cfg
    key_target, key_actor = jax.random.split(key)
    opt = _optimizer(cfg)
    y = td_target(cfg, state.target_actor_params, state.target_critic_params, batch, key_target)

    def critic_loss(params):  # each critic's mean squared TD error, summed over critics
        q = q_values(cfg, params, batch.obs, batch.action)
        return sum(jnp.mean((q[c] - y) ** 2) for c in range(q.shape[0]))

    c_loss, c_grads = jax.value_and_grad(critic_loss)(state.critic_params)
    c_upd, c_opt = opt.update(c_grads, state.critic_opt_state)
    critic = optax.apply_updates(state.critic_params, c_upd)
    demo = batch.source == SOURCE_DEMO

    def actor_loss(params):
        logits = actor_logits(cfg, params, batch.obs)
        q1 = q_values(cfg, critic, batch.obs, gumbel_softmax(key_actor, logits,
                                                             cfg.temperature))[0]
        loss = -q1.mean() + cfg.logit_penalty * (logits**2).mean()
        pi = jax.nn.softmax(logits)
        q_demo = q_values(cfg, critic, batch.obs, batch.action)[0]
        q_pi = q_values(cfg, critic, batch.obs, pi)[0]
        keep = jax.lax.stop_gradient(demo & (q_demo > q_pi))
        bc = jnp.where(keep, ((pi - batch.action) ** 2).sum(-1), 0.0).sum()
        return loss + cfg.bc_weight * bc / jnp.maximum(keep.sum(), 1), keep.sum()

    if acts:
        (a_loss, kept), a_grads = jax.value_and_grad(actor_loss, has_aux=True)(
            state.actor_params)
        a_upd, a_opt = opt.update(a_grads, state.actor_opt_state)
        actor = optax.apply_updates(state.actor_params, a_upd)
        mix = lambda t, o: jax.tree.map(lambda a, b: (1 - cfg.tau) * a + cfg.tau * b, t, o)  # noqa: E731
        targets = (mix(state.target_actor_params, actor),
                   mix(state.target_critic_params, critic))
        a_norm = optax.tree.norm(a_grads)
    else:
        kept = jnp.int32(0)
        a_loss, a_opt, actor, a_norm = np.nan, state.actor_opt_state, state.actor_params, 0.0
        targets = (state.target_actor_params, state.target_critic_params)
    q_first = q_values(cfg, state.critic_params, batch.obs, batch.action)[0]
    metrics = {"critic_loss": c_loss, "actor_loss": a_loss, "q_mean": q_first.mean(),
               "critic_grad_norm": optax.tree.norm(c_grads), "actor_grad_norm": a_norm,
               "demo_fraction": demo.mean()}
    params = {"actor": actor, "critic": critic, "target_actor": targets[0],
              "target_critic": targets[1], "actor_opt": a_opt, "critic_opt": c_opt}
    return params, metrics, kept


def _params(s):
    return {"actor": s.actor_params, "critic": s.critic_params,
            "target_actor": s.target_actor_params, "target_critic": s.target_critic_params,
            "actor_opt": s.actor_opt_state, "critic_opt": s.critic_opt_state}


def _batch(rng, demo_rows):
    return Transition(
        obs=jnp.asarray(rng.normal(size=(N, OBS_DIM)), jnp.float32),
        action=jnp.asarray(rng.dirichlet(np.ones(5) * 0.3, size=N), jnp.float32),
        reward=jnp.asarray(rng.uniform(-2, 0, N), jnp.float32),
        next_obs=jnp.asarray(rng.normal(size=(N, OBS_DIM)), jnp.float32),
        terminated=jnp.asarray(rng.uniform(size=N) < 0.3),
        truncated=jnp.asarray(rng.uniform(size=N) < 0.3),
        source=jnp.asarray([SOURCE_DEMO if d else SOURCE_SELF for d in demo_rows], jnp.int8),
    )


CONFIGS = {
    "paper": LearnerConfig(hidden=(8,), batch_size=N, lr=0.05, tau=0.2),
    # every option beyond the paper at once, a policy delay of 3 (not 2, where counting the
    # steps from 0 or from 1 would agree), other temperature, penalty, discount and clip
    "td3_bc_layer_norm": LearnerConfig(hidden=(8, 8), batch_size=N, lr=0.05, tau=0.2,
                                       twin_critics=True, policy_delay=3, bc_weight=0.7,
                                       critic_layer_norm=True, grad_clip_mode="per_variable",
                                       temperature=0.6, logit_penalty=0.05, gamma=0.8,
                                       grad_clip=5.0),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_update_equals_the_algorithm_written_out(name):
    cfg = CONFIGS[name]
    step, reference = jax.jit(update), jax.jit(_reference, static_argnums=3)
    state = init_learner(jax.random.PRNGKey(1), OBS_DIM, cfg)
    n_critics = 2 if cfg.twin_critics else 1
    if cfg.twin_critics:  # the two critics' leaves stacked (2, ...)
        assert {x.shape[0] for x in jax.tree.leaves(state.critic_params)} == {2}
    assert q_values(cfg, state.critic_params, jnp.zeros((3, OBS_DIM)),
                    jnp.zeros((3, 5))).shape == (n_critics, 3)
    rng = np.random.default_rng(2)
    kept, acted = set(), []
    # every demonstration pattern of the rows, one update each, the state carried over
    for i, demo_rows in enumerate(itertools.product([False, True], repeat=N)):
        batch, key = _batch(rng, demo_rows), jax.random.PRNGKey(100 + i)
        acts = (i + 1) % cfg.policy_delay == 0
        want, want_metrics, n_kept = reference(state, batch, key, acts)
        new, metrics = step(state, batch, key)
        assert set(metrics) == set(want_metrics)
        for k, v in want_metrics.items():
            np.testing.assert_allclose(float(metrics[k]), float(v), rtol=2e-5, atol=1e-6,
                                       err_msg=f"{name} update {i}: {k}")
        for part, tree in want.items():
            for a, b in zip(jax.tree.leaves(tree), jax.tree.leaves(_params(new)[part]),
                            strict=True):
                np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=2e-5, atol=1e-6,
                                           err_msg=f"{name} update {i}: {part}")
        assert int(new.step) == i + 1
        acted.append(not np.isnan(float(metrics["actor_loss"])))
        kept.add(min(int(n_kept), 2))
        state = new
    assert acted == [(i + 1) % cfg.policy_delay == 0 for i in range(2**N)]
    if cfg.bc_weight > 0:  # the Q-filter kept no row, one row, and several, somewhere
        assert kept == {0, 1, 2}
