"""Action alignment: forces are kept exactly (canonical), keyboard actions are reached
(nearest-key), the other fields and the demonstrations are untouched."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mixreplay.data.alignment import (
    ALIGNMENTS,
    KEYBOARD_ACTIONS,
    action_axes,
    align,
    canonical_actions,
    nearest_keyboard_actions,
    to_canonical,
    to_nearest_keyboard,
)
from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF, Transition
from mixreplay.env import core
from mixreplay.env.core import EnvParams
from mixreplay.options import ConfigError

P = EnvParams()


def _batch(n: int = 4000, seed: int = 0) -> Transition:
    """Softmax self-exploration actions, raw out-of-range vectors and keyboard demos."""
    rng = np.random.default_rng(seed)
    logits = rng.normal(0, 3, (n, 5))
    soft = np.exp(logits) / np.exp(logits).sum(1, keepdims=True)
    raw = rng.uniform(-0.5, 1.5, (n // 4, 5))  # the env clips these to [0, 1]
    keys = KEYBOARD_ACTIONS[rng.integers(0, 9, n // 2)]
    action = np.concatenate([soft, raw, keys]).astype(np.float32)
    m = len(action)
    source = np.concatenate([np.full(n + n // 4, SOURCE_SELF), np.full(n // 2, SOURCE_DEMO)])
    return Transition(
        obs=rng.normal(size=(m, P.obs_dim)).astype(np.float32), action=action,
        reward=rng.normal(size=m).astype(np.float32),
        next_obs=rng.normal(size=(m, P.obs_dim)).astype(np.float32),
        terminated=rng.random(m) < 0.1, truncated=rng.random(m) < 0.1,
        source=source.astype(np.int8),
    )


def _env_force(action: np.ndarray) -> np.ndarray:
    return np.asarray(jax.vmap(lambda a: core.action_force(a, P))(jnp.asarray(action)))


def test_keyboard_actions_are_the_nine_binary_combinations():
    assert KEYBOARD_ACTIONS.shape == (9, 5)
    forces = {tuple(f) for f in action_axes(KEYBOARD_ACTIONS)}
    assert forces == {(x, y) for x in (-1.0, 0.0, 1.0) for y in (-1.0, 0.0, 1.0)}
    np.testing.assert_array_equal(KEYBOARD_ACTIONS[:, 0], KEYBOARD_ACTIONS[:, 1:].sum(1) == 0)


def test_canonical_keeps_the_environment_force_exactly():
    tr = _batch()
    out = to_canonical(tr)
    np.testing.assert_array_equal(_env_force(out.action), _env_force(tr.action))
    assert out.action.dtype == np.float32 and (out.action >= 0).all() and (out.action <= 1).all()
    # One representative per force: two different vectors with one force map to one vector.
    a = np.array([[0.25, 0.125, 0.5, 0.375, 0.375], [0.0, 0.0, 0.375, 0.0, 0.0]], np.float32)
    np.testing.assert_array_equal(canonical_actions(a)[0], canonical_actions(a)[1])
    np.testing.assert_array_equal(canonical_actions(a)[0], [0.625, 0, 0.375, 0, 0])
    # Softmax actions (|fx| + |fy| <= 1) give vectors summing to 1.
    soft = out.action[:4000]
    np.testing.assert_allclose(soft.sum(1), 1.0, atol=1e-6)
    # Keyboard actions are their own representatives, and it is idempotent.
    np.testing.assert_array_equal(canonical_actions(KEYBOARD_ACTIONS), KEYBOARD_ACTIONS)
    np.testing.assert_array_equal(canonical_actions(out.action), out.action)
    for f in ("obs", "reward", "next_obs", "terminated", "truncated", "source"):
        np.testing.assert_array_equal(getattr(out, f), getattr(tr, f))


def test_nearest_key_lands_on_a_keyboard_action_nearest_in_force():
    tr = _batch()
    out = to_nearest_keyboard(tr)
    is_key = (out.action[:, None, :] == KEYBOARD_ACTIONS[None]).all(-1).any(-1)
    assert is_key.all()
    self_ = tr.source == SOURCE_SELF
    # Demonstrations are kept as they are; self-exploration is moved.
    np.testing.assert_array_equal(out.action[~self_], tr.action[~self_])
    assert not np.array_equal(out.action[self_], tr.action[self_])
    # Nearest: no keyboard force is closer than the chosen one.
    f = action_axes(tr.action[self_])
    chosen = np.sum((action_axes(out.action[self_]) - f) ** 2, -1)
    every = np.sum((action_axes(KEYBOARD_ACTIONS)[None] - f[:, None]) ** 2, -1)
    np.testing.assert_allclose(chosen, every.min(1), rtol=0, atol=1e-6)
    # Already-keyboard actions map to themselves; only_source=None maps every action.
    np.testing.assert_array_equal(nearest_keyboard_actions(KEYBOARD_ACTIONS), KEYBOARD_ACTIONS)
    every_src = to_nearest_keyboard(tr, only_source=None)
    assert (every_src.action[:, None, :] == KEYBOARD_ACTIONS[None]).all(-1).any(-1).all()


def test_works_on_jax_arrays_and_by_name():
    tr = _batch(400)
    jtr = Transition(*(jnp.asarray(x) for x in tr))
    for mode in ALIGNMENTS:
        out_np, out_jax = align(tr, mode), align(jtr, mode)
        assert isinstance(out_jax.action, jax.Array)
        np.testing.assert_allclose(np.asarray(out_jax.action), out_np.action, atol=1e-7)
    assert align(tr, "as-recorded") is tr
    with pytest.raises(ConfigError, match="alignment: 'nearest' is not one of as-recorded"):
        align(tr, "nearest")
