"""Bad input gives a ValueError that says what was expected and what was found; an estimator never
returns NaN and never reports success with an absurd reprojection error."""

from __future__ import annotations

import numpy as np
import pytest

from checkerpose import Camera, Pose
from checkerpose.estimate import ESTIMATORS, MIN_POINTS, get_estimator, perspective_batch, projective_batch
from checkerpose.projection import project
from checkerpose.rotations import matrix_from_rotation_vector

CAMERA = Camera(800.0, 800.0, 320.0, 240.0, 640, 480)
POSE = Pose(matrix_from_rotation_vector([0.4, -0.2, 0.1]), [0.1, -0.1, 6.0])
SQUARE = np.array([[-1.0, -1.0, 0], [1.0, -1.0, 0], [1.0, 1.0, 0], [-1.0, 1.0, 0], [0.2, 0.5, 0], [-0.4, 0.3, 0]])


def _points(name):
    n = 3 if name == "church" else (4 if name == "church4" else 6)
    obj = SQUARE[:n]
    return obj, project(obj, POSE, CAMERA)


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
def test_every_estimator_recovers_a_clean_pose(name):
    obj, img = _points(name)
    estimate = ESTIMATORS[name](obj, img, CAMERA)
    if name == "cv_epnp":
        # OpenCV 5.1's EPnP returns a pose with RMS ≈ 94 px on these six planar points: the guard
        # must turn that into a failure with its reason instead of a success
        assert not estimate and "plausibility limit" in estimate.reason
        return
    assert estimate and estimate.rms < 1e-4
    best = min(estimate.poses, key=lambda p: np.max(np.abs(p.R - POSE.R)))
    np.testing.assert_allclose(best.R, POSE.R, atol=1e-5)


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda o, i: (o, i[:-1]), "expected image points of shape"),
        (lambda o, i: (o[:, :1], i), "expected object points of shape"),
        (lambda o, i: (o, np.where(np.arange(i.size).reshape(i.shape) == 1, np.nan, i)), "NaN or inf"),
        (lambda o, i: (np.where(np.arange(o.size).reshape(o.shape) == 0, np.inf, o), i), "NaN or inf"),
        (lambda o, i: (np.vstack([o[:1], o[:1], o[2:]]), i), "coincident"),
        (lambda o, i: (np.column_stack([np.linspace(-1, 1, len(o)), np.linspace(-1, 1, len(o)), np.zeros(len(o))]), i),
         "collinear"),
        (lambda o, i: (o[:2], i[:2]), "expected at least"),
    ],
)
def test_bad_input_is_a_value_error_naming_expected_and_found(name, mutate, message):
    obj, img = mutate(*_points(name))
    with pytest.raises(ValueError, match=message):
        ESTIMATORS[name](obj, img, CAMERA)


@pytest.mark.parametrize("name", ["projective", "projective_svd", "perspective", "church", "church4", "cv_ippe"])
def test_planar_methods_refuse_non_planar_points(name):
    obj, img = _points(name)
    obj = obj.copy()
    obj[0, 2] = 0.3
    with pytest.raises(ValueError, match="expected planar target points"):
        ESTIMATORS[name](obj, img, CAMERA)


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
def test_a_camera_that_is_not_a_camera_is_refused(name):
    obj, img = _points(name)
    with pytest.raises(ValueError, match="expected a checkerpose.Camera"):
        ESTIMATORS[name](obj, img, CAMERA.K)


def test_church_counts_are_exact():
    with pytest.raises(ValueError, match="exactly 3"):
        ESTIMATORS["church"](SQUARE[:4], project(SQUARE[:4], POSE, CAMERA), CAMERA)
    with pytest.raises(ValueError, match="exactly 4"):
        ESTIMATORS["church4"](SQUARE[:5], project(SQUARE[:5], POSE, CAMERA), CAMERA)


def test_non_positive_focal_length_is_refused():
    with pytest.raises(ValueError, match="fx to be a positive finite number, found 0.0"):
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
    if len(_points(name)[0]) > 4 or name == "church4":  # over-determined: garbage cannot fit
        assert failures > 0


def test_ippe_exactly_fronto_parallel_is_never_nan():
    obj = SQUARE
    img = project(obj, Pose(np.eye(3), [0.0, 0.0, 5.0]), CAMERA)
    estimate = ESTIMATORS["cv_ippe"](obj, img, CAMERA)
    if estimate:
        assert all(np.all(np.isfinite(p.R)) for p in estimate.poses)
    else:
        assert estimate.reason
    # checkerpose's own methods handle it exactly
    for name in ("projective", "projective_svd", "perspective"):
        result = ESTIMATORS[name](obj, img, CAMERA)
        np.testing.assert_allclose(result.pose.R, np.eye(3), atol=1e-9)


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
    assert MIN_POINTS.keys() == ESTIMATORS.keys()
