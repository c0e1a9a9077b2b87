"""A demonstration ratio that changes during training: p as a function of the episode.

Two kinds, both written as a small table (the study's `[schedule]`):

    kind = "linear"                   # p0 at the first episode, p1 at the last,
    p0 = 0.75                         # straight in between (MoDem's 0.75 -> 0.25)
    p1 = 0.25

    kind = "steps"                    # p[k] from episode episodes[k] on
    episodes = [0, 300, 600]          # strictly increasing, the first 0
    p = [0.75, 0.5, 0.25]

The updates after episode e (0-based) sample with p(e). Linear: p(e) = p0 + (p1 - p0)
* e / (E - 1) over E training episodes (p0 throughout if E = 1). `schedule_p` is
jittable, the episode a traced value (the training loop's scan).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal

import jax
import jax.numpy as jnp


@dataclass(frozen=True)
class RatioSchedule:
    """The demonstration ratio p over training (kind 'linear' or 'steps')."""

    kind: Literal["linear", "steps"] = "linear"
    """'linear': from p0 at the first episode to p1 at the last; 'steps': p[k] from
    episode episodes[k] on."""
    p0: float | None = None
    """Linear: p at the first episode, in [0, 1]."""
    p1: float | None = None
    """Linear: p at the last episode, in [0, 1]."""
    episodes: tuple[float, ...] | None = None
    """Steps: the episodes (0-based) at which p changes, strictly increasing, the first 0."""
    p: tuple[float, ...] | None = None
    """Steps: p from each of those episodes on, each in [0, 1] (as many as episodes)."""
    sampling: Literal["exact", "bernoulli"] = "exact"
    """How a batch takes its share p(e): round(p(e) x batch) demonstrations ('exact') or
    each sample a demonstration with probability p(e) ('bernoulli')."""

    def check(self, episodes: int | None = None, *, where: str = "schedule.") -> None:
        """Raise ValueError naming the first invalid field (`where` + field) and the
        allowed values; with `episodes`, step points must lie inside training."""
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"{where}{name}: {why}")

        if self.kind not in ("linear", "steps"):
            raise bad("kind", f"{self.kind!r} is not one of ['linear', 'steps']")
        if self.sampling not in ("exact", "bernoulli"):
            raise bad("sampling", f"{self.sampling!r} is not one of ['exact', 'bernoulli']")
        if self.kind == "linear":
            for name in ("p0", "p1"):
                value = getattr(self, name)
                if value is None:
                    raise bad(name, "kind 'linear' needs p0 and p1, each in [0, 1]")
                if not 0.0 <= value <= 1.0:
                    raise bad(name, f"{value} is outside [0, 1]")
            for name in ("episodes", "p"):
                if getattr(self, name) is not None:
                    raise bad(name, "only used with kind = 'steps' (kind 'linear' takes "
                                    "p0 and p1)")
            return
        for name in ("p0", "p1"):
            if getattr(self, name) is not None:
                raise bad(name, "only used with kind = 'linear' (kind 'steps' takes "
                                "episodes and p)")
        if not self.episodes or self.p is None:
            raise bad("episodes", "kind 'steps' needs episodes = [0, ...] (strictly "
                                  "increasing) and p = [...] (one value in [0, 1] each)")
        if len(self.p) != len(self.episodes):
            raise bad("p", f"{len(self.p)} values for {len(self.episodes)} episodes "
                           "(one p per step point)")
        for e in self.episodes:
            if not math.isfinite(e) or e != int(e):
                raise bad("episodes", f"{e} is not a whole episode number")
        if self.episodes[0] != 0:
            raise bad("episodes", f"the first step point must be 0 (p from the start of "
                                  f"training), got {int(self.episodes[0])}")
        if any(b <= a for a, b in zip(self.episodes, self.episodes[1:], strict=False)):
            raise bad("episodes", f"{[int(e) for e in self.episodes]} is not strictly "
                                  "increasing")
        if episodes is not None and self.episodes[-1] >= episodes:
            raise bad("episodes", f"step point {int(self.episodes[-1])} is never reached "
                                  f"(training runs episodes 0 .. {episodes - 1})")
        for value in self.p:
            if not 0.0 <= value <= 1.0:
                raise bad("p", f"{value} is outside [0, 1]")

    def describe(self) -> str:
        """One line for reports, e.g. 'linear 0.75 -> 0.25'."""
        if self.kind == "linear":
            return f"linear {self.p0:g} -> {self.p1:g} ({self.sampling})"
        steps = ", ".join(f"{v:g} from episode {int(e)}"
                          for e, v in zip(self.episodes or (), self.p or (), strict=True))
        return f"steps: {steps} ({self.sampling})"

    def to_dict(self) -> dict[str, Any]:
        """The TOML table (only the fields of its kind)."""
        d = dataclasses.asdict(self)
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()
                if v is not None}


def schedule_p(schedule: RatioSchedule, episode: jax.Array | int, episodes: int) -> jax.Array:
    """p(episode) as float32 (jittable; `episode` may be traced, `episodes` is the run's
    number of training episodes)."""
    e = jnp.asarray(episode, jnp.float32)
    if schedule.kind == "linear":
        p0, p1 = jnp.float32(schedule.p0), jnp.float32(schedule.p1)
        if episodes <= 1:
            return p0
        t = jnp.clip(e / jnp.float32(episodes - 1), 0.0, 1.0)
        return p0 + (p1 - p0) * t
    points = jnp.asarray(schedule.episodes, jnp.float32)
    values = jnp.asarray(schedule.p, jnp.float32)
    k = jnp.searchsorted(points, e, side="right") - 1
    return values[jnp.clip(k, 0, values.shape[0] - 1)]


def mean_schedule_p(schedule: RatioSchedule, episodes: int) -> float:
    """The schedule's p averaged over the run's episodes (the constant p it spends as
    many demonstrations as)."""
    import numpy as np

    return float(np.mean(np.asarray(jax.device_get(
        jax.vmap(lambda e: schedule_p(schedule, e, episodes))(jnp.arange(episodes))))))
