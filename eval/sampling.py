"""The random draws: a dataset item's seed, pose and occluder, and Monte Carlo's noisy images. Nothing else.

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
from checkerpose.visibility import Occluder, in_frame, visible_corners

__all__ = ["MAX_POSE_DRAWS", "MIN_VISIBLE_CORNERS", "item_occluder", "item_pose", "item_seed", "noisy_images"]

#: A pose drawn with the board's centre allowed out of the frame (``offset_fraction`` beyond 1) is drawn
#: again until the image shows at least this many corners (a pose needs 4 points)…
MIN_VISIBLE_CORNERS = 4
#: … at most this many times.
MAX_POSE_DRAWS = 1000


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

    With ``offset_fraction`` beyond 1 (the board's centre may leave the frame) a pose whose image shows
    fewer than :data:`MIN_VISIBLE_CORNERS` corners (or whose board reaches behind the camera) is drawn again
    from the same stream, up to :data:`MAX_POSE_DRAWS` times (then a ValueError: the item fails); within 1
    the first draw is the pose, as it always was.
    """
    if not isinstance(config.poses, PoseRanges):
        return config.poses[index % len(config.poses)]
    rng = np.random.default_rng(item_seed(config, index).spawn(1)[0])
    if config.poses.offset_fraction[1] <= 1.0:  # the centre stays in the frame: the first draw, as always
        return _draw_pose(config, rng)
    for _ in range(MAX_POSE_DRAWS):
        pose = _draw_pose(config, rng)
        if _shows_corners(config, pose):
            return pose
    raise ValueError(
        f"expected a pose showing at least {MIN_VISIBLE_CORNERS} corners of the board, found none in "
        f"{MAX_POSE_DRAWS} draws of item {index}: lower [poses] offset_fraction or the distance"
    )


def _shows_corners(config: DatasetConfig, pose: Pose) -> bool:
    """Whether the board at ``pose`` is in front of the camera and at least :data:`MIN_VISIBLE_CORNERS` of its
    corners are in the frame (:func:`checkerpose.visibility.visible_corners`, no occluder)."""
    w, h = config.target.size_mm
    outline = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
    if np.any(pose.apply(outline)[:, 2] <= 0):  # the renderer refuses a board reaching behind the camera
        return False
    try:
        visible = visible_corners(config.camera, config.target, pose)
    except ValueError:  # a lens that cannot project the corners there
        return False
    return int(visible.sum()) >= MIN_VISIBLE_CORNERS


def _draw_pose(config: DatasetConfig, rng: np.random.Generator) -> Pose:
    """One draw of :func:`item_pose` from ``rng`` (six uniforms, in this order)."""
    ranges = config.poses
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


def item_occluder(config: DatasetConfig, index: int, pose: Pose) -> Occluder | None:
    """Item ``index``'s occluder at its ``pose`` (:class:`~checkerpose.eval.config.OccluderRanges`), None
    without ``[occluder]``.

    Drawn from the item seed's second child (the first draws the pose, so a dataset that adds an occluder
    keeps its poses): the card's width and height, each ``size_fraction`` times the width and height of the
    bounding box of the board's corners in the frame (pinhole pixels), then its centre uniformly in that box.
    """
    if config.occluder is None:
        return None
    rng = np.random.default_rng(item_seed(config, index).spawn(2)[1])
    camera = config.camera
    corners = config.target.corners()
    seen = in_frame(project(corners, pose, camera), camera, 0.0)
    pinhole = project(corners, pose, camera.pinhole)[seen if seen.any() else slice(None)]
    low, high = pinhole.min(axis=0), pinhole.max(axis=0)
    box = np.maximum(high - low, 1.0)  # a box of one corner (or a row): a card of at least a pixel
    size = rng.uniform(*config.occluder.size_fraction, size=2) * box
    centre = low + rng.uniform(0.0, 1.0, size=2) * (high - low)
    u0, v0 = centre - size / 2
    u1, v1 = centre + size / 2
    return Occluder(u0, v0, u1, v1, config.occluder.radiance)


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
