"""DDPG for one agent, with one actor per kind of action space (`tasks.spec.ActionSpec`).

- 'keys' (ObstacleNav's 5-vector): openai/maddpg's learner. With one agent it is DDPG
  whose actor emits logits and acts with a Gumbel-softmax sample of them. Every default
  here is openai/maddpg's (docs/specification.md §5); the paper's learner is
  `LearnerConfig()`.
- 'box' (a continuous `Box`): the DDPG/TD3 actor, tanh-squashed to the bounds, acting
  with Gaussian exploration noise (`box_noise`) and, with `box_target_noise`, TD3's
  target policy smoothing.

The other options (twin critics with delayed actor updates, LayerNorm critics, a
Q-filtered behaviour-cloning loss on demonstrations) serve both kinds; they go beyond
the paper and are off by default. The action space is a static part of the learner's
state (`LearnerState.action`), given to `init_learner`.

Reading order, CleanRL style: `init_learner`, then `update` (critic step, actor step,
Polyak targets), then `act`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Literal

import jax
import jax.numpy as jnp
import optax
from flax import struct

from mixreplay.agent.networks import Actor, Critic
from mixreplay.data.transition import SOURCE_DEMO, Transition
from mixreplay.rng import fast_key
from mixreplay.tasks.spec import KEYS_ACTION, ActionSpec

Params = Any


@dataclasses.dataclass(frozen=True)
class LearnerConfig:
    """Hyper-parameters of the learner (defaults: openai/maddpg, the paper's learner)."""

    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the actor and the critic (ReLU)."""
    lr: float = 1e-2
    """Adam learning rate of the actor and the critic."""
    gamma: float = 0.95
    """Discount factor."""
    batch_size: int = 1024
    """Transitions per gradient update."""
    tau: float = 0.01
    """Polyak rate of the target networks: target <- (1 - tau) * target + tau * online."""
    grad_clip: float = 0.5
    """Gradient-norm clip of each network's update (see grad_clip_mode)."""
    grad_clip_mode: Literal["global", "per_variable"] = "global"
    """'global': clip the norm of all of a network's gradients together; 'per_variable':
    clip each variable's (kernel, bias) gradient norm on its own, as openai/maddpg's
    tf.clip_by_norm per variable."""
    logit_penalty: float = 1e-3
    """Weight of mean(logits^2) in the actor loss."""
    temperature: float = 1.0
    """Gumbel-softmax temperature of the actor's samples."""
    twin_critics: bool = False
    """TD3: two critics, the target is the minimum of the two target critics (beyond the paper)."""
    policy_delay: int = 1
    """TD3: update the actor and the targets every this many critic updates (1 = every update)."""
    critic_layer_norm: bool = False
    """RLPD: LayerNorm after every hidden layer of the critic (beyond the paper)."""
    bc_weight: float = 0.0
    """Nair et al. 2018: weight of the Q-filtered behaviour-cloning loss on demonstration samples
    (0 = off, the paper)."""
    box_noise: float = 0.1
    """Box actions: std of the Gaussian exploration noise while training, as a fraction of
    each component's half-range (TD3: 0.1)."""
    box_target_noise: float = 0.0
    """Box actions: TD3's target policy smoothing, std of the noise added to the target
    actor's action, as a fraction of the half-range (0 = DDPG; TD3: 0.2)."""
    box_target_noise_clip: float = 0.5
    """Box actions: the smoothing noise is clipped to +- this fraction of the half-range
    (TD3: 0.5)."""

    def __post_init__(self) -> None:
        # The CLI and TOML give lists of numbers; the networks need a tuple of ints.
        try:
            widths = tuple(int(h) for h in self.hidden)
        except (TypeError, ValueError):
            raise ValueError(
                f"LearnerConfig.hidden: expected layer widths, got {self.hidden!r}"
            ) from None
        if any(w != h for w, h in zip(widths, self.hidden, strict=True)):
            raise ValueError(f"LearnerConfig.hidden: widths must be integers, got {self.hidden!r}")
        object.__setattr__(self, "hidden", widths)

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        checks = {
            "hidden": len(self.hidden) >= 1 and all(int(h) >= 1 for h in self.hidden),
            "lr": self.lr > 0,
            "gamma": 0 <= self.gamma <= 1,
            "batch_size": self.batch_size >= 1,
            "tau": 0 < self.tau <= 1,
            "grad_clip": self.grad_clip > 0,
            "grad_clip_mode": self.grad_clip_mode in ("global", "per_variable"),
            "logit_penalty": self.logit_penalty >= 0,
            "temperature": self.temperature > 0,
            "policy_delay": self.policy_delay >= 1,
            "bc_weight": self.bc_weight >= 0,
            "box_noise": self.box_noise >= 0,
            "box_target_noise": self.box_target_noise >= 0,
            "box_target_noise_clip": self.box_target_noise_clip >= 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"LearnerConfig.{name}: invalid value {getattr(self, name)!r}")

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python view (for metadata and JSON). The Box actor's fields appear only
        when one differs from its default, so a keys learner's view is the paper's."""
        d = dataclasses.asdict(self)
        d["hidden"] = [int(h) for h in self.hidden]
        if all(d[k] == f.default for f in dataclasses.fields(self)
               for k in (f.name,) if k in BOX_FIELDS):
            for k in BOX_FIELDS:
                d.pop(k)
        return d


BOX_FIELDS = ("box_noise", "box_target_noise", "box_target_noise_clip")
"""The LearnerConfig fields of the Box actor alone."""


@struct.dataclass
class LearnerState:
    """Everything the learner carries between updates (a pytree; `cfg` is static)."""

    actor_params: Params
    critic_params: Params  # single critic, or stacked (2, ...) leaves when twin_critics
    target_actor_params: Params
    target_critic_params: Params
    actor_opt_state: optax.OptState
    critic_opt_state: optax.OptState
    step: jax.Array  # () int32, updates done
    cfg: LearnerConfig = struct.field(pytree_node=False)
    action: ActionSpec = struct.field(pytree_node=False, default=KEYS_ACTION)


def _actor(cfg: LearnerConfig, action: ActionSpec = KEYS_ACTION) -> Actor:
    return Actor(tuple(cfg.hidden), action.dim)


def _critic(cfg: LearnerConfig) -> Critic:
    return Critic(tuple(cfg.hidden), cfg.critic_layer_norm)


def clip_by_norm_per_variable(max_norm: float) -> optax.GradientTransformation:
    """Scale each leaf whose L2 norm exceeds `max_norm` down to it (tf.clip_by_norm per
    variable; optax has global-norm, element-wise and unit-wise clipping, not this)."""

    def clip_leaf(g: jax.Array) -> jax.Array:
        norm = jnp.sqrt(jnp.sum(jnp.square(g)))
        return jnp.where(norm > max_norm, g * (max_norm / jnp.maximum(norm, 1e-30)), g)

    return optax.stateless(lambda updates, params=None: jax.tree.map(clip_leaf, updates))


def _optimizer(cfg: LearnerConfig) -> optax.GradientTransformation:
    if cfg.grad_clip_mode == "per_variable":
        clip = clip_by_norm_per_variable(cfg.grad_clip)
    else:
        clip = optax.clip_by_global_norm(cfg.grad_clip)
    return optax.chain(clip, optax.adam(cfg.lr))


def gumbel_softmax(key: jax.Array, logits: jax.Array, temperature: float = 1.0) -> jax.Array:
    """softmax((logits + Gumbel noise) / temperature): openai/maddpg's SoftCategorical sample.

    The noise is `jax.random.gumbel(key, ...)` bit for bit, drawn through `fast_key`.
    """
    g = jax.random.gumbel(fast_key(key), logits.shape, logits.dtype)
    return jax.nn.softmax((logits + g) / temperature, axis=-1)


def actor_logits(cfg: LearnerConfig, actor_params: Params, obs: jax.Array,
                 action: ActionSpec = KEYS_ACTION) -> jax.Array:
    """The actor network's outputs for `obs` (..., obs_dim) -> (..., action.dim): the
    logits of a keys actor, the pre-tanh values of a Box actor."""
    return _actor(cfg, action).apply(actor_params, obs)


def squash(action: ActionSpec, outputs: jax.Array) -> jax.Array:
    """A Box actor's action: low + (tanh(outputs) + 1) / 2 * (high - low)."""
    low = jnp.asarray(action.low, jnp.float32)
    high = jnp.asarray(action.high, jnp.float32)
    return low + (jnp.tanh(outputs) + 1.0) * 0.5 * (high - low)


def _half_range(action: ActionSpec) -> jax.Array:
    return 0.5 * (jnp.asarray(action.high, jnp.float32) - jnp.asarray(action.low, jnp.float32))


def _clip_to_box(action: ActionSpec, a: jax.Array) -> jax.Array:
    return jnp.clip(a, jnp.asarray(action.low, jnp.float32), jnp.asarray(action.high, jnp.float32))


def policy_action(cfg: LearnerConfig, actor_params: Params, obs: jax.Array,
                  action: ActionSpec = KEYS_ACTION) -> jax.Array:
    """The deterministic action: softmax(logits) (keys) or the squashed output (box)."""
    outputs = actor_logits(cfg, actor_params, obs, action)
    if action.kind == "keys":
        return jax.nn.softmax(outputs, axis=-1)
    return squash(action, outputs)


def q_values(cfg: LearnerConfig, critic_params: Params, obs: jax.Array, action: jax.Array):
    """Q(s, a) of every critic: shape (num_critics, ...)."""
    critic = _critic(cfg)
    if cfg.twin_critics:
        return jax.vmap(critic.apply, in_axes=(0, None, None))(critic_params, obs, action)
    return critic.apply(critic_params, obs, action)[None]


def first_q(cfg: LearnerConfig, critic_params: Params, obs: jax.Array, action: jax.Array):
    """Q(s, a) of the first critic alone: `q_values(...)[0]` without the second twin's
    products (the actor's loss needs only the first)."""
    if cfg.twin_critics:
        critic_params = jax.tree.map(lambda leaf: leaf[0], critic_params)
    return _critic(cfg).apply(critic_params, obs, action)


def init_learner(key: jax.Array, obs_dim: int, cfg: LearnerConfig | None = None,
                 action: ActionSpec = KEYS_ACTION) -> LearnerState:
    """A fresh learner for actions `action`: random networks, targets equal to them,
    fresh Adam states."""
    cfg = LearnerConfig() if cfg is None else cfg
    cfg.validate()
    return _init_learner(key, obs_dim, cfg, action)


@functools.partial(jax.jit, static_argnums=(1, 2, 3))
def _init_learner(key: jax.Array, obs_dim: int, cfg: LearnerConfig,
                  action_spec: ActionSpec = KEYS_ACTION) -> LearnerState:
    # One program instead of a few dozen small ones run one by one (each compiled on
    # its first use in a process); the same values bit for bit.
    key_actor, key_critic = jax.random.split(key)
    obs = jnp.zeros((1, obs_dim), jnp.float32)
    action = jnp.zeros((1, action_spec.dim), jnp.float32)
    actor_params = _actor(cfg, action_spec).init(key_actor, obs)
    if cfg.twin_critics:
        critic_params = jax.vmap(lambda k: _critic(cfg).init(k, obs, action))(
            jax.random.split(key_critic, 2)
        )
    else:
        critic_params = _critic(cfg).init(key_critic, obs, action)
    opt = _optimizer(cfg)
    return LearnerState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_actor_params=actor_params,
        target_critic_params=critic_params,
        actor_opt_state=opt.init(actor_params),
        critic_opt_state=opt.init(critic_params),
        step=jnp.int32(0),
        cfg=cfg,
        action=action_spec,
    )


def td_target(
    cfg: LearnerConfig,
    target_actor_params: Params,
    target_critic_params: Params,
    batch: Transition,
    key: jax.Array,
    action: ActionSpec = KEYS_ACTION,
) -> jax.Array:
    """r + gamma * (1 - terminated) * Q'(s', a'), a' ~ Gumbel-softmax of the target actor
    (keys), or the target actor's action with TD3's clipped smoothing noise (box).

    Truncated transitions bootstrap as usual: only a terminal step ends the return.
    """
    next_outputs = actor_logits(cfg, target_actor_params, batch.next_obs, action)
    if action.kind == "keys":
        next_action = gumbel_softmax(key, next_outputs, cfg.temperature)
    else:
        next_action = squash(action, next_outputs)
        if cfg.box_target_noise > 0:
            half = _half_range(action)
            noise = jax.random.normal(fast_key(key), next_action.shape) * (
                cfg.box_target_noise * half)
            clip = cfg.box_target_noise_clip * half
            next_action = _clip_to_box(action, next_action + jnp.clip(noise, -clip, clip))
    next_q = jnp.min(q_values(cfg, target_critic_params, batch.next_obs, next_action), axis=0)
    not_done = 1.0 - batch.terminated.astype(jnp.float32)
    return batch.reward + cfg.gamma * not_done * next_q


def polyak(target: Params, online: Params, tau: float) -> Params:
    """(1 - tau) * target + tau * online, leaf by leaf."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


def update(
    state: LearnerState, batch: Transition, key: jax.Array, weights: jax.Array | None = None
) -> tuple[LearnerState, dict[str, jax.Array]]:
    """One gradient update of the critic, then the actor, then the Polyak targets.

    `batch` is a Transition with a leading batch axis. Metrics: critic_loss, actor_loss,
    q_mean, critic_grad_norm, actor_grad_norm, demo_fraction (of this batch).

    `weights` (B,), e.g. prioritised replay's importance weights, weight each sample's
    squared TD error in the critic's loss (mean of weight x error^2); with them the
    metrics also hold `td_abs` (B,), each sample's |TD error| before the update, the
    priority prioritised replay writes back: |Q(s, a) - target| of the single critic, or
    with twin critics max(|Q_1(s, a) - target|, |Q_2(s, a) - target|) against their shared
    clipped double-Q target. The larger of the two is the rule of Fujimoto, Meger & Precup
    (2020, LAP; their PER_TD3 and LAP_TD3): both critics are trained on every sampled
    transition, so a transition stays likely to be drawn while either critic is still
    wrong about it, where the first critic's error alone would under-sample what the
    second has not yet learnt.
    """
    cfg = state.cfg
    key_target, key_actor = jax.random.split(key)
    opt = _optimizer(cfg)

    # Critic: mean squared TD error against the (stopped) target.
    target = jax.lax.stop_gradient(
        td_target(cfg, state.target_actor_params, state.target_critic_params, batch, key_target,
                  state.action)
    )

    def critic_loss_fn(critic_params):
        q = q_values(cfg, critic_params, batch.obs, batch.action)
        return jnp.mean(jnp.sum(jnp.square(q - target[None]), axis=0)), jnp.mean(q[0])

    def weighted_critic_loss_fn(critic_params):
        q = q_values(cfg, critic_params, batch.obs, batch.action)
        squared = jnp.sum(jnp.square(q - target[None]), axis=0)
        loss, q_mean = jnp.mean(weights * squared), jnp.mean(q[0])
        if cfg.twin_critics:
            td = jnp.max(jnp.abs(q - target[None]), axis=0)
        else:
            td = jnp.abs(q[0] - target)
        return loss, (q_mean, td)

    td_abs = None
    if weights is None:
        (critic_loss, q_mean), critic_grads = jax.value_and_grad(
            critic_loss_fn, has_aux=True)(state.critic_params)
    else:
        (critic_loss, (q_mean, td_abs)), critic_grads = jax.value_and_grad(
            weighted_critic_loss_fn, has_aux=True)(state.critic_params)
    critic_updates, critic_opt_state = opt.update(
        critic_grads, state.critic_opt_state, state.critic_params
    )
    critic_params = optax.apply_updates(state.critic_params, critic_updates)

    # Actor: -Q(s, gumbel_softmax(logits)) + logit penalty, with the updated critic.
    is_demo = (batch.source == SOURCE_DEMO).astype(jnp.float32)

    space = state.action

    def actor_loss_fn(actor_params):
        logits = actor_logits(cfg, actor_params, batch.obs, space)
        if space.kind == "keys":
            action = gumbel_softmax(key_actor, logits, cfg.temperature)
        else:
            action = squash(space, logits)
        q = first_q(cfg, critic_params, batch.obs, action)
        loss = -jnp.mean(q) + cfg.logit_penalty * jnp.mean(jnp.square(logits))
        if cfg.bc_weight > 0:
            # Q-filter: imitate a demonstration only where the critic prefers it.
            policy_action = (jax.nn.softmax(logits, axis=-1) if space.kind == "keys"
                             else action)
            q_demo = q_values(cfg, critic_params, batch.obs, batch.action)[0]
            q_pi = q_values(cfg, critic_params, batch.obs, policy_action)[0]
            keep = is_demo * jax.lax.stop_gradient((q_demo > q_pi).astype(jnp.float32))
            bc = jnp.sum(jnp.square(policy_action - batch.action), axis=-1)
            loss = loss + cfg.bc_weight * jnp.sum(keep * bc) / jnp.maximum(jnp.sum(keep), 1.0)
        return loss

    def actor_step(_):
        loss, grads = jax.value_and_grad(actor_loss_fn)(state.actor_params)
        updates, opt_state = opt.update(grads, state.actor_opt_state, state.actor_params)
        params = optax.apply_updates(state.actor_params, updates)
        return (
            params,
            opt_state,
            polyak(state.target_actor_params, params, cfg.tau),
            polyak(state.target_critic_params, critic_params, cfg.tau),
            loss,
            optax.tree.norm(grads),
        )

    if cfg.policy_delay == 1:
        actor_out = actor_step(None)
    else:

        def skip(_):
            return (
                state.actor_params,
                state.actor_opt_state,
                state.target_actor_params,
                state.target_critic_params,
                jnp.float32(jnp.nan),
                jnp.float32(0.0),
            )

        actor_out = jax.lax.cond(
            (state.step + 1) % cfg.policy_delay == 0, actor_step, skip, None
        )
    actor_params, actor_opt_state, target_actor, target_critic, actor_loss, actor_gn = actor_out

    new_state = state.replace(
        actor_params=actor_params,
        critic_params=critic_params,
        target_actor_params=target_actor,
        target_critic_params=target_critic,
        actor_opt_state=actor_opt_state,
        critic_opt_state=critic_opt_state,
        step=state.step + 1,
    )
    metrics = {
        "critic_loss": critic_loss,
        "actor_loss": actor_loss,
        "q_mean": q_mean,
        "critic_grad_norm": optax.tree.norm(critic_grads),
        "actor_grad_norm": actor_gn,
        "demo_fraction": jnp.mean(is_demo),
    }
    if td_abs is not None:
        metrics["td_abs"] = jax.lax.stop_gradient(td_abs)
    return new_state, metrics


def act(
    params: Params,
    obs: jax.Array,
    key: jax.Array,
    explore: bool,
    cfg: LearnerConfig | None = None,
    action: ActionSpec = KEYS_ACTION,
) -> jax.Array:
    """The action vector the environment receives, shape (..., action.dim).

    `params` are the actor's parameters. Keys: explore=True gives a Gumbel-softmax sample
    of the logits (how MADDPG acts while training), explore=False softmax(logits), the
    deterministic action (no noise; `key` is unused); ObstacleNav takes this 5-vector as
    is: force = sensitivity * (a_right - a_left, a_up - a_down). Box: the squashed
    output, with explore=True plus Gaussian noise of std `box_noise` x the half-range,
    clipped to the bounds.
    """
    cfg = LearnerConfig() if cfg is None else cfg
    logits = actor_logits(cfg, params, obs, action)
    if action.kind == "box":
        a = squash(action, logits)
        if not explore:
            return a
        noise = jax.random.normal(fast_key(key), a.shape) * (cfg.box_noise * _half_range(action))
        return _clip_to_box(action, a + noise)
    if explore:
        return gumbel_softmax(key, logits, cfg.temperature)
    return jax.nn.softmax(logits, axis=-1)
