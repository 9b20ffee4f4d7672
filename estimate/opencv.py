"""OpenCV's solvers as baselines, behind checkerpose's estimator signature.

Every wrapper hands OpenCV's output to the same checks as checkerpose's own
estimators: a NaN pose (IPPE on an exactly fronto-parallel plane), points
behind the camera, or a "success" with an absurd reprojection error
(ITERATIVE, OpenCV #25094) become a failed Estimate with its reason.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from checkerpose import Camera
from checkerpose.estimate._estimate import MAX_RMS_PX, Estimate, failure, finish
from checkerpose.estimate._inputs import correspondences, degeneracy_reason
from checkerpose.rotations import matrix_from_rotation_vector

__all__ = ["cv_iterative", "cv_ippe", "cv_sqpnp", "cv_epnp", "cv_ap3p"]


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


def _solve_pnp(name: str, flag: int, object_points, image_points, camera, min_points: int, planar: bool,
               max_rms_px: float) -> Estimate:
    obj, img, camera = correspondences(object_points, image_points, camera, min_points=min_points, planar=planar)
    if reason := degeneracy_reason(obj):
        return failure(name, reason)
    obj3 = np.column_stack([obj, np.zeros(len(obj))]) if obj.shape[1] == 2 else obj
    try:
        count, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj3, img, camera.K, None, flags=flag)
    except cv2.error as error:
        return failure(name, f"OpenCV raised: {str(error).strip().splitlines()[-1]}")
    if not count:
        return failure(name, "OpenCV found no solution")
    return finish(name, _pose_pairs(rvecs, tvecs), obj, img, camera, max_rms_px=max_rms_px,
                  empty_reason="OpenCV returned no usable pose")


def _spread_triple(points: NDArray) -> list[int]:
    """Indices of three well-spread points: 0, the farthest from it, the farthest from their line."""
    if len(points) == 3:
        return [0, 1, 2]
    second = int(np.argmax(np.linalg.norm(points - points[0], axis=1)))
    direction = (points[second] - points[0]) / np.linalg.norm(points[second] - points[0])
    offsets = points - points[0]
    distances = np.linalg.norm(offsets - np.outer(offsets @ direction, direction), axis=1)
    return [0, second, int(np.argmax(distances))]


def cv_iterative(object_points: ArrayLike, image_points: ArrayLike, camera: Camera, *,
                 max_rms_px: float = MAX_RMS_PX) -> Estimate:
    """``cv2.SOLVEPNP_ITERATIVE`` (homography start, then Levenberg–Marquardt); N ≥ 4."""
    return _solve_pnp("cv_iterative", cv2.SOLVEPNP_ITERATIVE, object_points, image_points, camera, 4, False,
                      max_rms_px)


def cv_ippe(object_points: ArrayLike, image_points: ArrayLike, camera: Camera, *,
            max_rms_px: float = MAX_RMS_PX) -> Estimate:
    """``cv2.SOLVEPNP_IPPE`` (planar); both poses of the two-fold ambiguity in ``.poses``; N ≥ 4."""
    return _solve_pnp("cv_ippe", cv2.SOLVEPNP_IPPE, object_points, image_points, camera, 4, True, max_rms_px)


def cv_sqpnp(object_points: ArrayLike, image_points: ArrayLike, camera: Camera, *,
             max_rms_px: float = MAX_RMS_PX) -> Estimate:
    """``cv2.SOLVEPNP_SQPNP``; N ≥ 3."""
    return _solve_pnp("cv_sqpnp", cv2.SOLVEPNP_SQPNP, object_points, image_points, camera, 3, False, max_rms_px)


def cv_epnp(object_points: ArrayLike, image_points: ArrayLike, camera: Camera, *,
            max_rms_px: float = MAX_RMS_PX) -> Estimate:
    """``cv2.SOLVEPNP_EPNP``; N ≥ 4."""
    return _solve_pnp("cv_epnp", cv2.SOLVEPNP_EPNP, object_points, image_points, camera, 4, False, max_rms_px)


def cv_ap3p(object_points: ArrayLike, image_points: ArrayLike, camera: Camera, *,
            max_rms_px: float = MAX_RMS_PX) -> Estimate:
    """``cv2.solveP3P`` with AP3P on three of the points, all solutions.

    With N = 3 the solutions keep OpenCV's order (each fits exactly). With
    N > 3 the three are a well-spread triple — the first point, the one
    farthest from it, and the one farthest from the line through both — and
    the solutions are sorted by reprojection RMS over all N points.
    """
    obj, img, camera = correspondences(object_points, image_points, camera, min_points=3, planar=False)
    if reason := degeneracy_reason(obj):
        return failure("cv_ap3p", reason)
    triple = _spread_triple(obj)
    try:
        count, rvecs, tvecs = cv2.solveP3P(np.ascontiguousarray(obj[triple]), np.ascontiguousarray(img[triple]),
                                           camera.K, None, flags=cv2.SOLVEPNP_AP3P)
    except cv2.error as error:
        return failure("cv_ap3p", f"OpenCV raised: {str(error).strip().splitlines()[-1]}")
    if not count:
        return failure("cv_ap3p", "OpenCV found no solution")
    return finish("cv_ap3p", _pose_pairs(rvecs, tvecs), obj, img, camera, sort=len(obj) > 3,
                  max_rms_px=max_rms_px, empty_reason="OpenCV returned no usable pose")
