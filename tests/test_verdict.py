"""The report's verdict (checkerpose.eval.verdict) on constructed results whose answer is known.

References are independent of the module: numpy's means of the paired items, an expanded percentile bootstrap
written here with numpy only (its percentiles derived here from scipy.stats' t and normal), a coverage count
over seeded replications, and tables whose best and worst are obvious.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from scipy import stats

from checkerpose.eval.verdict import find_verdict, isolate, verdict_figure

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


#: The first short claim sentence: "… is 3.3× the perspective (95 % CI 2.0–5.5; …, 12 items) …; projective is
#: 3.2× the CRLB, perspective 0.97×." (a number of several detectors may be a range "3.1–3.3").
NUMBER = r"[\d.]+(?:–[\d.]+)?"
CLAIM_PATTERN = re.compile(
    rf"is (?P<ratio>{NUMBER})× the perspective \(95 % CIs? (?:within )?(?P<low>[\d.]+)–(?P<high>[\d.]+); "
    rf"(?P<who>.+?), (?P<items>\d+) items\).*?(?:projective is (?P<q>{NUMBER})× the CRLB, perspective "
    rf"(?P<p>{NUMBER})×)?\.$"
)


def span(text):
    """ "3.1–3.3" → (3.1, 3.3); "3.3" → (3.3, 3.3)."""
    low, _, high = text.partition("–")
    return float(low), float(high or low)


def claim_numbers(sentence):
    """The ratio (a range), interval, detectors, item count and efficiencies a short claim sentence states."""
    found = CLAIM_PATTERN.search(sentence)
    assert found, sentence
    efficiencies = {key: span(found[key]) for key in ("p", "q") if found[key]}
    return {
        "ratio": span(found["ratio"]),
        "low": float(found["low"]),
        "high": float(found["high"]),
        "who": found["who"],
        "items": int(found["items"]),
        **efficiencies,
    }


def expanded_tail(n, confidence=0.95):
    """The lower tail probability of the expanded percentile interval of n items (Hesterberg 2015): the normal
    tail at √(n/(n−1)) · t_{n−1, 1−α/2}."""
    return stats.norm.sf(math.sqrt(n / (n - 1)) * stats.t.isf((1 - confidence) / 2, n - 1))


def quantile_error(tail, spread, *draws):
    """Monte Carlo standard error of the difference of two bootstrap estimates of the ``tail`` quantile from
    ``draws`` resamples each: spread · √(p(1−p)) / φ(z_p) · √(Σ 1/B) (the bootstrap distribution ≈ normal
    of standard deviation ``spread``)."""
    factor = math.sqrt(tail * (1 - tail)) / stats.norm.pdf(stats.norm.isf(tail))
    return spread * factor * math.sqrt(sum(1 / b for b in draws))


def reference_interval(perspective, projective, draws, seed, units=None):
    """The expanded percentile interval of the ratio of paired means, item indices resampled here with numpy
    (``units``: the n of the expansion, the items by default), and the bootstrap distribution's spread."""
    index = np.random.default_rng(seed).integers(0, len(perspective), size=(draws, len(perspective)))
    ratios = projective[index].mean(axis=1) / perspective[index].mean(axis=1)
    tail = expanded_tail(units or len(perspective))
    low, high = np.percentile(ratios, [100 * tail, 100 * (1 - tail)])
    return low, high, float(np.std(ratios)), tail, index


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

    # The reference: resample item indices with replacement, the same indices for both errors (paired), and
    # read the expanded percentiles (37 items: 2.15 % and 97.85 %).
    draws = 20000
    low, high, spread, tail, index = reference_interval(p, q, draws, 12345)
    # Both estimates (5000 and 20000 draws) carry the Monte Carlo error of a tail quantile: 5 standard errors.
    tolerance = 5 * quantile_error(tail, spread, 5000, draws)
    assert abs(claim.ratio_low - low) < tolerance
    assert abs(claim.ratio_high - high) < tolerance
    # An unpaired bootstrap would be wider here (the errors are correlated item by item): the pairing shows.
    reference_rng = np.random.default_rng(54321)
    unpaired = q[reference_rng.integers(0, len(p), (draws, len(p)))].mean(axis=1) / p[index].mean(axis=1)
    assert np.subtract(*np.percentile(unpaired, [100 * (1 - tail), 100 * tail])) > (high - low) + 4 * tolerance
    assert "as the paper says" in verdict.paragraph
    # The paragraph's ratio and interval, to 2 significant digits (within 5 % of numpy's), the details' to 3.
    said = claim_numbers(verdict.sentences[0])
    assert said["ratio"] == pytest.approx((np.mean(q) / np.mean(p),) * 2, rel=0.05)
    assert said["who"] == "sb" and said["q"] == pytest.approx((np.mean(q) / np.mean(c),) * 2, rel=0.05)
    assert said["low"] == pytest.approx(low, rel=0.05, abs=tolerance) and said["items"] == 37
    assert said["high"] == pytest.approx(high, rel=0.05, abs=tolerance)
    assert f"{claim.ratio:.3g}×" in verdict.details[0] and "37 items where both succeeded" in verdict.details[0]


def test_many_items_are_resampled_in_blocks_with_the_interval_of_resampling_items():
    rng = np.random.default_rng(11)
    n = 5000  # above BOOTSTRAP_UNITS: blocks of 5 items are resampled
    perspective, projective = paired_sample(rng, n)
    (claim,) = find_verdict(claim_rows(perspective, projective, np.full(n, 0.05)), seed=2).claims
    assert abs(claim.ratio - np.mean(projective) / np.mean(perspective)) < 1e-12
    # The expansion is that of the 1000 resampled blocks (tail 2.498 %, all but the plain 2.5 %).
    low, high, spread, tail, index = reference_interval(perspective, projective, 4000, 99, units=1000)
    tolerance = 5 * quantile_error(tail, spread, 2000, 4000)  # as above: 2000 and 4000 draws
    assert abs(claim.ratio_low - low) < tolerance and abs(claim.ratio_high - high) < tolerance
    means = perspective[index].mean(axis=1)
    mean_tolerance = 5 * quantile_error(tail, np.std(means), 2000, 4000)
    assert abs(claim.perspective_low - np.percentile(means, 100 * tail)) < mean_tolerance


def test_eight_items_get_the_expanded_percentile_interval_not_the_plain_one():
    """At 8 items the expanded percentiles (0.574 %, 99.43 %) are far from the plain ones (2.5 %, 97.5 %): for
    a normal bootstrap distribution 0.57 standard deviations apart on each side, far beyond the tolerance."""
    rng = np.random.default_rng(8)
    perspective, projective = paired_sample(rng, 8, factor=2.0, spread=0.5)
    (claim,) = find_verdict(claim_rows(perspective, projective, np.full(8, 0.05)), seed=8, resamples=20000).claims
    low, high, spread, tail, index = reference_interval(perspective, projective, 50000, 88)
    assert tail == pytest.approx(0.005737, abs=1e-6)  # Φ(−√(8/7) · 2.3646)
    tolerance = 5 * quantile_error(tail, spread, 20000, 50000)
    assert abs(claim.ratio_low - low) < tolerance and abs(claim.ratio_high - high) < tolerance
    ratios = projective[index].mean(axis=1) / perspective[index].mean(axis=1)
    plain_low, plain_high = np.percentile(ratios, [2.5, 97.5])
    assert claim.ratio_high - claim.ratio_low > plain_high - plain_low + 2 * tolerance
    means = projective[index].mean(axis=1)
    mean_tolerance = 5 * quantile_error(tail, np.std(means), 20000, 50000)
    assert abs(claim.projective_high - np.percentile(means, 100 * (1 - tail))) < mean_tolerance


def coverage(n, replications, resamples, true_ratio, sample):
    """The fraction of seeded replications whose ratio interval covers ``true_ratio``."""
    covered = 0
    for replication in range(replications):
        perspective, projective = sample(np.random.default_rng(1000 + replication))
        verdict = find_verdict(
            claim_rows(perspective, projective, np.full(n, 0.05)), seed=replication, resamples=resamples
        )
        (claim,) = verdict.claims
        covered += claim.ratio_low <= true_ratio <= claim.ratio_high
    return covered / replications


def test_interval_covers_the_true_ratio_about_95_percent_of_the_time_at_eight_items():
    """Lognormal per-item errors, true ratio 2 (the ratio of the means of two lognormals of one spread is the
    ratio of their medians). Over 3000 replications the plain percentile interval covers 0.886 here, the
    expanded one 0.942 (it is not exact at 8 items). The band is 0.95 ± 5 binomial standard deviations of
    1000 replications, [0.9155, 0.9845]: the plain interval falls below it (2.9 of its standard deviations),
    the expanded one lies 3.6 of its own above the lower edge."""
    n, spread, replications = 8, 0.5, 1000

    def sample(rng):
        perspective = rng.lognormal(math.log(0.02), spread, n)
        return perspective, rng.lognormal(math.log(0.04), spread, n)

    half_width = 5 * math.sqrt(0.95 * 0.05 / replications)
    found = coverage(n, replications, 1000, 2.0, sample)
    assert 0.95 - half_width <= found <= 0.95 + half_width


def test_interval_covers_the_true_ratio_about_95_percent_of_the_time():
    factor, spread, n, replications = 8.0, 0.5, 50, 300
    true_ratio = factor * math.exp(spread**2 / 2)  # E[p·L] / E[p] with L lognormal, independent of p
    found = coverage(n, replications, 500, true_ratio, lambda rng: paired_sample(rng, n, factor, spread))
    assert 0.9 <= found <= 0.99


def test_degenerate_pairs_give_no_interval_and_say_why():
    one = find_verdict(claim_rows([0.02], [0.2], [0.05])).claims[0]
    assert one.ratio_low is None and one.ratio_high is None and "1 paired item" in one.interval_note
    alike = find_verdict(claim_rows([0.02] * 5, [0.2] * 5, [0.05] * 5))
    assert alike.claims[0].ratio_low is None and "same two errors" in alike.claims[0].interval_note
    assert abs(alike.claims[0].ratio - 10) < 1e-12
    assert "no interval" in alike.paragraph
    zero = find_verdict(claim_rows([0.0] * 3, [0.2, 0.3, 0.1], [0.05] * 3))
    assert zero.claims[0].ratio is None and "perspective mean error is 0" in zero.paragraph


def test_detectors_that_agree_share_one_claim_sentence_with_the_range_of_their_numbers():
    rng = np.random.default_rng(21)
    rows, ratios, efficiencies = [], {}, {}
    for detector in ("classic", "sb", "skimage"):
        perspective, projective = paired_sample(rng, 30, factor=6.0, spread=0.2)
        rows += claim_rows(perspective, projective, np.full(30, 0.02), detector=detector)
        ratios[detector] = projective.mean() / perspective.mean()
        efficiencies[detector] = (perspective.mean() / 0.02, projective.mean() / 0.02)
    verdict = find_verdict(rows, seed=4)
    (sentence,) = [s for s in verdict.sentences if "the perspective" in s]  # one for all three
    assert sentence.startswith("On the 4 corners") and "as the paper says" in sentence
    said = claim_numbers(sentence)
    assert said["who"] == "all 3 detectors" and said["items"] == 30
    assert said["ratio"] == pytest.approx((min(ratios.values()), max(ratios.values())), rel=0.05)
    assert said["p"] == pytest.approx(
        (min(e[0] for e in efficiencies.values()), max(e[0] for e in efficiencies.values())), rel=0.05
    )
    assert said["q"] == pytest.approx(
        (min(e[1] for e in efficiencies.values()), max(e[1] for e in efficiencies.values())), rel=0.05
    )
    assert said["low"] == pytest.approx(min(c.ratio_low for c in verdict.claims), rel=0.05)  # the widest interval
    assert said["high"] == pytest.approx(max(c.ratio_high for c in verdict.claims), rel=0.05)
    for detector, ratio in ratios.items():  # each detector's own sentence is in the details
        (own,) = [s for s in verdict.details if s.startswith(f"On the 4 corners with {detector},")]
        assert f"{ratio:.3g}×" in own


def test_detectors_that_disagree_are_named_each_with_its_verdict():
    rng = np.random.default_rng(22)
    rows = []
    for detector, factor in (("a", 6.0), ("b", 6.0), ("c", 0.3), ("d", 1.0)):
        perspective, projective = paired_sample(rng, 30, factor=factor, spread=0.2)
        if detector == "d":  # the mean ratio exactly 1: its interval straddles 1
            projective *= perspective.mean() / projective.mean()
        rows += claim_rows(perspective, projective, np.full(30, 0.02), detector=detector)
    verdict = find_verdict(rows, seed=5)
    first, second, third = verdict.sentences[:3]
    assert claim_numbers(first)["who"] == "with a and b" and "as the paper says" in first
    assert second.startswith("With c, it is 0.3") and "contrary to the paper" in second
    assert third.startswith("With d, it is 1.0×") and "cannot tell the two methods apart" in third
    assert "all 4 detectors" not in verdict.paragraph
    assert sum("× the perspective" in s or s.startswith("With ") for s in verdict.sentences) == 3


#: estimator → (its subsets, its error over the CRLB) of the constructed 3-detector × 10-estimator run.
RUN_PLAN = {
    "perspective": (("all", "outer4", "three"), 1.0),
    "projective": (("all", "outer4"), 4.0),
    "projective_svd": (("all", "outer4"), 4.2),
    "cv_epnp": (("all", "outer4"), 4.3),
    "cv_ap3p": (("all", "outer4", "three"), 3.7),
    "cv_ippe": (("all", "outer4"), 1.8),
    "cv_iterative": (("all", "outer4"), 1.1),
    "cv_sqpnp": (("all", "outer4", "three"), 1.0),
    "church4": (("outer4",), 1.9),
    "church": (("three",), 1.7),
}
RUN_DETECTORS = ("classic", "sb", "skimage")
RUN_FAILED = {2, 5, 7, 9}  # items whose sb × cv_epnp × outer4 failed
RUN_REASON = "reprojection RMS 43.45 px exceeds the plausibility limit 10 px"


def full_run(items=12, seed=31):
    """A run like make demo's: 3 detectors × 10 estimators × their subsets, 4 failed rows on 4 items."""
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(items):
        for detector in RUN_DETECTORS:
            crlb = {
                "all": rng.uniform(0.005, 0.01),
                "outer4": rng.uniform(0.01, 0.02),
                "three": rng.uniform(0.01, 0.02),
            }
            for estimator, (subsets, factor) in RUN_PLAN.items():
                for subset in subsets:
                    failed = i in RUN_FAILED and (detector, estimator, subset) == ("sb", "cv_epnp", "outer4")
                    error = factor * crlb[subset] * rng.lognormal(0.0, 0.2)
                    rows.append(
                        row(
                            f"{i:06d}",
                            detector,
                            estimator,
                            subset,
                            0.0 if failed else error,
                            None if failed else crlb[subset],
                            ok=not failed,
                            reason=RUN_REASON if failed else "",
                            n_points={"all": 48, "outer4": 4, "three": 3}[subset],
                        )
                    )
    return rows


def test_the_paragraph_of_a_3_detector_10_estimator_run_is_short_and_counts_what_it_does_not_name():
    rows = full_run()
    verdict = find_verdict(rows, corners({"classic": 0.001, "sb": 0.002, "skimage": 0.0}), seed=6)
    assert len(verdict.sentences) <= 6 and len(verdict.paragraph) <= 700, verdict.paragraph
    # The reference: each detector × estimator × subset's mean error over its mean CRLB, from the rows.
    groups: dict[tuple[str, str, str], list[tuple[float, float]]] = {}
    for r in rows:
        if r["ok"]:
            groups.setdefault((r["detector"], r["estimator"], r["subset"]), []).append(
                (r["rot_err_deg"], r["crlb_rot_deg"])
            )
    efficiency = {key: np.mean([e for e, _ in v]) / np.mean([c for _, c in v]) for key, v in groups.items()}
    above = {key: value for key, value in efficiency.items() if value > 1.5}
    expected = [key for key in above if key[1] in ("projective", "projective_svd")]
    unexpected = {key: value for key, value in above.items() if key not in expected}
    worst: dict[str, float] = {}
    for (_, estimator, _), value in unexpected.items():
        worst[estimator] = max(worst.get(estimator, 0.0), value)
    named = sorted(worst, key=worst.get, reverse=True)
    assert len(named) > 3  # the constructed run has more than the paragraph names
    (sentence,) = [s for s in verdict.sentences if s.startswith("Above 1.5× the CRLB")]
    counted = re.match(
        r"Above 1.5× the CRLB: (\d+) of (\d+) detector × estimator × subset groups \(worst ([^)]+)\)", sentence
    )
    assert counted and (int(counted[1]), int(counted[2])) == (len(unexpected), len(efficiency)), sentence
    shown = re.findall(r"(\w+) ([\d.]+)×", counted[3])
    assert [name for name, _ in shown] == named[:3]
    assert [float(value) for _, value in shown] == pytest.approx([worst[n] for n in named[:3]], rel=0.05)
    assert counted[3].endswith(f"and {len(named) - 3} more")
    assert f"as the paper expects, {len(expected)} more of the projective methods" in sentence
    assert sum("above the limit of 1.5×" in s for s in verdict.details) == len(unexpected)  # each in the details
    # The failures: the count, the rate, the first item and its reason, and how many more items.
    first = f"{min(RUN_FAILED):06d}"
    failed = (
        f"4 of {len(rows)} results failed ({100 * 4 / len(rows):.2g} %), on 4 items: {first} ({RUN_REASON}) and 3 more."
    )
    assert failed in verdict.paragraph
    (claim,) = [s for s in verdict.sentences if "the perspective" in s]
    assert claim_numbers(claim)["who"] == "all 3 detectors"
    assert "No detector's bias is above 0.02 px (largest: sb, 0.002 px)" in verdict.paragraph
    assert not verdict.clean and verdict.sentences[1].startswith("Best on all: ")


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
    # The paragraph counts what is above the bound (cv_epnp; cv_ippe's 1.4 and the projective method are not
    # among the 1 of 3) and says the projective method's excess, as the paper expects.
    assert "Above 1.5× the CRLB: 1 of 3 detector × estimator × subset groups (worst cv_epnp 1.6×)" in verdict.paragraph
    assert "as the paper expects, 1 more of the projective methods (11×)" in verdict.paragraph
    assert "As the paper expects" in " ".join(verdict.details) and unexpected.text in verdict.details
    assert not verdict.clean
    assert find_verdict(efficiency_rows("cv_ippe", 1.4) + efficiency_rows("projective", 11)).clean


def test_no_crlb_is_said_to_be_missing_not_a_number():
    rows = [row(f"i{k}", "sb", "cv_epnp", "all", 0.1, None) for k in range(3)]
    verdict = find_verdict(rows)
    assert not [f for f in verdict.abnormal if f.kind == "above_bound"]
    assert any("no CRLB" in m for m in verdict.missing)
    assert any("cannot be said" in s and "CRLB" in s for s in verdict.sentences)
    assert all(m in verdict.sentences for m in verdict.missing)  # what cannot be said stays in the paragraph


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
    assert "The detector a is biased" in verdict.paragraph and "0.025 px" in verdict.paragraph
    assert not [f for f in clean.abnormal if f.kind == "bias"] and "0.015 px" in clean.paragraph
    assert "No detector's bias is above 0.02 px (largest: a, 0.015 px)" in clean.paragraph
    several = find_verdict(rows, corners({"a": 0.025, "b": 0.03}))
    assert "2 detectors are biased above 0.02 px: b (0.030 px) and a (0.025 px)." in several.paragraph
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
    assert "16 of 20 results failed (80 %), on 8 items: item000 (no convergence) and 7 more." in verdict.paragraph
    assert "and 6 more failed results" in " ".join(verdict.details)  # the details name the first 5 rows' items


def test_everything_failed_reads_100_percent_not_an_exponent():
    rows = [
        row(f"item{i:03d}", detector, estimator, "all", 0.0, None, ok=False, reason="no convergence")
        for i in range(12)
        for detector in ("a", "b")
        for estimator in ("perspective", "cv_epnp")
    ]
    verdict = find_verdict(rows)
    assert "48 of 48 results failed (100 %), on 12 items: item000 (no convergence) and 11 more." in verdict.paragraph
    assert verdict.failure_rate == 1 and "e+" not in verdict.paragraph + " ".join(verdict.details)


def test_the_ranking_says_a_pair_that_failed_everywhere_failed_100_percent():
    good = [row(f"item{i:03d}", "a", "perspective", "all", 0.01 * (i + 1), 0.01) for i in range(6)]
    bad = [row(f"item{i:03d}", "b", "cv_epnp", "all", 0.0, None, ok=False, reason="x") for i in range(6)]
    verdict = find_verdict(good + bad)
    assert verdict.worst.failure_rate == 1 and verdict.best.failure_rate == 0
    text = verdict.paragraph + " ".join(verdict.details)
    assert "b × cv_epnp (100 % failed, no item scored)" in text and "e+" not in text


def test_small_and_near_complete_failure_rates_keep_their_digits():
    # 1 of 250 rows failed: 0.4 % (as before); 499 of 500: 99.8 %, never rounded up to 100 %.
    one = claim_rows([None] + [0.02] * 124, [0.2] * 125, [0.05] * 125)
    assert "1 of 250 results failed (0.4 %)" in find_verdict(one).paragraph
    almost = claim_rows([None] * 250, [None] * 249 + [0.2], [0.05] * 250)
    assert "499 of 500 results failed (99.8 %)" in find_verdict(almost).paragraph


#: The three verdicts on the paper's claim, as the details' sentence and the paragraph's short sentence end.
JUDGEMENTS = {
    "says": (
        "; as the paper says, the projective method is the worse.",
        ", as the paper says",
    ),
    "contrary": (
        "; contrary to the paper, the projective method is the better.",
        ", contrary to the paper: the projective method is the better",
    ),
    "undecided": (
        "; the interval includes 1, so this data cannot tell the two methods apart.",
        ", but the interval includes 1: this data cannot tell the two methods apart",
    ),
}


@pytest.mark.parametrize(
    ("kind", "ratio", "spread", "n"),
    [("says", 4.0, 0.2, 30), ("contrary", 0.25, 0.2, 30), ("undecided", 1.0, 0.2, 30), ("undecided", 1.3, 0.8, 6)],
)
def test_the_judgement_follows_the_interval_against_1(kind, ratio, spread, n):
    """The ratio of means set exactly (the projective errors scaled): plainly above 1, below 1, exactly 1, and
    above 1 on few noisy items (the point ratio alone would say "worse", the interval cannot tell)."""
    rng = np.random.default_rng(31)
    perspective, projective = paired_sample(rng, n, factor=1.0, spread=spread)
    projective *= ratio * perspective.mean() / projective.mean()
    verdict = find_verdict(claim_rows(perspective, projective, np.full(n, 0.02)), seed=6)
    (claim,) = verdict.claims
    assert claim.ratio == pytest.approx(ratio, rel=1e-12)
    assert claim.ratio_low < ratio < claim.ratio_high
    # the interval against 1 decides the kind, and the kind decides the words
    expected = "says" if claim.ratio_low > 1 else "contrary" if claim.ratio_high < 1 else "undecided"
    assert expected == kind
    detail, short = JUDGEMENTS[kind]
    (sentence,) = [s for s in verdict.details if s.startswith("On the 4 corners with sb,")]
    assert sentence.endswith(detail), sentence
    interval = f"(95 % CI {claim.ratio_low:.3g}–{claim.ratio_high:.3g})"
    assert sentence.startswith(f"On the 4 corners with sb, the projective error is {claim.ratio:.3g}× {interval}")
    assert short in verdict.sentences[0], verdict.sentences[0]
    for other, (other_detail, other_short) in JUDGEMENTS.items():
        if other != kind:
            assert other_detail not in sentence and other_short not in verdict.paragraph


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
    assert "Best on all: good × perspective (mean δθ 0.012°" in verdict.paragraph
    assert "worst: bad × projective" in verdict.paragraph
    assert "the best detector × estimator is good × perspective" in " ".join(verdict.details)  # with the rule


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
    assert verdict.missing and all(m in verdict.sentences for m in verdict.missing)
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


def null_pairs(rng, n, kind):
    """Paired perspective and projective errors whose true ratio of means is 1. ``spread``: both errors of an
    item scaled alike (lognormal item factor) with χ₃ noise, as δθ of one detection; ``skewed``: a skewed
    perspective error (lognormal σ = 1, mean 1) beside a tight projective one of the same mean."""
    if kind == "spread":
        scale = np.exp(rng.normal(0.0, 1.0, n))
        return scale * np.sqrt(rng.chisquare(3, n)), scale * np.sqrt(rng.chisquare(3, n))
    return rng.lognormal(-0.5, 1.0, n), rng.lognormal(-0.02, 0.2, n)


@pytest.mark.parametrize("n", [3, 5])
@pytest.mark.parametrize("kind", ["spread", "skewed"])
def test_below_six_paired_items_a_true_ratio_of_1_is_never_judged_as_the_paper_says(n, kind):
    """Below 6 pairs no interval reaches 95 % without assuming the errors' distribution (5 items all on one
    side: scipy's sign test p = 0.0625): the claim has no interval and says "too few items to tell". The
    t-interval of the paired differences, the assumption-bound alternative, would say "as the paper says" of
    this skewed true ratio of 1 far more often than 2.5 % (~13–18 % measured), so the rule matters."""
    rng = np.random.default_rng(41 + n)
    replications, says, t_says = 200, 0, 0
    t = stats.t.ppf(0.975, n - 1)
    for _ in range(replications):
        perspective, projective = null_pairs(rng, n, kind)
        verdict = find_verdict(claim_rows(perspective, projective, np.full(n, 0.5)), seed=1)
        (claim,) = verdict.claims
        assert claim.ratio == pytest.approx(projective.mean() / perspective.mean(), rel=1e-12)
        assert claim.ratio_low is claim.ratio_high is None and claim.perspective_low is None
        assert claim.projective_efficiency_low is None and f"only {n} paired items" in claim.interval_note
        says += "as the paper says" in verdict.paragraph or "contrary to the paper" in verdict.paragraph
        assert "too few items to tell: below 6 paired items" in verdict.sentences[0], verdict.sentences[0]
        difference = projective - perspective
        t_says += difference.mean() - t * difference.std(ddof=1) / math.sqrt(n) > 0
    assert says / replications <= 0.05
    if kind == "skewed":
        assert t_says / replications > 0.08


def test_six_paired_items_get_an_interval_and_five_do_not_however_clear_the_ratio():
    """The threshold is the comparison's (eval/bootstrap.FEWEST_ITEMS): ten times the error on every item is
    "as the paper says" from 6 items; at 5 it is too few to tell, and the sentence says why."""
    rng = np.random.default_rng(43)
    for n, judged in ((5, "too few items to tell"), (6, "as the paper says")):
        perspective = rng.gamma(4.0, 0.01, n)
        projective = 10 * perspective * rng.lognormal(0.0, 0.1, n)
        verdict = find_verdict(claim_rows(perspective, projective, np.full(n, 0.02)), seed=2)
        (claim,) = verdict.claims
        assert judged in verdict.sentences[0], verdict.sentences[0]
        (detail,) = [s for s in verdict.details if s.startswith("On the 4 corners with sb,")]
        if n == 5:
            assert claim.ratio_low is None and "95 % CI" not in verdict.sentences[0]
            assert detail.endswith("; too few items to tell: " + claim.interval_note + ".")
            assert "sign test only p = 0.062" in detail  # 2 · 0.5⁵
            assert "too few items for an interval" in verdict_figure(verdict)
        else:
            assert 1 < claim.ratio_low < claim.ratio < claim.ratio_high and "95 % CI" in verdict.sentences[0]


def test_an_estimator_above_the_bound_on_fewer_than_six_items_gets_no_interval():
    rows = [row(f"i{k}", "sb", "cv_epnp", "all", 0.1 * (1 + 0.1 * k), 0.02) for k in range(5)]
    rows += [row(f"i{k}", "sb", "cv_epnp", "all", 0.1 * (1 + 0.1 * k), 0.02) for k in range(5, 6)]
    few = find_verdict(rows[:5])
    (text,) = [f.text for f in few.abnormal if f.kind == "above_bound"]
    assert "× the CRLB, above the limit" in text and "95 % CI" not in text
    six = find_verdict(rows)
    (text,) = [f.text for f in six.abnormal if f.kind == "above_bound"]
    assert "95 % CI" in text


def test_isolate_leaves_ordinary_names_alone_and_balances_a_hostile_one():
    assert isolate("classic") == "classic" and isolate(HOSTILE) == HOSTILE and isolate("δθ × é") == "δθ × é"
    assert isolate("a\u202eb") == "\u2068a\u202eb\u2069"
    assert isolate("שלום") == "\u2068שלום\u2069"  # right-to-left letters
    for hostile in ("x\u2069\u202ey", "\u2067open", "\u2069\u2069z\u2066", "a\u202bb\u202c"):
        wrapped = isolate(hostile)
        assert wrapped.replace("\u2068", "").replace("\u2069", "") == hostile.replace("\u2068", "").replace(
            "\u2069", ""
        )
        depth = 0  # every isolate the text opens is closed by the end, and the wrapping is never closed early
        for k, ch in enumerate(wrapped):
            depth += ch in "\u2066\u2067\u2068"
            depth -= ch == "\u2069"
            assert depth >= 1 or k == len(wrapped) - 1, (hostile, wrapped)
        assert depth == 0


def test_a_right_to_left_override_in_a_name_does_not_reach_the_rest_of_the_verdict():
    """A detector "a\u202eb" (and an item and reason) are each wrapped in U+2068 … U+2069; every other
    character of the paragraph is outside the isolates."""
    rng = np.random.default_rng(44)
    perspective, projective = paired_sample(rng, 12)
    rows = claim_rows(perspective, projective, np.full(12, 0.02), detector="a\u202eb")
    rows[0].update(ok=False, reason="r\u202eeason", rot_err_deg=None, item="\u05d0item")
    verdict = find_verdict(rows, seed=3)
    paragraph = " ".join(verdict.sentences + verdict.details)
    assert "\u2068a\u202eb\u2069" in verdict.sentences[0] and "\u2068r\u202eeason\u2069" in paragraph
    assert "\u2068\u05d0item\u2069" in paragraph
    outside = re.sub("\u2068[^\u2069]*\u2069", "", paragraph)
    assert "\u202e" not in outside and "\u05d0" not in outside and "\u2068" not in outside
    plain = find_verdict(claim_rows(perspective, projective, np.full(12, 0.02), detector="ab"), seed=3)
    assert "\u2068" not in plain.paragraph


def test_no_crlb_with_too_few_items_is_its_own_clause_not_glued_to_the_judgement():
    rows = claim_rows([0.01, 0.02, 0.03], [0.1, 0.2, 0.3], [None, None, None])
    verdict = find_verdict(rows)
    (claim_sentence,) = [s for s in verdict.sentences if s.startswith("On the 4 corners the projective")]
    assert "distributed; no CRLB with sb." in claim_sentence
    assert "distributedno" not in verdict.paragraph


def test_pairs_that_all_tie_are_said_to_tie_not_best_and_worst():
    rows = [row(f"i{k}", d, e, "all", 1.0, None) for k in range(4) for d, e in (("sb", "cv_epnp"), ("sb", "cv_ippe"))]
    rows += [row(f"i{k}", "classic", "cv_epnp", "all", 1.0, None) for k in range(4)]
    verdict = find_verdict(rows)
    assert (
        "On the subset all, all 3 detector × estimator pairs tie at 1.0° mean δθ over 4 items, 0 % failed"
        in verdict.paragraph
    )
    assert "Best on" not in verdict.paragraph and "worst:" not in verdict.paragraph
    assert any("all 3 detector × estimator pairs tie" in d for d in verdict.details)


def test_a_claim_without_ground_truth_says_so_not_that_nothing_failed():
    rows = claim_rows([None] * 3, [None] * 3, [0.05] * 3)
    for r in rows:  # succeeded, but no truth to score them against
        r.update(ok=True, reason="", rot_err_deg=None)
    verdict = find_verdict(rows)
    (missing,) = [m for m in verdict.missing if "paper's claim" in m]
    assert "3 perspective and 3 projective results succeeded but have no ground truth" in missing
    assert "none failed" in missing and "items failed" not in missing
