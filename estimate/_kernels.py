"""Compiled kernels shared by the single and the batched estimators.

One implementation of the paper's projective method (Appendix A, eqs. 10–15)
and of the perspective refinement (eq. 16) serves both ``projective`` /
``perspective`` and ``projective_batch`` / ``perspective_batch``: the batch
functions run the same kernel over trials in a compiled loop.

All kernels take planar target points ``obj`` (N, 2) in mm. The projective
kernel works in normalised image coordinates ``((u − cx)/fx, (v − cy)/fy)``,
i.e. "measurements referred to the principal point" with f = 1 (scaling image
coordinates by one factor changes T by ``diag(s, s, 1)`` and leaves the
least-squares problem of eq. (17) equivalent, so this is the paper's method).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange, types
from numba.np.linalg import _LAPACK, F_INT_nptype

# LAPACK's dgetrf / dgesv through numba's own bindings (scipy's LAPACK): the very routines np.linalg.det
# and np.linalg.solve call inside a kernel, without their generic wrappers, which cost seconds to compile
# on the first call in a fresh environment. ``_LAPACK()`` loads the bindings (numba.np.linalg.ensure_lapack).
_LAPACK()
_lapack_getrf = _LAPACK.numba_xxgetrf(types.float64)
_lapack_gesv = _LAPACK.numba_xgesv(types.float64)
_DOUBLE = ord("d")  # LAPACK's kind letter for float64

# Status codes returned by the kernels (see REASONS).
OK = 0
SINGULAR_SYSTEM = 1
DEGENERATE_HOMOGRAPHY = 2
BEHIND_CAMERA = 3
NOT_CONVERGED = 4
NON_FINITE = 5

REASONS = {
    OK: "",
    SINGULAR_SYSTEM: "the linear system for T is singular (points degenerate)",
    DEGENERATE_HOMOGRAPHY: (
        "the homography T has no physical reading (vanishing-point axes or magnification degenerate)"
    ),
    BEHIND_CAMERA: "the solution puts target points behind the camera",
    NOT_CONVERGED: "the iteration did not converge within the iteration limit",
    NON_FINITE: "the computation produced a non-finite value",
}

_STEP_TOLERANCE = 1e-12  # relative step size taken as convergence: what remains is ~1e-13
_TRUSTED_STEP = 1e-7  # below this an undamped Gauss–Newton step is taken without a cost test


@njit(cache=True)
def _copy_vector(source, target):
    """target[:] = source, element by element (1-D arrays of one length).

    Explicit loops, here and in ``_copy_matrix``: numba's slice assignment compiles its broadcasting
    machinery (seconds on the first call in a fresh environment) for a copy of a few numbers.
    """
    for i in range(source.shape[0]):
        target[i] = source[i]


@njit(cache=True)
def _copy_matrix(source, target):
    """target[:, :] = source, element by element (2-D arrays of one shape)."""
    for i in range(source.shape[0]):
        for j in range(source.shape[1]):
            target[i, j] = source[i, j]


@njit(cache=True)
def _cross(a, b):
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@njit(cache=True)
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True)
def _fortran_copy(A):
    """A (n, n) copied into Fortran order, as LAPACK reads it: the C array of Aᵀ."""
    n = A.shape[0]
    copy = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            copy[j, i] = A[i, j]
    return copy


@njit(cache=True)
def _determinant(A):
    """det A (n, n), bitwise as ``np.linalg.det`` in numba computes it: sign · exp(Σ log|u_kk|) of A's LU.

    Raises ``np.linalg.LinAlgError`` on a non-finite A, as ``np.linalg.det`` does.
    """
    n = A.shape[0]
    for i in range(n):
        for j in range(n):
            if not np.isfinite(A[i, j]):
                raise np.linalg.LinAlgError("Array must not contain infs or NaNs.")
    lu = _fortran_copy(A)
    pivots = np.empty(n, dtype=F_INT_nptype)
    if _lapack_getrf(_DOUBLE, n, n, lu.ctypes, n, pivots.ctypes) > 0:
        return 0.0  # an exactly singular factor: numba's slogdet gives (0, -inf), det 0
    sign = 1
    for k in range(n):
        sign = sign + (pivots[k] != (k + 1))
    sign = sign & 1
    if sign == 0:
        sign = -1
    log_abs = 0.0
    for k in range(n):
        u = lu[k, k]  # lu holds LUᵀ's C layout: its diagonal is LU's
        if u < 0.0:
            sign = -sign
            u = -u
        log_abs = log_abs + np.log(u)
    return (sign + 0.0) * np.exp(log_abs)


@njit(cache=True)
def _solve(A, b):
    """x (n,) with A x = b for a regular A (n, n) — LAPACK's dgesv, bitwise as ``np.linalg.solve``."""
    n = A.shape[0]
    lu = _fortran_copy(A)
    x = b.copy()
    pivots = np.empty(n, dtype=F_INT_nptype)
    if _lapack_gesv(_DOUBLE, n, 1, lu.ctypes, n, pivots.ctypes, x.ctypes, n) != 0:
        raise np.linalg.LinAlgError("Matrix is singular to machine precision.")
    return x


@njit(cache=True)
def _dlt_square_system(obj, xn, sol):
    """Eq. (20): the eight equations of four correspondences (eq. 17, t33 = 1), solved directly.

    Unknowns (t11, t12, t13, t21, t22, t23, t31, t32); columns are equilibrated
    first (mm against normalised units), a change of scale of the unknowns.
    """
    A = np.zeros((8, 8))
    b = np.empty(8)
    for i in range(4):
        x, y = obj[i, 0], obj[i, 1]
        u, v = xn[i, 0], xn[i, 1]
        A[i, 0] = x
        A[i, 1] = y
        A[i, 2] = 1.0
        A[i, 6] = -x * u
        A[i, 7] = -y * u
        b[i] = u
        A[4 + i, 3] = x
        A[4 + i, 4] = y
        A[4 + i, 5] = 1.0
        A[4 + i, 6] = -x * v
        A[4 + i, 7] = -y * v
        b[4 + i] = v
    scale = np.empty(8)
    for j in range(8):
        s = 0.0
        for i in range(8):
            s += A[i, j] * A[i, j]
        if s == 0.0:
            return SINGULAR_SYSTEM
        scale[j] = 1.0 / np.sqrt(s)
        for i in range(8):
            A[i, j] *= scale[j]
    if abs(_determinant(A)) < 1e-14:
        return SINGULAR_SYSTEM
    x_scaled = _solve(A, b)
    for j in range(8):
        sol[j] = x_scaled[j] * scale[j]
    return OK


@njit(cache=True)
def _dlt_partitioned_least_squares(obj, xn, sol):
    """Least squares of eq. (17) with t33 = 1 for N > 4, exploiting its block structure.

    Appendix A notes the two blocks of zeros "can be exploited to partition the
    matrix". With A1 = [x y 1] (N × 3), U = [x·u  y·u], V = [x·v  y·v] and
    c = (t31, t32): the rows read A1·(t11, t12, t13) = u + U c and
    A1·(t21, t22, t23) = v + V c. For a given c the best first two rows of T
    are A1⁺(u + Uc) and A1⁺(v + Vc); with P = I − A1 A1⁺ what remains is
    min ‖P(u + Uc)‖² + ‖P(v + Vc)‖², a 2 × 2 system in c. The same minimiser
    as the full 2N × 8 least squares, in O(N) operations; P through an
    orthonormal basis Q of the columns of A1 (Gram–Schmidt, twice).
    """
    n = obj.shape[0]
    Q = np.empty((n, 3))
    Rg = np.zeros((3, 3))
    for i in range(n):
        Q[i, 0] = 1.0
        Q[i, 1] = obj[i, 0]
        Q[i, 2] = obj[i, 1]
    for j in range(3):
        for _ in range(2):  # re-orthogonalisation keeps Q orthonormal to rounding
            for k in range(j):
                d = 0.0
                for i in range(n):
                    d += Q[i, k] * Q[i, j]
                Rg[k, j] += d
                for i in range(n):
                    Q[i, j] -= d * Q[i, k]
        norm = 0.0
        for i in range(n):
            norm += Q[i, j] * Q[i, j]
        norm = np.sqrt(norm)
        if norm == 0.0:
            return SINGULAR_SYSTEM
        Rg[j, j] = norm
        for i in range(n):
            Q[i, j] /= norm
    # columns to project: u, v, x·u, y·u, x·v, y·v
    Z = np.empty((n, 6))
    for i in range(n):
        x, y = obj[i, 0], obj[i, 1]
        u, v = xn[i, 0], xn[i, 1]
        Z[i, 0] = u
        Z[i, 1] = v
        Z[i, 2] = x * u
        Z[i, 3] = y * u
        Z[i, 4] = x * v
        Z[i, 5] = y * v
    QtZ = np.zeros((3, 6))
    for k in range(3):
        for c in range(6):
            d = 0.0
            for i in range(n):
                d += Q[i, k] * Z[i, c]
            QtZ[k, c] = d
    PZ = np.empty((n, 6))
    for i in range(n):
        for c in range(6):
            PZ[i, c] = Z[i, c] - Q[i, 0] * QtZ[0, c] - Q[i, 1] * QtZ[1, c] - Q[i, 2] * QtZ[2, c]
    # (UᵀPU + VᵀPV) c = −(UᵀPu + VᵀPv)
    m00 = m01 = m11 = r0 = r1 = 0.0
    for i in range(n):
        m00 += PZ[i, 2] * PZ[i, 2] + PZ[i, 4] * PZ[i, 4]
        m01 += PZ[i, 2] * PZ[i, 3] + PZ[i, 4] * PZ[i, 5]
        m11 += PZ[i, 3] * PZ[i, 3] + PZ[i, 5] * PZ[i, 5]
        r0 -= PZ[i, 2] * PZ[i, 0] + PZ[i, 4] * PZ[i, 1]
        r1 -= PZ[i, 3] * PZ[i, 0] + PZ[i, 5] * PZ[i, 1]
    det = m00 * m11 - m01 * m01
    if not det > 1e-14 * (m00 * m11):
        return SINGULAR_SYSTEM
    t31 = (m11 * r0 - m01 * r1) / det
    t32 = (m00 * r1 - m01 * r0) / det
    # first two rows: A1⁺(u + Uc) = Rg⁻¹ Qᵀ(u + Uc), in the column order (1, x, y)
    for row in range(2):
        base, cx, cy = (0, 2, 3) if row == 0 else (1, 4, 5)
        w = np.empty(3)
        for k in range(3):
            w[k] = QtZ[k, base] + QtZ[k, cx] * t31 + QtZ[k, cy] * t32
        coef = np.empty(3)
        for k in range(2, -1, -1):
            s = w[k]
            for m in range(k + 1, 3):
                s -= Rg[k, m] * coef[m]
            coef[k] = s / Rg[k, k]
        # coef = (t_r3, t_r1, t_r2) for columns (1, x, y)
        sol[3 * row + 0] = coef[1]
        sol[3 * row + 1] = coef[2]
        sol[3 * row + 2] = coef[0]
    sol[6] = t31
    sol[7] = t32
    return OK


@njit(cache=True)
def projective_kernel(obj, xn, R_out, t_out):
    """The paper's projective method in normalised image coordinates.

    Parameters
    ----------
    obj : (N, 2) target points, mm.
    xn : (N, 2) normalised image points, (u − cx)/fx, (v − cy)/fy.
    R_out : (3, 3) written with the rotation (eq. 12).
    t_out : (3,) written with the translation, mm.

    Returns
    -------
    status : int
    """
    sol = np.empty(8)
    if obj.shape[0] == 4:
        status = _dlt_square_system(obj, xn, sol)
    else:
        status = _dlt_partitioned_least_squares(obj, xn, sol)
    if status != OK:
        return status
    for j in range(8):
        if not np.isfinite(sol[j]):
            return NON_FINITE
    t11, t12, t13, t21, t22, t23, t31, t32 = sol[0], sol[1], sol[2], sol[3], sol[4], sol[5], sol[6], sol[7]
    t33 = 1.0

    # eq. (11): directions of the target's x and y axes, f = 1
    ax = np.array([t11, t21, t31])
    ay = np.array([t12, t22, t32])
    # eqs. (14)-(15): x' = x + αy, y' = y + αx with α²(x·y) + α(x·x + y·y) + x·y = 0.
    # The root of smallest magnitude in the cancellation-free form
    # α = −2c / (b + sqrt(b² − 4c²)), which avoids the ill-conditioning the
    # paper notes (x·y small).
    c = _dot(ax, ay)
    bq = _dot(ax, ax) + _dot(ay, ay)
    disc = bq * bq - 4.0 * c * c
    if bq <= 0.0 or disc < 0.0:
        return DEGENERATE_HOMOGRAPHY
    alpha = -2.0 * c / (bq + np.sqrt(disc))
    x_axis = np.empty(3)
    y_axis = np.empty(3)
    for r in range(3):  # scalar loops, not array expressions: the same arithmetic, less to compile
        x_axis[r] = ax[r] + alpha * ay[r]
        y_axis[r] = ay[r] + alpha * ax[r]
    nx = np.sqrt(_dot(x_axis, x_axis))
    ny = np.sqrt(_dot(y_axis, y_axis))
    if nx == 0.0 or ny == 0.0:
        return DEGENERATE_HOMOGRAPHY
    for r in range(3):
        x_axis[r] /= nx
        y_axis[r] /= ny
    z_axis = _cross(x_axis, y_axis)  # eq. (12): ẑ = x̂ × ŷ
    for r in range(3):
        R_out[r, 0] = x_axis[r]
        R_out[r, 1] = y_axis[r]
        R_out[r, 2] = z_axis[r]

    # eq. (13): t ∥ (t13, t23, f·t33); the origin images at (t13/t33, t23/t33).
    # Magnification M of a line in the target plane parallel to the image
    # plane: its camera-frame direction is e_z × ẑ = (−z2, z1, 0).
    d_camera = np.array([-z_axis[1], z_axis[0], 0.0])
    nd = np.sqrt(_dot(d_camera, d_camera))
    if nd < 1e-12:
        # fronto-parallel: every in-plane direction is parallel to the image plane
        d_camera = x_axis.copy()
        nd = 1.0
    for r in range(3):
        d_camera[r] /= nd
    # unit length (1 mm); the printed (−z2, z1) has length sqrt(z1² + z2²)
    # Correction (a): (−z2, z1, 0) is a direction in CAMERA coordinates, but T
    # maps TARGET-plane coordinates, so express it in the target frame first:
    # d_t = Rᵀ d_c (its third component is ~0, since d_c ⊥ ẑ). Using
    # (−z2, z1) as target coordinates is right only without a rotation about
    # the target normal.
    da = R_out[0, 0] * d_camera[0] + R_out[1, 0] * d_camera[1] + R_out[2, 0] * d_camera[2]
    db = R_out[0, 1] * d_camera[0] + R_out[1, 1] * d_camera[1] + R_out[2, 1] * d_camera[2]
    h0 = t11 * da + t12 * db + t13
    h1 = t21 * da + t22 * db + t23
    h2 = t31 * da + t32 * db + t33
    if h2 == 0.0:
        return DEGENERATE_HOMOGRAPHY
    du = h0 / h2 - t13 / t33
    dv = h1 / h2 - t23 / t33
    image_length = np.sqrt(du * du + dv * dv)
    target_length = np.sqrt(da * da + db * db)
    if image_length == 0.0 or target_length == 0.0:
        return DEGENERATE_HOMOGRAPHY
    magnification = image_length / target_length  # = f / z_o, with f = 1
    # Correction (b): z_o = f / M, and (t13, t23, f·t33) has z-component f·t33,
    # so the scale is (f/M)/(f·t33) = 1/(M·t33) — not the printed M/(f·t33).
    s = 1.0 / (magnification * t33)
    t_out[0] = t13 * s
    t_out[1] = t23 * s
    t_out[2] = t33 * s
    for r in range(3):
        if not np.isfinite(t_out[r]):
            return NON_FINITE
    return OK


@njit(cache=True)
def reprojection_cost(obj, img, fx, fy, cx, cy, R, t):
    """Sum of squared pixel errors and the smallest depth of the points."""
    cost = 0.0
    min_depth = np.inf
    for i in range(obj.shape[0]):
        x, y = obj[i, 0], obj[i, 1]
        X = R[0, 0] * x + R[0, 1] * y + t[0]
        Y = R[1, 0] * x + R[1, 1] * y + t[1]
        Z = R[2, 0] * x + R[2, 1] * y + t[2]
        if Z < min_depth:
            min_depth = Z
        du = fx * X / Z + cx - img[i, 0]
        dv = fy * Y / Z + cy - img[i, 1]
        cost += du * du + dv * dv
    return cost, min_depth


@njit(cache=True)
def normal_equations(obj, img, fx, fy, cx, cy, R, t, JtJ, Jtr):
    """Accumulate JᵀJ (6×6) and Jᵀr (6) of the pixel residuals w.r.t. (q, t).

    q is the vector part of a unit quaternion applied on the left of R
    (q0 = sqrt(1 − |q|²)); at q = 0, ∂(R(q) p)/∂q = −2 [p]×.
    """
    for r in range(6):
        Jtr[r] = 0.0
        for c in range(6):
            JtJ[r, c] = 0.0
    ju = np.empty(6)
    jv = np.empty(6)
    for i in range(obj.shape[0]):
        x, y = obj[i, 0], obj[i, 1]
        px = R[0, 0] * x + R[0, 1] * y
        py = R[1, 0] * x + R[1, 1] * y
        pz = R[2, 0] * x + R[2, 1] * y
        X = px + t[0]
        Y = py + t[1]
        Z = pz + t[2]
        iz = 1.0 / Z
        ru = fx * X * iz + cx - img[i, 0]
        rv = fy * Y * iz + cy - img[i, 1]
        # ∂u/∂X_c = (fx/Z, 0, −fx X/Z²), ∂v/∂X_c = (0, fy/Z, −fy Y/Z²)
        a0 = fx * iz
        a2 = -fx * X * iz * iz
        b1 = fy * iz
        b2 = -fy * Y * iz * iz
        # rows of −2[p]×: (0, 2pz, −2py), (−2pz, 0, 2px), (2py, −2px, 0)
        ju[0] = a2 * 2.0 * py
        ju[1] = a0 * 2.0 * pz - a2 * 2.0 * px
        ju[2] = -a0 * 2.0 * py
        ju[3] = a0
        ju[4] = 0.0
        ju[5] = a2
        jv[0] = -b1 * 2.0 * pz + b2 * 2.0 * py
        jv[1] = -b2 * 2.0 * px
        jv[2] = b1 * 2.0 * px
        jv[3] = 0.0
        jv[4] = b1
        jv[5] = b2
        for r in range(6):
            Jtr[r] += ju[r] * ru + jv[r] * rv
            for c in range(r, 6):
                JtJ[r, c] += ju[r] * ju[c] + jv[r] * jv[c]
    for r in range(6):
        for c in range(r):
            JtJ[r, c] = JtJ[c, r]


@njit(cache=True)
def _cholesky_solve(A, b, out):
    """Solve A x = b for symmetric positive definite A (6×6); False if not SPD."""
    n = A.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if s <= 0.0 or not np.isfinite(s):
            return False
        L[j, j] = np.sqrt(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    y = np.empty(n)
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]
    return True


@njit(cache=True)
def _left_rotate(q, R, R_new):
    """R_new = R(q0, q) · R with q0 = sqrt(1 − |q|²) (Horn 1987, eq. 4)."""
    qq = q[0] * q[0] + q[1] * q[1] + q[2] * q[2]
    w = np.sqrt(1.0 - qq)
    x, y, z = q[0], q[1], q[2]
    Q = np.empty((3, 3))
    Q[0, 0] = w * w + x * x - y * y - z * z
    Q[0, 1] = 2.0 * (x * y - w * z)
    Q[0, 2] = 2.0 * (x * z + w * y)
    Q[1, 0] = 2.0 * (y * x + w * z)
    Q[1, 1] = w * w - x * x + y * y - z * z
    Q[1, 2] = 2.0 * (y * z - w * x)
    Q[2, 0] = 2.0 * (z * x - w * y)
    Q[2, 1] = 2.0 * (z * y + w * x)
    Q[2, 2] = w * w - x * x - y * y + z * z
    for r in range(3):
        for c in range(3):
            R_new[r, c] = Q[r, 0] * R[0, c] + Q[r, 1] * R[1, c] + Q[r, 2] * R[2, c]


@njit(cache=True)
def perspective_kernel(obj, img, fx, fy, cx, cy, R, t, max_iterations, JtJ_out):
    """Minimise the sum of squared image errors (eq. 16) from (R, t), in place.

    Levenberg–Marquardt over (q, t): q the vector part of a unit quaternion
    about the current estimate, re-linearised every step (q = 0 at each
    linearisation), t in mm. Starts as pure Gauss–Newton (λ = 0) and damps
    only when a step fails to lower the cost.

    Returns
    -------
    status : int
    cost : float
        Final sum of squared pixel errors.
    iterations : int
        Accepted steps.

    ``JtJ_out`` (6×6) receives JᵀJ at the solution, for the covariance.
    """
    cost, min_depth = reprojection_cost(obj, img, fx, fy, cx, cy, R, t)
    if min_depth <= 0.0:
        return BEHIND_CAMERA, cost, 0
    if not np.isfinite(cost):
        return NON_FINITE, cost, 0
    JtJ = np.empty((6, 6))
    Jtr = np.empty(6)
    A = np.empty((6, 6))
    rhs = np.empty(6)
    step = np.empty(6)
    R_new = np.empty((3, 3))
    t_new = np.empty(3)
    lam = 0.0
    iterations = 0
    status = NOT_CONVERGED
    previous_step = np.inf
    while iterations < max_iterations:
        normal_equations(obj, img, fx, fy, cx, cy, R, t, JtJ, Jtr)
        accepted = False
        converged = False
        while True:
            for r in range(6):
                rhs[r] = -Jtr[r]
                for c in range(6):
                    A[r, c] = JtJ[r, c]
                A[r, r] += lam * JtJ[r, r]
            solved = _cholesky_solve(A, rhs, step)
            t_norm = np.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2])
            step_size = np.inf
            if solved:
                q_size = np.sqrt(step[0] * step[0] + step[1] * step[1] + step[2] * step[2])
                t_size = np.sqrt(step[3] * step[3] + step[4] * step[4] + step[5] * step[5]) / t_norm
                step_size = max(q_size, t_size)
            if step_size < 0.5:
                _left_rotate(step[:3], R, R_new)
                for r in range(3):
                    t_new[r] = t[r] + step[3 + r]
                new_cost, new_depth = reprojection_cost(obj, img, fx, fy, cx, cy, R_new, t_new)
                # Inside the quadratic region (a tiny undamped step) the cost
                # difference is below rounding and says nothing: trust Gauss–Newton.
                trusted = lam == 0.0 and step_size < _TRUSTED_STEP
                if new_depth > 0.0 and (new_cost <= cost or trusted):
                    _copy_matrix(R_new, R)
                    _copy_vector(t_new, t)
                    cost = new_cost
                    accepted = True
                    # converged: at machine precision, or at the rounding floor
                    # where the steps stop shrinking
                    converged = step_size < _STEP_TOLERANCE or (
                        trusted and step_size < 1e-10 and step_size > 0.25 * previous_step
                    )
                    previous_step = step_size
                    break
            lam = 1e-6 if lam == 0.0 else lam * 10.0
            if lam > 1e12:
                converged = True  # no descent direction left: a stationary point
                break
        if accepted:
            iterations += 1
            lam = 0.0 if lam <= 1e-6 else lam / 10.0
        if converged:
            status = OK
            break
    normal_equations(obj, img, fx, fy, cx, cy, R, t, JtJ_out, Jtr)
    if not np.isfinite(cost):
        return NON_FINITE, cost, iterations
    return status, cost, iterations


@njit(cache=True)
def _normalise_points(img, fx, fy, cx, cy):
    xn = np.empty_like(img)
    for i in range(img.shape[0]):
        xn[i, 0] = (img[i, 0] - cx) / fx
        xn[i, 1] = (img[i, 1] - cy) / fy
    return xn


@njit(cache=True, parallel=True)
def projective_batch_kernel(obj, img, fx, fy, cx, cy, R_out, t_out, status_out):
    """``projective_kernel`` over trials: img (B, N, 2) pixels.

    Writes each trial's R (B, 3, 3), t (B, 3) and kernel status (B,); the
    checks on the result (finite, a rotation, in front, plausible RMS) are
    the single estimators', applied by the Python front end.
    """
    for b in prange(img.shape[0]):
        xn = _normalise_points(img[b], fx, fy, cx, cy)
        R = np.empty((3, 3))
        t = np.empty(3)
        status_out[b] = projective_kernel(obj, xn, R, t)
        _copy_matrix(R, R_out[b])
        _copy_vector(t, t_out[b])


@njit(cache=True, parallel=True)
def perspective_batch_kernel(obj, img, fx, fy, cx, cy, max_iterations, run, R_io, t_io, status_out, iterations_out):
    """``perspective_kernel`` over the trials with ``run[b]``, from the starts in R_io / t_io, in place.

    img (B, N, 2) pixels; R_io (B, 3, 3), t_io (B, 3) mm hold the starts and
    receive the results; status_out, iterations_out (B,). Trials with
    ``run[b]`` false are left untouched.
    """
    for b in prange(img.shape[0]):
        if not run[b]:
            continue
        R = R_io[b].copy()
        t = t_io[b].copy()
        JtJ = np.empty((6, 6))
        status, _cost, iterations = perspective_kernel(obj, img[b], fx, fy, cx, cy, R, t, max_iterations, JtJ)
        _copy_matrix(R, R_io[b])
        _copy_vector(t, t_io[b])
        status_out[b] = status
        iterations_out[b] = iterations


# --- Church's 3-point method (Appendix B): every positive solution of the cosine-law equations (21) -------
#
# Cancellation-free form. With s_ij = 1 − cos θ_ij = ‖b̂_i − b̂_j‖²/2 (from the chord, exact to rounding
# even for nearly parallel rays), eq. (21) reads (r_i − r_j)² + 2 r_i r_j s_ij = d_ij². Written with
# cos θ_ij, a far target (rays ~0.1 rad apart, legs ~10× the sides) loses (r/d)² ≈ 100× to cancellation
# in every residual and in the quartic's coefficients, and three solutions within ~1 % of each other
# then come out of the quartic ~1e-5 off — enough for Newton to fall into a neighbour and lose one.

P3P_CANDIDATES = 20  # 4 roots of the quartic × 5 values of u each
_P3P_NEWTON_STEPS = 40  # quadratic convergence needs ~5; at a near-double root it is linear
_P3P_RESIDUAL_TOLERANCE = 1e-10  # largest residual of (21) relative to the largest squared side
_P3P_DISTINCT_TOLERANCE = 1e-7  # solutions closer than this, relative to the longest side, are one


@njit(cache=True)
def _polynomial_roots(coefficients, roots):
    """Complex roots of a polynomial (lowest degree first, length 5) by companion-matrix eigenvalues.

    Leading coefficients below 1e-13 of the largest are dropped (those roots lie beyond ~1e13);
    the roots of lower degree fill ``roots`` first, the rest is NaN. Returns the degree.
    """
    scale = 0.0
    for c in coefficients:
        scale = max(scale, abs(c))
    for i in range(roots.shape[0]):
        roots[i] = np.nan
    if scale == 0.0:
        return 0
    degree = coefficients.shape[0] - 1
    while degree > 0 and abs(coefficients[degree]) <= 1e-13 * scale:
        degree -= 1
    if degree == 0:
        return 0
    companion = np.zeros((degree, degree), dtype=np.complex128)
    for j in range(degree):  # first row: −c_{d−1}/c_d … −c_0/c_d
        companion[0, j] = -coefficients[degree - 1 - j] / coefficients[degree]
    for j in range(1, degree):
        companion[j, j - 1] = 1.0
    eigenvalues = np.linalg.eigvals(companion)
    for j in range(degree):
        roots[j] = eigenvalues[j]
    return degree


@njit(cache=True)
def _cosine_law_residuals(r, s12, s23, s31, d12, d23, d31, e):
    """e_ij = (r_i − r_j)² + 2 r_i r_j s_ij − d_ij² (eq. 21), pairs (1,2), (2,3), (3,1); returns max|e|."""
    e[0] = (r[0] - r[1]) ** 2 + 2.0 * r[0] * r[1] * s12 - d12
    e[1] = (r[1] - r[2]) ** 2 + 2.0 * r[1] * r[2] * s23 - d23
    e[2] = (r[2] - r[0]) ** 2 + 2.0 * r[2] * r[0] * s31 - d31
    return max(abs(e[0]), abs(e[1]), abs(e[2]))


@njit(cache=True)
def _cosine_law_newton(r, s12, s23, s31, d12, d23, d31):
    """Eq. (22), r' = r − D⁻¹e, in place (D⁻¹e by Cramer's rule on the sparse D); returns max|e|."""
    e = np.empty(3)
    for _ in range(_P3P_NEWTON_STEPS):
        _cosine_law_residuals(r, s12, s23, s31, d12, d23, d31, e)
        r1, r2, r3 = r[0], r[1], r[2]
        # D = [[a, b, 0], [0, c, d], [g, 0, h]], ∂e_ij/∂r_i = 2(r_i − r_j) + 2 r_j s_ij
        a, b = 2.0 * (r1 - r2) + 2.0 * r2 * s12, 2.0 * (r2 - r1) + 2.0 * r1 * s12
        c, d = 2.0 * (r2 - r3) + 2.0 * r3 * s23, 2.0 * (r3 - r2) + 2.0 * r2 * s23
        g, h = 2.0 * (r1 - r3) + 2.0 * r3 * s31, 2.0 * (r3 - r1) + 2.0 * r1 * s31
        det = a * c * h + b * d * g
        if det == 0.0 or not np.isfinite(det):
            break
        step1 = (e[0] * c * h - b * e[1] * h + b * d * e[2]) / det
        step2 = (a * e[1] * h - a * d * e[2] + e[0] * d * g) / det
        step3 = (a * c * e[2] + b * g * e[1] - c * g * e[0]) / det
        if not (np.isfinite(step1) and np.isfinite(step2) and np.isfinite(step3)):
            break
        r[0] = r1 - step1
        r[1] = r2 - step2
        r[2] = r3 - step3
        if max(abs(step1), abs(step2), abs(step3)) <= 1e-16 * max(abs(r[0]), abs(r[1]), abs(r[2])):
            break
    return _cosine_law_residuals(r, s12, s23, s31, d12, d23, d31, e)


@njit(cache=True)
def p3p_leg_lengths_kernel(s12, s23, s31, d12, d23, d31, out):
    """Every positive solution (r1, r2, r3) of eqs. (21) for one triangle.

    ``s`` are 1 − cos of the angles between the rays, ``d`` the squared
    sides (pairs (1,2), (2,3), (3,1)). ``out`` (P3P_CANDIDATES, 3) receives
    the distinct solutions, best converged first; returns their count.

    With r2 = u r1, r3 = v r1, w = v − 1, x = u − 1, K = 1 + v² − 2v cos31
    = w² + 2 s31 w + 2 s31 and r1² = d31/K:
      (A) (u − v)² + 2uv s23 = (d23/d31) K
      (B) x² + 2 s12 x + 2 s12 = (d12/d31) K
    (A) − (B) is linear in u: x = (Nu − Du)/Du with Nu = w² + 2w − ρK,
    ρ = (d23 − d12)/d31, and Du = 2 c23 w + 2(s12 − s23); substituting into
    (B)·Du² gives the quartic in w
      (Nu − Du)² + 2 s12 Nu Du − (d12/d31) K Du² = 0,
    the classical quartic (Grunert 1841) shifted to w = v − 1, where far
    targets put its roots (v ≈ 1) and where its coefficients carry no
    cancellation. Every root's real part is a candidate (a near-double root
    comes out as a complex pair), each with every x the equations allow —
    the ratio above, both roots of (B), both roots of (A): where two
    solutions share v, Du → 0 and only (B) separates them. Each candidate is
    polished by Newton on the full system and kept if it converges to a
    positive point with vanishing residuals.
    """
    c23 = 1.0 - s23
    rho_12 = d12 / d31
    rho_23 = d23 / d31
    rho = (d23 - d12) / d31
    K = np.array([2.0 * s31, 2.0 * s31, 1.0])
    Nu = np.array([-rho * K[0], 2.0 - rho * K[1], 1.0 - rho * K[2]])
    Du = np.array([2.0 * (s12 - s23), 2.0 * c23])
    N_minus_D = np.array([Nu[0] - Du[0], Nu[1] - Du[1], Nu[2]])
    quartic = np.zeros(5)
    for i in range(3):
        for j in range(3):
            quartic[i + j] += N_minus_D[i] * N_minus_D[j]
    for i in range(3):
        for j in range(2):
            quartic[i + j] += 2.0 * s12 * Nu[i] * Du[j]
    for i in range(2):
        for j in range(2):
            for k in range(3):
                quartic[i + j + k] -= rho_12 * Du[i] * Du[j] * K[k]
    roots = np.empty(4, dtype=np.complex128)
    _polynomial_roots(quartic, roots)

    scale_sq = max(d12, d23, d31)
    candidates = np.empty((P3P_CANDIDATES, 3))
    residuals = np.full(P3P_CANDIDATES, np.inf)
    r = np.empty(3)
    x = np.empty(5)
    sin_sq_12 = s12 * (2.0 - s12)
    sin_sq_23 = s23 * (2.0 - s23)
    for i in range(4):
        w = roots[i].real
        if not np.isfinite(w):
            continue
        v = 1.0 + w
        k_w = w * w + 2.0 * s31 * (w + 1.0)
        if not k_w > 0.0:
            continue
        r1 = np.sqrt(d31 / k_w)
        du = Du[0] + Du[1] * w
        nu = Nu[0] + w * (Nu[1] + w * Nu[2])
        x[0] = (nu - du) / du if du != 0.0 else np.nan
        root_b = np.sqrt(max(rho_12 * k_w - sin_sq_12, 0.0))
        x[1], x[2] = -s12 + root_b, -s12 - root_b
        root_a = np.sqrt(max(rho_23 * k_w - v * v * sin_sq_23, 0.0))
        x[3], x[4] = w - v * s23 + root_a, w - v * s23 - root_a
        for j in range(5):
            slot = 5 * i + j
            if not np.isfinite(x[j]):
                continue
            r[0], r[1], r[2] = r1, (1.0 + x[j]) * r1, v * r1
            residual = _cosine_law_newton(r, s12, s23, s31, d12, d23, d31) / scale_sq
            if r[0] > 0.0 and r[1] > 0.0 and r[2] > 0.0 and residual <= _P3P_RESIDUAL_TOLERANCE:
                candidates[slot] = r
                residuals[slot] = residual
    order = np.argsort(residuals)  # best converged first: it stands for its cluster
    tolerance = _P3P_DISTINCT_TOLERANCE * np.sqrt(scale_sq)
    count = 0
    for slot in order:
        if not np.isfinite(residuals[slot]):
            break
        distinct = True
        for k in range(count):
            if (
                max(
                    abs(candidates[slot, 0] - out[k, 0]),
                    abs(candidates[slot, 1] - out[k, 1]),
                    abs(candidates[slot, 2] - out[k, 2]),
                )
                <= tolerance
            ):
                distinct = False
                break
        if distinct:
            out[count] = candidates[slot]
            count += 1
    return count


@njit(cache=True, parallel=True)
def p3p_leg_lengths_batch_kernel(one_minus_cosines, distances_sq, out, counts):
    """``p3p_leg_lengths_kernel`` over trials: one_minus_cosines, distances_sq (B, 3); out (B, P3P_CANDIDATES, 3)."""
    for b in prange(one_minus_cosines.shape[0]):
        counts[b] = p3p_leg_lengths_kernel(
            one_minus_cosines[b, 0],
            one_minus_cosines[b, 1],
            one_minus_cosines[b, 2],
            distances_sq[b, 0],
            distances_sq[b, 1],
            distances_sq[b, 2],
            out[b],
        )


# --- the checks every candidate pose passes (estimate/_estimate.py::check_candidates) -------------
CANDIDATE_OK, CANDIDATE_NON_FINITE, CANDIDATE_NOT_A_ROTATION, CANDIDATE_BEHIND = 0, 1, 2, 3


@njit(cache=True)
def check_candidates_kernel(R, t, points, img, fx, fy, cx, cy, tolerance, rms_out, code_out):
    """Per candidate k: finite, a proper rotation (max|RᵀR − I| and |det R − 1| ≤ tolerance), every point
    in front (z > 0), then the reprojection RMS (px) — in that order; ``code_out[k]`` says which failed.

    R (K, 3, 3), t (K, 3), points (N, 3) mm, img (K, N, 2) px (one set per candidate). Serial: K is a
    single call's few candidates, and a parallel kernel costs a second to compile and a thread-pool start.
    """
    for k in range(R.shape[0]):
        rms_out[k] = np.inf
        finite = True
        for i in range(3):
            if not np.isfinite(t[k, i]):
                finite = False
            for j in range(3):
                if not np.isfinite(R[k, i, j]):
                    finite = False
        if not finite:
            code_out[k] = CANDIDATE_NON_FINITE
            continue
        deviation = 0.0
        for i in range(3):
            for j in range(3):
                gram = R[k, 0, i] * R[k, 0, j] + R[k, 1, i] * R[k, 1, j] + R[k, 2, i] * R[k, 2, j]
                deviation = max(deviation, abs(gram - (1.0 if i == j else 0.0)))
        det = (
            R[k, 0, 0] * (R[k, 1, 1] * R[k, 2, 2] - R[k, 1, 2] * R[k, 2, 1])
            - R[k, 0, 1] * (R[k, 1, 0] * R[k, 2, 2] - R[k, 1, 2] * R[k, 2, 0])
            + R[k, 0, 2] * (R[k, 1, 0] * R[k, 2, 1] - R[k, 1, 1] * R[k, 2, 0])
        )
        if not (deviation <= tolerance and abs(det - 1.0) <= tolerance):  # NaN from overflow fails too
            code_out[k] = CANDIDATE_NOT_A_ROTATION
            continue
        total = 0.0
        behind = False
        for n in range(points.shape[0]):
            x = R[k, 0, 0] * points[n, 0] + R[k, 0, 1] * points[n, 1] + R[k, 0, 2] * points[n, 2] + t[k, 0]
            y = R[k, 1, 0] * points[n, 0] + R[k, 1, 1] * points[n, 1] + R[k, 1, 2] * points[n, 2] + t[k, 1]
            z = R[k, 2, 0] * points[n, 0] + R[k, 2, 1] * points[n, 1] + R[k, 2, 2] * points[n, 2] + t[k, 2]
            if not z > 0.0:
                behind = True
                break
            du = fx * x / z + cx - img[k, n, 0]
            dv = fy * y / z + cy - img[k, n, 1]
            total += du * du + dv * dv
        if behind:
            code_out[k] = CANDIDATE_BEHIND
            continue
        code_out[k] = CANDIDATE_OK
        rms_out[k] = np.sqrt(total / points.shape[0])
