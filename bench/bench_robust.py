"""Benchmark: checkerpose's robust estimator ``ransac`` against PoseLib and OpenCV on the issue's 48-point case.

The problems: ``--trials`` images of a 9 × 7-square board of 24 mm (its 8 × 6 = 48 inner corners,
168 mm × 120 mm) seen by horn1999's camera (f = 18 mm, 8.4 µm pixels) at its pose (60° tilt, 1600 mm),
σ = 0.2 px per coordinate, and 10 of the 48 corners moved 5–50 px (a uniform direction and distance,
numpy, seeded). Every method solves the same images with the same inlier threshold (``--threshold``).

The contenders:

* checkerpose ``ransac`` (LO-RANSAC, MSAC score, Church's P3P, perspective refinement on the
  inliers), called once per image at its defaults (confidence 0.9999);
* PoseLib ``estimate_absolute_pose``, a bare call on its own input format (2-D points, 3-D points and
  the camera dict made before timing), in three settings: at its defaults (at least 1000 samples,
  ``min_iterations = 1000``); with ``min_iterations = 0`` (its adaptive stop alone — which still draws
  ``dyn_num_trials_mult`` = 3 times the samples its stopping rule asks for); and with
  ``min_iterations = 0`` and ``dyn_num_trials_mult = 1``: the like-for-like setting, the same stopping
  rule k = log(1 − p) / log(1 − w³) as ours at the same ``success_prob`` = our confidence;
* ``cv_ransac`` (``cv2.solvePnPRansac`` with USAC_MAGSAC, then ``cv2.solvePnPRefineLM`` on its inliers).

Fairness: inputs converted before timing and results after it; every contender warmed up; medians of
``--rounds`` round-robin rounds (bench/_timing.py); one thread everywhere (numba, OpenCV, BLAS).

Columns: µs per call, the speed relative to PoseLib at its defaults (above 1 is faster), inlier
recall and precision against the injected mask (over all trials), mean attitude error δθ and its
ratio to the Cramér–Rao bound of the 48 points and to the mean bound of each trial's 38 true inliers
(``checkerpose.eval.crlb``), failures, the spread of the rounds ((max − min) / median), the mean
samples drawn per call (triples for ours, NaN for OpenCV); then ours against each PoseLib setting.
Run: ``cd bench && ../.venv/bin/python bench_robust.py``.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass

import _machine  # bench/_machine.py (the scripts run from bench/)
import cv2
import numba
import numpy as np
from _timing import MIN_ROUNDS, Contender, round_robin
from threadpoolctl import threadpool_limits

from checkerpose import Camera, Pose
from checkerpose.estimate import cv_ransac, ransac
from checkerpose.estimate.ransac import DEFAULT_CONFIDENCE
from checkerpose.eval.crlb import cramer_rao_bound
from checkerpose.rotations import attitude_error, matrix_from_rotation_vector

CAMERA = Camera.from_physical(18.0, 8.4, 1280, 1024)
TRUTH = Pose(matrix_from_rotation_vector([np.radians(60.0), 0.0, 0.0]), [0.0, 0.0, 1600.0])
SIGMA_PX = 0.2
OUTLIERS = 10
OUTLIER_PX = (5.0, 50.0)
WARM_UP_PROBLEMS = 3


def board_corners(nx: int = 8, ny: int = 6, pitch_mm: float = 24.0) -> np.ndarray:
    """The inner corners (N, 2) mm of a board, centred, row-major."""
    x, y = np.meshgrid((np.arange(nx) - (nx - 1) / 2) * pitch_mm, (np.arange(ny) - (ny - 1) / 2) * pitch_mm)
    return np.column_stack([x.ravel(), y.ravel()])


@dataclass(frozen=True)
class Problems:
    obj: np.ndarray  # (N, 2) mm
    images: np.ndarray  # (B, N, 2) px
    outliers: np.ndarray  # (B, N) bool, the injected mask


def problems(trials: int, seed: int) -> Problems:
    """``trials`` noisy images with OUTLIERS corners moved (seeded)."""
    rng = np.random.default_rng(seed)
    obj = board_corners()
    clean = CAMERA.project(np.column_stack([obj, np.zeros(len(obj))]) @ TRUTH.R.T + TRUTH.t)
    images = clean + rng.normal(0.0, SIGMA_PX, (trials, *clean.shape))
    mask = np.zeros((trials, len(obj)), dtype=bool)
    for b in range(trials):
        moved = rng.choice(len(obj), OUTLIERS, replace=False)
        angle = rng.uniform(0.0, 2.0 * np.pi, OUTLIERS)
        distance = rng.uniform(*OUTLIER_PX, OUTLIERS)
        images[b, moved] += distance[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
        mask[b, moved] = True
    return Problems(obj, images, mask)


@dataclass(frozen=True)
class Method:
    """A contender and the conversion of its raw output to (R (B, 3, 3), inliers (B, N), ok (B,))."""

    contender: Contender
    results: Callable[[object], tuple[np.ndarray, np.ndarray, np.ndarray]]


def _estimates(raw, n_points: int):
    R = np.full((len(raw), 3, 3), np.nan)
    inliers = np.zeros((len(raw), n_points), dtype=bool)
    ok = np.zeros(len(raw), dtype=bool)
    for b, estimate in enumerate(raw):
        if estimate:
            R[b], inliers[b], ok[b] = estimate.pose.R, estimate.inliers, True
    return R, inliers, ok


def checkerpose_methods(p: Problems, threshold_px: float) -> list[Method]:
    obj, images = p.obj, p.images
    methods = []
    for label, function in (("checkerpose ransac", ransac), ("cv_ransac (USAC_MAGSAC)", cv_ransac)):

        def solve(images=images, function=function):
            return [function(obj, img, CAMERA, threshold_px=threshold_px, seed=b) for b, img in enumerate(images)]

        def warm(function=function):
            return [function(obj, img, CAMERA, threshold_px=threshold_px) for img in images[:WARM_UP_PROBLEMS]]

        methods.append(Method(Contender(label, solve, warm), lambda raw: _estimates(raw, len(obj))))
    return methods


def poselib_methods(poselib, p: Problems, threshold_px: float) -> list[Method]:
    points3 = np.column_stack([p.obj, np.zeros(len(p.obj))])
    camera = {"model": "PINHOLE", "width": 1280, "height": 1024, "params": [CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy]}
    images = [np.ascontiguousarray(img) for img in p.images]  # its input format, before timing
    options = {
        "poselib defaults": {"max_reproj_error": threshold_px},
        "poselib min_it 0 (mult 3)": {
            "max_reproj_error": threshold_px,
            "min_iterations": 0,
            "success_prob": DEFAULT_CONFIDENCE,
        },
        "poselib min_it 0, mult 1": {
            "max_reproj_error": threshold_px,
            "min_iterations": 0,
            "dyn_num_trials_mult": 1.0,
            "success_prob": DEFAULT_CONFIDENCE,
        },
    }

    def convert(raw):
        R = np.array([np.asarray(pose.R) for pose, _ in raw])
        inliers = np.array([np.asarray(info["inliers"], dtype=bool) for _, info in raw])
        return R, inliers, np.ones(len(raw), dtype=bool)

    methods = []
    for label, ransac_opt in options.items():

        def solve(ransac_opt=ransac_opt, images=images):
            return [poselib.estimate_absolute_pose(img, points3, camera, ransac_opt, {}) for img in images]

        def warm(ransac_opt=ransac_opt):
            return [poselib.estimate_absolute_pose(img, points3, camera, ransac_opt, {}) for img in images[:3]]

        methods.append(Method(Contender(label, solve, warm), convert))
    return methods


def _mean_iterations(raw) -> float:
    """Mean samples drawn per call: PoseLib's ``info["iterations"]``, an Estimate's ``iterations`` (NaN: none)."""
    counts = [
        item[1]["iterations"] if isinstance(item, tuple) else (item.iterations if item.iterations else np.nan)
        for item in raw
    ]
    return float(np.mean(counts))


def table(p: Problems, methods: list[Method], timings, reference: str) -> list[str]:
    trials = len(p.images)
    bound = cramer_rao_bound(p.obj, TRUTH, CAMERA, SIGMA_PX).mean_attitude_error_deg
    inlier_bounds = np.mean(
        [
            cramer_rao_bound(p.obj[~m], TRUTH, CAMERA, SIGMA_PX, samples=20_000).mean_attitude_error_deg
            for m in p.outliers
        ]
    )
    medians = {timing.label: timing.median for timing in timings}
    lines = [
        f"48 points, {OUTLIERS} outliers {OUTLIER_PX[0]:g}–{OUTLIER_PX[1]:g} px, σ {SIGMA_PX:g} px, {trials} trials; "
        f"CRLB mean δθ {bound:.4f}° (48 points), {inlier_bounds:.4f}° (the 38 true inliers, mean over trials)",
        f"{'method':<26} {'µs/call':>9} {'vs ' + reference:>22} {'recall':>8} {'precision':>9} "
        f"{'mean δθ °':>10} {'/CRLB48':>8} {'/CRLB38':>8} {'failed':>6} {'spread':>7} {'samples':>8}",
    ]
    for method, timing in zip(methods, timings):
        R, inliers, ok = method.results(timing.output)
        truth_inliers = ~p.outliers[ok]
        kept = inliers[ok]
        recall = np.sum(kept & truth_inliers) / max(np.sum(truth_inliers), 1)
        precision = np.sum(kept & truth_inliers) / max(np.sum(kept), 1)
        errors = np.degrees([attitude_error(r, TRUTH.R) for r in R[ok]])
        mean = float(np.mean(errors)) if len(errors) else np.nan
        spread = (timing.seconds.max() - timing.seconds.min()) / timing.median
        lines.append(
            f"{timing.label:<26} {1e6 * timing.median / trials:>9.1f} {medians[reference] / timing.median:>21.2f}× "
            f"{recall:>8.5f} {precision:>9.5f} {mean:>10.4f} {mean / bound:>8.3f} {mean / inlier_bounds:>8.3f} "
            f"{int(np.sum(~ok)):>6} {spread:>7.2f} {_mean_iterations(timing.output):>8.1f}"
        )
    ours = medians["checkerpose ransac"]
    for label, median in medians.items():
        if label.startswith("poselib"):
            lines.append(f"checkerpose ransac vs {label}: {median / ours:.2f}× as fast")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=200, help="problems (default 200)")
    parser.add_argument(
        "--rounds", type=int, default=9, help="round-robin rounds (at least 3, default 9); the median is reported"
    )
    parser.add_argument(
        "--threshold", type=float, default=2.0, help="inlier threshold for every method, px (default 2)"
    )
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.trials < 1 or args.rounds < MIN_ROUNDS or not args.threshold > 0:
        parser.error(
            f"expected --trials >= 1, --rounds >= {MIN_ROUNDS} and --threshold > 0, found {args.trials}, "
            f"{args.rounds} and {args.threshold}"
        )
    poselib = _machine.optional_peer("poselib", "poselib")
    cv2.setNumThreads(1)
    max_threads = numba.config.NUMBA_NUM_THREADS
    print(
        f"machine: {_machine.machine(f'OpenCV {cv2.__version__}', f'numba {numba.__version__}')}; "
        f"{_machine.load_average()}"
    )
    print("peers: " + (_machine.version("poselib") if poselib else "poselib skipped"))
    print(
        f"median of {args.rounds} round-robin rounds after a warm-up of {WARM_UP_PROBLEMS} problems; one thread; "
        f"inlier threshold {args.threshold:g} px for every method\n"
    )
    p = problems(args.trials, args.seed)
    numba.set_num_threads(1)
    with threadpool_limits(1):
        methods = checkerpose_methods(p, args.threshold)
        if poselib is not None:
            methods += poselib_methods(poselib, p, args.threshold)
        timings = round_robin([m.contender for m in methods], args.rounds)
    reference = "poselib defaults" if poselib is not None else "cv_ransac (USAC_MAGSAC)"
    print("\n".join(table(p, methods, timings, reference)))
    numba.set_num_threads(max_threads)


if __name__ == "__main__":
    main()
