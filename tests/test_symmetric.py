"""Symmetric boards (both square counts odd, or both even): found by every built-in detector as one of their
labellings, the canonical one; scored against the truth up to the symmetry (eval/symmetry.py).

References, independent of the code under test: the renderer's exact projection of the target's corners,
the labellings as ``Target.labellings()`` defines them, rotations derived by hand, and cv2.solvePnP.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from checkerpose import Camera, Pose, Target
from checkerpose.detect import DETECTORS, Detection, oriented_detection, why_not_a_detection
from checkerpose.detect._detection import as_grey_float
from checkerpose.eval.metrics import attitude_error_deg
from checkerpose.eval.symmetry import (
    attitude_error_up_to_symmetry,
    equivalent_poses,
    labelling_rotations,
    nearest_labelling,
)
from checkerpose.projection import project
from checkerpose.render import CheckerScene, RenderSettings
from checkerpose.render.sensor import SensorModel

CAMERA = Camera(400.0, 400.0, 159.5, 119.5, 320, 240)
#: 9 × 7 squares (OpenCV's 8 × 6 inner corners), 8 × 6 squares (7 × 5), and two square boards: 7 × 7 (odd:
#: four labellings, the quarter turns too) and 8 × 8 (even: two).
TARGETS = {
    "9x7": Target(9, 7, 15.0, 15.0),
    "8x6": Target(8, 6, 17.0, 17.0),
    "7x7": Target(7, 7, 17.0, 17.0),
    "8x8": Target(8, 8, 15.0, 15.0),
}
#: (board, roll about the optical axis in rad, the canonical labelling, derived by hand). The built-ins return
#: the board as nearly upright as its symmetry allows, so a roll near 0 keeps the labels (k = 0), one near a
#: half turn gives the half turn (k = 1: labels i → N − 1 − i) and, on 7 × 7, a roll near +90° the quarter
#: turn of −90° that undoes it (k = 3: np.rot90(grid, −1), see test_each_labelling_is_a_turn_of_the_board).
VIEWS = [
    ("9x7", 0.2, 0),
    ("9x7", np.pi + 0.15, 1),
    ("9x7", -1.1, 0),
    ("8x6", 0.3, 0),
    ("8x6", np.pi - 0.3, 1),
    ("8x6", 2.0, 1),
    ("7x7", np.pi / 2 + 0.25, 3),
    ("7x7", np.pi + 0.3, 1),
    ("8x8", np.pi / 2 + 0.35, 1),
]
#: The built-in detectors (DETECTORS also holds the charuco detector and the peers' where installed).
BUILT_INS = ("classic", "sb", "skimage")
#: Every corner within this distance of the truth corner its label names, px (as tests/test_detect.py).
MAX_ERROR_PX = 0.5


def view_pose(roll: float) -> Pose:
    return Pose.from_rvec([0.25, -0.15, roll], [4.0, -3.0, 380.0])


@pytest.fixture(scope="module")
def images():
    """{(board, roll): (grey float image, truth corners (N, 2) px)}, rendered once (spp 4, low noise, 1 px blur)."""
    rendered = {}
    for board in dict.fromkeys(board for board, _, _ in VIEWS):
        scene = CheckerScene(CAMERA, TARGETS[board], RenderSettings(spp=4))
        for _, roll, _ in (view for view in VIEWS if view[0] == board):
            pose = view_pose(roll)
            radiance = scene.render(pose, seed=1)
            image = as_grey_float(SensorModel.from_names("low", 1.0).apply(radiance, 0))
            rendered[(board, roll)] = (image, project(TARGETS[board].corners(), pose, CAMERA))
    return rendered


def labelling_of(corners: np.ndarray, truth: np.ndarray, target: Target) -> tuple[int, float]:
    """The labelling k of ``target.labellings()`` with corners[i] nearest truth[L_k[i]], and its largest error, px."""
    errors = [np.max(np.linalg.norm(corners - truth[labelling], axis=1)) for labelling in target.labellings()]
    return int(np.argmin(errors)), float(np.min(errors))


@pytest.mark.parametrize(("board", "roll", "canonical"), VIEWS)
def test_every_detector_finds_a_symmetric_board_as_its_canonical_labelling(images, board, roll, canonical):
    target = TARGETS[board]
    image, truth = images[(board, roll)]
    for name in BUILT_INS:
        detector = DETECTORS[name]
        detection = detector(image, target)
        assert detection.status == "ok", (name, detection.reason)
        assert detection.up_to_symmetry
        k, error = labelling_of(detection.corners, truth, target)
        assert error < MAX_ERROR_PX, (name, k, error)
        assert k == canonical, (name, k)
        again = detector(image, target)
        np.testing.assert_array_equal(again.corners, detection.corners)  # deterministic
        relabelled, found, recovered = nearest_labelling(detection.corners, detection.found, truth, target)
        assert recovered == canonical and found.all()
        assert np.max(np.linalg.norm(relabelled - truth, axis=1)) < MAX_ERROR_PX  # the identity against the truth


@pytest.mark.parametrize("board", sorted(TARGETS))
def test_the_labelling_does_not_depend_on_the_order_a_detector_returned(images, board):
    """The true corners handed over in each order a detector may return — any labelling, mirrored, and on a
    square grid transposed — give the same canonical labelling; a mirrored view of the board is never taken."""
    target = TARGETS[board]
    roll, canonical = next((roll, k) for b, roll, k in VIEWS if b == board)
    image, truth = images[(board, roll)]
    cols, rows = target.pattern
    grid = truth.reshape(rows, cols, 2)
    orders = [grid, grid[::-1, ::-1], grid[::-1, :], grid[:, ::-1]]
    if cols == rows:
        orders += [order.transpose(1, 0, 2) for order in orders]
    results = [oriented_detection(image, order.reshape(-1, 2), target, "planted") for order in orders]
    for detection in results:
        assert detection.status == "ok", detection.reason
        np.testing.assert_array_equal(detection.corners, truth[target.labellings()[canonical]])


def test_a_board_of_inverted_colours_is_refused(images):
    """The negative of a 9 × 7 board (top-left square white) matches none of its labellings: not found."""
    target = TARGETS["9x7"]
    image, truth = images[("9x7", 0.2)]
    detection = oriented_detection(1.0 - image, truth, target, "planted")
    assert detection.status == "not_found"
    assert "0 candidate orders fit, expected 2, one per labelling" in detection.reason


def test_an_asymmetric_board_is_labelled_as_before():
    target = Target(9, 8, 12.0, 12.0)
    pose = view_pose(np.pi + 0.2)
    image = SensorModel.from_names("low", 1.0).apply(
        CheckerScene(CAMERA, target, RenderSettings(spp=4)).render(pose, seed=1), 0
    )
    truth = project(target.corners(), pose, CAMERA)
    for name in BUILT_INS:
        detector = DETECTORS[name]
        detection = detector(image, target)
        assert detection.status == "ok" and not detection.up_to_symmetry, (name, detection.reason)
        assert np.max(np.linalg.norm(detection.corners - truth, axis=1)) < MAX_ERROR_PX


# ----------------------------------------------------------------------------------------------- nearest_labelling


@pytest.mark.parametrize("board", sorted(TARGETS))
def test_nearest_labelling_undoes_each_labelling(board):
    """The truth relabelled by each labelling (corner i = truth[L_k[i]]), noisy, some corners missing: k and the
    truth's own order come back."""
    target = TARGETS[board]
    rng = np.random.default_rng(5)
    truth = project(target.corners(), view_pose(0.4), CAMERA)
    for k, labelling in enumerate(target.labellings()):
        found = rng.random(len(truth)) > 0.3
        corners = np.where(found[:, None], truth[labelling] + rng.normal(0, 0.3, truth.shape), np.nan)
        relabelled, relabelled_found, recovered = nearest_labelling(corners, found, truth, target)
        assert recovered == k
        np.testing.assert_array_equal(relabelled_found, found[np.argsort(labelling)])
        assert np.max(np.linalg.norm(relabelled[relabelled_found] - truth[relabelled_found], axis=1)) < 1.5
        assert np.all(np.isnan(relabelled[~relabelled_found]))


def test_nearest_labelling_on_an_asymmetric_board_and_without_comparable_corners():
    target = Target(9, 8, 12.0)
    truth = project(target.corners(), view_pose(0.1), CAMERA)
    found = np.ones(len(truth), bool)
    reversed_corners = truth[::-1].copy()  # a wrong order cannot be "relabelled" on an asymmetric board
    corners, found_out, k = nearest_labelling(reversed_corners, found, truth, target)
    assert k == 0 and np.array_equal(corners, reversed_corners) and found_out.all()
    symmetric = TARGETS["9x7"]
    truth = project(symmetric.corners(), view_pose(0.1), CAMERA)
    nothing = np.full_like(truth, np.nan)
    corners, found_out, k = nearest_labelling(nothing, np.zeros(len(truth), bool), truth, symmetric)
    assert k == 0 and not found_out.any()
    # the truth unknown where the detection was found: not compared, k = 0
    half = np.arange(len(truth)) < len(truth) // 2
    truth_missing = np.where(half[:, None], np.nan, truth)
    _, _, k = nearest_labelling(np.where(half[:, None], truth, np.nan), half, truth_missing, symmetric)
    assert k == 0


def test_nearest_labelling_refuses_wrong_shapes():
    target = TARGETS["9x7"]
    n = len(target.corners())
    good, found = np.zeros((n, 2)), np.ones(n, bool)
    with pytest.raises(ValueError, match=r"expected corners of shape \(48, 2\).*found shape \(47, 2\)"):
        nearest_labelling(good[:-1], found, good, target)
    with pytest.raises(ValueError, match=r"expected truth_corners of shape \(48, 2\).*found shape \(48, 3\)"):
        nearest_labelling(good, found, np.zeros((n, 3)), target)
    with pytest.raises(ValueError, match=r"expected found of shape \(48,\) booleans.*int"):
        nearest_labelling(good, np.ones(n, int), good, target)
    bad = good.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match=r"expected finite corners where found is True.*corner 3"):
        nearest_labelling(bad, found, good, target)


# ----------------------------------------------------------------------------------------------- poses


def test_each_labelling_is_a_turn_of_the_board():
    """By hand: the half turn (i → N − 1 − i) is a turn by 180° about z, diag(−1, −1, 1). On a square grid of n
    corners a side, np.rot90(grid, 1)[r, c] = grid[c, n − 1 − r]: the corner at (x, y) = (c − h, r − h)
    (h = (n − 1)/2) takes the label of (n − 1 − r − h, c − h) = (−y, x), a turn by +90° about z; rot90(−1)
    by −90°."""
    half_turn = np.diag([-1.0, -1.0, 1.0])
    quarter = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    for board in ("9x7", "8x6", "8x8"):
        np.testing.assert_allclose(labelling_rotations(TARGETS[board]), [np.eye(3), half_turn], atol=1e-12)
    np.testing.assert_allclose(
        labelling_rotations(TARGETS["7x7"]), [np.eye(3), half_turn, quarter, quarter.T], atol=1e-12
    )
    np.testing.assert_allclose(labelling_rotations(Target(9, 8, 12.0)), [np.eye(3)], atol=0)


@pytest.mark.parametrize("board", sorted(TARGETS))
def test_equivalent_poses_look_the_same(board):
    """Pose k puts corner i where the pose puts corner L_k[i] (the projection, not our algebra, decides)."""
    target = TARGETS[board]
    pose = view_pose(0.7)
    truth = project(target.corners(), pose, CAMERA)
    poses = equivalent_poses(pose, target)
    assert len(poses) == len(target.labellings())
    for equivalent, labelling in zip(poses, target.labellings(), strict=True):
        np.testing.assert_allclose(project(target.corners(), equivalent, CAMERA), truth[labelling], atol=1e-9)
        np.testing.assert_allclose(equivalent.t, pose.t, atol=1e-12)  # turned through the board's centre
    np.testing.assert_allclose(poses[1].R, pose.R @ np.diag([-1.0, -1.0, 1.0]), atol=1e-12)


def test_attitude_error_up_to_symmetry_against_hand_derived_rotations():
    target = TARGETS["9x7"]
    R_true = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    small = Rotation.from_rotvec(np.radians(0.8) * np.array([0.6, 0.0, 0.8])).as_matrix()  # 0.8° off
    turned = R_true @ np.diag([-1.0, -1.0, 1.0]) @ small
    error, k = attitude_error_up_to_symmetry(R_true, turned, target)
    assert k == 1 and error == pytest.approx(0.8, abs=1e-9)
    assert attitude_error_deg(R_true, turned) > 170.0  # without the symmetry: nearly a half turn
    error, k = attitude_error_up_to_symmetry(R_true, R_true @ small, target)
    assert k == 0 and error == pytest.approx(0.8, abs=1e-9)
    # a square board of odd counts: the quarter turn of +90° about z is labelling 2
    quarter = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    error, k = attitude_error_up_to_symmetry(R_true, R_true @ quarter @ small, TARGETS["7x7"])
    assert k == 2 and error == pytest.approx(0.8, abs=1e-9)
    # an asymmetric board: the ordinary error
    error, k = attitude_error_up_to_symmetry(R_true, turned, Target(9, 8, 12.0))
    assert k == 0 and error == pytest.approx(attitude_error_deg(R_true, turned), abs=1e-12)
    with pytest.raises(ValueError, match=r"expected R_estimated of shape \(3, 3\), found shape \(3,\)"):
        attitude_error_up_to_symmetry(R_true, np.zeros(3), target)


def test_a_pose_from_a_half_turned_detection_is_right_up_to_symmetry(images):
    """cv2.solvePnP on the detection of the half-turned 9 × 7 board, as labelled: the pose of the board turned
    by the detection's labelling, within a fraction of a degree of the truth up to the symmetry."""
    target = TARGETS["9x7"]
    roll = np.pi + 0.15
    image, truth = images[("9x7", roll)]
    detection = DETECTORS["classic"](image, target)
    assert detection.status == "ok", detection.reason
    ok, rvec, tvec = cv2.solvePnP(target.corners(), detection.corners, CAMERA.K, None, flags=cv2.SOLVEPNP_ITERATIVE)
    assert ok
    estimated = Pose.from_rvec(rvec.ravel(), tvec.ravel())
    R_true = view_pose(roll).R
    error, k = attitude_error_up_to_symmetry(R_true, estimated.R, target)
    _, _, detection_k = nearest_labelling(detection.corners, detection.found, truth, target)
    assert k == detection_k == 1
    assert error < 0.5
    assert attitude_error_deg(R_true, estimated.R) > 170.0


def test_a_plugins_detection_says_up_to_symmetry_as_a_bool():
    target = TARGETS["9x7"]
    corners = project(target.corners(), view_pose(0.2), CAMERA)
    assert Detection(corners, "ok").up_to_symmetry is False  # a plugin's Detection as before: the default
    assert why_not_a_detection(Detection(corners, "ok", up_to_symmetry=True), target) == ""
    assert why_not_a_detection(Detection(corners, "ok", up_to_symmetry="yes"), target) == (
        "returned up_to_symmetry 'yes', expected True or False"
    )
