"""The hand-written numerical pieces of the compiled kernels against independent references.

estimate/_kernels.py solves its small dense systems itself (no LAPACK call per solve): the 8 × 8 system
of eq. (20) by Gaussian elimination with partial pivoting, Levenberg–Marquardt's 6 × 6 step by LDLᵀ, and
the normal equations as sums over the points. Each is checked here against numpy's LAPACK solve or
against :func:`checkerpose.projection.pose_jacobian`, with fixed seeds.
"""

from __future__ import annotations

import numpy as np
import pytest

from checkerpose import Camera, Pose
from checkerpose.estimate import _kernels
from checkerpose.projection import pose_jacobian, project
from checkerpose.rotations import matrix_from_rotation_vector

CAMERA = Camera(fx=810.0, fy=790.0, cx=320.0, cy=240.0, width=640, height=480)


def _scene(rng, n):
    """N target points (mm), a pose seeing them from ~600 mm, and their images with 0.5 px noise."""
    obj = rng.uniform(-60.0, 60.0, (n, 2))
    pose = Pose(matrix_from_rotation_vector(rng.normal(scale=0.5, size=3)), np.array([15.0, -10.0, 600.0]))
    img = project(obj, pose, CAMERA) + rng.normal(scale=0.5, size=(n, 2))
    return obj, pose, img


@pytest.mark.parametrize("n", [4, 9, 48])
def test_normal_equations_are_the_products_of_the_pose_jacobian(n):
    # q is a quaternion's vector part: ∂/∂q = 2 ∂/∂ω at q = 0 (ω the small left rotation of pose_jacobian)
    rng = np.random.default_rng(100 + n)
    obj, pose, img = _scene(rng, n)
    J = pose_jacobian(obj, pose, CAMERA) * np.array([2.0, 2.0, 2.0, 1.0, 1.0, 1.0])
    residuals = (project(obj, pose, CAMERA) - img).reshape(-1)
    JtJ, Jtr = np.empty((6, 6)), np.empty(6)
    R, t = np.ascontiguousarray(pose.R), np.ascontiguousarray(pose.t)
    _kernels.normal_equations(obj, img, CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy, R, t, JtJ, Jtr)
    np.testing.assert_allclose(JtJ, J.T @ J, rtol=0, atol=1e-12 * np.abs(J.T @ J).max())
    np.testing.assert_allclose(Jtr, J.T @ residuals, rtol=0, atol=1e-12 * np.abs(J).max() * np.abs(residuals).sum())
    np.testing.assert_array_equal(JtJ, JtJ.T)


@pytest.mark.parametrize("condition", [1e1, 1e5, 1e9])
def test_the_damped_step_solves_the_damped_normal_equations(condition):
    rng = np.random.default_rng(int(np.log10(condition)))
    basis, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    JtJ = basis @ np.diag(np.geomspace(1.0, 1.0 / condition, 6)) @ basis.T
    JtJ = np.ascontiguousarray((JtJ + JtJ.T) / 2)
    Jtr = rng.normal(size=6)
    for lam in (0.0, 1e-6, 1e3):
        step = np.empty(6)
        assert _kernels._damped_step(JtJ, Jtr, lam, step)
        expected = np.linalg.solve(JtJ + lam * np.diag(np.diag(JtJ)), -Jtr)
        np.testing.assert_allclose(step, expected, rtol=1e-15 * condition * 100, atol=0)


def test_the_damped_step_refuses_what_is_not_positive_definite():
    rng = np.random.default_rng(7)
    A = rng.normal(size=(6, 6))
    indefinite = A @ np.diag([1.0, 1.0, 1.0, 1.0, 1.0, -1.0]) @ A.T
    not_finite = A @ A.T
    not_finite[2, 2] = np.nan
    for matrix in (indefinite, np.zeros((6, 6)), not_finite, np.full((6, 6), np.inf)):
        assert not _kernels._damped_step(np.ascontiguousarray(matrix), np.ones(6), 0.0, np.empty(6))
    assert np.all(np.linalg.eigvalsh(indefinite)[:1] < 0)  # the reference: numpy sees it indefinite too


def _square_system(obj, xn):
    """Eq. (20) as a plain 8 × 8 matrix and right-hand side (unknowns t11 t12 t13 t21 t22 t23 t31 t32)."""
    A, b = np.zeros((8, 8)), np.zeros(8)
    for i, ((x, y), (u, v)) in enumerate(zip(obj, xn)):
        A[i] = [x, y, 1.0, 0.0, 0.0, 0.0, -x * u, -y * u]
        A[4 + i] = [0.0, 0.0, 0.0, x, y, 1.0, -x * v, -y * v]
        b[i], b[4 + i] = u, v
    return A, b


def test_the_square_system_is_lapacks_solution_and_refuses_a_degenerate_target():
    rng = np.random.default_rng(11)
    for _ in range(20):
        obj, _, img = _scene(rng, 4)
        xn = np.ascontiguousarray(
            np.column_stack([(img[:, 0] - CAMERA.cx) / CAMERA.fx, (img[:, 1] - CAMERA.cy) / CAMERA.fy])
        )
        A, b = _square_system(obj, xn)
        sol = np.empty(8)
        assert _kernels._dlt_square_system(obj, xn, sol, np.empty((8, 9))) == _kernels.OK
        np.testing.assert_allclose(sol, np.linalg.solve(A, b), rtol=1e-14 * np.linalg.cond(A))
    # four target points on one line: numpy's determinant of the equilibrated system vanishes, and the kernel refuses
    line = np.column_stack([np.linspace(-50.0, 50.0, 4), np.linspace(-20.0, 30.0, 4)])
    xn = np.ascontiguousarray(rng.uniform(-0.2, 0.2, (4, 2)))
    A, _ = _square_system(line, xn)
    assert abs(np.linalg.det(A / np.linalg.norm(A, axis=0))) < 1e-14
    assert _kernels._dlt_square_system(line, xn, np.empty(8), np.empty((8, 9))) == _kernels.SINGULAR_SYSTEM
