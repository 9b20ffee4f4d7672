"""The result of an estimator, and the checks every result passes through.

An :class:`Estimate` is falsy when it failed, and then carries its reason
(after scikit-image's ``from_estimate``). Every estimator hands its candidate
poses to :func:`finish`, which drops candidates that put points behind the
camera or are not finite, sorts the rest by reprojection RMS, and refuses a
"success" whose RMS is absurd (OpenCV #25094: ITERATIVE reporting success
with a huge reprojection error).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from checkerpose import Camera, Pose

__all__ = ["Estimate", "finish", "failure", "MAX_RMS_PX"]

#: Default plausibility limit on the reprojection RMS of a successful estimate, pixels.
MAX_RMS_PX = 10.0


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
        ``sqrt(Σ‖û_i − u_i‖² / N)``, the root-mean-square point distance.
    rms_all : tuple of float
        Reprojection RMS of each candidate, in the order of ``poses``.
    iterations : int
        Iterations taken (0 for closed-form methods).
    method : str
        The estimator's name.
    covariance : ndarray, shape (6, 6), or None
        Covariance of ``(ω, t)`` where the method provides it: ω a small
        rotation vector applied on the left (rad), t in mm.
    """

    ok: bool
    reason: str = ""
    poses: tuple[Pose, ...] = ()
    rms: float | None = None
    rms_all: tuple[float, ...] = ()
    iterations: int = 0
    method: str = ""
    covariance: NDArray[np.float64] | None = field(default=None, repr=False)

    def __bool__(self) -> bool:
        return self.ok

    @property
    def pose(self) -> Pose | None:
        """The best pose, or None when the estimate failed."""
        return self.poses[0] if self.ok and self.poses else None


def failure(method: str, reason: str, iterations: int = 0) -> Estimate:
    """A failed Estimate with its reason."""
    return Estimate(ok=False, reason=reason, method=method, iterations=iterations)


def _rms(obj: NDArray, img: NDArray, camera: Camera, R: NDArray, t: NDArray) -> tuple[float, float]:
    points = np.column_stack([obj, np.zeros(len(obj))]) if obj.shape[1] == 2 else obj
    camera_points = points @ R.T + t
    depth = float(np.min(camera_points[:, 2]))
    if depth <= 0:
        return np.inf, depth
    predicted = camera.project(camera_points)
    return float(np.sqrt(np.mean(np.sum((predicted - img) ** 2, axis=1)))), depth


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
    kept: list[tuple[float, Pose, int]] = []
    dropped: list[str] = []
    for index, (R, t) in enumerate(candidates):
        R = np.asarray(R, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64)
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            dropped.append("non-finite")
            continue
        try:
            pose = Pose(R, t)
        except ValueError:
            dropped.append("not a rotation")
            continue
        rms, depth = _rms(object_points, image_points, camera, pose.R, pose.t)
        if depth <= 0:
            dropped.append("behind the camera")
            continue
        kept.append((rms, pose, index))
    if not kept:
        detail = f" ({', '.join(sorted(set(dropped)))})" if dropped else ""
        return failure(method, f"{empty_reason}{detail}", iterations)
    if sort:
        kept.sort(key=lambda item: item[0])
    best_rms = kept[0][0]
    if not best_rms <= max_rms_px:
        return failure(
            method,
            f"reprojection RMS {best_rms:.4g} px exceeds the plausibility limit {max_rms_px:g} px",
            iterations,
        )
    if covariance is not None and kept[0][2] != 0:
        covariance = None
    return Estimate(
        ok=True,
        poses=tuple(pose for _, pose, _ in kept),
        rms=best_rms,
        rms_all=tuple(rms for rms, _, _ in kept),
        iterations=iterations,
        method=method,
        covariance=covariance,
    )
