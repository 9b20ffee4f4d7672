"""Shared fixtures: random planar configurations in OpenCV's test protocol."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from checkerpose import Camera, Pose


@dataclass
class Configuration:
    camera: Camera
    pose: Pose
    object_points: np.ndarray  # (N, 3), z = 0
    image_points: np.ndarray  # (N, 2), exact


def random_configuration(rng: np.random.Generator, n_points: int = 30, max_tilt_deg: float = 80.0) -> Configuration:
    """OpenCV's planar protocol: points in [-1, 1]², a random pose in front, random intrinsics.

    The pose is an independent reference: a uniformly random rotation from
    scipy (its target normal kept within ``max_tilt_deg`` of the optical
    axis, either facing the camera or not) and a translation with depth 3–10.
    """
    camera = Camera(
        fx=rng.uniform(400, 2000), fy=rng.uniform(400, 2000),
        cx=rng.uniform(200, 440), cy=rng.uniform(150, 330), width=640, height=480,
    )
    while True:
        R = Rotation.random(random_state=rng).as_matrix()
        if abs(R[2, 2]) >= np.cos(np.radians(max_tilt_deg)):
            break
    t = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(3, 10)])
    obj = np.column_stack([rng.uniform(-1, 1, (n_points, 2)), np.zeros(n_points)])
    camera_points = obj @ R.T + t
    u = camera.fx * camera_points[:, 0] / camera_points[:, 2] + camera.cx
    v = camera.fy * camera_points[:, 1] / camera_points[:, 2] + camera.cy
    return Configuration(camera, Pose(R, t), obj, np.column_stack([u, v]))


@pytest.fixture
def horn_camera() -> Camera:
    return Camera.from_physical(18.0, 8.4, 1280, 1024)


@pytest.fixture
def horn_square() -> np.ndarray:
    return np.array([[-84.0, -84.0, 0.0], [84.0, -84.0, 0.0], [84.0, 84.0, 0.0], [-84.0, 84.0, 0.0]])
