"""The single-call fast paths give today's general path's results, and the compiled image-point verdicts
are those of the Python checks (estimate/_inputs.py), the reference for both."""

from __future__ import annotations

import numpy as np
import pytest

from checkerpose.estimate import _input_kernels, _inputs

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
