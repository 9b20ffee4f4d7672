"""The report's verdict (checkerpose.eval.verdict) on constructed results whose answer is known.

References are independent of the module: numpy's means of the paired items, a percentile bootstrap written
here with numpy only, a coverage count over seeded replications, and tables whose best and worst are obvious.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from checkerpose.eval.verdict import find_verdict, verdict_figure

HOSTILE = "$x^2$ <b>&amp;"


def row(item, detector, estimator, subset, rot, crlb=0.05, ok=True, reason="", n_points=None):
    """One result row as read_results gives it."""
    return {
        "item": item,
        "detector": detector,
        "estimator": estimator,
        "subset": subset,
        "n_points": n_points if n_points is not None else (4 if subset == "outer4" else 48),
        "ok": ok,
        "reason": reason,
        "rot_err_deg": rot,
        "crlb_rot_deg": crlb,
    }


def claim_rows(perspective, projective, crlb, detector="sb"):
    """Rows of one detector on the 4 corners; a None error is a failed row (which still carries 0.0)."""
    rows = []
    for i, (p, q, c) in enumerate(zip(perspective, projective, crlb)):
        for estimator, error in (("perspective", p), ("projective", q)):
            failed = error is None
            rows.append(
                row(
                    f"item{i:03d}",
                    detector,
                    estimator,
                    "outer4",
                    0.0 if failed else error,
                    None if failed else c,
                    ok=not failed,
                    reason="no convergence" if failed else "",
                )
            )
    return rows


def paired_sample(rng, n, factor=10.0, spread=0.4):
    perspective = rng.gamma(2.0, 0.02, n)
    projective = perspective * factor * rng.lognormal(0.0, spread, n)
    return perspective, projective


def test_ratio_is_numpys_ratio_of_paired_means_and_interval_matches_a_numpy_bootstrap():
    rng = np.random.default_rng(7)
    perspective, projective = paired_sample(rng, 40)
    crlb = rng.uniform(0.03, 0.06, 40)
    p_rows, q_rows = list(perspective), list(projective)
    p_rows[3] = p_rows[11] = None  # perspective failed: these items are not paired
    q_rows[5] = None
    rows = claim_rows(p_rows, q_rows, crlb)
    verdict = find_verdict(rows, seed=3, resamples=5000)
    (claim,) = verdict.claims
    paired = np.ones(40, dtype=bool)
    paired[[3, 5, 11]] = False
    p, q, c = perspective[paired], projective[paired], crlb[paired]
    assert claim.n_items == 37
    assert claim.perspective_failed == 2 and claim.projective_failed == 1
    assert abs(claim.ratio - np.mean(q) / np.mean(p)) < 1e-12
    assert abs(claim.perspective_mean_deg - np.mean(p)) < 1e-15
    assert abs(claim.perspective_crlb_deg - np.mean(c)) < 1e-15
    assert abs(claim.projective_efficiency - np.mean(q) / np.mean(c)) < 1e-12
    assert claim.ratio_low < claim.ratio < claim.ratio_high

    # The reference: resample item indices with replacement, the same indices for both errors (paired).
    reference_rng = np.random.default_rng(12345)
    draws = 20000
    index = reference_rng.integers(0, len(p), size=(draws, len(p)))
    ratios = q[index].mean(axis=1) / p[index].mean(axis=1)
    low, high = np.percentile(ratios, [2.5, 97.5])
    # Monte Carlo error of a 2.5 % quantile from B draws ≈ σ* √(0.025·0.975) / (√B φ(1.96)) = 2.67 σ* / √B, σ*
    # the bootstrap distribution's spread; both estimates (5000 and 20000 draws) carry it: 5 standard errors.
    tolerance = 5 * 2.67 * np.std(ratios) * math.sqrt(1 / 5000 + 1 / 20000)
    assert abs(claim.ratio_low - low) < tolerance
    assert abs(claim.ratio_high - high) < tolerance
    # An unpaired bootstrap would be wider here (the errors are correlated item by item): the pairing shows.
    unpaired = q[reference_rng.integers(0, len(p), (draws, len(p)))].mean(axis=1) / p[index].mean(axis=1)
    assert np.subtract(*np.percentile(unpaired, [97.5, 2.5])) > (high - low) + 4 * tolerance
    assert "as the paper says" in verdict.paragraph
    assert f"{claim.ratio:.3g}×" in verdict.paragraph


def test_many_items_are_resampled_in_blocks_with_the_interval_of_resampling_items():
    rng = np.random.default_rng(11)
    n = 5000  # above BOOTSTRAP_UNITS: blocks of 5 items are resampled
    perspective, projective = paired_sample(rng, n)
    (claim,) = find_verdict(claim_rows(perspective, projective, np.full(n, 0.05)), seed=2).claims
    assert abs(claim.ratio - np.mean(projective) / np.mean(perspective)) < 1e-12
    index = np.random.default_rng(99).integers(0, n, size=(4000, n))
    ratios = projective[index].mean(axis=1) / perspective[index].mean(axis=1)
    low, high = np.percentile(ratios, [2.5, 97.5])
    tolerance = 5 * 2.67 * np.std(ratios) * math.sqrt(1 / 2000 + 1 / 4000)  # as above: 2000 and 4000 draws
    assert abs(claim.ratio_low - low) < tolerance and abs(claim.ratio_high - high) < tolerance
    means = perspective[index].mean(axis=1)
    assert abs(claim.perspective_low - np.percentile(means, 2.5)) < 5 * 2.67 * np.std(means) * math.sqrt(3 / 4000)


def test_interval_covers_the_true_ratio_about_95_percent_of_the_time():
    factor, spread, n = 8.0, 0.5, 50  # percentile intervals undercover a little on fewer items
    true_ratio = factor * math.exp(spread**2 / 2)  # E[p·L] / E[p] with L lognormal, independent of p
    covered = 0
    replications = 300
    for replication in range(replications):
        rng = np.random.default_rng(1000 + replication)
        perspective, projective = paired_sample(rng, n, factor, spread)
        verdict = find_verdict(claim_rows(perspective, projective, np.full(n, 0.05)), seed=replication, resamples=500)
        (claim,) = verdict.claims
        covered += claim.ratio_low <= true_ratio <= claim.ratio_high
    assert 0.9 <= covered / replications <= 0.99


def test_degenerate_pairs_give_no_interval_and_say_why():
    one = find_verdict(claim_rows([0.02], [0.2], [0.05])).claims[0]
    assert one.ratio_low is None and one.ratio_high is None and "1 paired item" in one.interval_note
    alike = find_verdict(claim_rows([0.02] * 5, [0.2] * 5, [0.05] * 5))
    assert alike.claims[0].ratio_low is None and "same two errors" in alike.claims[0].interval_note
    assert abs(alike.claims[0].ratio - 10) < 1e-12
    assert "no interval" in alike.paragraph
    zero = find_verdict(claim_rows([0.0] * 3, [0.2, 0.3, 0.1], [0.05] * 3))
    assert zero.claims[0].ratio is None and "perspective mean error is 0" in zero.paragraph


def efficiency_rows(estimator, efficiency, detector="sb", subset="all", n=20):
    crlb = np.linspace(0.01, 0.03, n)
    return [row(f"e{i}", detector, estimator, subset, float(efficiency * c), float(c)) for i, c in enumerate(crlb)]


def test_above_the_bound_is_flagged_at_1_6_not_at_1_4_and_projective_is_expected():
    rows = efficiency_rows("cv_epnp", 1.6) + efficiency_rows("cv_ippe", 1.4) + efficiency_rows("projective", 11)
    verdict = find_verdict(rows)
    above = [f for f in verdict.abnormal if f.kind == "above_bound"]
    texts = " ".join(f.text for f in above)
    assert "cv_epnp" in texts and "1.6×" in texts and "cv_ippe" not in texts
    (unexpected,) = [f for f in above if not f.expected]
    assert "cv_epnp" in unexpected.text and "95 % CI" in unexpected.text
    (expected,) = [f for f in above if f.expected]
    assert "projective" in expected.text and "as the paper expects" in expected.text
    assert "As the paper expects" in verdict.paragraph and "11×" in verdict.paragraph
    assert not verdict.clean
    assert find_verdict(efficiency_rows("cv_ippe", 1.4) + efficiency_rows("projective", 11)).clean


def test_no_crlb_is_said_to_be_missing_not_a_number():
    rows = [row(f"i{k}", "sb", "cv_epnp", "all", 0.1, None) for k in range(3)]
    verdict = find_verdict(rows)
    assert not [f for f in verdict.abnormal if f.kind == "above_bound"]
    assert any("no CRLB" in m for m in verdict.missing)
    assert any("cannot be said" in s and "CRLB" in s for s in verdict.sentences)


def test_successful_rows_without_truth_are_said_and_left_out_of_every_mean():
    rows = [row(f"i{k}", "sb", "perspective", "outer4", 0.02 * (k + 1), 0.05) for k in range(3)]
    rows += [row(f"i{k}", "sb", "projective", "outer4", 0.2 * (k + 1), 0.05) for k in range(2)]
    rows.append(row("i2", "sb", "projective", "outer4", None, 0.05))
    verdict = find_verdict(rows)
    (claim,) = verdict.claims
    assert claim.n_items == 2 and abs(claim.ratio - 0.6 / 0.06) < 1e-12
    (no_truth,) = [f for f in verdict.abnormal if f.kind == "no_truth"]
    assert "1 successful estimate has no error against the truth" in no_truth.text
    assert not verdict.clean


def corners(biases):
    detector, du, dv = [], [], []
    for name, bias in biases.items():
        noise = np.tile([-0.3, 0.3, -0.1, 0.1], 50)  # zero mean: the mean residual is the bias
        detector += [name] * len(noise)
        du += list(bias + noise)
        dv += list(noise[::-1])
    return {"detector": np.array(detector, dtype=object), "du": np.array(du), "dv": np.array(dv)}


def test_bias_flagged_above_0_02_px_only_and_missing_without_corners():
    rows = efficiency_rows("perspective", 1.0, "a") + efficiency_rows("perspective", 1.0, "b")
    verdict = find_verdict(rows, corners({"a": 0.025, "b": 0.015}))
    (bias,) = [f for f in verdict.abnormal if f.kind == "bias"]
    assert "detector a " in bias.text and "0.025 px" in bias.text
    assert not any("detector b " in f.text for f in verdict.abnormal)
    clean = find_verdict(rows, corners({"a": 0.015, "b": 0.0}))
    assert not [f for f in clean.abnormal if f.kind == "bias"] and "0.015 px" in clean.paragraph
    without = find_verdict(rows)
    assert any("bias cannot be said" in m for m in without.missing)
    partial = find_verdict(rows, corners({"a": 0.0}))
    assert any("bias of b cannot be said" in m for m in partial.missing)


def test_failed_items_are_listed_with_reasons_and_never_count_as_zero_error():
    rows = claim_rows([0.02, None, 0.04, 0.03], [0.2, 0.3, None, 0.25], [0.05] * 4)
    rows.append({**row("item009", "sb", "", "", None, None, ok=False, reason="board not found"), "n_points": 0})
    verdict = find_verdict(rows, seed=1)
    assert verdict.n_estimates == 9 and verdict.n_failed == 3
    assert abs(verdict.failure_rate - 3 / 9) < 1e-15
    assert verdict.failed_items == (
        ("item001", "no convergence"),
        ("item002", "no convergence"),
        ("item009", "board not found"),
    )
    assert verdict.n_failed_items == 3
    claim = verdict.claims[0]
    assert claim.n_items == 2 and abs(claim.perspective_mean_deg - np.mean([0.02, 0.03])) < 1e-15
    assert claim.perspective_failed == 2 and claim.projective_failed == 2  # item009 failed detection: both
    (failed,) = [f for f in verdict.abnormal if f.kind == "failed"]
    assert "item001 (no convergence)" in failed.text and "item009 (board not found)" in failed.text
    assert "3 of 9 results failed" in failed.text and "1 of them is a detection" in failed.text


def test_more_failures_than_shown_are_counted_not_dropped():
    rows = claim_rows([None] * 8 + [0.02, 0.03], [None] * 8 + [0.2, 0.3], [0.05] * 10)  # 16 failed rows, 8 items
    verdict = find_verdict(rows)
    assert [item for item, _ in verdict.failed_items] == [f"item{i:03d}" for i in range(5)]
    assert verdict.n_failed == 16 and verdict.n_failed_items == 8
    assert "16 of 20 results failed" in verdict.paragraph and "and 6 more failed results" in verdict.paragraph


def ranking_rows(extra=()):
    rows = []
    errors = {("good", "perspective"): 0.01, ("good", "cv_epnp"): 0.02, ("bad", "projective"): 0.5}
    for i in range(6):
        for (detector, estimator), error in errors.items():
            rows.append(row(f"r{i}", detector, estimator, "all", error * (1 + 0.1 * i), 0.01))
            # on the 4 corners the order is reversed: the ranking must use the subset with the most points
            rows.append(row(f"r{i}", detector, estimator, "outer4", 1 / error, 0.01))
    return rows + list(extra)


def test_best_and_worst_on_an_obvious_table():
    verdict = find_verdict(ranking_rows())
    assert (verdict.best.detector, verdict.best.estimator, verdict.best.subset) == ("good", "perspective", "all")
    assert (verdict.worst.detector, verdict.worst.estimator) == ("bad", "projective")
    assert verdict.best.n == 6 and abs(verdict.best.mean_rot_err_deg - 0.01 * np.mean(1 + 0.1 * np.arange(6))) < 1e-15
    assert (
        verdict.best.failure_rate == 0 and abs(verdict.best.efficiency - verdict.best.mean_rot_err_deg / 0.01) < 1e-12
    )
    assert "the best detector × estimator is good × perspective" in verdict.paragraph


def test_a_pair_with_failures_never_looks_best_because_its_failures_were_dropped():
    flaky = [
        row(f"r{i}", "good", "church4", "all", 0.0001 if i > 1 else 0.0, 0.01, ok=i > 1, reason="" if i > 1 else "x")
        for i in range(6)
    ]
    verdict = find_verdict(ranking_rows(flaky))
    assert (verdict.best.detector, verdict.best.estimator) == ("good", "perspective")
    assert (verdict.worst.detector, verdict.worst.estimator) == ("good", "church4")
    assert abs(verdict.worst.failure_rate - 2 / 6) < 1e-15


def test_no_projective_rows_gives_a_missing_sentence_no_claim_and_no_figure():
    rows = [row(f"i{k}", "sb", "perspective", "outer4", 0.02, 0.05) for k in range(4)]
    verdict = find_verdict(rows)
    assert verdict.claims == ()
    assert any("no projective results on the 4 corners" in m for m in verdict.missing)
    assert verdict_figure(verdict) == ""
    assert find_verdict([]).claims == () and find_verdict([]).best is None


def test_figure_says_the_finding_and_names_are_literal():
    rng = np.random.default_rng(5)
    perspective, projective = paired_sample(rng, 20)
    verdict = find_verdict(claim_rows(perspective, projective, np.full(20, 0.02), detector=HOSTILE))
    claim = verdict.claims[0]
    figure = verdict_figure(verdict)
    assert figure.startswith("<svg") and figure.rstrip().endswith("</svg>")
    title = f"projective is {claim.ratio:.3g}× (95 % CI {claim.ratio_low:.3g}–{claim.ratio_high:.3g})"
    assert title in figure
    assert "$x^2$ &lt;b&gt;&amp;amp;" in figure and "\\$" not in figure  # drawn literally, never mathtext
    assert HOSTILE in verdict.sentences[0]  # plain text: the template escapes it


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda r: r.pop("ok"), "column 'ok'"),
        (lambda r: r.update(ok="yes"), "expected True or False"),
        (lambda r: r.update(rot_err_deg=float("nan")), "column 'rot_err_deg'"),
        (lambda r: r.update(rot_err_deg="0.1"), "expected a number"),
        (lambda r: r.update(crlb_rot_deg=-1.0), "column 'crlb_rot_deg'"),
    ],
)
def test_bad_rows_are_refused_naming_the_column(change, message):
    rows = [row("a", "sb", "perspective", "all", 0.1), row("b", "sb", "perspective", "all", 0.1)]
    change(rows[1])
    with pytest.raises(ValueError, match="result row 1") as error:
        find_verdict(rows)
    assert message in str(error.value)


def test_duplicate_rows_and_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="one row per"):
        find_verdict([row("a", "sb", "perspective", "all", 0.1)] * 2)
    with pytest.raises(ValueError, match="resamples"):
        find_verdict([], resamples=10)
    with pytest.raises(ValueError, match="'du'"):
        find_verdict([], {"detector": np.array(["sb"], dtype=object)})
