"""The one definition of the evaluation metrics, and its rule for "no value"."""

import json
import math
import warnings

import numpy as np
import pytest

from mixreplay.fileio import read_json, write_json
from mixreplay.study.metrics import eval_metrics, mean_steps, success_rate


def test_metrics_of_a_known_evaluation():
    success = np.array([True, False, True, True])
    steps = np.array([10, 25, 30, 20])
    solvable = np.array([True, True, False, True])
    min_steps = np.array([5, 8, 0, 10])
    m = eval_metrics(success, steps, solvable, min_steps)
    assert m.success_rate == 75.0
    assert m.mean_steps == 20.0
    assert m.success_rate_solvable == pytest.approx(200 / 3)  # 2 of the 3 solvable
    assert m.steps_over_min == pytest.approx((10 / 5 + 20 / 10) / 2)  # min_steps 0 left out
    assert (m.successes, m.solvable_layouts) == (3, 3)


def test_physics_metrics_use_the_planners_verdicts_and_steps():
    success = np.array([True, False, True, True, False])
    steps = np.array([10, 25, 12, 9, 25])
    solvable = np.array([True, True, False, False, False])  # hard-disk oracle
    physics = np.array([True, True, True, False, True])  # planner: 4 of 5
    best = np.array([5, 7, 6, 0, 8])  # 0 where the planner found nothing
    m = eval_metrics(success, steps, solvable, np.array([5, 7, 0, 0, 0]), physics, best)
    assert m.success_rate_physics == pytest.approx(50.0)  # layouts 0 and 2 of 0, 1, 2, 4
    assert m.steps_over_best == pytest.approx((10 / 5 + 12 / 6) / 2)  # layout 3: no plan
    assert m.physics_solvable_layouts == 4
    assert m.success_rate_solvable == pytest.approx(50.0)  # the hard-disk figure stays
    # without the planner's verdicts: NaN, and -1 layouts
    m0 = eval_metrics(success, steps, solvable, np.array([5, 7, 0, 0, 0]))
    assert math.isnan(m0.success_rate_physics) and math.isnan(m0.steps_over_best)
    assert m0.physics_solvable_layouts == -1


def test_no_success_is_nan_in_memory_and_null_in_json(tmp_path):
    m = eval_metrics(np.zeros(3, bool), np.full(3, 25), np.zeros(3, bool), np.zeros(3, int))
    assert m.success_rate == 0.0 and m.successes == 0
    assert math.isnan(m.mean_steps) and math.isnan(m.steps_over_min)
    assert math.isnan(m.success_rate_solvable)  # no solvable layout
    write_json(tmp_path / "m.json", m.to_dict())
    back = read_json(tmp_path / "m.json")
    assert back["mean_steps"] is None and back["success_rate_solvable"] is None
    assert "NaN" not in (tmp_path / "m.json").read_text()
    json.loads((tmp_path / "m.json").read_text())  # strict JSON


def test_helpers_agree_with_the_record():
    success, steps = np.array([True, False]), np.array([7, 25])
    assert success_rate(success) == 50.0 and mean_steps(success, steps) == 7.0
    assert math.isnan(mean_steps(np.zeros(2, bool), steps))


# The inputs met in practice: 0/1 flags read back from JSON (ints, not bools), a bound of
# one step, no layout at all.

@pytest.fixture
def no_warnings():
    """Warnings are errors: "no value" is NaN, never a "mean of empty slice"."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


def test_integer_flags_are_masks_not_indices(no_warnings):
    success = np.array([1, 0, 1, 1])  # as read back from JSON 0/1 or a count of wins
    steps = np.array([10, 25, 30, 20])
    assert mean_steps(success, steps) == 20.0
    assert success_rate(np.array([0, 2, 0, 5])) == 50.0  # any nonzero flag is a success
    m = eval_metrics(success, steps, np.array([1, 1, 0, 1]), np.array([5, 8, 0, 10]))
    assert m.success_rate == 75.0 and m.mean_steps == 20.0
    assert m.success_rate_solvable == pytest.approx(200 / 3)
    assert m.solvable_layouts == 3 and m.successes == 3
    assert m.steps_over_min == pytest.approx((10 / 5 + 20 / 10) / 2)


def test_a_one_step_bound_counts_in_the_ratio(no_warnings):
    m = eval_metrics(np.array([True, True]), np.array([3, 10]), np.array([True, True]),
                     np.array([1, 4]))
    assert m.steps_over_min == pytest.approx((3 / 1 + 10 / 4) / 2)


def test_no_layout_and_no_success_are_nan_without_a_warning(no_warnings):
    empty = np.zeros(0, bool)
    assert math.isnan(success_rate(empty))
    assert math.isnan(mean_steps(np.zeros(3, bool), np.array([25, 25, 25])))
    m = eval_metrics(np.zeros(2, bool), np.array([25, 25]), np.ones(2, bool), np.array([3, 4]))
    assert math.isnan(m.mean_steps) and math.isnan(m.steps_over_min)
    assert m.success_rate_solvable == 0.0
    # solved, but only where the oracle gives no bound: no ratio
    m = eval_metrics(np.array([True]), np.array([7]), np.array([False]), np.array([-1]))
    assert math.isnan(m.steps_over_min) and m.mean_steps == 7.0


def test_physics_flags_from_json_and_bounds_of_zero_and_one(no_warnings):
    """The planner's verdicts as read back from JSON (0/1 ints), a best of one step, a
    physics-solvable layout without a step count (0), and no solved layout at all."""
    success = np.array([1, 1, 0, 1, 1])
    steps = np.array([4, 9, 25, 12, 6])
    physics = np.array([1, 1, 1, 0, 1])  # ints: a mask, not the indices 0 and 1
    best = np.array([1, 3, 5, 0, 0])  # layout 4: solvable, but no step count known
    m = eval_metrics(success, steps, np.ones(5, bool), np.full(5, 2), physics, best)
    assert m.physics_solvable_layouts == 4
    assert m.success_rate_physics == pytest.approx(75.0)  # layouts 0, 1, 4 of 0, 1, 2, 4
    assert m.steps_over_best == pytest.approx((4 / 1 + 9 / 3) / 2)  # no ratio for layout 4
    # the planner solves layouts the agent does not: no ratio, NaN without a warning
    none = eval_metrics(np.array([False, True]), np.array([25, 7]), np.ones(2, bool),
                        np.array([3, 3]), np.array([1, 0]), np.array([4, 0]))
    assert none.success_rate_physics == 0.0 and math.isnan(none.steps_over_best)
