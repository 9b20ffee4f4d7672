"""The report's per-item sections: the image with true and detected corners, residual vectors magnified, the
truth pose and every estimate of the item, and the overlay the worst-items gallery and the gate's thumbnails
draw.

Only files inside the dataset folder are read (:func:`checkerpose.eval.report_files.inside`); an image that
cannot be shown leaves the section's text and a note saying why. Names from data reach the HTML only through
Jinja2's autoescaping (``_items.html.j2``) and matplotlib's literal text.
"""

from __future__ import annotations

import base64
import hashlib
import math
import re
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from checkerpose.eval.figures import PALETTE, literal, new_figure, svg, svg_context
from checkerpose.eval.report_files import ReportError, grey8, inside, isolate, truth_corners
from checkerpose.subsets import SUBSETS

__all__ = [
    "DETECTED_BGR",
    "DOT_RADIUS_PX",
    "ESTIMATE_HEADER",
    "FIGURE_MAX_SIDE",
    "IMAGE_BUDGET_BYTES",
    "RING_RADIUS_PX",
    "TRUE_BGR",
    "compact_svg",
    "corner_overlay_png",
    "item_anchor",
    "item_figure",
    "item_sections",
    "item_thumbnails",
    "magnification_for",
    "residual_arrows",
]

#: Colours of the overlay, OpenCV's B, G, R order: Okabe–Ito bluish green (true corners, rings) and vermillion
#: (detected corners, filled dots) — told apart by shape as well as colour.
TRUE_BGR = (0x73, 0x9E, 0x00)
DETECTED_BGR = (0x00, 0x5E, 0xD5)
#: Radii of the overlay's markers in pixels of the drawn (scaled) image: the true corner's ring, its line
#: thickness, and the detected corner's dot.
RING_RADIUS_PX = 5
RING_THICKNESS_PX = 2
DOT_RADIUS_PX = 2
_SUBPIXEL_BITS = 4  # OpenCV's drawing `shift`: positions to 1/16 px


def _corner_array(uv, name: str) -> np.ndarray:
    array = np.asarray(uv, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 2 or not np.isfinite(array).all():
        raise ValueError(f"{name}: expected an array of finite [u, v] pixel positions, shape (N, 2), found {uv!r:.80}")
    return array


def overlay_crop(shape: tuple[int, int], true_uv: np.ndarray, crop_margin_px: float, max_side: int):
    """The part of an image of ``shape`` (H, W) an overlay shows and its scale: ``(x0, y0, x1, y1), scale``
    (pixels, half-open; drawn pixel = (image pixel − (x0, y0)) × scale).

    The crop frames the true corners inside the image: a board partly out of the frame (a partial view) is
    framed by the corners in view, and those outside are clipped when drawn.

    Raises
    ------
    ValueError
        No true corner inside the image [0, W] × [0, H] (the truth is not this image's), or ``max_side`` < 1.
    """
    height, width = shape
    if max_side < 1:
        raise ValueError(f"max_side: expected a positive number of pixels, found {max_side!r}")
    outside = (true_uv[:, 0] < 0) | (true_uv[:, 0] > width) | (true_uv[:, 1] < 0) | (true_uv[:, 1] > height)
    if outside.all():
        first = true_uv[0] if len(true_uv) else np.array([np.nan, np.nan])
        raise ValueError(
            f"true_uv: expected corners inside the {width}×{height} image, found all {len(true_uv)} outside it "
            f"(e.g. ({first[0]:.1f}, {first[1]:.1f})): is the truth this image's?"
        )
    in_view = true_uv[~outside]
    low = np.floor(in_view.min(axis=0) - crop_margin_px).astype(int)
    high = np.ceil(in_view.max(axis=0) + crop_margin_px).astype(int)
    x0, y0 = max(int(low[0]), 0), max(int(low[1]), 0)
    x1, y1 = min(int(high[0]), width), min(int(high[1]), height)
    x1, y1 = max(x1, x0 + 1), max(y1, y0 + 1)
    scale = min(1.0, max_side / max(x1 - x0, y1 - y0))
    return (x0, y0, x1, y1), scale


def scaled_crop(grey: np.ndarray, box: tuple[int, int, int, int], scale: float) -> np.ndarray:
    """``grey[y0:y1, x0:x1]`` resized by ``scale`` (OpenCV's area interpolation when shrinking)."""
    import cv2  # drawing only: reading results needs no OpenCV

    x0, y0, x1, y1 = box
    crop = np.ascontiguousarray(grey[y0:y1, x0:x1])
    if scale < 1:
        size = (max(1, round((x1 - x0) * scale)), max(1, round((y1 - y0) * scale)))
        crop = cv2.resize(crop, size, interpolation=cv2.INTER_AREA)
    return crop


def _grey_image(grey) -> np.ndarray:
    grey = np.asarray(grey)
    if grey.ndim != 2 or grey.dtype != np.uint8 or not grey.size:
        raise ValueError(
            f"grey: expected an 8-bit grey image, shape (H, W) (report_files.grey8 makes one), found dtype "
            f"{grey.dtype} shape {grey.shape}"
        )
    return grey


def corner_overlay_png(
    grey: np.ndarray,
    true_uv: np.ndarray,
    detected_uv: np.ndarray | None = None,
    *,
    max_side: int = 380,
    crop_margin_px: float = 20,
) -> str:
    """A thumbnail of an item: base64 PNG of the image cropped to its true corners, true corners as green
    rings, detected corners as red dots.

    Parameters
    ----------
    grey : uint8 array, shape (H, W)
        The sensor image as 8-bit grey (:func:`checkerpose.eval.report_files.grey8`).
    true_uv : array, shape (N, 2)
        True corner positions, pixels (u right, v down; pixel centres at integers).
    detected_uv : array, shape (M, 2), optional
        Detected corner positions, pixels.
    max_side : int
        The thumbnail's longest side at most, pixels (a smaller crop is not enlarged).
    crop_margin_px : float
        Margin around the true corners' bounding box, image pixels (the crop stays inside the image).

    Returns
    -------
    str
        The PNG's bytes in base64 (ASCII), for ``<img src="data:image/png;base64,…">``. Colours:
        :data:`TRUE_BGR` rings of radius :data:`RING_RADIUS_PX`, :data:`DETECTED_BGR` dots of radius
        :data:`DOT_RADIUS_PX`, both at the scaled positions ((u, v) − crop origin) × scale.

    Raises
    ------
    ValueError
        ``grey`` not an 8-bit (H, W) image, corners not finite (N, 2) arrays, or no true corner inside the
        image.
    """
    import cv2  # drawing only: reading results needs no OpenCV

    grey = _grey_image(grey)
    true_uv = _corner_array(true_uv, "true_uv")
    box, scale = overlay_crop(grey.shape, true_uv, crop_margin_px, max_side)
    canvas = cv2.cvtColor(scaled_crop(grey, box, scale), cv2.COLOR_GRAY2BGR)
    origin = np.array(box[:2], dtype=np.float64)
    one = 1 << _SUBPIXEL_BITS

    def fixed(uv: np.ndarray) -> list[tuple[int, int]]:
        return [(round(x * one), round(y * one)) for x, y in (uv - origin) * scale]

    for centre in fixed(true_uv):
        cv2.circle(canvas, centre, RING_RADIUS_PX * one, TRUE_BGR, RING_THICKNESS_PX, cv2.LINE_AA, _SUBPIXEL_BITS)
    if detected_uv is not None:
        for centre in fixed(_corner_array(detected_uv, "detected_uv")):
            cv2.circle(canvas, centre, DOT_RADIUS_PX * one, DETECTED_BGR, -1, cv2.LINE_AA, _SUBPIXEL_BITS)
    ok, png = cv2.imencode(".png", canvas)
    if not ok:  # pragma: no cover - OpenCV encodes any non-empty 8-bit image
        raise ValueError(f"grey: OpenCV could not encode a {canvas.shape} image as PNG")
    return base64.b64encode(png.tobytes()).decode("ascii")


def item_anchor(item: str) -> str:
    """An HTML id for ``item``: ``item-<slug>-<hash>``, the slug its characters in [A-Za-z0-9_-] (others as
    ``-``, at most 40), the hash the first 10 hex digits of the SHA-256 of its exact UTF-8 text — two
    different items never share an id (short of a hash collision), and any name is a safe id and fragment."""
    slug = re.sub(r"[^A-Za-z0-9_-]+", "-", str(item)).strip("-")[:40]
    digest = hashlib.sha256(str(item).encode("utf-8", "surrogatepass")).hexdigest()[:10]
    return f"item-{slug}-{digest}" if slug else f"item-{digest}"


# ----------------------------------------------------------------------------------------------- the sections

#: The item figure's image: its longest side at most this many pixels (the crop is shrunk, never enlarged).
FIGURE_MAX_SIDE = 400
#: Colours and markers of each detector in the item figure, in the order of the detectors' names (Okabe–Ito,
#: bluish green left for the true corners).
_DETECTOR_STYLES = tuple(zip((PALETTE[5], PALETTE[1], PALETTE[0], PALETTE[6], PALETTE[4], PALETTE[3]), "x+^sDv"))
_TRUE_COLOUR = PALETTE[2]


def magnification_for(residuals_px: np.ndarray, true_uv: np.ndarray) -> float:
    """A magnification for residual vectors: the 1-2-5 step at or below the one that draws the 95th-percentile
    residual length at half the median spacing of the true corners (nearest neighbours), between 1
    and 10 000; 1 without residuals or corners.

    Parameters
    ----------
    residuals_px : array, shape (K, 2)
        Detected − true, pixels.
    true_uv : array, shape (N, 2)
        True corner positions, pixels.
    """
    residuals_px = np.asarray(residuals_px, dtype=np.float64).reshape(-1, 2)
    true_uv = np.asarray(true_uv, dtype=np.float64).reshape(-1, 2)
    if not len(residuals_px) or len(true_uv) < 2:
        return 1.0
    length = float(np.percentile(np.hypot(*residuals_px.T), 95))
    gaps = np.hypot(*(true_uv[:, None, :] - true_uv[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(gaps, np.inf)
    spacing = float(np.median(gaps.min(axis=1)))
    if not (length > 0 and spacing > 0):
        return 1.0
    wanted = min(max(spacing / 2 / length, 1.0), 1e4)
    decade = 10 ** math.floor(math.log10(wanted))
    return float(max(step * decade for step in (1, 2, 5) if step * decade <= wanted * (1 + 1e-9)))


def residual_arrows(origin_uv: np.ndarray, residual_uv: np.ndarray, magnification: float) -> np.ndarray:
    """The polyline of residual arrows: per corner a shaft from its true position to true + ``magnification`` ×
    residual, and a head through the tip whose two strokes run back a quarter of the shaft at ±25°; pieces
    separated by NaN rows (one matplotlib line, one SVG path).

    Parameters
    ----------
    origin_uv, residual_uv : arrays, shape (K, 2)
        True positions and residuals (detected − true), pixels.
    magnification : float

    Returns
    -------
    array, shape (7 K, 2)
        Per corner: origin, tip, NaN, left head point, tip, right head point, NaN (image pixels).
    """
    origin_uv = np.asarray(origin_uv, dtype=np.float64).reshape(-1, 2)
    shaft = np.asarray(residual_uv, dtype=np.float64).reshape(-1, 2) * magnification
    tip = origin_uv + shaft
    back = -0.25 * shaft
    cos, sin = math.cos(math.radians(25)), math.sin(math.radians(25))
    left = tip + back @ np.array([[cos, sin], [-sin, cos]])
    right = tip + back @ np.array([[cos, -sin], [sin, cos]])
    gap = np.full_like(tip, np.nan)
    return np.stack([origin_uv, tip, gap, left, tip, right, gap], axis=1).reshape(-1, 2)


def item_figure(
    grey: np.ndarray,
    true_uv: np.ndarray,
    detected: dict[str, tuple[np.ndarray, np.ndarray]],
    magnification: float,
    title: str = "",
    *,
    max_side: int = FIGURE_MAX_SIDE,
    crop_margin_px: float = 20,
):
    """The item figure and its image: the image cropped to the true corners (shrunk to ``max_side``, drawn
    unresampled at image-pixel coordinates), true corners as rings, each detector's detected corners as its own
    marker and colour, and its residual vectors (detected − true) × ``magnification``
    (:func:`residual_arrows`).

    Parameters
    ----------
    grey : uint8 array, shape (H, W)
    true_uv : array, shape (N, 2)
        True corners, pixels.
    detected : dict
        Detector name → (true positions (K, 2), residuals detected − true (K, 2)), pixels: the corner file's
        ``u_true, v_true`` and ``du, dv`` of the item.
    magnification : float
        Each arrow is drawn ``magnification`` × its residual long, in image pixels.
    title : str
        Drawn literally (no mathtext).

    Returns
    -------
    figure : matplotlib.figure.Figure
    crop : uint8 array, shape (h, w)
        The image as drawn (cropped and shrunk).

    Raises
    ------
    ValueError
        As :func:`corner_overlay_png` (no true corner inside the image), or a magnification not positive.
    """
    grey = _grey_image(grey)
    true_uv = _corner_array(true_uv, "true_uv")
    if not (np.isfinite(magnification) and magnification > 0):
        raise ValueError(f"magnification: expected a positive finite number, found {magnification!r}")
    box, scale = overlay_crop(grey.shape, true_uv, crop_margin_px, max_side)
    x0, y0, x1, y1 = box
    crop = scaled_crop(grey, box, scale)
    figure = new_figure(figsize=(6.0, max(1.5, 6.0 * (y1 - y0) / (x1 - x0))))
    ax = figure.add_axes((0.0, 0.0, 1.0, 1.0))
    extent = (x0 - 0.5, x1 - 0.5, y1 - 0.5, y0 - 0.5)  # pixel centres at integer coordinates
    ax.imshow(crop, cmap="gray", vmin=0, vmax=255, interpolation="none", extent=extent)
    ring = {"markersize": 7, "markerfacecolor": "none", "markeredgewidth": 1.2}
    ax.plot(*true_uv.T, "o", color=_TRUE_COLOUR, linestyle="none", label="true corner", **ring)
    for (name, (origin_uv, residual_uv)), (colour, marker) in zip(sorted(detected.items()), _cycle_styles()):
        origin_uv = _corner_array(origin_uv, f"detected[{name!r}] true positions")
        residual_uv = _corner_array(residual_uv, f"detected[{name!r}] residuals")
        found = origin_uv + residual_uv
        ax.plot(*found.T, marker, color=colour, markersize=4, linestyle="none", label=literal(f"{name} detected"))
        ax.plot(
            *residual_arrows(origin_uv, residual_uv, magnification).T,
            "-",
            color=colour,
            linewidth=1.0,
            label=literal(f"{name} residual ×{magnification:g}"),
        )
    ax.set_xlim(extent[:2])
    ax.set_ylim(extent[2:])
    ax.set_axis_off()
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncols=3, frameon=False)
    if title:
        ax.set_title(literal(title), fontsize=9)
    return figure, crop


#: An item figure's image at most this many bytes as lossless grey PNG; above it, grey JPEG (quality
#: :data:`JPEG_QUALITY`), said in the caption.
IMAGE_BUDGET_BYTES = 40_000
JPEG_QUALITY = 90
_EMBEDDED_PNG = re.compile(r'data:image/png;base64,([A-Za-z0-9+/=\s]+)"')


_DRAWING_TAG = re.compile(r"<(?:path|use) [^<>]*>")  # text content holds no unescaped "<": never a match
_COORDINATES = re.compile(r'( (?:d|x|y)=")([^"]*)"')
_LONG_NUMBER = re.compile(r"-?[0-9]+\.[0-9]{3,}")


def compact_svg(svg_text: str, crop: np.ndarray) -> tuple[str, str]:
    """:func:`compact_image`, and the coordinates of every ``<path>`` and ``<use>`` element (their ``d``, ``x``,
    ``y`` attributes, in points) rounded to 0.01 pt; text is left as it is."""
    svg_text, kind = compact_image(svg_text, crop)

    def rounded(match: re.Match) -> str:
        numbers = _LONG_NUMBER.sub(lambda number: f"{float(number.group()):.2f}", match.group(2))
        return f'{match.group(1)}{numbers}"'

    return _DRAWING_TAG.sub(lambda tag: _COORDINATES.sub(rounded, tag.group()), svg_text), kind


def compact_image(svg_text: str, crop: np.ndarray) -> tuple[str, str]:
    """``svg_text`` with its one embedded image (matplotlib's RGBA PNG of ``crop``) replaced by ``crop`` as
    8-bit grey PNG, or grey JPEG where that PNG exceeds :data:`IMAGE_BUDGET_BYTES`; and the format used
    ("png" or "jpeg"). Unchanged ("png") unless there is exactly one embedded image of ``crop``'s size."""
    import cv2

    found = _EMBEDDED_PNG.findall(svg_text)
    if len(found) != 1:
        return svg_text, "png"
    embedded = cv2.imdecode(np.frombuffer(base64.b64decode("".join(found[0].split())), np.uint8), cv2.IMREAD_UNCHANGED)
    if embedded is None or embedded.shape[:2] != crop.shape:
        return svg_text, "png"
    _, encoded = cv2.imencode(".png", crop, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    kind = "png"
    if len(encoded) > IMAGE_BUDGET_BYTES:
        _, encoded = cv2.imencode(".jpg", crop, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        kind = "jpeg"
    data = base64.b64encode(encoded.tobytes()).decode("ascii")
    return _EMBEDDED_PNG.sub(lambda _: f'data:image/{kind};base64,{data}"', svg_text, count=1), kind


def _cycle_styles():
    while True:
        yield from _DETECTOR_STYLES


def _number(value, digits: int = 4) -> str:
    """A cell: ``digits`` significant figures, "–" when missing."""
    return "–" if value is None or not math.isfinite(value) else f"{value:.{digits}g}"


def _truth_pose(rows: list[dict]) -> list[tuple[str, str]]:
    """The truth pose of an item's rows: angle-axis (angle and Rodrigues vector in degrees), t in mm, tilt and
    distance; "–" for what the rows do not hold."""
    row = next((r for r in rows if r.get("true_rvec_x") is not None), rows[0] if rows else {})
    rvec = [row.get(f"true_rvec_{k}") for k in "xyz"]
    t = [row.get(f"true_t{k}_mm") for k in "xyz"]
    if all(v is not None for v in rvec):
        degrees = np.degrees(np.asarray(rvec, dtype=np.float64))
        angle = float(np.linalg.norm(degrees))
        rotation = f"{angle:.3f}°"
        axis = "(" + ", ".join(f"{v:+.4f}" for v in degrees / angle) + ")" if angle > 0 else "– (no rotation)"
        vector = "(" + ", ".join(f"{v:+.3f}" for v in degrees) + ")"
    else:
        rotation = axis = vector = "–"
    translation = "(" + ", ".join(f"{v:+.2f}" for v in t) + ")" if all(v is not None for v in t) else "–"
    return [
        ("rotation angle", rotation),
        ("rotation axis (unit, camera frame)", axis),
        ("Rodrigues vector (°)", vector),
        ("translation t (mm)", translation),
        ("tilt", "–" if row.get("tilt_deg") is None else f"{row['tilt_deg']:.2f}°"),
        ("distance", "–" if row.get("distance_mm") is None else f"{row['distance_mm']:.1f} mm"),
    ]


ESTIMATE_HEADER = ("detector", "estimator", "subset", "points", "ok", "δθ °", "Δt mm", "corner RMS px", "reason")


def _estimate_table(rows: list[dict]) -> list[dict]:
    """Every detector × estimator × subset row of an item: cells in :data:`ESTIMATE_HEADER`'s order, a failed
    row's errors "–" (never 0) and its reason; a detection-only row (no estimator) as "(detection)"."""
    order = {name: k for k, name in enumerate(SUBSETS)}
    table = []
    for r in sorted(
        rows, key=lambda r: (r["detector"], r["estimator"], order.get(r["subset"], len(order)), r["subset"])
    ):
        scored = bool(r["ok"])
        table.append(
            {
                "cells": [
                    r["detector"],
                    r["estimator"] or "(detection)",
                    r["subset"] or "–",
                    r["n_points"],
                    "yes" if scored else "no",
                    _number(r.get("rot_err_deg")) if scored else "–",
                    _number(r.get("trans_err_mm")) if scored else "–",
                    _number(r.get("corner_rms_px"), 3),
                    r.get("reason") or ("" if scored else "failed (no reason recorded)"),
                ],
                "ok": scored,
            }
        )
    return table


def _detection(rows: list[dict], detected: dict[str, tuple[np.ndarray, np.ndarray]]) -> list[dict]:
    """Per detector: its status (the rows' ``detect_status``, else the detection-only row's reason), the corners
    with residuals in the corner file, and the corner RMS."""
    table = []
    for detector in sorted({r["detector"] for r in rows}):
        mine = [r for r in rows if r["detector"] == detector]
        status = next((r["detect_status"] for r in mine if r.get("detect_status")), "")
        failed = next((r.get("reason") for r in mine if not r["estimator"] and not r["ok"]), "")
        if not status:
            status = f"failed: {failed}" if failed else "–"
        table.append(
            {
                "detector": detector,
                "status": status,
                "reason": failed or "",
                "corners": len(detected[detector][0]) if detector in detected else "–",
                "rms": _number(next((r["corner_rms_px"] for r in mine if r.get("corner_rms_px") is not None), None), 3),
            }
        )
    return table


#: Detectors drawn (and tabled, with every failed row) in one item's section: a section's size does not grow
#: with the number of detectors.
MAX_ITEM_DETECTORS = 6


def _shown_detectors(rows: list[dict], detected: dict[str, tuple[np.ndarray, np.ndarray]]) -> set[str]:
    """At most :data:`MAX_ITEM_DETECTORS` detectors of an item: the largest RMS corner residual on it (from the
    corner file, else the rows' ``corner_rms_px``; a detector with neither last), ties by name."""
    names = sorted({r["detector"] for r in rows} | set(detected))
    if len(names) <= MAX_ITEM_DETECTORS:
        return set(names)

    def residual(detector: str) -> float:
        if detector in detected and len(detected[detector][1]):
            return float(np.sqrt(np.mean(np.sum(detected[detector][1] ** 2, axis=1))))
        given = [r["corner_rms_px"] for r in rows if r["detector"] == detector and r.get("corner_rms_px") is not None]
        return max(given) if given else -math.inf

    return set(sorted(names, key=lambda d: (-residual(d), d))[:MAX_ITEM_DETECTORS])


def _detected_corners(corners: dict[str, np.ndarray] | None, item: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The corner file's rows of ``item`` per detector: (true positions (K, 2), residuals (K, 2)), pixels."""
    if corners is None:
        return {}
    mine = np.asarray(corners["item"]) == item
    found = {}
    for detector in sorted(set(np.asarray(corners["detector"])[mine])):
        rows = mine & (np.asarray(corners["detector"]) == detector)
        origin = np.column_stack([corners["u_true"][rows], corners["v_true"][rows]]).astype(np.float64)
        residual = np.column_stack([corners["du"][rows], corners["dv"][rows]]).astype(np.float64)
        found[detector] = (origin, residual)
    return found


def _figure_of(
    item: str, image: str, dataset: Path | None, detected: dict, magnification: float | None
) -> tuple[str, str, str, float | None]:
    """The item figure as inline SVG and its image's format ("png", "jpeg"), or "" and why not; the
    magnification used."""
    if dataset is None:
        return "", "", "no dataset folder given: the image needs the generated folder", None
    image_path, why = inside(dataset, image)
    if image_path is None:
        return "", "", f"image not shown: {why}", None
    truth_path, truth_why = inside(dataset, f"{item}.json")
    if truth_path is None:
        return "", "", f"image not shown: ground truth {truth_why}", None
    from checkerpose.eval.items import read_image  # OpenCV only when an image is drawn

    try:
        grey = grey8(read_image(image_path))
        true_uv = truth_corners(truth_path)
    except (ReportError, ValueError) as error:
        return "", "", f"image not shown: {error}", None
    residuals = np.vstack([r for _, r in detected.values()]) if detected else np.empty((0, 2))
    used = magnification if magnification is not None else magnification_for(residuals, true_uv)
    try:
        with svg_context():
            figure, crop = item_figure(grey, true_uv, detected, used)
            text, kind = compact_svg(svg(figure), crop)
            return text, kind, "", used
    except ValueError as error:
        return "", "", f"image not shown: {image!r}: {error}", None


def item_sections(
    rows: list[dict],
    corners: dict[str, np.ndarray] | None,
    dataset: Path | None,
    items: Sequence[str],
    *,
    magnification: float | None = None,
) -> tuple[list[dict], list[str]]:
    """One section per item of ``items`` (in that order) for ``_items.html.j2``, and notes on what could not be
    shown.

    Parameters
    ----------
    rows : list of dict
        Result rows (:func:`~checkerpose.eval.results.read_results`).
    corners : dict of arrays, optional
        The run's corner residuals (:func:`~checkerpose.eval.results.read_corners`); None: no detected corners
        drawn.
    dataset : path, optional
        The generated folder; images and truth files are read only from inside it. None: no figures.
    items : sequence of str
        The items to show (the report chooses which); one named twice gets one section, at its first place.
    magnification : float, optional
        Residual vectors drawn this many times their length; None: chosen per item
        (:func:`magnification_for`). Stated in each caption.

    Returns
    -------
    sections : list of dict
        Keys: ``anchor`` (:func:`item_anchor`), ``item``, ``image`` (its name), ``figure`` (inline SVG or ""),
        ``caption``, ``figure_note`` (why there is no figure, or ""), ``magnification`` (float or None),
        ``pose`` (list of (label, value)), ``detection`` (list of dict: detector, status, reason, corners,
        rms), ``header`` (:data:`ESTIMATE_HEADER`), ``estimates`` (list of dict: cells, ok), ``left_out``
        (rows of the detectors not shown, at most :data:`MAX_ITEM_DETECTORS` shown: the largest corner residuals
        on the item; a failed row is always shown) and ``shown_note`` (the sentence saying so, "" when all).
    notes : list of str
        ``"item <name>: <why>"`` for each figure or row set missing.
    """
    if magnification is not None and not (math.isfinite(magnification) and magnification > 0):
        raise ValueError(f"magnification: expected a positive finite number or None, found {magnification!r}")
    dataset = Path(dataset) if dataset is not None else None
    by_item: dict[str, list[dict]] = {}
    for row in rows:
        by_item.setdefault(row["item"], []).append(row)
    sections, notes = [], []
    for item in dict.fromkeys(items):  # an item named twice is one section (one id)
        every = by_item.get(item, [])
        detected = _detected_corners(corners, item)
        shown = _shown_detectors(every, detected)
        detected = {d: found for d, found in detected.items() if d in shown}
        mine = [r for r in every if r["detector"] in shown or not r["ok"]]
        left_out = len(every) - len(mine)
        n_detectors = len({r["detector"] for r in every} | set(_detected_corners(corners, item)))
        image = next((r["image"] for r in mine if r.get("image")), "")
        if not mine:
            figure, kind, why, used = "", "", "no result rows for this item", None
        else:
            figure, kind, why, used = _figure_of(item, image, dataset, detected, magnification)
        if why:
            notes.append(f"item {item}: {why}")
        caption = ""
        if figure and not detected:
            caption = "Green rings: true corners. No detected corners (no corner residuals of this item)."
        elif figure:
            caption = (
                f"Green rings: true corners; one marker and colour per detector: its detected corners; arrows: "
                f"residuals (detected − true) magnified ×{used:g}."
            )
        if kind == "jpeg":
            caption += " The image is JPEG-compressed to keep the page small."
        shown_note = ""
        if len(shown) < n_detectors:
            shown_note = f"{len(shown)} of {n_detectors} detectors shown (the largest corner residuals on this item)"
            caption += f" {shown_note}; the tables keep their rows and every failed row."
        sections.append(
            {
                "anchor": item_anchor(item),
                "item": item,
                "image": image,
                "figure": figure,
                "caption": caption,
                "figure_note": why,
                "magnification": used,
                "pose": _truth_pose(mine) if mine else [],
                "detection": _detection(mine, detected),
                "header": ESTIMATE_HEADER,
                "estimates": _estimate_table(mine),
                "left_out": left_out,
                "shown_note": shown_note,
            }
        )
    return sections, notes


# ------------------------------------------------------------------------------------------ the worst items


def _thumbnail_caption(row: dict) -> str:
    """``item — detector: δθ 0.1234°``, or ``item — detector: failed: reason`` for a failed row."""
    head = f"{isolate(row['item'])} — {isolate(row['detector'])}"  # a right-to-left name reorders nothing
    if row.get("ok") and row.get("rot_err_deg") is not None:
        return f"{head}: δθ {row['rot_err_deg']:.4f}°"
    if row.get("ok"):
        return f"{head}: no pose error"
    return f"{head}: failed: {isolate(row.get('reason') or 'no reason recorded')}"


def _corner_columns(corners: dict[str, np.ndarray] | list[dict] | None) -> dict[str, np.ndarray] | None:
    """Corner residuals as columns (:func:`~checkerpose.eval.results.read_corners`'s form) from either that
    form or a list of row dicts (the gate's :class:`~checkerpose.eval.regress.Evidence`)."""
    if corners is None or isinstance(corners, dict):
        return corners
    keys = ("item", "detector", "u_true", "v_true", "du", "dv")
    return {key: np.asarray([c[key] for c in corners], dtype=object if key in keys[:2] else np.float64) for key in keys}


def item_thumbnails(
    rows: list[dict],
    corners: dict[str, np.ndarray] | list[dict] | None,
    folder: Path,
    *,
    limit: int,
    caption: Callable[[dict], str] | None = None,
    max_side: int = 380,
    broken_truth: str = "raise",
) -> tuple[list[dict], list[str]]:
    """Thumbnails of the first ``limit`` distinct items of ``rows`` (the caller orders them, worst first): the
    image cropped to its true corners (green rings) with the row's detector's detected corners (dots), drawn by
    :func:`corner_overlay_png`; and a note for each of those items that cannot be shown.

    Parameters
    ----------
    rows : list of dict
        Result rows (:func:`~checkerpose.eval.results.read_results`) in the order to show; an item's first row
        is its thumbnail's (its ``image``, ``detector`` and caption), later rows of it are skipped.
    corners : dict of arrays, or list of dict, or None
        Corner residuals: :func:`~checkerpose.eval.results.read_corners`'s columns, or rows with ``item``,
        ``detector``, ``u_true``, ``v_true``, ``du``, ``dv`` (pixels). Detected = true + residual. None, or
        none of the row's item and detector (e.g. a failed detection): the true corners only.
    folder : Path
        The dataset folder: the image and ``<item>.json`` (the truth) are read only from inside it
        (:func:`~checkerpose.eval.report_files.inside`).
    limit : int
        How many items to try (≥ 0); one that cannot be shown is noted, not replaced by the next.
    caption : callable, optional
        row → the thumbnail's caption; default ``item — detector: δθ …°`` or ``… failed: reason``.
    max_side : int
        The thumbnail's longest side at most, pixels.
    broken_truth : {"raise", "note"}
        A truth file that cannot be read (:func:`~checkerpose.eval.report_files.truth_corners`): raise its
        :class:`~checkerpose.eval.report_files.ReportError`, or note it and go on.

    Returns
    -------
    thumbs : list of dict
        In ``rows``' order: ``item``, ``png`` (base64 PNG), ``caption``, ``anchor`` (:func:`item_anchor`).
    notes : list of str
        ``"item <name>: <why>"`` for each tried item not shown (outside the folder, missing, unreadable).
    """
    if broken_truth not in ("raise", "note"):
        raise ValueError(f"broken_truth: expected 'raise' or 'note', found {broken_truth!r}")
    if not (isinstance(limit, int) and limit >= 0):
        raise ValueError(f"limit: expected a whole number ≥ 0, found {limit!r}")
    from checkerpose.eval.items import read_image  # OpenCV only when a thumbnail is drawn

    caption = caption or _thumbnail_caption
    columns = _corner_columns(corners)
    first: dict[str, dict] = {}
    for row in rows:
        first.setdefault(row["item"], row)
    thumbs, notes = [], []
    for item, row in list(first.items())[:limit]:
        image_path, why = inside(Path(folder), row.get("image") or "")
        truth_path, truth_why = inside(Path(folder), f"{item}.json")
        if image_path is None or truth_path is None:
            notes.append(f"item {item}: {why or 'ground truth ' + truth_why}")
            continue
        try:
            truth = truth_corners(truth_path)
        except ReportError as error:
            if broken_truth == "raise":
                raise
            notes.append(f"item {item}: {error}")
            continue
        detected = None
        if columns is not None:
            mine = (np.asarray(columns["item"]) == item) & (np.asarray(columns["detector"]) == row["detector"])
            if mine.any():
                u = np.asarray(columns["u_true"], dtype=np.float64)[mine] + np.asarray(columns["du"], np.float64)[mine]
                v = np.asarray(columns["v_true"], dtype=np.float64)[mine] + np.asarray(columns["dv"], np.float64)[mine]
                detected = np.column_stack([u, v])
        try:
            png = corner_overlay_png(grey8(read_image(image_path)), truth, detected, max_side=max_side)
        except ValueError as error:  # an unreadable image, or a truth outside its image: not this image's
            notes.append(f"item {item}: {error}")
            continue
        thumbs.append({"item": item, "png": png, "caption": caption(row), "anchor": item_anchor(item)})
    return thumbs, notes
