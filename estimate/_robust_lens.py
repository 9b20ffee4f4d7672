"""Lens distortion for the robust estimators: :func:`robust_lens_aware`, the counterpart of
:func:`~checkerpose.estimate._distortion.lens_aware` that keeps the inliers.

``lens_aware`` judges every candidate on all N points, which for a robust estimator would put the
outliers back into the RMS and drop the inlier mask. Here, for a camera with distortion:

1. the image points are undistorted exactly by the camera's model (``camera.undistort_pixels``); a
   point that cannot be (past a fold) makes the estimate a failure naming it, as for every built-in;
2. the robust method runs on the undistorted points with ``camera.pinhole`` and no RMS limit;
3. with ``refine`` (:func:`~checkerpose.estimate.ransac`) its pose is refined by Levenberg–Marquardt on
   the reprojection error of its inliers in the *distorted* pixels
   (:func:`~checkerpose.estimate._distortion.refine_in_distorted_pixels`), the inliers re-selected
   there with the same threshold, until the set is stable; without (``cv_ransac``) OpenCV's pose is
   kept (OpenCV chose it with τ on the undistorted pixels);
4. either way the inliers returned are re-selected at the returned pose in the *distorted* pixels,
   r ≤ τ (one definition of an inlier for every robust estimator), and judged by
   :func:`~checkerpose.estimate._support.support_reason`; the RMS over them, and its plausibility
   limit, are in distorted pixels.

A pinhole camera goes straight to the method (``function.__wrapped__`` is the method itself).
"""

from __future__ import annotations

import functools
import inspect
import math
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from checkerpose import Camera, Pose
from checkerpose.estimate._distortion import not_undistorted_reason, refine_in_distorted_pixels
from checkerpose.estimate._estimate import MAX_ITERATIONS, MAX_RMS_PX, Estimate, failure, implausible_rms_reason
from checkerpose.estimate._inputs import correspondences
from checkerpose.estimate._support import MIN_INLIERS, support_reason

__all__ = ["check_robust_options", "distorted_squared_residuals", "robust_lens_aware", "undistorted_or_reason"]

F = TypeVar("F", bound=Callable[..., Any])

#: Largest seed a robust estimator takes.
_MAX_SEED = 2**32 - 1
#: Rounds of the distorted-pixel refinement and inlier re-selection.
_ROUNDS = 4


def distorted_squared_residuals(obj: NDArray, img: NDArray, camera: Camera, R: NDArray, t: NDArray) -> NDArray:
    """Squared reprojection errors (N,) px² of target points (N, 2) (planar, z = 0) or (N, 3) mm at (R, t)
    through the lens model; inf for a point behind the camera (NaN pose: inf for every point)."""
    points = np.column_stack([obj, np.zeros(len(obj))]) if obj.shape[1] == 2 else obj
    camera_points = points @ np.asarray(R).T + t
    front = camera_points[:, 2] > 0
    r2 = np.full(len(obj), np.inf)
    if front.any():
        r2[front] = np.sum((camera.project(camera_points[front]) - img[front]) ** 2, axis=1)
    return r2


def _refined(obj: NDArray, img: NDArray, camera: Camera, R: NDArray, t: NDArray, inliers: NDArray, threshold_px):
    """Step 3: (R, t, inliers) after refining on the distorted error of the inliers and re-selecting them."""
    th2 = float(threshold_px) ** 2
    for _ in range(_ROUNDS):
        if inliers.sum() < MIN_INLIERS:
            break
        R_new, t_new, _, _, converged = refine_in_distorted_pixels(
            obj[inliers], img[None, inliers], camera, R[None], t[None], MAX_ITERATIONS
        )
        if not converged[0]:
            break
        R, t = R_new[0], t_new[0]
        now = distorted_squared_residuals(obj, img, camera, R, t) <= th2
        if np.array_equal(now, inliers):
            break
        inliers = now
    return R, t, inliers


def undistorted_or_reason(img: NDArray, camera: Camera) -> tuple[NDArray, str]:
    """The image points (N, 2) px undistorted exactly by ``camera``'s lens model, and "" — or, where a point
    cannot be (past a fold of the model), why, naming the points (the reason of every built-in)."""
    ideal, undistorted = camera.undistort_pixels(img)
    if not undistorted.all():
        return ideal, not_undistorted_reason(np.flatnonzero(~undistorted), camera)
    return ideal, ""


def check_robust_options(threshold_px: object, confidence: object, max_iterations: object, seed: object) -> None:
    """Refuse a robust estimator's tuning value of the wrong kind or range, naming the parameter (the seed in
    [0, 2³² − 1]: numba's and OpenCV's generators take 32 bits)."""
    real = isinstance(threshold_px, (int, float, np.integer, np.floating)) and not isinstance(threshold_px, bool)
    if not (real and math.isfinite(threshold_px) and threshold_px > 0):
        raise ValueError(f"expected threshold_px to be a finite number of pixels > 0, found {threshold_px!r}")
    real = isinstance(confidence, (int, float, np.integer, np.floating)) and not isinstance(confidence, bool)
    if not (real and 0 < confidence < 1):
        raise ValueError(f"expected confidence to be a probability in (0, 1), found {confidence!r}")
    integer = isinstance(max_iterations, (int, np.integer)) and not isinstance(max_iterations, bool)
    if not (integer and max_iterations >= 1):
        raise ValueError(f"expected max_iterations to be a positive integer, found {max_iterations!r}")
    integer = isinstance(seed, (int, np.integer)) and not isinstance(seed, bool)
    if not (integer and 0 <= seed <= _MAX_SEED):
        raise ValueError(f"expected seed to be an integer in [0, {_MAX_SEED}], found {seed!r}")


def robust_lens_aware(refine: bool) -> Callable[[F], F]:
    """Decorator: the robust estimator takes a distorted camera (module docstring); a pinhole one passes on."""

    def decorate(function: F) -> F:
        default_threshold = inspect.signature(function).parameters["threshold_px"].default

        @functools.wraps(function)
        def estimator(object_points, image_points, camera, **options):
            if not getattr(camera, "distortion", None):
                return function(object_points, image_points, camera, **options)
            name = function.__name__
            max_rms_px = options.pop("max_rms_px", MAX_RMS_PX)
            obj, img, _ = correspondences(object_points, image_points, camera.pinhole, function.min_points)
            ideal, reason = undistorted_or_reason(img, camera)
            if reason:
                return failure(name, reason)
            pinhole = function(obj, ideal, camera.pinhole, max_rms_px=np.inf, **options)
            if not pinhole:
                return pinhole
            R, t, inliers = np.array(pinhole.pose.R), np.array(pinhole.pose.t), pinhole.inliers
            threshold_px = options.get("threshold_px", default_threshold)
            if refine:
                R, t, inliers = _refined(obj, img, camera, R, t, inliers, threshold_px)
            r2 = distorted_squared_residuals(obj, img, camera, R, t)
            inliers = r2 <= float(threshold_px) ** 2  # one definition: r ≤ τ at the returned pose, distorted pixels
            if reason := support_reason(obj, img, inliers, threshold_px, r2):
                return failure(name, f"in distorted pixels: {reason}", pinhole.iterations)
            rms = float(np.sqrt(np.mean(r2[inliers])))
            if reason := implausible_rms_reason(rms, max_rms_px):
                return failure(name, reason, pinhole.iterations)
            return Estimate(
                ok=True,
                poses=(Pose(R, t),),
                rms=rms,
                rms_all=(rms,),
                iterations=pinhole.iterations,
                method=name,
                inliers=inliers,
            )

        return estimator  # type: ignore[return-value]

    return decorate
