"""When a robust estimator's inliers are evidence of a pose: one rule for every robust estimator.

A pose fits any three points exactly, and with many points a wrong pose keeps a few more within τ by
chance; inlier RMS cannot tell (every inlier lies within τ whatever the pose). So ``ransac``,
``cv_ransac``, ``poselib_ransac`` and ``pycolmap`` all judge the set of points kept at their returned
pose (r_i ≤ τ) by :func:`support_reason`, in this order:

1. **Count**: at least :data:`MIN_INLIERS` — the minimal set and one point that confirms it.
2. **Significance** (a-contrario, Moisan & Stival 2004; Moisan, Moulon & Monasse 2012, "Automatic
   homographic registration of a pair of images, with a contrario elimination of outliers"). The
   background model: the N image points fall independently and uniformly over the image (W × H px),
   whatever the target, so a given pose predicts a point within τ of where it lies with probability
   p = min(1, πτ² / (W·H)). A pose is built from 3 of the N points (C(N, 3) triples, at most
   :data:`P3P_SOLUTIONS` poses each), and the other N − 3 each agree by chance with probability p; the
   chance that k − 3 or more of them agree is at most C(N − 3, k − 3) p^(k − 3). The number of false
   alarms of a set of k inliers is therefore

       NFA(k) = P3P_SOLUTIONS · C(N, 3) · C(N − 3, k − 3) · p^(k − 3),

   the expected number of poses that random points would give with as much support. The inliers are
   evidence when NFA(k) < :data:`NFA_EPSILON` (= 1: fewer than one such pose expected by chance).
   E.g. horn1999's 1280 × 1024 image, τ = 2 px (p = 9.6e-6): N = 48, k = 4 gives NFA = 30 (refused:
   uniformly random points give that), k = 5 gives 6.3e-3; N = 4, k = 4 (the square, all inliers)
   gives 1.5e-4.
3. **Conditioning**: the inliers' target points must not lie near one line (or all but one near a
   line): the conditioning of :func:`~checkerpose.estimate._inputs.degeneracy_reason` (σ2/σ1 ≥
   ``MIN_CONDITIONING``, with any one point left out too) applied to the kept points, not only to the whole
   target — one row of correct corners and a chance inlier do not determine a pose.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from checkerpose.estimate._inputs import MIN_CONDITIONING, target_conditioning

__all__ = [
    "MIN_INLIERS",
    "NFA_EPSILON",
    "P3P_SOLUTIONS",
    "log10_false_alarms",
    "planar_inlier_conditioning",
    "support_reason",
]

#: Fewest inliers of a success: the minimal set and at least one point that confirms it.
MIN_INLIERS = 4
#: Most poses one minimal set (three points) gives: the solutions of the P3P problem.
P3P_SOLUTIONS = 4
#: A set of inliers is evidence when its number of false alarms is below this (module docstring, step 2).
NFA_EPSILON = 1.0


def _log10_binomial(n: int, k: int) -> float:
    return (math.lgamma(n + 1) - math.lgamma(k + 1) - math.lgamma(n - k + 1)) / math.log(10.0)


def log10_false_alarms(n_points: int, n_inliers: int, threshold_px: float, image_area_px2: float) -> float:
    """log₁₀ NFA(k) of the module docstring: k = ``n_inliers`` of N = ``n_points`` within τ = ``threshold_px``
    (px) of a pose, on an image of ``image_area_px2`` (W·H, px²)."""
    p = min(1.0, math.pi * float(threshold_px) ** 2 / float(image_area_px2))
    extra = n_inliers - 3
    return (
        math.log10(P3P_SOLUTIONS)
        + _log10_binomial(n_points, 3)
        + _log10_binomial(n_points - 3, extra)
        + extra * math.log10(p)
    )


@njit(cache=True)
def _scatter_conditioning(a, b, c):
    """σ₂/σ₁ of a point set from its 2 × 2 scatter [[a, b], [b, c]] (as ``_inputs._conditioning_of_scatter``)."""
    mean = 0.5 * (a + c)
    radius = np.hypot(0.5 * (a - c), b)
    largest = mean + radius
    second = max(mean - radius, 0.0)
    return np.sqrt(second / largest) if largest > 0.0 else 0.0


@njit(cache=True)
def planar_inlier_conditioning(obj, mask):
    """:func:`~checkerpose.estimate._inputs.target_conditioning` of the planar points ``obj[mask]`` (obj (N, 2)
    mm, mask (N,) bool, at least 4 set), compiled: (the smallest σ₂/σ₁ of the set and of the set without any one
    point, the index into ``obj`` of the point whose removal gives it or −1 for the whole set)."""
    n = 0
    mx = 0.0
    my = 0.0
    for i in range(obj.shape[0]):
        if mask[i]:
            n += 1
            mx += obj[i, 0]
            my += obj[i, 1]
    mx /= n
    my /= n
    a = 0.0
    b = 0.0
    c = 0.0
    for i in range(obj.shape[0]):
        if mask[i]:
            dx, dy = obj[i, 0] - mx, obj[i, 1] - my
            a += dx * dx
            b += dx * dy
            c += dy * dy
    best = _scatter_conditioning(a, b, c)
    left_out = -1
    if n < 4:
        return best, left_out
    w = n / (n - 1.0)
    for i in range(obj.shape[0]):
        if mask[i]:
            dx, dy = obj[i, 0] - mx, obj[i, 1] - my
            ratio = _scatter_conditioning(a - w * dx * dx, b - w * dx * dy, c - w * dy * dy)
            if ratio < best:
                best, left_out = ratio, i
    return best, left_out


def support_reason(object_points: ArrayLike, inliers: ArrayLike, threshold_px: float, camera) -> str:
    """Why the ``inliers`` (N,) bool of a robust pose are no evidence of it (module docstring), or "" when they are.

    Parameters
    ----------
    object_points : array_like, shape (N, 2) or (N, 3)
        Target points, mm (validated).
    inliers : array_like of bool, shape (N,)
        The points within ``threshold_px`` of the pose.
    threshold_px : float
        τ, px.
    camera : Camera
        Its ``width × height`` is the image of the background model.
    """
    inliers = np.asarray(inliers, dtype=bool).reshape(-1)
    n, k = len(inliers), int(inliers.sum())
    if k < MIN_INLIERS:
        return (
            f"only {k} points agree with the best pose within {threshold_px:g} px (expected at least {MIN_INLIERS}: "
            "a pose fits any three points exactly, so three are no evidence)"
        )
    log_nfa = log10_false_alarms(n, k, threshold_px, camera.width * camera.height)
    if not log_nfa < math.log10(NFA_EPSILON):
        return (
            f"{k} of {n} points agree with the best pose within {threshold_px:g} px, which uniformly random image "
            f"points do by chance: number of false alarms NFA = 10^{log_nfa:.2f} (expected < {NFA_EPSILON:g})"
        )
    points = np.asarray(object_points, dtype=np.float64)
    if points.shape[1] == 2 or not points[:, 2].any():
        conditioning, index = planar_inlier_conditioning(np.ascontiguousarray(points[:, :2]), inliers)
        left_out = None if index < 0 else int(index)
    else:
        conditioning, left_out = target_conditioning(points[inliers])
        left_out = None if left_out is None else int(np.flatnonzero(inliers)[left_out])
    if conditioning >= MIN_CONDITIONING:
        return ""
    which = (
        "lie near one line"
        if left_out is None
        else f"lie near one line but for point {left_out} (the pose rests on that one point)"
    )
    return (
        f"the {k} points that agree with the best pose within {threshold_px:g} px {which}: conditioning σ2/σ1 = "
        f"{conditioning:.3g} of their target points (expected ≥ {MIN_CONDITIONING:g}); they do not determine a pose"
    )
