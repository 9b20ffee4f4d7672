"""The robust estimators ``ransac`` (ours: LO-RANSAC, MSAC score) and ``cv_ransac`` (cv2.solvePnPRansac, USAC).

References, all independent of the code under test: the true pose and the injected outlier mask
(outliers made here with numpy, seeded), the Cramér–Rao bound of the true inliers, OpenCV's
USAC inliers and pose, and PoseLib's ``estimate_absolute_pose`` where installed (the 4-point rate).
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from checkerpose import Camera, Pose
from checkerpose.estimate import ESTIMATOR_SPECS, cv_ransac, ransac, why_not_an_estimate
from checkerpose.estimate._support import NFA_EPSILON, background_area, log10_false_alarms, planar_inlier_conditioning
from checkerpose.eval.crlb import cramer_rao_bound
from checkerpose.rotations import attitude_error, matrix_from_rotation_vector

#: horn1999's camera: f = 18 mm, 8.4 µm pixels, 1280 × 1024.
CAMERA = Camera.from_physical(18.0, 8.4, 1280, 1024)
#: A lens like horn1999's realism preset (OpenCV model, barrel).
DISTORTED = Camera(CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy, 1280, 1024, distortion=(-0.25, 0.08, 0.0, 0.0))
#: horn1999's square: four corners of 168 mm.
SQUARE = np.array([[-84.0, -84.0], [84.0, -84.0], [84.0, 84.0], [-84.0, 84.0]])


def _grid(nx: int = 8, ny: int = 6, pitch_mm: float = 24.0) -> np.ndarray:
    """The 48 inner corners of a 9 × 7-square board of 24 mm, centred (168 mm × 120 mm)."""
    xs = (np.arange(nx) - (nx - 1) / 2) * pitch_mm
    ys = (np.arange(ny) - (ny - 1) / 2) * pitch_mm
    x, y = np.meshgrid(xs, ys)
    return np.column_stack([x.ravel(), y.ravel()])


GRID = _grid()


def _pose(tilt_deg: float = 60.0, distance_mm: float = 1600.0, roll_deg: float = 0.0) -> Pose:
    """horn1999's pose: roll about the target normal, then tilt about the target x axis, on the optical axis."""
    tilt = matrix_from_rotation_vector([np.radians(tilt_deg), 0.0, 0.0])
    roll = matrix_from_rotation_vector([0.0, 0.0, np.radians(roll_deg)])
    return Pose(tilt @ roll, [0.0, 0.0, distance_mm])


def _images(obj: np.ndarray, pose: Pose, camera: Camera = CAMERA) -> np.ndarray:
    points = np.column_stack([obj, np.zeros(len(obj))]) @ pose.R.T + pose.t
    return camera.project(points)


def _with_outliers(img: np.ndarray, count: int, px_range: tuple[float, float], rng: np.random.Generator):
    """``count`` points moved by a uniform direction and a distance uniform in ``px_range``; the mask moved."""
    moved = rng.choice(len(img), count, replace=False)
    angle = rng.uniform(0.0, 2.0 * np.pi, count)
    distance = rng.uniform(*px_range, count)
    out = img.copy()
    out[moved] += distance[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    mask = np.zeros(len(img), dtype=bool)
    mask[moved] = True
    return out, mask


def _degrees(R: np.ndarray, truth: Pose) -> float:
    return float(np.degrees(attitude_error(R, truth.R)))


# --------------------------------------------------------------------------------------- exact recovery


@pytest.mark.parametrize("estimator", [ransac, cv_ransac])
def test_registered_with_the_common_signature(estimator):
    spec = ESTIMATOR_SPECS[estimator.__name__]
    assert spec.function is estimator and spec.min_points == 4 and spec.planar_only
    truth = _pose()
    estimate = estimator(GRID, _images(GRID, truth), CAMERA)
    assert why_not_an_estimate(estimate, n_points=len(GRID)) == ""
    assert estimate.inliers.dtype == np.bool_ and estimate.inliers.all()


@pytest.mark.parametrize("outliers", [0, 10, 20])
@pytest.mark.parametrize("camera", [CAMERA, DISTORTED], ids=["pinhole", "distorted"])
def test_noise_free_recovery_is_exact_with_and_without_outliers(outliers, camera):
    rng = np.random.default_rng(7 + outliers)
    truth = _pose(55.0, 1500.0, 20.0)
    img, moved = _with_outliers(_images(GRID, truth, camera), outliers, (5.0, 50.0), rng)
    estimate = ransac(GRID, img, camera, seed=3)
    assert estimate, estimate.reason
    assert attitude_error(estimate.pose.R, truth.R) < 1e-9  # rad
    assert np.linalg.norm(estimate.pose.t - truth.t) < 1e-9 * np.linalg.norm(truth.t)
    np.testing.assert_array_equal(estimate.inliers, ~moved)
    assert estimate.rms < 1e-9


@pytest.mark.parametrize(("corners", "moved"), [((3, 2), 1), ((3, 2), 2), ((5, 1), 0)], ids=["6-1", "6-2", "5-0"])
def test_few_points_with_an_outlier_are_solved_over_every_triple(corners, moved):
    """N ≤ 6: every triple solved; noise-free points with one or two moved: the truth, the mask exact."""
    nx, ny = corners
    obj = (
        _grid(nx, ny, 40.0)
        if ny > 1
        else np.array([[-80.0, -60.0], [80.0, -60.0], [80.0, 60.0], [-80.0, 60.0], [0, 0]])
    )
    truth = _pose(40.0, 1200.0, 15.0)
    img, mask = _with_outliers(_images(obj, truth), moved, (8.0, 30.0), np.random.default_rng(len(obj) + moved))
    estimate = ransac(obj, img, CAMERA)
    assert estimate, estimate.reason
    assert attitude_error(estimate.pose.R, truth.R) < 1e-9
    np.testing.assert_array_equal(estimate.inliers, ~mask)


def test_four_noise_free_points_give_the_truth():
    truth = _pose()
    estimate = ransac(SQUARE, _images(SQUARE, truth), CAMERA)
    assert estimate and attitude_error(estimate.pose.R, truth.R) < 1e-9 and estimate.inliers.all()


def test_the_same_seed_gives_the_same_estimate():
    rng = np.random.default_rng(11)
    img, _ = _with_outliers(_images(GRID, _pose()) + rng.normal(0.0, 0.3, (48, 2)), 15, (5.0, 50.0), rng)
    first, second = ransac(GRID, img, CAMERA, seed=5), ransac(GRID, img, CAMERA, seed=5)
    np.testing.assert_array_equal(first.pose.R, second.pose.R)
    np.testing.assert_array_equal(first.inliers, second.inliers)
    assert first.iterations == second.iterations


@pytest.mark.parametrize(
    ("option", "value"),
    [
        ("threshold_px", 0.0),
        ("threshold_px", float("nan")),
        ("confidence", 1.0),
        ("confidence", 0.0),
        ("max_iterations", 0),
        ("max_iterations", 2.5),
        ("seed", -1),
    ],
)
@pytest.mark.parametrize("estimator", [ransac, cv_ransac])
def test_bad_tuning_is_refused_naming_the_parameter(estimator, option, value):
    with pytest.raises(ValueError, match=option):
        estimator(GRID, _images(GRID, _pose()), CAMERA, **{option: value})


def test_too_few_points_are_refused():
    with pytest.raises(ValueError, match="at least 4 points"):
        ransac(SQUARE[:3], _images(SQUARE[:3], _pose()), CAMERA)


def test_cv_ransac_refuses_an_unknown_method():
    with pytest.raises(ValueError, match="method"):
        cv_ransac(GRID, _images(GRID, _pose()), CAMERA, method="USAC_NOTHING")


def test_more_outliers_than_inliers_fail_or_are_right():
    """A third inliers: recovered (a threshold MSAC needs no majority)."""
    rng = np.random.default_rng(4)
    truth = _pose()
    img, moved = _with_outliers(_images(GRID, truth), 32, (5.0, 200.0), rng)
    estimate = ransac(GRID, img, CAMERA, seed=0)
    assert estimate and attitude_error(estimate.pose.R, truth.R) < 1e-9
    np.testing.assert_array_equal(estimate.inliers, ~moved)


# --------------------------------------------------------------------------------------- the issue's 48-point case

#: Trials of the 48-point case (the issue measured 1000; 150 keep the test short).
TRIALS_48 = 150
SIGMA_PX = 0.2


def test_48_points_with_10_outliers_keep_the_inliers_at_the_bound():
    """10 of 48 corners moved 5–50 px, σ = 0.2 px: recall ≥ 0.999, precision 1, mean δθ at the inliers' bound.

    An estimator that finds the 38 true inliers cannot beat their Cramér–Rao bound, and the
    perspective method on them attains it (efficient at σ = 0.2 px): the mean δθ over the trials is
    compared with the mean of each trial's inlier bound, within 1.15× (the mean of 150 δθ has a
    relative standard error of ~3.5 %: 1.15 is a 4σ margin over an efficient 1.0). OpenCV's USAC
    estimate on the same trials must find the same inliers, and ours must be no less accurate.
    """
    rng = np.random.default_rng(2026)
    truth = _pose()
    clean = _images(GRID, truth)
    ours, theirs, bounds = [], [], []
    true_positive = kept = truth_inliers = 0
    agree = 0
    for trial in range(TRIALS_48):
        img, moved = _with_outliers(clean + rng.normal(0.0, SIGMA_PX, clean.shape), 10, (5.0, 50.0), rng)
        estimate = ransac(GRID, img, CAMERA, seed=trial)
        assert estimate, estimate.reason
        reference = cv_ransac(GRID, img, CAMERA, seed=trial)
        assert reference, reference.reason
        true_positive += int(np.sum(estimate.inliers & ~moved))
        kept += int(estimate.inliers.sum())
        truth_inliers += int(np.sum(~moved))
        agree += bool(np.array_equal(estimate.inliers, reference.inliers))
        ours.append(_degrees(estimate.pose.R, truth))
        theirs.append(_degrees(reference.pose.R, truth))
        bounds.append(cramer_rao_bound(GRID[~moved], truth, CAMERA, SIGMA_PX, samples=20_000).mean_attitude_error_deg)
    assert true_positive / truth_inliers >= 0.999  # recall
    assert true_positive == kept  # precision 1.0
    assert agree >= 0.99 * TRIALS_48  # OpenCV's USAC keeps the same inliers
    assert np.mean(ours) <= 1.15 * np.mean(bounds)
    assert np.mean(ours) <= 1.02 * np.mean(theirs)


# --------------------------------------------------------------------------------------- four points


#: The 4-point trials: tilts (60° is horn1999's), σ (px), trials per pair.
TILTS_DEG = (30.0, 45.0, 60.0)
SIGMAS_PX = (0.2, 0.5, 1.0)
TRIALS_4 = 150
THRESHOLD_4_PX = 1.0
#: A pose farther than this many standard deviations of the worst triple's bound is far off.
FAR_SIGMAS = 6.0


def _far_limit_deg(truth: Pose, sigma_px: float, obj: np.ndarray = SQUARE) -> float:
    """FAR_SIGMAS × the largest rotation standard deviation (°) of the Cramér–Rao bound of any three corners.

    The estimate rests on at least three of the four points, so its error is bounded by the worst
    triple's: with ω ~ N(0, C), P(‖ω‖ > 6 σ_max) ≤ P(χ²₃ > 36) < 1e-7. The failures the issue names
    (a wrong P3P branch) are tens of degrees off, the angle growing with the tilt, far beyond this limit.
    """
    worst = 0.0
    for left_out in range(len(obj)):
        triple = np.delete(obj, left_out, axis=0)
        covariance = cramer_rao_bound(triple, truth, CAMERA, sigma_px, samples=1_000).covariance[:3, :3]
        worst = max(worst, float(np.sqrt(np.linalg.eigvalsh(covariance)[-1])))
    return FAR_SIGMAS * float(np.degrees(worst))


def _four_point_trials():
    """(tilt, σ, truth, limit °, image points (TRIALS_4, 4, 2)) for every tilt × σ, seeded."""
    rng = np.random.default_rng(1999)
    for tilt in TILTS_DEG:
        truth = _pose(tilt)
        clean = _images(SQUARE, truth)
        for sigma in SIGMAS_PX:
            yield tilt, sigma, truth, _far_limit_deg(truth, sigma), clean + rng.normal(0.0, sigma, (TRIALS_4, 4, 2))


def _least_squares_fit(img: np.ndarray, truth: Pose):
    """(reprojection errors (4,) px, rvec, tvec) of the four points at OpenCV's least-squares pose
    (``cv2.solvePnP``, ITERATIVE, Levenberg–Marquardt started at the truth): the independent witness of
    whether a pose with all four points within τ exists near the truth."""
    cv2 = pytest.importorskip("cv2")
    square3 = np.column_stack([SQUARE, np.zeros(4)])
    rvec0, _ = cv2.Rodrigues(np.asarray(truth.R))
    ok, rvec, tvec = cv2.solvePnP(
        square3,
        img,
        CAMERA.K,
        None,
        rvec0.copy(),
        np.asarray(truth.t, dtype=np.float64).reshape(3, 1).copy(),
        useExtrinsicGuess=True,
        flags=cv2.SOLVEPNP_ITERATIVE,
    )
    assert ok
    projected, _ = cv2.projectPoints(square3, rvec, tvec, CAMERA.K, None)
    return np.linalg.norm(projected.reshape(4, 2) - img, axis=1), rvec, tvec


def _msac_px2(R: np.ndarray, t: np.ndarray, obj: np.ndarray, img: np.ndarray, camera: Camera, tau: float) -> float:
    """Σ min(r², τ²) of the points at (R, t), r by OpenCV's ``projectPoints`` (τ² for a point behind)."""
    cv2 = pytest.importorskip("cv2")
    obj3 = np.column_stack([obj, np.zeros(len(obj))])
    depth = (obj3 @ np.asarray(R).T + np.asarray(t).ravel())[:, 2]
    projected, _ = cv2.projectPoints(obj3, cv2.Rodrigues(np.asarray(R))[0], np.asarray(t, float), camera.K, None)
    r2 = np.sum((projected.reshape(-1, 2) - img) ** 2, axis=1)
    return float(np.sum(np.where(depth > 0, np.minimum(r2, tau**2), tau**2)))


def _rival_three_point_pose(obj, img, camera, reference_R, reference_score, tau) -> bool:
    """Whether OpenCV's P3P (``cv2.solveP3P``, AP3P, every solution of every triple) has a pose more than
    ``AMBIGUITY_DEG`` from ``reference_R`` with fewer than four points within τ and a lower MSAC score than the
    reference: the independent witness that the data support materially different poses."""
    cv2 = pytest.importorskip("cv2")
    from itertools import combinations

    from checkerpose.estimate._ransac_kernels import AMBIGUITY_DEG

    obj3 = np.column_stack([obj, np.zeros(len(obj))])
    for triple in combinations(range(len(obj)), 3):
        index = list(triple)
        count, rvecs, tvecs = cv2.solveP3P(obj3[index], img[index], camera.K, None, flags=cv2.SOLVEPNP_AP3P)
        for rvec, tvec in zip(rvecs[:count], tvecs[:count], strict=True):
            R = cv2.Rodrigues(rvec)[0]
            if _degrees(R, Pose(reference_R, [0, 0, 1])) <= AMBIGUITY_DEG:
                continue
            score = _msac_px2(R, tvec, obj, img, camera, tau)
            if score < reference_score - 1e-6 and score > (len(obj) - 4) * tau**2 + 1e-9:
                return True  # fewer than four within τ (a score above (N − 4) τ² needs more than N − 4 outside)
    return False


def test_four_points_are_never_far_off_and_refused_only_without_a_pose_within_tau(record_property):
    """Every triple and its every solution, refined on its consistent points: no pose far off (1 px threshold).

    A refusal is allowed only where OpenCV's least-squares pose of the four points (started at the truth)
    leaves a point beyond τ — no pose near the truth has all four within τ — or, for a refusal as
    ambiguous, where OpenCV's P3P has a three-point pose materially different from that least-squares pose
    (more than ``AMBIGUITY_DEG``) with a lower MSAC score: the data support two poses. Where neither holds,
    ours must answer. At σ = 0.2 px (τ = 5σ) every trial succeeds.
    """
    cv2 = pytest.importorskip("cv2")
    refusals = dict.fromkeys(SIGMAS_PX, 0)
    ambiguous = dict.fromkeys(SIGMAS_PX, 0)
    for tilt, sigma, truth, limit, images in _four_point_trials():
        errors = []
        for trial, img in enumerate(images):
            estimate = ransac(SQUARE, img, CAMERA, threshold_px=THRESHOLD_4_PX, seed=trial)
            if not estimate:
                residuals, rvec, tvec = _least_squares_fit(img, truth)
                refusals[sigma] += 1
                if estimate.reason.startswith("ambiguous"):
                    ambiguous[sigma] += 1
                    R = cv2.Rodrigues(rvec)[0]
                    score = _msac_px2(R, tvec, SQUARE, img, CAMERA, THRESHOLD_4_PX)
                    assert residuals.max() > THRESHOLD_4_PX or _rival_three_point_pose(
                        SQUARE, img, CAMERA, R, score, THRESHOLD_4_PX
                    ), (tilt, sigma, trial, residuals, estimate.reason)
                    continue
                assert residuals.max() > THRESHOLD_4_PX, (tilt, sigma, trial, residuals, estimate.reason)
                assert "4 points within 1 px" in estimate.reason, estimate.reason
                continue
            assert estimate.inliers.all()
            errors.append(_degrees(estimate.pose.R, truth))
        assert max(errors) < limit, (tilt, sigma, max(errors), limit)
    assert refusals[0.2] == 0
    record_property("ransac_4_point_refusals", refusals)
    print(
        f"ransac on 4 points, refusals per σ: {refusals} (of them ambiguous: {ambiguous}) of "
        f"{len(TILTS_DEG) * TRIALS_4}"
    )


def test_poselib_on_the_same_four_point_trials(record_property):
    """PoseLib's ``estimate_absolute_pose`` (1 px threshold) on the same trials: its far-off poses per σ,
    recorded (and printed) beside ours, which must be none. PoseLib is far off on some trials already at
    σ = 0.2 px (so the trials are known to be hard), and each of its far-off poses has exactly three inliers:
    a wrong solution of one triple that fits it exactly — what ``MIN_INLIERS`` keeps from winning in ours, and
    what the shared rule turns into a failure in the ``poselib_ransac`` estimator."""
    poselib = pytest.importorskip("poselib")
    camera = {"model": "PINHOLE", "width": 1280, "height": 1024, "params": [CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy]}
    square3 = np.column_stack([SQUARE, np.zeros(4)])
    far_theirs = dict.fromkeys(SIGMAS_PX, 0)
    far_inlier_counts = set()
    far_ours = far_wrapped = 0
    wrapper = _robust("poselib_ransac")  # PoseLib behind the shared rule: its 3-inlier poses are failures
    for _tilt, sigma, truth, limit, images in _four_point_trials():
        for trial, img in enumerate(images):
            pose, info = poselib.estimate_absolute_pose(img, square3, camera, {"max_reproj_error": THRESHOLD_4_PX}, {})
            if _degrees(np.asarray(pose.R), truth) >= limit:
                far_theirs[sigma] += 1
                far_inlier_counts.add(int(info["num_inliers"]))
            estimate = ransac(SQUARE, img, CAMERA, threshold_px=THRESHOLD_4_PX, seed=trial)
            far_ours += bool(estimate) and _degrees(estimate.pose.R, truth) >= limit
            wrapped = wrapper(SQUARE, img, CAMERA, threshold_px=THRESHOLD_4_PX, seed=trial)
            far_wrapped += bool(wrapped) and _degrees(wrapped.pose.R, truth) >= limit
    per_sigma = len(TILTS_DEG) * TRIALS_4
    rates = ", ".join(f"σ {s:g} px: {n} of {per_sigma} ({100 * n / per_sigma:.1f} %)" for s, n in far_theirs.items())
    record_property("poselib_far_off", rates)
    print(f"far off — poselib {rates} (inlier counts {sorted(far_inlier_counts)}); ransac {far_ours}")
    assert far_theirs[0.2] > 0  # the trials are hard: PoseLib goes wrong on some
    assert far_inlier_counts == {3}
    assert far_ours == 0
    assert far_wrapped == 0


#: The fuzzer's 4-point targets: horn1999's 168 mm square and a 168 × 120 mm rectangle.
RECTANGLE = np.array([[-84.0, -60.0], [84.0, -60.0], [-84.0, 60.0], [84.0, 60.0]])
#: Trials of four points with one moved 5–50 px (σ = 0.2 px, horn1999's pose).
TRIALS_4_OUTLIER = 300


@pytest.mark.parametrize("target", [SQUARE, RECTANGLE], ids=["square", "rectangle"])
def test_four_points_with_one_outlier_are_refused_as_ambiguous_or_consistent(target):
    """Four points, one moved 5–50 px, σ = 0.2 px, τ = 2 px (the fuzzer's horn1999 and rect4 cases): the true pose
    fits three points exactly and a wrong P3P branch can keep all four within τ — ambiguous data, refused as
    such (before the ambiguity rule 3 of 400 were 118–123° off, all four points kept, as successes).

    A success beyond 6σ of the worst three-point Cramér–Rao bound (the truth and the CRLB the references) is
    allowed only where the moved point happens to land where a wrong pose puts it — the four image points are
    then a view of that pose within τ (OpenCV's least-squares pose from the estimate leaves all four within τ),
    indistinguishable from a clean view of it, which must succeed. That happens by chance at the rate the
    a-contrario model gives, NFA(4 of 4) = 16 πτ²/A per trial (A the clean image's hull): the count is held to
    the Poisson 99.9 % quantile of 300 · NFA.
    """
    cv2 = pytest.importorskip("cv2")
    stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(13)
    truth = _pose()
    clean = _images(target, truth)
    limit = _far_limit_deg(truth, SIGMA_PX, target)
    target3 = np.column_stack([target, np.zeros(4)])
    hull = cv2.contourArea(cv2.convexHull(clean.astype(np.float32)))
    chance = 16.0 * np.pi * 2.0**2 / hull
    consistent = ambiguous = 0
    for trial in range(TRIALS_4_OUTLIER):
        img, _ = _with_outliers(clean + rng.normal(0.0, SIGMA_PX, clean.shape), 1, (5.0, 50.0), rng)
        estimate = ransac(target, img, CAMERA, seed=trial)
        if not estimate:
            ambiguous += estimate.reason.startswith("ambiguous")
        elif _degrees(estimate.pose.R, truth) >= limit:
            rvec = cv2.Rodrigues(np.asarray(estimate.pose.R))[0]
            ok, rvec, tvec = cv2.solvePnP(
                target3, img, CAMERA.K, None, rvec, np.asarray(estimate.pose.t).reshape(3, 1).copy(), True
            )
            projected, _ = cv2.projectPoints(target3, rvec, tvec, CAMERA.K, None)
            assert ok and np.linalg.norm(projected.reshape(4, 2) - img, axis=1).max() <= 2.0, trial
            consistent += 1
    assert ambiguous > 0  # the ambiguous trials occur, and are refused as such
    assert consistent <= stats.poisson.ppf(0.999, TRIALS_4_OUTLIER * chance), (consistent, chance)
    print(f"4 points, 1 moved ({len(target)}): {ambiguous} ambiguous, {consistent} consistent views of a wrong pose")


# ------------------------------------------------------------------------------ one rule for every robust estimator

#: Every robust estimator: ours, OpenCV's, and the peers' where installed.
ROBUST = ("ransac", "cv_ransac", "poselib_ransac", "pycolmap")


def _robust(name: str):
    from checkerpose.estimate import ESTIMATORS

    if name not in ESTIMATORS:
        pytest.skip(f"{name} is not installed here")
    return ESTIMATORS[name]


def test_the_number_of_false_alarms_is_the_hand_derived_one():
    """NFA = (N − 3) · 4 · C(N, 3) · C(N − 3, k − 3) · p^(k − 3), p = πε²/A, by hand (ε the agreement, A the
    background region's area, p capped at 1)."""
    area = 3.0e4
    p = np.pi * 2.0**2 / area
    assert log10_false_alarms(48, 4, 2.0, area) == pytest.approx(np.log10(45 * 4 * 17296 * 45 * p), abs=1e-12)
    assert log10_false_alarms(48, 5, 2.0, area) == pytest.approx(np.log10(45 * 4 * 17296 * 990 * p**2), abs=1e-12)
    assert log10_false_alarms(4, 4, 2.0, area) == pytest.approx(np.log10(1 * 4 * 4 * 1 * p), abs=1e-12)
    assert log10_false_alarms(4, 4, 1e4, area) == pytest.approx(np.log10(16.0), abs=1e-12)  # p capped at 1
    assert log10_false_alarms(4, 4, 1.0, 0.0) == pytest.approx(np.log10(16.0), abs=1e-12)  # no region: p = 1


def test_the_background_region_is_the_points_own():
    """A stated configuration, by hand: image points on a 100 × 50 px rectangle (corners and interior points) have
    a convex hull of 5000 px²; with at least 3 points not kept, the region is the smaller of that and the disk
    2π · median(r²) of those points; fewer than 3, or no residuals, the hull alone."""
    corners = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 50.0], [0.0, 50.0]])
    img = np.vstack([corners, [[50.0, 25.0], [10.0, 40.0], [90.0, 5.0], [30.0, 30.0]]])
    kept = np.array([True, True, True, True, True, False, False, False])
    r2 = np.array([0.1, 0.2, 0.3, 0.1, 0.2, 9.0, 16.0, 25.0])  # not kept: r = 3, 4, 5 px, median r² = 16
    assert background_area(img, kept, None) == pytest.approx(5000.0, abs=1e-9)
    assert background_area(img, kept, r2) == pytest.approx(2 * np.pi * 16.0, abs=1e-9)
    kept[5] = True  # only two left out: no estimate of their spread
    assert background_area(img, kept, r2) == pytest.approx(5000.0, abs=1e-9)
    far = np.where(kept, r2, 1e6)  # spread wider than the hull: the hull
    kept[5] = False
    assert background_area(img, kept, far) == pytest.approx(5000.0, abs=1e-9)


def test_the_issue_s_crowded_outliers_by_hand():
    """grid48 with 43 of 48 corners moved, by hand: k = 6 inliers within ε = 1 px over a region of 5000 px² (the
    outliers' spread) give NFA = 45 · 4 · C(48, 3) · C(45, 3) · (π/5000)⁶⁻³ = 10^1.04 — above the 1e-2 of
    NFA_EPSILON: no significant consensus. Over the whole 1280 × 1024 image the same k gives 10^-6.2, a success.
    38 of 48 within 1 px over the same region: 10^-96."""
    from math import comb

    p = np.pi / 5000.0
    by_hand = np.log10(45 * 4 * comb(48, 3) * comb(45, 3) * p**3)
    assert log10_false_alarms(48, 6, 1.0, 5000.0) == pytest.approx(by_hand, abs=1e-12)
    assert by_hand == pytest.approx(1.04, abs=0.01) and by_hand > np.log10(NFA_EPSILON)
    assert log10_false_alarms(48, 6, 1.0, 1280 * 1024) == pytest.approx(-6.2, abs=0.05)
    assert log10_false_alarms(48, 38, 1.0, 5000.0) == pytest.approx(
        np.log10(45 * 4 * comb(48, 3) * comb(45, 35) * p**35), abs=1e-9
    )


def test_the_inliers_conditioning_is_the_singular_value_ratio():
    """The compiled conditioning of the kept points: min over the set and the set less any one point of
    σ₂/σ₁ of the centred points, by numpy's SVD point by point (brute force); a row plus one point is found."""
    rng = np.random.default_rng(12)
    for _ in range(20):
        mask = rng.random(len(GRID)) < rng.uniform(0.1, 0.9)
        mask[rng.choice(len(GRID), 4, replace=False)] = True
        kept = np.flatnonzero(mask)

        def ratio(points):
            singular = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
            return singular[1] / singular[0]

        candidates = [(ratio(GRID[kept]), -1)] + [(ratio(GRID[np.delete(kept, j)]), int(i)) for j, i in enumerate(kept)]
        expected, where = min(candidates, key=lambda pair: pair[0])
        found, index = planar_inlier_conditioning(GRID, mask)
        assert found == pytest.approx(expected, abs=1e-12)
        if expected < candidates[0][0] - 1e-12:
            assert index == where
    row_and_one = np.zeros(len(GRID), dtype=bool)
    row_and_one[:8] = row_and_one[30] = True
    assert planar_inlier_conditioning(GRID, row_and_one)[1] == 30


@pytest.mark.parametrize("name", ROBUST)
def test_uniformly_random_image_points_are_a_failure(name):
    """48 image points uniform over the image, no relation to the target: no pose is evidenced, ≥ 99 of 100
    trials a failure saying why (a wrong pose keeps 3–4 points within τ by chance, which the count alone took)."""
    estimator = _robust(name)
    rng = np.random.default_rng(1)
    successes = 0
    for trial in range(100):
        estimate = estimator(GRID, rng.uniform(0.0, [1280.0, 1024.0], (48, 2)), CAMERA, seed=trial)
        if estimate:
            successes += 1
        else:
            assert re.search(r"by chance|only \d points agree|no pose of any triple|ambiguous", estimate.reason), (
                estimate.reason
            )
    assert successes <= 1


@pytest.mark.parametrize("count", [43, 46], ids=["0.9", "0.95"])
@pytest.mark.parametrize("name", ROBUST)
def test_most_points_moved_near_the_target_give_no_wrong_success(name, count):
    """grid48 (σ = 0.2 px) with 43 or 46 of 48 corners moved 5–50 px (the fuzzer's --outliers 0.9 and 0.95): the
    outliers crowd the target, so chance consensus is judged over the points' own region. 50 seeded trials: no
    success beyond 6σ of the Cramér–Rao bound of the true inliers (2 true inliers determine no pose: any success
    is wrong); the failures say "no significant consensus" (or too few points, or near one line)."""
    estimator = _robust(name)
    rng = np.random.default_rng(48 + count)
    truth = _pose()
    clean = _images(GRID, truth)
    for trial in range(50):
        img, moved = _with_outliers(clean + rng.normal(0.0, SIGMA_PX, clean.shape), count, (5.0, 50.0), rng)
        estimate = estimator(GRID, img, CAMERA, seed=trial)
        if not estimate:
            assert re.search(
                r"no significant consensus|only \d points agree|no pose of any triple|near one line", estimate.reason
            ), estimate.reason
            continue
        try:
            covariance = cramer_rao_bound(GRID[~moved], truth, CAMERA, SIGMA_PX, samples=1_000).covariance[:3, :3]
            limit = FAR_SIGMAS * float(np.degrees(np.sqrt(np.linalg.eigvalsh(covariance)[-1])))
        except ValueError:  # the true inliers determine no pose
            limit = 0.0
        assert _degrees(estimate.pose.R, truth) < limit, (trial, _degrees(estimate.pose.R, truth), limit)


@pytest.mark.parametrize("name", ROBUST)
def test_inliers_near_one_line_are_a_failure(name):
    """The 8 corners of one row right (σ = 0.2 px), the other 40 uniformly random: the inliers kept lie near
    one line (and a chance point or two), which determines no pose — a failure naming it, never a pose."""
    estimator = _robust(name)
    rng = np.random.default_rng(3)
    truth = _pose(50.0, 1500.0, 10.0)
    clean = _images(GRID, truth)
    for trial in range(20):
        img = clean + rng.normal(0.0, 0.2, clean.shape)
        img[8:] = rng.uniform(0.0, [1280.0, 1024.0], (40, 2))
        estimate = estimator(GRID, img, CAMERA, seed=trial)
        assert not estimate, (trial, _degrees(estimate.pose.R, truth), int(estimate.inliers.sum()))
        assert re.search(r"near one line|by chance|only \d points agree|no pose of any triple", estimate.reason), (
            estimate.reason
        )


@pytest.mark.parametrize("name", ROBUST)
def test_four_inliers_of_four_points_are_evidence(name):
    """N = 4, every point right (noise-free, and σ = 0.2 px): a success with all four inliers (NFA = 16 p ≪ 1)."""
    estimator = _robust(name)
    truth = _pose()
    clean = _images(SQUARE, truth)
    for img in (clean, clean + np.random.default_rng(8).normal(0.0, 0.2, clean.shape)):
        estimate = estimator(SQUARE, img, CAMERA)
        assert estimate, estimate.reason
        assert estimate.inliers.all() and _degrees(estimate.pose.R, truth) < 1.0


@pytest.mark.parametrize("camera", [CAMERA, DISTORTED], ids=["pinhole", "distorted"])
@pytest.mark.parametrize("name", ROBUST)
def test_the_inliers_are_the_points_within_tau_of_the_returned_pose(name, camera):
    """One definition of an inlier: r ≤ τ at the returned pose, r by OpenCV's ``projectPoints`` (the lens
    included). Points near τ (σ = 0.7 px, 10 moved only 1.5–6 px, τ = 2 px) make a stale mask show."""
    cv2 = pytest.importorskip("cv2")
    estimator = _robust(name)
    rng = np.random.default_rng(5)
    clean = _images(GRID, _pose(), camera)
    grid3 = np.column_stack([GRID, np.zeros(len(GRID))])
    checked = 0
    for trial in range(30):
        img, _ = _with_outliers(clean + rng.normal(0.0, 0.7, clean.shape), 10, (1.5, 6.0), rng)
        estimate = estimator(GRID, img, camera, seed=trial)
        if not estimate:
            continue
        rvec, _ = cv2.Rodrigues(np.asarray(estimate.pose.R))
        projected, _ = cv2.projectPoints(grid3, rvec, np.asarray(estimate.pose.t), camera.K, camera.dist)
        residual = np.linalg.norm(projected.reshape(-1, 2) - img, axis=1)
        np.testing.assert_array_equal(estimate.inliers, residual <= 2.0)
        checked += 1
    assert checked >= 25


def test_the_significance_tests_region_is_the_convex_hull_scipy_computes():
    """The compiled hull area (Andrew's monotone chain) against scipy's Qhull on seeded point sets, with ties,
    collinear points and duplicates; fewer than three points or all on one line: 0."""
    from scipy.spatial import ConvexHull

    from checkerpose.estimate._support import image_region_area

    rng = np.random.default_rng(7)
    for n in (3, 4, 10, 48, 200):
        for _ in range(20):
            points = rng.uniform(0.0, 640.0, size=(n, 2))
            points[: n // 3, 0] = np.round(points[: n // 3, 0] / 80.0) * 80.0  # ties in x
            if n > 4:
                points[-1] = points[0]  # a duplicate
            assert image_region_area(points) == pytest.approx(ConvexHull(points).volume, rel=1e-12)
    assert image_region_area(np.array([[0.0, 0.0], [1.0, 1.0]])) == 0.0
    assert image_region_area(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]])) == 0.0
