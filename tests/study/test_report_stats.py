"""The report's statistics as numbers: every p-value, interval and summary against scipy or
a hand calculation on small fixed arrays, and every verdict path of the claims.

The claim functions take the in-memory form `collect` returns ({config, episodes,
by_p}), so each case here is a few numbers written out, not a run folder.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from mixreplay.study import report
from mixreplay.study.report import (
    ALPHA,
    FINAL_WINDOW,
    N_RESAMPLES,
    SIMILAR_MARGIN,
    bootstrap_ci,
    claim_faster_convergence,
    claim_fewer_steps,
    claim_half_most_volatile,
    claim_similar_success,
    summary_table,
)
from mixreplay.study.report.claims import _verdict
from mixreplay.study.report.statistics import (
    _auc,
    _episodes_to_threshold,
    _final,
    _finite_mean,
    _nanmean,
    _volatility,
    _welch,
)

# Some cases give one group identical values on purpose (scipy then warns about precision).
pytestmark = pytest.mark.filterwarnings("ignore:Precision loss occurred:RuntimeWarning")

EPISODES = np.array([100.0, 200.0, 300.0, 400.0, 500.0, 600.0])
CFG = {"checkpoint_every": 100, "success_fraction": 0.8}


def _data(success: dict[float, list[list[float]]], steps: dict[float, list[list[float]]]
          | None = None, episodes: np.ndarray = EPISODES) -> dict:
    """`collect`'s form from success curves (and optionally mean-steps curves) per p."""
    by_p = {}
    for p, s in sorted(success.items()):
        s = np.asarray(s, float)
        st = np.asarray(steps[p], float) if steps else np.full_like(s, 20.0)
        by_p[p] = {"seeds": list(range(len(s))), "success_rate": s, "mean_steps": st,
                   "success_rate_solvable": s, "steps_over_min": st / 10}
    return {"config": CFG, "episodes": np.asarray(episodes, float), "by_p": by_p}


def _flat(final: list[float], n: int = len(EPISODES)) -> list[list[float]]:
    """Constant curves, one per seed, whose final value is each entry of `final`."""
    return [[v] * n for v in final]


# --------------------------------------------------------------------- summaries by hand


def test_final_auc_volatility_by_hand():
    a = np.array([[0.0, 50.0, 0.0, 50.0, 10.0, 14.0],
                  [10.0, 20.0, 30.0, 40.0, np.nan, 60.0]])
    # final: mean of the last FINAL_WINDOW = 3 checkpoints, NaN ignored
    assert FINAL_WINDOW == 3
    np.testing.assert_allclose(_final(a), [(50 + 10 + 14) / 3, (40 + 60) / 2])
    # AUC: trapezoid over checkpoints / episode span (the curve's mean height)
    row = a[:1]
    trapezoid = 100 * ((0 + 50) + (50 + 0) + (0 + 50) + (50 + 10) + (10 + 14)) / 2
    np.testing.assert_allclose(_auc(row, EPISODES), [trapezoid / 500])
    # a gap: the AUC over the evaluations that have a value (episodes 100-400 and 600)
    gap = (100 * (10 + 20) + 100 * (20 + 30) + 100 * (30 + 40) + 200 * (40 + 60)) / 2
    np.testing.assert_allclose(_auc(a, EPISODES)[1], gap / 500)
    np.testing.assert_allclose(_auc(a[:, :1], EPISODES[:1]), [0.0, 10.0])
    # volatility: mean |change| over the second half (checkpoints 3..5): |10-50|, |14-10|
    np.testing.assert_allclose(_volatility(a[:1]), [(40 + 4) / 2])
    # odd length 5: the second half starts at index 2 -> 0, 50, 10: |50|, |40|
    np.testing.assert_allclose(_volatility(a[:1, :5]), [(50 + 40) / 2])
    assert np.isnan(_volatility(a[:, :2])).all()  # one checkpoint in the half
    assert _volatility(a[:, :1]).shape == (2,)  # one NaN per seed
    np.testing.assert_allclose(_volatility(np.array([[0.0, 10.0, 20.0, 50.0]])), [30.0])
    # a NaN step is left out of the mean, not the whole seed
    np.testing.assert_allclose(_volatility(a[1:]), [np.nan], equal_nan=True)
    b = np.array([[0.0, 0.0, 0.0, 5.0, np.nan, 6.0, 10.0, 10.0]])
    np.testing.assert_allclose(_volatility(b), [(0 + 4) / 2])  # |6-10|, |10-10|


def test_no_finite_value_is_nan_without_a_warning():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert math.isnan(_finite_mean(np.array([np.nan, np.nan])))
        assert math.isnan(_nanmean(np.array([np.nan])))
        assert _nanmean([1.0, None, 3.0]) == 2.0  # JSON null is no value
        np.testing.assert_array_equal(_final(np.array([[1.0, np.nan, np.nan, np.nan],
                                                              [1.0, 2.0, 3.0, 4.0]])),
                                      [np.nan, 3.0])
        assert _finite_mean(np.array([np.nan, 4.0, 2.0])) == 3.0


def test_episodes_to_threshold_by_hand():
    curves = np.array([[0.0, 10.0, 39.9, 40.0, 10.0, 60.0],
                       [50.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                       [0.0, 0.0, 0.0, 0.0, 0.0, 39.0]])
    got = _episodes_to_threshold(curves, EPISODES, 40.0, never=700.0)
    np.testing.assert_array_equal(got, [400.0, 100.0, 700.0])  # first hit, >=, never


def test_bootstrap_interval_equals_scipy():
    # ten irregular values: the resampled means are nearly continuous, so the interval
    # depends on the generator's seed (with few values it is quantised and would not)
    x = np.array([3.1, 7.4, 1.25, 12.9, 5.3, 0.7, 9.85, 4.4, 6.05, 2.2, np.nan])
    finite = x[:10]

    def scipy_ci(seed):
        return stats.bootstrap((finite,), np.mean, confidence_level=0.95,
                               n_resamples=N_RESAMPLES, method="percentile",
                               rng=np.random.default_rng(seed)).confidence_interval

    for seed in (0, 4):
        want = scipy_ci(seed)
        assert bootstrap_ci(x, seed=seed) == (pytest.approx(finite.mean()), want.low, want.high)
    assert scipy_ci(0) != scipy_ci(4)  # the seed matters for these values
    assert bootstrap_ci(x) == bootstrap_ci(x, seed=0)  # the default generator is seed 0
    low, high = bootstrap_ci(x)[1:]
    assert low < finite.mean() < high
    # JSON nulls (None) and ints are read as numbers
    assert bootstrap_ci([3, None, 7, 1])[0] == pytest.approx(11 / 3)
    two = bootstrap_ci(np.array([1.0, 2.0]))  # a spread of exactly 1 is still a spread
    assert two[1] == 1.0 and two[2] == 2.0
    # one value: no interval; none: nothing
    assert bootstrap_ci(np.array([2.0, np.nan]))[0] == 2.0
    assert np.isnan(bootstrap_ci(np.array([2.0]))[1:]).all()
    assert np.isnan(bootstrap_ci(np.array([np.nan]))).all()


def test_summary_table_rows_are_the_hand_values():
    s = [[0.0, 10.0, 20.0, 30.0, 40.0, 50.0], [0.0, 20.0, 40.0, 60.0, 80.0, 100.0]]
    row = summary_table(_data({0.0: s}))[0]
    assert row["seeds"] == 2
    assert row["success_rate_final"] == pytest.approx(((30 + 40 + 50) / 3 + 80) / 2)
    assert row["success_rate_auc"] == pytest.approx((25 + 50) / 2)
    assert row["volatility"] == pytest.approx((10 + 20) / 2)
    assert row["mean_steps_final"] == pytest.approx(20.0)
    finals = np.array([40.0, 80.0])
    want = stats.bootstrap((finals,), np.mean, n_resamples=N_RESAMPLES, method="percentile",
                           rng=np.random.default_rng(0)).confidence_interval
    assert (row["success_rate_final_lo"], row["success_rate_final_hi"]) == (want.low, want.high)
    vol = stats.bootstrap((np.array([10.0, 20.0]),), np.mean, n_resamples=N_RESAMPLES,
                          method="percentile", rng=np.random.default_rng(0)).confidence_interval
    assert (row["volatility_lo"], row["volatility_hi"]) == (vol.low, vol.high)
    assert row["volatility_lo"] < row["volatility"] < row["volatility_hi"]


# --------------------------------------------------------------------- the tests' p-values


A = np.array([51.0, 55.0, 60.0, 49.0, 58.0])
B = np.array([62.0, 40.0, 75.0, 57.0, 66.0, 80.0, 52.0])  # another size and spread


@pytest.mark.parametrize("alternative", ["less", "greater", "two-sided"])
def test_welch_equals_scipy_and_is_not_student(alternative):
    got = _welch(A, B, alternative)
    assert got == stats.ttest_ind(A, B, equal_var=False, alternative=alternative).pvalue
    student = stats.ttest_ind(A, B, equal_var=True, alternative=alternative).pvalue
    assert abs(got - student) > 1e-3
    # and by hand: Welch's t and Welch-Satterthwaite degrees of freedom
    va, vb = A.var(ddof=1) / A.size, B.var(ddof=1) / B.size
    t = (A.mean() - B.mean()) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / (A.size - 1) + vb**2 / (B.size - 1))
    cdf = stats.t.cdf(t, df)
    hand = {"less": cdf, "greater": 1 - cdf, "two-sided": 2 * min(cdf, 1 - cdf)}[alternative]
    assert got == pytest.approx(hand, rel=1e-9)


def test_welch_degenerate_cases():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # too few values: NaN without asking scipy
        assert math.isnan(_welch(B, np.array([1.0]), "less"))
    assert math.isnan(_welch(np.array([1.0]), B, "less"))  # one finite value
    assert math.isnan(_welch(np.array([1.0, np.nan]), B, "less"))
    assert _welch(np.array([3.0, 3.0]), np.array([3.0, 3.0]), "less") == 1.0


def test_claim1_tost_equals_two_scipy_one_sided_tests_and_takes_the_larger():
    a = [50.0, 52.0, 48.0, 51.0, 49.0]  # p = 0
    b = [57.0, 62.0, 55.0, 60.0, 56.0]  # p = 1: 8 points higher, close to the margin
    rec = claim_similar_success(_data({0.0: _flat(a), 1.0: _flat(b)}))
    a, b = np.array(a), np.array(b)
    lower = stats.ttest_ind(b + SIMILAR_MARGIN, a, equal_var=False, alternative="greater").pvalue
    upper = stats.ttest_ind(b - SIMILAR_MARGIN, a, equal_var=False, alternative="less").pvalue
    # the lower bound is rejected, the upper one is not: TOST p is the larger, not shown similar
    assert lower < ALPHA < upper
    assert rec.numbers["p_value"] == upper
    assert rec.numbers["difference"] == pytest.approx(8.0)
    assert rec.numbers["welch_difference_p_value"] == stats.ttest_ind(
        a, b, equal_var=False).pvalue
    assert not rec.holds and rec.verdict.startswith("direction agrees, not significant")
    # the mirror image: only the upper bound rejected
    mirror = claim_similar_success(_data({0.0: _flat(list(b)), 1.0: _flat(list(a))}))
    assert mirror.numbers["p_value"] == pytest.approx(upper)
    assert not mirror.holds


def test_claim1_holds_when_both_sides_reject_and_not_beyond_the_margin():
    a = [50.0, 51.0, 49.0, 50.5, 49.5]
    near = claim_similar_success(_data({0.0: _flat(a), 1.0: _flat([v + 1 for v in a])}))
    assert near.holds and near.verdict == "holds" and near.numbers["p_value"] < ALPHA
    far = claim_similar_success(_data({0.0: _flat(a), 1.0: _flat([v + 12 for v in a])}))
    assert not far.holds and far.verdict == "does not hold"


def test_verdict_paths_and_the_alpha_boundary():
    assert _verdict(True, ALPHA / 2) == (True, "holds")
    assert _verdict(True, ALPHA)[0] is False  # significant means p < ALPHA
    assert _verdict(False, 0.0) == (False, "does not hold")
    assert _verdict(None, 0.0) == (False, "not testable")
    assert _verdict(True, math.nan) == (
        False, "direction agrees, not testable (too few seeds)")


def test_claim3_significant_not_significant_wrong_direction_few_seeds():
    s = _flat([50.0] * 4)
    steps0 = [[30.0] * 6, [32.0] * 6, [29.0] * 6, [31.0] * 6]

    def claim3(steps1, steps0=steps0, seeds=4):
        return claim_fewer_steps(_data({0.0: s[:seeds], 1.0: s[:seeds]},
                                       {0.0: steps0[:seeds], 1.0: steps1[:seeds]}))

    clear = claim3([[20.0] * 6, [21.0] * 6, [19.0] * 6, [22.0] * 6])
    want = stats.ttest_ind([20.0, 21, 19, 22], [30.0, 32, 29, 31], equal_var=False,
                           alternative="less").pvalue
    assert clear.holds and clear.numbers["p_value"] == want
    # fewer steps on average, but within the noise: the direction alone does not count
    noisy = claim3([[35.0] * 6, [15.0] * 6, [40.0] * 6, [18.0] * 6])
    assert noisy.numbers["final_steps_p1"] < noisy.numbers["final_steps_p0"]
    assert ALPHA < noisy.numbers["p_value"] < 1
    assert not noisy.holds
    assert noisy.verdict == (f"direction agrees, not significant "
                             f"(p = {noisy.numbers['p_value']:.3f} >= {ALPHA})")
    wrong = claim3([[40.0] * 6] * 4)
    assert not wrong.holds and wrong.verdict == "does not hold"
    one_seed = claim3([[20.0] * 6], seeds=1)
    assert math.isnan(one_seed.numbers["p_value"]) and not one_seed.holds
    assert one_seed.verdict == "direction agrees, not testable (too few seeds)"
    none_solved = claim3([[np.nan] * 6] * 4)
    assert not none_solved.holds and none_solved.verdict == "not testable"


def test_claim2_mann_whitney_equals_scipy():
    # p=1 reaches 80% of the lower final success (40 -> 32) earlier on most seeds
    p0 = [[0, 10, 20, 33, 40, 40], [0, 0, 35, 40, 40, 40], [0, 0, 0, 20, 40, 40],
          [0, 0, 0, 0, 40, 40]]
    p1 = [[35, 40, 40, 40, 40, 40], [0, 33, 40, 40, 40, 40], [0, 0, 40, 40, 40, 40],
          [0, 0, 0, 0, 0, 0]]
    rec = claim_faster_convergence(_data({0.0: p0, 1.0: p1}))
    level = min(np.mean([40, 40, 40, 40]), np.mean([40, 40, 40, 0]))
    t = 0.8 * level  # 24
    assert rec.numbers["threshold"] == pytest.approx(t)
    # linear between evaluations, from (0, 0); never reached: the last episode + 100
    e0 = [300 + (t - 20) / 13 * 100, 200 + t / 35 * 100, 400 + (t - 20) / 20 * 100,
          400 + t / 40 * 100]
    e1 = [t / 35 * 100, 100 + t / 33 * 100, 200 + t / 40 * 100, 700.0]
    np.testing.assert_allclose(rec.numbers["episodes_p0"], e0)
    np.testing.assert_allclose(rec.numbers["episodes_p1"], e1)
    assert rec.numbers["grid_episodes_p1"] == [100.0, 200.0, 300.0, 700.0]  # never: 700 too
    want = stats.mannwhitneyu(e1, e0, alternative="less").pvalue
    assert rec.numbers["p_value"] == want
    assert want > ALPHA and not rec.holds  # faster on average, not significant with 4 seeds
    assert rec.verdict.startswith("direction agrees, not significant")
    assert rec.numbers["success_auc_p1"] == pytest.approx(np.mean(_auc(
        np.asarray(p1, float), EPISODES)))
    # 8 seeds, all faster: significant
    fast = claim_faster_convergence(_data({0.0: [[0, 0, 0, 0, 40, 40]] * 8,
                                           1.0: [[0, 40, 40, 40, 40, 40]] * 8}))
    assert fast.holds and fast.numbers["p_value"] == 1.0 * stats.mannwhitneyu(
        [100 + 32 / 40 * 100] * 8, [400 + 32 / 40 * 100] * 8, alternative="less").pvalue
    slower = claim_faster_convergence(_data({0.0: [[0, 40, 40, 40, 40, 40]] * 3,
                                             1.0: [[0, 0, 0, 40, 40, 40]] * 3}))
    assert not slower.holds and slower.verdict == "does not hold"
    no_learning = claim_faster_convergence(_data({0.0: _flat([0.0] * 3),
                                                  1.0: _flat([30.0] * 3)}))
    assert not no_learning.holds and no_learning.verdict.startswith("not testable")
    one = claim_faster_convergence(_data({0.0: [[0, 0, 0, 0, 40, 40]],
                                          1.0: [[0, 40, 40, 40, 40, 40]]}))
    assert one.verdict == "direction agrees, not testable (too few seeds)"


def _volatile_case(half_noise: float, seeds: int = 5, spread: float = 0.2):
    """p=0.5 jumps by half_noise x (1 + spread x seed) in the second half; p=0, p=1 are calm."""
    rise = [0.0, 20.0, 40.0]
    jump = [20.0 + half_noise * (1 + spread * k) for k in range(seeds)]
    curves = {
        0.0: [rise + [60.0, 61.0 + 0.5 * k, 60.0] for k in range(seeds)],
        1.0: [rise + [62.0, 63.0 + 0.3 * k, 62.0] for k in range(seeds)],  # calmer than p=0
        0.5: [[0.0, 10.0, 20.0, j, 20.0, j] for j in jump],
    }
    steps = {0.0: [[25.0] * 6] * seeds, 0.5: [[30.0] * 6] * seeds, 1.0: [[20.0] * 6] * seeds}
    return _data(curves, steps)


def test_claim4_p_values_equal_scipy_and_the_largest_decides():
    data = _volatile_case(30.0)
    rec = claim_half_most_volatile(data)
    vol = {p: _volatility(d["success_rate"]) for p, d in data["by_p"].items()}
    auc = {p: _auc(d["success_rate"], EPISODES) for p, d in data["by_p"].items()}
    np.testing.assert_allclose(vol[0.0], 1 + 0.5 * np.arange(5))  # |61-60|, |60-61|, ...
    welch = lambda a, b: stats.ttest_ind(a, b, equal_var=False, alternative="less").pvalue  # noqa: E731
    want = {"volatility_vs_p0": welch(vol[0.0], vol[0.5]),
            "volatility_vs_p1": welch(vol[1.0], vol[0.5]),
            "success_auc_vs_p0": welch(auc[0.5], auc[0.0]),
            "success_auc_vs_p1": welch(auc[0.5], auc[1.0])}
    assert rec.numbers["p_values"] == pytest.approx(want, rel=1e-12)
    assert rec.holds and rec.verdict == "holds"
    assert rec.numbers["volatility"]["0.5"] == pytest.approx(np.mean(vol[0.5]))
    # volatile and worst in direction, AUC significant, volatility not: the largest decides
    few = claim_half_most_volatile(_volatile_case(5.0, seeds=3, spread=5.0))
    largest = max(few.numbers["p_values"].values())
    assert min(few.numbers["p_values"].values()) < ALPHA < largest
    assert not few.holds and few.verdict.startswith("direction agrees, not significant")
    calm = claim_half_most_volatile(_volatile_case(0.0))
    assert not calm.holds and calm.verdict == "does not hold"  # not the most volatile
    one = claim_half_most_volatile(_volatile_case(30.0, seeds=1))
    assert one.verdict == "direction agrees, not testable (too few seeds)"


def test_claim4_volatility_is_read_from_the_second_half():
    # p=0.5 swings wildly while learning (first half), then is calm; p=0 the reverse
    calm_late = [[0.0, 90.0, 0.0, 20.0, 20.0, 20.0]] * 3
    late_swing = [[0.0, 0.0, 0.0, 60.0, 20.0, 60.0]] * 3
    data = _data({0.0: late_swing, 0.5: calm_late, 1.0: _flat([70.0] * 3)},
                 {0.0: [[25.0] * 6] * 3, 0.5: [[30.0] * 6] * 3, 1.0: [[20.0] * 6] * 3})
    rec = claim_half_most_volatile(data)
    assert rec.numbers["volatility"] == {"0.0": 40.0, "0.5": 0.0, "1.0": 0.0}
    assert not rec.holds and "most volatile p=0.0" in rec.detail


@pytest.mark.parametrize("sweep", [(0.5,), (0.0, 0.5), (0.5, 1.0), (0.0, 1.0)])
def test_claims_without_the_ratios_they_need_are_not_testable(sweep):
    data = _data({p: _flat([40.0, 50.0]) for p in sweep})
    for claim, need in ((claim_similar_success, [0.0, 1.0]),
                        (claim_faster_convergence, [0.0, 1.0]),
                        (claim_fewer_steps, [0.0, 1.0]),
                        (claim_half_most_volatile, [0.0, 0.5, 1.0])):
        rec = claim(data)
        if set(need) <= set(sweep):
            assert rec.verdict != "not testable"
            continue
        assert rec.holds is False and rec.verdict == "not testable"
        assert (rec.test, rec.numbers) == ("", {})
        assert rec.detail == f"needs ratios {need} in the sweep (have {list(sweep)})"
    assert [c.claim for c in report.check_claims(data)] == [
        "p=0 and p=1 reach similar success", "p=1 converges faster",
        "p=1 takes fewer steps", "p=0.5 is the most volatile and the worst"]


def test_policy_view_puts_the_policys_metrics_under_the_plain_names():
    det, sam = np.array([[10.0, 20.0]]), np.array([[30.0, 40.0]])
    by_p = {0.0: {"seeds": [0], **{m + s: (sam if s else det) + i
                                   for i, m in enumerate(report.METRICS)
                                   for s in report.POLICIES.values()}}}
    data = {"config": CFG, "episodes": np.array([100.0, 200.0]), "by_p": by_p}
    for policy, want in (("deterministic", det), ("sampled", sam)):
        view = report.policy_view(data, policy)
        assert view["policy"] == policy and view["config"] is CFG
        assert set(view["by_p"][0.0]) == {"seeds", *report.METRICS}
        for i, m in enumerate(report.METRICS):
            np.testing.assert_array_equal(view["by_p"][0.0][m], want + i)
    assert data["by_p"] is by_p and "policy" not in data  # the input is left as it was


# --------------------------------------------------------------------- collect: results -> arrays


def _run_folder(tmp_path, evaluations, eval_every=None, checkpoint_every=100):
    """A run folder whose cells (p, seed) hold the given evaluation lists."""
    from mixreplay.fileio import write_json
    from mixreplay.study.config import StudyConfig
    from mixreplay.study.run_folder import cell_name

    ps = sorted({p for p, _ in evaluations})
    seeds = 1 + max(s for _, s in evaluations)
    n = len(next(iter(evaluations.values())))
    cfg = StudyConfig(ratios=tuple(ps), seeds=seeds, episodes=(eval_every or checkpoint_every) * n,
                      checkpoint_every=checkpoint_every, eval_every=eval_every)
    write_json(tmp_path / "study.json", {"config": cfg.to_dict()})
    for (p, s), ev in evaluations.items():
        write_json(tmp_path / "cells" / cell_name(p, s) / "result.json",
                   {"cell": cell_name(p, s), "p": p, "seed": s, "evaluation": ev})
    return tmp_path


def _ev(episode, success, steps, sampled=None):
    e = {"episode": episode, "success_rate": success, "mean_steps": steps,
         "success_rate_solvable": success, "steps_over_min": None if steps is None else 2.0}
    if sampled is not None:
        e.update(success_rate_sampled=sampled, mean_steps_sampled=None,
                 success_rate_solvable_sampled=sampled, steps_over_min_sampled=None)
    return e


def test_collect_reads_every_cell_into_seed_by_checkpoint_arrays(tmp_path):
    evaluations = {
        (1.0, 0): [_ev(50, 0.0, None, 10.0), _ev(100, 40.0, 12.0, 0.0)],
        (0.0, 0): [_ev(50, 20.0, 18.0, 30.0), _ev(100, 0.0, None, 50.0)],
        (0.0, 1): [_ev(50, 10.0, 15.0, 0.0), _ev(100, 30.0, 14.0, 20.0)],
    }
    data = report.collect(_run_folder(tmp_path, evaluations, eval_every=50))
    assert list(data["by_p"]) == [0.0, 1.0]  # sorted by p
    d0 = data["by_p"][0.0]
    assert d0["seeds"] == [0, 1]
    np.testing.assert_array_equal(d0["success_rate"], [[20.0, 0.0], [10.0, 30.0]])
    np.testing.assert_array_equal(d0["success_rate_sampled"], [[30.0, 50.0], [0.0, 20.0]])
    # no success, no mean steps: the episode limit (25 steps); a null elsewhere stays NaN
    np.testing.assert_array_equal(d0["mean_steps"], [[18.0, 25.0], [15.0, 14.0]])
    np.testing.assert_array_equal(d0["mean_steps_sampled"], [[np.nan, np.nan], [25.0, np.nan]])
    np.testing.assert_array_equal(data["by_p"][1.0]["mean_steps"], [[25.0, 12.0]])
    np.testing.assert_array_equal(d0["steps_over_min"], [[2.0, np.nan], [2.0, 2.0]])
    assert d0["success_rate"].dtype == float and d0["success_rate_physics"].shape == (2, 2)
    assert np.isnan(d0["success_rate_physics"]).all()  # a run without the planner's verdicts
    np.testing.assert_array_equal(data["episodes"], [50.0, 100.0])
    assert data["episodes"].dtype == float  # episodes are JSON integers
    assert data["max_steps"] == 25 and data["eval_every"] == 50
    # the final window: FINAL_WINDOW checkpoint intervals = 3 x 100 / 50 evaluations
    assert data["final_window"] == 6 and isinstance(data["final_window"], int)  # slices
    assert data["policies"] == ["deterministic", "sampled"]
    assert data["config"]["eval_every"] == 50 and len(data["results"]) == 3


def test_collect_policies_window_and_mismatched_checkpoints(tmp_path):
    one = {(0.0, 0): [_ev(100, 10.0, 9.0)], (1.0, 0): [_ev(100, 20.0, 8.0)]}
    data = report.collect(_run_folder(tmp_path / "a", one))
    assert data["policies"] == ["deterministic"]  # no sampled metrics in these results
    assert data["eval_every"] == 100 and data["final_window"] == FINAL_WINDOW
    # sampled metrics in some evaluations only: that policy is not reported
    part = {(0.0, 0): [_ev(100, 10.0, 9.0, 5.0)], (1.0, 0): [_ev(100, 20.0, 8.0)]}
    assert report.collect(_run_folder(tmp_path / "b", part))["policies"] == ["deterministic"]
    bad = {(0.0, 0): [_ev(100, 10.0, 9.0)], (1.0, 0): [_ev(200, 20.0, 8.0)]}
    with pytest.raises(report.ReportError,
                       match=r"^p1\.0000_s0: checkpoints differ from the other cells'$"):
        report.collect(_run_folder(tmp_path / "c", bad))
    with pytest.raises(report.ReportError, match="not a study run folder"):
        report.collect(tmp_path / "nothing")
    (tmp_path / "c" / "cells" / "p0.0000_s0" / "result.json").unlink()
    (tmp_path / "c" / "cells" / "p1.0000_s0" / "result.json").unlink()
    with pytest.raises(report.ReportError,
                       match=r"^.*/c: no finished cell yet \(cells/\*/result\.json\)$"):
        report.collect(tmp_path / "c")


def test_summary_rows_use_the_studys_final_window():
    """Evaluations every half checkpoint: the final value spans the study's final window
    (here 2 evaluations), not FINAL_WINDOW evaluations."""
    s = [[0.0, 10.0, 20.0, 30.0, 40.0, 50.0], [0.0, 20.0, 40.0, 60.0, 80.0, 100.0]]
    data = {**_data({0.25: s}), "final_window": 2}
    row = summary_table(data)[0]
    assert row["p"] == 0.25 and row["seeds"] == 2
    assert row["success_rate_final"] == pytest.approx(((40 + 50) / 2 + (80 + 100) / 2) / 2)
    assert row["mean_steps_final"] == pytest.approx(20.0)
    assert summary_table(_data({0.25: s}))[0]["success_rate_final"] == pytest.approx(
        ((30 + 40 + 50) / 3 + 80) / 2)  # no window given: FINAL_WINDOW


# --------------------------------------------------------------------- claims.json records in full
# The record is what claims.json and report.md show a researcher: every number and the
# sentences that state them, here recomputed for known cases.


def test_claim1_record_in_full():
    a, b = [50.0, 51.0, 49.0, 50.5, 49.5], [51.0, 52.5, 50.0, 51.0, 50.5]
    rec = claim_similar_success(_data({0.0: _flat(a), 1.0: _flat(b)}))
    a, b = np.array(a), np.array(b)
    lower = stats.ttest_ind(b + SIMILAR_MARGIN, a, equal_var=False, alternative="greater").pvalue
    upper = stats.ttest_ind(b - SIMILAR_MARGIN, a, equal_var=False, alternative="less").pvalue
    tost, welch = max(lower, upper), stats.ttest_ind(a, b, equal_var=False).pvalue
    assert rec.to_dict() == {
        "claim": "p=0 and p=1 reach similar success", "holds": True, "verdict": "holds",
        "test": ("equivalence test (TOST: two one-sided Welch t-tests) on final success (mean "
                 "of the last 3 checkpoints per seed) with margin +-10 points; similar = TOST "
                 "p < 0.05"),
        "numbers": {"final_success_p0": pytest.approx(50.0), "final_success_p1":
                    pytest.approx(51.0), "difference": pytest.approx(1.0), "p_value": tost,
                    "welch_difference_p_value": welch},
        "detail": (f"final success 50.0% (p=0) vs 51.0% (p=1), difference 1.0 points, TOST "
                   f"p = {tost:.3f} (Welch test of a difference: p = {welch:.3f})")}


def test_claim2_record_in_full():
    p0 = [[0, 10, 20, 33, 40, 40], [0, 0, 35, 40, 40, 40], [0, 0, 0, 20, 40, 40]]
    p1 = [[35, 40, 40, 40, 40, 40], [0, 33, 40, 40, 40, 40], [30, 30, 40, 40, 40, 40]]
    rec = claim_faster_convergence(_data({0.0: p0, 1.0: p1}))
    # the lower final success: p=0's, (37.67 + 40 + 33.33) / 3 = 37 (p=1: 40)
    t = 0.8 * 37
    e0 = [300 + (t - 20) / 13 * 100, 200 + t / 35 * 100, 400 + (t - 20) / 20 * 100]
    e1 = [t / 35 * 100, 100 + t / 33 * 100, t / 30 * 100]
    u = stats.mannwhitneyu(e1, e0, alternative="less").pvalue
    # the first half of training: evaluations at episodes 100, 200, 300 (span 200)
    half0 = [(10 / 2 + 30 / 2) / 2, (0 + 35 / 2) / 2, 0.0]
    half1 = [(75 / 2 + 80 / 2) / 2, (33 / 2 + 73 / 2) / 2, (30 + 70 / 2) / 2]
    half_p = stats.ttest_ind(half1, half0, equal_var=False, alternative="greater").pvalue
    auc0 = np.mean(_auc(np.asarray(p0, float), EPISODES))
    auc1 = np.mean(_auc(np.asarray(p1, float), EPISODES))
    assert rec.numbers == {
        "threshold": pytest.approx(t), "episodes_p0": pytest.approx(e0),
        "episodes_p1": pytest.approx(e1), "p_value": u,
        "grid_episodes_p0": [400.0, 300.0, 500.0], "grid_episodes_p1": [100.0, 200.0, 100.0],
        "success_auc_p0": pytest.approx(auc0), "success_auc_p1": pytest.approx(auc1),
        "first_half_auc_p0": pytest.approx(np.mean(half0)),
        "first_half_auc_p1": pytest.approx(np.mean(half1)),
        "first_half_auc_p_value": pytest.approx(half_p, rel=1e-12)}
    # three seeds each, all faster: the smallest one-sided U-test p there is, 1/20, not < 0.05
    assert u == pytest.approx(0.05)
    assert (rec.claim, rec.holds, rec.verdict) == (
        "p=1 converges faster", False, "direction agrees, not significant (p = 0.050 >= 0.05)")
    assert rec.test == ("episodes until success first reaches 0.8 x the lower final success "
                        "of p=0 and p=1 (29.6%), per seed, interpolated linearly between "
                        "evaluations (from 0% at episode 0; never = 700); one-sided "
                        "Mann-Whitney U")
    assert rec.detail == (
        f"mean episodes to 29.6%: {np.mean(e0):.0f} (p=0) vs {np.mean(e1):.0f} (p=1), U-test "
        f"p = {u:.3f}; first-half success AUC {np.mean(half0):.1f} vs {np.mean(half1):.1f} "
        f"(Welch p = {half_p:.3f}); success AUC {auc0:.1f} vs {auc1:.1f}")


def test_claim3_record_in_full_and_a_tie_is_not_fewer():
    s = _flat([50.0] * 4)
    steps0 = [[30.0] * 6, [32.0] * 6, [29.0] * 6, [31.0] * 6]
    steps1 = [[20.0] * 6, [21.0] * 6, [19.0] * 6, [22.0] * 6]
    rec = claim_fewer_steps(_data({0.0: s, 1.0: s}, {0.0: steps0, 1.0: steps1}))
    p = stats.ttest_ind([20.0, 21, 19, 22], [30.0, 32, 29, 31], equal_var=False,
                        alternative="less").pvalue
    assert rec.to_dict() == {
        "claim": "p=1 takes fewer steps", "holds": True, "verdict": "holds",
        "test": ("one-sided Welch t-test on final mean steps over successes (last 3 "
                 "checkpoints per seed)"),
        "numbers": {"final_steps_p0": 30.5, "final_steps_p1": 20.5, "p_value": p,
                    "steps_over_min_p0": pytest.approx(3.05),
                    "steps_over_min_p1": pytest.approx(2.05)},
        "detail": (f"final mean steps 30.5 (p=0) vs 20.5 (p=1), Welch p = {p:.3f}; "
                   "steps / oracle bound 3.05 vs 2.05")}
    tie = claim_fewer_steps(_data({0.0: s, 1.0: s}, {0.0: steps0, 1.0: steps0}))
    assert not tie.holds and tie.verdict == "does not hold"


def test_claim4_record_in_full():
    data = _volatile_case(30.0)
    rec = claim_half_most_volatile(data)
    vol = {p: _volatility(d["success_rate"]) for p, d in data["by_p"].items()}
    auc = {p: _auc(d["success_rate"], EPISODES) for p, d in data["by_p"].items()}
    largest = max(rec.numbers["p_values"].values())
    assert largest < ALPHA
    assert rec.numbers["volatility"] == pytest.approx({str(p): v.mean() for p, v in vol.items()})
    assert rec.numbers["success_auc"] == pytest.approx({str(p): v.mean() for p, v in auc.items()})
    assert rec.numbers["final_steps"] == {"0.0": 25.0, "0.5": 30.0, "1.0": 20.0}
    assert (rec.claim, rec.holds, rec.verdict) == (
        "p=0.5 is the most volatile and the worst", True, "holds")
    assert rec.test == ("volatility = mean |change| of success between consecutive "
                        "checkpoints (second half of training); p=0.5 must rank most "
                        "volatile, lowest success AUC and highest final steps of all ratios, "
                        "and one-sided Welch t-tests vs p=0 and p=1 on volatility and success "
                        "AUC must all be significant")
    assert rec.detail == (
        "most volatile p=0.5, lowest success AUC p=0.5, most steps p=0.5; volatility "
        + ", ".join(f"p={p}: {vol[p].mean():.1f}" for p in (0.0, 0.5, 1.0))
        + f"; largest test p-value {largest:.3f}")


def test_constant_values_have_a_zero_width_interval():
    assert bootstrap_ci(np.array([5.0, 5.0])) == (5.0, 5.0, 5.0)
    assert bootstrap_ci(np.array([2.5, 2.5, 2.5, np.nan])) == (2.5, 2.5, 2.5)


# --------------------------------------------------------------------- boundaries and edge cases


def test_claims_use_the_studys_final_window_and_show_missing_numbers_as_na():
    """Evaluations every half checkpoint (final window 2 evaluations, not FINAL_WINDOW);
    a number that cannot be computed reads "n/a" in the sentence."""
    s = _flat([50.0] * 3)
    steps0 = [[30.0, 30.0, 30.0, 90.0, 30.0, 30.0]] * 2 + [[32.0, 32, 32, 90, 32, 32]]
    steps1 = [[20.0, 20.0, 20.0, 90.0, 20.0, 20.0]] * 2 + [[22.0, 22, 22, 90, 22, 22]]
    data = {**_data({0.0: s, 1.0: s}, {0.0: steps0, 1.0: steps1}), "final_window": 2}
    rec = claim_fewer_steps(data)
    assert rec.numbers["final_steps_p0"] == pytest.approx((30 + 30 + 32) / 3)
    assert rec.numbers["steps_over_min_p1"] == pytest.approx((2.0 + 2.0 + 2.2) / 3)
    # the last 3 evaluations would include the 90-step outlier
    assert claim_fewer_steps(_data({0.0: s, 1.0: s}, {0.0: steps0, 1.0: steps1})).numbers[
        "final_steps_p0"] == pytest.approx(np.mean([150 / 3, 150 / 3, 154 / 3]))
    one = claim_fewer_steps(_data({0.0: s[:1], 1.0: s[:1]}, {0.0: steps0[:1],
                                                             1.0: steps1[:1]}))
    assert "Welch p = n/a;" in one.detail


def test_claim1_a_difference_of_exactly_the_margin_is_not_similar():
    a = [50.0, 51.0, 49.0, 50.0, 50.0]
    rec = claim_similar_success(_data({0.0: _flat(a), 1.0: _flat([v + 10 for v in a])}))
    assert rec.numbers["difference"] == SIMILAR_MARGIN
    assert not rec.holds and rec.verdict == "does not hold"


def test_interpolated_threshold_touching_falling_back_and_never():
    from mixreplay.study.report import interpolated_episodes_to_threshold

    episodes = np.array([100, 200, 300, 400])  # integers, as read from JSON
    curves = np.array([[10, 10, 10, 10],  # never: not the end of the list
                       [20, 40, 30, 60],  # touches 40 at episode 200, then falls back
                       [0, 0, 80, 80]])
    got = interpolated_episodes_to_threshold(curves, episodes, 40.0, never=500.0)
    np.testing.assert_allclose(got, [500.0, 200.0, 200 + 40 / 80 * 100])


def test_claim2_success_fraction_eval_every_and_never_reached():
    """The threshold is the config's success_fraction (0.8 for older run folders) x the
    lower final success; a seed that never reaches it counts as the last evaluation plus
    the evaluation interval, on the grid too."""
    p0 = [[0, 0, 0, 0, 40, 40], [0, 0, 0, 0, 0, 10], [0, 0, 0, 40, 40, 40]]
    p1 = [[0, 40, 40, 40, 40, 40]] * 3
    data = {**_data({0.0: p0, 1.0: p1}), "eval_every": 50,
            "config": {"checkpoint_every": 100, "success_fraction": 0.5}}
    rec = claim_faster_convergence(data)
    level = (80 / 3 + 10 / 3 + 40) / 3  # p=0's final success (last 3): 80/3, 10/3, 40
    assert rec.numbers["threshold"] == pytest.approx(0.5 * level)
    t = rec.numbers["threshold"]
    assert rec.numbers["episodes_p0"] == pytest.approx(
        [400 + t / 40 * 100, 650.0, 300 + t / 40 * 100])
    assert rec.numbers["grid_episodes_p0"] == [500.0, 650.0, 400.0]
    assert "success first reaches 0.5 x the lower final" in rec.test
    assert "never = 650" in rec.test
    # an older run folder: no success_fraction, no eval_every (the checkpoint interval)
    old = claim_faster_convergence({**_data({0.0: p0, 1.0: p1}),
                                    "config": {"checkpoint_every": 100}})
    assert old.numbers["threshold"] == pytest.approx(0.8 * level)
    assert "success first reaches 0.8 x" in old.test and "never = 700" in old.test


def test_claim2_seed_counts_ties_and_tiny_learning():
    fast, slow = [0, 40, 40, 40, 40, 40], [0, 0, 40, 40, 40, 40]
    # two seeds each are enough for the U test (smallest p: 1/6); one and three are not
    two = claim_faster_convergence(_data({0.0: [slow, slow[:1] + [0] + slow[2:]],
                                          1.0: [fast, fast]}))
    e0, e1 = two.numbers["episodes_p0"], two.numbers["episodes_p1"]
    assert two.numbers["p_value"] == stats.mannwhitneyu(e1, e0, alternative="less").pvalue
    for seeds0, seeds1 in ((1, 3), (3, 1)):
        few = claim_faster_convergence(_data({0.0: [slow] * seeds0, 1.0: [fast] * seeds1}))
        assert math.isnan(few.numbers["p_value"])
        assert few.verdict == "direction agrees, not testable (too few seeds)"
    # identical curves: equal episodes, not faster, the test's p is 1
    same = claim_faster_convergence(_data({0.0: [fast] * 3, 1.0: [fast] * 3}))
    assert same.numbers["p_value"] == 1.0 and same.verdict == "does not hold"
    # a spread of less than one episode is still a spread: the U test decides
    near = claim_faster_convergence(_data({0.0: [[0, 39.9] + [40] * 4] * 2,
                                           1.0: [[0, 40.0] + [40] * 4] * 2}))
    assert 0 < np.ptp(near.numbers["episodes_p0"] + near.numbers["episodes_p1"]) < 1
    assert near.numbers["p_value"] == stats.mannwhitneyu(
        near.numbers["episodes_p1"], near.numbers["episodes_p0"], alternative="less").pvalue
    # learning to 1% is learning: threshold 0.8%, testable
    tiny = claim_faster_convergence(_data({0.0: [[0, 0, 1, 1, 1, 1]] * 3,
                                           1.0: [[0, 1, 1, 1, 1, 1]] * 3}))
    assert tiny.numbers["threshold"] == pytest.approx(0.8)
    assert not tiny.verdict.startswith("not testable")
    # no learning: every curve "reaches" 0 at its first evaluation; not testable
    none = claim_faster_convergence(_data({0.0: _flat([0.0] * 2), 1.0: _flat([0.0] * 2)}))
    assert none.numbers["episodes_p0"] == [100.0, 100.0] == none.numbers["grid_episodes_p1"]
    assert none.verdict == "not testable (no learning: final success is 0 for p=0 or p=1)"


def test_first_half_auc_of_a_single_evaluation_is_its_value():
    data = _data({0.0: [[10.0], [20.0]], 1.0: [[30.0], [50.0]]}, episodes=np.array([100.0]))
    rec = claim_faster_convergence(data)
    assert rec.numbers["first_half_auc_p0"] == 15.0 and rec.numbers["first_half_auc_p1"] == 40.0


def test_claim4_no_steps_at_all_and_one_seed_at_p1():
    data = _volatile_case(30.0)
    for d in data["by_p"].values():
        d["mean_steps"] = np.full_like(d["mean_steps"], np.nan)  # nothing solved anywhere
    rec = claim_half_most_volatile(data)
    assert not rec.holds and rec.verdict == "does not hold"
    assert "most steps p=None" in rec.detail
    # p=1 has one seed: its two comparisons cannot be made, so the claim cannot be decided
    # even though the comparisons with p=0 are significant
    data = _volatile_case(30.0)
    data["by_p"][1.0] = {k: (v[:1] if k != "seeds" else v[:1])
                         for k, v in data["by_p"][1.0].items()}
    rec = claim_half_most_volatile(data)
    pv = rec.numbers["p_values"]
    assert pv["volatility_vs_p0"] < ALPHA and math.isnan(pv["volatility_vs_p1"])
    assert not rec.holds and rec.verdict == "direction agrees, not testable (too few seeds)"
