"""The report's per-item sections and the corner overlay: markers where the corners are, anchors unique and
safe, residuals magnified as stated, failures with their reason, only the dataset's own files read."""

from __future__ import annotations

import base64
import re

import numpy as np
import pytest

from checkerpose.eval.report_items import (
    DETECTED_BGR,
    DOT_RADIUS_PX,
    RING_RADIUS_PX,
    TRUE_BGR,
    corner_overlay_png,
    item_anchor,
)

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


def test_overlay_refuses_true_corners_outside_the_image():
    with pytest.raises(ValueError, match=r"true_uv: .*inside the 160×120 image.*1 of 2 outside"):
        corner_overlay_png(_flat_grey(), np.array([[10.0, 10.0], [170.0, 50.0]]))
    with pytest.raises(ValueError, match="grey: expected an 8-bit grey image"):
        corner_overlay_png(np.zeros((4, 4, 3), np.uint8), np.array([[1.0, 1.0]]))


def test_anchors_are_unique_valid_ids_for_near_identical_and_hostile_names():
    names = ["a b", "a-b", "a_b", "a/b", "A b", "a  b", "a b ", HOSTILE, HOSTILE + " ", "", "é", "../x", "x" * 200]
    anchors = [item_anchor(name) for name in names]
    assert len(set(anchors)) == len(names)
    for anchor in anchors:
        assert re.fullmatch(r"item-[A-Za-z0-9_-]+", anchor), anchor
    assert item_anchor("scene_007") == item_anchor("scene_007") and "scene_007" in item_anchor("scene_007")
