"""Church's tripod method for three correspondences (Appendix B, eqs. 21–27).

1. The leg lengths r1, r2, r3 from the three cosine-law equations (21).
   Newton's method (eq. 22) from one guess finds one root; there may be up to
   four positive solutions. All of them come from the quartic the system
   reduces to (Grunert 1841; Haralick et al. 1994): with r2 = u·r1 and
   r3 = v·r1, eliminating r1 and u leaves a polynomial of degree four in v.
2. The camera-frame points r_i · b̂_i (b̂_i the unit rays), and the pose
   from the two point sets by Horn's (1987) absolute orientation (default)
   or the paper's ``R = M_c M_o⁻¹``.

Finding every root, robustly
----------------------------
Filtering the quartic's roots one by one loses solutions: two or three
distinct solutions can share nearly the same v — then the quartic has a
near-multiple root, its computed roots come out as a complex pair or a few
real roots ~1e-5 off, and u = Nu(v)/Du(v) is ill-conditioned there
(Du(v) → 0). For a far target it is worse: with rays ~0.1 rad apart,
writing eq. (21) with cos θ loses (r/d)² ≈ 100× to cancellation in every
residual and coefficient. So (see ``_p3p_kernels.p3p_leg_lengths_kernel``):

* eq. (21) is used in the cancellation-free form (r_i − r_j)² + 2 r_i r_j s_ij
  = d_ij², s_ij = 1 − cos θ_ij = ‖b̂_i − b̂_j‖²/2 from the chord, and the
  quartic is written in w = v − 1, where far targets put its roots;
* every one of the four roots (Aberth–Ehrlich approximations with a proven
  cover: every root of the quartic lies within a computed distance of one
  of them; real part kept whatever the imaginary part) is a candidate, each
  with every u any of the equations allows — Nu/Du, both roots of (B), both
  roots of (A);
* each candidate (r1, u·r1, v·r1) is polished by the paper's Newton step
  (eq. 22) on the full system and is a solution when it converges to a
  positive point whose residuals vanish to rounding (1e-10 of the largest
  squared side); solutions closer than 1e-7 of the longest side are one.

A spurious candidate cannot pass (its residual is checked); a genuine
solution always has a candidate near it, because its own v is a root of the
quartic — within the root finder's computed cover of one of the four
approximations — and its own u a root of (B). On 10 000 random triangles in each of
two protocols the truth is always found to 1e-6° and every solution of
OpenCV's P3P and AP3P is among ours (tests/test_noise_free.py).

The solver is compiled and runs over many triangles at once in
:func:`leg_lengths_batch`.

Single calls
------------
With the default ``rotation="horn"``, :func:`church` and :func:`church4` first try one compiled call
(:mod:`checkerpose.estimate._church_kernels`): the target's verdicts remembered by value
(``_inputs.remembered_planar_target``), the image-point checks, the rays, every solution of eqs.
(21) by the same leg-length kernel, Horn's least-squares rotation of each in closed form for a
planar target, and the candidate checks of :func:`~checkerpose.estimate._estimate.finish`. Anything
but a success — a refused input, no solution, every candidate dropped, an implausible RMS, a value
within rounding of a threshold — runs the general path below, which raises or fails in its own
words. A success has the general path's poses, in its order, to rounding (Horn's rotation computed
another way: ~1e-15, or ~ε over the relative gap of the top eigenvalues of Horn's N for a thin
triangle, ~1e-10 at the target conditioning limit).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from checkerpose import Camera, Pose
from checkerpose.estimate import _church_kernels, _p3p_kernels
from checkerpose.estimate._distortion import lens_aware
from checkerpose.estimate._estimate import MAX_RMS_PX, Estimate, failure, finish
from checkerpose.estimate._inputs import correspondences, degeneracy_reason, remembered_planar_target, require_pinhole
from checkerpose.estimate._spec import estimator_metadata
from checkerpose.estimate.absolute_orientation import absolute_orientation, matrix_orientation
from checkerpose.rotations import _ORTHONORMAL_TOL

__all__ = ["church", "church4", "leg_lengths", "leg_lengths_batch"]


#: The side pairs of eqs. (21), in their order: (1,2), (2,3), (3,1).
_PAIRS = ((0, 1), (1, 2), (2, 0))
_PAIR_FIRST, _PAIR_SECOND = [i for i, _ in _PAIRS], [j for _, j in _PAIRS]


def _cosine_law_terms(rays: NDArray, points: NDArray) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The coefficients of eqs. (21) for B triangles: 1 − cos θ_ij (B, 3) and d_ij² (B, 3) mm², pairs as :data:`_PAIRS`.

    1 − cos θ_ij = ‖b̂_i − b̂_j‖²/2 from the chord: exact to rounding even for nearly parallel rays.
    """
    first, second = _PAIR_FIRST, _PAIR_SECOND  # the three pairs at once, (B, 3 pairs, 3)
    one_minus_cosines = 0.5 * np.sum((rays[:, first] - rays[:, second]) ** 2, axis=2)
    distances_sq = np.sum((points[:, first] - points[:, second]) ** 2, axis=2)
    return one_minus_cosines, distances_sq


def leg_lengths_batch(rays: ArrayLike, object_points: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Every positive solution (r1, r2, r3) of eqs. (21), for B triangles at once (compiled, parallel).

    Parameters
    ----------
    rays : array_like, shape (B, 3, 3)
        Unit vectors from the centre of projection towards the three image points of each trial.
    object_points : array_like, shape (B, 3, 3) or (3, 3)
        The three target points of each trial (or one triangle for all), mm.

    Returns
    -------
    solutions : ndarray, shape (B, M, 3)
        Leg lengths in mm, M ≥ 1 the most solutions of any trial; rows beyond a trial's count are NaN.
    counts : ndarray of int, shape (B,)
        Solutions of each trial (up to four).
    """
    rays = np.asarray(rays, dtype=np.float64)
    if rays.ndim != 3 or rays.shape[1:] != (3, 3):
        raise ValueError(f"expected rays of shape (B, 3, 3), found shape {rays.shape}")
    points = np.broadcast_to(np.asarray(object_points, dtype=np.float64), rays.shape)
    one_minus_cosines, distances_sq = _cosine_law_terms(rays, points)
    B = len(rays)
    out = np.full((B, _p3p_kernels.P3P_CANDIDATES, 3), np.nan)
    counts = np.zeros(B, dtype=np.intp)
    _p3p_kernels.p3p_leg_lengths_batch_kernel(one_minus_cosines, distances_sq, out, counts)
    return out[:, : max(int(counts.max(initial=0)), 1)], counts


def leg_lengths(rays: NDArray[np.float64], object_points: NDArray[np.float64]) -> list[NDArray[np.float64]]:
    """Every positive solution (r1, r2, r3) of eqs. (21) for one triangle.

    Parameters
    ----------
    rays : ndarray, shape (3, 3)
        Unit vectors from the centre of projection towards the three image points.
    object_points : ndarray, shape (3, 3)
        The three target points, mm.

    Returns
    -------
    solutions : list of ndarray, shape (3,)
        Leg lengths in mm, up to four.
    """
    one_minus_cosines, distances_sq = _cosine_law_terms(
        np.asarray(rays, dtype=np.float64)[None], np.asarray(object_points, dtype=np.float64)[None]
    )
    out = np.full((_p3p_kernels.P3P_CANDIDATES, 3), np.nan)
    count = _p3p_kernels.p3p_leg_lengths_kernel(
        *(float(v) for v in one_minus_cosines[0]), *(float(v) for v in distances_sq[0]), out
    )
    return [out[k].copy() for k in range(count)]


NO_SOLUTION = "the cosine-law equations (21) have no positive real solution"
#: The compiled path's best RMS must pass the plausibility limit by this fraction (px, plus as many px) to
#: succeed there; closer calls go to the general path, whose RMS may differ by rounding.
_RMS_LIMIT_MARGIN = 1e-9


def church_candidates(obj3: NDArray, img3: NDArray, camera: Camera, rotation: str) -> list[tuple[NDArray, NDArray]]:
    """Every (R, t) of eqs. (21)–(27) for three validated points, unchecked (:func:`finish` checks them).

    Parameters
    ----------
    obj3 : ndarray, shape (3, 2), mm, and img3 : ndarray, shape (3, 2), px
    camera : Camera
    rotation : {"horn", "matrix"}

    Returns
    -------
    list of (R (3, 3), t (3,) mm), up to four
    """
    if rotation not in ("horn", "matrix"):
        raise ValueError(f"expected rotation 'horn' or 'matrix', found {rotation!r}")
    require_pinhole(camera, "church_candidates")
    normalised = camera.normalise(img3)
    rays = np.column_stack([normalised, np.ones(3)])
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    object_3d = np.column_stack([obj3, np.zeros(3)])
    orient = absolute_orientation if rotation == "horn" else matrix_orientation
    candidates = []
    for r in leg_lengths(rays, object_3d):
        camera_points = rays * r[:, None]  # the three points in the camera frame
        candidates.append(orient(object_3d, camera_points))
    return candidates


def _is_horn(rotation: object) -> bool:
    """Whether ``rotation`` is the default "horn" (a str: an array's ``==`` would not be a bool)."""
    return isinstance(rotation, str) and rotation == "horn"


def _fast_estimate(
    estimator: Callable[..., Estimate],
    object_points: ArrayLike,
    image_points: ArrayLike,
    camera: object,
    max_rms_px: object,
) -> Estimate | None:
    """The whole estimate in one compiled call (:func:`_church_kernels.church_kernel`), or None.

    None whenever any check of the general path (:func:`_church_estimate`) does not pass, or cannot be
    decided to rounding here: then the general path runs, and raises or fails in its own words. A
    success is the general path's Estimate: the same poses in the same order (to rounding), the same RMS.
    """
    if type(camera) is not Camera or camera.distortion or not _church_kernels.kernels_as_compiled():
        return None  # a subclass may normalise differently; the kernel reads fx, fy, cx, cy only
    target = remembered_planar_target(object_points)
    n = estimator.exact_points
    if target is None or target[1] or len(target[0]) != n:  # refused, near-degenerate, or the wrong count
        return None
    try:
        img = np.asarray(image_points, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if img.shape != (n, 2):
        return None
    flags = img.flags
    if not (flags.c_contiguous and flags.aligned and flags.writeable):  # the one compiled layout
        img = np.array(img, order="C")
    R = np.empty((_p3p_kernels.P3P_CANDIDATES, 3, 3))
    t = np.empty((_p3p_kernels.P3P_CANDIDATES, 3))
    rms = np.empty(_p3p_kernels.P3P_CANDIDATES)
    count = _church_kernels.church_kernel(
        target[0], img, camera.fx, camera.fy, camera.cx, camera.cy, _ORTHONORMAL_TOL, n > 3, R, t, rms
    )
    if count <= 0:
        return None
    rms_all = rms[:count].tolist()
    # implausible_rms_reason's comparison, with a margin for the rounding by which the RMS differs here
    if not (
        isinstance(max_rms_px, (int, float, np.integer, np.floating))
        and rms_all[0] <= max_rms_px * (1 - _RMS_LIMIT_MARGIN) - _RMS_LIMIT_MARGIN
    ):
        return None
    # check_candidates_kernel checked each kept R as Pose would, and t finite: the poses own copies
    poses = tuple([Pose._of_checked(R[k].copy(), t[k].copy()) for k in range(count)])
    return Estimate._success(estimator.__name__, poses, rms_all[0], tuple(rms_all), 0, None)


def _church_estimate(
    estimator: Callable[..., Estimate],
    object_points: ArrayLike,
    image_points: ArrayLike,
    camera: Camera,
    rotation: str,
    max_rms_px: float,
    count_hint: str = "",
) -> Estimate:
    """Church's solutions from the first three points, judged on all ``estimator.exact_points`` (sorted by
    their RMS over more than three); ``count_hint`` continues the message for a wrong count."""
    name = estimator.__name__
    obj, img, camera = correspondences(object_points, image_points, camera, min_points=estimator.min_points)
    if len(obj) != estimator.exact_points:
        raise ValueError(f"expected exactly {estimator.exact_points} points for {name}{count_hint}, found {len(obj)}")
    if reason := degeneracy_reason(obj):
        return failure(name, reason)
    candidates = church_candidates(obj[:3], img[:3], camera, rotation)
    return finish(
        name, candidates, obj, img, camera, sort=len(obj) > 3, max_rms_px=max_rms_px, empty_reason=NO_SOLUTION
    )


@lens_aware()
@estimator_metadata(
    min_points=3, exact_points=3, several_exact_fits=True, method="Church's tripod method, all solutions"
)
def church(
    object_points: ArrayLike,
    image_points: ArrayLike,
    camera: Camera,
    *,
    rotation: Literal["horn", "matrix"] = "horn",
    max_rms_px: float = MAX_RMS_PX,
) -> Estimate:
    """All poses that image three target points exactly (Appendix B).

    Parameters
    ----------
    rotation : {"horn", "matrix"}
        Horn's (1987) quaternion absolute orientation (default), or the
        paper's ``R = M_c M_o⁻¹``.

    Returns
    -------
    Estimate
        Up to four poses. Each fits the three points exactly, so their order
        carries no preference: choose with a fourth point (:func:`church4`)
        or a prior.
    """
    if _is_horn(rotation) and (estimate := _fast_estimate(church, object_points, image_points, camera, max_rms_px)):
        return estimate
    return _church_estimate(
        church, object_points, image_points, camera, rotation, max_rms_px, f" (use church4 for {church4.exact_points})"
    )


@lens_aware()
@estimator_metadata(min_points=4, exact_points=4, method="Church on three points, the fourth chooses")
def church4(
    object_points: ArrayLike,
    image_points: ArrayLike,
    camera: Camera,
    *,
    rotation: Literal["horn", "matrix"] = "horn",
    max_rms_px: float = MAX_RMS_PX,
) -> Estimate:
    """Church's method on the first three points; the fourth picks the solution.

    Parameters
    ----------
    rotation : {"horn", "matrix"}
        As in :func:`church`.

    Returns
    -------
    Estimate
        All of Church's solutions, sorted by reprojection RMS over the four points.
    """
    if _is_horn(rotation) and (estimate := _fast_estimate(church4, object_points, image_points, camera, max_rms_px)):
        return estimate
    return _church_estimate(church4, object_points, image_points, camera, rotation, max_rms_px)
