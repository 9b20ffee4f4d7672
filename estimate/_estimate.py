"""The result of an estimator, and the checks every result passes through.

An :class:`Estimate` is falsy when it failed, and then carries its reason
(after scikit-image's ``from_estimate``). Every estimator hands its candidate
poses to :func:`finish`, which drops candidates that put points behind the
camera, are not finite or are not rotations, sorts the rest by reprojection
RMS, and refuses a "success" whose RMS is absurd (OpenCV #25094: ITERATIVE
reporting success with a huge reprojection error).

The checks themselves are :func:`check_candidates` (vectorised over
candidates) and the two reason builders :func:`no_candidate_reason` and
:func:`implausible_rms_reason`; the batch estimators
(:mod:`checkerpose.estimate.batch`) judge every trial with the same three
through :func:`judge_each`, so a trial fails in the batch exactly when, and
with the words with which, the single estimator fails.

:func:`why_not_an_estimate` is the one check of what any estimator — a
user's plugin included — returned, before anything scores it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from checkerpose import Camera, Pose
from checkerpose.estimate import _kernels
from checkerpose.projection import pose_jacobian
from checkerpose.rotations import _ORTHONORMAL_TOL, attitude_error

__all__ = [
    "MAX_ITERATIONS",
    "MAX_RMS_PX",
    "Estimate",
    "check_candidates",
    "failure",
    "finish",
    "implausible_rms_reason",
    "judge_each",
    "kept_candidates",
    "no_candidate_reason",
    "pose_covariance",
    "same_pose",
    "why_not_an_estimate",
]

#: Default plausibility limit on the reprojection RMS of a successful estimate, pixels.
MAX_RMS_PX = 10.0
#: Default iteration limit of the perspective method's Gauss–Newton refinement (on a pinhole camera and, through
#: a lens, on the distorted image error): here so that both the method and the lens wrapper read one constant.
MAX_ITERATIONS = 50


@dataclass(frozen=True)
class Estimate:
    """A pose estimate.

    Attributes
    ----------
    ok : bool
        Whether the estimator succeeded; ``bool(estimate)`` is ``ok``.
    reason : str
        Why it failed ("" on success).
    poses : tuple of Pose
        All candidate poses, best (lowest reprojection RMS) first.
    rms : float or None
        Reprojection RMS of the best pose, pixels (None on failure). RMS is
        ``sqrt(Σ‖û_i − u_i‖² / N)``, the root-mean-square point distance; with a
        distorted camera in the distorted pixels (û through the lens model).
    rms_all : tuple of float
        Reprojection RMS of each candidate, in the order of ``poses``.
    iterations : int
        Iterations taken (0 for closed-form methods).
    method : str
        The estimator's name.
    covariance : ndarray, shape (6, 6), or None
        Covariance of ``(ω, t)`` where the method provides it: ω a small
        rotation vector applied on the left (rad), t in mm.
    inliers : ndarray of bool, shape (N,), or None
        Which of the N given points a robust estimator kept as inliers (True) for
        its best pose; None for a method that uses every point.
    """

    ok: bool
    reason: str = ""
    poses: tuple[Pose, ...] = ()
    rms: float | None = None
    rms_all: tuple[float, ...] = ()
    iterations: int = 0
    method: str = ""
    covariance: NDArray[np.float64] | None = field(default=None, repr=False)
    inliers: NDArray[np.bool_] | None = field(default=None, repr=False)

    def __bool__(self) -> bool:
        return self.ok

    @classmethod
    def _success(
        cls,
        method: str,
        poses: tuple[Pose, ...],
        rms: float,
        rms_all: tuple[float, ...],
        iterations: int,
        covariance: NDArray[np.float64] | None,
    ) -> Estimate:
        """``Estimate(ok=True, reason="", ...)`` without the dataclass's per-field ``__init__`` (the
        single-call fast paths): the same fields, the same frozen instance."""
        estimate = object.__new__(cls)
        estimate.__dict__.update(
            ok=True,
            reason="",
            poses=poses,
            rms=rms,
            rms_all=rms_all,
            iterations=iterations,
            method=method,
            covariance=covariance,
            inliers=None,
        )
        return estimate

    @property
    def pose(self) -> Pose | None:
        """The best pose, or None when the estimate failed."""
        return self.poses[0] if self.ok and self.poses else None


def _why_not_a_pose(pose: object) -> str:
    """Why a successful estimate's pose is unusable ("" when it is a finite proper rotation and translation)."""
    if not isinstance(pose, Pose):
        return f"returned a {type(pose).__name__} as a pose, expected a checkerpose.Pose"
    try:
        R, t = np.asarray(pose.R, dtype=np.float64), np.asarray(pose.t, dtype=np.float64)
    except (TypeError, ValueError):
        return "returned ok=True with a pose whose R or t is not numeric"
    if R.shape != (3, 3) or t.shape != (3,):
        return f"returned ok=True with a pose of R shape {R.shape} and t shape {t.shape}, expected (3, 3) and (3,)"
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        return "returned ok=True with a non-finite pose (NaN or inf)"
    deviation, det = float(np.max(np.abs(R.T @ R - np.eye(3)))), float(np.linalg.det(R))
    if deviation > _ORTHONORMAL_TOL or det <= 0:
        return (
            f"returned ok=True with a rotation that is not proper and orthonormal: "
            f"max|RᵀR − I| = {deviation:.3g} (expected ≤ {_ORTHONORMAL_TOL:g}), "
            f"det R = {det:.6g} (expected > 0)"
        )
    return ""


def why_not_an_estimate(value: object, n_points: int | None = None) -> str:
    """Why an estimator's return value is not a usable :class:`Estimate`, or "" when it is.

    The one check of what an estimator (a built-in or a user's plugin) returned, before its result
    is scored. The text continues the estimator's name, e.g. ``f"{name} {problem}"``.

    Parameters
    ----------
    value : object
        What the estimator returned.
    n_points : int, optional
        How many points it was given (checks the shape of ``inliers``).

    Returns
    -------
    str
        "" for an :class:`Estimate` whose ``ok`` is a bool and ``reason`` a str, and which, when
        ``ok``, has at least one pose, every pose a :class:`~checkerpose.Pose` with finite R and t,
        R orthonormal (``max|RᵀR − I|`` ≤ 1e-6) with det R > 0, ``rms`` None or a finite
        non-negative number (pixels), and ``inliers`` None or booleans of shape (``n_points``,) (when
        ``n_points`` is given), at least one of them True. Otherwise the first problem found, in that order,
        starting with "returned".
    """
    if not isinstance(value, Estimate):
        return f"returned {type(value).__name__}, expected a checkerpose.estimate.Estimate"
    if not isinstance(value.ok, (bool, np.bool_)):
        return f"returned ok={value.ok!r} ({type(value.ok).__name__}), expected True or False"
    if not isinstance(value.reason, str):
        return f"returned reason={value.reason!r:.80} ({type(value.reason).__name__}), expected a string"
    if not value.ok:
        return ""
    poses = value.poses
    if not isinstance(poses, (tuple, list)) or not poses:
        return "returned ok=True without a pose (expected poses=(Pose(R, t), …))"
    for pose in poses:
        if problem := _why_not_a_pose(pose):
            return problem
    rms = value.rms
    number = isinstance(rms, (int, float, np.integer, np.floating)) and not isinstance(rms, (bool, np.bool_))
    if rms is not None and not (number and math.isfinite(rms) and rms >= 0):
        return f"returned rms={rms!r}, expected a finite non-negative number of pixels or None"
    inliers = value.inliers
    if inliers is not None:
        mask = np.asarray(inliers)
        if mask.dtype != np.bool_ or mask.ndim != 1 or (n_points is not None and len(mask) != n_points):
            expected = f"({n_points},)" if n_points is not None else "(N,)"
            return f"returned inliers of shape {mask.shape} ({mask.dtype}), expected {expected} booleans or None"
        if not mask.any():
            return "returned ok=True with no point kept as an inlier (a pose rests on at least one point)"
    return ""


def same_pose(a: tuple[NDArray, NDArray], b: tuple[NDArray, NDArray]) -> bool:
    """Whether two (R, t) are one local minimum: within 1e-7 rad, and 1e-7 of the distance (or 1e-7 mm)."""
    return attitude_error(a[0], b[0]) < 1e-7 and np.linalg.norm(a[1] - b[1]) <= 1e-7 * max(np.linalg.norm(a[1]), 1.0)


def pose_covariance(
    object_points: NDArray, pose: Pose, camera: Camera, variance: float | None
) -> NDArray[np.float64] | None:
    """σ²(JᵀJ)⁻¹ over (ω rad, t mm), J = :func:`~checkerpose.projection.pose_jacobian` (through the lens
    model where the camera has one); None without a variance or where ``cond(JᵀJ) ≥ 1e14``."""
    if variance is None:
        return None
    J = pose_jacobian(object_points, pose, camera)
    information = J.T @ J
    return variance * np.linalg.inv(information) if np.linalg.cond(information) < 1e14 else None


def failure(method: str, reason: str, iterations: int = 0) -> Estimate:
    """A failed Estimate with its reason."""
    return Estimate(ok=False, reason=reason, method=method, iterations=iterations)


def _rms(obj: NDArray, img: NDArray, camera: Camera, R: NDArray, t: NDArray) -> tuple[float, float]:
    """Reprojection RMS (px; inf when behind) and the smallest depth (mm) of one pose (used by opencv.py)."""
    points = np.column_stack([obj, np.zeros(len(obj))]) if obj.shape[1] == 2 else obj
    camera_points = points @ R.T + t
    depth = float(np.min(camera_points[:, 2]))
    if depth <= 0:
        return np.inf, depth
    predicted = camera.project(camera_points)
    return float(np.sqrt(np.mean(np.sum((predicted - img) ** 2, axis=1)))), depth


def check_candidates(
    R: NDArray, t: NDArray, object_points: NDArray, image_points: NDArray, camera: Camera
) -> tuple[NDArray[np.float64], NDArray[np.object_]]:
    """The checks every candidate pose passes: finite, a rotation, in front of the camera; and its RMS.

    Parameters
    ----------
    R : ndarray, shape (K, 3, 3)
        Candidate rotations.
    t : ndarray, shape (K, 3)
        Candidate translations, mm.
    object_points : ndarray, shape (N, 2) or (N, 3)
        Target points, mm.
    image_points : ndarray, shape (N, 2) or (K, N, 2)
        Pixels: the same for every candidate, or one set per candidate.
    camera : Camera
        With lens distortion the RMS is in the distorted pixels (``Camera.project``).

    Returns
    -------
    rms : ndarray, shape (K,)
        Reprojection RMS, pixels; inf for a dropped candidate.
    problems : ndarray of str, shape (K,)
        Why each candidate is dropped — "non-finite", "not a rotation"
        (``max|RᵀR − I|`` or ``|det R − 1|`` above the tolerance of
        :class:`~checkerpose.Pose`), "behind the camera" (some point at depth
        ≤ 0) — or "" when it is kept. Checked in that order.
    """
    R = np.ascontiguousarray(R, dtype=np.float64).reshape(-1, 3, 3)
    t = np.ascontiguousarray(t, dtype=np.float64).reshape(-1, 3)
    count = len(R)
    object_points = np.asarray(object_points, dtype=np.float64)
    if object_points.shape[1] == 2:  # z = 0 appended
        points = np.zeros((len(object_points), 3))
        points[:, :2] = object_points
    else:
        points = np.ascontiguousarray(object_points)
    image_points = np.asarray(image_points, dtype=np.float64)
    if image_points.ndim == 2:  # one set for all: a view for one candidate, else broadcast (copied below)
        image_points = image_points[None] if count == 1 else np.broadcast_to(image_points, (count, *image_points.shape))
    rms = np.empty(count)
    codes = np.empty(count, dtype=np.int64)
    _kernels.check_candidates_kernel(
        R,
        t,
        points,
        np.ascontiguousarray(image_points),
        camera.fx,
        camera.fy,
        camera.cx,
        camera.cy,
        _ORTHONORMAL_TOL,
        rms,
        codes,
    )
    if camera.is_distorted:  # the kernel's RMS is the pinhole's: the kept candidates' in distorted pixels
        _distorted_rms(R, t, points, image_points, camera, codes == _kernels.CANDIDATE_OK, rms)
    return rms, _CANDIDATE_PROBLEMS[codes]


def _distorted_rms(
    R: NDArray, t: NDArray, points: NDArray, image_points: NDArray, camera: Camera, kept: NDArray, rms: NDArray
) -> None:
    """``rms[kept]`` = the reprojection RMS (px) through the camera's lens model (``Camera.project``) of the
    candidates ``kept`` (every point in front of the camera), R (K, 3, 3), t (K, 3), points (N, 3), image
    points (K, N, 2)."""
    if not kept.any():
        return
    camera_points = np.einsum("kij,nj->kni", R[kept], points) + t[kept][:, None, :]
    difference = camera.project(camera_points) - image_points[kept]
    rms[kept] = np.sqrt(np.mean(np.sum(difference * difference, axis=2), axis=1))


#: :func:`check_candidates`' words for the kernel's codes (CANDIDATE_OK, _NON_FINITE, _NOT_A_ROTATION, _BEHIND).
_CANDIDATE_PROBLEMS = np.array(["", "non-finite", "not a rotation", "behind the camera"], dtype=object)


def no_candidate_reason(problems: Iterable[str], empty_reason: str = "no candidate pose") -> str:
    """Why no candidate survived :func:`check_candidates`, e.g. "no candidate pose (behind the camera)"."""
    found = sorted({problem for problem in problems if problem})
    return f"{empty_reason} ({', '.join(found)})" if found else empty_reason


def implausible_rms_reason(rms: float, max_rms_px: float) -> str:
    """Why a best RMS is refused as implausible, or "" when ``rms ≤ max_rms_px``."""
    if rms <= max_rms_px:
        return ""
    return f"reprojection RMS {rms:.4g} px exceeds the plausibility limit {max_rms_px:g} px"


def judge_each(
    R: NDArray, t: NDArray, object_points: NDArray, image_points: NDArray, camera: Camera, max_rms_px: float
) -> tuple[NDArray[np.float64], NDArray[np.object_]]:
    """:func:`finish`'s verdict on K one-candidate problems at once (the batch estimators' check).

    Parameters
    ----------
    R : (K, 3, 3), t : (K, 3) mm
        One candidate per problem.
    object_points : (N, 2|3) mm
    image_points : (K, N, 2) pixels
    camera : Camera
    max_rms_px : float

    Returns
    -------
    rms : ndarray, shape (K,)
        Pixels; inf where the candidate was dropped.
    reasons : ndarray of str, shape (K,)
        "" where ``finish`` would succeed, else exactly its failure reason.
    """
    rms, problems = check_candidates(R, t, object_points, image_points, camera)
    reasons = np.full(len(rms), "", dtype=object)
    for problem in _CANDIDATE_PROBLEMS[1:]:  # vectorised: a Python call only per failed problem
        reasons[problems == problem] = no_candidate_reason([problem])
    for k in np.flatnonzero((problems == "") & (rms > max_rms_px)):
        reasons[k] = implausible_rms_reason(float(rms[k]), max_rms_px)
    return rms, reasons


def finish(
    method: str,
    candidates: Iterable[tuple[NDArray, NDArray]],
    object_points: NDArray,
    image_points: NDArray,
    camera: Camera,
    *,
    iterations: int = 0,
    max_rms_px: float = MAX_RMS_PX,
    covariance: NDArray | None = None,
    sort: bool = True,
    empty_reason: str = "no candidate pose",
) -> Estimate:
    """Check candidate (R, t) pairs and build the Estimate.

    Parameters
    ----------
    method : str
    candidates : iterable of (R (3, 3), t (3,))
    object_points : (N, 2|3), image_points : (N, 2), camera : Camera
    iterations : int
    max_rms_px : float
        A best candidate above this RMS is a failure, not a success.
    covariance : (6, 6) or None
        Belongs to the first candidate; dropped if sorting moves it.
    sort : bool
        Sort candidates by RMS (stable).
    """
    kept, reason = kept_candidates(
        candidates, object_points, image_points, camera, max_rms_px=max_rms_px, sort=sort, empty_reason=empty_reason
    )
    if reason:
        return failure(method, reason, iterations)
    if covariance is not None and kept[0][3] != 0:
        covariance = None
    # check_candidates checked each kept R as Pose would: not again
    return Estimate(
        ok=True,
        poses=tuple(Pose._of_checked_rotation(R, t) for _, R, t, _ in kept),
        rms=kept[0][0],
        rms_all=tuple(rms for rms, _, _, _ in kept),
        iterations=iterations,
        method=method,
        covariance=covariance,
    )


def kept_candidates(
    candidates: Iterable[tuple[NDArray, NDArray]],
    object_points: NDArray,
    image_points: NDArray,
    camera: Camera,
    *,
    max_rms_px: float = MAX_RMS_PX,
    sort: bool = True,
    empty_reason: str = "no candidate pose",
) -> tuple[list[tuple[float, NDArray[np.float64], NDArray[np.float64], int]], str]:
    """:func:`finish`'s judgement without the Estimate: the candidates it keeps, or its failure reason.

    Parameters
    ----------
    As :func:`finish`.

    Returns
    -------
    kept : list of (rms px, R (3, 3), t (3,) mm, index among the candidates)
        The candidates that pass :func:`check_candidates`, sorted by RMS when ``sort`` (stable).
    reason : str
        "" when ``kept`` is a success; else why :func:`finish` fails (then ``kept`` is to be ignored).
    """
    pairs = [(np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64).reshape(-1)) for R, t in candidates]
    if not pairs:
        return [], empty_reason
    rms_all, problems = check_candidates(
        np.array([R for R, _ in pairs]), np.array([t for _, t in pairs]), object_points, image_points, camera
    )
    kept = [(float(rms_all[i]), *pairs[i], int(i)) for i in np.flatnonzero(problems == "")]
    if not kept:
        return [], no_candidate_reason(problems, empty_reason)
    if sort:
        kept.sort(key=lambda item: item[0])
    return kept, implausible_rms_reason(kept[0][0], max_rms_px)
