"""The two cross-variant claims (demonstration quality and the p=0.5 dip) on fixed
synthetic result sets whose verdict is known, checked against scipy and a hand
calculation; and the cross-variant report of a run folder."""

import json

import numpy as np
import pytest
from scipy.stats import ttest_1samp, ttest_ind

from mixreplay.fileio import write_json
from mixreplay.study.config import StudyConfig
from mixreplay.study.report import (
    ALIGNMENT_CLAIM,
    QUALITY_CLAIM,
    claim_alignment_dip,
    claim_quality_speedup,
    write_report,
)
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
        cross = {c["claim"]: c["verdict"] for c in own}
        assert cross[QUALITY_CLAIM] == cross[ALIGNMENT_CLAIM] == "tested across variants"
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
    assert lone_claims[QUALITY_CLAIM]["verdict"] == "not testable"
    assert "--variants quality" in lone_claims[QUALITY_CLAIM]["detail"]
