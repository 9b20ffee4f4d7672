"""Motion blur: sub-frame kinematics, and the blurred render against an analytic box-blurred oracle."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from checkerpose import Camera, Pose, Target
from checkerpose.render import CheckerScene, RenderSettings
from checkerpose.render.motion import MotionBlur, render_motion_blur
from checkerpose.render.oracle import oracle_image, target_polygons
from checkerpose.rotations import matrix_from_rotation_vector

CAMERA = Camera(300.0, 300.0, 79.5, 59.5, 160, 120)
TARGET = Target(7, 6, 12.0, 6.0)
SPP = 16


def test_subframes_are_at_the_midpoints_of_the_exposure_about_the_mid_exposure_pose():
    motion = MotionBlur(
        velocity_mm_s=(100.0, -50.0, 20.0), angular_deg_s=(30.0, -10.0, 45.0), exposure_ms=8.0, subframes=4
    )
    np.testing.assert_allclose(motion.subframe_times_s(), [-0.003, -0.001, 0.001, 0.003], rtol=0, atol=1e-15)
    mid = Pose(matrix_from_rotation_vector([0.2, -0.1, 0.3]), [5.0, -4.0, 300.0])
    for tau, pose in zip(motion.subframe_times_s(), motion.subframe_poses(mid), strict=True):
        turn, _ = cv2.Rodrigues(np.radians([30.0, -10.0, 45.0]) * tau)
        np.testing.assert_allclose(pose.R, turn @ mid.R, atol=1e-14)
        np.testing.assert_allclose(pose.t, mid.t + np.array([100.0, -50.0, 20.0]) * tau, atol=1e-12)
    # a point of the target moves rigidly about the target's origin
    first, last = motion.pose_at(mid, -0.004), motion.pose_at(mid, 0.004)
    point = np.array([[30.0, -20.0]])
    assert np.isclose(
        np.linalg.norm(first.apply(point) - first.t), np.linalg.norm(last.apply(point) - last.t), rtol=0, atol=1e-12
    )


def test_rotation_about_the_optical_axis_moves_a_corner_along_an_arc_of_the_analytic_length():
    omega_deg_s, exposure_ms, k = 90.0, 20.0, 8  # 1.8° in all
    motion = MotionBlur(angular_deg_s=(0.0, 0.0, omega_deg_s), exposure_ms=exposure_ms, subframes=k)
    mid = Pose(np.eye(3), [0.0, 0.0, 300.0])  # the target's origin on the optical axis
    corner = TARGET.corners()[:1]
    track = np.array([CAMERA.project(pose.apply(corner))[0] for pose in motion.subframe_poses(mid)])
    centred = track - [CAMERA.cx, CAMERA.cy]
    radius = np.hypot(*(CAMERA.project(mid.apply(corner))[0] - [CAMERA.cx, CAMERA.cy]))
    np.testing.assert_allclose(np.hypot(centred[:, 0], centred[:, 1]), radius, rtol=1e-12)  # on the circle
    angles = np.unwrap(np.arctan2(centred[:, 1], centred[:, 0]))
    sweep = np.radians(omega_deg_s) * exposure_ms / 1000.0
    # the sub-frames span (K − 1)/K of the exposure, in equal steps; the whole exposure sweeps ρ·ω·T
    np.testing.assert_allclose(radius * (angles[-1] - angles[0]), radius * sweep * (k - 1) / k, rtol=1e-12)
    np.testing.assert_allclose(np.diff(angles), sweep / k, rtol=1e-12)
    assert np.isclose(
        motion.largest_step_px(CAMERA, TARGET, mid),
        2 * np.hypot(*TARGET.size_mm) / 2 * 300 / 300 * np.sin(sweep / k / 2),
    )


def test_a_still_target_gives_the_static_render_bit_for_bit():
    scene = CheckerScene(CAMERA, TARGET, RenderSettings(spp=SPP))
    pose = Pose(np.eye(3), [0.37, -0.21, 300.0])
    still = MotionBlur(exposure_ms=30.0, subframes=8)
    np.testing.assert_array_equal(render_motion_blur(scene, still, pose, seed=5), scene.render(pose, seed=5))


def _box_blurred_oracle(camera, pose, length_px, settings, texels_per_square):
    """The exact image of a fronto-parallel board (R = I) moving along +x by ``length_px`` during the exposure.

    Every region is an axis-aligned rectangle [x0, x1] × [y0, y1] (pixels). The pixel (i, j) covers it by
    ovl_y · ovl_x(s) at a shift s, and ovl_x(s), the overlap of [x0 + s, x1 + s] with [i − ½, i + ½], is the
    sum of ramps R(x1 + s − i + ½) − R(x1 + s − i − ½) − R(x0 + s − i + ½) + R(x0 + s − i − ½), R(x) = max(x, 0);
    its mean over s ∈ [−L/2, L/2] is exact through Q(x) = R(x)²/2: (Q(x + L/2) − Q(x − L/2)) / L per ramp.
    """
    quads, texel_values = target_polygons(TARGET, texels_per_square)
    dark, white, background = settings
    values = np.where(texel_values > 0.5, white, dark)
    x0 = camera.fx * (quads[:, 0, 0] + pose.t[0]) / pose.t[2] + camera.cx
    x1 = camera.fx * (quads[:, 1, 0] + pose.t[0]) / pose.t[2] + camera.cx
    y0 = camera.fy * (quads[:, 0, 1] + pose.t[1]) / pose.t[2] + camera.cy
    y1 = camera.fy * (quads[:, 2, 1] + pose.t[1]) / pose.t[2] + camera.cy
    i = np.arange(camera.width, dtype=np.float64)[:, None]
    j = np.arange(camera.height, dtype=np.float64)[:, None]

    def q(x):
        return np.maximum(x, 0.0) ** 2 / 2

    def mean_ramp(x):
        return (q(x + length_px / 2) - q(x - length_px / 2)) / length_px

    ovl_x = mean_ramp(x1 - i + 0.5) - mean_ramp(x1 - i - 0.5) - mean_ramp(x0 - i + 0.5) + mean_ramp(x0 - i - 0.5)
    ovl_y = np.clip(np.minimum(y1, j + 0.5) - np.maximum(y0, j - 0.5), 0.0, None)  # (H, P), (W, P)
    covered = ovl_y @ ovl_x.T
    return (ovl_y * values) @ ovl_x.T + background * (1.0 - covered)


def test_translation_parallel_to_the_image_blurs_by_a_box_of_v_t_f_over_z_pixels():
    settings = RenderSettings(spp=SPP)
    scene = CheckerScene(CAMERA, TARGET, settings)
    pose = Pose(np.eye(3), [0.37, -0.21, 300.0])
    k, exposure_ms, velocity = 16, 10.0, 450.0
    length_px = velocity * exposure_ms / 1000.0 * CAMERA.fx / pose.t[2]  # 4.5 px
    motion = MotionBlur(velocity_mm_s=(velocity, 0.0, 0.0), exposure_ms=exposure_ms, subframes=k)
    image = render_motion_blur(scene, motion, pose, seed=9)
    analytic = _box_blurred_oracle(CAMERA, pose, length_px, settings.radiances, scene.texels_per_square)
    # the analytic reference is the static oracle's own image when nothing moves
    static = oracle_image(CAMERA, TARGET, pose, *settings.radiances, scene.texels_per_square)
    np.testing.assert_allclose(
        _box_blurred_oracle(CAMERA, pose, 1e-5, settings.radiances, scene.texels_per_square), static, atol=1e-5
    )
    # the render's expectation is the mean of the sub-frames' exact images; its variance, that of K independent
    # renders of spp samples each (an i.i.d. bound, which stratification only lowers)
    subframes = [
        oracle_image(CAMERA, TARGET, p, *settings.radiances, scene.texels_per_square)
        for p in motion.subframe_poses(pose)
    ]
    squares = [
        oracle_image(CAMERA, TARGET, p, *np.square(settings.radiances), scene.texels_per_square)
        for p in motion.subframe_poses(pose)
    ]
    variance = sum(np.clip(s2 - s1**2, 0, None) for s1, s2 in zip(subframes, squares, strict=True)) / (SPP * k**2)
    # the K sub-frames integrate the shift by the midpoint rule: exact on the pixel value's linear pieces,
    # off by ≤ Δ·h²/8 on a step of width h = L/K holding a kink of slope change Δ; a pixel meets at most
    # one edge across the L + 1 px it sees move by (squares are 12 px), two kinks of |Δ| ≤ the contrast
    contrast = max(settings.radiances) - min(settings.radiances)
    midpoint_bound = 2 * contrast * (length_px / k) ** 2 / 8 / length_px
    assert np.abs(np.mean(subframes, axis=0) - analytic).max() <= midpoint_bound
    mixed = variance > 1e-12
    assert mixed.sum() > 2000
    assert np.abs(image - analytic)[~mixed].max() < 1e-6  # pixels that see one radiance all exposure
    sampling = np.sqrt(variance[mixed]) + contrast / (SPP * k) / 6  # + one sample's worth, as in test_render
    z = (image - np.mean(subframes, axis=0))[mixed] / sampling
    assert np.sqrt(np.mean(z**2)) < 1.0 and np.max(np.abs(z)) < 6.0 and abs(np.mean(z)) < 4.0 / np.sqrt(z.size)
    z_analytic = (image - analytic)[mixed] / (sampling + midpoint_bound)
    assert np.sqrt(np.mean(z_analytic**2)) < 1.0 and np.max(np.abs(z_analytic)) < 6.0
    # … and the test can fail: the still board is far from the blurred render
    assert np.sqrt(np.mean(((image - static)[mixed] / sampling) ** 2)) > 10  # 10× the bound it is held to


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"velocity_mm_s": (1.0, 2.0)}, "expected velocity_mm_s to be three finite numbers"),
        ({"angular_deg_s": (0.0, np.nan, 0.0)}, "expected angular_deg_s to be three finite numbers"),
        ({"exposure_ms": 0.0}, "expected exposure_ms to be a positive finite number ≤ 1e+06 (ms), found 0.0"),
        ({"exposure_ms": 1e300}, "expected exposure_ms to be a positive finite number ≤ 1e+06 (ms), found 1e+300"),
        ({"subframes": 0}, "expected subframes to be an integer in [1, 1024], found 0"),
        ({"subframes": 2.5}, "expected subframes to be an integer in [1, 1024], found 2.5"),
    ],
)
def test_bad_motion_names_the_field(fields, message):
    with pytest.raises(ValueError) as error:
        MotionBlur(**fields)
    assert message in str(error.value)


def test_photograph_records_the_motion_and_refuses_a_subframe_out_of_view(tmp_path):
    from checkerpose.render.output import photograph
    from checkerpose.render.sensor import SensorModel

    scene = CheckerScene(CAMERA, TARGET, RenderSettings(spp=4))
    pose = Pose(np.eye(3), [0.0, 0.0, 300.0])
    motion = MotionBlur(velocity_mm_s=(100.0, 0.0, 0.0), exposure_ms=5.0, subframes=2)
    truth = photograph(scene, pose, SensorModel(), seed=1, out_dir=tmp_path, item_id="m", motion=motion)
    assert truth["motion"] == {
        "velocity_mm_s": [100.0, 0.0, 0.0],
        "angular_deg_s": [0.0, 0.0, 0.0],
        "exposure_ms": 5.0,
        "subframes": 2,
        "truth": "pose at mid-exposure",
    }
    assert truth["t"] == [0.0, 0.0, 300.0]
    away = MotionBlur(velocity_mm_s=(1e6, 0.0, 0.0), exposure_ms=5.0, subframes=2)
    # the sub-frames are at τ = ∓1.25 ms: the first is 1 250 mm to the left, out of the view
    with pytest.raises(ValueError, match=r"^at sub-frame 1 of 2 \(τ = -1\.25 ms from mid-exposure, exposure_ms = 5, "):
        photograph(scene, pose, SensorModel(), seed=1, out_dir=tmp_path, item_id="gone", motion=away)
    with pytest.raises(ValueError, match="expected the target inside the 160×120 view"):
        photograph(scene, pose, SensorModel(), seed=1, out_dir=tmp_path, item_id="gone", motion=away)
    assert not list(tmp_path.glob("gone*"))
