"""The perspective method against OpenCV's and SciPy's optimisers, its multi-start, its covariance."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from _helpers import random_configuration
from scipy.optimize import least_squares

from checkerpose import Camera, Pose
from checkerpose.estimate import cv_ippe, perspective, perspective_batch, projective, projective_batch
from checkerpose.projection import project
from checkerpose.rotations import attitude_error, matrix_from_rotation_vector


def _cost(obj, img, camera, pose):
    return float(np.sum((project(obj, pose, camera) - img) ** 2))


def test_agrees_with_opencv_refine_lm_from_the_same_start():
    rng = np.random.default_rng(11)
    differences = []
    for _ in range(100):
        config = random_configuration(rng, n_points=int(rng.integers(4, 40)))
        noisy = config.image_points + rng.normal(scale=0.5, size=config.image_points.shape)
        start = projective(config.object_points, noisy, config.camera, max_rms_px=np.inf).pose
        ours = perspective(config.object_points, noisy, config.camera, starts=start)
        rvec, tvec = start.rvec.reshape(3, 1).copy(), start.t.reshape(3, 1).copy()
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 200, 1e-15)
        rvec, tvec = cv2.solvePnPRefineLM(config.object_points, noisy, config.camera.K, None, rvec, tvec, criteria)
        opencv = Pose.from_rvec(rvec.ravel(), tvec.ravel())
        # the same minimum, and ours is never higher
        assert _cost(config.object_points, noisy, config.camera, ours.pose) <= _cost(
            config.object_points, noisy, config.camera, opencv
        ) * (1 + 1e-12)
        differences.append(attitude_error(ours.pose.R, opencv.R))
    # OpenCV's LM stalls short of the minimum in flat (near fronto-parallel, N = 4) cases — by up to
    # ~3e-5 rad here, whatever its iteration count; ours goes on to the rounding floor.
    assert np.median(differences) < 1e-7 and np.percentile(differences, 85) < 1e-7
    assert max(differences) < 1e-4


def test_agrees_with_scipy_least_squares_to_1e_8_on_noisy_data():
    rng = np.random.default_rng(12)
    for _ in range(50):
        config = random_configuration(rng, n_points=int(rng.integers(4, 30)))
        noisy = config.image_points + rng.normal(scale=1.0, size=config.image_points.shape)
        ours = perspective(config.object_points, noisy, config.camera)
        assert ours, ours.reason

        def residuals(p, config=config, noisy=noisy):
            return (project(config.object_points, Pose.from_rvec(p[:3], p[3:]), config.camera) - noisy).ravel()

        start = np.concatenate([config.pose.rvec, config.pose.t])
        reference = least_squares(residuals, start, jac="3-point", method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
        scipy_pose = Pose.from_rvec(reference.x[:3], reference.x[3:])
        assert attitude_error(ours.pose.R, scipy_pose.R) < 1e-8
        np.testing.assert_allclose(ours.pose.t, scipy_pose.t, rtol=1e-8)


def test_converges_to_machine_precision_in_a_handful_of_steps():
    rng = np.random.default_rng(13)
    iterations = []
    for _ in range(200):
        config = random_configuration(rng, n_points=8)
        noisy = config.image_points + rng.normal(scale=0.2, size=config.image_points.shape)
        estimate = perspective(config.object_points, noisy, config.camera)
        iterations.append(estimate.iterations)
        # first-order optimality at the result: the gradient Jᵀr vanishes
        from checkerpose.projection import pose_jacobian

        J = pose_jacobian(config.object_points, estimate.pose, config.camera)
        r = (project(config.object_points, estimate.pose, config.camera) - noisy).ravel()
        assert np.max(np.abs(J.T @ r)) <= 1e-7 * np.max(np.abs(J)) * max(np.linalg.norm(r), 1e-3)
    # Gauss–Newton converges quadratically for small residuals and linearly (rate ~0.03–0.12) near a
    # fronto-parallel view, where the residual curvature that JᵀJ leaves out matters.
    assert np.median(iterations) <= 5 and np.percentile(iterations, 95) <= 8 and max(iterations) <= 15


def _ambiguous_case():
    """A small target far away, tilted: the planar two-fold ambiguity gives two minima (IPPE returns both)."""
    camera = Camera(800.0, 800.0, 320.0, 240.0, 640, 480)
    obj = np.array([[-1.0, -1.0, 0], [1.0, -1.0, 0], [1.0, 1.0, 0], [-1.0, 1.0, 0], [0.3, 0.2, 0]])
    truth = Pose(matrix_from_rotation_vector([0.5, 0.2, 0.0]), [0.3, -0.2, 30.0])
    rng = np.random.default_rng(5)
    image = project(obj, truth, camera) + rng.normal(scale=0.3, size=(len(obj), 2))
    return camera, obj, image


def test_icosahedral_multistart_finds_the_lower_branch_where_a_single_start_does_not():
    found = 0
    for seed in range(20):
        camera, obj, _ = _ambiguous_case()
        truth = Pose(matrix_from_rotation_vector([0.5, 0.2, 0.0]), [0.3, -0.2, 30.0])
        image = project(obj, truth, camera) + np.random.default_rng(seed).normal(scale=0.3, size=(len(obj), 2))
        ippe = cv_ippe(obj, image, camera)
        assert len(ippe.poses) == 2
        branches = [perspective(obj, image, camera, starts=p) for p in ippe.poses]
        costs = [_cost(obj, image, camera, b.pose) for b in branches]
        if attitude_error(branches[0].pose.R, branches[1].pose.R) < 1e-3:
            continue  # both starts fell into one basin: not an ambiguous instance
        found += 1
        lower, higher = np.argsort(costs)
        multi = perspective(obj, image, camera, starts="icosahedral")
        # the multi-start result is the global (lower) minimum, to optimiser precision …
        assert _cost(obj, image, camera, multi.pose) == pytest.approx(costs[lower], rel=1e-9)
        assert attitude_error(multi.pose.R, branches[lower].pose.R) < 1e-7
        # … and it also reports the other local minimum, which a start on that branch is trapped in
        assert costs[higher] > costs[lower] * (1 + 1e-6)
        assert any(attitude_error(p.R, branches[higher].pose.R) < 1e-6 for p in multi.poses[1:])
    assert found >= 10


def test_covariance_is_sigma_squared_inverse_information_and_matches_the_scatter():
    camera = Camera.from_physical(18.0, 8.4, 1280, 1024)
    obj = np.array([[x, y, 0.0] for x in (-84, 0, 84) for y in (-84, 0, 84)])
    truth = Pose(matrix_from_rotation_vector([np.radians(40), 0, 0]), [0, 0, 1600])
    exact = project(obj, truth, camera)
    rng = np.random.default_rng(14)
    sigma = 0.5
    images = exact + rng.normal(scale=sigma, size=(4000,) + exact.shape)
    batch = perspective_batch(obj, images, camera)
    omega = np.array(
        [
            # left rotation vector taking the truth to the estimate
            Pose(R @ truth.R.T, np.zeros(3)).rvec
            for R in batch.R
        ]
    )
    scatter = np.cov(np.column_stack([omega, batch.t - truth.t]).T)
    single = perspective(obj, images[0], camera, sigma_px=sigma)
    # relative agreement of the standard deviations: 4000 samples give ~2.5 % precision
    np.testing.assert_allclose(np.sqrt(np.diag(single.covariance)), np.sqrt(np.diag(scatter)), rtol=0.06)
    estimated = perspective(obj, images[0], camera)
    assert estimated.covariance is not None and np.all(np.diag(estimated.covariance) > 0)


def test_batch_equals_the_single_estimators():
    rng = np.random.default_rng(15)
    config = random_configuration(rng, n_points=12)
    images = config.image_points + rng.normal(scale=0.3, size=(200,) + config.image_points.shape)
    persp = perspective_batch(config.object_points, images, config.camera)
    proj = projective_batch(config.object_points, images, config.camera)
    assert persp.ok.all() and proj.ok.all()
    for b in range(0, 200, 7):
        single = perspective(config.object_points, images[b], config.camera)
        np.testing.assert_allclose(persp.R[b], single.pose.R, atol=1e-12)
        np.testing.assert_allclose(persp.t[b], single.pose.t, rtol=1e-12)
        assert persp.rms[b] == pytest.approx(single.rms, rel=1e-9)
        single_proj = projective(config.object_points, images[b], config.camera)
        np.testing.assert_allclose(proj.R[b], single_proj.pose.R, atol=1e-12)
        np.testing.assert_allclose(proj.t[b], single_proj.pose.t, rtol=1e-12)
