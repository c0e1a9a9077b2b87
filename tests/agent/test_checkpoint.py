"""Checkpoints: round trip, content hash, refusal of corrupt or mismatched files."""

import jax
import numpy as np
import pytest

from mixreplay.agent.checkpoint import (
    CheckpointError,
    load_checkpoint,
    params_hash,
    save_checkpoint,
)
from mixreplay.agent.ddpg import LearnerConfig, init_learner

LC = LearnerConfig(hidden=(8, 8))


def _params(seed=0, cfg=LC):
    return init_learner(jax.random.PRNGKey(seed), 6, cfg).actor_params


def test_round_trip_and_hash(tmp_path):
    params = _params()
    path = tmp_path / "ckpt" / "agent.msgpack"
    digest = save_checkpoint(path, params, {"episode": 100, "p": 0.5})
    assert digest == params_hash(params) and len(digest) == 64
    assert [p.name for p in path.parent.iterdir()] == ["agent.msgpack"]  # no temp file left
    loaded, meta = load_checkpoint(path, _params(seed=1))
    assert meta["episode"] == 100 and meta["p"] == 0.5 and meta["params_sha256"] == digest
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(loaded), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # same network, same hash; another network, another hash
    assert save_checkpoint(tmp_path / "again.msgpack", params, {"other": 1}) == digest
    assert params_hash(_params(seed=2)) != digest


def test_refuses_corrupt_and_mismatched(tmp_path):
    path = tmp_path / "agent.msgpack"
    save_checkpoint(path, _params(), {})
    good = path.read_bytes()
    # flip one byte inside the parameters
    bad = bytearray(good)
    bad[len(bad) // 2] ^= 0xFF
    path.write_bytes(bytes(bad))
    with pytest.raises(CheckpointError, match="agent.msgpack"):
        load_checkpoint(path, _params())
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a mixreplay checkpoint"):
        load_checkpoint(path, _params())
    path.write_bytes(good)
    with pytest.raises(CheckpointError, match="shape|template"):
        load_checkpoint(path, _params(cfg=LearnerConfig(hidden=(4, 8))))
    with pytest.raises(CheckpointError, match="cannot read"):
        load_checkpoint(tmp_path / "missing.msgpack", _params())
