"""Partial views: a charuco [target], a board partly out of the frame ([poses] offset_fraction beyond 1), an
occluder card in front of it ([occluder]), the truth's per-corner ``visible`` flags, and ``run`` on such items."""

from __future__ import annotations

import csv
import json
import tomllib

import numpy as np
import pytest
from click.testing import CliRunner

from checkerpose import Camera, Pose, Target
from checkerpose.eval import config
from checkerpose.eval.cli import main
from checkerpose.eval.config import ConfigError, parse_dataset
from checkerpose.eval.dataset import generate
from checkerpose.eval.sampling import MIN_VISIBLE_CORNERS, item_occluder, item_pose
from checkerpose.projection import project
from checkerpose.render.oracle import oracle_image
from checkerpose.render.output import read_exr
from checkerpose.render.scene import CheckerScene, RenderSettings
from checkerpose.rotations import matrix_from_rotation_vector
from checkerpose.truth import TruthError, parse_truth
from checkerpose.visibility import Occluder, visible_corners

BASE = """\
name = "partial"
count = 3
seed = 11
[camera]
focal_mm = 6.0
pixel_um = 15.0
width = 320
height = 240
[target]
squares_x = 9
squares_y = 8
square_mm = 20.0
margin_mm = 20.0
[poses]
distance_mm = [600.0, 700.0]
tilt_deg = [10.0, 30.0]
roll_deg = [-180.0, 180.0]
azimuth_deg = [-180.0, 180.0]
offset_fraction = [1.1, 1.4]
[occluder]
size_fraction = [0.3, 0.5]
radiance = 0.5
[render]
spp = 4
"""


def _raw(text: str = BASE) -> dict:
    return tomllib.loads(text)


def _with(section: str, **keys) -> dict:
    raw = _raw()
    raw[section] = dict(raw.get(section, {}), **keys)
    return raw


def _without(section: str, key: str) -> dict:
    raw = _raw()
    del raw[section][key]
    return raw


CHARUCO = {"kind": "charuco", "marker_mm": 15.0, "dictionary": "DICT_4X4_50"}


# --- config ---------------------------------------------------------------------------------------------------
def test_a_charuco_target_is_read_with_its_marker_and_dictionary():
    target = parse_dataset(_with("target", **CHARUCO)).target
    assert (target.kind, target.marker_mm, target.dictionary) == ("charuco", 15.0, "DICT_4X4_50")
    assert (target.squares_x, target.squares_y, target.square_mm, target.margin_mm) == (9, 8, 20.0, 20.0)
    assert parse_dataset(_raw()).target.kind == "checker"  # no kind: a checker, as before


@pytest.mark.parametrize(
    "raw, message",
    [
        (
            _with("target", kind="hexagon"),
            "expected [target].kind to be one of ['checker', 'charuco'], found 'hexagon'",
        ),
        (_with("target", kind="charuco", dictionary="DICT_4X4_50"), "missing key [target].marker_mm"),
        (_with("target", kind="charuco", marker_mm=15.0), "missing key [target].dictionary"),
        (_with("target", marker_mm=15.0), "expected [target].kind = 'charuco' with [target].marker_mm"),
        (_with("target", kind="checker", dictionary="DICT_4X4_50"), "found kind 'checker'"),
        (_with("target", **dict(CHARUCO, dictionary="DICT_9X9_1")), "expected [target].dictionary to be one of"),
        (_with("target", **dict(CHARUCO, marker_mm=20.0)), "expected 0 < marker_mm < square_mm = 20, found 20"),
        (_with("target", **dict(CHARUCO, marker_mm="15")), "expected [target].marker_mm to be a finite number"),
        # 12 × 10 squares hold 60 markers (one per white square): more than DICT_4X4_50's 50
        (_with("target", **dict(CHARUCO, squares_x=12, squares_y=10)), "at least 60 markers"),
    ],
)
def test_a_bad_target_kind_names_the_key_what_was_expected_and_found(raw, message):
    with pytest.raises(ConfigError) as error:
        parse_dataset(raw, "partial.toml")
    assert message in str(error.value) and str(error.value).startswith("partial.toml: ")


@pytest.mark.parametrize("squares", [(9, 7), (8, 6), (7, 7)])
def test_a_symmetric_board_is_taken_by_the_config(squares):
    target = parse_dataset(_with("target", squares_x=squares[0], squares_y=squares[1])).target
    assert target.symmetric and (target.squares_x, target.squares_y) == squares


def test_offset_fraction_may_pass_1_up_to_2():
    assert parse_dataset(_with("poses", offset_fraction=[0.0, 2.0])).poses.offset_fraction == (0.0, 2.0)
    for bad in ([0.0, 2.5], [-0.1, 0.5], [1.5, 1.2]):
        with pytest.raises(ConfigError, match=r"expected \[poses\]\.offset_fraction within \[0, 2\] with min ≤ max"):
            parse_dataset(_with("poses", offset_fraction=bad))


def test_the_occluder_section_is_read_and_checked():
    occluder = parse_dataset(_raw()).occluder
    assert occluder.size_fraction == (0.3, 0.5) and occluder.radiance == 0.5
    assert parse_dataset(_with("occluder", size_fraction=0.4)).occluder.size_fraction == (0.4, 0.4)
    raw = _raw()
    del raw["occluder"]
    assert parse_dataset(raw).occluder is None


@pytest.mark.parametrize(
    "raw, message",
    [
        (_with("occluder", size_fraction=0.0), "expected [occluder].size_fraction within (0, 1] with min ≤ max"),
        (_with("occluder", size_fraction=[0.2, 1.5]), "expected [occluder].size_fraction within (0, 1]"),
        (_with("occluder", size_fraction=[0.5, 0.3]), "with min ≤ max"),
        (_with("occluder", size_fraction="half"), "expected [occluder].size_fraction to be a finite number or [min"),
        (_without("occluder", "size_fraction"), "missing key [occluder].size_fraction"),
        (_with("occluder", radiance=-0.1), "expected [occluder].radiance ≥ 0, found -0.1"),
        (_with("occluder", colour="red"), "unknown key(s) ['colour'] in [occluder]"),
        # under an environment the card shades the board about it: the truth would not be exact
        (
            _with("render", lighting="environment"),
            "expected [render].lighting = 'emissive' with an [occluder] table (under 'environment' lighting the "
            "card shades the board around it",
        ),
    ],
)
def test_a_bad_occluder_names_the_key_what_was_expected_and_found(raw, message):
    with pytest.raises(ConfigError) as error:
        parse_dataset(raw, "partial.toml")
    assert message in str(error.value)


def test_the_shipped_charuco_partial_preset_is_listed_and_loads():
    assert "charuco_partial" in config.presets("dataset")
    preset = config.load("dataset", "charuco_partial")
    assert preset.target.kind == "charuco" and preset.occluder is not None
    assert preset.poses.offset_fraction[1] > 1.0  # the board's centre may leave the frame


# --- the draws ------------------------------------------------------------------------------------------------
def test_poses_beyond_1_put_the_centre_past_the_ellipse_and_still_show_corners():
    dataset = parse_dataset(_with("poses", offset_fraction=[1.2, 1.6]) | {"count": 12})
    camera, corners = dataset.camera, dataset.target.corners()
    partly_out = 0
    for index in range(dataset.count):
        pose = item_pose(dataset, index)
        again = item_pose(dataset, index)  # seeded: the same pose every time
        assert np.array_equal(pose.R, again.R) and np.array_equal(pose.t, again.t)
        centre = project(np.zeros((1, 3)), pose, camera)[0]
        # the centre is on the ellipse of that offset: ((u − cx) / (W/2))² + ((v − cy) / (H/2))² = fraction²
        fraction = np.hypot((centre[0] - camera.cx) / (camera.width / 2), (centre[1] - camera.cy) / (camera.height / 2))
        assert 1.2 - 1e-9 <= fraction <= 1.6 + 1e-9
        uv = project(corners, pose, camera)
        inside = (
            (uv[:, 0] >= 3.5) & (uv[:, 0] <= camera.width - 4.5) & (uv[:, 1] >= 3.5) & (uv[:, 1] <= camera.height - 4.5)
        )
        assert inside.sum() >= MIN_VISIBLE_CORNERS
        partly_out += not inside.all()
    # at 1.2 half-images the centre is at most ~20 px inside an edge (the ellipse of 1.2 × (160, 120) px leaves
    # the 320 × 240 frame's corner regions 20 px deep), and the corner grid reaches > 40 px from its centre
    assert partly_out == dataset.count


def test_an_occluder_is_seeded_per_item_and_leaves_the_poses_as_they_were():
    with_card = parse_dataset(_raw())
    raw = _raw()
    del raw["occluder"]
    without = parse_dataset(raw)
    cards = []
    for index in range(3):
        pose = item_pose(with_card, index)
        assert np.array_equal(pose.t, item_pose(without, index).t)
        card = item_occluder(with_card, index, pose)
        assert card == item_occluder(with_card, index, pose)
        assert item_occluder(without, index, pose) is None
        uv = project(with_card.target.corners(), pose, with_card.camera)
        seen = uv[(uv[:, 0] >= -0.5) & (uv[:, 0] <= 319.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= 239.5)]
        box = seen.max(axis=0) - seen.min(axis=0)
        size = np.array([card.u1 - card.u0, card.v1 - card.v0])
        assert np.all(size >= 0.3 * box - 1e-9) and np.all(size <= 0.5 * box + 1e-9)
        centre = np.array([card.u0 + card.u1, card.v0 + card.v1]) / 2
        assert np.all(centre >= seen.min(axis=0) - 1e-9) and np.all(centre <= seen.max(axis=0) + 1e-9)
        cards.append(card)
    assert len(set(cards)) == 3


# --- visibility against a hand computation --------------------------------------------------------------------
def _by_hand(camera: Camera, target: Target, pose: Pose, card: Occluder | None, margin: float) -> np.ndarray:
    """Visible corners by hand: the pinhole projection K (R X + t), the lens through ``project`` (as OpenCV's
    projectPoints) for the frame test; a corner is hidden when ±margin about its pinhole point meets the card."""
    K = camera.K
    flags = []
    image = project(target.corners(), pose, camera)
    for X, (u, v) in zip(target.corners(), image):
        x = K @ (pose.R @ X + pose.t)
        pu, pv = x[0] / x[2], x[1] / x[2]
        in_frame = (
            -0.5 + margin <= u <= camera.width - 0.5 - margin and -0.5 + margin <= v <= camera.height - 0.5 - margin
        )
        covered = card is not None and (
            card.u0 - margin < pu < card.u1 + margin and card.v0 - margin < pv < card.v1 + margin
        )
        flags.append(in_frame and not covered)
    return np.array(flags)


@pytest.mark.parametrize("distortion", [(), (-0.2, 0.05, 0.0, 0.0, 0.0)])
def test_visible_flags_match_a_hand_computation_of_frame_and_card(distortion):
    camera = Camera(400.0, 400.0, 159.5, 119.5, 320, 240, distortion)
    target = Target(9, 8, 20.0, 20.0)
    rng = np.random.default_rng(3)
    hidden_by_card = out_of_frame = 0
    for _ in range(20):
        R = matrix_from_rotation_vector(rng.uniform(-0.5, 0.5, 3))
        pose = Pose(R, [rng.uniform(-250, 250), rng.uniform(-180, 180), rng.uniform(600, 800)])
        pinhole = project(target.corners(), pose, camera.pinhole)
        u0, v0 = pinhole.min(axis=0) + rng.uniform(0, 40, 2)
        card = Occluder(u0, v0, u0 + rng.uniform(10, 60), v0 + rng.uniform(10, 60))
        for margin in (0.0, 4.0, 7.5):
            expected = _by_hand(camera, target, pose, card, margin)
            assert np.array_equal(visible_corners(camera, target, pose, card, margin), expected)
            assert np.array_equal(
                visible_corners(camera, target, pose, None, margin), _by_hand(camera, target, pose, None, margin)
            )
        frame_only = _by_hand(camera, target, pose, None, 4.0)
        hidden_by_card += int((frame_only & ~_by_hand(camera, target, pose, card, 4.0)).sum())
        out_of_frame += int((~frame_only).sum())
    assert hidden_by_card > 20 and out_of_frame > 20  # both causes were exercised


def test_the_margin_decides_a_corner_exactly_on_the_boundary():
    camera = Camera(400.0, 400.0, 159.5, 119.5, 320, 240)
    target = Target(3, 3, 20.0)  # 4 corners at (±10, ±10) mm: at 400 mm and f = 400 px, ±10 px from the centre
    pose = Pose(np.eye(3), [0.0, 0.0, 400.0])
    uv = project(target.corners(), pose, camera)
    assert np.allclose(uv, [[149.5, 109.5], [169.5, 109.5], [149.5, 129.5], [169.5, 129.5]])
    card = Occluder(153.5, 100.0, 200.0, 140.0)  # 4 px right of the left column
    assert visible_corners(camera, target, pose, card, 4.0).tolist() == [True, False, True, False]
    assert visible_corners(camera, target, pose, card, 4.000001).tolist() == [False, False, False, False]


# --- truth ----------------------------------------------------------------------------------------------------
def _truth_document(camera: Camera, target: Target, pose: Pose, card: Occluder | None) -> dict:
    return {
        "schema": "checkerpose.truth/1",
        "K": camera.K.tolist(),
        "width": camera.width,
        "height": camera.height,
        "R": pose.R.tolist(),
        "t": pose.t.tolist(),
        "target": target.to_dict(),
        "corners": project(target.corners(), pose, camera).tolist(),
        "image": "x.png",
        "occluder": None if card is None else card.to_dict(),
        "visible": visible_corners(camera, target, pose, card).tolist(),
        "visible_margin_px": 4.0,
    }


@pytest.fixture
def scene_geometry():
    camera = Camera(400.0, 400.0, 159.5, 119.5, 320, 240)
    target = Target(7, 6, 20.0, 20.0)
    pose = Pose(matrix_from_rotation_vector([0.3, -0.2, 0.4]), [90.0, 20.0, 700.0])
    card = Occluder(183.3, 105.2, 222.7, 148.6, 0.5)
    return camera, target, pose, card


def test_a_truth_records_visibility_and_an_old_one_without_it_still_reads(scene_geometry):
    camera, target, pose, card = scene_geometry
    document = _truth_document(camera, target, pose, card)
    truth = parse_truth(document, "t.json")
    assert truth.occluder == card and truth.visible_margin_px == 4.0
    assert np.array_equal(truth.visible, _by_hand(camera, target, pose, card, 4.0))
    assert 0 < truth.visible.sum() < len(truth.visible)
    old = {k: v for k, v in document.items() if k not in ("occluder", "visible", "visible_margin_px")}
    truth = parse_truth(old, "old.json")
    assert truth.occluder is None and np.array_equal(truth.visible, _by_hand(camera, target, pose, None, 4.0))
    charuco = Target(7, 6, 20.0, 20.0, "charuco", 15.0, "DICT_4X4_50")
    assert parse_truth(_truth_document(camera, charuco, pose, card), "c.json").target == charuco


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d["visible"].__setitem__(0, not d["visible"][0]), "found 1 of 30 that do not (e.g. corner 0"),
        (lambda d: d.__setitem__("visible", d["visible"][:-1]), "expected visible to be a list of 30 booleans"),
        (lambda d: d.__setitem__("visible", [1] * 30), "expected visible to be a list of 30 booleans"),
        (lambda d: d.__setitem__("occluder", {"kind": "disc"}), "expected occluder to be an object"),
        (
            lambda d: d["occluder"].__setitem__("pinhole_px", [10, 10, 5, 20]),
            "occluder: expected an occluder rectangle",
        ),
        (lambda d: d["occluder"].__setitem__("radiance", -1), "expected occluder radiance ≥ 0"),
        (lambda d: d.__setitem__("visible_margin_px", -1), "expected visible_margin_px to be a finite number ≥ 0"),
        (lambda d: d["target"].__setitem__("kind", 3), "expected target kind to be a string"),
    ],
)
def test_a_truth_whose_visibility_disagrees_with_its_geometry_is_refused(scene_geometry, change, message):
    camera, target, pose, card = scene_geometry
    document = _truth_document(camera, target, pose, card)
    assert sum(document["visible"]) not in (0, 30)
    change(document)
    with pytest.raises(TruthError, match=r"^t\.json: ") as error:
        parse_truth(document, "t.json")
    assert message in str(error.value)


# --- rendering ------------------------------------------------------------------------------------------------
def test_the_card_covers_the_hidden_corners_and_the_oracle_agrees(scene_geometry):
    camera, target, pose, card = scene_geometry
    settings = RenderSettings(spp=16)
    scene = CheckerScene(camera, target, settings, occluder_radiance=card.radiance)
    assert scene.window(pose, card) == scene.window(pose)  # the card is within the board's window here
    image = scene.render(pose, seed=2, occluder=card)
    # every sample of a pixel whose square lies inside the card sees the card: exactly its radiance
    inside = image[int(np.ceil(card.v0 + 0.5)) : int(np.floor(card.v1 - 0.5)) + 1,
                   int(np.ceil(card.u0 + 0.5)) : int(np.floor(card.u1 - 0.5)) + 1]  # fmt: skip
    assert inside.size > 500 and np.all(inside == np.float32(0.5))
    uv = project(target.corners(), pose, camera)
    hidden = ~visible_corners(camera, target, pose, card, 0.0) & visible_corners(camera, target, pose, None, 0.0)
    assert hidden.sum() >= 4
    checked = 0
    for u, v in np.rint(uv[hidden]).astype(int):  # the pixel of each hidden corner and its 8 neighbours
        if card.u0 + 2 <= u <= card.u1 - 2 and card.v0 + 2 <= v <= card.v1 - 2:
            assert np.all(image[v - 1 : v + 2, u - 1 : u + 2] == np.float32(0.5))
            checked += 1
    assert checked >= 4
    # far from the card the image is the unoccluded board's, sample for sample
    plain = scene.render(pose, seed=2)
    far = np.ones(image.shape, bool)
    far[int(card.v0) - 2 : int(card.v1) + 3, int(card.u0) - 2 : int(card.u1) + 3] = False
    assert np.array_equal(image[far], plain[far]) and not np.array_equal(image, plain)
    # the exact oracle: an independent area computation, within the sampling noise of 16 spp at the edges
    dark, white, background = settings.radiances
    exact = oracle_image(camera, target, pose, dark, white, background, scene.texels_per_square, occluder=card)
    rows = slice(int(np.ceil(card.v0 + 0.5)), int(np.floor(card.v1 - 0.5)) + 1)
    columns = slice(int(np.ceil(card.u0 + 0.5)), int(np.floor(card.u1 - 0.5)) + 1)
    assert np.allclose(exact[rows, columns], 0.5, rtol=0, atol=1e-12)
    assert np.sqrt(np.mean((image - exact) ** 2)) < 0.01 and np.abs(image - exact).max() < 0.25


def test_the_oracle_mixes_the_card_into_a_pixel_by_its_area():
    camera = Camera(400.0, 400.0, 159.5, 119.5, 320, 240)
    target = Target(3, 3, 20.0)
    pose = Pose(np.eye(3), [0.0, 0.0, 400.0])  # the board spans u, v within ±30 px of the centre
    card = Occluder(10.25, 20.0, 30.0, 40.5, radiance=0.7)  # over the background only
    exact = oracle_image(camera, target, pose, 0.05, 0.85, 0.2, 4, occluder=card)
    # pixel (u = 10, v = 30) spans u ∈ [9.5, 10.5]: a quarter of it (10.25 … 10.5) is card
    assert exact[30, 10] == pytest.approx(0.25 * 0.7 + 0.75 * 0.2, abs=1e-12)
    # pixel (30, 40) spans u ∈ [29.5, 30.5] (half card), v ∈ [39.5, 40.5] (all card, to 40.5)
    assert exact[40, 30] == pytest.approx(0.5 * 0.7 + 0.5 * 0.2, abs=1e-12)
    assert exact[41, 30] == pytest.approx(0.2, abs=1e-12) and exact[25, 20] == pytest.approx(0.7, abs=1e-12)
    plain = oracle_image(camera, target, pose, 0.05, 0.85, 0.2, 4)
    assert np.array_equal(exact[100:140, 140:180], plain[100:140, 140:180])  # the board is untouched


def test_a_scene_without_a_card_refuses_an_occluder():
    scene = CheckerScene(Camera(400.0, 400.0, 159.5, 119.5, 320, 240), Target(3, 3, 20.0), RenderSettings(spp=1))
    with pytest.raises(ValueError, match="occluder_radiance"):
        scene.render(Pose(np.eye(3), [0.0, 0.0, 400.0]), occluder=Occluder(0, 0, 10, 10))


# --- a dataset, then run ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def checker_partial(tmp_path_factory):
    out = tmp_path_factory.mktemp("checker_partial")
    dataset = parse_dataset(_raw())
    assert generate(dataset, out) == {}
    return dataset, out


def test_generated_items_record_the_card_and_their_radiance_shows_it(checker_partial):
    dataset, out = checker_partial
    for index in range(dataset.count):
        document = json.loads((out / f"{index:06d}.json").read_text())
        truth = parse_truth(document, "item")  # visible checked against the geometry on reading
        pose = item_pose(dataset, index)
        card = item_occluder(dataset, index, pose)
        assert truth.occluder == card
        assert np.array_equal(truth.visible, _by_hand(dataset.camera, dataset.target, pose, card, 4.0))
        assert 0 < truth.visible.sum() < len(truth.visible)
        radiance, _ = read_exr(out / f"{index:06d}.exr")
        rows = slice(max(int(np.ceil(card.v0 + 0.5)), 0), int(np.floor(card.v1 - 0.5)) + 1)
        columns = slice(max(int(np.ceil(card.u0 + 0.5)), 0), int(np.floor(card.u1 - 0.5)) + 1)
        assert radiance[rows, columns].size > 0 and np.all(radiance[rows, columns] == np.float32(0.5))


def test_the_shipped_preset_generates_charuco_items_in_partial_view(tmp_path):
    result = CliRunner().invoke(
        main, ["generate", "--preset", "charuco_partial", "--count", "2", "--out", str(tmp_path)]
    )
    assert result.exit_code == 0, result.output
    for index in range(2):
        truth = parse_truth(json.loads((tmp_path / f"{index:06d}.json").read_text()), "item")
        assert truth.target.kind == "charuco" and truth.occluder is not None
        assert 0 < truth.visible.sum() < len(truth.visible)
    from checkerpose.detect import DETECTORS

    assert "charuco" in DETECTORS  # a built-in: a missing one is a failure, never a skip
    results = tmp_path / "RESULTS.csv"
    result = CliRunner().invoke(
        main, ["run", str(tmp_path), "--out", str(results), "--detector", "charuco", "--estimator", "perspective"]
    )
    assert result.exit_code == 0, result.output
    rows = list(csv.DictReader(results.open()))
    visible_rows = [r for r in rows if r["subset"] == "visible"]
    all_rows = [r for r in rows if r["subset"] == "all"]
    assert len(visible_rows) >= 1 and all(0 < float(r["fraction_seen"]) < 1 for r in visible_rows)
    # a whole board is scored as all, a partial view as visible: never both
    assert {r["item"] for r in all_rows if r["ok"] == "true"}.isdisjoint(r["item"] for r in visible_rows)
    # a partial view is no failure of its own: an `all` row fails only for corners the truth says are in view
    found = {}
    for corner in csv.DictReader((tmp_path / "RESULTS_corners.csv").open()):
        found.setdefault(corner["item"], set()).add(int(corner["corner"]))
    for r in all_rows:
        if r["ok"] == "false":
            truth = json.loads((tmp_path / f"{r['item']}.json").read_text())
            missed = [k for k, shown in enumerate(truth["visible"]) if shown and k not in found.get(r["item"], ())]
            assert f"{len(missed)} of the {sum(truth['visible'])} corners in view not found" in r["reason"], r
    # what the detector says it found lies among the corners the truth says are visible
    for row in csv.DictReader((tmp_path / "RESULTS_corners.csv").open()):
        truth = json.loads((tmp_path / f"{row['item']}.json").read_text())
        assert truth["visible"][int(row["corner"])], row


def test_the_bop_layout_is_refused_for_an_occluded_dataset_before_anything_is_written(tmp_path):
    with pytest.raises(
        ValueError, match=r"expected no \[occluder\] for the BOP layout .* found \[occluder\] size_fraction"
    ):
        generate(parse_dataset(_raw()), tmp_path / "bop", export_bop=True)
    assert not (tmp_path / "bop").exists()
