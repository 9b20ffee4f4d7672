"""The report's per-item sections and the corner overlay: markers where the corners are, anchors unique and
safe, residuals magnified as stated, failures with their reason, only the dataset's own files read."""

from __future__ import annotations

import base64
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from checkerpose.eval.config import load
from checkerpose.eval.dataset import generate
from checkerpose.eval.items import find_items
from checkerpose.eval.report_items import (
    DETECTED_BGR,
    DOT_RADIUS_PX,
    RING_RADIUS_PX,
    TRUE_BGR,
    corner_overlay_png,
    item_anchor,
    item_figure,
    item_sections,
    magnification_for,
    overlay_crop,
)
from checkerpose.eval.results import read_corners, read_results, write_results
from checkerpose.eval.run import run

HOSTILE = '<script>alert("pwned")</script>'


def _decode(png: str) -> np.ndarray:
    import cv2

    image = cv2.imdecode(np.frombuffer(base64.b64decode(png), np.uint8), cv2.IMREAD_COLOR)
    assert image is not None
    return image


def _is(colour_bgr, pixel, tolerance=40) -> bool:
    return bool(np.all(np.abs(pixel.astype(int) - np.array(colour_bgr)) <= tolerance))


def _flat_grey(height=120, width=160, level=128) -> np.ndarray:
    return np.full((height, width), level, np.uint8)


def test_overlay_marks_true_corners_with_rings_and_detected_with_dots_where_they_are():
    """No scaling (crop smaller than max_side): a true corner's ring passes RING_RADIUS_PX right of it, its centre
    stays the image's grey; a detected corner's centre is the dot's colour."""
    true_uv = np.array([[40.0, 30.0], [100.0, 30.0], [100.0, 80.0], [40.0, 80.0]])
    detected_uv = true_uv + [[12.0, 0.0], [0.0, 12.0], [-12.0, 0.0], [0.0, -12.0]]
    image = _decode(corner_overlay_png(_flat_grey(), true_uv, detected_uv, crop_margin_px=20))
    x0, y0 = 20, 10  # the box [40, 100] × [30, 80] less the margin, inside the 160 × 120 image
    assert image.shape[:2] == (80 + 20 - y0, 100 + 20 - x0)
    for (u, v), (du, dv) in zip(true_uv, detected_uv):
        col, row = int(u) - x0, int(v) - y0
        assert _is(TRUE_BGR, image[row, col + RING_RADIUS_PX]) and _is(TRUE_BGR, image[row - RING_RADIUS_PX, col])
        assert _is((128, 128, 128), image[row, col], 2)  # a ring: the true position itself is not covered
        for off in (-1, 1):  # the stroke (2 px) is centred on the radius: solid within ±1 px, clear 3 px away
            assert _is(TRUE_BGR, image[row, col + RING_RADIUS_PX + off])
        assert _is((128, 128, 128), image[row, col + RING_RADIUS_PX + 3], 2)
        assert _is((128, 128, 128), image[row, col + RING_RADIUS_PX - 3], 2)
        assert _is(DETECTED_BGR, image[int(dv) - y0, int(du) - x0], 10)
    assert DOT_RADIUS_PX < RING_RADIUS_PX


def test_overlay_scales_to_max_side_and_draws_at_the_scaled_positions():
    """A 600 × 400 crop shown at max_side 150: scale 1/4; a marker at image (u, v) lands at ((u, v) − origin)/4."""
    grey = _flat_grey(480, 640, 60)
    true_uv = np.array([[20.0, 40.0], [600.0, 40.0], [600.0, 420.0], [20.0, 420.0]])  # box + 20 = [0, 620] × [20, 440]
    detected_uv = np.array([[308.0, 228.0]])
    image = _decode(corner_overlay_png(grey, true_uv, detected_uv, max_side=155))
    scale = 155 / 620
    assert image.shape[:2] == (round(420 * scale), 155)
    assert _is(DETECTED_BGR, image[round((228 - 20) * scale), round(308 * scale)], 10)
    for u, v in true_uv:
        col, row = round(u * scale), round((v - 20) * scale)
        assert _is(TRUE_BGR, image[row, col - RING_RADIUS_PX]) or _is(TRUE_BGR, image[row, col + RING_RADIUS_PX])
        assert _is((60, 60, 60), image[row, col], 2)


def test_overlay_refuses_a_truth_wholly_outside_the_image_and_frames_a_partial_view_by_the_corners_in_it():
    with pytest.raises(ValueError, match=r"true_uv: .*inside the 160×120 image.*all 2 outside"):
        corner_overlay_png(_flat_grey(), np.array([[-10.0, 10.0], [170.0, 50.0]]))
    # a board partly out of the frame: the crop is the in-view corners' box (+ margin), clipped to the image
    box, scale = overlay_crop((120, 160), np.array([[40.0, 30.0], [60.0, 50.0], [170.0, 50.0]]), 10.0, 400)
    assert box == (30, 20, 70, 60) and scale == 1.0
    assert corner_overlay_png(_flat_grey(), np.array([[40.0, 30.0], [170.0, 50.0]]))  # drawn, the outside ring clipped
    with pytest.raises(ValueError, match="grey: expected an 8-bit grey image"):
        corner_overlay_png(np.zeros((4, 4, 3), np.uint8), np.array([[1.0, 1.0]]))


def test_anchors_are_unique_valid_ids_for_near_identical_and_hostile_names():
    names = ["a b", "a-b", "a_b", "a/b", "A b", "a  b", "a b ", HOSTILE, HOSTILE + " ", "", "é", "../x", "x" * 200]
    anchors = [item_anchor(name) for name in names]
    assert len(set(anchors)) == len(names)
    for anchor in anchors:
        assert re.fullmatch(r"item-[A-Za-z0-9_-]+", anchor), anchor
    assert item_anchor("scene_007") == item_anchor("scene_007") and "scene_007" in item_anchor("scene_007")


# ----------------------------------------------------------------------------------------------- residual arrows


def test_residual_arrows_are_magnification_times_the_residual_long_from_the_true_corner():
    """The detector's line in the figure (the data matplotlib draws): per corner a shaft from the true position
    to true + M × residual, its length M × |residual|, and a head whose strokes end at the tip."""
    rng = np.random.default_rng(3)
    grey = rng.integers(0, 256, (120, 160), dtype=np.uint8)
    origin = np.array([[40.0, 30.0], [100.0, 30.0], [100.0, 80.0], [40.0, 80.0]])
    residual = rng.normal(0.0, 0.04, origin.shape)
    figure, crop = item_figure(grey, origin, {"d": (origin, residual)}, 250.0, "t")
    (line,) = [line for line in figure.axes[0].lines if line.get_label() == "d residual ×250"]
    pieces = _pieces(np.asarray(line.get_xydata()))
    assert len(pieces) == 2 * len(origin)
    for k, (u, v) in enumerate(origin):
        shaft, head = pieces[2 * k], pieces[2 * k + 1]
        assert shaft[0] == pytest.approx([u, v], abs=1e-12)
        assert shaft[1] == pytest.approx([u + 250 * residual[k, 0], v + 250 * residual[k, 1]], abs=1e-9)
        assert math.hypot(*(shaft[1] - shaft[0])) == pytest.approx(250 * math.hypot(*residual[k]), rel=1e-12)
        assert head[1] == pytest.approx(shaft[1], abs=1e-12) and len(head) == 3
        for stroke_end in head[[0, 2]]:  # a quarter of the shaft back from the tip
            assert math.hypot(*(stroke_end - head[1])) == pytest.approx(62.5 * math.hypot(*residual[k]), rel=1e-9)
    (detected,) = [line for line in figure.axes[0].lines if line.get_label() == "d detected"]
    assert np.asarray(detected.get_xydata()) == pytest.approx(origin + residual, abs=1e-12)
    assert crop.shape == (80 + 20 - 10, 100 + 20 - 20)  # the crop as the overlay's: box ± 20 px, scale 1
    image = figure.axes[0].images[0]
    assert image.get_extent() == pytest.approx([19.5, 119.5, 99.5, 9.5])  # image pixels at their coordinates


def _pieces(points: np.ndarray) -> list[np.ndarray]:
    cuts = np.flatnonzero(np.isnan(points[:, 0]))
    kept = [piece[~np.isnan(piece[:, 0])] for piece in np.split(points, cuts)]
    return [piece for piece in kept if len(piece)]


@pytest.mark.parametrize(
    ("length_px", "expected"),
    [(0.05, 500.0), (0.03, 500.0), (0.01, 2000.0), (0.2, 100.0), (40.0, 1.0), (1e-9, 10000.0)],
)
def test_magnification_is_the_1_2_5_step_drawing_the_p95_residual_at_half_the_spacing(length_px, expected):
    """A 50 px grid, every residual of one length: half the spacing (25 px) over the length, rounded down to
    1, 2 or 5 × 10^k, within [1, 10 000] (worked by hand)."""
    u, v = np.meshgrid(np.arange(4) * 50.0, np.arange(3) * 50.0)
    grid = np.column_stack([u.ravel(), v.ravel()])
    angles = np.linspace(0, 2 * np.pi, len(grid), endpoint=False)
    residuals = length_px * np.column_stack([np.cos(angles), np.sin(angles)])
    assert magnification_for(residuals, grid) == expected
    assert magnification_for(np.empty((0, 2)), grid) == 1.0


# ----------------------------------------------------------------------------------------------- sections


@pytest.fixture(scope="module")
def scored(tmp_path_factory):
    """Two rendered items scored by classic (perspective, projective), read back from the files `run` writes."""
    root = tmp_path_factory.mktemp("report_items")
    dataset = root / "data"
    generate(load("dataset", "small").replace_count(2), dataset)
    corner_rows: list[dict] = []
    rows = run(find_items(dataset), ["classic"], ["perspective", "projective"], corners=corner_rows)
    write_results(rows, root / "results.csv", corner_rows=corner_rows)
    return dataset, read_results(root / "results.csv"), read_corners(root / "results_corners.csv")


def _environment():
    from jinja2 import Environment, PackageLoader, select_autoescape

    return Environment(
        loader=PackageLoader("checkerpose.eval", "templates"),
        autoescape=select_autoescape(["html", "j2"], default=True),
    )


def _render(sections) -> str:
    return _environment().get_template("_items.html.j2").render(item_sections=sections)


def test_sections_hold_the_figure_the_truth_pose_and_every_row_of_each_item_in_order(scored, monkeypatch):
    """Against the truth files (scipy's rotation angle of R, t) and the corner file (detected = true + residual):
    what the figure is given and what the section says."""
    from scipy.spatial.transform import Rotation

    import checkerpose.eval.report_items as report_items

    dataset, rows, corners = scored
    drawn = []
    original = report_items.item_figure

    def recording(grey, true_uv, detected, magnification, title="", **kwargs):
        detected_copy = {k: (np.array(a), np.array(b)) for k, (a, b) in detected.items()}
        drawn.append((grey.shape, np.array(true_uv), detected_copy))
        return original(grey, true_uv, detected, magnification, title, **kwargs)

    monkeypatch.setattr(report_items, "item_figure", recording)
    items = sorted({r["item"] for r in rows}, reverse=True)
    sections, notes = item_sections(rows, corners, dataset, items)
    assert notes == [] and [s["item"] for s in sections] == items
    for section in sections:
        item = section["item"]
        truth = json.loads((dataset / f"{item}.json").read_text())
        assert section["anchor"] == item_anchor(item)
        assert section["figure"].startswith("<svg") and len(section["figure"].encode()) <= 150_000
        assert f"×{section['magnification']:g}." in section["caption"]
        shape, true_uv, detected = drawn.pop(0)  # drawn in the order of the items
        assert shape == (truth["height"], truth["width"]) and true_uv == pytest.approx(np.array(truth["corners"]))
        mine = (corners["item"] == item) & (corners["detector"] == "classic")
        assert detected["classic"][0] == pytest.approx(
            np.column_stack([corners["u_true"][mine], corners["v_true"][mine]])
        )
        assert (detected["classic"][0] + detected["classic"][1]) == pytest.approx(
            np.column_stack(
                [corners["u_true"][mine] + corners["du"][mine], corners["v_true"][mine] + corners["dv"][mine]]
            )
        )
        pose = dict(section["pose"])
        angle = np.degrees(Rotation.from_matrix(np.array(truth["R"])).magnitude())
        assert float(pose["rotation angle"].rstrip("°")) == pytest.approx(angle, abs=1e-3)
        translation = [float(x) for x in pose["translation t (mm)"].strip("()").split(",")]
        assert translation == pytest.approx(truth["t"], abs=0.006)
        mine_rows = [r for r in rows if r["item"] == item]
        assert len(section["estimates"]) == len(mine_rows)
        perspective = next(r for r in mine_rows if (r["estimator"], r["subset"]) == ("perspective", "all"))
        cells = next(e["cells"] for e in section["estimates"] if e["cells"][1:3] == ["perspective", "all"])
        assert float(cells[5]) == pytest.approx(perspective["rot_err_deg"], rel=1e-3) and cells[4] == "yes"
        assert [d["status"] for d in section["detection"]] == ["ok"]


def test_a_failed_row_shows_its_reason_never_an_error_of_zero(scored):
    _dataset, rows, corners = scored
    item = rows[0]["item"]
    failed = [
        dict(r, ok=False, reason="singular system: fewer than 4 corners", rot_err_deg=0.0, trans_err_mm=0.0)
        if r["item"] == item and r["estimator"] == "projective"
        else r
        for r in rows
    ]
    sections, _ = item_sections(failed, corners, None, [item])
    html = _render(sections)
    estimates = [e for e in sections[0]["estimates"] if e["cells"][1] == "projective"]
    assert estimates and all(not e["ok"] for e in estimates)
    for e in estimates:
        assert e["cells"][4:7] == ["no", "–", "–"] and e["cells"][-1] == "singular system: fewer than 4 corners"
    assert html.count('<tr class="failed">') == len(estimates)
    assert "singular system: fewer than 4 corners" in html
    # a detection that found nothing: one row without an estimator, its reason as the detection's status
    nothing = dict(rows[0], estimator="", subset="", ok=False, reason="no corners found", detect_status=None)
    nothing.update(rot_err_deg=None, trans_err_mm=None, corner_rms_px=None)
    sections, _ = item_sections([nothing], None, None, [item, item])
    assert len(sections) == 1 and sections[0]["detection"][0]["status"] == "failed: no corners found"
    assert sections[0]["estimates"][0]["cells"][1:5] == ["(detection)", "–", nothing["n_points"], "no"]
    assert sections[0]["estimates"][0]["cells"][-1] == "no corners found"


def test_an_image_outside_the_dataset_is_not_read_and_a_note_says_why(scored, tmp_path, monkeypatch):
    """'../', an absolute path and a symbolic link out of the folder: no figure, a note, the text still there, and
    the reader never called on them."""
    import shutil

    import checkerpose.eval.items as items_module

    dataset, rows, corners = scored
    folder = tmp_path / "data"
    shutil.copytree(dataset, folder)
    outside = tmp_path / "outside.png"
    shutil.copy(dataset / rows[0]["image"], outside)
    (folder / "link.png").symlink_to(outside)
    read = []
    original = items_module.read_image
    monkeypatch.setattr(
        items_module, "read_image", lambda path, *a, **k: read.append(Path(path)) or original(path, *a, **k)
    )
    item = rows[0]["item"]
    for image in ("../outside.png", str(outside), "link.png"):
        changed = [dict(r, image=image) if r["item"] == item else r for r in rows]
        sections, notes = item_sections(changed, corners, folder, [item])
        assert sections[0]["figure"] == "" and sections[0]["estimates"] and sections[0]["pose"]
        assert len(notes) == 1 and notes[0].startswith(f"item {item}: image not shown")
        assert "not a file inside the dataset folder" in notes[0] and image in notes[0]
        assert "No image:" in _render(sections)
    assert read == []
    sections, notes = item_sections(rows, corners, None, [item])
    assert sections[0]["figure"] == "" and "no dataset folder" in notes[0] and sections[0]["estimates"]


def test_the_partial_escapes_hostile_names_in_text_and_figure(scored):
    dataset, rows, corners = scored
    item = rows[0]["item"]
    hostile_rows = [dict(r, detector=HOSTILE) for r in rows if r["item"] == item]
    hostile_rows += [dict(r, item=HOSTILE, reason=HOSTILE) for r in rows if r["item"] == item]
    hostile_corners = dict(corners, detector=np.array([HOSTILE] * len(corners["detector"]), dtype=object))
    sections, notes = item_sections(hostile_rows, hostile_corners, dataset, [item, HOSTILE])
    assert sections[0]["figure"]  # the legend names the hostile detector inside the SVG
    assert sections[1]["figure"] == "" and "not a file inside" not in notes[0]  # the item's truth: no such file
    html = _render(sections)
    assert "<script" not in html and "&lt;script&gt;" in html
    assert f'id="{item_anchor(HOSTILE)}"' in html and html.count('<section class="item"') == 2
    template = (Path(__file__).parents[1] / "eval" / "templates" / "_items.html.j2").read_text()
    assert re.findall(r"\{\{([^}]*)\|\s*safe", template) == [" s.figure "]


def test_the_figure_embeds_the_crop_itself_and_rounds_only_drawing_coordinates():
    """The SVG's one image is the crop, pixel for pixel, as grey PNG (JPEG above the budget, near the crop);
    a name with a long number in the legend keeps its digits."""
    import cv2

    from checkerpose.eval.figures import svg, svg_context
    from checkerpose.eval.report_items import IMAGE_BUDGET_BYTES, compact_svg

    rng = np.random.default_rng(5)
    origin = np.array([[40.0, 30.0], [100.0, 30.0], [100.0, 80.0], [40.0, 80.0]])
    name = 'd x="1.234567"'
    for grey, expected in ((np.tile(np.arange(160, dtype=np.uint8), (120, 1)), "png"), (None, "jpeg")):
        if grey is None:  # noise that no PNG of the budget holds
            grey = rng.integers(0, 256, (480, 640), dtype=np.uint8)
            origin = np.array([[25.0, 25.0], [610.0, 25.0], [610.0, 450.0], [25.0, 450.0]])
        with svg_context():
            figure, crop = item_figure(grey, origin, {name: (origin, np.full(origin.shape, 0.01))}, 100.0)
            text, kind = compact_svg(svg(figure), crop)
        assert kind == expected and crop.size > (0 if kind == "png" else IMAGE_BUDGET_BYTES)
        (data,) = re.findall(rf"data:image/{kind};base64,([A-Za-z0-9+/=]+)", text)
        embedded = cv2.imdecode(np.frombuffer(base64.b64decode(data), np.uint8), cv2.IMREAD_UNCHANGED)
        assert embedded.shape == crop.shape
        if kind == "png":
            assert np.array_equal(embedded, crop)
        else:
            assert np.abs(embedded.astype(int) - crop).mean() < 12  # quality 90 on uniform noise
        assert "1.234567" in text and "data:image/png" not in text.replace(f"data:image/{kind}", "")


# ------------------------------------------------------------------------------------------ item_thumbnails


def _thumbnail_folder(folder: Path, items: list[str]) -> list[dict]:
    """Flat grey 160 × 120 images with 4 true corners each, and one ok row per item (its detector ``d``)."""
    import cv2

    folder.mkdir()
    rows = []
    for k, item in enumerate(items):
        cv2.imwrite(str(folder / f"{item}.png"), _flat_grey())
        corners = [[40.0, 30.0], [100.0, 30.0], [100.0, 80.0], [40.0, 80.0]]
        (folder / f"{item}.json").write_text(json.dumps({"corners": corners}))
        rows.append(
            {"item": item, "detector": "d", "estimator": "e", "ok": True, "reason": "", "rot_err_deg": 1.0 + k}
            | {"image": f"{item}.png"}
        )
    return rows


def test_item_thumbnails_keep_the_callers_order_and_draw_the_detected_corners(tmp_path):
    from checkerpose.eval.report_items import item_thumbnails

    rows = _thumbnail_folder(tmp_path / "data", ["a", "b", "c"])
    ordered = [rows[2], rows[0], dict(rows[2], detector="other"), rows[1]]  # c first; its second row skipped
    corners = [  # item a, detector d: one corner found 10 px right of the true (40, 30)
        {"item": "a", "detector": "d", "u_true": 40.0, "v_true": 30.0, "du": 10.0, "dv": 0.0},
        {"item": "a", "detector": "x", "u_true": 100.0, "v_true": 80.0, "du": 0.0, "dv": 0.0},
    ]
    thumbs, notes = item_thumbnails(ordered, corners, tmp_path / "data", limit=2, caption=lambda r: f"<{r['item']}>")
    assert notes == [] and [t["item"] for t in thumbs] == ["c", "a"]  # limit 2: b not tried
    assert [t["caption"] for t in thumbs] == ["<c>", "<a>"] and thumbs[1]["anchor"] == item_anchor("a")
    c, a = (_decode(t["png"]) for t in thumbs)
    x0, y0 = 20, 10  # the true corners' box [40, 100] × [30, 80] less the 20 px margin
    assert _is(DETECTED_BGR, a[30 - y0, 50 - x0], 10)  # the dot at true + residual
    assert _is((128, 128, 128), a[80 - y0, 100 - x0], 2)  # detector x's corner: not the row's detector
    assert _is((128, 128, 128), c[30 - y0, 50 - x0], 2)  # no corners of c: rings only
    assert _is(TRUE_BGR, c[30 - y0, 40 - x0 + RING_RADIUS_PX])
    default, _ = item_thumbnails([dict(rows[0], ok=False, reason="no board")], None, tmp_path / "data", limit=1)
    assert default[0]["caption"] == "a — d: failed: no board"
    assert item_thumbnails(rows, None, tmp_path / "data", limit=1)[0][0]["caption"] == "a — d: δθ 1.0000°"


def test_item_thumbnails_note_an_image_outside_the_folder_and_a_broken_truth(tmp_path):
    import shutil

    from checkerpose.eval.report_files import ReportError
    from checkerpose.eval.report_items import item_thumbnails

    rows = _thumbnail_folder(tmp_path / "data", ["a", "b", "c"])
    shutil.copyfile(tmp_path / "data" / "a.png", tmp_path / "outside.png")  # readable, but not the dataset's
    rows[0]["image"] = "../outside.png"
    (tmp_path / "data" / "b.json").write_text(json.dumps({"corners": "none"}))
    thumbs, notes = item_thumbnails(rows, None, tmp_path / "data", limit=3, broken_truth="note")
    assert [t["item"] for t in thumbs] == ["c"]
    assert notes[0].startswith("item a: '../outside.png' is not a file inside the dataset folder")
    assert notes[1].startswith("item b: ") and "'corners'" in notes[1]
    with pytest.raises(ReportError, match="'corners'"):
        item_thumbnails(rows, None, tmp_path / "data", limit=3)


def test_a_thumbnails_caption_isolates_right_to_left_names_and_reasons():
    """A right-to-left override in a detector name or a reason is closed inside its isolate (U+2068 … U+2069):
    the rest of the caption keeps its order."""
    from checkerpose.eval.report_items import _thumbnail_caption

    caption = _thumbnail_caption({"item": "000001", "detector": "a\u202eb", "ok": False, "reason": "x\u202ey"})
    assert caption == "000001 — \u2068a\u202eb\u2069: failed: \u2068x\u202ey\u2069"
    assert _thumbnail_caption({"item": "i", "detector": "classic", "ok": True, "rot_err_deg": 0.5}) == (
        "i — classic: δθ 0.5000°"
    )
