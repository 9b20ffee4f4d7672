"""The report's views of outlier injection (inliers kept and rejected), partial views (error against the
fraction of corners seen) and symmetric boards — every number against one computed by hand here."""

from __future__ import annotations

import json
import re
from collections import Counter
from html.parser import HTMLParser
from typing import ClassVar

import pytest
from _helpers import html_tables, write_table

from checkerpose.eval import results as results_module
from checkerpose.eval.report import build_report
from checkerpose.eval.report_files import ReportError
from checkerpose.eval.report_views import (
    inlier_counts,
    inlier_groups,
    short_of_perfect,
    symmetric_sentence,
    visibility_bins,
)
from checkerpose.eval.results import read_results, write_results
from checkerpose.eval.verdict import find_verdict

#: The columns issue 13 added; a results file written before them lacks them all.
NEW_COLUMNS = (
    "n_outliers",
    "n_inliers",
    "inlier_precision",
    "inlier_recall",
    "fraction_seen",
    "fraction_visible",
    "symmetric",
)


def row(item, estimator, subset="all", detector="sb", ok=True, rot=0.07, crlb=0.065, n_points=48, **columns):
    """A result row as `run` writes it (unset columns empty)."""
    return {
        "item": item,
        "detector": detector,
        "estimator": estimator,
        "subset": subset,
        "n_points": n_points,
        "ok": ok,
        "reason": "" if ok else "constructed failure",
        "rot_err_deg": rot if ok else None,
        "trans_err_mm": 0.1 if ok else None,
        "crlb_rot_deg": crlb,
        "corner_sigma_px": 0.2,
        "corner_rms_px": 0.28,
        "tilt_deg": 30.0,
        "distance_mm": 700.0,
        "image": f"{item}.png",
        **columns,
    }


def robust(item, kept_true, kept_outliers, n_points=48, n_outliers=10, **columns):
    """A robust estimator's row: of ``n_points`` (``n_outliers`` moved) it kept ``kept_true`` true inliers and
    ``kept_outliers`` outliers."""
    kept = kept_true + kept_outliers
    return row(
        item,
        "ransac",
        n_points=n_points,
        n_outliers=n_outliers,
        n_inliers=kept,
        inlier_precision=kept_true / kept if kept else None,
        inlier_recall=kept_true / (n_points - n_outliers),
        **columns,
    )


def outlier_rows():
    """Three items × (ransac, perspective) on all 48 corners with 10 moved: ransac keeps everything right on
    item 0, one true inlier lost and one outlier kept on item 1, fails on item 2 (no inliers reported);
    perspective uses every point."""
    return [
        robust("000", 38, 0, rot=0.07),
        robust("001", 37, 1, rot=0.09),
        row("002", "ransac", ok=False, n_outliers=10),
        row("000", "perspective", rot=1.6, n_outliers=10),
        row("001", "perspective", rot=1.8, n_outliers=10),
        row("002", "perspective", rot=2.0, n_outliers=10),
    ]


# ----------------------------------------------------------------------------------------------- the numbers


def test_inlier_counts_are_derived_from_the_columns():
    assert inlier_counts(robust("a", 37, 1)) == (38, 37, 10, 9)
    assert inlier_counts(robust("a", 0, 0)) == (38, 0, 10, 10)  # nothing kept: no precision, recall 0
    assert inlier_counts(row("a", "perspective", n_outliers=10)) is None  # uses every point
    assert inlier_counts(row("a", "ransac")) is None  # no injection


@pytest.mark.parametrize(
    "columns, words",
    [
        ({"inlier_recall": 0.5, "inlier_precision": 1.0, "n_inliers": 10}, "precision × n_inliers"),
        ({"inlier_recall": 0.123}, "not a whole number"),
        ({"n_inliers": None}, "expected n_inliers"),
        ({"n_outliers": 60}, "n_outliers ≤ n_points"),
        ({"inlier_recall": 1.0, "inlier_precision": None, "n_inliers": 30}, "30 kept of which 38"),
    ],
)
def test_an_inlier_row_whose_columns_disagree_is_an_error_naming_it(columns, words):
    bad = {**robust("007", 38, 0), **columns}
    with pytest.raises(ReportError, match="item '007', detector 'sb', estimator 'ransac', subset 'all'") as caught:
        inlier_counts(bad)
    assert words in str(caught.value)


def test_the_inlier_groups_hold_the_hand_computed_means_counts_and_failures():
    groups = {g.estimator: g for g in inlier_groups(outlier_rows())}
    ransac, perspective = groups["ransac"], groups["perspective"]
    assert (ransac.n, ransac.failures, ransac.rated, ransac.robust) == (3, 1, 2, True)
    assert ransac.mean_precision == pytest.approx((1 + 37 / 38) / 2, abs=1e-12)
    assert ransac.mean_recall == pytest.approx((1 + 37 / 38) / 2, abs=1e-12)
    assert (ransac.true_inliers_kept, ransac.true_inliers) == (75, 76)
    assert (ransac.outliers_rejected, ransac.outliers) == (19, 20)
    assert ransac.recall == pytest.approx(75 / 76) and ransac.precision == pytest.approx(75 / 76)
    assert ransac.mean_rot_err_deg == pytest.approx(0.08) and ransac.efficiency == pytest.approx(0.08 / 0.065)
    assert ransac.worst == "002"  # the failed item
    assert not perspective.robust and perspective.mean_precision is None and perspective.failures == 0
    assert perspective.mean_rot_err_deg == pytest.approx(1.8) and perspective.efficiency == pytest.approx(1.8 / 0.065)
    assert perspective.worst == "002"  # the largest δθ / CRLB
    assert [g.estimator for g in short_of_perfect(groups.values())] == ["ransac"]


def test_the_worst_robust_item_is_the_one_with_most_points_misclassified_when_none_failed():
    rows = [robust("000", 38, 0, rot=0.5), robust("001", 36, 1, rot=0.06), robust("002", 37, 0, rot=0.07)]
    (group,) = inlier_groups(rows)
    assert group.worst == "001"  # 3 misclassified, though its δθ is the smallest


def fraction_rows():
    """Detections as `run` scores them (perspective and ransac; church only on three points). With truth
    (``fraction_visible``: share of the corners in view) — a partial view gives only ``visible`` rows, a
    detection failure one row without estimator or subset and ``fraction_seen`` 0.0:

    - 000 whole board in view and found (1.0, 1.0): both estimators on all, church on three;
    - 001 0.85 in view, 0.8 found: both on visible, ransac failed;
    - 002 0.625 in view, 0.6 found; 003 0.55 in view and found: both on visible;
    - 004 0.2 in view, 0.1 found: too few corners for any estimator, only a failed outer4 row;
    - 005 0.9 in view, board not found (0.0 found);
    - 006 0.3 in view and found: only perspective scored it (ransac takes not so few points).

    Without truth (photographs, ``fraction_visible`` empty): p00 whole board found, p01 0.7 found (both
    estimators), p02 board not found (0.0: unbinned, never "0 % seen").
    """
    outer4 = "subset outer4 incomplete: 3 of 4 corners found"
    not_found = "cv2.findChessboardCorners found no complete board"
    return [
        row("000", "perspective", rot=0.10, crlb=0.05, fraction_seen=1.0, fraction_visible=1.0),
        row("000", "ransac", rot=0.20, crlb=0.05, fraction_seen=1.0, fraction_visible=1.0),
        row("000", "church", "three", rot=0.9, crlb=0.3, n_points=3, fraction_seen=1.0, fraction_visible=1.0),
        row("001", "perspective", "visible", rot=0.3, crlb=0.1, n_points=38, fraction_seen=0.8, fraction_visible=0.85),
        row("001", "ransac", "visible", ok=False, n_points=38, fraction_seen=0.8, fraction_visible=0.85),
        row("002", "perspective", "visible", rot=0.4, crlb=0.2, n_points=29, fraction_seen=0.6, fraction_visible=0.625),
        row("002", "ransac", "visible", rot=0.5, crlb=0.2, n_points=29, fraction_seen=0.6, fraction_visible=0.625),
        row("003", "perspective", "visible", rot=0.6, crlb=0.2, n_points=26, fraction_seen=0.55, fraction_visible=0.55),
        row("003", "ransac", "visible", rot=0.7, crlb=0.3, n_points=26, fraction_seen=0.55, fraction_visible=0.55),
        {**row("004", "", "outer4", ok=False, n_points=3, fraction_seen=0.1, fraction_visible=0.2), "reason": outer4},
        {
            **row("005", "", "", ok=False, n_points=0, fraction_seen=0.0, fraction_visible=0.9),
            "reason": not_found,
            "detect_status": "not_found",
        },
        row("006", "perspective", "visible", rot=1.0, crlb=0.4, n_points=14, fraction_seen=0.3, fraction_visible=0.3),
        row("p00", "perspective", rot=0.1, crlb=0.05, fraction_seen=1.0),
        row("p00", "ransac", rot=0.1, crlb=0.05, fraction_seen=1.0),
        row("p01", "perspective", "visible", rot=0.2, crlb=0.1, n_points=34, fraction_seen=0.7),
        row("p01", "ransac", "visible", rot=0.3, crlb=0.1, n_points=34, fraction_seen=0.7),
        {
            **row("p02", "", "", ok=False, n_points=0, fraction_seen=0.0),
            "reason": not_found,
            "detect_status": "not_found",
        },
    ]


def test_visibility_bins_count_each_detection_once_per_estimator_in_the_bin_of_what_is_in_view():
    found = visibility_bins(fraction_rows())
    bins = {(b.estimator, b.basis, b.label): b for b in found.bins}
    every = {"0–25 %", "25–50 %", "50–75 %", "75–<100 %", "100 %"}
    # church (three points only) is not in the view; ransac did not run on 006's 14 corners (25–50 %)
    assert set(bins) == (
        {("perspective", "in view", label) for label in every}
        | {("ransac", "in view", label) for label in every - {"25–50 %"}}
        | {(estimator, "found", label) for estimator in ("perspective", "ransac") for label in ("50–75 %", "100 %")}
    )
    assert (found.unbinned, found.not_run) == (1, 1)  # p02: no truth and no corner found; ransac on 006
    half = bins[("perspective", "in view", "50–75 %")]
    assert (half.n, half.failures) == (2, 0)
    assert half.mean_fraction_visible == pytest.approx((0.625 + 0.55) / 2)
    assert half.mean_fraction_seen == pytest.approx((0.6 + 0.55) / 2)
    assert half.mean_found_of_visible == pytest.approx((0.6 / 0.625 + 1.0) / 2)  # 0.98
    assert half.mean_rot_err_deg == pytest.approx(0.5) and half.efficiency == pytest.approx(0.5 / 0.2)
    ransac_half = bins[("ransac", "in view", "50–75 %")]
    assert ransac_half.efficiency == pytest.approx((0.5 + 0.7) / 2 / ((0.2 + 0.3) / 2))
    assert ransac_half.worst == "002"  # δθ / CRLB 0.5 / 0.2 = 2.5 above 003's 0.7 / 0.3
    # the board 90 % in view that the detector did not find: a failure at 75–<100 %, not in "0–25 %"
    high = bins[("perspective", "in view", "75–<100 %")]
    assert (high.n, high.failures, high.worst) == (2, 1, "005")
    assert high.mean_fraction_visible == pytest.approx((0.85 + 0.9) / 2)
    assert high.mean_fraction_seen == pytest.approx((0.8 + 0.0) / 2)
    assert high.mean_found_of_visible == pytest.approx((0.8 / 0.85 + 0.0) / 2)
    assert high.mean_rot_err_deg == pytest.approx(0.3)
    ransac_high = bins[("ransac", "in view", "75–<100 %")]
    assert (ransac_high.n, ransac_high.failures, ransac_high.worst) == (2, 2, "005")
    few = bins[("perspective", "in view", "0–25 %")]
    assert (few.n, few.failures, few.failure_rate, few.mean_rot_err_deg, few.worst) == (1, 1, 1.0, None, "004")
    assert few.mean_fraction_visible == pytest.approx(0.2) and few.mean_found_of_visible == pytest.approx(0.5)
    whole = bins[("perspective", "in view", "100 %")]
    assert (whole.n, whole.failures, whole.mean_rot_err_deg, whole.mean_fraction_visible) == (1, 0, 0.10, 1.0)
    photo = bins[("perspective", "found", "50–75 %")]
    assert (photo.n, photo.mean_fraction_seen, photo.mean_fraction_visible, photo.mean_found_of_visible) == (
        1,
        0.7,
        None,
        None,
    )
    assert photo.mean_fraction == 0.7 and high.mean_fraction == pytest.approx(0.875)


def test_a_board_not_found_is_never_binned_as_zero_percent_seen():
    """Review B: a not_found detection (fraction_seen 0.0) lands in the bin of what the truth shows, or,
    without truth, in no bin."""
    not_found = {"reason": "not found", "detect_status": "not_found"}
    board = row("b", "perspective", detector="classic", fraction_seen=1.0)
    missed = {**row("a", "", "", detector="classic", ok=False, n_points=0, fraction_seen=0.0), **not_found}
    found = visibility_bins([missed, board])  # no truth: unbinned
    assert found.unbinned == 1 and [(b.label, b.n, b.failures) for b in found.bins] == [("100 %", 1, 0)]
    truth = [{**missed, "fraction_visible": 1.0}, {**board, "fraction_visible": 1.0}]
    (whole,) = visibility_bins(truth).bins  # the truth says the board was in view: a failure there
    assert (whole.label, whole.basis, whole.n, whole.failures, whole.mean_fraction_seen) == (
        "100 %",
        "in view",
        2,
        1,
        0.5,
    )
    assert visibility_bins(truth).unbinned == 0
    # a detector that found no board on any item fails, in the bin of what was in view, for the run's estimators
    partial = [
        {**missed, "fraction_visible": 0.6},
        row("a", "perspective", "visible", detector="charuco", fraction_seen=0.5, fraction_visible=0.6),
    ]
    bins = {(b.detector, b.estimator, b.label): (b.n, b.failures) for b in visibility_bins(partial).bins}
    assert bins == {("classic", "perspective", "50–75 %"): (1, 1), ("charuco", "perspective", "50–75 %"): (1, 0)}


def test_the_visibility_view_appears_only_for_a_board_partly_out_of_view():
    from checkerpose.eval.report_views import has_visibility_view

    missed = {**row("a", "", "", ok=False, n_points=0, fraction_seen=0.0), "detect_status": "not_found"}
    whole = row("b", "perspective", fraction_seen=1.0)
    assert not has_visibility_view([missed, whole])  # a checker run with a blank image: no partial view
    assert not has_visibility_view([{**r, "fraction_visible": 1.0} for r in (missed, whole)])
    # the detector found only some corners of a board wholly in view: no partial view either
    assert not has_visibility_view([row("c", "perspective", "visible", fraction_seen=0.9, fraction_visible=1.0)])
    assert has_visibility_view([{**missed, "fraction_visible": 0.95}])  # the truth: part of it out of view
    assert has_visibility_view([row("c", "perspective", "visible", fraction_seen=0.9)])  # no truth: found some


def test_an_ordinary_checker_run_with_a_blank_image_gives_no_visibility_section(tmp_path):
    """Review B, end to end through scoring: the rows `run` writes for a blank image (board not found) and a
    board found whole, with truth (all in view) and without (a photograph)."""
    import functools

    import cv2
    import numpy as np

    from checkerpose import Camera, Pose, Target
    from checkerpose.eval.items import Item
    from checkerpose.eval.run import call_plugin
    from checkerpose.eval.scoring import score_item
    from checkerpose.projection import project

    camera, target = Camera(400.0, 400.0, 159.5, 119.5, 320, 240), Target(7, 6, 30.0)
    pose = Pose.from_rvec([0.1, 0.1, 0.0], [0.0, 0.0, 450.0])
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((240, 320), 128, np.uint8))
    corners = project(target.corners(), pose, camera)
    call = functools.partial(call_plugin, timeout_s=60.0)
    for visible, fraction_visible in ((None, None), (np.ones(len(corners), bool), 1.0)):
        item = Item(
            "000000", str(tmp_path / "blank.png"), camera, target, pose, corners, source="x.json", visible=visible
        )
        (blank,) = score_item(item, ["classic"], ["perspective"], call).rows
        assert (blank["ok"], blank["estimator"], blank["subset"]) == (False, "", "")
        assert (blank["fraction_seen"], blank["fraction_visible"]) == (0.0, fraction_visible)  # what scoring writes
        whole = row("000001", "perspective", detector="classic", fraction_seen=1.0, fraction_visible=fraction_visible)
        path = tmp_path / f"RESULTS_{fraction_visible}.csv"
        write_results([blank, whole], path)
        html = build_report(path)
        assert 'id="visibility"' not in html and "corners in view" not in html


# ----------------------------------------------------------------------------------------------- the verdict


def test_the_verdict_names_a_robust_estimator_short_of_recall_or_precision():
    verdict = find_verdict(outlier_rows())
    (finding,) = [f for f in verdict.abnormal if f.kind == "inliers"]
    assert (
        "ransac with sb on all failed 1 of 3 rows and on the 2 it scored kept 75 of 76 true inliers (recall 0.9868) "
        "and rejected 19 of 20 outliers (precision 0.9868)" in finding.text
    )
    assert finding.text in verdict.details
    assert any(
        s.startswith("Short on the injected outliers (a failed row, recall below 0.999") for s in verdict.sentences
    )


@pytest.mark.parametrize(
    "kept_true, kept_outliers, flagged",
    [(999, 0, False), (998, 0, True), (1000, 0, False), (1000, 1, True)],
)
def test_the_verdicts_limits_are_recall_0_999_and_precision_1(kept_true, kept_outliers, flagged):
    rows = [robust("000", kept_true, kept_outliers, n_points=1100, n_outliers=100)]
    verdict = find_verdict(rows)
    assert any(f.kind == "inliers" for f in verdict.abnormal) == flagged
    if not flagged:
        assert "every robust estimator scored every row and kept at least 99.9 % of the true inliers" in " ".join(
            verdict.details
        )
        assert not any("recall" in s for s in verdict.sentences)


def test_a_run_without_injection_says_nothing_of_inliers():
    rows = [row("000", "ransac", n_inliers=48), row("000", "perspective")]
    verdict = find_verdict(rows)
    assert not any(f.kind == "inliers" for f in verdict.abnormal)
    assert not any("inlier" in s for s in (*verdict.details, *verdict.sentences))


def four_rows(ransac_ok):
    """Four items × (ransac, perspective) on 48 corners with 10 moved; ransac kept every true inlier and no
    outlier on the items where ``ransac_ok`` says so and failed (no inliers reported) on the others."""
    rows = []
    for k, ok in enumerate(ransac_ok):
        item = f"{k:03d}"
        rows.append(robust(item, 38, 0) if ok else row(item, "ransac", ok=False, n_outliers=10))
        rows.append(row(item, "perspective", rot=1.7, n_outliers=10))
    return rows


def test_a_robust_estimator_failing_every_row_is_still_robust_and_short():
    """Review B: ransac fails all 4 rows (it reports no inliers on any): robust by its name, no inlier figures,
    4 failures, named short of perfect; the method using every point is not."""
    from checkerpose.eval.report import _inlier_view

    rows = four_rows([False] * 4)
    groups = {g.estimator: g for g in inlier_groups(rows)}
    ransac = groups["ransac"]
    assert (ransac.robust, ransac.n, ransac.failures, ransac.rated) == (True, 4, 4, 0)
    assert (ransac.recall, ransac.precision, ransac.true_inliers) == (None, None, 0)
    assert not groups["perspective"].robust
    assert short_of_perfect(groups.values()) == [ransac]
    (finding,) = [f for f in find_verdict(rows).abnormal if f.kind == "inliers"]
    assert "ransac with sb on all failed 4 of 4 rows." in finding.text
    table = {r["estimator"]: [c["text"] for c in r["cells"]] for r in _inlier_view(rows)["table"]}
    assert table["ransac"][:6] == ["4", "100.0%", "no row scored", "–", "–", "–"]
    assert table["perspective"][2] == "uses every point"


def test_a_robust_estimator_failing_half_its_rows_and_perfect_on_the_rest_is_short():
    """Review B: ransac fails 2 of 4 rows, keeps 38 of 38 true inliers and rejects 10 of 10 outliers on each
    of the other 2: recall 76 / 76 = 1 and precision 1, yet short of perfect by its failures."""
    rows = four_rows([True, False, True, False])
    ransac = next(g for g in inlier_groups(rows) if g.estimator == "ransac")
    assert (ransac.robust, ransac.n, ransac.failures, ransac.rated, ransac.failure_rate) == (True, 4, 2, 2, 0.5)
    assert (ransac.true_inliers_kept, ransac.true_inliers, ransac.outliers_rejected, ransac.outliers) == (
        76,
        76,
        20,
        20,
    )
    assert (ransac.recall, ransac.precision) == (1.0, 1.0)
    assert short_of_perfect([ransac]) == [ransac]
    verdict = find_verdict(rows)
    (finding,) = [f for f in verdict.abnormal if f.kind == "inliers"]
    assert (
        "ransac with sb on all failed 2 of 4 rows and on the 2 it scored kept 76 of 76 true inliers (recall 1) and "
        "rejected 20 of 20 outliers (precision 1)" in finding.text
    )
    assert any("1 of 1 robust groups (lowest ransac with sb on all)" in s for s in verdict.sentences)
    # every row scored and perfect: nothing short
    (perfect,) = [g for g in inlier_groups(four_rows([True] * 4)) if g.estimator == "ransac"]
    assert short_of_perfect([perfect]) == []


def test_robustness_is_decided_per_estimator_from_the_data_before_the_name():
    rows = [
        row("000", "mine", ok=False, n_outliers=10),  # unknown, never scored: uses every point
        row("000", "ransac", n_outliers=10),  # a known name, but scored ok without kept points
        row("000", "cv_ransac", ok=False, n_outliers=10),  # a known name, never scored: robust
        robust("000", 38, 0) | {"estimator": "custom"},  # reported kept points: robust
        row("001", "custom", ok=False, n_outliers=10),
    ]
    from checkerpose.eval.report_views import robust_estimators

    assert robust_estimators(rows) == {"cv_ransac", "custom"}
    short = short_of_perfect(inlier_groups(rows))
    assert [(g.estimator, g.failures, g.rated) for g in short] == [("cv_ransac", 1, 0), ("custom", 1, 1)]


def test_the_symmetric_sentence_counts_only_rows_scored():
    rows = [
        row("000", "perspective", symmetric=True),
        row("000", "ransac", ok=False, symmetric=True),  # failed: nothing scored up to symmetry
        row("001", "perspective", symmetric=True),
        row("002", "perspective", symmetric=False),
        row("003", "perspective", ok=False, symmetric=False),
    ]
    assert symmetric_sentence(rows) == (
        "2 of 3 scored result rows (2 items) are of a symmetric board and scored up to the board's symmetry."
    )
    assert symmetric_sentence([row("000", "perspective", ok=False, symmetric=True)]) == ""


# ----------------------------------------------------------------------------------------------- the page


class _Balanced(HTMLParser):
    """Every element closed in order (void elements excepted); ids collected."""

    VOID: ClassVar[set[str]] = {"meta", "br", "img", "input", "hr", "link", "col", "source", "wbr"}

    def __init__(self):
        super().__init__()
        self.stack, self.ids, self.problems = [], [], []

    def handle_starttag(self, tag, attrs):
        self.ids += [value for name, value in attrs if name == "id"]
        if tag not in self.VOID:
            self.stack.append(tag)

    def handle_startendtag(self, tag, attrs):
        self.ids += [value for name, value in attrs if name == "id"]

    def handle_endtag(self, tag):
        if tag in self.VOID:
            return
        if not self.stack or self.stack[-1] != tag:
            self.problems.append(f"</{tag}> closes {self.stack[-1:] or 'nothing'}")
        else:
            self.stack.pop()


def assert_valid_page(html: str) -> None:
    parser = _Balanced()
    parser.feed(html)
    parser.close()
    assert parser.problems == [] and parser.stack == []
    repeated = [name for name, count in Counter(parser.ids).items() if count > 1]
    assert repeated == []
    for target in re.findall(r'href="#([^"]+)"', html):
        assert target in parser.ids, target
    assert "default-src 'none'" in html and "https://" not in html
    assert "http://" not in html.replace("http://www.w3.org", "")


def the_run(tmp_path):
    """One results CSV (as write_results writes it) of a run with injected outliers and partial views, a
    symmetric board's rows among them."""
    rows = outlier_rows()
    for r in rows:
        r.update(fraction_seen=1.0, fraction_visible=1.0, symmetric=r["item"] == "000")
    rows += [{**r, "item": f"v{r['item']}"} for r in fraction_rows()]
    path = tmp_path / "RESULTS.csv"
    write_results(rows, path)
    return path


def montecarlo_document(**ransac) -> dict:
    """A `montecarlo --outliers` JSON: perspective (uses every point) and ransac with its inlier counts."""
    common = {
        "subset": "all",
        "n_points": 48,
        "trials": 1000,
        "mean_attitude_error_deg": 1.7,
        "median_attitude_error_deg": 1.6,
        "p95_attitude_error_deg": 3.0,
        "mean_translation_error_mm": 1.0,
        "crlb_mean_attitude_error_deg": 0.065,
        "efficiency": 26.2,
        "paper_mean_attitude_error_deg": None,
        "outliers_injected": 10_000,
    }
    robust_result = {
        **common,
        "estimator": "ransac",
        "failures": 0,
        "mean_attitude_error_deg": 0.074,
        "efficiency": 1.14,
        "inlier_trials": 1000,
        "mean_inlier_precision": 1.0,
        "mean_inlier_recall": 0.99995,
        "true_inliers_kept": 37_998,
        "true_inliers_total": 38_000,
        "outliers_rejected": 10_000,
        "outliers_total": 10_000,
        **ransac,
    }
    return {
        "schema": "checkerpose.montecarlo/1",
        "scenario": {"name": "outliers48", "sigma_px": 0.37},
        "trials": 1000,
        "seed": 1,
        "outliers": {"fraction": 0.2, "px_min": 5.0, "px_max": 50.0, "seed": 3},
        "results": [{**common, "estimator": "perspective", "failures": 961}, robust_result],
    }


def test_a_montecarlo_file_with_an_inlier_recall_above_1_names_the_key(tmp_path):
    from checkerpose.eval.report import load_montecarlo

    (tmp_path / "mc.json").write_text(json.dumps(montecarlo_document(mean_inlier_recall=1.5)))
    with pytest.raises(ReportError, match=r"results\[1\]\.mean_inlier_recall: expected a fraction in \[0, 1\]"):
        load_montecarlo(tmp_path / "mc.json")
    (tmp_path / "mc.json").write_text(json.dumps(montecarlo_document(true_inliers_kept=2.5)))
    with pytest.raises(ReportError, match=r"results\[1\]\.true_inliers_kept: expected an integer"):
        load_montecarlo(tmp_path / "mc.json")


def test_the_report_of_a_run_with_outliers_and_partial_views_renders_both_views(tmp_path):
    path = the_run(tmp_path)
    (tmp_path / "mc.json").write_text(json.dumps(montecarlo_document()))
    html = build_report(path, tmp_path / "mc.json")
    assert_valid_page(html)
    paper = next(t for t in html_tables(html) if t.section == "paper")
    assert paper.row("ransac")["true inliers kept"] == "37,998 / 38,000"
    assert paper.row("ransac")["outliers rejected"] == "10,000 / 10,000"
    assert float(paper.row("ransac")["mean recall"]) == pytest.approx(0.99995, abs=5e-5)
    assert paper.row("perspective")["mean precision"] == "uses every point"
    assert "Outliers: 0.2 of the points moved 5.0–50.0 px (seed 3)." in html
    for section in ("inliers", "inliers-table", "inliers-figure", "visibility", "visibility-table", "symmetric"):
        assert f'id="{section}"' in html
    tables = {t.section: t for t in html_tables(html)}
    inliers = tables["inliers-finding"]
    assert inliers.header[:9] == [
        "detector",
        "estimator",
        "subset",
        "rows",
        "failed",
        "mean precision",
        "mean recall",
        "true inliers kept",
        "outliers rejected",
    ]
    ransac = dict(zip(inliers.header, next(r for r in inliers.rows if r[1] == "ransac")))
    assert float(ransac["mean precision"]) == pytest.approx((1 + 37 / 38) / 2, abs=5e-5)
    assert float(ransac["mean recall"]) == pytest.approx((1 + 37 / 38) / 2, abs=5e-5)
    assert ransac["true inliers kept"] == "75 / 76" and ransac["outliers rejected"] == "19 / 20"
    assert ransac["failed"] == "33.3%" and ransac["rows"] == "3"
    perspective = dict(zip(inliers.header, next(r for r in inliers.rows if r[1] == "perspective")))
    assert perspective["mean precision"] == "uses every point" and perspective["true inliers kept"] == "–"
    assert float(perspective["δθ / CRLB"]) == pytest.approx(1.8 / 0.065, abs=0.005)
    visibility = tables["visibility-finding"]
    cells = [dict(zip(visibility.header, r)) for r in visibility.rows]

    def cell(estimator, basis, label):
        return next(
            c for c in cells if c["estimator"] == estimator and c["binned by"] == basis and c["corners"] == label
        )

    few = cell("perspective", "in view", "0–25 %")
    assert (few["detections"], few["failed"], few["failure rate"]) == ("1", "1", "100.0%")
    half = cell("perspective", "in view", "50–75 %")
    assert (half["detections"], half["mean found"], half["found of in view"]) == ("2", "57.5 %", "98.0 %")
    assert float(half["δθ / CRLB"]) == 2.5
    high = cell("perspective", "in view", "75–<100 %")  # v001 and v005, the board 90 % in view not found
    assert (high["detections"], high["failed"], high["mean in view"], high["mean found"]) == (
        "2",
        "1",
        "87.5 %",
        "40.0 %",
    )
    whole = cell("perspective", "in view", "100 %")
    assert whole["detections"] == "4"  # the three items with outliers and v000, each wholly in view
    photo = cell("perspective", "found", "50–75 %")
    assert (photo["detections"], photo["mean in view"], photo["mean found"]) == ("1", "–", "70.0 %")
    assert "1 detection without truth that found no corner (no board found) is not binned" in html
    sentence = html[html.index('id="symmetric"') :].split("</p>")[0]
    # item 000's two rows, of the 18 scored ok (5 of the outlier rows, 13 of the partial views')
    assert "2 of 18 scored result rows (1 item) are of a symmetric board" in sentence
    assert "Short on the injected outliers" in html


def test_results_without_the_new_columns_give_no_view_and_no_error(tmp_path):
    """A results file written before issue 13: none of its columns, so no section and no sentence."""
    rows = [{**r, "n_outliers": None} for r in outlier_rows()]
    fields = tuple(c for c in results_module.COLUMNS if c not in NEW_COLUMNS)
    path = write_table(tmp_path / "old.csv", fields, rows)
    assert all(r["n_outliers"] is None and r["fraction_seen"] is None for r in read_results(path))
    html = build_report(path)
    assert_valid_page(html)
    for section in ("inliers", "visibility", "symmetric"):
        assert f'id="{section}"' not in html
    assert "inlier" not in html.lower()


def test_whole_boards_without_outliers_give_no_view():
    rows = [row("000", "perspective", fraction_seen=1.0, symmetric=False)]
    assert visibility_bins(rows).bins and not any(r.get("n_outliers") for r in rows)
    from checkerpose.eval.report_views import has_inlier_view, has_visibility_view

    assert not has_inlier_view(rows) and not has_visibility_view(rows) and symmetric_sentence(rows) == ""


def test_names_from_data_are_escaped_in_the_views_tables_and_figures(tmp_path):
    hostile = '<script>alert("x")</script>$x^$'
    rows = [{**r, "detector": hostile} for r in outlier_rows()]
    rows += [{**r, "item": f"v{r['item']}", "detector": hostile} for r in fraction_rows()]
    write_results(rows, tmp_path / "RESULTS.csv")
    html = build_report(tmp_path / "RESULTS.csv")
    assert_valid_page(html)
    assert 'id="inliers-table"' in html and 'id="visibility-table"' in html
    assert "<script>alert" not in html and "&lt;script&gt;alert(" in html


def test_a_recall_or_precision_just_below_its_limit_never_reads_as_the_limit():
    from checkerpose.eval.report_views import fraction_text

    assert (fraction_text(0.99895, 0.999), fraction_text(0.99999, 1.0), fraction_text(0.5, 0.999)) == (
        "0.99895",
        "0.99999",
        "0.5",
    )
    rows = [robust("000", 19979, 0, n_points=20100, n_outliers=100)]  # recall 19 979 / 20 000 = 0.99895
    (finding,) = [f for f in find_verdict(rows).abnormal if f.kind == "inliers"]
    assert "kept 19,979 of 20,000 true inliers (recall 0.99895)" in finding.text


def test_the_figures_draw_at_most_max_drawn_pairs_and_say_so():
    from checkerpose.eval.figures import svg_context
    from checkerpose.eval.report_views import MAX_DRAWN, inlier_figure, visibility_figure

    detectors = [f"d{k}" for k in range(MAX_DRAWN + 2)]
    rows = [
        {**robust("000", 38, 0, rot=0.07 * (1 + k)), "detector": d, "fraction_seen": 0.6, "subset": "visible"}
        for k, d in enumerate(detectors)
    ]
    with svg_context():
        svg, caption = visibility_figure(visibility_bins(rows).bins)
        assert caption.startswith(f"{MAX_DRAWN} of {MAX_DRAWN + 2} detector × estimator pairs drawn") and "<svg" in svg
        texts = re.findall(r"<text[^>]*>([^<]*)</text>", svg) + re.findall(r"<!-- (.*?) -->", svg)
        assert any("ransac (d8)" in t for t in texts)  # the furthest from the bound is drawn
        assert not any("(d0)" in t or "(d1)" in t for t in texts)  # the two closest to it are left out
        svg, caption = inlier_figure(inlier_groups(rows))
    assert f"each panel draws at most {MAX_DRAWN} groups" in caption
