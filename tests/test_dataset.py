"""Datasets and end-to-end scoring: determinism, resumption, a cluster, bad input, the headline on pixels."""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from checkerpose import Pose
from checkerpose.eval.config import load, parse_dataset
from checkerpose.eval.dataset import generate
from checkerpose.eval.items import find_items
from checkerpose.eval.results import COLUMNS, write_results
from checkerpose.eval.run import run, score_item
from checkerpose.eval.sampling import item_pose
from checkerpose.projection import project


def _digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.glob("[!.]*.*"))}


@pytest.fixture(scope="module")
def small():
    return load("dataset", "small").replace_count(4)


@pytest.fixture(scope="module")
def one_worker(small, tmp_path_factory):
    out = tmp_path_factory.mktemp("w1")
    assert generate(small, out, workers=1) == {}
    return out


def test_items_are_byte_identical_at_1_and_2_workers_and_so_are_results(small, one_worker, tmp_path):
    assert generate(small, tmp_path / "w2", workers=2) == {}
    assert _digests(one_worker) == _digests(tmp_path / "w2")
    assert len([n for n in _digests(one_worker) if n.endswith(".png")]) == 4
    for workers, folder in ((1, one_worker), (2, tmp_path / "w2")):
        rows = run(find_items(folder), ["classic"], ["perspective", "projective"], workers=workers)
        write_results(rows, tmp_path / f"r{workers}.csv")
    assert (tmp_path / "r1.csv").read_bytes() == (tmp_path / "r2.csv").read_bytes()


def test_a_dask_local_cluster_on_loopback_gives_the_same_bytes(small, one_worker, tmp_path):
    from distributed import Client, LocalCluster

    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        ) as cluster,
        Client(cluster) as client,
    ):
        assert generate(small, tmp_path / "dask", executor=client.get_executor()) == {}
        rows = run(find_items(tmp_path / "dask"), ["classic"], ["perspective"], executor=client.get_executor())
    assert _digests(one_worker) == _digests(tmp_path / "dask")
    reference = run(find_items(one_worker), ["classic"], ["perspective"])
    assert rows == reference


def test_item_seeds_do_not_depend_on_the_order_of_work(small):
    assert item_pose(small, 3).rvec.tolist() == item_pose(small.replace_count(50), 3).rvec.tolist()
    assert item_pose(small, 2).rvec.tolist() != item_pose(small, 3).rvec.tolist()


def test_generate_killed_with_sigkill_then_resumed_equals_an_uninterrupted_run(one_worker, tmp_path):
    out = tmp_path / "killed"
    command = [
        sys.executable,
        "-m",
        "checkerpose.eval.cli",
        "generate",
        "--preset",
        "small",
        "--count",
        "4",
        "--out",
        str(out),
        "--no-progress",
    ]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not (out / "000000.json").exists():
        time.sleep(0.02)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    assert (out / "manifest.json").exists() and (out / "000000.json").exists()
    # whatever carries a final name is whole (temporary name, then rename): every image reads back
    from checkerpose.render.output import read_exr

    for image in out.glob("[!.]*.png"):
        assert cv2.imread(str(image), cv2.IMREAD_UNCHANGED) is not None, image
    for exr in out.glob("[!.]*.exr"):
        assert read_exr(exr)[0].shape == (480, 640), exr
    for truth in out.glob("[!.]*.json"):
        json.loads(truth.read_text())
    resumed = subprocess.run(command, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    assert _digests(out) == _digests(one_worker)
    assert not list(out.glob(".*tmp*"))


def test_a_folder_of_another_config_is_refused_without_force(small, one_worker, tmp_path):
    other = parse_dataset(dict(small.raw, seed=99))
    with pytest.raises(FileExistsError, match="another config"):
        generate(other, one_worker)
    assert _digests(one_worker)["manifest.json"]  # untouched
    target = tmp_path / "replace"
    generate(small.replace_count(1), target)
    generate(other.replace_count(1), target, force=True)
    assert json.loads((target / "manifest.json").read_text())["seed"] == 99


def test_manifest_records_the_config_and_the_versions(small, one_worker):
    """(The BOP layout's tests are in tests/test_bop.py.)"""
    manifest = json.loads((one_worker / "manifest.json").read_text())
    assert manifest["config_sha256"] == small.digest and manifest["seed"] == small.seed
    assert manifest["count"] == 4
    truth = json.loads((one_worker / "000002.json").read_text())
    # the versions the renders depend on, as the installed distributions say (the one provenance record)
    installed = {name: importlib.metadata.version(name) for name in ("checkerpose", "mitsuba", "drjit")}
    assert manifest["versions"] == installed
    assert truth["versions"] == {
        "mitsuba": installed["mitsuba"],
        "drjit": installed["drjit"],
        "variant": truth["versions"]["variant"],
        "checkerpose": installed["checkerpose"],
    }
    assert truth["versions"]["variant"] in ("llvm_ad_mono", "scalar_rgb")


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda c: c.update(colour="red"), r"unknown key\(s\) \['colour'\] in the top level"),
        (lambda c: c["poses"].update(tilt_deg=[10.0, 95.0]), r"\[poses\].tilt_deg within \[0, 85\]"),
        (lambda c: c["render"].update(spp=0), r"\[render\].spp in \[1, 65536\] samples per pixel, found 0"),
        (lambda c: c["sensor"].update(noise="loud"), r"\[sensor\].noise in"),
        (lambda c: c.update(count=0), r"expected count in \[1, 10000000\], found 0"),
    ],
)
def test_bad_configs_name_the_key(small, mutate, message):
    raw = json.loads(json.dumps(small.raw))
    mutate(raw)
    with pytest.raises(ValueError, match=message):
        parse_dataset(raw)


def test_bad_items_are_recorded_and_the_rest_is_processed(small, one_worker, tmp_path):
    folder = tmp_path / "broken"
    folder.mkdir()
    for p in one_worker.glob("[!.]*.*"):
        (folder / p.name).write_bytes(p.read_bytes())
    png = folder / "000001.png"
    png.write_bytes(png.read_bytes()[:200])  # truncated
    (folder / "000002.png").unlink()  # missing
    rows = run(find_items(folder), ["classic", "sb"], ["perspective"])
    by_item = {}
    for row in rows:
        by_item.setdefault(row["item"], []).append(row)
    for broken in ("000001", "000002"):
        assert all(not r["ok"] and "cannot read image" in r["reason"] for r in by_item[broken])
    assert any(r["ok"] for r in by_item["000000"]) and any(r["ok"] for r in by_item["000003"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no items"):
        find_items(tmp_path / "empty")


def test_a_board_half_out_of_view_is_a_recorded_failure(small, tmp_path):
    raw = json.loads(json.dumps(small.raw))
    raw["count"] = 2
    raw["poses"] = {
        "list": [
            {"rvec": [0.3, 0.1, 0.2], "tvec": [0.0, 0.0, 700.0]},
            {"rvec": [0.1, 0.1, 0.0], "tvec": [260.0, 0.0, 700.0]},
        ]
    }
    config = parse_dataset(raw)
    assert generate(config, tmp_path / "half") == {}
    rows = run(find_items(tmp_path / "half"), ["classic", "sb", "skimage"], ["perspective"])
    half = [r for r in rows if r["item"] == "000001"]
    assert half and all(r["detect_status"] in ("not_found", "partial") for r in half)
    assert all(r["reason"] for r in half if not r["ok"])
    assert any(r["ok"] for r in rows if r["item"] == "000000")


def test_results_schema_csv_and_parquet(one_worker, tmp_path):
    import pyarrow.parquet as pq

    rows = run(find_items(one_worker)[:1], ["classic"], ["perspective", "church", "church4", "projective"])
    write_results(rows, tmp_path / "r.csv")
    write_results(rows, tmp_path / "r.parquet")
    header = (tmp_path / "r.csv").read_text().splitlines()[0].split(",")
    assert tuple(header) == COLUMNS
    table = pq.read_table(tmp_path / "r.parquet")
    assert table.num_rows == len(rows) and tuple(table.schema.names) == COLUMNS
    subsets = {(r["estimator"], r["subset"]) for r in rows}
    assert ("church", "three") in subsets and ("church4", "outer4") in subsets and ("church", "all") not in subsets
    assert ("perspective", "all") in subsets and ("projective", "three") not in subsets
    with pytest.raises(FileExistsError):
        write_results(rows, tmp_path / "r.csv")
    with pytest.raises(ValueError, match=r"RESULTS\.csv or RESULTS\.parquet"):
        write_results(rows, tmp_path / "r.txt")


def test_photographs_with_lens_distortion_are_undistorted_before_estimation(one_worker, tmp_path):
    """A render distorted with known OpenCV coefficients: undistorting the detected corners recovers the pose."""
    truth = json.loads((one_worker / "000000.json").read_text())
    K = np.array(truth["K"])
    dist = np.array([-0.8, 0.3, 0.001, -0.0005, 0.0])  # strong barrel distortion
    image = cv2.imread(str(one_worker / truth["image"]), cv2.IMREAD_UNCHANGED)
    h, w = image.shape
    # distorted pixel → where it came from in the ideal image
    grid = np.stack(np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)), axis=-1)
    ideal = cv2.undistortPoints(grid.reshape(-1, 1, 2), K, dist, P=K).reshape(h, w, 2).astype(np.float32)
    distorted = cv2.remap(image, ideal[..., 0], ideal[..., 1], cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
    photos = tmp_path / "photos"
    photos.mkdir()
    cv2.imwrite(str(photos / "shot.png"), distorted)
    camera_file = tmp_path / "camera.json"
    camera_file.write_text(
        json.dumps({"K": truth["K"], "width": w, "height": h, "dist": dist.tolist(), "target": truth["target"]})
    )
    item = find_items(photos, camera_file)[0]
    rows = score_item(item, ["classic"], ["perspective", "projective"])
    perspective = next(r for r in rows if r["estimator"] == "perspective" and r["subset"] == "all")
    assert perspective["ok"] and perspective["rot_err_deg"] is None  # no truth with photographs
    assert perspective["reproj_rms_px"] < 0.3
    pose = Pose(truth["R"], truth["t"])
    # compare with the truth by hand: re-estimate from the same undistorted corners
    from checkerpose.detect import classic
    from checkerpose.estimate import perspective as estimate_perspective
    from checkerpose.rotations import attitude_error

    detected = classic(distorted, item.target).corners
    undistorted = cv2.undistortPoints(detected.reshape(-1, 1, 2), K, dist, P=K).reshape(-1, 2)
    good = estimate_perspective(item.target.corners(), undistorted, item.camera.pinhole)
    exact = project(item.target.corners(), pose, item.camera.pinhole)
    assert np.max(np.linalg.norm(detected - exact, axis=1)) > 1.5  # the distortion is really there …
    np.testing.assert_allclose(undistorted, exact, atol=0.3)  # … and undistortion removes it
    assert np.degrees(attitude_error(good.pose.R, pose.R)) < 0.2


def test_an_item_whose_truth_lacks_its_visibility_is_rendered_again_on_resume(tmp_path):
    """generate writes an item's visibility into its truth after the render: an item stopped between the two
    (here: its truth without ``visible``, as a kill there leaves it) is not complete, and resuming gives the
    bytes of an uninterrupted run."""
    config = load("dataset", "small").replace_count(2)
    assert generate(config, tmp_path) == {}
    truth_path = tmp_path / "000001.json"
    whole = truth_path.read_bytes()
    cut = json.loads(whole)
    del cut["visible"]
    truth_path.write_text(json.dumps(cut))
    assert generate(config, tmp_path) == {}  # resumes: the other item is kept, this one is made again
    assert truth_path.read_bytes() == whole
