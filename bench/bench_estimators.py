"""Benchmark: checkerpose's estimators against OpenCV, PoseLib and pycolmap, on the same problems.

The problems: ``--trials`` noisy images of the horn1999 pose (σ = 0.2 px, the scenario of
``checkerpose.eval.config.load("montecarlo", "horn1999")``) for N = 4 (the paper's square), N = 48 (an
8 × 6 corner grid over the same extent) and N = 3 (the square's ``three`` subset, for the P3P solvers).
Every method solves the same images.

The contenders:

* checkerpose: ``perspective`` and ``projective`` called once per image, ``perspective_batch`` (one and
  two numba threads) and ``projective_batch``; ``church`` at N = 3;
* OpenCV: a bare loop ``cv2.solvePnP(obj, img, K, None, flags=...)`` with ITERATIVE, IPPE and SQPNP, and
  ``cv2.solveP3P`` (AP3P and P3P) at N = 3;
* PoseLib (optional): ``estimate_absolute_pose`` (LO-RANSAC + refinement), ``refine_absolute_pose`` from
  checkerpose's linear pose (``projective_batch``'s, made before timing: its row times it), and ``p3p``
  at N = 3 (on bearing vectors, made before timing);
* pycolmap (optional): ``estimate_and_refine_absolute_pose``.

Fairness: every input is converted to each library's format before timing and every result after
it, so a timed loop holds nothing but the calls; every method is warmed up; the times are medians of
``--rounds`` rounds in round-robin order (bench/_timing.py), in one process, one thread everywhere
(numba, OpenCV, BLAS, pycolmap's RANSAC) except the two-thread batch row. A peer that is not
installed is skipped with a message (``pip install -e '.[peers]'``; ``make bench`` installs them).

Columns: solves per second, µs per solve, speed relative to the bare IPPE loop (``cv2.solveP3P`` AP3P
at N = 3; above 1 is faster), the mean attitude error δθ and its efficiency against the CRLB
(``checkerpose.eval.crlb.cramer_rao_bound``), failures, and the spread of the rounds ((max − min) /
median). At N = 3 every P3P solution fits the three points exactly, so the one nearest the truth is
scored (the convention of ``checkerpose.eval.metrics.pose_to_score``). Run with ``make bench``.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass

import _machine  # bench/_machine.py (the scripts run from bench/)
import cv2
import numba
import numpy as np
from _timing import MIN_ROUNDS, Contender, Timing, round_robin
from threadpoolctl import threadpool_limits

from checkerpose import Camera, Pose
from checkerpose.estimate import (
    church,
    estimator_spec,
    perspective,
    perspective_batch,
    projective,
    projective_batch,
)
from checkerpose.eval.config import load
from checkerpose.eval.crlb import CramerRaoBound, cramer_rao_bound
from checkerpose.eval.metrics import attitude_error_deg, pose_to_score
from checkerpose.projection import project
from checkerpose.subsets import subset_indices

#: Problems each contender solves untimed before the first round.
WARM_UP_PROBLEMS = 20
#: RANSAC inlier threshold of PoseLib and pycolmap, px: both libraries' default. Measured here on this
#: scenario (500 trials): at 1 px (5σ) the P3P hypotheses from three noisy points of the 60°-tilted
#: square miss the fourth point, 15 of 500 4-point problems keep < 4 inliers and PoseLib's efficiency is
#: 37 (at 0.5 px, 184 and 447); from 2 px up none do.
RANSAC_THRESHOLD_PX = 12.0
#: pycolmap's refinement stops where the largest gradient component of ½ Σ r² (px², per mm and per
#: radian) falls below this. Its default 1.0 suits unit-scale scenes; in millimetres it stops early
#: (efficiency 1.19 at N = 4); 1e-2 and below reach the optimum, 1e-6 leaves margin at no measurable cost.
PYCOLMAP_GRADIENT_TOLERANCE = 1e-6
#: PoseLib's refinement loss: plain least squares, the cost checkerpose minimises (its default, a Cauchy
#: loss at 1 px, down-weights σ = 0.2 px residuals a little and is slower).
POSELIB_REFINE_OPTIONS = {"loss_type": "TRIVIAL"}
#: The label of the reference loop of the speed column, by point count.
REFERENCE = {3: "cv2 solveP3P AP3P loop", 4: "cv2 IPPE loop", 48: "cv2 IPPE loop"}


@dataclass(frozen=True)
class Problems:
    """The images every contender solves.

    Attributes
    ----------
    n_points : int
    object_points : ndarray, shape (N, 3), mm, float64, C-contiguous
        The target points (z = 0).
    images : ndarray, shape (trials, N, 2), px, float64, C-contiguous
        The noisy projections.
    truth : Pose
    camera : Camera
    bound : CramerRaoBound
    """

    n_points: int
    object_points: np.ndarray
    images: np.ndarray
    truth: Pose
    camera: Camera
    bound: CramerRaoBound

    @property
    def K(self) -> np.ndarray:
        return np.ascontiguousarray(self.camera.K, dtype=np.float64)


@dataclass(frozen=True)
class Method:
    """A contender and how its raw results become rotations (after timing).

    ``rotations(raw)`` returns ``(R (trials, 3, 3), ok (trials,) bool, note str)``.
    """

    contender: Contender
    rotations: Callable[[object], tuple[np.ndarray, np.ndarray, str]]


def problems(n_points: int, trials: int, seed: int) -> Problems:
    """The horn1999 scenario's problems with ``n_points`` ∈ {3, 4, 48} points."""
    scenario = load("montecarlo", "horn1999")
    square = scenario.object_points
    if n_points == 48:
        xs, ys = np.linspace(-84, 84, 8), np.linspace(-84, 84, 6)
        points = np.array([[x, y] for y in ys for x in xs])
    elif n_points == 4:
        points = square
    elif n_points == 3:
        points = square[subset_indices(square, "three")]
    else:
        raise ValueError(f"expected 3, 4 or 48 points, found {n_points}")
    exact = project(points, scenario.pose, scenario.camera)
    rng = np.random.default_rng(seed)
    images = exact + rng.normal(scale=scenario.sigma_px, size=(trials,) + exact.shape)
    return Problems(
        n_points=n_points,
        object_points=np.ascontiguousarray(np.column_stack([points, np.zeros(len(points))]), dtype=np.float64),
        images=np.ascontiguousarray(images, dtype=np.float64),
        truth=scenario.pose,
        camera=scenario.camera,
        bound=cramer_rao_bound(points, scenario.pose, scenario.camera, scenario.sigma_px),
    )


def _scored_rotations(poses_per_trial: list[list[Pose]], p: Problems, several_exact_fits: str = ""):
    """(R (trials, 3, 3), ok (trials,)) of each trial's scored pose; a trial without a pose failed.

    The scored pose is the first, or :func:`pose_to_score`'s choice under the spec named by
    ``several_exact_fits`` (an estimator of :data:`checkerpose.estimate.ESTIMATOR_SPECS` whose every
    pose fits three points exactly, e.g. ``"cv_ap3p"``: the one nearest the truth).
    """
    spec = estimator_spec(several_exact_fits) if several_exact_fits else None
    R = np.full((len(poses_per_trial), 3, 3), np.nan)
    ok = np.zeros(len(poses_per_trial), dtype=bool)
    for trial, poses in enumerate(poses_per_trial):
        if poses:
            R[trial] = (pose_to_score(spec, poses, p.n_points, p.truth.R) if spec else poses[0]).R
            ok[trial] = True
    return R, ok


def _poses(rotations_and_translations) -> list[Pose]:
    """Poses of the (R (3, 3), t (3,) mm) pairs that are finite rotations; the others are dropped."""
    poses = []
    for R, t in rotations_and_translations:
        try:
            poses.append(Pose(np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64).ravel()))
        except ValueError:  # not finite, or not a rotation
            pass
    return poses


def _with_threads(threads: int) -> Callable[[], None]:
    return lambda: numba.set_num_threads(threads)


def checkerpose_methods(p: Problems, max_threads: int) -> list[Method]:
    """perspective / projective (one call per image) and their batched forms; church at N = 3."""
    obj, images, camera = p.object_points, p.images, p.camera
    warm = images[:WARM_UP_PROBLEMS]

    def from_estimates(name: str):
        return lambda estimates: (*_scored_rotations([list(e.poses) if e else [] for e in estimates], p, name), "")

    def from_batch(out):
        return out.R, out.ok, ""

    single = [("church", church)] if p.n_points == 3 else [("perspective", perspective), ("projective", projective)]
    methods = [
        Method(
            Contender(
                f"checkerpose {name}",
                lambda fn=fn: [fn(obj, img, camera) for img in images],
                lambda fn=fn: [fn(obj, img, camera) for img in warm],
                _with_threads(1),
            ),
            from_estimates(name),
        )
        for name, fn in single
    ]
    if p.n_points == 3:
        return methods
    batches = [("perspective_batch", perspective_batch, 1), ("projective_batch", projective_batch, 1)]
    if max_threads >= 2:
        batches.insert(1, ("perspective_batch", perspective_batch, 2))
    else:
        print(f"skipping the 2-thread perspective_batch row: numba has {max_threads} thread(s) here")
    for name, fn, threads in batches:
        methods.append(
            Method(
                Contender(
                    f"checkerpose {name}, {threads} thread{'s' if threads > 1 else ''}",
                    lambda fn=fn: fn(obj, images, camera),
                    lambda fn=fn: fn(obj, warm, camera),
                    _with_threads(threads),
                ),
                from_batch,
            )
        )
    return methods


def opencv_methods(p: Problems) -> list[Method]:
    """Bare loops over cv2.solvePnP (N ≥ 4) or cv2.solveP3P (N = 3)."""
    obj, images, K = p.object_points, p.images, p.K
    warm = images[:WARM_UP_PROBLEMS]

    def from_solvepnp(results):
        pairs = [
            [(cv2.Rodrigues(rvec)[0], tvec)] if done and np.all(np.isfinite(rvec)) else []
            for done, rvec, tvec in results
        ]
        return *_scored_rotations([_poses(pair) for pair in pairs], p), ""

    def from_solvep3p(results):
        poses = [_poses((cv2.Rodrigues(r)[0], t) for r, t in zip(rvecs, tvecs)) for _, rvecs, tvecs in results]
        return *_scored_rotations(poses, p, "cv_ap3p"), ""

    if p.n_points == 3:
        flags = [("cv2 solveP3P AP3P loop", cv2.SOLVEPNP_AP3P), ("cv2 solveP3P P3P loop", cv2.SOLVEPNP_P3P)]
        solve, convert = cv2.solveP3P, from_solvep3p
    else:
        flags = [
            ("cv2 ITERATIVE loop", cv2.SOLVEPNP_ITERATIVE),
            ("cv2 IPPE loop", cv2.SOLVEPNP_IPPE),
            ("cv2 SQPNP loop", cv2.SOLVEPNP_SQPNP),
        ]
        solve, convert = cv2.solvePnP, from_solvepnp
    return [
        Method(
            Contender(
                label,
                lambda flag=flag: [solve(obj, img, K, None, flags=flag) for img in images],
                lambda flag=flag: [solve(obj, img, K, None, flags=flag) for img in warm],
                _with_threads(1),
            ),
            convert,
        )
        for label, flag in flags
    ]


def poselib_methods(poselib, p: Problems) -> list[Method]:
    """estimate_absolute_pose and refine_absolute_pose from our linear pose (N ≥ 4), p3p (N = 3)."""
    obj, images, camera = p.object_points, p.images, p.camera
    warm = images[:WARM_UP_PROBLEMS]

    def from_camera_poses(results):
        return *_scored_rotations([_poses([(pose.R, pose.t)]) for pose, _ in results], p), ""

    if p.n_points == 3:
        rays = p.camera.normalise(p.images.reshape(-1, 2)).reshape(p.images.shape)
        bearings = np.concatenate([rays, np.ones(rays.shape[:-1] + (1,))], axis=-1)
        bearings = np.ascontiguousarray(bearings / np.linalg.norm(bearings, axis=-1, keepdims=True))

        def from_p3p(results):
            poses = [_poses((pose.R, pose.t) for pose in solutions) for solutions in results]
            return *_scored_rotations(poses, p, "cv_ap3p"), ""

        return [
            Method(
                Contender(
                    "PoseLib p3p loop, on bearing vectors",
                    lambda: [poselib.p3p(x, obj) for x in bearings],
                    lambda: [poselib.p3p(x, obj) for x in bearings[:WARM_UP_PROBLEMS]],
                    _with_threads(1),
                ),
                from_p3p,
            )
        ]
    pinhole = poselib.Camera("PINHOLE", [camera.fx, camera.fy, camera.cx, camera.cy], camera.width, camera.height)
    ransac = {"max_reproj_error": RANSAC_THRESHOLD_PX}
    linear = projective_batch(obj, images, camera)  # the start, untimed (the projective_batch row times it)
    starts = []
    for R, t in zip(linear.R, linear.t):
        start = poselib.CameraPose()
        start.R, start.t = R, t
        starts.append(start)
    pairs = list(zip(images, starts))

    def from_ransac(results):
        R, ok, _ = from_camera_poses(results)
        few = sum(info["num_inliers"] < p.n_points for _, info in results)
        return R, ok, f"{few} trials kept < {p.n_points} inliers" if few else ""

    return [
        Method(
            Contender(
                f"PoseLib estimate_absolute_pose loop ({RANSAC_THRESHOLD_PX:g} px)",
                lambda: [poselib.estimate_absolute_pose(img, obj, pinhole, ransac, {}) for img in images],
                lambda: [poselib.estimate_absolute_pose(img, obj, pinhole, ransac, {}) for img in warm],
                _with_threads(1),
            ),
            from_ransac,
        ),
        Method(
            Contender(
                "PoseLib refine_absolute_pose loop, from our projective pose",
                lambda: [
                    poselib.refine_absolute_pose(img, obj, start, pinhole, POSELIB_REFINE_OPTIONS)
                    for img, start in pairs
                ],
                lambda: [
                    poselib.refine_absolute_pose(img, obj, start, pinhole, POSELIB_REFINE_OPTIONS)
                    for img, start in pairs[:WARM_UP_PROBLEMS]
                ],
                _with_threads(1),
            ),
            from_camera_poses,
        ),
    ]


def pycolmap_methods(pycolmap, p: Problems) -> list[Method]:
    """estimate_and_refine_absolute_pose (N ≥ 4)."""
    if p.n_points == 3:
        return []
    obj, images, camera = p.object_points, p.images, p.camera
    pinhole = pycolmap.Camera(
        model="PINHOLE", width=camera.width, height=camera.height, params=[camera.fx, camera.fy, camera.cx, camera.cy]
    )
    estimation = pycolmap.AbsolutePoseEstimationOptions()
    estimation.ransac.max_error = RANSAC_THRESHOLD_PX
    estimation.ransac.num_threads = 1
    estimation.ransac.random_seed = 0
    refinement = pycolmap.AbsolutePoseRefinementOptions()
    refinement.gradient_tolerance = PYCOLMAP_GRADIENT_TOLERANCE

    def from_results(results):
        poses = [
            _poses([(out["cam_from_world"].rotation.matrix(), out["cam_from_world"].translation)]) if out else []
            for out in results
        ]
        return *_scored_rotations(poses, p), ""

    return [
        Method(
            Contender(
                f"pycolmap estimate_and_refine_absolute_pose loop ({RANSAC_THRESHOLD_PX:g} px)",
                lambda: [
                    pycolmap.estimate_and_refine_absolute_pose(img, obj, pinhole, estimation, refinement)
                    for img in images
                ],
                lambda: [
                    pycolmap.estimate_and_refine_absolute_pose(img, obj, pinhole, estimation, refinement)
                    for img in images[:WARM_UP_PROBLEMS]
                ],
                _with_threads(1),
            ),
            from_results,
        )
    ]


def table(p: Problems, methods: list[Method], timings: list[Timing]) -> list[str]:
    """The markdown table of one point count, then its notes."""
    trials = len(p.images)
    reference = next(t.median for t in timings if t.label == REFERENCE[p.n_points])
    bound = p.bound.mean_attitude_error_deg
    speed = f"× {REFERENCE[p.n_points]}"
    lines = [
        f"N = {p.n_points}: CRLB mean attitude error {bound:.4f} deg",
        f"| method | solves/s | µs/solve | {speed} | mean δθ (deg) | efficiency | failures | spread |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    notes = []
    for method, timing in zip(methods, timings):
        R, ok, note = method.rotations(timing.output)
        errors = attitude_error_deg(p.truth.R, R[ok])
        mean = float(np.mean(errors)) if ok.any() else float("nan")
        spread = (timing.seconds.max() - timing.seconds.min()) / timing.median
        lines.append(
            f"| {timing.label} | {trials / timing.median:,.0f} | {1e6 * timing.median / trials:.1f} | "
            f"{reference / timing.median:.2f} | {mean:.4f} | {mean / bound:.3f} | {int((~ok).sum())} | {spread:.0%} |"
        )
        if note:
            notes.append(f"{timing.label}: {note}")
        if not notes and ok.any():  # the first row with a figure: the sampling error every row shares
            notes.append(
                f"sampling error of an efficiency: ±{float(np.std(errors) / np.sqrt(ok.sum()) / bound):.3f} "
                f"(1 s.e., {timing.label}); every row solves the same images, so differences between rows are "
                "resolved better than that"
            )
    return lines + notes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=3000, help="problems per point count (default 3000)")
    parser.add_argument("--rounds", type=int, default=5, help="round-robin rounds (at least 3); the median is reported")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.trials < 1 or args.rounds < MIN_ROUNDS:
        parser.error(f"expected --trials >= 1 and --rounds >= {MIN_ROUNDS}, found {args.trials} and {args.rounds}")
    poselib = _machine.optional_peer("poselib", "poselib")
    pycolmap = _machine.optional_peer("pycolmap", "pycolmap")
    cv2.setNumThreads(1)
    max_threads = numba.config.NUMBA_NUM_THREADS
    print(
        f"machine: {_machine.machine(f'OpenCV {cv2.__version__}', f'numba {numba.__version__}')}; "
        f"{_machine.load_average()}"
    )
    peers = {"poselib": poselib, "pycolmap": pycolmap}
    print("peers: " + ", ".join(_machine.version(name) if peers[name] else f"{name} skipped" for name in peers))
    print(
        f"{args.trials} problems per table, horn1999 pose, sigma 0.2 px; median of {args.rounds} round-robin "
        f"rounds after a warm-up of {WARM_UP_PROBLEMS} problems; one thread except where a row says 2; "
        f"RANSAC threshold {RANSAC_THRESHOLD_PX:g} px, pycolmap gradient tolerance {PYCOLMAP_GRADIENT_TOLERANCE:g}, "
        "PoseLib refinement least squares\n"
    )
    with threadpool_limits(1):
        for n_points in (4, 48, 3):
            p = problems(n_points, args.trials, args.seed)
            methods = checkerpose_methods(p, max_threads) + opencv_methods(p)
            if poselib is not None:
                methods += poselib_methods(poselib, p)
            if pycolmap is not None:
                methods += pycolmap_methods(pycolmap, p)
            timings = round_robin([m.contender for m in methods], args.rounds)
            print("\n".join(table(p, methods, timings)) + "\n")
    numba.set_num_threads(max_threads)


if __name__ == "__main__":
    main()
