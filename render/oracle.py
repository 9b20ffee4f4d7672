"""The exact analytic oracle of the box-filtered image: the guard of the ground truth.

A pinhole projects every flat region of the target to a convex polygon (a
square stays a quadrilateral: lines map to lines). With a box reconstruction
filter, the value of pixel (i, j) is the mean radiance over its square
``[i − ½, i + ½] × [j − ½, j + ½]`` (OpenCV's convention), i.e.
``Σ_regions L_region · area(polygon ∩ pixel)`` plus the background for the
uncovered rest. The areas come from polygon clipping (Sutherland–Hodgman
against the four sides of the pixel) — no sampling anywhere.

The regions are the texels of :func:`checkerpose.render.texture.target_texture`
merged into runs of one value per row, so the oracle and the renderer draw the
very same board.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from checkerpose import Camera, Pose, Target
from checkerpose.render.texture import target_texture

__all__ = ["oracle_image", "target_polygons"]


@njit(cache=True)
def _clip_area(poly_x, poly_y, n, x0, x1, y0, y1):
    """Area of a convex polygon (n vertices) inside the box [x0, x1] × [y0, y1]."""
    # Sutherland–Hodgman against the four half-planes; at most n + 4 vertices.
    cap = n + 8
    ax = np.empty(cap)
    ay = np.empty(cap)
    bx = np.empty(cap)
    by = np.empty(cap)
    for k in range(n):
        ax[k] = poly_x[k]
        ay[k] = poly_y[k]
    count = n
    for side in range(4):
        out = 0
        for k in range(count):
            px, py = ax[k], ay[k]
            qx, qy = ax[(k + 1) % count], ay[(k + 1) % count]
            if side == 0:
                dp, dq = px - x0, qx - x0
            elif side == 1:
                dp, dq = x1 - px, x1 - qx
            elif side == 2:
                dp, dq = py - y0, qy - y0
            else:
                dp, dq = y1 - py, y1 - qy
            if dp >= 0.0:
                bx[out] = px
                by[out] = py
                out += 1
            if (dp >= 0.0) != (dq >= 0.0):
                s = dp / (dp - dq)
                bx[out] = px + s * (qx - px)
                by[out] = py + s * (qy - py)
                out += 1
        count = out
        if count < 3:
            return 0.0
        for k in range(count):
            ax[k] = bx[k]
            ay[k] = by[k]
    area = 0.0
    for k in range(count):
        area += ax[k] * ay[(k + 1) % count] - ax[(k + 1) % count] * ay[k]
    return abs(area) * 0.5


@njit(cache=True)
def _rasterise(polygons, values, background, width, height, x_offset, y_offset):
    """Coverage-weighted image of convex quadrilaterals (P, 4, 2) in pixel coordinates."""
    image = np.zeros((height, width))
    covered = np.zeros((height, width))
    xs = np.empty(4)
    ys = np.empty(4)
    for p in range(polygons.shape[0]):
        for k in range(4):
            xs[k] = polygons[p, k, 0]
            ys[k] = polygons[p, k, 1]
        i0 = max(int(np.floor(xs.min() + 0.5)) - x_offset, 0)
        i1 = min(int(np.floor(xs.max() + 0.5)) - x_offset, width - 1)
        j0 = max(int(np.floor(ys.min() + 0.5)) - y_offset, 0)
        j1 = min(int(np.floor(ys.max() + 0.5)) - y_offset, height - 1)
        for j in range(j0, j1 + 1):
            cy = j + y_offset
            for i in range(i0, i1 + 1):
                cx = i + x_offset
                a = _clip_area(xs, ys, 4, cx - 0.5, cx + 0.5, cy - 0.5, cy + 0.5)
                if a > 0.0:
                    image[j, i] += values[p] * a
                    covered[j, i] += a
    for j in range(height):
        for i in range(width):
            image[j, i] += background * max(0.0, 1.0 - covered[j, i])
    return image


def target_polygons(target: Target, texels_per_square: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The target's flat regions in its own frame: quads (P, 4, 2) in mm and their texel values (P,).

    Texels of equal value that are adjacent along a row are merged into one
    rectangle, which keeps P small.
    """
    texture, texel_mm = target_texture(target, texels_per_square)
    rows, cols = texture.shape
    width_mm, height_mm = target.size_mm
    quads, values = [], []
    for r in range(rows):
        c = 0
        while c < cols:
            end = c
            while end + 1 < cols and texture[r, end + 1] == texture[r, c]:
                end += 1
            x0 = -width_mm / 2 + c * texel_mm
            x1 = -width_mm / 2 + (end + 1) * texel_mm
            y0 = -height_mm / 2 + r * texel_mm
            y1 = -height_mm / 2 + (r + 1) * texel_mm
            quads.append([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
            values.append(texture[r, c])
            c = end + 1
    return np.array(quads), np.array(values, dtype=np.float64)


def oracle_image(
    camera: Camera,
    target: Target,
    pose: Pose,
    black: float,
    white: float,
    background: float,
    texels_per_square: int,
    window: tuple[int, int, int, int] | None = None,
) -> NDArray[np.float64]:
    """The exact box-filtered image of the target at ``pose``.

    Parameters
    ----------
    camera, target, pose
    black, white : float
        Radiance of the dark squares and of the white squares and quiet zone.
    background : float
        Radiance outside the target.
    texels_per_square : int
        As in :func:`~checkerpose.render.texture.target_texture`.
    window : (x, y, width, height), optional
        Only this part of the image (pixels); default the whole image.

    Returns
    -------
    image : ndarray, shape (height, width), float64
    """
    quads, texel_values = target_polygons(target, texels_per_square)
    camera_points = pose.apply(quads.reshape(-1, 2)).reshape(len(quads), 4, 3)
    pixels = camera.project(camera_points)
    values = np.where(texel_values > 0.5, white, black)
    x, y, w, h = window if window is not None else (0, 0, camera.width, camera.height)
    return _rasterise(np.ascontiguousarray(pixels), values, float(background), int(w), int(h), int(x), int(y))
