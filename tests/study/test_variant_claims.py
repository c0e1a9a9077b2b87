"""The two cross-variant claims (demonstration quality and the p=0.5 dip) on fixed
synthetic result sets whose verdict is known, checked against scipy and a hand
calculation; and the cross-variant report of a run folder."""

import json
import math

import numpy as np
import pytest
from scipy.stats import spearmanr, ttest_1samp, ttest_ind

from mixreplay.fileio import write_json
from mixreplay.study.config import StudyConfig
from mixreplay.study.report import (
    ALIGNMENT_CLAIM,
    ALPHA,
    QUALITY_CLAIM,
    claim_alignment_dip,
    claim_quality_speedup,
    write_report,
)
from mixreplay.study.report.statistics import _one_sample
from mixreplay.study.run_folder import cell_name

EPISODES = np.arange(100.0, 1001.0, 100.0)
SEEDS = 5


def _rise(tau, level=80.0):
    """A success curve rising to `level` with time constant tau (in checkpoints)."""
    return level * (1 - np.exp(-np.arange(1, 11) / tau))


def _curves(by_p, noise=1.0, seed=0):
    rng = np.random.default_rng(seed)
    return {p: np.clip(c + rng.normal(0, noise, (SEEDS, 10)), 0, 100) for p, c in by_p.items()}


def _variant(name, curves, quality=None, **overrides):
    cfg = StudyConfig(ratios=tuple(sorted(curves)), seeds=SEEDS, **overrides)
    data = {"by_p": {p: {"seeds": list(range(SEEDS)), "success_rate": a}
                     for p, a in sorted(curves.items())},
            "episodes": EPISODES, "config": cfg.to_dict()}
    q = None if quality is None else {"success_rate": quality, "mean_steps": 10.0}
    return {"name": name, "config": cfg.to_dict(), "quality": q, "data": data}


def _first_half_auc(row):
    """By hand: trapezoid over the evaluations at episodes <= 500, divided by 400."""
    y = row[:5]
    return float(sum((y[i] + y[i + 1]) / 2 * 100 for i in range(4)) / 400)


P0 = _rise(4.0)


def _quality_set(taus, qualities, seed=0):
    return [_variant(name, _curves({0.0: P0, 1.0: _rise(tau)}, seed=seed + i), q,
                     demonstrator=name)
            for i, (name, tau, q) in enumerate(zip(("expert", "path", "human-like", "noisy"),
                                                   taus, qualities, strict=False))]


def test_quality_claim_holds_when_better_demonstrations_speed_p1_up_more():
    vs = _quality_set([0.8, 2.0, 4.0], [99.0, 95.0, 80.0])
    c = claim_quality_speedup(vs)
    assert c.holds and c.verdict == "holds", c
    n = c.numbers
    assert n["best"] == "expert" and n["worst"] == "human-like"
    for v in vs:  # the speed-up per seed, by hand
        by_p = v["data"]["by_p"]
        want = [_first_half_auc(by_p[1.0]["success_rate"][s])
                - _first_half_auc(by_p[0.0]["success_rate"][s]) for s in range(SEEDS)]
        assert n["speedup"][v["name"]] == pytest.approx(want)
    want_p = ttest_ind(n["speedup"]["expert"], n["speedup"]["human-like"], equal_var=False,
                       alternative="greater").pvalue
    assert n["p_value"] == pytest.approx(want_p) and want_p < 0.05
    assert n["spearman_rho"] == pytest.approx(1.0)


def test_quality_claim_does_not_hold_when_worse_demonstrations_help_more():
    c = claim_quality_speedup(_quality_set([4.0, 2.0, 0.8], [99.0, 95.0, 80.0]))
    assert not c.holds and c.verdict == "does not hold"
    assert c.numbers["mean_speedup"]["expert"] < c.numbers["mean_speedup"]["human-like"]


def test_quality_claim_needs_the_ranking_across_all_levels():
    # best beats worst, but the speed-ups do not rise with quality (Spearman rho = 0)
    vs = _quality_set([2.0, 6.0, 0.8, 3.0], [99.0, 95.0, 90.0, 80.0])
    c = claim_quality_speedup(vs)
    m = c.numbers["mean_speedup"]
    assert m["expert"] > m["noisy"]
    assert c.numbers["spearman_rho"] == pytest.approx(0.0)
    assert not c.holds and c.verdict == "does not hold"


def test_quality_claim_not_significant_with_equal_speed_ups():
    c = claim_quality_speedup(_quality_set([2.0, 2.0], [99.0, 50.0], seed=3))
    assert not c.holds
    assert c.verdict == "does not hold" or c.verdict.startswith("direction agrees, not sig")


def test_quality_claim_not_testable_without_quality_variants():
    one = _quality_set([1.0], [99.0])
    assert claim_quality_speedup(one).verdict == "not testable"
    # two demonstrators, but the variants also differ in the learner: not one axis
    a, b = _quality_set([1.0, 4.0], [99.0, 50.0])
    b = _variant("path", _curves({0.0: P0, 1.0: _rise(4.0)}), 50.0, demonstrator="path",
                 batch_size=256)
    c = claim_quality_speedup([a, b])
    assert c.verdict == "not testable" and "differ only in their demonstrations" in c.detail
    # no p=1
    vs = [_variant(n, _curves({0.0: P0, 0.5: P0}), q, demonstrator=n)
          for n, q in (("expert", 99.0), ("path", 90.0))]
    assert claim_quality_speedup(vs).verdict == "not testable"


def _alignment_set(dips, noise=1.0):
    """as-recorded, nearest-key, canonical with p=0.5 that much below p=0 and p=1."""
    return [_variant(mode, _curves({0.0: _rise(3.0), 0.5: _rise(3.0) - dip, 1.0: _rise(3.0)},
                                   noise=noise, seed=i), 95.0, alignment=mode)
            for i, (mode, dip) in enumerate(zip(("as-recorded", "nearest-key", "canonical"),
                                                dips, strict=False))]


def _auc(row):
    return float(sum((row[i] + row[i + 1]) / 2 * 100 for i in range(9)) / 900)


def test_alignment_claim_holds_when_the_dip_goes_away_with_aligned_actions():
    vs = _alignment_set([15.0, 0.0, 0.0])
    c = claim_alignment_dip(vs)
    assert c.holds and c.verdict == "holds", c
    dip = c.numbers["auc_dip"]
    for v in vs:  # the dip per seed, by hand
        by_p = v["data"]["by_p"]
        want = [(_auc(by_p[0.0]["success_rate"][s]) + _auc(by_p[1.0]["success_rate"][s])) / 2
                - _auc(by_p[0.5]["success_rate"][s]) for s in range(SEEDS)]
        assert dip["dips"][v["name"]] == pytest.approx(want)
    rec = dip["dips"]["as-recorded"]
    assert dip["p_values"]["as-recorded > 0"] == pytest.approx(
        ttest_1samp(rec, 0.0, alternative="greater").pvalue)
    assert dip["p_values"]["as-recorded > canonical"] == pytest.approx(
        ttest_ind(rec, dip["dips"]["canonical"], equal_var=False,
                  alternative="greater").pvalue)
    assert c.numbers["p_value"] == max(dip["p_values"].values())


def test_alignment_claim_does_not_hold_without_a_dip_as_recorded():
    c = claim_alignment_dip(_alignment_set([-5.0, 0.0, 0.0]))
    assert not c.holds and c.verdict == "does not hold"


def test_alignment_claim_does_not_hold_when_the_dip_stays():
    c = claim_alignment_dip(_alignment_set([15.0, 0.0, 20.0]))  # canonical dips even more
    assert not c.holds and c.verdict == "does not hold"
    c = claim_alignment_dip(_alignment_set([15.0, 14.5, 15.0]))  # the same dip everywhere
    assert not c.holds


def test_alignment_claim_not_testable():
    no_recorded = _alignment_set([15.0, 0.0, 0.0])[1:]
    c = claim_alignment_dip(no_recorded)
    assert c.verdict == "not testable" and "as-recorded" in c.detail
    no_half = [_variant(m, _curves({0.0: P0, 1.0: P0}), 95.0, alignment=m)
               for m in ("as-recorded", "canonical")]
    assert claim_alignment_dip(no_half).verdict == "not testable"
    assert claim_alignment_dip([]).verdict == "not testable"


def _fake_variant_run(root, variants):
    """A run folder with variants: {name: (overrides, quality, curves {p: (seeds, 10)})}."""
    base = StudyConfig(ratios=(0.0, 0.5, 1.0), seeds=SEEDS)
    listed = []
    for name, (overrides, quality, curves) in variants.items():
        cfg = StudyConfig(**{**base.to_dict(), "ratios": base.ratios, "learner": base.learner,
                             **overrides})
        listed.append({"name": name, "overrides": overrides, "axes": [], "same_as": None})
        vdir = root / "variants" / name
        write_json(vdir / "study.json", {"config": cfg.to_dict(), "variant": listed[-1]})
        write_json(vdir / "stages" / "demos.json",
                   {"dataset_id": f"x/{name}-v0", "data_dir": None, "digest": "0" * 64,
                    "quality": {"success_rate": quality, "mean_steps": 9.0}})
        for p, a in curves.items():
            for s in range(SEEDS):
                ev = [{"episode": int(e), "checkpoint": "x", "checkpoint_sha256": "x",
                       "updates": 0, "success_rate": float(a[s, j]),
                       "mean_steps": 12.0 - p, "success_rate_solvable": float(a[s, j]),
                       "steps_over_min": 1.5} for j, e in enumerate(EPISODES)]
                write_json(vdir / "cells" / cell_name(p, s) / "result.json",
                           {"cell": cell_name(p, s), "p": p, "seed": s, "evaluation": ev,
                            "episodes": 1000})
    write_json(root / "study.json", {"config": base.to_dict(), "variants": listed})
    return root


def test_a_variant_with_a_mismatched_cell_is_refused_not_left_out(tmp_path):
    from mixreplay.study.report import MismatchedCellError

    half = _rise(3.0)
    run = _fake_variant_run(tmp_path, {
        name: ({"demonstrator": name}, q, _curves({0.0: _rise(4.0), 0.5: half,
                                                  1.0: _rise(1.0)}, seed=q))
        for name, q in (("expert", 9), ("noisy", 5))})
    # a cell folder of the study's (chunks/) whose result.json lost its fingerprint
    cell = run / "variants" / "noisy" / "cells" / cell_name(0.5, 1)
    (cell / "chunks").mkdir()
    with pytest.raises(MismatchedCellError) as err:
        write_report(run)
    assert str(err.value) == (f"{cell}: result.json holds no fingerprint (the cell's files "
                              "were edited or corrupted: delete the cell folder to recompute "
                              "it)")
    assert not (run / "report").exists()


def test_cross_variant_report(tmp_path):
    half = _rise(3.0)
    run = _fake_variant_run(tmp_path, {
        "expert": ({"demonstrator": "expert"}, 99.0,
                   _curves({0.0: _rise(4.0), 0.5: half, 1.0: _rise(0.8)}, seed=1)),
        "random-keys": ({"demonstrator": "random-keys"}, 5.0,
                        _curves({0.0: _rise(4.0), 0.5: half, 1.0: _rise(4.0)}, seed=2)),
    })
    # a third variant with the same settings as expert (same_as): listed, not tabled twice
    study = json.loads((run / "study.json").read_text())
    study["variants"].append({"name": "twin", "overrides": {}, "axes": [], "same_as": "expert"})
    write_json(run / "study.json", study)
    for name in ("study.json", "stages/demos.json"):
        twin = run / "variants" / "twin" / name
        twin.parent.mkdir(parents=True, exist_ok=True)
        twin.write_text((run / "variants" / "expert" / name).read_text())
    md = write_report(run)
    text = md.read_text()
    assert md == run / "report" / "report.md" and text.startswith("# Study with variants")
    assert "| twin | none (same settings as expert: its cells) |" in text
    assert "| twin | 0 |" not in text and not (run / "variants" / "twin" / "report").exists()
    for name in ("expert", "random-keys"):  # each variant's own report and curves
        assert (run / "variants" / name / "report" / "success.png").stat().st_size > 0
        own = json.loads((run / "variants" / name / "report" / "claims.json").read_text())
        assert own[4:] == [  # the paper's four claims, then where the other two are tested
            {"claim": title, "holds": False, "verdict": "tested across variants", "test": "",
             "numbers": {}, "detail": ("tested across the study's variants, in the report of "
                                       "the run folder two levels up "
                                       "(../../report/report.md)")}
            for title in (QUALITY_CLAIM, ALIGNMENT_CLAIM)]
        assert f"| {name} | 0.5 | {SEEDS} |" in text
        assert f"variants/{name}/report/success.png" in text
    claims = json.loads((run / "report" / "claims_variants.json").read_text())
    verdict = {c["claim"]: c for c in claims["cross_variant"]}
    assert verdict[QUALITY_CLAIM]["holds"]
    assert verdict[ALIGNMENT_CLAIM]["verdict"] == "not testable"
    assert "needs variants that differ only in their action alignment" in text
    assert set(claims["per_variant"]) == {"expert", "random-keys"}
    assert (run / "report" / "variants_table.csv").read_text().count("\n") == 1 + 2 * 3
    assert (run / "report" / "variants_success.png").stat().st_size > 0
    assert "![success per variant](variants_success.png)" in text
    # a one-grid report says the two claims need variants
    lone = tmp_path / "lone"
    (lone / "variants").mkdir(parents=True)
    import shutil

    shutil.copytree(run / "variants" / "expert" / "cells", lone / "cells")
    cfg = StudyConfig(ratios=(0.0, 0.5, 1.0), seeds=SEEDS)
    write_json(lone / "study.json", {"config": cfg.to_dict()})
    lone_claims = {c["claim"]: c for c in json.loads(
        (write_report(lone).parent / "claims.json").read_text())}
    for title, axis in ((QUALITY_CLAIM, "quality"), (ALIGNMENT_CLAIM, "alignment")):
        assert lone_claims[title] == {
            "claim": title, "holds": False, "verdict": "not testable", "test": "",
            "numbers": {}, "detail": (f"needs variants along the {axis} axis (e.g. `mixreplay "
                                      f"study --variants {axis}`); this run has one grid")}


# ------------------------------------------------------- the cross-variant records in full
# The record is what claims_variants.json and the report show a researcher: every number
# and the sentences stating them, recomputed here for known cases.


def _quality_variant(name, p1, quality, steps, seed, p1_seeds=SEEDS, **overrides):
    """A variant with demonstrator `name` whose p=1 curve is `p1` (p=0: P0), noisy, and
    demonstrations of `quality` % success in `steps` mean steps (None: no quality)."""
    v = _variant(name, _curves({0.0: P0, 1.0: p1}, seed=seed), None, demonstrator=name,
                 **overrides)
    v["quality"] = None if quality is None else {"success_rate": quality, "mean_steps": steps}
    d1 = v["data"]["by_p"][1.0]
    d1["seeds"], d1["success_rate"] = d1["seeds"][:p1_seeds], d1["success_rate"][:p1_seeds]
    return v


def _speedups(v):
    """Per seed with both ratios, by hand: first-half AUC at p=1 minus at p=0."""
    by_p = v["data"]["by_p"]
    return [_first_half_auc(by_p[1.0]["success_rate"][i])
            - _first_half_auc(by_p[0.0]["success_rate"][s])
            for i, s in enumerate(by_p[1.0]["seeds"])]


def test_quality_claim_record_in_full():
    """Four quality levels: path and human-like tie on success and are ranked by their
    mean steps; random-keys' demonstrations never succeed (no mean steps) and rank last;
    a variant whose demonstrations have no recorded quality is left out; path's p=1 cell
    of seed 4 is not finished, so its speed-up pairs the seeds 0-3 only."""
    vs = [_quality_variant("expert", _rise(0.8), 99.0, 10.0, 0),
          _quality_variant("human-like", _rise(2.0), 95.0, 15.0, 1),
          _quality_variant("path", _rise(3.0), 95.0, 12.0, 2, p1_seeds=4),
          _quality_variant("random-keys", _rise(4.0), 0.0, None, 3),
          _quality_variant("noisy", _rise(1.0), None, None, 4)]
    rec = claim_quality_speedup(vs)
    order = ["expert", "path", "human-like", "random-keys"]
    speed = {v["name"]: _speedups(v) for v in vs[:4]}
    assert len(speed["path"]) == 4
    means = {n: float(np.mean(x)) for n, x in speed.items()}
    assert means["expert"] > means["human-like"] > means["path"] > means["random-keys"]
    welch = ttest_ind(speed["expert"], speed["random-keys"], equal_var=False,
                      alternative="greater").pvalue
    # quality ranks by success, then fewer mean steps: path (12 steps) above human-like
    q = [4, 3, 2, 1]
    sp = spearmanr(q, [means[n] for n in order], alternative="greater")
    # path ranks above human-like but speeds p=1 up less: rho below 1, its p above 0
    assert 0 < sp.statistic < 1 and 0 < sp.pvalue < 0.5 and welch < ALPHA
    assert sp.pvalue != pytest.approx(spearmanr(q, [means[n] for n in order]).pvalue)
    assert rec.to_dict() == {
        "claim": QUALITY_CLAIM, "holds": True, "verdict": "holds",
        "test": ("speed-up per seed = first-half success AUC at p=1 minus at p=0 (same "
                 "seed); demonstration quality = success rate of the demonstrations' own "
                 "episodes, ties broken by fewer mean steps; one-sided Welch t-test best vs "
                 "worst demonstrations (p < 0.05), "
                 "and with 3+ levels the mean speed-ups must rise with quality (Spearman "
                 "rho > 0, quality as that rank)"),
        "numbers": {"variants": order,
                    "demo_success_rate": {"expert": 99.0, "path": 95.0, "human-like": 95.0,
                                          "random-keys": 0.0},
                    "speedup": {n: pytest.approx(x) for n, x in speed.items()},
                    "mean_speedup": pytest.approx(means), "best": "expert",
                    "worst": "random-keys", "p_value": pytest.approx(welch),
                    "spearman_rho": pytest.approx(sp.statistic),
                    "spearman_p_value": pytest.approx(sp.pvalue)},
        "detail": ("best to worst: " + ", ".join(
            f"{n} ({s:.1f}% success, speed-up {means[n]:.1f} pp)" for n, s in zip(
                order, [99.0, 95.0, 95.0, 0.0], strict=True))
            + f"; Welch p = {welch:.3f} (expert vs random-keys); Spearman rho = "
            f"{sp.statistic:.2f} (p = {sp.pvalue:.3f})")}
    assert list(rec.numbers["speedup"]) == order


def test_quality_claim_two_levels_record_and_a_tie_is_not_a_larger_speed_up():
    expert = _quality_variant("expert", _rise(0.8), 99.0, 10.0, 0)
    noisy = _quality_variant("noisy", _rise(3.0), 60.0, 14.0, 1)
    rec = claim_quality_speedup([noisy, expert])
    se, sn = _speedups(expert), _speedups(noisy)
    welch = ttest_ind(se, sn, equal_var=False, alternative="greater").pvalue
    n = rec.numbers
    assert (rec.holds, rec.verdict, n["variants"], n["best"], n["worst"]) == (
        True, "holds", ["expert", "noisy"], "expert", "noisy")
    assert n["p_value"] == pytest.approx(welch)
    # two levels: no rank correlation (shown as n/a)
    assert math.isnan(n["spearman_rho"]) and math.isnan(n["spearman_p_value"])
    assert rec.detail == (f"best to worst: expert (99.0% success, speed-up {np.mean(se):.1f} "
                          f"pp), noisy (60.0% success, speed-up {np.mean(sn):.1f} pp); Welch "
                          f"p = {welch:.3f} (expert vs noisy); Spearman rho = n/a (p = n/a)")
    # better demonstrations, exactly the same results: no larger speed-up
    twin = _quality_variant("path", _rise(0.8), 95.0, 12.0, 0)
    tie = claim_quality_speedup([expert, twin])
    assert tie.numbers["mean_speedup"]["expert"] == tie.numbers["mean_speedup"]["path"]
    assert (tie.holds, tie.verdict) == (False, "does not hold")


def test_quality_claim_ranks_equal_success_by_mean_steps_in_the_correlation_too():
    """Three demonstration sets, all at 100 % success, the faster ones speeding p=1 up
    more: the correlation ranks them as best and worst are chosen (success, then fewer
    mean steps), so it is 1 and the claim holds (it did not when the correlation ranked
    by success alone: rho was undefined)."""
    vs = [_quality_variant("expert", _rise(0.8), 100.0, 9.0, 0),
          _quality_variant("path", _rise(2.0), 100.0, 12.0, 1),
          _quality_variant("noisy", _rise(4.0), 100.0, 15.0, 2)]
    rec = claim_quality_speedup(vs)
    means = [float(np.mean(_speedups(v))) for v in vs]
    assert means[0] > means[1] > means[2]
    n = rec.numbers
    assert (n["variants"], n["best"], n["worst"]) == (["expert", "path", "noisy"], "expert",
                                                      "noisy")
    sp = spearmanr([3, 2, 1], means, alternative="greater")
    assert n["spearman_rho"] == pytest.approx(1.0) == pytest.approx(sp.statistic)
    assert n["spearman_p_value"] == pytest.approx(sp.pvalue)
    assert (rec.holds, rec.verdict) == (True, "holds")


def test_quality_claim_tied_quality_levels_share_their_rank():
    """expert beats the two tied sets (same success, same mean steps), one of which
    speeds p=1 up more than expert: best beats worst, but the mean speed-ups do not rise
    with quality (rho = 0 with the tied pair at their mean rank), so the claim does not
    hold; with two levels only best vs worst would count."""
    vs = [_quality_variant("expert", _rise(2.0), 99.0, 10.0, 0),
          _quality_variant("path", _rise(0.8), 90.0, 12.0, 1),
          _quality_variant("noisy", _rise(4.0), 90.0, 12.0, 2)]
    rec = claim_quality_speedup(vs)
    means = {v["name"]: float(np.mean(_speedups(v))) for v in vs}
    assert means["path"] > means["expert"] > means["noisy"]
    n = rec.numbers
    assert (n["best"], n["worst"]) == ("expert", "noisy")
    assert n["p_value"] < ALPHA
    sp = spearmanr([3, 1.5, 1.5], [means["expert"], means["path"], means["noisy"]])
    assert n["spearman_rho"] == pytest.approx(sp.statistic) == pytest.approx(0.0, abs=1e-12)
    assert (rec.holds, rec.verdict) == (False, "does not hold")
    two = claim_quality_speedup([vs[0], vs[2]])
    assert (two.holds, two.verdict) == (True, "holds")


def test_quality_claim_small_consistent_differences_still_rank():
    """Demonstrations a fraction of a point apart and speed-ups a fraction of a point
    apart, consistently over seeds: ranked, correlated, significant."""
    vs = [_variant(name, _curves({0.0: P0, 1.0: P0 + d}, noise=0.05, seed=i), None,
                   demonstrator=name)
          for i, (name, d) in enumerate((("expert", 0.9), ("path", 0.6), ("noisy", 0.3)))]
    for v, q in zip(vs, (100.0, 99.8, 99.6), strict=True):
        v["quality"] = {"success_rate": q, "mean_steps": 10.0}
    rec = claim_quality_speedup(vs)
    assert rec.numbers["mean_speedup"] == pytest.approx(
        {"expert": 0.9, "path": 0.6, "noisy": 0.3}, abs=0.05)
    assert rec.numbers["spearman_rho"] == pytest.approx(1.0)
    assert (rec.holds, rec.verdict) == (True, "holds")


def test_quality_claim_takes_the_largest_group_of_quality_variants():
    """Three demonstrators with the default learner and two with batch_size 256: two
    groups along the quality axis; the claim is tested on the larger one."""
    vs = _quality_set([0.8, 2.0, 4.0], [99.0, 95.0, 80.0])
    small = [_quality_variant(n, _rise(t), q, 10.0, 7 + i, batch_size=256)
             for i, (n, t, q) in enumerate((("path", 4.0, 95.0), ("noisy", 0.8, 80.0)))]
    for v in small:
        v["name"] += "-256"
    rec = claim_quality_speedup([*small, *vs])
    assert rec.numbers["variants"] == ["expert", "path", "human-like"]
    assert rec.holds


def test_quality_claim_not_testable_records():
    want = {"claim": QUALITY_CLAIM, "holds": False, "verdict": "not testable", "test": "",
            "numbers": {}}
    rec = claim_quality_speedup([])
    assert rec.to_dict() == {**want, "detail": (
        "needs 2 or more variants that differ only in their demonstrations (e.g. --variants "
        "quality), each with p=0 and p=1 (this run: none)")}
    # no p=0 in the sweep
    vs = [_variant(n, _curves({0.5: P0, 1.0: P0}), q, demonstrator=n)
          for n, q in (("expert", 99.0), ("path", 90.0))]
    assert claim_quality_speedup(vs).to_dict() == {**want, "detail": (
        "needs 2 or more variants that differ only in their demonstrations (e.g. --variants "
        "quality), each with p=0 and p=1 (this run: expert, path)")}


def _vol(row):
    """By hand: mean |change| over the checkpoints of the second half (indices 5-9)."""
    return float(np.mean([abs(row[i + 1] - row[i]) for i in range(5, 9)]))


def _alignment_variant(mode, dip, wobble=0.0, noise=1.0, seed=0, half_seeds=SEEDS):
    """p=0.5 `dip` points below p=0 and p=1 (and alternating +-wobble); the p=0.5 cells
    of the seeds from `half_seeds` on not finished."""
    half = _rise(3.0) - dip + wobble * (-1.0) ** np.arange(10)
    v = _variant(mode, _curves({0.0: _rise(3.0), 0.5: half, 1.0: _rise(3.0)}, noise=noise,
                               seed=seed), 95.0, alignment=mode)
    d = v["data"]["by_p"][0.5]
    d["seeds"], d["success_rate"] = d["seeds"][:half_seeds], d["success_rate"][:half_seeds]
    return v


def _dips(v, metric):
    """By hand, per seed with all three ratios."""
    by_p = v["data"]["by_p"]
    f = _auc if metric == "auc" else _vol
    out = []
    for i, s in enumerate(by_p[0.5]["seeds"]):
        pure = (f(by_p[0.0]["success_rate"][s]) + f(by_p[1.0]["success_rate"][s])) / 2
        half = f(by_p[0.5]["success_rate"][i])
        out.append(pure - half if metric == "auc" else half - pure)
    return out


def test_alignment_claim_record_in_full():
    """As recorded p=0.5 dips 15 points and wobbles; nearest-key removes both, canonical
    most of the dip (its p=0.5 cell of seed 4 not finished: 4 seeds)."""
    vs = [_alignment_variant("as-recorded", 15.0, wobble=4.0, seed=0),
          _alignment_variant("nearest-key", 0.0, seed=1),
          _alignment_variant("canonical", 3.0, seed=2, half_seeds=4)]
    rec = claim_alignment_dip(vs)
    names = ["as-recorded", "nearest-key", "canonical"]
    want = {}
    for metric in ("auc", "volatility"):
        dips = {v["name"]: _dips(v, metric) for v in vs}
        rec_dip = dips["as-recorded"]
        p_values = {"as-recorded > 0": ttest_1samp(rec_dip, 0.0, alternative="greater").pvalue}
        for n in names[1:]:
            p_values[f"as-recorded > {n}"] = ttest_ind(rec_dip, dips[n], equal_var=False,
                                                       alternative="greater").pvalue
        means = {n: float(np.mean(x)) for n, x in dips.items()}
        assert means["as-recorded"] > max(means["nearest-key"], means["canonical"])
        assert max(p_values.values()) < ALPHA
        want[metric] = {
            "dips": {n: pytest.approx(x) for n, x in dips.items()},
            "mean_dip": pytest.approx(means),
            "aligned_dip_p_values": {n: pytest.approx(ttest_1samp(
                dips[n], 0.0, alternative="greater").pvalue) for n in names[1:]},
            "p_values": pytest.approx(p_values), "p_value": pytest.approx(
                max(p_values.values())), "direction": True, "verdict": "holds"}
    assert len(want["auc"]["dips"]["canonical"].expected) == 4
    auc, vol = want["auc"], want["volatility"]
    assert rec.to_dict() == {
        "claim": ALIGNMENT_CLAIM, "holds": True, "verdict": "holds",
        "test": ("dip of p=0.5 per seed = mean success AUC of p=0 and p=1 minus that of "
                 "p=0.5; holds if the as-recorded dip is > 0 (one-sided one-sample t-test) "
                 "and larger than under every other alignment mode (one-sided Welch "
                 "t-tests), all at p < 0.05; the volatility excess of p=0.5 is tested the "
                 "same way and shown"),
        "numbers": {"variants": names, "alignment": {n: n for n in names},
                    "as_recorded": "as-recorded", "p_value": auc["p_value"],
                    "auc_dip": auc, "volatility_excess": vol},
        "detail": rec.detail}
    m_auc, m_vol = auc["mean_dip"].expected, vol["mean_dip"].expected
    assert rec.detail == (
        "mean dip of p=0.5 in success AUC: " + ", ".join(
            f"{n} ({n}) {m_auc[n]:.1f} pp" for n in names)
        + f"; largest p = {auc['p_value'].expected:.3f}. Volatility excess of p=0.5: "
        + ", ".join(f"{n} ({n}) {m_vol[n]:.1f} pp" for n in names)
        + f"; holds (largest p = {vol['p_value'].expected:.3f})")


def test_alignment_claim_boundaries():
    # no dip as recorded (p=0.5 exactly on the pure ratios' curve), even if aligned p=0.5
    # beats the pure ratios: there is no dip to explain
    flat = [_alignment_variant("as-recorded", 0.0, noise=0.0),
            _alignment_variant("canonical", -5.0, noise=0.0)]
    rec = claim_alignment_dip(flat)
    assert rec.numbers["auc_dip"]["mean_dip"] == pytest.approx(
        {"as-recorded": 0.0, "canonical": -5.0})
    assert rec.numbers["auc_dip"]["dips"]["as-recorded"] == [0.0] * SEEDS
    assert (rec.holds, rec.verdict) == (False, "does not hold")
    # an alignment that changes nothing (the same results): the dip is not smaller
    same = [_alignment_variant("as-recorded", 15.0, seed=0),
            _alignment_variant("nearest-key", 15.0, seed=0)]
    rec = claim_alignment_dip(same)
    assert rec.numbers["auc_dip"]["dips"]["as-recorded"] == rec.numbers["auc_dip"]["dips"][
        "nearest-key"]
    assert (rec.holds, rec.verdict) == (False, "does not hold")
    # a dip of half a point, consistent over seeds, gone when aligned: it holds
    small = [_alignment_variant("as-recorded", 0.5, noise=0.05, seed=0),
             _alignment_variant("canonical", 0.0, noise=0.05, seed=1)]
    rec = claim_alignment_dip(small)
    assert rec.numbers["auc_dip"]["mean_dip"]["as-recorded"] == pytest.approx(0.5, abs=0.05)
    assert (rec.holds, rec.verdict) == (True, "holds")
    # one aligned variant with a single finished p=0.5 cell: too few seeds to decide
    few = [_alignment_variant("as-recorded", 15.0, seed=0),
           _alignment_variant("canonical", 0.0, seed=1, half_seeds=1),
           _alignment_variant("nearest-key", 0.0, seed=2)]
    rec = claim_alignment_dip(few)
    auc = rec.numbers["auc_dip"]
    assert math.isnan(auc["p_values"]["as-recorded > canonical"]) and math.isnan(
        auc["p_value"]) and auc["p_values"]["as-recorded > nearest-key"] < ALPHA
    assert (rec.holds, rec.verdict) == (False, "direction agrees, not testable (too few "
                                               "seeds)")


def test_alignment_claim_not_testable_records():
    want = {"claim": ALIGNMENT_CLAIM, "holds": False, "verdict": "not testable", "test": "",
            "numbers": {}}
    why = ("needs variants that differ only in their action alignment, one of them "
           "as-recorded (e.g. --variants alignment), each with p=0, 0.5 and 1 (this run: ")
    assert claim_alignment_dip([]).to_dict() == {**want, "detail": why + "none)"}
    # no p=0 in the sweep
    vs = [_variant(m, _curves({0.5: P0, 1.0: P0}), 95.0, alignment=m)
          for m in ("as-recorded", "canonical")]
    assert claim_alignment_dip(vs).to_dict() == {
        **want, "detail": why + "as-recorded, canonical)"}


def test_one_sample_test_against_scipy():
    for x in ([1.0, 2.0], [1.0, 2.0, 1.5, np.nan], [-3.0, 0.5, -1.0, -2.0], [0.2, 0.1, 0.4]):
        x = np.asarray(x)
        for alternative in ("greater", "less"):
            want = ttest_1samp(x[np.isfinite(x)], 0.0, alternative=alternative).pvalue
            assert _one_sample(x, alternative) == pytest.approx(want, rel=1e-12)
    # fewer than 2 finite values: no test
    assert math.isnan(_one_sample(np.array([3.0, np.nan]), "greater"))
    assert math.isnan(_one_sample(np.array([]), "greater"))
    # the same value for every seed: decided by its sign, as scipy does for a nonzero
    # value (p = 0 or 1); zero shows no effect either way (p = 1; scipy gives NaN)
    for v, greater, less in ((2.0, 0.0, 1.0), (0.5, 0.0, 1.0), (-2.0, 1.0, 0.0),
                             (-0.5, 1.0, 0.0), (0.0, 1.0, 1.0)):
        x = np.full(3, v)
        assert (_one_sample(x, "greater"), _one_sample(x, "less")) == (greater, less)
