"""Rotations: matrices, unit quaternions, rotation vectors and the attitude error.

Conventions (stated once for all of checkerpose)
------------------------------------------------
* A rotation matrix ``R`` is a proper 3×3 orthonormal matrix (``RᵀR = I``,
  ``det R = +1``) acting on column vectors: ``x_a = R_a_from_b @ x_b``.
* A unit quaternion is ``(w, x, y, z)`` with ``w`` the scalar part (Horn's
  ``q0``); ``q`` and ``-q`` are the same rotation.
* A rotation vector (OpenCV's ``rvec``) is ``axis · angle`` in radians.
* The attitude error between two rotations is the angle δθ of
  ``R_1 R_2ᵀ`` (Horn 1999: "how far one would have to rotate one to bring it
  into alignment with the other"), computed as ``2·atan2(‖v‖, |w|)`` of its
  quaternion: ``arccos((trace − 1)/2)`` loses digits below ~0.01°.

Validators raise ``ValueError`` naming what was expected and what was found,
in the manner of pytransform3d's rotations module.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "attitude_error",
    "check_matrix",
    "check_quaternion",
    "icosahedral_group",
    "matrix_from_quaternion",
    "matrix_from_rotation_vector",
    "nearest_rotation",
    "quaternion_from_matrix",
    "rotation_vector_from_matrix",
]

_ORTHONORMAL_TOL = 1e-6


def check_matrix(R: ArrayLike, tolerance: float = _ORTHONORMAL_TOL) -> NDArray[np.float64]:
    """Validate a rotation matrix.

    Parameters
    ----------
    R : array_like, shape (3, 3)
        Candidate rotation matrix.
    tolerance : float
        Largest accepted ``max|RᵀR − I|`` and ``|det R − 1|``.

    Returns
    -------
    R : ndarray, shape (3, 3), float64

    Raises
    ------
    ValueError
        If ``R`` is not a finite, proper, orthonormal 3×3 matrix.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"expected a rotation matrix of shape (3, 3), found shape {R.shape}")
    if not np.all(np.isfinite(R)):
        raise ValueError(f"expected a finite rotation matrix, found non-finite entries:\n{R}")
    deviation = np.max(np.abs(R.T @ R - np.eye(3)))
    if deviation > tolerance:
        raise ValueError(f"expected an orthonormal matrix (max|RᵀR − I| ≤ {tolerance:g}), found {deviation:.3g}:\n{R}")
    det = np.linalg.det(R)
    if abs(det - 1.0) > tolerance:
        raise ValueError(f"expected a proper rotation (det R = +1), found det R = {det:.6g}")
    return R


def check_quaternion(q: ArrayLike, unit: bool = True, tolerance: float = 1e-6) -> NDArray[np.float64]:
    """Validate a quaternion ``(w, x, y, z)``; return it normalised.

    Raises
    ------
    ValueError
        If ``q`` is not a finite 4-vector, or (with ``unit``) its norm differs
        from 1 by more than ``tolerance``.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (4,):
        raise ValueError(f"expected a quaternion (w, x, y, z) of shape (4,), found shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"expected a finite quaternion, found {q}")
    norm = np.linalg.norm(q)
    if unit and abs(norm - 1.0) > tolerance:
        raise ValueError(f"expected a unit quaternion (norm 1 ± {tolerance:g}), found norm {norm:.6g}")
    if norm == 0.0:
        raise ValueError("expected a non-zero quaternion, found (0, 0, 0, 0)")
    return q / norm


def matrix_from_quaternion(q: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix of a unit quaternion ``(w, x, y, z)``.

    Horn (1987), eq. (4) of "Closed-form solution of absolute orientation
    using unit quaternions".

    Parameters
    ----------
    q : array_like, shape (4,)

    Returns
    -------
    R : ndarray, shape (3, 3)
    """
    w, x, y, z = check_quaternion(q).tolist()  # Python floats: the same IEEE products, without numpy's scalar overhead
    return np.array(
        [
            [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (y * x + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
            [2 * (z * x - w * y), 2 * (z * y + w * x), w * w - x * x - y * y + z * z],
        ]
    )


def quaternion_from_matrix(R: ArrayLike) -> NDArray[np.float64]:
    """Unit quaternion ``(w, x, y, z)`` of a rotation matrix, with ``w ≥ 0``.

    Uses the largest of the four diagonal combinations (Shepperd's method),
    so it keeps full precision for every angle.

    Parameters
    ----------
    R : array_like, shape (3, 3)

    Returns
    -------
    q : ndarray, shape (4,)
    """
    R = check_matrix(R)
    trace = np.trace(R)
    candidates = np.array([trace, R[0, 0], R[1, 1], R[2, 2]])
    k = int(np.argmax(candidates))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = np.array([s / 4, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, s / 4, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, s / 4, (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, s / 4])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def matrix_from_rotation_vector(rvec: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix of a rotation vector (axis · angle, radians), Rodrigues' formula.

    Parameters
    ----------
    rvec : array_like, shape (3,) or (3, 1)

    Returns
    -------
    R : ndarray, shape (3, 3)
    """
    rvec = np.asarray(rvec, dtype=np.float64).reshape(-1)
    if rvec.shape != (3,) or not np.all(np.isfinite(rvec)):
        raise ValueError(f"expected a finite rotation vector of 3 elements, found {rvec!r}")
    angle = np.linalg.norm(rvec)
    half = 0.5 * angle
    # sin(θ/2)/θ stays accurate near 0 through numpy's sinc: sin(πx)/(πx).
    vector_scale = 0.5 * np.sinc(half / np.pi)
    q = np.concatenate([[np.cos(half)], vector_scale * rvec])
    return matrix_from_quaternion(q / np.linalg.norm(q))


def rotation_vector_from_matrix(R: ArrayLike) -> NDArray[np.float64]:
    """Rotation vector (axis · angle, radians, angle in [0, π]) of a rotation matrix."""
    q = quaternion_from_matrix(R)
    vector_norm = np.linalg.norm(q[1:])
    angle = 2.0 * np.arctan2(vector_norm, q[0])
    if vector_norm < 1e-300:
        return np.zeros(3)
    return q[1:] * (angle / vector_norm)


def nearest_rotation(M: ArrayLike) -> NDArray[np.float64]:
    """The proper rotation nearest to ``M`` in the Frobenius norm (by SVD).

    Parameters
    ----------
    M : array_like, shape (3, 3)

    Returns
    -------
    R : ndarray, shape (3, 3), ``det R = +1``
    """
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=np.float64))
    D = np.diag([1.0, 1.0, np.linalg.det(U @ Vt)])
    return U @ D @ Vt


def attitude_error(R_1: ArrayLike, R_2: ArrayLike) -> NDArray[np.float64] | float:
    """Angle δθ (radians) of ``dR = R_1 R_2ᵀ`` (Horn 1999, Monte Carlo section).

    Computed from the matrix as ``atan2(‖a‖, trace(dR) − 1)``, ``a`` the
    axial vector of ``dR − dRᵀ`` (‖a‖ = 2 sin δθ, trace − 1 = 2 cos δθ); that is
    ``2·atan2(‖v‖, |w|)`` of dR's unit quaternion (w, v), without forming it,
    and keeps full precision at every angle, unlike ``arccos((trace − 1)/2)``.

    Parameters
    ----------
    R_1, R_2 : array_like, shape (..., 3, 3)
        Rotations; leading dimensions broadcast.

    Returns
    -------
    angle : float or ndarray, shape (...)
        In radians, in [0, π].
    """
    R_1 = np.asarray(R_1, dtype=np.float64)
    R_2 = np.asarray(R_2, dtype=np.float64)
    dR = R_1 @ np.swapaxes(R_2, -1, -2)
    # With ‖v‖ = sin(θ/2), |w| = cos(θ/2): 2·atan2(‖v‖, |w|) = atan2(sin θ, cos θ),
    # and the matrix gives both directly: ‖antisym(dR)‖ = 2 sin θ and
    # trace(dR) − 1 = 2 cos θ (Horn 1999: Trace(dR) = 1 + 2 cos δθ). This is
    # exact for every angle in [0, π], unlike arccos((trace − 1)/2).
    trace = np.trace(dR, axis1=-2, axis2=-1)
    antisym = np.stack(
        [dR[..., 2, 1] - dR[..., 1, 2], dR[..., 0, 2] - dR[..., 2, 0], dR[..., 1, 0] - dR[..., 0, 1]], axis=-1
    )
    angle = np.arctan2(np.linalg.norm(antisym, axis=-1), trace - 1.0)
    return float(angle) if np.ndim(angle) == 0 else angle


def icosahedral_group() -> NDArray[np.float64]:
    """The 60 rotations of the icosahedral group (the paper's systematic starts).

    Built as the closure of two generators — 72° about a five-fold axis and
    120° about a three-fold axis of the same icosahedron — under
    multiplication.

    Returns
    -------
    R : ndarray, shape (60, 3, 3)
    """
    phi = (1.0 + np.sqrt(5.0)) / 2.0
    five_fold_axis = np.array([0.0, 1.0, phi]) / np.sqrt(1.0 + phi * phi)  # an icosahedron vertex
    three_fold_axis = np.array([1.0, 1.0, 1.0]) / np.sqrt(3.0)  # a face centre of the same solid
    generators = [
        matrix_from_rotation_vector(five_fold_axis * (2 * np.pi / 5)),
        matrix_from_rotation_vector(three_fold_axis * (2 * np.pi / 3)),
    ]
    group = [np.eye(3)]
    frontier = [np.eye(3)]
    while frontier:
        new = []
        for g in frontier:
            for h in generators:
                candidate = h @ g
                if not any(np.allclose(candidate, e, atol=1e-9) for e in group):
                    group.append(candidate)
                    new.append(candidate)
        frontier = new
    if len(group) != 60:  # pragma: no cover - a property of the construction
        raise RuntimeError(f"icosahedral closure produced {len(group)} rotations, expected 60")
    return np.array(group)
