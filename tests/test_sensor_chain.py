"""The sensor chain (vignetting, Bayer mosaic, demosaicing, tone curve, JPEG) against independent references."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from checkerpose import Camera, Pose, Target
from checkerpose.io import ExistingFileError
from checkerpose.render import CheckerScene, RenderSettings
from checkerpose.render.output import item_paths, photograph
from checkerpose.render.sensor import SensorModel, srgb_encode

CAMERA = Camera(150.0, 150.0, 83.25, 57.5, 160, 120)
GAINS = (0.55, 1.0, 0.45)
# 2×2 tiles by hand: row 0 then row 1, from the top-left pixel
TILES = {"RGGB": [["R", "G"], ["G", "B"]], "BGGR": [["B", "G"], ["G", "R"]], "GRBG": [["G", "R"], ["B", "G"]],
         "GBRG": [["G", "B"], ["R", "G"]]}  # fmt: skip
# OpenCV's codes for each tile (its names are those of the second row's second and third pixels),
# each checked below on a mosaic of known colours before it is used as a reference
OPENCV_BILINEAR = {"RGGB": cv2.COLOR_BayerBG2BGR, "BGGR": cv2.COLOR_BayerRG2BGR, "GRBG": cv2.COLOR_BayerGB2BGR,
                   "GBRG": cv2.COLOR_BayerGR2BGR}  # fmt: skip
OPENCV_EDGE_AWARE = {"RGGB": cv2.COLOR_BayerBG2BGR_EA, "BGGR": cv2.COLOR_BayerRG2BGR_EA,
                     "GRBG": cv2.COLOR_BayerGB2BGR_EA, "GBRG": cv2.COLOR_BayerGR2BGR_EA}  # fmt: skip


def _radiance(seed: int = 0, shape=(120, 160)) -> np.ndarray:
    """A smooth grey scene with structure, radiance in [0.05, 0.95]."""
    rng = np.random.default_rng(seed)
    return np.clip(gaussian_filter(rng.uniform(0.0, 1.0, shape), 3.0) * 3 - 1.0, 0.05, 0.95)


def _reference_chain(radiance, seed, sigma, exposure, full_well, read_noise, bits):
    """The documented chain, step by step: PSF, exposure, Poisson, read noise, quantisation."""
    signal = np.asarray(radiance, dtype=np.float64)
    if sigma > 0:
        signal = gaussian_filter(signal, sigma, mode="nearest")
    signal = np.maximum(signal * exposure, 0.0)
    if full_well is not None:
        rng = np.random.default_rng(seed)
        electrons = rng.poisson(signal * full_well).astype(np.float64)
        if read_noise > 0:
            electrons = electrons + rng.normal(0.0, read_noise, size=electrons.shape)
        signal = electrons / full_well
    top = 2**bits - 1
    return np.clip(np.rint(signal * top), 0, top).astype(np.uint16)


@pytest.mark.parametrize(
    "noise, blur, bits, exposure", [("none", "none", 16, 1.0), ("low", 1.5, 12, 0.8), ("high", 0.7, 8, 1.3)]
)
def test_the_default_chain_is_the_documented_one_bit_for_bit(noise, blur, bits, exposure):
    full_well, read = {"none": (None, 0.0), "low": (20_000.0, 5.0), "high": (5_000.0, 20.0)}[noise]
    sigma = 0.0 if blur == "none" else blur
    radiance = _radiance(1)
    sensor = SensorModel.from_names(noise, blur, bits=bits, exposure=exposure)
    expected = _reference_chain(radiance, 42, sigma, exposure, full_well, read, bits)
    np.testing.assert_array_equal(sensor.apply(radiance, 42), expected)
    np.testing.assert_array_equal(sensor.apply(radiance, 42, camera=CAMERA), expected)
    developed = sensor.develop(radiance, 42)
    np.testing.assert_array_equal(developed.raw, expected)
    assert developed.colour is None and developed.jpeg is None and developed.image_bits == bits


def test_cos4_vignetting_is_the_cosine_of_the_off_axis_angle_to_the_fourth():
    radiance = np.full((120, 160), 0.8)
    raw = SensorModel(vignetting="cos4").apply(radiance, 0, camera=CAMERA)
    for u, v in [(0, 0), (159, 119), (83, 57), (120, 10), (5, 100)]:
        theta = np.arctan(np.hypot((u - CAMERA.cx) / CAMERA.fx, (v - CAMERA.cy) / CAMERA.fy))
        assert raw[v, u] == np.rint(0.8 * np.cos(theta) ** 4 * 65535), (u, v)
    # at the corner farthest from the principal point (0, 119) the falloff is 1 − a, on top of cos⁴
    raw = SensorModel(vignetting="cos4", vignetting_falloff=0.3).apply(radiance, 0, camera=CAMERA)
    theta = np.arctan(np.hypot(CAMERA.cx / CAMERA.fx, (119 - CAMERA.cy) / CAMERA.fy))
    assert raw[119, 0] == np.rint(0.8 * np.cos(theta) ** 4 * 0.7 * 65535)
    # half-way to the corner along the same line the falloff is 1 − a/4 (it is quadratic in the radius)
    centred = Camera(150.0, 150.0, 80.0, 60.0, 161, 121)
    falloff_only = SensorModel(vignetting_falloff=0.3).apply(np.full((121, 161), 0.8), 0, camera=centred)
    assert falloff_only[60, 80] == np.rint(0.8 * 65535) and falloff_only[0, 0] == np.rint(0.8 * 0.7 * 65535)
    assert falloff_only[30, 40] == np.rint(0.8 * (1 - 0.3 / 4) * 65535)


def test_cos4_vignetting_of_a_distorted_camera_takes_the_angle_of_the_undistorted_ray():
    camera = Camera(150.0, 150.0, 83.25, 57.5, 160, 120, distortion=(-0.25, 0.08, 0.001, -0.002, 0.0))
    raw = SensorModel(vignetting="cos4").apply(np.full((120, 160), 0.8), 0, camera=camera)
    corners = np.array([[[0.0, 0.0]], [[159.0, 119.0]], [[120.0, 10.0]], [[5.0, 100.0]]])
    ideal = cv2.undistortPoints(corners, camera.K, camera.dist, criteria=(cv2.TERM_CRITERIA_COUNT, 200, 0))[:, 0]
    for (u, v), (x, y) in zip(corners[:, 0].astype(int), ideal, strict=True):
        assert abs(int(raw[v, u]) - 0.8 * 65535 / (1 + x * x + y * y) ** 2) <= 0.5 + 1e-6 * 65535, (u, v)
    pinhole = SensorModel(vignetting="cos4").apply(np.full((120, 160), 0.8), 0, camera=camera.pinhole)
    assert pinhole[0, 0] - raw[0, 0] > 100  # barrel distortion: the corner's ray is farther off axis


@pytest.mark.parametrize("pattern", sorted(TILES))
def test_the_mosaic_is_the_hand_built_tile(pattern):
    radiance = np.full((120, 160), 0.6)
    raw = SensorModel(bayer=pattern, bayer_gains=GAINS).develop(radiance, 0).raw
    gain = dict(zip("RGB", GAINS, strict=True))
    tile = np.array([[np.rint(0.6 * gain[c] * 65535) for c in row] for row in TILES[pattern]])
    np.testing.assert_array_equal(raw, np.tile(tile, (60, 80)))


@pytest.mark.parametrize("pattern", sorted(TILES))
def test_opencv_codes_demosaic_a_known_colour_back_to_its_channels(pattern):
    """The reference codes (and the model's) on a mosaic built from a constant colour image."""
    colour = {"R": 1000, "G": 20000, "B": 42000}
    mosaic = np.zeros((16, 16), np.uint16)
    for row in range(2):
        for column in range(2):
            mosaic[row::2, column::2] = colour[TILES[pattern][row][column]]
    for code in (OPENCV_BILINEAR[pattern], OPENCV_EDGE_AWARE[pattern]):
        blue, green, red = cv2.demosaicing(mosaic, code)[4:12, 4:12].reshape(-1, 3).T
        assert np.all(blue == 42000) and np.all(green == 20000) and np.all(red == 1000)
    if hasattr(cv2, "COLOR_BayerRGGB2BGR"):  # OpenCV ≥ 4.10 also names the codes by the tile
        assert OPENCV_BILINEAR[pattern] == getattr(cv2, f"COLOR_Bayer{pattern}2BGR")


@pytest.mark.parametrize("method, codes", [("bilinear", OPENCV_BILINEAR), ("edge_aware", OPENCV_EDGE_AWARE)])
@pytest.mark.parametrize("pattern", ["RGGB", "GBRG"])
def test_demosaicing_is_opencv_on_the_same_mosaic_then_white_balance(pattern, method, codes):
    radiance = _radiance(2)
    sensor = SensorModel(bayer=pattern, bayer_gains=GAINS, demosaic=method, full_well_e=20_000.0, read_noise_e=5.0)
    developed = sensor.develop(radiance, 7)
    bgr = cv2.demosaicing(developed.raw, codes[pattern]).astype(np.float64) / 65535
    expected = np.clip(bgr / np.array(GAINS[::-1]), 0, 1)
    np.testing.assert_allclose(developed.colour, expected, rtol=0, atol=1e-12)
    grey = cv2.cvtColor(expected.astype(np.float32), cv2.COLOR_BGR2GRAY).astype(np.float64)  # Rec. 601
    assert np.abs(developed.image.astype(np.float64) - grey * 65535).max() <= 0.5 + 65535 * 1e-6
    # white balance makes a grey scene grey again: the channels agree away from edges, to the noise
    interior = (slice(8, -8), slice(8, -8))
    spread = developed.colour[interior].max(axis=2) - developed.colour[interior].min(axis=2)
    assert np.median(spread) < 0.02
    # and the grey image is the radiance, to the noise and the demosaicing's smoothing
    assert np.sqrt(np.mean((developed.image[interior] / 65535 - radiance[interior]) ** 2)) < 0.01


def test_a_swapped_pattern_would_be_seen_as_colour():
    """The white-balance check above can fail: demosaicing RGGB data as BGGR tints a grey scene."""
    radiance = np.full((32, 32), 0.5)
    raw = SensorModel(bayer="RGGB", bayer_gains=GAINS).develop(radiance, 0).raw
    wrong = SensorModel(bayer="BGGR", bayer_gains=GAINS)._colour(raw)[0]
    assert np.abs(wrong[8:-8, 8:-8, 0] - wrong[8:-8, 8:-8, 2]).min() > 0.1


def test_srgb_curve_is_the_published_piecewise_formula():
    # IEC 61966-2-1: 12.92 L below 0.0031308, 1.055 L^(1/2.4) − 0.055 above; values worked out by hand
    linear = np.array([0.0, 0.001, 0.0031308, 0.18, 0.21404114, 0.5, 1.0])
    encoded = np.array([0.0, 0.01292, 0.0404499, 0.4613561, 0.5, 0.7353570, 1.0])
    np.testing.assert_allclose(srgb_encode(linear), encoded, atol=2e-7)
    radiance = _radiance(3)
    sensor = SensorModel(tone="srgb", bits=12)
    raw = sensor.develop(radiance, 0).raw
    expected = np.rint(
        255 * np.where(raw / 4095 <= 0.0031308, 12.92 * raw / 4095, 1.055 * (raw / 4095) ** (1 / 2.4) - 0.055)
    )
    np.testing.assert_array_equal(sensor.apply(radiance, 0), expected)
    assert sensor.image_bits == 8


@pytest.mark.parametrize("quality", [95, 40])
def test_jpeg_is_opencv_s_round_trip(quality):
    radiance = _radiance(4)
    plain = SensorModel(tone="srgb", full_well_e=20_000.0, read_noise_e=5.0, bayer="GRBG").apply(radiance, 5)
    sensor = SensorModel(tone="srgb", full_well_e=20_000.0, read_noise_e=5.0, bayer="GRBG", jpeg_quality=quality)
    developed = sensor.develop(radiance, 5)
    _, encoded = cv2.imencode(".jpg", plain.astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, quality])
    expected = cv2.imdecode(encoded, cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(developed.image, expected)
    np.testing.assert_array_equal(cv2.imdecode(np.frombuffer(developed.jpeg, np.uint8), cv2.IMREAD_UNCHANGED), expected)
    psnr = 10 * np.log10(255**2 / np.mean((developed.image.astype(float) - plain) ** 2))
    assert psnr > (40.0 if quality == 95 else 30.0)  # a smooth image: JPEG is close, and closer at high quality
    assert not np.array_equal(developed.image, plain)  # … but not lossless


QUALITY = "expected jpeg_quality to be an integer in [0, 100] (0: no JPEG), found "


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"bayer": "RGBG"}, "expected bayer in ['none', 'RGGB', 'BGGR', 'GRBG', 'GBRG'], found 'RGBG'"),
        ({"demosaic": "vng"}, "expected demosaic in ['bilinear', 'edge_aware'], found 'vng'"),
        ({"tone": "gamma"}, "expected tone in ['linear', 'srgb'], found 'gamma'"),
        ({"vignetting": "cos3"}, "expected vignetting in ['none', 'cos4'], found 'cos3'"),
        ({"vignetting_falloff": 1.0}, "expected vignetting_falloff in [0, 1)"),
        ({"vignetting_falloff": -0.1}, "expected vignetting_falloff in [0, 1)"),
        ({"vignetting_falloff": "big"}, "expected vignetting_falloff to be a number, found 'big'"),
        ({"bayer_gains": (1.0, 1.0)}, "expected bayer_gains to be three positive finite numbers"),
        ({"bayer_gains": (1.0, 0.0, 1.0)}, "expected bayer_gains to be three positive finite numbers"),
        ({"jpeg_quality": -1, "tone": "srgb"}, QUALITY + "-1"),
        ({"jpeg_quality": 101, "tone": "srgb"}, QUALITY + "101"),
        ({"jpeg_quality": 50.5, "tone": "srgb"}, QUALITY + "50.5"),
        ({"jpeg_quality": True, "tone": "srgb"}, QUALITY + "True"),
        ({"jpeg_quality": 90}, "expected jpeg_quality 0 with a 16-bit sensor image (JPEG holds 8 bits"),
    ],
)  # fmt: skip
def test_bad_values_name_the_field(fields, message):
    with pytest.raises(ValueError) as error:
        SensorModel(**fields)
    assert message in str(error.value)


def test_vignetting_needs_the_camera_of_the_image():
    with pytest.raises(ValueError, match=r"expected the camera's intrinsics \(fx, fy, cx, cy\) for vignetting 'cos4'"):
        SensorModel(vignetting="cos4").apply(np.ones((120, 160)), 0)
    with pytest.raises(ValueError, match="expected a radiance image of the camera's size 120×160"):
        SensorModel(vignetting="cos4").apply(np.ones((100, 160)), 0, camera=CAMERA)


def test_to_dict_records_every_field():
    sensor = SensorModel(bayer="BGGR", tone="srgb", jpeg_quality=80, vignetting="cos4", vignetting_falloff=0.2)
    recorded = sensor.to_dict()
    assert set(recorded) == set(SensorModel.__dataclass_fields__)
    assert json.loads(json.dumps(recorded)) == recorded | {"bayer_gains": list(GAINS)}
    assert SensorModel(**recorded) == sensor


def test_photograph_writes_the_raw_mosaic_and_the_jpeg(tmp_path):
    camera = Camera(300.0, 300.0, 79.5, 59.5, 160, 120)
    scene = CheckerScene(camera, Target(7, 6, 12.0, 6.0), RenderSettings(spp=16))
    pose = Pose(np.eye(3), [1.0, -2.0, 300.0])
    sensor = SensorModel(bayer="RGGB", tone="srgb", jpeg_quality=90, vignetting="cos4", full_well_e=20_000.0)
    truth = photograph(scene, pose, sensor, seed=3, out_dir=tmp_path, item_id="c1")
    paths = item_paths(tmp_path, "c1", "png", sensor)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in paths.values())
    assert (truth["image"], truth["raw_image"]) == ("c1.jpg", "c1_raw.png")
    assert truth["sensor"]["bayer"] == "RGGB" and truth["sensor"]["format"] == "jpeg" and truth["motion"] is None
    assert json.loads((tmp_path / "c1.json").read_text())["raw_image"] == "c1_raw.png"
    # the files are the chain's stages: the same seed streams as photograph draws
    render_stream, noise_stream = np.random.SeedSequence(3).spawn(2)
    radiance = scene.render(pose, seed=int(render_stream.generate_state(1)[0]))
    developed = sensor.develop(radiance, noise_stream, camera=camera)
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "c1.jpg"), cv2.IMREAD_UNCHANGED), developed.image)
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "c1_raw.png"), cv2.IMREAD_UNCHANGED), developed.raw)
    with pytest.raises(ExistingFileError, match=r"c1_raw\.png"):
        photograph(scene, pose, sensor, seed=3, out_dir=tmp_path, item_id="c1")
    photograph(scene, pose, sensor, seed=4, out_dir=tmp_path, item_id="c1", force=True)
    with pytest.raises(ValueError, match="expected sensor_format 'png' with jpeg_quality 90"):
        photograph(scene, pose, sensor, seed=3, out_dir=tmp_path, item_id="c2", sensor_format="exr")
    assert item_paths(tmp_path, "c3") == {
        "radiance": tmp_path / "c3.exr",
        "image": tmp_path / "c3.png",
        "truth": tmp_path / "c3.json",
    }
