"""Scoring in steps: detect, estimate, score — each on made-up plugin answers, against OpenCV's projections.

No image is rendered: the item is a blank image with a known truth (the target projected by
``cv2.projectPoints``), and the "plugins" are answers handed to the steps through their plugin call,
so every figure a step computes is known in advance.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from checkerpose import Camera, Pose, Target
from checkerpose.detect import Detection
from checkerpose.estimate import Estimate, estimator_spec
from checkerpose.eval.crlb import cramer_rao_bound
from checkerpose.eval.items import Item
from checkerpose.eval.results import COLUMNS, PLUGIN_ERROR_PREFIX
from checkerpose.eval.scoring import (
    CRLB_SAMPLES,
    PluginCalls,
    PluginError,
    PluginTimeout,
    detect,
    estimate,
    score,
    score_item,
)
from checkerpose.subsets import SUBSETS, subset_indices

CAMERA = Camera(800.0, 810.0, 319.5, 239.5, 640, 480)
K = np.array([[800.0, 0.0, 319.5], [0.0, 810.0, 239.5], [0.0, 0.0, 1.0]])
TARGET = Target(5, 4, 30.0)  # 4 × 3 = 12 inner corners
RVEC, TVEC = np.array([0.2, -0.1, 0.05]), np.array([10.0, -5.0, 600.0])
TRUTH = Pose.from_rvec(RVEC, TVEC)


def _projected(points: np.ndarray, rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    return cv2.projectPoints(points, rvec, tvec, K, None)[0].reshape(-1, 2)


TRUE_CORNERS = _projected(TARGET.corners(), RVEC, TVEC)


def _item(tmp_path, **change) -> Item:
    image = tmp_path / "a.png"
    cv2.imwrite(str(image), np.zeros((CAMERA.height, CAMERA.width), np.uint8))
    fields = {
        "name": "a",
        "image_path": str(image),
        "camera": CAMERA,
        "target": TARGET,
        "pose": TRUTH,
        "corners": TRUE_CORNERS,
        "source": "a.json",
        **change,
    }
    return Item(**fields)


def _answers(**answers):
    """A plugin call that answers each plugin by name: a value, or an exception it raises."""
    asked = []

    def call(name, function, args):
        asked.append(name)
        answer = answers[name]
        if isinstance(answer, BaseException):
            raise answer
        return answer(*args) if callable(answer) else answer

    call.asked = asked
    return call


def _detection(corners: np.ndarray, found: np.ndarray | None = None, status: str = "ok") -> Detection:
    return Detection(corners, status, found=np.ones(len(corners), bool) if found is None else found)


def _turned(pose: Pose, degrees: float, axis=(0.0, 0.0, 1.0)) -> Pose:
    """``pose`` with its attitude turned by ``degrees`` about ``axis`` of the camera frame (cv2.Rodrigues)."""
    turn = cv2.Rodrigues(np.radians(degrees) * np.asarray(axis))[0]
    return Pose(turn @ pose.R, pose.t)


# ----------------------------------------------------------------------------------------------- detect


def test_detect_measures_the_corners_against_the_truth(tmp_path):
    offsets = np.zeros_like(TRUE_CORNERS)
    offsets[0], offsets[5] = (0.3, -0.4), (0.0, 1.2)  # 0.5 px and 1.2 px off
    found = np.ones(12, bool)
    found[11] = False
    corners = TRUE_CORNERS + offsets
    corners[11] = np.nan
    item = _item(tmp_path)
    result = detect(
        item,
        np.zeros((480, 640), np.uint8),
        "classic",
        PluginCalls(_answers(classic=_detection(corners, found, "partial"))),
    )
    assert result.reason == "" and result.status == "partial"
    rms = math.sqrt((0.5**2 + 1.2**2) / 11)  # over the 11 found corners
    assert result.corner_rms_px == pytest.approx(rms) and result.corner_sigma_px == pytest.approx(rms / math.sqrt(2))
    assert [r["corner"] for r in result.residuals] == list(range(11))
    assert (result.residuals[5]["du"], result.residuals[5]["dv"]) == pytest.approx((0.0, 1.2))
    assert result.residuals[0]["u_true"] == pytest.approx(TRUE_CORNERS[0, 0])


@pytest.mark.parametrize(
    "answer, reason",
    [
        (
            PluginError(f"{PLUGIN_ERROR_PREFIX}classic raised RuntimeError: boom"),
            "plugin error: classic raised RuntimeError: boom",
        ),
        (ValueError("image too small"), "classic: image too small"),
        (np.zeros((12, 2)), f"{PLUGIN_ERROR_PREFIX}classic returned ndarray, expected a checkerpose.detect.Detection"),
        (Detection(np.full((12, 2), np.nan), "not_found", "no board here"), "no board here"),
    ],
)
def test_a_detection_that_gives_nothing_to_estimate_from_says_why(tmp_path, answer, reason):
    result = detect(_item(tmp_path), np.zeros((480, 640), np.uint8), "classic", PluginCalls(_answers(classic=answer)))
    assert result.reason.startswith(reason) and result.residuals == []


def test_a_plugin_that_timed_out_is_not_called_again_on_the_item():
    call = _answers(slow=PluginTimeout(f"{PLUGIN_ERROR_PREFIX}slow did not return within 1 s"))
    calls = PluginCalls(call)
    for expected in (
        "plugin error: slow did not return within 1 s",
        "plugin error: slow not called again on this item: slow did not return within 1 s",
    ):
        with pytest.raises(PluginError) as error:
            calls("slow", print, ())
        assert str(error.value) == expected
    assert call.asked == ["slow"]


# ----------------------------------------------------------------------------------------------- estimate


def _estimate(*poses: Pose, ok: bool = True, reason: str = "") -> Estimate:
    return Estimate(ok=ok, reason=reason, poses=poses, rms=0.0 if ok else None)


def test_the_scored_pose_is_reprojected_by_run_itself(tmp_path):
    obj = TARGET.corners()
    img = TRUE_CORNERS + 0.1  # every corner 0.1 px right and down
    wrong = _turned(TRUTH, 3.0)  # about 3 px off at the corners; the estimate claims 0
    result = estimate(
        estimator_spec("perspective"), obj, img, CAMERA, PluginCalls(_answers(perspective=_estimate(wrong)))
    )
    expected = np.sqrt(np.mean(np.sum((_projected(obj, cv2.Rodrigues(wrong.R)[0], wrong.t) - img) ** 2, axis=1)))
    assert result.ok and result.pose is wrong and result.n_solutions == 1
    assert result.reproj_rms_px == pytest.approx(expected, rel=1e-9) and expected > 1


def test_a_first_pose_behind_the_camera_is_refused_and_no_later_pose_is_scored_in_its_place():
    obj = TARGET.corners()
    behind = Pose(TRUTH.R, -TRUTH.t)  # every target point at z < 0
    spec = estimator_spec("perspective")
    for answer in (_estimate(behind, TRUTH), _estimate(behind)):
        refused = estimate(spec, obj, TRUE_CORNERS, CAMERA, PluginCalls(_answers(perspective=answer)), TRUTH.R)
        assert not refused.ok and refused.pose is None and refused.n_solutions == len(answer.poses)
        assert refused.reason == (
            "perspective's pose puts 12 of 12 target points behind the camera (z ≤ 0): not a solution, not scored"
        )
    # a pose in front first: scored, whatever follows it
    result = estimate(spec, obj, TRUE_CORNERS, CAMERA, PluginCalls(_answers(perspective=_estimate(TRUTH, behind))))
    assert result.ok and result.pose is TRUTH and result.n_solutions == 2


def test_of_several_exact_fits_on_three_points_those_behind_the_camera_are_dropped_first():
    index = TARGET.outer_corner_indices()[:3]
    obj, img = TARGET.corners()[index], TRUE_CORNERS[index]
    behind, far = Pose(TRUTH.R, -TRUTH.t), _turned(TRUTH, 30.0, (1.0, 0.0, 0.0))  # behind: the truth's attitude
    church = estimator_spec("church")
    result = estimate(church, obj, img, CAMERA, PluginCalls(_answers(church=_estimate(behind, far))), TRUTH.R)
    assert result.ok and result.pose is far and result.n_solutions == 2
    refused = estimate(church, obj, img, CAMERA, PluginCalls(_answers(church=_estimate(behind))), TRUTH.R)
    assert (
        not refused.ok
        and refused.pose is None
        and refused.reason
        == ("church's pose puts 3 of 3 target points behind the camera (z ≤ 0): not a solution, not scored")
    )


def test_of_several_exact_fits_on_three_points_the_one_nearest_the_truth_is_scored():
    index = TARGET.outer_corner_indices()[:3]
    obj, img = TARGET.corners()[index], TRUE_CORNERS[index]
    far, near = _turned(TRUTH, 30.0, (1.0, 0.0, 0.0)), _turned(TRUTH, 0.01)
    answer = _estimate(far, near)
    church = estimate(estimator_spec("church"), obj, img, CAMERA, PluginCalls(_answers(church=answer)), TRUTH.R)
    assert church.pose is near and church.n_solutions == 2
    # no truth (a photograph): the estimator's own first
    assert estimate(estimator_spec("church"), obj, img, CAMERA, PluginCalls(_answers(church=answer))).pose is far
    # an estimator that ranks its poses: its first, truth or not
    four = TARGET.outer_corner_indices()
    ranked = estimate(
        estimator_spec("church4"),
        TARGET.corners()[four],
        TRUE_CORNERS[four],
        CAMERA,
        PluginCalls(_answers(church4=answer)),
        TRUTH.R,
    )
    assert ranked.pose is far


@pytest.mark.parametrize(
    "answer, reason, solutions",
    [
        (_estimate(ok=False, reason="degenerate"), "degenerate", 0),
        (_estimate(ok=False), "perspective failed (no reason)", 0),
        (ValueError("points on one line"), "points on one line", None),
        (Estimate(ok=True, poses=()), f"{PLUGIN_ERROR_PREFIX}perspective returned ok=True without a pose", None),
        ("a pose", f"{PLUGIN_ERROR_PREFIX}perspective returned str, expected a checkerpose.estimate.Estimate", None),
    ],
)
def test_an_estimate_that_is_not_scored_says_why(answer, reason, solutions):
    result = estimate(
        estimator_spec("perspective"), TARGET.corners(), TRUE_CORNERS, CAMERA, PluginCalls(_answers(perspective=answer))
    )
    assert not result.ok and result.pose is None and result.reason.startswith(reason)
    assert result.n_solutions == solutions


# ----------------------------------------------------------------------------------------------- score


def test_the_row_holds_the_errors_the_estimated_pose_and_the_agreement(tmp_path):
    item = _item(tmp_path)
    pose = Pose(_turned(TRUTH, 2.0, (0.0, 1.0, 0.0)).R, TRUTH.t + [3.0, 0.0, 4.0])
    result = estimate(
        estimator_spec("projective"),
        TARGET.corners(),
        TRUE_CORNERS,
        CAMERA,
        PluginCalls(_answers(projective=_estimate(pose))),
    )
    detection = detect(
        item, np.zeros((480, 640), np.uint8), "classic", PluginCalls(_answers(classic=_detection(TRUE_CORNERS)))
    )
    reference = _turned(pose, 0.5)
    row = score(item, detection, "all", 12, result, 0.01, reference)
    assert row["rot_err_deg"] == pytest.approx(2.0) and row["trans_err_mm"] == pytest.approx(5.0)
    assert row["trans_err_percent"] == pytest.approx(100 * 5.0 / np.linalg.norm(TVEC))
    assert row["agreement_deg"] == pytest.approx(0.5)
    rvec = cv2.Rodrigues(pose.R)[0].ravel()
    assert [row[f"est_rvec_{a}"] for a in "xyz"] == pytest.approx(rvec)
    assert [row[f"est_t{a}_mm"] for a in "xyz"] == pytest.approx(pose.t)
    assert [row[f"true_rvec_{a}"] for a in "xyz"] == pytest.approx(RVEC)
    assert row["tilt_deg"] == pytest.approx(math.degrees(math.acos(abs(TRUTH.R[2, 2]))))
    assert (row["crlb_rot_deg"], row["n_solutions"], row["detect_status"], row["corner_rms_px"]) == (0.01, 1, "ok", 0.0)


# ----------------------------------------------------------------------------------------------- one item


def test_an_item_gives_one_row_per_subset_and_estimator_that_accepts_its_points(tmp_path):
    item = _item(tmp_path)
    call = _answers(
        classic=_detection(TRUE_CORNERS + 0.05),
        perspective=_estimate(TRUTH),
        church=_estimate(_turned(TRUTH, 0.2)),
        projective=_estimate(_turned(TRUTH, 0.1)),
    )
    scored = score_item(item, ["classic"], ["perspective", "church", "projective"], call)
    kept = {(r["subset"], r["estimator"]): r for r in scored.rows}
    # church takes exactly three points, projective at least four, perspective three or more
    assert sorted(kept) == [
        ("all", "perspective"),
        ("all", "projective"),
        ("outer4", "perspective"),
        ("outer4", "projective"),
        ("three", "church"),
        ("three", "perspective"),
    ]
    assert all(list(row) == list(COLUMNS) for row in scored.rows)
    assert kept[("all", "projective")]["n_points"] == 12 and kept[("three", "church")]["n_points"] == 3
    assert kept[("all", "projective")]["agreement_deg"] == pytest.approx(0.1)
    assert kept[("three", "church")]["rot_err_deg"] == pytest.approx(0.2)
    sigma = math.sqrt(2 * 0.05**2) / math.sqrt(2)
    assert kept[("all", "perspective")]["corner_sigma_px"] == pytest.approx(sigma)
    assert len(scored.corners) == 12


def test_each_rows_bound_is_the_crlb_of_its_points_at_the_measured_sigma(tmp_path):
    """The row's CRLB is the bound of the subset's own target points at the item's true pose and the corner
    noise measured on this detection, the same figure as the bound computed directly at that σ; twice the
    corner offsets, twice the bound."""
    item = _item(tmp_path)
    bounds = {}
    for offset in (0.05, 0.1):  # every corner (offset, offset) px off: σ per coordinate = offset
        call = _answers(classic=_detection(TRUE_CORNERS + offset), perspective=_estimate(TRUTH))
        rows = score_item(item, ["classic"], ["perspective"], call).rows
        bounds[offset] = {row["subset"]: row["crlb_rot_deg"] for row in rows}
        assert [row["corner_sigma_px"] for row in rows] == pytest.approx([offset] * len(rows))
    assert sorted(bounds[0.05]) == sorted(set(SUBSETS) - {"visible"})  # a whole board gives no visible rows
    for subset in sorted(set(SUBSETS) - {"visible"}):
        points = TARGET.corners()[subset_indices(TARGET.corners(), subset)]
        direct = cramer_rao_bound(points, TRUTH, CAMERA, 0.05, samples=CRLB_SAMPLES).mean_attitude_error_deg
        assert bounds[0.05][subset] == pytest.approx(direct, rel=1e-12), subset
        assert bounds[0.1][subset] == pytest.approx(2 * direct, rel=1e-12), subset
    # fewer points, a larger bound
    assert bounds[0.05]["all"] < bounds[0.05]["outer4"] < bounds[0.05]["three"]


def test_rows_carry_the_estimator_as_named_and_the_reference_is_perspective_however_named(tmp_path):
    """A built-in named by its module:function: its rows say so, its plugin calls go by that name, and it is
    still the agreement reference (the same function as ``perspective``)."""
    spelled = "checkerpose.estimate.perspective:perspective"
    call = _answers(
        classic=_detection(TRUE_CORNERS), **{spelled: _estimate(TRUTH)}, projective=_estimate(_turned(TRUTH, 0.1))
    )
    rows = score_item(_item(tmp_path), ["classic"], [spelled, "projective"], call).rows
    assert {row["estimator"] for row in rows} == {spelled, "projective"}
    assert set(call.asked) == {"classic", spelled, "projective"}
    kept = {(r["subset"], r["estimator"]): r for r in rows}
    assert kept[("all", "projective")]["agreement_deg"] == pytest.approx(0.1)
    assert kept[("all", spelled)]["agreement_deg"] == 0.0 and kept[("all", spelled)]["ok"]
    # on three points it is still the several-exact-fits perspective (projective needs four)
    assert kept[("three", spelled)]["n_points"] == 3 and ("three", "projective") not in kept


def test_an_incomplete_subset_and_an_unreadable_image_are_failed_rows(tmp_path):
    found = np.ones(12, bool)
    found[TARGET.outer_corner_indices()[3]] = False  # the bottom-left corner: outer4 incomplete, three whole
    corners = np.where(found[:, None], TRUE_CORNERS, np.nan)
    call = _answers(classic=_detection(corners, found, "partial"), perspective=_estimate(TRUTH))
    rows = score_item(_item(tmp_path), ["classic"], ["perspective"], call).rows
    outer4 = [r for r in rows if r["subset"] == "outer4"]
    assert [(r["estimator"], r["ok"], r["n_points"], r["reason"]) for r in outer4] == [
        ("", False, 3, "subset outer4 incomplete: 3 of 4 corners found")
    ]
    assert {r["subset"] for r in rows if r["ok"]} == {"visible", "three"}  # the 11 corners seen, not all 12
    assert not [r for r in rows if r["subset"] == "all"]  # a partial view is scored as visible, not (also) as all
    assert all(r["fraction_seen"] == pytest.approx(11 / 12) for r in rows)
    missing = _item(tmp_path, image_path=str(tmp_path / "gone.png"))
    rows = score_item(missing, ["classic", "sb"], ["perspective"], call).rows
    assert [(r["detector"], r["ok"], r["reason"]) for r in rows] == [
        ("classic", False, "cannot read image gone.png (missing, truncated or not an image)"),
        ("sb", False, "cannot read image gone.png (missing, truncated or not an image)"),
    ]


def test_a_photograph_without_truth_reports_its_pose_and_no_errors(tmp_path):
    item = _item(tmp_path, pose=None, corners=None, source="camera.json")
    call = _answers(classic=_detection(TRUE_CORNERS), perspective=_estimate(TRUTH))
    rows = [r for r in score_item(item, ["classic"], ["perspective"], call).rows if r["subset"] == "all"]
    assert len(rows) == 1 and rows[0]["ok"] and rows[0]["rot_err_deg"] is None and rows[0]["crlb_rot_deg"] is None
    assert [rows[0][f"est_t{a}_mm"] for a in "xyz"] == pytest.approx(TVEC)
    assert rows[0]["reproj_rms_px"] == pytest.approx(0.0, abs=1e-9) and rows[0]["agreement_deg"] == 0.0


# ----------------------------------------------------------------------------------------------- symmetric boards
SYMMETRIC = Target(5, 5, 30.0)  # both counts odd, a square board: 4 × 4 inner corners, four labellings


@pytest.mark.parametrize("turn", [0, 1, 2, 3])
def test_a_symmetric_boards_detection_is_scored_in_the_labelling_nearest_the_truth(tmp_path, turn):
    """A detector may return any labelling of a symmetric board (here each of its four turns, built by hand from
    the corner grid with np.rot90); the residuals, corner RMS and the pose are measured as if it had returned
    the truth's own labelling, and every row says the board is symmetric."""
    truth = _projected(SYMMETRIC.corners(), RVEC, TVEC)
    grid = np.arange(16).reshape(4, 4)
    relabel = [grid, np.rot90(grid, 2), np.rot90(grid, 1), np.rot90(grid, -1)][turn].ravel()
    seen = truth[relabel] + 0.01  # detected corner i is the truth's corner relabel[i], 0.01 px off
    item = _item(tmp_path, target=SYMMETRIC, corners=truth)
    detection = detect(item, np.zeros((480, 640)), "classic", PluginCalls(_answers(classic=_detection(seen))))
    np.testing.assert_allclose(detection.corners, truth + 0.01, atol=1e-12)
    assert detection.corner_rms_px == pytest.approx(0.01 * math.sqrt(2), rel=1e-9)
    rows = score_item(
        item, ["classic"], ["perspective"], _answers(classic=_detection(seen), perspective=_estimate(TRUTH))
    )
    assert rows.rows and all(row["symmetric"] is True for row in rows.rows)
    assert [r["corner"] for r in rows.corners] == list(range(16))  # residuals in the truth's labelling


def test_an_asymmetric_boards_rows_say_it_is_not_symmetric(tmp_path):
    rows = score_item(
        _item(tmp_path),
        ["classic"],
        ["perspective"],
        _answers(classic=_detection(TRUE_CORNERS), perspective=_estimate(TRUTH)),
    ).rows
    assert rows and all(row["symmetric"] is False for row in rows)


def test_a_symmetric_board_with_a_true_pose_but_no_true_corners_is_scored_up_to_its_symmetry(tmp_path):
    """Without true corners to relabel against, the attitude error is the nearest of the board's equivalent
    poses: an estimate half a turn about the board's normal (R·diag(−1, −1, 1), hand-derived) is 0° off."""
    turned = Pose(TRUTH.R @ np.diag([-1.0, -1.0, 1.0]), TRUTH.t)
    truth = _projected(SYMMETRIC.corners(), RVEC, TVEC)
    item = _item(tmp_path, target=SYMMETRIC, corners=None)
    call = _answers(classic=_detection(truth), perspective=_estimate(turned))
    (row,) = [r for r in score_item(item, ["classic"], ["perspective"], call).rows if r["subset"] == "all"]
    assert row["ok"] and row["rot_err_deg"] == pytest.approx(0.0, abs=1e-9) and row["symmetric"] is True


def test_a_subset_corner_out_of_view_asks_nothing_of_the_detector_and_one_in_view_but_missed_is_its_failure(tmp_path):
    """The truth's ``visible`` decides: the bottom-left corner missed while out of view gives no outer4 row;
    missed while in view, a failed one."""
    found = np.ones(12, bool)
    found[TARGET.outer_corner_indices()[3]] = False
    corners = np.where(found[:, None], TRUE_CORNERS, np.nan)
    call = _answers(classic=_detection(corners, found, "partial"), perspective=_estimate(TRUTH))
    out_of_view = score_item(_item(tmp_path, visible=found.copy()), ["classic"], ["perspective"], call).rows
    assert not [r for r in out_of_view if r["subset"] == "outer4"]
    assert all(r["fraction_visible"] == pytest.approx(11 / 12) for r in out_of_view)
    in_view = score_item(_item(tmp_path, visible=np.ones(12, bool)), ["classic"], ["perspective"], call).rows
    (outer4,) = [r for r in in_view if r["subset"] == "outer4"]
    assert not outer4["ok"] and outer4["reason"] == "subset outer4 incomplete: 3 of 4 corners found"


def test_a_partial_detection_that_missed_corners_in_view_is_an_all_failure_and_its_corners_are_scored(tmp_path):
    """The truth says every corner is in view, the detector found 11 of 12: a failed ``all`` row naming the
    corner missed, and the 11 scored as ``visible``; the same detection of a board whose 12th corner is out of
    view gives no ``all`` row at all."""
    found = np.ones(12, bool)
    found[5] = False  # an inner corner, not one of outer4
    corners = np.where(found[:, None], TRUE_CORNERS, np.nan)
    call = _answers(classic=_detection(corners, found, "partial"), perspective=_estimate(TRUTH))
    rows = score_item(_item(tmp_path, visible=np.ones(12, bool)), ["classic"], ["perspective"], call).rows
    (whole,) = [r for r in rows if r["subset"] == "all"]
    assert not whole["ok"] and "1 of the 12 corners in view not found" in whole["reason"]
    (seen,) = [r for r in rows if r["subset"] == "visible"]
    assert seen["ok"] and seen["n_points"] == 11
    rows = score_item(_item(tmp_path, visible=found.copy()), ["classic"], ["perspective"], call).rows
    assert not [r for r in rows if r["subset"] == "all"] and [r for r in rows if r["subset"] == "visible"]


def test_a_detector_that_declares_its_target_kinds_is_not_called_on_another_kind(tmp_path, monkeypatch):
    """A detector with ``target_kinds`` (every built-in has one) on a board of another kind: a failed row saying
    what it takes, and the detector is never called."""

    def charuco_only(image, target):
        raise AssertionError("called on a checker board")

    charuco_only.target_kinds = ("charuco",)
    from checkerpose.detect import DETECTORS

    monkeypatch.setitem(DETECTORS, "charuco_only", charuco_only)
    item = _item(tmp_path)
    result = detect(item, np.zeros((480, 640)), "charuco_only", PluginCalls(_answers(charuco_only=charuco_only)))
    assert result.reason.startswith("charuco_only: expected a target of kind 'charuco'")
    assert "found kind 'checker'" in result.reason
