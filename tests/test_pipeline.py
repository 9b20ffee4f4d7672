"""The image-pipeline hook: a user's ``fn(image, metadata) -> image`` on the sensor image before detection.

References: the renderer's exact corner projections (the truth), an exact half-pixel shift (every corner
moves by +0.5 px in u), BT.601's luma weights written out (OpenCV's documented COLOR_BGR2GRAY), OpenCV's
``imread``, and the truth JSON itself for the metadata.
"""

from __future__ import annotations

import functools
import hashlib
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from pipelines_for_tests import METADATA_FOLDER_VARIABLE

from checkerpose.eval.config import load
from checkerpose.eval.dataset import generate
from checkerpose.eval.items import find_items, read_image
from checkerpose.eval.pipeline import (
    PipelineError,
    apply_pipeline,
    load_pipeline,
    pipeline_metadata,
    pipeline_provenance,
    to_grey,
)
from checkerpose.eval.results import PLUGIN_ERROR_PREFIX
from checkerpose.eval.run import call_plugin, run
from checkerpose.eval.run import score_item as score_item_in_process
from checkerpose.eval.scoring import score_item

TESTS = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """Two items of the shipped `small` preset (640 × 480, 9 × 8 board: 56 inner corners, 8-bit sensor)."""
    out = tmp_path_factory.mktemp("small")
    assert generate(load("dataset", "small").replace_count(2), out) == {}
    return out


def _scored(item, detectors, pipeline=None):
    """An item's rows and corner residuals, in this process (the supervised path is tested through `run`)."""
    return score_item(item, detectors, ["perspective"], functools.partial(call_plugin, timeout_s=5.0), None, pipeline)


def _positions(corners: list[dict], item: str, detector: str) -> np.ndarray:
    """The detected corner positions of one item and detector, (N, 2) pixels, in corner order."""
    mine = sorted((c for c in corners if c["item"] == item and c["detector"] == detector), key=lambda c: c["corner"])
    return np.array([[c["u_true"] + c["du"], c["v_true"] + c["dv"]] for c in mine])


# --- a broken pipeline is a recorded failure of that item's rows, with its reason ---------------------------

BROKEN = {
    "raises": "raised ValueError: the ISP lost its tuning file",
    "wrong_shape": "returned shape (10, 10), expected (480, 640) or (480, 640, 3)",
    "transposed": "returned shape (640, 480), expected (480, 640) or (480, 640, 3)",
    "wrong_dtype": "returned dtype int64, expected uint8, uint16, float32 or float64",
    "returns_nan": "returned 1 NaN or inf pixel value(s), expected finite values",
    "past_full_scale": "returned float32 values in [-0.25, 1.5], expected them in [0, 1] (a float image's full "
    "scale is 1.0)",
    "returns_list": "returned list, expected a numpy ndarray of shape (480, 640) or (480, 640, 3)",
}


@pytest.mark.parametrize("pipeline", list(BROKEN))
def test_a_broken_pipeline_fails_every_row_of_the_item_with_its_reason(small, pipeline):
    name = f"pipelines_for_tests:{pipeline}"
    item = find_items(small)[0]
    rows = score_item_in_process(item, ["classic", "sb"], ["perspective"], pipeline=name)
    assert [r["detector"] for r in rows] == ["classic", "sb"]  # one failed row per detector
    for row in rows:
        assert not row["ok"] and row["reason"] == f"{PLUGIN_ERROR_PREFIX}pipeline {name} {BROKEN[pipeline]}"


def test_a_pipeline_past_the_time_limit_fails_the_items_rows(small):
    item = find_items(small)[0]
    rows = score_item_in_process(
        item, ["classic", "sb"], ["perspective"], call_timeout_s=0.5, pipeline="pipelines_for_tests:hangs"
    )
    assert [r["reason"] for r in rows] == [
        f"{PLUGIN_ERROR_PREFIX}pipeline pipelines_for_tests:hangs did not return within 0.5 s"
    ] * 2


def test_broken_pipelines_in_supervised_workers_are_recorded_and_the_run_goes_on(small):
    """Through `run` (a pipeline runs in a supervised worker): one that ends its worker process fails its
    item's rows, which say so; a good one gives every item's rows."""
    items = find_items(small)
    ended = run(items[:1], ["classic"], ["perspective"], pipeline="pipelines_for_tests:exits")
    assert [r["reason"] for r in ended] == [
        f"{PLUGIN_ERROR_PREFIX}pipeline pipelines_for_tests:exits ended its worker process (exit status 4) "
        "while scoring 000000"
    ]
    good = run(items, ["classic"], ["perspective"], pipeline="pipelines_for_tests:to_colour")
    assert good == run(items, ["classic"], ["perspective"])  # grey → B = G = R → grey: the very same rows


def test_a_pipeline_that_cannot_be_loaded_is_a_usage_error_before_any_work(small):
    with pytest.raises(ValueError, match="cannot use pipeline 'nosuchmodule:isp': cannot import module"):
        run(find_items(small), ["classic"], ["perspective"], pipeline="nosuchmodule:isp")
    with pytest.raises(ValueError, match="expected 'module:function', found 'isp'"):
        load_pipeline("isp")


# --- what a working pipeline changes, against independent references ---------------------------------------


def test_a_half_pixel_shift_moves_every_corner_by_half_a_pixel_in_u(small):
    """warpAffine by +0.5 px (bilinear: the mean of two neighbours, symmetric about the half pixel) moves each
    corner by exactly 0.5 px in u; measured against the renderer's exact corners."""
    for item in find_items(small):
        plain, shifted = _scored(item, ["classic"]), _scored(item, ["classic"], "pipelines_for_tests:shift_half_pixel")
        du = np.array([c["du"] for c in shifted.corners]) - np.array([c["du"] for c in plain.corners])
        dv = np.array([c["dv"] for c in shifted.corners]) - np.array([c["dv"] for c in plain.corners])
        assert len(du) == 56
        assert abs(np.mean(du) - 0.5) < 0.01 and np.max(np.abs(du - 0.5)) < 0.05
        assert abs(np.mean(dv)) < 0.01


def test_a_strong_blur_makes_the_corners_worse(small):
    """σ = 3 px of blur on squares of about 25 px mixes each corner's neighbourhood with its neighbours': the
    corner RMS against the truth grows (the expected direction), yet every corner is still found."""
    before = after = 0.0
    for item in find_items(small):
        plain, blurred = _scored(item, ["classic"]), _scored(item, ["classic"], "pipelines_for_tests:blur")
        assert len(plain.corners) == len(blurred.corners) == 56
        before += plain.rows[0]["corner_rms_px"]
        after += blurred.rows[0]["corner_rms_px"]
    assert after > 1.2 * before


def test_an_inverted_image_keeps_the_corner_positions_but_not_their_numbering(small):
    """The documented effect of a negative: black and white squares swap, so the board's first corner is
    ambiguous. classic (which needs the white quiet zone) does not find the board; sb finds every corner at
    the same position — the same set of points to 1e-6 px — numbered from another corner of the board."""
    item = find_items(small)[0]
    plain, inverted = _scored(item, ["classic", "sb"]), _scored(item, ["classic", "sb"], "pipelines_for_tests:invert")
    classic_row = next(r for r in inverted.rows if r["detector"] == "classic")
    assert not classic_row["ok"] and classic_row["detect_status"] == "not_found"
    before, after = _positions(plain.corners, item.name, "sb"), _positions(inverted.corners, item.name, "sb")
    assert len(after) == 56
    nearest = np.min(np.linalg.norm(after[:, None, :] - before[None, :, :], axis=2), axis=1)
    assert np.max(nearest) < 1e-6  # the same points …
    assert np.max(np.linalg.norm(after - before, axis=1)) > 10  # … not in the same order


def test_a_float_pipeline_image_is_read_at_full_scale_one(small):
    item = find_items(small)[0]
    plain, floated = _scored(item, ["classic"]), _scored(item, ["classic"], "pipelines_for_tests:to_float")
    assert floated.rows[0]["ok"]
    assert abs(floated.rows[0]["corner_rms_px"] - plain.rows[0]["corner_rms_px"]) < 2e-3


def test_the_pipeline_gets_the_sensor_image_and_plain_metadata_from_the_truth(small, tmp_path, monkeypatch):
    monkeypatch.setenv(METADATA_FOLDER_VARIABLE, str(tmp_path))
    rows = run(find_items(small), ["classic"], ["perspective"], pipeline="pipelines_for_tests:records_metadata")
    assert all(r["ok"] for r in rows)
    for item in ("000000", "000001"):
        truth = json.loads((small / f"{item}.json").read_text())
        record = json.loads((tmp_path / f"{item}.json").read_text())
        stored = cv2.imread(str(small / truth["image"]), cv2.IMREAD_UNCHANGED)
        assert record["shape"] == list(stored.shape) and record["dtype"] == str(stored.dtype) == "uint16"
        assert record["metadata"] == {
            "item": item,
            "image": truth["image"],
            "camera": {"K": truth["K"], "width": 640, "height": 480, "dist": [], "model": "opencv"},
            "sensor": truth["sensor"],
            "dtype": "uint16",
            "bits": 16,
            "channels": 1,
            "raw_image": None,  # no Bayer filter: no mosaic
            "pipeline_at_generate": None,
        }
    assert truth["sensor"]["bits"] == 8  # the sensor's own depth is in the sensor settings


@pytest.mark.parametrize(
    "change, problem",
    [
        ({"raw_image": "../elsewhere_raw.png"}, "raw_image '../elsewhere_raw.png' leaves the dataset folder"),
        ({"raw_image": "/tmp/x_raw.png"}, "raw_image '/tmp/x_raw.png' leaves the dataset folder"),
        ({"raw_image": 3}, "expected raw_image to be a file name or null, found 3"),
        ({"pipeline": "isp:develop"}, "expected pipeline to be an object whose function is the 'module:function'"),
        ({"pipeline": {"sha256": "ab"}}, "expected pipeline to be an object whose function"),
    ],
)
def test_a_truths_raw_image_stays_inside_the_folder_and_its_pipeline_record_names_a_function(
    small, tmp_path, change, problem
):
    folder = shutil.copytree(small, tmp_path / "copy")
    truth = json.loads((folder / "000000.json").read_text())
    (folder / "000000.json").write_text(json.dumps(truth | change))
    item = find_items(folder)[0]
    assert item.problem.startswith("000000.json: ") and problem in item.problem
    (folder / "000000.json").write_text(json.dumps(truth | {"raw_image": "000000.png", "pipeline": None}))
    item = find_items(folder)[0]
    assert item.problem == "" and item.raw_image_path == str((folder / "000000.png").resolve())
    assert item.pipeline is None


# --- colour and JPEG images ---------------------------------------------------------------------------------


def _bt601(bgr: np.ndarray) -> np.ndarray:
    """The reference grey, float64: ITU-R BT.601 luma, the weights OpenCV documents for COLOR_BGR2GRAY
    (Y = 0.299 R + 0.587 G + 0.114 B), written out here channel by channel."""
    b, g, r = (bgr[..., k].astype(np.float64) for k in range(3))
    return 0.299 * r + 0.587 * g + 0.114 * b


def test_to_grey_is_the_bt601_luma_for_every_dtype():
    """Integers: the luma rounded to the nearest integer (never more than 0.5 DN off, halves to even, the dtype
    kept); floats: the luma in their dtype (float32's rounding, ≤ 1.2e-7 of the value, 6e-8 at full scale 1)."""
    rng = np.random.default_rng(3)
    colour = rng.uniform(0, 1, (60, 70, 3))
    colour[0, 0] = (1.0, 1.0, 1.0)  # white stays full scale
    for dtype, scale in ((np.uint8, 255), (np.uint16, 65535)):
        image = np.rint(colour * scale).astype(dtype)
        grey = to_grey(image)
        assert grey.dtype == dtype and grey[0, 0] == scale
        np.testing.assert_array_equal(grey, np.rint(_bt601(image)).astype(dtype))
    for dtype, atol in ((np.float32, 1.2e-7), (np.float64, 1e-15)):
        grey = to_grey(colour.astype(dtype))
        assert grey.dtype == dtype and np.max(np.abs(grey - _bt601(colour.astype(dtype)))) <= atol
    # OpenCV's cvtColor, fixed-point on 8 bits, is within 0.5 DN of the exact luma plus its weights' 2⁻¹⁴ rounding
    eight = np.rint(colour * 255).astype(np.uint8)
    assert np.max(np.abs(cv2.cvtColor(eight, cv2.COLOR_BGR2GRAY) - _bt601(eight))) <= 0.5 + 255 * 3 * 2**-14
    flat = rng.uniform(0, 1, (6, 7))
    assert to_grey(flat) is flat


def test_every_grey_of_a_colour_image_is_the_same_bt601_conversion(tmp_path):
    """A colour EXR and a colour PNG read grey are the BT.601 luma of their B, G, R (as the detectors' image,
    to_grey of the colour read, is) — not the mean of R, G, B."""
    import OpenEXR

    rng = np.random.default_rng(5)
    rgb = rng.uniform(0, 1, (24, 32, 3)).astype(np.float32)
    rgb[..., 2] *= 0.2  # unequal channels: the mean would differ from the luma by ~0.1
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"RGB": rgb}) as exr:
        exr.write(str(tmp_path / "colour.exr"))
    bgr = rgb[..., ::-1]
    grey = read_image(tmp_path / "colour.exr")
    assert grey.shape == (24, 32) and np.max(np.abs(grey - _bt601(bgr))) < 2e-7
    assert np.max(np.abs(rgb.mean(axis=2) - _bt601(bgr))) > 0.05  # the test can tell the two apart
    np.testing.assert_array_equal(read_image(tmp_path / "colour.exr", grey=False), bgr)
    np.testing.assert_array_equal(to_grey(read_image(tmp_path / "colour.exr", grey=False)), grey)
    png16 = np.rint(bgr * 65535).astype(np.uint16)
    assert cv2.imwrite(str(tmp_path / "colour.png"), png16)
    np.testing.assert_array_equal(read_image(tmp_path / "colour.png"), np.rint(_bt601(png16)).astype(np.uint16))
    bgra = np.dstack([png16, np.full((24, 32), 7, np.uint16)])  # an alpha channel is dropped, not weighed
    assert cv2.imwrite(str(tmp_path / "alpha.png"), bgra)
    np.testing.assert_array_equal(read_image(tmp_path / "alpha.png"), read_image(tmp_path / "colour.png"))


def test_jpeg_and_colour_png_items_are_found_read_and_scored(small, tmp_path):
    folder = tmp_path / "jpeg"
    shutil.copytree(small, folder)
    truth = json.loads((folder / "000000.json").read_text())
    grey8 = (cv2.imread(str(folder / truth["image"]), cv2.IMREAD_UNCHANGED) >> 8).astype(np.uint8)
    # a colour JPEG (a blue-ish tint: unequal channels) as the sensor image, named <id>.jpg
    tinted = np.dstack([grey8, (grey8 * 0.9).astype(np.uint8), (grey8 * 0.8).astype(np.uint8)])
    assert cv2.imwrite(str(folder / "000000.jpg"), tinted, [cv2.IMWRITE_JPEG_QUALITY, 95])
    (folder / truth["image"]).unlink()
    (folder / "000000.json").write_text(json.dumps(truth | {"image": "000000.jpg"}))
    # and a colour PNG for the other item
    other = json.loads((folder / "000001.json").read_text())
    grey16 = cv2.imread(str(folder / other["image"]), cv2.IMREAD_UNCHANGED)
    assert cv2.imwrite(str(folder / other["image"]), cv2.cvtColor(grey16, cv2.COLOR_GRAY2BGR))
    items = find_items(folder)
    assert [Path(i.image_path).name for i in items] == ["000000.jpg", other["image"]]
    jpeg = read_image(items[0].image_path, grey=False)
    assert jpeg.shape == (480, 640, 3) and jpeg.dtype == np.uint8
    decoded = cv2.imread(str(folder / "000000.jpg"), cv2.IMREAD_COLOR)
    np.testing.assert_array_equal(read_image(items[0].image_path), np.rint(_bt601(decoded)).astype(np.uint8))
    assert read_image(items[1].image_path, grey=False).shape == (480, 640, 3)
    corners: list[dict] = []
    rows = run(items, ["classic"], ["perspective"], corners=corners)
    assert all(r["ok"] for r in rows) and len(corners) == 2 * 56
    assert all(r["corner_rms_px"] < 0.3 and r["rot_err_deg"] < 0.5 for r in rows)


# --- apply_pipeline (for generate) and provenance -----------------------------------------------------------


def test_apply_pipeline_returns_the_checked_image_or_raises_a_worded_pipeline_error():
    from pipelines_for_tests import blur

    image = np.zeros((48, 64), np.uint8)
    image[:24, :32] = 255
    metadata = pipeline_metadata("x", "x.png", _camera(), {}, image)
    np.testing.assert_array_equal(
        apply_pipeline("pipelines_for_tests:blur", image, metadata), cv2.GaussianBlur(image, (0, 0), 3.0)
    )
    assert apply_pipeline(blur, image, metadata).shape == (48, 64)
    cases = {
        "pipelines_for_tests:raises": "pipeline pipelines_for_tests:raises raised ValueError: the ISP lost its tuning",
        "pipelines_for_tests:wrong_shape": "returned shape (10, 10), expected (48, 64) or (48, 64, 3)",
        "pipelines_for_tests:nothing_here": "cannot use pipeline 'pipelines_for_tests:nothing_here': module",
    }
    for name, message in cases.items():
        with pytest.raises(PipelineError) as error:
            apply_pipeline(name, image, metadata)
        assert message in str(error.value)
    with pytest.raises(PipelineError, match=r"returned float32 values in \[-0\.25, 1\.5\], expected them in \[0, 1\]"):
        apply_pipeline("pipelines_for_tests:past_full_scale", image, metadata)
    white = apply_pipeline(lambda image, metadata: np.ones(image.shape), image, metadata)  # 1.0 is full scale
    assert white.dtype == np.float64 and white.max() == 1.0
    with pytest.raises(PipelineError, match=r"pipeline pipelines_for_tests:hangs did not return within 0\.2 s"):
        apply_pipeline("pipelines_for_tests:hangs", image, metadata, timeout_s=0.2)
    assert image[0, 0] == 255  # the caller's image is never the one the pipeline gets


def test_the_provenance_names_the_pipeline_and_its_files_sha256():
    made_with = pipeline_provenance("pipelines_for_tests:blur")
    expected = hashlib.sha256((TESTS / "pipelines_for_tests.py").read_bytes()).hexdigest()
    assert made_with["pipeline"] == "pipelines_for_tests:blur" and made_with["pipeline_sha256"] == expected
    assert Path(made_with["pipeline_file"]).resolve() == TESTS / "pipelines_for_tests.py"
    assert pipeline_provenance(None) == {"pipeline": None, "pipeline_file": None, "pipeline_sha256": None}


def _camera():
    from checkerpose import Camera

    return Camera(50.0, 50.0, 31.5, 23.5, 64, 48)
