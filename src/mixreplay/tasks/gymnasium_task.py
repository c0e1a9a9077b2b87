"""Any registered Gymnasium id as a task (the "host" kind): the environment steps in Python.

- `GymnasiumTask(env_id, success, max_steps, make_kwargs)`: its `spec` (`TaskSpec` of kind
  'host') and `make()`;
- `flatten_obs(space, obs)`: the one observation flattening (the Minari loader uses it
  too): `gymnasium.spaces.flatten`, so a `Dict` observation is the concatenation of its
  entries in the space's key order (sorted keys for a space built from a plain dict, as
  Gymnasium-Robotics' mazes: achieved_goal, desired_goal, observation), a `Tuple` the
  concatenation in order, everything as float32;
- `evaluate_host(task, policy, seeds)`: one episode per seed, all at once in a
  `gymnasium.vector.SyncVectorEnv`;
- `run_host_episode(env, task, seed, policy_step)`: one training episode as `Transition`
  arrays padded to the episode limit, with an active mask.

The learner serves continuous actions only: a task whose action space is not a `Box`
with finite bounds is refused. A task's success rule is the one given, else the one of
`KNOWN_SUCCESS`, else the task is refused with how to give one.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import functools
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

from mixreplay.data.transition import SOURCE_SELF, Transition
from mixreplay.tasks.spec import ActionSpec, SuccessRule, TaskError, TaskSpec

KNOWN_SUCCESS: tuple[tuple[str, SuccessRule], ...] = (
    # Gymnasium-Robotics' mazes report reaching the goal in info['success']
    ("PointMaze_*", SuccessRule("info", key="success")),
    ("AntMaze_*", SuccessRule("info", key="success")),
    # Gymnasium: "an episode is considered a solution if it scores at least 200 points";
    # the episode must also end (landed at rest, not a crash: a crash costs 100)
    ("LunarLanderContinuous-v3", SuccessRule("terminated-return-at-least", threshold=200.0)),
    # Gymnasium: "to solve the game you need to get 300 points in 1600 time steps"
    ("BipedalWalker-v3", SuccessRule("return-at-least", threshold=300.0)),
    # the episode terminates when the car reaches the flag
    ("MountainCarContinuous-v0", SuccessRule("terminated")),
    # no termination; -200 over the 200 steps is a swing-up that then holds it upright
    ("Pendulum-v1", SuccessRule("return-at-least", threshold=-200.0)),
)
"""(Gymnasium id pattern (fnmatch), success rule) of the tasks whose rule is known: the
one table of success rules (the demonstrators' `tasks.demonstrators.SUCCESS` is read
from it)."""

SUCCESS_HELP = ("give one with --success info:KEY | terminated | return>=R | "
                "terminated+return>=R (SuccessRule.parse)")
"""How to give a success rule, for error messages."""

ROBOTICS_PREFIXES = ("PointMaze_", "AntMaze_", "Fetch", "HandManipulate", "HandReach",
                     "Adroit", "FrankaKitchen")
"""Id prefixes of Gymnasium-Robotics' environments (for the missing-extra message)."""

EXTRA_HINTS = {
    "box2d": "pip install 'mixreplay[box2d]'",
    "robotics": "pip install 'mixreplay[robotics]'",
    "gymnax": "pip install 'mixreplay[gymnax]'",
}
"""The install command of each optional extra."""


def known_success(env_id: str) -> SuccessRule | None:
    """The success rule of `KNOWN_SUCCESS` that matches `env_id`, or None."""
    for pattern, rule in KNOWN_SUCCESS:
        if fnmatch.fnmatchcase(env_id, pattern):
            return rule
    return None


def is_robotics_id(env_id: str) -> bool:
    """Whether `env_id` names one of Gymnasium-Robotics' environments (by its prefix)."""
    return env_id.startswith(ROBOTICS_PREFIXES)


def ensure_registered(env_id: str) -> None:
    """Register Gymnasium-Robotics' environments when `env_id` is not yet registered.

    Raises TaskError naming the extra when `env_id` is one of its ids and it is missing."""
    if env_id in gym.registry:
        return
    import contextlib
    import io

    try:
        # Its import prints a notice on its Adroit environments to stderr: kept out of
        # our output (and of every worker's).
        with contextlib.redirect_stderr(io.StringIO()):
            import gymnasium_robotics
    except (ImportError, gym.error.DependencyNotInstalled) as e:
        if is_robotics_id(env_id):
            raise TaskError(f"task {env_id!r} is a Gymnasium-Robotics environment, and "
                            f"Gymnasium-Robotics or MuJoCo cannot be imported ({e}): "
                            f"{EXTRA_HINTS['robotics']}") from None
        return
    gym.register_envs(gymnasium_robotics)


def extra_for(env_id: str) -> str | None:
    """The name of the extra that brings `env_id`'s dependencies, when one does."""
    if is_robotics_id(env_id):
        return "robotics"
    entry = str(getattr(gym.registry.get(env_id), "entry_point", "") or "")
    if "box2d" in entry:
        return "box2d"
    if "gymnasium_robotics" in entry or "mujoco" in entry:
        return "robotics"
    return None


def flatten_obs(space: gym.Space, obs: Any) -> np.ndarray:
    """One observation of `space` as a float32 vector (`gymnasium.spaces.flatten`)."""
    return np.asarray(gym.spaces.flatten(space, obs), dtype=np.float32)


def flatten_obs_batch(space: gym.Space, batch: Any, n: int) -> np.ndarray:
    """`n` observations of `space` stacked on a leading axis (a `Dict` batch is a dict of
    stacked arrays, as vector environments and Minari episodes give them), as an
    (n, flatdim) float32 array: row i is `flatten_obs(space, observation i)`."""
    if isinstance(space, gym.spaces.Box):
        arr = np.asarray(batch, dtype=space.dtype)
        return arr.reshape(n, -1).astype(np.float32)
    batched = gym.vector.utils.batch_space(space, n)
    rows = [flatten_obs(space, o) for o in gym.vector.utils.iterate(batched, batch)]
    if len(rows) != n:
        raise ValueError(f"flatten_obs_batch: expected {n} observations, got {len(rows)}")
    return np.stack(rows) if rows else np.zeros((0, gym.spaces.flatdim(space)), np.float32)


def box_action_spec(space: gym.Space, env_id: str) -> ActionSpec:
    """The `ActionSpec` of a `Box` action space with finite bounds; anything else is refused
    (the learner serves Box actions)."""
    if not isinstance(space, gym.spaces.Box):
        raise TaskError(f"task {env_id!r}: action space {space} is not supported: the "
                        "learner serves continuous Box actions only (ObstacleNav's key "
                        "actions are its JAX task's own)")
    low = np.asarray(space.low, dtype=np.float64).ravel()
    high = np.asarray(space.high, dtype=np.float64).ravel()
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(low < high)):
        raise TaskError(f"task {env_id!r}: action space {space} is not supported: the "
                        "learner serves Box actions with finite bounds (low < high)")
    return ActionSpec("box", int(low.size), tuple(low), tuple(high))


@dataclasses.dataclass(frozen=True)
class GymnasiumTask:
    """A registered Gymnasium id as a host task (see the module docstring)."""

    env_id: str
    """The Gymnasium id (`gymnasium.make`'s first argument)."""
    success: SuccessRule | None = None
    """The success rule (None takes the one of `KNOWN_SUCCESS`, refused if there is none)."""
    max_steps: int | None = None
    """The episode limit (None takes the environment's `max_episode_steps`)."""
    make_kwargs: tuple[tuple[str, Any], ...] = ()
    """Further keyword arguments of `gymnasium.make`, as (name, value) pairs (hashable
    values, so that the task stays a static argument of jitted functions)."""

    def __post_init__(self) -> None:
        if self.max_steps is not None and (isinstance(self.max_steps, bool)
                                           or int(self.max_steps) != self.max_steps
                                           or self.max_steps < 1):
            raise TaskError(f"task {self.env_id!r}: max_steps must be a positive integer, "
                            f"got {self.max_steps!r}")
        object.__setattr__(self, "make_kwargs", tuple(tuple(p) for p in self.make_kwargs))

    @property
    def success_rule(self) -> SuccessRule:
        """The rule given, else the known one; refused (TaskError) if there is neither."""
        rule = self.success if self.success is not None else known_success(self.env_id)
        if rule is None:
            raise TaskError(f"task {self.env_id!r} has no known success rule: "
                            f"{SUCCESS_HELP}")
        return rule

    def make(self, render_mode: str | None = None) -> gym.Env:
        """The Gymnasium environment, with the task's episode limit as its time limit."""
        ensure_registered(self.env_id)
        kwargs = dict(self.make_kwargs)
        if render_mode is not None:  # an environment may not take the argument at all
            kwargs["render_mode"] = render_mode
        if self.max_steps is not None:
            kwargs["max_episode_steps"] = int(self.max_steps)
        try:
            env = gym.make(self.env_id, **kwargs)
        except (ImportError, gym.error.DependencyNotInstalled) as e:
            raise self._missing(e) from None
        if self.max_steps is None and (env.spec is None or env.spec.max_episode_steps is None):
            env.close()
            raise TaskError(f"task {self.env_id!r}: the environment has no episode limit "
                            "(max_episode_steps): give max_steps (--max-steps)")
        return env

    def _missing(self, e: Exception) -> TaskError:
        extra = extra_for(self.env_id)
        hint = f": {EXTRA_HINTS[extra]}" if extra else ""
        return TaskError(f"task {self.env_id!r} needs a dependency that is not installed "
                         f"({e}){hint}")

    @functools.cached_property
    def spaces(self) -> tuple[gym.Space, gym.Space, int]:
        """(observation space, action space, episode limit) of one environment made once."""
        env = self.make()
        try:
            limit = self.max_steps if self.max_steps is not None else env.spec.max_episode_steps
            return env.observation_space, env.action_space, int(limit)
        finally:
            env.close()

    @property
    def observation_space(self) -> gym.Space:
        """The environment's observation space (before flattening)."""
        return self.spaces[0]

    @property
    def action_space(self) -> gym.Space:
        """The environment's action space."""
        return self.spaces[1]

    @property
    def spec(self) -> TaskSpec:
        """The task as the study sees it; refused (TaskError) for a non-Box action space
        or without a success rule."""
        obs_space, act_space, limit = self.spaces
        action = box_action_spec(act_space, self.env_id)
        return TaskSpec(self.env_id, "host", int(gym.spaces.flatdim(obs_space)), action,
                        limit, self.success_rule)

    @property
    def obs_dim(self) -> int:
        """Width of the flattened observation vector."""
        return self.spec.obs_dim

    def to_env_action(self, action: np.ndarray) -> np.ndarray:
        """A flat action vector clipped to the bounds, in the action space's shape and dtype."""
        space = self.action_space
        a = np.asarray(action, dtype=np.float32).reshape(-1)
        a = np.clip(a, np.asarray(space.low, np.float32).ravel(),
                    np.asarray(space.high, np.float32).ravel())
        return a.reshape(space.shape).astype(space.dtype)


def _check_actions(actions: Any, n: int, dim: int, where: str) -> np.ndarray:
    a = np.asarray(actions, dtype=np.float32)
    if a.shape != (n, dim):
        raise ValueError(f"{where}: the policy returned actions of shape {a.shape}, "
                         f"expected {(n, dim)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{where}: the policy returned non-finite actions")
    return a


def _info_flags(infos: dict[str, Any], key: str, n: int) -> np.ndarray:
    """Per-env truth of `infos[key]` in a vector env's info dict (masked by `_key`)."""
    if key not in infos:
        return np.zeros(n, bool)
    value = np.asarray(infos[key]).astype(bool).reshape(n)
    mask = np.asarray(infos.get(f"_{key}", np.ones(n, bool))).astype(bool).reshape(n)
    return value & mask


def evaluate_host(
    task: GymnasiumTask,
    policy: Callable[[np.ndarray], np.ndarray],
    seeds: Sequence[int] | np.ndarray,
) -> dict[str, np.ndarray]:
    """One episode per seed, all at once: {'success' (n,) bool, 'steps' (n,) int64,
    'episode_return' (n,) float64}. 'steps' is the episode's length, except with an
    'info' success rule, where a successful episode's steps are those until `info[key]`
    was first true (PointMaze's episodes go on after the goal is reached).

    `policy(obs (n, obs_dim) float32) -> actions (n, dim)`; actions are clipped to the
    bounds. Env i is reset with seeds[i]; steps after an env's episode ended are not
    counted; 'info' success is `info[key]` true at any step of the episode. The same
    seeds and a deterministic policy give the same result."""
    seeds = [int(s) for s in np.asarray(seeds).ravel()]
    n = len(seeds)
    spec = task.spec
    if n == 0:
        return {"success": np.zeros(0, bool), "steps": np.zeros(0, np.int64),
                "episode_return": np.zeros(0, np.float64)}
    obs_space = task.observation_space
    envs = gym.vector.SyncVectorEnv([task.make for _ in range(n)])
    try:
        obs, _ = envs.reset(seed=seeds)
        active = np.ones(n, bool)
        steps = np.zeros(n, np.int64)
        returns = np.zeros(n, np.float64)
        terminated_any = np.zeros(n, bool)
        info_hit = np.zeros(n, bool)
        first_hit = np.zeros(n, np.int64)  # steps until info[key] was first true (0: never)
        for t in range(spec.max_steps):
            a = _check_actions(policy(flatten_obs_batch(obs_space, obs, n)), n,
                               spec.action.dim, f"evaluate_host({task.env_id!r}), step {t}")
            env_actions = np.stack([task.to_env_action(row) for row in a])
            obs, reward, term, trunc, infos = envs.step(env_actions)
            term = np.asarray(term, bool)
            trunc = np.asarray(trunc, bool)
            returns += np.where(active, np.asarray(reward, np.float64), 0.0)
            steps += active
            if spec.success.kind == "info":
                hit = active & _info_flags(infos, spec.success.key, n)
                first_hit = np.where(hit & ~info_hit & (first_hit == 0), steps, first_hit)
                info_hit |= hit
            terminated_any |= active & term
            active &= ~(term | trunc)
            if not active.any():
                break
    finally:
        envs.close()
    success = np.array([spec.success.decide(bool(terminated_any[i]), float(returns[i]),
                                            bool(info_hit[i])) for i in range(n)], bool)
    if spec.success.kind == "info":
        steps = np.where(success & (first_hit > 0), first_hit, steps)
    return {"success": success, "steps": steps, "episode_return": returns}


class HostEpisode(NamedTuple):
    """One host training episode, padded to the episode limit."""

    transitions: Transition  # (max_steps, ...) arrays; rows past `steps` are zeros
    active: np.ndarray  # (max_steps,) bool: the row is a step of the episode
    success: bool  # by the task's success rule
    episode_return: float  # sum of the episode's rewards
    steps: int  # the episode's length


def run_host_episode(
    env: gym.Env,
    task: GymnasiumTask,
    seed: int,
    policy_step: Callable[[np.ndarray, int], np.ndarray],
) -> HostEpisode:
    """One episode on `env` (made by `task.make()`), reset with `seed`.

    `policy_step(obs (obs_dim,) float32, t) -> action (dim,)` gives step t's action; the
    action is clipped to the bounds and recorded as clipped. The episode ends when the
    environment terminates or truncates, and is truncated at the task's episode limit.
    Deterministic given the seed and the actions. Source flags are SOURCE_SELF."""
    spec = task.spec
    obs_space = task.observation_space
    limit, dim = spec.max_steps, spec.action.dim
    obs_buf = np.zeros((limit, spec.obs_dim), np.float32)
    next_buf = np.zeros((limit, spec.obs_dim), np.float32)
    act_buf = np.zeros((limit, dim), np.float32)
    rew_buf = np.zeros(limit, np.float32)
    term_buf = np.zeros(limit, bool)
    trunc_buf = np.zeros(limit, bool)
    active = np.zeros(limit, bool)
    obs, _ = env.reset(seed=int(seed))
    flat = flatten_obs(obs_space, obs)
    total = 0.0
    info_hit = False
    terminated = False
    steps = 0
    for t in range(limit):
        a = _check_actions(np.asarray(policy_step(flat, t), np.float32).reshape(1, -1), 1,
                           dim, f"run_host_episode({task.env_id!r}), step {t}")[0]
        env_action = task.to_env_action(a)
        obs, reward, term, trunc, info = env.step(env_action)
        next_flat = flatten_obs(obs_space, obs)
        term = bool(term)
        trunc = bool(trunc) or (t == limit - 1 and not term)
        obs_buf[t], next_buf[t] = flat, next_flat
        act_buf[t] = np.asarray(env_action, np.float32).reshape(-1)
        rew_buf[t] = reward
        term_buf[t], trunc_buf[t], active[t] = term, trunc, True
        total += float(reward)
        steps = t + 1
        if spec.success.kind == "info" and bool(info.get(spec.success.key, False)):
            info_hit = True
        flat = next_flat
        if term or trunc:
            terminated = term
            break
    source = np.full(limit, SOURCE_SELF, np.int8)
    transitions = Transition(obs_buf, act_buf, rew_buf, next_buf, term_buf, trunc_buf, source)
    return HostEpisode(transitions, active,
                       spec.success.decide(terminated, total, info_hit), total, steps)
