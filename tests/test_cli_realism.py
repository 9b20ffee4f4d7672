"""The checkerpose command, photographic realism: ``render --dist/--model`` and the sensor-chain options reach
the renderer, ``--pipeline`` reaches ``generate``, ``run`` and ``regress``, a distorted Monte Carlo camera
comes from its config; a bad value is a usage error naming the option, never a traceback.

The pipelines these tests name live in this module (``test_cli_realism:NAME``; tests/ is on sys.path).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from checkerpose.eval.cli import main

# --- pipelines (fn(image, metadata) -> image) named by the tests -------------------------------------------


def negative(image, metadata):
    """Full scale minus the image."""
    full = np.iinfo(image.dtype).max if image.dtype.kind == "u" else 1.0
    return (full - image).astype(image.dtype)


def to_8_bits(image, metadata):
    """The top 8 bits of a 16-bit image, as uint8."""
    return (image >> 8).astype(np.uint8)


def broken(image, metadata):
    raise RuntimeError("the ISP is broken")


# --- a tiny camera and board: 64 × 48 px at f = 160 px, a 4 × 3 board of 20 mm squares 600 mm away ------------
TINY_CAMERA = """\
[camera]
focal_mm = 1.2
pixel_um = 7.5
width = 64
height = 48
"""
TINY_MONTECARLO = (
    """\
name = "tiny"
"""
    + TINY_CAMERA
    + """{lens}
[target]
points = [[-20.0, -10.0], [20.0, -10.0], [20.0, 10.0], [-20.0, 10.0]]
[pose]
tilt_deg = 30.0
distance_mm = 600.0
roll_deg = 10.0
[noise]
sigma_px = 0.2
[render]
squares_x = 4
squares_y = 3
square_mm = 20.0
"""
)
TINY_DATASET = (
    """\
name = "tiny"
count = 2
seed = 11
"""
    + TINY_CAMERA
    + """{lens}
[target]
squares_x = 4
squares_y = 3
square_mm = 20.0
[poses]
distance_mm = [550.0, 650.0]
tilt_deg = [10.0, 30.0]
[render]
spp = 1
[sensor]
bits = 16
"""
)

LENS = [-0.1, 0.02, 0.001, -0.002, 0.003]


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def _lens_lines(dist=LENS, model="opencv") -> str:
    return f"distortion = {list(dist)}\nmodel = {model!r}".replace("'", '"')


# --- render ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "dist, model, project",
    [
        (LENS, "opencv", cv2.projectPoints),
        ([0.05, -0.01, 0.002, 0.0], "fisheye", cv2.fisheye.projectPoints),
    ],
)
def test_render_dist_writes_the_distorted_truth_opencv_projects(tmp_path, dist, model, project):
    config = _write(tmp_path / "tiny.toml", TINY_MONTECARLO.format(lens=""))
    out = tmp_path / "out"
    args = ["render", "--config", str(config), "--spp", "1", "--out", str(out), "--model", model, "--dist"]
    result = CliRunner().invoke(main, [*args, *map(str, dist), "--bayer", "RGGB", "--tone", "srgb"])
    assert result.exit_code == 0, result.output
    truth = json.loads((out / "000000.json").read_text())
    assert truth["dist"] == dist and truth["camera_model"] == model
    assert truth["sensor"]["bayer"] == "RGGB" and truth["sensor"]["tone"] == "srgb"
    assert (out / "000000_raw.png").exists()  # the Bayer mosaic
    points = np.asarray(truth["object_points"], dtype=np.float64).reshape(-1, 1, 3)
    K, rvec, t = np.asarray(truth["K"]), np.asarray(truth["rvec"]), np.asarray(truth["t"])
    expected, _ = project(points, rvec.reshape(3, 1), t.reshape(3, 1), K, np.asarray(dist, dtype=np.float64))
    assert np.abs(np.asarray(truth["corners"]) - expected.reshape(-1, 2)).max() < 1e-9


def test_render_takes_the_sensor_chain_and_a_lens_from_a_config(tmp_path):
    # JPEG at quality 70 on 8 bits; the lens comes from the config's [camera] (no --dist)
    config = _write(tmp_path / "tiny.toml", TINY_MONTECARLO.format(lens=_lens_lines()))
    out = tmp_path / "out"
    args = ["render", "--config", str(config), "--spp", "1", "--out", str(out), "--bits", "8", "--jpeg-quality", "70"]
    result = CliRunner().invoke(main, [*args, "--vignetting", "cos4", "--vignetting-falloff", "0.2"])
    assert result.exit_code == 0, result.output
    truth = json.loads((out / "000000.json").read_text())
    assert truth["image"] == "000000.jpg" and truth["dist"] == LENS
    sensor = truth["sensor"]
    assert (sensor["jpeg_quality"], sensor["bits"], sensor["vignetting"], sensor["vignetting_falloff"]) == (
        70,
        8,
        "cos4",
        0.2,
    )
    assert cv2.imread(str(out / "000000.jpg"), cv2.IMREAD_UNCHANGED).shape == (48, 64)


@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["--dist", "0.1", "0", "0"],
            "--dist: expected 4 or 5 or 8 or 12 or 14 opencv distortion coefficients, found 3",
        ),
        (["--dist", *["0.01"] * 13], "found 13"),
        (["--dist", "-0.1", "nan", "0", "0"], "Invalid value for '--dist': expected finite numbers, found 'nan'"),
        (["--dist", "-0.1", "0", "0", "x"], "Got unexpected extra argument (x)"),
        (["--dist", "-0.1,0,0,zero"], "Invalid value for '--dist': expected finite numbers, found 'zero'"),
        # horn1999's corners are 0.38 (normalised) from the centre; k1 = -2 folds at r_d = 0.27 (r = 1/√6)
        (["--dist", "-2", "0", "0", "0"], "--dist = [-2.0, 0.0, 0.0, 0.0] (--model 'opencv') cannot be used over"),
        (["--model", "fisheye"], "expected --dist to hold the 4 fisheye coefficients (k1 k2 k3 k4) with --model"),
        (["--model", "kannala"], "Invalid value for '--model'"),
        (["--bayer", "RGBG"], "Invalid value for '--bayer'"),
        (["--demosaic", "vng"], "Invalid value for '--demosaic'"),
        (["--tone", "gamma"], "Invalid value for '--tone'"),
        (["--vignetting", "cos3"], "Invalid value for '--vignetting'"),
        (["--vignetting-falloff", "1"], "Invalid value for '--vignetting-falloff'"),
        (["--jpeg-quality", "101"], "Invalid value for '--jpeg-quality'"),
        (["--jpeg-quality", "-1"], "Invalid value for '--jpeg-quality'"),
        (["--jpeg-quality", "50.5"], "Invalid value for '--jpeg-quality'"),
        (["--bayer-gains", "1", "0", "1"], "Invalid value for '--bayer-gains'"),
        # the colour filter's keys without a colour filter would do nothing (and be recorded as if applied)
        (
            ["--demosaic", "edge_aware"],
            "expected --bayer to be one of ['RGGB', 'BGGR', 'GRBG', 'GBRG'] with --demosaic",
        ),
        (["--demosaic", "bilinear"], "with --demosaic (they act on the Bayer mosaic only"),  # the default, written
        (["--bayer-gains", "1", "1", "1", "--bayer", "none"], "with --bayer-gains (they act"),
        (["--demosaic", "bilinear", "--bayer-gains", "1", "1", "1"], "with --demosaic and --bayer-gains"),
        # the library's fields named as the options that set them
        (
            ["--dist", "0.1", "0.1", "0", "0", "--aperture", "1"],
            "expected --aperture 0 (a pinhole) with lens distortion (--dist, or the [camera] distortion of --config), "
            "found --aperture 1",
        ),
        (["--velocity", "10", "0", "0"], "--velocity and --angular need --shutter-ms"),
        (["--velocity", "10", "0", "0", "--shutter-ms", "0"], "Invalid value for '--shutter-ms'"),
        (["--angular", "1", "0", "0", "--shutter-ms", "5", "--subframes", "0"], "Invalid value for '--subframes'"),
        # NaN and inf are bad values like any other: click's own ranges let NaN through
        (["--vignetting-falloff", "nan"], "Invalid value for '--vignetting-falloff': expected a finite number"),
        (["--bayer", "RGGB", "--bayer-gains", "1", "nan", "1"], "Invalid value for '--bayer-gains': expected a finite"),
        (["--velocity", "1", "0", "0", "--shutter-ms", "nan"], "Invalid value for '--shutter-ms': expected a finite"),
        (["--velocity", "1", "0", "0", "--shutter-ms", "inf"], "Invalid value for '--shutter-ms'"),
        (["--velocity", "1", "0", "0", "--shutter-ms", "1e300"], "Invalid value for '--shutter-ms': 1e+300 is not in"),
        (["--velocity", "0", "nan", "0", "--shutter-ms", "5"], "Invalid value for '--velocity': expected a finite"),
        (["--angular", "0", "0", "inf", "--shutter-ms", "5"], "Invalid value for '--angular': expected a finite"),
        (["--rvec", "nan", "0", "0"], "Invalid value for '--rvec': expected a finite number, found 'nan'"),
        (["--exposure", "nan"], "Invalid value for '--exposure': expected a finite number, found 'nan'"),
        (["--exposure", "0"], "Invalid value for '--exposure'"),
        (["--aperture", "nan"], "Invalid value for '--aperture': expected a finite number, found 'nan'"),
        (["--blur", "nan"], "Invalid value for '--blur': expected blur_sigma_px to be a non-negative finite number"),
        (["--blur", "-1"], "Invalid value for '--blur'"),
        # options that would do nothing: the motion blur's exposure without a motion
        (["--shutter-ms", "10"], "expected --velocity or --angular with --shutter-ms (the motion blur's exposure"),
        (["--subframes", "4"], "expected --velocity or --angular with --subframes (the motion blur's"),
        (["--shutter-ms", "10", "--subframes", "4"], "with --shutter-ms and --subframes"),
        # combinations the sensor model or the photograph refuse: usage errors too (the command's epilog)
        (["--jpeg-quality", "50"], "expected --jpeg-quality 0 with a 16-bit sensor image"),
        (
            ["--jpeg-quality", "90", "--bits", "8", "--sensor-format", "exr"],
            "expected --sensor-format 'png' with --jpeg-quality 90 (the sensor image is then the JPEG file), found",
        ),
    ],
)
def test_render_refuses_a_bad_lens_or_sensor_option_as_a_usage_error(tmp_path, args, message):
    result = CliRunner().invoke(main, ["render", "--out", str(tmp_path / "out"), *args])
    assert result.exit_code == 2 and message in result.output, result.output
    assert "Traceback" not in result.output and not (tmp_path / "out").exists()


def test_render_names_its_options_in_a_sensor_models_refusal(tmp_path):
    # JPEG holds 8 bits: the sensor model refuses it on 16 (its message, with the fields named as options)
    result = CliRunner().invoke(main, ["render", "--out", str(tmp_path / "out"), "--jpeg-quality", "50"])
    assert result.exit_code == 2 and "expected --jpeg-quality 0 with a 16-bit sensor image" in result.output
    assert "use --tone 'srgb' or --bits 8" in result.output and "Traceback" not in result.output


def test_render_names_the_options_in_the_photographs_refusal(tmp_path):
    result = CliRunner().invoke(
        main,
        ["render", "--out", str(tmp_path / "out"), "--jpeg-quality", "90", "--bits", "8", "--sensor-format", "exr"],
    )
    assert result.exit_code == 2 and "expected --sensor-format 'png' with --jpeg-quality 90" in result.output, (
        result.output
    )
    assert "sensor_format" not in result.output and "jpeg_quality" not in result.output


FISHEYE = [0.05, -0.01, 0.002, 0.0]


@pytest.mark.parametrize(
    "lens, args, expected",
    [
        # --dist alone keeps the config's lens model; opencv where the config has no lens
        (
            _lens_lines(FISHEYE, "fisheye"),
            ["--dist", "0.04", "-0.02", "0.001", "0.0"],
            ("fisheye", (0.04, -0.02, 0.001, 0.0)),
        ),
        ("", ["--dist", "-0.1", "0.02", "0", "0"], ("opencv", (-0.1, 0.02, 0.0, 0.0))),
        (_lens_lines(FISHEYE, "fisheye"), ["--dist", *map(str, LENS), "--model", "opencv"], ("opencv", tuple(LENS))),
        (_lens_lines(FISHEYE, "fisheye"), ["--model", "fisheye"], ("fisheye", tuple(FISHEYE))),
        (_lens_lines(FISHEYE, "fisheye"), [], ("fisheye", tuple(FISHEYE))),
    ],
)
def test_render_dist_without_model_keeps_the_configs_lens_model(tmp_path, monkeypatch, lens, args, expected):
    import checkerpose.render

    def scene(camera, *args, **kwargs):  # what render would photograph, without rendering
        raise ValueError(f"scene camera {camera.model} {camera.distortion}")

    monkeypatch.setattr(checkerpose.render, "CheckerScene", scene)
    config = _write(tmp_path / "tiny.toml", TINY_MONTECARLO.format(lens=lens))
    result = CliRunner().invoke(main, ["render", "--config", str(config), "--out", str(tmp_path / "o"), *args])
    assert result.exit_code == 1 and f"scene camera {expected[0]} {expected[1]}" in result.output, result.output


def test_render_model_without_dist_never_reinterprets_the_configs_coefficients(tmp_path):
    config = _write(tmp_path / "tiny.toml", TINY_MONTECARLO.format(lens=_lens_lines(FISHEYE, "fisheye")))
    result = CliRunner().invoke(
        main, ["render", "--config", str(config), "--out", str(tmp_path / "o"), "--model", "opencv"]
    )
    assert result.exit_code == 2 and "expected --dist with --model 'opencv'" in result.output, result.output
    assert f"has the fisheye lens {FISHEYE}" in result.output and not (tmp_path / "o").exists()


@pytest.mark.parametrize("model", ["fisheye", "opencv"])
def test_render_model_without_dist_is_refused_or_keeps_an_opencv_configs_lens(tmp_path, model):
    # the config's OpenCV lens has 4 coefficients, a count fisheye takes too: read as fisheye's they would be
    # another lens, so --model fisheye is refused naming the config's lens; --model opencv is that lens itself
    lens = [-0.1, 0.0, 0.0, 0.0]
    config = _write(tmp_path / "tiny.toml", TINY_MONTECARLO.format(lens=_lens_lines(lens, "opencv")))
    args = ["render", "--config", str(config), "--spp", "1", "--out", str(tmp_path / "o"), "--model", model]
    result = CliRunner().invoke(main, args)
    if model == "fisheye":
        expected = f"expected --dist with --model 'fisheye': the [camera] of --config has the opencv lens {lens}"
        assert result.exit_code == 2 and expected in result.output, result.output
    else:
        assert result.exit_code == 0, result.output
        truth = json.loads((tmp_path / "o" / "000000.json").read_text())
        assert (truth["dist"], truth["camera_model"]) == (lens, "opencv")


def test_the_greedy_dist_option_takes_negative_numbers_and_stops_at_the_next_option(tmp_path):
    # --dist takes every number after it (negative ones too), then --model is an option again; a fold is refused
    # after parsing: the message shows the coefficients as parsed
    result = CliRunner().invoke(
        main, ["render", "--out", str(tmp_path / "o"), "--dist", "-3", "-0.5", "0.25", "-1e-3", "--model", "opencv"]
    )
    assert result.exit_code == 2 and "--dist = [-3.0, -0.5, 0.25, -0.001]" in result.output, result.output


def test_render_motion_options_reach_the_renderer(tmp_path):
    config = _write(tmp_path / "tiny.toml", TINY_MONTECARLO.format(lens=""))
    out = tmp_path / "out"
    args = ["render", "--config", str(config), "--spp", "1", "--out", str(out), "--velocity", "100", "0", "-50"]
    result = CliRunner().invoke(main, [*args, "--angular", "0", "2", "0", "--shutter-ms", "4", "--subframes", "2"])
    assert result.exit_code == 0, result.output
    motion = json.loads((out / "000000.json").read_text())["motion"]
    assert motion == {
        "velocity_mm_s": [100.0, 0.0, -50.0],
        "angular_deg_s": [0.0, 2.0, 0.0],
        "exposure_ms": 4.0,
        "subframes": 2,
        "truth": "pose at mid-exposure",
    }


def test_render_names_the_sub_frame_a_motion_leaves_the_view_at(tmp_path):
    # 600 mm away at -200 m/s along z over 10 ms in 4 sub-frames at τ = -3.75, -1.25, 1.25, 3.75 ms: the target
    # is at 600 - 200 000 · 0.00375 = -150 mm at the last, 350 mm at the third
    config = _write(tmp_path / "tiny.toml", TINY_MONTECARLO.format(lens=""))
    args = ["render", "--config", str(config), "--spp", "1", "--out", str(tmp_path / "o"), "--velocity", "0", "0"]
    result = CliRunner().invoke(main, [*args, "-2e5", "--shutter-ms", "10", "--subframes", "4"])
    assert result.exit_code == 1, result.output
    expected = (
        "at sub-frame 4 of 4 (τ = +3.75 ms from mid-exposure, --shutter-ms = 10, --velocity = [0, 0, -200000], "
        "--angular = [0, 0, 0]): expected the target in front of the camera, found corners at depth"
    )
    assert expected in result.output and not (tmp_path / "o").exists(), result.output


def test_render_force_never_removes_the_photograph_of_a_hand_written_truth(tmp_path):
    """A truth file a user wrote for their own photograph has the truth schema too: --force replaces the
    item's own names (its JSON) but never deletes the photograph it names."""
    config = _write(tmp_path / "tiny.toml", TINY_MONTECARLO.format(lens=""))
    out = tmp_path / "o"
    out.mkdir()
    (out / "000000.jpg").write_bytes(b"the user's photograph")
    (out / "000000.json").write_text(json.dumps({"schema": "checkerpose.truth/1", "image": "000000.jpg"}))
    result = CliRunner().invoke(main, ["render", "--config", str(config), "--spp", "1", "--out", str(out), "--force"])
    assert result.exit_code == 0, result.output
    assert (out / "000000.jpg").read_bytes() == b"the user's photograph"


def test_render_force_removes_the_replaced_items_files_it_does_not_write(tmp_path):
    config = _write(tmp_path / "tiny.toml", TINY_MONTECARLO.format(lens=""))
    out = tmp_path / "o"
    args = ["render", "--config", str(config), "--spp", "1", "--out", str(out)]
    result = CliRunner().invoke(main, [*args, "--jpeg-quality", "50", "--bits", "8", "--bayer", "RGGB"])
    assert result.exit_code == 0, result.output
    assert {p.name for p in out.iterdir()} == {"000000.json", "000000.exr", "000000.jpg", "000000_raw.png"}
    (out / "000000_notes.txt").write_text("mine")  # not a file checkerpose writes: kept
    (out / "other.png").write_bytes(b"")
    result = CliRunner().invoke(main, [*args, "--force"])
    assert result.exit_code == 0, result.output
    assert {p.name for p in out.iterdir()} == {
        "000000.json",
        "000000.exr",
        "000000.png",
        "000000_notes.txt",
        "other.png",
    }
    # a truth naming a file that is not one of the id's (hand-edited) leaves it alone
    truth = json.loads((out / "000000.json").read_text())
    (out / "000000.json").write_text(json.dumps(truth | {"image": "other.png", "raw_image": "../000000_raw.png"}))
    result = CliRunner().invoke(main, [*args, "--force", "--sensor-format", "exr"])
    assert result.exit_code == 0, result.output
    assert {p.name for p in out.iterdir()} == {
        "000000.json",
        "000000.exr",
        "000000.png",  # named by no truth now: not the replaced item's (as far as its truth says)
        "000000_sensor.exr",
        "000000_notes.txt",
        "other.png",
    }


def test_generate_takes_motion_from_the_config(tmp_path):
    config = _write(
        tmp_path / "moving.toml",
        TINY_DATASET.format(lens="").replace("count = 2", "count = 1")
        + "[motion]\nvelocity_mm_s = [0.0, 80.0, 0.0]\nexposure_ms = 5.0\nsubframes = 2\n",
    )
    result = CliRunner().invoke(main, ["generate", str(config), "--out", str(tmp_path / "data"), "--no-progress"])
    assert result.exit_code == 0, result.output
    motion = json.loads((tmp_path / "data" / "000000.json").read_text())["motion"]
    assert (motion["velocity_mm_s"], motion["exposure_ms"], motion["subframes"]) == ([0.0, 80.0, 0.0], 5.0, 2)


# --- montecarlo: a distorted camera from the scenario ---------------------------------------------------------
def test_montecarlo_takes_a_distorted_camera_from_its_config(tmp_path):
    text = TINY_MONTECARLO.format(lens=_lens_lines()).replace("width = 64\nheight = 48", "width = 640\nheight = 480")
    config = _write(tmp_path / "mc.toml", text.replace("focal_mm = 1.2", "focal_mm = 6.0"))
    out = tmp_path / "mc.json"
    args = ["montecarlo", "--config", str(config), "--trials", "20", "--estimator", "perspective", "--json", str(out)]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    document = json.loads(out.read_text())
    assert document["scenario"]["camera"]["dist"] == LENS and document["scenario"]["camera"]["camera_model"] == "opencv"
    bad = _write(tmp_path / "bad.toml", text.replace("distortion = [", "distortion = [0.0, "))
    result = CliRunner().invoke(main, ["montecarlo", "--config", str(bad), "--trials", "5"])
    assert result.exit_code == 1 and f"{bad}: [camera].distortion: expected 4 or 5 or 8 or 12 or 14" in result.output


# --- generate / run / regress --pipeline ------------------------------------------------------------------
def _generate(tmp_path: Path, out: Path, *extra: str, lens: str = "") -> object:
    config = _write(tmp_path / "tiny_dataset.toml", TINY_DATASET.format(lens=lens))
    return CliRunner().invoke(main, ["generate", str(config), "--out", str(out), "--no-progress", *extra])


def test_generate_pipeline_writes_its_output_as_each_items_image_and_records_it(tmp_path):
    plain, processed = tmp_path / "plain", tmp_path / "processed"
    assert _generate(tmp_path, plain).exit_code == 0
    result = _generate(tmp_path, processed, "--pipeline", "test_cli_realism:negative")
    assert result.exit_code == 0, result.output
    for item in ("000000", "000001"):
        original = cv2.imread(str(plain / f"{item}.png"), cv2.IMREAD_UNCHANGED)
        image = cv2.imread(str(processed / f"{item}.png"), cv2.IMREAD_UNCHANGED)
        assert original.dtype == image.dtype == np.uint16 and original.max() > original.min()
        assert np.array_equal(image, 65535 - original)  # the same render (same seed), through the pipeline
        truth = json.loads((processed / f"{item}.json").read_text())
        assert truth["pipeline"]["function"] == "test_cli_realism:negative"
        assert truth["pipeline"]["sha256"] and truth["pipeline"]["dtype"] == "uint16"
        assert "pipeline" not in json.loads((plain / f"{item}.json").read_text())
    manifest = json.loads((processed / "manifest.json").read_text())
    assert manifest["config"]["pipeline"] == {"function": "test_cli_realism:negative"}
    assert manifest["pipeline"]["function"] == "test_cli_realism:negative"
    # resumed: nothing to make again (the truth names the pipeline); another pipeline is another config
    before = (processed / "000000.png").stat().st_mtime_ns
    assert _generate(tmp_path, processed, "--pipeline", "test_cli_realism:negative").exit_code == 0
    assert (processed / "000000.png").stat().st_mtime_ns == before
    result = _generate(tmp_path, processed, "--pipeline", "test_cli_realism:to_8_bits")
    assert result.exit_code == 1 and "[pipeline].function: 'test_cli_realism:negative' → " in result.output
    # an 8-bit result is written as an 8-bit PNG
    result = _generate(tmp_path, processed, "--pipeline", "test_cli_realism:to_8_bits", "--force")
    assert result.exit_code == 0, result.output
    image = cv2.imread(str(processed / "000001.png"), cv2.IMREAD_UNCHANGED)
    original = cv2.imread(str(plain / "000001.png"), cv2.IMREAD_UNCHANGED)
    assert image.dtype == np.uint8 and np.array_equal(image, (original >> 8).astype(np.uint8))


def test_run_refuses_the_pipeline_generate_already_applied_and_tells_another_one(tmp_path, monkeypatch):
    """An item whose image went through a pipeline at generate time: `run` with that pipeline again (by name, or
    the same function as a callable) fails its rows saying so and never calls it; another pipeline runs, and its
    metadata carries the truth's record (pipeline_at_generate) and the raw mosaic's path (raw_image)."""
    from pipelines_for_tests import METADATA_FOLDER_VARIABLE

    from checkerpose.eval.items import find_items
    from checkerpose.eval.run import run

    records = tmp_path / "records"
    records.mkdir()
    monkeypatch.setenv(METADATA_FOLDER_VARIABLE, str(records))
    data = tmp_path / "data"
    chain = 'bits = 16\nbayer = "RGGB"\ndemosaic = "edge_aware"'
    config = _write(tmp_path / "bayer.toml", TINY_DATASET.format(lens="").replace("bits = 16", chain))
    args = ["generate", str(config), "--out", str(data), "--no-progress", "--count", "1"]
    result = CliRunner().invoke(main, [*args, "--pipeline", "pipelines_for_tests:records_metadata"])
    assert result.exit_code == 0, result.output
    raw = str((data / "000000_raw.png").resolve())
    at_generate = json.loads((records / "000000.json").read_text())["metadata"]
    assert at_generate["raw_image"] == raw and at_generate["pipeline_at_generate"] is None
    truth = json.loads((data / "000000.json").read_text())
    (item,) = find_items(data)
    assert item.pipeline == truth["pipeline"] and item.raw_image_path == raw
    (records / "000000.json").unlink()
    out = tmp_path / "r.csv"
    run_args = ["run", str(data), "--out", str(out), "--detector", "classic", "--estimator", "perspective"]
    result = CliRunner().invoke(
        main, [*run_args, "--pipeline", "pipelines_for_tests:records_metadata", "--no-progress"]
    )
    assert result.exit_code == 0, result.output
    (line,) = out.read_text().splitlines()[1:]
    assert "pipeline pipelines_for_tests:records_metadata already applied at generate time" in line
    assert not (records / "000000.json").exists()  # not called a second time
    from pipelines_for_tests import records_metadata

    (row,) = run([item], ["classic"], ["perspective"], pipeline=records_metadata)  # the same function, a callable
    assert not row["ok"] and "already applied at generate time" in row["reason"]
    assert not (records / "000000.json").exists()
    run([item], ["classic"], ["perspective"], pipeline="pipelines_for_tests:records_metadata_again")
    again = json.loads((records / "000000.json").read_text())["metadata"]
    assert again["pipeline_at_generate"] == truth["pipeline"] and again["raw_image"] == raw
    mosaic = cv2.imread(raw, cv2.IMREAD_UNCHANGED)  # what a user's demosaic reads
    assert mosaic.shape == (48, 64) and mosaic.dtype == np.uint16


def test_a_configs_pipeline_that_cannot_be_loaded_touches_no_folder(tmp_path):
    config = _write(tmp_path / "p.toml", TINY_DATASET.format(lens="") + '[pipeline]\nfunction = "no_such_isp:f"\n')
    result = CliRunner().invoke(main, ["generate", str(config), "--out", str(tmp_path / "data")])
    assert result.exit_code == 1 and "cannot use pipeline 'no_such_isp:f': cannot import module" in result.output
    assert not (tmp_path / "data").exists() and "Traceback" not in result.output


def test_a_changed_pipeline_file_is_not_resumed(tmp_path, monkeypatch):
    module = tmp_path / "my_isp_for_resume.py"
    module.write_text("def develop(image, metadata):\n    return image\n", encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "data"
    args = ("--count", "1", "--pipeline", "my_isp_for_resume:develop")
    assert _generate(tmp_path, out, *args).exit_code == 0
    assert _generate(tmp_path, out, *args).exit_code == 0  # the same file: resumed
    module.write_text("def develop(image, metadata):\n    return image  # changed\n", encoding="utf-8")
    result = _generate(tmp_path, out, *args)
    assert result.exit_code == 1 and "another pipeline: my_isp_for_resume:develop's file" in result.output, (
        result.output
    )


def test_generate_pipeline_on_exr_sensor_images_writes_float_exr(tmp_path):
    from checkerpose.eval.items import read_image

    text = (
        TINY_DATASET.format(lens="").replace("count = 2", "count = 1").replace("bits = 16", 'bits = 16\nformat = "exr"')
    )
    config = _write(tmp_path / "exr.toml", text)
    for folder, extra in (("plain", []), ("processed", ["--pipeline", "test_cli_realism:negative"])):
        result = CliRunner().invoke(
            main, ["generate", str(config), "--out", str(tmp_path / folder), "--no-progress", *extra]
        )
        assert result.exit_code == 0, result.output
    original = read_image(tmp_path / "plain" / "000000_sensor.exr")
    image = read_image(tmp_path / "processed" / "000000_sensor.exr")
    assert original.max() > original.min() and np.array_equal(image, (1.0 - original).astype(np.float32))


def test_generate_owns_the_jpeg_and_raw_mosaic_of_its_items(tmp_path):
    out = tmp_path / "data"
    chain = 'bits = 16\nbayer = "RGGB"\ntone = "srgb"\njpeg_quality = 80'
    config = _write(tmp_path / "jpeg.toml", TINY_DATASET.format(lens="").replace("bits = 16", chain))
    assert CliRunner().invoke(main, ["generate", str(config), "--out", str(out), "--no-progress"]).exit_code == 0
    made = {"000000.jpg", "000000_raw.png", "000000.exr", "000000.json", "000001.jpg", "000001_raw.png"}
    assert made <= {p.name for p in out.iterdir()}
    before = (out / "000000.jpg").stat().st_mtime_ns
    assert CliRunner().invoke(main, ["generate", str(config), "--out", str(out), "--no-progress"]).exit_code == 0
    assert (out / "000000.jpg").stat().st_mtime_ns == before  # complete items (their .jpg) are not made again
    (out / "mine.jpg").write_bytes(b"a user's file")
    plain = _write(tmp_path / "plain.toml", TINY_DATASET.format(lens=""))
    result = CliRunner().invoke(main, ["generate", str(plain), "--out", str(out), "--no-progress", "--force"])
    assert result.exit_code == 0, result.output
    names = {p.name for p in out.iterdir()}
    assert not any(n.endswith(".jpg") or n.endswith("_raw.png") for n in names - {"mine.jpg"})  # removed as owned
    assert "mine.jpg" in names and {"000000.png", "000001.png"} <= names


def test_generate_records_a_broken_pipeline_as_failed_items(tmp_path):
    out = tmp_path / "broken"
    result = _generate(tmp_path, out, "--pipeline", "test_cli_realism:broken")
    assert result.exit_code == 1 and "no item could be made" in result.output, result.output
    failures = json.loads((out / "failures.json").read_text())
    assert failures.keys() == {"000000", "000001"}
    assert "pipeline test_cli_realism:broken raised RuntimeError: the ISP is broken" in failures["000000"]


@pytest.mark.parametrize("command", ["generate", "run", "regress"])
@pytest.mark.parametrize(
    "pipeline, message",
    [("nocolon", "expected 'module:function'"), ("no_such_module_here:f", "cannot import module")],
)
def test_a_pipeline_that_cannot_be_loaded_is_a_usage_error(tmp_path, command, pipeline, message, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = {
        "generate": ["generate", "--preset", "small", "--out", "data"],
        "run": ["run", ".", "--out", "r.csv"],
        "regress": ["regress"],
    }[command]
    result = CliRunner().invoke(main, [*args, "--pipeline", pipeline])
    assert result.exit_code == 2 and message in result.output and "--pipeline" in result.output, result.output
    assert "Traceback" not in result.output and not (tmp_path / "data").exists() and not (tmp_path / "r.csv").exists()


def test_generate_pipeline_with_jpeg_sensor_images_is_a_usage_error(tmp_path):
    result = CliRunner().invoke(
        main,
        ["generate", "--preset", "realism", "--out", str(tmp_path / "d"), "--pipeline", "test_cli_realism:negative"],
    )
    assert result.exit_code == 2 and "expected [sensor].jpeg_quality = 0 with --pipeline" in result.output, (
        result.output
    )
    assert not (tmp_path / "d").exists()


def test_run_pipeline_reaches_every_item(tmp_path):
    data = tmp_path / "data"
    assert _generate(tmp_path, data).exit_code == 0
    out = tmp_path / "r.csv"
    args = ["run", str(data), "--out", str(out), "--detector", "classic", "--estimator", "perspective"]
    result = CliRunner().invoke(main, [*args, "--pipeline", "test_cli_realism:broken", "--no-progress"])
    assert result.exit_code == 0, result.output
    lines = out.read_text().splitlines()[1:]
    assert sorted(line.split(",")[0] for line in lines) == ["000000", "000001"]  # each item failed, before its subsets
    assert all(line.split(",")[5] == "false" for line in lines)
    assert all("pipeline test_cli_realism:broken raised RuntimeError: the ISP is broken" in line for line in lines)


@pytest.mark.parametrize(
    "suite_pipeline, option, expected",
    [
        (None, None, None),
        ("test_cli_realism:negative", None, "test_cli_realism:negative"),
        ("test_cli_realism:negative", "test_cli_realism:to_8_bits", "test_cli_realism:to_8_bits"),
    ],
)
def test_regress_passes_the_option_or_the_suites_pipeline_to_the_gate(
    tmp_path, monkeypatch, suite_pipeline, option, expected
):
    from checkerpose.eval import regress as gate

    suite = (Path(__file__).parents[1] / "eval" / "presets" / "suites" / "ci.toml").read_text(encoding="utf-8")
    if suite_pipeline:
        suite = suite.replace("[tolerances]", f'[pipeline]\nfunction = "{suite_pipeline}"\n\n[tolerances]', 1)
    path = _write(tmp_path / "ci.toml", suite)
    seen = {}

    def measure(loaded, detector, estimator, **kwargs):
        seen.update(kwargs, suite_pipeline=loaded.pipeline)
        raise gate.RegressError("measured nothing: a stand-in for the gate")

    monkeypatch.setattr(gate, "measure", measure)
    committed = Path(__file__).parents[1] / "eval" / "presets" / "suites" / "ci_baseline.json"
    baseline = json.loads(committed.read_text(encoding="utf-8"))  # a real baseline: its spreads are read
    monkeypatch.setattr(gate, "load_baseline", lambda *args: baseline)
    args = ["regress", "--suite", str(path)] + (["--pipeline", option] if option else [])
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2 and "a stand-in for the gate" in result.output, result.output
    assert seen["pipeline"] == expected and seen["suite_pipeline"] == suite_pipeline


@pytest.mark.parametrize("item_id", ["manifest", "failures", "Manifest"])
def test_render_refuses_an_id_whose_truth_would_be_a_datasets_own_file(tmp_path, item_id):
    config = _write(tmp_path / "tiny.toml", TINY_MONTECARLO.format(lens=""))
    out = tmp_path / "o"
    out.mkdir()
    (out / "manifest.json").write_text("{}")
    args = ["render", "--config", str(config), "--spp", "1", "--out", str(out), "--id", item_id, "--force"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code != 0 and "expected an item id other than ['failures', 'manifest']" in result.output
    assert (out / "manifest.json").read_text() == "{}"
