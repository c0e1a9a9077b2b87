"""Minari's arrow layout: one directory per episode (`part-0.arrow` + `metadata.json`).

The episode's `metadata.json` records the sha256 of its `part-0.arrow` (`DIGEST_KEY`),
computed from the bytes written; loading compares it with the bytes read.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

import numpy as np

from mixreplay.data.datasets.paths import EPISODE_FILE, METADATA_FILE, DatasetError
from mixreplay.env.core import ACTION_DIM
from mixreplay.tasks.obstacle_nav.datasets.metadata import _fsync_dir, _require_regular, _write_json

DIGEST_KEY = "sha256"
"""Key of an episode's metadata.json: the sha256 (hex) of its part-0.arrow."""


def _fixed_list(values: np.ndarray):
    import pyarrow as pa

    values = np.ascontiguousarray(values)
    return pa.FixedSizeListArray.from_arrays(
        pa.array(values.reshape(-1)), list_size=values.shape[1]
    )


def _write_arrow_episode(
    ep_dir: Path,
    obs: np.ndarray,
    actions: np.ndarray,
    rewards: np.ndarray,
    terms: np.ndarray,
    truncs: np.ndarray,
    source_steps: np.ndarray | None,
    ep_meta: dict[str, Any],
    *,
    durable: bool,
) -> int:
    """One episode in Minari's arrow layout (per-step columns padded to T+1 rows)."""
    import pyarrow as pa
    import pyarrow.ipc as ipc

    def padded(x: np.ndarray) -> np.ndarray:  # one zero row more, as Minari stores them
        out = np.zeros((x.shape[0] + 1, *x.shape[1:]), x.dtype)
        out[:-1] = x
        return out

    columns = {
        "observations": _fixed_list(obs),
        "actions": _fixed_list(padded(actions)),
        "rewards": pa.array(padded(rewards)),
        "terminations": pa.array(padded(terms)),
        "truncations": pa.array(padded(truncs)),
    }
    if source_steps is not None:
        src = np.asarray(source_steps, dtype=np.int8)
        src = np.concatenate([src, src[-1:]])
        columns["infos"] = pa.StructArray.from_arrays([pa.array(src)], names=["source"])
    batch = pa.RecordBatch.from_pydict(columns)
    sink = pa.BufferOutputStream()
    with ipc.new_file(sink, batch.schema) as writer:
        writer.write_batch(batch)
    payload = sink.getvalue()
    ep_meta = {**ep_meta, DIGEST_KEY: hashlib.sha256(payload).hexdigest()}
    ep_dir.mkdir()
    file = ep_dir / EPISODE_FILE
    try:
        with open(file, "wb") as fh:
            fh.write(payload)
            if durable:
                fh.flush()
                os.fsync(fh.fileno())
    except OSError as e:  # a full disk or a file-size limit: the error names no file
        if e.filename is not None:
            raise
        raise OSError(e.errno, e.strerror, str(file)) from e
    size = file.stat().st_size
    size += _write_json(ep_dir / METADATA_FILE, ep_meta, durable=durable)
    if durable:
        _fsync_dir(ep_dir)
    return size


def _column(table: Any, name: str, file: Path, *, required: bool = True) -> Any:
    if name not in table.column_names:
        if not required:
            return None
        raise DatasetError(f"{file}: {name}: column is missing")
    return table.column(name).combine_chunks()


def _fixed_list_to_numpy(col: Any, name: str, width: int, file: Path) -> np.ndarray:
    import pyarrow as pa

    if not pa.types.is_fixed_size_list(col.type):
        raise DatasetError(f"{file}: {name}: expected fixed-size float lists, got {col.type}")
    if col.type.list_size != width:
        raise DatasetError(
            f"{file}: {name}: width {col.type.list_size}, expected {width} "
            "(set by the dataset's env_params)"
        )
    if not pa.types.is_floating(col.type.value_type):
        raise DatasetError(f"{file}: {name}: dtype {col.type.value_type}, expected float32")
    return col.flatten().to_numpy(zero_copy_only=False).reshape(-1, width)


def _plain_to_numpy(col: Any, name: str, kind: str, file: Path) -> np.ndarray:
    arr = col.to_numpy(zero_copy_only=False)
    if kind == "f" and arr.dtype.kind != "f":
        raise DatasetError(f"{file}: {name}: dtype {arr.dtype}, expected a float type")
    if kind == "b" and arr.dtype.kind != "b":
        raise DatasetError(f"{file}: {name}: dtype {arr.dtype}, expected bool")
    return arr


def _read_arrow_episode(ep_dir: Path, obs_dim: int) -> dict[str, np.ndarray]:
    import pyarrow as pa
    import pyarrow.ipc as ipc

    if (ep_dir / EPISODE_FILE).is_file():
        files = [ep_dir / EPISODE_FILE]
    else:
        files = sorted(ep_dir.glob("*.arrow")) if ep_dir.is_dir() else []
    if not files:
        raise DatasetError(f"{ep_dir}: observations: episode directory has no .arrow file")
    tables = []
    digest = None
    for file in files:
        _require_regular(file, "(whole file)")
        try:
            with open(file, "rb") as src:  # read, not mmap: the arrays outlive it
                raw = src.read()
            digest = hashlib.sha256(raw).hexdigest()
            tables.append(ipc.open_file(pa.py_buffer(raw)).read_all())
        except (pa.ArrowException, OSError) as e:
            raise DatasetError(
                f"{file}: (whole file): not a readable Arrow file, truncated or corrupt ({e})"
            ) from None
    table = pa.concat_tables(tables) if len(tables) > 1 else tables[0]
    file = files[0]
    out = {
        "observations": _fixed_list_to_numpy(
            _column(table, "observations", file), "observations", obs_dim, file
        ),
        "actions": _fixed_list_to_numpy(
            _column(table, "actions", file), "actions", ACTION_DIM, file
        )[:-1],
        "rewards": _plain_to_numpy(_column(table, "rewards", file), "rewards", "f", file)[:-1],
        "terminations": _plain_to_numpy(
            _column(table, "terminations", file), "terminations", "b", file
        )[:-1],
        "truncations": _plain_to_numpy(
            _column(table, "truncations", file), "truncations", "b", file
        )[:-1],
        "file": file,
        "sha256": digest if len(files) == 1 else None,  # of the bytes read
    }
    infos = _column(table, "infos", file, required=False)
    if infos is not None and "source" in [f.name for f in infos.type]:
        out["source"] = infos.field("source").to_numpy(zero_copy_only=False)[:-1]
    return out
