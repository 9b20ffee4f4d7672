"""Error metrics of an estimated pose against the truth (Horn 1999, Monte Carlo section), and which pose is scored
(:func:`scored_pose`, the one rule of Monte Carlo and ``run``)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from checkerpose import Pose
from checkerpose.estimate import EstimatorSpec
from checkerpose.rotations import attitude_error

__all__ = [
    "MINIMAL_POINTS",
    "attitude_error_deg",
    "points_behind",
    "pose_to_score",
    "scored_pose",
    "translation_error_mm",
    "translation_error_percent",
]

#: The minimal set: three points, where a P3P solver's solutions all fit the data exactly.
MINIMAL_POINTS = 3


def attitude_error_deg(R_true: ArrayLike, R_estimated: ArrayLike) -> NDArray[np.float64] | float:
    """δθ in degrees: the angle of ``R_true · R_estimatedᵀ``; shapes (..., 3, 3) broadcast."""
    return np.degrees(attitude_error(R_true, R_estimated))


def translation_error_mm(t_true: ArrayLike, t_estimated: ArrayLike) -> NDArray[np.float64] | float:
    """‖t_estimated − t_true‖ in mm; shapes (..., 3) broadcast."""
    error = np.linalg.norm(np.asarray(t_estimated, float) - np.asarray(t_true, float), axis=-1)
    return float(error) if np.ndim(error) == 0 else error


def translation_error_percent(t_true: ArrayLike, t_estimated: ArrayLike) -> NDArray[np.float64] | float:
    """Translation error as a percentage of the true distance ‖t_true‖."""
    return 100.0 * translation_error_mm(t_true, t_estimated) / np.linalg.norm(np.asarray(t_true, float), axis=-1)


def points_behind(object_points: ArrayLike, pose: Pose) -> int:
    """How many target points (N, 2|3), mm, lie on or behind the camera's image plane (camera z ≤ 0) at ``pose``."""
    return int(np.sum(pose.apply(object_points)[..., 2] <= 0))


def scored_pose(
    spec: EstimatorSpec,
    poses: Sequence[Pose],
    object_points: ArrayLike,
    R_true: ArrayLike | None,
    *,
    name: str | None = None,
) -> tuple[Pose | None, str]:
    """The pose of a successful estimate that is scored, or None and why none is (Monte Carlo and ``run`` alike).

    A pose that puts a target point on or behind the camera (z ≤ 0) is not a solution. On three points an
    estimator whose spec says ``several_exact_fits`` returns every exact fit, none preferred: its poses
    behind the camera are dropped and :func:`pose_to_score` takes the one nearest the truth among the rest;
    none left is refused. Any other estimator ranks its poses: its first is scored, and refused when it is
    behind the camera (a later pose is never scored in its place).

    Parameters
    ----------
    spec : EstimatorSpec
        The estimator (:func:`checkerpose.estimate.estimator_spec`).
    poses : sequence of Pose
        Its poses, in its order; at least one.
    object_points : array_like, shape (N, 2) or (N, 3)
        The target points it was given, mm.
    R_true : array_like, shape (3, 3), or None
        The true rotation, when known.
    name : str, optional
        The estimator as the caller named it, for the reason (default ``spec.name``).

    Returns
    -------
    pose : Pose or None
    reason : str
        Why no pose is scored ("" when one is).
    """
    name = spec.name if name is None else name
    if not poses:
        raise ValueError(f"expected at least one pose of {name} to score, found none")
    n_points = len(object_points)
    if spec.several_exact_fits and n_points == MINIMAL_POINTS:
        candidates = [pose for pose in poses if not points_behind(object_points, pose)]
    else:
        candidates = [] if points_behind(object_points, poses[0]) else [poses[0]]
    if not candidates:
        return None, (
            f"{name}'s pose puts {points_behind(object_points, poses[0])} of {n_points} target points behind the "
            "camera (z ≤ 0): not a solution, not scored"
        )
    return pose_to_score(spec, candidates, n_points, R_true), ""


def pose_to_score(spec: EstimatorSpec, poses: Sequence[Pose], n_points: int, R_true: ArrayLike | None) -> Pose:
    """Which of the poses given is scored (:func:`scored_pose` hands it those in front of the camera).

    The estimator's first pose — its own ranking — except for an estimator that returns every exact
    fit of a minimal set (``spec.several_exact_fits``) given three points: there every returned pose
    images the three points exactly, so the data cannot choose and the order carries no preference;
    the pose nearest ``R_true`` in attitude is scored (the first when there is no truth). That is the
    usual convention for evaluating P3P solvers: it measures the accuracy of the right solution and
    leaves choosing it to a fourth point (``church4``) or a prior. It is a best case, to be read as
    one; with more points every estimator's own ranking counts.

    Parameters
    ----------
    spec, poses, R_true
        As in :func:`scored_pose`.
    n_points : int
        Correspondences the estimator was given.

    Returns
    -------
    Pose
    """
    if not poses:
        raise ValueError(f"expected at least one pose of {spec.name} to score, found none")
    if not spec.several_exact_fits or n_points != MINIMAL_POINTS or R_true is None or len(poses) == 1:
        return poses[0]
    errors = [attitude_error(R_true, pose.R) for pose in poses]
    return poses[int(np.argmin(errors))]
