"""Renders are the same bytes at any Dr.Jit thread count, worker count, on a rerun, on a dask cluster and
after a SIGKILL and resume — on the paper's horn1999 preset, whose 12-bit output shows a 1-ulp change in
the radiance (the 8-bit ``small`` preset hides it).

Mitsuba's film adds the samples of a pixel by atomic scatter-adds in thread order, which changed ~1 ulp
in a few hundred pixels of every horn1999 radiance EXR from run to run and flipped PNG levels.
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import drjit as dr
import numpy as np
import pytest

from checkerpose import Camera, Pose, Target
from checkerpose.eval.config import load
from checkerpose.eval.dataset import generate
from checkerpose.eval.sampling import item_pose
from checkerpose.render import CheckerScene, RenderSettings
from checkerpose.render import scene as scene_module
from checkerpose.render.oracle import oracle_image
from checkerpose.rotations import matrix_from_rotation_vector

COUNT = 2  # horn1999 items per dataset: 1280×1024 at the preset's 121 spp


def _digests(folder: Path) -> dict[str, str]:
    """sha256 of every item file and the manifest (EXR, PNG, JSON)."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.glob("[!.]*.*"))}


@pytest.fixture(scope="module")
def horn():
    return load("dataset", "horn1999").replace_count(COUNT)


@pytest.fixture(scope="module")
def one_worker(horn, tmp_path_factory):
    out = tmp_path_factory.mktemp("horn_w1")
    assert generate(horn, out, workers=1) == {}
    digests = _digests(out)
    assert sorted(n.rsplit(".", 1)[1] for n in digests) == ["exr"] * COUNT + ["json"] * (COUNT + 1) + ["png"] * COUNT
    return out


@pytest.fixture(autouse=True)
def _restore_thread_count():
    threads = dr.thread_count()
    yield
    dr.set_thread_count(threads)


def test_horn1999_render_is_the_same_bytes_at_any_dr_jit_thread_count(horn):
    """The preset's own camera, board, pose and 121 spp at 2, 1 and 4 Dr.Jit threads."""
    scene = CheckerScene(horn.camera, horn.target, horn.render)
    pose = item_pose(horn, 0)
    images = {}
    for run, threads in enumerate((2, 1, 4)):
        dr.set_thread_count(threads)
        images[(run, threads)] = scene.render(pose, seed=23)
    reference = images[(0, 2)]
    for key, image in images.items():
        different = int(np.count_nonzero(image != reference))
        assert different == 0, f"{different} pixels differ at {key[1]} threads (run {key[0]})"


def test_horn1999_items_are_the_same_bytes_at_1_and_2_workers(horn, one_worker, tmp_path):
    assert generate(horn, tmp_path / "w2", workers=2) == {}
    assert _digests(tmp_path / "w2") == _digests(one_worker)


def test_horn1999_items_are_the_same_bytes_on_a_dask_local_cluster(horn, one_worker, tmp_path):
    from distributed import Client, LocalCluster

    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        ) as cluster,
        Client(cluster) as client,
    ):
        assert generate(horn, tmp_path / "dask", executor=client.get_executor()) == {}
    assert _digests(tmp_path / "dask") == _digests(one_worker)


def test_horn1999_generate_killed_with_sigkill_then_resumed_is_the_same_bytes(one_worker, tmp_path):
    """Also the rerun at 1 worker: both items come from other processes than the reference's."""
    out = tmp_path / "killed"
    command = [
        sys.executable,
        "-m",
        "checkerpose.eval.cli",
        "generate",
        "--preset",
        "horn1999",
        "--count",
        str(COUNT),
        "--out",
        str(out),
        "--no-progress",
    ]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 180
    while time.time() < deadline and not (out / "000000.json").exists() and process.poll() is None:
        time.sleep(0.02)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    assert (out / "000000.json").exists() and not (out / f"{COUNT - 1:06d}.json").exists(), (
        "the kill must land between the first and the last item"
    )
    resumed = subprocess.run(command, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    assert _digests(out) == _digests(one_worker)


# --- every film path: the same samples as Mitsuba's own film, and the same bytes at any thread count ---
CAMERA = Camera(400.0, 400.0, 159.5, 119.5, 320, 240)
TARGET = Target(7, 6, 12.0, 6.0)
POSE = Pose(matrix_from_rotation_vector([np.radians(60), 0, 0]), [5.0, -3.0, 260.0])
SETTINGS = {  # 121 spp, the default: Mitsuba's film is deterministic at a power-of-two spp, not at 121
    "multijitter, box": RenderSettings(spp=121),
    "stratified": RenderSettings(spp=121, sampler="stratified"),
    "thin lens": RenderSettings(spp=121, aperture_radius_mm=3.0, focus_distance_mm=150.0),
    "environment": RenderSettings(spp=121, lighting="environment", environment=2.0),
    "gaussian filter": RenderSettings(spp=16, rfilter="gaussian"),
    "whole frame": RenderSettings(spp=121, crop=False),
}


@pytest.mark.parametrize("name", list(SETTINGS))
def test_every_mode_traces_mitsubas_own_samples_and_gives_the_same_bytes_at_any_thread_count(name):
    """Against ``mi.render`` of the same scene and seed: equal up to the rounding of its float32 film
    (≤ terms · 2⁻²⁴ of the brightest radiance) — the very samples, so the stratification is kept."""
    settings = SETTINGS[name]
    scene = CheckerScene(CAMERA, TARGET, settings)
    images = []
    for threads in (1, 2, 1):
        dr.set_thread_count(threads)
        images.append(scene.render(POSE, seed=9))
    assert all(np.array_equal(image, images[0]) for image in images[1:])
    scene._pose_scene(POSE)
    mitsuba = scene._mitsuba_film(9)
    x, y, w, h = scene.window(POSE)
    brightest = max(settings.radiances)
    terms = settings.spp * (25 if settings.rfilter == "gaussian" else 1)  # a Gaussian pixel sums 5×5 pixels' samples
    difference = np.abs(images[0][y : y + h, x : x + w] - mitsuba)
    assert difference.max() <= terms * 2.0**-24 * brightest, difference.max()
    assert np.mean(np.abs(np.diff(images[0], axis=1)) > 0.1) > 0.005  # edges: the board is really there


def test_a_window_traced_in_bands_is_deterministic_and_agrees_with_the_oracle(monkeypatch):
    """A wavefront cap that cuts the window into bands of rows: the bytes stay the same at any thread
    count and every band agrees with the exact box-filtered image as in test_render.py."""
    settings = RenderSettings(spp=64, crop=False)
    scene = CheckerScene(CAMERA, TARGET, settings)
    monkeypatch.setattr(scene_module, "MAX_WAVEFRONT", CAMERA.width * 50 * settings.spp)  # 50-row bands: 5 of them
    images = []
    for threads in (2, 1):
        dr.set_thread_count(threads)
        images.append(scene.render(POSE, seed=4))
    assert np.array_equal(images[0], images[1])
    dark, white, background = settings.radiances
    k = scene.texels_per_square
    mean = oracle_image(CAMERA, TARGET, POSE, dark, white, background, k)
    second = oracle_image(CAMERA, TARGET, POSE, dark**2, white**2, background**2, k)
    variance = np.clip(second - mean**2, 0, None) / settings.spp
    mixed = variance > 1e-12
    z = (images[0] - mean)[mixed] / (np.sqrt(variance[mixed]) + (white - dark) / settings.spp / 6.0)
    assert mixed.sum() > 100 and np.sqrt(np.mean(z**2)) < 1.0 and np.max(np.abs(z)) < 6.0
    assert np.abs(images[0] - mean)[~mixed].max() < 1e-6


def test_renders_of_one_scene_from_several_threads_are_those_rendered_one_by_one():
    """A dask worker with several threads shares one cached scene: before, a thread could render its
    pose with another thread's target placement — a wrong image under the right truth."""
    import threading

    scene = CheckerScene(CAMERA, TARGET, RenderSettings(spp=16))
    poses = [
        Pose(matrix_from_rotation_vector([0.3 * k - 0.4, 0.2, 0.1 * k]), [3.0 * k - 5.0, 2.0, 280.0 + 10 * k])
        for k in range(4)
    ]
    alone = [scene.render(pose, seed=k) for k, pose in enumerate(poses)]
    together: dict[tuple[int, int], np.ndarray] = {}
    errors: list[BaseException] = []

    def work(k):
        try:
            for run in range(3):
                together[(k, run)] = scene.render(poses[k], seed=k)
        except BaseException as error:
            errors.append(error)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(len(poses))]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not errors, errors
    assert len(together) == 3 * len(poses)
    for (k, run), image in together.items():
        assert np.array_equal(image, alone[k]), (
            f"pose {k}, run {run}: {np.count_nonzero(image != alone[k])} pixels differ"
        )


def test_scalar_rgb_box_film_is_the_same_bytes_at_any_thread_count_and_refuses_a_gaussian():
    camera = Camera(100.0, 100.0, 39.5, 29.5, 80, 60)
    pose = Pose(matrix_from_rotation_vector([0.4, -0.2, 0.3]), [1.0, -2.0, 300.0])
    try:
        scene = CheckerScene(camera, TARGET, RenderSettings(spp=16), variant="scalar_rgb")
        images = []
        for threads in (2, 1, 2):
            dr.set_thread_count(threads)
            images.append(scene.render(pose, seed=2))
        assert all(np.array_equal(image, images[0]) for image in images[1:])
        with pytest.raises(ValueError, match="expected rfilter 'box' with the scalar_rgb variant, found 'gaussian'"):
            CheckerScene(camera, TARGET, RenderSettings(spp=16, rfilter="gaussian"), variant="scalar_rgb")
    finally:
        CheckerScene(CAMERA, TARGET, RenderSettings(spp=4))  # back to the default variant
