"""The peers' estimators beside ``perspective``, ``ransac`` and ``cv_ransac`` on issue 13's 48-point case.

``python bench/bench_peers.py [--trials 300] [--seed 13] [--rounds 7]``.

Horn's camera (f = 18 mm, 8.4 µm pixels, 1280 × 1024), an 8 × 6 grid of corners over 168 × 120 mm at
400–600 mm, tilted 20–60° and rolled at random; σ = 0.37 px per coordinate (the paper's σ*), and in the
"outliers" rows 10 of the 48 corners moved 5–50 px in a uniform direction. Per estimator and case: the
mean attitude error (degrees), the failures, the inliers' precision and recall against the points not
moved (robust estimators only), and the time per call: every contender warmed up on a few problems,
then the median of ``--rounds`` round-robin rounds over the same problems (bench/_timing.py), one
thread everywhere (numba, OpenCV, BLAS via threadpoolctl); the spread is (max − min) / median of the
rounds. Seeded: the same accuracy figures on every run.
"""

from __future__ import annotations

import argparse

import _machine  # bench/_machine.py (the script's folder is on sys.path)
import cv2
import numba
import numpy as np
from _timing import MIN_ROUNDS, Contender, round_robin
from threadpoolctl import threadpool_limits

from checkerpose import Camera, Pose
from checkerpose.estimate import ESTIMATORS
from checkerpose.projection import project
from checkerpose.rotations import attitude_error, matrix_from_rotation_vector

CAMERA = Camera.from_physical(18.0, 8.4, 1280, 1024)
_XS, _YS = np.meshgrid(np.linspace(-84.0, 84.0, 8), np.linspace(-60.0, 60.0, 6))
GRID = np.column_stack([_XS.ravel(), _YS.ravel(), np.zeros(48)])
SIGMA_PX = 0.37
OUTLIERS, OUTLIER_PX = 10, (5.0, 50.0)
#: Problems each contender solves, untimed, before the first round (compilation, caches, lazy imports).
WARM_UP_PROBLEMS = 3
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
    parser.add_argument("--rounds", type=int, default=7, help=f"round-robin rounds (at least {MIN_ROUNDS}, default 7)")
    args = parser.parse_args()
    if args.trials < 1 or args.rounds < MIN_ROUNDS:
        parser.error(f"expected --trials >= 1 and --rounds >= {MIN_ROUNDS}, found {args.trials} and {args.rounds}")
    available = [(name, robust) for name, robust in ESTIMATOR_CASES if name in ESTIMATORS]
    cases = [(name, case) for name, robust in available for case in ("clean", "outliers")[: 1 + robust]]
    rng = np.random.default_rng(args.seed)
    trials = [_trial(rng) for _ in range(args.trials)]  # made before timing
    inputs = {
        "clean": [noisy for _, noisy, _, _ in trials],
        "outliers": [with_outliers for _, _, with_outliers, _ in trials],
    }

    def contender(name: str, case: str) -> Contender:
        function, images = ESTIMATORS[name], inputs[case]

        def solve_all():
            return [function(GRID, img, CAMERA) for img in images]

        def warm_up():
            return [function(GRID, img, CAMERA) for img in images[:WARM_UP_PROBLEMS]]

        return Contender(f"{name} {case}", solve_all, warm_up)

    cv2.setNumThreads(1)
    max_threads = numba.config.NUMBA_NUM_THREADS
    versions = (f"OpenCV {cv2.__version__}", f"numba {numba.__version__}")
    print(f"machine: {_machine.machine(*versions)}; {_machine.load_average()}")
    numba.set_num_threads(1)
    with threadpool_limits(1):
        timings = round_robin([contender(name, case) for name, case in cases], args.rounds)
    numba.set_num_threads(max_threads)
    print(
        f"{args.trials} trials, σ = {SIGMA_PX} px, outliers: {OUTLIERS} of 48 moved {OUTLIER_PX} px; one thread; "
        f"median of {args.rounds} round-robin rounds after a warm-up of {WARM_UP_PROBLEMS} problems"
    )
    print(
        f"{'estimator':16s} {'case':9s} {'mean δθ °':>10s} {'failed':>7s} {'precision':>10s} {'recall':>8s} "
        f"{'ms/call':>8s} {'spread':>7s}"
    )
    for (name, case), timing in zip(cases, timings):
        values = []
        for (pose, _, _, kept), estimate in zip(trials, timing.output):
            if not estimate:
                values.append((np.nan, np.nan, np.nan))
                continue
            error = float(np.degrees(attitude_error(estimate.pose.R, pose.R)))
            inliers = estimate.inliers
            if inliers is None or case == "clean":
                values.append((error, np.nan, np.nan))
            else:
                true_positive = (inliers & kept).sum()
                values.append((error, true_positive / inliers.sum(), true_positive / kept.sum()))
        table = np.array(values, dtype=float)
        precision, recall = (
            (f"{np.nanmean(table[:, 1]):.4f}", f"{np.nanmean(table[:, 2]):.5f}") if case == "outliers" else ("", "")
        )
        spread = (timing.seconds.max() - timing.seconds.min()) / timing.median
        print(
            f"{name:16s} {case:9s} {np.nanmean(table[:, 0]):10.4f} {int(np.isnan(table[:, 0]).sum()):7d} "
            f"{precision:>10s} {recall:>8s} {1000 * timing.median / args.trials:8.3f} {spread:7.2f}"
        )


if __name__ == "__main__":
    main()
