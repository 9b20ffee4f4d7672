"""Camera with lens distortion: projection as cv2.projectPoints / cv2.fisheye.projectPoints, the pose
Jacobian through the lens model against central differences, undistortion back to the pinhole pixels."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from checkerpose import Camera, Pose
from checkerpose.projection import pose_jacobian, project
from checkerpose.rotations import matrix_from_rotation_vector

OPENCV = (-0.28, 0.09, 0.0012, -0.0008, -0.015)
FISHEYE = (0.05, -0.01, 0.004, -0.001)
# OpenCV's 14: rational (k4 k5 k6), thin prism (s1–s4) and a sensor tilted by τx, τy (radians)
TILTED = OPENCV + (0.01, -0.02, 0.003, 0.001, -0.0005, 0.0007, 0.0002, 0.05, -0.03)


def _camera(distortion=OPENCV, model="opencv") -> Camera:
    return Camera(800.0, 805.0, 322.5, 236.0, 640, 480, distortion, model)


def _scene(seed: int = 3):
    rng = np.random.default_rng(seed)
    points = np.column_stack([rng.uniform(-90, 90, (30, 2)), np.zeros(30)])
    pose = Pose(matrix_from_rotation_vector([0.4, -0.25, 0.3]), np.array([12.0, -7.0, 420.0]))
    return points, pose


@pytest.mark.parametrize(
    "model, distortion", [("opencv", OPENCV), ("opencv", OPENCV[:4]), ("opencv", TILTED), ("fisheye", FISHEYE)]
)
def test_projection_is_opencvs(model, distortion):
    camera = _camera(distortion, model)
    points, pose = _scene()
    ours = project(points, pose, camera)
    if model == "opencv":
        theirs = cv2.projectPoints(points, pose.rvec, pose.t, camera.K, camera.dist)[0]
    else:
        theirs = cv2.fisheye.projectPoints(points.reshape(-1, 1, 3), pose.rvec, pose.t, camera.K, camera.dist)[0]
    np.testing.assert_allclose(ours, theirs.reshape(-1, 2), atol=1e-9)


@pytest.mark.parametrize(
    "model, distortion",
    [
        ("opencv", OPENCV + (0.01, -0.02, 0.003, 0.001, -0.0005, 0.0007, 0.0002)),
        ("opencv", TILTED),
        ("fisheye", FISHEYE),
    ],
)
def test_pose_jacobian_matches_central_differences(model, distortion):
    camera = _camera(distortion, model)
    points, pose = _scene(5)
    jacobian = pose_jacobian(points, pose, camera)
    h = 1e-6
    numeric = np.empty_like(jacobian)
    for k in range(6):
        step = np.zeros(6)
        step[k] = h
        shifted = []
        for sign in (1, -1):
            rotation = matrix_from_rotation_vector(sign * step[:3]) @ pose.R
            shifted.append(project(points, Pose(rotation, pose.t + sign * step[3:]), camera).ravel())
        numeric[:, k] = (shifted[0] - shifted[1]) / (2 * h)
    np.testing.assert_allclose(jacobian, numeric, rtol=1e-6, atol=1e-6 * np.abs(numeric).max())


@pytest.mark.parametrize("distortion", [OPENCV, TILTED])
def test_undistort_pixels_returns_the_pinhole_pixels(distortion):
    camera = _camera(distortion)
    points, pose = _scene(7)
    distorted = project(points, pose, camera)
    ideal, ok = camera.undistort_pixels(distorted)
    assert ok.all()
    np.testing.assert_allclose(ideal, project(points, pose, camera.pinhole), atol=1e-9)
    # OpenCV's own inverse, iterated to convergence, agrees
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    theirs = cv2.undistortPoints(
        distorted.reshape(-1, 1, 2), camera.K, camera.dist, R=np.eye(3), P=camera.K, criteria=criteria
    )
    np.testing.assert_allclose(ideal, theirs.reshape(-1, 2), atol=1e-6)


def test_zero_opencv_coefficients_are_no_distortion_but_fisheye_zero_is_a_lens():
    assert not _camera((0.0,) * 5).is_distorted
    assert _camera((0.0,) * 5) == _camera(())
    equidistant = _camera((0.0,) * 4, "fisheye")
    assert equidistant.is_distorted
    x = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    # equidistant: r_d = θ = atan(1) at 45°
    np.testing.assert_allclose(equidistant.project(x)[1, 0], 800.0 * np.pi / 4 + 322.5, atol=1e-12)


@pytest.mark.parametrize(
    "distortion, model, words",
    [
        ((0.1, 0.2, 0.3), "opencv", "found 3"),
        ((0.1,) * 13, "opencv", "found 13"),
        ((0.1, np.nan, 0, 0), "opencv", "finite"),
        ((0.1, 0.1, 0.1, 0.1), "kb", "lens model"),
        ((), "fisheye", "fisheye distortion coefficients"),
        ((0.1,) * 5, "fisheye", "found 5"),
    ],
)
def test_bad_distortion_is_refused_with_what_was_found(distortion, model, words):
    with pytest.raises(ValueError, match=words):
        _camera(distortion, model)


def test_to_dict_names_the_distortion():
    values = _camera().to_dict()
    assert values["dist"] == list(OPENCV) and values["camera_model"] == "opencv"
    assert "dist" not in _camera(()).to_dict()
