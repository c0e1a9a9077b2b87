"""What the keyboard recorder and the scripted demonstrator share: the seeded layout
sequence and the keyboard's binary action vector."""

from __future__ import annotations

import numpy as np

from mixreplay.env.core import MAX_LAYOUT_SEED

_M64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def _splitmix64(x: np.ndarray) -> np.ndarray:
    x = (x + np.uint64(0x9E3779B97F4A7C15)) & _M64
    x = ((x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & _M64
    x = ((x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & _M64
    return x ^ (x >> np.uint64(31))


def layout_seeds(seed: int, start: int, count: int) -> np.ndarray:
    """Layout seeds number `start .. start+count-1` of the sequence named by `seed` (int32).

    Each entry depends only on (seed, index), so a resumed recording continues exactly
    where the last one stopped, and different seeds give different sequences.
    """
    if count < 0 or start < 0:
        raise ValueError(f"layout_seeds: start and count must be >= 0, got {start}, {count}")
    return layout_seeds_at(seed, np.arange(start, start + count))


def layout_seeds_at(seed: int, indices: np.ndarray) -> np.ndarray:
    """`layout_seeds` at arbitrary indices (>= 0) of the sequence named by `seed`."""
    idx = np.asarray(indices, dtype=np.int64).reshape(-1)
    if np.any(idx < 0):
        raise ValueError("layout_seeds_at: indices must be >= 0")
    with np.errstate(over="ignore"):
        base = _splitmix64(np.asarray([int(seed) & 0xFFFFFFFFFFFFFFFF], dtype=np.uint64))[0]
        mixed = _splitmix64((idx.astype(np.uint64) * np.uint64(0xD1B54A32D192ED03) + base) & _M64)
    return (mixed % np.uint64(MAX_LAYOUT_SEED)).astype(np.int32)


def keys_to_action(ax: int, ay: int) -> np.ndarray:
    """The 5-vector [no-op, left, right, down, up] of an axis press (each -1, 0 or +1).

    No key gives the no-op; one or two orthogonal keys give a direction or a diagonal.
    """
    action = np.zeros(5, np.float32)
    action[1] = ax < 0
    action[2] = ax > 0
    action[3] = ay < 0
    action[4] = ay > 0
    action[0] = ax == 0 and ay == 0
    return action
