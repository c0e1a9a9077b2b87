"""Action alignment: pure functions that rewrite the `action` field of a `Transition`.

The 5-vector [no-op, left, right, down, up] is over-parameterised: the environment only
uses the force u = sensitivity * (right - left, up - down) of the clipped vector, so a
keyboard demonstration (binary) and a self-exploration action (a softmax) can command
the same push with different vectors. The paper names this as a possible cause of the
mixing's trouble; these modes let a study test it:

- `as-recorded`: the actions unchanged;
- `nearest-key`: self-exploration actions (or all) replaced by the keyboard action
  (one of the 9 binary combinations) whose force is nearest;
- `canonical`: every action replaced by one representative of its force: the
  non-negative parts of the force on each axis, the no-op filling up to a sum of 1
  (keyboard actions are their own representatives).

Every function works on NumPy or JAX arrays and returns a new Transition.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from mixreplay.data.transition import SOURCE_SELF, Transition
from mixreplay.demos.keyboard import keys_to_action
from mixreplay.options import ConfigError

KEYBOARD_ACTIONS = np.stack(
    [keys_to_action(ax, ay) for ax in (-1, 0, 1) for ay in (-1, 0, 1)]
)
"""The 9 binary 5-vectors the keyboard produces (no key, 4 single keys, 4 diagonals)."""


def _xp(x):
    return jnp if isinstance(x, jax.Array) else np


def action_axes(action):
    """(..., 2) force per unit sensitivity, (right - left, up - down), of clipped actions."""
    xp = _xp(action)
    a = xp.clip(action, 0.0, 1.0)
    return xp.stack([a[..., 2] - a[..., 1], a[..., 4] - a[..., 3]], axis=-1)


def nearest_keyboard_actions(action):
    """Each action replaced by the keyboard action nearest in force space (first on ties)."""
    xp = _xp(action)
    keys = xp.asarray(KEYBOARD_ACTIONS, dtype=action.dtype)
    d = action_axes(action)[..., None, :] - action_axes(keys)
    best = xp.argmin(xp.sum(d * d, axis=-1), axis=-1)
    return keys[best]


def canonical_actions(action):
    """Each action replaced by its force's representative: [max(0, 1 - |fx| - |fy|),
    max(-fx, 0), max(fx, 0), max(-fy, 0), max(fy, 0)] with (fx, fy) = action_axes.

    right - left == fx and up - down == fy exactly (one of each pair is 0), so the
    force is unchanged bit for bit; the components sum to 1 when |fx| + |fy| <= 1.
    """
    xp = _xp(action)
    f = action_axes(action)
    fx, fy = f[..., 0], f[..., 1]
    zero = xp.zeros_like(fx)
    noop = xp.maximum(1.0 - xp.abs(fx) - xp.abs(fy), zero)
    out = xp.stack([noop, xp.maximum(-fx, zero), xp.maximum(fx, zero),
                    xp.maximum(-fy, zero), xp.maximum(fy, zero)], axis=-1)
    return out.astype(action.dtype)


def as_recorded(tr: Transition) -> Transition:
    """Mode (a): the transitions unchanged."""
    return tr


def to_nearest_keyboard(tr: Transition, *, only_source: int | None = SOURCE_SELF) -> Transition:
    """Mode (b): actions of `only_source` transitions (None: all) mapped to the nearest
    keyboard action; the rest are kept."""
    xp = _xp(tr.action)
    mapped = nearest_keyboard_actions(tr.action)
    if only_source is not None:
        mapped = xp.where((tr.source == only_source)[:, None], mapped, tr.action)
    return tr._replace(action=mapped)


def to_canonical(tr: Transition) -> Transition:
    """Mode (c): every action, from both sources, replaced by its canonical 5-vector."""
    return tr._replace(action=canonical_actions(tr.action))


ALIGNMENTS: dict[str, Callable[[Transition], Transition]] = {
    "as-recorded": as_recorded,
    "nearest-key": to_nearest_keyboard,
    "canonical": to_canonical,
}
"""The alignment modes by name (the study's `alignment` axis)."""


def align(tr: Transition, mode: str) -> Transition:
    """Apply the alignment mode named `mode`; an unknown name raises ConfigError."""
    try:
        fn = ALIGNMENTS[mode]
    except KeyError:
        raise ConfigError(
            f"alignment: {mode!r} is not one of {', '.join(ALIGNMENTS)}"
        ) from None
    return fn(tr)
