"""Lens distortion rendered exactly: the render against the distorted analytic oracle, the truth against
cv2.projectPoints / cv2.fisheye.projectPoints, a detector on a distorted render, and refused lenses and poses."""

from __future__ import annotations

import functools
import json
from dataclasses import replace

import cv2
import numpy as np
import pytest

from checkerpose import Camera, Pose, Target, truth
from checkerpose import distortion as lens
from checkerpose.detect import classic
from checkerpose.render import CheckerScene, RenderSettings
from checkerpose.render.distorted_sensor import (
    array_ops,
    check_corners_in_lens,
    lens_parameters,
    newton_steps,
    undistort_newton,
)
from checkerpose.render.oracle import oracle_image
from checkerpose.render.output import ground_truth, photograph
from checkerpose.render.scene import choose_variant, target_window, use_variant
from checkerpose.render.sensor import SensorModel
from checkerpose.rotations import matrix_from_rotation_vector
from checkerpose.truth import TruthError, parse_truth

TARGET = Target(7, 6, 12.0, 6.0)
SPP = 64
OPENCV = (-0.3, 0.1, 0.001, -0.0008, -0.02)
RATIONAL = (-0.25, 0.06, -0.0015, 0.001, 0.01, 0.02, -0.01, 0.004)
FISHEYE = (0.05, -0.01, 0.004, -0.001)
TILTED = RATIONAL + (0.004, -0.002, 0.003, -0.001) + (0.04, -0.03)
POSE_A = Pose(matrix_from_rotation_vector([0.3, -0.4, 0.2]), [10.0, 8.0, 200.0])
POSE_B = Pose(matrix_from_rotation_vector([-0.5, 0.2, -0.3]), [-8.0, 5.0, 210.0])

CAMERAS = {  # name: (camera, pose); 320 × 240, f = 400 px: the image corners 0.5 from the axis (normalised)
    "opencv k1 k2 p1 p2 k3": (Camera(400.0, 400.0, 163.5, 117.0, 320, 240, OPENCV), POSE_A),
    "opencv rational, fx ≠ fy": (Camera(400.0, 404.0, 158.25, 121.5, 320, 240, RATIONAL), POSE_B),
    "opencv thin prism": (
        Camera(400.0, 400.0, 159.5, 119.5, 320, 240, OPENCV + (0.0,) * 3 + (0.004, -0.002) * 2),
        POSE_A,
    ),
    "fisheye": (Camera(400.0, 400.0, 161.0, 118.5, 320, 240, FISHEYE, "fisheye"), POSE_B),
    # all 14 of OpenCV's coefficients: rational, thin prism and a sensor tilted by τx = 0.04, τy = −0.03 rad
    "opencv tilted sensor": (Camera(400.0, 401.0, 161.5, 118.0, 320, 240, TILTED), POSE_A),
}


def _z_scores(image, camera, pose, settings, texels_per_square):
    """(render − oracle) in units of the expected sampling error, and the error of unmixed pixels.

    tests/test_render.py's measure: one sample's variance E[L²] − E[L]² from the oracle, over n samples,
    plus one sample's worth (L_max − L_min)/n for slivers thinner than 1/n of a pixel.
    """
    dark, white, background = settings.radiances
    mean = oracle_image(camera, TARGET, pose, dark, white, background, texels_per_square)
    second = oracle_image(camera, TARGET, pose, dark**2, white**2, background**2, texels_per_square)
    variance = np.clip(second - mean**2, 0, None) / settings.spp
    mixed = variance > 1e-12
    one_sample = (max(dark, white, background) - min(dark, white, background)) / settings.spp
    scale = np.sqrt(variance[mixed]) + one_sample / 6.0
    difference = image - mean
    return difference[mixed] / scale, np.abs(difference[~mixed]).max(), int(mixed.sum())


_RENDERS: dict = {}


def renders_cache(camera: Camera, pose: Pose):
    """(scene, image): ``camera`` rendered at ``pose`` (spp 64, seed 3), once per test module run."""
    key = (camera, tuple(pose.rvec), tuple(pose.t))
    if key not in _RENDERS:
        scene = CheckerScene(camera, TARGET, RenderSettings(spp=SPP))
        _RENDERS[key] = scene, scene.render(pose, seed=3)
    return _RENDERS[key]


@pytest.fixture(scope="module")
def renders():
    """{name: (scene, image)}: each camera of CAMERAS rendered once at its pose (spp 64, seed 3)."""
    return {name: renders_cache(camera, pose) for name, (camera, pose) in CAMERAS.items()}


@pytest.mark.parametrize("name", list(CAMERAS))
def test_distorted_render_agrees_with_the_distorted_oracle_pixel_by_pixel(renders, name):
    camera, pose = CAMERAS[name]
    scene, image = renders[name]
    z, exact_error, mixed = _z_scores(image, camera, pose, scene.settings, scene.texels_per_square)
    assert mixed > 100
    assert exact_error < 1e-6  # pixels fully inside one region: no sampling error at all
    assert np.sqrt(np.mean(z**2)) < 1.0  # stratified sampling is below the i.i.d. noise …
    assert np.max(np.abs(z)) < 6.0  # … in every pixel
    assert abs(np.mean(z)) < 4.0 / np.sqrt(len(z))  # and unbiased


@pytest.mark.parametrize("name", list(CAMERAS))
def test_distorted_render_is_far_from_the_pinhole_oracle(renders, name):
    """The test above can fail: the same render against the oracle of the camera without its lens."""
    camera, pose = CAMERAS[name]
    scene, image = renders[name]
    z, exact_error, _ = _z_scores(image, camera.pinhole, pose, scene.settings, scene.texels_per_square)
    assert np.sqrt(np.mean(z**2)) > 10.0 and exact_error > 0.1


def test_a_slightly_wrong_coefficient_is_caught_by_the_oracle(renders):
    """k1 off by 0.02, which moves the board's corners by at most 0.08 px here, fails the agreement the
    render passes (its RMS z-score bound of 1, by more than the sampling noise alone reaches)."""
    camera, pose = CAMERAS["opencv k1 k2 p1 p2 k3"]
    scene, image = renders["opencv k1 k2 p1 p2 k3"]
    wrong = replace(camera, distortion=(camera.distortion[0] + 0.02,) + camera.distortion[1:])
    corners = pose.apply(TARGET.corners()[:, :2])
    assert np.max(np.linalg.norm(wrong.project(corners) - camera.project(corners), axis=1)) < 0.08
    z, exact_error, _ = _z_scores(image, wrong, pose, scene.settings, scene.texels_per_square)
    assert np.sqrt(np.mean(z**2)) > 1.2 and exact_error > 1e-6


def test_the_tilt_is_rendered():
    """The render of the tilted lens fails against the oracle of the same lens with τx = τy = 0 (the tilt
    moves the board's corners by up to 1 px here, ~0 near the principal point): the sensor does not drop
    the last two coefficients."""
    camera, pose = CAMERAS["opencv tilted sensor"]
    scene, image = renders_cache(camera, pose)
    untilted = replace(camera, distortion=camera.distortion[:12])
    corners = pose.apply(TARGET.corners()[:, :2])
    assert np.max(np.linalg.norm(untilted.project(corners) - camera.project(corners), axis=1)) > 0.9
    z, exact_error, _ = _z_scores(image, untilted, pose, scene.settings, scene.texels_per_square)
    assert np.sqrt(np.mean(z**2)) > 10.0 and exact_error > 0.1


@pytest.mark.parametrize("distortion", [OPENCV, TILTED], ids=["opencv", "opencv tilted"])
def test_scalar_rgb_renders_the_distortion_too(distortion):
    camera = Camera(100.0, 100.0, 39.5, 29.5, 80, 60, distortion)
    pose = Pose(matrix_from_rotation_vector([0.4, -0.2, 0.3]), [1.0, -2.0, 300.0])
    settings = RenderSettings(spp=16)
    scene = CheckerScene(camera, TARGET, settings, variant="scalar_rgb")
    assert scene.newton_steps[0] == 0  # every Newton step in float64 there
    z, exact_error, mixed = _z_scores(scene.render(pose, seed=2), camera, pose, settings, scene.texels_per_square)
    assert mixed > 20 and exact_error < 1e-6 and np.sqrt(np.mean(z**2)) < 1.0


@pytest.mark.parametrize("arrays", ["numpy", "Dr.Jit"])
@pytest.mark.parametrize("name", ["opencv rational, fx ≠ fy", "opencv thin prism", "fisheye", "opencv tilted sensor"])
def test_the_sensors_newton_meets_the_tolerance_over_the_image(name, arrays):
    """The sensor's iteration at the step counts the scene chose, on 20 000 random points of the image —
    run on numpy (as the scene's check runs it) and on Dr.Jit's arrays (as the sensor runs it) — against
    checkerpose.distortion.undistort (itself tested against cv2.undistortPoints)."""
    camera, _ = CAMERAS[name]
    rng = np.random.default_rng(7)
    pixels = rng.uniform([-0.5, -0.5], [camera.width - 0.5, camera.height - 0.5], (20_000, 2))
    xd = camera.normalise(pixels)
    exact, ok = lens.undistort(xd, camera.distortion, camera.model)
    assert ok.all()
    coefficients = lens_parameters(camera)
    steps = newton_steps(camera)
    assert steps[1] == 1  # float32 steps, then one in float64
    terms = len(camera.distortion)
    if arrays == "numpy":
        x, y, z = undistort_newton(
            xd[:, 0], xd[:, 1], (np.float32(coefficients), coefficients), camera.model, terms, steps
        )
    else:
        import drjit as dr

        mi = use_variant(choose_variant())
        if mi.variant().startswith("scalar"):
            pytest.skip("no JIT variant here")
        c32, c64 = [dr.opaque(mi.Float, c) for c in coefficients], [dr.opaque(mi.Float64, c) for c in coefficients]
        result = undistort_newton(
            mi.Float64(xd[:, 0]), mi.Float64(xd[:, 1]), (c32, c64), camera.model, terms, steps, array_ops(mi)
        )
        x, y, z = (np.array(value, dtype=np.float64) for value in result)
    ideal = np.column_stack([x / z, y / z])  # fisheye: (sin θ x_d / r_d) / cos θ = tan θ · x_d / r_d, the same
    assert np.max(np.abs(ideal - exact)) <= lens.TOLERANCE


def test_truth_is_opencvs_projection_and_names_the_lens(tmp_path):
    for k, name in enumerate(("opencv rational, fx ≠ fy", "fisheye", "opencv tilted sensor")):
        camera, pose = CAMERAS[name]
        scene = CheckerScene(camera, TARGET, RenderSettings(spp=4))
        truth = photograph(scene, pose, SensorModel(), seed=1, out_dir=tmp_path, item_id=f"item{k}")
        document = json.loads((tmp_path / f"item{k}.json").read_text())
        assert len(document["dist"]) == len(camera.distortion)  # the tilted lens: all 14, τx and τy last
        assert document["dist"] == list(camera.distortion) and document["camera_model"] == camera.model
        object_points = np.array(document["object_points"])
        if camera.model == "opencv":
            expected, _ = cv2.projectPoints(object_points, pose.rvec, pose.t, camera.K, np.array(document["dist"]))
        else:
            expected, _ = cv2.fisheye.projectPoints(
                object_points.reshape(-1, 1, 3), pose.rvec, pose.t, camera.K, np.array(document["dist"])
            )
        np.testing.assert_allclose(document["corners"], expected.reshape(-1, 2), atol=1e-9, rtol=0)
        np.testing.assert_allclose(truth["corners"], document["corners"], atol=0, rtol=0)
    plain = ground_truth(CAMERAS["fisheye"][0].pinhole, TARGET, POSE_B)  # no lens: neither key
    assert "dist" not in plain and "camera_model" not in plain


def test_the_window_holds_the_curved_outline():
    """Barrel distortion bows the board's edges outwards past its corners: the window from the four
    corners alone would cut the board, the window from the curved outline holds all of it."""
    camera = Camera(400.0, 400.0, 159.5, 119.5, 320, 240, (-0.35, 0.12, 0.0, 0.0, -0.02))
    pose = Pose(np.eye(3), [0.0, 0.0, 160.0])  # fronto-parallel: the edges are straight without the lens
    exact = oracle_image(camera, TARGET, pose, 0.05, 0.85, 0.2, 2)
    drawn = exact != 0.2
    x, y, w, h = target_window(camera, TARGET, pose, 0)
    inside = np.zeros_like(drawn)
    inside[y : y + h, x : x + w] = True
    assert drawn.any() and not (drawn & ~inside).any()
    corners = camera.project(pose.apply(np.array([[-48.0, -42.0], [48.0, -42.0], [48.0, 42.0], [-48.0, 42.0]])))
    x0, y0 = np.floor(corners.min(axis=0) + 0.5).astype(int)
    x1, y1 = np.floor(corners.max(axis=0) + 0.5).astype(int)
    corner_box = np.zeros_like(drawn)
    corner_box[y0 : y1 + 1, x0 : x1 + 1] = True
    assert (drawn & ~corner_box).sum() > 50


def test_classic_finds_the_corners_of_a_distorted_render_within_0_05_px():
    """Noise-free 640 × 480 renders through a moderate barrel lens (f = 600 px, k1 = −0.25: the corners
    moved up to 6–9 px by it): checkerpose.detect's classic detector lands on cv2.projectPoints' corners
    within 0.05 px RMS."""
    camera = Camera(600.0, 600.0, 321.5, 238.0, 640, 480, (-0.25, 0.08, 0.0005, -0.0004, -0.01))
    target = Target(9, 8, 20.0, 10.0)
    scene = CheckerScene(camera, target, RenderSettings(spp=64))
    errors = []
    for k, (rvec, t) in enumerate([([0.3, -0.25, 0.1], [5.0, 25.0, 265.0]), ([-0.2, 0.4, -0.3], [-10.0, 12.0, 285.0])]):
        pose = Pose.from_rvec(rvec, t)
        truth = camera.project(pose.apply(target.corners()[:, :2]))
        assert np.max(np.linalg.norm(truth - camera.pinhole.project(pose.apply(target.corners()[:, :2])), axis=1)) > 5
        detection = classic(scene.render(pose, seed=k), target)
        assert detection.status == "ok", detection.reason
        errors.append(detection.corners - truth)
    rms = np.sqrt(np.mean(np.sum(np.concatenate(errors) ** 2, axis=1)))
    assert rms <= 0.05, rms


@pytest.mark.parametrize(
    "build, message",
    [
        # f = 400 px on 640 × 480: the image corners at 1.0 (normalised), past the fold of k1 = −0.4 (0.61)
        (
            lambda: CheckerScene(Camera(400.0, 400.0, 319.5, 239.5, 640, 480, (-0.4, 0.0, 0.0, 0.0)), TARGET),
            r"inverted over the 640×480 image, found the opencv distortion \[-0.4, 0.0, 0.0, 0.0\]",
        ),
        (
            lambda: CheckerScene(
                Camera(400.0, 400.0, 159.5, 119.5, 320, 240, OPENCV), TARGET, RenderSettings(aperture_radius_mm=2.0)
            ),
            "a thin lens with distortion is not rendered",
        ),
    ],
)
def test_lenses_that_cannot_be_rendered_are_refused_naming_the_coefficients(build, message):
    with pytest.raises(ValueError, match=message):
        build()


def test_a_target_seen_past_the_fold_of_the_lens_is_refused(tmp_path):
    """k1 = −0.4 folds at r = 0.91 (r_d = 0.61); the 320 × 240 image (r_d ≤ 0.5) is inside the fold, but a
    target at r ≈ 1.2–1.5 projects by the model to r_d ≈ 0.13–0.52, much of it inside the image, where
    the photograph shows the background: its truth would be wrong, so it is refused before anything is
    written."""
    camera = Camera(400.0, 400.0, 159.5, 119.5, 320, 240, (-0.4, 0.0, 0.0, 0.0))
    scene = CheckerScene(camera, TARGET, RenderSettings(spp=4))
    pose = Pose(np.eye(3), [405.0, 0.0, 300.0])
    u = camera.project(pose.apply(TARGET.corners()[:, :2]))[:, 0]
    assert np.sum(u < 319.5) >= 10  # by the model, many of its corners are in view
    with pytest.raises(ValueError, match=r"past a fold of the opencv distortion \[-0.4, 0.0, 0.0, 0.0\]"):
        photograph(scene, pose, SensorModel(), seed=0, out_dir=tmp_path, item_id="fold")
    assert not list(tmp_path.iterdir())


# f = 800 px on 640 × 480 with k1 = −0.35: the image (r_d ≤ 0.5) is inside the fold at r = 0.98 (r_d = 0.65),
# but a 9 × 8 board of 20 mm squares at (70, 0, 150) mm reaches r ≈ 1.3 on the right, past it
FOLD_CAMERA = Camera(800.0, 800.0, 319.5, 239.5, 640, 480, (-0.35, 0.0, 0.0, 0.0))
FOLD_TARGET = Target(9, 8, 20.0, 20.0)


def _truth_document(camera: Camera, target: Target, pose: Pose) -> dict:
    """A truth document built by hand (not by ground_truth): the keys checkerpose.truth reads."""
    return {
        "schema": "checkerpose.truth/1",
        "K": camera.K.tolist(),
        "width": camera.width,
        "height": camera.height,
        "R": pose.R.tolist(),
        "t": pose.t.tolist(),
        "target": target.to_dict(),
        "corners": camera.project(pose.apply(target.corners()[:, :2])).tolist(),
        "image": "x.png",
        "dist": list(camera.distortion),
        "camera_model": camera.model,
    }


def test_a_corner_past_the_fold_outside_the_image_is_refused_before_anything_is_written(tmp_path):
    """Regression: two corners of this board lie past the lens's fold, both outside the image (by the model
    at u ≈ 797 px, their pinhole pixels at u ≈ 1066 px), where the check of points in the image does not look;
    run refuses such a truth ("2 of 56 past a fold"), so the renderer must not write it."""
    pose = Pose(np.eye(3), [70.0, 0.0, 150.0])
    with pytest.raises(TruthError, match="2 of 56 past a fold"):
        parse_truth(_truth_document(FOLD_CAMERA, FOLD_TARGET, pose), "item.json")
    message = r"opencv distortion \[-0.35, 0.0, 0.0, 0.0\] .*found 2 of 56 past a fold of the model"
    with pytest.raises(ValueError, match=message):
        ground_truth(FOLD_CAMERA, FOLD_TARGET, pose)
    scene = CheckerScene(FOLD_CAMERA, FOLD_TARGET, RenderSettings(spp=1))
    with pytest.raises(ValueError, match=message):
        photograph(scene, pose, SensorModel(), seed=0, out_dir=tmp_path, item_id="fold")
    assert not list(tmp_path.iterdir())


def test_the_renderer_and_run_agree_on_which_corners_are_past_a_fold(monkeypatch):
    """On a grid of 245 poses (translations and tilts, some boards wholly in the lens's principal branch,
    some reaching past its fold), the renderer's corner check refuses exactly the poses whose hand-built truth
    checkerpose.truth.parse_truth refuses, and a pose ground_truth writes is one parse_truth reads.

    The lens over the whole image does not depend on the pose: parse_truth's check of it (lens_fold_reason,
    pure in the camera) is memoised here, so it runs once for this camera, not once per pose (its answer, none:
    the image r_d ≤ 0.5 is inside the fold at r_d = 0.65); every per-pose check runs at every pose."""
    memoised = functools.cache(truth.lens_fold_reason)
    monkeypatch.setattr(truth, "lens_fold_reason", memoised)
    assert truth.lens_fold_reason(FOLD_CAMERA) == ""
    refused_by = {"render": [], "run": []}
    for x in np.linspace(0.0, 120.0, 7):
        for y in np.linspace(-60.0, 60.0, 5):
            for tilt in np.radians([-30.0, 0.0, 20.0, 35.0, 50.0, 60.0, 70.0]):
                pose = Pose(matrix_from_rotation_vector([0.0, tilt, 0.0]), [x, y, 150.0])
                try:
                    check_corners_in_lens(FOLD_CAMERA, FOLD_TARGET, pose)
                    refused_by["render"].append(False)
                except ValueError as error:
                    assert "past a fold of the model" in str(error)
                    refused_by["render"].append(True)
                try:
                    parse_truth(_truth_document(FOLD_CAMERA, FOLD_TARGET, pose), "item.json")
                    refused_by["run"].append(False)
                except TruthError as error:
                    assert "past a fold" in str(error)
                    refused_by["run"].append(True)
                    continue
                ground_truth(FOLD_CAMERA, FOLD_TARGET, pose)  # check_board_in_lens may refuse more, never less
    render, run = np.array(refused_by["render"]), np.array(refused_by["run"])
    assert memoised.cache_info().misses == 1  # every truth's camera is FOLD_CAMERA
    assert 20 < run.sum() < len(run) - 20  # both outcomes, many times each
    np.testing.assert_array_equal(render, run)
