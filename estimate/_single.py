"""The single-call fast paths of :func:`~checkerpose.estimate.perspective` and
:func:`~checkerpose.estimate.projective`: the common success with a few compiled calls and no numpy
calls on 3 × 3 arrays.

A single estimate on a few points was mostly overhead around the kernels: input checks (an SVD and
pairwise distances of the image points), the start's and the finish's candidate checks building
arrays of candidates, the covariance (``pose_jacobian``, ``np.linalg.cond`` and ``inv``), numpy calls
on 3 × 3 arrays. Here the general path's kernels run on the same arrays, in order,

1. :func:`~checkerpose.estimate._input_kernels.prepared_image_points`: the image-point checks (finite,
   not all at one position, no two coincident, not collinear — the verdicts of ``_inputs``), the
   normalised image points and the target points with z = 0;
2. the projective method (``_kernels.projective_kernel``, Appendix A, eqs. 10–15) and its candidate
   check (``_kernels.check_candidates_kernel``: finite, a rotation, in front of the camera) —
   :func:`~checkerpose.estimate.projective` ends here, with the RMS limit;
3. for ``perspective``, Levenberg–Marquardt (``_kernels.perspective_kernel``, eq. 16) from that start,
   the final candidate check, and the covariance σ²(JᵀJ)⁻¹ over (ω, t) from the JᵀJ the kernel returns
   over (q, t) (:func:`_covariance`).

The target points come validated from ``_inputs.remembered_planar_target`` (remembered by value).
Anything but the common success — a refused input, a failing kernel, a dropped candidate, an
implausible RMS, a condition number within a factor :data:`COND_UNDECIDED_FACTOR` of the limit, an
argument other than the defaults' kinds — returns None, and the estimator runs its general path, which
raises the same ``ValueError`` or returns the same failure as before: the fast path only detects, it
never words. On a success the pose, RMS and iterations are the general path's bit for bit (the same
kernels on the same arrays); the covariance agrees to rounding (a different, equally accurate inverse).

Why not one compiled entry point for all three steps (~6 µs less per call at N = 4): numba links the
machine code of every kernel a compiled function calls into that function's library and optimises the
whole again, so such an entry point would compile the projective and perspective kernels a second time
on the first call in a fresh environment (seconds); and its cache entry, keyed by its own source file,
would keep stale kernels after an edit of ``_kernels.py``. Calling the kernels from Python costs a
dispatch each and compiles nothing twice.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from checkerpose import Camera, Pose
from checkerpose.estimate import _input_kernels, _kernels
from checkerpose.estimate._estimate import Estimate
from checkerpose.estimate._inputs import kernel_layout, remembered_planar_target
from checkerpose.rotations import _ORTHONORMAL_TOL

__all__ = ["perspective_fast", "projective_fast"]

#: The general path's rule: a covariance where ``np.linalg.cond(JᵀJ) < 1e14``.
MAX_COND = 1e14
#: A condition number within this factor of :data:`MAX_COND` (or a JᵀJ not positive definite here) is
#: left to the general path's LAPACK (the two computations round differently, by ~cond·ε relative).
COND_UNDECIDED_FACTOR = 2.0
#: Most Jacobi sweeps (a 6 × 6 converges in a handful: quadratic convergence once the rotations are small).
_MAX_SWEEPS = 50
#: Largest ``max_iterations`` passed to the kernel (an int64); above it the general path.
_MAX_ITERATIONS = 2**62
#: Largest |σ| taken here (σ² exact for an int, no overflow for a float); above it the general path.
_MAX_SIGMA_PX = 2.0**26


@njit(inline="always")  # compiled into _covariance: no library of its own to link
def _jacobi_rotations(A, V):
    """Cyclic Jacobi rotations until A (n, n, symmetric, overwritten) is diagonal: A₀ = V·diag(A)·Vᵀ.

    Stops when every off-diagonal element is below ε·sqrt(|a_pp a_qq|), the criterion under which
    Jacobi gives a positive definite matrix's eigenvalues to high relative accuracy (Demmel & Veselić
    1992). Loop bounds from the shapes, not constants: LLVM then does not unroll the 6 × 6 loops, which
    makes the first call compile in a fraction of the time. Returns False if it did not converge.
    """
    n = A.shape[0]
    for i in range(n):
        for j in range(n):
            V[i, j] = 1.0 if i == j else 0.0
    for _ in range(_MAX_SWEEPS):
        rotated = False
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = A[p, q]
                if apq == 0.0 or abs(apq) <= 2.220446049250313e-16 * np.sqrt(abs(A[p, p] * A[q, q])):
                    continue
                rotated = True
                theta = (A[q, q] - A[p, p]) / (2.0 * apq)  # the rotation that zeroes a_pq (Rutishauser)
                if abs(theta) > 1e150:
                    tangent = 0.5 / theta
                else:
                    tangent = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                c = 1.0 / np.sqrt(tangent * tangent + 1.0)
                s = tangent * c
                for k in range(n):  # A ← A·G (columns p, q), then A ← Gᵀ·A (rows p, q), V ← V·G
                    akp, akq = A[k, p], A[k, q]
                    A[k, p], A[k, q] = c * akp - s * akq, s * akp + c * akq
                for k in range(n):
                    apk, aqk = A[p, k], A[q, k]
                    A[p, k], A[q, k] = c * apk - s * aqk, s * apk + c * aqk
                    vkp, vkq = V[k, p], V[k, q]
                    V[k, p], V[k, q] = c * vkp - s * vkq, s * vkp + c * vkq
                A[p, q] = 0.0
                A[q, p] = 0.0
        if not rotated:
            return True
    return False


@njit(cache=True)
def _covariance(JtJ_q, variance, covariance):
    """σ²·I⁻¹ of I = JᵀJ over (ω, t), from the kernel's JᵀJ over (q, t), where the general path gives one.

    The general path's rule is ``np.linalg.cond(I) < 1e14``; for symmetric positive definite I, cond
    = λ_max/λ_min, here from Jacobi's eigenvalues, and I⁻¹ = V·diag(1/λ)·Vᵀ.

    Parameters
    ----------
    JtJ_q : (6, 6)
        JᵀJ over (q, t): q the quaternion's vector part, ∂/∂q = 2·∂/∂ω at q = 0.
    variance : float
        σ², px².
    covariance : (6, 6)
        Written where there is a covariance.

    Returns
    -------
    decided : bool
        False where the general path must decide: I not positive definite here, or cond within
        :data:`COND_UNDECIDED_FACTOR` of the limit.
    has_covariance : bool
    """
    n = JtJ_q.shape[0]
    information = np.empty((n, n))
    for r in range(n):
        for c in range(n):  # J_q = J_ω·diag(2, 2, 2, 1, 1, 1): halve the rotation rows and columns (exact)
            information[r, c] = JtJ_q[r, c] * (0.5 if r < 3 else 1.0) * (0.5 if c < 3 else 1.0)
    V = np.empty((n, n))
    if not _jacobi_rotations(information, V):
        return False, False
    smallest = np.inf
    largest = -np.inf
    for k in range(n):
        smallest = min(smallest, information[k, k])
        largest = max(largest, information[k, k])
    if not (smallest > 0.0 and largest < np.inf):
        return False, False
    cond = largest / smallest
    if cond >= MAX_COND * COND_UNDECIDED_FACTOR:
        return True, False
    if cond >= MAX_COND / COND_UNDECIDED_FACTOR:
        return False, False
    for r in range(n):
        for c in range(n):
            total = 0.0
            for k in range(n):
                total += V[r, k] * V[c, k] / information[k, k]
            covariance[r, c] = variance * total
    return True, True


def _checked_points(object_points: ArrayLike, image_points: ArrayLike, camera: object):
    """The validated (obj, img) of the fast path, or None where the general path must check them."""
    if type(camera) is not Camera or camera.distortion:  # a subclass may normalise differently; the kernels
        return None  # read fx, fy, cx, cy only (a distorted camera: estimate/_distortion.py, never here)
    target = remembered_planar_target(object_points)
    if target is None or target[1] or len(target[0]) < 4:  # refused, near-degenerate, or too few for a start
        return None
    obj = target[0]
    try:
        img = np.asarray(image_points, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if img.shape != obj.shape:
        return None
    return obj, kernel_layout(img)


def _is_real(value: object, limit: float = np.inf) -> bool:
    """A float (Python's or numpy's) of magnitude ≤ ``limit`` (NaN passes), or an int a float holds exactly."""
    if isinstance(value, float):
        return not abs(value) > limit
    return _is_int(value) and abs(value) <= min(limit, 2.0**53)


def _is_int(value: object) -> bool:
    """An int (Python's or numpy's), not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _fast_estimate(obj, img, camera: Camera, max_iterations: int, variance: float, max_rms_px: float):
    """Steps 1–3 (module docstring) on checked (obj, img): ``(R, t, rms, iterations, covariance)`` of the
    common success, or None where the general path must run. ``max_iterations`` 0: the projective pose."""
    n = len(obj)
    fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
    xn = np.empty((n, 2))
    points = np.empty((n, 3))
    if _input_kernels.prepared_image_points(obj, img, fx, fy, cx, cy, xn, points) != _input_kernels.POINTS_OK:
        return None  # step 1
    R = np.empty((1, 3, 3))  # check_candidates_kernel's one candidate
    t = np.empty((1, 3))
    R0, t0 = R[0], t[0]
    rms = np.empty(1)
    codes = np.empty(1, dtype=np.int64)
    if _kernels.projective_kernel(obj, xn, R0, t0) != _kernels.OK:  # step 2
        return None
    one_image = img.reshape(1, n, 2)
    _kernels.check_candidates_kernel(R, t, points, one_image, fx, fy, cx, cy, _ORTHONORMAL_TOL, rms, codes)
    if codes[0] != _kernels.CANDIDATE_OK:
        return None
    iterations = 0
    covariance = None
    if max_iterations:  # step 3
        if not rms[0] <= np.inf:  # the start's limit (NaN fails it)
            return None
        JtJ = np.empty((6, 6))
        status, cost, iterations = _kernels.perspective_kernel(obj, img, fx, fy, cx, cy, R0, t0, max_iterations, JtJ)
        if status != _kernels.OK:
            return None
        _kernels.check_candidates_kernel(R, t, points, one_image, fx, fy, cx, cy, _ORTHONORMAL_TOL, rms, codes)
        if codes[0] != _kernels.CANDIDATE_OK:
            return None
        covariance = np.empty((6, 6))
        decided, has_covariance = _covariance(JtJ, cost / (2 * n - 6) if variance < 0.0 else variance, covariance)
        if not decided:
            return None
        if not has_covariance:
            covariance = None
    best = float(rms[0])
    if not best <= max_rms_px:  # implausible (or NaN): the general path words it
        return None
    return R0, t0, best, iterations, covariance


def _success(method: str, found) -> Estimate:
    """The Estimate :func:`~checkerpose.estimate._estimate.finish` builds for the one kept candidate."""
    R, t, rms, iterations, covariance = found
    return Estimate._success(method, (Pose._of_checked(R, t),), rms, (rms,), iterations, covariance)


def projective_fast(object_points: ArrayLike, image_points: ArrayLike, camera: object, max_rms_px: object):
    """:func:`~checkerpose.estimate.projective`'s result when it is the common success, else None."""
    if not _is_real(max_rms_px):
        return None
    checked = _checked_points(object_points, image_points, camera)
    if checked is None:
        return None
    found = _fast_estimate(*checked, camera, 0, -1.0, max_rms_px)
    return None if found is None else _success("projective", found)


def perspective_fast(
    object_points: ArrayLike,
    image_points: ArrayLike,
    camera: object,
    starts: object,
    max_iterations: object,
    sigma_px: object,
    max_rms_px: object,
):
    """:func:`~checkerpose.estimate.perspective`'s result when it is the common success, else None."""
    if not (
        type(starts) is str
        and starts == "auto"
        and _is_int(max_iterations)
        and 1 <= max_iterations <= _MAX_ITERATIONS
        and (sigma_px is None or _is_real(sigma_px, _MAX_SIGMA_PX))
        and _is_real(max_rms_px)
    ):
        return None
    checked = _checked_points(object_points, image_points, camera)
    if checked is None:
        return None
    variance = -1.0 if sigma_px is None else float(sigma_px**2)  # negative: estimated from the cost
    if variance != variance:  # σ = NaN: left to the general path
        return None
    found = _fast_estimate(*checked, camera, int(max_iterations), variance, max_rms_px)
    return None if found is None else _success("perspective", found)
