"""OpenCV's own calibration on rendered views of a distorted camera gives the camera back.

Fifteen noise-free renders of a checkerboard through a known lens (fixed seed, varied poses covering the
image), corners DETECTED in them by checkerpose's classic detector, and ``cv2.calibrateCamera`` (the
OpenCV model) or ``cv2.fisheye.calibrate`` (Kannala–Brandt) — an independent estimator that knows
nothing of the renderer — recovers the focal lengths within 0.1 %, the principal point within 1 px and
k1 within 5 %. The true k3 (and fisheye k3, k4) are zero and held fixed, as one calibrates a moderate lens.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from checkerpose import Camera, Pose, Target
from checkerpose.detect import classic
from checkerpose.render import CheckerScene, RenderSettings
from checkerpose.render.distorted_sensor import distorted_outline
from checkerpose.rotations import matrix_from_rotation_vector

TARGET = Target(9, 8, 15.0, 7.5)
VIEWS = 15
SPP = 16
MARGIN_PX = 6

CAMERAS = {
    # k3 = 0 and fixed in the calibration (CALIB_FIX_K3), as one calibrates a moderate lens
    "opencv": Camera(420.0, 420.0, 243.0, 176.5, 480, 360, (-0.22, 0.06, 0.0008, -0.0005, 0.0)),
    # k3 = k4 = 0, fixed likewise; the image corners 65° off the axis
    "fisheye": Camera(250.0, 250.0, 241.5, 178.0, 480, 360, (0.06, -0.015, 0.0, 0.0), "fisheye"),
}


def _views(camera: Camera, seed: int) -> list[Pose]:
    """VIEWS poses, the whole board in the image with a margin, spread over the image and tilted up to 35°."""
    rng = np.random.default_rng(seed)
    poses: list[Pose] = []
    w = TARGET.size_mm[0]
    while len(poses) < VIEWS:
        # aim the board's centre at a pixel in the middle 70 % of the image, 40–65 % of the image wide
        pixel = rng.uniform([0.15 * camera.width, 0.15 * camera.height], [0.85 * camera.width, 0.85 * camera.height])
        ideal, _ = camera.undistort_pixels(pixel[None])
        ray = np.append(camera.pinhole.normalise(ideal)[0], 1.0)
        distance = camera.fx * w / (rng.uniform(0.4, 0.65) * camera.width)
        tilt_axis = rng.normal(size=2)
        tilt = matrix_from_rotation_vector(
            np.append(tilt_axis / np.linalg.norm(tilt_axis), 0.0) * rng.uniform(0.2, 0.6)
        )
        roll = matrix_from_rotation_vector([0.0, 0.0, rng.uniform(-0.5, 0.5)])
        pose = Pose(tilt @ roll, ray / np.linalg.norm(ray) * distance)
        try:
            outline, _ = distorted_outline(camera, TARGET, pose)
        except ValueError:
            continue
        low, high = outline.min(axis=0), outline.max(axis=0)
        if (
            np.all(low >= MARGIN_PX)
            and high[0] <= camera.width - 1 - MARGIN_PX
            and high[1] <= camera.height - 1 - MARGIN_PX
        ):
            poses.append(pose)
    return poses


def _detected(camera: Camera, seed: int):
    """(object points, detected image points) of each view, float32, as OpenCV's calibrations take them."""
    scene = CheckerScene(camera, TARGET, RenderSettings(spp=SPP))
    object_points, image_points = [], []
    for k, pose in enumerate(_views(camera, seed)):
        detection = classic(scene.render(pose, seed=k), TARGET)
        assert detection.status == "ok", (k, detection.reason)
        truth = camera.project(pose.apply(TARGET.corners()[:, :2]))
        assert np.sqrt(np.mean(np.sum((detection.corners - truth) ** 2, axis=1))) < 0.1  # found, not guessed
        object_points.append(TARGET.corners().astype(np.float32))
        image_points.append(detection.corners.astype(np.float32))
    return object_points, image_points


def _assert_recovered(camera: Camera, K: np.ndarray, dist: np.ndarray) -> None:
    assert abs(K[0, 0] / camera.fx - 1) < 1e-3, (K[0, 0], camera.fx)
    assert abs(K[1, 1] / camera.fy - 1) < 1e-3, (K[1, 1], camera.fy)
    assert np.hypot(K[0, 2] - camera.cx, K[1, 2] - camera.cy) < 1.0, (K[0, 2], K[1, 2], camera.cx, camera.cy)
    assert abs(dist[0] / camera.distortion[0] - 1) < 0.05, (dist[0], camera.distortion[0])


def test_calibrate_camera_recovers_the_rendered_opencv_lens():
    camera = CAMERAS["opencv"]
    object_points, image_points = _detected(camera, seed=11)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 200, 1e-12)
    rms, K, dist, _, _ = cv2.calibrateCamera(
        object_points,
        [p.reshape(-1, 1, 2) for p in image_points],
        (camera.width, camera.height),
        None,
        None,
        flags=cv2.CALIB_FIX_K3,
        criteria=criteria,
    )
    assert rms < 0.1  # px: the detected corners fit OpenCV's model
    _assert_recovered(camera, K, dist.ravel())


def test_fisheye_calibrate_recovers_the_rendered_fisheye_lens():
    camera = CAMERAS["fisheye"]
    object_points, image_points = _detected(camera, seed=12)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 200, 1e-12)
    flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW | cv2.fisheye.CALIB_FIX_K3
    flags |= cv2.fisheye.CALIB_FIX_K4
    rms, K, D, _, _ = cv2.fisheye.calibrate(
        [p.reshape(1, -1, 3).astype(np.float64) for p in object_points],
        [p.reshape(1, -1, 2).astype(np.float64) for p in image_points],
        (camera.width, camera.height),
        np.zeros((3, 3)),
        np.zeros(4),
        flags=flags,
        criteria=criteria,
    )
    assert rms < 0.1
    _assert_recovered(camera, K, D.ravel())


@pytest.mark.parametrize("name", list(CAMERAS))
def test_the_views_cover_the_image(name):
    """The calibration is only as good as its views: their corners reach every quarter of the image and
    out to two thirds of its half-diagonal."""
    camera = CAMERAS[name]
    corners = np.vstack(
        [camera.project(p.apply(TARGET.corners()[:, :2])) for p in _views(camera, 11 if name == "opencv" else 12)]
    )
    centre = np.array([camera.cx, camera.cy])
    quarters = {(bool(du), bool(dv)) for du, dv in corners > centre}
    assert len(quarters) == 4
    assert np.max(np.linalg.norm(corners - centre, axis=1)) > np.hypot(camera.width, camera.height) / 3
