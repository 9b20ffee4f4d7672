"""One contract for the single and the batch estimators.

Trial b of ``projective_batch`` / ``perspective_batch`` must give the verdict
of ``projective`` / ``perspective`` on ``image_points[b]``: the same ok, the
same failure reason, the same best pose — including where the projective
start fails and the single ``perspective`` falls back to icosahedral starts.
The single estimators are the reference; where a pose is compared with the
truth, the truth is the pose the images were projected from.
"""

from __future__ import annotations

import numpy as np
import pytest

from checkerpose import Camera, Pose
from checkerpose.estimate import (
    ESTIMATOR_SPECS,
    _kernels,
    perspective,
    perspective_batch,
    projective,
    projective_batch,
)
from checkerpose.eval.config import load
from checkerpose.projection import project
from checkerpose.rotations import attitude_error, matrix_from_rotation_vector

#: (batched, single) of every estimator with a batched form in the registry.
PAIRS = tuple((spec.batched, spec.function) for spec in ESTIMATOR_SPECS.values() if spec.batched)


def assert_same_verdicts(batch_fn, single_fn, obj, images, camera, **kwargs):
    """Trial by trial: ok, reason, best pose (1e-9) and RMS of the batch equal the single estimator's."""
    batch = batch_fn(obj, images, camera, **kwargs)
    singles = [single_fn(obj, image, camera, **kwargs) for image in images]
    np.testing.assert_array_equal(batch.ok, [bool(s) for s in singles])
    assert [batch.reason(b) for b in range(len(images))] == [s.reason for s in singles]
    for b, single in enumerate(singles):
        if single:
            np.testing.assert_allclose(batch.R[b], single.pose.R, atol=1e-9)
            np.testing.assert_allclose(batch.t[b], single.pose.t, rtol=1e-9, atol=1e-9)
            assert batch.rms[b] == pytest.approx(single.rms, rel=1e-9)
        else:  # a failure carries no pose
            assert np.all(np.isnan(batch.R[b])) and np.all(np.isnan(batch.t[b]))
    return batch, singles


@pytest.mark.parametrize("sigma_px, tight", [(None, False), (2.0, False), (None, True)])
def test_horn1999_monte_carlo_trials(sigma_px, tight):
    # The shipped preset at a reduced count. With a limit at the RMS that least squares leaves on average,
    # sqrt(E[χ²(2N − 6)]·σ²/N), a good part of perspective's trials are implausible: failures whose reason
    # must agree too (projective, further from the optimum, then fails nearly every trial).
    scenario = load("montecarlo", "horn1999")
    sigma = scenario.sigma_px if sigma_px is None else sigma_px
    n = len(scenario.object_points)
    max_rms_px = sigma * np.sqrt((2 * n - 6) / n) if tight else 10.0
    exact = project(scenario.object_points, scenario.pose, scenario.camera)
    images = exact + np.random.default_rng(91).normal(scale=sigma, size=(40,) + exact.shape)
    for batch_fn, single_fn in PAIRS:
        batch, _singles = assert_same_verdicts(
            batch_fn, single_fn, scenario.object_points, images, scenario.camera, max_rms_px=max_rms_px
        )
        if tight and batch_fn is perspective_batch:
            assert 0 < batch.ok.sum() < len(images)


# A 300 × 400 mm grid whose target origin (0, 0) lies 1000 mm off the grid, tilted 60°, so that the origin's
# depth t_z is set independently of the points' (all ≥ 390 mm): t_z ≤ 0 puts the origin on or behind the
# camera's plane, where the t33 = 1 homography of the projective method is degenerate and its pose lands
# points behind the camera — the single perspective then starts from the icosahedral group instead.
CAMERA = Camera.from_physical(8.0, 8.4, 1280, 1024)
OFFSET_GRID = np.array([[x, y] for x in np.linspace(-150, 150, 4) for y in np.linspace(800, 1200, 4)])
TILT = matrix_from_rotation_vector([np.radians(60), 0, 0])


def offset_pose(tz_mm: float) -> Pose:
    return Pose(TILT, [0.0, -TILT[1] @ [0.0, 1000.0, 0.0], tz_mm])


def test_trials_whose_projective_start_fails_are_resolved_as_the_single_estimator_does():
    rng = np.random.default_rng(92)
    origin_depths = (-300.0, -100.0, -50.0, -20.0, 300.0, 50.0)
    truths = [offset_pose(tz) for tz in origin_depths]
    images = np.array([project(OFFSET_GRID, pose, CAMERA) + rng.normal(scale=0.3, size=(16, 2)) for pose in truths])
    assert np.all([pose.apply(OFFSET_GRID)[:, 2].min() > 300 for pose in truths])  # every point well in front
    start_failed = [not projective(OFFSET_GRID, image, CAMERA, max_rms_px=np.inf) for image in images]
    assert start_failed[:4] == [True] * 4 and start_failed[4:] == [False, False]  # the construction works
    for batch_fn, single_fn in PAIRS:
        batch, _singles = assert_same_verdicts(batch_fn, single_fn, OFFSET_GRID, images, CAMERA)
    # projective: refused with the single estimator's words; perspective: every trial solved, and right
    assert [s.reason for s in map(lambda im: projective(OFFSET_GRID, im, CAMERA), images[:4])] == [
        "no candidate pose (behind the camera)"
    ] * 4
    assert batch.ok.all()
    np.testing.assert_array_equal(batch.restarted, start_failed)
    for b, truth in enumerate(truths):
        assert np.degrees(attitude_error(batch.R[b], truth.R)) < 0.5
        assert np.linalg.norm(batch.t[b] - truth.t) < 0.02 * np.linalg.norm(truth.t) + 5.0


def test_garbage_trials_fail_with_the_single_estimators_reason():
    # 16 points leave 2N − 6 = 26 residual degrees of freedom, so no pose explains these images
    # (a clump within a pixel is not garbage: a far-away target explains it)
    rng = np.random.default_rng(93)
    obj = OFFSET_GRID - OFFSET_GRID.mean(axis=0)
    n = len(obj)
    uniform = rng.uniform([0, 0], [CAMERA.width, CAMERA.height], size=(6, n, 2))
    line = np.column_stack([np.linspace(100, 900, n), np.full(n, 300.0)]) + rng.normal(scale=0.5, size=(n, 2))
    exact = project(obj, Pose(TILT, [0.0, 0.0, 1000.0]), CAMERA)
    shuffled = exact[rng.permutation(n)]  # the right points in the wrong order
    images = np.concatenate([uniform, line[None], shuffled[None]])
    # and garbage whose projective start fails too: the offset grid seen from behind its origin, under
    # 20 px of noise (RMS ≥ 20·sqrt(26/32) px expected of any least-squares fit, far above the 10 px limit)
    offset_garbage = project(OFFSET_GRID, offset_pose(-300.0), CAMERA) + rng.normal(scale=20.0, size=(6, n, 2))
    assert sum(not projective(OFFSET_GRID, image, CAMERA, max_rms_px=np.inf) for image in offset_garbage) >= 3
    for target, garbage in ((obj, images), (OFFSET_GRID, offset_garbage)):
        for batch_fn, single_fn in PAIRS:
            batch, _singles = assert_same_verdicts(batch_fn, single_fn, target, garbage, CAMERA)
            assert not batch.ok.any()
            assert all(batch.reason(b) for b in range(len(garbage)))

    # image points on one line: the single estimators refuse the input; the batch records their message
    for batch_fn, single_fn in PAIRS:
        collinear = np.column_stack([np.linspace(100, 900, n), np.full(n, 300.0)])
        with pytest.raises(ValueError) as refusal:
            single_fn(obj, collinear, CAMERA)
        batch = batch_fn(obj, np.stack([exact, collinear, exact]), CAMERA)
        np.testing.assert_array_equal(batch.ok, [True, False, True])
        assert batch.reason(1) == str(refusal.value) and "one line" in batch.reason(1)


def _flip_normal(R):
    """R with its third column negated: det −1, yet planar points (z = 0) reproject exactly as before."""
    R[..., :, 2] *= -1.0


def test_a_kernel_result_that_is_not_a_rotation_fails_in_both(monkeypatch):
    # Guard the rotation check: make the projective kernel return an improper matrix whose reprojection is
    # perfect. The single estimators refuse it ("not a rotation"); so must the batch, and perspective
    # must fall back to icosahedral starts in both.
    single_kernel, batch_kernel = _kernels.projective_kernel, _kernels.projective_batch_kernel

    def improper_single(obj, xn, R_out, t_out):
        status = single_kernel(obj, xn, R_out, t_out)
        _flip_normal(R_out)
        return status

    def improper_batch(*args):
        batch_kernel(*args)
        _flip_normal(next(a for a in args if isinstance(a, np.ndarray) and a.ndim == 3 and a.shape[1:] == (3, 3)))

    monkeypatch.setattr(_kernels, "projective_kernel", improper_single)
    monkeypatch.setattr(_kernels, "projective_batch_kernel", improper_batch)
    scenario = load("montecarlo", "horn1999")
    exact = project(scenario.object_points, scenario.pose, scenario.camera)
    images = exact + np.random.default_rng(94).normal(scale=scenario.sigma_px, size=(3,) + exact.shape)
    proj, _ = assert_same_verdicts(projective_batch, projective, scenario.object_points, images, scenario.camera)
    assert [proj.reason(b) for b in range(3)] == ["no candidate pose (not a rotation)"] * 3
    persp, _ = assert_same_verdicts(perspective_batch, perspective, scenario.object_points, images, scenario.camera)
    assert persp.ok.all() and persp.restarted.all()
    assert np.all(np.degrees(attitude_error(persp.R, scenario.pose.R)) < 0.5)


def test_the_shared_candidate_check_against_opencv_and_hand_made_failures():
    """check_candidates (the compiled check both forms use): RMS equal to cv2.projectPoints' reprojection error,
    and each failure named — a NaN, a reflection (det −1), a scaled matrix, a pose with the target behind."""
    import cv2

    from checkerpose.estimate._estimate import check_candidates

    rng = np.random.default_rng(23)
    camera = Camera(800.0, 810.0, 320.0, 240.0, 640, 480)
    obj = np.column_stack([rng.uniform(-50, 50, (12, 2)), np.zeros(12)])
    poses = [matrix_from_rotation_vector(rng.normal(scale=0.4, size=3)) for _ in range(5)]
    t = np.array([[rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(400, 900)] for _ in range(5)])
    image = rng.uniform(0, 640, (12, 2))
    R = np.array(poses)
    rms, problems = check_candidates(R, t, obj[:, :2], image, camera)
    for k in range(5):
        projected, _ = cv2.projectPoints(obj, cv2.Rodrigues(R[k])[0], t[k], camera.K, None)
        expected = np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - image) ** 2, axis=1)))
        assert rms[k] == pytest.approx(expected, rel=1e-12) and problems[k] == ""
    bad_R = np.array([R[0], R[0] * np.array([1, 1, -1]), 1.01 * R[0], R[0]])
    bad_R[0, 1, 1] = np.nan
    bad_t = np.array([t[0], t[0], t[0], -t[0]])
    rms, problems = check_candidates(bad_R, bad_t, obj, image, camera)
    assert list(problems) == ["non-finite", "not a rotation", "not a rotation", "behind the camera"]
    assert np.all(np.isinf(rms))
