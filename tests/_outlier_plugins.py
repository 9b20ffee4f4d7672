"""Estimator plugins for tests/test_outliers.py, loaded as ``_outlier_plugins:NAME`` (tests/ is on sys.path).

``cv_ransac_ippe`` is OpenCV's robust estimator (``cv2.solvePnPRansac``) behind the common signature, an
independent reference for the robust path; :func:`oracle` builds estimators that know the exact image of
the points and so return a known inlier mask.
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

from checkerpose import Pose
from checkerpose.estimate import Estimate

#: cv2.solvePnPRansac's inlier threshold in these tests, pixels (far below the 5 px of the smallest move).
RANSAC_THRESHOLD_PX = 2.0


def _object(object_points) -> np.ndarray:
    """Target points (N, 2|3) mm as OpenCV takes them: (N, 3), z = 0 on the plane."""
    obj = np.asarray(object_points, dtype=np.float64)
    return np.ascontiguousarray(np.column_stack([obj, np.zeros(len(obj))]) if obj.shape[1] == 2 else obj)


def _pose(object_points, image_points, camera) -> tuple[Pose, float]:
    """OpenCV's iterative PnP on the given points (a pinhole camera), and its reprojection RMS (px)."""
    obj = _object(object_points)
    img = np.ascontiguousarray(image_points, dtype=np.float64)
    _, rvec, tvec = cv2.solvePnP(obj, img, camera.K, None, flags=cv2.SOLVEPNP_SQPNP)
    _, rvec, tvec = cv2.solvePnP(obj, img, camera.K, None, rvec, tvec, True, cv2.SOLVEPNP_ITERATIVE)
    projected, _ = cv2.projectPoints(obj, rvec, tvec, camera.K, None)
    rms = float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - img) ** 2, axis=1))))
    return Pose.from_rvec(rvec.ravel(), tvec.ravel()), rms


def cv_ransac_ippe(object_points, image_points, camera):
    """cv2.solvePnPRansac (IPPE, 2 px threshold, seeded), its inliers as the kept points."""
    cv2.setRNGSeed(1)
    obj = _object(object_points)
    img = np.ascontiguousarray(image_points, dtype=np.float64)
    ok, _, _, inliers = cv2.solvePnPRansac(
        obj,
        img,
        camera.K,
        None,
        iterationsCount=1000,
        reprojectionError=RANSAC_THRESHOLD_PX,
        confidence=0.999,
        flags=cv2.SOLVEPNP_IPPE,
    )
    if not ok or inliers is None:
        return Estimate(ok=False, reason="cv2.solvePnPRansac found no pose", method="cv_ransac_ippe")
    kept = np.zeros(len(obj), dtype=bool)
    kept[inliers.ravel()] = True
    pose, rms = _pose(obj[kept], img[kept], camera)
    return Estimate(ok=True, poses=(pose,), rms=rms, method="cv_ransac_ippe", inliers=kept)


def keeps_every_point(object_points, image_points, camera):
    """Claims every point as an inlier (a robust estimator that rejects nothing); its pose is OpenCV's on all."""
    pose, rms = _pose(object_points, image_points, camera)
    return Estimate(
        ok=True, poses=(pose,), rms=rms, method="keeps_every_point", inliers=np.ones(len(object_points), bool)
    )


def wrong_inlier_shape(object_points, image_points, camera):
    """Returns one kept-point flag too few: refused by why_not_an_estimate."""
    pose, rms = _pose(object_points, image_points, camera)
    inliers = np.ones(len(object_points) - 1, dtype=bool)
    return Estimate(ok=True, poses=(pose,), rms=rms, method="wrong_inlier_shape", inliers=inliers)


def oracle(exact_image: np.ndarray, name: str, drop_first_inlier: bool = False) -> Callable:
    """An estimator that knows the exact image of the points: it keeps those within 3 px of it (the moves are
    ≥ 5 px, the noise σ 0.2 px) and, with ``drop_first_inlier``, also drops the first of them."""

    def estimator(object_points, image_points, camera):
        kept = np.linalg.norm(np.asarray(image_points) - exact_image, axis=1) < 3.0
        if drop_first_inlier:
            kept[np.flatnonzero(kept)[0]] = False
        pose, rms = _pose(np.asarray(object_points)[kept], np.asarray(image_points)[kept], camera)
        return Estimate(ok=True, poses=(pose,), rms=rms, method=name, inliers=kept)

    estimator.__name__ = estimator.__qualname__ = name
    return estimator


cv_ransac_ippe.min_points = 4  # cv2.solvePnPRansac needs four points
