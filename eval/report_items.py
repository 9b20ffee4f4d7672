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
import re

import numpy as np

__all__ = [
    "DETECTED_BGR",
    "TRUE_BGR",
    "corner_overlay_png",
    "item_anchor",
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

    Raises
    ------
    ValueError
        A true corner outside the image [0, W] × [0, H] (the truth is not this image's), or ``max_side`` < 1.
    """
    height, width = shape
    if max_side < 1:
        raise ValueError(f"max_side: expected a positive number of pixels, found {max_side!r}")
    outside = (true_uv[:, 0] < 0) | (true_uv[:, 0] > width) | (true_uv[:, 1] < 0) | (true_uv[:, 1] > height)
    if outside.any():
        first = true_uv[np.argmax(outside)]
        raise ValueError(
            f"true_uv: expected corners inside the {width}×{height} image, found {int(outside.sum())} of "
            f"{len(true_uv)} outside it (e.g. ({first[0]:.1f}, {first[1]:.1f})): is the truth this image's?"
        )
    low = np.floor(true_uv.min(axis=0) - crop_margin_px).astype(int)
    high = np.ceil(true_uv.max(axis=0) + crop_margin_px).astype(int)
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
        ``grey`` not an 8-bit (H, W) image, corners not finite (N, 2) arrays, or a true corner outside the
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
