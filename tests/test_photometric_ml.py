"""The idealised maximum-likelihood pose (checkerpose.eval.photometric_ml): a fit of the expected raw image to the
pixels, checked noise-free against the true pose it was drawn at, and its refusals and recorded failures."""

from __future__ import annotations

import numpy as np
import pytest

from checkerpose import Pose
from checkerpose.eval.config import load
from checkerpose.eval.photometric_ml import fit_pose_to_pixels
from checkerpose.render import RenderSettings
from checkerpose.render.image_jacobian import ImageModel
from checkerpose.render.sensor import SensorModel
from checkerpose.rotations import attitude_error, matrix_from_rotation_vector, rotation_vector_from_matrix


@pytest.fixture(scope="module")
def horn():
    """The horn1999 preset's board at its pose, its [images] sensor and the exact expected raw image (DN)."""
    scenario = load("montecarlo", "horn1999")
    camera = scenario.camera
    model = ImageModel.from_settings(camera, scenario.board, scenario.pose, RenderSettings())
    sensor = scenario.images.sensor()
    expected = sensor.expected_raw(model.image((0, 0, camera.width, camera.height)), camera)
    return scenario, model, sensor, expected


def _perturbed(pose: Pose, omega, dt) -> Pose:
    return Pose(matrix_from_rotation_vector(omega) @ pose.R, pose.t + np.asarray(dt, dtype=np.float64))


def test_noise_free_fit_recovers_the_pose_it_was_drawn_at(horn):
    """Fitted to the noise-free expected image from a start 0.2° and 4 mm off (the board's image moved by
    several pixels), the fit lands on the true pose to ~1e-9 (rotation in rad, translation relative to its
    1600 mm), and its residual χ² is ~0 (noise would give ~1 a pixel: 8·10⁴)."""
    scenario, model, sensor, expected = horn
    truth = scenario.pose
    start = _perturbed(truth, [0.003, -0.002, 0.001], [0.5, -0.3, 4.0])
    fit = fit_pose_to_pixels(expected, model, sensor, start, tolerance=1e-8)
    assert fit, fit.reason
    assert attitude_error(truth.R, fit.pose.R) < 1e-9
    assert np.linalg.norm(fit.pose.t - truth.t) < 1e-9 * np.linalg.norm(truth.t)
    assert fit.chi2 < 1e-12
    assert fit.jacobians == fit.iterations  # the Jacobian recomputed at every step
    # its covariance is the inverse of the information of the pixels it fitted: positive definite
    assert np.all(np.linalg.eigvalsh(fit.covariance) > 0)


def _mahalanobis(a: Pose, b: Pose, covariance) -> float:
    """The distance of pose a from pose b in standard deviations of ``covariance`` (ω rad left of R, t mm)."""
    difference = np.concatenate([rotation_vector_from_matrix(a.R @ b.R.T), a.t - b.t])
    return float(np.sqrt(difference @ np.linalg.solve(covariance, difference)))


@pytest.fixture(scope="module")
def noisy(horn):
    """One noisy raw image of the horn1999 board, its maximum-likelihood fit from the truth (to 1e-4 standard
    deviations) and a start 0.2° and 4 mm off."""
    scenario, model, sensor, _ = horn
    camera = scenario.camera
    raw = sensor.develop(model.image((0, 0, camera.width, camera.height)), 3, camera).raw
    from_truth = fit_pose_to_pixels(raw, model, sensor, scenario.pose, tolerance=1e-4)
    assert from_truth, from_truth.reason
    return raw, from_truth, _perturbed(scenario.pose, [0.003, -0.002, 0.001], [0.5, -0.3, 4.0])


def test_a_jacobian_computed_once_at_a_distant_start_stops_elsewhere(horn, noisy):
    """With noise, the chord method (the Jacobian of the start only) solves other normal equations: from a start
    0.2° off, both fits converged to 1e-4 standard deviations, its fit is more than 0.01 standard deviations from
    the maximum likelihood one (100 × the convergence tolerance)."""
    _, model, sensor, _ = horn
    raw, every, start = noisy
    once = fit_pose_to_pixels(raw, model, sensor, start, jacobian="once", iterations=200, tolerance=1e-4)
    assert once, once.reason
    assert once.jacobians == 1
    assert _mahalanobis(once.pose, every.pose, every.covariance) > 0.01


def test_the_fit_from_a_perturbed_start_is_the_maximum_likelihood(horn, noisy):
    """The path the Monte Carlo takes (a start off the truth, e.g. a detector's perspective pose): the fit from
    0.2° and 4 mm off lands where the fit from the truth does (the likelihood's one maximum near the truth:
    within 1e-3 standard deviations, both converged to 1e-4), and that lies within the noise of the truth (χ²
    of 6 degrees of freedom below 22.5, p = 0.001)."""
    scenario, model, sensor, _ = horn
    raw, from_truth, start = noisy
    assert _mahalanobis(start, scenario.pose, from_truth.covariance) > 100  # far outside the noise
    fit = fit_pose_to_pixels(raw, model, sensor, start, tolerance=1e-4)
    assert fit, fit.reason
    assert fit.iterations > 2 and fit.jacobians == fit.iterations
    assert _mahalanobis(fit.pose, from_truth.pose, from_truth.covariance) < 1e-3
    assert _mahalanobis(fit.pose, scenario.pose, fit.covariance) ** 2 < 22.5


def test_a_given_start_jacobian_gives_the_same_fit(horn, noisy):
    """The oracle Jacobian at the start, computed once for many fits from that start, is what the first step
    computes: the same fit to the bit; on another window it is refused."""
    from checkerpose.eval.photometric import window_margin_px
    from checkerpose.render.image_jacobian import POSE_PARAMETERS, oracle_jacobian

    scenario, model, sensor, _ = horn
    raw, _, _ = noisy
    window = model.window(window_margin_px(sensor))
    shared = oracle_jacobian(model, POSE_PARAMETERS, window=window)
    alone = fit_pose_to_pixels(raw, model, sensor, scenario.pose)
    given = fit_pose_to_pixels(raw, model, sensor, scenario.pose, start_jacobian=shared)
    assert np.array_equal(alone.pose.R, given.pose.R) and np.array_equal(alone.pose.t, given.pose.t)
    other = oracle_jacobian(model, POSE_PARAMETERS, window=model.window(2))
    with pytest.raises(ValueError, match="start_jacobian on the fit's window"):
        fit_pose_to_pixels(raw, model, sensor, scenario.pose, start_jacobian=other)


def test_failed_fits_are_falsy_with_their_reason(horn):
    """No convergence in the steps allowed, and a start whose board is out of the image, are recorded failures
    (falsy, with the reason), not exceptions or a pose."""
    scenario, model, sensor, expected = horn
    start = _perturbed(scenario.pose, [0.003, -0.002, 0.001], [0.5, -0.3, 4.0])
    short = fit_pose_to_pixels(expected, model, sensor, start, iterations=1)
    assert not short and short.pose is None
    assert "did not converge in 1 steps" in short.reason
    away = Pose(scenario.pose.R, [5000.0, 0.0, 1600.0])  # the board far outside the view
    outside = fit_pose_to_pixels(expected, model, sensor, away)
    assert not outside and outside.pose is None and outside.reason


def test_bad_arguments_are_refused_by_name(horn):
    scenario, model, sensor, expected = horn
    with pytest.raises(ValueError, match="raw_dn of the camera's size"):
        fit_pose_to_pixels(expected[:-1], model, sensor, scenario.pose)
    with pytest.raises(ValueError, match="sensor with noise"):
        fit_pose_to_pixels(expected, model, SensorModel(), scenario.pose)
    with pytest.raises(ValueError, match="jacobian in"):
        fit_pose_to_pixels(expected, model, sensor, scenario.pose, jacobian="sometimes")
    with pytest.raises(ValueError, match="iterations"):
        fit_pose_to_pixels(expected, model, sensor, scenario.pose, iterations=0)
    with pytest.raises(ValueError, match="finite"):
        fit_pose_to_pixels(np.full_like(expected, np.nan), model, sensor, scenario.pose)
