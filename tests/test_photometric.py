"""The photometric bound (checkerpose.eval.photometric) and its parts: the oracle's derivatives against
hand-derived edge velocities, the sensor's mean and variance against Monte Carlo of the real chain, the
information against the hand-written formula, the refusals."""

from __future__ import annotations

import re

import numpy as np
import pytest

from checkerpose import Camera, Pose, Target
from checkerpose.eval.config import load
from checkerpose.eval.photometric import (
    PhotometricBound,
    UnmodelledImage,
    bound_from_jacobian,
    photometric_bound,
    photometric_bound_from_records,
)
from checkerpose.eval.sampling import item_pose
from checkerpose.render.image_jacobian import POSE_PARAMETERS, ImageJacobian, ImageModel, oracle_jacobian
from checkerpose.render.scene import RenderSettings
from checkerpose.render.sensor import SensorModel

# A fronto-parallel board: every edge's image motion is known by hand. 6 × 5 squares of 10 mm, 10 mm quiet zone
# (80 mm × 70 mm), 400 mm away with f = 800 px: 1 mm on the board is 2 px, and the board's left outer edge
# (x = −40 mm) sits at u = cx − 80 px.
CAMERA = Camera(fx=800.0, fy=800.0, cx=159.8, cy=119.3, width=320, height=240)
TARGET = Target(squares_x=6, squares_y=5, square_mm=10.0, margin_mm=10.0)
DEPTH_MM = 400.0
FRONTAL = Pose(np.eye(3), np.array([0.0, 0.0, DEPTH_MM]))
DARK, WHITE, BACKGROUND = 0.05, 0.85, 0.2


def frontal_derivatives() -> ImageJacobian:
    return oracle_jacobian(ImageModel(CAMERA, TARGET, FRONTAL, DARK, WHITE, BACKGROUND))


def test_oracle_derivatives_match_hand_derived_edge_velocities():
    """Along the board's left outer edge (background on its left, white paper on its right) a pixel the edge
    crosses from top to bottom changes at (background − white) × (the edge's speed normal to it) × 1 px of edge:
    ∂u/∂t_x = f/z, ∂u/∂t_z = −(u − cx)/z, and under ω_z (a turn about the optical axis) the edge point at row v
    moves by ∂u/∂ω_z = −(v − cy), integrated over the pixel's rows: −(j − cy) exactly (linear in v)."""
    image = frontal_derivatives()
    x, y = image.window[:2]
    u_edge = CAMERA.cx - 40.0 * CAMERA.fx / DEPTH_MM  # 79.8: inside pixel column 80 (it spans [79.5, 80.5])
    column = int(np.floor(u_edge + 0.5)) - x
    v_top, v_bottom = CAMERA.cy - 70.0, CAMERA.cy + 70.0  # the board's outline, rows
    rows = np.arange(int(np.ceil(v_top + 1)), int(np.floor(v_bottom - 1)))  # crossed top to bottom, away from corners
    contrast = BACKGROUND - WHITE
    k = {name: i for i, name in enumerate(POSE_PARAMETERS)}
    np.testing.assert_allclose(
        image.jacobian[rows - y, column, k["t_x"]], contrast * CAMERA.fx / DEPTH_MM, rtol=1e-6, atol=1e-9
    )
    np.testing.assert_allclose(
        image.jacobian[rows - y, column, k["t_z"]], contrast * -(u_edge - CAMERA.cx) / DEPTH_MM, rtol=1e-6, atol=1e-9
    )
    np.testing.assert_allclose(
        image.jacobian[rows - y, column, k["omega_z"]], contrast * -(rows - CAMERA.cy), rtol=1e-6, atol=1e-6
    )
    # the columns beside the edge's are flat white or background: nothing changes there
    assert np.abs(image.jacobian[rows - y, column - 1, k["t_x"]]).max() < 1e-9


def test_oracle_derivatives_do_not_depend_on_the_step():
    """Central differences of the exact oracle: a step 4× larger changes the derivatives only where a vertex
    crosses a pixel's side (a kink of the area) — in the information, by well under 1e-3."""
    import checkerpose.render.image_jacobian as image_jacobian

    model = ImageModel(CAMERA, TARGET, Pose.from_rvec([0.5, -0.3, 0.2], [5.0, -3.0, DEPTH_MM]), DARK, WHITE, BACKGROUND)
    fine = oracle_jacobian(model).jacobian.reshape(-1, 6)
    step = image_jacobian.STEP_MOTION_PX
    try:
        image_jacobian.STEP_MOTION_PX = 4 * step
        coarse = oracle_jacobian(model).jacobian.reshape(-1, 6)
    finally:
        image_jacobian.STEP_MOTION_PX = step
    information_fine, information_coarse = fine.T @ fine, coarse.T @ coarse
    scale = np.sqrt(np.outer(np.diag(information_fine), np.diag(information_fine)))
    assert np.abs(information_coarse - information_fine).max() / scale.max() < 1e-3


@pytest.mark.parametrize(
    "sensor",
    [
        SensorModel(blur_sigma_px=1.2, exposure=0.8, full_well_e=5000.0, read_noise_e=20.0, bits=12),
        SensorModel(
            blur_sigma_px=0.7,
            full_well_e=20000.0,
            read_noise_e=5.0,
            bits=16,
            bayer="GRBG",
            vignetting="cos4",
            vignetting_falloff=0.3,
        ),
    ],
    ids=["grey", "bayer-vignetting"],
)
def test_expected_raw_and_variance_match_the_sensor_chain(sensor):
    """The mean and the variance the bound uses, against 400 noisy raw images of the real chain
    (SensorModel.develop): the mean within 4 standard errors, the variance within 4 of its standard errors."""
    camera = Camera(fx=120.0, fy=120.0, cx=31.5, cy=23.5, width=64, height=48)
    radiance = np.random.default_rng(3).uniform(0.05, 0.85, size=(48, 64))
    window = (8, 6, 40, 30)
    trials = 400
    raws = np.stack([sensor.develop(radiance, seed, camera).raw.astype(np.float64) for seed in range(trials)])
    mean = sensor.expected_raw(radiance, camera)
    variance = sensor.raw_variance(mean)
    x, y, w, h = window
    inside = (slice(y, y + h), slice(x, x + w))
    error = (raws.mean(axis=0) - mean)[inside] / np.sqrt(variance[inside] / trials)
    assert np.abs(error).max() < 4.5 and abs(error.mean()) < 4 / np.sqrt(error.size)
    ratio = raws.var(axis=0, ddof=1)[inside] / variance[inside]  # each ~ χ²/(n−1): sd √(2/(n−1))
    assert abs(ratio.mean() - 1) < 4 * np.sqrt(2 / (trials - 1) / ratio.size)
    # on a window, the same values as on the whole image (the PSF's border is background-free here: the window's
    # values are computed from the window alone, so compare away from its border)
    on_window = sensor.expected_raw(radiance[inside], camera, window)
    reach = int(np.ceil(4 * sensor.blur_sigma_px)) + 1
    np.testing.assert_allclose(on_window[reach:-reach, reach:-reach], mean[inside][reach:-reach, reach:-reach])


def test_information_is_the_hand_written_sum():
    """I = Σ_p J_pᵀ J_p / σ_p² with σ_p² = μ·max_dn/FW + (read·max_dn/FW)² + 1/12, written out by hand for a
    sensor without PSF: J in DN is exposure · max_dn · ∂L/∂θ."""
    rng = np.random.default_rng(11)
    h, w = 20, 30
    mean = rng.uniform(0.1, 0.8, size=(h, w))
    jacobian = rng.normal(size=(h, w, 6)) * (rng.uniform(size=(h, w, 1)) < 0.3)
    image = ImageJacobian(mean, jacobian, POSE_PARAMETERS, (100, 100, w, h), "oracle")
    sensor = SensorModel(exposure=0.5, full_well_e=10000.0, read_noise_e=10.0, bits=12)
    bound = bound_from_jacobian(image, sensor, CAMERA, TARGET, FRONTAL, samples=20_000)
    mean_dn = 0.5 * 4095 * mean
    variance = mean_dn * 4095 / 10000 + (10 * 4095 / 10000) ** 2 + 1 / 12
    J = (0.5 * 4095 * jacobian).reshape(-1, 6)
    expected = J.T @ (J / variance.reshape(-1, 1))
    np.testing.assert_allclose(bound.information, expected, rtol=1e-12)
    np.testing.assert_allclose(bound.covariance, np.linalg.inv(expected), rtol=1e-9)
    np.testing.assert_allclose(bound.rotation_std_deg, np.degrees(np.sqrt(np.diag(np.linalg.inv(expected))[:3])))
    assert bound.information_map.sum() == pytest.approx(1.0, rel=1e-6)
    assert bound.information_map[:100].sum() == 0.0  # outside the window


def test_the_bound_and_its_map_on_the_shipped_presets():
    """On the small and horn1999 datasets' cameras, boards, sensors and first poses: a finite positive bound far
    below the corner-based bound at the 0.02–0.05 px detectors reach, a map that sums to 1 and lies on the edges
    (zero on the flat paper, so zero in most of the window), and the pose block grows when the focal length is
    estimated too (a bound with more unknowns cannot be smaller)."""
    for name in ("small", "horn1999"):
        config = load("dataset", name)
        pose = item_pose(config, 0)
        model = ImageModel.from_settings(config.camera, config.target, pose, config.render)
        bound = photometric_bound(model, sensor=config.sensor, samples=40_000)
        assert isinstance(bound, PhotometricBound) and bound.method == "oracle"
        assert 0 < bound.mean_attitude_error_deg < 0.05 and np.isfinite(bound.mean_translation_error_mm)
        assert 0 < bound.corner_equivalent_sigma_px < 0.02
        assert bound.information_map.sum() == pytest.approx(1.0, rel=1e-5)
        x, y, w, h = bound.window
        assert np.mean(bound.information_map[y : y + h, x : x + w] > 1e-7) < 0.5
        with_focal = photometric_bound(model, sensor=config.sensor, intrinsics=("f",), samples=40_000)
        assert np.all(np.diag(with_focal.covariance)[:6] >= np.diag(bound.covariance) * (1 - 1e-9))


def test_the_bound_is_checkerpose_eval_photometric_bound_and_loads_no_stage_before_use():
    import subprocess
    import sys

    import checkerpose.eval

    assert checkerpose.eval.photometric_bound is photometric_bound
    code = "import sys, checkerpose.eval.results; print('checkerpose.render.scene' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout.strip() == "False"


def test_an_item_of_a_dataset_gives_its_truths_bound(tmp_path):
    """An item as run reads it (eval.items.Item, from the truth JSON) gives the bound of the same JSON."""
    import json

    from checkerpose.eval.items import find_items

    config = load("dataset", "small")
    pose = item_pose(config, 2)
    from checkerpose.render.output import ground_truth

    truth = ground_truth(config.camera, config.target, pose) | {
        "image": "000000.png",
        "sensor": config.sensor.to_dict(),
        "render": config.render.to_dict(),
        "motion": None,
    }
    (tmp_path / "000000.json").write_text(json.dumps(truth))
    (tmp_path / "000000.png").write_bytes(b"")
    (item,) = find_items(tmp_path)
    assert item.render is not None and not item.problem, item.problem
    from_item = photometric_bound(item, samples=20_000)
    from_file = photometric_bound(tmp_path / "000000.json", samples=20_000)
    np.testing.assert_array_equal(from_item.information, from_file.information)


def test_a_truth_document_gives_the_bound_of_its_records():
    """From a truth's ``sensor`` and ``render`` records (with the entries that only say how files were written),
    the bound is that of the models they name."""
    config = load("dataset", "small")
    pose = item_pose(config, 1)
    sensor_record = config.sensor.to_dict() | {"format": "png", "png_shift": 8, "image_bits": 8}
    render_record = config.render.to_dict() | {"texels_per_square": 1, "window": [0, 0, 10, 10]}
    from_records = photometric_bound_from_records(
        config.camera, config.target, pose, sensor_record, render_record, samples=20_000
    )
    direct = photometric_bound(
        ImageModel.from_settings(config.camera, config.target, pose, config.render),
        sensor=config.sensor,
        samples=20_000,
    )
    np.testing.assert_array_equal(from_records.information, direct.information)


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"sensor": {"full_well_e": None, "read_noise_e": 0.0}}, "no noise"),
        ({"render": {"aperture_radius_mm": 2.0}}, "defocused"),
        ({"render": {"rfilter": "gaussian"}}, "reconstruction filter"),
        ({"motion": {"velocity_mm_s": [1, 0, 0], "angular_deg_s": [0, 0, 0]}}, "motion blur"),
        ({"sensor": {"exposure": 1.3}}, "full scale"),
        ({"sensor": {"bits": "twelve"}}, "not understood"),
        ({"render": None}, "no render settings"),
    ],
)
def test_unmodelled_images_are_refused_with_their_reason(change, reason):
    config = load("dataset", "small")
    records = {"sensor": config.sensor.to_dict(), "render": config.render.to_dict(), "motion": None}
    for key, value in change.items():
        records[key] = None if value is None else (records[key] or {}) | value
    with pytest.raises(UnmodelledImage, match=reason):
        photometric_bound_from_records(
            config.camera,
            config.target,
            item_pose(config, 0),
            records["sensor"],
            records["render"],
            records["motion"],
        )


def test_through_a_lens_the_bound_is_continuous_and_its_derivatives_smooth():
    """Through a lens the oracle's edges are polylines whose subdivision is held fixed across the central
    differences: a lens of k1 = 1e-6 gives the pinhole's bound (to 1e-5), and under a strong lens (k1 = −0.2) a 4×
    larger step leaves the information unchanged to 1e-3 (a subdivision that changed between the two sides of a
    difference would move edges by ~1e-3 px against a 1e-3 px step: an error of order 1)."""
    import checkerpose.render.image_jacobian as image_jacobian

    config = load("dataset", "small")
    pose = item_pose(config, 0)
    pinhole = config.camera
    bounds = {}
    for k1 in (None, 1e-6, -0.2):
        camera = Camera(pinhole.fx, pinhole.fy, pinhole.cx, pinhole.cy, 640, 480, distortion=(k1 or 0.0, 0, 0, 0))
        assert camera.is_distorted == (k1 is not None)
        model = ImageModel.from_settings(camera, config.target, pose, config.render)
        bounds[k1] = photometric_bound(model, sensor=config.sensor, samples=40_000)
    assert bounds[1e-6].mean_attitude_error_deg == pytest.approx(bounds[None].mean_attitude_error_deg, rel=1e-5)
    step = image_jacobian.STEP_MOTION_PX
    try:
        image_jacobian.STEP_MOTION_PX = 4 * step
        model = ImageModel.from_settings(
            Camera(pinhole.fx, pinhole.fy, pinhole.cx, pinhole.cy, 640, 480, distortion=(-0.2, 0, 0, 0)),
            config.target,
            pose,
            config.render,
        )
        coarse = photometric_bound(model, sensor=config.sensor, samples=40_000)
    finally:
        image_jacobian.STEP_MOTION_PX = step
    fine = bounds[-0.2].information
    assert np.abs(coarse.information - fine).max() / np.abs(fine).max() < 1e-3


def test_undetermined_intrinsics_are_refused():
    config = load("dataset", "small")
    pose = item_pose(config, 0)
    model = ImageModel.from_settings(config.camera, config.target, pose, config.render)
    with pytest.raises(UnmodelledImage, match="at most two intrinsics"):
        photometric_bound(model, sensor=config.sensor, intrinsics=("f", "cx", "cy"), samples=1000)
    with pytest.raises(ValueError, match="either f or fx/fy"):
        photometric_bound(model, sensor=config.sensor, intrinsics=("f", "fx"), samples=1000)
    with pytest.raises(ValueError, match="unknown"):
        photometric_bound(model, sensor=config.sensor, intrinsics=("k1",), samples=1000)
    with pytest.raises(TypeError, match="the sensor model"):
        photometric_bound(model)
    with pytest.raises(ValueError, match="derivatives in"):
        photometric_bound(model, sensor=config.sensor, derivatives="finite")


def test_image_model_refuses_bad_radiances():
    with pytest.raises(ValueError, match="dark < white"):
        ImageModel(CAMERA, TARGET, FRONTAL, 0.9, 0.1, 0.2)
    with pytest.raises(ValueError, match="background radiance"):
        ImageModel(CAMERA, TARGET, FRONTAL, 0.05, 0.85, float("nan"))
    settings = RenderSettings(lighting="environment", environment=2.0)
    model = ImageModel.from_settings(CAMERA, TARGET, FRONTAL, settings)
    assert (model.dark, model.white, model.background) == pytest.approx((0.1, 1.7, 2.0))


def test_a_tilted_view_s_edge_derivatives_integrate_to_the_edge_velocity_of_the_pose_jacobian():
    """At a tilted, rolled pose (where a right-multiplied rotation or a target-frame translation would differ):
    over the pixel rows j1…j2, the derivatives of the pixels around the board's left outer edge add up to
    (white − background) × ∫ n·∂x/∂θ ds (n the outward normal) along the part of the edge in those rows — the
    edge's normal speed from checkerpose.projection.pose_jacobian, integrated over 20 000 points of it (independent
    of the oracle)."""
    from checkerpose.projection import pose_jacobian

    pose = Pose.from_rvec([0.35, -0.25, 0.15], [4.0, -3.0, DEPTH_MM])
    image = oracle_jacobian(ImageModel(CAMERA, TARGET, pose, DARK, WHITE, BACKGROUND))
    x, y, w, _ = image.window
    top, bottom = CAMERA.project(pose.apply(np.array([[-40.0, -35.0, 0.0], [-40.0, 35.0, 0.0]])))
    j1, j2 = int(np.ceil(min(top[1], bottom[1]))) + 2, int(np.floor(max(top[1], bottom[1]))) - 2
    along = np.linspace(-35.0, 35.0, 20_001)
    points = np.column_stack([np.full_like(along, -40.0), along])
    pixels = CAMERA.project(pose.apply(np.column_stack([points, np.zeros(len(points))])))
    keep = (pixels[:, 1] >= j1 - 0.5) & (pixels[:, 1] <= j2 + 0.5)
    velocity = pose_jacobian(points, pose, CAMERA).reshape(len(points), 2, 6)[keep]
    tangent = np.gradient(pixels[keep], axis=0)
    step = np.linalg.norm(tangent, axis=1)
    normal = np.column_stack([tangent[:, 1], -tangent[:, 0]]) / step[:, None]
    centre = CAMERA.project(pose.apply(np.zeros((1, 3))))[0]
    normal *= np.sign(np.sum(normal * (pixels[keep] - centre), axis=1))[:, None]  # out of the board
    # an edge moving outwards turns background pixels into paper
    expected = (WHITE - BACKGROUND) * np.einsum("ni,nik,n->k", normal, velocity, step)
    # the pixels of rows j1…j2 within 3 px of the edge (no other edge is that near there)
    rows = np.arange(j1, j2 + 1)
    columns = np.arange(x, x + w)
    edge_u = np.interp(rows, pixels[keep][:, 1], pixels[keep][:, 0])
    near = np.abs(columns[None, :] - edge_u[:, None]) <= 3
    measured = np.einsum("rc,rck->k", near, image.jacobian[rows - y][:, columns - x])
    np.testing.assert_allclose(measured, expected, rtol=2e-4, atol=1e-6 * np.abs(expected).max())


def test_the_bound_is_the_covariance_of_a_maximum_likelihood_fit_to_noisy_raw_images():
    """The bound against an independent efficient estimator: scipy's least squares fits the pose to 120 noisy raw
    images of the real chain (SensorModel.develop on the whole image), its model the oracle through its own
    PSF and gains (not the bound's code). An efficient estimator's errors x have E[xᵀ C⁻¹ x] = 6 (χ² of 6 degrees
    of freedom, variance 12): the mean over n trials is within 4 of its standard errors √(12/n) of 6."""
    from scipy.ndimage import gaussian_filter
    from scipy.optimize import least_squares

    from checkerpose.render.oracle import oracle_image
    from checkerpose.render.texture import texels_per_square
    from checkerpose.rotations import matrix_from_rotation_vector

    camera = Camera(fx=150.0, fy=150.0, cx=39.3, cy=29.8, width=80, height=60)
    target = Target(squares_x=4, squares_y=3, square_mm=10.0, margin_mm=5.0)
    pose = Pose.from_rvec([0.3, -0.25, 0.1], [2.0, -1.0, 200.0])
    sensor = SensorModel(blur_sigma_px=0.8, exposure=0.8, full_well_e=3000.0, read_noise_e=8.0, bits=12)
    texels = texels_per_square(target)

    def mean_dn(p: Pose) -> np.ndarray:
        radiance = oracle_image(camera, target, p, DARK, WHITE, BACKGROUND, texels)
        return gaussian_filter(radiance, sensor.blur_sigma_px, mode="nearest") * sensor.exposure * sensor.max_dn

    def pose_of(x: np.ndarray) -> Pose:
        return Pose(matrix_from_rotation_vector(x[:3]) @ pose.R, pose.t + x[3:])

    scale = sensor.max_dn / sensor.full_well_e
    weights = 1.0 / np.sqrt(mean_dn(pose) * scale + (sensor.read_noise_e * scale) ** 2 + 1 / 12)
    bound = photometric_bound(ImageModel(camera, target, pose, DARK, WHITE, BACKGROUND), sensor=sensor, samples=20_000)
    radiance = oracle_image(camera, target, pose, DARK, WHITE, BACKGROUND, texels)
    trials = 120
    estimates = []
    for seed in range(trials):
        raw = sensor.develop(radiance, seed=1000 + seed, camera=camera).raw.astype(np.float64)
        fit = least_squares(
            lambda x, raw=raw: ((mean_dn(pose_of(x)) - raw) * weights).ravel(),
            np.zeros(6),
            x_scale=np.sqrt(np.diag(bound.covariance)),
            method="lm",
            xtol=1e-12,
            ftol=1e-12,
        )
        estimates.append(fit.x)
    estimates = np.array(estimates)
    mahalanobis = np.einsum("ni,ij,nj->n", estimates, np.linalg.inv(bound.covariance), estimates)
    assert abs(mahalanobis.mean() - 6.0) < 4 * np.sqrt(12.0 / trials)


def test_four_times_the_full_well_halves_the_bound():
    """Shot noise only (no read noise), 16 bits (quantisation 1/12 DN² against thousands of DN² of shot noise):
    the variance in DN² scales as 1/full well, so the bound's standard deviations halve when it quadruples."""
    config = load("dataset", "small")
    model = ImageModel.from_settings(config.camera, config.target, item_pose(config, 0), config.render)
    bounds = [
        photometric_bound(model, sensor=SensorModel(full_well_e=well, bits=16, blur_sigma_px=1.0), samples=20_000)
        for well in (5_000.0, 20_000.0)
    ]
    np.testing.assert_allclose(bounds[1].rotation_std_deg / bounds[0].rotation_std_deg, 0.5, rtol=1e-4)
    np.testing.assert_allclose(bounds[1].translation_std_mm / bounds[0].translation_std_mm, 0.5, rtol=1e-4)


def test_a_board_partly_in_view_has_a_bound_without_a_corner_equivalent_when_its_corners_do_not_fix_the_pose():
    """One column of corners in view (on one line) cannot fix the pose, the edges and the outline in view can: the
    bound is a number, its corner-equivalent σ None (and None too when the focal length is estimated: the unknowns
    would differ)."""
    pose = Pose(np.eye(3), np.array([-95.0, 0.0, DEPTH_MM]))  # the board runs off the image's left side
    model = ImageModel(CAMERA, TARGET, pose, DARK, WHITE, BACKGROUND)
    from checkerpose.visibility import visible_corners

    in_view = visible_corners(CAMERA, TARGET, pose)
    assert 0 < in_view.sum() <= 4 and np.ptp(TARGET.corners()[in_view][:, 0]) == 0
    sensor = SensorModel(full_well_e=20_000.0, read_noise_e=5.0, bits=12, blur_sigma_px=1.0)
    bound = photometric_bound(model, sensor=sensor, samples=20_000)
    assert np.isfinite(bound.mean_attitude_error_deg) and bound.corner_equivalent_sigma_px is None
    tilted = Pose.from_rvec([0.35, -0.25, 0.15], [4.0, -3.0, DEPTH_MM])  # fronto-parallel, f and t_z are one
    with_focal = photometric_bound(
        ImageModel(CAMERA, TARGET, tilted, DARK, WHITE, BACKGROUND), sensor=sensor, intrinsics=("f",), samples=1000
    )
    assert with_focal.corner_equivalent_sigma_px is None and bound.to_dict()["corner_equivalent_sigma_px"] is None


def test_records_that_do_not_say_what_the_pixels_are_and_unmodelled_views_are_refused():
    from checkerpose.visibility import Occluder

    config = load("dataset", "small")
    pose = item_pose(config, 0)
    sensor, render = config.sensor.to_dict(), config.render.to_dict()
    cases = {
        "unknown keys ['dark_current_e']": (sensor | {"dark_current_e": 3.0}, render),
        "missing ['full_well_e']": ({k: v for k, v in sensor.items() if k != "full_well_e"}, render),
        "missing ['white']": (sensor, {k: v for k, v in render.items() if k != "white"}),
        "texels per square": (sensor, render | {"texels_per_square": 3}),
        "record is not an object": ("low noise", render),
    }
    for words, (sensor_record, render_record) in cases.items():
        with pytest.raises(UnmodelledImage, match=re.escape(words)):
            photometric_bound_from_records(config.camera, config.target, pose, sensor_record, render_record)
    card = Occluder(100.0, 100.0, 200.0, 200.0, 0.5)
    lens = Camera(800.0, 800.0, 319.5, 239.5, 640, 480, distortion=(-0.1, 0.0, 0.0, 0.0))
    with pytest.raises(UnmodelledImage, match="through a lens"):
        photometric_bound_from_records(lens, config.target, pose, sensor, render, None, card)
    with pytest.raises(UnmodelledImage, match="environment lighting"):
        photometric_bound_from_records(
            config.camera, config.target, pose, sensor, render | {"lighting": "environment"}, None, card
        )
    behind = Pose(np.eye(3), np.array([0.0, 0.0, -500.0]))
    with pytest.raises(UnmodelledImage, match="not in a modelled view"):
        photometric_bound_from_records(config.camera, config.target, behind, sensor, render)
    with pytest.raises(ValueError, match="expected no pose"):
        photometric_bound({"K": []}, pose=pose)


def test_noise_that_does_not_span_a_digital_number_and_clipping_at_black_are_refused():
    """At 8 bits and a million-electron well the noise before rounding is ~0.25 DN: rounding is nearly
    deterministic, not the 1/12 DN² noise the bound assumes. A black of 0 with read noise clips at 0."""
    config = load("dataset", "small")
    model = ImageModel.from_settings(config.camera, config.target, item_pose(config, 0), config.render)
    with pytest.raises(UnmodelledImage, match="noise before rounding"):
        photometric_bound(model, sensor=SensorModel(full_well_e=1e6, bits=8), samples=1000)
    black = ImageModel(model.camera, model.target, model.pose, 0.0, 0.85, 0.2)
    with pytest.raises(UnmodelledImage, match="of black with read noise"):
        photometric_bound(black, sensor=SensorModel(full_well_e=20_000.0, read_noise_e=5.0, bits=12), samples=1000)
    # Poisson electrons alone never fall below 0: the same board without read noise has a bound
    assert photometric_bound(black, sensor=SensorModel(full_well_e=20_000.0, bits=12), samples=1000)


def test_arguments_of_the_wrong_kind_are_refused_before_any_work():
    config = load("dataset", "small")
    model = ImageModel.from_settings(config.camera, config.target, item_pose(config, 0), config.render)
    for bad, words in (
        ({"samples": 0}, "samples"),
        ({"samples": 2.5}, "samples"),
        ({"seed": -1}, "seed"),
        ({"intrinsics": "cx"}, "tuple of names"),
        ({"intrinsics": None}, "tuple of names"),
    ):
        with pytest.raises((TypeError, ValueError), match=words):
            photometric_bound(model, sensor=config.sensor, **bad)
    with pytest.raises(TypeError, match="found list"):
        photometric_bound([1, 2], sensor=config.sensor)
    with pytest.raises(TypeError, match="SensorModel"):
        photometric_bound(model, sensor={"full_well_e": 1.0})
    # a board so far that it is a speck: the steps stay in front of the camera, and the image is undetermined
    far = ImageModel(config.camera, config.target, Pose(np.eye(3), np.array([0.0, 0.0, 1e9])), 0.05, 0.85, 0.2)
    with pytest.raises(UnmodelledImage, match="does not determine"):
        photometric_bound(far, sensor=config.sensor, samples=1000)
