"""The variants of bench/_hypotheses.py (the paper's 4.3° question), against analytic and independent references."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

import _hypotheses as H
import paper_differences

from checkerpose import Pose
from checkerpose.estimate.batch import projective_batch
from checkerpose.eval.config import load
from checkerpose.eval.crlb import cramer_rao_bound
from checkerpose.projection import project
from checkerpose.rotations import matrix_from_rotation_vector

HORN = load("montecarlo", "horn1999")
EPS32 = float(np.finfo(np.float32).eps)


def _rx(angle: float) -> np.ndarray:
    return matrix_from_rotation_vector([angle, 0.0, 0.0])


def _rz(angle: float) -> np.ndarray:
    return matrix_from_rotation_vector([0.0, 0.0, angle])


# the paper's pose, rolled, tilted about a diagonal, and a generic pose off the optical axis
POSES = [
    HORN.pose,
    HORN.replace(roll_deg=30.0).pose,
    H.diagonal_tilt_pose(60.0, 1600.0),
    Pose(matrix_from_rotation_vector([0.5, -0.3, 0.8]), [120.0, -80.0, 1400.0]),
]


def _exact(pose: Pose) -> np.ndarray:
    return project(HORN.object_points, pose, HORN.camera)[None]


# ------------------------------------------------------------------------------------ noise-free


@pytest.mark.parametrize("pose", POSES, ids=["horn", "roll30", "diagonal", "generic"])
def test_every_variant_recovers_the_exact_pose_without_noise(pose):
    camera, obj = HORN.camera, HORN.object_points
    image = _exact(pose)
    normalised = camera.normalise(image)
    x, y = H.axes_from_homographies(H.homographies(obj, normalised))
    for name, orthogonalise in H.ORTHOGONALISATIONS.items():
        assert H.rotation_angle_deg(pose.R, orthogonalise(x, y))[0] < 1e-9, name
    xl, yl = H.line_vanishing_points(normalised)
    assert H.rotation_angle_deg(pose.R, H.normalise_then_alpha(xl, yl))[0] < 1e-9
    R64 = H.projective_rotations(obj, image - [camera.cx, camera.cy], camera.fx)
    assert H.rotation_angle_deg(pose.R, R64)[0] < 1e-9
    # every error measure is zero at the truth
    assert np.all(H.axis_angles_deg(pose.R, R64) < 1e-9)
    assert np.all(H.rotation_vector_components_deg(pose.R, R64) < 1e-9)


@pytest.mark.parametrize("pose", POSES, ids=["horn", "roll30", "diagonal", "generic"])
def test_float32_is_within_float32_precision_of_the_truth_and_really_single(pose):
    camera, obj = HORN.camera, HORN.object_points
    image = _exact(pose) - [camera.cx, camera.cy]
    T = H.paper_dlt(obj, image, np.float32)
    assert T.dtype == np.float32
    R = H.projective_rotations(obj, image, camera.fx, dtype=np.float32)
    # computed in single precision: orthonormal only to float32's roundoff, not float64's
    assert 1e-10 < np.max(np.abs(R[0].T @ R[0] - np.eye(3))) < 100 * EPS32
    # and the attitude within 100 units of float32's roundoff of the truth
    assert np.radians(H.rotation_angle_deg(pose.R, R)[0]) < 100 * EPS32


def test_the_papers_8x8_system_and_the_normalised_dlt_map_the_four_noisy_points_exactly():
    """For N = 4 every DLT is the exact fit: T (x, y, 1) ∝ (u, v, 1) at each point, t33 = 1, both ways."""
    camera, obj = HORN.camera, HORN.object_points
    rng = np.random.default_rng(3)
    normalised = camera.normalise(_exact(HORN.pose) + rng.normal(scale=0.5, size=(5, 4, 2)))
    homogeneous = np.column_stack([obj, np.ones(4)])
    for T in (H.homographies(obj, normalised), H.paper_dlt(obj, normalised)):
        np.testing.assert_allclose(T[:, 2, 2], 1.0, rtol=1e-15)
        mapped = np.einsum("bij,nj->bni", T, homogeneous)
        np.testing.assert_allclose(mapped[..., :2] / mapped[..., 2:], normalised, rtol=0, atol=1e-13)


def test_the_default_variant_is_checkerposes_projective_kernel_on_noisy_images():
    camera, obj = HORN.camera, HORN.object_points
    images = _exact(HORN.pose) + np.random.default_rng(4).normal(scale=0.2, size=(50, 4, 2))
    x, y = H.axes_from_homographies(H.homographies(obj, camera.normalise(images)))
    np.testing.assert_allclose(H.alpha_then_normalise(x, y), projective_batch(obj, images, camera).R, atol=1e-10)


# ------------------------------------------------------------------------------ vanishing points


@pytest.mark.parametrize("noise_px", [0.0, 0.5])
@pytest.mark.parametrize("pose", POSES, ids=["horn", "roll30", "diagonal", "generic"])
def test_line_vanishing_points_are_the_dlts(pose, noise_px):
    """Parallel to T's columns with the same sign — exactly so on noisy points too (T maps the 4 points exactly)."""
    camera, obj = HORN.camera, HORN.object_points
    images = _exact(pose) + np.random.default_rng(5).normal(scale=noise_px, size=(20, 4, 2))
    normalised = camera.normalise(images)
    x, y = H.axes_from_homographies(H.homographies(obj, normalised))
    xl, yl = H.line_vanishing_points(normalised)
    for dlt, lines in ((x, xl), (y, yl)):
        dlt, lines = dlt / np.linalg.norm(dlt, axis=1)[:, None], lines / np.linalg.norm(lines, axis=1)[:, None]
        np.testing.assert_allclose(lines, dlt, atol=1e-9)


def test_a_vanishing_point_at_infinity_needs_no_special_case():
    """Tilted about its x axis, the square's x edges are parallel in the image: the x axis is (1, 0, 0) exactly."""
    xl, yl = H.line_vanishing_points(HORN.camera.normalise(_exact(HORN.pose)))
    np.testing.assert_allclose(xl[0] / np.linalg.norm(xl[0]), [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(yl[0] / np.linalg.norm(yl[0]), HORN.pose.R[:, 1], atol=1e-12)


# --------------------------------------------------------------------------------- noise models

DRAWS = 200_000
STANDARD = np.random.default_rng(11).standard_normal((DRAWS, 1, 2))


def _directions_are_uniform(noise: np.ndarray) -> None:
    angle = np.arctan2(noise[..., 1], noise[..., 0]).ravel()
    for harmonic in (np.cos(angle), np.sin(angle), np.cos(2 * angle), np.sin(2 * angle)):
        assert abs(harmonic.mean()) < 5 * np.sqrt(0.5 / DRAWS)  # each has mean 0 and variance 1/2 if uniform
    assert stats.kstest((angle + np.pi) / (2 * np.pi), "uniform").pvalue > 1e-3


def test_fixed_radius_noise_has_length_r_exactly_and_a_uniform_direction():
    noise = H.fixed_radius_noise(STANDARD, 0.2)
    np.testing.assert_allclose(np.linalg.norm(noise, axis=-1), 0.2, rtol=1e-12)
    _directions_are_uniform(noise)
    # per-coordinate variance r²/2 (of r cos θ, θ uniform), its sample error ~ r²/(2√2)/√n
    variance = noise.reshape(-1, 2).var(axis=0)
    np.testing.assert_allclose(variance, 0.02, atol=5 * 0.04 / (2 * np.sqrt(2)) / np.sqrt(DRAWS))


def test_rayleigh_radius_noise_has_mean_length_r():
    r = 0.2
    noise = H.rayleigh_radius_noise(STANDARD, r)
    length = np.linalg.norm(noise, axis=-1).ravel()
    scale = r * np.sqrt(2 / np.pi)  # E‖d‖ = σ√(π/2) = r
    sd = scale * np.sqrt((4 - np.pi) / 2)  # the Rayleigh distribution's standard deviation
    assert abs(length.mean() - r) < 5 * sd / np.sqrt(DRAWS)
    assert stats.kstest(length, stats.rayleigh(scale=scale).cdf).pvalue > 1e-3
    _directions_are_uniform(noise)


def test_gaussian_noise_has_sigma_per_coordinate():
    noise = H.gaussian_noise(STANDARD, 0.2).reshape(-1, 2)
    np.testing.assert_allclose(noise.std(axis=0), 0.2, rtol=5 / np.sqrt(2 * DRAWS))
    assert stats.kstest(noise[:, 0] / 0.2, "norm").pvalue > 1e-3


# ---------------------------------------------------------------------------------- error measures


def test_error_measures_against_hand_derived_rotations():
    a, b = np.radians(3.0), np.radians(5.0)
    identity = np.eye(3)[None]
    # Rx(a): the x axis stays, the y axis and the normal turn by a; ω = (a, 0, 0)
    np.testing.assert_allclose(H.axis_angles_deg(identity, _rx(a)[None])[0], np.degrees([0.0, a, a]), atol=1e-12)
    np.testing.assert_allclose(H.rotation_vector_components_deg(identity, _rx(a)[None])[0], [3.0, 0, 0], atol=1e-12)
    # Rz(b): the normal stays; ω = (0, 0, b)
    np.testing.assert_allclose(H.axis_angles_deg(identity, _rz(b)[None])[0], [5.0, 5.0, 0.0], atol=1e-12)
    # Rx(a) Rz(b): the x axis → (cos b, sin b cos a, sin b sin a): angle b; the y axis → (−sin b, cos b cos a,
    # cos b sin a): cos = cos a cos b; the normal → Rx(a) e_z: angle a
    expected = np.degrees([b, np.arccos(np.cos(a) * np.cos(b)), a])
    np.testing.assert_allclose(H.axis_angles_deg(identity, (_rx(a) @ _rz(b))[None])[0], expected, atol=1e-10)


def test_the_error_rotation_is_taken_in_the_camera_frame_as_the_bounds_omega():
    Q = matrix_from_rotation_vector([0.4, -0.2, 1.1])
    omega = np.radians([0.3, -0.7, 0.2])
    estimated = (matrix_from_rotation_vector(omega) @ Q)[None]  # exp([ω]×) R, ω left-multiplied
    np.testing.assert_allclose(H.rotation_vector_components_deg(Q[None], estimated)[0], np.degrees(np.abs(omega)))
    np.testing.assert_allclose(H.rotation_angle_deg(Q[None], estimated)[0], np.degrees(np.linalg.norm(omega)))


def test_the_uncorrected_frame_is_scored_by_its_trace():
    """x̂ = e_x, ŷ at ε from e_y towards e_x: ẑ = e_z, trace = 2 + cos ε, δθ = arccos((1 + cos ε)/2)."""
    epsilon = np.radians(2.0)
    R = H.uncorrected(np.array([[1.0, 0.0, 0.0]]), np.array([[np.sin(epsilon), np.cos(epsilon), 0.0]]))
    np.testing.assert_allclose(R[0][:, 2], [0.0, 0.0, 1.0], atol=1e-15)
    expected = np.degrees(np.arccos((1 + np.cos(epsilon)) / 2))
    np.testing.assert_allclose(H.rotation_angle_deg(np.eye(3)[None], R)[0], expected, rtol=1e-9)


def test_the_bound_of_the_rotation_angle_is_the_crlbs():
    bound = cramer_rao_bound(HORN.object_points, HORN.pose, HORN.camera, 0.2)
    sampled = H.bound_mean_deg(bound.covariance[:3, :3], HORN.pose.R, H.rotation_angle_deg, samples=100_000)
    assert sampled == pytest.approx(bound.mean_attitude_error_deg, rel=5 * 0.5 / np.sqrt(100_000))


# --------------------------------------------------------------------------------- pose and table


def test_the_diagonal_tilt_keeps_the_diagonal_in_the_image_plane_and_the_normal_at_the_tilt():
    pose = H.diagonal_tilt_pose(60.0, 1600.0)
    assert pose.R[2] @ np.array([1.0, 1.0, 0.0]) == pytest.approx(0.0, abs=1e-15)  # depth unchanged along it
    assert np.degrees(np.arccos(pose.R[2, 2])) == pytest.approx(60.0, abs=1e-12)
    np.testing.assert_allclose(pose.t, [0.0, 0.0, 1600.0])


def test_a_square_half_the_size_sees_what_the_square_twice_as_far_sees():
    """The table's row "twice the distance ≡ an 84 mm square at 1600 mm": the same images, hence the same errors."""
    half = project(HORN.object_points / 2, HORN.pose, HORN.camera)
    far = project(HORN.object_points, HORN.replace(distance_mm=2 * HORN.distance_mm).pose, HORN.camera)
    np.testing.assert_allclose(half, far, rtol=0, atol=1e-9)


def test_the_intervals():
    values = np.random.default_rng(2).exponential(size=1000)
    mean, low, high = H.mean_interval(values)
    assert (high - mean) == pytest.approx(1.959964 * values.std(ddof=1) / np.sqrt(1000))
    assert mean - low == pytest.approx(high - mean)
    ratio, low, high = H.ratio_interval(3 * values, values)  # perfectly paired: no spread but roundoff
    assert ratio == pytest.approx(3.0) and high - low == pytest.approx(0.0, abs=1e-6)
    # paired but not proportional: the delta-method interval against a percentile bootstrap of the ratio
    other = values + np.random.default_rng(7).exponential(size=1000)
    ratio, low, high = H.ratio_interval(values, other)
    draws = np.random.default_rng(8).integers(0, 1000, size=(4000, 1000))
    boot = np.percentile(values[draws].mean(axis=1) / other[draws].mean(axis=1), [2.5, 97.5])
    np.testing.assert_allclose([low, high], boot, rtol=0.02)
    with pytest.raises(ValueError, match="paired samples of one shape"):
        H.ratio_interval(values, values[:10])
    with pytest.raises(ValueError, match="keep 'x' or 'y'"):
        H.gram_schmidt("z")


def _row(projective_mean: float, spread: float = 0.01) -> paper_differences.Row:
    noise = np.random.default_rng(0).normal(size=4000)
    return paper_differences.Row("d", "|ω_x| synthetic", projective_mean + spread * noise, 0.18 + 0.0 * noise, 0.179)


def test_the_table_says_which_rows_reproduce_the_papers_figure_and_ratio():
    table = paper_differences.markdown_table([_row(4.3), _row(1.17)], HORN.paper)
    lines = table.splitlines()
    assert len(lines) == 4 and lines[1].startswith("|---")
    assert all(line.count("|") - line.count("\\|") == 10 for line in lines)  # a label's | escaped
    assert "\\|ω_x\\| synthetic" in lines[2]
    assert lines[2].endswith("| **yes** | **yes** |")  # 4.3° and 23.9×
    assert lines[3].endswith("| no | no |")
