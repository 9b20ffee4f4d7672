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

Speed (a batch solve is a few µs, so what is around the arithmetic counts):

* No allocation per solve. Every array a solve needs is a work array (``_projective_work``,
  ``_refine_work``) that the single kernels allocate per call and the batch kernels once per chunk of
  ``_CHUNK`` trials; 3-vectors and the 6 × 6 factor are scalars.
* The small dense systems are solved here, not by LAPACK: the 8 × 8 system of eq. (20) by Gaussian
  elimination with partial pivoting (dgesv's algorithm), Levenberg–Marquardt's 6 × 6 step by an LDLᵀ
  written out on scalars (one reciprocal per column, no square root, nothing through memory).
* A tried step costs one exact pass over the points for its cost; the normal equations are computed
  only at a step taken, and not after the step that ends a batch trial's iteration.
* The sums over the points (normal equations, partitioned least squares) are reassociated and fused
  (``_SUMS_FASTMATH``: no assumption of finite values, so NaN checks keep working); the cost, the
  depths and every test on them are evaluated exactly.
* The target's orthonormal basis for the partitioned least squares depends on the target only: a
  batch chunk computes it once.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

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
_SINGULAR_DETERMINANT = 1e-14  # |det| of the equilibrated 8 × 8 system (eq. 20) below which it is singular
#: Trials per work-array allocation in the batch kernels: each parallel chunk allocates its work arrays
#: once and reuses them for this many trials (tens of ns per allocation, against ~0.2 µs per 4-point iteration).
_CHUNK = 32
#: fastmath flags of the sums over the points (the partitioned least squares, the normal equations):
#: reassociation (vectorised sums) and contraction (fused multiply-adds). Neither assumes finite values,
#: so a NaN or inf still propagates to the checks.
_SUMS_FASTMATH = {"reassoc", "contract"}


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


# --- the projective method (Appendix A) --------------------------------------------------------------
#
# No allocation per solve: every array a solve needs is a work array its caller allocates once (the single
# kernel per call, the batch kernel per chunk of trials), and 3-vectors are scalars.


@njit(cache=True)
def _projective_work(n):
    """Work arrays of the projective method for N points.

    Returns ``(Q (3, N), system (8, 9), gram (3, 3), projections (3, 6), sol (8,))``: the orthonormal
    basis, the Gram–Schmidt factor and the projections Qᵀz of the partitioned least squares, the
    augmented square system of eq. (20), and T's eight unknowns.
    """
    return (
        np.empty((3, n)),
        np.empty((8, 9)),
        np.empty((3, 3)),
        np.empty((3, 6)),
        np.empty(8),
    )


@njit(cache=True)
def _dlt_square_system(obj, xn, sol, system):
    """Eq. (20): the eight equations of four correspondences (eq. 17, t33 = 1), solved directly.

    Unknowns (t11, t12, t13, t21, t22, t23, t31, t32); columns are equilibrated first (mm against
    normalised units), a change of scale of the unknowns. ``system`` (8, 9) is the work array of the
    augmented matrix [A | b]; Gaussian elimination with partial pivoting (LAPACK's dgesv: the pivot of
    largest magnitude, the multipliers scaled by the pivot's reciprocal; ``_eliminate_block``) gives x
    and det A = ±Π u_kk, refused below ``_SINGULAR_DETERMINANT``. Raises ``np.linalg.LinAlgError``
    where the equilibrated A is not finite, as ``np.linalg.det`` would.
    """
    for i in range(8):
        for j in range(9):
            system[i, j] = 0.0
    for i in range(4):
        x, y = obj[i, 0], obj[i, 1]
        u, v = xn[i, 0], xn[i, 1]
        system[i, 0] = x
        system[i, 1] = y
        system[i, 2] = 1.0
        system[i, 6] = -x * u
        system[i, 7] = -y * u
        system[i, 8] = u
        system[4 + i, 3] = x
        system[4 + i, 4] = y
        system[4 + i, 5] = 1.0
        system[4 + i, 6] = -x * v
        system[4 + i, 7] = -y * v
        system[4 + i, 8] = v
    overflow = False
    for j in range(8):  # sol holds the column scales until the solution replaces them
        s = 0.0
        for i in range(8):
            s += system[i, j] * system[i, j]
        if s == 0.0:
            return SINGULAR_SYSTEM
        overflow = overflow or not np.isfinite(s)
        sol[j] = 1.0 / np.sqrt(s)
        for i in range(8):
            system[i, j] *= sol[j]
    if overflow:  # a square sum overflowed: an entry may now be 0·inf
        for i in range(8):
            for j in range(8):
                if not np.isfinite(system[i, j]):
                    raise np.linalg.LinAlgError("Array must not contain infs or NaNs.")
    # Partial pivoting never mixes eq. (20)'s blocks: rows 0–3 (zero in columns 3–5) hold every pivot of
    # columns 0–2 and rows 4–7 (zero in columns 0–2) every pivot of columns 3–5, so each block is
    # eliminated on its own, leaving one row each (3 and 7) for columns 6 and 7: the operations of the
    # full elimination less those on zeros, with two independent chains instead of one.
    determinant = _eliminate_block(system, 0, 0, 1.0)  # |det A|: row swaps change only its sign
    determinant = _eliminate_block(system, 4, 3, determinant)
    if determinant == 0.0:
        return SINGULAR_SYSTEM  # an exactly singular factor: det 0
    top, bottom = (7, 3) if abs(system[7, 6]) > abs(system[3, 6]) else (3, 7)
    if system[top, 6] == 0.0:
        return SINGULAR_SYSTEM
    determinant *= abs(system[top, 6])
    if system[bottom, 6] != 0.0:
        multiplier = system[bottom, 6] * (1.0 / system[top, 6])
        system[bottom, 7] -= multiplier * system[top, 7]
        system[bottom, 8] -= multiplier * system[top, 8]
    determinant *= abs(system[bottom, 7])
    if determinant < _SINGULAR_DETERMINANT:
        return SINGULAR_SYSTEM
    # back substitution, column 7 to 0; the solution replaces column 8 of each column's pivot row
    x7 = system[bottom, 8] / system[bottom, 7]
    x6 = (system[top, 8] - system[top, 7] * x7) / system[top, 6]
    for first_row, first_column in ((4, 3), (0, 0)):
        for c in range(2, -1, -1):
            row = first_row + c
            s = system[row, 8]
            for m in range(c + 1, 3):
                s -= system[row, first_column + m] * system[first_row + m, 8]
            s -= system[row, 6] * x6
            s -= system[row, 7] * x7
            system[row, 8] = s / system[row, first_column + c]
    for j in range(3):
        sol[j] = system[j, 8] * sol[j]
        sol[3 + j] = system[4 + j, 8] * sol[3 + j]
    sol[6] = x6 * sol[6]
    sol[7] = x7 * sol[7]
    return OK


@njit(cache=True)
def _eliminate_block(system, first_row, first_column, determinant):
    """Gaussian elimination with partial pivoting of one block of eq. (20)'s augmented system (8, 9).

    The block: rows first_row … first_row + 3, nonzero in columns first_column … first_column + 2 and
    6, 7, 8 only. Pivots the largest magnitude of each column into rows first_row … first_row + 2 and
    scales the multipliers by the pivot's reciprocal (dgesv's algorithm); row first_row + 3 is left
    with columns 6–8. Returns ``determinant`` times the pivots' magnitudes, 0 where a column has none.
    """
    last = first_row + 4
    for step in range(3):
        k = first_row + step
        c = first_column + step
        pivot_row = k
        largest = abs(system[k, c])
        for i in range(k + 1, last):
            if abs(system[i, c]) > largest:
                largest = abs(system[i, c])
                pivot_row = i
        if largest == 0.0:
            return 0.0
        if pivot_row != k:
            for j in range(c, first_column + 3):
                system[k, j], system[pivot_row, j] = system[pivot_row, j], system[k, j]
            for j in range(6, 9):
                system[k, j], system[pivot_row, j] = system[pivot_row, j], system[k, j]
        determinant *= largest
        reciprocal = 1.0 / system[k, c]
        for i in range(k + 1, last):
            if system[i, c] != 0.0:  # a zero multiplier would leave the row as it is
                multiplier = system[i, c] * reciprocal
                for j in range(c + 1, first_column + 3):
                    system[i, j] -= multiplier * system[k, j]
                for j in range(6, 9):
                    system[i, j] -= multiplier * system[k, j]
    return determinant


@njit(cache=True)
def _dlt_partitioned_least_squares(obj, xn, sol):
    """``_partitioned_least_squares`` with its own work arrays: sol (8,) receives T's unknowns."""
    Q, _, gram, projections, _ = _projective_work(obj.shape[0])
    status = _orthonormal_basis(obj, Q, gram)
    if status != OK:
        return status
    return _partitioned_least_squares(obj, xn, sol, Q, gram, projections)


@njit(cache=True, fastmath=_SUMS_FASTMATH, error_model="numpy")
def _orthonormal_basis(obj, Q, gram):
    """Q (3, N): an orthonormal basis of the columns 1, x, y of A1 (Gram–Schmidt, twice); gram (3, 3) its
    upper triangular factor, A1 = Qᵀ·gram. Depends on the target only, so a batch computes it once.

    Returns SINGULAR_SYSTEM where the columns are dependent (a zero norm), else OK. The sums are
    reassociated (``_SUMS_FASTMATH``); the only division is by a norm checked non-zero.
    """
    n = obj.shape[0]
    for k in range(3):
        for j in range(3):
            gram[k, j] = 0.0
    for i in range(n):
        Q[0, i] = 1.0
        Q[1, i] = obj[i, 0]
        Q[2, i] = obj[i, 1]
    for j in range(3):
        for _ in range(2):  # re-orthogonalisation keeps Q orthonormal to rounding
            for k in range(j):
                d = 0.0
                for i in range(n):
                    d += Q[k, i] * Q[j, i]
                gram[k, j] += d
                for i in range(n):
                    Q[j, i] -= d * Q[k, i]
        norm = 0.0
        for i in range(n):
            norm += Q[j, i] * Q[j, i]
        norm = np.sqrt(norm)
        if norm == 0.0:
            return SINGULAR_SYSTEM
        gram[j, j] = norm
        for i in range(n):
            Q[j, i] /= norm
    return OK


@njit(cache=True, fastmath=_SUMS_FASTMATH, error_model="numpy")
def _partitioned_least_squares(obj, xn, sol, Q, gram, projections):
    """Least squares of eq. (17) with t33 = 1 for N > 4, exploiting its block structure.

    Appendix A notes the two blocks of zeros "can be exploited to partition the
    matrix". With A1 = [x y 1] (N × 3), U = [x·u  y·u], V = [x·v  y·v] and
    c = (t31, t32): the rows read A1·(t11, t12, t13) = u + U c and
    A1·(t21, t22, t23) = v + V c. For a given c the best first two rows of T
    are A1⁺(u + Uc) and A1⁺(v + Vc); with P = I − A1 A1⁺ what remains is
    min ‖P(u + Uc)‖² + ‖P(v + Vc)‖², a 2 × 2 system in c. The same minimiser
    as the full 2N × 8 least squares, in O(N) operations; P through an
    orthonormal basis Q of the columns of A1 (``_orthonormal_basis``: Q (3, N), gram (3, 3)).

    Work array: projections (3, 6), Qᵀz of the columns z = u, v, x·u, y·u, x·v, y·v (computed from the
    points where used, not stored). The sums over the points are reassociated (``_SUMS_FASTMATH``);
    every division is by a norm or a determinant checked non-zero (``error_model="numpy"`` raises
    nothing then).
    """
    n = obj.shape[0]
    p00 = p01 = p02 = p03 = p04 = p05 = 0.0  # Qᵀz, one pass over the points
    p10 = p11 = p12 = p13 = p14 = p15 = 0.0
    p20 = p21 = p22 = p23 = p24 = p25 = 0.0
    for i in range(n):
        x, y = obj[i, 0], obj[i, 1]
        u, v = xn[i, 0], xn[i, 1]
        xu, yu, xv, yv = x * u, y * u, x * v, y * v
        q0, q1, q2 = Q[0, i], Q[1, i], Q[2, i]
        p00 += q0 * u
        p01 += q0 * v
        p02 += q0 * xu
        p03 += q0 * yu
        p04 += q0 * xv
        p05 += q0 * yv
        p10 += q1 * u
        p11 += q1 * v
        p12 += q1 * xu
        p13 += q1 * yu
        p14 += q1 * xv
        p15 += q1 * yv
        p20 += q2 * u
        p21 += q2 * v
        p22 += q2 * xu
        p23 += q2 * yu
        p24 += q2 * xv
        p25 += q2 * yv
    projections[0, 0], projections[0, 1], projections[0, 2] = p00, p01, p02
    projections[0, 3], projections[0, 4], projections[0, 5] = p03, p04, p05
    projections[1, 0], projections[1, 1], projections[1, 2] = p10, p11, p12
    projections[1, 3], projections[1, 4], projections[1, 5] = p13, p14, p15
    projections[2, 0], projections[2, 1], projections[2, 2] = p20, p21, p22
    projections[2, 3], projections[2, 4], projections[2, 5] = p23, p24, p25
    # (UᵀPU + VᵀPV) c = −(UᵀPu + VᵀPv), with Pz = z − Q Qᵀz
    m00 = m01 = m11 = r0 = r1 = 0.0
    for i in range(n):
        x, y = obj[i, 0], obj[i, 1]
        u, v = xn[i, 0], xn[i, 1]
        q0, q1, q2 = Q[0, i], Q[1, i], Q[2, i]
        pu = u - q0 * projections[0, 0] - q1 * projections[1, 0] - q2 * projections[2, 0]
        pv = v - q0 * projections[0, 1] - q1 * projections[1, 1] - q2 * projections[2, 1]
        pxu = x * u - q0 * projections[0, 2] - q1 * projections[1, 2] - q2 * projections[2, 2]
        pyu = y * u - q0 * projections[0, 3] - q1 * projections[1, 3] - q2 * projections[2, 3]
        pxv = x * v - q0 * projections[0, 4] - q1 * projections[1, 4] - q2 * projections[2, 4]
        pyv = y * v - q0 * projections[0, 5] - q1 * projections[1, 5] - q2 * projections[2, 5]
        m00 += pxu * pxu + pxv * pxv
        m01 += pxu * pyu + pxv * pyv
        m11 += pyu * pyu + pyv * pyv
        r0 -= pxu * pu + pxv * pv
        r1 -= pyu * pu + pyv * pv
    det = m00 * m11 - m01 * m01
    if not det > 1e-14 * (m00 * m11):
        return SINGULAR_SYSTEM
    t31 = (m11 * r0 - m01 * r1) / det
    t32 = (m00 * r1 - m01 * r0) / det
    # first two rows: A1⁺(u + Uc) = Rg⁻¹ Qᵀ(u + Uc), in the column order (1, x, y)
    for row in range(2):
        base, cx, cy = (0, 2, 3) if row == 0 else (1, 4, 5)
        w0 = projections[0, base] + projections[0, cx] * t31 + projections[0, cy] * t32
        w1 = projections[1, base] + projections[1, cx] * t31 + projections[1, cy] * t32
        w2 = projections[2, base] + projections[2, cx] * t31 + projections[2, cy] * t32
        coef2 = w2 / gram[2, 2]
        coef1 = (w1 - gram[1, 2] * coef2) / gram[1, 1]
        coef0 = (w0 - gram[0, 1] * coef1 - gram[0, 2] * coef2) / gram[0, 0]
        # coef = (t_r3, t_r1, t_r2) for columns (1, x, y)
        sol[3 * row + 0] = coef1
        sol[3 * row + 1] = coef2
        sol[3 * row + 2] = coef0
    sol[6] = t31
    sol[7] = t32
    return OK


@njit(cache=True)
def _projective(obj, xn, R_out, t_out, Q, system, gram, projections, sol, basis):
    """``projective_kernel`` on the caller's work arrays (``_projective_work``).

    For N > 4, Q and gram hold the target's orthonormal basis and ``basis`` is ``_orthonormal_basis``'s
    status for it (ignored for N = 4).
    """
    if obj.shape[0] == 4:
        status = _dlt_square_system(obj, xn, sol, system)
    elif basis != OK:
        status = basis
    else:
        status = _partitioned_least_squares(obj, xn, sol, Q, gram, projections)
    if status != OK:
        return status
    for j in range(8):
        if not np.isfinite(sol[j]):
            return NON_FINITE
    t11, t12, t13, t21, t22, t23, t31, t32 = sol[0], sol[1], sol[2], sol[3], sol[4], sol[5], sol[6], sol[7]
    t33 = 1.0

    # eq. (11): directions of the target's x and y axes, f = 1: (t11, t21, t31) and (t12, t22, t32)
    # eqs. (14)-(15): x' = x + αy, y' = y + αx with α²(x·y) + α(x·x + y·y) + x·y = 0.
    # The root of smallest magnitude in the cancellation-free form
    # α = −2c / (b + sqrt(b² − 4c²)), which avoids the ill-conditioning the
    # paper notes (x·y small).
    c = t11 * t12 + t21 * t22 + t31 * t32
    bq = (t11 * t11 + t21 * t21 + t31 * t31) + (t12 * t12 + t22 * t22 + t32 * t32)
    disc = bq * bq - 4.0 * c * c
    if bq <= 0.0 or disc < 0.0:
        return DEGENERATE_HOMOGRAPHY
    alpha = -2.0 * c / (bq + np.sqrt(disc))
    x0, x1, x2 = t11 + alpha * t12, t21 + alpha * t22, t31 + alpha * t32
    y0, y1, y2 = t12 + alpha * t11, t22 + alpha * t21, t32 + alpha * t31
    nx = np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    ny = np.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
    if nx == 0.0 or ny == 0.0:
        return DEGENERATE_HOMOGRAPHY
    x0, x1, x2 = x0 / nx, x1 / nx, x2 / nx
    y0, y1, y2 = y0 / ny, y1 / ny, y2 / ny
    # eq. (12): ẑ = x̂ × ŷ
    z0 = x1 * y2 - x2 * y1
    z1 = x2 * y0 - x0 * y2
    z2 = x0 * y1 - x1 * y0
    R_out[0, 0], R_out[1, 0], R_out[2, 0] = x0, x1, x2
    R_out[0, 1], R_out[1, 1], R_out[2, 1] = y0, y1, y2
    R_out[0, 2], R_out[1, 2], R_out[2, 2] = z0, z1, z2

    # eq. (13): t ∥ (t13, t23, f·t33); the origin images at (t13/t33, t23/t33).
    # Magnification M of a line in the target plane parallel to the image
    # plane: its camera-frame direction is e_z × ẑ = (−z2, z1, 0).
    d0, d1, d2 = -z1, z0, 0.0
    nd = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    if nd < 1e-12:
        # fronto-parallel: every in-plane direction is parallel to the image plane
        d0, d1, d2 = x0, x1, x2
        nd = 1.0
    d0, d1, d2 = d0 / nd, d1 / nd, d2 / nd
    # unit length (1 mm); the printed (−z2, z1) has length sqrt(z1² + z2²)
    # Correction (a): (−z2, z1, 0) is a direction in CAMERA coordinates, but T
    # maps TARGET-plane coordinates, so express it in the target frame first:
    # d_t = Rᵀ d_c (its third component is ~0, since d_c ⊥ ẑ). Using
    # (−z2, z1) as target coordinates is right only without a rotation about
    # the target normal.
    da = x0 * d0 + x1 * d1 + x2 * d2
    db = y0 * d0 + y1 * d1 + y2 * d2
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
    Q, system, gram, projections, sol = _projective_work(obj.shape[0])
    basis = _orthonormal_basis(obj, Q, gram) if obj.shape[0] > 4 else OK
    return _projective(obj, xn, R_out, t_out, Q, system, gram, projections, sol, basis)


# --- the perspective refinement (eq. 16) ---------------------------------------------------------------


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


@njit(cache=True, fastmath=_SUMS_FASTMATH, error_model="numpy")
def _normal_equations(obj, img, fx, fy, cx, cy, R, t, J, JtJ, Jtr):
    """JᵀJ (6, 6) and Jᵀr (6,) of the pixel residuals w.r.t. (q, t) at (R, t), every point in front.

    q is the vector part of a unit quaternion applied on the left of R (q0 = sqrt(1 − |q|²)); at q = 0,
    ∂(R(q) p)/∂q = −2 [p]×. ``J`` (7, 2N) is a work array: rows 0–5 receive the Jacobian's columns
    (u residuals of the N points, then their v residuals), row 6 the residuals; the products are then
    its row dot products. Rounding differs from a sequential sum only in the order of the additions
    (reassociated) and in fused multiply-adds. ``error_model="numpy"``: the caller has checked every
    depth Z > 0, so 1/Z raises nothing here.
    """
    n = obj.shape[0]
    r00, r01, r10, r11, r20, r21 = R[0, 0], R[0, 1], R[1, 0], R[1, 1], R[2, 0], R[2, 1]
    t0, t1, t2 = t[0], t[1], t[2]
    for i in range(n):
        x, y = obj[i, 0], obj[i, 1]
        px = r00 * x + r01 * y
        py = r10 * x + r11 * y
        pz = r20 * x + r21 * y
        X = px + t0
        Y = py + t1
        iz = 1.0 / (pz + t2)
        # ∂u/∂X_c = (fx/Z, 0, −fx X/Z²), ∂v/∂X_c = (0, fy/Z, −fy Y/Z²)
        a0 = fx * iz
        a2 = -fx * X * iz * iz
        b1 = fy * iz
        b2 = -fy * Y * iz * iz
        # rows of −2[p]×: (0, 2pz, −2py), (−2pz, 0, 2px), (2py, −2px, 0)
        J[0, i] = a2 * 2.0 * py
        J[1, i] = a0 * 2.0 * pz - a2 * 2.0 * px
        J[2, i] = -a0 * 2.0 * py
        J[3, i] = a0
        J[4, i] = 0.0
        J[5, i] = a2
        J[6, i] = fx * X * iz + cx - img[i, 0]
        J[0, n + i] = -b1 * 2.0 * pz + b2 * 2.0 * py
        J[1, n + i] = -b2 * 2.0 * px
        J[2, n + i] = b1 * 2.0 * px
        J[3, n + i] = 0.0
        J[4, n + i] = b1
        J[5, n + i] = b2
        J[6, n + i] = fy * Y * iz + cy - img[i, 1]
    for r in range(6):  # row r of JᵀJ and Jᵀr in one pass over the 2N residuals
        s0 = s1 = s2 = s3 = s4 = s5 = s6 = 0.0
        for k in range(2 * n):
            a = J[r, k]
            s0 += a * J[0, k]
            s1 += a * J[1, k]
            s2 += a * J[2, k]
            s3 += a * J[3, k]
            s4 += a * J[4, k]
            s5 += a * J[5, k]
            s6 += a * J[6, k]
        JtJ[r, 0], JtJ[r, 1], JtJ[r, 2], JtJ[r, 3], JtJ[r, 4], JtJ[r, 5] = s0, s1, s2, s3, s4, s5
        Jtr[r] = s6
    for r in range(6):  # symmetric to rounding; made exactly so from the upper triangle
        for c in range(r):
            JtJ[r, c] = JtJ[c, r]


@njit(cache=True)
def normal_equations(obj, img, fx, fy, cx, cy, R, t, JtJ, Jtr):
    """Accumulate JᵀJ (6×6) and Jᵀr (6) of the pixel residuals w.r.t. (q, t).

    q is the vector part of a unit quaternion applied on the left of R
    (q0 = sqrt(1 − |q|²)); at q = 0, ∂(R(q) p)/∂q = −2 [p]×.
    """
    _normal_equations(obj, img, fx, fy, cx, cy, R, t, np.empty((7, 2 * obj.shape[0])), JtJ, Jtr)


@njit(cache=True)
def _damped_step(JtJ, Jtr, lam, step):
    """step (6,) = −(JᵀJ + λ diag JᵀJ)⁻¹ Jᵀr by LDLᵀ on scalars; False where the matrix is not positive definite.

    The factorisation of the lower triangle, written out for 6 × 6: the only division per column is
    the pivot's reciprocal, so the chain of dependent operations is short and nothing goes through
    memory (an LDLᵀ, not Cholesky's LLᵀ: no square roots). A pivot d_j ≤ 0, inf or NaN fails, where a
    Cholesky factorisation fails.
    """
    # the damped lower triangle
    a00 = JtJ[0, 0] + lam * JtJ[0, 0]
    a10 = JtJ[1, 0]
    a11 = JtJ[1, 1] + lam * JtJ[1, 1]
    a20 = JtJ[2, 0]
    a21 = JtJ[2, 1]
    a22 = JtJ[2, 2] + lam * JtJ[2, 2]
    a30 = JtJ[3, 0]
    a31 = JtJ[3, 1]
    a32 = JtJ[3, 2]
    a33 = JtJ[3, 3] + lam * JtJ[3, 3]
    a40 = JtJ[4, 0]
    a41 = JtJ[4, 1]
    a42 = JtJ[4, 2]
    a43 = JtJ[4, 3]
    a44 = JtJ[4, 4] + lam * JtJ[4, 4]
    a50 = JtJ[5, 0]
    a51 = JtJ[5, 1]
    a52 = JtJ[5, 2]
    a53 = JtJ[5, 3]
    a54 = JtJ[5, 4]
    a55 = JtJ[5, 5] + lam * JtJ[5, 5]
    # A = L D Lᵀ column by column: e_ij = l_ij d_j, r_j = 1/d_j
    d0 = a00
    if not (d0 > 0.0 and d0 < np.inf):
        return False
    r0 = 1.0 / d0
    e10 = a10
    l10 = e10 * r0
    e20 = a20
    l20 = e20 * r0
    e30 = a30
    l30 = e30 * r0
    e40 = a40
    l40 = e40 * r0
    e50 = a50
    l50 = e50 * r0
    d1 = a11 - l10 * e10
    if not (d1 > 0.0 and d1 < np.inf):
        return False
    r1 = 1.0 / d1
    e21 = a21 - l20 * e10
    l21 = e21 * r1
    e31 = a31 - l30 * e10
    l31 = e31 * r1
    e41 = a41 - l40 * e10
    l41 = e41 * r1
    e51 = a51 - l50 * e10
    l51 = e51 * r1
    d2 = a22 - l20 * e20 - l21 * e21
    if not (d2 > 0.0 and d2 < np.inf):
        return False
    r2 = 1.0 / d2
    e32 = a32 - l30 * e20 - l31 * e21
    l32 = e32 * r2
    e42 = a42 - l40 * e20 - l41 * e21
    l42 = e42 * r2
    e52 = a52 - l50 * e20 - l51 * e21
    l52 = e52 * r2
    d3 = a33 - l30 * e30 - l31 * e31 - l32 * e32
    if not (d3 > 0.0 and d3 < np.inf):
        return False
    r3 = 1.0 / d3
    e43 = a43 - l40 * e30 - l41 * e31 - l42 * e32
    l43 = e43 * r3
    e53 = a53 - l50 * e30 - l51 * e31 - l52 * e32
    l53 = e53 * r3
    d4 = a44 - l40 * e40 - l41 * e41 - l42 * e42 - l43 * e43
    if not (d4 > 0.0 and d4 < np.inf):
        return False
    r4 = 1.0 / d4
    e54 = a54 - l50 * e40 - l51 * e41 - l52 * e42 - l53 * e43
    l54 = e54 * r4
    d5 = a55 - l50 * e50 - l51 * e51 - l52 * e52 - l53 * e53 - l54 * e54
    if not (d5 > 0.0 and d5 < np.inf):
        return False
    r5 = 1.0 / d5
    # L y = −Jᵀr, then Lᵀ x = D⁻¹ y
    y0 = -Jtr[0]
    y1 = -Jtr[1] - l10 * y0
    y2 = -Jtr[2] - l20 * y0 - l21 * y1
    y3 = -Jtr[3] - l30 * y0 - l31 * y1 - l32 * y2
    y4 = -Jtr[4] - l40 * y0 - l41 * y1 - l42 * y2 - l43 * y3
    y5 = -Jtr[5] - l50 * y0 - l51 * y1 - l52 * y2 - l53 * y3 - l54 * y4
    x5 = y5 * r5
    x4 = y4 * r4 - l54 * x5
    x3 = y3 * r3 - l43 * x4 - l53 * x5
    x2 = y2 * r2 - l32 * x3 - l42 * x4 - l52 * x5
    x1 = y1 * r1 - l21 * x2 - l31 * x3 - l41 * x4 - l51 * x5
    x0 = y0 * r0 - l10 * x1 - l20 * x2 - l30 * x3 - l40 * x4 - l50 * x5
    step[0], step[1], step[2], step[3], step[4], step[5] = x0, x1, x2, x3, x4, x5
    return True


@njit(cache=True)
def _left_rotate(step, R, R_new):
    """R_new = R(q0, q) · R with q = step[:3], q0 = sqrt(1 − |q|²) (Horn 1987, eq. 4)."""
    x, y, z = step[0], step[1], step[2]
    qq = x * x + y * y + z * z
    w = np.sqrt(1.0 - qq)
    q00 = w * w + x * x - y * y - z * z
    q01 = 2.0 * (x * y - w * z)
    q02 = 2.0 * (x * z + w * y)
    q10 = 2.0 * (y * x + w * z)
    q11 = w * w - x * x + y * y - z * z
    q12 = 2.0 * (y * z - w * x)
    q20 = 2.0 * (z * x - w * y)
    q21 = 2.0 * (z * y + w * x)
    q22 = w * w - x * x - y * y + z * z
    for c in range(3):
        a, b, d = R[0, c], R[1, c], R[2, c]
        R_new[0, c] = q00 * a + q01 * b + q02 * d
        R_new[1, c] = q10 * a + q11 * b + q12 * d
        R_new[2, c] = q20 * a + q21 * b + q22 * d


@njit(cache=True)
def _refine_work(n):
    """Work arrays of ``_refine`` for N points: JᵀJ (6, 6), Jᵀr (6,), the step (6,), the tried R (3, 3)
    and t (3,), and the Jacobian with the residuals (7, 2N) (``_normal_equations``)."""
    return np.empty((6, 6)), np.empty(6), np.empty(6), np.empty((3, 3)), np.empty(3), np.empty((7, 2 * n))


@njit(cache=True)
def _refine(obj, img, fx, fy, cx, cy, R, t, max_iterations, JtJ_out, with_normal_equations, work):
    """``perspective_kernel`` on the work arrays of ``_refine_work``: returns (status, cost, iterations).

    A tried step costs one pass over the points for its cost (``reprojection_cost``, exact, as every
    test on it is); only a step taken costs the normal equations at the new estimate, and not the step
    that ends the iteration (converged, or the last one allowed) unless ``with_normal_equations``, which
    asks for JᵀJ at the result in ``JtJ_out`` (written once the iteration has run).
    """
    JtJ, Jtr, step, R_new, t_new, J = work
    cost, min_depth = reprojection_cost(obj, img, fx, fy, cx, cy, R, t)
    if min_depth <= 0.0:
        return BEHIND_CAMERA, cost, 0
    if not np.isfinite(cost):
        return NON_FINITE, cost, 0
    _normal_equations(obj, img, fx, fy, cx, cy, R, t, J, JtJ, Jtr)
    lam = 0.0
    iterations = 0
    status = NOT_CONVERGED
    previous_step = np.inf
    while iterations < max_iterations:
        accepted = False
        converged = False
        while True:
            solved = _damped_step(JtJ, Jtr, lam, step)
            t_norm = np.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2])
            step_size = np.inf
            if solved:
                q_size = np.sqrt(step[0] * step[0] + step[1] * step[1] + step[2] * step[2])
                t_size = np.sqrt(step[3] * step[3] + step[4] * step[4] + step[5] * step[5]) / t_norm
                step_size = max(q_size, t_size)
            if step_size < 0.5:
                _left_rotate(step, R, R_new)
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
                    if with_normal_equations or not (converged or iterations + 1 >= max_iterations):
                        _normal_equations(obj, img, fx, fy, cx, cy, R, t, J, JtJ, Jtr)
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
    if with_normal_equations:
        _copy_matrix(JtJ, JtJ_out)
    if not np.isfinite(cost):
        return NON_FINITE, cost, iterations
    return status, cost, iterations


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
    return _refine(obj, img, fx, fy, cx, cy, R, t, max_iterations, JtJ_out, True, _refine_work(obj.shape[0]))


@njit(cache=True, error_model="numpy")
def _normalise_points(img, fx, fy, cx, cy, xn):
    """xn (N, 2) = ((u − cx)/fx, (v − cy)/fy) of the pixels img (N, 2); fx, fy > 0 (a Camera's), so the
    divisions raise nothing and vectorise (each quotient correctly rounded, as ever)."""
    for i in range(img.shape[0]):
        xn[i, 0] = (img[i, 0] - cx) / fx
        xn[i, 1] = (img[i, 1] - cy) / fy


@njit(cache=True, parallel=True)
def projective_batch_kernel(obj, img, fx, fy, cx, cy, R_out, t_out, status_out):
    """``projective_kernel`` over trials: img (B, N, 2) pixels.

    Writes each trial's R (B, 3, 3), t (B, 3) and kernel status (B,); the
    checks on the result (finite, a rotation, in front, plausible RMS) are
    the single estimators', applied by the Python front end. Each chunk of
    ``_CHUNK`` trials allocates its work arrays and computes the target's orthonormal basis once.
    """
    trials = img.shape[0]
    for chunk in prange((trials + _CHUNK - 1) // _CHUNK):
        xn = np.empty((obj.shape[0], 2))
        Q, system, gram, projections, sol = _projective_work(obj.shape[0])
        basis = _orthonormal_basis(obj, Q, gram) if obj.shape[0] > 4 else OK
        for b in range(chunk * _CHUNK, min(trials, (chunk + 1) * _CHUNK)):
            _normalise_points(img[b], fx, fy, cx, cy, xn)
            status_out[b] = _projective(obj, xn, R_out[b], t_out[b], Q, system, gram, projections, sol, basis)


@njit(cache=True, parallel=True)
def perspective_batch_kernel(obj, img, fx, fy, cx, cy, max_iterations, run, R_io, t_io, status_out, iterations_out):
    """``perspective_kernel`` over the trials with ``run[b]``, from the starts in R_io / t_io, in place.

    img (B, N, 2) pixels; R_io (B, 3, 3), t_io (B, 3) mm hold the starts and
    receive the results; status_out, iterations_out (B,). Trials with
    ``run[b]`` false are left untouched. JᵀJ at the results is not wanted, so a
    step that ends a trial's iteration costs a cost evaluation only; each chunk
    of ``_CHUNK`` trials allocates its work arrays once.
    """
    trials = img.shape[0]
    for chunk in prange((trials + _CHUNK - 1) // _CHUNK):
        work = _refine_work(obj.shape[0])
        unused = np.empty((6, 6))
        for b in range(chunk * _CHUNK, min(trials, (chunk + 1) * _CHUNK)):
            if not run[b]:
                continue
            status, _cost, iterations = _refine(
                obj, img[b], fx, fy, cx, cy, R_io[b], t_io[b], max_iterations, unused, False, work
            )
            status_out[b] = status
            iterations_out[b] = iterations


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
