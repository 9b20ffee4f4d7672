"""Compiled kernels of :func:`checkerpose.estimate.ransac`: LO-RANSAC with an MSAC score, in one call.

:func:`ransac_kernel` runs the whole robust estimate on a pinhole camera (planar target points in mm,
image points in pixels) and leaves only the checks of the result and the Estimate to Python:

1. **Hypotheses.** Hypothesis zero is the paper's projective method on every point (Appendix A,
   ``_kernels.projective_kernel``: with no outlier it is already near the answer). Then triples of
   correspondences: every triple when there are few (``exhaustive``), otherwise triples drawn
   uniformly without replacement within a triple (numba's generator, seeded: deterministic). Each
   triple gives every solution of Church's cosine-law equations (21) (``_p3p_kernels.p3p_leg_lengths_kernel``,
   in the cancellation-free form) and, for each, the pose by Horn's absolute orientation in closed form
   for a planar target (``_church_kernels.planar_orientation``). A triple of target points near one
   line (twice its area below :data:`MIN_TRIANGLE_SHAPE` of its longest side squared) is drawn but
   not solved: its pose is not determined.
2. **Score** (MSAC, Torr & Zisserman 2000): Σ_i min(r_i², τ²) over all N points, r_i the
   reprojection error in pixels and τ the threshold; a point behind the camera scores τ². The sum stops
   as soon as it exceeds the best score so far (it can no longer win).
3. **Local optimisation** (LO-RANSAC, Chum, Matas & Kittler 2003; Lebeda et al. 2012): a hypothesis
   that beats the best so far (every hypothesis, when ``exhaustive``) is refined by the perspective
   method — Gauss–Newton/Levenberg–Marquardt on the image error, eq. (16), ``_kernels._refine`` — on
   its inliers (r_i ≤ τ; the first round within :data:`LO_WIDEN` τ, or on every point when
   ``exhaustive``), the inliers re-selected at the refined pose, repeated while the score falls and
   the inlier set changes (at most :data:`LO_ROUNDS` rounds). Fewer than four inliers are not
   refined: three are fitted exactly by the hypothesis itself.
4. **Choice**: among the hypotheses with at least :data:`~checkerpose.estimate._support.MIN_INLIERS` (4)
   inliers after local optimisation, the lower score wins (a pose with three inliers fits them exactly,
   so its score — three exact fits and τ² per other point — can undercut a true pose's: it is not
   chosen, but it is a rival, step 4b); scores within rounding of each other (exact fits of different
   triples whose other points all lie outside τ score the same) are decided by the sum of squared
   errors over all N points.
4b. **Ambiguity**: the hypotheses with fewer than MIN_INLIERS inliers still compete for the best score
   overall (MSAC, every hypothesis). If the best of them scores lower than the chosen pose (after its
   final refinement) and any of those tied at that best score has a rotation more than
   :data:`AMBIGUITY_DEG` from the chosen one, the data support materially different poses — e.g. on four
   points with one outlier, the true pose fitting three points exactly and a wrong P3P branch keeping all
   four within τ — and the result is :data:`AMBIGUOUS`, never either pose. Where they agree (the
   three-point fits are the chosen pose's branch), the chosen pose stands.
5. **Adaptive stop**: after each new best with inlier fraction w, the draws needed for
   ``confidence`` p are k = log(1 − p) / log(1 − w³) (capped at ``max_iterations``).
6. **Final refinement**: the best pose refined on its inliers to convergence, inliers re-selected,
   until the set no longer changes (at most :data:`FINAL_ROUNDS` rounds).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from checkerpose.estimate import _kernels, _p3p_kernels
from checkerpose.estimate._church_kernels import planar_orientation
from checkerpose.estimate._support import MIN_INLIERS

__all__ = [
    "AMBIGUITY_DEG",
    "AMBIGUOUS",
    "FINAL_ROUNDS",
    "LO_ROUNDS",
    "LO_WIDEN",
    "NO_HYPOTHESIS",
    "OK",
    "ransac_kernel",
]

OK = 0
#: No hypothesis had :data:`MIN_INLIERS` inliers (every triple degenerate, no P3P solution, every pose behind the
#: camera, or no pose that a fourth point agrees with).
NO_HYPOTHESIS = 1
#: A hypothesis with fewer than MIN_INLIERS inliers scores lower than the chosen pose and lies more than
#: :data:`AMBIGUITY_DEG` from it (module docstring, step 4b).
AMBIGUOUS = 2
#: Two poses whose rotations differ by more than this, degrees, are materially different (step 4b): above the
#: noise of three-point fits of the suite's targets at σ ≤ 1 px (a few degrees at most), below the P3P branches'
#: separation on a tilted target (tens of degrees).
AMBIGUITY_DEG = 10.0
#: Most tied best hypotheses with fewer than MIN_INLIERS inliers kept for step 4b; more makes the result
#: ambiguous (they cannot all be checked).
AMBIGUITY_BUFFER = 64

#: A target triangle with |(b − a) × (c − a)| below this fraction of its longest side squared is near a line:
#: drawn but not solved (an equilateral triangle has 0.87, three neighbours of a grid in an L 0.5).
MIN_TRIANGLE_SHAPE = 1e-2
#: The first local-optimisation round refines on the points within this many τ (Lebeda, Matas & Chum 2012,
#: LO+: a wider threshold first, then τ); with every triple solved (few points), on every point.
LO_WIDEN = 3.0
#: Rounds of refinement and inlier re-selection in one local optimisation.
LO_ROUNDS = 4
#: Levenberg–Marquardt iterations per local-optimisation round (from a hypothesis near the minimum: 3–6 needed).
LO_ITERATIONS = 10
#: Rounds of the final refinement, each to convergence (:data:`FINAL_ITERATIONS`).
FINAL_ROUNDS = 8
FINAL_ITERATIONS = 50
#: Two scores within this fraction of τ² · N of each other are a tie (decided by the untruncated cost).
_SCORE_TIE = 1e-9


@njit(cache=True)
def _residuals(obj, img, fx, fy, cx, cy, R, t, r2):
    """r2[i] = squared reprojection error (px²) of point i at (R, t), inf where it is at depth ≤ 0."""
    for i in range(obj.shape[0]):
        x, y = obj[i, 0], obj[i, 1]
        Z = R[2, 0] * x + R[2, 1] * y + t[2]
        if not Z > 0.0:
            r2[i] = np.inf
            continue
        X = R[0, 0] * x + R[0, 1] * y + t[0]
        Y = R[1, 0] * x + R[1, 1] * y + t[1]
        du = fx * X / Z + cx - img[i, 0]
        dv = fy * Y / Z + cy - img[i, 1]
        r2[i] = du * du + dv * dv


@njit(cache=True)
def _msac(r2, th2):
    """(MSAC score Σ min(r², τ²), inlier count, untruncated Σ r² — inf where a point is behind) of residuals r2."""
    score = 0.0
    full = 0.0
    count = 0
    for i in range(r2.shape[0]):
        r = r2[i]
        full += r
        if r <= th2:
            score += r
            count += 1
        else:
            score += th2
    return score, count, full


@njit(cache=True)
def _bounded_score(obj, img, fx, fy, cx, cy, R, t, th2, bound):
    """The MSAC score of (R, t), or any value > ``bound`` as soon as the partial sum exceeds it."""
    score = 0.0
    for i in range(obj.shape[0]):
        x, y = obj[i, 0], obj[i, 1]
        Z = R[2, 0] * x + R[2, 1] * y + t[2]
        r = th2
        if Z > 0.0:
            X = R[0, 0] * x + R[0, 1] * y + t[0]
            Y = R[1, 0] * x + R[1, 1] * y + t[1]
            du = fx * X / Z + cx - img[i, 0]
            dv = fy * Y / Z + cy - img[i, 1]
            r = min(du * du + dv * dv, th2)
        score += r
        if score > bound:
            return score
    return score


@njit(cache=True)
def _refine_on_inliers(obj, img, fx, fy, cx, cy, R, t, th2, r2, rounds, iterations, first_th2):
    """Steps 3 and 6 of the module docstring from (R, t), in place; r2 (N,) holds its residuals on entry.

    Each round: the inliers (r² ≤ τ²), at least four of them, refined by ``_kernels._refine``; the new
    pose kept when its MSAC score is not higher; stop when the inlier set no longer changes. The first
    round takes the wider set r² ≤ ``first_th2`` (a minimal fit's error grows away from its three points,
    so a true inlier may lie just outside τ until the pose is refined on more points); where that does
    not lower the score, the rounds go on from the set within τ. On return (R, t) is the best pose met
    and r2 its residuals. Returns (score, inlier count, untruncated cost).
    """
    n = obj.shape[0]
    score, count, full = _msac(r2, th2)
    mask = np.empty(n, dtype=np.bool_)
    selected = _select(r2, first_th2, mask) if first_th2 > th2 else 0
    widened = selected >= MIN_INLIERS
    if not widened:
        selected = _select(r2, th2, mask)
    R_try = np.empty((3, 3))
    t_try = np.empty(3)
    r2_try = np.empty(n)
    unused = np.empty((6, 6))
    for _ in range(rounds):
        if selected < 4:
            break
        sub_obj = np.empty((selected, 2))
        sub_img = np.empty((selected, 2))
        m = 0
        for i in range(n):
            if mask[i]:
                sub_obj[m, 0], sub_obj[m, 1] = obj[i, 0], obj[i, 1]
                sub_img[m, 0], sub_img[m, 1] = img[i, 0], img[i, 1]
                m += 1
        _kernels._copy_matrix(R, R_try)
        _kernels._copy_vector(t, t_try)
        status, cost, _ = _kernels._refine(
            sub_obj, sub_img, fx, fy, cx, cy, R_try, t_try, iterations, unused, False, _kernels._refine_work(selected)
        )
        improved = False
        if (status == _kernels.OK or status == _kernels.NOT_CONVERGED) and np.isfinite(cost):
            _residuals(obj, img, fx, fy, cx, cy, R_try, t_try, r2_try)
            new_score, new_count, new_full = _msac(r2_try, th2)
            improved = new_score <= score
        if not improved:
            if widened:  # the wider set did not help: on from the inliers within τ
                widened = False
                selected = _select(r2, th2, mask)
                continue
            break
        changed = widened
        widened = False
        for i in range(n):
            inside = r2_try[i] <= th2
            changed = changed or inside != mask[i]
            mask[i] = inside
            r2[i] = r2_try[i]
        _kernels._copy_matrix(R_try, R)
        _kernels._copy_vector(t_try, t)
        score, count, full = new_score, new_count, new_full
        selected = count
        if not changed:
            break
    return score, count, full


@njit(cache=True)
def _select(r2, limit, mask):
    """mask[i] = r2[i] ≤ limit; returns how many."""
    count = 0
    for i in range(r2.shape[0]):
        mask[i] = r2[i] <= limit
        count += mask[i]
    return count


@njit(cache=True)
def _draws_needed(count, n, confidence, max_iterations):
    """k = log(1 − p) / log(1 − w³), w = count / n: draws after which an all-inlier triple was drawn with
    probability p (capped at ``max_iterations``)."""
    w = count / n
    w3 = w * w * w
    if w3 >= 1.0:
        return 0
    if w3 <= 0.0:
        return max_iterations
    k = np.log1p(-confidence) / np.log1p(-w3)
    return int(min(np.ceil(k), max_iterations))


@njit(cache=True)
def _triple_pose_candidates(obj, rays, i, j, k, R_out, t_out):
    """Every pose of Church's method on the triple (i, j, k) into R_out (P3P_CANDIDATES, 3, 3), t_out;
    returns their count (0 for a triangle near a line)."""
    ax, ay = obj[j, 0] - obj[i, 0], obj[j, 1] - obj[i, 1]
    bx, by = obj[k, 0] - obj[i, 0], obj[k, 1] - obj[i, 1]
    cx, cy = obj[k, 0] - obj[j, 0], obj[k, 1] - obj[j, 1]
    longest = max(ax * ax + ay * ay, bx * bx + by * by, cx * cx + cy * cy)
    if not abs(ax * by - ay * bx) > MIN_TRIANGLE_SHAPE * longest:
        return 0
    index = (i, j, k)
    s = np.empty(3)
    d = np.empty(3)
    for p in range(3):  # eq. (21)'s terms, pairs (1,2), (2,3), (3,1): 1 − cos θ from the chord, d²
        a, b = index[p], index[(p + 1) % 3]
        e0, e1, e2 = rays[a, 0] - rays[b, 0], rays[a, 1] - rays[b, 1], rays[a, 2] - rays[b, 2]
        f0, f1 = obj[a, 0] - obj[b, 0], obj[a, 1] - obj[b, 1]
        s[p] = 0.5 * (e0 * e0 + e1 * e1 + e2 * e2)
        d[p] = f0 * f0 + f1 * f1
    legs = np.empty((_p3p_kernels.P3P_CANDIDATES, 3))
    solutions = _p3p_kernels.p3p_leg_lengths_kernel(s[0], s[1], s[2], d[0], d[1], d[2], legs)
    target = np.empty((3, 2))
    camera_points = np.empty((3, 3))
    for p in range(3):
        target[p, 0], target[p, 1] = obj[index[p], 0], obj[index[p], 1]
    count = 0
    for q in range(solutions):
        for p in range(3):
            for a in range(3):
                camera_points[p, a] = rays[index[p], a] * legs[q, p]
        if planar_orientation(target, camera_points, R_out[count], t_out[count]):
            count += 1
    return count


@njit(cache=True)
def _rotation_angle_deg(A, B):
    """Angle of AᵀB, degrees."""
    trace = 0.0
    for a in range(3):
        for b in range(3):
            trace += A[b, a] * B[b, a]
    return np.degrees(np.arccos(min(1.0, max(-1.0, 0.5 * (trace - 1.0)))))


@njit(cache=True)
def ransac_kernel(
    obj, img, fx, fy, cx, cy, threshold, confidence, max_iterations, seed, exhaustive, R_out, t_out, r2, rival
):
    """LO-RANSAC with an MSAC score on a pinhole camera (module docstring, steps 1–6).

    Parameters
    ----------
    obj : (N, 2) float64 — planar target points, mm, N ≥ 4
    img : (N, 2) float64 — pixels
    fx, fy, cx, cy : float — the camera, px
    threshold : float — τ, px
    confidence : float — p in (0, 1)
    max_iterations : int — most triples drawn
    seed : int — of the draws
    exhaustive : bool — every triple, in order, instead of drawn ones (the count is then C(N, 3))
    R_out : (3, 3), t_out : (3,) mm — written with the pose
    r2 : (N,) — written with its squared residuals, px² (inf behind the camera)
    rival : (3,) — written, when :data:`AMBIGUOUS`, with the largest angle (degrees) between the chosen pose and
        a rival, the rival's inlier count and its MSAC score (px²); else NaN

    Returns
    -------
    status : int
        :data:`OK`, :data:`NO_HYPOTHESIS` or :data:`AMBIGUOUS`.
    draws : int
        Triples tried.
    """
    n = obj.shape[0]
    th2 = threshold * threshold
    tie = _SCORE_TIE * th2 * n
    # the first local-optimisation round's set: every point when every triple is solved (few points), else 3τ
    first_th2 = np.inf if exhaustive else (LO_WIDEN * threshold) ** 2
    rays = np.empty((n, 3))
    xn = np.empty((n, 2))
    for i in range(n):
        x = (img[i, 0] - cx) / fx
        y = (img[i, 1] - cy) / fy
        norm = np.sqrt(x * x + y * y + 1.0)
        rays[i, 0], rays[i, 1], rays[i, 2] = x / norm, y / norm, 1.0 / norm
        xn[i, 0], xn[i, 1] = x, y
    R_cand = np.empty((_p3p_kernels.P3P_CANDIDATES, 3, 3))
    t_cand = np.empty((_p3p_kernels.P3P_CANDIDATES, 3))
    R = np.empty((3, 3))
    t = np.empty(3)
    r2_try = np.empty(n)
    best_score = np.inf
    best_full = np.inf
    have = False
    few_score = np.inf  # step 4b: the best score of the hypotheses with fewer than MIN_INLIERS inliers
    few_inliers = 0
    few_R = np.empty((AMBIGUITY_BUFFER, 3, 3))
    few_count = 0
    few_overflow = False
    rival[0], rival[1], rival[2] = np.nan, np.nan, np.nan
    needed = max_iterations
    np.random.seed(seed)  # noqa: NPY002 — numba's own generator (nopython code has no Generator to build)

    draws = -1  # hypothesis zero: the projective method on every point
    i = 0
    j = 1
    k = 1  # the next exhaustive triple is (0, 1, 2)
    while True:
        if draws < 0:
            count = 1 if _kernels.projective_kernel(obj, xn, R_cand[0], t_cand[0]) == _kernels.OK else 0
        else:
            if exhaustive:
                k += 1
                if k == n:
                    j += 1
                    k = j + 1
                    if k == n:
                        i += 1
                        j = i + 1
                        k = j + 1
                if k >= n:
                    break
            else:
                if draws >= needed:
                    break
                i = np.random.randint(0, n)  # noqa: NPY002
                j = np.random.randint(0, n - 1)  # noqa: NPY002
                if j >= i:
                    j += 1
                k = np.random.randint(0, n - 2)  # noqa: NPY002 — then skip the two drawn
                if k >= min(i, j):
                    k += 1
                if k >= max(i, j):
                    k += 1
            count = _triple_pose_candidates(obj, rays, i, j, k, R_cand, t_cand)
        draws += 1
        for c in range(count):
            R0, t0 = R_cand[c], t_cand[c]
            if not exhaustive and _bounded_score(obj, img, fx, fy, cx, cy, R0, t0, th2, best_score) > best_score:
                continue
            _kernels._copy_matrix(R0, R)
            _kernels._copy_vector(t0, t)
            _residuals(obj, img, fx, fy, cx, cy, R, t, r2_try)
            score, inliers, full = _refine_on_inliers(
                obj, img, fx, fy, cx, cy, R, t, th2, r2_try, LO_ROUNDS, LO_ITERATIONS, first_th2
            )
            if not np.isfinite(score):
                continue
            if inliers < MIN_INLIERS:  # three exact fits are no evidence, but they may show an ambiguity (step 4b)
                if score < few_score - tie:
                    few_score, few_inliers, few_count, few_overflow = score, inliers, 0, False
                if score <= few_score + tie:
                    if few_count < AMBIGUITY_BUFFER:
                        _kernels._copy_matrix(R, few_R[few_count])
                        few_count += 1
                    else:
                        few_overflow = True
                continue
            better = score < best_score - tie or (score <= best_score + tie and full < best_full)
            if not better:
                continue
            have = True
            best_score, best_full = score, full
            _kernels._copy_matrix(R, R_out)
            _kernels._copy_vector(t, t_out)
            if not exhaustive:
                needed = _draws_needed(inliers, n, confidence, max_iterations)
    if not have:
        return NO_HYPOTHESIS, max(draws, 0)
    _residuals(obj, img, fx, fy, cx, cy, R_out, t_out, r2)
    _refine_on_inliers(obj, img, fx, fy, cx, cy, R_out, t_out, th2, r2, FINAL_ROUNDS, FINAL_ITERATIONS, th2)
    final_score = _msac(r2, th2)[0]
    if few_count > 0 and few_score < final_score - tie:
        angle = np.inf if few_overflow else 0.0
        for c in range(few_count):
            angle = max(angle, _rotation_angle_deg(few_R[c], R_out))
        if angle > AMBIGUITY_DEG:
            rival[0], rival[1], rival[2] = angle, few_inliers, few_score
            return AMBIGUOUS, draws
    return OK, draws
