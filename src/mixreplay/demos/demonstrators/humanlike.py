"""A human-like demonstrator: steers by sight at the keyboard, not along a plan.

The model of one person at the keys, per 10 fps step (the recorder's rate):

- **Sight, not a plan.** The person heads straight for the goal. An obstacle is only
  dealt with once it is close (its edge within `sight_distance` of the agent) and in
  the way (its disk, grown by the agent's radius and a small margin, crosses the line
  to the goal): the person then aims at the tangent of that disk on the side it was
  first seen from, keeping that side until the obstacle no longer blocks.
- **Reaction delay.** What the keys answer to is the screen of D steps ago, D drawn per
  episode uniformly from `delay_min..delay_max`. Simple visual reaction time of adults
  is about 200-250 ms (the classic result of the reaction-time literature since Donders
  and Luce's monograph on response times; reviews put the mean near 0.2-0.25 s for a
  light and longer for choices), i.e. 2-3 steps at 10 fps.
- **Overshoot.** The person knows which keys they pressed since the stale view and
  predicts where that has taken the agent (the same contact-free mental model as the
  path follower's), but only part way: the perceived state is the stale one moved
  (1 - overshoot) of the way to the prediction. With overshoot > 0 turns and the goal
  are reacted to late and the agent sails past them, as under-anticipation of one's
  own motion under a delay does.
- **Key holds.** A key combination, once pressed, stays down at least `min_hold` steps
  (a deliberate key press lasts ~100-200 ms, in the keystroke-dynamics literature), and
  each further step the person keeps it with probability `stickiness` even when the view
  asks for a change (people hold keys longer than a controller would).
- **Wrong turns and corrections.** With probability `wrong_turn` per step the person
  swerves 90 degrees to a random side for `wrong_turn_steps` steps (a wrong key, or a
  misread of the layout) before correcting, about one reaction time later.
- **Keys.** Per axis, the key that closes the gap between the (perceived) velocity and
  the fastest velocity binary keys can hold towards the aim point, none inside
  `deadband` (the same rule as the path follower of `path_follower.py`).

The numbers for delay and holds come from the literature cited in words above; wrong
turns, stickiness and the deadband have no published value for this task and are
meant to be fitted to a recording (`calibrate.py`). Every parameter is a traced value
in the rollout, so a calibration search does not recompile.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mixreplay.env import core
from mixreplay.env.core import EnvParams
from mixreplay.options import ConfigError

MAX_DELAY = 8
"""Largest reaction delay in steps (the length of the view history)."""
CLEARANCE_MARGIN = 0.03
"""Extra room (world units) the person leaves around an obstacle when going round it."""


@dataclass(frozen=True)
class HumanLikeSettings:
    """How the human-like demonstrator plays."""

    delay_min: int = 2
    """Shortest reaction delay in steps, drawn per episode (2 steps = 200 ms at 10 fps)."""
    delay_max: int = 3
    """Longest reaction delay in steps, drawn per episode (3 steps = 300 ms at 10 fps)."""
    overshoot: float = 0.2
    """Part of the motion since the stale view the person fails to predict (0: predicts
    it from the keys pressed since, 1: acts on the stale view)."""
    min_hold: int = 2
    """Fewest steps a key combination stays pressed once chosen."""
    stickiness: float = 0.1
    """Probability per step of keeping the keys although the view asks for a change."""
    wrong_turn: float = 0.02
    """Probability per step of starting a wrong turn (a 90-degree swerve)."""
    wrong_turn_steps: int = 3
    """Steps a wrong turn lasts before the person corrects it."""
    sight_distance: float = 0.3
    """Gap (world units) between the agent's and an obstacle's edge under which the
    person steers round the obstacle if it is in the way."""
    deadband: float = 0.3
    """Velocity error on an axis below which no key is pressed on it."""

    def validate(self) -> None:
        """Raise ConfigError naming the first out-of-range field."""
        for name in ("delay_min", "delay_max", "min_hold", "wrong_turn_steps"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool):
                raise ConfigError(f"{name}: must be an integer, got {v!r}")
        if not 0 <= self.delay_min <= self.delay_max <= MAX_DELAY:
            raise ConfigError(
                f"delay_min: need 0 <= delay_min <= delay_max <= {MAX_DELAY}, got "
                f"{self.delay_min!r} and delay_max {self.delay_max!r}"
            )
        if self.min_hold < 1:
            raise ConfigError(f"min_hold: must be >= 1, got {self.min_hold!r}")
        if self.wrong_turn_steps < 1:
            raise ConfigError(f"wrong_turn_steps: must be >= 1, got {self.wrong_turn_steps!r}")
        for name in ("overshoot", "stickiness", "wrong_turn"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0.0 <= v <= 1.0):
                raise ConfigError(f"{name}: must be in [0, 1], got {v!r}")
        if self.stickiness >= 1.0:
            raise ConfigError(f"stickiness: must be < 1, got {self.stickiness!r}")
        if not (isinstance(self.sight_distance, int | float) and self.sight_distance >= 0):
            raise ConfigError(f"sight_distance: must be >= 0, got {self.sight_distance!r}")
        if not (isinstance(self.deadband, int | float) and self.deadband >= 0):
            raise ConfigError(f"deadband: must be >= 0, got {self.deadband!r}")


class Traced(NamedTuple):
    """The settings as arrays (a pytree), so they can vary without recompiling."""

    delay_min: jax.Array
    delay_max: jax.Array
    overshoot: jax.Array
    min_hold: jax.Array
    stickiness: jax.Array
    wrong_turn: jax.Array
    wrong_turn_steps: jax.Array
    sight_distance: jax.Array
    deadband: jax.Array


def traced(settings: HumanLikeSettings) -> Traced:
    """The settings as scalar arrays (ints as int32, the rest float32)."""
    ints = {"delay_min", "delay_max", "min_hold", "wrong_turn_steps"}
    return Traced(**{
        f: jnp.asarray(getattr(settings, f), jnp.int32 if f in ints else jnp.float32)
        for f in Traced._fields
    })


def stack(settings: list[HumanLikeSettings]) -> Traced:
    """Many settings as one batched Traced (leading axis), for a vmapped search."""
    return jax.tree.map(lambda *x: jnp.stack(x), *(traced(s) for s in settings))


# ----------------------------------------------------------------------------- policy


def _aim(pos, goal, obstacles, blocker, side, hp: Traced, params: EnvParams):
    """Direction the person steers to, and the (blocker, side) memory."""
    to_goal = goal - pos
    dist_goal = jnp.linalg.norm(to_goal)
    u = to_goal / jnp.maximum(dist_goal, 1e-9)
    rel = obstacles - pos  # (n, 2)
    dist = jnp.linalg.norm(rel, axis=-1)
    along = rel @ u
    lateral = u[0] * rel[:, 1] - u[1] * rel[:, 0]  # > 0: obstacle left of the goal line
    clear = params.obstacle_radius + params.agent_radius + CLEARANCE_MARGIN
    near = dist - params.obstacle_radius - params.agent_radius < hp.sight_distance
    blocking = near & (along > 0) & (along < dist_goal) & (jnp.abs(lateral) < clear)
    any_block = jnp.any(blocking)
    nearest = jnp.argmin(jnp.where(blocking, dist, jnp.inf))
    new_side = jnp.where(lateral[nearest] >= 0, 1.0, -1.0)
    side = jnp.where(any_block & (nearest == blocker), side, new_side)
    blocker = jnp.where(any_block, nearest, -1)
    r = rel[nearest]
    d = jnp.maximum(dist[nearest], 1e-9)
    alpha = jnp.arcsin(jnp.clip(clear / d, 0.0, 1.0))
    # Pass on the side away from the obstacle: rotate towards the tangent point.
    angle = jnp.arctan2(r[1], r[0]) - side * alpha
    around = jnp.stack([jnp.cos(angle), jnp.sin(angle)])
    return jnp.where(any_block, around, u), blocker, side


def _press(direction, vel, hp: Traced, params: EnvParams):
    """Per-axis keys (-1, 0, 1) closing the gap to the fastest velocity along `direction`."""
    v_axis = params.sensitivity * params.dt / (params.damping * params.agent_mass)
    v_star = direction * v_axis / jnp.maximum(jnp.max(jnp.abs(direction)), 1e-9)
    err = v_star - vel
    return jnp.where(jnp.abs(err) > hp.deadband, jnp.sign(err), 0.0).astype(jnp.int32)


def _predict(pos, vel, presses, delay, params: EnvParams):
    """Roll (pos, vel) over the last `delay` rows of `presses`, without contacts."""
    n = presses.shape[0]

    def body(i, pv):
        p, v = pv
        active = i < delay
        press = presses[jnp.clip(n - delay + i, 0, n - 1)].astype(jnp.float32)
        v2 = v * (1.0 - params.damping) + params.sensitivity * press / params.agent_mass * params.dt
        p2 = p + v2 * params.dt
        return jnp.where(active, p2, p), jnp.where(active, v2, v)

    return jax.lax.fori_loop(0, n, body, (pos, vel))


def press_to_action(press: jax.Array) -> jax.Array:
    """The keyboard 5-vector of axis presses (ax, ay)."""
    ax, ay = press[..., 0], press[..., 1]
    return jnp.stack([(ax == 0) & (ay == 0), ax < 0, ax > 0, ay < 0, ay > 0],
                     axis=-1).astype(jnp.float32)


def episode(key, state0, hp: Traced, params: EnvParams):
    """Play one layout for max_steps steps: (obs, action, reward, next_obs, terminated,
    truncated, mask), the mask marking the steps of the episode."""
    key_delay, key_steps = jax.random.split(key)
    delay = jax.random.randint(key_delay, (), hp.delay_min, hp.delay_max + 1)
    h = MAX_DELAY + 1
    hist_pos = jnp.repeat(state0.agent_pos[None], h, axis=0)  # last row: now
    hist_vel = jnp.repeat(state0.agent_vel[None], h, axis=0)
    hist_press = jnp.zeros((MAX_DELAY, 2), jnp.int32)  # last row: the latest keys
    carry0 = (state0, hist_pos, hist_vel, hist_press, jnp.zeros(2, jnp.int32), hp.min_hold,
              jnp.int32(0), jnp.zeros(2), jnp.int32(-1), jnp.float32(1.0), jnp.bool_(False))

    def body(carry, step_key):
        state, hpos, hvel, hpress, keys, held, wrong_left, wrong_dir, blocker, side, done = carry
        k_wrong, k_side, k_stick, k_env = jax.random.split(step_key, 4)
        seen_pos, seen_vel = hpos[h - 1 - delay], hvel[h - 1 - delay]
        pred_pos, pred_vel = _predict(seen_pos, seen_vel, hpress, delay, params)
        pos = seen_pos + (1.0 - hp.overshoot) * (pred_pos - seen_pos)
        vel = seen_vel + (1.0 - hp.overshoot) * (pred_vel - seen_vel)
        direction, blocker, side = _aim(pos, state.goal_pos, state.obstacle_pos, blocker,
                                        side, hp, params)
        start_wrong = (wrong_left == 0) & (jax.random.uniform(k_wrong) < hp.wrong_turn)
        turn = jnp.where(jax.random.uniform(k_side) < 0.5, 1.0, -1.0)
        swerve = jnp.stack([-direction[1], direction[0]]) * turn
        wrong_dir = jnp.where(start_wrong, swerve, wrong_dir)
        wrong_left = jnp.where(start_wrong, hp.wrong_turn_steps, wrong_left)
        direction = jnp.where(wrong_left > 0, wrong_dir, direction)
        wrong_left = jnp.maximum(wrong_left - 1, 0)
        press = _press(direction, vel, hp, params)
        wants = jnp.any(press != keys)
        may = (held >= hp.min_hold) & (jax.random.uniform(k_stick) >= hp.stickiness)
        keys_new = jnp.where(wants & may, press, keys)
        held = jnp.where(jnp.all(keys_new == keys), held + 1, 1)
        action = press_to_action(keys_new)
        obs = core.get_obs(state)
        obs2, state2, reward, term, trunc, _ = core.step(k_env, state, action, params)
        hpos = jnp.concatenate([hpos[1:], state2.agent_pos[None]])
        hvel = jnp.concatenate([hvel[1:], state2.agent_vel[None]])
        hpress = jnp.concatenate([hpress[1:], keys_new[None]])
        out = (obs, action, reward, obs2, term, trunc, ~done)
        done2 = done | term | trunc
        return (state2, hpos, hvel, hpress, keys_new, held, wrong_left, wrong_dir, blocker, side,
                done2), out

    _, out = jax.lax.scan(body, carry0, jax.random.split(key_steps, params.max_steps))
    return out


@partial(jax.jit, static_argnums=4)
def rollout_traced(seed, layout_index, states, hp: Traced, params: EnvParams):
    """vmap of `episode` over layouts; layout i's keys come from fold_in(PRNGKey(seed), i)."""
    root = jax.random.PRNGKey(seed)
    keys = jax.vmap(lambda i: jax.random.fold_in(root, i))(layout_index)
    return jax.vmap(lambda k, s: episode(k, s, hp, params))(keys, states)


def rollout(seed, layout_index, states, waypoints, settings: HumanLikeSettings,
            params: EnvParams):
    """The `path_follower.generate` rollout hook (the plan's waypoints are not looked at)."""
    del waypoints
    return rollout_traced(seed, layout_index, states, traced(settings), params)


# ----------------------------------------------------------------------------- random keys


@dataclass(frozen=True)
class RandomKeySettings:
    """How the random-keys demonstrator plays."""

    mean_hold: float = 3.0
    """Mean steps a uniformly drawn key combination is held (geometric; 1: redraw each step)."""

    def validate(self) -> None:
        """Raise ConfigError naming the first out-of-range field."""
        if not (isinstance(self.mean_hold, int | float) and self.mean_hold >= 1.0):
            raise ConfigError(f"mean_hold: must be >= 1, got {self.mean_hold!r}")


def _random_episode(key, state0, mean_hold, params: EnvParams):
    def body(carry, step_key):
        state, keys, done = carry
        k_new, k_pick, k_env = jax.random.split(step_key, 3)
        redraw = (state.time == 0) | (jax.random.uniform(k_new) < 1.0 / mean_hold)
        keys = jnp.where(redraw, jax.random.randint(k_pick, (2,), -1, 2), keys)
        action = press_to_action(keys)
        obs = core.get_obs(state)
        obs2, state2, reward, term, trunc, _ = core.step(k_env, state, action, params)
        return (state2, keys, done | term | trunc), (obs, action, reward, obs2, term, trunc,
                                                     ~done)

    carry0 = (state0, jnp.zeros(2, jnp.int32), jnp.bool_(False))
    _, out = jax.lax.scan(body, carry0, jax.random.split(key, params.max_steps))
    return out


@partial(jax.jit, static_argnums=4)
def _random_rollout(seed, layout_index, states, mean_hold, params: EnvParams):
    root = jax.random.PRNGKey(seed)
    keys = jax.vmap(lambda i: jax.random.fold_in(root, i))(layout_index)
    return jax.vmap(lambda k, s: _random_episode(k, s, mean_hold, params))(keys, states)


def random_rollout(seed, layout_index, states, waypoints, settings: RandomKeySettings,
                   params: EnvParams):
    """The `path_follower.generate` rollout hook of the random-keys demonstrator."""
    del waypoints
    return _random_rollout(seed, layout_index, states, jnp.float32(settings.mean_hold), params)


def keys_index(actions: np.ndarray) -> np.ndarray:
    """Index 0..8 of keyboard actions ((ax + 1) * 3 + (ay + 1)); any 5-vector is mapped by
    the sign of its force per axis."""
    a = np.clip(np.asarray(actions), 0.0, 1.0)
    ax = np.sign(a[..., 2] - a[..., 1]).astype(np.int64)
    ay = np.sign(a[..., 4] - a[..., 3]).astype(np.int64)
    return (ax + 1) * 3 + (ay + 1)
