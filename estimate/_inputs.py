"""Validation of estimator inputs: what was expected and what was found.

User mistakes — wrong shapes, too few points, NaN or inf, coincident or
collinear points, non-planar points for a planar method, a camera that is not
a :class:`~checkerpose.Camera` — raise ``ValueError`` before any arithmetic.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from checkerpose import Camera

__all__ = ["correspondences", "object_points_array", "check_camera"]

_RELATIVE_TOL = 1e-9


def check_camera(camera: object) -> Camera:
    if not isinstance(camera, Camera):
        raise ValueError(f"expected a checkerpose.Camera, found {type(camera).__name__}")
    return camera


def _check_spread(points: NDArray, what: str) -> None:
    """Refuse coincident points and points on one line."""
    centred = points - points.mean(axis=0)
    extent = float(np.max(np.linalg.norm(centred, axis=1)))
    if extent == 0.0:
        raise ValueError(f"expected distinct {what}, found all {len(points)} at one position")
    differences = points[:, None, :] - points[None, :, :]
    distances = np.linalg.norm(differences, axis=-1)
    np.fill_diagonal(distances, np.inf)
    i, j = np.unravel_index(np.argmin(distances), distances.shape)
    if distances[i, j] <= _RELATIVE_TOL * extent:
        raise ValueError(f"expected distinct {what}, found points {min(i, j)} and {max(i, j)} coincident")
    singular = np.linalg.svd(centred[:, :2] if points.shape[1] == 2 else centred, compute_uv=False)
    if singular[1] <= _RELATIVE_TOL * singular[0]:
        raise ValueError(f"expected {what} not all on one line, found them collinear")


def object_points_array(object_points: ArrayLike, min_points: int, planar: bool = True) -> NDArray[np.float64]:
    """Validate target points; return them as (N, 2) when ``planar``, else as (N, 3).

    Raises
    ------
    ValueError
        Wrong shape, non-finite values, fewer than ``min_points``, |z| ≠ 0
        (when ``planar``), coincident or collinear points.
    """
    obj = np.asarray(object_points, dtype=np.float64)
    if obj.ndim != 2 or obj.shape[1] not in (2, 3):
        raise ValueError(f"expected object points of shape (N, 2) or (N, 3), found shape {obj.shape}")
    if not np.all(np.isfinite(obj)):
        raise ValueError("expected finite object points, found NaN or inf")
    if len(obj) < min_points:
        raise ValueError(f"expected at least {min_points} points, found {len(obj)}")
    if planar and obj.shape[1] == 3:
        scale = max(float(np.max(np.abs(obj[:, :2]))), 1e-300)
        max_z = float(np.max(np.abs(obj[:, 2])))
        if max_z > _RELATIVE_TOL * scale:
            raise ValueError(
                f"expected planar target points (z = 0 in the target frame), found max|z| = {max_z:.6g} mm"
            )
        obj = obj[:, :2]
    elif not planar and obj.shape[1] == 2:
        obj = np.column_stack([obj, np.zeros(len(obj))])
    obj = np.ascontiguousarray(obj)
    _check_spread(obj, "object points")
    return obj


def _image_points(image_points: ArrayLike, n: int, leading: tuple[int, ...] = ()) -> NDArray[np.float64]:
    img = np.asarray(image_points, dtype=np.float64)
    expected = leading + (n, 2)
    if img.shape[-2:] != (n, 2) or img.ndim != len(expected):
        shape = "(N, 2)" if not leading else "(B, N, 2)"
        raise ValueError(f"expected image points of shape {shape} with N = {n} (one per object point), found shape {img.shape}")
    if not np.all(np.isfinite(img)):
        count = int(np.sum(~np.isfinite(img)))
        raise ValueError(f"expected finite image points, found {count} NaN or inf values")
    return np.ascontiguousarray(img)


def correspondences(
    object_points: ArrayLike,
    image_points: ArrayLike,
    camera: object,
    min_points: int,
    planar: bool = True,
    batch: bool = False,
) -> tuple[NDArray[np.float64], NDArray[np.float64], Camera]:
    """Validate a set of 2D–3D correspondences.

    Parameters
    ----------
    object_points : array_like, (N, 2) or (N, 3), mm
    image_points : array_like, (N, 2) pixels — or (B, N, 2) with ``batch``
    camera : Camera
    min_points : int
    planar : bool
        Require z = 0 and return (N, 2); otherwise return (N, 3).
    batch : bool

    Returns
    -------
    object_points, image_points, camera
    """
    camera = check_camera(camera)
    obj = object_points_array(object_points, min_points, planar)
    leading = (np.shape(image_points)[0],) if batch and np.ndim(image_points) == 3 else ()
    if batch and not leading:
        raise ValueError(f"expected image points of shape (B, N, 2), found shape {np.shape(image_points)}")
    img = _image_points(image_points, len(obj), leading)
    if not batch:
        _check_spread(img, "image points")
    return obj, img, camera
