"""Benchmark: perspective_batch against Python loops over cv2.solvePnP, on the same problems.

For N = 4 (the paper's square) and N = 48 (an 8 × 6 corner grid over the same
extent), 10 000 noisy images of the horn1999 pose (σ = 0.2 px) are solved by

* ``perspective_batch`` (numba, one thread, and all cores),
* ``projective_batch`` (the paper's linear method, for reference),
* a Python loop over ``cv2.solvePnP`` with ITERATIVE, IPPE and SQPNP.

It prints solves per second, the speed ratio of each against the ITERATIVE
and IPPE loops, and each method's mean attitude error against the CRLB.
Run with ``make bench``.
"""

from __future__ import annotations

import argparse
import time

import _machine  # bench/_machine.py (the scripts run from bench/)
import cv2
import numba
import numpy as np

from checkerpose.estimate import perspective_batch, projective_batch
from checkerpose.eval.config import load
from checkerpose.eval.crlb import cramer_rao_bound
from checkerpose.eval.metrics import attitude_error_deg
from checkerpose.projection import project
from checkerpose.rotations import matrix_from_rotation_vector


def machine() -> str:
    return _machine.machine(f"OpenCV {cv2.__version__}", f"numba {numba.__version__}")


def problems(n_points: int, trials: int, seed: int):
    scenario = load("montecarlo", "horn1999")
    if n_points == 4:
        obj = scenario.object_points
    else:
        xs, ys = np.linspace(-84, 84, 8), np.linspace(-84, 84, 6)
        obj = np.array([[x, y] for y in ys for x in xs])
    obj3 = np.column_stack([obj, np.zeros(len(obj))])
    exact = project(obj, scenario.pose, scenario.camera)
    rng = np.random.default_rng(seed)
    images = exact + rng.normal(scale=scenario.sigma_px, size=(trials,) + exact.shape)
    bound = cramer_rao_bound(obj, scenario.pose, scenario.camera, scenario.sigma_px)
    return scenario, obj3, images, bound


def opencv_loop(flag, obj3, images, K):
    R = np.empty((len(images), 3, 3))
    t = np.empty((len(images), 3))
    for b, img in enumerate(images):
        _, rvec, tvec = cv2.solvePnP(obj3, img, K, None, flags=flag)
        R[b] = matrix_from_rotation_vector(rvec.ravel()) if np.all(np.isfinite(rvec)) else np.nan
        t[b] = tvec.ravel()
    return R, t


def timed(fn, repeats: int):
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    return best, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs (batch methods)")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    print(f"machine: {machine()}")
    print(
        f"{args.trials} problems per row, horn1999 pose, sigma 0.2 px; times are the best of "
        f"{args.repeats} (batch) or 1 (loops)\n"
    )
    for n_points in (4, 48):
        scenario, obj3, images, bound = problems(n_points, args.trials, args.seed)
        K = scenario.camera.K
        camera = scenario.camera
        perspective_batch(obj3, images[:10], camera)  # compile (cached on disk after the first run)
        projective_batch(obj3, images[:10], camera)
        rows = []
        cores = numba.config.NUMBA_NUM_THREADS
        numba.set_num_threads(1)
        seconds, out = timed(lambda: perspective_batch(obj3, images, camera), args.repeats)
        rows.append(("perspective_batch, 1 thread", seconds, out.R, out.ok))
        numba.set_num_threads(cores)
        seconds, out = timed(lambda: perspective_batch(obj3, images, camera), args.repeats)
        rows.append((f"perspective_batch, {cores} threads", seconds, out.R, out.ok))
        numba.set_num_threads(1)
        seconds, out = timed(lambda: projective_batch(obj3, images, camera), args.repeats)
        rows.append(("projective_batch, 1 thread", seconds, out.R, out.ok))
        numba.set_num_threads(cores)
        for label, flag in (
            ("loop cv2 ITERATIVE", cv2.SOLVEPNP_ITERATIVE),
            ("loop cv2 IPPE", cv2.SOLVEPNP_IPPE),
            ("loop cv2 SQPNP", cv2.SOLVEPNP_SQPNP),
        ):
            seconds, (R, _) = timed(lambda: opencv_loop(flag, obj3, images, K), 1)
            rows.append((label, seconds, R, np.all(np.isfinite(R), axis=(1, 2))))
        iterative = next(r[1] for r in rows if r[0] == "loop cv2 ITERATIVE")
        ippe = next(r[1] for r in rows if r[0] == "loop cv2 IPPE")
        print(f"N = {n_points}: CRLB mean attitude error {bound.mean_attitude_error_deg:.4f} deg")
        print("| method | solves/s | µs/solve | × ITERATIVE loop | × IPPE loop | mean δθ (deg) | efficiency |")
        print("|---|---:|---:|---:|---:|---:|---:|")
        truth = scenario.pose
        for label, seconds, R, ok in rows:
            mean = float(np.mean(attitude_error_deg(truth.R, R[ok])))
            print(
                f"| {label} | {args.trials / seconds:,.0f} | {1e6 * seconds / args.trials:.1f} | "
                f"{iterative / seconds:.1f} | {ippe / seconds:.1f} | {mean:.4f} | "
                f"{mean / bound.mean_attitude_error_deg:.3f} |"
            )
        print()


if __name__ == "__main__":
    main()
