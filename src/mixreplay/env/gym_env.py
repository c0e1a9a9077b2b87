"""Gymnasium shells of ObstacleNav: a single environment and a NumPy-batched vector env.

`ObstacleNavEnv` steps one environment with a plain-Python port of `core.step` (a
jitted JAX call per step costs more in dispatch than the physics); both read every number
from the same `EnvParams`, and tests/env check the two steps agree over random
rollouts. Layouts always come from `core.reset_to_seed`, so a layout seed means the
same world everywhere. `ObstacleNavVectorEnv` drives the jitted
`core.step_auto_reset_batch` (the batched `core.step_auto_reset`).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from mixreplay.env import core, hard_disk_oracle, render

_POSITIVE = ("agent_radius", "goal_radius", "obstacle_radius", "agent_mass", "dt",
             "contact_margin")
_NONNEGATIVE = ("sensitivity", "contact_force", "agent_spawn", "obstacle_spawn")


def make_params(params: core.EnvParams | None = None, **overrides: Any) -> core.EnvParams:
    """`params` (default EnvParams()) with `overrides` applied and every value checked."""
    base = core.EnvParams() if params is None else params
    if not isinstance(base, core.EnvParams):
        raise TypeError(f"params must be an EnvParams, got {type(base).__name__}")
    fields = base.__dataclass_fields__
    unknown = sorted(set(overrides) - set(fields))
    if unknown:
        raise TypeError(
            f"unknown ObstacleNav option(s) {unknown}; allowed: {sorted(fields)}, "
            "params, render_mode, solvable_only"
        )
    out = core.EnvParams.from_dict({**base.to_dict(), **overrides})
    for name in _POSITIVE:
        if not float(getattr(out, name)) > 0:
            raise ValueError(f"{name} must be > 0, got {getattr(out, name)}")
    for name in _NONNEGATIVE:
        if not float(getattr(out, name)) >= 0:
            raise ValueError(f"{name} must be >= 0, got {getattr(out, name)}")
    if not 0 <= float(out.damping) <= 1:
        raise ValueError(f"damping must be in [0, 1], got {out.damping}")
    for name in ("max_steps", "max_spawn_tries"):
        if int(getattr(out, name)) < 1:
            raise ValueError(f"{name} must be >= 1, got {getattr(out, name)}")
    if int(out.num_obstacles) < 0:
        raise ValueError(f"num_obstacles must be >= 0, got {out.num_obstacles}")
    return out


def host_step(
    pos: tuple[float, float],
    vel: tuple[float, float],
    goal: tuple[float, float],
    obstacles: list[tuple[float, float]],
    action: list[float],
    params: core.EnvParams,
) -> tuple[tuple[float, float], tuple[float, float], float, bool]:
    """Plain-Python twin of `core.step`'s physics: (new pos, new vel, reward, success).

    Contact forces at the current position, then damping, then force, then position,
    with the same numbers from `params` (float64). For one environment, scalar Python
    beats both NumPy (per-call overhead on 2-vectors) and a jitted call (dispatch).
    """
    a = [min(max(x, 0.0), 1.0) for x in action]
    sens = params.sensitivity
    fx = sens * (a[2] - a[1])
    fy = sens * (a[4] - a[3])
    px, py = pos
    d_min = params.agent_radius + params.obstacle_radius
    k = params.contact_margin
    stiff = params.contact_force
    for ox, oy in obstacles:
        dx, dy = px - ox, py - oy
        d = math.sqrt(dx * dx + dy * dy)
        z = -(d - d_min) / k
        pen = k * (z + math.log1p(math.exp(-z)) if z > 0 else math.log1p(math.exp(z)))
        if d < 1e-12:  # coincident centres: push along +x, as the core does
            fx += stiff * pen
        else:
            fx += stiff * dx / d * pen
            fy += stiff * dy / d * pen
    scale = params.dt / params.agent_mass
    keep = 1.0 - params.damping
    vx = vel[0] * keep + fx * scale
    vy = vel[1] * keep + fy * scale
    px += vx * params.dt
    py += vy * params.dt
    dist_goal = math.hypot(px - goal[0], py - goal[1])
    return (px, py), (vx, vy), -dist_goal, dist_goal < params.success_radius


def observation_space(params: core.EnvParams) -> spaces.Box:
    """Box of the observation: unbounded (no walls), so the float32 range."""
    big = np.finfo(np.float32).max
    return spaces.Box(-big, big, (params.obs_dim,), np.float32)


_reset_to_seed = jax.jit(core.reset_to_seed, static_argnums=1)


class ObstacleNavEnv(gym.Env):
    """## Description

    The single-agent Multi-Agent Particle Environment world of Klein & Cosgun (2021): a
    disk agent (radius 0.05) must reach a goal (radius 0.05) among nine immovable,
    colliding obstacles (radius 0.2), with the original MPE physics (soft contact
    forces, damping 0.25, dt 0.1). There are no walls. Every number is a field of
    `EnvParams` and can be overridden by keyword.

    ## Action Space

    `Box(0, 1, (5,), float32)`: `[no-op, left, right, down, up]`. The force is
    `sensitivity * (right - left, up - down)`; values outside [0, 1] are clipped.

    ## Observation Space

    `Box(-f32max, f32max, (4 + 2 * num_obstacles,), float32)` (22 by default; the world
    has no walls, so the bounds are float32's range): agent velocity
    (2), goal position minus agent position (2), then obstacle_i minus agent position.

    ## Rewards

    Minus the Euclidean distance from the agent to the goal, every step.

    ## Starting State

    Obstacles uniform in [-0.9, 0.9]^2, agent and goal uniform in [-1, 1]^2, velocity
    zero; the agent's start is redrawn until it touches no obstacle (the goal is not,
    so some layouts have no path). Each layout is named by an integer layout seed,
    drawn from `self.np_random` on `reset(seed=...)`, or given by
    `reset(options={"layout_seed": n})`.

    ## Episode End

    Terminated when the agent's centre is within `agent_radius + goal_radius` (0.1) of
    the goal's; truncated after `max_steps` (25) steps. The truncation is the
    environment's own: the registration sets no `TimeLimit`.

    ## Info

    `success`, `layout_seed`, `steps`, and the path oracle's answer for the layout:
    `solvable`, `shortest_path_length` (inf if unsolvable) and `min_steps` (a lower
    bound on steps from rest; -1 if unsolvable). `env.unwrapped.state` is the current
    `EnvState` (NumPy arrays), `.layout_seed` the layout's seed and `.plan` the oracle's
    `Plan` (with the shortest path's waypoints).

    ## Arguments

    ```python
    gymnasium.make("mixreplay/ObstacleNav-v0", params=None, render_mode=None,
                   solvable_only=False, **env_params)
    ```

    * `params`: an `EnvParams` (default: the paper's values).
    * `render_mode`: `None`, `"rgb_array"` (a (400, 400, 3) uint8 frame) or `"human"`
      (a pygame window with a step counter).
    * `solvable_only`: redraw layout seeds until the oracle finds a path.
    * any `EnvParams` field, e.g. `max_steps=50`, overrides that field.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(
        self,
        params: core.EnvParams | None = None,
        render_mode: str | None = None,
        solvable_only: bool = False,
        **env_params: Any,
    ) -> None:
        self.params = make_params(params, **env_params)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.solvable_only = bool(solvable_only)
        n = self.params.num_obstacles
        self.observation_space = observation_space(self.params)
        self.action_space = spaces.Box(0.0, 1.0, (core.ACTION_DIM,), np.float32)
        self._pos = (0.0, 0.0)
        self._vel = (0.0, 0.0)
        self._goal = (0.0, 0.0)
        self._obstacles = np.zeros((n, 2))
        self._obstacle_list: list[tuple[float, float]] = []
        self._time = 0
        self.layout_seed: int = -1
        self.plan: hard_disk_oracle.Plan | None = None
        self._window = None
        self._clock = None
        self._font = None

    # -- state -------------------------------------------------------------------------
    @property
    def state(self) -> core.EnvState:
        """The current world as an `EnvState` of NumPy arrays."""
        return core.EnvState(
            agent_pos=np.array(self._pos),
            agent_vel=np.array(self._vel),
            goal_pos=np.array(self._goal),
            obstacle_pos=self._obstacles.copy(),
            time=np.int32(self._time),
            layout_seed=np.int32(self.layout_seed),
        )

    def _obs(self) -> np.ndarray:
        px, py = self._pos
        flat = [self._vel[0], self._vel[1], self._goal[0] - px, self._goal[1] - py]
        for ox, oy in self._obstacle_list:
            flat.append(ox - px)
            flat.append(oy - py)
        return np.array(flat, dtype=np.float32)

    def _info(self, success: bool) -> dict[str, Any]:
        plan = self.plan
        return {
            "success": bool(success),
            "layout_seed": self.layout_seed,
            "steps": self._time,
            "solvable": plan.solvable,
            "shortest_path_length": plan.length,
            "min_steps": plan.min_steps,
        }

    def _load_layout(self, layout_seed: int) -> None:
        _, st = _reset_to_seed(np.int32(layout_seed), self.params)
        self._pos = tuple(np.asarray(st.agent_pos, np.float64).tolist())
        self._vel = tuple(np.asarray(st.agent_vel, np.float64).tolist())
        self._goal = tuple(np.asarray(st.goal_pos, np.float64).tolist())
        self._obstacles = np.asarray(st.obstacle_pos, np.float64).reshape(-1, 2)
        self._obstacle_list = [tuple(o) for o in self._obstacles.tolist()]
        self._time = 0
        self.layout_seed = int(layout_seed)
        self.plan = hard_disk_oracle.plan_seed_layout(
            self.layout_seed, self._pos, self._goal, self._obstacles, self.params
        )

    # -- gymnasium API -----------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode on a fresh layout (or `options["layout_seed"]`)."""
        super().reset(seed=seed)
        options = dict(options or {})
        layout_seed = options.pop("layout_seed", None)
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; allowed: ['layout_seed']")
        if layout_seed is not None:
            ok = isinstance(layout_seed, int | np.integer) and not isinstance(layout_seed, bool)
            if not ok or not -(2**31) <= int(layout_seed) <= core.MAX_LAYOUT_SEED:
                raise ValueError(
                    "options['layout_seed'] must be an int32 integer "
                    f"in [-2**31, {core.MAX_LAYOUT_SEED}], got {layout_seed!r}"
                )
            self._load_layout(int(layout_seed))
        else:
            for _ in range(10_000):
                self._load_layout(int(self.np_random.integers(0, core.MAX_LAYOUT_SEED)))
                if not self.solvable_only or self.plan.solvable:
                    break
            else:
                raise RuntimeError("solvable_only: no solvable layout in 10,000 draws")
        if self.render_mode == "human":
            self._render_human()
        return self._obs(), self._info(False)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance one step with a 5-vector action in [0, 1] (clipped)."""
        if self.plan is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = np.asarray(action, dtype=np.float64).tolist()
        if not (isinstance(a, list) and len(a) == core.ACTION_DIM
                and all(isinstance(x, float) and math.isfinite(x) for x in a)):
            raise ValueError(
                f"action must be {core.ACTION_DIM} finite numbers "
                f"[no-op, left, right, down, up], got {action!r}"
            )
        self._pos, self._vel, reward, success = host_step(
            self._pos, self._vel, self._goal, self._obstacle_list, a, self.params
        )
        self._time += 1
        truncated = self._time >= self.params.max_steps and not success
        if self.render_mode == "human":
            self._render_human()
        return self._obs(), float(reward), bool(success), bool(truncated), self._info(success)

    def render(self) -> np.ndarray | None:
        """An RGB frame (`rgb_array`) or a refresh of the pygame window (`human`)."""
        if self.render_mode == "rgb_array":
            return render.render_rgb(self.state, self.params, 400)
        if self.render_mode == "human":
            self._render_human()
            return None
        gym.logger.warn("render() called with render_mode=None; pass render_mode to make()")
        return None

    def _render_human(self) -> None:
        import pygame

        size, bar = 600, 32
        if self._window is None:
            pygame.display.init()
            pygame.font.init()
            pygame.display.set_caption("mixreplay ObstacleNav-v0")
            self._window = pygame.display.set_mode((size, size + bar))
            self._clock = pygame.time.Clock()
            self._font = pygame.font.Font(None, 26)
        pygame.event.pump()
        scene = self._window.subsurface(pygame.Rect(0, 0, size, size))
        render.draw_scene(scene, self.state, self.params)
        self._window.fill((30, 30, 30), pygame.Rect(0, size, size, bar))
        text = f"step {self._time}/{self.params.max_steps}   layout {self.layout_seed}"
        self._window.blit(self._font.render(text, True, (240, 240, 240)), (10, size + 7))
        pygame.display.flip()
        self._clock.tick(self.metadata["render_fps"])

    def close(self) -> None:
        """Close the pygame window if one is open."""
        if self._window is not None:
            import pygame

            pygame.display.quit()
            self._window = None


class ObstacleNavVectorEnv(VectorEnv):
    """`num_envs` ObstacleNav environments stepped together by the jitted JAX core.

    Observations (num_envs, 22) float32, rewards float32, terminations/truncations bool:
    NumPy in, NumPy out. Autoreset is `SAME_STEP`: an environment whose episode ends is
    reset within the same `step` call, the returned observation is the new episode's,
    and `info["final_obs"]` (a dense (num_envs, 22) array, valid where
    `info["_final_obs"]`) holds the ended episode's last observation. `info` also has
    `success`, `layout_seed` (of the episode just stepped) and `steps`. Layout seeds
    are drawn from the JAX key seeded by `reset(seed=...)`; the oracle is not run
    here (use `hard_disk_oracle.plan_seeds(info["layout_seed"], params)`).
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self, num_envs: int = 1, params: core.EnvParams | None = None, **env_params: Any
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if env_params.pop("render_mode", None) is not None:
            raise ValueError("ObstacleNavVectorEnv does not render; use ObstacleNavEnv")
        self.params = make_params(params, **env_params)
        self.num_envs = int(num_envs)
        self.single_observation_space = observation_space(self.params)
        self.single_action_space = spaces.Box(0.0, 1.0, (core.ACTION_DIM,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        p = self.params
        self._reset_fn = jax.jit(jax.vmap(lambda k: core.reset(k, p)))
        self._step_fn = jax.jit(lambda k, s, a: core.step_auto_reset_batch(k, s, a, p))
        self._key: jax.Array | None = None
        self._state: core.EnvState | None = None

    @property
    def state(self) -> core.EnvState:
        """The batched `EnvState` (JAX arrays, leading axis num_envs)."""
        if self._state is None:
            raise gym.error.ResetNeeded("call reset() first")
        return self._state

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Fresh layouts for every environment (reproducible with `seed`)."""
        super().reset(seed=seed)
        if options:
            raise ValueError(f"ObstacleNavVectorEnv.reset takes no options, got {sorted(options)}")
        if seed is not None or self._key is None:
            key_seed = int(self.np_random.integers(0, 2**31 - 1)) if seed is None else int(seed)
            self._key = jax.random.PRNGKey(key_seed)
        self._key, key_reset = jax.random.split(self._key)
        obs, self._state = self._reset_fn(jax.random.split(key_reset, self.num_envs))
        info = {
            "layout_seed": np.asarray(self._state.layout_seed),
            "steps": np.zeros(self.num_envs, np.int32),
        }
        return np.asarray(obs), info

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every environment; ended ones restart at once (SAME_STEP autoreset)."""
        if self._state is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = np.asarray(actions, dtype=np.float32)
        if a.shape != (self.num_envs, core.ACTION_DIM) or not np.all(np.isfinite(a)):
            raise ValueError(
                f"actions must be finite with shape ({self.num_envs}, {core.ACTION_DIM}), "
                f"got shape {a.shape}"
            )
        self._key, key_step = jax.random.split(self._key)
        obs, self._state, reward, terminated, truncated, info = self._step_fn(
            jax.random.split(key_step, self.num_envs), self._state, jnp.asarray(a)
        )
        terminated = np.asarray(terminated)
        truncated = np.asarray(truncated)
        out_info = {
            "success": np.asarray(info["success"]),
            "layout_seed": np.asarray(info["layout_seed"]),
            "steps": np.asarray(info["steps"]),
            "final_obs": np.asarray(info["final_obs"]),
            "_final_obs": terminated | truncated,
        }
        return np.asarray(obs), np.asarray(reward), terminated, truncated, out_info
