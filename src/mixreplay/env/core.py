"""Pure-JAX core of ObstacleNav: the single-agent MPE world with colliding obstacles.

Functions take explicit state and parameters (gymnax style) and are jittable and
vmappable. Physics follows the original MPE (`multiagent/core.py`): contact forces
at the current positions, then damping, then force, then position.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

OBS_DIM_BASE = 4  # velocity (2) + goal - agent (2)
ACTION_DIM = 5  # [no-op, left, right, down, up]
MAX_LAYOUT_SEED = 2**31 - 1
SPAWN_CANDIDATES = 8  # agent starts drawn at once before falling back to a loop


@struct.dataclass
class EnvParams:
    """Every number of the environment; changing one changes nothing else."""

    num_obstacles: int = struct.field(pytree_node=False, default=9)
    """Number of immovable colliding obstacles (sets the observation width)."""
    agent_radius: float = 0.05
    """Radius of the agent disk."""
    goal_radius: float = 0.05
    """Radius of the goal disk (the goal does not collide)."""
    obstacle_radius: float = 0.2
    """Radius of every obstacle disk."""
    agent_mass: float = 1.0
    """Mass of the agent."""
    agent_spawn: float = 1.0
    """Agent and goal start uniform in [-agent_spawn, agent_spawn]^2."""
    obstacle_spawn: float = 0.9
    """Obstacle centres uniform in [-obstacle_spawn, obstacle_spawn]^2."""
    sensitivity: float = 5.0
    """Force per unit of action (u = sensitivity * (right - left, up - down))."""
    contact_force: float = 100.0
    """Contact stiffness (MPE's contact_force)."""
    contact_margin: float = 0.001
    """Softness k of the contact penetration (MPE's contact_margin)."""
    dt: float = 0.1
    """Integration time step."""
    damping: float = 0.25
    """Velocity damping applied before the force each step."""
    max_steps: int = struct.field(pytree_node=False, default=25)
    """Episode truncation length (openai/maddpg's max episode length)."""
    max_spawn_tries: int = struct.field(pytree_node=False, default=256)
    """Redraws of the agent's start before giving up on a contact-free start."""

    @property
    def success_radius(self) -> float:
        """Distance below which the agent has reached the goal."""
        return self.agent_radius + self.goal_radius

    @property
    def obs_dim(self) -> int:
        """Width of the observation vector."""
        return OBS_DIM_BASE + 2 * self.num_obstacles

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python view of every field (for metadata and JSON)."""
        return {
            f: (int(v) if isinstance(v, int) else float(v))
            for f, v in ((f, getattr(self, f)) for f in self.__dataclass_fields__)
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EnvParams:
        """Rebuild from `to_dict` output; unknown keys raise a ValueError naming them."""
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown environment parameter(s): {sorted(unknown)}")
        return cls(**d)


@struct.dataclass
class EnvState:
    """The world at one instant."""

    agent_pos: jax.Array  # (2,)
    agent_vel: jax.Array  # (2,)
    goal_pos: jax.Array  # (2,)
    obstacle_pos: jax.Array  # (num_obstacles, 2)
    time: jax.Array  # () int32, steps taken this episode
    layout_seed: jax.Array  # () int32, the seed that generated this layout


def layout_from_seed(layout_seed: jax.Array, params: EnvParams) -> EnvState:
    """The start state of the layout numbered `layout_seed` (same seed, same layout)."""
    root = jax.random.PRNGKey(layout_seed)
    key_obstacles, key_goal, key_agent = jax.random.split(root, 3)
    obstacles = jax.random.uniform(
        key_obstacles,
        (params.num_obstacles, 2),
        minval=-params.obstacle_spawn,
        maxval=params.obstacle_spawn,
    )
    goal = jax.random.uniform(key_goal, (2,), minval=-params.agent_spawn, maxval=params.agent_spawn)
    clearance = params.agent_radius + params.obstacle_radius

    def draw(i):
        return jax.random.uniform(
            jax.random.fold_in(key_agent, i),
            (2,),
            minval=-params.agent_spawn,
            maxval=params.agent_spawn,
        )

    def touches(pos):
        if params.num_obstacles == 0:
            return jnp.zeros(pos.shape[:-1], bool)
        dist = jnp.linalg.norm(obstacles - pos[..., None, :], axis=-1)
        return jnp.any(dist <= clearance, axis=-1)

    def cond(carry):
        i, pos = carry
        return touches(pos) & (i < params.max_spawn_tries)

    def body(carry):
        i, _ = carry
        return i + 1, draw(i + 1)

    # The first contact-free draw among draw(0), draw(1), ... (at most max_spawn_tries
    # redraws). The first few candidates are drawn at once: a vmapped while_loop pays
    # per iteration for the whole batch, which made resets ~20x dearer than this.
    n_first = min(SPAWN_CANDIDATES, params.max_spawn_tries + 1)
    candidates = jax.vmap(draw)(jnp.arange(n_first, dtype=jnp.int32))
    free = ~touches(candidates)
    first = jnp.argmax(free).astype(jnp.int32)
    start = jnp.where(free.any(), first, jnp.int32(n_first - 1))
    _, agent = jax.lax.while_loop(cond, body, (start, candidates[start]))
    return EnvState(
        agent_pos=agent,
        agent_vel=jnp.zeros(2),
        goal_pos=goal,
        obstacle_pos=obstacles,
        time=jnp.int32(0),
        layout_seed=jnp.asarray(layout_seed, jnp.int32),
    )


def get_obs(state: EnvState) -> jax.Array:
    """Observation: velocity, goal - agent, obstacle_i - agent (float32)."""
    rel_obstacles = (state.obstacle_pos - state.agent_pos).reshape(-1)
    return jnp.concatenate(
        [state.agent_vel, state.goal_pos - state.agent_pos, rel_obstacles]
    ).astype(jnp.float32)


def reset(key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
    """Draw a layout seed from `key` and return (obs, state) for that layout."""
    layout_seed = jax.random.randint(key, (), 0, MAX_LAYOUT_SEED, dtype=jnp.int32)
    state = layout_from_seed(layout_seed, params)
    return get_obs(state), state


def reset_to_seed(layout_seed: int | jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
    """(obs, state) for a given layout seed."""
    state = layout_from_seed(jnp.asarray(layout_seed, jnp.int32), params)
    return get_obs(state), state


def action_force(action: jax.Array, params: EnvParams) -> jax.Array:
    """Force from a 5-vector [no-op, left, right, down, up], clipped to [0, 1]."""
    a = jnp.clip(action, 0.0, 1.0)
    return params.sensitivity * jnp.stack([a[2] - a[1], a[4] - a[3]])


def contact_forces(agent_pos: jax.Array, obstacle_pos: jax.Array, params: EnvParams) -> jax.Array:
    """Sum of MPE soft-contact forces of all obstacles on the agent.

    pen = k * log(1 + exp(-(d - d_min) / k)), F = c * (p_a - p_o) / d * pen. When the
    centres coincide the direction is taken as +x, so the force stays finite.
    """
    if obstacle_pos.shape[0] == 0:
        return jnp.zeros(2)
    delta = agent_pos - obstacle_pos  # (n, 2)
    sq = jnp.sum(delta**2, axis=-1)
    coincident = sq < 1e-24
    # sqrt only of safe values, so gradients stay finite at coincident centres too
    safe_dist = jnp.sqrt(jnp.where(coincident, 1.0, sq))
    dist = jnp.where(coincident, 0.0, safe_dist)
    d_min = params.agent_radius + params.obstacle_radius
    k = params.contact_margin
    penetration = k * jax.nn.softplus(-(dist - d_min) / k)
    direction = jnp.where(
        coincident[:, None], jnp.array([1.0, 0.0]), delta / safe_dist[:, None]
    )
    return jnp.sum(params.contact_force * direction * penetration[:, None], axis=0)


def step(
    key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams
) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict[str, jax.Array]]:
    """Advance one step: (obs, state, reward, terminated, truncated, info).

    The dynamics are deterministic; `key` is accepted for the gymnax signature. No
    automatic reset: see `step_auto_reset`.
    """
    del key
    force = action_force(action, params) + contact_forces(
        state.agent_pos, state.obstacle_pos, params
    )
    vel = state.agent_vel * (1.0 - params.damping)
    vel = vel + force / params.agent_mass * params.dt
    pos = state.agent_pos + vel * params.dt
    new_state = state.replace(agent_pos=pos, agent_vel=vel, time=state.time + 1)
    dist = jnp.linalg.norm(pos - state.goal_pos)
    reward = -dist
    terminated = dist < params.success_radius
    truncated = (new_state.time >= params.max_steps) & ~terminated
    info = {"success": terminated, "layout_seed": state.layout_seed, "steps": new_state.time}
    return get_obs(new_state), new_state, reward, terminated, truncated, info


def step_auto_reset(
    key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams
) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict[str, jax.Array]]:
    """`step`, then a fresh layout drawn from `key` when the episode ended.

    The returned obs/state are the new episode's; `info["final_obs"]` holds the true
    last observation of the ended episode (the `next_obs` to store).
    """
    key_step, key_reset = jax.random.split(key)
    obs, new_state, reward, terminated, truncated, info = step(key_step, state, action, params)
    reset_obs, reset_state = reset(key_reset, params)
    done = terminated | truncated
    next_state = jax.tree.map(lambda a, b: jnp.where(done, a, b), reset_state, new_state)
    next_obs = jnp.where(done, reset_obs, obs)
    info = {**info, "final_obs": obs}
    return next_obs, next_state, reward, terminated, truncated, info


def step_auto_reset_batch(
    keys: jax.Array,
    state: EnvState,
    action: jax.Array,
    params: EnvParams,
) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict[str, jax.Array]]:
    """`vmap(step_auto_reset)` over a batch (keys (B,), state and action batched).

    Same results, but only the environments whose episode ended are reset, B // 32 at
    a time through a gather/scatter (vmapped, every environment pays for a reset at
    every step). Meant to run un-vmapped: under an outer vmap its loop runs as many
    rounds as the fullest batch needs.
    """
    n = keys.shape[0]
    slots = max(1, n // 32)
    split = jax.vmap(jax.random.split)(keys)
    key_step, key_reset = split[:, 0], split[:, 1]
    obs, new_state, reward, terminated, truncated, info = jax.vmap(
        step, in_axes=(0, 0, 0, None)
    )(key_step, state, action, params)
    done = terminated | truncated
    rounds = (jnp.sum(done) + slots - 1) // slots
    (ended,) = jnp.nonzero(done, size=n, fill_value=n)  # n: out of range, dropped below
    ended = jnp.concatenate([ended, jnp.full(slots, n, ended.dtype)])
    batch_reset = jax.vmap(reset, in_axes=(0, None))

    def body(carry):
        j, obs_c, state_c = carry
        idx = jax.lax.dynamic_slice(ended, (j * slots,), (slots,))
        reset_obs, reset_state = batch_reset(key_reset[jnp.minimum(idx, n - 1)], params)
        state_c = jax.tree.map(
            lambda full, part: full.at[idx].set(part, mode="drop"), state_c, reset_state
        )
        return j + 1, obs_c.at[idx].set(reset_obs, mode="drop"), state_c

    _, next_obs, next_state = jax.lax.while_loop(
        lambda c: c[0] < rounds, body, (jnp.int32(0), obs, new_state)
    )
    info = {**info, "final_obs": obs}
    return next_obs, next_state, reward, terminated, truncated, info
