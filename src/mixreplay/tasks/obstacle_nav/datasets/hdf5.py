"""Minari's hdf5 layout: one `episode_<i>` group per episode in `main_data.hdf5`."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from mixreplay.data.datasets.paths import DatasetError
from mixreplay.tasks.obstacle_nav.datasets.metadata import _require_regular


def _write_hdf5(file: Path, episodes: Iterator[tuple], *, mixed: bool) -> int:
    """Minari's hdf5 layout: one group `episode_<i>` per episode."""
    import h5py

    total = 0
    with h5py.File(file, "w", track_order=True) as f:
        for i, (obs, actions, rewards, terms, truncs, src, ep_meta) in enumerate(episodes):
            g = f.create_group(f"episode_{i}")
            for k, v in ep_meta.items():
                g.attrs[k] = v
            g["observations"] = obs
            g["actions"] = actions
            g["rewards"] = rewards
            g["terminations"] = terms
            g["truncations"] = truncs
            infos = g.create_group("infos")  # Minari expects the group, even empty
            if mixed:
                infos["source"] = np.concatenate([src, src[-1:]]).astype(np.int8)
            total += 1
    return total


def _read_hdf5_episodes(file: Path, total: int, obs_dim: int) -> Iterator[dict[str, Any]]:
    import h5py

    _require_regular(file, "(whole file)")
    try:
        f = h5py.File(file, "r")
    except (OSError, ValueError) as e:
        raise DatasetError(
            f"{file}: (whole file): not a readable HDF5 file, truncated or corrupt ({e})"
        ) from None
    with f:
        for i in range(total):
            name = f"episode_{i}"
            try:
                g = f[name]
            except (KeyError, OSError, ValueError) as e:
                raise DatasetError(f"{file}: {name}: episode group unreadable ({e})") from None
            ep: dict[str, Any] = {"file": file, "meta": {k: _attr(v) for k, v in g.attrs.items()}}
            for key, kind in (("observations", "f"), ("actions", "f"), ("rewards", "f"),
                              ("terminations", "b"), ("truncations", "b")):
                try:
                    arr = np.asarray(g[key][()])
                except (KeyError, OSError, ValueError) as e:
                    raise DatasetError(f"{file}: {name}/{key}: unreadable ({e})") from None
                if arr.dtype.kind != kind:
                    raise DatasetError(
                        f"{file}: {name}/{key}: dtype {arr.dtype}, expected "
                        + ("a float type" if kind == "f" else "bool")
                    )
                ep[key] = arr
            obs = ep["observations"]
            if obs.ndim != 2 or obs.shape[1] != obs_dim:
                raise DatasetError(
                    f"{file}: {name}/observations: shape {obs.shape}, expected (T+1, {obs_dim}) "
                    "(width set by the dataset's env_params)"
                )
            if "infos" in g and "source" in g["infos"]:
                ep["source"] = np.asarray(g["infos"]["source"][()])[:-1]
            yield ep


def _attr(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, bytes):
        return v.decode()
    return v
