"""church / church4's one-call compiled path agrees with the general path, which is the reference here.

A success from the compiled path must be the general path's Estimate: the same poses (R to 1e-12, t to
1e-12 relative, or ~ε over the eigenvalue gap of Horn's N for a thin triangle: both rotations are that
far from the exact one) in the same order, the same RMS values (to 1e-9 px: an exact fit's ~1e-13 px is
all rounding); every failure and every refusal must come from the general path, in its words. Each case
also checks that the compiled path itself ran (``_fast_estimate`` returned an Estimate) or stood aside
(returned None), so a fallback cannot hide a wrong fast answer nor a fast path that never runs.
"""

from __future__ import annotations

import numpy as np
import pytest
from _helpers import random_configuration
from test_noise_free import random_triangles

from checkerpose import Camera, Pose
from checkerpose.estimate import church, church4
from checkerpose.estimate._church_kernels import planar_orientation
from checkerpose.estimate._inputs import MIN_CONDITIONING
from checkerpose.estimate.absolute_orientation import absolute_orientation
from checkerpose.estimate.church import _church_estimate, _fast_estimate
from checkerpose.eval.config import load
from checkerpose.eval.sampling import item_pose, noisy_images
from checkerpose.projection import project
from checkerpose.subsets import subset_indices

CAMERA = Camera(800.0, 800.0, 320.0, 240.0, 640, 480)
TRIANGLE = np.array([[-50.0, -40.0], [60.0, -30.0], [-10.0, 55.0]])


def _general(estimator, obj, img, camera, max_rms_px=10.0):
    return _church_estimate(
        estimator, obj, img, camera, "horn", max_rms_px, " (use church4 for 4)" if estimator is church else ""
    )


def _pose_tolerance(obj):
    """How far two backward-stable solutions of Horn's eigenproblem may differ: 1e-12, or more for a thin
    triangle — ~ε over the relative gap of the top two eigenvalues of Horn's N, which for congruent point
    sets is 2σ₂²/(σ₁² + σ₂²) of the target triangle (first three points, centred): at the conditioning
    limit σ₂/σ₁ = 1e-3 about 1e-10 (both paths are that far from the exact eigenvector)."""
    xy = np.asarray(obj, dtype=np.float64)[:3, :2]
    singular = np.linalg.svd(xy - xy.mean(axis=0), compute_uv=False)
    gap = 2 * singular[1] ** 2 / (singular[0] ** 2 + singular[1] ** 2)
    return max(1e-12, 100 * np.finfo(np.float64).eps / gap)


def _assert_same(ours, reference, tolerance=1e-12):
    assert (ours.ok, ours.reason, ours.method, ours.iterations) == (
        reference.ok,
        reference.reason,
        reference.method,
        reference.iterations,
    )
    assert len(ours.poses) == len(reference.poses)
    for a, b in zip(ours.poses, reference.poses):
        np.testing.assert_allclose(a.R, b.R, rtol=0, atol=tolerance)
        np.testing.assert_allclose(a.t, b.t, rtol=0, atol=tolerance * np.linalg.norm(b.t))
        assert not a.R.flags.writeable and not a.t.flags.writeable
    np.testing.assert_allclose(ours.rms_all, reference.rms_all, rtol=0, atol=1e-9)
    assert (ours.rms is None) == (reference.rms is None)
    assert ours.covariance is None and reference.covariance is None


def _check_success(estimator, obj, img, camera, max_rms_px=10.0):
    """The compiled path succeeds and church() returns the general path's Estimate."""
    fast = _fast_estimate(estimator, obj, img, camera, max_rms_px)
    reference = _general(estimator, obj, img, camera, max_rms_px)
    assert fast is not None, reference.reason
    tolerance = _pose_tolerance(obj)
    _assert_same(fast, reference, tolerance)
    _assert_same(estimator(obj, img, camera, max_rms_px=max_rms_px), reference, tolerance)
    return fast


def _check_fallback(estimator, obj, img, camera, max_rms_px=10.0):
    """The compiled path stands aside; church() returns (or raises) exactly what the general path does."""
    assert _fast_estimate(estimator, obj, img, camera, max_rms_px) is None
    try:
        reference = _general(estimator, obj, img, camera, max_rms_px)
    except ValueError as error:
        with pytest.raises(ValueError) as raised:
            estimator(obj, img, camera, max_rms_px=max_rms_px)
        assert str(raised.value) == str(error)
        return None
    _assert_same(estimator(obj, img, camera, max_rms_px=max_rms_px), reference)
    return reference


@pytest.mark.parametrize(
    "half_size, depth, most_solutions",
    [(1.0, (3.0, 10.0), 4), (75.0, (1600.0, 6400.0), 2)],  # test_noise_free's protocols: near and far targets
)
def test_random_triangles_every_solution_in_order(half_size, depth, most_solutions):
    rng = np.random.default_rng(2030)
    obj, _, image_points, K = random_triangles(rng, 1000, half_size, depth)
    counts = []
    for b in range(len(obj)):
        camera = Camera(K[b, 0, 0], K[b, 1, 1], K[b, 0, 2], K[b, 1, 2], 640, 480)
        if not _general(church, obj[b], image_points[b], camera):  # a triangle too thin for the target check
            _check_fallback(church, obj[b], image_points[b], camera)
            continue
        counts.append(len(_check_success(church, obj[b], image_points[b], camera).poses))
    assert len(counts) >= 900 and max(counts) == most_solutions  # the fast path ran, with every solution count


@pytest.mark.parametrize("sigma_px", [0.0, 0.5])
def test_random_four_point_views_sorted_by_rms(sigma_px):
    rng = np.random.default_rng(2031)
    for _ in range(300):
        config = random_configuration(rng, n_points=4)
        img = config.image_points + rng.normal(scale=sigma_px, size=config.image_points.shape)
        if _general(church4, config.object_points, img, config.camera):
            _check_success(church4, config.object_points, img, config.camera)
        else:
            _check_fallback(church4, config.object_points, img, config.camera)


def _small_views():
    """The 'small' dataset's poses: its board's three-corner subset, seen with 0.2 px noise."""
    config = load("dataset", "small")
    corners = config.target.corners()[:, :2]
    three = corners[subset_indices(corners, "three")]
    rng = np.random.default_rng(5)
    for index in range(config.count):
        exact = project(three, item_pose(config, index), config.camera)
        for _ in range(20):
            yield three, exact + rng.normal(scale=0.2, size=exact.shape), config.camera


def _horn1999_views():
    scenario = load("montecarlo", "horn1999")
    three = scenario.object_points[subset_indices(scenario.object_points, "three")]
    _, noisy = noisy_images(scenario, 200, seed=11)
    for img in noisy[:, subset_indices(scenario.object_points, "three")]:
        yield three, img, scenario.camera


@pytest.mark.parametrize("views", [_small_views, _horn1999_views], ids=["small", "horn1999"])
def test_preset_three_corner_subsets_with_noise(views):
    count = 0
    for obj, img, camera in views():
        _check_success(church, obj, img, camera)
        _check_success(church, np.column_stack([obj, np.zeros(3)]), img, camera)  # (N, 3) with z = 0
        count += 1
    assert count >= 100


def test_inputs_as_lists_non_contiguous_read_only_and_float32_arrays():
    img = project(TRIANGLE, Pose.from_rvec([0.3, -0.2, 0.1], [5.0, -3.0, 600.0]), CAMERA)
    _check_success(church, TRIANGLE.tolist(), img.tolist(), CAMERA)
    _check_success(church, np.asfortranarray(TRIANGLE), np.asfortranarray(img), CAMERA)
    read_only = img.copy()
    read_only.setflags(write=False)
    _check_success(church, TRIANGLE, read_only, CAMERA)
    _check_success(church, TRIANGLE.astype(np.float32), img.astype(np.float32), CAMERA)


def test_a_candidate_behind_is_dropped_and_all_behind_fails():
    """church4's fourth point far out on the target plane: behind the camera for one or both solutions."""
    truth = Pose.from_rvec([1.2, 0.0, 0.0], [0.0, 0.0, 300.0])
    obj = np.vstack([TRIANGLE, [0.0, 1000.0]])  # in front for the truth, behind for the other solution
    kept = _check_success(church4, obj, project(obj, truth, CAMERA), CAMERA)
    assert len(kept.poses) == 1 and len(church_candidates_of(TRIANGLE, project(TRIANGLE, truth, CAMERA))) == 2

    truth = Pose.from_rvec([0.8, 0.8, 0.0], [0.0, 0.0, 300.0])
    obj = np.vstack([TRIANGLE, [4200.0, 3200.0]])  # behind for both
    img = np.vstack([project(TRIANGLE, truth, CAMERA), [320.0, 240.0]])
    reference = _check_fallback(church4, obj, img, CAMERA)
    assert reference.reason.endswith("(behind the camera)")


def church_candidates_of(obj, img):
    from checkerpose.estimate.church import church_candidates

    return church_candidates(obj, img, CAMERA, "horn")


def test_an_implausible_rms_fails_with_the_general_words():
    truth = Pose.from_rvec([0.3, -0.2, 0.1], [5.0, -3.0, 600.0])
    obj = np.vstack([TRIANGLE, [40.0, 40.0]])
    img = project(obj, truth, CAMERA)
    img[3] += 80.0  # the fourth point 113 px off
    assert _check_fallback(church4, obj, img, CAMERA).reason.startswith("reprojection RMS")
    img3 = project(TRIANGLE, truth, CAMERA)
    for limit in (0.0, -1.0, float("nan"), 1e-20):  # an exact fit's RMS (0 to ~1e-13 px): not clearly below these
        reference = _check_fallback(church, TRIANGLE, img3, CAMERA, max_rms_px=limit)
        assert reference or reference.reason.startswith("reprojection RMS")
    _check_success(church, TRIANGLE, img3, CAMERA, max_rms_px=1e-6)
    _check_success(church, TRIANGLE, img3, CAMERA, max_rms_px=np.inf)


def _near_line(conditioning):
    """A 100 mm wide triangle whose conditioning σ₂/σ₁ is ``conditioning`` (the apex at h = √3 c · 100)."""
    return np.array([[-100.0, 0.0], [100.0, 0.0], [0.0, np.sqrt(3.0) * conditioning * 100.0]])


@pytest.mark.parametrize("factor", [1.0 - 1e-6, 1.0 + 1e-6])
def test_the_target_verdict_at_the_threshold_is_the_general_paths(factor):
    """The target's degeneracy verdict is the remembered one of _inputs: a thin triangle just above the
    limit is solved by the compiled path (poses to ~ε over Horn's eigenvalue gap), just below it fails."""
    obj = _near_line(MIN_CONDITIONING * factor)
    img = project(obj, Pose.from_rvec([0.2, 0.1, 0.0], [0.0, 0.0, 600.0]), CAMERA)
    if factor > 1.0:
        _check_success(church, obj, img, CAMERA)
    else:
        assert _check_fallback(church, obj, img, CAMERA).reason.startswith("near-degenerate target")


BAD_INPUTS = {
    "object NaN": (np.array([[0.0, 0.0], [1.0, np.nan], [0.0, 1.0]]), None),
    "image inf": (None, np.array([[1.0, 2.0], [np.inf, 3.0], [4.0, 1.0]])),
    "object shape": (np.zeros((3, 1)), None),
    "object 1-d": (np.zeros(6), None),
    "image shape": (None, np.zeros((3, 3))),
    "four points": (np.vstack([TRIANGLE, [1.0, 2.0]]), np.zeros((4, 2))),
    "two points": (TRIANGLE[:2], np.zeros((2, 2))),
    "not planar": (np.column_stack([TRIANGLE, [0.0, 0.0, 1e-3]]), None),
    "object coincident": (np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0]]), None),
    "object collinear": (np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]), None),
    "object near-degenerate": (_near_line(1e-5), None),
    "image one position": (None, np.full((3, 2), 7.0)),
    "image coincident": (None, np.array([[1.0, 2.0], [5.0, 3.0], [5.0, 3.0]])),
    "image collinear": (None, np.array([[1.0, 2.0], [2.0, 3.0], [3.0, 4.0]])),
    "ragged list": ([[0.0, 0.0], [1.0], [0.0, 1.0]], None),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_is_refused_in_the_general_paths_words(case):
    obj, img = BAD_INPUTS[case]
    good_img = project(TRIANGLE, Pose.from_rvec([0.3, -0.2, 0.1], [5.0, -3.0, 600.0]), CAMERA)
    _check_fallback(church, TRIANGLE if obj is None else obj, good_img if img is None else img, CAMERA)


class _Shifted(Camera):
    """A Camera subclass (it might normalise differently): left to the general path."""


def test_not_a_camera_a_subclass_and_the_matrix_rotation_take_the_general_path():
    img = project(TRIANGLE, Pose.from_rvec([0.3, -0.2, 0.1], [5.0, -3.0, 600.0]), CAMERA)
    _check_fallback(church, TRIANGLE, img, {"fx": 800.0})
    _check_fallback(church, TRIANGLE, img, _Shifted(800.0, 800.0, 320.0, 240.0, 640, 480))
    matrix = church(TRIANGLE, img, CAMERA, rotation="matrix")
    _assert_same(matrix, _church_estimate(church, TRIANGLE, img, CAMERA, "matrix", 10.0))
    with pytest.raises(ValueError, match="expected rotation 'horn' or 'matrix'"):
        church(TRIANGLE, img, CAMERA, rotation="svd")


def _horn_matrix(obj, cam):
    """Horn's (1987) symmetric 4 × 4 N of two point sets (section 4.B), from numpy's cross-covariance."""
    S = (obj - obj.mean(axis=0)).T @ (cam - cam.mean(axis=0))
    (xx, xy, xz), (yx, yy, yz), (zx, zy, zz) = S
    return np.array(
        [
            [xx + yy + zz, yz - zy, zx - xz, xy - yx],
            [yz - zy, xx - yy - zz, xy + yx, zx + xz],
            [zx - xz, xy + yx, -xx + yy - zz, yz + zy],
            [xy - yx, zx + xz, yz + zy, -xx - yy + zz],
        ]
    )


def test_planar_orientation_is_absolute_orientation_on_congruent_and_noisy_sets():
    """The compiled closed form against the quaternion method (LAPACK's eigenvector of Horn's N,
    numpy.linalg.eigh): to 1e-12, or ~ε over the relative gap of N's top two eigenvalues where that is
    small (both are that far from the exact minimiser); refused only where the gap is below ~1e-7."""
    rng = np.random.default_rng(9)
    worst = 0.0
    for _ in range(3000):
        obj = np.column_stack([rng.uniform(-100, 100, (3, 2)), np.zeros(3)])
        R_true = Pose.from_rvec(rng.normal(size=3), [0.0, 0.0, 0.0]).R
        cam = obj @ R_true.T + rng.uniform(-50, 50, 3) + [0.0, 0.0, 600.0]
        cam += rng.normal(scale=rng.choice([0.0, 1e-3, 1.0]), size=cam.shape)
        eigenvalues = np.linalg.eigvalsh(_horn_matrix(obj, cam))
        gap = (eigenvalues[3] - eigenvalues[2]) / np.max(np.abs(eigenvalues))
        R, t = np.empty((3, 3)), np.empty(3)
        if not planar_orientation(np.ascontiguousarray(obj[:, :2]), np.ascontiguousarray(cam), R, t):
            assert gap < 1e-7, gap
            continue
        assert np.max(np.abs(R.T @ R - np.eye(3))) < 1e-15 and np.linalg.det(R) > 0
        R_ref, t_ref = absolute_orientation(obj, cam)
        error = max(np.max(np.abs(R - R_ref)), np.max(np.abs(t - t_ref)) / np.linalg.norm(t_ref))
        worst = max(worst, error / max(1e-12, 100 * np.finfo(np.float64).eps / gap))
    assert worst <= 1.0, worst


@pytest.mark.parametrize(
    ("module_name", "name"), [("_p3p_kernels", "p3p_leg_lengths_kernel"), ("_kernels", "check_candidates_kernel")]
)
def test_a_kernel_replaced_by_name_is_called_by_the_general_path(monkeypatch, module_name, name):
    """Compiled code binds the kernels it calls; a replaced one (a test's fault injection) is honoured."""
    import importlib

    module = importlib.import_module(f"checkerpose.estimate.{module_name}")
    img = project(TRIANGLE, Pose.from_rvec([0.3, -0.2, 0.1], [5.0, -3.0, 600.0]), CAMERA)
    calls = []
    real = getattr(module, name)
    monkeypatch.setattr(module, name, lambda *args: calls.append(name) or real(*args))
    assert _fast_estimate(church, TRIANGLE, img, CAMERA, 10.0) is None
    assert church(TRIANGLE, img, CAMERA) and calls


def test_numpy_scalar_options_and_odd_limits():
    img = project(TRIANGLE, Pose.from_rvec([0.3, -0.2, 0.1], [5.0, -3.0, 600.0]), CAMERA)
    for limit in (np.float64(10.0), np.float32(10.0), np.int64(10), 10, True):
        _check_success(church, TRIANGLE, img, CAMERA, max_rms_px=limit)
    with pytest.raises(TypeError):
        _general(church, TRIANGLE, img, CAMERA, max_rms_px="10")
    with pytest.raises(TypeError):
        church(TRIANGLE, img, CAMERA, max_rms_px="10")


def test_the_entry_points_cache_key_holds_the_source_of_the_kernels_it_links():
    """numba keys a cached function by its own file and closure, not its callees: the fingerprint of
    _kernels, _input_kernels and _p3p_kernels, a closure variable, makes an edit of any a cache miss."""
    from checkerpose.estimate import _church_kernels, _input_kernels, _kernels, _p3p_kernels

    closure = [cell.cell_contents for cell in _church_kernels.church_kernel.py_func.__closure__]
    fingerprint = _church_kernels._source_fingerprint
    assert fingerprint(_kernels, _input_kernels, _p3p_kernels) in closure
    assert fingerprint(_kernels, _input_kernels) != fingerprint(_kernels, _input_kernels, _p3p_kernels)
