"""Checkpoints as flax msgpack (a format that cannot run code), with a sha256 content hash.

A checkpoint file is one msgpack map {"format", "params", "metadata"}: the parameters
as flax's state dict and the metadata as plain JSON text. The parameters are written in
a canonical form (every mapping's keys sorted), so the hash depends on the weights and
their names only, not on the key order of the dict they came in (a restored dict may
order its keys differently from the one that was saved). Loading restores into a
template pytree, so shapes and structure are checked against what the caller expects.
Writes are atomic: a temporary file in the same directory, then os.replace.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import flax.serialization
import msgpack

from mixreplay.errors import MixreplayError
from mixreplay.fileio import atomic_write_bytes

FORMAT = "mixreplay-checkpoint-v1"


class CheckpointError(MixreplayError, ValueError):
    """A checkpoint file is missing, corrupt, or does not match the template."""


def sha256_bytes(data: bytes) -> str:
    """Hex sha256 of `data`."""
    return hashlib.sha256(data).hexdigest()


def _sorted_state(state: Any) -> Any:
    if isinstance(state, dict):
        return {k: _sorted_state(state[k]) for k in sorted(state, key=str)}
    return state


def canonical_bytes(params: Any) -> bytes:
    """msgpack bytes of `params`' flax state dict with every mapping's keys sorted."""
    state = flax.serialization.to_state_dict(params)
    return flax.serialization.msgpack_serialize(_sorted_state(state))


def params_hash(params: Any) -> str:
    """Content hash of a parameter pytree: sha256 of its canonical msgpack bytes."""
    return sha256_bytes(canonical_bytes(params))


def save_checkpoint(
    path: str | os.PathLike, params: Any, metadata: dict[str, Any] | None = None
) -> str:
    """Save `params` (any pytree of arrays) and JSON-able `metadata` atomically.

    Returns the content hash: sha256 of the parameters' canonical msgpack bytes
    (independent of the metadata and of key order, so the same network always has the
    same hash).
    """
    params_bytes = canonical_bytes(params)
    digest = sha256_bytes(params_bytes)
    meta = dict(metadata or {})
    meta["params_sha256"] = digest
    blob = msgpack.packb(
        {"format": FORMAT, "params": params_bytes, "metadata": json.dumps(meta, sort_keys=True)},
        use_bin_type=True,
    )
    atomic_write_bytes(path, blob)
    return digest


def load_checkpoint(path: str | os.PathLike, template: Any) -> tuple[Any, dict[str, Any]]:
    """(params, metadata) from `path`, restored into the structure of `template`.

    Verifies the stored hash; raises CheckpointError naming the file on any mismatch.
    """
    path = Path(path)
    try:
        blob = path.read_bytes()
    except OSError as e:
        raise CheckpointError(f"{path}: cannot read checkpoint ({e.strerror})") from e
    try:
        record = msgpack.unpackb(blob, raw=False)
    except Exception as e:  # msgpack raises several unrelated types
        raise CheckpointError(f"{path}: not a mixreplay checkpoint (msgpack: {e})") from e
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a mixreplay checkpoint (expected format {FORMAT!r})")
    params_bytes = record.get("params")
    if not isinstance(params_bytes, bytes):
        raise CheckpointError(f"{path}: field 'params' is missing")
    try:
        metadata = json.loads(record.get("metadata", "{}"))
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path}: field 'metadata' is not JSON ({e})") from e
    digest = sha256_bytes(params_bytes)
    if metadata.get("params_sha256") != digest:
        raise CheckpointError(f"{path}: content hash mismatch (file is corrupt)")
    try:
        params = flax.serialization.from_bytes(template, params_bytes)
    except Exception as e:
        raise CheckpointError(f"{path}: field 'params' does not match the template ({e})") from e
    _check_shapes(path, template, params)
    return params, metadata


def _check_shapes(path: Path, template: Any, params: Any) -> None:
    import jax
    import numpy as np

    flat_t, _ = jax.tree_util.tree_flatten_with_path(template)
    flat_p = jax.tree.leaves(params)
    for (kp, t), p in zip(flat_t, flat_p, strict=True):
        if np.shape(t) != np.shape(p):
            raise CheckpointError(
                f"{path}: field 'params{jax.tree_util.keystr(kp)}' has shape {np.shape(p)}, "
                f"expected {np.shape(t)}"
            )
