"""Exact recovery on noise-free data: 1000 random planar configurations (OpenCV's protocol).

OpenCV's own planar test accepts 70 % of trials; checkerpose requires 100 %
within 1e-9 relative in R and t. Church's 3-point method must find every
solution: the truth and every solution of cv2.solveP3P, on 10 000 random
triangles in each of two protocols (vectorised through ``leg_lengths_batch``).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from _helpers import random_configuration
from scipy.spatial.transform import Rotation

from checkerpose.estimate import church, church4, perspective, projective, projective_svd
from checkerpose.estimate.absolute_orientation import absolute_orientation, matrix_orientation
from checkerpose.estimate.church import leg_lengths_batch
from checkerpose.rotations import attitude_error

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
        errors = [
            max(
                np.max(np.abs(p.R - config.pose.R)), np.linalg.norm(p.t - config.pose.t) / np.linalg.norm(config.pose.t)
            )
            for p in estimate.poses
        ]
        assert min(errors) <= 1e-8, min(errors)
        _n, rvecs, tvecs = cv2.solveP3P(
            config.object_points, config.image_points, config.camera.K, None, flags=cv2.SOLVEPNP_P3P
        )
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


def random_triangles(rng, count, half_size=1.0, depth=(3.0, 10.0), min_area_fraction=0.01):
    """``count`` noise-free 3-point views, vectorised: by default OpenCV's protocol (_helpers.random_configuration).

    Target points uniform in [−h, h]² (h = ``half_size``) whose triangle covers at least
    ``min_area_fraction`` of the square; a uniformly random rotation (scipy) whose target normal is within
    80° of the optical axis; the origin at x, y in [−h, h] and z in ``depth``; random intrinsics.

    Returns
    -------
    object points (B, 3, 3), camera points (B, 3, 3), image points (B, 3, 2), K (B, 3, 3)
    """
    obj = rng.uniform(-half_size, half_size, (8 * count, 3, 2))
    a, b, c = obj[:, 0], obj[:, 1], obj[:, 2]
    area = np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]) / 2
    obj = obj[area >= min_area_fraction * (2 * half_size) ** 2][:count]
    R = Rotation.random(8 * count, random_state=rng).as_matrix()
    R = R[np.abs(R[:, 2, 2]) >= np.cos(np.radians(80))][:count]
    assert len(obj) == len(R) == count
    t = np.column_stack([rng.uniform(-half_size, half_size, (count, 2)), rng.uniform(*depth, count)])
    obj3 = np.concatenate([obj, np.zeros((count, 3, 1))], axis=2)
    camera_points = np.einsum("bij,bkj->bki", R, obj3) + t[:, None, :]
    K = np.zeros((count, 3, 3))
    K[:, 0, 0], K[:, 1, 1] = rng.uniform(400, 2000, count), rng.uniform(400, 2000, count)
    K[:, 0, 2], K[:, 1, 2], K[:, 2, 2] = rng.uniform(200, 440, count), rng.uniform(150, 330, count), 1.0
    homogeneous = np.einsum("bij,bkj->bki", K, camera_points)
    return obj3, camera_points, homogeneous[..., :2] / homogeneous[..., 2:], K


def _rays(image_points, K):
    normalised = np.concatenate(
        [(image_points - K[:, None, :2, 2]) / K[:, None, [0, 1], [0, 1]], np.ones(image_points.shape[:2] + (1,))],
        axis=2,
    )
    return normalised / np.linalg.norm(normalised, axis=2, keepdims=True)


def _kabsch(object_points, camera_points):
    """Rotations taking centred object points onto centred camera points, by SVD (B, 3, 3): the reference."""
    H = np.einsum(
        "bki,bkj->bij",
        object_points - object_points.mean(axis=1, keepdims=True),
        camera_points - camera_points.mean(axis=1, keepdims=True),
    )
    U, _, Vt = np.linalg.svd(H)
    D = np.ones((len(H), 3))
    D[:, 2] = np.sign(np.linalg.det(np.einsum("bji,bkj->bik", Vt, U)))
    return np.einsum("bji,bj,bkj->bik", Vt, D, U)


def _angle_deg(R_a, R_b):
    """Rotation angle between R_a and R_b: ‖R_a − R_b‖_F = 2√2 sin(θ/2), accurate near 0 (arccos is not)."""
    chord = np.linalg.norm(R_a - R_b, axis=(1, 2)) / (2 * np.sqrt(2))
    return np.degrees(2 * np.arcsin(np.clip(chord, 0, 1)))


@pytest.mark.parametrize(
    "half_size, depth",
    [
        (1.0, (3.0, 10.0)),  # OpenCV's protocol: legs 1.5–5 × the square
        (75.0, (1600.0, 6400.0)),
    ],  # a 150 mm target at 1.6–6.4 m, the paper's range: nearly parallel rays
)
def test_church_finds_every_solution_on_10000_random_triangles(half_size, depth):
    """Every triangle covering ≥ 1 % of its square: the truth is among Church's solutions to 1e-6°, and
    every solution of OpenCV's P3P and AP3P (cv2.solveP3P) is one of ours."""
    rng = np.random.default_rng(2026)
    obj, camera_points, image_points, K = random_triangles(rng, 10_000, half_size, depth)
    rays = _rays(image_points, K)
    solutions, counts = leg_lengths_batch(rays, obj)
    assert counts.max() <= 4
    true_legs = np.linalg.norm(camera_points, axis=2)
    distance = np.max(np.abs(solutions - true_legs[:, None, :]), axis=2)
    nearest = np.argmin(np.where(np.isnan(distance), np.inf, distance), axis=1)
    legs = solutions[np.arange(len(obj)), nearest]
    assert np.all(np.isfinite(legs)), f"{np.sum(~np.isfinite(legs).all(axis=1))} trials without a solution"
    attitude = _angle_deg(_kabsch(obj, rays * legs[..., None]), _kabsch(obj, camera_points))
    assert np.sum(attitude > 1e-6) == 0, (
        f"truth missed in {np.sum(attitude > 1e-6)} trials, worst {attitude.max():.3g}°"
    )

    trial, rotations, translations = [], [], []  # every OpenCV solution: its trial, R (cv2.Rodrigues) and t
    for b in range(len(obj)):
        for flag in (cv2.SOLVEPNP_P3P, cv2.SOLVEPNP_AP3P):
            _, rvecs, tvecs = cv2.solveP3P(obj[b], image_points[b], K[b], None, flags=flag)
            for rvec, tvec in zip(rvecs, tvecs):
                trial.append(b)
                rotations.append(cv2.Rodrigues(rvec)[0])
                translations.append(tvec.ravel())
    trial = np.array(trial)
    # all of them at once: the target points in the camera frame, (M, 3, 3), obj[b] @ R.T + t
    opencv_points = np.einsum("mkj,mij->mki", obj[trial], np.array(rotations)) + np.array(translations)[:, None]
    in_front = np.isfinite(opencv_points).all(axis=(1, 2)) & np.all(opencv_points[..., 2] > 0, axis=1)
    opencv_legs = np.linalg.norm(opencv_points, axis=2)
    # up to 1e-5 relative for OpenCV's own rounding (its solutions are far better on these); ours beyond a
    # trial's count are NaN, never within it
    distance = np.max(np.abs(solutions[trial] - opencv_legs[:, None, :]), axis=2)
    ours = np.any(distance <= 1e-5 * opencv_legs.max(axis=1)[:, None], axis=1)
    missing = np.count_nonzero(in_front & ~ours)
    assert missing == 0, f"{missing} OpenCV solutions not among ours"


def test_church4_picks_the_truth_and_agrees_with_church():
    """church4 solves the same triangle (its first three points) and its fourth point picks the truth."""
    rng = np.random.default_rng(2027)
    for _ in range(300):
        config = random_configuration(rng, n_points=4)
        three = church(config.object_points[:3], config.image_points[:3], config.camera)
        four = church4(config.object_points, config.image_points, config.camera)
        if not three:  # the first three points too close to a line: church4 refuses too
            assert not four and four.reason
            if three.reason.startswith("near-degenerate target"):  # church4 leaves one point out: other words
                assert four.reason.startswith("near-degenerate target"), four.reason
            continue
        assert four, four.reason
        assert len(four.poses) == len(three.poses)
        assert attitude_error(four.pose.R, config.pose.R) < 1e-8
        np.testing.assert_allclose(four.pose.t, config.pose.t, rtol=1e-8)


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
        xn = config.camera.normalise(config.image_points + rng.normal(scale=0.5, size=config.image_points.shape))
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
