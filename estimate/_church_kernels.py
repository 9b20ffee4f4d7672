"""One compiled call for a whole :func:`checkerpose.estimate.church` / ``church4`` estimate.

:func:`church_kernel` does in machine code what the general path does in Python, and only detects:
it returns a count of kept poses when every check the general path makes passes, and a code ≤ 0
otherwise — then the caller runs the general path, which raises the exact ``ValueError`` or returns
the exact failure. What the kernel cannot decide to rounding (a rotation about a target line, a depth
or two RMS values within a hair of each other) is also a code, never a guess. The target points come
validated, with their degeneracy verdict, from ``_inputs.remembered_planar_target``.

In order:

1. The image points: finite, not all at one position, no two coincident, not collinear
   (``_input_kernels.image_points_code``, the verdicts of ``_inputs``).
2. The unit rays b̂_i of the first three image points (normalised as ``Camera.normalise``) and the
   coefficients of eqs. (21): 1 − cos θ_ij from the chord and d_ij², the same operations as
   ``church._cosine_law_terms``.
3. Every positive solution of eqs. (21) (``_p3p_kernels.p3p_leg_lengths_kernel``).
4. For each: the camera-frame points r_i b̂_i and the pose by Horn's (1987) absolute orientation:
   its least-squares rotation in closed form for a planar target (:func:`planar_orientation`, the
   orthonormal polar factor of a 3 × 2 matrix, as accurate as the eigenvector of Horn's 4 × 4 N
   and ~30× faster than Jacobi rotations on it), and t = c̄ − R ō (eq. 27).
5. ``finish``'s candidate checks on all N points (``_kernels.check_candidates_kernel``: finite, a
   rotation, in front, the RMS), the kept ones in candidate order or, when ``sort``, stably by RMS.

The caller compares the best RMS with its plausibility limit (with a margin for rounding).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
from numba import njit

from checkerpose.estimate import _input_kernels, _kernels, _p3p_kernels
from checkerpose.estimate._input_kernels import POINTS_OK, image_points_code

__all__ = ["church_kernel", "kernels_as_compiled", "planar_orientation"]

#: Codes ≤ 0 that ``church_kernel`` returns instead of a count: the general path decides and words it.
BAD_INPUT = -1  # an image-point check failed: the general path raises
NOT_DECIDED = -2  # a check within rounding of its threshold
NO_POSE = 0  # no solution of eqs. (21), or every candidate dropped by the checks

#: The rotation about a target line is not determined when |h₁ × h₂| = √det(HᵀH) ≤ this fraction of
#: tr(HᵀH) (:func:`planar_orientation`). For congruent sets the ratio is ~(σ₂/σ₁)² of the target, half
#: the relative gap of the top two eigenvalues of Horn's N: 1e-8 here where they are 2e-8 apart. Targets
#: that pass the conditioning check (σ₂/σ₁ ≥ 1e-3) are above 1e-6.
_ORIENTATION_UNDECIDED = 1e-8
#: A candidate's depth within this fraction of its scale (|t|₁ + max|x, y|) of 0, or two RMS values within
#: this fraction of each other (px, plus 1e-9 px), may fall either way of the general path's decision: the
#: poses here differ from its poses by rounding (~1e-15 relative, more for thin triangles).
_DEPTH_UNDECIDED = 1e-9
_RMS_UNDECIDED = 1e-9


@njit(cache=True)
def planar_orientation(target_points, camera_points, R, t):
    """Least-squares (R, t) with camera ≈ R · (x, y, 0) + t for planar target points, into ``R`` (3, 3)
    and ``t`` (3,): the minimiser of Horn's (1987) absolute orientation, in closed form.

    With the target in the plane z = 0 the objective Σ c'_iᵀ R l'_i involves only R's first two
    columns W = [r₁ r₂]: its maximum over proper rotations is the maximum of tr(WᵀH) over 3 × 2
    matrices with orthonormal columns, H = Σ c'_i (x'_i, y'_i) (centred points), attained at the
    orthonormal polar factor W = H (HᵀH)^(−1/2) (Horn, Hilden & Negahdaripour 1988), and r₃ = r₁ × r₂.
    For the 2 × 2 G = HᵀH: √G = (G + sI)/τ with s = √det G = |h₁ × h₂| (no cancellation) and
    τ = √(tr G + 2s), so W = H (G + sI)⁻¹ τ = H adj(G + sI) / (sτ). One Björck step,
    W ← W (3I − WᵀW)/2, removes the rounding of a thin triangle from the orthonormality. Then
    t = c̄ − R ō (eq. 27 of Horn 1999).

    Parameters
    ----------
    target_points : (n, 2), camera_points : (n, 3), mm, one point per row (n ≥ 3)

    Returns
    -------
    bool
        False when s ≤ ``_ORIENTATION_UNDECIDED`` · tr G: the points are too close to a line for the
        rotation about it to be determined (the general path's eigenvalues are then as close).
    """
    n = target_points.shape[0]
    ox = oy = px = py = pz = 0.0  # the centroids ō and c̄
    for i in range(n):
        ox += target_points[i, 0]
        oy += target_points[i, 1]
        px += camera_points[i, 0]
        py += camera_points[i, 1]
        pz += camera_points[i, 2]
    ox, oy, px, py, pz = ox / n, oy / n, px / n, py / n, pz / n
    h1x = h1y = h1z = h2x = h2y = h2z = 0.0  # H's columns h₁ = Σ c'_i x'_i, h₂ = Σ c'_i y'_i
    for i in range(n):
        lx, ly = target_points[i, 0] - ox, target_points[i, 1] - oy
        cx, cy, cz = camera_points[i, 0] - px, camera_points[i, 1] - py, camera_points[i, 2] - pz
        h1x += cx * lx
        h1y += cy * lx
        h1z += cz * lx
        h2x += cx * ly
        h2y += cy * ly
        h2z += cz * ly
    a = h1x * h1x + h1y * h1y + h1z * h1z  # G = [[a, b], [b, c]]
    b = h1x * h2x + h1y * h2y + h1z * h2z
    c = h2x * h2x + h2y * h2y + h2z * h2z
    ux, uy, uz = h1y * h2z - h1z * h2y, h1z * h2x - h1x * h2z, h1x * h2y - h1y * h2x
    s = np.sqrt(ux * ux + uy * uy + uz * uz)
    if not s > _ORIENTATION_UNDECIDED * (a + c):
        return False
    k = 1.0 / (s * np.sqrt(a + c + 2.0 * s))
    r1x, r1y, r1z = (h1x * (c + s) - h2x * b) * k, (h1y * (c + s) - h2y * b) * k, (h1z * (c + s) - h2z * b) * k
    r2x, r2y, r2z = (h2x * (a + s) - h1x * b) * k, (h2y * (a + s) - h1y * b) * k, (h2z * (a + s) - h1z * b) * k
    g11 = r1x * r1x + r1y * r1y + r1z * r1z  # Björck: W ← W (3I − WᵀW)/2
    g12 = r1x * r2x + r1y * r2y + r1z * r2z
    g22 = r2x * r2x + r2y * r2y + r2z * r2z
    e1, e2 = 0.5 * (3.0 - g11), 0.5 * (3.0 - g22)
    r1x, r1y, r1z, r2x, r2y, r2z = (
        r1x * e1 - 0.5 * g12 * r2x,
        r1y * e1 - 0.5 * g12 * r2y,
        r1z * e1 - 0.5 * g12 * r2z,
        r2x * e2 - 0.5 * g12 * r1x,
        r2y * e2 - 0.5 * g12 * r1y,
        r2z * e2 - 0.5 * g12 * r1z,
    )
    R[0, 0], R[1, 0], R[2, 0] = r1x, r1y, r1z
    R[0, 1], R[1, 1], R[2, 1] = r2x, r2y, r2z
    R[0, 2], R[1, 2], R[2, 2] = r1y * r2z - r1z * r2y, r1z * r2x - r1x * r2z, r1x * r2y - r1y * r2x
    t[0] = px - (r1x * ox + r2x * oy)
    t[1] = py - (r1y * ox + r2y * oy)
    t[2] = pz - (r1z * ox + r2z * oy)
    return True


@njit(cache=True)
def _cosine_law_terms(rays, obj, i, j):
    """1 − cos θ_ij = ‖b̂_i − b̂_j‖²/2 from the chord, and d_ij² (mm²): eq. (21)'s terms of one pair,
    the operations of ``church._cosine_law_terms``."""
    e0, e1, e2 = rays[i, 0] - rays[j, 0], rays[i, 1] - rays[j, 1], rays[i, 2] - rays[j, 2]
    f0, f1 = obj[i, 0] - obj[j, 0], obj[i, 1] - obj[j, 1]
    return 0.5 * (e0 * e0 + e1 * e1 + e2 * e2), f0 * f0 + f1 * f1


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
    """Define :func:`church_kernel`, closing over ``fingerprint`` (the source of the kernels it calls).

    numba keys a cached function by its own source file and closure variables, not by its callees,
    whose machine code it links in: the fingerprint makes a change of ``_kernels``,
    ``_input_kernels`` or ``_p3p_kernels`` a cache miss, which a change of this module alone would
    already be.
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
        for k in range(3):  # a loop index, not literals: one compiled signature of _cosine_law_terms
            s[k], d[k] = _cosine_law_terms(rays, obj, k, (k + 1) % 3)
        legs = np.empty((_p3p_kernels.P3P_CANDIDATES, 3))
        count = _p3p_kernels.p3p_leg_lengths_kernel(s[0], s[1], s[2], d[0], d[1], d[2], legs)

        # Horn's pose of each solution, then finish's checks on all N points; the kept ones in order
        points = np.zeros((n, 3))  # the target points with z = 0
        largest_xy = 0.0
        for i in range(n):
            points[i, 0], points[i, 1] = obj[i, 0], obj[i, 1]
            largest_xy = max(largest_xy, abs(obj[i, 0]), abs(obj[i, 1]))
        camera_points = np.empty((3, 3))
        R = np.empty((1, 3, 3))  # one candidate for check_candidates_kernel
        t = np.empty((1, 3))
        rms = np.empty(1)
        codes = np.empty(1, dtype=np.int64)
        images = img.reshape((1, n, 2))
        kept = 0
        for k in range(count):
            for i in range(3):
                for a in range(3):
                    camera_points[i, a] = rays[i, a] * legs[k, i]
            if not planar_orientation(obj[:3], camera_points, R[0], t[0]):
                return NOT_DECIDED
            # a depth within rounding of 0 (a fourth point on the camera plane) is the general path's to decide
            scale = abs(t[0, 0]) + abs(t[0, 1]) + abs(t[0, 2]) + largest_xy
            for i in range(n):
                if abs(R[0, 2, 0] * obj[i, 0] + R[0, 2, 1] * obj[i, 1] + t[0, 2]) <= _DEPTH_UNDECIDED * scale:
                    return NOT_DECIDED
            _kernels.check_candidates_kernel(R, t, points, images, fx, fy, cx, cy, orthonormal_tolerance, rms, codes)
            if codes[0] != _kernels.CANDIDATE_OK:
                continue
            slot = kept  # stable insertion by RMS when sorting: after every kept pose with RMS ≤ this one's
            while sort and slot > 0 and rms_out[slot - 1] > rms[0]:
                for i in range(3):
                    for a in range(3):
                        R_out[slot, i, a] = R_out[slot - 1, i, a]
                    t_out[slot, i] = t_out[slot - 1, i]
                rms_out[slot] = rms_out[slot - 1]
                slot -= 1
            for i in range(3):
                for a in range(3):
                    R_out[slot, i, a] = R[0, i, a]
                t_out[slot, i] = t[0, i]
            rms_out[slot] = rms[0]
            kept += 1
        if sort:  # RMS values within rounding of each other: their order is the general path's to decide
            for k in range(1, kept):
                if rms_out[k] - rms_out[k - 1] <= _RMS_UNDECIDED * (1.0 + rms_out[k]):
                    return NOT_DECIDED
        return kept


_build(_source_fingerprint(_kernels, _input_kernels, _p3p_kernels))

#: The kernels :func:`church_kernel` calls, as they were when it was defined (compiled code binds them).
_COMPILED_WITH = (
    _p3p_kernels.p3p_leg_lengths_kernel,
    _kernels.check_candidates_kernel,
    _input_kernels.image_points_code,
)


def kernels_as_compiled() -> bool:
    """Whether the kernels are still those :func:`church_kernel` calls: one replaced by name (a test
    injecting a fault) is called only by the general path, which looks it up at each call."""
    p3p, check, image = _COMPILED_WITH
    return (
        _p3p_kernels.p3p_leg_lengths_kernel is p3p
        and _kernels.check_candidates_kernel is check
        and _input_kernels.image_points_code is image
    )
