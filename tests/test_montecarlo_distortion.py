"""The Monte Carlo and the Cramér–Rao bound with a distorted camera: horn1999 through a strong lens.

The lens: k1 = −0.25, k2 = 0.08 on Horn's 1280 × 1024 camera (f = 18 mm, 8.4 µm pixels). At the paper's
1600 mm the 168 mm square spans ~230 px and the lens moves its corners by 0.11 px, too little to matter
(the pinhole estimator on the distorted points is as efficient); at 400 mm the square fills the image
(100–1180 px) and the lens moves the points by up to 11 px, so ignoring it fails.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from checkerpose import Camera
from checkerpose.estimate import perspective, perspective_batch
from checkerpose.eval.config import load
from checkerpose.eval.crlb import cramer_rao_bound
from checkerpose.eval.metrics import attitude_error_deg
from checkerpose.eval.montecarlo import DEFAULT_METHODS, run_monte_carlo
from checkerpose.eval.sampling import noisy_images
from checkerpose.rotations import matrix_from_rotation_vector

LENS = (-0.25, 0.08, 0.0, 0.0)
FISHEYE = (0.05, -0.02, 0.003, 0.001)  # Kannala–Brandt k1..k4
_xs, _ys = np.meshgrid(np.linspace(-84, 84, 8), np.linspace(-84, 84, 6))
GRID_48 = np.column_stack([_xs.ravel(), _ys.ravel()])  # the 8 × 6 grid over the square (bench's N = 48)


@pytest.fixture(scope="module")
def horn():
    return load("montecarlo", "horn1999")


def _distorted(scenario, model="opencv", **changes):
    c = scenario.camera
    lens = LENS if model == "opencv" else FISHEYE
    camera = Camera(c.fx, c.fy, c.cx, c.cy, c.width, c.height, distortion=lens, model=model)
    return scenario.replace(camera=camera, **changes)


def _opencv_jacobian(object_points, pose, camera, step_rad=1e-7, step_mm=1e-5):
    """(2N, 6) ∂(u, v)/∂(ω, t) by central differences of cv2.projectPoints with distCoeffs (cv2.fisheye's for
    the fisheye model), R(ω) = exp([ω]×)·R."""
    obj = np.column_stack([object_points, np.zeros(len(object_points))]).reshape(-1, 1, 3)
    project = cv2.fisheye.projectPoints if camera.model == "fisheye" else cv2.projectPoints

    def projected(R, t):
        return project(obj, cv2.Rodrigues(R)[0], t.reshape(3, 1), camera.K, camera.dist)[0].ravel()

    columns = []
    for k in range(6):
        delta = np.zeros(6)
        delta[k] = step_rad if k < 3 else step_mm
        plus = projected(matrix_from_rotation_vector(delta[:3]) @ pose.R, pose.t + delta[3:])
        minus = projected(matrix_from_rotation_vector(-delta[:3]) @ pose.R, pose.t - delta[3:])
        columns.append((plus - minus) / (2 * delta[k]))
    return np.column_stack(columns)


@pytest.mark.parametrize("model", ["opencv", "fisheye"])
@pytest.mark.parametrize("points", ["square", "grid48"])
@pytest.mark.parametrize("distance_mm", [1600.0, 400.0])
def test_crlb_is_the_distorted_cameras(horn, points, distance_mm, model):
    """σ²(JᵀJ)⁻¹ with J from OpenCV's distorted projection (the test's own differences); and it differs from
    the pinhole bound where the lens matters, so the comparison can fail."""
    scenario = _distorted(horn, model, distance_mm=distance_mm)
    obj = scenario.object_points if points == "square" else GRID_48
    J = _opencv_jacobian(obj, scenario.pose, scenario.camera)
    expected = scenario.sigma_px**2 * np.linalg.inv(J.T @ J)
    bound = cramer_rao_bound(obj, scenario.pose, scenario.camera, scenario.sigma_px)
    np.testing.assert_allclose(bound.covariance, expected, rtol=1e-5, atol=1e-6 * np.abs(expected).max())
    np.testing.assert_allclose(bound.rotation_std_deg, np.degrees(np.sqrt(np.diag(expected)[:3])), rtol=1e-6)
    if distance_mm == 400.0:
        pinhole = cramer_rao_bound(obj, scenario.pose, scenario.camera.pinhole, scenario.sigma_px)
        assert np.max(np.abs(pinhole.rotation_std_deg / bound.rotation_std_deg - 1)) > 0.01


def _efficiency_ignoring_the_lens(scenario, trials, seed):
    """The pinhole perspective method on the same distorted noisy images, against the distorted bound."""
    _, images = noisy_images(scenario, trials, seed)
    batch = perspective_batch(scenario.object_points, images, scenario.camera.pinhole)
    bound = cramer_rao_bound(scenario.object_points, scenario.pose, scenario.camera, scenario.sigma_px)
    if not batch.ok.any():
        return np.inf
    return bound.efficiency(float(np.mean(attitude_error_deg(scenario.pose.R, batch.R[batch.ok]))))


@pytest.mark.parametrize(
    ("model", "points", "distance_mm", "trials"),
    [
        ("opencv", "square", 1600.0, 10_000),
        ("opencv", "square", 400.0, 10_000),
        ("opencv", "grid48", 400.0, 3_000),
        ("fisheye", "square", 400.0, 10_000),
    ],
)
def test_perspective_is_efficient_through_the_lens(horn, model, points, distance_mm, trials):
    """Efficiency (mean attitude error / the distorted bound) of perspective within [0.98, 1.02].

    The statistics of tests/test_montecarlo.py's efficiency tests (a fixed seed, the point estimate against a
    limit): the relative standard error of a mean of ‖ω‖ is ~0.42/√trials, 0.42 % at 10 000 trials and 0.77 %
    at 3 000, so 1.02 is 4.7 and 2.6 standard errors above an efficient estimator's 1 and 0.98 as far below.
    Ignoring the lens at 400 mm gives an efficiency over 2 (the test can fail)."""
    scenario = _distorted(horn, model, distance_mm=distance_mm)
    if points == "grid48":
        scenario = scenario.replace(object_points=GRID_48)
    result = run_monte_carlo(scenario, trials=trials, seed=1, methods=[("perspective", "all")])
    row = result.results[0]
    assert row.failures == 0
    assert 0.98 <= row.efficiency <= 1.02
    # the row's bound is E‖δω‖ for δω ~ N(0, σ²(JᵀJ)⁻¹[:3, :3]) with J from OpenCV's projection, drawn here from
    # another generator: 200 000 draws and the bound's 50 000 each have a relative standard error of ~0.42/√n
    # (0.09 % and 0.19 %), so 1 % is ~4.7 standard errors of their difference
    J = _opencv_jacobian(scenario.object_points, scenario.pose, scenario.camera)
    rotation = scenario.sigma_px**2 * np.linalg.inv(J.T @ J)[:3, :3]
    draws = np.random.default_rng(20261223).multivariate_normal(np.zeros(3), rotation, size=200_000)
    expected_deg = np.degrees(np.mean(np.linalg.norm(draws, axis=1)))
    assert row.crlb_mean_attitude_error_deg == pytest.approx(expected_deg, rel=0.01)
    if distance_mm == 400.0:
        assert _efficiency_ignoring_the_lens(scenario, trials, seed=1) > 2.0


def test_every_default_method_runs_on_a_distorted_camera(horn):
    scenario = _distorted(horn, distance_mm=400.0)
    result = run_monte_carlo(scenario, trials=20, seed=3, methods=DEFAULT_METHODS)
    assert result.to_dict()["scenario"]["camera"]["dist"] == list(LENS)
    for row in result.results:
        assert row.failures == 0, (row.estimator, row.failure_reasons)
        assert np.isfinite(row.efficiency) and row.efficiency > 0


SEEN_CAMERAS: list[Camera] = []


def pinhole_only_perspective(object_points, image_points, camera):
    """A user's estimator that knows nothing of lenses: it reads the pinhole intrinsics only."""
    SEEN_CAMERAS.append(camera)
    return perspective(object_points, image_points, Camera(camera.fx, camera.fy, camera.cx, camera.cy, 1280, 1024))


def test_a_users_estimator_gets_undistorted_points_and_the_pinhole_camera(horn):
    """As in run: the plugin sees camera.pinhole and exactly undistorted points, so a lens-unaware method
    is as efficient through the lens as on a pinhole camera (and not the > 2 of ignoring the lens)."""
    scenario = _distorted(horn, distance_mm=400.0)
    SEEN_CAMERAS.clear()
    result = run_monte_carlo(scenario, trials=2_000, seed=2, methods=[(pinhole_only_perspective, "all")])
    row = result.results[0]
    assert len(SEEN_CAMERAS) == 2_000 and not any(camera.is_distorted for camera in SEEN_CAMERAS)
    assert row.failures == 0 and 0.95 <= row.efficiency <= 1.05


def test_the_monte_carlo_and_run_tell_a_built_in_estimator_by_one_test():
    """One rule for "a built-in, however named" (which then gets the distorted points and camera): the Monte
    Carlo's is scoring's, and a built-in named by its module path counts as one, a user's wrapper does not."""
    from checkerpose.estimate import estimator_spec
    from checkerpose.eval import montecarlo, scoring

    assert montecarlo.is_builtin_estimator is scoring.is_builtin_estimator
    assert montecarlo.is_builtin_estimator(estimator_spec("checkerpose.estimate.perspective:perspective"))
    assert not montecarlo.is_builtin_estimator(estimator_spec(pinhole_only_perspective))


def test_a_users_estimator_is_not_called_where_a_point_cannot_be_undistorted():
    from checkerpose.estimate import estimator_spec
    from checkerpose.eval.montecarlo import _plugin_view

    camera = Camera(1000.0, 1000.0, 640.0, 512.0, 1280, 1024, distortion=(-0.4, 0.0, 0.0, 0.0))
    images = np.tile(np.array([[600.0, 500.0], [700.0, 520.0], [650.0, 560.0], [610.0, 540.0]]), (3, 1, 1))
    images[2, 3] = [640.0 + 700.0, 512.0]  # r_d = 0.7, past the fold's 0.609
    given, given_camera, refused = _plugin_view(estimator_spec(pinhole_only_perspective), images, camera)
    assert given_camera == camera.pinhole and list(refused) == [2]
    assert refused[2].startswith("image point 3 cannot be undistorted")
    expected = cv2.undistortPoints(
        images[0].reshape(-1, 1, 2), camera.K, camera.dist, P=camera.K, criteria=(3, 100, 1e-15)
    ).reshape(-1, 2)
    np.testing.assert_allclose(given[0], expected, atol=1e-6)
    # a built-in gets the images and camera as they are
    same, same_camera, none = _plugin_view(estimator_spec("perspective"), images, camera)
    assert same is images and same_camera is camera and none == {}
