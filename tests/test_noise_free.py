"""Exact recovery on noise-free data: 1000 random planar configurations (OpenCV's protocol).

OpenCV's own planar test accepts 70 % of trials; checkerpose requires 100 %
within 1e-9 relative in R and t.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from checkerpose.estimate import church, perspective, projective, projective_svd
from checkerpose.estimate.absolute_orientation import absolute_orientation, matrix_orientation
from checkerpose.rotations import attitude_error

from conftest import random_configuration

TRIALS = 1000


def _relative_errors(estimate, truth):
    R_error = np.max(np.abs(estimate.pose.R - truth.R))
    t_error = np.linalg.norm(estimate.pose.t - truth.t) / np.linalg.norm(truth.t)
    return R_error, t_error


@pytest.mark.parametrize("estimator", [projective, projective_svd, perspective])
def test_exact_recovery_in_every_trial(estimator):
    rng = np.random.default_rng(20260101)
    worst_R = worst_t = 0.0
    for _ in range(TRIALS):
        config = random_configuration(rng)
        estimate = estimator(config.object_points, config.image_points, config.camera)
        assert estimate, estimate.reason
        R_error, t_error = _relative_errors(estimate, config.pose)
        worst_R, worst_t = max(worst_R, R_error), max(worst_t, t_error)
    assert worst_R <= 1e-9 and worst_t <= 1e-9, (worst_R, worst_t)


def test_projective_needs_both_printed_formula_corrections():
    """Noise-free with a rotation about the target normal: the paper's method recovers the pose exactly
    only with corrections (a) (line direction taken to target coordinates) and (b) (scale 1/(M·t33))."""
    rng = np.random.default_rng(7)
    for roll in np.radians([0.0, 30.0, 75.0, 160.0]):
        config = random_configuration(rng, n_points=4)
        from checkerpose import Pose
        from checkerpose.rotations import matrix_from_rotation_vector

        R = matrix_from_rotation_vector([np.radians(50), 0, 0]) @ matrix_from_rotation_vector([0, 0, roll])
        pose = Pose(R, [0.2, -0.1, 5.0])
        image = config.camera.project(pose.apply(config.object_points))
        estimate = projective(config.object_points, image, config.camera)
        # hand-derived check of (b): t_z = f / M where M is the magnification at the origin's depth
        assert estimate.pose.t[2] == pytest.approx(5.0, rel=1e-10)
        np.testing.assert_allclose(estimate.pose.t, pose.t, rtol=1e-10)
        assert attitude_error(estimate.pose.R, R) < 1e-10


def _pose_key(R, t):
    return np.concatenate([R.ravel(), t])


def _well_shaped_triangle(rng):
    """Three points whose triangle covers ≥ 5 % of [-1, 1]²: a thin triangle makes the cosine-law
    system (21) itself ill-conditioned (cond(D) ~ 1e7 at 0.01 % of the square), whatever the solver."""
    while True:
        config = random_configuration(rng, n_points=3)
        a, b, c = config.object_points[:, :2]
        if abs((b - a)[0] * (c - a)[1] - (b - a)[1] * (c - a)[0]) / 2 >= 0.2:
            return config


def test_church_solution_set_contains_truth_and_equals_solvep3p():
    rng = np.random.default_rng(33)
    count_mismatch = 0
    for _ in range(TRIALS):
        config = _well_shaped_triangle(rng)
        estimate = church(config.object_points, config.image_points, config.camera)
        assert estimate, estimate.reason
        errors = [max(np.max(np.abs(p.R - config.pose.R)),
                      np.linalg.norm(p.t - config.pose.t) / np.linalg.norm(config.pose.t)) for p in estimate.poses]
        assert min(errors) <= 1e-8, min(errors)
        n, rvecs, tvecs = cv2.solveP3P(config.object_points, config.image_points, config.camera.K, None,
                                       flags=cv2.SOLVEPNP_P3P)
        opencv = [_pose_key(cv2.Rodrigues(r)[0], t.ravel()) for r, t in zip(rvecs, tvecs)]
        opencv = [k for k in opencv if np.all(np.isfinite(k))]
        ours = [_pose_key(p.R, p.t) for p in estimate.poses]
        # every OpenCV solution is one of ours and vice versa (OpenCV's P3P is accurate to ~1e-6)
        scale = np.concatenate([np.ones(9), np.full(3, np.linalg.norm(config.pose.t))])
        for a, b in ((opencv, ours), (ours, opencv)):
            for key in a:
                if not b or min(np.max(np.abs(key - other) / scale) for other in b) > 1e-5:
                    count_mismatch += 1
                    break
    assert count_mismatch == 0


def test_absolute_orientation_is_exact_and_orthonormal_under_noise():
    rng = np.random.default_rng(8)
    from scipy.spatial.transform import Rotation

    R = Rotation.random(random_state=rng).as_matrix()
    t = rng.normal(size=3)
    obj = rng.normal(size=(3, 3))
    cam = obj @ R.T + t
    for orient in (absolute_orientation, matrix_orientation):
        R_est, t_est = orient(obj, cam)
        np.testing.assert_allclose(R_est, R, atol=1e-12)
        np.testing.assert_allclose(t_est, t, atol=1e-12)
    noisy = cam + rng.normal(scale=1e-2, size=cam.shape)
    R_horn, _ = absolute_orientation(obj, noisy)
    R_matrix, _ = matrix_orientation(obj, noisy)
    assert np.max(np.abs(R_horn.T @ R_horn - np.eye(3))) < 1e-12
    assert np.linalg.det(R_horn) == pytest.approx(1.0, abs=1e-12)
    assert np.max(np.abs(R_matrix.T @ R_matrix - np.eye(3))) > 1e-4  # the paper's M_c M_o⁻¹ is not orthonormal


def test_partitioned_dlt_is_the_full_least_squares_solution():
    """For N > 4 the kernel solves eq. (17) by partitioning; the minimiser must be numpy's lstsq of the
    full 2N × 8 system (t33 = 1) on noisy data."""
    from checkerpose.estimate._kernels import _dlt_partitioned_least_squares

    rng = np.random.default_rng(21)
    for _ in range(50):
        config = random_configuration(rng, n_points=int(rng.integers(5, 40)))
        xn = config.camera.normalize(config.image_points + rng.normal(scale=0.5, size=config.image_points.shape))
        obj = np.ascontiguousarray(config.object_points[:, :2])
        x, y, u, v = obj[:, 0], obj[:, 1], xn[:, 0], xn[:, 1]
        n = len(obj)
        A = np.zeros((2 * n, 8))
        A[:n, 0], A[:n, 1], A[:n, 2], A[:n, 6], A[:n, 7] = x, y, 1, -x * u, -y * u
        A[n:, 3], A[n:, 4], A[n:, 5], A[n:, 6], A[n:, 7] = x, y, 1, -x * v, -y * v
        reference = np.linalg.lstsq(A, np.concatenate([u, v]), rcond=None)[0]
        ours = np.empty(8)
        assert _dlt_partitioned_least_squares(obj, np.ascontiguousarray(xn), ours) == 0
        np.testing.assert_allclose(ours, reference, rtol=1e-9, atol=1e-12)
