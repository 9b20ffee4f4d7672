"""The thin-lens render against the defocus oracle (pinhole coverage ⊛ disc of confusion)."""

from __future__ import annotations

import numpy as np
import pytest

from checkerpose import Camera, Pose, Target
from checkerpose.render import CheckerScene, RenderSettings
from checkerpose.render.defocus import circle_of_confusion_px, defocus_oracle_image, disc_kernel
from checkerpose.render.oracle import oracle_image
from checkerpose.rotations import matrix_from_rotation_vector

CAMERA = Camera(300.0, 300.0, 79.5, 59.5, 160, 120)  # the thin lens needs the principal point at the centre
TARGET = Target(7, 6, 12.0, 6.0)
SPP = 256
APERTURE_MM, FOCUS_MM = 15.0, 250.0  # a disc of confusion of radius 3 px at the board's 300 mm
POSE = Pose(np.eye(3), [0.37, -0.21, 300.0])


def test_the_disc_of_confusion_is_where_rays_through_the_aperture_land():
    """Trace Mitsuba's thin lens by hand: a ray from aperture point A through the board point X meets the
    focal plane z = d_f at P_f; the pixel is P_f's pinhole image. Its distance from X's pinhole image is the
    disc's radius for A on the aperture's rim."""
    point = np.array([13.0, -7.0, 300.0])
    pinhole = CAMERA.project(point[None])[0]
    for angle in np.radians([0.0, 40.0, 135.0, 250.0]):
        aperture = APERTURE_MM * np.array([np.cos(angle), np.sin(angle), 0.0])
        focal = aperture + (point - aperture) * FOCUS_MM / point[2]
        landed = CAMERA.project(focal[None])[0]
        assert np.isclose(np.hypot(*(landed - pinhole)), circle_of_confusion_px(CAMERA, 300.0, APERTURE_MM, FOCUS_MM))
    # 2 r = A f |Z − d_f| / (Z d_f) with A = 2a: 30 · 300 · 50 / (300 · 250) = 6 px
    assert np.isclose(2 * circle_of_confusion_px(CAMERA, 300.0, APERTURE_MM, FOCUS_MM), 6.0, rtol=1e-15)
    assert circle_of_confusion_px(CAMERA, FOCUS_MM, APERTURE_MM, FOCUS_MM) == 0.0


@pytest.mark.parametrize("radius", [0.7, 3.2, 20.0])
def test_the_disc_kernel_weighs_each_cell_by_the_disc_s_area_in_it(radius):
    kernel = disc_kernel(radius)
    m = kernel.shape[0] // 2
    # the cells' exact areas add up to the disc's π r² (the kernel is divided by π r², not by its sum)
    assert np.isclose(kernel.sum(), 1.0, rtol=1e-12)
    assert np.allclose(kernel, kernel.T) and np.allclose(kernel, kernel[::-1])
    disc_area = np.pi * radius**2
    x = np.arange(-m, m + 1)[None, :]
    full = np.hypot(np.abs(x) + 0.5, np.abs(x.T) + 0.5) <= radius
    np.testing.assert_allclose(kernel[full], 1.0 / disc_area, rtol=1e-12)  # cells wholly inside: area 1
    if radius == 0.7:
        # the cell right of the centre holds the whole circular segment beyond x = ½ (its chord spans
        # |y| ≤ 0.49 < ½): area r² acos(d/r) − d √(r² − d²), d = ½
        d = 0.5
        segment = radius**2 * np.arccos(d / radius) - d * np.sqrt(radius**2 - d**2)
        assert np.isclose(kernel[m, m + 1], segment / disc_area, rtol=1e-12)
    # a cell crossed by the circle, against Monte Carlo (10⁶ points: σ ≤ 5·10⁻⁴ of the cell)
    rng = np.random.default_rng(1)
    i, j = m, m + int(np.floor(radius))  # on the x axis, where the circle crosses at x = r
    points = rng.uniform(-0.5, 0.5, (1_000_000, 2)) + [j - m, i - m]
    expected = np.mean(np.hypot(points[:, 0], points[:, 1]) <= radius)
    assert abs(kernel[i, j] * disc_area - expected) < 3e-3


def test_thin_lens_render_agrees_with_the_defocus_oracle_and_not_with_the_pinhole():
    settings = RenderSettings(spp=SPP, aperture_radius_mm=APERTURE_MM, focus_distance_mm=FOCUS_MM)
    scene = CheckerScene(CAMERA, TARGET, settings)
    image = scene.render(POSE, seed=3)
    radiances = settings.radiances
    k = scene.texels_per_square
    oracle = defocus_oracle_image(CAMERA, TARGET, POSE, *radiances, k, APERTURE_MM, FOCUS_MM, supersample=8)
    coarse = defocus_oracle_image(CAMERA, TARGET, POSE, *radiances, k, APERTURE_MM, FOCUS_MM, supersample=4)
    # the oracle's own error (the disc's mass at each fine cell's centre) falls faster than 1/S, so the
    # change from S = 4 to S = 8 bounds the error left at S = 8
    oracle_error = np.abs(oracle - coarse).max()
    assert oracle_error < 5e-3
    # the render's sampling error: a sample is a uniform point of the pixel and of the aperture, so its
    # radiance has mean `oracle` and second moment the same oracle of the squared radiances (i.i.d. bound)
    second = defocus_oracle_image(CAMERA, TARGET, POSE, *np.square(radiances), k, APERTURE_MM, FOCUS_MM, supersample=8)
    variance = np.clip(second - oracle**2, 0, None) / SPP
    mixed = variance > 1e-12
    contrast = max(radiances) - min(radiances)
    scale = np.sqrt(variance[mixed]) + contrast / SPP / 6 + oracle_error
    z = (image - oracle)[mixed] / scale
    assert mixed.sum() > 3000
    assert np.abs(image - oracle)[~mixed].max() < 1e-6
    assert np.sqrt(np.mean(z**2)) < 1.0 and np.max(np.abs(z)) < 6.0 and abs(np.mean(z)) < 4.0 / np.sqrt(z.size)
    # … and the test can fail: the pinhole image is far from the defocused render
    pinhole = oracle_image(CAMERA, TARGET, POSE, *radiances, k)
    z_pinhole = (image - pinhole)[mixed] / scale
    assert np.sqrt(np.mean(z_pinhole**2)) > 3.0 and np.max(np.abs(z_pinhole)) > 10.0
    # … as is the oracle of a disc 25 % too small
    small = defocus_oracle_image(CAMERA, TARGET, POSE, *radiances, k, 0.75 * APERTURE_MM, FOCUS_MM, supersample=8)
    z_small = (image - small)[mixed] / scale
    assert np.sqrt(np.mean(z_small**2)) > 1.5


def test_in_focus_the_oracle_is_the_pinhole_oracle_and_a_tilted_board_is_refused():
    radiances = RenderSettings().radiances
    in_focus = defocus_oracle_image(CAMERA, TARGET, POSE, *radiances, 4, APERTURE_MM, 300.0)
    np.testing.assert_array_equal(in_focus, oracle_image(CAMERA, TARGET, POSE, *radiances, 4))
    tilted = Pose(matrix_from_rotation_vector([0.1, 0.0, 0.0]), [0.0, 0.0, 300.0])
    with pytest.raises(ValueError, match="expected a fronto-parallel board"):
        defocus_oracle_image(CAMERA, TARGET, tilted, *radiances, 4, APERTURE_MM, FOCUS_MM)
    with pytest.raises(ValueError, match="expected fx = fy for the thin lens"):
        circle_of_confusion_px(Camera(300.0, 301.0, 79.5, 59.5, 160, 120), 300.0, APERTURE_MM, FOCUS_MM)
    with pytest.raises(ValueError, match=r"expected focus_distance_mm to be a positive finite number, found 0\.0"):
        circle_of_confusion_px(CAMERA, 300.0, APERTURE_MM, 0.0)


def test_a_camera_with_lens_distortion_is_refused_naming_the_distortion():
    """The oracle draws the pinhole image: a lens's distortion would be dropped without a word, in focus too."""
    distorted = Camera(300.0, 300.0, 79.5, 59.5, 160, 120, (-0.2, 0.05, 0.0, 0.0))
    radiances = RenderSettings().radiances
    message = r"without lens distortion .*found the opencv distortion \[-0\.2, 0\.05, 0\.0, 0\.0\]"
    for focus_mm in (FOCUS_MM, 300.0):  # 300 mm: in focus, the disc of confusion has radius 0
        with pytest.raises(ValueError, match=message):
            defocus_oracle_image(distorted, TARGET, POSE, *radiances, 4, APERTURE_MM, focus_mm)
    with pytest.raises(ValueError, match=message):
        circle_of_confusion_px(distorted, 300.0, APERTURE_MM, FOCUS_MM)
    assert defocus_oracle_image(CAMERA, TARGET, POSE, *radiances, 4, APERTURE_MM, 300.0).shape == (120, 160)
