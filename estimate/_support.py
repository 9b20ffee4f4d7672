"""When a robust estimator's inliers are evidence of a pose: one rule for every robust estimator.

A pose fits any three points exactly, and with many points a wrong pose keeps a few more within τ by
chance; inlier RMS cannot tell (every inlier lies within τ whatever the pose). So ``ransac``,
``cv_ransac``, ``poselib_ransac`` and ``pycolmap`` all judge the set of points kept at their returned
pose (r_i ≤ τ) by :func:`support_reason`, in this order:

1. **Count**: at least :data:`MIN_INLIERS` — the minimal set and one point that confirms it.
2. **Significance** (a-contrario, Moisan & Stival 2004; Moisan, Moulon & Monasse 2012, "Automatic
   homographic registration of a pair of images, with a contrario elimination of outliers"). The
   background model: a point not explained by the pose falls at random over *the points' own region*,
   not the whole image — mislabelled corners lie near the target, within tens of pixels of where the
   pose puts them, and with the whole image as background 43 of 48 corners moved 5–50 px gave wrong
   poses as successes. The region's area A px² is the smaller of

   * the convex hull of the N image points given (inliers and outliers alike), and
   * the disk π R² the points not kept spread over around their predicted positions, R² = 2 · the median
     of their squared reprojection errors (a point uniform in a disk of radius R lies at median distance
     R/√2 from its centre), when at least :data:`MIN_SPREAD_POINTS` points are not kept;

   and the agreement ε is the largest residual of the k inliers at the pose (at most τ, at least
   :data:`MIN_AGREEMENT_FRACTION` τ), so a given pose predicts a point within ε of where it lies with
   probability p = min(1, πε² / A). A pose is built from 3 of the N points (C(N, 3) triples, at most
   :data:`P3P_SOLUTIONS` poses each), and the other N − 3 each agree by chance with probability p; the
   chance that k − 3 or more of them agree is at most C(N − 3, k − 3) p^(k − 3); ε is chosen from the
   data, one of N − 3 possible counts (Moisan, Moulon & Monasse's ORSA), a factor N − 3. The number of
   false alarms of a set of k inliers is therefore

       NFA(k) = (N − 3) · P3P_SOLUTIONS · C(N, 3) · C(N − 3, k − 3) · p^(k − 3),

   the expected number of poses that random points would give with as much support. The inliers are
   evidence when NFA(k) < :data:`NFA_EPSILON` (1e-2: fewer than one such pose expected by chance in a
   hundred problems). E.g. grid48 (horn1999's camera, the 168 × 120 mm board of 48 corners at 60° tilt,
   1600 mm), τ = 2 px, 43 of the 48 moved 5–50 px: the hull is ~3e4 px², the outliers' disk ~3e3–1e4 px²;
   k = 6 chance agreements within ε = 1 px over 5000 px² give NFA = 10^1.04 (no significant consensus;
   over the whole 1280 × 1024 image they gave 10^-6.2, a success), while 38 of 48 within 1 px give
   10^-96. N = 4, k = 4 (horn1999's square, all inliers within ε = 0.5 px, hull ~2.4e4 px²) gives
   16 π 0.25 / 2.4e4 ≈ 5e-4.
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
    "MIN_AGREEMENT_FRACTION",
    "MIN_INLIERS",
    "MIN_SPREAD_POINTS",
    "NFA_EPSILON",
    "P3P_SOLUTIONS",
    "background_area",
    "image_region_area",
    "log10_false_alarms",
    "planar_inlier_conditioning",
    "support_reason",
]

#: Fewest inliers of a success: the minimal set and at least one point that confirms it.
MIN_INLIERS = 4
#: Most poses one minimal set (three points) gives: the solutions of the P3P problem.
P3P_SOLUTIONS = 4
#: A set of inliers is evidence when its number of false alarms is below this (module docstring, step 2): the
#: a-contrario literature's 1 allows about one chance consensus per problem, too many for a suite that runs
#: hundreds of trials; 1e-2 allows one in a hundred problems (four clean points of horn1999's square, σ = 0.2 px,
#: τ = 2 px, give NFA ≈ 1e-3).
NFA_EPSILON = 1e-2
#: The agreement ε of the significance test is the largest inlier residual but at least this fraction of τ (an
#: exact fit's residuals are rounding, not evidence of a finer agreement).
MIN_AGREEMENT_FRACTION = 0.01
#: Fewest points not kept whose residuals estimate the outliers' spread (module docstring, step 2): a median of
#: fewer is no estimate; below it the region is the convex hull alone.
MIN_SPREAD_POINTS = 3


def _log10_binomial(n: int, k: int) -> float:
    return (math.lgamma(n + 1) - math.lgamma(k + 1) - math.lgamma(n - k + 1)) / math.log(10.0)


def log10_false_alarms(n_points: int, n_inliers: int, agreement_px: float, region_area_px2: float) -> float:
    """log₁₀ NFA(k) of the module docstring: k = ``n_inliers`` of N = ``n_points`` agreeing with a pose to within
    ε = ``agreement_px`` (px: the largest inlier residual, at most τ), the background uniform over a region of
    ``region_area_px2`` px²: p = π ε² / area capped at 1 (an empty region gives 1),
    and a factor N − 3 for ε chosen from the data (one of the N − 3 counts k could have)."""
    area = float(region_area_px2)
    p = min(1.0, math.pi * float(agreement_px) ** 2 / area) if area > 0.0 else 1.0
    extra = n_inliers - 3
    return (
        math.log10(max(n_points - 3, 1))
        + math.log10(P3P_SOLUTIONS)
        + _log10_binomial(n_points, 3)
        + _log10_binomial(n_points - 3, extra)
        + extra * math.log10(p)
    )


@njit(cache=True)
def _cross(o, a, b):
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


@njit(cache=True)
def image_region_area(image_points):
    """Area, px², of the convex hull of the image points (N, 2) px (Andrew's monotone chain, then the shoelace
    formula): the background region of the significance test (module docstring, step 2); 0 for fewer than
    three points or points on one line."""
    n = image_points.shape[0]
    if n < 3:
        return 0.0
    order = np.argsort(image_points[:, 0], kind="mergesort")
    points = np.empty((n, 2))
    for m in range(n):  # by x, then ties by y (below)
        points[m] = image_points[order[m]]
    for m in range(1, n):
        a = m
        while a > 0 and points[a - 1, 0] == points[a, 0] and points[a - 1, 1] > points[a, 1]:
            points[a - 1, 1], points[a, 1] = points[a, 1], points[a - 1, 1]
            a -= 1
    hull = np.empty((2 * n, 2))
    h = 0
    for m in range(n):  # lower hull
        while h >= 2 and _cross(hull[h - 2], hull[h - 1], points[m]) <= 0.0:
            h -= 1
        hull[h] = points[m]
        h += 1
    lower = h + 1
    for m in range(n - 2, -1, -1):  # upper hull
        while h >= lower and _cross(hull[h - 2], hull[h - 1], points[m]) <= 0.0:
            h -= 1
        hull[h] = points[m]
        h += 1
    area = 0.0
    for m in range(h - 1):  # the last vertex repeats the first
        area += hull[m, 0] * hull[m + 1, 1] - hull[m + 1, 0] * hull[m, 1]
    return 0.5 * abs(area)


def background_area(image_points: ArrayLike, inliers: ArrayLike, squared_residuals: ArrayLike | None) -> float:
    """The area A, px², of the background region (module docstring, step 2): the smaller of the image points'
    convex hull and the disk 2π · median(r²) of the points not kept (when at least :data:`MIN_SPREAD_POINTS`).

    Parameters
    ----------
    image_points : array_like, shape (N, 2)
        px.
    inliers : array_like of bool, shape (N,)
    squared_residuals : array_like, shape (N,), or None
        r², px², at the pose (inf behind the camera); None: the hull alone.
    """
    img = np.ascontiguousarray(image_points, dtype=np.float64)
    mask = np.ascontiguousarray(inliers, dtype=np.bool_)
    if squared_residuals is None:
        return image_region_area(img)
    return _region_and_largest(img, mask, np.ascontiguousarray(squared_residuals, dtype=np.float64))[0]


@njit(cache=True)
def _region_and_largest(img, mask, r2):
    """(:func:`background_area` with residuals, the largest r² of the points in ``mask``), compiled."""
    area = image_region_area(img)
    n_out = 0
    largest = 0.0
    for i in range(r2.shape[0]):
        if mask[i]:
            largest = max(largest, r2[i])
        else:
            n_out += 1
    if n_out >= MIN_SPREAD_POINTS:
        outside = np.empty(n_out)
        m = 0
        for i in range(r2.shape[0]):
            if not mask[i]:
                outside[m] = r2[i]
                m += 1
        spread = 2.0 * np.pi * np.median(outside)
        if spread < area:  # NaN-safe: a NaN median keeps the hull
            area = spread
    return area, largest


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


def support_reason(
    object_points: ArrayLike,
    image_points: ArrayLike,
    inliers: ArrayLike,
    threshold_px: float,
    squared_residuals: ArrayLike | None = None,
) -> str:
    """Why the ``inliers`` (N,) bool of a robust pose are no evidence of it (module docstring), or "" when they are.

    Parameters
    ----------
    object_points : array_like, shape (N, 2) or (N, 3)
        Target points, mm (validated).
    image_points : array_like, shape (N, 2)
        The image points the estimator was given, px (validated; in the pixels τ is measured in).
    inliers : array_like of bool, shape (N,)
        The points within ``threshold_px`` of the pose.
    threshold_px : float
        τ, px.
    squared_residuals : array_like, shape (N,), optional
        r² of every point at the pose, px²: the spread of the points not kept bounds the background region
        (:func:`background_area`). Without it the region is the convex hull alone.
    """
    inliers = np.asarray(inliers, dtype=bool).reshape(-1)
    n, k = len(inliers), int(inliers.sum())
    if k < MIN_INLIERS:
        return (
            f"only {k} points agree with the best pose within {threshold_px:g} px (expected at least {MIN_INLIERS}: "
            "a pose fits any three points exactly, so three are no evidence)"
        )
    agreement = float(threshold_px)
    img = np.ascontiguousarray(image_points, dtype=np.float64)
    if squared_residuals is None:
        area = image_region_area(img)
    else:
        r2 = np.ascontiguousarray(squared_residuals, dtype=np.float64)
        area, largest = _region_and_largest(img, np.ascontiguousarray(inliers), r2)
        agreement = (
            max(math.sqrt(largest), MIN_AGREEMENT_FRACTION * agreement) if largest <= agreement**2 else agreement
        )
    log_nfa = log10_false_alarms(n, k, agreement, area)
    if not log_nfa < math.log10(NFA_EPSILON):
        return (
            f"no significant consensus: {k} of {n} points agree with the best pose within {threshold_px:g} px, "
            f"which points spread at random over the points' own region ({area:.0f} px²) do by chance (within "
            f"{agreement:.3g} px, the largest inlier residual): number of false alarms NFA = 10^{log_nfa:.2f} "
            f"(expected < {NFA_EPSILON:g})"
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
