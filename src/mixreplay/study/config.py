"""The study's settings: one frozen `StudyConfig`, three presets, TOML files.

Precedence: the preset, then the `--config` TOML file, then command-line options.
Every value is checked before anything runs; a bad one raises `ConfigError` naming
the key (and the file), and nothing is written.

A TOML file holds top-level keys of `StudyConfig`, optionally a `[learner]` table
of `LearnerConfig` fields (docs/specification.md §5 options such as `twin_critics`, `bc_weight`):

    ratios = [0.0, 0.5, 1.0]
    seeds = 3
    [learner]
    lr = 0.001

and `[[variant]]` tables (the study's axes besides p: `study.variants`).
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from mixreplay.agent.ddpg import LearnerConfig
from mixreplay.data.priority import PriorityConfig
from mixreplay.data.schedule import RatioSchedule
from mixreplay.options import ConfigError, from_mapping

TD3_LEARNER: dict[str, Any] = {
    "hidden": (64, 64), "lr": 1e-3, "gamma": 0.99, "tau": 0.005, "grad_clip": 1e3,
    "logit_penalty": 0.0, "twin_critics": True, "policy_delay": 2, "box_noise": 0.1,
    "box_target_noise": 0.2, "box_target_noise_clip": 0.5}
"""The learner of the task presets: TD3 (Fujimoto et al. 2018) with its published
hyper-parameters (Adam 1e-3, gamma 0.99, tau 0.005, twin critics, policy delay 2, target
smoothing 0.2 clipped at 0.5, exploration noise 0.1) on 64 x 64 networks (the paper's
256 x 256 costs 16 times the multiply-adds, too many for a preset of minutes on 2
cores), no gradient clip to speak of and no logit penalty."""

TASK_PRESET: dict[str, Any] = {
    "ratios": (0.0, 0.5, 1.0), "seeds": 3, "episodes": 60, "checkpoint_every": 20,
    "buffer_size": 50_000, "exploration_transitions": 50_000, "demo_transitions": 50_000,
    "eval_layouts": 20, "batch_size": 256, "updates_per_episode": 300,
    "learning_starts": 1_000, "learner": TD3_LEARNER}
"""What the task presets share (each names its task and may change a few fields)."""

PRESETS: dict[str, dict[str, Any]] = {
    # Klein & Cosgun (2021) on openai/maddpg's protocol: one update per 100 env steps,
    # learning from 25,600 transitions in self-exploration, per-variable gradient clip,
    # the Gumbel-softmax sample as the acting policy, a checkpoint every 100 episodes.
    "paper": {
        "ratios": (0.0, 0.5, 1.0),
        "seeds": 10,
        "update_schedule": "every_steps",
        "update_every_steps": 100,
        "learning_starts": 25_600,
        "checkpoint_every": 100,
        "eval_policy": "sampled",
        "learner": {"grad_clip_mode": "per_variable"},
    },
    "default": {},
    "quick": {
        "ratios": (0.0, 1.0),
        "seeds": 2,
        "episodes": 200,
        "checkpoint_every": 20,
        "updates_per_episode": 5,
        "exploration_transitions": 20_000,
        "demo_transitions": 20_000,
        "buffer_size": 20_000,
        "eval_layouts": 50,
    },
    # The same study on tasks no one here wrote, each with the task's scripted
    # demonstrator and a TD3 learner; sized to run in minutes on 2 cores (docs/tasks.md).
    "mountaincar": {**TASK_PRESET, "env": "gymnax/MountainCarContinuous-v0",
                    "ratios": (0.0, 0.25, 0.5, 0.75, 1.0), "episodes": 50,
                    "checkpoint_every": 10, "updates_per_episode": 200},
    "lunar": {**TASK_PRESET, "env": "LunarLanderContinuous-v3"},
    "pointmaze": {**TASK_PRESET, "env": "PointMaze_UMaze-v3"},
}
"""Each preset: the fields it changes from the `StudyConfig` defaults."""

MAX_SEED = 2**31 - 1
"""Largest training or data seed (seeds are int32 PRNG seeds)."""
MAX_EVAL_SEEDS = 2**31 - 1
"""Most evaluation layouts (their seeds are the negative int32 values; study.evaluate)."""
MAX_CELLS = 100_000
"""Most (p, seed) cells of one study (each is a folder and a process's work)."""
MAX_SIZE = 2**31 - 1
"""Largest replay buffer, batch and dataset size (their indices are int32)."""
SIZE_FIELDS = ("buffer_size", "batch_size", "exploration_transitions", "demo_transitions")
"""The fields that size what a study allocates (bounded by MAX_SIZE here, by the memory
available in `study.preflight.check_memory`)."""
RATIO_DECIMALS = 4
"""Decimals of p in the names of a ratio's folders and files (`ratio_tag`)."""


def ratio_tag(p: float) -> str:
    """The name of ratio p in the run folder's names, e.g. p0.2500 (cells/p0.2500_s3,
    mixed/p0.2500.safetensors): p to RATIO_DECIMALS decimals. Ratios with the same tag
    would share those folders, so a config holding two is refused (`validate`)."""
    return f"p{p:.{RATIO_DECIMALS}f}"


def learner_param_bytes(learner: LearnerConfig, obs: int = 22, action_dim: int = 5) -> int:
    """Bytes of the learner's float32 parameters, target copies and Adam moments, for
    observations of width `obs` and actions of width `action_dim` (ObstacleNav's: 22, 5)."""

    def mlp(widths: list[int]) -> int:
        return sum((a + 1) * b for a, b in zip(widths, widths[1:], strict=False))

    hidden = [int(h) for h in learner.hidden]
    actor = mlp([obs, *hidden, action_dim])
    critic = mlp([obs + action_dim, *hidden, 1]) * (2 if learner.twin_critics else 1)
    return 4 * 4 * (actor + critic)  # params, target, Adam mu and nu


def check_learner_memory_for(learner: LearnerConfig, obs: int, action_dim: int) -> None:
    """`check_learner_memory` for a task's observation and action widths."""
    check_learner_memory(learner, "learner.hidden", obs, action_dim)


def check_learner_memory(learner: LearnerConfig, option: str, obs: int = 22,
                         action_dim: int = 5) -> None:
    """Refuse layer widths whose parameters alone would not fit in half this machine's
    memory (ConfigError naming `option`)."""
    need = learner_param_bytes(learner, obs, action_dim)
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError):
        return
    if need > total // 2:
        raise ConfigError(
            f"{option}: {list(learner.hidden)} needs about {need / 2**30:.3g} GiB for the "
            f"networks' parameters alone; this machine has {total / 2**30:.3g} GiB "
            "(use narrower layers)")


EXECUTION_FIELDS = ("workers", "backend", "address")
"""Fields that change how the study runs, never its results (not part of fingerprints)."""
SWEEP_FIELDS = ("ratios", "seeds", "first_seed")
"""Fields naming which cells exist; a run folder may be resumed with more of them."""
DEMONSTRATORS = ("path", "expert", "noisy", "human-like", "random-keys")
"""ObstacleNav's demonstrators the study's demonstration stage can record with
(`demonstrator`); the other tasks' are in `tasks.demonstrators`."""
TASK_DEMONSTRATORS = ("heuristic", "waypoint", "energy")
"""The names of the other tasks' demonstrators (which task has which:
`tasks.demonstrators.DEMONSTRATORS`)."""
DEFAULT_ENV = "ObstacleNav-v0"
"""The study's task unless `env` names another."""
TASK_DEFAULTS: dict[str, Any] = {"env": DEFAULT_ENV, "success": None, "max_steps": None}
"""The fields that choose the task, and their defaults (ObstacleNav as the paper has it).
At their defaults they are left out of fingerprints, so ObstacleNav's results are those
of the code before other tasks existed, byte for byte."""


def default_task(config: dict[str, Any]) -> bool:
    """True if a study's saved config (`StudyConfig.to_dict()`, or what its cells ran)
    leaves every field of TASK_DEFAULTS at its default: ObstacleNav as the paper has it."""
    return all(config.get(k, v) == v for k, v in TASK_DEFAULTS.items())


AXIS_DEFAULTS: dict[str, Any] = {"demonstrator": "path", "demo_budget": None,
                                 "alignment": "as-recorded", "mixing": "buffer",
                                 "schedule": None, "priority": None}
"""The fields of the study axes besides p and their defaults (today's study). At their
defaults they are left out of fingerprints, so the results of a study without variants
are those of the code before the axes existed, byte for byte."""


MIXINGS = ("buffer", "batch-exact", "batch-bernoulli", "schedule", "priority")
"""The values of `mixing`, the study's mixing axis."""
P_FREE_MIXINGS = ("schedule", "priority")
"""Mixings that do not use the cell's p (a schedule sets its own, priority finds its own)."""


@dataclass(frozen=True)
class StudyConfig:
    """Every setting of `mixreplay study` (the defaults are the `default` preset)."""

    env: str = DEFAULT_ENV
    """The task: ObstacleNav-v0 (the paper's), a JAX-native task (gymnax/MountainCarContinuous-v0,
    gymnax/Pendulum-v1) or any registered Gymnasium id with a Box action space (e.g.
    LunarLanderContinuous-v3, PointMaze_UMaze-v3); docs/tasks.md."""
    success: str | None = None
    """How an episode of the task counts as a success, if not the task's known rule:
    info:KEY, terminated, return>=R or terminated+return>=R."""
    max_steps: int | None = None
    """The task's episode limit, if not its own (ObstacleNav: 25)."""
    ratios: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
    """Demonstration probabilities p to sweep, each in [0, 1] (comma-separated)."""
    seeds: int = 5
    """Training seeds per ratio."""
    first_seed: int = 0
    """Seed of the first training run; the runs use first_seed .. first_seed + seeds - 1."""
    episodes: int = 1000
    """Training episodes of every (p, seed) cell."""
    checkpoint_every: int = 100
    """Episodes between checkpoints (each one evaluated); must divide episodes."""
    buffer_size: int = 100_000
    """Slots N of each mixed replay buffer."""
    exploration_transitions: int = 100_000
    """Transitions of the self-exploration dataset the study collects (unless given)."""
    demo_transitions: int = 100_000
    """Transitions of the scripted demonstrations the study records (unless given)."""
    demos: str | None = None
    """Demonstrations dataset id to use (e.g. one from `mixreplay record`); default: recorded
    by the study with --demonstrator."""
    demonstrator: Literal["path", "expert", "noisy", "human-like", "random-keys", "heuristic",
                          "waypoint", "energy"] = "path"
    """Who records the study's demonstrations (unless --demos). ObstacleNav: path = the
    hard-disk path follower, expert = the physics planner's keys, noisy = the path follower
    slipping on 30 percent of steps, human-like = steers by sight with reaction delay,
    random-keys. Other tasks: heuristic (LunarLander, BipedalWalker), waypoint (PointMaze),
    energy (MountainCar); the default 'path' stands for the task's own demonstrator."""
    demo_budget: int | None = None
    """Demonstration transitions the mixture may draw from: the first N of the dataset,
    reused after a full pass whatever --exhausted says (default: all of them)."""
    alignment: Literal["as-recorded", "nearest-key", "canonical"] = "as-recorded"
    """Actions the learner sees: as recorded; nearest-key = self-exploration actions mapped
    to the nearest keyboard action; canonical = every action replaced by one 5-vector per
    force (data.alignment)."""
    exploration: str | None = None
    """Self-exploration dataset id to use; default: collected by the study."""
    data_dir: str | None = None
    """Where --demos and --exploration are looked up (default: the datasets' usual place)."""
    allow_source_mismatch: bool = False
    """Use --demos / --exploration datasets whose recorded source does not fit the role
    (e.g. self-exploration data as demonstrations); the report then says so."""
    data_seed: int = 0
    """Seed of the self-exploration run, the scripted demonstrator and the mixing."""
    exhausted: Literal["error", "cycle"] = "error"
    """When a mixture needs more transitions of a source than it holds: refuse, or reuse
    them after a full pass."""
    eval_layouts: int = 100
    """Evaluation layouts (fixed, disjoint from every training seed)."""
    mode: Literal["fixed", "online"] = "fixed"
    """fixed: sample only the mixed buffer (the paper); online: also append own experience."""
    batch_mixing: Literal["none", "bernoulli", "exact"] = "none"
    """none: sample the mixed buffer uniformly (the paper); bernoulli / exact: per-batch
    ratio p from the two source datasets instead of a mixed buffer (the same as mixing =
    'batch-bernoulli' / 'batch-exact')."""
    mixing: Literal["buffer", "batch-exact", "batch-bernoulli", "schedule", "priority"] = "buffer"
    """How demonstrations and self-exploration meet in a batch: buffer = the paper's mixed
    buffer at p; batch-exact / batch-bernoulli = per batch from the two datasets,
    round(p x batch) of them or each sample with probability p (batch-exact at 0.5: RLPD's
    symmetric sampling); schedule = per batch, p changing over training ([schedule]);
    priority = prioritised replay over both datasets with a demonstration bonus
    ([priority]). schedule and priority do not use the cell's p."""
    schedule: RatioSchedule | None = field(default=None, metadata={"cli": False})
    """mixing = 'schedule': p over training (TOML table [schedule], data.schedule)."""
    priority: PriorityConfig | None = field(default=None, metadata={"cli": False})
    """mixing = 'priority': alpha, beta, eps, eps_demo (TOML table [priority],
    data.priority; default: PriorityConfig())."""
    batch_size: int = 1024
    """Transitions per gradient update (openai/maddpg's 1024)."""
    update_schedule: Literal["per_episode", "every_steps"] = "per_episode"
    """per_episode: updates_per_episode updates after each episode; every_steps: one update
    per update_every_steps environment steps (openai/maddpg), in the cells and in
    self-exploration."""
    updates_per_episode: int = 1
    """Schedule per_episode: gradient updates after every training episode (one per episode
    lets 1,000 episodes learn to convergence; openai/maddpg does one per 4 episodes)."""
    update_every_steps: int = 100
    """Schedule every_steps: environment steps per gradient update, K (openai/maddpg: 100)."""
    learning_starts: int = 1024
    """Self-exploration: no updates until its buffer holds this many transitions
    (openai/maddpg: batch x episode length = 25,600)."""
    data_seeds: Literal["shared", "per-seed"] = "shared"
    """shared: one self-exploration run and one scripted demonstration set (data_seed) for
    every seed; per-seed: seed s gets its own (data seed data_seed + s), so the intervals
    cover data variance too."""
    eval_every: int | None = None
    """Episodes between evaluations (both policies); must divide checkpoint_every
    (default: checkpoint_every, i.e. 100, the paper's)."""
    eval_policy: Literal["deterministic", "sampled"] = "deterministic"
    """Report: the evaluation policy of the headline table and verdicts (both are evaluated
    and tested): softmax(logits), or the Gumbel-softmax sample openai/maddpg acts with."""
    learner: LearnerConfig = field(default_factory=LearnerConfig, metadata={"cli": False})
    """Learner hyper-parameters (TOML table [learner]); its batch_size is replaced by the
    study's batch_size."""
    success_fraction: float = 0.8
    """Report: 'converged' means success reaching this fraction of the final success."""
    workers: int = 0
    """Worker processes, one pinned per core (0 = one per available core)."""
    backend: Literal["local", "ray"] = "local"
    """Where cells run: local pinned processes, or a Ray cluster."""
    address: str | None = None
    """Ray cluster address for --backend ray (default: a local Ray instance)."""

    def validate(self) -> None:
        """Raise ConfigError naming the first invalid field."""
        if not self.ratios:
            raise ConfigError("ratios: give at least one ratio")
        for p in self.ratios:
            if not 0.0 <= p <= 1.0:
                raise ConfigError(f"ratios: {p} is outside [0, 1]")
        if len(set(self.ratios)) != len(self.ratios):
            raise ConfigError(f"ratios: {list(self.ratios)} repeats a value")
        named: dict[str, float] = {}
        for p in self.ratios:
            tag = ratio_tag(p)
            if tag in named:
                raise ConfigError(
                    f"ratios: {named[tag]:g} and {p:g} share the folder name {tag} "
                    f"(cells/{tag}_s*, mixed/{tag}.*: a ratio's folders name it to "
                    f"{RATIO_DECIMALS} decimals); give ratios that differ within "
                    f"{RATIO_DECIMALS} decimals")
            named[tag] = p
        for name in ("seeds", "episodes", "checkpoint_every", "buffer_size",
                     "exploration_transitions", "demo_transitions", "eval_layouts",
                     "batch_size", "updates_per_episode", "update_every_steps",
                     "learning_starts"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name}: must be at least 1, got {getattr(self, name)}")
        for name in SIZE_FIELDS:
            if getattr(self, name) > MAX_SIZE:
                raise ConfigError(f"{name}: at most {MAX_SIZE} (replay and dataset indices "
                                  f"are int32), got {getattr(self, name)}")
        for name in ("first_seed", "data_seed", "workers"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name}: must be 0 or more, got {getattr(self, name)}")
        for name in ("first_seed", "data_seed"):
            if getattr(self, name) > MAX_SEED:
                raise ConfigError(f"{name}: at most {MAX_SEED}, got {getattr(self, name)}")
        if self.first_seed + self.seeds - 1 > MAX_SEED:
            raise ConfigError(f"seeds: first_seed + seeds - 1 must be at most {MAX_SEED} "
                              f"(the seed range), got {self.first_seed + self.seeds - 1}")
        if len(self.ratios) * self.seeds > MAX_CELLS:
            raise ConfigError(f"seeds: {len(self.ratios)} ratios x {self.seeds} seeds = "
                              f"{len(self.ratios) * self.seeds} cells; at most {MAX_CELLS}")
        if self.eval_layouts > MAX_EVAL_SEEDS:
            raise ConfigError(f"eval_layouts: at most {MAX_EVAL_SEEDS} (the evaluation seed "
                              f"space), got {self.eval_layouts}")
        if self.episodes % self.checkpoint_every:
            raise ConfigError(
                f"checkpoint_every: {self.checkpoint_every} does not divide "
                f"episodes={self.episodes}"
            )
        if self.eval_every is not None:
            if self.eval_every < 1:
                raise ConfigError(f"eval_every: must be at least 1, got {self.eval_every}")
            if self.checkpoint_every % self.eval_every:
                raise ConfigError(
                    f"eval_every: {self.eval_every} does not divide "
                    f"checkpoint_every={self.checkpoint_every}"
                )
        if not 0.0 < self.success_fraction <= 1.0:
            raise ConfigError(f"success_fraction: {self.success_fraction} is outside (0, 1]")
        if self.address is not None and self.backend != "ray":
            raise ConfigError("address: only meaningful with backend = 'ray'")
        if self.demo_budget is not None and self.demo_budget < 1:
            raise ConfigError(f"demo_budget: must be at least 1, got {self.demo_budget}")
        if (self.demo_budget is not None and self.demos is None
                and self.demo_budget > self.demo_transitions):
            raise ConfigError(f"demo_budget: {self.demo_budget} is more than the "
                              f"demo_transitions={self.demo_transitions} the study records")
        if self.demos is not None and self.demonstrator != AXIS_DEFAULTS["demonstrator"]:
            raise ConfigError(f"demonstrator: {self.demonstrator!r} is not used when demos "
                              f"names a dataset ({self.demos!r}); give one or the other")
        if self.batch_mixing != "none" and self.mode == "online":
            raise ConfigError("batch_mixing: per-batch mixing needs mode = 'fixed'")
        self._validate_mixing()
        try:
            self.learner_config().validate()
        except ValueError as e:
            raise ConfigError(str(e).replace("LearnerConfig.", "learner.", 1)) from None
        if self.max_steps is not None and self.max_steps < 1:
            raise ConfigError(f"max_steps: must be at least 1, got {self.max_steps}")
        if self.env != DEFAULT_ENV or self.success is not None or self.max_steps is not None:
            self._validate_task()
        else:
            check_learner_memory(self.learner_config(), "learner.hidden")

    def cell_env(self) -> Any:
        """What the cells train and evaluate on: ObstacleNav's `EnvParams` for the paper's
        task at its own episode limit, else the study's task."""
        if self.is_obstacle_nav() and self.max_steps is None:
            from mixreplay.tasks.obstacle_nav import EnvParams

            return EnvParams()
        return self.task()

    def is_obstacle_nav(self) -> bool:
        """True if the study's task is ObstacleNav (the paper's, with its layouts, oracle
        and planner)."""
        return self.env in (DEFAULT_ENV, "mixreplay/ObstacleNav-v0")

    def task(self) -> Any:
        """The study's task (`tasks.registry.get_task`; TaskError if it cannot be made)."""
        from mixreplay.tasks.registry import get_task

        return get_task(self.env, success=self.success, max_steps=self.max_steps)

    def task_demonstrator(self) -> str:
        """The demonstrator of a task other than ObstacleNav: `demonstrator`, or the task's
        own when it is the default ('path')."""
        from mixreplay.tasks.demonstrators import DEMONSTRATORS as BY_TASK

        own = BY_TASK.get(self._gymnasium_id(), {})
        if self.demonstrator == AXIS_DEFAULTS["demonstrator"] and own:
            return next(iter(own))
        return self.demonstrator

    def _gymnasium_id(self) -> str:
        """The Gymnasium id of the task's environment (a gymnax task's Gymnasium twin)."""
        return getattr(self.task(), "gymnasium_id", None) or self.env

    def _validate_task(self) -> None:
        from mixreplay.tasks.spec import TaskError

        try:
            task = self.task()
        except TaskError as e:
            raise ConfigError(f"env: {e}") from None
        spec = task.spec
        if self.is_obstacle_nav():
            check_learner_memory(self.learner_config(), "learner.hidden")
            return
        check_learner_memory_for(self.learner_config(), spec.obs_dim, spec.action.dim)
        if self.alignment != AXIS_DEFAULTS["alignment"]:
            raise ConfigError(f"alignment: {self.alignment!r} maps ObstacleNav's key actions; "
                              f"task {self.env} has Box actions (allowed: 'as-recorded')")
        if self.demos is None:
            from mixreplay.tasks.demonstrators import DEMONSTRATORS as BY_TASK

            own = BY_TASK.get(self._gymnasium_id(), {})
            if not own:
                raise ConfigError(f"demos: task {self.env} has no demonstrator of its own; "
                                  "give a Minari dataset of it with --demos ID")
            if self.task_demonstrator() not in own:
                raise ConfigError(f"demonstrator: {self.demonstrator!r} is not one of task "
                                  f"{self.env}'s ({', '.join(own)})")

    def _validate_mixing(self) -> None:
        if self.mixing not in MIXINGS:
            raise ConfigError(f"mixing: {self.mixing!r} is not one of {list(MIXINGS)}")
        if self.batch_mixing != "none" and self.mixing not in ("buffer",
                                                                f"batch-{self.batch_mixing}"):
            raise ConfigError(f"batch_mixing: {self.batch_mixing!r} contradicts mixing = "
                              f"{self.mixing!r}; set mixing alone (allowed: "
                              f"{', '.join(MIXINGS)})")
        if self.mixing != "buffer" and self.mode == "online":
            raise ConfigError(f"mixing: {self.mixing!r} needs mode = 'fixed' (with mode "
                              "'online' only 'buffer' is allowed)")
        for name in ("schedule", "priority"):
            if getattr(self, name) is not None and self.mixing != name:
                raise ConfigError(f"{name}: only used with mixing = {name!r} (mixing is "
                                  f"{self.mixing!r}); remove the [{name}] table")
        if self.mixing == "schedule":
            if self.schedule is None:
                raise ConfigError("schedule: mixing = 'schedule' needs a [schedule] table: "
                                  "kind = 'linear' with p0 and p1, or kind = 'steps' with "
                                  "episodes and p")
            try:
                self.schedule.check(self.episodes)
            except ValueError as e:
                raise ConfigError(str(e)) from None
        if self.mixing == "priority":
            try:
                self.priority_config().check()
            except ValueError as e:
                raise ConfigError(str(e)) from None

    def mixing_mode(self) -> str:
        """The mixing in effect: `mixing`, or 'batch-...' when the older `batch_mixing`
        field asks for per-batch mixing."""
        if self.batch_mixing != "none":
            return f"batch-{self.batch_mixing}"
        return self.mixing

    def uses_mixed_buffer(self) -> bool:
        """True if the cells train on the stage's mixed buffers (mixing 'buffer')."""
        return self.mixing_mode() == "buffer"

    def per_batch_mixing(self) -> str:
        """TrainConfig.batch_mixing of the cells: 'exact' / 'bernoulli' for per-batch
        mixing (a schedule's sampling), 'none' otherwise."""
        mode = self.mixing_mode()
        if mode == "schedule":
            assert self.schedule is not None
            return self.schedule.sampling
        return {"batch-exact": "exact", "batch-bernoulli": "bernoulli"}.get(mode, "none")

    def priority_config(self) -> PriorityConfig:
        """The prioritised replay's settings (the [priority] table, or the defaults)."""
        return self.priority if self.priority is not None else PriorityConfig()

    def learner_config(self) -> LearnerConfig:
        """The learner's config with the study's batch size."""
        return dataclasses.replace(self.learner, batch_size=self.batch_size)

    def checkpoint_episodes(self) -> list[int]:
        """Episode counts at which checkpoints are saved."""
        return list(range(self.checkpoint_every, self.episodes + 1, self.checkpoint_every))

    def evaluation_interval(self) -> int:
        """Episodes between evaluations (eval_every, or checkpoint_every if unset)."""
        return self.checkpoint_every if self.eval_every is None else self.eval_every

    def eval_episodes(self) -> list[int]:
        """Episode counts at which the policy is evaluated (each ends a training chunk)."""
        every = self.evaluation_interval()
        return list(range(every, self.episodes + 1, every))

    def data_seed_of(self, seed: int) -> int:
        """The data seed of training seed `seed`: data_seed (shared), data_seed + seed."""
        return self.data_seed if self.data_seeds == "shared" else self.data_seed + seed

    def data_seed_list(self) -> list[int]:
        """The data seeds the sweep's seeds use, in order, without repeats."""
        return sorted({self.data_seed_of(s) for _, s in self.cells()})

    def cells(self) -> list[tuple[float, int]]:
        """Every (p, seed) of the sweep, ratio-major."""
        seeds = range(self.first_seed, self.first_seed + self.seeds)
        return [(float(p), int(s)) for p in self.ratios for s in seeds]

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON/TOML-able view of every field."""
        d = dataclasses.asdict(self)
        d["ratios"] = [float(p) for p in self.ratios]
        d["learner"] = self.learner.to_dict()
        return {k: v for k, v in d.items()}

    def fingerprint(self, *, exclude: tuple[str, ...] = ()) -> dict[str, Any]:
        """The fields that decide results (execution fields and `exclude` left out)."""
        d = self.to_dict()
        for k in (*EXECUTION_FIELDS, "success_fraction", "allow_source_mismatch", "eval_policy",
                  *exclude):
            d.pop(k, None)
        for k, default in {**AXIS_DEFAULTS, **TASK_DEFAULTS}.items():
            if d.get(k, default) == default:
                d.pop(k, None)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any], *, where: str = "") -> StudyConfig:
        """Rebuild (and validate) from `to_dict` output or a TOML table."""
        d = dict(d)
        learner = d.pop("learner", None)
        if learner is not None:
            if not isinstance(learner, dict):
                raise ConfigError(f"{where}learner: expected a table, got {learner!r}")
            learner = _learner_from_mapping(learner, where=f"{where}learner.")
            d_cfg = from_mapping(cls, d, where=where, base=StudyConfig(learner=learner))
        else:
            d_cfg = from_mapping(cls, d, where=where)
        return d_cfg


def _learner_from_mapping(d: dict[str, Any], *, where: str) -> LearnerConfig:
    d = dict(d)
    if "hidden" in d:
        h = d["hidden"]
        if not isinstance(h, list | tuple) or not all(
            isinstance(x, int) and not isinstance(x, bool) for x in h
        ):
            raise ConfigError(f"{where}hidden: expected a list of integers, got {h!r}")
        d["hidden"] = tuple(int(x) for x in h)
    hidden = d.pop("hidden", None)
    try:
        cfg = from_mapping(LearnerConfig, d, where=where)
    except ConfigError:
        raise
    except ValueError as e:  # LearnerConfig.validate names the field as "LearnerConfig.x"
        raise ConfigError(str(e).replace("LearnerConfig.", where, 1)) from None
    if hidden is not None:
        cfg = dataclasses.replace(cfg, hidden=hidden)
    return cfg


def load_study_config(
    preset: str = "default",
    config_file: str | Path | None = None,
    overrides: dict[str, Any] | None = None,
) -> StudyConfig:
    """The preset, updated by the TOML file, updated by `overrides` (CLI values)."""
    if preset not in PRESETS:
        raise ConfigError(f"preset: {preset!r} is not one of {list(PRESETS)}")
    cfg = _merge(StudyConfig(), dict(PRESETS[preset]), where=f"preset {preset}: ")
    if config_file is not None:
        path = Path(config_file)
        data = read_toml(path)
        data.pop("variant", None)  # the [[variant]] tables: study.variants
        cfg = _merge(cfg, data, where=f"{path}: ")
    if overrides:
        cfg = _merge(cfg, overrides, where="--")
    return cfg


def read_toml(path: Path) -> dict[str, Any]:
    """The TOML file given as --config (ConfigError naming it if it cannot be read)."""
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: --config: is a folder, not a TOML file") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: --config: not UTF-8 text ({e.reason} at byte "
                          f"{e.start})") from None
    except OSError as e:
        raise ConfigError(f"{path}: --config: cannot read ({e.strerror or e})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None


def _merge(base: StudyConfig, data: dict[str, Any], *, where: str) -> StudyConfig:
    data = dict(data)
    learner = data.pop("learner", None)
    if learner is not None:
        if not isinstance(learner, dict):
            raise ConfigError(f"{where}learner: expected a table, got {learner!r}")
        merged = {**base.learner.to_dict(), **learner}
        base = dataclasses.replace(
            base, learner=_learner_from_mapping(merged, where=f"{where}learner.")
        )
    try:
        return from_mapping(StudyConfig, data, where="", base=base)
    except ConfigError as e:
        key, _, rest = str(e).partition(":")
        if where == "--":  # the command-line spelling of the key
            raise ConfigError(f"--{key.replace('_', '-')}:{rest}") from None
        raise ConfigError(f"{where}{key}:{rest}") from None
