"""The report's baseline-vs-candidate comparison (checkerpose.eval.compare and its partial): deltas and
intervals against independent references (numpy's means, scipy's t and Welch intervals, scipy's bootstrap),
p-values and exact tests (scipy's ttest_rel and fisher_exact, hand-derived binomial and sign-test values),
the chance rate of false flags, Holm against the uncorrected rule, each detector's own items, degenerate
data, bad baseline files and hostile names.

Rows are synthetic (the true change is known); nothing is rendered but the partial.
"""

from __future__ import annotations

import math
import re
import time
from html.parser import HTMLParser

import numpy as np
import pytest
from jinja2 import Environment, PackageLoader, select_autoescape
from scipy import stats

from checkerpose.eval.compare import compare_results, comparison_section
from checkerpose.eval.report_files import ReportError
from checkerpose.eval.results import read_results, write_results

HOSTILE = '<script>alert("pwned")</script>'


def make_rows(
    rot: np.ndarray,
    *,
    items: list[str] | None = None,
    ok: np.ndarray | None = None,
    detector: str = "classic",
    estimator: str = "perspective",
    subset: str = "all",
    corner_rms: np.ndarray | None = None,
    run_id: str = "",
) -> list[dict]:
    """Result rows (as read_results types them) of one combination: δθ ``rot`` (deg), ‖Δt‖ = 10·δθ mm."""
    items = items or [f"{k:06d}" for k in range(len(rot))]
    ok = np.ones(len(rot), dtype=bool) if ok is None else ok
    rows = []
    for k, item in enumerate(items):
        good = bool(ok[k])
        rows.append(
            {
                "item": item,
                "detector": detector,
                "estimator": estimator,
                "subset": subset,
                "n_points": 56,
                "ok": good,
                "reason": "" if good else "made up",
                "rot_err_deg": float(rot[k]) if good else None,
                "trans_err_mm": float(10 * rot[k]) if good else None,
                "corner_rms_px": None if corner_rms is None else float(corner_rms[k]),
                "run_id": run_id,
            }
        )
    return rows


def change(comparison, metric: str, key=("classic", "perspective", "all")):
    (found,) = [c for c in comparison.changes if c.metric == metric and c.key == tuple(key)]
    return found


def numbers(comparison) -> list[float]:
    return [
        value
        for c in comparison.changes
        for value in (c.baseline, c.candidate, c.delta, c.low, c.high, c.p_value, c.relative)
        if value is not None
    ]


# ----------------------------------------------------------------------------------------------- paired


def test_a_known_shift_on_paired_items_is_significant_worse_with_the_t_interval():
    """+0.01° on 400 paired items, noise 0.02° per item: delta is numpy's mean difference (1e-12); the
    bootstrap's expanded percentile interval is within 10 % of its width of the t-interval of the paired
    differences (they differ by the bootstrap's Monte Carlo noise, ~1.5 % of the width at 2000 resamples (one
    standard deviation), and the data's skewness, ~0; at 60 seeds the largest gap was 4.4 %)."""
    rng = np.random.default_rng(11)
    base = rng.gamma(2.0, 0.05, 400)
    cand = base + 0.01 + rng.normal(0, 0.02, 400)
    comparison = compare_results(make_rows(base), make_rows(cand), seed=3)
    rot = change(comparison, "mean_rot_err_deg")
    assert rot.significant and rot.direction == "worse" and rot.paired == 400
    assert rot.delta == pytest.approx(np.mean(cand) - np.mean(base), abs=1e-12)
    assert rot.baseline == pytest.approx(np.mean(base), abs=1e-12)
    difference = cand - base
    t_low, t_high = stats.t.interval(0.95, 399, loc=difference.mean(), scale=stats.sem(difference))
    width = t_high - t_low
    assert abs(rot.low - t_low) < 0.1 * width and abs(rot.high - t_high) < 0.1 * width
    # and scipy's own paired bootstrap (another draw of the same distribution)
    reference = stats.bootstrap(
        (cand, base),
        lambda c, b, axis: np.mean(c, axis=axis) - np.mean(b, axis=axis),
        paired=True,
        method="percentile",
        n_resamples=4000,
        rng=np.random.default_rng(5),
    ).confidence_interval
    assert abs(rot.low - reference.low) < 0.1 * width and abs(rot.high - reference.high) < 0.1 * width
    assert comparison.sentences[0].startswith("2 significant change(s)")  # δθ and ‖Δt‖ (10·δθ here)
    assert comparison.sentences[1].startswith("Largest worse: classic × perspective × all: mean")


def test_identical_runs_give_exact_zero_deltas_and_no_change():
    rng = np.random.default_rng(1)
    rows = make_rows(rng.gamma(2.0, 0.05, 50), ok=rng.random(50) > 0.1, corner_rms=rng.uniform(0.05, 0.1, 50))
    comparison = compare_results(rows, [dict(r) for r in rows])
    assert {c.metric for c in comparison.changes} == {
        "mean_rot_err_deg",
        "mean_trans_err_mm",
        "failure_rate",
        "corner_rms_px",
    }
    assert all(c.delta == 0.0 and not c.significant and c.direction == "same" for c in comparison.changes)
    assert "identical" in comparison.sentences[0] and not comparison.notes


def test_the_candidate_file_as_its_own_baseline_is_no_change(tmp_path):
    rows = make_rows(np.random.default_rng(2).gamma(2.0, 0.05, 30))
    path = tmp_path / "results.csv"
    write_results(rows, path, corner_rows=[])
    section = comparison_section(path, read_results(path), "results.csv")
    assert section["n_significant"] == 0
    assert all(float(row["data"]["delta"]) == 0.0 for row in section["rows"])
    assert any("same run" in note for note in section["notes"])


def test_a_combination_in_one_run_only_is_listed_not_compared():
    rot = np.random.default_rng(3).gamma(2.0, 0.05, 20)
    base = make_rows(rot) + make_rows(rot, estimator="church")
    cand = make_rows(rot) + make_rows(rot, detector="sb")
    comparison = compare_results(base, cand)
    assert comparison.only_baseline == (("classic", "church", "all"),)
    assert comparison.only_candidate == (("sb", "perspective", "all"),)
    assert {c.key for c in comparison.changes} == {("classic", "perspective", "all")}
    assert any("only in the baseline" in s and "classic × church × all" in s for s in comparison.sentences)
    assert any("only in the candidate" in s and "sb × perspective × all" in s for s in comparison.sentences)


def test_items_in_one_run_only_are_left_out_of_the_paired_comparison_and_noted():
    rng = np.random.default_rng(4)
    rot = rng.gamma(2.0, 0.05, 60)
    names = [f"{k:06d}" for k in range(60)]
    base = make_rows(rot[:50], items=names[:50])
    cand = make_rows(rot[10:] + 0.001 * rng.normal(size=50), items=names[10:])
    rot_change = change(compare_results(base, cand), "mean_rot_err_deg")
    assert rot_change.paired == 40
    assert rot_change.baseline == pytest.approx(np.mean(rot[10:50]), abs=1e-12)
    assert any(
        "10 item(s) only in the baseline and 10 only in the candidate" in n for n in compare_results(base, cand).notes
    )


# ----------------------------------------------------------------------------------------------- unpaired


def test_disjoint_items_are_compared_unpaired_with_welchs_interval_and_a_note():
    """Different datasets: each run resampled on its own; the percentile interval is within 10 % of its width
    of Welch's t-interval (scipy) of the difference of the means."""
    rng = np.random.default_rng(6)
    base, cand = rng.normal(0.10, 0.02, 300), rng.normal(0.11, 0.03, 200)
    comparison = compare_results(
        make_rows(base, items=[f"a{k}" for k in range(300)]), make_rows(cand, items=[f"b{k}" for k in range(200)])
    )
    rot = change(comparison, "mean_rot_err_deg")
    assert rot.paired == 0 and (rot.n_baseline, rot.n_candidate) == (300, 200)
    assert rot.delta == pytest.approx(cand.mean() - base.mean(), abs=1e-12)
    welch = stats.ttest_ind(cand, base, equal_var=False).confidence_interval(0.95)
    width = welch.high - welch.low
    assert abs(rot.low - welch.low) < 0.1 * width and abs(rot.high - welch.high) < 0.1 * width
    assert rot.significant and rot.direction == "worse"
    assert any("no item in common" in note and "unpaired" in note for note in comparison.notes)


def test_items_of_the_same_name_with_other_true_poses_are_not_paired():
    """Two datasets generated with the same count name their items alike: the true pose tells them apart."""
    rng = np.random.default_rng(14)
    base = make_rows(rng.gamma(2.0, 0.05, 40))
    cand = make_rows(rng.gamma(2.0, 0.05, 40))
    for k, (b, c) in enumerate(zip(base, cand)):
        b.update(true_rvec_x=0.1, true_rvec_y=0.2, true_rvec_z=0.3, true_tx_mm=0.0, true_ty_mm=0.0, true_tz_mm=700.0)
        c.update(
            true_rvec_x=0.1, true_rvec_y=0.2, true_rvec_z=0.3, true_tx_mm=5.0 + k, true_ty_mm=0.0, true_tz_mm=700.0
        )
    comparison = compare_results(base, cand)
    assert change(comparison, "mean_rot_err_deg").paired == 0
    assert any("40 item name(s) in both runs have different true poses" in note for note in comparison.notes)
    same_truth = [dict(c, true_tx_mm=0.0) for c in cand]  # the same truths: paired again
    assert change(compare_results(base, same_truth), "mean_rot_err_deg").paired == 40


def test_errors_with_failures_compare_over_the_items_ok_in_both_with_the_t_interval():
    """300 items, ~10 % failed in each run independently: δθ is compared over the items ok in both, its
    interval within 10 % of its width of the t-interval of their paired differences (the bootstrap resamples
    all common items, so the number ok in both varies: a ratio of means, as precise as the t's to O(1/n))."""
    rng = np.random.default_rng(15)
    rot = rng.gamma(2.0, 0.05, 300)
    shifted = rot + 0.004 + rng.normal(0, 0.02, 300)
    ok_base, ok_cand = rng.random(300) > 0.1, rng.random(300) > 0.1
    rot_change = change(compare_results(make_rows(rot, ok=ok_base), make_rows(shifted, ok=ok_cand)), "mean_rot_err_deg")
    both = ok_base & ok_cand
    difference = shifted[both] - rot[both]
    assert rot_change.paired == both.sum()
    assert rot_change.delta == pytest.approx(shifted[both].mean() - rot[both].mean(), abs=1e-12)
    t_low, t_high = stats.t.interval(0.95, both.sum() - 1, loc=difference.mean(), scale=stats.sem(difference))
    width = t_high - t_low
    assert abs(rot_change.low - t_low) < 0.1 * width and abs(rot_change.high - t_high) < 0.1 * width


# ----------------------------------------------------------------------------------------------- chance


def no_change_runs(combinations: int, items: int, seed: int) -> tuple[list[dict], list[dict]]:
    """Two runs of ``combinations`` × ``items`` paired items, the candidate the baseline plus N(0, 0.02°)."""
    rng = np.random.default_rng(seed)
    base, cand = [], []
    for k in range(combinations):
        rot = rng.gamma(2.0, 0.05, items)
        base += make_rows(rot, estimator=f"e{k:03d}")
        cand += make_rows(rot + rng.normal(0, 0.02, items), estimator=f"e{k:03d}")
    return base, cand


def flagged_in_band(comparison, trials: int = 400) -> bool:
    """Whether the δθ comparisons flagged lie in the 99.9 % binomial band of ``trials`` at 5 % (scipy)."""
    flagged = sum(c.significant for c in comparison.changes if c.metric == "mean_rot_err_deg")
    low, high = stats.binom.interval(0.999, trials, 0.05)
    return low <= flagged <= high


def test_with_no_true_change_about_five_percent_are_flagged_and_holm_flags_almost_none():
    """400 combinations of 100 paired items and no true change: the number flagged is inside the binomial
    band; Holm's correction keeps the family-wise rate at 5 %, so at most a couple."""
    base, cand = no_change_runs(400, 100, seed=7)
    comparison = compare_results(base, cand, seed=1)
    assert flagged_in_band(comparison)
    assert "≈ 40.0" in comparison.sentences[0]  # 5 % of the 800 comparisons with an interval (δθ and ‖Δt‖)
    holm = compare_results(base, cand, seed=1, correction="holm")
    assert sum(c.significant for c in holm.changes) <= 2


def test_with_few_items_no_true_change_is_still_flagged_about_five_percent():
    """400 combinations of 8 paired items: the expanded interval flags about 5 % (inside the band); the plain
    percentile interval flags ~11 % (42 to 45 of 400 at three seeds), above it."""
    assert flagged_in_band(compare_results(*no_change_runs(400, 8, seed=17), seed=2))


def test_holm_still_flags_a_real_change():
    rng = np.random.default_rng(8)
    base = rng.gamma(2.0, 0.05, 400)
    comparison = compare_results(make_rows(base), make_rows(base + 0.01 + rng.normal(0, 0.02, 400)), correction="holm")
    assert change(comparison, "mean_rot_err_deg").significant


# ----------------------------------------------------------------------------------------------- failures


def test_a_failure_rate_increase_is_detected_with_missing_rows_counted_as_failures():
    """Baseline: 10 of 500 items fail; candidate: 60 fail, 20 of them with no row for the combination at all
    (the detection gave nothing: only a detection row). The delta is (60 − 10)/500 exactly; errors are
    compared over the items ok in both runs only."""
    rng = np.random.default_rng(9)
    rot = rng.gamma(2.0, 0.05, 500)
    ok_base = np.ones(500, dtype=bool)
    ok_base[:10] = False
    ok_cand = np.ones(500, dtype=bool)
    ok_cand[5:65] = False
    base = make_rows(rot, ok=ok_base)
    cand_rows = make_rows(rot, ok=ok_cand)
    cand = [r for r in cand_rows if not (not r["ok"] and int(r["item"]) >= 45)]  # 45..64: no row
    cand += [dict(r, estimator="", subset="") for r in cand_rows if not r["ok"] and int(r["item"]) >= 45]
    comparison = compare_results(base, cand)
    failure = change(comparison, "failure_rate")
    assert failure.baseline == 10 / 500 and failure.candidate == 60 / 500
    assert failure.delta == pytest.approx(50 / 500, abs=1e-15)
    assert failure.significant and failure.direction == "worse" and failure.low > 0
    assert change(comparison, "mean_rot_err_deg").paired == 500 - 65
    assert failure.paired == 500


def failing(n: int, failed_base: list[int], failed_cand: list[int], **names) -> tuple[list[dict], list[dict]]:
    """Two runs of ``n`` paired items (δθ 0.1° where ok), the listed items failed in each."""
    ok_base, ok_cand = np.ones(n, dtype=bool), np.ones(n, dtype=bool)
    ok_base[failed_base], ok_cand[failed_cand] = False, False
    rot = np.full(n, 0.1)
    return make_rows(rot, ok=ok_base, **names), make_rows(rot, ok=ok_cand, **names)


@pytest.mark.parametrize(
    "n, failed_in_candidate, p_value",
    [(2, [0, 1], 0.5), (3, [1, 2], 0.5), (5, [0, 1, 2, 3, 4], 0.0625), (6, [0, 1, 2, 3, 4, 5], 0.03125)],
)
def test_a_paired_failure_rate_is_decided_by_mcnemars_exact_test(n, failed_in_candidate, p_value):
    """Items failing in the candidate only, none in the baseline only: McNemar's exact p is the binomial test's
    2 · 0.5^k for k discordant items all one way (hand-derived): significant from 6 items at 95 %, not at 2
    (the reviewer's case: 3 items ok in the baseline, 2 of them failed in the candidate, is p = 0.5), with or
    without Holm's correction."""
    base, cand = failing(n, [], failed_in_candidate)
    for correction in ("none", "holm"):
        failure = change(compare_results(base, cand, correction=correction), "failure_rate")
        assert failure.p_value == pytest.approx(p_value, abs=1e-12)
        assert failure.significant == (p_value <= 0.05)
        assert failure.direction == ("worse" if p_value <= 0.05 else "same")
        assert failure.delta == pytest.approx(len(failed_in_candidate) / n, abs=1e-12)


def test_mcnemars_test_counts_only_the_items_failing_in_one_run(tmp_path):
    """30 items: 8 fail in the candidate only, 1 in the baseline only, 2 in both: p = 2 · (C(9,8) + C(9,9)) / 2⁹
    = 20/512 (hand-derived), significant although its bootstrap interval is read as usual; the table's row
    shows the p-value and names the test."""
    base, cand = failing(30, [0, 1, 2], [1, 2, *range(10, 18)])
    failure = change(compare_results(base, cand), "failure_rate")
    assert failure.p_value == pytest.approx(20 / 512, abs=1e-12) and failure.test == "mcnemar"
    assert failure.significant and failure.direction == "worse"
    assert failure.low is not None and failure.delta == pytest.approx(7 / 30, abs=1e-12)
    write_results(base, tmp_path / "baseline.csv")
    rows = _Rows()
    rows.feed(render(comparison_section(tmp_path / "baseline.csv", cand, "candidate.csv")))
    attributes, cells = next(row for row in rows.rows if row[0]["data-metric"] == "failure_rate")
    assert float(attributes["data-p"]) == pytest.approx(20 / 512, abs=1e-12) and cells[9] == "0.039"
    assert attributes["class"] == "worse" and cells[0] == "▲"


def test_an_unpaired_failure_rate_is_decided_by_fishers_exact_test():
    """Disjoint items: 2 of 20 failed in the baseline, 9 of 20 in the candidate: p is scipy's fisher_exact of
    the 2 × 2 table (≈ 0.03), and its hypergeometric sum by hand agrees."""
    base = make_rows(np.full(20, 0.1), items=[f"a{k}" for k in range(20)], ok=np.arange(20) >= 2)
    cand = make_rows(np.full(20, 0.1), items=[f"b{k}" for k in range(20)], ok=np.arange(20) >= 9)
    failure = change(compare_results(base, cand), "failure_rate")
    reference = stats.fisher_exact([[9, 11], [2, 18]]).pvalue
    tables = [math.comb(20, k) * math.comb(20, 11 - k) / math.comb(40, 11) for k in range(12)]
    by_hand = sum(t for t in tables if t <= tables[9] * (1 + 1e-9))
    assert failure.p_value == pytest.approx(reference, rel=1e-12) == pytest.approx(by_hand, rel=1e-9)
    assert failure.paired == 0 and failure.significant == (reference <= 0.05) and reference < 0.05


@pytest.mark.parametrize("n, significant", [(2, False), (5, False), (6, True)])
def test_the_same_tiny_shift_on_every_item_needs_six_items_of_one_sign(n, significant):
    """+1e-6° on every item, no spread: no interval; the sign test's p = 2 · 0.5ⁿ (0.5 at 2 items, 0.0625 at
    5, 0.031 at 6) decides, and the note says so."""
    rot = np.random.default_rng(18).gamma(2.0, 0.05, n)
    rot_change = change(compare_results(make_rows(rot), make_rows(rot + 1e-6)), "mean_rot_err_deg")
    assert rot_change.low is None and rot_change.high is None
    assert rot_change.p_value == pytest.approx(2 * 0.5**n, abs=1e-15)
    assert rot_change.significant == significant and rot_change.direction == ("worse" if significant else "same")
    assert f"sign test of {n} items" in rot_change.note
    assert ("not significant" in rot_change.note) == (not significant)


def test_unpaired_values_without_spread_are_decided_by_their_complete_separation():
    """Every baseline value 0.1°, every candidate value 0.2°, disjoint items: p = 2 / C(n_b + n_c, n_b),
    the exact Mann–Whitney p of a complete separation (hand-derived): 2/70 at 4 + 4, 2/20 at 3 + 3."""
    for n, p_value in ((4, 2 / 70), (3, 2 / 20)):
        base = make_rows(np.full(n, 0.1), items=[f"a{k}" for k in range(n)])
        cand = make_rows(np.full(n, 0.2), items=[f"b{k}" for k in range(n)])
        rot_change = change(compare_results(base, cand), "mean_rot_err_deg")
        assert rot_change.p_value == pytest.approx(p_value, abs=1e-15) and rot_change.low is None
        assert rot_change.significant == (p_value <= 0.05)


def test_with_three_items_no_true_change_is_flagged_about_five_percent():
    """400 combinations of 3 paired items, normal noise: the interval's t form flags about 5 % (inside the
    binomial band); the percentiles would flag every comparison whose three differences share a sign, 25 %."""
    assert flagged_in_band(compare_results(*no_change_runs(400, 3, seed=19), seed=3))


def test_holm_never_flags_more_than_the_uncorrected_rule():
    """On constructed comparisons of 2 to 12 items, with failures, shifts and comparisons without spread
    (among them the reviewer's case): every change Holm flags is flagged without the correction, and the
    uncorrected p-value of an error is at most 1 − confidence exactly where its interval excludes 0."""
    base, cand = failing(3, [], [1, 2])  # the reviewer's case
    assert not change(compare_results(base, cand, correction="holm"), "failure_rate").significant
    holm_flags = 0
    for seed in range(40):
        rng = np.random.default_rng(100 + seed)
        base, cand = [], []
        for k in range(3):
            n = int(rng.integers(2, 13))
            rot = rng.gamma(2.0, 0.05, n)
            shift = rng.choice([0.0, 0.01, 0.05])
            noise = rng.choice([0.0, 0.005, 0.02])
            ok_base, ok_cand = rng.random(n) > 0.1, rng.random(n) > rng.choice([0.1, 0.6])
            base += make_rows(rot, ok=ok_base, estimator=f"e{k}")
            cand += make_rows(rot + shift + rng.normal(0, noise, n), ok=ok_cand, estimator=f"e{k}")
        plain = compare_results(base, cand, seed=seed)
        holm = compare_results(base, cand, seed=seed, correction="holm")
        flagged = {(c.key, c.metric) for c in plain.changes if c.significant}
        assert {(c.key, c.metric) for c in holm.changes if c.significant} <= flagged
        holm_flags += sum(c.significant for c in holm.changes)
        for c in plain.changes:
            if c.low is not None and c.metric != "failure_rate":
                assert (c.p_value <= 0.05) == (not c.low <= 0 <= c.high), c
    assert holm_flags > 0  # the subset is not empty: the check can fail


def test_an_errors_p_value_is_the_paired_t_tests_at_many_items():
    """400 paired items, mean difference set to give a t-test p ≈ 0.1: the bootstrap's p (the fraction of
    resamples beyond 0, by the interval rule) is scipy's ttest_rel p within 4 of its Monte Carlo standard
    errors (relative √((1 − q)/(q · R)) for a tail q ≈ p/2 of R = 2000 resamples)."""
    for seed in range(3):
        rng = np.random.default_rng(200 + seed)
        base = rng.gamma(2.0, 0.05, 400)
        difference = rng.normal(0, 0.02, 400)
        difference += 1.645 * difference.std(ddof=1) / 20 - difference.mean()
        rot_change = change(
            compare_results(make_rows(base), make_rows(base + difference), seed=seed), "mean_rot_err_deg"
        )
        reference = stats.ttest_rel(base + difference, base).pvalue
        q = reference / 2
        assert abs(rot_change.p_value / reference - 1) < 4 * math.sqrt((1 - q) / (q * 2000))


# ----------------------------------------------------------------------------------------------- degenerate


@pytest.mark.parametrize(
    "base, cand, why",
    [
        (make_rows(np.array([0.1])), make_rows(np.array([0.2])), "a single item"),
        (make_rows(np.full(5, 0.1)), make_rows(np.full(5, 0.1), ok=np.zeros(5, dtype=bool)), "no item with a value"),
        (make_rows(np.full(5, 0.1)), make_rows(np.full(5, 0.1)), None),
        (make_rows(np.array([0.1, 0.2, 0.3])), make_rows(np.array([0.2, 0.3, 0.4])), "same difference"),
    ],
)
def test_degenerate_data_gives_no_interval_a_note_and_no_nan(base, cand, why):
    comparison = compare_results(base, cand)
    rot = change(comparison, "mean_rot_err_deg")
    assert rot.low is None and rot.high is None
    assert all(math.isfinite(v) for v in numbers(comparison))
    if why:
        assert any(why in note for note in comparison.notes)
    if why == "no item with a value":  # nothing compared: the baseline's own mean is still shown
        assert rot.baseline == pytest.approx(0.1) and rot.candidate is None and rot.delta is None
    if why == "same difference":  # +0.1° on each of 3 items: the sign test's 2 · 0.5³, no evidence at 95 %
        assert not rot.significant and rot.direction == "same" and rot.delta == pytest.approx(0.1, abs=1e-12)
        assert rot.p_value == 0.25


def test_empty_runs_are_no_error():
    comparison = compare_results([], [])
    assert comparison.changes == () and comparison.sentences


def test_a_detectors_failure_rate_counts_only_the_items_it_saw():
    """Detector d ran on 10 items and never failed; detector e also ran on 3 more items. d's failure rate is
    0 % in both runs over its 10 items (not 3/13), and its δθ interval is the one of d compared alone."""
    rng = np.random.default_rng(20)
    rot = rng.gamma(2.0, 0.05, 13)
    names = [f"{k:06d}" for k in range(13)]
    base_d, cand_d = make_rows(rot[:10], detector="d"), make_rows(rot[:10] + rng.normal(0, 0.01, 10), detector="d")
    base_e, cand_e = make_rows(rot, items=names, detector="e"), make_rows(rot + 0.01, items=names, detector="e")
    comparison = compare_results(base_d + base_e, cand_d + cand_e, seed=6)
    failure = change(comparison, "failure_rate", ("d", "perspective", "all"))
    assert (failure.baseline, failure.candidate, failure.paired) == (0.0, 0.0, 10)
    alone = change(compare_results(base_d, cand_d, seed=6), "mean_rot_err_deg", ("d", "perspective", "all"))
    beside = change(comparison, "mean_rot_err_deg", ("d", "perspective", "all"))
    assert (beside.low, beside.high, beside.paired) == (alone.low, alone.high, 10)


def test_an_item_a_detector_saw_in_one_run_only_is_not_compared_for_it_and_noted():
    rot = np.random.default_rng(21).gamma(2.0, 0.05, 12)
    names = [f"{k:06d}" for k in range(12)]
    base = make_rows(rot, items=names) + make_rows(rot, items=names, detector="e")
    cand = make_rows(rot[:10], items=names[:10]) + make_rows(rot, items=names, detector="e")
    comparison = compare_results(base, cand)
    assert change(comparison, "failure_rate").paired == 10 and change(comparison, "failure_rate").candidate == 0.0
    assert any(
        "2 item(s) in both runs have rows of the detector classic in one run only" in n for n in comparison.notes
    )


# ----------------------------------------------------------------------------------------------- the files


def test_a_malformed_baseline_is_a_report_error_naming_the_file(tmp_path):
    missing_columns = tmp_path / "baseline.csv"
    missing_columns.write_text("item,detector\nx,classic\n")
    with pytest.raises(ReportError, match=re.escape(str(missing_columns)) + ".*missing column"):
        comparison_section(missing_columns, [], "candidate.csv")
    bad_cell = tmp_path / "bad_cell.csv"
    write_results(make_rows(np.array([0.1, 0.2])), bad_cell)
    bad_cell.write_text(bad_cell.read_text().replace(",true,", ",maybe,", 1))
    with pytest.raises(ReportError, match=re.escape(str(bad_cell)) + ", line 2, column 'ok'"):
        comparison_section(bad_cell, [], "candidate.csv")
    with pytest.raises(ReportError, match=re.escape(str(tmp_path / "nothere.csv"))):
        comparison_section(tmp_path / "nothere.csv", [], "candidate.csv")


class _Rows(HTMLParser):
    """The comparison table's body rows: their attributes and cell texts."""

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[tuple[dict, list[str]]] = []
        self._inside = False
        self._cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        attributes = dict(attrs)
        if tag == "table":
            self._inside = attributes.get("id") == "comparison-table"
        elif tag == "tr" and self._inside and "data-metric" in attributes:
            self.rows.append((attributes, []))
        elif tag == "td" and self._inside and self.rows:
            self._cell = []

    def handle_endtag(self, tag):
        if tag == "td" and self._cell is not None:
            self.rows[-1][1].append("".join(self._cell))
            self._cell = None
        elif tag == "table":
            self._inside = False

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def render(section: dict) -> str:
    environment = Environment(
        loader=PackageLoader("checkerpose.eval", "templates"),
        autoescape=select_autoescape(["html", "j2"], default=True),
    )
    return environment.get_template("_comparison.html.j2").render(comparison=section)


def test_the_partial_escapes_hostile_names_and_marks_rows_by_class_symbol_and_data(tmp_path):
    rng = np.random.default_rng(10)
    rot = rng.gamma(2.0, 0.05, 200)
    hostile = {"detector": HOSTILE, "estimator": "per$spec$tive", "subset": "a&b"}
    base_rows = make_rows(rot, **hostile)
    base_path = tmp_path / f"base{HOSTILE[:7]}.csv".replace("/", "")
    write_results(base_rows, base_path)
    cand = make_rows(rot + 0.01 + rng.normal(0, 0.01, 200), **hostile)
    html = render(comparison_section(base_path, cand, HOSTILE))
    assert HOSTILE not in html and "&lt;script&gt;" in html
    assert 'id="comparison"' in html and html.count("<svg") == 1
    rows = _Rows()
    rows.feed(html)
    by_metric = {attributes["data-metric"]: (attributes, cells) for attributes, cells in rows.rows}
    attributes, cells = by_metric["mean_rot_err_deg"]
    assert attributes["class"] == "worse" and cells[0] == "▲" and cells[1] == HOSTILE
    assert float(attributes["data-delta"]) == pytest.approx(np.mean(cand_rot(cand)) - np.mean(rot), abs=1e-12)
    assert float(attributes["data-low"]) > 0 and attributes["data-significant"] == "true"
    assert "failure_rate" not in by_metric and "No failure in either run for 1 combination" in html
    assert "nan" not in html.lower().replace("nano", "")


def cand_rot(rows: list[dict]) -> np.ndarray:
    return np.array([r["rot_err_deg"] for r in rows])


def test_a_better_candidate_is_marked_better_in_the_table(tmp_path):
    rng = np.random.default_rng(12)
    rot = rng.gamma(2.0, 0.05, 200) + 0.05
    path = tmp_path / "baseline.csv"
    write_results(make_rows(rot), path)
    section = comparison_section(path, make_rows(rot - 0.02 + rng.normal(0, 0.005, 200)), "candidate.csv")
    row = next(r for r in section["rows"] if r["data"]["metric"] == "mean_rot_err_deg")
    assert row["css"] == "better" and row["symbol"] == "▼" and section["rows"][0] is row
    assert "better" in section["figure"] or "<svg" in section["figure"]


# ----------------------------------------------------------------------------------------------- speed


def test_two_100000_row_runs_compare_in_seconds():
    """20 combinations × 5000 items per run (measured: 0.7 s, 1.8 s on a loaded machine); the bound catches
    a per-comparison resampling loop (scipy's bootstrap per comparison took 14 s), not a slow machine."""
    rng = np.random.default_rng(13)
    base, cand = [], []
    for k in range(20):
        rot = rng.gamma(2.0, 0.05, 5000)
        ok = rng.random(5000) > 0.01
        base += make_rows(rot, ok=ok, estimator=f"e{k}")
        cand += make_rows(rot + rng.normal(0, 0.01, 5000), ok=ok, estimator=f"e{k}")
    assert len(base) == len(cand) == 100_000
    start = time.perf_counter()
    comparison = compare_results(base, cand)
    assert time.perf_counter() - start < 10
    assert len(comparison.changes) == 60


def test_the_same_seed_gives_the_same_intervals_whatever_else_is_compared():
    """Beside another estimator of the same detector, and beside another detector run on 30 more items (in
    both runs): the interval is the one of the combination compared alone."""
    rng = np.random.default_rng(16)
    rot = rng.gamma(2.0, 0.05, 100)
    base, cand = make_rows(rot), make_rows(rot + rng.normal(0, 0.01, 100))
    alone = change(compare_results(base, cand, seed=4), "mean_rot_err_deg")
    others = make_rows(rot, estimator="church"), make_rows(rot * 1.1, estimator="church")
    beside = change(compare_results(base + others[0], cand + others[1], seed=4), "mean_rot_err_deg")
    assert (alone.low, alone.high) == (beside.low, beside.high)
    wider = rng.gamma(2.0, 0.05, 130)
    more_items = [f"{k:06d}" for k in range(130)]
    detector = (
        make_rows(wider, items=more_items, detector="sb"),
        make_rows(wider * 1.2, items=more_items, detector="sb"),
    )
    beside = compare_results(base + detector[0], cand + detector[1], seed=4)
    assert (change(beside, "mean_rot_err_deg").low, change(beside, "mean_rot_err_deg").high) == (alone.low, alone.high)
    assert change(beside, "mean_rot_err_deg", ("sb", "perspective", "all")).paired == 130
    reseeded = change(compare_results(base, cand, seed=5), "mean_rot_err_deg")
    assert reseeded.low != alone.low and reseeded.delta == alone.delta


@pytest.mark.parametrize(
    "options, named",
    [({"resamples": 10}, "resamples"), ({"confidence": 1.5}, "confidence"), ({"correction": "bonf"}, "correction")],
)
def test_options_out_of_range_are_refused_by_name(options, named):
    with pytest.raises(ValueError, match=named):
        compare_results([], [], **options)


def test_a_baseline_with_only_the_header_is_a_report_error_naming_the_file(tmp_path):
    """As the same file as the candidate would be: nothing to compare is not a comparison that found nothing."""
    header_only = tmp_path / "header_only.csv"
    write_results([], header_only)
    assert header_only.read_text().count("\n") == 1  # the header line only
    with pytest.raises(ReportError) as raised:
        comparison_section(header_only, make_rows(np.array([0.1, 0.2, 0.3])), "candidate.csv")
    assert str(raised.value) == f"{header_only}: expected result rows, found only the header"


def test_with_nothing_tested_the_meaning_says_nothing_about_chance(tmp_path):
    """Identical runs have no test: no "about 5 % of them (≈ 0.0) would be flagged by chance"."""
    rows = make_rows(np.random.default_rng(3).gamma(2.0, 0.05, 10))
    path = tmp_path / "results.csv"
    write_results(rows, path, corner_rows=[])
    for correction in ("none", "holm"):
        section = comparison_section(path, read_results(path), "results.csv", correction=correction)
        assert section["comparison"].tested == 0
        text = " ".join([section["meaning"], *section["sentences"]])
        assert "by chance" not in text and "≈ 0.0" not in text and "Holm's step-down over" not in text
        assert "none can be flagged" in section["meaning"]
    tested = comparison_section(path, make_rows(np.array(cand_rot(rows)) + np.linspace(0, 0.01, 10)), "c.csv")
    assert tested["comparison"].tested > 0 and "flagged by chance" in tested["meaning"]


def test_a_right_to_left_override_in_a_name_is_isolated_in_the_sentences():
    """A detector "a\u202eb" would reverse the rest of the sentence; it is wrapped in U+2068 … U+2069, and an
    ordinary name is not touched."""
    rng = np.random.default_rng(4)
    rot = rng.gamma(2.0, 0.05, 40)
    for detector, shown in (("a\u202eb", "\u2068a\u202eb\u2069"), ("classic", "classic")):
        comparison = compare_results(make_rows(rot, detector=detector), make_rows(rot + 0.1, detector=detector))
        (worse,) = [s for s in comparison.sentences if s.startswith("Largest worse: ")]
        assert worse.startswith(f"Largest worse: {shown} × perspective × all: ")
        assert "\u2068" not in worse.replace(shown, "") and "\u202e" not in worse.replace(shown, "")


# ----------------------------------------------------------------------------------------------- rounding


def test_one_item_changed_by_rounding_is_identical_up_to_rounding_not_a_regression():
    """8 paired items, one changed by +4e-15° (≈ 36 ulps of 0.52°), the rest bit-identical: no change, no
    test, and the note says the runs are identical up to rounding (the sign test of 8 items of one sign
    would have claimed p = 0.0078)."""
    base = np.array([0.11, 0.27, 0.35, 0.52, 0.18, 0.09, 0.44, 0.31])
    cand = base.copy()
    cand[3] += 4e-15
    for correction in ("none", "holm"):
        comparison = compare_results(make_rows(base), make_rows(cand), correction=correction)
        rot = change(comparison, "mean_rot_err_deg")
        assert 0 < rot.delta < 1e-15 and not rot.significant and rot.direction == "same"
        assert rot.p_value is None and rot.test == "" and rot.note.startswith("identical up to rounding")
        assert "sign test" not in rot.note
        assert comparison.sentences[0].startswith("No change in") and "up to rounding" in comparison.sentences[0]


def test_differences_of_mixed_sign_below_rounding_are_no_change():
    """The reviewer's ±1e-13° on items of 0.5–2° (6 higher, 2 lower): all within 1e-12 of the values'
    magnitude, so identical up to rounding, not '8 items of one sign' (neither without nor with Holm)."""
    base = np.random.default_rng(1).uniform(0.5, 2, 8)
    cand = base + np.array([1, 1, 1, -1, 1, 1, -1, 1.0]) * 1e-13 * np.arange(1, 9)
    for correction in ("none", "holm"):
        rot = change(compare_results(make_rows(base), make_rows(cand), correction=correction), "mean_rot_err_deg")
        assert not rot.significant and rot.p_value is None and rot.note.startswith("identical up to rounding")


def test_unpaired_constant_runs_apart_by_rounding_are_no_change():
    """Every baseline value 0.1°, every candidate value 0.1° + 1e-15° (about 7 ulps), disjoint items: no
    separation test (it would claim 2 / C(8, 4) = 0.029), identical up to rounding."""
    base = make_rows(np.full(4, 0.1), items=[f"a{k}" for k in range(4)])
    cand = make_rows(np.full(4, 0.1 + 1e-15), items=[f"b{k}" for k in range(4)])
    rot = change(compare_results(base, cand), "mean_rot_err_deg")
    assert rot.delta != 0 and rot.p_value is None and not rot.significant
    assert rot.note.startswith("identical up to rounding")


class _Stand:
    """A paired comparison's values as :func:`checkerpose.eval.compare._no_spread_p` reads them."""

    paired = True
    metric = "mean_rot_err_deg"

    def __init__(self, baseline: np.ndarray, candidate: np.ndarray):
        self.values = {"baseline": baseline, "candidate": candidate}

    def compared(self, side: str) -> np.ndarray:
        return self.values[side]


def test_the_sign_test_counts_mixed_signs_as_scipys_binomial_test():
    """6 differences above rounding higher and 2 lower: p is scipy's binomtest(6, 8) = 2 · 37/256 = 0.289
    (hand-derived: 2 · (C(8,0) + C(8,1) + C(8,2)) / 2⁸), not significant; the note counts both signs. Ties
    (differences within rounding) are left out: 6 higher, 2 lower, 3 tied is the same test."""
    from checkerpose.eval.compare import _exact_words, _no_spread_p

    base = np.linspace(0.5, 1.0, 11)
    difference = np.array([0.1, 0.2, 0.1, -0.1, 0.3, 0.1, -0.2, 0.1, 0.0, 1e-14, -1e-14])
    stand = _Stand(base[:8], base[:8] + difference[:8])
    reference = stats.binomtest(6, 8, 0.5).pvalue
    assert reference == pytest.approx(2 * 37 / 256, abs=1e-15)
    assert _no_spread_p(stand) == pytest.approx(reference, abs=1e-15)
    words = _exact_words(stand, _no_spread_p(stand), 0.05)
    assert "6 items higher and 2 lower" in words and "not significant" in words and "0.29" in words
    tied = _Stand(base, base + difference)
    assert _no_spread_p(tied) == pytest.approx(reference, abs=1e-15)
    assert "3 other(s) identical up to rounding" in _exact_words(tied, _no_spread_p(tied), 0.05)


def test_six_items_of_one_sign_above_rounding_beside_two_ties_are_significant():
    """8 paired items on values up to 1°: 6 shifted by +1.8e-12° (above the 1e-12 rounding tolerance), 2 by
    +0.9e-12° (ties): still no spread (spread ≤ 1e-12), so the sign test of the 6 of one sign decides,
    p = 2 · 0.5⁶ = 0.03125 (hand-derived), significant worse; the note counts the 2 ties."""
    base = np.linspace(0.5, 1.0, 8)
    cand = base + np.array([1.8, 1.8, 0.9, 1.8, 1.8, 0.9, 1.8, 1.8]) * 1e-12
    rot = change(compare_results(make_rows(base), make_rows(cand)), "mean_rot_err_deg")
    assert rot.p_value == pytest.approx(2 * 0.5**6, abs=1e-15) and rot.test == "sign"
    assert rot.significant and rot.direction == "worse"
    assert "sign test of 6 items of one sign (2 other(s) identical up to rounding)" in rot.note


# ----------------------------------------------------------------------------------------------- p ⇔ interval


def lognormal_case(rng: np.random.Generator, n: int, shift: float) -> tuple[list[dict], list[dict]]:
    """Paired lognormal δθ of ``n`` items, the candidate's scaled by exp(N(``shift``, 0.4)); ‖Δt‖ the same in
    both runs, all ok: δθ is the only comparison with a test (m = 1)."""
    base = rng.lognormal(0, 0.5, n)
    cand = base * np.exp(rng.normal(shift, 0.4, n))
    base_rows, cand_rows = make_rows(base), make_rows(cand)
    for b, c in zip(base_rows, cand_rows):
        c["trans_err_mm"] = b["trans_err_mm"]
    return base_rows, cand_rows


def test_an_errors_interval_excludes_zero_exactly_where_its_p_is_at_most_alpha_and_holm_of_one_agrees():
    """100 seeded paired comparisons of 6–12 lognormal items (the reviewer's construction, changes near the
    threshold): significant ⇔ p ≤ 0.05, and Holm over the single comparison flags exactly what the
    uncorrected rule flags. The p is checked against the interval rule itself: the same resamples' expanded
    interval (checkerpose.eval.bootstrap) at confidence 1 − 1.01·p excludes 0 and at 1 − 0.99·p does not
    (where some resample lies beyond 0; where none does, the interval excludes 0 at every level and p, read
    from the normal approximation, is capped at 1 − confidence: significant ⇔ p ≤ α holds at both levels)."""
    from checkerpose.eval.bootstrap import fewest_items

    rng = np.random.default_rng(5)
    flagged = agreed = 0
    for trial in range(100):
        n = int(rng.integers(6, 13))
        base, cand = lognormal_case(rng, n, 0.35)
        plain = compare_results(base, cand, seed=trial)
        rot = change(plain, "mean_rot_err_deg")
        assert plain.tested == 1 and rot.test == "interval"
        assert rot.significant == (rot.p_value <= 0.05) == (not rot.low <= 0 <= rot.high), (trial, rot)
        holm = change(compare_results(base, cand, seed=trial, correction="holm"), "mean_rot_err_deg")
        assert holm.significant == rot.significant, (trial, rot)
        flagged += rot.significant
        for factor, excludes in ((1.01, True), (0.99, False)):
            confidence = 1 - factor * rot.p_value
            if 0.5 < confidence < 1 and n >= fewest_items(confidence) and rot.p_value > 1e-3:
                other = change(compare_results(base, cand, seed=trial, confidence=confidence), "mean_rot_err_deg")
                assert (not other.low <= 0 <= other.high) == (other.p_value <= 1 - confidence), (trial, factor)
                if other.p_value == rot.p_value:  # resolved by the resamples (an unresolved tail's p is capped)
                    assert (not other.low <= 0 <= other.high) == excludes, (trial, factor, rot)
                    agreed += 1
    assert 20 < flagged < 95 and agreed > 60  # both sides of the threshold are exercised: the check can fail


def test_the_zero_level_is_where_numpys_percentile_passes_zero():
    """The tail an interval must exceed to exclude 0, checked against numpy.percentile itself on either side
    of it: mostly positive distributions (low side), mostly negative ones (high side), resamples exactly 0
    (a plateau) and none beyond 0 (level 0)."""
    from checkerpose.eval.compare import _zero_level

    rng = np.random.default_rng(31)
    for trial in range(40):
        values = rng.normal(rng.uniform(0.5, 3.0), 1.0, 500)
        if trial % 4 == 1:
            values[:7] = 0.0
        sign = 1 if trial % 2 == 0 else -1
        values = np.sort(sign * values)
        q = _zero_level(values)
        assert 0 < q < 50
        near = np.percentile(values, 100 - q if sign < 0 else q)
        assert abs(near) < 1e-9 * np.ptp(values)  # 0 at the level, by numpy's own interpolation
        inside = np.percentile(values, [q * (1 - 1e-6), 100 - q * (1 - 1e-6)])
        outside = np.percentile(values, [q * (1 + 1e-6), 100 - q * (1 + 1e-6)])
        assert (outside[0] > 0 or outside[1] < 0) and inside[0] <= 0 <= inside[1]
    assert _zero_level(np.sort(rng.uniform(1, 2, 100))) == 0.0


# ----------------------------------------------------------------------------------------------- the headline


def test_every_candidate_result_failing_is_stated_even_when_no_single_change_is_significant():
    rot = np.array([0.01, 0.02, 0.03])
    estimators = ("perspective", "projective", "cv_epnp")
    base = [r for e in estimators for r in make_rows(rot, estimator=e)]
    cand = [r for e in estimators for r in make_rows(rot, estimator=e, ok=np.zeros(3, dtype=bool))]
    comparison = compare_results(base, cand)
    # each combination alone: 3 of 3 items failing in one run only, exact McNemar p = 0.25 > 0.05
    assert stats.binomtest(3, 3).pvalue == pytest.approx(0.25)
    assert not comparison.significant
    assert comparison.sentences[0] == "The candidate failed 9 of 9 results, the baseline 0 of 9."
    assert not any(s.startswith(("No change", "No significant change")) for s in comparison.sentences)
    assert "No single comparison's change is significant" in comparison.sentences[1]


def test_items_in_one_run_only_are_named_in_the_headline_and_the_table_says_its_means_are_paired(tmp_path):
    rot = np.random.default_rng(7).gamma(2.0, 0.05, 6)
    base = make_rows(rot[:3])
    cand = make_rows(rot)  # the 3 shared items identical, 3 more only in the candidate
    path = tmp_path / "baseline.csv"
    write_results(base, path, corner_rows=[])
    section = comparison_section(path, cand, "candidate.csv")
    headline = section["sentences"][0]
    assert "over the 3 items both runs scored (3 only in the candidate, 0 only in the baseline)" in headline
    assert "values are identical." not in headline and "identical on the items both scored" in headline
    rot_change = change(section["comparison"], "mean_rot_err_deg")
    assert rot_change.candidate == pytest.approx(np.mean(rot[:3]), abs=1e-15)
    assert abs(rot_change.candidate - np.mean(rot)) > 1e-6  # not the candidate's own mean over its 6 items
    assert "means over the 3 paired items" in section["table_note"]


def test_all_items_shared_gives_no_table_note_and_plain_identical():
    rows = make_rows(np.random.default_rng(8).gamma(2.0, 0.05, 5))
    comparison = compare_results(rows, [dict(r) for r in rows])
    assert comparison.sentences[0].endswith("the two runs' values are identical.")
    assert "both runs scored" not in comparison.sentences[0]
