"""Detectors on rendered images: corner order, orientation under any roll, failures with reasons."""

from __future__ import annotations

import numpy as np
import pytest
from _detect_helpers import found_corner_errors

from checkerpose import Camera, Pose, Target
from checkerpose.detect import DETECTORS, Detection, detectors_for, get_detector, why_not_a_detection
from checkerpose.detect.peers import peer_detectors
from checkerpose.projection import project
from checkerpose.render import CheckerScene, RenderSettings
from checkerpose.render.sensor import SensorModel

#: checkerpose's own detectors that take a checker target (the charuco detector takes ChArUco boards only;
#: the peers' detectors, where installed, have their own tests: tests/test_peers.py).
CHECKER_DETECTORS = [name for name in detectors_for("checker") if name not in peer_detectors()]
CHECKER_DETECTOR_FUNCTIONS = {name: DETECTORS[name] for name in CHECKER_DETECTORS}

CAMERA = Camera(800.0, 800.0, 319.5, 239.5, 640, 480)
TARGET = Target(9, 8, 20.0, 20.0)


@pytest.fixture(scope="module")
def scene():
    return CheckerScene(CAMERA, TARGET, RenderSettings(spp=16))


@pytest.mark.parametrize("name", CHECKER_DETECTORS)
@pytest.mark.parametrize("roll", [0.0, 0.4, np.pi / 2 + 0.1, np.pi, -2.0])
def test_corners_come_in_target_order_whatever_the_roll(scene, name, roll):
    """A half-turn of the board must not reverse the order; a wrong order would put corners ~a board away."""
    pose_roll = Pose.from_rvec([0.25, -0.15, roll], [3.0, -2.0, 700.0])
    image = SensorModel.from_names("low", 1.0).apply(scene.render(pose_roll, seed=1), 0)
    truth = project(TARGET.corners(), pose_roll, CAMERA)
    detection = DETECTORS[name](image, TARGET)
    assert detection.status == "ok", detection.reason
    assert detection.corners.shape == (len(truth), 2)
    error = np.linalg.norm(detection.corners - truth, axis=1)
    assert np.max(error) < 0.5, (name, roll, np.max(error))


@pytest.mark.parametrize("name", CHECKER_DETECTORS)
def test_board_half_out_of_view_is_a_reason_not_a_wrong_answer(scene, name):
    pose = Pose.from_rvec([0.1, 0.1, 0.0], [250.0, 0.0, 700.0])  # the right half of the board outside the frame
    image = SensorModel().apply(scene.render(pose, seed=1), 0)
    truth = project(TARGET.corners(), pose, CAMERA)
    detection = DETECTORS[name](image, TARGET)
    assert detection.status in ("not_found", "partial") and detection.reason
    errors = found_corner_errors(detection, truth)
    if detection.status == "partial":
        assert 0 < len(errors) < len(truth)
        assert np.max(errors) < 0.5
    assert not detection


@pytest.mark.parametrize("name", CHECKER_DETECTORS)
def test_no_board_and_bad_images(name):
    blank = np.full((120, 160), 128, dtype=np.uint8)
    detection = DETECTORS[name](blank, TARGET)
    assert detection.status == "not_found" and detection.reason
    assert np.all(np.isnan(detection.corners)) and not detection.found.any()
    with pytest.raises(ValueError, match="expected a grey image"):
        DETECTORS[name](np.zeros(10), TARGET)
    with pytest.raises(ValueError, match="finite image"):
        DETECTORS[name](np.full((20, 20), np.nan), TARGET)


@pytest.mark.parametrize("name", CHECKER_DETECTORS)
def test_a_colour_image_is_detected_as_its_grey(scene, name):
    """Three or four equal channels (BGR, BGRA) of uint8 or uint16: the grey image's corners, bit for bit."""
    pose = Pose.from_rvec([0.25, -0.15, 0.3], [3.0, -2.0, 700.0])
    grey16 = SensorModel.from_names("low", 1.0).apply(scene.render(pose, seed=4), 0)
    grey8 = SensorModel.from_names("low", 1.0, bits=8).apply(scene.render(pose, seed=4), 0).astype(np.uint8)
    for grey in (grey16, grey8):
        expected = DETECTORS[name](grey, TARGET)
        assert expected.status == "ok", expected.reason
        for channels in (3, 4):
            colour = np.repeat(grey[..., None], channels, axis=2)
            detection = DETECTORS[name](colour, TARGET)
            assert detection.status == "ok", (grey.dtype, channels, detection.reason)
            assert np.array_equal(detection.corners, expected.corners)


def test_user_detector_by_module_function():
    assert get_detector("checkerpose.detect.classic:classic") is DETECTORS["classic"]
    with pytest.raises(ValueError, match="unknown detector"):
        get_detector("nope")
    with pytest.raises(ValueError, match="status"):
        Detection(np.zeros((1, 2)), "maybe")


def test_a_corner_in_the_wrong_slot_or_off_the_corner_is_not_found(scene):
    """The shared verification on a true grid with planted mistakes: each planted corner, and only it, fails."""
    from checkerpose.detect._detection import as_grey_float
    from checkerpose.detect._verify import verify_corners

    pose = Pose.from_rvec([0.3, -0.2, 0.4], [5.0, 0.0, 700.0])
    image = as_grey_float(SensorModel.from_names("low", 1.0).apply(scene.render(pose, seed=3), 0))
    truth = project(TARGET.corners(), pose, CAMERA)  # the exact corners, independent of any detector
    verified, reason = verify_corners(image, truth, TARGET)
    assert verified.all(), reason
    cols, _ = TARGET.pattern
    planted = truth.copy()
    planted[10] = truth[11]  # taken from its neighbour: a real corner, wrong slot (opposite colours)
    planted[30] = truth[30 + 2 * cols]  # two rows down: a real corner of the same colours, wrong slot
    planted[45] = truth[45] + [1.5, -1.0]  # 1.8 px off the corner
    verified, reason = verify_corners(image, planted, TARGET)
    assert not verified[[10, 30, 45]].any(), reason
    assert verified.sum() >= len(truth) - 3 - 4  # at most the planted ones and a few neighbours of the jump
    assert reason


def test_a_blurred_board_is_never_ok_with_far_corners(scene):
    """σ = 6 px on the small preset's poses (seed 11, items 1 and 8): the old classic said ok with
    corners 1.9–8.3 px off, the old sb ok with 1.5 px; every reported corner must be within 1 px."""
    import dataclasses

    from checkerpose.eval.config import load
    from checkerpose.eval.sampling import item_pose

    config = dataclasses.replace(load("dataset", "small"), seed=11)
    assert config.camera.K.tolist() == CAMERA.K.tolist() and config.target == TARGET  # the fixture's scene
    for index in (1, 8):
        pose = item_pose(config, index)
        truth = project(TARGET.corners(), pose, CAMERA)
        radiance = scene.render(pose, seed=index)
        for seed in range(2):
            image = SensorModel.from_names("low", 6.0).apply(radiance, seed)
            refused_for_blur = 0
            for name, detector in CHECKER_DETECTOR_FUNCTIONS.items():
                detection = detector(image, TARGET)
                errors = found_corner_errors(detection, truth)
                assert np.all(errors < 1.0), (name, index, seed, detection.status, errors.max(initial=0.0))
                if detection.status != "ok":
                    assert detection.reason
                    refused_for_blur += "blurred beyond 0.2 of the corner spacing" in detection.reason
            # the verification ran and named the blur, not a detector that merely failed to find the board
            assert refused_for_blur >= 1, (index, seed)


def test_a_grid_on_a_larger_checker_pattern_is_never_found():
    """A 10 × 9-corner pattern photographed, any 8 × 7 window of its true corners reported for the 9 × 8
    board: colours and geometry are consistent (a shift by whole rows keeps both), only the outline —
    X-junctions where the board's white quiet zone should be — gives it away. Every window is not found."""
    from checkerpose.detect import oriented_detection
    from checkerpose.detect._detection import as_grey_float

    larger = Target(11, 10, 20.0, 20.0)
    pose = Pose.from_rvec([0.3, -0.2, 0.4], [5.0, 0.0, 800.0])
    image = as_grey_float(
        SensorModel.from_names("low", 1.0).apply(
            CheckerScene(CAMERA, larger, RenderSettings(spp=16)).render(pose, seed=3), 0
        )
    )
    (big_cols, big_rows), (cols, rows) = larger.pattern, TARGET.pattern
    truth = project(larger.corners(), pose, CAMERA).reshape(big_rows, big_cols, 2)  # exact, no detector
    for dj in range(big_rows - rows + 1):
        for di in range(big_cols - cols + 1):
            window = truth[dj : dj + rows, di : di + cols].reshape(-1, 2)
            detection = oriented_detection(image, window, TARGET, "planted")
            assert detection.status == "not_found" and not detection.found.any(), (di, dj, detection.status)
            assert detection.reason
    # the control: the board itself, photographed alone at the same pose, is found whole
    alone = as_grey_float(
        SensorModel.from_names("low", 1.0).apply(
            CheckerScene(CAMERA, TARGET, RenderSettings(spp=16)).render(pose, seed=3), 0
        )
    )
    detection = oriented_detection(alone, project(TARGET.corners(), pose, CAMERA), TARGET, "planted")
    assert detection.status == "ok", detection.reason


def test_local_homography_predictions_are_exact_and_refuse_an_undetermined_neighbourhood():
    """The grid check's predictions against an analytic homography (no image, no detector): every
    slot left out, and every slot of the outline ring, is where H puts it; a neighbourhood of four
    collinear corners and one more leaves the homography free and predicts nothing."""
    from checkerpose.detect._verify import _outline_ring, grid_indices, local_predictions

    H = np.array([[31.0, 4.0, 120.0], [-2.5, 24.0, 90.0], [0.012, -0.006, 1.0]])

    def apply(slots):
        homogeneous = np.column_stack([slots, np.ones(len(slots))]) @ H.T
        return homogeneous[:, :2] / homogeneous[:, 2:]

    pattern = (7, 6)
    indices = grid_indices(pattern)
    corners = apply(indices)
    usable = np.ones(len(corners), bool)
    for slots in (indices.astype(int), _outline_ring(pattern)):
        predicted = local_predictions(corners, pattern, usable, slots, min_points=4)
        assert np.all(np.isfinite(predicted))
        np.testing.assert_allclose(predicted, apply(slots.astype(float)), atol=1e-6)
    cols, _ = pattern
    column = indices[:, 0] == 3
    usable = column | (np.arange(len(corners)) == 2 * cols + 4)  # column 3 whole, and (4, 2)
    predicted = local_predictions(corners, pattern, usable, np.array([[4, 3], [5, 2]]), min_points=4)
    assert np.all(np.isnan(predicted))


def test_the_x_junction_fit_recovers_an_analytic_corner():
    """The model written out with scipy's erf (oblique lines, blur, a ramp, noise-free) and started
    0.5 px and 6° off: the compiled fit lands on the true corner, blur and contrast."""
    from scipy.special import erf

    from checkerpose.detect._xcorner import fit_xcorners

    corner, angles, sigma, a, b, ramp = np.array([30.3, 29.6]), np.array([0.2, 1.9]), 1.7, 0.5, 0.4, 0.002
    y, x = np.mgrid[0:60, 0:60].astype(np.float64)
    t = [
        (-np.sin(angle) * (x - corner[0]) + np.cos(angle) * (y - corner[1])) / (np.sqrt(2) * sigma) for angle in angles
    ]
    image = a + b * erf(t[0]) * erf(t[1]) + ramp * x
    start = angles + np.radians(6.0)
    directions = np.stack([np.cos(start), np.sin(start)], axis=1)[None]
    fit = fit_xcorners(image, (corner + [0.4, -0.3])[None], directions, np.array([10.0]))
    np.testing.assert_allclose(fit.corners[0], corner, atol=1e-3)
    assert abs(fit.sigma[0] - sigma) < 1e-3 and abs(fit.contrast[0] - b) < 1e-3
    assert fit.residual_rms[0] < 1e-4


SMALL = Target(5, 4, 10.0)  # 4 × 3 = 12 inner corners
_CORNERS = np.arange(24, dtype=float).reshape(12, 2)
_SOME = np.arange(12) % 2 == 0


def _bypassing_checks(**fields):
    """A Detection with fields set after its own checks ran (what a careless plugin can return)."""
    detection = Detection(_CORNERS.copy(), "ok")
    for name, value in fields.items():
        object.__setattr__(detection, name, value)
    return detection


@pytest.mark.parametrize(
    "value, problem",
    [
        ("corners", "returned str, expected a checkerpose.detect.Detection"),
        (Detection(_CORNERS[:11], "ok"), "returned corners of shape (11, 2), expected (12, 2) for a 5×4 board"),
        (
            _bypassing_checks(corners=_CORNERS.astype(str)),
            "returned corners of dtype <U32, expected real numbers (pixels)",
        ),
        (
            _bypassing_checks(corners=_CORNERS.astype(complex)),
            "returned corners of dtype complex128, expected real numbers (pixels)",
        ),
        (
            Detection(_CORNERS, "ok", found=_SOME.astype(int)),
            "returned found of shape (12,) (int64), expected (12,) booleans",
        ),
        (
            Detection(_CORNERS, "partial", found=_SOME[:6]),
            "returned found of shape (6,) (bool), expected (12,) booleans",
        ),
        (
            Detection(np.where(_SOME[:, None], np.nan, _CORNERS), "partial", found=np.ones(12, bool)),
            "returned NaN or inf for corners marked found",
        ),
        (
            Detection(np.where(_SOME[:, None], _CORNERS, np.nan), "ok", found=_SOME),
            "returned status ok with 6 corners not found",
        ),
    ],
)
def test_why_not_a_detection_names_each_problem(value, problem):
    assert why_not_a_detection(value, SMALL) == problem


@pytest.mark.parametrize(
    "value",
    [
        Detection(_CORNERS, "ok"),
        Detection(_CORNERS.astype(np.float32), "ok"),
        Detection(np.where(_SOME[:, None], _CORNERS, np.nan), "partial", "half hidden", _SOME),
        Detection.not_found(12, "no board", "x"),
    ],
)
def test_a_valid_detection_has_no_problem(value):
    assert why_not_a_detection(value, SMALL) == ""


@pytest.mark.parametrize("name", CHECKER_DETECTORS)
def test_every_detectors_own_result_is_valid(scene, name):
    pose = Pose.from_rvec([0.25, -0.15, 0.3], [3.0, -2.0, 700.0])
    image = SensorModel.from_names("low", 1.0).apply(scene.render(pose, seed=1), 0)
    detection = DETECTORS[name](image, TARGET)
    assert detection.status == "ok" and why_not_a_detection(detection, TARGET) == ""


@pytest.mark.parametrize("name", ["classic", "sb", "skimage"])
def test_a_checker_detector_refuses_a_charuco_board_and_opencvs_a_board_too_small_for_its_search(name):
    """Hand-stated limits: the checker detectors read checkers only; OpenCV's chessboard searches (classic, sb)
    take at least 3 × 3 inner corners — a 3 × 4-square board has 2 × 3."""
    image = np.full((120, 160), 128, np.uint8)
    charuco = Target(5, 4, 20.0, 0.0, "charuco", 12.0, "DICT_4X4_50")
    with pytest.raises(ValueError, match=rf"expected a checker target for the {name} detector, found kind 'charuco'"):
        DETECTORS[name](image, charuco)
    if name != "skimage":
        with pytest.raises(ValueError, match=r"at least 3 × 3 inner corners .* found 2 × 3 \(3 × 4 squares\)"):
            DETECTORS[name](image, Target(3, 4, 20.0))
