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


def _paths(tree, prefix=()):
    """Leaf key paths in the dict's own (insertion) order."""
    if isinstance(tree, dict):
        return [q for k in tree for q in _paths(tree[k], (*prefix, k))]
    return [prefix]


def _reversed_keys(tree):
    if isinstance(tree, dict):
        return {k: _reversed_keys(tree[k]) for k in reversed(list(tree))}
    return tree


def test_hash_ignores_key_order_of_a_restored_dict(tmp_path):
    """A resumed run restores the same weights into a dict with another key order: the
    hash (and the saved file) must be the same."""
    import flax.serialization

    params = jax.tree.map(np.asarray, _params())
    params = flax.serialization.to_state_dict(params)
    other = _reversed_keys(params)
    assert _paths(other) == _paths(params)[::-1]  # really another order
    digest = save_checkpoint(tmp_path / "a.msgpack", params, {})
    assert params_hash(other) == params_hash(params) == digest
    assert save_checkpoint(tmp_path / "b.msgpack", other, {}) == digest
    assert (tmp_path / "a.msgpack").read_bytes() == (tmp_path / "b.msgpack").read_bytes()
    # restore (the resume path) -> same hash; each restore into either order
    restored, meta = load_checkpoint(tmp_path / "b.msgpack", other)
    assert meta["params_sha256"] == digest and params_hash(restored) == digest
    # a one-ulp change in one weight still changes it
    leaves, tree = jax.tree.flatten(params)
    leaves[0] = np.nextafter(leaves[0], np.inf)
    assert params_hash(jax.tree.unflatten(tree, leaves)) != digest
