"""Mitsuba's differentiable-rendering image Jacobian (render/ad_jacobian.py) against independent references.

The references: the exact coverage oracle's central differences (``oracle_jacobian``, noise-free), central finite
differences of Mitsuba's own converged forward renders, and the Monte Carlo noise of the estimate itself, measured
as the difference of two renders with independent seeds (two independent estimates J₀, J₁ of the same J:
``‖J₀ − J₁‖ / √2`` is the noise of one of them, whatever its size). An unbiased estimate differs from the exact J
by its noise alone; so ‖J₀ − J_oracle‖ ≤ 1.25 × noise allows a bias of at most √(1.25² − 1) = 0.75 × the noise
(the statistic itself, a sum over ~10³ edge pixels, fluctuates by ~5 %).

Scene: a 5 × 4 board of 10 mm squares (5 mm quiet zone) at 150 mm, tilted, in a 96 × 72 camera (f = 120 px):
a ~60 × 50-pixel window, 64 spp (the tests' cost: ~30 s on 2 cores).
"""

from __future__ import annotations

import numpy as np
import pytest

from checkerpose import Camera, Pose, Target
from checkerpose.eval.photometric import bound_from_jacobian, photometric_bound
from checkerpose.render.ad_jacobian import mitsuba_jacobian, mitsuba_mean_image
from checkerpose.render.image_jacobian import POSE_PARAMETERS, STEP_MOTION_PX, ImageModel, _steps, oracle_jacobian
from checkerpose.render.sensor import SensorModel
from checkerpose.rotations import matrix_from_rotation_vector
from checkerpose.visibility import Occluder

pytest.importorskip("mitsuba")

CAMERA = Camera(120.0, 120.0, 47.5, 35.5, 96, 72)
TARGET = Target(5, 4, 10.0, 5.0)
POSE = Pose(matrix_from_rotation_vector([0.4, -0.3, 0.2]), [2.0, -1.0, 150.0])
SPP = 64
#: The largest ratio of the error against the exact reference to the estimate's own Monte Carlo noise.
NOISE_RATIO = 1.25


def _model(**changes) -> ImageModel:
    return ImageModel(changes.get("camera", CAMERA), TARGET, POSE, 0.05, 0.85, 0.2, changes.get("occluder"))


def _error_and_noise(first, second, exact):
    """‖first − exact‖ and the Monte Carlo noise ‖first − second‖/√2 of one estimate, per parameter (last axis)."""
    axes = tuple(range(first.ndim - 1)) if first.ndim > 2 else None
    error = np.sqrt(np.sum((first - exact) ** 2, axis=axes))
    noise = np.sqrt(np.sum((first - second) ** 2, axis=axes)) / np.sqrt(2.0)
    return error, noise


@pytest.fixture(scope="module")
def pose_jacobians():
    """The oracle's Jacobian and two Mitsuba estimates (seeds 0 and 1) of the six pose parameters."""
    model = _model()
    oracle = oracle_jacobian(model)
    return oracle, [mitsuba_jacobian(model, spp=SPP, seed=seed) for seed in (0, 1)]


def test_mitsuba_jacobian_agrees_with_the_oracle_to_its_monte_carlo_noise(pose_jacobians):
    oracle, (first, second) = pose_jacobians
    assert first.method == "mitsuba" and first.parameters == POSE_PARAMETERS and first.window == oracle.window
    assert first.jacobian.shape == oracle.jacobian.shape
    error, noise = _error_and_noise(first.jacobian, second.jacobian, oracle.jacobian)
    # the noise is a few % of J at 64 spp (it falls like 1/√spp), and the estimate is unbiased: its error is its noise
    assert np.all(noise < 0.08 * np.linalg.norm(oracle.jacobian, axis=(0, 1)))
    assert np.all(error < NOISE_RATIO * noise), (error / noise).round(3)
    # the mean image: the window lines up with the oracle's pixel for pixel (a shift of 1 px would be ~30× the noise)
    mean_error, mean_noise = _error_and_noise(first.mean, second.mean, oracle.mean)
    assert mean_error < NOISE_RATIO * mean_noise


def test_information_agrees_with_the_oracle_within_a_few_percent(pose_jacobians):
    """JᵀJ/σ² (σ constant) of the estimate against the oracle's. Its bias is E[nᵀn]: the squared relative noise,
    ≤ 0.6 % at the ≤ 8 % noise above; its random part 2⟨J, n⟩ is ~2 × 8 % / √(~500 edge pixels) ≈ 0.7 %: 3 % on
    each diagonal element (in the parameters' natural scale) and 5 % on the bound's standard deviations (the
    inverse mixes the correlated ω and t) are ≥ 3 σ."""
    oracle, (first, _) = pose_jacobians
    flat_oracle = oracle.jacobian.reshape(-1, 6)
    flat = first.jacobian.reshape(-1, 6)
    exact, estimate = flat_oracle.T @ flat_oracle, flat.T @ flat
    np.testing.assert_allclose(np.diag(estimate), np.diag(exact), rtol=0.03)
    scale = 1.0 / np.sqrt(np.diag(exact))
    assert np.abs((estimate - exact) * np.outer(scale, scale)).max() < 0.03
    std_exact, std_estimate = np.sqrt(np.diag(np.linalg.inv(exact))), np.sqrt(np.diag(np.linalg.inv(estimate)))
    np.testing.assert_allclose(std_estimate, std_exact, rtol=0.05)


def _block_sums(image, block=8):
    """Sums over block × block tiles (the window's edge rows/columns past a whole tile dropped), (..., P) kept."""
    h, w = image.shape[:2]
    h, w = h - h % block, w - w % block
    tiles = image[:h, :w].reshape(h // block, block, w // block, block, *image.shape[2:])
    return tiles.sum(axis=(1, 3))


def test_mitsuba_jacobian_agrees_with_finite_differences_of_converged_renders(pose_jacobians):
    """Central differences of Mitsuba's forward renders (1024 spp, one seed for both sides: the same samples, so
    the difference counts only the samples an edge sweeps over), summed over 8 × 8 tiles (a tile's sum is linear in
    the position of a straight edge that crosses it: no truncation error but at the squares' corners). The step
    moves the board's fastest corner by 0.1 px: ~10² swept samples per tile's edge, and a truncation of the corners'
    quadratic terms of order (0.1 px)². The tiles' relative difference: 5 %, against ~1 % of the estimate's noise
    (64 spp, summed over a tile's ~16 edge pixels) and ~2–3 % of the differences' counting noise."""
    oracle, (first, _) = pose_jacobians
    model = _model()
    checked = ("omega_x", "t_x", "t_z")  # a tilt, a shift across the view, a change of depth (test time)
    steps = _steps(model, checked) * (0.1 / STEP_MOTION_PX)
    ad_tiles = _block_sums(first.jacobian)
    for name, step in zip(checked, steps, strict=True):
        k = POSE_PARAMETERS.index(name)
        plus = mitsuba_mean_image(model.perturbed(name, step), window=first.window, spp=1024, seed=5)
        minus = mitsuba_mean_image(model.perturbed(name, -step), window=first.window, spp=1024, seed=5)
        fd_tiles = _block_sums((plus - minus) / (2.0 * step))
        relative = np.linalg.norm(ad_tiles[..., k] - fd_tiles) / np.linalg.norm(fd_tiles)
        assert relative < 0.05, (name, relative)
        # and the finite differences are the oracle's (an independent check of the reference itself)
        oracle_tiles = _block_sums(oracle.jacobian[..., k])
        assert np.linalg.norm(oracle_tiles - fd_tiles) / np.linalg.norm(oracle_tiles) < 0.05, name


def test_photometric_bound_is_invariant_to_spp_once_converged(pose_jacobians):
    """The bound (eval.photometric) from Mitsuba's derivatives at 16 spp (``derivatives="mitsuba"``) and 64 spp (the
    first test's) against the oracle's. The MC noise n of J biases the information by E[nᵀn] ∝ 1/spp (≤ 0.6 % of
    each diagonal element at 64 spp by the first test, 4× more at 16), a bias the inverse amplifies in the weakly
    determined (correlated ω–t) directions — to ~2 % of a standard deviation at 16 spp, ~0.5 % at 64 — and moves it
    at random by ~2 × relative noise / √(edge pixels), ≤ 1 %: the mean attitude error and each standard deviation
    agree with the oracle's within 5 % at 16 spp and 3 % at 64, and the two within 5 % of each other."""
    _, (first, _) = pose_jacobians
    model = _model()
    sensor = SensorModel(full_well_e=10000.0, read_noise_e=5.0, bits=12)
    exact = photometric_bound(model, sensor=sensor, derivatives="oracle")
    bounds = {
        16: photometric_bound(model, sensor=sensor, derivatives="mitsuba", spp=16),
        64: bound_from_jacobian(first, sensor, CAMERA, TARGET, POSE),
    }
    for spp, tolerance in ((16, 0.05), (64, 0.03)):
        bound = bounds[spp]
        assert bound.method == "mitsuba"
        assert bound.mean_attitude_error_deg == pytest.approx(exact.mean_attitude_error_deg, rel=tolerance), spp
        np.testing.assert_allclose(bound.rotation_std_deg, exact.rotation_std_deg, rtol=tolerance)
        np.testing.assert_allclose(bound.translation_std_mm, exact.translation_std_mm, rtol=tolerance)
    assert bounds[16].mean_attitude_error_deg == pytest.approx(bounds[64].mean_attitude_error_deg, rel=0.05)


def test_intrinsics_of_a_camera_with_two_focal_lengths_agree_with_the_oracle():
    """fx ≠ fy (the render's y scaled by fy/fx), and the derivatives in f (fx and fy together), fy and cx: the
    geometry equivalent to each intrinsic's change (fx and cy are the same code on the other axis)."""
    camera = Camera(120.0, 126.0, 46.0, 37.0, 96, 72)
    model = _model(camera=camera)
    for parameters in (("fy", "cx"), ("f",)):  # f and fy cannot be estimated together
        oracle = oracle_jacobian(model, parameters)
        first, second = (mitsuba_jacobian(model, parameters, spp=SPP, seed=seed) for seed in (0, 1))
        error, noise = _error_and_noise(first.jacobian, second.jacobian, oracle.jacobian)
        assert np.all(noise < 0.08 * np.linalg.norm(oracle.jacobian, axis=(0, 1)))
        assert np.all(error < NOISE_RATIO * noise), (parameters, (error / noise).round(3))
        mean_error, mean_noise = _error_and_noise(first.mean, second.mean, oracle.mean)
        assert mean_error < NOISE_RATIO * mean_noise


def test_an_occluder_hides_the_edges_behind_it():
    """A card over part of the board (fixed in the image): no derivative behind it, the rest as the oracle's."""
    occluder = Occluder(40.0, 20.0, 60.0, 45.0, radiance=0.5)
    model = _model(occluder=occluder)
    parameters = ("omega_y", "t_x")
    oracle = oracle_jacobian(model, parameters)
    first, second = (mitsuba_jacobian(model, parameters, spp=SPP, seed=seed) for seed in (0, 1))
    error, noise = _error_and_noise(first.jacobian, second.jacobian, oracle.jacobian)
    assert np.all(error < NOISE_RATIO * noise), (error / noise).round(3)
    x, y, _, _ = first.window
    inside = first.jacobian[22 - y : 44 - y, 42 - x : 59 - x]  # 1 px in from the card's outline
    assert np.all(inside == 0.0)
    mean_error, mean_noise = _error_and_noise(first.mean, second.mean, oracle.mean)
    assert mean_error < NOISE_RATIO * mean_noise


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        ({"parameters": ("omega_x", "focal")}, "unknown: \\['focal'\\]"),
        ({"parameters": ("t_x", "t_x")}, "distinct parameters"),
        ({"spp": 0}, "expected spp to be an integer ≥ 1, found 0"),
        ({"seed": -1}, "expected seed to be an integer ≥ 0"),
        ({"seed": 2**32}, "expected seed < 2³²"),
        ({"threads": 0}, "expected threads to be a positive integer"),
        ({"window": (90, 0, 10, 10)}, "inside the 96×72 image"),
        ({"window": "all"}, "expected window \\(x, y, width, height\\) of integers"),
        ({"variant": "scalar_rgb"}, "scalar variants have no automatic differentiation"),
        ({"variant": "rgb"}, "unknown variant 'rgb'"),
    ],
)
def test_bad_input_is_refused_with_a_clear_message(arguments, message):
    with pytest.raises(ValueError, match=message):
        mitsuba_jacobian(_model(), **arguments)


def test_intrinsics_with_an_occluder_and_a_board_behind_the_camera_are_refused():
    with pytest.raises(ValueError, match="expected pose parameters only with an occluder"):
        mitsuba_jacobian(_model(occluder=Occluder(40.0, 20.0, 60.0, 45.0)), ("t_x", "fx"))
    behind = ImageModel(CAMERA, TARGET, Pose(np.eye(3), [0.0, 0.0, -150.0]), 0.05, 0.85, 0.2)
    with pytest.raises(ValueError, match="in front of the camera"):
        mitsuba_jacobian(behind)
    with pytest.raises(ValueError, match="expected an ImageModel"):
        mitsuba_jacobian((CAMERA, TARGET, POSE))
    distorted = _model(camera=Camera(120.0, 120.0, 47.5, 35.5, 96, 72, (0.1, 0.0, 0.0, 0.0)))
    with pytest.raises(ValueError, match=r"expected a pinhole camera .*, found the opencv lens distortion"):
        mitsuba_jacobian(distorted)
