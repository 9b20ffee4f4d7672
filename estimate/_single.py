"""The single-call fast paths of :func:`~checkerpose.estimate.perspective` and
:func:`~checkerpose.estimate.projective`: the common success in one compiled call.

A single estimate on a few points is mostly overhead around the kernels: input checks, the start's and
the finish's candidate checks, the covariance, numpy calls on 3 × 3 arrays. Here one compiled entry
point, :func:`single_estimate`, runs for either estimator, in order,

1. the image-point checks (:func:`~checkerpose.estimate._input_kernels.image_points_code`: finite, not
   all at one position, no two coincident, not collinear — the verdicts of ``_inputs``);
2. the projective method (``_kernels.projective_kernel``, Appendix A, eqs. 10–15) on the normalised
   image points, and its candidate check (``_kernels.check_candidates_kernel``: finite, a rotation, in
   front of the camera) — :func:`~checkerpose.estimate.projective` ends here, with the RMS limit;
3. for ``perspective``, Levenberg–Marquardt (``_kernels.perspective_kernel``, eq. 16) from that start,
   the final candidate check, and the covariance σ²(JᵀJ)⁻¹ over (ω, t) from the JᵀJ the kernel returns
   over (q, t) — ∂/∂q = 2·∂/∂ω at q = 0, so the rotation rows and columns are halved (exactly) — its
   condition number λ_max/λ_min and inverse from a Jacobi eigen-decomposition (JᵀJ is symmetric
   positive definite, where ``np.linalg.cond`` is that same ratio).

The target points come validated from ``_inputs.remembered_planar_target`` (remembered by value).
Anything but the common success — a refused input, a failing kernel, a dropped candidate, an
implausible RMS, a condition number within a factor :data:`COND_UNDECIDED_FACTOR` of the limit, a
non-default argument — returns None, and the estimator runs its general path, which raises the same
``ValueError`` or returns the same failure as before: the fast path only detects, it never words. On a
success the pose, RMS and iterations are those of the general path bit for bit (the same kernels on the
same arrays); the covariance agrees to rounding (a different but equally accurate inverse).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from checkerpose import Camera, Pose
from checkerpose.estimate import _input_kernels, _kernels
from checkerpose.estimate._estimate import Estimate
from checkerpose.estimate._inputs import remembered_planar_target
from checkerpose.rotations import _ORTHONORMAL_TOL

__all__ = ["perspective_fast", "projective_fast"]

# single_estimate's codes: SUCCESS, or the general path must run.
SUCCESS = 0
GENERAL_PATH = 1

#: The general path's rule: a covariance where ``np.linalg.cond(JᵀJ) < 1e14``.
MAX_COND = 1e14
#: A condition number within this factor of :data:`MAX_COND` (or a JᵀJ not positive definite here) is
#: left to the general path's LAPACK (the two computations round differently, by ~cond·ε relative).
COND_UNDECIDED_FACTOR = 2.0
#: Most Jacobi sweeps (a 6 × 6 converges in a handful: quadratic convergence once the rotations are small).
_MAX_SWEEPS = 50
#: Largest ``max_iterations`` passed to the compiled code (an int64); above it the general path.
_MAX_ITERATIONS = 2**62
#: Largest |σ| taken here (σ² exact for an int, no overflow for a float); above it the general path.
_MAX_SIGMA_PX = 2.0**26
#: The covariance argument of a projective call (never written).
_NO_COVARIANCE = np.empty((6, 6))


@njit(cache=True)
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


def _source_fingerprint(*modules: object) -> int:
    """A number that changes with the source of any of ``modules`` (0 where a source cannot be read)."""
    digest = hashlib.sha256()
    try:
        for module in modules:
            digest.update(Path(module.__file__).read_bytes())
    except (OSError, TypeError):
        return 0
    return int.from_bytes(digest.digest()[:7], "little")


def _build(fingerprint: int) -> None:
    """Define :func:`single_estimate`, closing over ``fingerprint``.

    numba's cache keys a function by its own source file and its closure variables, not by the
    functions it calls: a cached entry point keeps the machine code of the kernels it was compiled with
    (``_kernels``, ``_input_kernels``, linked in) even after their source changes. The fingerprint of
    their source, a closure variable, makes such a change a cache miss. (``global``: the entry point is
    a module global, and refers to the helpers here as globals, not as closure variables.)
    """
    global single_estimate

    @njit(cache=True)
    def single_estimate(obj, img, fx, fy, cx, cy, max_iterations, variance, max_rms_px, R, t, covariance):
        """:func:`~checkerpose.estimate.projective`'s (``max_iterations`` 0) or
        :func:`~checkerpose.estimate.perspective`'s success from the projective start, in one call.

        Parameters
        ----------
        obj : (N, 2) mm and img : (N, 2) px, float64, C-contiguous, N ≥ 4
            ``obj`` validated and not near-degenerate; ``img`` of any values.
        fx, fy, cx, cy : float, px
        max_iterations : int
            Of Levenberg–Marquardt; 0: the projective pose is the result.
        variance : float
            σ², px², for the covariance; negative: estimated as cost / (2N − 6).
        max_rms_px : float
            The plausibility limit of the result's RMS.
        R : (3, 3), t : (3,) mm, covariance : (6, 6)
            Written on success (``covariance`` where there is one).

        Returns
        -------
        code : int
            SUCCESS or GENERAL_PATH.
        rms : float
            px.
        iterations : int
        has_covariance : bool
        """
        _ = fingerprint
        failed = (GENERAL_PATH, 0.0, 0, False)
        if _input_kernels.image_points_code(img) != _input_kernels.POINTS_OK:  # step 1
            return failed
        n = obj.shape[0]
        xn = np.empty((n, 2))
        points = np.empty((n, 3))
        for i in range(n):  # Camera.normalise (the same two operations), and z = 0 appended
            xn[i, 0] = (img[i, 0] - cx) / fx
            xn[i, 1] = (img[i, 1] - cy) / fy
            points[i, 0] = obj[i, 0]
            points[i, 1] = obj[i, 1]
            points[i, 2] = 0.0
        Rk = np.empty((1, 3, 3))  # check_candidates_kernel's one candidate
        tk = np.empty((1, 3))
        img_k = img.reshape((1, n, 2))
        rms = np.empty(1)
        codes = np.empty(1, dtype=np.int64)
        if _kernels.projective_kernel(obj, xn, Rk[0], tk[0]) != _kernels.OK:  # step 2
            return failed
        _kernels.check_candidates_kernel(Rk, tk, points, img_k, fx, fy, cx, cy, _ORTHONORMAL_TOL, rms, codes)
        if codes[0] != _kernels.CANDIDATE_OK:
            return failed
        cost = 0.0
        iterations = 0
        has_covariance = False
        if max_iterations > 0:  # step 3
            if not rms[0] <= np.inf:  # the start's limit (NaN fails it)
                return failed
            JtJ = np.empty((6, 6))
            status, cost, iterations = _kernels.perspective_kernel(
                obj, img, fx, fy, cx, cy, Rk[0], tk[0], max_iterations, JtJ
            )
            if status != _kernels.OK:
                return failed
            _kernels.check_candidates_kernel(Rk, tk, points, img_k, fx, fy, cx, cy, _ORTHONORMAL_TOL, rms, codes)
            if codes[0] != _kernels.CANDIDATE_OK:
                return failed
            if variance < 0.0:
                variance = cost / (2 * n - 6)
            decided, has_covariance = _covariance(JtJ, variance, covariance)
            if not decided:
                return failed
        if not rms[0] <= max_rms_px:  # implausible (or NaN): the general path words it
            return failed
        _kernels._copy_matrix(Rk[0], R)
        _kernels._copy_vector(tk[0], t)
        return SUCCESS, rms[0], iterations, has_covariance


_build(_source_fingerprint(_kernels, _input_kernels))


#: The kernels :func:`single_estimate` calls, as they were when it was defined (compiled code binds them).
_COMPILED_WITH = (
    _kernels.projective_kernel,
    _kernels.perspective_kernel,
    _kernels.check_candidates_kernel,
    _input_kernels.image_points_code,
)


def _kernels_as_compiled() -> bool:
    """Whether the kernels are still the ones :func:`single_estimate` calls: a kernel replaced by name
    (a test injecting a fault) is called only by the general path, which looks it up at each call."""
    projective_kernel, perspective_kernel, check_kernel, image_kernel = _COMPILED_WITH
    return (
        _kernels.projective_kernel is projective_kernel
        and _kernels.perspective_kernel is perspective_kernel
        and _kernels.check_candidates_kernel is check_kernel
        and _input_kernels.image_points_code is image_kernel
    )


def _checked_points(object_points: ArrayLike, image_points: ArrayLike, camera: object):
    """The validated (obj, img) of the fast path, or None where the general path must check them.

    ``img`` is made C-contiguous, aligned and writable where it is not (a copy): the one layout
    :func:`single_estimate` is compiled for.
    """
    if type(camera) is not Camera or not _kernels_as_compiled():  # a subclass may normalise differently
        return None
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
    flags = img.flags
    if not (flags.c_contiguous and flags.aligned and flags.writeable):
        img = np.array(img, order="C")
    return obj, img


def _is_real(value: object, limit: float = np.inf) -> bool:
    """A float (Python's or numpy's) of magnitude ≤ ``limit`` (NaN passes), or an int a float holds exactly."""
    if isinstance(value, float):
        return not abs(value) > limit
    return _is_int(value) and abs(value) <= min(limit, 2.0**53)


def _is_int(value: object) -> bool:
    """An int (Python's or numpy's), not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _success(method: str, R, t, rms: float, iterations: int, covariance) -> Estimate:
    """The Estimate :func:`~checkerpose.estimate._estimate.finish` builds for one kept candidate."""
    pose = Pose._of_checked(R, t)
    return Estimate._success(method, (pose,), rms, (rms,), iterations, covariance)


def projective_fast(object_points: ArrayLike, image_points: ArrayLike, camera: object, max_rms_px: object):
    """:func:`~checkerpose.estimate.projective`'s result when it is the common success, else None."""
    if not _is_real(max_rms_px):
        return None
    checked = _checked_points(object_points, image_points, camera)
    if checked is None:
        return None
    R = np.empty((3, 3))
    t = np.empty(3)
    code, rms, _, _ = single_estimate(
        *checked, camera.fx, camera.fy, camera.cx, camera.cy, 0, -1.0, float(max_rms_px), R, t, _NO_COVARIANCE
    )
    if code != SUCCESS:
        return None
    return _success("projective", R, t, rms, 0, None)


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
    R = np.empty((3, 3))
    t = np.empty(3)
    covariance = np.empty((6, 6))
    code, rms, iterations, has_covariance = single_estimate(
        *checked,
        camera.fx,
        camera.fy,
        camera.cx,
        camera.cy,
        int(max_iterations),
        variance,
        float(max_rms_px),
        R,
        t,
        covariance,
    )
    if code != SUCCESS:
        return None
    return _success("perspective", R, t, rms, iterations, covariance if has_covariance else None)
