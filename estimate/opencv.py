"""OpenCV's solvers as baselines, behind checkerpose's estimator signature.

Every wrapper hands OpenCV's output to the same checks as checkerpose's own
estimators: a NaN pose (IPPE on an exactly fronto-parallel plane), points
behind the camera, or a "success" with an absurd reprojection error
(ITERATIVE, OpenCV #25094) become a failed Estimate with its reason.

Then the best pose must be a solution of the data (:func:`not_a_solution_reason`).
OpenCV's EPnP on planar points reports poses up to 160° off, or 10 % off in
distance, as successes with a reprojection RMS of 1–10 px, under the
plausibility limit — on noise-free views, where the right pose fits to 1e-12 px.
The witnesses are least-squares poses: the perspective method's kernel
(``cv2.solvePnPRefineLM`` for 3-D points) run from the baseline's own pose and
from SQPnP's. A pose that fits far worse than the best witness is refused when
the gap cannot be the data's noise (:data:`NOT_NOISE_RATIO`) or is a gross
error far from every good minimum (:data:`GROSS_ANGLE_DEG`). The pose a
baseline returns is always OpenCV's own: the witnesses change only the verdict.
"""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from checkerpose import Camera
from checkerpose.estimate import _kernels
from checkerpose.estimate._distortion import lens_aware
from checkerpose.estimate._estimate import MAX_RMS_PX, Estimate, _rms, failure, finish
from checkerpose.estimate._inputs import correspondences, degeneracy_reason, require_pinhole
from checkerpose.estimate._robust_lens import check_robust_options, distorted_squared_residuals, robust_lens_aware
from checkerpose.estimate._spec import estimator_metadata
from checkerpose.estimate._support import MIN_INLIERS, support_reason
from checkerpose.estimate.ransac import (
    DEFAULT_CONFIDENCE,
    DEFAULT_MAX_ITERATIONS,
    DEFAULT_THRESHOLD_PX,
    few_point_ambiguity_reason,
)
from checkerpose.rotations import attitude_error, matrix_from_rotation_vector

__all__ = [
    "FIT_FLOOR_PX",
    "GROSS_ANGLE_DEG",
    "GROSS_DISTANCE_FRACTION",
    "GROSS_FACTOR",
    "GROSS_MARGIN_PX",
    "NOT_NOISE_RATIO",
    "cv_ap3p",
    "cv_epnp",
    "cv_ippe",
    "cv_iterative",
    "cv_ransac",
    "cv_sqpnp",
    "not_a_solution_reason",
]


def _cv2() -> ModuleType:
    """OpenCV, imported on first use: importing :mod:`checkerpose.estimate` (the kernels' warm-up, run
    while a wheel is built, imports nothing else) needs no OpenCV."""
    import cv2

    return cv2


#: A pose whose reprojection RMS is within this of the least-squares pose's is never refused, px: below
#: what a corner detector resolves (the best reach a few hundredths of a pixel), far above the
#: floating-point floor of an exact fit (~1e-12 px).
FIT_FLOOR_PX = 0.01
#: Refused when its RMS exceeds the least-squares RMS more than this many times. The least-squares
#: residual is the part of the noise no pose can explain; an honest method's misfit grows with the
#: noise. On horn1999 (4 points) EPnP — whose attitude there is the Hartley-normalised DLT's, the
#: paper's linear method — fits at most 24× worse than least squares at any σ; on noise-free views the
#: least-squares pose fits to 1e-12 px, so any misfit over FIT_FLOOR_PX is over 1e9×.
NOT_NOISE_RATIO = 1000.0
#: Gross error on noisy data: refused when the best least-squares pose fits more than GROSS_FACTOR × and
#: GROSS_MARGIN_PX better (RMS) and no least-squares minimum that fits about as well lies within
#: GROSS_ANGLE_DEG and GROSS_DISTANCE_FRACTION × the distance of the pose. Nearer, a noisy baseline's
#: inaccuracy is scored, not refused: on horn1999 EPnP's errors (the paper's linear method's attitude)
#: reach 4–5° and 5 % of the distance at σ = 0.2 px, 9 % at σ = 2 px — half these limits.
GROSS_MARGIN_PX = 0.5
GROSS_FACTOR = 2.0
GROSS_ANGLE_DEG = 10.0
GROSS_DISTANCE_FRACTION = 0.2


def _pose_pairs(rvecs, tvecs) -> list[tuple[NDArray, NDArray]]:
    pairs = []
    for rvec, tvec in zip(rvecs, tvecs):
        rvec = np.asarray(rvec, dtype=np.float64).reshape(3)
        tvec = np.asarray(tvec, dtype=np.float64).reshape(3)
        if np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec)):
            pairs.append((matrix_from_rotation_vector(rvec), tvec))
        else:
            pairs.append((np.full((3, 3), np.nan), tvec))
    return pairs


#: Iterations of each witness's refinement (the perspective method's own limit).
_WITNESS_ITERATIONS = 50


def _refined(
    obj: NDArray, img: NDArray, camera: Camera, R: NDArray, t: NDArray
) -> tuple[float, NDArray, NDArray] | None:
    """Where a least-squares refinement from (R, t) gets, converged or not: (RMS px, R (3, 3), t (3,)), or None.

    Planar points: checkerpose's perspective kernel (Gauss–Newton/LM to machine precision, a few µs);
    3-D points: ``cv2.solvePnPRefineLM``. None when it fails or leaves a point behind the camera.
    """
    if obj.shape[1] == 2:
        R, t = np.array(R, dtype=np.float64), np.array(t, dtype=np.float64)
        status, cost, _ = _kernels.perspective_kernel(
            obj, img, camera.fx, camera.fy, camera.cx, camera.cy, R, t, _WITNESS_ITERATIONS, np.empty((6, 6))
        )
        ok = status in (_kernels.OK, _kernels.NOT_CONVERGED) and np.isfinite(cost)
        return (float(np.sqrt(cost / len(obj))), R, t) if ok else None  # the kernel keeps every point in front
    cv2 = _cv2()
    try:
        rvec, tvec = cv2.solvePnPRefineLM(
            obj, img, camera.K, None, cv2.Rodrigues(np.asarray(R, float))[0], np.asarray(t, float).reshape(3, 1).copy()
        )
    except cv2.error:
        return None
    R, t = cv2.Rodrigues(rvec)[0], tvec.ravel()
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        return None
    rms, depth = _rms(obj, img, camera, R, t)
    return (rms, R, t) if depth > 0 and np.isfinite(rms) else None


def _least_squares_witnesses(
    obj: NDArray, img: NDArray, camera: Camera, R: NDArray, t: NDArray, with_sqpnp: bool
) -> list[tuple[float, NDArray, NDArray, str]]:
    """Poses a least-squares refinement reaches from the pose (R, t) and from SQPnP's solutions.

    Returns
    -------
    list of (reprojection RMS px, R (3, 3), t (3,), where it started)
    """
    if obj.shape[1] == 3 and not np.any(obj[:, 2]):
        obj = np.ascontiguousarray(obj[:, :2])  # a planar target given as 3-D points
    starts = [("the baseline's own pose", np.asarray(R, float), np.asarray(t, float))]
    if with_sqpnp:
        cv2 = _cv2()
        obj3 = np.column_stack([obj, np.zeros(len(obj))]) if obj.shape[1] == 2 else obj
        try:
            _, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj3, img, camera.K, None, flags=cv2.SOLVEPNP_SQPNP)
            starts += [
                ("SQPnP", cv2.Rodrigues(np.asarray(r, float))[0], np.asarray(v, float).ravel())
                for r, v in zip(rvecs, tvecs)
                if np.all(np.isfinite(r)) and np.all(np.isfinite(v))
            ]
        except cv2.error:
            pass  # the baseline's own pose is still a start
    witnesses = []
    for source, R_start, t_start in starts:
        if (reached := _refined(obj, img, camera, R_start, t_start)) is not None:
            witnesses.append((*reached, source))
    return witnesses


def not_a_solution_reason(
    estimate: Estimate, object_points: NDArray, image_points: NDArray, camera: Camera, *, with_sqpnp: bool = True
) -> str:
    """Why a successful estimate's best pose is not a solution of the data, or "" when it may be.

    The witnesses are the poses a least-squares refinement reaches from the estimate's pose and from
    SQPnP's solutions (``with_sqpnp``); r is the pose's reprojection RMS,
    r* the lowest witness RMS. Nothing within :data:`FIT_FLOOR_PX` of r* is refused. Refused:

    - not noise: r > :data:`NOT_NOISE_RATIO` · r* — the data fits (nearly) exactly, the pose does not;
    - a gross error: r > :data:`GROSS_FACTOR` · r* and r − r* > :data:`GROSS_MARGIN_PX` ("much worse"),
      and no witness within :data:`GROSS_ANGLE_DEG` and :data:`GROSS_DISTANCE_FRACTION` of the pose
      rivals the best (fits not much worse
      than r*). A pose near the least-squares pose, or near the other minimum of a planar two-fold
      ambiguity that fits about as well, is an inaccurate answer and is scored; one far from every
      good minimum — at a false local minimum, or on the way to none — is not an answer.

    Parameters
    ----------
    estimate : Estimate
        A successful one (a failed one gives "").
    object_points : (N, 2|3) mm, image_points : (N, 2) px, camera : Camera
        As validated by the estimator.
    with_sqpnp : bool
        Also start from SQPnP's solutions (False where the estimate is SQPnP's own).

    Returns
    -------
    str
    """
    require_pinhole(camera, "not_a_solution_reason")
    if not estimate or estimate.rms is None or estimate.rms <= FIT_FLOOR_PX:
        return ""
    pose, rms = estimate.pose, estimate.rms
    witnesses = [
        (
            witness_rms,
            float(np.degrees(attitude_error(R, pose.R))),
            float(np.linalg.norm(t - pose.t) / np.linalg.norm(t)),
            source,
        )
        for witness_rms, R, t, source in _least_squares_witnesses(
            object_points, image_points, camera, pose.R, pose.t, with_sqpnp
        )
    ]
    if not witnesses:
        return ""
    best_rms, angle, distance, source = min(witnesses)
    if rms - best_rms <= FIT_FLOOR_PX:
        return ""
    witness = (
        f"least squares from {source} reaches RMS {best_rms:.2g} px at a pose {angle:.3g}° and "
        f"{100 * distance:.2g} % of the distance away, against this pose's {rms:.3g} px"
    )
    if rms > NOT_NOISE_RATIO * best_rms:
        return (
            f"not a solution of the data: {witness} — over {NOT_NOISE_RATIO:g}× less, so the misfit is "
            f"the method's, not noise"
        )

    def much_worse(worse: float, better: float) -> bool:
        return worse > GROSS_FACTOR * better and worse - better > GROSS_MARGIN_PX

    # a least-squares minimum near the pose that rivals the best (the best itself, or the other minimum of
    # an ambiguity): the pose is an inaccurate answer, not a wrong one
    rival_nearby = any(
        near <= GROSS_ANGLE_DEG and off <= GROSS_DISTANCE_FRACTION and not much_worse(near_rms, best_rms)
        for near_rms, near, off, _ in witnesses
    )
    if much_worse(rms, best_rms) and not rival_nearby:
        return (
            f"not a solution of the data: {witness} — a gross error ({GROSS_FACTOR:g}× and {GROSS_MARGIN_PX:g} px "
            f"worse, and no minimum that fits about as well within {GROSS_ANGLE_DEG:g}° and "
            f"{100 * GROSS_DISTANCE_FRACTION:g} % of the distance)"
        )
    return ""


def _verified(
    name: str, estimate: Estimate, obj: NDArray, img: NDArray, camera: Camera, with_sqpnp: bool = True
) -> Estimate:
    """The estimate, or a failure when its best pose is not a solution of the data."""
    if reason := not_a_solution_reason(estimate, obj, img, camera, with_sqpnp=with_sqpnp):
        return failure(name, reason, estimate.iterations)
    return estimate


def _solve_pnp(estimator: Callable, flag: str, object_points, image_points, camera, max_rms_px: float) -> Estimate:
    """``cv2.solvePnPGeneric`` with the flag named ``flag`` (``"SOLVEPNP_EPNP"``…), for the wrapper ``estimator``
    (its name, point count and planarity)."""
    cv2 = _cv2()
    name = estimator.__name__
    obj, img, camera = correspondences(
        object_points, image_points, camera, min_points=estimator.min_points, planar=estimator.planar_only
    )
    if reason := degeneracy_reason(obj):
        return failure(name, reason)
    obj3 = np.column_stack([obj, np.zeros(len(obj))]) if obj.shape[1] == 2 else obj
    try:
        count, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj3, img, camera.K, None, flags=getattr(cv2, flag))
    except cv2.error as error:
        return failure(name, f"OpenCV raised: {str(error).strip().splitlines()[-1]}")
    if not count:
        return failure(name, "OpenCV found no solution")
    estimate = finish(
        name,
        _pose_pairs(rvecs, tvecs),
        obj,
        img,
        camera,
        max_rms_px=max_rms_px,
        empty_reason="OpenCV returned no usable pose",
    )
    return _verified(name, estimate, obj, img, camera, with_sqpnp=flag != "SOLVEPNP_SQPNP")


def _spread_triple(points: NDArray) -> list[int]:
    """Indices of three well-spread points: 0, the farthest from it, the farthest from their line."""
    if len(points) == 3:
        return [0, 1, 2]
    second = int(np.argmax(np.linalg.norm(points - points[0], axis=1)))
    direction = (points[second] - points[0]) / np.linalg.norm(points[second] - points[0])
    offsets = points - points[0]
    distances = np.linalg.norm(offsets - np.outer(offsets @ direction, direction), axis=1)
    return [0, second, int(np.argmax(distances))]


def _solve_pnp_estimator(name: str, flag: str, summary: str, **metadata: object) -> Callable[..., Estimate]:
    """The estimator ``name``: :func:`_solve_pnp` with ``flag``, its docstring ``summary`` (then the shared
    parameters) and its :func:`~checkerpose.estimate._spec.estimator_metadata`."""

    def estimator(
        object_points: ArrayLike, image_points: ArrayLike, camera: Camera, *, max_rms_px: float = MAX_RMS_PX
    ) -> Estimate:
        return _solve_pnp(estimator, flag, object_points, image_points, camera, max_rms_px)

    estimator.__name__ = estimator.__qualname__ = name  # pickled by reference, as a module-level function
    estimator.__doc__ = summary
    return lens_aware()(estimator_metadata(**metadata)(estimator))


cv_iterative = _solve_pnp_estimator(
    "cv_iterative",
    "SOLVEPNP_ITERATIVE",
    "``cv2.SOLVEPNP_ITERATIVE`` (homography start, then Levenberg–Marquardt).",
    min_points=4,
    planar_only=False,
    method="cv2.SOLVEPNP_ITERATIVE",
)
cv_ippe = _solve_pnp_estimator(
    "cv_ippe",
    "SOLVEPNP_IPPE",
    "``cv2.SOLVEPNP_IPPE`` (planar); both poses of the two-fold ambiguity in ``.poses``.",
    min_points=4,
    planar_only=True,
    method="cv2.SOLVEPNP_IPPE (both poses)",
)
cv_sqpnp = _solve_pnp_estimator(
    "cv_sqpnp",
    "SOLVEPNP_SQPNP",
    "``cv2.SOLVEPNP_SQPNP``.",
    min_points=3,
    planar_only=False,
    several_exact_fits=True,
    method="cv2.SOLVEPNP_SQPNP",
)
cv_epnp = _solve_pnp_estimator(
    "cv_epnp", "SOLVEPNP_EPNP", "``cv2.SOLVEPNP_EPNP``.", min_points=4, planar_only=False, method="cv2.SOLVEPNP_EPNP"
)


@lens_aware()
@estimator_metadata(min_points=3, planar_only=False, several_exact_fits=True, method="cv2.solveP3P, AP3P")
def cv_ap3p(
    object_points: ArrayLike, image_points: ArrayLike, camera: Camera, *, max_rms_px: float = MAX_RMS_PX
) -> Estimate:
    """``cv2.solveP3P`` with AP3P on three of the points, all solutions.

    With N = 3 the solutions keep OpenCV's order (each fits exactly). With
    N > 3 the three are a well-spread triple — the first point, the one
    farthest from it, and the one farthest from the line through both — and
    the solutions are sorted by reprojection RMS over all N points.
    """
    obj, img, camera = correspondences(
        object_points, image_points, camera, min_points=cv_ap3p.min_points, planar=cv_ap3p.planar_only
    )
    if reason := degeneracy_reason(obj):
        return failure("cv_ap3p", reason)
    triple = _spread_triple(obj)
    cv2 = _cv2()
    try:
        count, rvecs, tvecs = cv2.solveP3P(
            np.ascontiguousarray(obj[triple]),
            np.ascontiguousarray(img[triple]),
            camera.K,
            None,
            flags=cv2.SOLVEPNP_AP3P,
        )
    except cv2.error as error:
        return failure("cv_ap3p", f"OpenCV raised: {str(error).strip().splitlines()[-1]}")
    if not count:
        return failure("cv_ap3p", "OpenCV found no solution")
    estimate = finish(
        "cv_ap3p",
        _pose_pairs(rvecs, tvecs),
        obj,
        img,
        camera,
        sort=len(obj) > 3,
        max_rms_px=max_rms_px,
        empty_reason="OpenCV returned no usable pose",
    )
    return _verified("cv_ap3p", estimate, obj, img, camera)


#: ``cv_ransac``'s default ``flags``: OpenCV's USAC framework with MAGSAC++ (threshold, confidence and
#: iterations default to :func:`~checkerpose.estimate.ransac`'s, for a like comparison).
CV_RANSAC_METHOD = "USAC_MAGSAC"
#: ``cv2.solvePnPRefineLM``'s stopping rule for ``cv_ransac``: (type, most iterations, smallest step); its
#: default (20, FLT_EPSILON) stops ~1e-6 px short of an exact fit.
_REFINE_CRITERIA = (3, 100, 1e-15)  # cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, without importing cv2
#: Most rounds of ``cv_ransac``'s refinement on its inliers and their re-selection at the refined pose.
_REFINE_ROUNDS = 8


@robust_lens_aware(refine=False)
@estimator_metadata(min_points=4, method="cv2.solvePnPRansac, USAC_MAGSAC")
def cv_ransac(
    object_points: ArrayLike,
    image_points: ArrayLike,
    camera: Camera,
    *,
    threshold_px: float = DEFAULT_THRESHOLD_PX,
    confidence: float = DEFAULT_CONFIDENCE,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    seed: int = 0,
    method: str = CV_RANSAC_METHOD,
    max_rms_px: float = MAX_RMS_PX,
) -> Estimate:
    """``cv2.solvePnPRansac`` with OpenCV's USAC framework; the inliers it keeps in ``.inliers``.

    Parameters
    ----------
    threshold_px : float
        ``reprojectionError``: the inlier threshold, px (default
        :data:`~checkerpose.estimate.ransac.DEFAULT_THRESHOLD_PX`, as :func:`~checkerpose.estimate.ransac`).
    confidence : float
        In (0, 1) (default :data:`~checkerpose.estimate.ransac.DEFAULT_CONFIDENCE`).
    max_iterations : int
        ``iterationsCount`` (default :data:`~checkerpose.estimate.ransac.DEFAULT_MAX_ITERATIONS`).
    seed : int
        ``cv2.setRNGSeed`` before the call: the same inputs and seed give the same result.
    method : str
        The ``flags`` constant by name: ``"USAC_MAGSAC"`` (default), ``"USAC_DEFAULT"``,
        ``"USAC_ACCURATE"``…, or a classic RANSAC with a ``"SOLVEPNP_*"`` solver; a name this OpenCV
        lacks is refused.

    Returns
    -------
    Estimate
        OpenCV's pose, refined on its inliers by ``cv2.solvePnPRefineLM`` (USAC's own stops ~1e-3 px
        short of the minimum), the inliers re-selected at the refined pose (r ≤ τ) and the refinement
        repeated until they no longer change; ``inliers`` (N,) bool, the points within τ of the returned
        pose; ``rms`` over the inliers, px. A failure, with the reason, when the inliers are no evidence of
        the pose (:func:`~checkerpose.estimate._support.support_reason`, the rule of every robust
        estimator) or, on N ≤ 6 points, ambiguous (``ransac``'s check re-run on OpenCV's pose,
        :func:`~checkerpose.estimate.ransac.few_point_ambiguity_reason`). With lens distortion the
        points are undistorted exactly by the camera's model first (one it cannot undistort makes the
        estimate a failure naming it), OpenCV runs on the pinhole, and the RMS is in distorted pixels
        (:mod:`checkerpose.estimate._robust_lens`).
    """
    cv2 = _cv2()
    check_robust_options(threshold_px, confidence, max_iterations, seed)
    if not (isinstance(method, str) and method.startswith(("USAC_", "SOLVEPNP_")) and hasattr(cv2, method)):
        raise ValueError(
            f"expected method to name a USAC_* or SOLVEPNP_* constant of this OpenCV ({cv2.__version__}), "
            f"found {method!r}"
        )
    obj, img, camera = correspondences(object_points, image_points, camera, min_points=cv_ransac.min_points)
    if reason := degeneracy_reason(obj):
        return failure("cv_ransac", reason)
    obj3 = np.column_stack([obj, np.zeros(len(obj))])
    cv2.setRNGSeed(int(seed))
    try:
        found, rvec, tvec, kept = cv2.solvePnPRansac(
            obj3,
            img,
            camera.K,
            None,
            iterationsCount=int(max_iterations),
            reprojectionError=float(threshold_px),
            confidence=float(confidence),
            flags=getattr(cv2, method),
        )
    except cv2.error as error:
        return failure("cv_ransac", f"OpenCV raised: {str(error).strip().splitlines()[-1]}")
    if not found or kept is None:
        return failure("cv_ransac", "OpenCV found no pose")
    inliers = np.zeros(len(obj), dtype=bool)
    inliers[np.asarray(kept, dtype=np.intp).ravel()] = True
    th2 = float(threshold_px) ** 2
    for _ in range(_REFINE_ROUNDS):  # OpenCV's LM on the inliers, re-selected at its pose, until stable
        if inliers.sum() < MIN_INLIERS:
            break
        try:  # USAC stops short of the minimum (~1e-3 px on noise-free points)
            rvec, tvec = cv2.solvePnPRefineLM(
                np.ascontiguousarray(obj3[inliers]),
                np.ascontiguousarray(img[inliers]),
                camera.K,
                None,
                rvec,
                tvec,
                criteria=_REFINE_CRITERIA,
            )
        except cv2.error as error:
            return failure("cv_ransac", f"OpenCV raised: {str(error).strip().splitlines()[-1]}")
        ((R, t),) = _pose_pairs([rvec], [tvec])
        now = distorted_squared_residuals(obj, img, camera, R, np.asarray(t)) <= th2
        if np.array_equal(now, inliers):
            break
        inliers = now
    ((R, t),) = _pose_pairs([rvec], [tvec])
    r2 = distorted_squared_residuals(obj, img, camera, R, np.asarray(t))
    if reason := support_reason(obj, img, inliers, threshold_px, r2) or few_point_ambiguity_reason(
        obj, img, camera, R, threshold_px
    ):
        return failure("cv_ransac", f"at OpenCV's pose: {reason}")
    estimate = finish(
        "cv_ransac",
        _pose_pairs([rvec], [tvec]),
        obj[inliers],
        img[inliers],
        camera,
        max_rms_px=max_rms_px,
        empty_reason="OpenCV returned no usable pose",
    )
    if not estimate:
        return estimate
    return Estimate(
        ok=True,
        poses=estimate.poses,
        rms=estimate.rms,
        rms_all=estimate.rms_all,
        method="cv_ransac",
        inliers=inliers,
    )
