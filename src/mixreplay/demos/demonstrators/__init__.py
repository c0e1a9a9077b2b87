"""The demonstrators by name: the levels of a study's demonstration-quality axis.

Each entry names its settings class, its default settings and its rollout (the policy
`path_follower.generate` plays; None is the path follower's). All of them press the
keyboard's binary keys and write datasets labelled `scripted`.

- `path`: the oracle-path follower of `path_follower.py` at its defaults;
- `noisy`: the same with a random key combination on `NOISY_SLIP` of the steps;
- `human-like`: steers by sight with a reaction delay, holds, wrong turns (`humanlike.py`);
- `random-keys`: uniformly random key combinations, held a geometric number of steps.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from mixreplay.demos.demonstrators import humanlike, path_follower
from mixreplay.demos.demonstrators.humanlike import HumanLikeSettings, RandomKeySettings
from mixreplay.demos.demonstrators.path_follower import DemoSettings
from mixreplay.env.core import EnvParams
from mixreplay.options import ConfigError, from_mapping

NOISY_SLIP = 0.3
"""Slip probability of the `noisy` path follower (the default follower slips 0.01)."""


@dataclass(frozen=True)
class Demonstrator:
    """One named demonstrator."""

    name: str
    settings_cls: type
    defaults: Any
    rollout: Callable | None


DEMONSTRATORS: dict[str, Demonstrator] = {
    "path": Demonstrator("path", DemoSettings, DemoSettings(), None),
    "noisy": Demonstrator("noisy", DemoSettings, DemoSettings(slip=NOISY_SLIP), None),
    "human-like": Demonstrator("human-like", HumanLikeSettings, HumanLikeSettings(),
                               humanlike.rollout),
    "random-keys": Demonstrator("random-keys", RandomKeySettings, RandomKeySettings(),
                                humanlike.random_rollout),
}
"""Every demonstrator by name (the CLI's `--demonstrator` choices)."""


def get(name: str) -> Demonstrator:
    """The demonstrator named `name`; an unknown name raises ConfigError listing them."""
    try:
        return DEMONSTRATORS[name]
    except KeyError:
        raise ConfigError(
            f"demonstrator: {name!r} is not one of {', '.join(DEMONSTRATORS)}"
        ) from None


def make_settings(name: str, overrides: dict[str, Any] | None = None) -> Any:
    """The settings of demonstrator `name`: its defaults with `overrides` (validated;
    an unknown or wrongly typed field raises ConfigError naming it)."""
    demo = get(name)
    return from_mapping(demo.settings_cls, dict(overrides or {}),
                        where=f"demonstrator {name}: ", base=demo.defaults)


def play_layouts(name: str, settings: Any, seed: int, layout_indices: np.ndarray,
                 params: EnvParams, *, batch: int | None = None) -> list[path_follower.Episode]:
    """`path_follower.play_layouts` with demonstrator `name` (settings of its class)."""
    return path_follower.play_layouts(seed, layout_indices, settings, params, batch=batch,
                                 rollout=get(name).rollout)


def generate(name: str, writer: Any, count: int, seed: int, settings: Any,
             params: EnvParams, **kwargs: Any) -> int:
    """`path_follower.generate` with demonstrator `name` (settings of its class)."""
    return path_follower.generate(writer, count, seed, settings, params,
                             rollout=get(name).rollout, **kwargs)


def settings_dict(settings: Any) -> dict[str, Any]:
    """Plain dict of any demonstrator's settings (dataset metadata)."""
    return dataclasses.asdict(settings)
