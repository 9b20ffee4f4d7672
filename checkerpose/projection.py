"""Perspective projection of target points and its Jacobian with respect to the pose.

With lens distortion the Jacobian is the chain ``K · ∂distort/∂(x, y) · ∂(x, y)/∂(ω, t)``.

The image error that the perspective method minimises and the Cramér–Rao
bound both need ``∂(u, v)/∂(ω, t)``: ``ω`` is a small rotation applied on the
left, ``R(ω) = exp([ω]×) · R``, in radians, and ``t`` the translation in mm.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from checkerpose import distortion as lens
from checkerpose.camera import Camera
from checkerpose.pose import Pose

__all__ = ["pose_jacobian", "project"]


def _as_target_points(points_target: ArrayLike) -> NDArray[np.float64]:
    points = np.asarray(points_target, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise ValueError(f"expected target points of shape (N, 2) or (N, 3), found shape {points.shape}")
    if points.shape[1] == 2:
        points = np.column_stack([points, np.zeros(len(points))])
    return points


def project(points_target: ArrayLike, pose: Pose, camera: Camera) -> NDArray[np.float64]:
    """Pixels of target points seen at ``pose`` (eqs. 1–2).

    Parameters
    ----------
    points_target : array_like, shape (N, 2) or (N, 3)
        Millimetres, target frame.
    pose : Pose
    camera : Camera

    Returns
    -------
    pixels : ndarray, shape (N, 2)
    """
    return camera.project(pose.apply(_as_target_points(points_target)))


def pose_jacobian(points_target: ArrayLike, pose: Pose, camera: Camera) -> NDArray[np.float64]:
    """Jacobian of the stacked pixels ``(u_1, v_1, u_2, v_2, …)`` w.r.t. ``(ω, t)``.

    Parameters
    ----------
    points_target : array_like, shape (N, 2) or (N, 3)
    pose : Pose
    camera : Camera

    Returns
    -------
    J : ndarray, shape (2N, 6)
        Columns: ω_x, ω_y, ω_z (pixels per radian), t_x, t_y, t_z (pixels per mm).
    """
    points = _as_target_points(points_target)
    rotated = points @ pose.R.T  # p = R X_t
    camera_points = rotated + pose.t
    if np.any(camera_points[:, 2] <= 0):
        raise ValueError("expected every point in front of the camera (z > 0) at this pose")
    x, y, z = camera_points.T
    n = len(points)
    # ∂(x/z, y/z)/∂X_c, shape (N, 2, 3)
    d_normal_d_camera = np.zeros((n, 2, 3))
    d_normal_d_camera[:, 0, 0] = 1 / z
    d_normal_d_camera[:, 0, 2] = -x / z**2
    d_normal_d_camera[:, 1, 1] = 1 / z
    d_normal_d_camera[:, 1, 2] = -y / z**2
    if camera.is_distorted:  # through the lens model's 2 × 2 Jacobian at each ideal point
        ideal = np.column_stack([x / z, y / z])
        d_normal_d_camera = lens.distort_with_jacobian(ideal, camera.distortion, camera.model)[1] @ d_normal_d_camera
    # ∂(u, v)/∂X_c of eq. (2): the focal lengths scale the rows
    d_pixel_d_camera = d_normal_d_camera * np.array([camera.fx, camera.fy])[None, :, None]
    # ∂X_c/∂ω = −[p]× (left-multiplied small rotation), ∂X_c/∂t = I
    px, py, pz = rotated.T
    minus_cross = np.zeros((n, 3, 3))
    minus_cross[:, 0, 1], minus_cross[:, 0, 2] = pz, -py
    minus_cross[:, 1, 0], minus_cross[:, 1, 2] = -pz, px
    minus_cross[:, 2, 0], minus_cross[:, 2, 1] = py, -px
    J = np.concatenate([d_pixel_d_camera @ minus_cross, d_pixel_d_camera], axis=2)
    return J.reshape(2 * n, 6)
