"""The metrics on the inputs they meet in practice: 0/1 flags read back from JSON (ints, not
bools), a bound of one step, no layout at all; and no NumPy warning for "no value"."""

import math
import warnings

import numpy as np
import pytest

from mixreplay.study.metrics import eval_metrics, mean_steps, success_rate


@pytest.fixture(autouse=True)
def _warnings_are_errors():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "no value" is NaN, never a "mean of empty slice"
        yield


def test_integer_flags_are_masks_not_indices():
    success = np.array([1, 0, 1, 1])  # as read back from JSON 0/1 or a count of wins
    steps = np.array([10, 25, 30, 20])
    assert mean_steps(success, steps) == 20.0
    assert success_rate(np.array([0, 2, 0, 5])) == 50.0  # any nonzero flag is a success
    m = eval_metrics(success, steps, np.array([1, 1, 0, 1]), np.array([5, 8, 0, 10]))
    assert m.success_rate == 75.0 and m.mean_steps == 20.0
    assert m.success_rate_solvable == pytest.approx(200 / 3)
    assert m.solvable_layouts == 3 and m.successes == 3


def test_a_one_step_bound_counts_in_the_ratio():
    m = eval_metrics(np.array([True, True]), np.array([3, 12]), np.array([True, True]),
                     np.array([1, 4]))
    assert m.steps_over_min == pytest.approx((3 / 1 + 12 / 4) / 2)


def test_no_layout_and_no_success_are_nan_without_a_warning():
    empty = np.zeros(0, bool)
    assert math.isnan(success_rate(empty))
    assert math.isnan(mean_steps(np.zeros(3, bool), np.array([25, 25, 25])))
    m = eval_metrics(np.zeros(2, bool), np.array([25, 25]), np.ones(2, bool), np.array([3, 4]))
    assert math.isnan(m.mean_steps) and math.isnan(m.steps_over_min)
    assert m.success_rate_solvable == 0.0
    # solved, but only where the oracle gives no bound: no ratio
    m = eval_metrics(np.array([True]), np.array([7]), np.array([False]), np.array([-1]))
    assert math.isnan(m.steps_over_min) and m.mean_steps == 7.0
