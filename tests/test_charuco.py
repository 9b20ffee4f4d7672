"""The ChArUco target: its texture against OpenCV's own board image, and the ``charuco`` detector on renders.

The texture's reference is ``cv2.aruco.CharucoBoard.generateImage`` drawn at the same texel size (one
pixel a texel), and the corner ids' reference is OpenCV's ``getChessboardCorners``. The detector's
reference is the exact projection of the target's corners (``checkerpose.projection.project``, the
truth the renderer writes), and for a board partly out of frame the exact image of each corner's two
markers.

Tolerances. The renders are 320 × 240 px at SPP = 16 samples per pixel with the realism preset's sensor
(noise "low": full well 20 000 e⁻, 5 e⁻ read noise; blur σ_b = 0.7 px). The budget of a fitted corner's error
(:func:`_error_budget_px`) adds in quadrature

* the render's own error in corner position, 0.01 px RMS at 121 spp (RenderSettings) and as 1/√spp below:
  0.01 · √(121 / 16) ≈ 0.028 px;
* the noise: a blurred edge of contrast Δ (white − black) under white noise σ_n fixes its position to
  σ_n · √(2 √π σ_b) / (Δ √L) over a length L (the Fisher information of an erf edge); with σ_n = 1/√20 000
  at white (the shot noise dominates the read noise), Δ = 0.8 and L = 12 px (the two lines across the
  smallest window's 3 px radius), ≈ 0.003 px;
* the model's bias: the blurred X-junction model is exact for a Gaussian PSF but does not integrate over the
  pixel's area; at σ_b ≥ 0.5 px the area's width (1/√12 px) only widens the fitted σ (measured at 64 spp,
  no noise: 0.021 px RMS, within the render's 0.014 px there). At σ_b = 0 with axis-aligned edges the bias
  reaches 0.2 px even noise-free (the detector's docstring): the tests stay clear of it.

With σ the total, a corner's error is Rayleigh with σ / √2 per axis: every one of N = 24 within
σ / √2 · √(2 ln(N / p)) at a chance p = 10⁻³ of any beyond (MAX_ERROR_PX ≈ 0.09 px), and their RMS within
2 σ (RMS_TOLERANCE_PX ≈ 0.06 px; an RMS of 24 such errors exceeds that with a negligible chance). A corner the
fit could not place keeps OpenCV's cornerSubPix, within about 0.2 px; a corner labelled with a neighbour's id
would be a corner spacing (≥ 20 px here) away: ID_TOLERANCE_PX = 0.5 px bounds those and separates the two.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np
import pytest
from _detect_helpers import found_corner_errors

from checkerpose import Camera, Pose, Target
from checkerpose.detect import DETECTORS, detectors_for, get_detector
from checkerpose.detect.charuco import MIN_CORNERS, charuco, charuco_refinement
from checkerpose.projection import project
from checkerpose.render import CheckerScene, RenderSettings
from checkerpose.render.sensor import SensorModel
from checkerpose.render.texture import target_texture, texels_per_square, texture_shape
from checkerpose.visibility import Occluder, visible_corners

CAMERA = Camera(400.0, 400.0, 159.5, 119.5, 320, 240)
#: 7 × 5 squares (both odd: a symmetric checker, but the markers tell a ChArUco board's turns apart), markers
#: of 0.6 of a square: 6 mm of white between a marker and its square's side.
TARGET = Target(7, 5, 30.0, 7.5, kind="charuco", marker_mm=18.0, dictionary="DICT_4X4_50")
#: The realism preset's sensor: noise "low", blur σ 0.7 px (the presets use 0.7 and 1.0 px).
SENSOR = SensorModel.from_names("low", 0.7)
SPP = 16


def _error_budget_px(spp: int, sensor: SensorModel, contrast: float, edge_length_px: float) -> float:
    """σ of a fitted corner's error, px (module docstring): the render's, the noise's, in quadrature."""
    render = 0.01 * np.sqrt(121.0 / spp)
    noise = (1.0 / np.sqrt(sensor.full_well_e)) * np.sqrt(2.0 * np.sqrt(np.pi) * sensor.blur_sigma_px)
    return float(np.hypot(render, noise / (contrast * np.sqrt(edge_length_px))))


#: σ of a fitted corner's error (module docstring: contrast 0.85 − 0.05, two lines across a 3 px radius).
ERROR_SIGMA_PX = _error_budget_px(SPP, SENSOR, 0.8, 12.0)
#: Every fitted corner within this of its truth, px (Rayleigh, N = 24, a chance of 10⁻³ of any beyond) …
MAX_ERROR_PX = ERROR_SIGMA_PX / np.sqrt(2.0) * np.sqrt(2.0 * np.log(24 / 1e-3))
#: … and their RMS within this, px.
RMS_TOLERANCE_PX = 2.0 * ERROR_SIGMA_PX
#: A corner labelled with another's id would be a corner spacing away (≥ 20 px here).
ID_TOLERANCE_PX = 0.5

BOARDS = [
    # squares_x, squares_y, square_mm, marker_mm, margin_mm, dictionary, the smallest k (derived by hand)
    (5, 4, 30.0, 22.5, 7.5, "DICT_4X4_50", 8),  # margin 1/4, offset 1/8, cell 22.5/6 = 1/8 of a square
    (7, 7, 20.0, 14.0, 0.0, "DICT_5X5_100", 20),  # offset 3/20, cell 2/20
    (6, 8, 40.0, 28.0, 10.0, "DICT_6X6_250", 80),  # margin 1/4, offset 3/20, cell 3.5/40 = 7/80
    (9, 6, 28.0, 20.0, 4.0, "DICT_ARUCO_ORIGINAL", 49),  # margin 1/7, offset 1/7, cell 20/7/28 = 5/49
    (4, 4, 22.0, 18.0, 0.0, "DICT_7X7_50", 11),  # offset 2/22, cell 2/22
]


def _opencv_board(target: Target) -> cv2.aruco.CharucoBoard:
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, target.dictionary))
    return cv2.aruco.CharucoBoard((target.squares_x, target.squares_y), target.square_mm, target.marker_mm, dictionary)


@pytest.mark.parametrize(("sx", "sy", "square", "marker", "margin", "dictionary", "k"), BOARDS)
def test_the_texture_is_opencvs_board_image_texel_for_texel(sx, sy, square, marker, margin, dictionary, k):
    target = Target(sx, sy, square, margin, kind="charuco", marker_mm=marker, dictionary=dictionary)
    assert texels_per_square(target) == k
    texture, texel_mm = target_texture(target)
    assert texel_mm == pytest.approx(square / k)
    margin_px = round(margin / square * k)
    rows, cols = sy * k + 2 * margin_px, sx * k + 2 * margin_px
    assert texture.shape == texture_shape(target) == (rows, cols)
    reference = _opencv_board(target).generateImage((cols, rows), marginSize=margin_px, borderBits=1)
    assert np.array_equal(texture, reference / 255.0), int(np.sum(texture != reference / 255.0))
    # a multiple of k draws the same board, each texel a block
    double, _ = target_texture(target, 2 * k)
    assert np.array_equal(double, np.kron(texture, np.ones((2, 2), np.float32)))


@pytest.mark.parametrize(("sx", "sy", "square", "marker", "margin", "dictionary", "k"), BOARDS)
def test_opencvs_corner_ids_are_the_indices_of_target_corners(sx, sy, square, marker, margin, dictionary, k):
    target = Target(sx, sy, square, margin, kind="charuco", marker_mm=marker, dictionary=dictionary)
    board = _opencv_board(target)
    assert not board.getLegacyPattern()
    # OpenCV's board frame: origin at the top-left of the squares, x right, y down (Target's axes)
    opencv = np.asarray(board.getChessboardCorners(), np.float64) - [sx * square / 2, sy * square / 2, 0.0]
    assert np.allclose(opencv, target.corners(), atol=1e-4)


def test_a_board_whose_lengths_are_no_whole_texels_is_refused_naming_them():
    odd = Target(5, 4, 30.0, 0.0, kind="charuco", marker_mm=21.1, dictionary="DICT_4X4_50")
    with pytest.raises(ValueError, match=r"marker's offset .* a marker cell .*marker_mm = 3/4 · square_mm"):
        texels_per_square(odd)
    board = Target(5, 4, 30.0, 7.5, kind="charuco", marker_mm=22.5, dictionary="DICT_4X4_50")  # k = 8
    with pytest.raises(ValueError, match="whole number of texels, found k = 12"):
        target_texture(board, 12)
    with pytest.raises(ValueError, match="whole number of texels, found k = 12"):
        texture_shape(board, 12)


def test_a_checker_texture_has_no_markers():
    checker = Target(5, 4, 30.0, 7.5)
    texture, _ = target_texture(checker)
    assert texels_per_square(checker) == 4 and set(np.unique(texture[1:-1, 1:-1])) == {0.0, 1.0}
    square = texture[1:5, 5:9]  # the second square of the first row: white, and nothing in it
    assert np.all(square == 1.0)


# ----------------------------------------------------------------------------------------------- detection


@pytest.fixture(scope="module")
def scene():
    return CheckerScene(CAMERA, TARGET, RenderSettings(spp=SPP))


def _image(scene, pose: Pose, seed: int) -> np.ndarray:
    return SENSOR.apply(scene.render(pose, seed=seed), seed)


FULL_VIEW = Pose.from_rvec([0.25, -0.2, 2.6], [5.0, -4.0, 450.0])  # turned past a half turn, tilted
#: 160 mm to the right at 420 mm: the board's right part (x > ~8 mm in its frame) is outside the image.
PART_VIEW = Pose.from_rvec([0.1, -0.15, 0.2], [160.0, 10.0, 420.0])


def test_a_board_in_full_view_is_found_with_every_id_at_its_truth(scene):
    image = _image(scene, FULL_VIEW, 1)
    truth = project(TARGET.corners(), FULL_VIEW, CAMERA)
    detection = charuco(image, TARGET)
    assert detection.status == "ok", detection.reason
    assert detection.detector == "charuco" and detection.found.all()
    _check_errors(image, detection, truth)
    # the X-junction fit placed the corners, and closer than OpenCV's cornerSubPix
    refinement = charuco_refinement(image, TARGET)
    errors = found_corner_errors(detection, truth)
    opencv = np.linalg.norm(refinement.opencv - truth, axis=1)
    assert np.sqrt(np.mean(errors**2)) < np.sqrt(np.mean(opencv**2))


def _check_errors(image: np.ndarray, detection, truth: np.ndarray) -> None:
    """The found corners at their truth: the fitted within the budget, OpenCV's kept ones within ID_TOLERANCE_PX."""
    errors = np.full(len(truth), np.nan)
    errors[detection.found] = found_corner_errors(detection, truth)
    fitted = charuco_refinement(image, TARGET).fitted & detection.found
    assert fitted.sum() >= 0.9 * detection.found.sum(), (fitted.sum(), detection.found.sum())
    assert np.max(errors[fitted]) < MAX_ERROR_PX, (np.max(errors[fitted]), MAX_ERROR_PX)
    assert np.sqrt(np.mean(errors[fitted] ** 2)) < RMS_TOLERANCE_PX
    assert np.all(errors[detection.found] < ID_TOLERANCE_PX)


def _in_image(points: np.ndarray, inset_px: float) -> np.ndarray:
    """Whether each point (…, 2) lies at least ``inset_px`` inside the image (pixel centres at integers)."""
    low = -0.5 + inset_px
    return np.all((points >= low) & (points <= np.array([CAMERA.width, CAMERA.height]) - 0.5 - inset_px), axis=-1)


def _markers_in_image(pose: Pose, inset_px: float, card: Occluder | None = None) -> np.ndarray:
    """(N,) whether both markers beside each inner corner lie wholly ``inset_px`` inside the image (exact), and
    (with a ``card``) wholly ``inset_px`` clear of its rectangle."""
    cols, rows = TARGET.pattern
    offset = (TARGET.square_mm - TARGET.marker_mm) / 2
    left, top = -TARGET.squares_x * TARGET.square_mm / 2, -TARGET.squares_y * TARGET.square_mm / 2
    inside = np.ones(cols * rows, bool)
    for index in range(cols * rows):
        c, r = index % cols, index // cols
        for col, row in ((c, r), (c + 1, r), (c, r + 1), (c + 1, r + 1)):  # the squares about corner (c, r)
            if (col + row) % 2 == 0:  # dark: no marker
                continue
            x0, y0 = left + col * TARGET.square_mm + offset, top + row * TARGET.square_mm + offset
            x1, y1 = x0 + TARGET.marker_mm, y0 + TARGET.marker_mm
            quad = np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])
            image = project(quad, pose, CAMERA)
            inside[index] &= bool(np.all(_in_image(image, inset_px)))
            if card is not None:  # the marker's image, a convex quad, wholly to one side of the card's rectangle
                u0, v0, u1, v1 = card.rectangle
                inside[index] &= bool(
                    np.all(image[:, 0] < u0 - inset_px)
                    or np.all(image[:, 0] > u1 + inset_px)
                    or np.all(image[:, 1] < v0 - inset_px)
                    or np.all(image[:, 1] > v1 + inset_px)
                )
    return inside


def test_a_board_partly_out_of_frame_names_the_corners_it_sees(scene):
    image = _image(scene, PART_VIEW, 2)
    truth = project(TARGET.corners(), PART_VIEW, CAMERA)
    in_frame = _in_image(truth, 0.0)
    assert 0 < in_frame.sum() < len(truth) - 4  # the pose really puts part of the board outside
    detection = charuco(image, TARGET)
    assert detection.status == "partial", detection.reason
    assert f"{detection.found.sum()} of {len(truth)} corners found" in detection.reason
    _check_errors(image, detection, truth)
    # what was found is in the frame, and every corner whose two markers are wholly in view is found
    assert not np.any(detection.found & ~in_frame)
    expected = _markers_in_image(PART_VIEW, 2.0)
    assert expected.sum() >= MIN_CORNERS
    assert np.all(detection.found[expected]), np.flatnonzero(expected & ~detection.found)
    assert charuco_refinement(image, TARGET).fitted[detection.found].all()  # the fit runs on a partial set too


def test_a_board_partly_hidden_by_a_card_names_the_corners_it_sees():
    """A card across the middle of the board: nothing found behind it, every corner whose markers are clear found."""
    card = Occluder(145.0, -50.0, 185.0, 300.0, radiance=0.5)  # a vertical strip 40 px wide, the board's middle
    scene = CheckerScene(CAMERA, TARGET, RenderSettings(spp=SPP), occluder_radiance=card.radiance)
    image = SENSOR.apply(scene.render(FULL_VIEW, seed=7, occluder=card), 7)
    truth = project(TARGET.corners(), FULL_VIEW, CAMERA)
    visible = visible_corners(CAMERA, TARGET, FULL_VIEW, card, margin_px=0.0)
    assert 4 < visible.sum() < len(truth) - 4  # the card really hides some corners
    detection = charuco(image, TARGET)
    assert detection.status == "partial", detection.reason
    _check_errors(image, detection, truth)
    assert not np.any(detection.found & ~visible)
    expected = _markers_in_image(FULL_VIEW, 2.0, card)
    assert expected.sum() >= MIN_CORNERS
    assert np.all(detection.found[expected]), np.flatnonzero(expected & ~detection.found)


@pytest.mark.parametrize(("gap_px", "quadrant"), [(1.0, (1, 1)), (1.0, (-1, -1)), (2.0, (-1, 1)), (2.0, (1, -1))])
def test_a_junction_partly_under_a_small_card_is_not_found(gap_px, quadrant):
    """An 8 px card whose nearest corner lies ``gap_px`` from a board corner in u and v (inside its 4 px margin:
    the geometry says not visible) covers part of the junction's window: the fit's residual tells, and the
    corner is not found; the others still are, at their truth."""
    pose = Pose.from_rvec([0.0, 0.0, 0.0], [0.0, 0.0, 450.0])
    truth = project(TARGET.corners(), pose, CAMERA)
    index = 1 * TARGET.pattern[0] + 2  # row 1, column 2: an inner corner of the board's middle
    near = truth[index] + np.asarray(quadrant) * gap_px
    far = near + np.asarray(quadrant) * 8.0
    card = Occluder(*np.minimum(near, far), *np.maximum(near, far), radiance=0.5)
    assert not visible_corners(CAMERA, TARGET, pose, card)[index]
    scene = CheckerScene(CAMERA, TARGET, RenderSettings(spp=SPP), occluder_radiance=card.radiance)
    image = SENSOR.apply(scene.render(pose, seed=8, occluder=card), 8)
    detection = charuco(image, TARGET)
    assert not detection.found[index]
    assert "residual RMS above" in detection.reason, detection.reason
    assert detection.found.sum() >= 0.9 * (len(truth) - 1)
    _check_errors(image, detection, truth)


def test_ids_stay_right_under_any_roll(scene):
    """Every found corner at its own truth: a corner given a neighbour's id would be ≥ 20 px off."""
    for roll, seed in ((0.0, 3), (np.pi / 2, 4), (-2.2, 5)):
        pose = Pose.from_rvec([0.2, 0.15, roll], [0.0, 0.0, 470.0])
        detection = charuco(_image(scene, pose, seed), TARGET)
        assert detection.found.sum() >= 0.9 * len(detection.found), (roll, detection.reason)
        errors = found_corner_errors(detection, project(TARGET.corners(), pose, CAMERA))
        assert np.max(errors) < ID_TOLERANCE_PX, (roll, np.max(errors))


def test_nothing_to_find_and_a_checker_target_are_reasons():
    blank = np.full((120, 160), 128, dtype=np.uint8)
    detection = charuco(blank, TARGET)
    assert detection.status == "not_found" and "0 of 24 corners" in detection.reason
    assert not detection.found.any() and np.all(np.isnan(detection.corners))
    with pytest.raises(ValueError, match=r"expected a charuco target .* found kind 'checker'"):
        charuco(blank, Target(7, 6, 30.0))
    with pytest.raises(ValueError, match="expected a grey image"):
        charuco(np.zeros(10), TARGET)


def test_a_few_corners_are_not_a_detection(scene):
    """A board of which fewer than four corners are seen is not found, with the count."""
    pose = Pose.from_rvec([0.0, 0.0, 0.0], [190.0, 80.0, 420.0])  # only the board's top-left corner in view
    image = _image(scene, pose, 6)
    seen = int(np.isfinite(charuco_refinement(image, TARGET, refine=False).opencv[:, 0]).sum())
    assert 0 < seen < MIN_CORNERS  # OpenCV found some
    detection = charuco(image, TARGET)
    assert detection.status == "not_found" and not detection.found.any()
    assert f"found {seen} of 24 corners, fewer than the {MIN_CORNERS} a pose needs" in detection.reason


def test_charuco_is_registered_for_charuco_targets_only():
    assert get_detector("charuco") is DETECTORS["charuco"] is charuco
    assert detectors_for("charuco") == ["charuco"]
    assert "charuco" not in detectors_for("checker") and "classic" in detectors_for("checker")


def test_an_item_partly_in_view_is_scored_on_the_corners_seen(scene, tmp_path):
    """End to end through score_item: a partial view gives no 'all' row; 'visible' scores the corners found."""
    from checkerpose.eval.items import Item
    from checkerpose.eval.run import call_plugin
    from checkerpose.eval.scoring import score_item

    image = _image(scene, PART_VIEW, 2)
    path = tmp_path / "000000.png"
    assert cv2.imwrite(str(path), image)
    truth = project(TARGET.corners(), PART_VIEW, CAMERA)
    item = Item("000000", str(path), CAMERA, TARGET, PART_VIEW, truth, source="000000.json")
    rows = score_item(item, ["charuco"], ["perspective"], functools.partial(call_plugin, timeout_s=60.0)).rows
    by_subset = {row["subset"]: row for row in rows}
    assert "all" not in by_subset
    visible = by_subset["visible"]
    assert visible["ok"], visible["reason"]
    assert 0 < visible["fraction_seen"] < 1
    assert visible["rot_err_deg"] < 0.5 and visible["reproj_rms_px"] < RMS_TOLERANCE_PX
