"""Estimators never report a wrong thing as right: near-degenerate targets are refused with a reason by
every estimator, and input checks scale to 100 000 points."""

from __future__ import annotations

import time
import tracemalloc

import numpy as np
import pytest
from _helpers import random_configuration

from checkerpose import Pose
from checkerpose.estimate import (
    ESTIMATOR_SPECS,
    ESTIMATORS,
    MIN_CONDITIONING,
    Estimate,
    perspective,
    projective_svd,
    why_not_an_estimate,
)
from checkerpose.estimate._inputs import target_conditioning
from checkerpose.rotations import attitude_error

FOUR_POINT_ESTIMATORS = sorted(name for name, spec in ESTIMATOR_SPECS.items() if spec.accepts(4))


def _three_on_a_line_plus_one(rng, offset):
    """A random noise-free 4-point view whose points 0, 1, 2 lie on one line, point 1 ``offset`` × |p2 − p0|
    off it; point 3 is anywhere."""
    config = random_configuration(rng, n_points=4)
    obj = config.object_points.copy()
    a, b = obj[0, :2], obj[2, :2]
    normal = np.array([-(b - a)[1], (b - a)[0]])
    obj[1, :2] = a + rng.uniform(0.2, 0.8) * (b - a) + offset * normal
    return obj, config.camera.project(config.pose.apply(obj)), config


def _brute_force_conditioning(points):
    """σ2/σ1 of the centred points, and of every subset with one point left out (N ≥ 4), by numpy's SVD."""

    def ratio(p):
        s = np.linalg.svd(p - p.mean(axis=0), compute_uv=False)
        return s[1] / s[0]

    subsets = [points] + ([np.delete(points, i, axis=0) for i in range(len(points))] if len(points) >= 4 else [])
    return min(ratio(p) for p in subsets)


def test_conditioning_is_the_smallest_leave_one_out_singular_value_ratio():
    rng = np.random.default_rng(40)
    for n in (3, 4, 5, 9, 30):
        for _ in range(20):
            points = rng.normal(size=(n, 2)) * rng.uniform(0.01, 10, size=2) + rng.normal(size=2) * 100
            assert target_conditioning(points)[0] == pytest.approx(_brute_force_conditioning(points), rel=1e-6)
    # exactly three on a line and one off it: the point whose removal leaves the line is named
    conditioning, left_out = target_conditioning(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [0.5, 1.0]]))
    assert conditioning < 1e-12 and left_out == 3
    # a square grid is perfectly conditioned
    assert target_conditioning(np.array([[x, y] for x in range(5) for y in range(5)], float))[0] > 0.9


@pytest.mark.parametrize("name", FOUR_POINT_ESTIMATORS)
def test_three_collinear_points_plus_one_are_refused_by_every_estimator(name):
    """Noise-free, OpenCV ITERATIVE and IPPE reported success with up to 178° error on these, church4 up to 139°."""
    rng = np.random.default_rng(41)
    for offset in (0.0, 1e-6, 1e-4, 0.5 * MIN_CONDITIONING):
        for _ in range(15):
            obj, image, config = _three_on_a_line_plus_one(rng, offset)
            estimate = ESTIMATORS[name](obj, image, config.camera)
            assert not estimate and estimate.pose is None and estimate.rms is None
            assert "near-degenerate target" in estimate.reason and "but point 3" in estimate.reason


def test_three_nearly_collinear_points_are_refused_by_church():
    rng = np.random.default_rng(42)
    for offset in (1e-6, 1e-4, 0.5 * MIN_CONDITIONING):
        obj, image, config = _three_on_a_line_plus_one(rng, offset)
        estimate = ESTIMATORS["church"](obj[:3], image[:3], config.camera)
        assert not estimate and "near-degenerate target: the 3 target points lie near one line" in estimate.reason


def test_just_above_the_threshold_the_paper_methods_are_exact():
    """The threshold refuses nothing that can be solved: at 4 × MIN_CONDITIONING the pose is recovered."""
    rng = np.random.default_rng(43)
    for _ in range(30):
        obj, image, config = _three_on_a_line_plus_one(rng, 4 * MIN_CONDITIONING / 0.4)
        assert target_conditioning(obj)[0] > MIN_CONDITIONING
        for name in ("projective", "projective_svd", "perspective", "church4", "cv_ippe", "cv_sqpnp", "cv_ap3p"):
            estimate = ESTIMATORS[name](obj, image, config.camera)
            assert estimate, (name, estimate.reason)
            assert np.degrees(attitude_error(estimate.pose.R, config.pose.R)) < 1e-4, name


def test_batch_estimators_refuse_a_near_degenerate_target_in_every_trial():
    rng = np.random.default_rng(44)
    obj, _image, _ = _three_on_a_line_plus_one(rng, 1e-5)
    config = random_configuration(rng, n_points=4)
    images = np.repeat(config.camera.project(config.pose.apply(obj))[None], 5, axis=0)
    batches = [spec.batched for spec in ESTIMATOR_SPECS.values() if spec.batched]
    for batch in batches:
        result = batch(obj, images, config.camera)
        assert not result.ok.any()
        assert all("near-degenerate target" in result.reason(i) for i in range(5))


def _large_view(n):
    config = random_configuration(np.random.default_rng(45), n_points=n)
    return config.object_points, config.image_points, config


def test_perspective_on_100000_points_is_fast_and_exact():
    """The coincidence check was O(N²) in time and memory (N = 5000: 8 s, 1.3 GB; N = 100 000: out of memory)."""
    obj, image, config = _large_view(100_000)
    perspective(obj[:10], image[:10], config.camera)  # compiled kernels loaded
    tracemalloc.start()
    start = time.perf_counter()
    estimate = perspective(obj, image, config.camera)
    elapsed = time.perf_counter() - start
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert estimate, estimate.reason
    assert attitude_error(estimate.pose.R, config.pose.R) < 1e-9
    np.testing.assert_allclose(estimate.pose.t, config.pose.t, rtol=1e-9)
    assert elapsed < 30.0  # ~1 s on one core
    assert peak < 500e6, f"peak {peak / 1e6:.0f} MB"  # the inputs are 4 MB; the O(N²) check needed 160 GB


def test_projective_svd_on_100000_points_never_forms_the_2n_by_2n_factor():
    obj, image, config = _large_view(100_000)
    tracemalloc.start()
    estimate = projective_svd(obj, image, config.camera)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert estimate and attitude_error(estimate.pose.R, config.pose.R) < 1e-9
    assert peak < 500e6, f"peak {peak / 1e6:.0f} MB"


@pytest.mark.parametrize("which", ["object", "image"])
def test_coincident_points_among_100000_are_still_refused(which):
    obj, image, config = _large_view(100_000)
    obj, image = obj.copy(), image.copy()
    points = obj if which == "object" else image
    points[70_001] = points[123]
    with pytest.raises(ValueError, match=f"expected distinct {which} points, found points 123 and 70001 coincident"):
        perspective(obj, image, config.camera)
    # within 1e-9 of the extent is coincident, beyond it is not
    points[70_001] = points[123] + 1e-10 * np.ptp(points, axis=0).max()
    with pytest.raises(ValueError, match="coincident"):
        perspective(obj, image, config.camera)


def test_every_subset_of_the_shipped_presets_is_far_above_the_threshold():
    """The check refuses nothing the shipped presets score: horn1999 and small boards (all corners, outer
    four, three) and the Monte Carlo preset's points."""
    import tomllib
    from importlib.resources import files

    from checkerpose import Target
    from checkerpose.subsets import SUBSETS, subset_indices

    presets = files("checkerpose.eval").joinpath("presets")
    monte_carlo_points = tomllib.loads(presets.joinpath("horn1999.toml").read_text())["target"]["points"]
    point_sets = [np.asarray(monte_carlo_points, dtype=float)]
    for preset in ("horn1999", "small"):
        board = tomllib.loads(presets.joinpath(f"datasets/{preset}.toml").read_text())["target"]
        point_sets.append(Target(board["squares_x"], board["squares_y"], board["square_mm"]).corners())
    for points in point_sets:
        for subset in SUBSETS:
            assert target_conditioning(points[subset_indices(points, subset)])[0] > 100 * MIN_CONDITIONING


def test_a_pile_of_identical_points_is_refused_quickly():
    """Half of 100 000 points at one position: sorting finds them (a k-d tree cannot split such a pile)."""
    obj, image, config = _large_view(100_000)
    obj = obj.copy()
    obj[50_000:] = obj[7]
    start = time.perf_counter()
    with pytest.raises(ValueError, match="found points 7 and 50000 coincident"):
        perspective(obj, image, config.camera)
    assert time.perf_counter() - start < 10.0  # ~0.1 s


# --- OpenCV baselines: a pose that is not a solution of the data is a failure with its reason ---------------

CV_ESTIMATORS = ("cv_iterative", "cv_ippe", "cv_sqpnp", "cv_epnp", "cv_ap3p")
GUARD_REASON = "not a solution of the data"


def _opencv_epnp_pose(config):
    """What cv2.solvePnPGeneric(SOLVEPNP_EPNP) itself returns for the view (the test's own call)."""
    import cv2

    _, rvecs, tvecs, _ = cv2.solvePnPGeneric(
        config.object_points, config.image_points, config.camera.K, None, flags=cv2.SOLVEPNP_EPNP
    )
    return cv2.Rodrigues(rvecs[0])[0], tvecs[0].ravel()


def _pose_errors(R, t, truth):
    return np.degrees(attitude_error(R, truth.R)), np.linalg.norm(t - truth.t) / np.linalg.norm(truth.t)


def test_cv_epnp_on_noise_free_planar_views_is_right_or_a_failure_that_says_why():
    """OpenCV's protocol (4–30 points in [−1, 1]², random pose and intrinsics), exact projections: EPnP
    reported 17 % of its successes off the truth (56 of 1105 by more than 90°, others by 3–60° or by up to
    17 % in distance) with RMS 0.01–10 px, under the plausibility limit. Now every success is right to 0.01°
    and 0.1 % of the distance — far above rounding (the honest solvers recover these views to 1e-9) and far
    below EPnP's wrong results — and is OpenCV's own pose; every failure says why; nothing within 1e-3° and
    1e-5 of the truth is refused (such a pose fits exact data to about 1e-3 px, under the 0.01 px floor)."""
    rng = np.random.default_rng(2029)
    refused = 0
    for _ in range(600):
        config = random_configuration(rng, n_points=int(rng.integers(4, 31)))
        estimate = ESTIMATORS["cv_epnp"](config.object_points, config.image_points, config.camera)
        R_opencv, t_opencv = _opencv_epnp_pose(config)
        rotation, distance = _pose_errors(R_opencv, t_opencv, config.pose)
        if estimate:
            assert rotation <= 0.01 and distance <= 1e-3, (rotation, distance, estimate.rms)
            np.testing.assert_allclose(estimate.pose.R, R_opencv, atol=1e-12)  # scored as itself
            np.testing.assert_allclose(estimate.pose.t, t_opencv, rtol=1e-12)
            continue
        assert estimate.pose is None
        assert estimate.reason.startswith(GUARD_REASON) or "plausibility limit" in estimate.reason, estimate.reason
        if estimate.reason.startswith(GUARD_REASON):
            refused += 1
            assert "least squares from" in estimate.reason and "not noise" in estimate.reason
            assert rotation > 1e-3 or distance > 1e-5, (rotation, distance, estimate.reason)
    assert refused >= 30  # the case is exercised: ~1 in 9 views


@pytest.mark.parametrize("name", ["cv_iterative", "cv_ippe", "cv_sqpnp", "cv_ap3p"])
def test_the_other_opencv_baselines_are_never_refused_on_noise_free_views(name):
    """ITERATIVE, IPPE, SQPnP and AP3P are right on every noise-free view: the guard refuses none of them."""
    rng = np.random.default_rng(2030)
    for _ in range(200):
        config = random_configuration(rng, n_points=int(rng.integers(4, 31)))
        estimate = ESTIMATORS[name](config.object_points, config.image_points, config.camera)
        assert estimate, estimate.reason
        rotation, distance = _pose_errors(estimate.pose.R, estimate.pose.t, config.pose)
        assert rotation < 1e-4 and distance < 1e-6


def test_opencv_baselines_on_noise_free_3d_points_are_not_refused():
    """The guard's 3-D path (cv2.solvePnPRefineLM witnesses): exact non-planar views are right, not refused."""
    from scipy.spatial.transform import Rotation

    from checkerpose import Camera, Pose

    rng = np.random.default_rng(2031)
    camera = Camera(800.0, 820.0, 320.0, 240.0, 640, 480)
    for _ in range(100):
        pose = Pose(Rotation.random(random_state=rng).as_matrix(), [rng.uniform(-1, 1), rng.uniform(-1, 1), 8.0])
        obj = rng.uniform(-1, 1, (int(rng.integers(6, 20)), 3))
        image = camera.project(pose.apply(obj))
        for name in ("cv_iterative", "cv_sqpnp", "cv_epnp"):
            estimate = ESTIMATORS[name](obj, image, camera)
            assert estimate, (name, estimate.reason)
            assert _pose_errors(estimate.pose.R, estimate.pose.t, pose)[0] < 1e-4, name


def test_the_guard_refuses_nothing_on_the_horn1999_monte_carlo():
    """σ = 0.2 px, 2000 trials: no trial of any OpenCV baseline (nor of the paper's projective method,
    which has no guard) fails for the guard's reason — EPnP there fits up to 24× worse than least squares
    and is 4–5° off at worst, an inaccuracy the table scores; its only failures, if any, are the
    plausibility limit's, as before."""
    from checkerpose.eval.config import load
    from checkerpose.eval.montecarlo import run_monte_carlo

    methods = [("projective", "all")] + [(name, "outer4" if name == "cv_ap3p" else "all") for name in CV_ESTIMATORS]
    result = run_monte_carlo(load("montecarlo", "horn1999"), trials=2000, seed=11, methods=methods)
    for method in result.results:
        assert all(not reason.startswith(GUARD_REASON) for reason in method.failure_reasons), method
        if method.estimator != "cv_epnp":
            assert method.failures == 0, method
        else:
            assert all("plausibility limit" in reason for reason in method.failure_reasons), method


def test_a_pose_near_a_rival_minimum_of_a_planar_ambiguity_is_not_refused():
    """horn1999 at σ = 5 px: in trial 194 AP3P's pose is 4.7° from the truth with RMS 9.8 px; the near-truth
    least-squares minimum fits 5.3 px, the mirrored one (119° away) 4.9 px. Both minima fit about as well —
    the data cannot tell them apart — so the pose near one of them is an answer, not a gross error."""
    from checkerpose.eval.config import load
    from checkerpose.eval.montecarlo import run_monte_carlo

    scenario = load("montecarlo", "horn1999").replace(sigma_px=5.0)
    result = run_monte_carlo(scenario, trials=300, seed=0, methods=[(name, "outer4") for name in CV_ESTIMATORS])
    for method in result.results:
        assert all(not reason.startswith(GUARD_REASON) for reason in method.failure_reasons), method


def test_a_wrong_pose_under_noise_is_refused_and_keeps_its_reason():
    """Noisy (σ = 0.2 px) random views: EPnP's false local minima — poses more than 30° off whose own
    least-squares refinement stalls at 2–6 px while the data fits to ~0.2 px — are refused as gross errors;
    before, 132 of 1129 of its successes were more than 30° off."""
    rng = np.random.default_rng(2032)
    gross = 0
    for _ in range(400):
        config = random_configuration(rng, n_points=int(rng.integers(4, 31)))
        image = config.image_points + rng.normal(scale=0.2, size=config.image_points.shape)
        estimate = ESTIMATORS["cv_epnp"](config.object_points, image, config.camera)
        if estimate:
            assert np.degrees(attitude_error(estimate.pose.R, config.pose.R)) < 30.0
        elif "a gross error" in estimate.reason:
            gross += 1
            assert estimate.reason.startswith(GUARD_REASON)
    assert gross >= 5


def test_a_success_with_no_inlier_is_not_an_estimate():
    """ok=True with an inlier mask of N booleans, none True: a pose resting on no point is refused by the contract
    (an all-True or mixed mask of the same shape passes, so the check is the mask's content, not its shape)."""
    pose = Pose(np.eye(3), [0.0, 0.0, 1000.0])
    none_kept = Estimate(ok=True, poses=(pose,), rms=0.1, method="fake", inliers=np.zeros(4, dtype=bool))
    assert why_not_an_estimate(none_kept, n_points=4) == (
        "returned ok=True with no point kept as an inlier (a pose rests on at least one point)"
    )
    some_kept = Estimate(ok=True, poses=(pose,), rms=0.1, method="fake", inliers=np.array([True, False, True, True]))
    assert why_not_an_estimate(some_kept, n_points=4) == ""
    assert why_not_an_estimate(Estimate(ok=False, reason="no pose", inliers=np.zeros(4, dtype=bool)), 4) == ""
