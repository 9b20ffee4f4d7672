"""Benchmark: the ``charuco`` detector's corner accuracy, OpenCV's corners against the X-junction fit's.

Random poses (tilts up to 0.35 rad about each axis, any roll, 420–560 mm) of a 7 × 5 board of 30 mm squares
before a 320 × 240, f = 400 px camera (a square ≈ 20–29 px), rendered at ``--spp`` and passed through the
sensor at each named noise level; per board (marker side as a fraction of the square) and noise: the RMS
and largest error against the exact projection of OpenCV's corners (cv2.aruco.CharucoDetector, cornerSubPix)
and of the reported ones (the X-junction fit where it ran), and how many the fit placed.

Run with ``.venv/bin/python bench/bench_charuco.py [--poses 12] [--spp 64]``.
"""

from __future__ import annotations

import argparse

import numpy as np

from checkerpose import Camera, Pose, Target
from checkerpose.detect.charuco import charuco_refinement, refinement_detection
from checkerpose.projection import project
from checkerpose.render import CheckerScene, RenderSettings
from checkerpose.render.sensor import SensorModel

CAMERA = Camera(400.0, 400.0, 159.5, 119.5, 320, 240)
#: (marker_mm of a 30 mm square, dictionary)
BOARDS = ((18.0, "DICT_4X4_50"), (21.0, "DICT_5X5_100"), (22.5, "DICT_4X4_50"))
NOISES = ("none", "low", "high")


def _rms(errors: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(errors)))) if len(errors) else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=12)
    parser.add_argument("--spp", type=int, default=64)
    args = parser.parse_args()
    print(f"{args.poses} poses a row, {args.spp} spp, 320 × 240 px")
    print("marker/square  dictionary     noise  found    fitted  OpenCV rms / max px   reported rms / max px")
    for marker_mm, dictionary in BOARDS:
        target = Target(7, 5, 30.0, 7.5, kind="charuco", marker_mm=marker_mm, dictionary=dictionary)
        scene = CheckerScene(CAMERA, target, RenderSettings(spp=args.spp))
        for noise in NOISES:
            rng = np.random.default_rng(3)
            sensor = SensorModel.from_names(noise)
            opencv, reported, found, fitted, total = [], [], 0, 0, 0
            for seed in range(args.poses):
                rvec = rng.uniform(-0.35, 0.35, 3)
                rvec[2] = rng.uniform(-np.pi, np.pi)
                pose = Pose.from_rvec(rvec, [rng.uniform(-20, 20), rng.uniform(-15, 15), rng.uniform(420, 560)])
                image = sensor.apply(scene.render(pose, seed=seed), seed)
                truth = project(target.corners(), pose, CAMERA)
                refinement = charuco_refinement(image, target)
                detection = refinement_detection(refinement)  # OpenCV's detection once an image
                seen = np.all(np.isfinite(refinement.opencv), axis=1)
                opencv += list(np.linalg.norm(refinement.opencv[seen] - truth[seen], axis=1))
                reported += list(np.linalg.norm(detection.corners[detection.found] - truth[detection.found], axis=1))
                found, fitted, total = (
                    found + detection.found.sum(),
                    fitted + refinement.fitted.sum(),
                    total + len(truth),
                )
            print(
                f"{marker_mm / 30.0:13.2f}  {dictionary:13}  {noise:5}  {found:3}/{total:<4} {fitted:4}    "
                f"{_rms(np.array(opencv)):.4f} / {max(opencv, default=np.nan):.3f}        "
                f"{_rms(np.array(reported)):.4f} / {max(reported, default=np.nan):.3f}"
            )


if __name__ == "__main__":
    main()
