"""Every estimator on a camera with lens distortion (estimate/_distortion.py), against OpenCV as the reference.

The views: Horn's setting (f = 18 mm, 8.4 µm pixels, 1280 × 1024, the target normal at 60°) with the
168 mm target at 400 mm, where it fills the image and a strong lens moves its corners up to 11 px; the
image points are ``cv2.projectPoints`` / ``cv2.fisheye.projectPoints`` of the true pose, not checkerpose's
own projection.
"""

from __future__ import annotations

import importlib

import cv2
import numpy as np
import pytest

from checkerpose import Camera, Pose
from checkerpose.estimate import (
    ESTIMATORS,
    _single,
    church,
    perspective,
    perspective_batch,
    projective,
    projective_batch,
)
from checkerpose.rotations import attitude_error, matrix_from_rotation_vector

church_module = importlib.import_module("checkerpose.estimate.church")  # the module, not the function

F_PX = 18.0 / 8.4e-3
LENSES = {
    "opencv": (-0.25, 0.08, 0.001, -0.0005, 0.01),  # k1 k2 p1 p2 k3
    "fisheye": (0.05, -0.02, 0.003, 0.001),  # k1..k4
}
_xs, _ys = np.meshgrid(np.linspace(-84, 84, 8), np.linspace(-84, 84, 6))
GRID = np.column_stack([_xs.ravel(), _ys.ravel()])  # 48 points, mm
CORNERS = [0, 7, 47, 40]  # the square's corners, in order around it
POSE = Pose(matrix_from_rotation_vector([np.radians(60.0), 0.0, 0.0]), [0.0, 0.0, 400.0])


def _camera(model: str, distortion=None) -> Camera:
    return Camera(F_PX, F_PX, 639.5, 511.5, 1280, 1024, distortion=distortion or LENSES[model], model=model)


def _opencv_projection(object_points, pose: Pose, camera: Camera) -> np.ndarray:
    """OpenCV's projection of the target points (N, 2) mm at the pose: the independent reference, px (N, 2)."""
    obj = np.column_stack([object_points, np.zeros(len(object_points))]).reshape(-1, 1, 3)
    rvec = cv2.Rodrigues(np.asarray(pose.R))[0]
    tvec = np.asarray(pose.t, dtype=np.float64).reshape(3, 1)
    if camera.model == "fisheye":
        return cv2.fisheye.projectPoints(obj, rvec, tvec, camera.K, camera.dist)[0].reshape(-1, 2)
    return cv2.projectPoints(obj, rvec, tvec, camera.K, camera.dist)[0].reshape(-1, 2)


def _points_for(function):
    """The points an estimator takes: the first three corners (church), the four (church4), else all 48."""
    return {3: CORNERS[:3], 4: CORNERS}.get(function.exact_points, slice(None))


#: Attitude (rad) to which each method recovers a noise-free pose: every closed form is exact on the points
#: undistorted to 1e-12 (normalised); cv2's ITERATIVE stops at its own Levenberg–Marquardt criteria, as on
#: a pinhole camera (~1e-9 rad here).
EXACT_RAD = {"cv_iterative": 1e-7}


@pytest.mark.parametrize("model", LENSES)
@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_noise_free_distorted_points_give_the_pose(name, model):
    camera = _camera(model)
    function = ESTIMATORS[name]
    index = _points_for(function)
    image = _opencv_projection(GRID, POSE, camera)
    assert np.max(np.abs(image - _opencv_projection(GRID, POSE, camera.pinhole))) > 5.0  # the lens matters here
    estimate = function(GRID[index], image[index], camera)
    assert estimate, estimate.reason
    # of several exact fits (church on three points) the one nearest the truth
    pose = min(estimate.poses, key=lambda p: attitude_error(p.R, POSE.R))
    tolerance = 1e-9 if name == "perspective" else EXACT_RAD.get(name, 1e-8)
    assert attitude_error(pose.R, POSE.R) < tolerance
    assert np.linalg.norm(pose.t - POSE.t) < 400.0 * tolerance * 10
    assert estimate.rms < (1e-4 if name == "cv_iterative" else 1e-9)  # in distorted pixels


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_ignoring_the_lens_is_far_off(name):
    """The same points with the pinhole camera: the estimators' answers are far from the truth (or refused),
    so the noise-free test above can fail."""
    camera = _camera("opencv")
    function = ESTIMATORS[name]
    index = _points_for(function)
    image = _opencv_projection(GRID, POSE, camera)
    estimate = function(GRID[index], image[index], camera.pinhole)
    if estimate:
        assert min(attitude_error(p.R, POSE.R) for p in estimate.poses) > 1e-4 or estimate.rms > 0.5


def _noisy(model: str, sigma: float, seed: int, trials: int | None = None) -> np.ndarray:
    image = _opencv_projection(GRID, POSE, _camera(model))
    shape = image.shape if trials is None else (trials, *image.shape)
    return image + np.random.default_rng(seed).standard_normal(shape) * sigma


def _refine_lm(image: np.ndarray, camera: Camera, pose: Pose) -> Pose:
    """cv2.solvePnPRefineLM on the distorted reprojection error (OpenCV's own model), from ``pose``, to its
    tightest criteria: the independent least-squares reference."""
    obj = np.column_stack([GRID, np.zeros(len(GRID))])
    rvec = cv2.Rodrigues(np.asarray(pose.R))[0]
    tvec = np.asarray(pose.t, dtype=np.float64).reshape(3, 1).copy()
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 200, 1e-15)
    rvec, tvec = cv2.solvePnPRefineLM(obj, image, camera.K, camera.dist, rvec, tvec, criteria)
    return Pose(cv2.Rodrigues(rvec)[0], tvec.ravel())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_perspective_minimises_the_distorted_image_error_as_opencv_does(seed):
    """With noise, perspective's pose is the least-squares pose in distorted pixels: cv2.solvePnPRefineLM with the
    same distCoeffs, from the truth, reaches the same pose to 1e-7 rad (OpenCV's LM stops at its own criteria,
    ~1e-8 rad); the pose that only undistorts (the pinhole method on undistorted points) is over 10 times that
    away, and its distorted error is higher."""
    camera = _camera("opencv")
    image = _noisy("opencv", 0.5, seed)
    estimate = perspective(GRID, image, camera)
    assert estimate, estimate.reason
    reference = _refine_lm(image, camera, POSE)
    assert attitude_error(estimate.pose.R, reference.R) < 1e-7
    assert np.linalg.norm(estimate.pose.t - reference.t) < 1e-4  # mm, at 400 mm
    # the RMS is the distorted one, at OpenCV's projection of the pose
    rms = np.sqrt(np.mean(np.sum((_opencv_projection(GRID, estimate.pose, camera) - image) ** 2, axis=1)))
    assert estimate.rms == pytest.approx(rms, rel=1e-9)
    ideal, ok = camera.undistort_pixels(image)
    assert ok.all()
    undistorted_only = perspective(GRID, ideal, camera.pinhole)
    assert attitude_error(undistorted_only.pose.R, reference.R) > 1e-6
    off_rms = np.sqrt(np.mean(np.sum((_opencv_projection(GRID, undistorted_only.pose, camera) - image) ** 2, axis=1)))
    assert off_rms > rms


def test_perspective_covariance_uses_the_distorted_jacobian():
    """σ²(JᵀJ)⁻¹ with J by central differences of cv2.projectPoints at the estimate (the test's own Jacobian)."""
    camera = _camera("opencv")
    image = _noisy("opencv", 0.3, 4)
    estimate = perspective(GRID, image, camera, sigma_px=0.3)
    columns = []
    for k in range(6):
        delta = np.zeros(6)
        delta[k] = 1e-7 if k < 3 else 1e-5
        plus = Pose(matrix_from_rotation_vector(delta[:3]) @ estimate.pose.R, estimate.pose.t + delta[3:])
        minus = Pose(matrix_from_rotation_vector(-delta[:3]) @ estimate.pose.R, estimate.pose.t - delta[3:])
        difference = _opencv_projection(GRID, plus, camera) - _opencv_projection(GRID, minus, camera)
        columns.append(difference.ravel() / (2 * delta[k]))
    J = np.column_stack(columns)
    expected = 0.09 * np.linalg.inv(J.T @ J)
    np.testing.assert_allclose(np.sqrt(np.diag(estimate.covariance)), np.sqrt(np.diag(expected)), rtol=1e-5)


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_a_point_the_lens_cannot_undistort_is_a_failure_naming_it(name):
    """k1 = −0.4 folds at r = 0.913 (r_d = 0.609): a pixel at r_d = 0.7 has no ray. Every estimator fails with
    the point named, never a NaN pose."""
    camera = _camera("opencv", (-0.4, 0.0, 0.0, 0.0))
    function = ESTIMATORS[name]
    index = _points_for(function)
    image = _opencv_projection(GRID, POSE, camera)[index].copy()
    image[1] = [camera.cx + 0.7 * camera.fx, camera.cy]
    estimate = function(GRID[index], image, camera)
    assert not estimate
    assert "image point 1 cannot be undistorted" in estimate.reason and "opencv lens model" in estimate.reason


@pytest.mark.parametrize("batch", [perspective_batch, projective_batch])
def test_a_trial_the_lens_cannot_undistort_fails_alone(batch):
    camera = _camera("opencv", (-0.4, 0.0, 0.0, 0.0))
    images = np.repeat(_opencv_projection(GRID, POSE, camera)[None], 3, axis=0)
    images[1, 5] = [camera.cx, camera.cy - 0.8 * camera.fy]
    result = batch(GRID, images, camera)
    assert result.ok.tolist() == [True, False, True]
    assert result.reason(1).startswith("image point 5 cannot be undistorted")
    assert np.all(np.isnan(result.R[1])) and attitude_error(result.R[0], POSE.R) < 1e-8


def test_the_pinhole_fast_paths_never_see_a_distorted_camera(monkeypatch):
    """The single-call fast paths and the compiled kernels read fx, fy, cx, cy only: every camera reaching
    them is a pinhole one, and the pinhole methods refuse a distorted camera outright."""
    seen = []
    original, original_church = _single._fast_estimate, church_module._fast_estimate

    def spy(obj, img, camera, *rest):
        seen.append(camera)
        return original(obj, img, camera, *rest)

    def church_spy(estimator, object_points, image_points, camera, max_rms_px):
        seen.append(camera)
        return original_church(estimator, object_points, image_points, camera, max_rms_px)

    monkeypatch.setattr(_single, "_fast_estimate", spy)
    monkeypatch.setattr(church_module, "_fast_estimate", church_spy)
    camera = _camera("opencv")
    image = _noisy("opencv", 0.2, 5)
    for name, function in ESTIMATORS.items():
        index = _points_for(function)
        assert function(GRID[index], image[index], camera), name
    assert len(seen) >= 4 and not any(c.is_distorted for c in seen)  # perspective, projective, church, church4
    assert _single.perspective_fast(GRID, image, camera, "auto", 50, None, 10.0) is None
    assert _single.projective_fast(GRID, image, camera, 10.0) is None
    with pytest.raises(ValueError, match="expected a pinhole camera"):
        perspective.__wrapped__(GRID, image, camera)
    with pytest.raises(ValueError, match="expected a pinhole camera"):
        church.__wrapped__(GRID[:3], image[:3], camera)


@pytest.mark.parametrize("model", LENSES)
def test_batch_is_the_single_estimator_trial_by_trial(model):
    camera = _camera(model)
    images = _noisy(model, 0.5, 6, trials=12)
    for batch, single in ((perspective_batch, perspective), (projective_batch, projective)):
        result = batch(GRID, images, camera)
        assert result.ok.all()
        for b in range(len(images)):
            estimate = single(GRID, images[b], camera)
            assert attitude_error(result.R[b], estimate.pose.R) < 1e-12
            np.testing.assert_allclose(result.t[b], estimate.pose.t, rtol=0, atol=1e-10)
            assert result.rms[b] == pytest.approx(estimate.rms, rel=1e-9)


def test_a_pinhole_camera_is_unchanged():
    """A camera without distortion goes straight to the pinhole method (the wrapper adds nothing)."""
    camera = _camera("opencv").pinhole
    image = _opencv_projection(GRID, POSE, camera) + np.random.default_rng(7).standard_normal((48, 2)) * 0.2
    for function in ESTIMATORS.values():
        index = _points_for(function)
        a, b = function(GRID[index], image[index], camera), function.__wrapped__(GRID[index], image[index], camera)
        assert a.ok == b.ok and a.rms == b.rms and all(np.array_equal(p.R, q.R) for p, q in zip(a.poses, b.poses))


def test_the_refinement_through_a_lens_reads_the_perspective_methods_iteration_limit(monkeypatch):
    """One default iteration limit: the lens wrapper's refinement (single and batched) stops at the constant the
    perspective method's signature defaults to. Set to 1, a noisy view (whose pinhole start is not the distorted
    minimum) stops before converging; at the default it converges."""
    import inspect

    from checkerpose.estimate import _distortion, _estimate

    assert inspect.signature(perspective).parameters["max_iterations"].default == _estimate.MAX_ITERATIONS
    camera = _camera("opencv")
    rng = np.random.default_rng(4)
    images = _opencv_projection(GRID, POSE, camera) + rng.normal(0.0, 0.5, (2, len(GRID), 2))
    assert perspective(GRID, images[0], camera).ok and perspective_batch(GRID, images, camera).ok.all()
    monkeypatch.setattr(_distortion, "MAX_ITERATIONS", 1)
    single, batch = perspective(GRID, images[0], camera), perspective_batch(GRID, images, camera)
    assert not single.ok and "did not converge within the iteration limit" in single.reason
    assert not batch.ok.any()
    assert all("did not converge within the iteration limit" in reason for reason in batch.reasons)
