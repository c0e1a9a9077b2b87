"""The paper's buffer-level mixture of demonstrations and self-exploration.

A mixed buffer has N slots. Slot i holds a demonstration with probability p and a
self-exploration transition otherwise (one uniform draw per slot). Each source is
read without replacement in its own seeded random order: the k-th demonstration slot
holds the k-th demonstration of a random permutation of the demonstrations.

Running out: the paper's sizes (both sources 100,000, N = 100,000) can never run out.
With a smaller source (a short human recording, say) the default is to refuse with a
message giving the counts (`exhausted="error"`); `exhausted="cycle"` instead starts
the source's order again from the beginning, so a transition repeats only after every
transition of its source has been used once.

The same key gives nested buffers across ratios (common random numbers): a slot that
is a demonstration at p is one at every p' > p, and the demonstrations used at p are
a prefix of those used at p'. Ratio comparisons are then not blurred by which
transitions happened to be drawn.

On disk a mixed buffer is not re-written as transitions: its slots are not
consecutive steps of any episode, so a Minari dataset of it would either invent
episode boundaries or hold 100,000 one-step episodes (slow to write, and the
`truncated` flag would have to be faked). It is saved as the slot -> (source, index)
map (`save_mixed`, safetensors, no pickle) plus a JSON manifest naming the two source
Minari datasets and their content digests; `load_mixed` rebuilds the exact
transitions from the sources and refuses if a source changed.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from safetensors.numpy import load_file, save_file

from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF, Transition
from mixreplay.errors import MixreplayError
from mixreplay.fileio import atomic_target, read_json, write_json

Exhausted = Literal["error", "cycle"]


class MixingError(MixreplayError, ValueError):
    """A mixture cannot be built or loaded as asked; the message says why."""


@dataclass(frozen=True)
class MixedBuffer:
    """A mixed replay buffer: the transitions and where each slot came from."""

    transitions: Transition
    """The N slots, `source` set to SOURCE_DEMO or SOURCE_SELF."""
    slot_source: np.ndarray
    """(N,) int8: the source of each slot."""
    slot_index: np.ndarray
    """(N,) int64: the slot's index inside its source dataset."""
    p: float
    """The demonstration probability the buffer was drawn with."""

    @property
    def demo_fraction(self) -> float:
        """The realised fraction of demonstration slots."""
        return float(np.mean(self.slot_source == SOURCE_DEMO)) if len(self.slot_source) else 0.0


def mix_indices(
    key: jax.Array, p: jax.Array | float, size: int, n_demo: int, n_self: int
) -> tuple[jax.Array, jax.Array]:
    """(slot_is_demo, slot_index) of a mixture; jittable, and vmappable over `p`.

    Past the end of a source its order wraps around (see the module docstring);
    `mix_buffers` refuses that unless asked to cycle.
    """
    if n_demo < 1 and n_self < 1:
        raise MixingError("both sources are empty")
    key_slots, key_demo, key_self = jax.random.split(key, 3)
    p = jnp.asarray(p, jnp.float32)
    u = jax.random.uniform(key_slots, (size,))
    # u lies in [0, 1): p = 0 gives no demonstration slot and p = 1 only such slots.
    is_demo = u < p
    demo_rank = jnp.cumsum(is_demo) - 1
    self_rank = jnp.cumsum(~is_demo) - 1
    demo_order = jax.random.permutation(key_demo, max(n_demo, 1))
    self_order = jax.random.permutation(key_self, max(n_self, 1))
    index = jnp.where(
        is_demo,
        demo_order[demo_rank % max(n_demo, 1)],
        self_order[self_rank % max(n_self, 1)],
    )
    return is_demo, index


def mix_buffers(
    key: jax.Array,
    demos: Transition,
    exploration: Transition,
    p: float,
    size: int,
    *,
    exhausted: Exhausted = "error",
    exhausted_demos: Exhausted | None = None,
) -> MixedBuffer:
    """Draw a mixed buffer of `size` slots, each a demonstration with probability `p`.

    `exhausted_demos` overrides `exhausted` for the demonstrations (a study's
    demonstration budget is reused after a full pass whatever `exhausted` says)."""
    p = float(p)
    if not 0.0 <= p <= 1.0:
        raise MixingError(f"p={p}: the demonstration probability must be in [0, 1]")
    if size < 1:
        raise MixingError(f"size={size}: a mixed buffer needs at least 1 slot")
    for name, value in (("exhausted", exhausted), ("exhausted_demos", exhausted_demos)):
        if value not in ("error", "cycle") and not (name == "exhausted_demos" and value is None):
            raise MixingError(f"{name}={value!r}: allowed values are 'error', 'cycle'")
    rule = {"demonstrations": exhausted if exhausted_demos is None else exhausted_demos,
            "self-exploration": exhausted}
    n_demo, n_self = demos.size, exploration.size
    is_demo, index = jax.device_get(mix_indices(key, p, size, n_demo, n_self))
    is_demo = np.asarray(is_demo, bool)
    slot_index = np.asarray(index, np.int64)
    wanted = {"demonstrations": (int(is_demo.sum()), n_demo),
              "self-exploration": (int((~is_demo).sum()), n_self)}
    for name, (need, have) in wanted.items():
        if need > have and (rule[name] == "error" or have == 0):
            raise MixingError(
                f"the mixture (p={p}, size={size}) draws {need} {name} transitions but the "
                f"{name} dataset holds {have}; use a smaller size, a larger dataset, or "
                "exhausted='cycle' to reuse transitions after a full pass"
            )
    slot_source = np.where(is_demo, SOURCE_DEMO, SOURCE_SELF).astype(np.int8)
    transitions = _gather(demos, exploration, slot_source, slot_index)
    return MixedBuffer(transitions, slot_source, slot_index, p)


def budgeted(demos: Transition, budget: int | None) -> Transition:
    """The first `budget` transitions of `demos` (all with None): a demonstration budget."""
    if budget is None:
        return demos
    if not 1 <= budget <= demos.size:
        raise MixingError(f"demo_budget={budget}: the demonstrations hold {demos.size} "
                          "transitions; the budget must be between 1 and that")
    return demos.take(np.arange(budget))


def _gather(
    demos: Transition, exploration: Transition, slot_source: np.ndarray, slot_index: np.ndarray
) -> Transition:
    demos, exploration = demos.to_numpy(), exploration.to_numpy()
    is_demo = slot_source == SOURCE_DEMO
    fields = []
    for name, d, s in zip(Transition._fields, demos, exploration, strict=True):
        if name == "source":
            fields.append(slot_source.copy())
            continue
        out = np.empty((len(slot_source), *d.shape[1:]), d.dtype)
        out[is_demo] = d[slot_index[is_demo]]
        out[~is_demo] = s[slot_index[~is_demo]]
        fields.append(out)
    return Transition(*fields)


def transitions_digest(t: Transition) -> str:
    """SHA-256 over every field's bytes (canonical dtypes): a dataset's content id."""
    h = hashlib.sha256()
    for name, v in zip(Transition._fields, t.to_numpy(), strict=True):
        v = np.ascontiguousarray(v)
        h.update(f"{name}:{v.dtype.str}:{v.shape}".encode())
        h.update(v.tobytes())
    return h.hexdigest()


def save_mixed(
    path: str | Path,
    mixed: MixedBuffer,
    *,
    demos_id: str,
    demos_digest: str,
    exploration_id: str,
    exploration_digest: str,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write the slot map to `path` (.safetensors) and its manifest beside it (.json).

    Both are written atomically; the manifest is written last, so a manifest on disk
    always describes a complete slot map.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    manifest = {
        "format": "mixreplay-mixed-buffer-v1",
        "p": mixed.p,
        "size": int(len(mixed.slot_source)),
        "demo_fraction": mixed.demo_fraction,
        "demo_slots": int(np.sum(mixed.slot_source == SOURCE_DEMO)),
        "sources": {
            "demonstrations": {"dataset_id": demos_id, "digest": demos_digest},
            "self_exploration": {"dataset_id": exploration_id, "digest": exploration_digest},
        },
        "digest": transitions_digest(mixed.transitions),
        **(extra or {}),
    }
    tensors = {"slot_source": mixed.slot_source, "slot_index": mixed.slot_index}
    with atomic_target(path) as tmp:
        save_file(tensors, str(tmp), metadata={"manifest": json.dumps(manifest)})
    write_json(path.with_suffix(".json"), manifest)
    return path


def load_mixed(path: str | Path, demos: Transition, exploration: Transition) -> MixedBuffer:
    """Rebuild a saved mixture from its two sources, refusing if either has changed."""
    path = Path(path)
    manifest_path = path.with_suffix(".json")
    if not path.exists() or not manifest_path.exists():
        raise MixingError(f"{path}: mixed buffer or its manifest {manifest_path.name} missing")
    manifest = read_json(manifest_path, "mixed buffer manifest", error=MixingError)
    for role, data in (("demonstrations", demos), ("self_exploration", exploration)):
        want = manifest["sources"][role]["digest"]
        if transitions_digest(data) != want:
            raise MixingError(
                f"{path}: the {role} dataset {manifest['sources'][role]['dataset_id']!r} "
                "differs from the one this mixture was drawn from; draw the mixture again"
            )
    tensors = load_file(str(path))
    slot_source = tensors["slot_source"].astype(np.int8)
    slot_index = tensors["slot_index"].astype(np.int64)
    n = {SOURCE_DEMO: demos.size, SOURCE_SELF: exploration.size}
    for flag, have in n.items():
        sel = slot_index[slot_source == flag]
        if sel.size and (sel.min() < 0 or sel.max() >= have):
            raise MixingError(f"{path}: slot_index out of range for source {flag}")
    transitions = _gather(demos, exploration, slot_source, slot_index)
    return MixedBuffer(transitions, slot_source, slot_index, float(manifest["p"]))
