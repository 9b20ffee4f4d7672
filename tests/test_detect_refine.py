"""The detectors' refinement: the blurred X-junction fit on the full bit depth (checkerpose.detect._refine).

References, each independent of the code under test: the renderer's exact projection of the target
corners (the truth), cv2.cornerSubPix on 8 bits from the same search (what classic reported before),
the exact analytic image of render/oracle.py (no sampling, no quantisation), the model written
out with scipy's erf and fitted by scipy's least squares, the true block sides (lines through the true
neighbouring corners), and OpenCV's lens distortion (cv2.undistortPoints, cv2.projectPoints).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter
from scipy.optimize import least_squares
from scipy.special import erf

from checkerpose import Camera, Pose, Target
from checkerpose.detect import DETECTORS, oriented_detection
from checkerpose.detect._detection import as_grey8, as_grey_float
from checkerpose.detect._refine import REFUSALS, refine_xcorners
from checkerpose.detect._subpix import corner_spacing, refine_corners
from checkerpose.detect._verify import grid_frame, grid_indices
from checkerpose.detect._xcorner import fit_xcorners
from checkerpose.eval.config import load
from checkerpose.eval.sampling import item_pose
from checkerpose.projection import project
from checkerpose.render import CheckerScene, RenderSettings
from checkerpose.render.oracle import oracle_image
from checkerpose.render.sensor import SensorModel
from checkerpose.render.texture import target_texture, texels_per_square

#: The built-in detectors, whose corners are our X-junction fit (a peer's keep the peer's own positions).
BUILT_IN = ["classic", "sb", "skimage"]

#: The shipped presets, three poses each (their own seeds: ``item_pose``).
PRESETS = ("small", "horn1999")
ITEMS = (0, 1, 2)
#: The renders' own accuracy: at 121 spp the render agrees with the exact oracle to 0.01 px RMS in corner
#: position (RenderSettings.spp, bench/bench_render.py). A refinement that reaches the truth to within it
#: is as exact as these renders can show; the bound is the renderer's, not what the fit happened to give.
RENDER_ACCURACY_PX = 0.01
SPP = 121
_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_NORMALIZE_IMAGE


def _rms(errors: list[np.ndarray]) -> float:
    return float(np.sqrt(np.mean(np.sum(np.concatenate(errors) ** 2, axis=1))))


def _cornersubpix_8bit(image: np.ndarray, target: Target) -> np.ndarray:
    """What classic reported before its refinement: the search's corners refined by cornerSubPix on 8 bits."""
    grey = as_grey8(image)
    found, corners = cv2.findChessboardCorners(cv2.GaussianBlur(grey, (0, 0), 1.5), target.pattern, flags=_FLAGS)
    assert found
    return refine_corners(grey, corners, corner_spacing(corners, target.pattern)).astype(np.float64)


def _nearest(points: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Each true corner's nearest point (the search's grid order is not the target's), px."""
    return points[np.argmin(np.linalg.norm(truth[:, None] - points[None], axis=2), axis=1)]


@pytest.fixture(scope="module")
def renders():
    """{preset: [(radiance, target, truth)]} of ITEMS at 121 spp, rendered once."""
    out = {}
    for preset in PRESETS:
        config = load("dataset", preset)
        scene = CheckerScene(config.camera, config.target, RenderSettings(spp=SPP))
        out[preset] = [
            (
                scene.render(item_pose(config, index), seed=index),
                config.target,
                project(config.target.corners(), item_pose(config, index), config.camera),
            )
            for index in ITEMS
        ]
    return out


@pytest.mark.parametrize("name", BUILT_IN)
@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("sensor_name", ["clean", "preset"])
def test_refined_corners_reach_the_renders_accuracy(renders, name, preset, sensor_name):
    """Noise-free 16-bit photographs and the preset's own sensor (noise, 1 px blur, 8 or 12 bits): every
    detector's corners are within the renders' accuracy of the truth (RMS), and closer than cornerSubPix on 8
    bits from classic's search (what classic reported before)."""
    config = load("dataset", preset)
    sensor = SensorModel(bits=16) if sensor_name == "clean" else config.sensor
    ours, before = [], []
    for index, (radiance, target, truth) in zip(ITEMS, renders[preset]):
        image = sensor.apply(radiance, index) << (16 - sensor.bits)  # as the datasets' 16-bit PNGs store it
        detection = DETECTORS[name](image, target)
        assert detection.status == "ok", detection.reason
        ours.append(detection.corners - truth)
        before.append(_nearest(_cornersubpix_8bit(image, target), truth) - truth)
    assert _rms(ours) <= RENDER_ACCURACY_PX, (_rms(ours), _rms(before))
    assert _rms(ours) < _rms(before), (_rms(ours), _rms(before))


def test_the_refinement_uses_the_bits_that_8_bits_drop():
    """The exact analytic image of a dim, low-contrast board (radiance 0.40 and 0.45: 13 steps of 8 bits
    between its squares) blurred by a 1 px PSF, noise-free: at 16 bits the refined corners are those of the
    unquantised float image (16-bit steps move no corner by a thousandth of a pixel), and closer to the
    truth by more than half than from the 8-bit image, whose steps the fit cannot see through."""
    config = load("dataset", "horn1999")
    k = texels_per_square(config.target)
    errors: dict[str, list[np.ndarray]] = {"float": [], "16": [], "8": []}
    for index in ITEMS:
        pose = item_pose(config, index)
        truth = project(config.target.corners(), pose, config.camera)
        exact = oracle_image(config.camera, config.target, pose, 0.40, 0.45, 0.2, k)
        unquantised = gaussian_filter(exact, 1.0, mode="nearest")  # the PSF, as SensorModel applies it
        images = {
            "float": unquantised,
            "16": SensorModel(blur_sigma_px=1.0, bits=16).apply(exact, 0),
            "8": SensorModel(blur_sigma_px=1.0, bits=8).apply(exact, 0).astype(np.uint8),
        }
        for name, image in images.items():
            detection = DETECTORS["classic"](image, config.target)
            assert detection.status in ("ok", "partial"), (name, detection.reason)
            found = detection.found
            assert found.sum() >= 0.9 * len(truth), (name, detection.reason)
            errors[name].append(detection.corners[found] - truth[found])
    rms = {name: _rms(value) for name, value in errors.items()}
    assert abs(rms["16"] - rms["float"]) <= 1e-3, rms
    assert rms["16"] <= RENDER_ACCURACY_PX, rms
    assert rms["16"] < 0.5 * rms["8"], rms


def _model(params: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The blurred crossing of two lines with a linear ramp (detect/_xcorner.py's model), with scipy's erf."""
    cx, cy, angle1, angle2, log_sigma, a, b, gx, gy = params
    scale = np.sqrt(2.0) * np.exp(log_sigma)
    t1 = (-np.sin(angle1) * (x - cx) + np.cos(angle1) * (y - cy)) / scale
    t2 = (-np.sin(angle2) * (x - cx) + np.cos(angle2) * (y - cy)) / scale
    return a + b * erf(t1) * erf(t2) + gx * x + gy * y


def _residuals(params: np.ndarray, x: np.ndarray, y: np.ndarray, observed: np.ndarray) -> np.ndarray:
    return _model(params, x, y) - observed


@pytest.mark.parametrize("name", BUILT_IN)
def test_the_corners_are_the_least_squares_fit_of_the_model_on_their_window(renders, name):
    """The fit written out here with scipy (least_squares, Levenberg–Marquardt, from 0.3 px and 5° off) on the
    pixels of the window the refinement reports (a disc of its radius about the corner's pixel) lands on the
    detector's corner to 2·10⁻³ px: every detector reports the model's least-squares optimum on the full-depth
    image."""
    config = load("dataset", "horn1999")
    radiance, target, _ = renders["horn1999"][0]
    image16 = config.sensor.apply(radiance, 0) << (16 - config.sensor.bits)
    detection = DETECTORS[name](image16, target)
    assert detection.status == "ok", detection.reason
    image = as_grey_float(image16)
    # the window: the refinement's own radius (its geometry is tested by the accuracy above)
    refinement = refine_xcorners(image, detection.corners, target)
    H, _ = cv2.findHomography(grid_indices(target.pattern), detection.corners)
    directions, _ = grid_frame(H, grid_indices(target.pattern))
    fraction = detection.corners - np.floor(detection.corners)
    clear = np.flatnonzero(np.all(np.abs(fraction - 0.5) > 0.05, axis=1))  # its pixel is not in doubt
    for k in clear[:: max(1, len(clear) // 6)]:
        centre = np.rint(detection.corners[k])
        reach = int(np.ceil(refinement.radius[k]))
        oy, ox = np.mgrid[-reach : reach + 1, -reach : reach + 1]
        disc = np.hypot(ox, oy) <= refinement.radius[k]
        x, y = (centre[0] + ox[disc]).astype(int), (centre[1] + oy[disc]).astype(int)
        observed = image[y, x]
        angles = np.arctan2(directions[k, :, 1], directions[k, :, 0]) + np.radians(5.0)
        contrast = 0.5 * np.ptp(observed)
        fits = [  # either colour order, the better fit kept
            least_squares(
                _residuals,
                [*(detection.corners[k] + [0.3, -0.3]), *angles, 0.0, observed.mean(), sign * contrast, 0.0, 0.0],
                method="lm",
                args=(x, y, observed),
            )
            for sign in (1.0, -1.0)
        ]
        best = min(fits, key=lambda fit: fit.cost)
        assert np.linalg.norm(best.x[:2] - detection.corners[k]) <= 2e-3, (k, best.x[:2], detection.corners[k])


CAMERA = Camera(800.0, 800.0, 319.5, 239.5, 640, 480)
TARGET = Target(9, 8, 20.0, 20.0)


@pytest.fixture(scope="module")
def photo():
    """A 16-bit photograph (low noise, 1 px blur) of the small preset's board, and its true corners."""
    pose = Pose.from_rvec([0.3, -0.2, 0.4], [3.0, -2.0, 650.0])
    scene = CheckerScene(CAMERA, TARGET, RenderSettings(spp=SPP))
    image = SensorModel.from_names("low", 1.0).apply(scene.render(pose, seed=2), 0)
    return as_grey_float(image), project(TARGET.corners(), pose, CAMERA)


def test_a_corner_the_search_misplaced_is_not_found_though_the_fit_finds_the_true_one(photo):
    """One start planted 1.2 px off its corner: the fit lands on the true corner, but it and the search disagree
    by more than 0.5 px and which is wrong cannot be told, so the corner is not found, with its reason; the
    others are refined onto the truth."""
    image, truth = photo
    start = truth.copy()
    start[20] += [1.0, -0.7]
    refinement = refine_xcorners(image, start, TARGET)
    moved = REFUSALS[3]
    assert np.flatnonzero(refinement.refused[moved]).tolist() == [20]
    assert np.all(np.isnan(refinement.corners[20]))
    errors = np.linalg.norm(refinement.corners - truth, axis=1)
    assert np.nanmax(errors) < 0.05
    detection = oriented_detection(image, start, TARGET, "planted", refine_xcorners)
    assert detection.status == "partial" and not detection.found[20] and detection.found.sum() == len(truth) - 1
    assert f"1 {moved}" in detection.reason


def test_a_fit_that_does_not_converge_reports_no_corner(photo, monkeypatch):
    """With one Levenberg–Marquardt step allowed no fit converges: not one corner is reported, and the reason
    says why (never the unconverged positions)."""
    import checkerpose.detect._refine as refine_module

    image, truth = photo
    monkeypatch.setattr(refine_module, "REFINE_ITERATIONS", 1)
    start = truth + np.random.default_rng(0).normal(0.0, 0.1, truth.shape)
    detection = oriented_detection(image, start, TARGET, "classic", refine_module.refine_xcorners)
    assert detection.status == "not_found" and not detection.found.any()
    assert f"{len(truth)} {REFUSALS[1]}" in detection.reason


def test_a_window_cut_by_the_image_edge_is_refused(photo):
    """The photograph cropped through its leftmost corner: that junction's blurred core is not inside the
    image, and it is refused (only corners that close to the edge are); the rest are refined."""
    image, truth = photo
    leftmost = int(np.argmin(truth[:, 0]))
    left = int(np.rint(truth[leftmost, 0]))
    cropped = image[:, left:]
    start = truth - [left, 0.0]
    refinement = refine_xcorners(cropped, start, TARGET)
    cut = refinement.refused[REFUSALS[2]]
    assert cut[leftmost] and np.all(start[cut, 0] < 5.0), start[cut]  # 3 σ + 1 px of a 1 px blur
    kept = np.all(np.isfinite(refinement.corners), axis=1)
    assert kept.sum() == len(truth) - cut.sum()
    assert np.max(np.linalg.norm(refinement.corners[kept] - start[kept], axis=1)) < 0.05


def test_a_board_too_small_for_a_window_is_refused():
    """A board 4 m away (5 px squares): its 2×2 blocks leave no window of 3 px radius, every corner is refused."""
    pose = Pose.from_rvec([0.1, -0.1, 0.2], [0.0, 0.0, 4000.0])
    exact = oracle_image(CAMERA, TARGET, pose, 0.05, 0.85, 0.2, texels_per_square(TARGET))
    truth = project(TARGET.corners(), pose, CAMERA)
    refinement = refine_xcorners(exact, truth, TARGET)
    assert refinement.refused[REFUSALS[0]].all()
    assert np.all(np.isnan(refinement.corners))


@pytest.mark.parametrize("fill", ["black", "noise"])
def test_a_junction_painted_out_is_refused_as_not_converged(photo, fill):
    """One corner's surroundings painted over (a disc of 20 px, wider than its windows): black, where every
    residual is exactly zero and no step lowers the cost, or pure noise. Its fit stalls, and the corner is
    refused as not converged (before, rejected steps, shrunk by the damping, counted as convergence, and the
    black corner was reported where it had been started)."""
    image, truth = photo
    painted = image.copy()
    yy, xx = np.mgrid[: image.shape[0], : image.shape[1]]
    disc = np.hypot(xx - truth[20, 0], yy - truth[20, 1]) <= 20.0
    painted[disc] = 0.0 if fill == "black" else np.random.default_rng(0).normal(0.5, 0.1, disc.sum())
    refinement = refine_xcorners(painted, truth, TARGET)
    assert refinement.refused[REFUSALS[1]][20]
    assert np.all(np.isnan(refinement.corners[20]))


def test_a_flat_patch_is_no_junction_for_a_plugin_either(photo):
    """A plugin's corners (no refinement) verified on an image with one corner painted flat black: the
    verification's own fit finds contrast 0 at residual 0 there, which is no X-junction — the corner is
    not found; corners whose windows (at most 16 px) cannot reach the 20 px disc are found."""
    image, truth = photo
    painted = image.copy()
    yy, xx = np.mgrid[: image.shape[0], : image.shape[1]]
    painted[np.hypot(xx - truth[20, 0], yy - truth[20, 1]) <= 20.0] = 0.0
    detection = oriented_detection(painted, truth.copy(), TARGET, "plugin")
    assert not detection.found[20]
    far = np.hypot(*(truth - truth[20]).T) > 20.0 + 16.0 + 2.0
    assert detection.found[far].all()


def test_a_stalled_fit_leaves_unconverged():
    """A window with nothing to fit (black: the fit's start is exact, every step is rejected): the damping
    passes its bound before the iteration budget is spent, and the fit is not converged."""
    fit = fit_xcorners(np.zeros((40, 40)), np.array([[20.2, 19.7]]), 20.0 * np.eye(2)[None], np.array([10.0]), 30)
    assert not fit.converged[0]
    assert fit.iterations[0] < 30


def _distance_to_block_sides(truth: np.ndarray, pattern: tuple[int, int], k: int, point: np.ndarray) -> float:
    """From a point to the nearest outer side of interior corner k's 2×2 block, the sides being the lines
    through the true neighbouring corners (a pinhole keeps the grid lines straight), px."""
    cols, _ = pattern
    i, j = k % cols, k // cols

    def at(a: int, b: int) -> np.ndarray:
        return truth[b * cols + a]

    sides = [
        (at(i - 1, j - 1), at(i - 1, j + 1)),
        (at(i + 1, j - 1), at(i + 1, j + 1)),
        (at(i - 1, j - 1), at(i + 1, j - 1)),
        (at(i - 1, j + 1), at(i + 1, j + 1)),
    ]
    return min(abs((q - p)[0] * (point - p)[1] - (q - p)[1] * (point - p)[0]) / np.linalg.norm(q - p) for p, q in sides)


def test_the_final_window_stays_in_the_block_when_the_first_fit_moves():
    """A steep view (75°, f = 400 px, 150 mm, the exact image blurred by 1 px) where the junction lies 2.5 px
    off the middle of its block, the search's corner planted 2.5 px away towards the middle: the first fit
    moves onto the junction, and the final disc about it keeps a pixel's margin inside the block's true
    sides (sized from the search's corner, its radius reached past a side)."""
    camera = Camera(400.0, 400.0, 319.5, 239.5, 640, 480)
    pose = Pose.from_rvec(np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0) * np.radians(75.0), [0.0, 0.0, 150.0])
    exact = oracle_image(camera, TARGET, pose, 0.05, 0.85, 0.2, texels_per_square(TARGET))
    image = gaussian_filter(exact, 1.0, mode="nearest")
    truth = project(TARGET.corners(), pose, camera)
    k = 27
    around = truth[k] + 2.5 * np.column_stack([np.cos(angles := np.linspace(0, 2 * np.pi, 48)), np.sin(angles)])
    distances = [_distance_to_block_sides(truth, TARGET.pattern, k, point) for point in around]
    start = truth.copy()
    start[k] = around[int(np.argmax(distances))]
    assert max(distances) > _distance_to_block_sides(truth, TARGET.pattern, k, truth[k]) + 2.0  # the planted case
    refinement = refine_xcorners(image, start, TARGET)
    assert refinement.radius[k] <= _distance_to_block_sides(truth, TARGET.pattern, k, truth[k]) - 1.0


def _distorted_render(camera_matrix: np.ndarray, distortion: np.ndarray, rvec: np.ndarray, tvec: np.ndarray):
    """The target through OpenCV's radial distortion (each of 2 × 2 samples per pixel traced back by
    cv2.undistortPoints onto the board's plane), blurred by a 1 px PSF, as a 16-bit image (640 × 480).

    2 × 2 samples: classic's corners are 0.16 px from the truth at most on it (0.12 px at 4 × 4, 0.15 px at
    3 × 3), far inside the test's 1 px; each sample is a cv2.undistortPoints of every pixel, the test's cost."""
    width, height, samples = 640, 480, 2
    texture, texel = target_texture(TARGET, 4)
    board_w, board_h = TARGET.size_mm
    R = cv2.Rodrigues(rvec)[0]
    image = np.zeros((height, width))
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    for dy in (np.arange(samples) + 0.5) / samples - 0.5:
        for dx in (np.arange(samples) + 0.5) / samples - 0.5:
            u, v = np.meshgrid(np.arange(width) + dx, np.arange(height) + dy)
            pixels = np.column_stack([u.ravel(), v.ravel()]).reshape(-1, 1, 2)
            normalised = cv2.undistortPoints(pixels, camera_matrix, distortion, None, None, None, criteria)
            ray = np.column_stack([normalised.reshape(-1, 2), np.ones(u.size)])
            depth = (R[:, 2] @ tvec) / (ray @ R[:, 2])
            board = (depth[:, None] * ray - tvec) @ R  # Rᵀ (λ ray − t): the board's frame, mm
            col = np.floor((board[:, 0] + board_w / 2) / texel).astype(int)
            row = np.floor((board[:, 1] + board_h / 2) / texel).astype(int)
            on = (col >= 0) & (col < texture.shape[1]) & (row >= 0) & (row < texture.shape[0]) & (depth > 0)
            value = np.full(u.size, 0.2)
            value[on] = 0.05 + 0.8 * texture[row[on], col[on]]
            image += value.reshape(height, width)
    image = gaussian_filter(image / samples**2, 1.0, mode="nearest")
    return np.round(image * 65535).astype(np.uint16)


def test_corners_under_strong_lens_distortion_stay_within_a_pixel():
    """The model assumes straight block sides (a pinhole); through a strong barrel distortion (f = 400 px,
    k₁ = −0.4, k₂ = 0.08, the board 160 mm away, filling the image's middle) its sides curve, and every corner
    is still found within the suite's 1 px of the truth (cv2.projectPoints through the same distortion)."""
    camera_matrix = np.array([[400.0, 0.0, 319.5], [0.0, 400.0, 239.5], [0.0, 0.0, 1.0]])
    distortion = np.array([-0.4, 0.08, 0.0, 0.0, 0.0])
    rvec, tvec = np.array([0.25, -0.2, 0.1]), np.array([5.0, -3.0, 160.0])
    image = _distorted_render(camera_matrix, distortion, rvec, tvec)
    truth = cv2.projectPoints(TARGET.corners(), rvec, tvec, camera_matrix, distortion)[0].reshape(-1, 2)
    detection = DETECTORS["classic"](image, TARGET)
    assert detection.status == "ok", detection.reason
    assert np.max(np.linalg.norm(detection.corners - truth, axis=1)) < 1.0
