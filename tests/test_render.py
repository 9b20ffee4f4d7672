"""The renderer against the exact analytic oracle, the detectors, the noise model, and bad input."""

from __future__ import annotations

import hashlib
import json

import cv2
import numpy as np
import pytest

from checkerpose import Camera, Pose, Target
from checkerpose.render import CheckerScene, RenderSettings
from checkerpose.render.oracle import oracle_image
from checkerpose.render.output import photograph, read_exr
from checkerpose.render.sensor import SensorModel
from checkerpose.render.texture import target_texture, texture_shape
from checkerpose.rotations import matrix_from_rotation_vector

CAMERA = Camera(400.0, 400.0, 159.5, 119.5, 320, 240)
TARGET = Target(7, 6, 12.0, 6.0)
SPP = 64


@pytest.mark.parametrize(
    "target, k, shape",
    [
        # margin = one square at k = 1: (8 + 2) × (9 + 2) texels
        (Target(9, 8, 20.0, 20.0), 1, (10, 11)),
        # margin = a quarter square: k = 4, one texel of quiet zone: 8·4 + 2 by 9·4 + 2
        (Target(9, 8, 20.0, 5.0), 4, (34, 38)),
        # margin = 1.5 squares: k = 2, three texels: 6·2 + 6 by 7·2 + 6
        (Target(7, 6, 12.0, 18.0), 2, (18, 20)),
        # no quiet zone: the squares alone
        (Target(5, 4, 10.0, 0.0), 1, (4, 5)),
    ],
)
def test_texture_shape_is_the_shape_of_the_texture_built(target, k, shape):
    texture, texel_mm = target_texture(target)
    assert texture_shape(target) == texture.shape == shape
    assert texel_mm == target.square_mm / k
    # an explicit k scales every count by it, as the texture built with that k
    assert texture_shape(target, 3 * k) == target_texture(target, 3 * k)[0].shape == (3 * shape[0], 3 * shape[1])


@pytest.fixture(scope="module")
def scene():
    return CheckerScene(CAMERA, TARGET, RenderSettings(spp=SPP))


def _oracle(camera, pose, settings, scene, squared=False):
    dark, white, background = settings.radiances
    if squared:
        dark, white, background = dark**2, white**2, background**2
    return oracle_image(camera, TARGET, pose, dark, white, background, scene.texels_per_square)


def _z_scores(image, camera, pose, settings, scene):
    """(render − oracle) in units of the expected sampling error, and the error of unmixed pixels.

    For one uniformly random sample in a pixel the radiance variance is E[L²] − E[L]², both exact
    from the oracle; n samples divide it by n, and stratified sampling only lowers it. A sliver
    thinner than 1/n of a pixel is hit by one sample or none, so the scale also allows one
    sample's worth, (L_max − L_min)/n.
    """
    mean = _oracle(camera, pose, settings, scene)
    second = _oracle(camera, pose, settings, scene, squared=True)
    variance = np.clip(second - mean**2, 0, None) / settings.spp
    mixed = variance > 1e-12
    dark, white, background = settings.radiances
    one_sample = (max(dark, white, background) - min(dark, white, background)) / settings.spp
    scale = np.sqrt(variance[mixed]) + one_sample / 6.0
    difference = image - mean
    return difference[mixed] / scale, np.abs(difference[~mixed]).max(), int(mixed.sum())


POSES = {
    "fronto-parallel": (CAMERA, Pose(np.eye(3), [0.37, -0.21, 300.0])),
    "tilt 60°": (CAMERA, Pose(matrix_from_rotation_vector([np.radians(60), 0, 0]), [5.0, -3.0, 260.0])),
    "rotated about the normal": (
        CAMERA,
        Pose(
            matrix_from_rotation_vector([0.2, -0.3, 0.0]) @ matrix_from_rotation_vector([0, 0, np.radians(37)]),
            [-4.0, 6.0, 300.0],
        ),
    ),
    "off-centre principal point": (
        Camera(400.0, 400.0, 171.25, 108.6, 320, 240),
        Pose(matrix_from_rotation_vector([0.3, 0.4, 0.2]), [8.0, 4.0, 320.0]),
    ),
}


@pytest.mark.parametrize("name", sorted(POSES))
def test_render_agrees_with_the_exact_oracle_pixel_by_pixel(name):
    camera, pose = POSES[name]
    settings = RenderSettings(spp=SPP)
    scene = CheckerScene(camera, TARGET, settings)
    image = scene.render(pose, seed=3)
    z, exact_error, mixed = _z_scores(image, camera, pose, settings, scene)
    assert mixed > 100
    assert exact_error < 1e-6  # pixels fully inside one region: no sampling error at all
    assert np.sqrt(np.mean(z**2)) < 1.0  # stratified sampling is below the i.i.d. noise …
    assert np.max(np.abs(z)) < 6.0  # … in every pixel
    assert abs(np.mean(z)) < 4.0 / np.sqrt(len(z))  # and unbiased


def test_pixels_inside_one_region_are_exactly_its_radiance_at_121_spp():
    """Each pixel sums its samples in float64, so 121 samples of one radiance L average to L itself —
    Mitsuba's float32 film rounds the running sum (121·L needs 31 bits) and misses it by an ulp."""
    camera, pose = POSES["tilt 60°"]
    settings = RenderSettings(spp=121)
    scene = CheckerScene(camera, TARGET, settings)
    image = scene.render(pose, seed=6)
    mean = _oracle(camera, pose, settings, scene)
    second = _oracle(camera, pose, settings, scene, squared=True)
    x, y, w, h = scene.window(pose)
    inside = np.zeros_like(mean, dtype=bool)
    inside[y : y + h, x : x + w] = (second - mean**2)[y : y + h, x : x + w] < 1e-12  # one region, in the window
    assert inside.sum() > 1000
    assert np.array_equal(image[inside], mean[inside].astype(np.float32))


def test_crop_window_changes_nothing_but_the_time(scene):
    pose = POSES["tilt 60°"][1]
    cropped = scene.render(pose, seed=4)
    window = scene.window(pose)
    assert window[2] < CAMERA.width and window[3] < CAMERA.height  # really a window
    full_scene = CheckerScene(CAMERA, TARGET, RenderSettings(spp=SPP, crop=False))
    full = full_scene.render(pose, seed=4)
    z, exact_error, _ = _z_scores(cropped, CAMERA, pose, scene.settings, scene)
    assert exact_error < 1e-6 and np.sqrt(np.mean(z**2)) < 1.0
    np.testing.assert_allclose(cropped, full, atol=6 * 0.8 / np.sqrt(SPP))
    x, y, w, h = window
    outside = np.ones_like(cropped, dtype=bool)
    outside[y : y + h, x : x + w] = False
    assert np.all(cropped[outside] == np.float32(scene.settings.background))


@pytest.fixture(scope="module")
def rotated_render(scene):
    """The module's scene rendered at the pose rotated about the normal (seed 5), once for the tests below."""
    return scene.render(POSES["rotated about the normal"][1], seed=5)


@pytest.mark.parametrize(
    "mistake", ["half-pixel shift in u", "half-pixel shift in v", "flipped x axis", "flipped y axis"]
)
def test_the_oracle_catches_a_mapping_mistake(scene, rotated_render, mistake):
    pose = POSES["rotated about the normal"][1]
    image = rotated_render
    camera = CAMERA
    if mistake == "half-pixel shift in u":
        camera = Camera(CAMERA.fx, CAMERA.fy, CAMERA.cx + 0.5, CAMERA.cy, CAMERA.width, CAMERA.height)
    elif mistake == "half-pixel shift in v":
        camera = Camera(CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy + 0.5, CAMERA.width, CAMERA.height)
    elif mistake == "flipped x axis":  # the scene mirrored in the camera's y–z plane
        pose = Pose(np.diag([-1.0, 1.0, 1.0]) @ pose.R @ np.diag([-1.0, 1.0, 1.0]), pose.t * [-1, 1, 1])
    else:  # mirrored in the x–z plane
        pose = Pose(np.diag([1.0, -1.0, 1.0]) @ pose.R @ np.diag([1.0, -1.0, 1.0]), pose.t * [1, -1, 1])
    z, exact_error, _ = _z_scores(image, camera, pose, scene.settings, scene)
    assert np.sqrt(np.mean(z**2)) > 3.0 or exact_error > 0.1


def _detector_errors(image8, truth, pattern):
    errors = {}
    found, corners = cv2.findChessboardCornersSB(image8, pattern, flags=cv2.CALIB_CB_ACCURACY)
    assert found
    errors["sb"] = _matched(corners.reshape(-1, 2), truth)
    found, corners = cv2.findChessboardCorners(image8, pattern)
    assert found
    spacing = np.median(np.linalg.norm(np.diff(truth.reshape(pattern[1], pattern[0], 2), axis=1), axis=-1))
    half = max(2, round(spacing / 4))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    corners = cv2.cornerSubPix(image8, corners, (half, half), (-1, -1), criteria)
    errors["cornerSubPix"] = _matched(corners.reshape(-1, 2), truth)
    return errors


def _matched(found, truth):
    """found − truth, each detected corner matched to its nearest true corner (order-free)."""
    nearest = np.argmin(np.linalg.norm(found[:, None] - truth[None], axis=-1), axis=1)
    assert len(set(nearest)) == len(truth)
    return found - truth[nearest]


DETECTOR_POSES = {  # rvec (rad); the target 700 mm away, slightly off-axis
    "fronto-parallel": [0.0, 0.0, 0.0],
    "tilt 29°": [0.5, 0.1, 0.05],
    "tilt 34°": [0.6, 0.0, 0.0],
    "oblique, rolled": [-0.3, 0.45, 0.3],
}


@pytest.fixture(scope="module")
def detector_biases(tmp_path_factory):
    """{(pose name, detector): (mean bias on the render, mean bias on the exact analytic image)}, px (2,) each.

    Noise-free renders of DETECTOR_POSES (spp 64) and the oracle's image of the same view, both through
    findChessboardCornersSB and findChessboardCorners + cornerSubPix; rendered once for the tests below.
    """
    out_dir = tmp_path_factory.mktemp("detector")
    camera = Camera(800.0, 800.0, 319.5, 239.5, 640, 480)
    target = Target(9, 8, 20.0, 20.0)
    scene = CheckerScene(camera, target, RenderSettings(spp=64))
    k_texels = scene.texels_per_square
    biases = {}
    for k, (name, rvec) in enumerate(DETECTOR_POSES.items()):
        pose = Pose.from_rvec(rvec, [3.0, -2.0, 700.0])
        truth = photograph(scene, pose, SensorModel(), seed=k, out_dir=out_dir, item_id=f"d{k}")
        image = cv2.imread(str(out_dir / truth["image"]), cv2.IMREAD_UNCHANGED)
        image8 = np.clip(np.rint(image / 257.0), 0, 255).astype(np.uint8)
        exact = oracle_image(camera, target, pose, 0.05, 0.85, 0.2, k_texels)
        exact8 = np.clip(np.rint(exact * 255.0), 0, 255).astype(np.uint8)
        corners = np.array(truth["corners"])
        on_render = _detector_errors(image8, corners, target.pattern)
        on_oracle = _detector_errors(exact8, corners, target.pattern)
        for detector, error in on_render.items():
            biases[name, detector] = np.mean(error, axis=0), np.mean(on_oracle[detector], axis=0)
    return biases


DETECTORS = ("sb", "cornerSubPix")


def test_detectors_see_the_render_as_they_see_the_analytic_image(detector_biases):
    """What the renderer answers for: at every pose each detector's bias on the render is its bias on the exact
    analytic image of the view, to 0.01 px per axis."""
    assert detector_biases.keys() == {(name, detector) for name in DETECTOR_POSES for detector in DETECTORS}
    for (name, detector), (bias, bias_exact) in detector_biases.items():
        assert np.all(np.abs(bias - bias_exact) <= 0.01), (detector, name, bias, bias_exact)


SB_OWN_BIAS = (
    "findChessboardCornersSB has a pose-dependent bias of its own (docs/design.md: 0.02–0.07 px): at "
    "the oblique, rolled pose it is 0.07 px on the exact analytic image as well, so the detector, not "
    "the renderer, misses 0.03 px there; strict: passing would mean OpenCV changed — remove the mark"
)


@pytest.mark.parametrize(
    "name, detector",
    [
        pytest.param(name, detector, marks=pytest.mark.xfail(reason=SB_OWN_BIAS, strict=True))
        if (name, detector) == ("oblique, rolled", "sb")
        else (name, detector)
        for name in DETECTOR_POSES
        for detector in DETECTORS
    ],
)
def test_detected_corners_agree_with_the_truth_to_0_03_px(detector_biases, name, detector):
    """Noise-free renders through both OpenCV detectors: mean bias ≤ 0.03 px per axis."""
    bias, _ = detector_biases[name, detector]
    assert np.all(np.abs(bias) <= 0.03), (detector, name, bias)


def test_flat_patch_noise_matches_shot_plus_read_noise():
    level = 0.4
    flat = np.full((512, 512), level, dtype=np.float32)
    for full_well, read, bits in [(20_000.0, 5.0, 16), (5_000.0, 20.0, 12), (2_000.0, 2.0, 16)]:
        noisy = SensorModel(full_well_e=full_well, read_noise_e=read, bits=bits).apply(flat, seed=1).astype(float)
        clean = SensorModel(bits=bits).apply(flat, seed=1).astype(float)
        dn_per_electron = (2**bits - 1) / full_well
        model = np.sqrt((level * full_well + read**2) * dn_per_electron**2 + 1.0 / 12.0)  # + quantisation
        assert np.std(noisy - clean) == pytest.approx(model, rel=0.05)
        assert np.mean(noisy - clean) == pytest.approx(0.0, abs=3 * model / 512)


def test_blur_is_a_gaussian_psf():
    impulse = np.zeros((41, 41), dtype=np.float32)
    impulse[20, 20] = 1.0  # the blurred peak stays far below the full well: no clipping
    blurred = SensorModel(blur_sigma_px=1.5).apply(impulse, seed=0).astype(float)
    _ys, xs = np.mgrid[0:41, 0:41]
    total = blurred.sum()
    variance = np.sum(blurred * (xs - 20) ** 2) / total
    assert np.sqrt(variance) == pytest.approx(1.5, rel=0.02)


def test_same_seed_gives_byte_identical_files(scene, tmp_path):
    pose = POSES["tilt 60°"][1]
    sensor = SensorModel.from_names("low", 1.0)
    digests = []
    for run in ("a", "b", "c"):
        out = tmp_path / run
        photograph(scene, pose, sensor, seed=11 if run != "c" else 12, out_dir=out, item_id="x")
        digests.append({p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(out.iterdir())})
    assert digests[0] == digests[1]
    assert digests[0]["x.png"] != digests[2]["x.png"]


def test_ground_truth_file_and_exr_header(scene, tmp_path):
    pose = POSES["tilt 60°"][1]
    truth = photograph(scene, pose, SensorModel(), seed=1, out_dir=tmp_path, item_id="gt")
    document = json.loads((tmp_path / "gt.json").read_text())
    for key in (
        "K",
        "width",
        "height",
        "R",
        "t",
        "quaternion",
        "target",
        "pattern",
        "object_points",
        "corners",
        "image",
        "radiance",
        "render",
        "sensor",
        "seed",
        "versions",
    ):
        assert key in document
    np.testing.assert_allclose(document["corners"], np.array(truth["corners"]))
    # independent reference: OpenCV's projection of the object points
    expected, _ = cv2.projectPoints(np.array(document["object_points"]), pose.rvec, pose.t, CAMERA.K, None)
    np.testing.assert_allclose(document["corners"], expected.reshape(-1, 2), atol=1e-9)
    radiance, header = read_exr(tmp_path / "gt.exr")
    assert radiance.dtype == np.float32 and radiance.shape == (CAMERA.height, CAMERA.width)
    assert json.loads(header["checkerpose_K"]) == document["K"]
    assert document["versions"]["mitsuba"] and document["versions"]["drjit"]


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: CheckerScene(Camera(400.0, 410.0, 159.5, 119.5, 320, 240), TARGET), "fx = fy"),
        (lambda: CheckerScene(CAMERA, TARGET, variant="llvm_fast"), "unknown variant 'llvm_fast'"),
        (lambda: RenderSettings(spp=0), "spp to be a positive integer, found 0"),
        (lambda: RenderSettings(spp=-4), "spp to be a positive integer"),
        (lambda: SensorModel(read_noise_e=-1.0, full_well_e=100.0), "read_noise_e to be a non-negative"),
        (lambda: SensorModel(bits=10), "bits in"),
        (
            lambda: CheckerScene(
                Camera(400.0, 400.0, 150.0, 119.5, 320, 240), TARGET, RenderSettings(aperture_radius_mm=2.0)
            ),
            "principal point at the image centre",
        ),
    ],
)
def test_bad_settings_are_refused_with_a_clear_message(build, message):
    with pytest.raises(ValueError, match=message):
        build()


@pytest.mark.parametrize(
    "pose, message",
    [
        (Pose(np.eye(3), [0.0, 0.0, -300.0]), "in front of the camera"),
        (Pose(np.eye(3), [5000.0, 0.0, 300.0]), "inside the 320×240 view"),
    ],
)
def test_target_behind_or_outside_is_refused_before_rendering(scene, tmp_path, pose, message):
    with pytest.raises(ValueError, match=message):
        photograph(scene, pose, SensorModel(), seed=0, out_dir=tmp_path, item_id="bad")
    assert not list(tmp_path.iterdir())


def test_existing_item_is_not_overwritten_and_an_interrupted_write_leaves_nothing(scene, tmp_path, monkeypatch):
    pose = POSES["tilt 60°"][1]
    photograph(scene, pose, SensorModel(), seed=0, out_dir=tmp_path, item_id="keep")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    with pytest.raises(FileExistsError, match=r"force=True") as refused:
        photograph(scene, pose, SensorModel(), seed=1, out_dir=tmp_path, item_id="keep")
    assert all(name in str(refused.value) for name in before)  # the message names every file it keeps
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before

    def crash(path, image):
        with open(path, "wb") as stream:
            stream.write(b"half a PNG")
        raise KeyboardInterrupt("power cut")

    monkeypatch.setattr(cv2, "imwrite", crash)
    with pytest.raises(KeyboardInterrupt):
        photograph(scene, pose, SensorModel(), seed=2, out_dir=tmp_path, item_id="cut")
    names = sorted(p.name for p in tmp_path.iterdir())
    assert not any(name.startswith("cut.png") or name.startswith(".") for name in names), names
    assert "cut.json" not in names  # the truth is written last, so an incomplete item has none


def test_environment_lighting_gives_reflectance_times_sky():
    settings = RenderSettings(spp=64, lighting="environment", environment=2.0)
    scene = CheckerScene(CAMERA, TARGET, settings)
    pose = POSES["tilt 60°"][1]
    image = scene.render(pose, seed=1)
    mean = _oracle(CAMERA, pose, settings, scene)
    second = _oracle(CAMERA, pose, settings, scene, squared=True)
    pure = (second - mean**2) < 1e-12
    # inside flat regions the radiance is reflectance × sky (up to the path tracer's noise, averaged)
    for value in (0.05 * 2.0, 0.85 * 2.0, 2.0):
        region = pure & np.isclose(mean, value)
        assert region.sum() > 50
        assert np.mean(image[region]) == pytest.approx(value, rel=0.01)


def test_thin_lens_blurs_edges_but_keeps_the_geometry():
    camera = Camera(400.0, 400.0, 159.5, 119.5, 320, 240)
    pose = POSES["tilt 60°"][1]
    sharp = CheckerScene(camera, TARGET, RenderSettings(spp=64)).render(pose, seed=1)
    blurred = CheckerScene(
        camera, TARGET, RenderSettings(spp=64, aperture_radius_mm=3.0, focus_distance_mm=150.0)
    ).render(pose, seed=1)
    # blur keeps the total variation across an edge but spreads it: the gradient energy drops
    gradient_energy = lambda im: np.mean(np.diff(im, axis=1)[:-1] ** 2 + np.diff(im, axis=0)[:, :-1] ** 2)  # noqa: E731
    assert gradient_energy(blurred) < 0.5 * gradient_energy(sharp)
    assert np.mean(blurred) == pytest.approx(np.mean(sharp), rel=0.01)  # energy stays


def test_scalar_rgb_variant_agrees_with_the_oracle_too():
    camera = Camera(100.0, 100.0, 39.5, 29.5, 80, 60)
    pose = Pose(matrix_from_rotation_vector([0.4, -0.2, 0.3]), [1.0, -2.0, 300.0])
    settings = RenderSettings(spp=16)
    scene = CheckerScene(camera, TARGET, settings, variant="scalar_rgb")
    image = scene.render(pose, seed=2)
    z, exact_error, mixed = _z_scores(image, camera, pose, settings, scene)
    assert mixed > 20 and exact_error < 1e-6 and np.sqrt(np.mean(z**2)) < 1.0


def test_the_variant_is_set_once_per_process_and_again_only_on_a_change(monkeypatch):
    """Scenes of one variant never call mi.set_variant again; a scene renders in its own variant after a
    scene of another was made, and gives the same image as before."""
    import mitsuba as mi

    camera = Camera(100.0, 100.0, 39.5, 29.5, 80, 60)
    pose = Pose(matrix_from_rotation_vector([0.4, -0.2, 0.3]), [1.0, -2.0, 300.0])
    first = CheckerScene(camera, TARGET, RenderSettings(spp=4))
    before = first.render(pose, seed=1)
    calls = []
    real = mi.set_variant
    monkeypatch.setattr(mi, "set_variant", lambda variant: (calls.append(variant), real(variant))[1])
    CheckerScene(camera, TARGET, RenderSettings(spp=4)).render(pose, seed=1)
    assert calls == []
    other = "scalar_rgb" if first.variant != "scalar_rgb" else "llvm_ad_mono"
    if other == "llvm_ad_mono":
        pytest.skip("only scalar_rgb here (no libLLVM ≥ 16): no second variant to switch to")
    CheckerScene(camera, TARGET, RenderSettings(spp=4), variant=other)
    assert calls == [other] and mi.variant() == other
    np.testing.assert_array_equal(first.render(pose, seed=1), before)
    assert calls == [other, first.variant] and mi.variant() == first.variant


def test_missing_llvm_falls_back_to_scalar_rgb_with_one_warning_naming_cause_and_fix(monkeypatch):
    from checkerpose.render import scene as scene_module

    problem = "Dr.Jit found LLVM 15.0.6, and drjit 1.5 aborts on LLVM < 16"
    monkeypatch.setattr(scene_module, "_llvm_problem", lambda: problem)
    with pytest.warns(RuntimeWarning) as caught:
        assert scene_module.choose_variant() == "scalar_rgb"
    assert len(caught) == 1
    message = str(caught[0].message)
    assert "\n" not in message and "LLVM 15.0.6" in message and "libllvm19" in message
    with pytest.raises(ValueError, match=r"llvm_ad_mono' requested, but Dr\.Jit found LLVM 15"):
        scene_module.choose_variant("llvm_ad_mono")
