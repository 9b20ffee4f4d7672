"""`run` on a distorted camera: the truth's and the camera file's lens, what each estimator is given, residuals.

The distorted item is built by hand, render-free: the analytic oracle's box-filtered board
(:func:`checkerpose.render.oracle.oracle_image`, its texel vertices projected through the lens) and truth
corners from ``cv2.projectPoints`` with the distortion coefficients — the independent reference.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import shutil

import cv2
import numpy as np
import pytest
from pipelines_for_tests import METADATA_FOLDER_VARIABLE
from scipy.spatial.transform import Rotation

from checkerpose import Camera, Pose, Target
from checkerpose.detect import Detection
from checkerpose.eval.items import Item, find_items
from checkerpose.eval.results import PLUGIN_ERROR_PREFIX
from checkerpose.eval.run import call_plugin, run
from checkerpose.eval.scoring import score_item
from checkerpose.render.oracle import oracle_image
from checkerpose.truth import TRUTH_SCHEMA

#: A strong barrel lens on a VGA camera (f = 800 px): corners move up to about 6 px at the board's edge.
DIST = (-0.35, 0.12, 0.001, -0.0005, 0.0)
CAMERA = Camera(800.0, 800.0, 319.5, 239.5, 640, 480, DIST)
TARGET = Target(9, 8, 20.0, 20.0)
ROTATION = Rotation.from_euler("xyz", [25.0, -15.0, 10.0], degrees=True).as_matrix()
POSE = Pose(ROTATION, np.array([0.0, 0.0, 330.0]) - ROTATION @ TARGET.corners().mean(axis=0))


def _opencv_corners(camera: Camera, pose: Pose) -> np.ndarray:
    return cv2.projectPoints(TARGET.corners(), pose.rvec, pose.t, camera.K, camera.dist)[0].reshape(-1, 2)


def _truth(camera: Camera, pose: Pose, image: str) -> dict:
    return {
        "schema": TRUTH_SCHEMA,
        "K": camera.K.tolist(),
        "width": camera.width,
        "height": camera.height,
        "R": pose.R.tolist(),
        "t": pose.t.tolist(),
        "target": TARGET.to_dict(),
        "corners": _opencv_corners(camera, pose).tolist(),
        "image": image,
        "dist": list(camera.distortion),
        "camera_model": camera.model,
    }


@pytest.fixture(scope="module")
def distorted(tmp_path_factory):
    """One distorted item: the oracle's image (8 texels per square, blurred by σ = 0.8 px, 8 bits) + truth."""
    folder = tmp_path_factory.mktemp("distorted")
    radiance = oracle_image(CAMERA, TARGET, POSE, 0.05, 0.95, 0.5, 8)
    image = np.clip(np.round(cv2.GaussianBlur(radiance, (0, 0), 0.8) * 255), 0, 255).astype(np.uint8)
    assert cv2.imwrite(str(folder / "000000.png"), image)
    (folder / "000000.json").write_text(json.dumps(_truth(CAMERA, POSE, "000000.png")))
    return folder


def test_the_truths_dist_and_camera_model_are_the_items_camera(distorted):
    (item,) = find_items(distorted)
    assert not item.problem and item.camera.is_distorted
    assert item.camera.distortion == DIST and item.camera.model == "opencv"
    pinhole = cv2.projectPoints(TARGET.corners(), POSE.rvec, POSE.t, CAMERA.K, None)[0].reshape(-1, 2)
    assert np.max(np.linalg.norm(item.corners - pinhole, axis=1)) > 4.0  # the lens really moves the corners


def test_a_distorted_item_is_scored_through_its_lens_by_builtins_and_plugins(distorted):
    estimators = ["perspective", "pipelines_for_tests:pinhole_pnp"]
    (item,) = find_items(distorted)
    scored = score_item(item, ["classic"], estimators, functools.partial(call_plugin, timeout_s=30.0))  # in-process
    rows, corners = scored.rows, scored.corners
    # the residuals: detected against true corners, both distorted (as the image shows them)
    residuals = np.array([[c["du"], c["dv"]] for c in corners])
    assert len(residuals) == 56 and np.sqrt(np.mean(np.sum(residuals**2, axis=1))) < 0.1
    for estimator in estimators:
        row = next(r for r in rows if r["estimator"] == estimator and r["subset"] == "all")
        assert row["ok"], row["reason"]
        assert row["rot_err_deg"] < 0.05 and row["trans_err_mm"] < 0.2
        assert row["reproj_rms_px"] < 0.1  # through the lens, in distorted pixels, whichever the estimator
    # without the lens the same corners give a pose several times worse: the test can tell the two apart
    detected = _opencv_corners(CAMERA, POSE) + residuals
    _, rvec, _ = cv2.solvePnP(TARGET.corners(), detected, CAMERA.K, None)
    ignored = np.degrees(np.linalg.norm(Rotation.from_matrix(cv2.Rodrigues(rvec)[0] @ POSE.R.T).as_rotvec()))
    assert ignored > 10 * max(r["rot_err_deg"] for r in rows if r["subset"] == "all")


def _stub_item(tmp_path, camera: Camera, pose: Pose) -> Item:
    image = tmp_path / "a.png"
    cv2.imwrite(str(image), np.zeros((camera.height, camera.width), np.uint8))
    return Item("a", str(image), camera, TARGET, pose, _opencv_corners(camera, pose), source="a.json")


def _recording_call(detected: np.ndarray):
    """A plugin call that answers the detector with ``detected`` and runs every estimator, recording its args."""
    given: dict[str, tuple] = {}

    def call(name, function, args):
        if name == "stub_detector":
            return Detection(detected.copy(), "ok", "", np.ones(len(detected), bool), "stub")
        given.setdefault(name, args)
        return function(*args)

    return call, given


def test_builtins_get_the_distorted_corners_and_camera_plugins_the_undistorted_and_the_pinhole(tmp_path, monkeypatch):
    import checkerpose.eval.scoring as scoring

    monkeypatch.setattr(scoring, "get_detector", lambda name: None)
    item = _stub_item(tmp_path, CAMERA, POSE)
    call, given = _recording_call(item.corners)
    score_item(item, ["stub_detector"], ["cv_iterative", "pipelines_for_tests:pinhole_pnp"], call)
    _, points, camera = given["cv_iterative"]
    assert camera == CAMERA and np.array_equal(points, item.corners)
    _, points, camera = given["pipelines_for_tests:pinhole_pnp"]
    assert camera == CAMERA.pinhole and not camera.is_distorted
    # OpenCV's iterative undistortion, run to convergence, is the reference
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    reference = cv2.undistortPoints(
        item.corners.reshape(-1, 1, 2), CAMERA.K, CAMERA.dist, R=None, P=CAMERA.K, criteria=criteria
    ).reshape(-1, 2)
    assert np.max(np.abs(points - reference)) < 1e-6
    exact = cv2.projectPoints(TARGET.corners(), POSE.rvec, POSE.t, CAMERA.K, None)[0].reshape(-1, 2)
    assert np.max(np.abs(points - exact)) < 1e-6  # the pinhole projections of the same rays


#: A lens with a fold: r_d = r − 0.6 r³ peaks at r_d ≈ 0.497 (298 px at f = 600 px); farther out no ray maps there.
FOLDED = Camera(600.0, 600.0, 319.5, 239.5, 640, 480, (-0.6, 0.0, 0.0, 0.0))
FAR_POSE = Pose(np.eye(3), np.array([0.0, 0.0, 800.0]) - TARGET.corners().mean(axis=0))


def test_a_detected_corner_past_the_lens_fold_is_not_used_and_the_rows_say_so(tmp_path, monkeypatch):
    import checkerpose.eval.scoring as scoring

    monkeypatch.setattr(scoring, "get_detector", lambda name: None)
    item = _stub_item(tmp_path, FOLDED, FAR_POSE)
    detected = item.corners.copy()
    detected[0] = (3.0, 3.0)  # 395 px from the centre: past the fold
    assert not FOLDED.undistort_pixels(detected[:1])[1][0]
    call, _ = _recording_call(detected)
    scored = score_item(item, ["stub_detector"], ["perspective", "pipelines_for_tests:pinhole_pnp"], call)
    note = "1 of 56 found corners not used: the opencv lens model cannot be undistorted there"
    assert len(scored.corners) == 56  # the detector's measurement keeps every corner it found
    every = [r for r in scored.rows if r["subset"] == "all"]
    assert len(every) == 2 and all(r["ok"] and r["n_points"] == 55 and note in r["reason"] for r in every)
    assert all(r["rot_err_deg"] < 1e-6 for r in every)  # the other 55 are exact
    (outer,) = [r for r in scored.rows if r["subset"] == "outer4"]  # corner 0 is an outer corner
    assert not outer["ok"] and outer["reason"].startswith("subset outer4 incomplete") and note in outer["reason"]


# --- bad lens values in a truth file or a camera file ------------------------------------------------------

BAD_TRUTH_LENS = {
    "3 coefficients": ({"dist": [0.1, 0.01, 0.001]}, "expected dist to hold 4, 5, 8, 12 or 14 OpenCV distortion"),
    "13 coefficients": ({"dist": [0.0] * 12 + [0.1]}, "found 13"),
    "strings": ({"dist": ["a", "b", "c", "d"]}, "expected dist to be a list of numbers (finite; not strings"),
    "numbers as strings": (
        {"dist": ["-0.2", 0.05, 0.001, -0.001, 0.0]},
        "expected dist to be a list of numbers (finite; not strings, booleans, NaN or inf), found '-0.2' in",
    ),
    "a boolean": ({"dist": [True, 0.0, 0.0, 0.0]}, "found True in [True, 0.0, 0.0, 0.0]"),
    "nested twice": ({"dist": [[[0.1, 0.0, 0.0, 0.0]]]}, "expected dist to be a flat list of numbers (or 1 × n)"),
    # k1 = -3 folds at r = 1/3 (r_d = 2/9 ≈ 0.222), inside the image: its corner is at r_d = hypot(320, 240)/800
    "a lens folding inside the image": (
        {"dist": [-3.0, 0.0, 0.0, 0.0, 0.0]},
        "dist = [-3.0, 0.0, 0.0, 0.0, 0.0] (camera_model 'opencv') cannot be used over the 640×480 image",
    ),
    "a number": ({"dist": 0.1}, "expected dist to be a list of numbers, found 0.1"),
    "unknown model": ({"camera_model": "pinhole"}, "expected camera_model to be one of ['opencv', 'fisheye']"),
    "fisheye without coefficients": (
        {"camera_model": "fisheye", "dist": None},
        "expected dist to hold the 4 fisheye coefficients (k1 k2 k3 k4) for camera_model 'fisheye', found none",
    ),
    "fisheye with five": ({"camera_model": "fisheye"}, "expected dist to hold the 4 fisheye coefficients"),
    "corners through another lens": (
        {"dist": [-0.3, 0.1, 0.001, -0.0005, 0.0]},
        "px away (through the opencv lens of dist and camera_model: are they the lens the corners were projected",
    ),
}


@pytest.mark.parametrize("case", list(BAD_TRUTH_LENS))
def test_a_bad_lens_in_the_truth_is_a_failed_row_naming_the_file_and_key(distorted, tmp_path, case):
    change, message = BAD_TRUTH_LENS[case]
    folder = shutil.copytree(distorted, tmp_path / "bad")
    truth = json.loads((folder / "000000.json").read_text())
    (folder / "000000.json").write_text(json.dumps(truth | change))
    (item,) = find_items(folder)
    assert item.problem.startswith("000000.json: ") and message in item.problem
    (row,) = run([item], ["classic"], ["perspective"])
    assert not row["ok"] and message in row["reason"] and not row["reason"].startswith(PLUGIN_ERROR_PREFIX)


def test_a_truth_whose_corners_lie_past_the_lens_fold_is_refused(tmp_path):
    """Corners projected through a folded lens past its fold (ideal radius > 1/√1.8 ≈ 0.745) are consistent with
    the lens, but undistorting them gives other rays: refused. The fold's image radius, r_d = 0.745 · (1 − 0.6 /
    1.8) ≈ 0.497, is outside a 320 × 240 image (corner radius hypot(160, 120) / 600 = 1/3) and inside the 640 ×
    480 one (2/3): the lens itself is refused over the larger image, before the corners are looked at."""
    folder = tmp_path / "folded"
    folder.mkdir()
    small = dataclasses.replace(FOLDED, width=320, height=240, cx=159.5, cy=119.5)
    near = Pose(np.eye(3), np.array([0.0, 0.0, 110.0]) - TARGET.corners().mean(axis=0))
    ideal = cv2.projectPoints(TARGET.corners(), near.rvec, near.t, small.K, None)[0].reshape(-1, 2)
    assert np.max(np.linalg.norm(small.normalise(ideal), axis=1)) > 0.75
    (folder / "000000.json").write_text(json.dumps(_truth(small, near, "000000.png")))
    (item,) = find_items(folder)
    assert "dist: expected every true corner within the invertible part of the opencv lens model" in item.problem
    assert "past a fold of the model" in item.problem
    (folder / "000000.json").write_text(json.dumps(_truth(FOLDED, near, "000000.png")))
    (item,) = find_items(folder)
    assert "dist = [-0.6, 0.0, 0.0, 0.0] (camera_model 'opencv') cannot be used over the 640×480 image" in item.problem
    assert "where Newton does not converge or the Jacobian determinant is <= 0" in item.problem, item.problem


def test_a_camera_files_dist_and_camera_model_are_the_photographs_camera(distorted, tmp_path):
    photos = tmp_path / "photos"
    photos.mkdir()
    shutil.copyfile(distorted / "000000.png", photos / "shot.png")
    camera_file = tmp_path / "camera.json"
    spec = {"K": CAMERA.K.tolist(), "width": 640, "height": 480, "target": TARGET.to_dict()}
    camera_file.write_text(json.dumps(spec | {"dist": [list(DIST)]}))  # 1 × 5, as OpenCV writes a calibration
    (item,) = find_items(photos, camera_file)
    assert item.camera == CAMERA
    camera_file.write_text(json.dumps(spec | {"dist": [0.1, 0.01, 0.0, 0.0], "camera_model": "fisheye"}))
    (item,) = find_items(photos, camera_file)
    assert item.camera.model == "fisheye" and item.camera.distortion == (0.1, 0.01, 0.0, 0.0)
    camera_file.write_text(json.dumps(spec | {"dist": list(DIST), "camera_model": "kannala"}))
    with pytest.raises(ValueError, match=r"camera\.json: expected camera_model to be one of"):
        find_items(photos, camera_file)
    # the photograph is scored through the lens (no truth: the reprojection error, in distorted pixels)
    camera_file.write_text(json.dumps(spec | {"dist": list(DIST)}))
    rows = run(find_items(photos, camera_file), ["classic"], ["perspective"])
    assert all(r["ok"] and r["reproj_rms_px"] < 0.1 for r in rows)


BAD_CAMERA_FILES = {
    # a dataset config's names for the lens would be ignored, and the photograph scored as a pinhole's
    "config's distortion": (
        {"distortion": list(DIST)},
        "camera.json: unknown key 'distortion'; expected some of K, width, height, dist, camera_model, target (the "
        "camera file spells the config's distortion and model as dist and camera_model: write 'dist')",
    ),
    "config's model": ({"dist": list(DIST), "model": "fisheye"}, "unknown key 'model'; expected some of K,"),
    "a misspelt key": ({"dists": list(DIST)}, "unknown key 'dists'; expected some of K, width, height, dist, "),
    # k1 = -3 folds at r_d = 2/9, inside the image (its corner at r_d = 0.5); k1 = -1e6 folds at once
    "a fold in the image": (
        {"dist": [-3.0, 0.0, 0.0, 0.0, 0.0]},
        "camera.json: dist = [-3.0, 0.0, 0.0, 0.0, 0.0] (camera_model 'opencv') cannot be used over the 640×480",
    ),
    "a fold at the centre": ({"dist": [-1e6, 0.0, 0.0, 0.0, 0.0]}, "dist = [-1000000.0, 0.0, 0.0, 0.0, 0.0]"),
    "numbers as strings": ({"dist": ["0.1", 0, 0, 0]}, "expected dist to be a list of numbers (finite; not strings"),
}


@pytest.mark.parametrize("case", list(BAD_CAMERA_FILES))
def test_a_camera_file_with_an_unknown_key_or_a_folding_lens_is_refused(distorted, tmp_path, case):
    change, message = BAD_CAMERA_FILES[case]
    photos = tmp_path / "photos"
    photos.mkdir()
    shutil.copyfile(distorted / "000000.png", photos / "shot.png")
    camera_file = tmp_path / "camera.json"
    spec = {"K": CAMERA.K.tolist(), "width": 640, "height": 480, "target": TARGET.to_dict()}
    camera_file.write_text(json.dumps(spec | change))
    with pytest.raises(ValueError) as error:
        find_items(photos, camera_file)
    assert str(error.value).startswith(f"the camera file {camera_file}: ") and message in str(error.value), error


def test_an_empty_dist_is_no_lens_for_opencv_and_refused_for_fisheye(distorted, tmp_path):
    """``"dist": []`` — what pipeline metadata writes for a pinhole, and what older camera files hold — is no
    distortion (the pinhole camera of K); a fisheye lens has no such reading: its four coefficients are needed."""
    photos = tmp_path / "photos"
    photos.mkdir()
    shutil.copyfile(distorted / "000000.png", photos / "shot.png")
    camera_file = tmp_path / "camera.json"
    spec = {"K": CAMERA.K.tolist(), "width": 640, "height": 480, "target": TARGET.to_dict()}
    camera_file.write_text(json.dumps(spec | {"dist": []}))
    (item,) = find_items(photos, camera_file)
    assert item.camera == Camera(800.0, 800.0, 319.5, 239.5, 640, 480) and not item.camera.is_distorted
    camera_file.write_text(json.dumps(spec | {"dist": [[]]}))  # OpenCV's 1 × 0
    assert not find_items(photos, camera_file)[0].camera.is_distorted
    camera_file.write_text(json.dumps(spec | {"dist": [], "camera_model": "fisheye"}))
    with pytest.raises(ValueError, match=r"expected dist to hold the 4 fisheye coefficients \(k1 k2 k3 k4\), found 0"):
        find_items(photos, camera_file)
    # a truth file the same way: a pinhole item
    folder = tmp_path / "pinhole"
    folder.mkdir()
    pinhole = CAMERA.pinhole
    (folder / "000000.json").write_text(json.dumps(_truth(pinhole, POSE, "000000.png") | {"dist": []}))
    (item,) = find_items(folder)
    assert item.problem == "" and item.camera == pinhole


def test_a_rendered_lens_bayer_and_jpeg_item_is_scored_through_its_lens(tmp_path, monkeypatch):
    """The shipped `realism` preset (barrel lens, RGGB + demosaic, sRGB, JPEG 90) rendered: its `<id>.jpg` is the
    item's image, its truth's lens the item's camera, and a pinhole plugin given the undistorted corners recovers
    the pose; the residuals are against cv2.projectPoints through the same lens."""
    from checkerpose.eval.config import load
    from checkerpose.eval.dataset import generate

    config = load("dataset", "realism").replace_count(1)
    assert generate(config, tmp_path) == {}
    (item,) = find_items(tmp_path)
    truth = json.loads((tmp_path / "000000.json").read_text())
    assert truth["image"] == "000000.jpg" and item.image_path.endswith("000000.jpg")
    assert item.camera.distortion == tuple(truth["dist"]) and item.camera.is_distorted
    reference = cv2.projectPoints(item.target.corners(), item.pose.rvec, item.pose.t, item.camera.K, item.camera.dist)
    np.testing.assert_allclose(item.corners, reference[0].reshape(-1, 2), atol=1e-9)
    call = functools.partial(call_plugin, timeout_s=30.0)
    scored = score_item(item, ["classic"], ["pipelines_for_tests:pinhole_pnp"], call)
    row = next(r for r in scored.rows if r["subset"] == "all")
    assert row["ok"] and row["n_points"] == 56, row["reason"]
    assert row["corner_rms_px"] < 0.15 and row["rot_err_deg"] < 0.1 and row["reproj_rms_px"] < 0.15
    coloured = score_item(
        item, ["classic"], ["pipelines_for_tests:pinhole_pnp"], call, None, "pipelines_for_tests:to_colour"
    )
    assert coloured.rows == scored.rows  # the JPEG is grey: as B = G = R and back, the very same rows
    # the pipeline's metadata carries the lens and the sensor chain as the truth records them
    records = tmp_path / "metadata"
    records.mkdir()
    monkeypatch.setenv(METADATA_FOLDER_VARIABLE, str(records))
    score_item(item, ["classic"], ["perspective"], call, None, "pipelines_for_tests:records_metadata")
    metadata = json.loads((records / "000000.json").read_text())["metadata"]
    assert metadata["camera"] == {
        "K": truth["K"],
        "width": 640,
        "height": 480,
        "dist": truth["dist"],
        "model": truth["camera_model"],
    }
    assert metadata["sensor"] == truth["sensor"] and metadata["sensor"]["bayer"] == "RGGB"
    assert (metadata["dtype"], metadata["bits"], metadata["channels"]) == ("uint8", 8, 1)
