"""The random draws: a dataset item's seed and pose, and Monte Carlo's noisy images. Nothing else.

Every draw comes from a ``numpy.random.SeedSequence`` of the config's seed, so it depends on nothing
but the config (and the item's index): not on the worker that makes it, nor on when.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from checkerpose import Pose
from checkerpose.eval.config import DatasetConfig, PoseRanges, Scenario
from checkerpose.projection import project
from checkerpose.rotations import matrix_from_rotation_vector

__all__ = ["item_pose", "item_seed", "noisy_images"]


def item_seed(config: DatasetConfig, index: int) -> np.random.SeedSequence:
    """Item ``index``'s seed: ``SeedSequence(config.seed, spawn_key=(index,))``; its first child draws the pose,
    its state seeds the render and the sensor noise."""
    return np.random.SeedSequence(config.seed, spawn_key=(index,))


def item_pose(config: DatasetConfig, index: int) -> Pose:
    """The pose of item ``index``: entry ``index`` mod the length of the config's list, or drawn from the
    item's own seed within the config's :class:`~checkerpose.eval.config.PoseRanges`.

    A drawn pose rolls the target about its normal, then tilts it about an in-plane axis at the
    azimuth, and puts its centre at the distance along a ray offset from the principal point by the
    offset fraction of the half image, in a uniformly drawn direction: the pinhole ray through that
    pixel, ``K⁻¹ (u, v, 1)``, whatever the camera's lens. With distortion the target's centre is therefore
    imaged at the distorted position of that pixel (nearer the centre for a barrel lens), not at the pixel
    itself — and a camera that differs only by its lens draws the very same poses (a scenario that adds a
    lens to a dataset keeps the dataset's poses).
    """
    if not isinstance(config.poses, PoseRanges):
        return config.poses[index % len(config.poses)]
    ranges = config.poses
    rng = np.random.default_rng(item_seed(config, index).spawn(1)[0])
    distance = rng.uniform(*ranges.distance_mm)
    tilt = np.radians(rng.uniform(*ranges.tilt_deg))
    roll = np.radians(rng.uniform(*ranges.roll_deg))
    azimuth = np.radians(rng.uniform(*ranges.azimuth_deg))
    R = matrix_from_rotation_vector(
        [tilt * np.cos(azimuth), tilt * np.sin(azimuth), 0.0]
    ) @ matrix_from_rotation_vector([0.0, 0.0, roll])
    camera = config.camera
    fraction = rng.uniform(*ranges.offset_fraction)
    angle = rng.uniform(0.0, 2 * np.pi)
    u = camera.cx + fraction * np.cos(angle) * camera.width / 2
    v = camera.cy + fraction * np.sin(angle) * camera.height / 2
    ray = np.array([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0])
    return Pose(R, distance * ray / np.linalg.norm(ray))


def noisy_images(scenario: Scenario, trials: int, seed: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The exact image of the scenario's points and ``trials`` noisy copies (common random numbers).

    Returns
    -------
    exact : ndarray, shape (N, 2), px
    noisy : ndarray, shape (trials, N, 2), px
        ``exact`` plus independent Gaussian noise of σ = ``scenario.sigma_px`` per coordinate, drawn from
        ``default_rng(SeedSequence(seed))``.
    """
    exact = project(scenario.object_points, scenario.pose, scenario.camera)
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    noise = rng.standard_normal((trials, len(exact), 2)) * scenario.sigma_px
    return exact, exact[None] + noise
