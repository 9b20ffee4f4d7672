"""The peers' estimators beside ``perspective``, ``ransac`` and ``cv_ransac`` on issue 13's 48-point case.

``python bench/bench_peers.py [--trials 300] [--seed 13]``.

Horn's camera (f = 18 mm, 8.4 µm pixels, 1280 × 1024), an 8 × 6 grid of corners over 168 × 120 mm at
400–600 mm, tilted 20–60° and rolled at random; σ = 0.37 px per coordinate (the paper's σ*), and in the
"outliers" rows 10 of the 48 corners moved 5–50 px in a uniform direction. Per estimator and case: the
mean attitude error (degrees), the failures, the inliers' precision and recall against the points not
moved (robust estimators only), and the mean time per call. Seeded: the same numbers on every run.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from checkerpose import Camera, Pose
from checkerpose.estimate import ESTIMATORS
from checkerpose.projection import project
from checkerpose.rotations import attitude_error, matrix_from_rotation_vector

CAMERA = Camera.from_physical(18.0, 8.4, 1280, 1024)
_XS, _YS = np.meshgrid(np.linspace(-84.0, 84.0, 8), np.linspace(-60.0, 60.0, 6))
GRID = np.column_stack([_XS.ravel(), _YS.ravel(), np.zeros(48)])
SIGMA_PX = 0.37
OUTLIERS, OUTLIER_PX = 10, (5.0, 50.0)
#: (estimator, whether it runs on the case with outliers)
ESTIMATOR_CASES = (
    ("perspective", False),
    ("poselib", False),
    ("ransac", True),
    ("cv_ransac", True),
    ("poselib_ransac", True),
    ("pycolmap", True),
)


def _trial(rng: np.random.Generator) -> tuple[Pose, np.ndarray, np.ndarray, np.ndarray]:
    """A pose, its noisy image points (48, 2), the same with outliers, and which points were not moved."""
    tilt, roll = np.radians(rng.uniform(20.0, 60.0)), rng.uniform(-np.pi, np.pi)
    pose = Pose(matrix_from_rotation_vector([tilt, 0.0, roll]), [*rng.uniform(-20.0, 20.0, 2), rng.uniform(400, 600)])
    noisy = project(GRID, pose, CAMERA) + rng.normal(0.0, SIGMA_PX, (48, 2))
    moved = rng.choice(48, OUTLIERS, replace=False)
    angle = rng.uniform(0.0, 2.0 * np.pi, OUTLIERS)
    with_outliers = noisy.copy()
    with_outliers[moved] += rng.uniform(*OUTLIER_PX, OUTLIERS)[:, None] * np.column_stack(
        [np.cos(angle), np.sin(angle)]
    )
    kept = np.ones(48, bool)
    kept[moved] = False
    return pose, noisy, with_outliers, kept


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=300)
    parser.add_argument("--seed", type=int, default=13)
    trials = parser.parse_args()
    available = [(name, robust) for name, robust in ESTIMATOR_CASES if name in ESTIMATORS]
    rows = {(name, case): [] for name, robust in available for case in ("clean", "outliers")[: 1 + robust]}
    seconds = dict.fromkeys(rows, 0.0)
    rng = np.random.default_rng(trials.seed)
    for _ in range(trials.trials):
        pose, noisy, with_outliers, kept = _trial(rng)
        for name, case in rows:
            start = time.perf_counter()
            estimate = ESTIMATORS[name](GRID, noisy if case == "clean" else with_outliers, CAMERA)
            seconds[(name, case)] += time.perf_counter() - start
            if not estimate:
                rows[(name, case)].append((np.nan, np.nan, np.nan))
                continue
            error = float(np.degrees(attitude_error(estimate.pose.R, pose.R)))
            inliers = estimate.inliers
            if inliers is None or case == "clean":
                rows[(name, case)].append((error, np.nan, np.nan))
            else:
                true_positive = (inliers & kept).sum()
                rows[(name, case)].append((error, true_positive / inliers.sum(), true_positive / kept.sum()))
    print(f"{trials.trials} trials, σ = {SIGMA_PX} px, outliers: {OUTLIERS} of 48 moved {OUTLIER_PX} px")
    print(
        f"{'estimator':16s} {'case':9s} {'mean δθ °':>10s} {'failed':>7s} {'precision':>10s} {'recall':>8s} "
        f"{'ms/call':>8s}"
    )
    for (name, case), values in rows.items():
        table = np.array(values, dtype=float)
        precision, recall = (
            (f"{np.nanmean(table[:, 1]):.4f}", f"{np.nanmean(table[:, 2]):.5f}") if case == "outliers" else ("", "")
        )
        print(
            f"{name:16s} {case:9s} {np.nanmean(table[:, 0]):10.4f} {int(np.isnan(table[:, 0]).sum()):7d} "
            f"{precision:>10s} {recall:>8s} {1000 * seconds[(name, case)] / trials.trials:8.2f}"
        )


if __name__ == "__main__":
    main()
