"""The single-call fast paths give today's general path's results, and the compiled image-point verdicts
are those of the Python checks (estimate/_inputs.py), the reference for both."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from checkerpose import Camera, Pose
from checkerpose.estimate import (
    _input_kernels,
    _inputs,
    _kernels,
    _single,
    perspective,
    projective,
    why_not_an_estimate,
)
from checkerpose.projection import project

# --- image_points_code against _inputs._image_points + _inputs._check_spread -----------------------

_VERDICT_OF_MESSAGE = {
    "expected finite image points": _input_kernels.NON_FINITE,
    "at one position": _input_kernels.ALL_AT_ONE_POSITION,
    "coincident": _input_kernels.COINCIDENT,
    "collinear": _input_kernels.COLLINEAR,
}


def _python_verdict(img: np.ndarray) -> int:
    """The code of the Python checks' verdict on (N, 2) image points."""
    try:
        checked = _inputs._image_points(img, len(img))
        _inputs._check_spread(checked, "image points")
    except ValueError as error:
        (code,) = [code for words, code in _VERDICT_OF_MESSAGE.items() if words in str(error)]
        return code
    return _input_kernels.POINTS_OK


def _assert_same_verdict(img: np.ndarray) -> int:
    img = np.ascontiguousarray(img, dtype=np.float64)
    expected = _python_verdict(img)
    found = _input_kernels.image_points_code(img)
    if found == _input_kernels.NOT_DECIDED:  # allowed only where the Python check must decide
        ratio = np.linalg.svd(img - img.mean(axis=0), compute_uv=False)
        near_tolerance = 0.25e-9 * ratio[0] <= ratio[1] <= 4e-9 * ratio[0]
        assert len(img) > _input_kernels.MAX_CHECKED_POINTS or near_tolerance, (img, expected)
    else:
        assert found == expected, (img, found, expected)
    return found


@pytest.mark.parametrize("n", [3, 4, 5, 16, 17, 48, 256])
def test_random_image_points_get_the_python_verdict(n):
    rng = np.random.default_rng(n)
    for _ in range(200):
        scale = 10.0 ** rng.uniform(-6, 6)
        img = rng.uniform(-1, 1, (n, 2)) * scale + rng.uniform(-1e4, 1e4, 2)
        assert _assert_same_verdict(img) == _input_kernels.POINTS_OK


@pytest.mark.parametrize("n", [3, 4, 48])
@pytest.mark.parametrize("angle", [0.0, 0.3, 1.0, np.pi / 4, np.pi / 2, 2.1, 1e-7])
def test_points_on_a_line_at_any_angle_are_collinear(n, angle):
    rng = np.random.default_rng(7)
    s = rng.uniform(-300, 300, n)
    img = np.column_stack([640.0 + s * np.cos(angle), 480.0 + s * np.sin(angle)])
    assert _assert_same_verdict(img) == _input_kernels.COLLINEAR


@pytest.mark.parametrize("n", [3, 4, 48])
def test_points_near_a_line_either_side_of_the_tolerance(n):
    rng = np.random.default_rng(n)
    found = set()
    for offset in [1e-12, 1e-11, 1e-10, 3e-10, 1e-9, 3e-9, 1e-8, 1e-6]:
        for _ in range(5):
            s = np.sort(rng.uniform(-1, 1, n))
            w = rng.choice([-1.0, 1.0], n) * offset
            angle = rng.uniform(0, np.pi)
            direction, normal = np.array([np.cos(angle), np.sin(angle)]), np.array([-np.sin(angle), np.cos(angle)])
            img = 500.0 + 300.0 * (s[:, None] * direction + w[:, None] * normal)
            found.add(_assert_same_verdict(img))
    assert {_input_kernels.COLLINEAR, _input_kernels.POINTS_OK} <= found


def test_a_pair_exactly_at_the_coincidence_tolerance_gets_the_python_verdict_on_both_sides():
    """Points whose centred coordinates are exact: the pair at distance 1e-9·extent, and one ULP either way."""
    base = np.array([[-4.0, -4.0], [4.0, -4.0], [4.0, 4.0], [-4.0, 4.0]])
    extent = np.sqrt(32.0)
    verdicts = set()
    for gap in [1e-9 * extent * f for f in (0.5, 1.0, 2.0)]:
        for step in (-2, -1, 0, 1, 2):
            g = gap
            for _ in range(abs(step)):
                g = np.nextafter(g, np.inf if step > 0 else -np.inf)
            img = np.vstack([base, [[0.5, 0.25], [0.5 + g, 0.25], [-0.5, -0.25], [-0.5 - g, -0.25]]])
            verdicts.add(_assert_same_verdict(img))
            img = np.vstack([base, [[0.5, 0.25], [0.5, 0.25 + g]]])
            verdicts.add(_assert_same_verdict(img))
    assert verdicts == {_input_kernels.COINCIDENT, _input_kernels.POINTS_OK}


@pytest.mark.parametrize("n", [3, 4, 16, 17, 48])
def test_coincident_and_near_coincident_pairs(n):
    rng = np.random.default_rng(100 + n)
    for relative in [0.0, 1e-15, 1e-12, 5e-10, 9.99e-10, 1e-9, 1.001e-9, 2e-9, 1e-8]:
        for _ in range(10):
            img = rng.uniform(0, 1000, (n, 2))
            i, j = rng.choice(n, 2, replace=False)
            extent = np.max(np.linalg.norm(img - img.mean(axis=0), axis=1))
            direction = rng.normal(size=2)
            img[j] = img[i] + relative * extent * direction / np.linalg.norm(direction)
            _assert_same_verdict(img)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("n", [3, 48, 300])
def test_non_finite_values(value, n):
    img = np.random.default_rng(1).uniform(0, 100, (n, 2))
    img[n // 2, 1] = value
    assert _assert_same_verdict(img) == _input_kernels.NON_FINITE


@pytest.mark.parametrize("n", [1, 3, 48])
def test_all_points_at_one_position(n):
    assert _assert_same_verdict(np.full((n, 2), 123.25)) == _input_kernels.ALL_AT_ONE_POSITION


def test_many_points_are_left_to_the_python_check():
    img = np.random.default_rng(2).uniform(0, 100, (_input_kernels.MAX_CHECKED_POINTS + 1, 2))
    assert _input_kernels.image_points_code(img) == _input_kernels.NOT_DECIDED


def test_overflowing_points_are_left_to_the_python_check():
    img = np.array([[1e308, 1e308], [-1e308, 1e308], [1e308, -1e308]])
    assert _input_kernels.image_points_code(img) == _input_kernels.NOT_DECIDED


def test_the_centred_points_are_the_python_checks_bit_for_bit():
    rng = np.random.default_rng(3)
    for n in [3, 4, 9, 17, 48, 129, 256]:
        img = rng.normal(size=(n, 2)) * 10 ** rng.uniform(-3, 4) + rng.uniform(-1e3, 1e3, 2)
        centred = np.empty_like(img)
        _input_kernels.centred_points(img, centred)
        np.testing.assert_array_equal(centred, img - np.add.reduce(img, axis=0) / n)


def test_the_singular_value_ratio_is_lapacks():
    rng = np.random.default_rng(4)
    for n in [2, 3, 4, 48, 256]:
        for thickness in [1.0, 1e-3, 1e-6, 1e-9, 1e-12]:
            points = rng.normal(size=(n, 2)) * [1.0, thickness] @ np.linalg.qr(rng.normal(size=(2, 2)))[0]
            centred = points - points.mean(axis=0)
            singular = np.linalg.svd(centred, compute_uv=False)
            ratio = _input_kernels.singular_value_ratio(np.ascontiguousarray(centred))
            assert abs(ratio - singular[1] / singular[0]) <= 1e-13 + 1e-10 * singular[1] / singular[0]


# --- the fast path against the general path --------------------------------------------------------

#: The presets' geometry: (camera, target points, distance range mm, tilt range deg).
#: horn1999: its square and an 8 × 6 grid over the same extent (bench_estimators' N = 48); small: its
#: 9 × 8 board's outer inner corners and an 8 × 6 block of its 8 × 7 inner corners (20 mm squares).
_HORN_CAMERA = Camera.from_physical(18.0, 8.4, 1280, 1024)
_SMALL_CAMERA = Camera.from_physical(6.0, 7.5, 640, 480)
_HORN_SQUARE = np.array([[-84.0, -84.0], [84.0, -84.0], [84.0, 84.0], [-84.0, 84.0]])
_HORN_GRID = np.array([[x, y] for y in np.linspace(-84, 84, 6) for x in np.linspace(-84, 84, 8)])
_SMALL_CORNERS = np.array([[x, y] for y in np.arange(7) * 20.0 - 60.0 for x in np.arange(8) * 20.0 - 70.0])
_SMALL_OUTER = _SMALL_CORNERS[[0, 7, 55, 48]]
_SMALL_BLOCK = _SMALL_CORNERS[:48]
GEOMETRIES = {
    "horn1999-4": (_HORN_CAMERA, _HORN_SQUARE, (1600.0, 1600.0), (60.0, 60.0)),
    "horn1999-48": (_HORN_CAMERA, _HORN_GRID, (1600.0, 1600.0), (60.0, 60.0)),
    "small-4": (_SMALL_CAMERA, _SMALL_OUTER, (600.0, 800.0), (20.0, 45.0)),
    "small-48": (_SMALL_CAMERA, _SMALL_BLOCK, (600.0, 800.0), (20.0, 45.0)),
}


def _view(rng, camera, points, distances, tilts, sigma_px):
    """A random pose of the geometry (tilt about a random in-plane axis, random roll) and its noisy image."""
    tilt = np.radians(rng.uniform(*tilts))
    axis_angle = rng.uniform(0, 2 * np.pi)
    roll = rng.uniform(-np.pi, np.pi)
    R = (
        Rotation.from_rotvec(tilt * np.array([np.cos(axis_angle), np.sin(axis_angle), 0.0]))
        * Rotation.from_rotvec([0.0, 0.0, roll])
    ).as_matrix()
    t = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), 1.0]) * rng.uniform(*distances)
    image = project(points, Pose(R, t), camera)
    return image + rng.normal(scale=sigma_px, size=image.shape) if sigma_px else image


def _general_path(monkeypatch, module_name: str, fast_name: str):
    """Make the estimator of ``module_name`` skip its fast path (``fast_name`` answering None)."""
    monkeypatch.setattr(importlib.import_module(module_name), fast_name, lambda *args, **kwargs: None)


def _outcome(estimator, *args, **kwargs):
    try:
        return estimator(*args, **kwargs)
    except ValueError as error:
        return f"ValueError: {error}"


def _assert_same(fast, general):
    """The same result: failures with the same reason (or the same ValueError), successes field by field."""
    if isinstance(general, str) or isinstance(fast, str):
        assert fast == general
        return
    assert (fast.ok, fast.reason, fast.method, fast.iterations) == (
        general.ok,
        general.reason,
        general.method,
        general.iterations,
    )
    assert fast.rms == general.rms and fast.rms_all == general.rms_all
    assert len(fast.poses) == len(general.poses)
    for a, b in zip(fast.poses, general.poses, strict=True):
        np.testing.assert_array_equal(a.R, b.R)  # the same kernels on the same arrays: bit for bit
        np.testing.assert_array_equal(a.t, b.t)
        assert not a.R.flags.writeable and not a.t.flags.writeable
    assert (fast.covariance is None) == (general.covariance is None)
    if general.covariance is not None:  # NaN where σ is NaN
        scale = np.nanmax(np.abs(general.covariance), initial=0.0)
        np.testing.assert_allclose(fast.covariance, general.covariance, rtol=0, atol=1e-9 * scale, equal_nan=True)
    assert not why_not_an_estimate(fast)


def _both(monkeypatch, estimator_name, *args, **kwargs):
    """(fast, general) outcomes of one estimator call."""
    module_name = f"checkerpose.estimate.{estimator_name}"
    estimator = getattr(importlib.import_module(module_name), estimator_name)
    fast = _outcome(estimator, *args, **kwargs)
    with monkeypatch.context() as patch:
        _general_path(patch, module_name, f"{estimator_name}_fast")
        general = _outcome(estimator, *args, **kwargs)
    return fast, general


@pytest.mark.parametrize("geometry", sorted(GEOMETRIES))
@pytest.mark.parametrize("sigma_px", [0.0, 0.2, 1.0])
@pytest.mark.parametrize("estimator_name", ["perspective", "projective"])
def test_the_fast_path_gives_the_general_paths_result_on_the_presets_geometry(
    monkeypatch, geometry, sigma_px, estimator_name
):
    camera, points, distances, tilts = GEOMETRIES[geometry]
    rng = np.random.default_rng([len(points), int(10 * sigma_px), len(estimator_name)])
    taken = 0
    for _ in range(25):
        image = _view(rng, camera, points, distances, tilts, sigma_px)
        fast, general = _both(monkeypatch, estimator_name, points, image, camera)
        _assert_same(fast, general)
        taken += bool(fast)
    assert taken >= 10  # most views succeed: the comparison is of successes, not only of failures


def test_the_fast_path_is_taken_on_a_common_success():
    camera, points, distances, tilts = GEOMETRIES["horn1999-4"]
    image = _view(np.random.default_rng(1), camera, points, distances, tilts, 0.2)
    assert _single.perspective_fast(points, image, camera, "auto", 50, None, 10.0) is not None
    assert _single.projective_fast(points, image, camera, 10.0) is not None


@pytest.mark.parametrize("geometry", ["horn1999-4", "small-48"])
@pytest.mark.parametrize(
    "options",
    [
        {"sigma_px": 0.2},
        {"sigma_px": 1},
        {"sigma_px": 0.0},
        {"sigma_px": float("nan")},
        {"sigma_px": 1e30},
        {"max_rms_px": 0.05},
        {"max_rms_px": 1},
        {"max_rms_px": float("inf")},
        {"max_rms_px": float("nan")},
        {"max_iterations": 1},
        {"max_iterations": 2},
        {"max_iterations": 3.0},
        {"max_iterations": 0},
        {"max_iterations": 2.5},
        {"max_iterations": np.int64(20)},
        {"max_iterations": True},
        {"sigma_px": np.float64(0.3), "max_rms_px": np.float64(5.0)},
        {"max_rms_px": np.int32(3)},
        {"starts": "projective"},
        {"starts": "icosahedral"},
        {"starts": "church"},
        {"starts": "nonsense"},
    ],
    ids=repr,
)
def test_the_fast_path_keeps_perspectives_options(monkeypatch, geometry, options):
    camera, points, distances, tilts = GEOMETRIES[geometry]
    rng = np.random.default_rng(5)
    for _ in range(3):
        image = _view(rng, camera, points, distances, tilts, 0.5)
        _assert_same(*_both(monkeypatch, "perspective", points, image, camera, **options))


@pytest.mark.parametrize("max_rms_px", [0.05, 1, float("inf"), float("nan"), -1.0])
def test_the_fast_path_keeps_projectives_rms_limit(monkeypatch, max_rms_px):
    camera, points, distances, tilts = GEOMETRIES["small-48"]
    image = _view(np.random.default_rng(6), camera, points, distances, tilts, 0.5)
    _assert_same(*_both(monkeypatch, "projective", points, image, camera, max_rms_px=max_rms_px))


@pytest.mark.parametrize("estimator_name", ["perspective", "projective"])
@pytest.mark.parametrize("geometry", sorted(GEOMETRIES))
def test_failures_are_the_general_paths(monkeypatch, estimator_name, geometry):
    """Behind the camera, an implausible RMS, a near-degenerate target: the same failure and reason."""
    camera, points, distances, tilts = GEOMETRIES[geometry]
    rng = np.random.default_rng(8)
    image = _view(rng, camera, points, distances, tilts, 0.0)
    behind = Pose.from_rvec([0.2, 0.1, 0.0], [0.0, 0.0, -600.0])
    cases = [
        (points, np.column_stack([-1.0, 1.0]) * (project(points, behind.inverse(), camera) - 320.0) + 320.0),
        (points, image + rng.normal(scale=60.0, size=image.shape)),  # implausible RMS (or worse)
        (points, _view(rng, camera, points, distances, (89.5, 89.9), 0.3)),  # nearly edge-on
    ]
    squashed = points * [1.0, 1e-5]  # near-degenerate target (σ2/σ1 ~ 1e-5)
    cases.append((squashed, project(squashed, Pose.from_rvec([0.3, 0.0, 0.0], [0.0, 0.0, 700.0]), camera)))
    failures = 0
    for obj, img in cases:
        fast, general = _both(monkeypatch, estimator_name, obj, img, camera)
        _assert_same(fast, general)
        failures += isinstance(general, str) or not general
    assert failures >= 2


def _mutations(obj, img):
    """Bad inputs (object, image) and the ValueError words each gives."""
    n = len(obj)
    nan_image = img.copy()
    nan_image[1, 0] = np.nan
    inf_object = obj.copy()
    inf_object[0, 0] = np.inf
    coincident_image = img.copy()
    coincident_image[2] = coincident_image[0] + 1e-13
    coincident_object = obj.copy()
    coincident_object[1] = coincident_object[0]
    line = np.column_stack([np.linspace(-1, 1, n), np.linspace(-1, 1, n) * 0.37 + 5.0])
    non_planar = np.column_stack([obj, np.zeros(n)])
    non_planar[0, 2] = 0.3
    return [
        (obj, img[:-1], "expected image points of shape"),
        (obj, img[:, :1], "expected image points of shape"),
        (obj, img[None], "expected image points of shape"),
        (obj[:, :1], img, "expected object points of shape"),
        (obj, nan_image, "NaN or inf"),
        (inf_object, img, "NaN or inf"),
        (coincident_object, img, "coincident"),
        (obj, coincident_image, "coincident"),
        (obj, np.full_like(img, 7.0), "at one position"),
        (line, img, "collinear"),
        (obj, 100.0 * line + 300.0, "collinear"),
        (non_planar, img, "expected planar target points"),
        (obj[:3], img[:3], "expected at least 4 points"),
        (obj, np.full(img.shape, "x"), "could not convert"),
    ]


@pytest.mark.parametrize("estimator_name", ["perspective", "projective"])
@pytest.mark.parametrize("geometry", sorted(GEOMETRIES))
def test_every_bad_input_raises_the_general_paths_error(monkeypatch, estimator_name, geometry):
    camera, points, distances, tilts = GEOMETRIES[geometry]
    image = _view(np.random.default_rng(9), camera, points, distances, tilts, 0.1)
    for obj, img, words in _mutations(points, image):
        if words == "expected at least 4 points" and estimator_name == "perspective":
            continue  # three points are perspective's Church case, not a refusal
        fast, general = _both(monkeypatch, estimator_name, obj, img, camera)
        assert isinstance(general, str) and words in general, (words, general)
        assert fast == general
    fast, general = _both(monkeypatch, estimator_name, points, image, camera.K)
    assert isinstance(general, str) and "expected a checkerpose.Camera" in general and fast == general


def test_inputs_of_any_layout_and_type_give_the_general_paths_result(monkeypatch):
    camera, points, distances, tilts = GEOMETRIES["small-48"]
    image = _view(np.random.default_rng(10), camera, points, distances, tilts, 0.3)
    with_z = np.column_stack([points, np.zeros(len(points))])
    for obj, img in [
        (with_z, image),
        (points.tolist(), image.tolist()),
        (np.asfortranarray(points), np.asfortranarray(image)),
        (points.astype(np.float32), image.astype(np.float32)),
        (with_z[::1, :2], image[::-1][::-1]),
        (points, np.frombuffer(image.tobytes()).reshape(image.shape)),  # read-only
        (points, np.repeat(image, 2, axis=0)[::2]),  # strided
    ]:
        for name in ("perspective", "projective"):
            _assert_same(*_both(monkeypatch, name, obj, img, camera))
    for kernel in (_kernels.projective_kernel, _kernels.perspective_kernel, _kernels.check_candidates_kernel):
        assert len(kernel.signatures) == 1  # every layout copied to the one compiled for
    assert len(_input_kernels.prepared_image_points.signatures) == len(_single._covariance.signatures) == 1


def test_a_target_is_checked_by_value_each_call():
    """A target remembered as valid, then made collinear in place, is refused by the fast path's caller."""
    camera, points, distances, tilts = GEOMETRIES["horn1999-48"]
    obj = points.copy()
    image = _view(np.random.default_rng(11), camera, obj, distances, tilts, 0.2)
    assert perspective(obj, image, camera) and projective(obj, image, camera)
    obj[:, 1] = 0.0
    obj[:, 0] = np.arange(len(obj))
    for estimator in (perspective, projective):
        with pytest.raises(ValueError, match="expected object points not all on one line"):
            estimator(obj, image, camera)


def test_the_returned_arrays_are_the_callers_alone():
    """A success's pose is read-only and its covariance a fresh array: later calls do not touch them."""
    camera, points, distances, tilts = GEOMETRIES["horn1999-4"]
    rng = np.random.default_rng(12)
    first = perspective(points, _view(rng, camera, points, distances, tilts, 0.2), camera)
    R, t, covariance = first.pose.R.copy(), first.pose.t.copy(), first.covariance.copy()
    perspective(points, _view(rng, camera, points, distances, tilts, 0.2), camera)
    np.testing.assert_array_equal(first.pose.R, R)
    np.testing.assert_array_equal(first.pose.t, t)
    np.testing.assert_array_equal(first.covariance, covariance)
    with pytest.raises(ValueError):
        first.pose.R[0, 0] = 2.0


@pytest.mark.parametrize("log_cond", [0, 3, 6, 9, 12, 13.5, 13.9, 14.1, 14.5, 16, 20])
def test_the_covariance_and_its_condition_rule_are_numpys(log_cond):
    """σ²·I⁻¹ where np.linalg.cond(I) < 1e14, no covariance where not; near 1e14 left to the general path."""
    rng = np.random.default_rng(int(10 * log_cond))
    d = np.array([2.0, 2.0, 2.0, 1.0, 1.0, 1.0])  # the kernel's JᵀJ is over (q, t), q = ω/2
    for _ in range(20):
        Q = np.linalg.qr(rng.normal(size=(6, 6)))[0]
        eigenvalues = np.geomspace(1.0, 10.0**-log_cond, 6) * 10.0 ** rng.uniform(-3, 6)
        information = (Q * eigenvalues) @ Q.T
        information = 0.5 * (information + information.T)
        covariance = np.full((6, 6), np.nan)
        decided, has_covariance = _single._covariance(information * np.outer(d, d), 0.04, covariance)
        cond = np.linalg.cond(information)
        if not decided:
            assert 0.5e14 <= cond <= 2e14 or log_cond >= 16  # near the limit, or I numerically singular
            continue
        assert has_covariance == (cond < 1e14)
        if has_covariance:
            expected = 0.04 * np.linalg.inv(information)
            scale = np.max(np.abs(expected))
            np.testing.assert_allclose(covariance, expected, rtol=0, atol=max(cond, 1.0) * 1e-14 * scale)


def test_a_camera_subclass_takes_the_general_path():
    """A subclass may normalise differently: the fast path, which normalises itself, is not for it."""

    class Shifted(Camera):
        def normalise(self, pixels):
            return super().normalise(np.asarray(pixels) + 0.5)

    camera, points, distances, tilts = GEOMETRIES["small-48"]
    shifted = Shifted(camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height)
    image = _view(np.random.default_rng(13), camera, points, distances, tilts, 0.0)
    assert _single.projective_fast(points, image, shifted, 10.0) is None
    assert _single.perspective_fast(points, image, shifted, "auto", 50, None, 10.0) is None


@pytest.mark.parametrize("name", ["projective_kernel", "perspective_kernel", "check_candidates_kernel"])
def test_the_fast_path_calls_the_kernels_by_name(monkeypatch, name):
    """A kernel replaced by name (a test injecting a fault, as test_batch_contract does) is the one called."""
    camera, points, distances, tilts = GEOMETRIES["small-4"]
    image = _view(np.random.default_rng(14), camera, points, distances, tilts, 0.1)
    calls = []
    real = getattr(_kernels, name)
    monkeypatch.setattr(_kernels, name, lambda *args: calls.append(name) or real(*args))
    assert _single.perspective_fast(points, image, camera, "auto", 50, None, 10.0) is not None and calls


def test_more_image_points_than_the_compiled_check_takes_get_the_general_paths_result(monkeypatch):
    """Above MAX_CHECKED_POINTS the image points are left to the Python check (its k-d tree): the general path."""
    camera = _SMALL_CAMERA
    points = np.array([[x, y] for y in np.linspace(-70, 70, 15) for x in np.linspace(-90, 90, 20)])
    assert len(points) > _input_kernels.MAX_CHECKED_POINTS
    image = _view(np.random.default_rng(15), camera, points, (600.0, 800.0), (20.0, 45.0), 0.2)
    assert _single.perspective_fast(points, image, camera, "auto", 50, None, 10.0) is None
    for name in ("perspective", "projective"):
        _assert_same(*_both(monkeypatch, name, points, image, camera))
