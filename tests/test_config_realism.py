"""eval/config.py, photographic realism: a lens in [camera], the sensor chain's [sensor] keys, [motion] and
[pipeline] parse into the objects they name; a bad value of each is a ConfigError naming the key, what was
expected and what was found; the digest (and so resuming a dataset) sees every new key."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from test_config import DATASET, MONTECARLO, SUITE  # the hand-written configs of tests/test_config.py

from checkerpose import Camera
from checkerpose.eval import config
from checkerpose.eval.config import ConfigError
from checkerpose.render.motion import MotionBlur


def _load(tmp_path: Path, kind: str, text: str):
    path = tmp_path / "realism.toml"
    path.write_text(text, encoding="utf-8")
    return config.load(kind, path)


def _refusal(tmp_path: Path, kind: str, text: str) -> str:
    """The message of the ConfigError the config ``text`` is refused with."""
    with pytest.raises(ConfigError) as error:
        _load(tmp_path, kind, text)
    return str(error.value)


def _with(text: str, section: str, lines: str) -> str:
    """``text`` with ``lines`` added at the end of ``[section]`` (or a new section at the end)."""
    header = f"[{section}]\n"
    if header not in text:
        return text + header + lines + "\n"
    start = text.index(header) + len(header)
    following = text.find("\n[", start)
    end = len(text) if following < 0 else following + 1
    return text[:end] + lines + "\n" + text[end:]


# --- [camera]: the lens ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "lines, distortion, model",
    [
        ("distortion = [-0.2, 0.05, 0.001, -0.002]", (-0.2, 0.05, 0.001, -0.002), "opencv"),
        ("distortion = [-0.2, 0.05, 0.001, -0.002, 0.01]", (-0.2, 0.05, 0.001, -0.002, 0.01), "opencv"),
        (
            "distortion = [-0.2, 0.05, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0]",
            (-0.2, 0.05, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0),
            "opencv",
        ),
        (
            "distortion = [-0.2, 0.05, 0, 0, 0, 0, 0, 0, 0.001, 0, 0.001, 0]",
            (-0.2, 0.05) + (0.0,) * 6 + (0.001, 0.0, 0.001, 0.0),
            "opencv",
        ),
        ('distortion = [0.05, -0.01, 0.002, 0.0]\nmodel = "fisheye"', (0.05, -0.01, 0.002, 0.0), "fisheye"),
        ('distortion = [0.0, 0.0, 0.0, 0.0]\nmodel = "fisheye"', (0.0, 0.0, 0.0, 0.0), "fisheye"),  # equidistant
        ("distortion = [0, 0, 0, 0, 0]", (), "opencv"),  # no distortion: the pinhole camera
        ('model = "opencv"', (), "opencv"),
    ],
)
def test_a_dataset_camera_takes_opencvs_lens_models_in_opencvs_order(tmp_path, lines, distortion, model):
    dataset = _load(tmp_path, "dataset", _with(DATASET, "camera", lines))
    camera = dataset.camera
    assert camera.distortion == distortion and camera.model == model
    assert (camera.fx, camera.cx, camera.cy, camera.width) == (800.0, 319.5, 239.5, 640)  # the intrinsics kept


def test_the_monte_carlo_camera_is_parsed_by_the_same_parser(tmp_path):
    scenario = _load(tmp_path, "montecarlo", _with(MONTECARLO, "camera", "distortion = [-0.1, 0.02, 0.0, 0.0, 0.0]"))
    assert scenario.camera.distortion == (-0.1, 0.02, 0.0, 0.0, 0.0) and scenario.camera.model == "opencv"
    assert scenario.to_dict()["camera"]["dist"] == [-0.1, 0.02, 0.0, 0.0, 0.0]
    suite = _load(
        tmp_path, "suite", _with(SUITE, "dataset.camera", 'distortion = [0.1, 0.0, 0.0, 0.0]\nmodel = "fisheye"')
    )
    assert suite.dataset.camera.model == "fisheye"


BAD_LENS = [
    (
        "distortion = [-0.2, 0.05, 0.001]",
        "[camera].distortion: expected 4 or 5 or 8 or 12 or 14 opencv distortion coefficients, found 3",
    ),
    (
        "distortion = [-0.2, 0.05, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0.01]",
        "[camera].distortion: expected 4 or 5 or 8 or 12 or 14 opencv distortion coefficients, found 13",
    ),
    (
        'distortion = [0.1, 0.0, 0.0, 0.0, 0.0]\nmodel = "fisheye"',
        "[camera].distortion: expected 4 fisheye distortion coefficients, found 5",
    ),
    (
        'model = "fisheye"',
        "expected [camera].distortion to hold the 4 fisheye coefficients (k1 k2 k3 k4) with [camera].model = "
        "'fisheye', found none",
    ),
    ('model = "pinhole"', "expected [camera].model to be one of ['opencv', 'fisheye'], found 'pinhole' (a string)"),
    ('distortion = ["-0.2", 0.05, 0.0, 0.0]', "expected [camera].distortion to be an array of finite numbers"),
    ("distortion = -0.2", "expected [camera].distortion to be an array of finite numbers"),
    ("distortion = [nan, 0.0, 0.0, 0.0]", "expected [camera].distortion to be an array of finite numbers"),
]


@pytest.mark.parametrize("lines, message", BAD_LENS)
def test_a_bad_lens_names_the_key_what_was_expected_and_found(tmp_path, lines, message):
    refusal = _refusal(tmp_path, "dataset", _with(DATASET, "camera", lines))
    assert refusal.startswith(f"{tmp_path / 'realism.toml'}: ") and message in refusal, refusal


# k1 = -1 alone: r_d = r (1 - r²) rises to its fold at r = 1/√3, where r_d = 2 / (3√3) = 0.3849 (normalised).
# The image's outer corners are at ((w/2)² + (h/2)²)^½ / f = 400 px / f from the principal point of a 640×480
# image: f = 400 / 0.37 px puts them inside the fold, f = 400 / 0.40 px beyond it.
FOLD_RADIUS = 2.0 / (3.0 * np.sqrt(3.0))


@pytest.mark.parametrize("corner_radius, invertible", [(0.37, True), (0.40, False), (0.60, False)])
def test_a_lens_that_folds_inside_the_image_is_refused_at_its_key(tmp_path, corner_radius, invertible):
    assert (corner_radius < FOLD_RADIUS) == invertible  # the analytic fold decides, not the code under test
    focal_mm = 400.0 / corner_radius * 7.5e-3
    text = _with(
        DATASET.replace("focal_mm = 6.0", f"focal_mm = {focal_mm!r}"), "camera", "distortion = [-1.0, 0.0, 0.0, 0.0]"
    )
    if invertible:
        assert _load(tmp_path, "dataset", text).camera.distortion == (-1.0, 0.0, 0.0, 0.0)
        return
    message = _refusal(tmp_path, "dataset", text)
    assert (
        "[camera].distortion = [-1.0, 0.0, 0.0, 0.0] ([camera].model 'opencv') cannot be used over the 640×480"
        in message
    )
    assert "expected the" in message and "found" in message, message


def test_lens_camera_names_the_callers_arguments():
    camera = Camera.from_physical(6.0, 7.5, 640, 480)
    with pytest.raises(
        ValueError, match=re.escape("--dist: expected 4 or 5 or 8 or 12 or 14 opencv distortion coefficients, found 3")
    ):
        config.lens_camera(camera, [0.1, 0.0, 0.0], names=("--dist", "--model"))
    lens = config.lens_camera(camera, [-0.1, 0.0, 0.0, 0.0, 0.0])
    assert lens.distortion == (-0.1, 0.0, 0.0, 0.0, 0.0) and lens.K.tolist() == camera.K.tolist()


# --- [sensor]: the sensor chain ----------------------------------------------------------------------------
def test_the_sensor_chains_keys_reach_the_sensor_model(tmp_path):
    lines = (
        'vignetting = "cos4"\nvignetting_falloff = 0.25\nbayer = "GRBG"\nbayer_gains = [0.5, 1.0, 0.4]\n'
        'demosaic = "edge_aware"\ntone = "srgb"\njpeg_quality = 85'
    )
    sensor = _load(tmp_path, "dataset", _with(DATASET.replace("bits = 8", "bits = 12"), "sensor", lines)).sensor
    assert (sensor.vignetting, sensor.vignetting_falloff, sensor.bayer, sensor.bayer_gains) == (
        "cos4",
        0.25,
        "GRBG",
        (0.5, 1.0, 0.4),
    )
    assert (sensor.demosaic, sensor.tone, sensor.jpeg_quality, sensor.bits) == ("edge_aware", "srgb", 85, 12)
    default = _load(tmp_path, "dataset", DATASET).sensor
    assert (default.bayer, default.tone, default.jpeg_quality, default.vignetting) == ("none", "linear", 0, "none")


BAD_SENSOR = [
    ('bayer = "RGBG"', "expected [sensor].bayer to be one of ['none', 'RGGB', 'BGGR', 'GRBG', 'GBRG'], found 'RGBG'"),
    (
        "bayer = 1",
        "expected [sensor].bayer to be one of ['none', 'RGGB', 'BGGR', 'GRBG', 'GBRG'], found 1 (an integer)",
    ),
    ("jpeg_quality = -1", "expected [sensor].jpeg_quality in [0, 100] (0: no JPEG), found -1"),
    ("jpeg_quality = 101", "expected [sensor].jpeg_quality in [0, 100] (0: no JPEG), found 101"),
    ("jpeg_quality = 50.5", "expected [sensor].jpeg_quality to be an integer, found 50.5 (a float)"),
    ('jpeg_quality = "high"', "expected [sensor].jpeg_quality to be an integer, found 'high' (a string)"),
    ('demosaic = "vng"', "expected [sensor].demosaic to be one of ['bilinear', 'edge_aware'], found 'vng'"),
    ('tone = "gamma"', "expected [sensor].tone to be one of ['linear', 'srgb'], found 'gamma'"),
    ('vignetting = "cos3"', "expected [sensor].vignetting to be one of ['none', 'cos4'], found 'cos3'"),
    ("vignetting_falloff = 1.0", "expected [sensor].vignetting_falloff to be a finite number in [0, 1)"),
    ("vignetting_falloff = -0.1", "expected [sensor].vignetting_falloff to be a finite number in [0, 1)"),
    ("bayer_gains = [1.0, 1.0]", "expected [sensor].bayer_gains to be [r, g, b], three positive finite numbers"),
    ("bayer_gains = [1.0, 0.0, 1.0]", "expected [sensor].bayer_gains to be [r, g, b], three positive finite numbers"),
    # JPEG holds 8 bits: the sensor model refuses a 16-bit image, named in [sensor]
    ("jpeg_quality = 80\nbits = 16", "in [sensor]: expected jpeg_quality 0 with a 16-bit sensor image"),
]


@pytest.mark.parametrize("lines, message", BAD_SENSOR)
def test_a_bad_sensor_chain_value_names_the_key(tmp_path, lines, message):
    text = _with(DATASET.replace("bits = 8\n", "") if "bits" in lines else DATASET, "sensor", lines)
    refusal = _refusal(tmp_path, "dataset", text)
    assert message in refusal, refusal


@pytest.mark.parametrize(
    "lines, keys",
    [
        ('demosaic = "edge_aware"', "with [sensor].demosaic (they act"),
        ('demosaic = "bilinear"', "with [sensor].demosaic (they act"),  # even the default, when written
        ("bayer_gains = [0.5, 1.0, 0.4]", "with [sensor].bayer_gains (they act"),
        (
            'bayer = "none"\ndemosaic = "bilinear"\nbayer_gains = [1, 1, 1]',
            "[sensor].demosaic and [sensor].bayer_gains",
        ),
    ],
)
def test_a_demosaic_or_bayer_gains_without_a_colour_filter_is_refused_naming_both_keys(tmp_path, lines, keys):
    refusal = _refusal(tmp_path, "dataset", _with(DATASET, "sensor", lines))
    assert "expected [sensor].bayer to be one of ['RGGB', 'BGGR', 'GRBG', 'GBRG'] with " in refusal, refusal
    assert keys in refusal and refusal.endswith("found bayer 'none'"), refusal
    # with a colour filter they apply; and the defaults (neither key written) need none
    filtered = 'bayer = "RGGB"\n' + "\n".join(line for line in lines.split("\n") if not line.startswith("bayer ="))
    sensor = _load(tmp_path, "dataset", _with(DATASET, "sensor", filtered)).sensor
    assert sensor.bayer == "RGGB" and (sensor.demosaic in filtered or str(sensor.bayer_gains[0]) in filtered)
    assert _load(tmp_path, "dataset", DATASET).sensor.bayer == "none"


# --- [motion] ----------------------------------------------------------------------------------------------
def test_motion_parses_into_the_motion_blur_given_to_the_renderer(tmp_path):
    lines = "velocity_mm_s = [100.0, 0.0, -20.0]\nangular_deg_s = [0.0, 5.0, 0.0]\nexposure_ms = 8.0\nsubframes = 6"
    dataset = _load(tmp_path, "dataset", _with(DATASET, "motion", lines))
    assert dataset.motion == MotionBlur((100.0, 0.0, -20.0), (0.0, 5.0, 0.0), 8.0, 6)
    still = "exposure_ms = 2\nvelocity_mm_s = [0.0, 0.0, 0.0]\nangular_deg_s = [0, 0, 0]"
    still_motion = _load(tmp_path, "dataset", _with(DATASET, "motion", still)).motion
    assert still_motion.exposure_ms == 2.0 and still_motion.is_static  # both zeros given: a sweep's zero point
    assert _load(tmp_path, "dataset", DATASET).motion is None


BAD_MOTION = [
    ("exposure_ms = 0", "expected [motion].exposure_ms to be a positive finite number ≤ 1e+06 (ms), found 0 (an"),
    ("exposure_ms = -3.0", "expected [motion].exposure_ms to be a positive finite number ≤ 1e+06 (ms), found -3.0"),
    ("exposure_ms = 2e6", "expected [motion].exposure_ms to be a positive finite number ≤ 1e+06 (ms), found 2000000.0"),
    (
        "exposure_ms = 10",
        "expected [motion].velocity_mm_s or [motion].angular_deg_s to move the target (a still [motion] must give "
        "both as zeros), found neither: [motion].exposure_ms alone does nothing",
    ),
    (
        "exposure_ms = 10\nsubframes = 4\nvelocity_mm_s = [0, 0, 0]",
        "found velocity_mm_s = [0, 0, 0]: [motion].exposure_ms alone does nothing",
    ),
    ("exposure_ms = 5\nsubframes = 0", "expected [motion].subframes in [1, 1024] sub-frames, found 0"),
    ("exposure_ms = 5\nsubframes = 2.5", "expected [motion].subframes to be an integer, found 2.5 (a float)"),
    (
        "exposure_ms = 5\nvelocity_mm_s = [1.0, 2.0]",
        "expected [motion].velocity_mm_s to be [vx, vy, vz], three finite numbers",
    ),
    (
        'exposure_ms = 5\nangular_deg_s = "fast"',
        "expected [motion].angular_deg_s to be [wx, wy, wz], three finite numbers",
    ),
    ("velocity_mm_s = [1.0, 2.0, 3.0]", "missing key [motion].exposure_ms"),
    ("exposure_ms = 5\nshutter = 1", "unknown key(s) ['shutter'] in [motion]"),
]


@pytest.mark.parametrize("lines, message", BAD_MOTION)
def test_a_bad_motion_value_names_the_key(tmp_path, lines, message):
    refusal = _refusal(tmp_path, "dataset", _with(DATASET, "motion", lines))
    assert message in refusal, refusal


def test_every_sub_frame_is_a_render_in_the_sample_bound(tmp_path):
    # 640 × 480 × 50 000 = 1.536e10 samples ≤ 2**34 = 1.718e10; two sub-frames of a moving target are twice that
    text = DATASET.replace("spp = 4", "spp = 50000")
    still = "exposure_ms = 5\nsubframes = 2\nvelocity_mm_s = [0, 0, 0]\nangular_deg_s = [0, 0, 0]"
    assert _load(tmp_path, "dataset", _with(text, "motion", still)).motion.subframes == 2
    moving = _with(text, "motion", "exposure_ms = 5\nsubframes = 2\nvelocity_mm_s = [10.0, 0, 0]")
    refusal = _refusal(tmp_path, "dataset", moving)
    bound = "expected [camera].width × [camera].height × [render].spp × [motion].subframes ≤ 17179869184 samples"
    assert bound in refusal and "found 640 × 480 × 50000 × 2 = 30720000000" in refusal, refusal


# --- [pipeline] --------------------------------------------------------------------------------------------
def test_pipeline_is_kept_as_its_module_function_string(tmp_path):
    dataset = _load(tmp_path, "dataset", _with(DATASET, "pipeline", 'function = "my_isp.stages:develop"'))
    assert dataset.pipeline == "my_isp.stages:develop"
    assert _load(tmp_path, "dataset", DATASET).pipeline is None
    suite = _load(tmp_path, "suite", SUITE + '[pipeline]\nfunction = "my_isp:process"\n')
    assert suite.pipeline == "my_isp:process" and suite.dataset.pipeline is None
    suite = _load(tmp_path, "suite", _with(SUITE, "dataset.pipeline", 'function = "my_isp:bake"'))
    assert suite.pipeline is None and suite.dataset.pipeline == "my_isp:bake"


@pytest.mark.parametrize(
    "lines, message",
    [
        ('function = "my_isp"', "expected [pipeline].function to be 'module:function'"),
        ('function = "my_isp:"', "expected [pipeline].function to be 'module:function'"),
        ('function = "a:b:c"', "expected [pipeline].function to be 'module:function'"),
        ('function = "1mod:f"', "expected [pipeline].function to be 'module:function'"),
        ("function = 5", "expected [pipeline].function to be 'module:function' (a Python module path, a colon"),
        ('name = "my_isp:f"', "unknown key(s) ['name'] in [pipeline]"),
        ("", "missing key [pipeline].function"),
    ],
)
def test_a_pipeline_that_is_not_module_function_names_the_key(tmp_path, lines, message):
    for kind, text in (("dataset", _with(DATASET, "pipeline", lines)), ("suite", SUITE + "[pipeline]\n" + lines)):
        refusal = _refusal(tmp_path, kind, text + "\n")  # a suite's own [pipeline] too
        assert message in refusal, refusal


def test_a_jpeg_sensor_image_written_as_exr_is_refused_before_anything_is_rendered(tmp_path):
    # the sensor image of a JPEG sensor is the JPEG file: an EXR sensor format cannot hold it
    text = _with(DATASET, "sensor", 'jpeg_quality = 50\nformat = "exr"')  # DATASET has bits = 8
    refusal = _refusal(tmp_path, "dataset", text)
    assert "expected [sensor].format = 'png' (or absent) with [sensor].jpeg_quality = 50" in refusal, refusal
    assert refusal.endswith("found 'exr'"), refusal
    for lines in ('jpeg_quality = 50\nformat = "png"', 'jpeg_quality = 0\nformat = "exr"'):
        _load(tmp_path, "dataset", _with(DATASET, "sensor", lines))  # png with JPEG, exr without: fine
    suite = _with(SUITE, "dataset.sensor", 'jpeg_quality = 50\nbits = 8\nformat = "exr"')
    assert "expected [dataset.sensor].format = 'png'" in _refusal(tmp_path, "suite", suite)


def test_a_pipeline_with_a_jpeg_sensor_image_is_refused(tmp_path):
    text = _with(_with(DATASET, "sensor", "jpeg_quality = 90"), "pipeline", 'function = "my_isp:f"')
    with pytest.raises(ConfigError, match=re.escape("expected [sensor].jpeg_quality = 0 with [pipeline].function")):
        _load(tmp_path, "dataset", text)


# --- the digest sees every new key -------------------------------------------------------------------------
@pytest.mark.parametrize(
    "section, lines",
    [
        ("camera", "distortion = [-0.1, 0.0, 0.0, 0.0]"),
        ("sensor", 'bayer = "RGGB"'),
        ("sensor", "jpeg_quality = 90"),
        ("motion", "exposure_ms = 4\nvelocity_mm_s = [1.0, 0.0, 0.0]"),
        ("pipeline", 'function = "my_isp:f"'),
    ],
)
def test_each_new_key_changes_the_digest(tmp_path, section, lines):
    base = _load(tmp_path, "dataset", DATASET)
    changed = _load(tmp_path, "dataset", _with(DATASET, section, lines))
    assert changed.digest != base.digest


def test_another_distortion_is_another_digest(tmp_path):
    lens = _load(tmp_path, "dataset", _with(DATASET, "camera", "distortion = [-0.1, 0.0, 0.0, 0.0]"))
    other = _load(tmp_path, "dataset", _with(DATASET, "camera", "distortion = [-0.2, 0.0, 0.0, 0.0]"))
    assert other.digest != lens.digest


def test_the_realism_preset_is_a_distorted_lens_a_bayer_sensor_and_jpeg():
    realism = config.load("dataset", "realism")
    assert realism.camera.distortion == (-0.25, 0.08, 0.0005, -0.0005, 0.0) and realism.camera.model == "opencv"
    sensor = realism.sensor
    assert (sensor.bayer, sensor.demosaic, sensor.tone, sensor.jpeg_quality) == ("RGGB", "edge_aware", "srgb", 90)
    assert (realism.camera.width, realism.camera.height, realism.count, realism.render.spp) == (640, 480, 6, 16)


def test_a_thin_lens_with_distortion_is_refused_naming_both_keys():
    from checkerpose.eval.config import ConfigError, load, parse_dataset

    raw = dict(load("dataset", "small").raw)
    raw["camera"] = dict(raw["camera"], distortion=[-0.1, 0.0, 0.0, 0.0])
    raw["render"] = dict(raw["render"], aperture_radius_mm=1.0)
    with pytest.raises(ConfigError, match=r"aperture_radius_mm.*distortion.*found 1"):
        parse_dataset(raw)
