"""The detectors' promise on rendered images: a corner reported as found is within 1 px of the truth.

Poses are the shipped presets' own (small and horn1999, drawn by ``item_pose`` with fixed seeds;
horn1999 with seed 11, whose items 1 and 4 gave the old skimage a 34 px wrong corner and an
IndexError, and with its own seed 1999, whose item 6 at high noise once had the outline check
extrapolate a ring slot from an undetermined neighbourhood onto an inner corner), rendered once
each at reduced spp and photographed through sensors from noise-free to heavy noise and blur up
to σ = 6 px. The reference is the renderer's exact projection of the
target corners, independent of every detector.
"""

from __future__ import annotations

import dataclasses

import pytest
from _detect_helpers import found_corner_errors

from checkerpose.detect import DETECTORS, detectors_for
from checkerpose.detect.peers import peer_detectors
from checkerpose.eval.config import load
from checkerpose.eval.sampling import item_pose
from checkerpose.projection import project
from checkerpose.render import CheckerScene, RenderSettings
from checkerpose.render.sensor import SensorModel

#: checkerpose's own detectors that take a checker target (the charuco detector takes ChArUco boards only;
#: the peers' detectors, where installed, have their own tests: tests/test_peers.py).
CHECKER_DETECTORS = [name for name in detectors_for("checker") if name not in peer_detectors()]
CHECKER_DETECTOR_FUNCTIONS = {name: DETECTORS[name] for name in CHECKER_DETECTORS}

#: (preset, seed, items): reduced counts of the shipped presets.
POSES = [("small", 7, (0, 1, 2, 3)), ("horn1999", 11, (0, 1, 3, 4)), ("horn1999", 1999, (6,))]
#: (noise, blur σ px) from none to the heaviest.
SENSORS = [("none", 0.0), ("low", 1.0), ("high", 3.0), ("high", 6.0)]
#: The promise: every reported corner within this distance of the truth, px.
MAX_ERROR_PX = 1.0


@pytest.fixture(scope="session")
def rendered():
    """{(preset, item): (radiance, target, truth corners)}, rendered once per session (spp 16)."""
    images = {}
    for preset, seed, indices in POSES:
        config = dataclasses.replace(load("dataset", preset), seed=seed)
        scene = CheckerScene(config.camera, config.target, RenderSettings(spp=16))
        for index in indices:
            pose = item_pose(config, index)
            truth = project(config.target.corners(), pose, config.camera)
            images[(preset, index)] = (scene.render(pose, seed=index), config.target, truth)
    return images


@pytest.fixture(scope="session")
def detections(rendered):
    """Every detector on every rendered pose × sensor: {(detector, preset, item, noise, blur): (Detection, truth)}."""
    results = {}
    for (preset, index), (radiance, target, truth) in rendered.items():
        for noise, blur in SENSORS:
            sensor = SensorModel.from_names(noise, blur or "none", bits=12)
            image = sensor.apply(radiance, index) << (16 - sensor.bits)  # as the dataset's 16-bit PNG stores it
            for name, detector in CHECKER_DETECTOR_FUNCTIONS.items():
                results[(name, preset, index, noise, blur)] = (detector(image, target), truth)
    return results


@pytest.mark.parametrize("name", CHECKER_DETECTORS)
def test_every_reported_corner_is_within_a_pixel_of_the_truth(detections, name):
    worst = {}
    for (detector, preset, index, noise, blur), (detection, truth) in detections.items():
        if detector != name:
            continue
        if detection.status != "ok":
            assert detection.reason
        errors = found_corner_errors(detection, truth)
        if len(errors):
            worst[(preset, index, noise, blur)] = float(errors.max())
    bad = {key: value for key, value in worst.items() if value > MAX_ERROR_PX}
    assert not bad, f"{name}: corners reported as found more than {MAX_ERROR_PX} px from the truth: {bad}"


def test_every_detector_finds_the_clean_boards(detections):
    """classic and sb find every clean board whole; skimage finds every clean board whole too, and
    every board, at any noise and blur, that classic or sb finds whole.

    Clean: no noise, or the presets' own low noise and 1 px blur. The old skimage found 1–3 of 6
    horn1999 boards (steep views: its grid grew from too few Harris saddles).
    """
    clean = [key for key in detections if (key[3], key[4]) in (("none", 0.0), ("low", 1.0))]
    complete = {
        name: sum(detections[key][0].status == "ok" for key in clean if key[0] == name) for name in CHECKER_DETECTORS
    }
    total = len(clean) // len(CHECKER_DETECTORS)
    assert complete == {name: total for name in CHECKER_DETECTORS}, complete
    missed = [
        key[1:]
        for key in detections
        if key[0] == "skimage"
        and detections[key][0].status != "ok"
        and any(detections[(other,) + key[1:]][0].status == "ok" for other in ("classic", "sb"))
    ]
    assert not missed, f"skimage did not find boards classic or sb found whole: {missed}"


def test_the_outline_check_never_rejects_the_board_itself(detections):
    """The quiet zone around every rendered board is white: no detection may be rejected for an
    X-junction outside its grid (a ring slot predicted from too few neighbours once landed on an
    inner corner: horn1999 seed 1999 item 6, high noise)."""
    rejected = [key for key, (detection, _) in detections.items() if "outside the reported grid" in detection.reason]
    assert not rejected, rejected
