"""One compiled call for a whole :func:`checkerpose.estimate.church` / ``church4`` estimate.

:func:`church_kernel` does in machine code what the general path does in Python, and only detects:
it returns a count of kept poses when every check the general path makes passes, and a code ≤ 0
otherwise — then the caller runs the general path, which raises the exact ``ValueError`` or returns
the exact failure. What the kernel cannot decide to rounding (a top eigenvalue of Horn's N, a depth
or two RMS values within a hair of each other) is also a code, never a guess. The target points come
validated, with their degeneracy verdict, from ``_inputs.remembered_planar_target``.

In order:

1. The image points: finite, not all at one position, no two coincident, not collinear
   (``_input_kernels.image_points_code``, the verdicts of ``_inputs``).
2. The unit rays b̂_i of the first three image points (normalised as ``Camera.normalise``) and the
   coefficients of eqs. (21): 1 − cos θ_ij from the chord and d_ij², the same operations as
   ``church._cosine_law_terms``.
3. Every positive solution of eqs. (21) (``_kernels.p3p_leg_lengths_kernel``).
4. For each: the camera-frame points r_i b̂_i and the pose by Horn's (1987) absolute orientation —
   the top eigenvector of his symmetric 4 × 4 matrix N by cyclic Jacobi rotations — and
   t = c̄ − R ō (eq. 27).
5. ``finish``'s candidate checks on all N points (``_kernels.check_candidates_kernel``: finite, a
   rotation, in front, the RMS), the kept ones in candidate order or, when ``sort``, stably by RMS.

The caller compares the best RMS with its plausibility limit (with a margin for rounding).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from checkerpose.estimate import _input_kernels, _kernels
from checkerpose.estimate._input_kernels import POINTS_OK, image_points_code
from checkerpose.estimate._single import _source_fingerprint

__all__ = ["church_kernel", "horn_orientation", "kernels_as_compiled"]

#: Codes ≤ 0 that ``church_kernel`` returns instead of a count: the general path decides and words it.
BAD_INPUT = -1  # an image-point check failed: the general path raises
NOT_DECIDED = -2  # a check within rounding of its threshold
NO_POSE = 0  # no solution of eqs. (21), or every candidate dropped by the checks

#: The top eigenvalue of Horn's N must exceed the second by this fraction of max|λ|: below it the
#: eigenvector (the rotation) is not determined to the accuracy the general path's LAPACK gives.
_EIGENVALUE_GAP = 1e-8
_JACOBI_SWEEPS = 50
#: A candidate's depth within this fraction of its scale (|t|₁ + max|x, y|) of 0, or two RMS values within
#: this fraction of each other (px, plus 1e-9 px), may fall either way of the general path's decision: the
#: poses here differ from its poses by rounding (~1e-15 relative, more for thin triangles).
_DEPTH_UNDECIDED = 1e-9
_RMS_UNDECIDED = 1e-9


@njit(cache=True)
def _jacobi_rotate(A, V, p, q):
    """One Jacobi rotation of the symmetric A (4, 4) zeroing A[p, q]: A ← JᵀAJ, V ← VJ."""
    apq = A[p, q]
    theta = (A[q, q] - A[p, p]) / (2.0 * apq)
    if abs(theta) > 1e150:  # θ² would overflow: t ≈ 1/(2θ)
        t = 0.5 / theta
    else:
        t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
        if theta < 0.0:
            t = -t
    c = 1.0 / np.sqrt(t * t + 1.0)
    s = t * c
    for k in range(4):
        akp, akq = A[k, p], A[k, q]
        A[k, p] = c * akp - s * akq
        A[k, q] = s * akp + c * akq
    for k in range(4):
        apk, aqk = A[p, k], A[q, k]
        A[p, k] = c * apk - s * aqk
        A[q, k] = s * apk + c * aqk
    A[p, q] = 0.0
    A[q, p] = 0.0
    for k in range(4):
        vkp, vkq = V[k, p], V[k, q]
        V[k, p] = c * vkp - s * vkq
        V[k, q] = s * vkp + c * vkq


@njit(cache=True)
def _top_eigenvector(A, q):
    """The unit eigenvector ``q`` (4,) of the largest eigenvalue of the symmetric A (4, 4, overwritten),
    by cyclic Jacobi rotations until every off-diagonal element is below 1e-18 of ‖A‖_F.

    Returns False when the two largest eigenvalues are closer than ``_EIGENVALUE_GAP`` of max|λ| (the
    eigenvector is then not determined) or the sweeps did not converge.
    """
    V = np.zeros((4, 4))
    scale = 0.0
    for i in range(4):
        V[i, i] = 1.0
        for j in range(4):
            scale += A[i, j] * A[i, j]
    threshold = 1e-18 * np.sqrt(scale)
    converged = False
    for _ in range(_JACOBI_SWEEPS):
        rotated = False
        for p in range(3):
            for r in range(p + 1, 4):
                if abs(A[p, r]) > threshold:
                    _jacobi_rotate(A, V, p, r)
                    rotated = True
        if not rotated:
            converged = True
            break
    if not converged:
        return False
    top = 0
    for i in range(1, 4):
        if A[i, i] > A[top, top]:
            top = i
    largest_magnitude = 0.0
    second = -np.inf
    for i in range(4):
        largest_magnitude = max(largest_magnitude, abs(A[i, i]))
        if i != top:
            second = max(second, A[i, i])
    if not A[top, top] - second > _EIGENVALUE_GAP * largest_magnitude:
        return False
    norm = np.sqrt(V[0, top] ** 2 + V[1, top] ** 2 + V[2, top] ** 2 + V[3, top] ** 2)
    for i in range(4):
        q[i] = V[i, top] / norm
    return True


@njit(cache=True)
def horn_orientation(object_points, camera_points, R, t):
    """Least-squares (R, t) with camera ≈ R · object + t (Horn 1987), into ``R`` (3, 3) and ``t`` (3,).

    object_points, camera_points (3, 3) mm, one point per row. The cross-covariance S of the centred
    sets (section 4.A), Horn's symmetric N (section 4.B), its top eigenvector q (the rotation, eq. 4
    of :func:`checkerpose.rotations.matrix_from_quaternion`) and t = c̄ − R ō (eq. 27 of Horn 1999).
    Returns False where :func:`_top_eigenvector` does.
    """
    n = object_points.shape[0]
    oc = np.zeros(3)
    cc = np.zeros(3)
    for i in range(n):
        for a in range(3):
            oc[a] += object_points[i, a]
            cc[a] += camera_points[i, a]
    for a in range(3):
        oc[a] /= n
        cc[a] /= n
    S = np.zeros((3, 3))
    for i in range(n):
        for a in range(3):
            left = object_points[i, a] - oc[a]
            for b in range(3):
                S[a, b] += left * (camera_points[i, b] - cc[b])
    Sxx, Sxy, Sxz = S[0, 0], S[0, 1], S[0, 2]
    Syx, Syy, Syz = S[1, 0], S[1, 1], S[1, 2]
    Szx, Szy, Szz = S[2, 0], S[2, 1], S[2, 2]
    N = np.empty((4, 4))
    N[0, 0], N[0, 1], N[0, 2], N[0, 3] = Sxx + Syy + Szz, Syz - Szy, Szx - Sxz, Sxy - Syx
    N[1, 0], N[1, 1], N[1, 2], N[1, 3] = Syz - Szy, Sxx - Syy - Szz, Sxy + Syx, Szx + Sxz
    N[2, 0], N[2, 1], N[2, 2], N[2, 3] = Szx - Sxz, Sxy + Syx, -Sxx + Syy - Szz, Syz + Szy
    N[3, 0], N[3, 1], N[3, 2], N[3, 3] = Sxy - Syx, Szx + Sxz, Syz + Szy, -Sxx - Syy + Szz
    q = np.empty(4)
    if not _top_eigenvector(N, q):
        return False
    w, x, y, z = q[0], q[1], q[2], q[3]
    R[0, 0], R[0, 1], R[0, 2] = w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)
    R[1, 0], R[1, 1], R[1, 2] = 2 * (y * x + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)
    R[2, 0], R[2, 1], R[2, 2] = 2 * (z * x - w * y), 2 * (z * y + w * x), w * w - x * x - y * y + z * z
    for a in range(3):
        t[a] = cc[a] - (R[a, 0] * oc[0] + R[a, 1] * oc[1] + R[a, 2] * oc[2])
    return True


@njit(cache=True)
def _copy_pose(R, t, rms, source, target, R_to, t_to, rms_to):
    """Row ``source`` of (R (K, 3, 3), t (K, 3), rms (K,)) into row ``target`` of (R_to, t_to, rms_to)."""
    for i in range(3):
        for a in range(3):
            R_to[target, i, a] = R[source, i, a]
        t_to[target, i] = t[source, i]
    rms_to[target] = rms[source]


def _build(fingerprint: int) -> None:
    """Define :func:`church_kernel`, closing over ``fingerprint`` (the source of the kernels it calls).

    numba keys a cached function by its own source file and closure variables, not by its callees,
    whose machine code it links in: the fingerprint makes a change of ``_kernels`` or
    ``_input_kernels`` a cache miss (as ``_single._build`` does for its entry point).
    """
    global church_kernel

    @njit(cache=True)
    def church_kernel(obj, img, fx, fy, cx, cy, orthonormal_tolerance, sort, R_out, t_out, rms_out):
        """Church's poses for N ∈ {3, 4} correspondences, every remaining check of the general path made.

        Parameters
        ----------
        obj : (N, 2) float64, C-contiguous — validated target points, not near-degenerate, mm
        img : (N, 2) float64, C-contiguous, writable — pixels, of any values
        fx, fy, cx, cy : float — the camera, pixels
        orthonormal_tolerance : float — ``rotations._ORTHONORMAL_TOL``
        sort : bool — order the kept poses by RMS (stable), else keep the candidates' order
        R_out : (P3P_CANDIDATES, 3, 3), t_out : (P3P_CANDIDATES, 3) mm, rms_out : (P3P_CANDIDATES,) px
            Written: kept pose k in row k.

        Returns
        -------
        int
            The number of kept poses (≥ 1), or a code ≤ 0 (BAD_INPUT, NOT_DECIDED, NO_POSE): then the
            general path decides.
        """
        _ = fingerprint
        code = image_points_code(img)  # the verdicts of _inputs on the image points
        if code != POINTS_OK:
            return BAD_INPUT if code > POINTS_OK else NOT_DECIDED
        n = obj.shape[0]

        # the unit rays of the first three points (Camera.normalise, then each row over its norm)
        rays = np.empty((3, 3))
        for i in range(3):
            x = (img[i, 0] - cx) / fx
            y = (img[i, 1] - cy) / fy
            norm = np.sqrt(x * x + y * y + 1.0)
            rays[i, 0], rays[i, 1], rays[i, 2] = x / norm, y / norm, 1.0 / norm
        # eq. (21)'s terms, pairs (1,2), (2,3), (3,1): 1 − cos θ_ij = ‖b̂_i − b̂_j‖²/2 and d_ij²
        s = np.empty(3)
        d = np.empty(3)
        for k in range(3):
            i, j = k, (k + 1) % 3
            e0, e1, e2 = rays[i, 0] - rays[j, 0], rays[i, 1] - rays[j, 1], rays[i, 2] - rays[j, 2]
            s[k] = 0.5 * (e0 * e0 + e1 * e1 + e2 * e2)
            f0, f1 = obj[i, 0] - obj[j, 0], obj[i, 1] - obj[j, 1]
            d[k] = f0 * f0 + f1 * f1
        legs = np.empty((_kernels.P3P_CANDIDATES, 3))
        count = _kernels.p3p_leg_lengths_kernel(s[0], s[1], s[2], d[0], d[1], d[2], legs)
        if count == 0:
            return NO_POSE

        # Horn's pose of each solution
        points = np.zeros((n, 3))  # the target points with z = 0
        largest_xy = 0.0
        for i in range(n):
            points[i, 0], points[i, 1] = obj[i, 0], obj[i, 1]
            largest_xy = max(largest_xy, abs(obj[i, 0]), abs(obj[i, 1]))
        object_3d = np.zeros((3, 3))
        for i in range(3):
            object_3d[i, 0], object_3d[i, 1] = obj[i, 0], obj[i, 1]
        camera_points = np.empty((3, 3))
        R = np.empty((count, 3, 3))
        t = np.empty((count, 3))
        for k in range(count):
            for i in range(3):
                for a in range(3):
                    camera_points[i, a] = rays[i, a] * legs[k, i]
            if not horn_orientation(object_3d, camera_points, R[k], t[k]):
                return NOT_DECIDED
            # a depth within rounding of 0 (a fourth point on the camera plane) is the general path's to decide
            scale = abs(t[k, 0]) + abs(t[k, 1]) + abs(t[k, 2]) + largest_xy
            for i in range(n):
                depth = R[k, 2, 0] * obj[i, 0] + R[k, 2, 1] * obj[i, 1] + t[k, 2]
                if abs(depth) <= _DEPTH_UNDECIDED * scale:
                    return NOT_DECIDED

        # finish's checks of every candidate on all N points, the kept ones in order
        images = np.empty((count, n, 2))
        for k in range(count):
            for i in range(n):
                images[k, i, 0], images[k, i, 1] = img[i, 0], img[i, 1]
        rms = np.empty(count)
        codes = np.empty(count, dtype=np.int64)
        _kernels.check_candidates_kernel(R, t, points, images, fx, fy, cx, cy, orthonormal_tolerance, rms, codes)
        kept = 0
        for k in range(count):
            if codes[k] != _kernels.CANDIDATE_OK:
                continue
            slot = kept  # stable insertion by RMS when sorting: after every kept pose with RMS ≤ this one's
            if sort:
                while slot > 0 and rms_out[slot - 1] > rms[k]:
                    _copy_pose(R_out, t_out, rms_out, slot - 1, slot, R_out, t_out, rms_out)
                    slot -= 1
            _copy_pose(R, t, rms, k, slot, R_out, t_out, rms_out)
            kept += 1
        if sort:  # RMS values within rounding of each other: their order is the general path's to decide
            for k in range(1, kept):
                if rms_out[k] - rms_out[k - 1] <= _RMS_UNDECIDED * (1.0 + rms_out[k]):
                    return NOT_DECIDED
        return kept


_build(_source_fingerprint(_kernels, _input_kernels))

#: The kernels :func:`church_kernel` calls, as they were when it was defined (compiled code binds them).
_COMPILED_WITH = (_kernels.p3p_leg_lengths_kernel, _kernels.check_candidates_kernel, _input_kernels.image_points_code)


def kernels_as_compiled() -> bool:
    """Whether the kernels are still those :func:`church_kernel` calls: one replaced by name (a test
    injecting a fault) is called only by the general path, which looks it up at each call."""
    p3p, check, image = _COMPILED_WITH
    return (
        _kernels.p3p_leg_lengths_kernel is p3p
        and _kernels.check_candidates_kernel is check
        and _input_kernels.image_points_code is image
    )
