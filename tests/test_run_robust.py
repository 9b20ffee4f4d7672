"""`run` survives every bad item and broken plugin, and never scores a mismatch.

Every bad case is a failed row naming the file and what was expected and found; the other items are
still scored against their truth (an independent reference: the renderer's exact projections).
"""

from __future__ import annotations

import json
import shutil
import threading
import time
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from checkerpose import Camera
from checkerpose.estimate import perspective
from checkerpose.eval.cli import main
from checkerpose.eval.config import load, parse_dataset
from checkerpose.eval.dataset import generate
from checkerpose.eval.items import ManifestWarning, SkippedFilesWarning, find_items
from checkerpose.eval.results import (
    PLUGIN_ERROR_PREFIX,
    corners_path,
    matching_corners,
    read_csv,
    read_results,
    write_results,
)
from checkerpose.eval.run import CallTimeout, call_plugin, call_with_timeout, is_builtin, methods, run, score_item


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """Two items of the shipped `small` preset (640 × 480, 9 × 8 board: 56 inner corners)."""
    out = tmp_path_factory.mktemp("small")
    assert generate(load("dataset", "small").replace_count(2), out) == {}
    return out


@pytest.fixture(scope="module")
def horn(tmp_path_factory):
    """One item of the shipped `horn1999` preset (1280 × 1024, 8 × 7 board: 42 inner corners)."""
    out = tmp_path_factory.mktemp("horn")
    assert generate(load("dataset", "horn1999").replace_count(1), out) == {}
    return out


def _copy(folder: Path, to: Path) -> Path:
    shutil.copytree(folder, to)
    return to


def _by_item(rows: list[dict]) -> dict[str, list[dict]]:
    grouped: dict[str, list[dict]] = {}
    for row in rows:
        grouped.setdefault(row["item"], []).append(row)
    return grouped


def _assert_scored_against_truth(rows: list[dict]) -> None:
    """The good item's rows: ok, with the attitude error of a clean render (well under half a degree)."""
    ok = [r for r in rows if r["ok"]]
    assert ok and all(r["rot_err_deg"] < 0.5 for r in ok)


def _edit(key: str, change):
    def apply(truth: dict) -> dict:
        truth[key] = change(truth[key])
        return truth

    return apply


def _delete(key: str):
    def apply(truth: dict) -> dict:
        del truth[key]
        return truth

    return apply


TRUTH_CASES = {
    "not JSON": (lambda text: "{not json", "not valid JSON"),
    "a list": (lambda text: "[1, 2, 3]", "expected a JSON object (the ground truth), found a list"),
    "missing corners": (_delete("corners"), "missing ['corners']"),
    "missing K": (_delete("K"), "missing ['K']"),
    "extra target key": (_edit("target", lambda t: dict(t, colour="red")), "unknown ['colour']"),
    "wrong corner count": (_edit("corners", lambda c: c[:-1]), "expected 56 corners"),
    "non-orthonormal R": (_edit("R", lambda R: (np.array(R) * 1.05).tolist()), "R is not a rotation"),
    "corners not the projections": (
        _edit("corners", lambda c: (np.array(c) + [2.0, 0.0]).tolist()),
        "found them up to 2 px away",
    ),
    "image path with ..": (_edit("image", lambda name: f"../{name}"), "leaves the dataset folder"),
    "absolute image path": (None, "leaves the dataset folder"),  # filled in below with the real path
    "symlink out of the folder": (None, "leaves the dataset folder"),
    # a board of 10^10 corners: refused before an array is built (Target.corners() would need 75 GiB)
    "huge board": (
        _edit("target", lambda t: dict(t, squares_x=100001, squares_y=100000)),
        "expected a board of at most 1000000 inner corners",
    ),
    # standard JSON that no float holds: 1e400 reads as inf, a 400-digit integer overflows a float
    "square count 1e400": (None, "expected finite numbers in target"),
    "square size of 400 digits": (None, "expected finite numbers in target"),
    "K with skew": (
        _edit("K", lambda K: [[K[0][0], 40.0, K[0][2]], K[1], K[2]]),
        "expected K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]",
    ),
    "K with a projective bottom row": (
        _edit("K", lambda K: [K[0], K[1], [0.001, 0.0, 1.0]]),
        "expected K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]",
    ),
    "K[2][2] = 0": (_edit("K", lambda K: [K[0], K[1], [0.0, 0.0, 0.0]]), "expected K = [[fx, 0, cx]"),
    "negative fx": (_edit("K", lambda K: [[-K[0][0], 0.0, K[0][2]], K[1], K[2]]), "with fx, fy > 0"),
    "unknown schema version": (
        _edit("schema", lambda schema: "checkerpose.truth/99"),
        "expected schema checkerpose.truth/1",
    ),
}


@pytest.mark.parametrize("case", list(TRUTH_CASES))
def test_a_bad_truth_file_is_a_failed_row_naming_the_file_and_the_rest_is_scored(small, tmp_path, case):
    folder = _copy(small, tmp_path / "data")
    truth_path = folder / "000001.json"
    change, message = TRUTH_CASES[case]
    truth = json.loads(truth_path.read_text())
    if case == "absolute image path":
        truth["image"] = str((small / truth["image"]).resolve())  # a real image, outside the folder
        text = json.dumps(truth)
    elif case == "symlink out of the folder":
        outside = tmp_path / "elsewhere.png"
        shutil.copyfile(small / truth["image"], outside)
        (folder / "link.png").symlink_to(outside)
        truth["image"] = "link.png"
        text = json.dumps(truth)
    elif case in ("square count 1e400", "square size of 400 digits"):
        key, number = ("squares_x", "1e400") if case == "square count 1e400" else ("square_mm", "1" + "0" * 400)
        truth["target"][key] = "NUMBER"
        text = json.dumps(truth).replace('"NUMBER"', number)
    elif case in ("not JSON", "a list"):
        text = change(truth_path.read_text())
    else:
        text = json.dumps(change(truth))
    truth_path.write_text(text)
    rows = run(find_items(folder), ["classic", "sb"], ["perspective"])
    by_item = _by_item(rows)
    broken = by_item["000001"]
    assert len(broken) == 2  # one failed row per detector: nothing of it is scored
    for row in broken:
        assert row["ok"] is False and row["rot_err_deg"] is None and row["corner_rms_px"] is None
        assert "000001.json" in row["reason"] and message in row["reason"], row["reason"]
    _assert_scored_against_truth(by_item["000000"])


def test_the_corner_count_comes_from_the_board_on_horn1999(horn, tmp_path):
    folder = _copy(horn, tmp_path / "horn")
    truth = json.loads((folder / "000000.json").read_text())
    truth["corners"] = truth["corners"] + [[1.0, 2.0]]
    (folder / "000000.json").write_text(json.dumps(truth))
    (row,) = run(find_items(folder), ["classic"], ["perspective"])
    assert not row["ok"] and "expected 42 corners (the inner corners of a 8×7 board), found 43" in row["reason"]


def test_files_that_are_not_items_are_skipped_with_one_warning(small, tmp_path):
    folder = _copy(small, tmp_path / "data")
    (folder / "notes.json").write_text(json.dumps({"comment": "taken on Tuesday"}))
    (folder / "calibration.json").write_text(json.dumps([1, 2, 3]))
    (folder / "other_tool.json").write_text(json.dumps({"schema": "sometool/2", "K": 1, "corners": 2}))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        items = find_items(folder)
    skipped = [w for w in caught if issubclass(w.category, SkippedFilesWarning)]
    assert len(skipped) == 1
    for name in ("notes.json", "calibration.json", "other_tool.json"):
        assert name in str(skipped[0].message)
    assert [item.name for item in items] == ["000000", "000001"] and not any(item.problem for item in items)


def test_every_generated_truth_file_carries_the_truth_schema_and_is_an_item_alone(small, tmp_path):
    """generate writes ``schema: checkerpose.truth/1``; such a file is an item even with no manifest and its
    image gone (a failed row naming the missing image), never skipped."""
    truth = json.loads((small / "000000.json").read_text())
    assert truth["schema"] == "checkerpose.truth/1"
    folder = tmp_path / "loose"
    folder.mkdir()
    (folder / "000000.json").write_text(json.dumps(truth))
    items = find_items(folder)
    assert [item.name for item in items] == ["000000"]
    rows = run(items, ["classic"], ["perspective"])
    assert rows and not any(row["ok"] for row in rows) and all("000000.png" in row["reason"] for row in rows)


def test_an_item_listed_in_the_manifest_but_missing_is_a_failed_row(small, tmp_path):
    folder = _copy(small, tmp_path / "data")
    (folder / "000001.json").unlink()
    rows = run(find_items(folder), ["classic"], ["perspective"])
    (missing,) = _by_item(rows)["000001"]
    assert not missing["ok"] and "listed in manifest.json but missing" in missing["reason"]


#: A built-in estimator named by its module:function.
SPELLED = "checkerpose.estimate.perspective:perspective"


@pytest.mark.parametrize(
    "detectors, estimators, message",
    [
        (
            ["classic"],
            ["perspective", SPELLED],
            f"estimators 'perspective' and '{SPELLED}' are the same function: expected each estimator once",
        ),
        (["classic"], ["church", "church"], "estimator 'church' is named twice: expected each estimator once"),
        (
            ["checkerpose.detect.harris:saddle_grid", "skimage"],
            ["perspective"],
            "detectors 'checkerpose.detect.harris:saddle_grid' and 'skimage' are the same function: expected each "
            "detector once",
        ),
        (
            ["classic"],
            [perspective, "perspective"],
            f"estimators '{SPELLED}' and 'perspective' are the same function: expected each estimator once",
        ),
    ],
)
def test_one_function_named_twice_is_refused_before_any_item_is_read(small, tmp_path, detectors, estimators, message):
    """Two names of one function would write rows of one (item, detector, estimator, subset) key twice."""
    with pytest.raises(ValueError) as error:
        methods(detectors, estimators)
    assert str(error.value) == message
    with pytest.raises(ValueError) as error:
        run(find_items(small), detectors, estimators)
    assert str(error.value) == message
    if all(isinstance(name, str) for name in estimators):
        options = [word for d in detectors for word in ("--detector", d)]
        options += [word for e in estimators for word in ("--estimator", e)]
        result = _run_cli(small, "--out", tmp_path / "r.csv", *options)
        assert result.exit_code == 1 and message in result.output and "Traceback" not in result.output, result.output
        assert not (tmp_path / "r.csv").exists()


def test_a_builtin_named_by_its_module_function_keeps_that_name_and_stays_a_builtin(small, tmp_path):
    rows = run(find_items(small), ["classic"], [SPELLED, "projective"])
    assert {row["estimator"] for row in rows} == {SPELLED, "projective"}
    _assert_scored_against_truth(rows)
    write_results(rows, tmp_path / "r.csv")
    assert len(read_results(tmp_path / "r.csv")) == len(rows)  # one row per key: it reads back
    # our code: its ValueError is its refusal of an input (passed on), not a plugin error
    assert is_builtin(SPELLED) and is_builtin("checkerpose.detect.harris:saddle_grid")
    assert not is_builtin("plugins_for_tests:estimator_raises") and not is_builtin("no_such_module:f")
    camera = Camera(800.0, 800.0, 319.5, 239.5, 640, 480)
    with pytest.raises(ValueError, match=r"^expected at least 3 points, found 2$"):
        call_plugin(SPELLED, perspective, (np.zeros((2, 3)), np.zeros((2, 2)), camera))


def _damage_manifest(folder: Path, **keys) -> None:
    manifest = json.loads((folder / "manifest.json").read_text())
    (folder / "manifest.json").write_text(json.dumps({**manifest, **keys}))


@pytest.mark.parametrize(
    "damage, key, listed",
    [
        ({"seed": "zero"}, "key 'seed': expected an integer, found 'zero'", ["000000", "000001"]),
        ({"config": None}, "key 'config'", ["000000", "000001"]),
        ({"items": ["000000", "000001", "7"]}, "key 'items': expected a list of item ids", ["000000", "000001", "7"]),
    ],
)
def test_a_damaged_manifest_warns_and_its_listed_items_are_still_expected(small, tmp_path, damage, key, listed):
    """Each item a damaged checkerpose manifest lists without its JSON is a failed row, never dropped."""
    folder = _copy(small, tmp_path / "data")
    _damage_manifest(folder, **damage)
    (folder / "000001.json").unlink()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        items = find_items(folder)
    (warned,) = [w for w in caught if issubclass(w.category, ManifestWarning)]
    assert str(folder / "manifest.json") in str(warned.message) and key in str(warned.message)
    assert [item.name for item in items] == sorted(listed)
    for item in items[1:]:
        assert item.problem.startswith(f"{item.name}.json: listed in manifest.json but missing"), item.problem
    assert not items[0].problem
    result = _run_cli(folder, "--out", tmp_path / "r.csv", "--detector", "classic", "--estimator", "perspective")
    assert result.exit_code == 0, result.output
    assert f"warning: {folder / 'manifest.json'} is damaged: {key}" in result.output
    rows = _by_item(read_csv(tmp_path / "r.csv"))
    assert sorted(rows) == sorted(listed)
    for name in listed[1:]:
        assert [(r["ok"], r["reason"].split(" (")[0]) for r in rows[name]] == [
            (False, f"{name}.json: listed in manifest.json but missing")
        ]


@pytest.mark.parametrize(
    "items, found",
    [("000000", "'000000'"), ([0, 1], "[0, 1]"), (None, "None"), (..., "no such key")],
)
def test_a_damaged_manifest_whose_items_are_unusable_is_a_usage_error_naming_the_key(small, tmp_path, items, found):
    folder = _copy(small, tmp_path / "data")
    manifest = json.loads((folder / "manifest.json").read_text())
    if items is ...:
        del manifest["items"]
    else:
        manifest["items"] = items
    (folder / "manifest.json").write_text(json.dumps(manifest))
    message = (
        f"{folder / 'manifest.json'} is damaged: key 'items': expected a list of item ids (strings), found {found}"
    )
    with pytest.raises(ValueError) as error:
        find_items(folder)
    assert str(error.value).startswith(message)
    result = _run_cli(folder, "--out", tmp_path / "r.csv", "--detector", "classic", "--estimator", "perspective")
    assert result.exit_code == 1 and message in result.output and "Traceback" not in result.output, result.output
    assert not (tmp_path / "r.csv").exists()


@pytest.mark.parametrize("size", [(320, 240), (4, 4)])
def test_an_image_whose_size_differs_from_its_truth_is_a_size_mismatch_never_scored(small, horn, tmp_path, size):
    for source, name in ((small, "small"), (horn, "horn")):
        folder = _copy(source, tmp_path / name)
        image = cv2.imread(str(folder / "000000.png"), cv2.IMREAD_UNCHANGED)
        truth = json.loads((folder / "000000.json").read_text())
        assert image.shape == (truth["height"], truth["width"])
        cv2.imwrite(str(folder / "000000.png"), cv2.resize(image, size, interpolation=cv2.INTER_AREA))
        rows = [r for r in run(find_items(folder), ["classic"], ["perspective"]) if r["item"] == "000000"]
        assert len(rows) == 1 and not rows[0]["ok"] and rows[0]["rot_err_deg"] is None
        assert rows[0]["reason"] == (
            f"size mismatch: 000000.png is {size[0]}×{size[1]} px, expected "
            f"{truth['width']}×{truth['height']} px (from 000000.json)"
        )


def test_a_photograph_of_another_size_than_the_camera_file_is_a_size_mismatch(small, tmp_path):
    truth = json.loads((small / "000000.json").read_text())
    photos = tmp_path / "photos"
    photos.mkdir()
    image = cv2.imread(str(small / "000000.png"), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(photos / "full.png"), image)
    cv2.imwrite(str(photos / "half.png"), cv2.resize(image, (320, 240), interpolation=cv2.INTER_AREA))
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps({"K": truth["K"], "width": 640, "height": 480, "target": truth["target"]}))
    rows = _by_item(run(find_items(photos, camera), ["classic"], ["perspective"]))
    assert [r["reason"] for r in rows["half"]] == [
        "size mismatch: half.png is 320×240 px, expected 640×480 px (from camera.json)"
    ]
    assert any(r["ok"] and r["reproj_rms_px"] < 0.5 for r in rows["full"])


@pytest.mark.parametrize(
    "dist, message",
    [
        ([0.1, 0.01, 0.001], "expected dist to hold 4, 5, 8, 12 or 14 OpenCV distortion coefficients"),
        ([0.1] * 13, "found 13"),
        (["a", 1, 2, 3], "expected dist to be a list of numbers"),
        ([True, 0, 0, 0], "expected dist to be a list of numbers"),
        ([0.1, 0, 0, 0, 0, 0, 0, 0, 0], "expected dist to hold 4, 5, 8, 12 or 14 OpenCV distortion coefficients"),
        ({"k1": 0.1}, "expected dist to be a list of numbers"),
    ],
)
def test_a_camera_file_with_bad_distortion_is_a_usage_error_before_any_work(small, tmp_path, dist, message):
    truth = json.loads((small / "000000.json").read_text())
    photos = tmp_path / "photos"
    photos.mkdir()
    shutil.copyfile(small / "000000.png", photos / "shot.png")
    camera = tmp_path / "camera.json"
    camera.write_text(
        json.dumps({"K": truth["K"], "width": 640, "height": 480, "dist": dist, "target": truth["target"]})
    )
    with pytest.raises(ValueError, match=r"camera\.json") as error:
        find_items(photos, camera)
    assert message in str(error.value)
    result = CliRunner().invoke(
        main,
        [
            "run",
            str(photos),
            "--camera",
            str(camera),
            "--out",
            str(tmp_path / "r.csv"),
            "--detector",
            "classic",
            "--estimator",
            "perspective",
            "--no-progress",
        ],
    )
    assert result.exit_code == 1 and message in result.output and "Traceback" not in result.output
    assert not (tmp_path / "r.csv").exists()


def test_a_dataset_with_exr_sensor_images_is_scored(tmp_path):
    raw = json.loads(json.dumps(load("dataset", "small").raw))
    raw["count"] = 1
    raw["sensor"]["format"] = "exr"
    assert generate(parse_dataset(raw), tmp_path / "exr") == {}
    assert (tmp_path / "exr" / "000000_sensor.exr").exists() and not (tmp_path / "exr" / "000000.png").exists()
    assert cv2.imread(str(tmp_path / "exr" / "000000_sensor.exr"), cv2.IMREAD_UNCHANGED) is None  # OpenCV can't
    corners: list[dict] = []
    rows = run(find_items(tmp_path / "exr"), ["classic"], ["perspective"], corners=corners)
    assert all(r["ok"] for r in rows) and len(rows) == 3
    assert all(r["rot_err_deg"] < 0.5 and r["corner_rms_px"] < 0.3 for r in rows)
    truth = np.array(json.loads((tmp_path / "exr" / "000000.json").read_text())["corners"])
    residuals = np.array([[c["du"], c["dv"]] for c in corners])
    assert len(residuals) == len(truth) and np.max(np.abs(residuals)) < 1.0  # every corner within 1 px of the truth


# --- broken plugins -----------------------------------------------------------------------------

DETECTOR_PLUGINS = {
    "raises": "raised RuntimeError: boom from the detector plugin",
    "wrong_type": "returned ndarray, expected a checkerpose.detect.Detection",
    "wrong_shape": "returned corners of shape (55, 2), expected (56, 2) for a 9×8 board",
}
ESTIMATOR_PLUGINS = {
    "estimator_raises": "raised ZeroDivisionError: boom from the estimator plugin",
    "estimator_wrong_type": "returned dict, expected a checkerpose.estimate.Estimate",
    "estimator_ok_without_pose": "returned ok=True without a pose",
}


@pytest.mark.parametrize("plugin", list(DETECTOR_PLUGINS))
def test_a_broken_detector_plugin_is_a_plugin_error_row_and_the_others_are_scored(small, plugin):
    name = f"plugins_for_tests:{plugin}"
    rows = run(find_items(small), ["classic", name], ["perspective"])
    mine = [r for r in rows if r["detector"] == name]
    assert len(mine) == 2  # one per item
    for row in mine:
        assert not row["ok"] and row["reason"] == f"{PLUGIN_ERROR_PREFIX}{name} {DETECTOR_PLUGINS[plugin]}"
    for rows_of_item in _by_item([r for r in rows if r["detector"] == "classic"]).values():
        _assert_scored_against_truth(rows_of_item)


@pytest.mark.parametrize("plugin", list(ESTIMATOR_PLUGINS))
def test_a_broken_estimator_plugin_is_a_plugin_error_row_and_the_others_are_scored(small, plugin):
    name = f"plugins_for_tests:{plugin}"
    rows = run(find_items(small)[:1], ["classic"], ["perspective", name])
    mine = [r for r in rows if r["estimator"] == name]
    assert {r["subset"] for r in mine} == {"all", "outer4", "three"}
    for row in mine:
        assert not row["ok"] and row["reason"].startswith(f"{PLUGIN_ERROR_PREFIX}{name} {ESTIMATOR_PLUGINS[plugin]}")
    _assert_scored_against_truth([r for r in rows if r["estimator"] == "perspective"])


def test_a_polite_failure_is_not_a_plugin_error(small):
    rows = run(find_items(small)[:1], ["classic"], ["plugins_for_tests:estimator_fails_politely"])
    assert rows and all(not r["ok"] and r["reason"] == "declined" for r in rows)


def test_a_hung_plugin_times_out_in_process_and_is_not_called_again_on_the_item(small):
    start = time.monotonic()
    rows = run(
        find_items(small),
        ["classic", "plugins_for_tests:hangs"],
        ["perspective", "plugins_for_tests:estimator_hangs"],
        call_timeout_s=0.5,
    )
    elapsed = time.monotonic() - start
    assert elapsed < 20  # 2 items × (one detector + one estimator call) × 0.5 s, plus the real work
    hung_detector = [r for r in rows if r["detector"] == "plugins_for_tests:hangs"]
    assert [r["reason"] for r in hung_detector] == [
        f"{PLUGIN_ERROR_PREFIX}plugins_for_tests:hangs did not return within 0.5 s"
    ] * 2
    hung_estimator = [r for r in rows if r["estimator"] == "plugins_for_tests:estimator_hangs"]
    assert len(hung_estimator) == 6 and not any(r["ok"] for r in hung_estimator)
    reasons = [r["reason"] for r in hung_estimator]
    assert reasons.count(f"{PLUGIN_ERROR_PREFIX}plugins_for_tests:estimator_hangs did not return within 0.5 s") == 2
    assert (
        sum(r.startswith(f"{PLUGIN_ERROR_PREFIX}plugins_for_tests:estimator_hangs not called again") for r in reasons)
        == 4
    )
    _assert_scored_against_truth([r for r in rows if r["estimator"] == "perspective"])


def test_broken_plugins_in_the_local_process_pool_are_rows_too(small):
    # cv_sqpnp: a fresh worker's first `perspective` call compiles numba kernels, longer than this short limit
    args = (["classic", "plugins_for_tests:hangs", "plugins_for_tests:raises"], ["cv_sqpnp"])
    # 3 s: room for classic's first call in a fresh worker on a loaded machine (0.6-1.2 s measured)
    rows = run(find_items(small), *args, workers=2, call_timeout_s=3.0)
    reasons = {r["detector"]: r["reason"] for r in rows if r["detector"] != "classic"}
    assert reasons["plugins_for_tests:hangs"].endswith("hangs did not return within 3 s")
    assert reasons["plugins_for_tests:raises"].endswith("raised RuntimeError: boom from the detector plugin")
    _assert_scored_against_truth([r for r in rows if r["detector"] == "classic"])
    assert rows == run(find_items(small), *args, call_timeout_s=3.0)  # the same rows in-process


def test_the_timeout_works_outside_the_main_thread_as_under_dask(small):
    """dask runs tasks in worker threads, where SIGALRM cannot be set: the call is abandoned in a helper thread."""
    item = find_items(small)[0]
    result: dict = {}

    def task():
        start = time.monotonic()
        result["rows"] = score_item(item, ["plugins_for_tests:hangs"], ["perspective"], call_timeout_s=0.3)
        try:
            call_with_timeout(time.sleep, (5,), 0.2)
        except CallTimeout:
            result["timed_out"] = True
        result["elapsed"] = time.monotonic() - start

    worker = threading.Thread(target=task)
    worker.start()
    worker.join(30)
    assert result["rows"][0]["reason"] == f"{PLUGIN_ERROR_PREFIX}plugins_for_tests:hangs did not return within 0.3 s"
    assert result["timed_out"] and result["elapsed"] < 3
    assert call_with_timeout(divmod, (7, 2), 0.5) == (3, 1)  # a call that returns in time returns its value


# --- the command: --out, the corner file, the summary ---------------------------------------------


def _run_cli(*args):
    return CliRunner().invoke(main, ["run", *map(str, args), "--no-progress"])


@pytest.mark.parametrize(
    "out, status, message",
    [
        ("missing/r.csv", 1, "does not exist"),
        ("r.txt", 1, "expected RESULTS.csv or RESULTS.parquet"),
        ("existing.csv", 1, "pass --force"),
        ("stale.csv", 1, "stale_corners.csv exist(s); pass --force"),
        ("folder.csv", 2, "is a directory"),  # click's own check of --out
    ],
)
def test_out_is_validated_before_any_work(small, tmp_path, monkeypatch, out, status, message):
    (tmp_path / "existing.csv").write_text("mine\n")
    (tmp_path / "stale_corners.csv").write_text("mine\n")
    (tmp_path / "folder.csv").mkdir()
    calls = tmp_path / "calls.txt"
    monkeypatch.setenv("CHECKERPOSE_TEST_CALLS", str(calls))
    result = _run_cli(
        small, "--out", tmp_path / out, "--detector", "plugins_for_tests:records_calls", "--estimator", "perspective"
    )
    assert result.exit_code == status and message in result.output and "Traceback" not in result.output, result.output
    assert not calls.exists()  # refused before a single detector call
    assert (tmp_path / "existing.csv").read_text() == "mine\n" and (
        tmp_path / "stale_corners.csv"
    ).read_text() == "mine\n"
    assert not (tmp_path / "missing").exists()


def test_results_and_corners_carry_one_run_id_and_force_replaces_both(small, tmp_path):
    out = tmp_path / "r.csv"
    first = _run_cli(small, "--out", out, "--detector", "classic", "--estimator", "perspective")
    assert first.exit_code == 0, first.output
    rows, corners = read_csv(out), read_csv(corners_path(out))
    assert len(corners) == 2 * 56 and {r["run_id"] for r in rows} == {c["run_id"] for c in corners}
    assert len({r["run_id"] for r in rows}) == 1 and matching_corners(out, rows) == (corners, "")
    old_corners = corners_path(out).read_bytes()
    # a run that finds no corner must not leave the old corner file beside its results
    again = _run_cli(
        small, "--out", out, "--detector", "plugins_for_tests:finds_nothing", "--estimator", "perspective", "--force"
    )
    assert again.exit_code == 0, again.output
    assert read_csv(corners_path(out)) == [] and corners_path(out).read_bytes() != old_corners
    new_rows = read_csv(out)
    assert {r["run_id"] for r in new_rows} != {r["run_id"] for r in rows}
    # a stale corner file put back by hand is detected, not shown
    corners_path(out).write_bytes(old_corners)
    shown, why = matching_corners(out, new_rows)
    assert shown == [] and "from another run" in why


def test_the_command_records_every_failure_counts_them_and_exits_0(small, tmp_path):
    folder = _copy(small, tmp_path / "data")
    (folder / "000001.json").write_text("[]")
    (folder / "notes.json").write_text("{}")
    out = tmp_path / "r.csv"
    result = _run_cli(
        folder,
        "--out",
        out,
        "--detector",
        "classic",
        "--detector",
        "plugins_for_tests:raises",
        "--estimator",
        "perspective",
    )
    assert result.exit_code == 0, result.output
    rows = read_csv(out)
    failed = [r for r in rows if not r["ok"]]
    plugin = [r for r in failed if r["reason"].startswith(PLUGIN_ERROR_PREFIX)]
    assert len(plugin) == 1 and len(failed) == 1 + 2  # the plugin on item 0; item 1 for both detectors
    assert (
        f"{len(rows)} rows, {len(rows) - len(failed)} ok, {len(failed)} failed ({len(plugin)} plugin error)"
        in result.output
    )
    assert "warning: skipped 1 file(s)" in result.output and "notes.json" in result.output


def test_a_plugin_that_kills_its_worker_process_is_a_recorded_plugin_error_and_the_run_goes_on(small, tmp_path):
    out = tmp_path / "r.csv"
    result = _run_cli(
        small,
        "--out",
        out,
        "--detector",
        "plugins_for_tests:kills_the_process",
        "--detector",
        "classic",
        "--estimator",
        "cv_sqpnp",
        "--workers",
        "2",
    )
    assert result.exit_code == 0 and "Traceback" not in result.output, result.output
    rows = read_csv(out)
    dead = [r for r in rows if r["detector"] == "plugins_for_tests:kills_the_process"]
    assert [r["reason"] for r in dead] == [
        f"{PLUGIN_ERROR_PREFIX}plugins_for_tests:kills_the_process ended its worker process (exit status 3) "
        f"while scoring {item}"
        for item in ("000000", "000001")
    ]
    assert "(2 plugin errors)" in result.output
    for rows_of_item in _by_item([r for r in rows if r["detector"] == "classic"]).values():
        _assert_scored_against_truth(rows_of_item)  # the item is scored again without the plugin that died


# --- plugins that end, hang or fool their process, and estimates taken on trust (QA findings) ------


def test_a_plugin_ending_its_interpreter_with_status_0_or_a_segfault_is_a_plugin_error(small):
    """In-process, os._exit(0) ended `run` with status 0 and no CSV; a user plugin now runs in a child."""
    names = ["plugins_for_tests:exits_0", "plugins_for_tests:segfaults"]
    rows = run(find_items(small)[:1], ["classic", *names], ["perspective"])
    reasons = {r["detector"]: r["reason"] for r in rows if r["detector"] in names}
    assert reasons == {
        names[0]: f"{PLUGIN_ERROR_PREFIX}{names[0]} ended its worker process (exit status 0) while scoring 000000",
        names[1]: f"{PLUGIN_ERROR_PREFIX}{names[1]} ended its worker process (killed by signal SIGSEGV) while "
        "scoring 000000",
    }
    _assert_scored_against_truth([r for r in rows if r["detector"] == "classic"])


def test_the_timeout_cannot_be_swallowed_by_except_exception(small):
    """CallTimeout is a BaseException: `except Exception` in a plugin cannot catch it (in-process)."""
    assert not issubclass(CallTimeout, Exception)
    start = time.monotonic()
    rows = score_item(
        find_items(small)[0], ["plugins_for_tests:hangs_swallowing_exceptions"], ["perspective"], call_timeout_s=0.3
    )
    assert rows[0]["reason"] == (
        f"{PLUGIN_ERROR_PREFIX}plugins_for_tests:hangs_swallowing_exceptions did not return within 0.3 s"
    )
    assert time.monotonic() - start < 5


def test_a_plugin_swallowing_even_the_timeout_has_its_process_killed(small):
    from checkerpose.eval.parallel import KILL_GRACE_S

    name = "plugins_for_tests:hangs_swallowing_everything"
    start = time.monotonic()
    # 3 s: room for classic's first call in a fresh worker on a loaded machine (0.6-1.2 s measured)
    rows = run(find_items(small)[:1], ["classic", name], ["perspective"], call_timeout_s=3.0)
    assert time.monotonic() - start < 3.0 + KILL_GRACE_S + 15  # the call, the grace, a fresh worker, the scoring
    assert [r["reason"] for r in rows if r["detector"] == name] == [
        f"{PLUGIN_ERROR_PREFIX}{name} did not return within 3 s (its worker process was killed "
        f"{KILL_GRACE_S:g} s later) while scoring 000000"
    ]
    _assert_scored_against_truth([r for r in rows if r["detector"] == "classic"])


def test_an_estimate_with_ok_not_a_boolean_is_a_plugin_error_and_the_other_rows_stay(small):
    name = "plugins_for_tests:estimator_ok_is_a_string"
    rows = run(find_items(small)[:1], ["classic"], ["perspective", name])
    mine = [r for r in rows if r["estimator"] == name]
    assert len(mine) == 3 and all(
        r["reason"] == f"{PLUGIN_ERROR_PREFIX}{name} returned ok='no' (str), expected True or False" for r in mine
    )
    perspective = [r for r in rows if r["estimator"] == "perspective"]
    assert {r["subset"] for r in perspective} == {"all", "outer4", "three"}
    _assert_scored_against_truth(perspective)


def test_each_detector_gets_its_own_copy_of_the_image(small):
    rows = run(find_items(small)[:1], ["plugins_for_tests:blanks_the_image", "classic"], ["perspective"])
    _assert_scored_against_truth([r for r in rows if r["detector"] == "classic"])


def test_complex_corners_from_a_plugin_are_a_plugin_error(small):
    name = "plugins_for_tests:complex_corners"
    rows = run(find_items(small)[:1], [name], ["perspective"])
    assert [r["reason"] for r in rows] == [
        f"{PLUGIN_ERROR_PREFIX}{name} returned corners of dtype complex128, expected real numbers (pixels)"
    ]


def test_a_pose_behind_the_camera_is_refused_and_the_reprojection_rms_is_runs_own(small):
    behind, liar = "plugins_for_tests:estimator_behind_the_camera", "plugins_for_tests:estimator_claims_rms_0"
    item = find_items(small)[0]
    corner_rows: list[dict] = []
    rows = run([item], ["classic"], [behind, liar], corners=corner_rows)
    refused = [r for r in rows if r["estimator"] == behind]
    assert len(refused) == 3 and not any(r["ok"] for r in refused)
    assert all("target points behind the camera (z ≤ 0)" in r["reason"] and r["rot_err_deg"] is None for r in refused)
    # the liar's pose (identity attitude, 1 m ahead) reprojected by OpenCV onto the detected corners
    detected = np.array([[c["u_true"] + c["du"], c["v_true"] + c["dv"]] for c in corner_rows])
    truth = json.loads((small / "000000.json").read_text())
    from checkerpose.subsets import subset_indices

    for row in (r for r in rows if r["estimator"] == liar):
        index = subset_indices(item.target.corners(), row["subset"])
        projected, _ = cv2.projectPoints(
            item.target.corners()[index], np.zeros(3), np.array([0.0, 0.0, 1000.0]), np.array(truth["K"]), None
        )
        expected = np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - detected[index]) ** 2, axis=1)))
        assert row["ok"] and expected > 10 and row["reproj_rms_px"] == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize(
    "K, found",
    [
        ([[800.0, 40.0, 319.5], [0.0, 800.0, 239.5], [0.0, 0.0, 1.0]], "40"),
        ([[800.0, 0.0, 319.5], [0.0, 800.0, 239.5], [0.001, 0.0, 1.0]], "0.001"),
    ],
)
def test_a_camera_file_whose_K_is_not_a_pinhole_is_a_usage_error_naming_the_file(small, tmp_path, K, found):
    truth = json.loads((small / "000000.json").read_text())
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps({"K": K, "width": 640, "height": 480, "target": truth["target"]}))
    with pytest.raises(ValueError, match=r"camera\.json") as error:
        find_items(small, camera)
    assert "expected K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, found" in str(error.value)
    assert found in str(error.value).split("found", 1)[1]


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux /proc (a folder where no file can be made)")
def test_out_in_a_folder_where_no_file_can_be_created_is_refused_before_any_work(small, tmp_path, monkeypatch):
    calls = tmp_path / "calls.txt"
    monkeypatch.setenv("CHECKERPOSE_TEST_CALLS", str(calls))
    result = _run_cli(
        small, "--out", "/proc/r.csv", "--detector", "plugins_for_tests:records_calls", "--estimator", "perspective"
    )
    assert (
        result.exit_code == 1
        and "cannot write /proc/r.csv: a file cannot be created in the folder /proc" in result.output
    ), result.output
    assert not calls.exists()


def test_the_default_detectors_are_the_built_ins_that_take_the_items_target_and_peers_run_only_when_named():
    """Hand-listed: classic, sb and skimage take a checker, charuco only a ChArUco board; a peer's detector or
    estimator (checkerpose[peers]) is never a default, and is called like a user's plugin (supervised)."""
    from checkerpose.eval.run import PEERS, default_detectors

    assert default_detectors(["checker"]) == ["classic", "sb", "skimage"]
    assert default_detectors(["charuco"]) == ["charuco"]
    detectors, estimators = methods(None, None, ["checker"])
    assert detectors == ["classic", "sb", "skimage"]
    builtin_estimators = ["projective", "projective_svd", "perspective", "church", "church4"]
    builtin_estimators += ["cv_iterative", "cv_ippe", "cv_sqpnp", "cv_epnp", "cv_ap3p", "ransac", "cv_ransac"]
    assert estimators == builtin_estimators
    assert PEERS <= {"cbdetect", "chess", "poselib", "poselib_ransac", "pycolmap"}
    for peer in PEERS:
        assert not is_builtin(peer)  # a peer's native code may end its process: supervised like a plugin


def test_a_peer_estimator_in_run_ends_its_workers_quietly(small, tmp_path):
    """pycolmap installs glog's signal handler, which printed "*** SIGTERM received …" and a stack trace
    when multiprocessing terminated the idle supervised workers at exit: they are asked to return first."""
    import subprocess
    import sys

    pytest.importorskip("pycolmap")
    out = tmp_path / "r.csv"
    command = [sys.executable, "-m", "checkerpose.eval.cli", "run", str(small), "--out", str(out)]
    done = subprocess.run(
        [*command, "--detector", "classic", "--estimator", "pycolmap", "--no-progress"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0 and out.is_file(), done.stderr
    assert "SIGTERM" not in done.stderr and "stack trace" not in done.stderr, done.stderr
