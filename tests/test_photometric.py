"""The photometric bound (checkerpose.eval.photometric) and its parts: the oracle's derivatives against
hand-derived edge velocities, the sensor's mean and variance against Monte Carlo of the real chain, the
information against the hand-written formula, the refusals."""

from __future__ import annotations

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
        ({"motion": {"velocity_mm_s": [1, 0, 0]}}, "motion blur"),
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
    with pytest.raises(ValueError, match="the sensor model"):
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
