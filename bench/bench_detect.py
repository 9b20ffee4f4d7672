"""Benchmark: the built-in detectors on rendered images of the shipped presets.

For ``small`` (640×480, 9×8 board) and ``horn1999`` (1280×1024, 8×7 board at 55–65° tilt), the
first ``--count`` poses of each preset (``item_pose``, the preset's own seed) are rendered once
(``--spp``, reduced from the datasets' default to keep the run short) and photographed through
three sensors, stored as the datasets store them (12 bits in a 16-bit PNG's range):

* ``clean``: no noise, no blur;
* ``preset``: the horn1999 preset's own sensor (low noise, blur σ = 1 px);
* ``high``: high noise, blur σ = 3 px;
* ``blur6``: high noise, blur σ = 6 px (beyond what the verification accepts on most of the boards:
  a blur over 0.2 of the corner spacing is not found).

For every detector it prints, per preset and sensor: boards found whole (``ok``), boards found in
part, corners reported as found, their RMS and largest distance to the exact projection of the
target corners (the renderer's truth, independent of every detector), and the wall time per image.
It also times the shared verification alone (:func:`checkerpose.detect._verify.verify_corners`) on
the true corners of every render (and checks that those of the clean renders all verify). Run with
``make bench`` (or ``python bench/bench_detect.py``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import _machine  # bench/_machine.py (the scripts run from bench/)
import cv2
import numpy as np

from checkerpose.detect import DETECTORS
from checkerpose.detect._detection import as_grey_float
from checkerpose.detect._verify import verify_corners
from checkerpose.eval.config import load
from checkerpose.eval.sampling import item_pose
from checkerpose.projection import project
from checkerpose.render.sensor import SensorModel

SENSORS = {"clean": ("none", 0.0), "preset": ("low", 1.0), "high": ("high", 3.0), "blur6": ("high", 6.0)}


def machine() -> str:
    return _machine.machine(f"OpenCV {cv2.__version__}")


def renders(preset: str, count: int, spp: int, cache: Path | None):
    """[(radiance (H, W), target, truth (N, 2))] of the preset's first ``count`` poses."""
    config = load("dataset", preset)
    out = []
    scene = None
    for index in range(count):
        pose = item_pose(config, index)
        truth = project(config.target.corners(), pose, config.camera)
        path = cache / f"{preset}-{config.seed}-{index}-{spp}.npy" if cache else None
        if path is not None and path.exists():
            radiance = np.load(path)
        else:
            if scene is None:
                from checkerpose.render import CheckerScene, RenderSettings

                scene = CheckerScene(config.camera, config.target, RenderSettings(spp=spp))
            radiance = scene.render(pose, seed=index)
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
                np.save(path, radiance)
        out.append((radiance, config.target, truth))
    return out


def photograph(radiance, noise: str, blur: float, seed: int) -> np.ndarray:
    sensor = SensorModel.from_names(noise, blur or "none", bits=12)
    return sensor.apply(radiance, seed) << (16 - sensor.bits)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=6, help="poses per preset")
    parser.add_argument("--spp", type=int, default=16)
    parser.add_argument("--presets", nargs="+", default=["small", "horn1999"])
    parser.add_argument("--detectors", nargs="+", default=sorted(DETECTORS))
    parser.add_argument("--cache", type=Path, default=None, help="keep the renders here (.npy) between runs")
    args = parser.parse_args()
    print(f"machine: {machine()}")
    print(
        f"{args.count} poses per preset, {args.spp} spp; sensors: "
        + ", ".join(f"{k} = {n} noise, blur {b:g} px" for k, (n, b) in SENSORS.items())
    )
    print("\n| preset | sensor | detector | ok | partial | corners found | RMS (px) | max (px) | ms / image |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|")
    verification = {}
    for preset in args.presets:
        items = renders(preset, args.count, args.spp, args.cache)
        for sensor_name, (noise, blur) in SENSORS.items():
            images = [photograph(radiance, noise, blur, index) for index, (radiance, _, _) in enumerate(items)]
            times = []
            for image, (_, target, truth) in zip(images, items):
                grey = as_grey_float(image)
                start = time.perf_counter()
                verified, _ = verify_corners(grey, truth, target)
                times.append(time.perf_counter() - start)
                if sensor_name == "clean":
                    assert verified.all(), "the true corners of a clean render must verify"
            verification[(preset, sensor_name)] = 1000.0 * np.median(times)
            for name in args.detectors:
                detector = DETECTORS[name]
                ok = partial = 0
                errors, times = [], []
                for image, (_, target, truth) in zip(images, items):
                    start = time.perf_counter()
                    detection = detector(image, target)
                    times.append(time.perf_counter() - start)
                    ok += detection.status == "ok"
                    partial += detection.status == "partial"
                    found = detection.found
                    errors.append(np.linalg.norm(detection.corners[found] - truth[found], axis=1))
                errors = np.concatenate(errors)
                n_corners = len(items[0][2]) * len(items)
                rms = f"{np.sqrt(np.mean(errors**2)):.3f}" if len(errors) else "–"
                worst = f"{errors.max():.3f}" if len(errors) else "–"
                print(
                    f"| {preset} | {sensor_name} | {name} | {ok}/{len(items)} | {partial} | "
                    f"{len(errors)}/{n_corners} | {rms} | {worst} | {1000.0 * np.mean(times):.0f} |",
                    flush=True,
                )
    print("\nverification alone (verify_corners on the true corners, median ms per image):")
    print("| preset | " + " | ".join(SENSORS) + " |\n|---|" + "---:|" * len(SENSORS))
    for preset in args.presets:
        print(f"| {preset} | " + " | ".join(f"{verification[(preset, name)]:.1f}" for name in SENSORS) + " |")


if __name__ == "__main__":
    main()
