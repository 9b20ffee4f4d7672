"""Bad input gives a ValueError that says what was expected and what was found; an estimator never
returns NaN and never reports success with an absurd reprojection error."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from checkerpose import Camera, Pose
from checkerpose.estimate import (
    ESTIMATOR_SPECS,
    ESTIMATORS,
    MIN_POINTS,
    Estimate,
    get_estimator,
    perspective_batch,
    projective_batch,
    why_not_an_estimate,
)
from checkerpose.estimate._estimate import MAX_RMS_PX
from checkerpose.estimate.opencv import FIT_FLOOR_PX
from checkerpose.projection import project
from checkerpose.rotations import matrix_from_rotation_vector

CAMERA = Camera(800.0, 800.0, 320.0, 240.0, 640, 480)
POSE = Pose(matrix_from_rotation_vector([0.4, -0.2, 0.1]), [0.1, -0.1, 6.0])
SQUARE = np.array([[-1.0, -1.0, 0], [1.0, -1.0, 0], [1.0, 1.0, 0], [-1.0, 1.0, 0], [0.2, 0.5, 0], [-0.4, 0.3, 0]])


def _points(name):
    """Every point of SQUARE, or the estimator's exact count (church 3, church4 4)."""
    n = ESTIMATOR_SPECS[name].exact_points or len(SQUARE)
    obj = SQUARE[:n]
    return obj, project(obj, POSE, CAMERA)


PLANAR_ONLY = sorted(name for name, spec in ESTIMATOR_SPECS.items() if spec.planar_only)
NOT_PLANAR_ONLY = sorted(set(ESTIMATOR_SPECS) - set(PLANAR_ONLY))
EXACT_COUNT = sorted(name for name, spec in ESTIMATOR_SPECS.items() if spec.exact_points is not None)


#: OpenCV's EPnP is a baseline, not promised to recover a planar view: what checkerpose promises for it is
#: the verdict (test_cv_epnp_verdict_agrees_with_an_independent_check_of_opencvs_pose) and the guard
#: (test_the_guard_refuses_a_plausible_pose_that_is_not_a_solution).
RECOVERING = sorted(set(ESTIMATORS) - {"cv_epnp"})


@pytest.mark.parametrize("name", RECOVERING)
def test_every_estimator_recovers_a_clean_pose(name):
    obj, img = _points(name)
    estimate = ESTIMATORS[name](obj, img, CAMERA)
    assert estimate and estimate.rms < 1e-4
    best = min(estimate.poses, key=lambda p: np.max(np.abs(p.R - POSE.R)))
    np.testing.assert_allclose(best.R, POSE.R, atol=1e-5)


def _pinhole_rms(R, t, obj, img):
    """The test's own reprojection RMS of a pose, px (plain pinhole of CAMERA, not checkerpose's)."""
    points = obj @ np.asarray(R).T + np.asarray(t).reshape(3)
    projected = np.column_stack(
        [CAMERA.fx * points[:, 0] / points[:, 2] + CAMERA.cx, CAMERA.fy * points[:, 1] / points[:, 2] + CAMERA.cy]
    )
    return float(np.sqrt(np.mean(np.sum((projected - img) ** 2, axis=1))))


def test_cv_epnp_verdict_agrees_with_an_independent_check_of_opencvs_pose():
    """A success exactly when OpenCV's own EPnP pose (the test's call) fits the exact data, and then it is that
    pose; otherwise a failure with a reason — whatever the OpenCV version returns on this view."""
    obj, img = _points("cv_epnp")
    _, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, CAMERA.K, None, flags=cv2.SOLVEPNP_EPNP)
    R_opencv = Rotation.from_rotvec(np.ravel(rvecs[0])).as_matrix()
    # exact data: the least-squares pose fits to 1e-12 px, and the guard keeps whatever is within FIT_FLOOR_PX
    opencv_is_right = _pinhole_rms(R_opencv, tvecs[0], obj, img) < FIT_FLOOR_PX
    estimate = ESTIMATORS["cv_epnp"](obj, img, CAMERA)
    assert bool(estimate) == opencv_is_right, (estimate.reason, _pinhole_rms(R_opencv, tvecs[0], obj, img))
    assert estimate.reason or estimate.pose is not None
    assert not estimate or np.allclose(estimate.pose.R, R_opencv, atol=1e-12)


def _opencv_returning(monkeypatch, flag, rvecs, tvecs):
    """cv2.solvePnPGeneric answering (rvecs, tvecs) for ``flag``, OpenCV's own answer for every other flag."""
    real = cv2.solvePnPGeneric

    def fake(*args, flags, **kwargs):
        if flags != flag:
            return real(*args, flags=flags, **kwargs)
        as_columns = [tuple(np.reshape(v, (3, 1)) for v in vectors) for vectors in (rvecs, tvecs)]
        return len(rvecs), *as_columns, None

    monkeypatch.setattr(cv2, "solvePnPGeneric", fake)


def test_the_guard_refuses_a_plausible_pose_that_is_not_a_solution(monkeypatch):
    """OpenCV answering the truth twisted by 0.3° about the optical axis: 0.8 px RMS on exact data (the test's
    own pinhole), under the plausibility limit, where least squares fits to 1e-12 px — refused with the
    guard's reason, naming the witness's 0.3°."""
    obj, img = _points("cv_epnp")
    twisted = Rotation.from_rotvec([0.0, 0.0, np.radians(0.3)]) * Rotation.from_matrix(POSE.R)
    assert 0.1 < _pinhole_rms(twisted.as_matrix(), POSE.t, obj, img) < MAX_RMS_PX
    _opencv_returning(monkeypatch, cv2.SOLVEPNP_EPNP, [twisted.as_rotvec()], [POSE.t])
    estimate = ESTIMATORS["cv_epnp"](obj, img, CAMERA)
    assert not estimate and estimate.pose is None and estimate.rms is None
    assert estimate.reason.startswith("not a solution of the data: least squares from"), estimate.reason
    assert "a pose 0.3° and" in estimate.reason and "not noise" in estimate.reason


def test_the_guard_keeps_a_pose_that_is_the_solution(monkeypatch):
    """The same path with OpenCV answering the exact truth: a success with that pose (the guard, not another
    check, refuses the twisted one)."""
    obj, img = _points("cv_epnp")
    _opencv_returning(monkeypatch, cv2.SOLVEPNP_EPNP, [Rotation.from_matrix(POSE.R).as_rotvec()], [POSE.t])
    estimate = ESTIMATORS["cv_epnp"](obj, img, CAMERA)
    assert estimate, estimate.reason
    np.testing.assert_allclose(estimate.pose.R, POSE.R, atol=1e-12)


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda o, i: (o, i[:-1]), "expected image points of shape"),
        (lambda o, i: (o[:, :1], i), "expected object points of shape"),
        (lambda o, i: (o, np.where(np.arange(i.size).reshape(i.shape) == 1, np.nan, i)), "NaN or inf"),
        (lambda o, i: (np.where(np.arange(o.size).reshape(o.shape) == 0, np.inf, o), i), "NaN or inf"),
        (lambda o, i: (np.vstack([o[:1], o[:1], o[2:]]), i), "coincident"),
        (
            lambda o, i: (
                np.column_stack([np.linspace(-1, 1, len(o)), np.linspace(-1, 1, len(o)), np.zeros(len(o))]),
                i,
            ),
            "collinear",
        ),
    ],
)
def test_bad_input_is_a_value_error_naming_expected_and_found(name, mutate, message):
    obj, img = mutate(*_points(name))
    with pytest.raises(ValueError, match=message):
        ESTIMATORS[name](obj, img, CAMERA)


@pytest.mark.parametrize("name", sorted(ESTIMATOR_SPECS))
def test_too_few_points_are_refused_naming_the_estimators_minimum(name):
    minimum = ESTIMATOR_SPECS[name].min_points
    obj = SQUARE[: minimum - 1]
    with pytest.raises(ValueError, match=f"expected at least {minimum} points, found {minimum - 1}"):
        ESTIMATORS[name](obj, project(obj, POSE, CAMERA), CAMERA)


def test_the_specs_planar_and_exact_counts_are_the_papers_and_opencvs():
    """Hand-listed from the methods: the homography methods, the perspective method, Church's and IPPE are
    planar; OpenCV's general PnP solvers are not; only Church's two take one count."""
    assert PLANAR_ONLY == [
        "church",
        "church4",
        "cv_ippe",
        "cv_ransac",
        "perspective",
        "projective",
        "projective_svd",
        "ransac",
    ]
    assert {name: ESTIMATOR_SPECS[name].exact_points for name in EXACT_COUNT} == {"church": 3, "church4": 4}


@pytest.mark.parametrize("name", PLANAR_ONLY)
def test_planar_methods_refuse_non_planar_points(name):
    obj, img = _points(name)
    obj = obj.copy()
    obj[0, 2] = 0.3
    with pytest.raises(ValueError, match="expected planar target points"):
        ESTIMATORS[name](obj, img, CAMERA)


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
def test_a_camera_that_is_not_a_camera_is_refused(name):
    obj, img = _points(name)
    with pytest.raises(ValueError, match=r"expected a checkerpose\.Camera"):
        ESTIMATORS[name](obj, img, CAMERA.K)


@pytest.mark.parametrize("name", NOT_PLANAR_ONLY)
def test_general_methods_take_non_planar_points(name):
    """Non-planar points (z ≠ 0) and their exact images: no planarity refusal, and the pose recovered."""
    obj = SQUARE.copy()
    obj[:, 2] = [0.0, 0.3, -0.2, 0.1, 0.4, -0.3]
    estimate = ESTIMATORS[name](obj, project(obj, POSE, CAMERA), CAMERA)
    assert estimate, estimate.reason
    best = min(estimate.poses, key=lambda p: np.max(np.abs(p.R - POSE.R)))
    np.testing.assert_allclose(best.R, POSE.R, atol=1e-5)


@pytest.mark.parametrize("name", EXACT_COUNT)
def test_exact_counts_are_exact(name):
    exact = ESTIMATOR_SPECS[name].exact_points
    obj = SQUARE[: exact + 1]
    with pytest.raises(ValueError, match=f"expected exactly {exact} points for {name}"):
        ESTIMATORS[name](obj, project(obj, POSE, CAMERA), CAMERA)


def test_non_positive_focal_length_is_refused():
    with pytest.raises(ValueError, match=r"fx to be a positive finite number, found 0\.0"):
        Camera(0.0, 800.0, 320.0, 240.0, 640, 480)


def test_points_behind_the_camera_are_refused_by_projection():
    behind = Pose(np.eye(3), [0.0, 0.0, -5.0])
    with pytest.raises(ValueError, match=r"in front of the camera \(z > 0\)"):
        project(SQUARE, behind, CAMERA)


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
def test_garbage_correspondences_fail_with_a_reason_never_nan_or_absurd_success(name):
    """OpenCV #25094: ITERATIVE can report success with a huge reprojection error."""
    rng = np.random.default_rng(99)
    failures = 0
    for _ in range(30):
        obj, _ = _points(name)
        img = rng.uniform([0, 0], [640, 480], size=(len(obj), 2))
        estimate = ESTIMATORS[name](obj, img, CAMERA)
        if estimate:
            assert estimate.rms <= 10.0
            assert all(np.all(np.isfinite(p.R)) and np.all(np.isfinite(p.t)) for p in estimate.poses)
            assert all(np.all(p.apply(obj)[:, 2] > 0) for p in estimate.poses)
        else:
            failures += 1
            assert estimate.reason and estimate.pose is None and estimate.rms is None
            assert not estimate
    if len(_points(name)[0]) > 3:  # over-determined (six unknowns, two equations a point): garbage cannot fit
        assert failures > 0


def test_an_exactly_fronto_parallel_view_is_solved_exactly_and_never_nan():
    img = project(SQUARE, Pose(np.eye(3), [0.0, 0.0, 5.0]), CAMERA)
    estimate = ESTIMATORS["cv_ippe"](SQUARE, img, CAMERA)  # OpenCV's answer here varies by version
    assert all(np.all(np.isfinite(p.R)) and np.all(np.isfinite(p.t)) for p in estimate.poses)
    assert estimate.reason or estimate.pose is not None
    for name in ("projective", "projective_svd", "perspective"):
        result = ESTIMATORS[name](SQUARE, img, CAMERA)
        np.testing.assert_allclose(result.pose.R, np.eye(3), atol=1e-9)


def test_a_nan_pose_from_opencv_is_a_failure_with_its_reason(monkeypatch):
    """IPPE on an exactly fronto-parallel plane can answer NaN (OpenCV): both poses NaN → a failure that says
    so; one NaN beside a good pose → the good pose alone, never a NaN in the estimate."""
    img = project(SQUARE, Pose(np.eye(3), [0.0, 0.0, 5.0]), CAMERA)
    nan = np.full(3, np.nan)
    _opencv_returning(monkeypatch, cv2.SOLVEPNP_IPPE, [nan, nan], [[0.0, 0.0, 5.0]] * 2)
    estimate = ESTIMATORS["cv_ippe"](SQUARE, img, CAMERA)
    assert not estimate and estimate.pose is None and estimate.rms is None
    assert estimate.reason == "OpenCV returned no usable pose (non-finite)"
    _opencv_returning(monkeypatch, cv2.SOLVEPNP_IPPE, [nan, np.zeros(3)], [[0.0, 0.0, 5.0]] * 2)
    estimate = ESTIMATORS["cv_ippe"](SQUARE, img, CAMERA)
    assert estimate and len(estimate.poses) == 1
    np.testing.assert_allclose(estimate.pose.R, np.eye(3), atol=1e-12)


def test_batch_refuses_bad_shapes_and_non_finite_values():
    obj = SQUARE
    img = project(obj, POSE, CAMERA)
    with pytest.raises(ValueError, match=r"\(B, N, 2\)"):
        perspective_batch(obj, img, CAMERA)
    bad = np.repeat(img[None], 3, axis=0)
    bad[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        projective_batch(obj, bad, CAMERA)
    with pytest.raises(ValueError, match="at least 4"):
        perspective_batch(obj[:3], np.repeat(img[None, :3], 2, axis=0), CAMERA)


def test_batch_garbage_trials_are_flagged_not_nan():
    rng = np.random.default_rng(3)
    images = rng.uniform([0, 0], [640, 480], size=(50, len(SQUARE), 2))
    for batch_fn in (perspective_batch, projective_batch):
        result = batch_fn(SQUARE, images, CAMERA)
        assert not result.ok.all()
        for index in np.flatnonzero(~result.ok):
            assert result.reason(index)
        assert np.all(result.rms[result.ok] <= 10.0)


def test_user_estimator_by_module_function():
    assert get_estimator("checkerpose.estimate.perspective:perspective") is ESTIMATORS["perspective"]
    assert MIN_POINTS == {name: spec.min_points for name, spec in ESTIMATOR_SPECS.items()}


class _FakePose:
    """Pose-shaped, not a Pose: what a plugin might build to get round Pose's own checks."""

    def __init__(self, R, t):
        self.R, self.t = np.asarray(R, float), np.asarray(t, float)


def _bypassing_checks(R, t=(0.0, 0.0, 5.0)):
    """A Pose whose R and t were set after its checks ran (object.__setattr__ on the frozen dataclass)."""
    pose = Pose(np.eye(3), [0.0, 0.0, 5.0])
    object.__setattr__(pose, "R", np.asarray(R, float))
    object.__setattr__(pose, "t", np.asarray(t, float))
    return pose


_GOOD = Pose(np.eye(3), [0.0, 0.0, 5.0])
_REFLECTION = np.diag([1.0, 1.0, -1.0])


@pytest.mark.parametrize(
    "value, problem",
    [
        (None, "returned NoneType, expected a checkerpose.estimate.Estimate"),
        ((_GOOD,), "returned tuple, expected a checkerpose.estimate.Estimate"),
        (Estimate(ok=1, poses=(_GOOD,)), "returned ok=1 (int), expected True or False"),
        (Estimate(ok=False, reason=None), "returned reason=None (NoneType), expected a string"),
        (Estimate(ok=True), "returned ok=True without a pose (expected poses=(Pose(R, t), …))"),
        (Estimate(ok=True, poses=_GOOD), "returned ok=True without a pose"),
        (
            Estimate(ok=True, poses=(_FakePose(np.eye(3), [0, 0, 5]),)),
            "returned a _FakePose as a pose, expected a checkerpose.Pose",
        ),
        (
            Estimate(ok=True, poses=(_GOOD, _bypassing_checks(np.full((3, 3), np.nan)))),
            "returned ok=True with a non-finite pose (NaN or inf)",
        ),
        (
            Estimate(ok=True, poses=(_bypassing_checks(np.eye(3), [0.0, np.inf, 5.0]),)),
            "returned ok=True with a non-finite pose (NaN or inf)",
        ),
        (
            Estimate(ok=True, poses=(_bypassing_checks(np.eye(3)[:2]),)),
            "returned ok=True with a pose of R shape (2, 3) and t shape (3,), expected (3, 3) and (3,)",
        ),
        (
            Estimate(ok=True, poses=(_bypassing_checks(1.01 * np.eye(3)),)),
            "not proper and orthonormal: max|RᵀR − I| = 0.0201 (expected ≤ 1e-06)",
        ),  # 1.01² − 1
        (Estimate(ok=True, poses=(_bypassing_checks(_REFLECTION),)), "det R = -1 (expected > 0)"),
        (Estimate(ok=True, poses=(_GOOD,), rms=-0.5), "returned rms=-0.5, expected a finite non-negative number"),
        (Estimate(ok=True, poses=(_GOOD,), rms=np.nan), "returned rms=nan, expected a finite non-negative number"),
        (Estimate(ok=True, poses=(_GOOD,), rms=True), "returned rms=True, expected a finite non-negative number"),
        (Estimate(ok=True, poses=(_GOOD,), rms="0.1"), "returned rms='0.1', expected a finite non-negative number"),
    ],
)
def test_why_not_an_estimate_names_each_problem(value, problem):
    assert problem in why_not_an_estimate(value)


@pytest.mark.parametrize(
    "value",
    [
        Estimate(ok=False, reason="no solution"),
        Estimate(ok=np.bool_(False)),
        Estimate(ok=True, poses=(_GOOD,)),  # rms None: allowed
        Estimate(ok=np.bool_(True), poses=[_GOOD, Pose(_REFLECTION @ _REFLECTION, [1.0, 0, 5])], rms=np.float32(0.2)),
    ],
)
def test_a_valid_estimate_has_no_problem(value):
    assert why_not_an_estimate(value) == ""


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
def test_every_estimators_own_result_is_valid(name):
    obj, img = _points(name)
    assert why_not_an_estimate(ESTIMATORS[name](obj, img, CAMERA)) == ""
