"""The buffer-level mixture: exact extremes, binomial counts, no replacement, disk round trip."""

import itertools

import jax
import numpy as np
import pytest

from mixreplay.data.mixing import (
    MixingError,
    load_mixed,
    mix_buffers,
    mix_indices,
    save_mixed,
    transitions_digest,
)
from mixreplay.data.transition import SOURCE_DEMO, SOURCE_SELF, Transition


def _fake(n: int, source: int, offset: float) -> Transition:
    """n distinguishable transitions: obs[:, 0] is the row number plus `offset`."""
    rows = np.arange(n, dtype=np.float32)
    obs = np.zeros((n, 22), np.float32)
    obs[:, 0] = rows + offset
    return Transition(
        obs=obs,
        action=np.zeros((n, 5), np.float32),
        reward=-rows / n,
        next_obs=obs + 1,
        terminated=(np.arange(n) % 7 == 0),
        truncated=(np.arange(n) % 25 == 24),
        source=np.full(n, source, np.int8),
    )


DEMOS = _fake(3000, SOURCE_DEMO, 1e6)
SELF = _fake(3000, SOURCE_SELF, 0.0)


def _binomial_ok(count: int, n: int, p: float, z: float = 5.0) -> bool:
    sd = np.sqrt(n * p * (1 - p))
    return abs(count - n * p) <= z * sd + 1e-9


@pytest.mark.parametrize("p", [0.0, 1.0])
def test_extremes_are_exact(p):
    mixed = mix_buffers(jax.random.PRNGKey(0), DEMOS, SELF, p, 3000)
    want = SOURCE_DEMO if p == 1.0 else SOURCE_SELF
    assert np.all(mixed.slot_source == want)
    assert np.all(mixed.transitions.source == want)
    assert mixed.demo_fraction == p
    # obs tells the rows apart: demo rows are >= 1e6
    assert np.all((mixed.transitions.obs[:, 0] >= 1e6) == (p == 1.0))


@pytest.mark.parametrize("p", [0.1, 0.25, 0.5, 0.75])
def test_counts_within_binomial_bounds(p):
    n = 100_000
    is_demo, _ = mix_indices(jax.random.PRNGKey(1), p, n, n, n)
    assert _binomial_ok(int(np.sum(is_demo)), n, p)


def test_without_replacement_and_fields_follow_the_slot():
    mixed = mix_buffers(jax.random.PRNGKey(2), DEMOS, SELF, 0.4, 3000)
    for flag, src in ((SOURCE_DEMO, DEMOS), (SOURCE_SELF, SELF)):
        sel = mixed.slot_source == flag
        idx = mixed.slot_index[sel]
        assert len(np.unique(idx)) == len(idx)  # no transition used twice
        for a, b in zip(mixed.transitions.take(sel), src.take(idx), strict=True):
            np.testing.assert_array_equal(a, b)
    # a seeded random order, not the dataset order
    assert not np.all(np.diff(mixed.slot_index[mixed.slot_source == SOURCE_SELF]) > 0)


def test_seeds_differ_and_repeat():
    a = mix_buffers(jax.random.PRNGKey(3), DEMOS, SELF, 0.5, 1000)
    b = mix_buffers(jax.random.PRNGKey(3), DEMOS, SELF, 0.5, 1000)
    c = mix_buffers(jax.random.PRNGKey(4), DEMOS, SELF, 0.5, 1000)
    np.testing.assert_array_equal(a.slot_index, b.slot_index)
    assert not np.array_equal(a.slot_index, c.slot_index)


def test_nested_across_ratios_and_vmappable_in_p():
    ps = np.array([0.0, 0.25, 0.5, 1.0], np.float32)
    is_demo, index = jax.vmap(lambda p: mix_indices(jax.random.PRNGKey(5), p, 2000, 3000, 3000))(ps)
    is_demo = np.asarray(is_demo)
    assert not is_demo[0].any() and is_demo[-1].all()
    for lo, hi in zip(is_demo[:-1], is_demo[1:], strict=True):
        assert np.all(hi[lo])  # a demo slot at p stays one at every larger p


def test_running_out_is_refused_or_cycles():
    small = _fake(100, SOURCE_DEMO, 1e6)
    with pytest.raises(MixingError, match="holds 100"):
        mix_buffers(jax.random.PRNGKey(6), small, SELF, 1.0, 500)
    mixed = mix_buffers(jax.random.PRNGKey(6), small, SELF, 1.0, 500, exhausted="cycle")
    counts = np.bincount(mixed.slot_index, minlength=100)
    assert counts.min() == counts.max() == 5  # every transition used once per pass
    with pytest.raises(MixingError, match=r"\[0, 1\]"):
        mix_buffers(jax.random.PRNGKey(6), DEMOS, SELF, 1.5, 10)


def test_save_and_load_round_trip(tmp_path):
    mixed = mix_buffers(jax.random.PRNGKey(7), DEMOS, SELF, 0.3, 2000)
    path = save_mixed(
        tmp_path / "mixed.safetensors", mixed,
        demos_id="d", demos_digest=transitions_digest(DEMOS),
        exploration_id="s", exploration_digest=transitions_digest(SELF),
    )
    back = load_mixed(path, DEMOS, SELF)
    for a, b in zip(back.transitions, mixed.transitions, strict=True):
        np.testing.assert_array_equal(a, b)
    assert back.p == pytest.approx(0.3)
    changed = SELF._replace(reward=SELF.reward + 1)
    with pytest.raises(MixingError, match="self_exploration"):
        load_mixed(path, DEMOS, changed)


@pytest.mark.parametrize("p", [0.0, 0.3, 0.5, 1.0])
def test_per_batch_samplers_count_sources(p):
    """C's per-batch modes: Bernoulli counts within binomial bounds, exact split exact."""
    from mixreplay.data.replay import buffer_from_transitions, sample_two_sources

    own, demo = buffer_from_transitions(SELF), buffer_from_transitions(DEMOS)
    n = 20_000
    batch = sample_two_sources(jax.random.PRNGKey(8), own, demo, p, n, "bernoulli")
    count = int(np.sum(np.asarray(batch.source) == SOURCE_DEMO))
    assert _binomial_ok(count, n, p)
    # the flag tells the truth: demo rows have obs[:, 0] >= 1e6
    np.testing.assert_array_equal(np.asarray(batch.obs)[:, 0] >= 1e6,
                                  np.asarray(batch.source) == SOURCE_DEMO)
    exact = sample_two_sources(jax.random.PRNGKey(9), own, demo, p, 1000, "exact")
    assert int(np.sum(np.asarray(exact.source) == SOURCE_DEMO)) == round(p * 1000)


def _nested(orders: list[np.ndarray]) -> bool:
    """Each sequence is a prefix of the next."""
    return all(np.array_equal(a, b[: len(a)]) for a, b in zip(orders[:-1], orders[1:],
                                                                strict=True))


def test_source_indices_nest_across_ratios():
    """One key: a lower p's demonstrations are a prefix of a higher p's (in slot order), and
    a higher p's self-exploration transitions a prefix of a lower p's."""
    ps = [0.1, 0.25, 0.5, 0.75, 0.9]
    mixed = [mix_buffers(jax.random.PRNGKey(12), DEMOS, SELF, p, 2000) for p in ps]
    demo = [m.slot_index[m.slot_source == SOURCE_DEMO] for m in mixed]
    own = [m.slot_index[m.slot_source == SOURCE_SELF] for m in mixed]
    assert [len(d) for d in demo] == sorted(len(d) for d in demo) and len(demo[0]) > 100
    assert _nested(demo) and _nested(own[::-1])
    assert not _nested(own)  # a real ordering, not all equal


def test_study_mixing_stage_nests_its_saved_buffers(tmp_path):
    """The study draws every ratio's buffer with one key: the saved slot maps nest."""
    from mixreplay.study.config import StudyConfig
    from mixreplay.study.run_folder import DatasetRef, mixed_path
    from mixreplay.study.setup_stages import stage_mixing
    from mixreplay.study.stage_records import SourceDataset

    cfg = StudyConfig(ratios=(0.0, 0.25, 0.5, 0.75, 1.0), buffer_size=2000)
    demos = SourceDataset(DatasetRef("d", None, transitions_digest(DEMOS)), DEMOS)
    own = SourceDataset(DatasetRef("s", None, transitions_digest(SELF)), SELF)
    stage_mixing(cfg, tmp_path, demos, own)
    maps = [load_mixed(mixed_path(tmp_path, p), DEMOS, SELF) for p in cfg.ratios]
    assert maps[0].demo_fraction == 0.0 and maps[-1].demo_fraction == 1.0
    slots = [m.slot_source == SOURCE_DEMO for m in maps]
    for lo, hi in zip(slots[:-1], slots[1:], strict=True):
        assert np.all(hi[lo])
    assert _nested([m.slot_index[m.slot_source == SOURCE_DEMO] for m in maps])
    assert _nested([m.slot_index[m.slot_source == SOURCE_SELF] for m in maps][::-1])


@pytest.mark.parametrize("p", [0.1, 0.3, 0.5, 0.7])
def test_mixed_buffer_demo_fraction_within_binomial_bounds(p):
    """The realised buffer, not just the draw: slot flags, transition flags and contents."""
    n = 3000
    fractions = []
    for k in range(3):
        mixed = mix_buffers(jax.random.PRNGKey(20 + k), DEMOS, SELF, p, n)
        count = int(np.sum(mixed.slot_source == SOURCE_DEMO))
        assert mixed.demo_fraction == count / n
        assert _binomial_ok(count, n, p, z=4.0), (p, count)
        np.testing.assert_array_equal(mixed.transitions.source, mixed.slot_source)
        np.testing.assert_array_equal(mixed.transitions.obs[:, 0] >= 1e6,
                                      mixed.slot_source == SOURCE_DEMO)
        fractions.append(mixed.demo_fraction)
    assert len(set(fractions)) > 1  # different keys, different draws


@pytest.mark.parametrize(("p", "batch", "want"), [
    (0.3, 16, 5), (0.3, 11, 3), (1 / 3, 16, 5), (0.55, 7, 4), (0.05, 9, 0), (0.95, 9, 9),
    (0.01, 1024, 10), (0.999, 1024, 1023),
])
def test_exact_batch_mixing_rounds_p_times_batch(p, batch, want):
    """'exact' takes round(p x batch) demonstrations: nearest, neither floor nor ceil."""
    from mixreplay.data.replay import buffer_from_transitions, sample_two_sources

    assert want == int(np.floor(p * batch + 0.5))
    own, demo = buffer_from_transitions(SELF), buffer_from_transitions(DEMOS)
    for key in range(2):
        b = sample_two_sources(jax.random.PRNGKey(key), own, demo, p, batch, "exact")
        is_demo = np.asarray(b.source) == SOURCE_DEMO
        assert int(is_demo.sum()) == want
        np.testing.assert_array_equal(np.asarray(b.obs)[:, 0] >= 1e6, is_demo)


def test_empty_and_one_transition_sources():
    with pytest.raises(MixingError, match="^both sources are empty$"):
        mix_indices(jax.random.PRNGKey(0), 0.5, 10, 0, 0)
    # one source may be empty if the ratio never draws it; one transition is a source
    cases = ((0, 5, 0.0, False), (1, 0, 1.0, True), (0, 1, 0.0, False), (1, 1, 1.0, True))
    for (n_demo, n_self, p, flag), seed in itertools.product(cases, range(6)):
        is_demo, index = mix_indices(jax.random.PRNGKey(seed), p, 10, n_demo, n_self)
        assert np.all(np.asarray(is_demo) == flag)
        n = n_demo if flag else n_self
        assert sorted(set(np.asarray(index).tolist())) == list(range(n))
    one_demo, one_self = _fake(1, SOURCE_DEMO, 1e6), _fake(1, SOURCE_SELF, 0.0)
    for demos, own, p in ((one_demo, SELF, 1.0), (DEMOS, one_self, 0.0)):
        mixed = mix_buffers(jax.random.PRNGKey(2), demos, own, p, 10, exhausted="cycle")
        np.testing.assert_array_equal(mixed.slot_index, np.zeros(10, np.int64))


def test_each_source_is_read_in_its_own_seeded_permutation():
    """The documented order: the k-th demonstration slot holds the k-th entry of
    permutation(key_demo) (key_slots, key_demo, key_self = split(key, 3)), likewise for
    self-exploration; a saved slot map can be rebuilt from the seed alone."""
    key = jax.random.PRNGKey(13)
    _, key_demo, key_self = jax.random.split(key, 3)
    is_demo, index = (np.asarray(a) for a in mix_indices(key, 0.4, 500, 3000, 2000))
    demo_order = np.asarray(jax.random.permutation(key_demo, 3000))
    self_order = np.asarray(jax.random.permutation(key_self, 2000))
    np.testing.assert_array_equal(index[is_demo], demo_order[: is_demo.sum()])
    np.testing.assert_array_equal(index[~is_demo], self_order[: (~is_demo).sum()])


def test_bad_arguments_and_running_out_name_the_value_and_the_way_out():
    with pytest.raises(MixingError, match=r"^size=0: a mixed buffer needs at least 1 slot$"):
        mix_buffers(jax.random.PRNGKey(0), DEMOS, SELF, 0.5, 0)
    one = mix_buffers(jax.random.PRNGKey(0), DEMOS, SELF, 1.0, 1)  # one slot is a buffer
    assert one.slot_source.tolist() == [SOURCE_DEMO] and one.transitions.size == 1
    with pytest.raises(MixingError, match=r"^exhausted='wrap': allowed values are 'error', "
                                          r"'cycle'$"):
        mix_buffers(jax.random.PRNGKey(0), DEMOS, SELF, 0.5, 10, exhausted="wrap")
    # self-exploration running out at p = 0: the message names that source and its counts
    few = _fake(100, SOURCE_SELF, 0.0)
    with pytest.raises(MixingError) as err:
        mix_buffers(jax.random.PRNGKey(1), DEMOS, few, 0.0, 300)
    assert str(err.value) == (
        "the mixture (p=0.0, size=300) draws 300 self-exploration transitions but the "
        "self-exploration dataset holds 100; use a smaller size, a larger dataset, or "
        "exhausted='cycle' to reuse transitions after a full pass")
    with pytest.raises(MixingError, match="draws 300 demonstrations transitions but the "
                                          "demonstrations dataset holds 100"):
        mix_buffers(jax.random.PRNGKey(1), _fake(100, SOURCE_DEMO, 1e6), few, 1.0, 300)


def test_slot_map_dtypes_are_the_documented_ones(tmp_path):
    """slot_source (N,) int8 and slot_index (N,) int64, fresh and read back from disk."""
    mixed = mix_buffers(jax.random.PRNGKey(3), DEMOS, SELF, 0.5, 200)
    path = save_mixed(tmp_path / "m.safetensors", mixed, demos_id="d",
                      demos_digest=transitions_digest(DEMOS), exploration_id="s",
                      exploration_digest=transitions_digest(SELF))
    for m in (mixed, load_mixed(path, DEMOS, SELF)):
        assert m.slot_source.dtype == np.int8 and m.slot_index.dtype == np.int64
        assert m.transitions.source.dtype == np.int8
        assert set(np.unique(m.slot_source).tolist()) == {SOURCE_DEMO, SOURCE_SELF}


def test_saved_manifest_describes_the_buffer_and_its_sources(tmp_path):
    """The JSON manifest beside the slot map, and the copy inside the safetensors header."""
    from safetensors import safe_open

    from mixreplay.fileio import read_json

    small = _fake(500, SOURCE_DEMO, 1e6)  # sources of different sizes
    mixed = mix_buffers(jax.random.PRNGKey(4), small, SELF, 0.1, 2000)
    path = save_mixed(tmp_path / "deep" / "er" / "m.safetensors", mixed, demos_id="demo/v0",
                      demos_digest=transitions_digest(small), exploration_id="own/v0",
                      exploration_digest=transitions_digest(SELF), extra={"seed": 4})
    manifest = read_json(path.with_suffix(".json"))
    demo_slots = int(np.sum(mixed.slot_source == SOURCE_DEMO))
    assert 100 < demo_slots < 300
    assert manifest == {
        "format": "mixreplay-mixed-buffer-v1", "p": 0.1, "size": 2000,
        "demo_fraction": demo_slots / 2000, "demo_slots": demo_slots,
        "sources": {"demonstrations": {"dataset_id": "demo/v0",
                                       "digest": transitions_digest(small)},
                    "self_exploration": {"dataset_id": "own/v0",
                                         "digest": transitions_digest(SELF)}},
        "digest": transitions_digest(mixed.transitions), "seed": 4}
    with safe_open(str(path), "np") as f:
        import json

        assert json.loads(f.metadata()["manifest"]) == manifest
    back = load_mixed(path, small, SELF)  # each source's indices checked against its own size
    np.testing.assert_array_equal(back.slot_index, mixed.slot_index)
    assert transitions_digest(back.transitions) == manifest["digest"]


def test_a_missing_corrupt_or_tampered_mixture_is_refused_by_name(tmp_path):
    from safetensors.numpy import save_file

    mixed = mix_buffers(jax.random.PRNGKey(5), DEMOS, SELF, 0.5, 100)
    path = save_mixed(tmp_path / "m.safetensors", mixed, demos_id="d",
                      demos_digest=transitions_digest(DEMOS), exploration_id="s",
                      exploration_digest=transitions_digest(SELF))
    manifest = path.with_suffix(".json")
    text = manifest.read_text()
    manifest.unlink()  # the slot map alone is not a mixture
    with pytest.raises(MixingError, match=f"^{path}: mixed buffer or its manifest m.json "
                                          "missing$"):
        load_mixed(path, DEMOS, SELF)
    manifest.write_text("{not json")
    with pytest.raises(MixingError, match="m.json: mixed buffer manifest: not valid JSON"):
        load_mixed(path, DEMOS, SELF)
    manifest.write_text(text)
    with pytest.raises(MixingError, match="the demonstrations dataset 'd' differs from the one "
                                          "this mixture was drawn from; draw the mixture again"):
        load_mixed(path, DEMOS._replace(reward=DEMOS.reward - 1), SELF)
    # a slot map edited on disk: an index just past its source's end, or negative
    demo_slot = int(np.flatnonzero(mixed.slot_source == SOURCE_DEMO)[0])
    for bad, flag in ((DEMOS.size, SOURCE_DEMO), (-1, SOURCE_DEMO)):
        index = mixed.slot_index.copy()
        index[demo_slot] = bad
        save_file({"slot_source": mixed.slot_source, "slot_index": index}, str(path))
        with pytest.raises(MixingError, match=f"slot_index out of range for source {flag}$"):
            load_mixed(path, DEMOS, SELF)


def test_slot_flags_and_field_dtypes_come_from_the_mixture_not_the_sources():
    """A demonstration set recorded as self-exploration (`--allow-source-mismatch`) still
    fills demonstration slots, flagged SOURCE_DEMO (the BC loss and the batch's
    demo_fraction read that flag); every field keeps its Transition dtype."""
    demos_as_self = DEMOS._replace(source=np.full(DEMOS.size, SOURCE_SELF, np.int8))
    mixed = mix_buffers(jax.random.PRNGKey(9), demos_as_self, SELF, 0.5, 400)
    is_demo = mixed.slot_source == SOURCE_DEMO
    assert 100 < is_demo.sum() < 300
    np.testing.assert_array_equal(mixed.transitions.source, mixed.slot_source)
    np.testing.assert_array_equal(mixed.transitions.obs[:, 0] >= 1e6, is_demo)
    for name, got, want in zip(Transition._fields, mixed.transitions, DEMOS, strict=True):
        assert got.dtype == want.dtype, name
        assert got.shape == (400, *want.shape[1:]), name
