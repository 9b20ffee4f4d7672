"""Detectors on rendered images: corner order, orientation under any roll, failures with reasons."""

from __future__ import annotations

import numpy as np
import pytest

from checkerpose import Camera, Pose, Target
from checkerpose.detect import DETECTORS, Detection, get_detector
from checkerpose.projection import project
from checkerpose.render import CheckerScene, RenderSettings
from checkerpose.render.sensor import SensorModel

CAMERA = Camera(800.0, 800.0, 319.5, 239.5, 640, 480)
TARGET = Target(9, 8, 20.0, 20.0)


@pytest.fixture(scope="module")
def scene():
    return CheckerScene(CAMERA, TARGET, RenderSettings(spp=16))


@pytest.mark.parametrize("name", sorted(DETECTORS))
@pytest.mark.parametrize("roll", [0.0, 0.4, np.pi / 2 + 0.1, np.pi, -2.0])
def test_corners_come_in_target_order_whatever_the_roll(scene, name, roll):
    """A half-turn of the board must not reverse the order; a wrong order would put corners ~a board away."""
    pose_roll = Pose.from_rvec([0.25, -0.15, roll], [3.0, -2.0, 700.0])
    image = SensorModel.from_names("low", 1.0).apply(scene.render(pose_roll, seed=1), 0)
    truth = project(TARGET.corners(), pose_roll, CAMERA)
    detection = DETECTORS[name](image, TARGET)
    assert detection.status == "ok", detection.reason
    assert detection.corners.shape == (len(truth), 2)
    error = np.linalg.norm(detection.corners - truth, axis=1)
    assert np.max(error) < 0.5, (name, roll, np.max(error))


@pytest.mark.parametrize("name", sorted(DETECTORS))
def test_board_half_out_of_view_is_a_reason_not_a_wrong_answer(scene, name):
    pose = Pose.from_rvec([0.1, 0.1, 0.0], [250.0, 0.0, 700.0])  # the right half of the board outside the frame
    image = SensorModel().apply(scene.render(pose, seed=1), 0)
    truth = project(TARGET.corners(), pose, CAMERA)
    detection = DETECTORS[name](image, TARGET)
    assert detection.status in ("not_found", "partial") and detection.reason
    if detection.status == "partial":
        found = detection.found
        assert 0 < found.sum() < len(truth)
        assert np.max(np.linalg.norm(detection.corners[found] - truth[found], axis=1)) < 0.5
        assert np.all(np.isnan(detection.corners[~found]))
    assert not detection


@pytest.mark.parametrize("name", sorted(DETECTORS))
def test_no_board_and_bad_images(name):
    blank = np.full((120, 160), 128, dtype=np.uint8)
    detection = DETECTORS[name](blank, TARGET)
    assert detection.status == "not_found" and detection.reason
    assert np.all(np.isnan(detection.corners)) and not detection.found.any()
    with pytest.raises(ValueError, match="expected a grey image"):
        DETECTORS[name](np.zeros(10), TARGET)
    with pytest.raises(ValueError, match="finite image"):
        DETECTORS[name](np.full((20, 20), np.nan), TARGET)


def test_user_detector_by_module_function():
    assert get_detector("checkerpose.detect.classic:classic") is DETECTORS["classic"]
    with pytest.raises(ValueError, match="unknown detector"):
        get_detector("nope")
    with pytest.raises(ValueError, match="status"):
        Detection(np.zeros((1, 2)), "maybe")
