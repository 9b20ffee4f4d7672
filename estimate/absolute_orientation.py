"""Rotation and translation between two sets of 3D points (Church step 2, eqs. 23–27).

* :func:`absolute_orientation` — Horn (1987), "Closed-form solution of
  absolute orientation using unit quaternions": the rotation is the
  eigenvector of the largest eigenvalue of a symmetric 4×4 matrix, so it is a
  proper rotation whatever the noise.
* :func:`matrix_orientation` — the paper's Appendix B: ``R = M_c M_o⁻¹``
  (eq. 26), exact for congruent triangles but not orthonormal under noise.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from checkerpose.rotations import matrix_from_quaternion

__all__ = ["absolute_orientation", "matrix_orientation"]


def absolute_orientation(
    object_points: NDArray[np.float64], camera_points: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Least-squares (R, t) with ``camera ≈ R · object + t`` (Horn 1987).

    Parameters
    ----------
    object_points, camera_points : ndarray, shape (N, 3), N ≥ 3, not collinear

    Returns
    -------
    R : ndarray, shape (3, 3), proper rotation
    t : ndarray, shape (3,)
    """
    object_centroid = object_points.mean(axis=0)
    camera_centroid = camera_points.mean(axis=0)
    left = object_points - object_centroid
    right = camera_points - camera_centroid
    S = left.T @ right  # S[a, b] = Σ l'_a r'_b  (Horn 1987, section 4.A)
    (Sxx, Sxy, Sxz), (Syx, Syy, Syz), (Szx, Szy, Szz) = S.tolist()  # Python floats: the same sums, faster
    N = np.array(
        [
            [Sxx + Syy + Szz, Syz - Szy, Szx - Sxz, Sxy - Syx],
            [Syz - Szy, Sxx - Syy - Szz, Sxy + Syx, Szx + Sxz],
            [Szx - Sxz, Sxy + Syx, -Sxx + Syy - Szz, Syz + Szy],
            [Sxy - Syx, Szx + Sxz, Syz + Szy, -Sxx - Syy + Szz],
        ]
    )
    _, eigenvectors = np.linalg.eigh(N)
    q = eigenvectors[:, -1]  # eigenvalues ascending: the largest is last
    R = matrix_from_quaternion(q / np.linalg.norm(q))
    return R, camera_centroid - R @ object_centroid  # eq. (27)


def matrix_orientation(
    object_points: NDArray[np.float64], camera_points: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The paper's ``R = M_c M_o⁻¹`` from three points (eqs. 24–27).

    Parameters
    ----------
    object_points, camera_points : ndarray, shape (3, 3), one point per row

    Returns
    -------
    R : ndarray, shape (3, 3) — orthonormal only if the triangles are congruent
    t : ndarray, shape (3,)
    """
    o1, o2, o3 = object_points
    c1, c2, c3 = camera_points
    M_c = np.column_stack([c2 - c1, c3 - c2, np.cross(c3 - c2, c2 - c1)])  # eq. (26)
    M_o = np.column_stack([o2 - o1, o3 - o2, np.cross(o3 - o2, o2 - o1)])
    R = M_c @ np.linalg.inv(M_o)
    return R, camera_points.mean(axis=0) - R @ object_points.mean(axis=0)  # eq. (27)
