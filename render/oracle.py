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

An occluder (:class:`checkerpose.visibility.Occluder`, in front of the whole board) covers an axis-aligned
rectangle O of the pinhole image: a pixel's value is then ``L_occluder · area(O ∩ pixel)`` plus each region's
``L · (area(polygon ∩ pixel) − area(polygon ∩ (O ∩ pixel)))`` — O ∩ pixel is a box again, so the same
clipping gives it exactly — plus the background for what neither covers.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from checkerpose import Camera, Pose, Target
from checkerpose.render.distorted_sensor import check_board_in_lens, subdivided_lines
from checkerpose.render.texture import target_texture
from checkerpose.visibility import Occluder

__all__ = ["CHORD_TOLERANCE_PX", "oracle_image", "oracle_subdivisions", "target_polygons"]

#: With distortion: the largest distance (pixels) of a polygon's chord from the projected edge it follows.
CHORD_TOLERANCE_PX = 1e-3


@njit(cache=True)
def _clip_area(poly_x, poly_y, n, x0, x1, y0, y1, ax, ay, bx, by):
    """Area of a polygon (n vertices) inside the box [x0, x1] × [y0, y1].

    ax, ay, bx, by are work buffers: n + 8 long for a convex polygon, 2n + 64 for a texel's image through
    a lens (its four gently curved sides cross each side of the box at most twice).

    Sutherland–Hodgman against the four half-planes. A simple polygon that is not convex (a square's
    image through a lens) is clipped correctly too: the pieces may be joined by edges of zero area, which
    the shoelace sum ignores.
    """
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


#: The ``box`` of the kernels below when nothing is in front of the board: it meets no pixel.
_NO_BOX = np.array([np.inf, np.inf, -np.inf, -np.inf])


@njit(cache=True)
def _add_polygon(xs, ys, n, value, image, covered, x_offset, y_offset, ax, ay, bx, by, box):
    """Add ``value`` × (area of the polygon in each pixel, less its part in ``box``) to ``image`` and that area
    to ``covered``.

    The polygon (n vertices, pixels) is clipped against every pixel square of its bounding box, and against
    the box ``(u0, v0, u1, v1)`` (pixels; :data:`_NO_BOX`: none) where it meets the pixel (an occluder hides
    that part); ``image`` and ``covered`` hold the window starting at pixel (x_offset, y_offset).
    """
    height, width = image.shape
    i0 = max(int(np.floor(xs[:n].min() + 0.5)) - x_offset, 0)
    i1 = min(int(np.floor(xs[:n].max() + 0.5)) - x_offset, width - 1)
    j0 = max(int(np.floor(ys[:n].min() + 0.5)) - y_offset, 0)
    j1 = min(int(np.floor(ys[:n].max() + 0.5)) - y_offset, height - 1)
    for j in range(j0, j1 + 1):
        cy = j + y_offset
        for i in range(i0, i1 + 1):
            cx = i + x_offset
            a = _clip_area(xs, ys, n, cx - 0.5, cx + 0.5, cy - 0.5, cy + 0.5, ax, ay, bx, by)
            if a > 0.0:
                hx0, hx1 = max(cx - 0.5, box[0]), min(cx + 0.5, box[2])
                hy0, hy1 = max(cy - 0.5, box[1]), min(cy + 0.5, box[3])
                if hx0 < hx1 and hy0 < hy1:  # the occluder's part of this pixel hides the polygon there
                    a -= _clip_area(xs, ys, n, hx0, hx1, hy0, hy1, ax, ay, bx, by)
                image[j, i] += value * a
                covered[j, i] += a


@njit(cache=True)
def _fill(image, covered, background, x_offset, y_offset, box, box_value):
    """Add the occluder (``box_value`` × its area in each pixel) and the background (the rest) to ``image``."""
    height, width = image.shape
    for j in range(height):
        cy = j + y_offset
        for i in range(width):
            cx = i + x_offset
            hidden = max(0.0, min(cx + 0.5, box[2]) - max(cx - 0.5, box[0])) * max(
                0.0, min(cy + 0.5, box[3]) - max(cy - 0.5, box[1])
            )
            image[j, i] += box_value * hidden + background * max(0.0, 1.0 - covered[j, i] - hidden)


@njit(cache=True)
def _rasterise(polygons, values, background, width, height, x_offset, y_offset, box, box_value):
    """Coverage-weighted image of convex quadrilaterals (P, 4, 2) in pixel coordinates, behind an occluder
    covering ``box`` with radiance ``box_value`` (:data:`_NO_BOX`: none)."""
    image = np.zeros((height, width))
    covered = np.zeros((height, width))
    xs = np.empty(4)
    ys = np.empty(4)
    ax, ay, bx, by = np.empty(12), np.empty(12), np.empty(12), np.empty(12)
    for p in range(polygons.shape[0]):
        for k in range(4):
            xs[k] = polygons[p, k, 0]
            ys[k] = polygons[p, k, 1]
        _add_polygon(xs, ys, 4, values[p], image, covered, x_offset, y_offset, ax, ay, bx, by, box)
    _fill(image, covered, background, x_offset, y_offset, box, box_value)
    return image


@njit(cache=True)
def _rasterise_lattice(
    rows_x, rows_y, columns_x, columns_y, texel_values, m_rows, m_columns, background, width, height, x_offset, y_offset
):
    """Coverage-weighted image of the texels, each a polygon of its four projected sides.

    ``rows_*`` (rows + 1, columns · m_rows + 1) are the projected horizontal texel lines (top to bottom,
    vertices left to right), ``columns_*`` (columns + 1, rows · m_columns + 1) the vertical ones (left to
    right, vertices top to bottom), pixels. Texel (r, c) is bounded by rows r, r + 1 and columns c, c + 1;
    neighbouring texels share their sides' vertices exactly, so no sliver is counted twice or missed.
    """
    rows, columns = texel_values.shape
    n = 2 * m_rows + 2 * m_columns
    xs = np.empty(n)
    ys = np.empty(n)
    cap = 2 * n + 64
    ax, ay, bx, by = np.empty(cap), np.empty(cap), np.empty(cap), np.empty(cap)
    image = np.zeros((height, width))
    covered = np.zeros((height, width))
    for r in range(rows):
        for c in range(columns):
            k = 0
            for i in range(m_rows):  # top side, left to right
                xs[k], ys[k] = rows_x[r, c * m_rows + i], rows_y[r, c * m_rows + i]
                k += 1
            for j in range(m_columns):  # right side, top to bottom
                xs[k], ys[k] = columns_x[c + 1, r * m_columns + j], columns_y[c + 1, r * m_columns + j]
                k += 1
            for i in range(m_rows):  # bottom side, right to left
                xs[k], ys[k] = rows_x[r + 1, (c + 1) * m_rows - i], rows_y[r + 1, (c + 1) * m_rows - i]
                k += 1
            for j in range(m_columns):  # left side, bottom to top
                xs[k], ys[k] = columns_x[c, (r + 1) * m_columns - j], columns_y[c, (r + 1) * m_columns - j]
                k += 1
            _add_polygon(xs, ys, n, texel_values[r, c], image, covered, x_offset, y_offset, ax, ay, bx, by, _NO_BOX)
    _fill(image, covered, background, x_offset, y_offset, _NO_BOX, 0.0)
    return image


def _texel_lines(camera, target, pose, texels_per_square, chord_tolerance_px, subdivisions=None):
    """The texel grid's lines through the lens as polylines: (row lines, m_rows, column lines, m_columns)."""
    texture, texel_mm = target_texture(target, texels_per_square)
    rows, columns = texture.shape
    left, top = -target.size_mm[0] / 2, -target.size_mm[1] / 2
    xs, ys = left + np.arange(columns + 1) * texel_mm, top + np.arange(rows + 1) * texel_mm
    m_rows, m_columns = subdivisions if subdivisions is not None else (None, None)
    row_lines, m_rows = subdivided_lines(
        camera,
        pose,
        np.column_stack([np.full(rows + 1, xs[0]), ys]),
        np.column_stack([np.full(rows + 1, xs[-1]), ys]),
        columns,
        chord_tolerance_px,
        m_rows,
    )
    column_lines, m_columns = subdivided_lines(
        camera,
        pose,
        np.column_stack([xs, np.full(columns + 1, ys[0])]),
        np.column_stack([xs, np.full(columns + 1, ys[-1])]),
        rows,
        chord_tolerance_px,
        m_columns,
    )
    return row_lines, m_rows, column_lines, m_columns


def oracle_subdivisions(
    camera: Camera, target: Target, pose: Pose, texels_per_square: int, chord_tolerance_px: float = CHORD_TOLERANCE_PX
) -> tuple[int, int]:
    """Through a lens: the subdivisions (of the texel rows' lines, of the columns') :func:`oracle_image` chooses at
    ``pose`` for ``chord_tolerance_px`` — to hold them fixed (its ``subdivisions``) at nearby poses."""
    _, m_rows, _, m_columns = _texel_lines(camera, target, pose, texels_per_square, chord_tolerance_px)
    return m_rows, m_columns


def _distorted_oracle(
    camera, target, pose, values, background, texels_per_square, window, chord_tolerance_px, subdivisions=None
):
    """:func:`oracle_image` through the lens: the texel grid's lines as polylines of subdivided chords."""
    texture, _ = target_texture(target, texels_per_square)
    row_lines, m_rows, column_lines, m_columns = _texel_lines(
        camera, target, pose, texels_per_square, chord_tolerance_px, subdivisions
    )
    x, y, w, h = window
    texel_values = np.where(texture > 0.5, values[1], values[0]).astype(np.float64)
    return _rasterise_lattice(
        *(
            np.ascontiguousarray(a)
            for a in (row_lines[..., 0], row_lines[..., 1], column_lines[..., 0], column_lines[..., 1])
        ),
        texel_values,
        m_rows,
        m_columns,
        float(background),
        int(w),
        int(h),
        int(x),
        int(y),
    )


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
    chord_tolerance_px: float = CHORD_TOLERANCE_PX,
    occluder: Occluder | None = None,
    subdivisions: tuple[int, int] | None = None,
) -> NDArray[np.float64]:
    """The exact box-filtered image of the target at ``pose``.

    With lens distortion (``camera.is_distorted``) a texel's sides are curves in the image: each texel
    line is projected through the camera's full model (:meth:`Camera.project`, as ``cv2.projectPoints``)
    as a polyline whose chords stay within ``chord_tolerance_px`` of the curve
    (:func:`~checkerpose.render.distorted_sensor.subdivided_lines`), and each texel's polygon is clipped
    against every pixel square as the pinhole's quadrilaterals are. The error of a pixel's value is then
    below ``chord_tolerance_px`` × (its length of edge, ≤ ~3 px) × the contrast.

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
    chord_tolerance_px : float
        With distortion: the largest distance of a chord from the projected edge, pixels.
    occluder : Occluder, optional
        A card in front of the board, of radiance ``occluder.radiance`` (pinhole cameras only: through a lens
        its outline is curved).
    subdivisions : (int, int), optional
        With distortion: the chords per texel of the rows' and the columns' lines, held fixed
        (:func:`oracle_subdivisions`) instead of chosen for ``chord_tolerance_px`` at this pose.

    Returns
    -------
    image : ndarray, shape (height, width), float64
    """
    if camera.is_distorted:
        if occluder is not None:
            raise ValueError("expected a pinhole camera for the oracle of an occluded board, found lens distortion")
        if not chord_tolerance_px > 0:
            raise ValueError(f"expected chord_tolerance_px > 0, found {chord_tolerance_px!r}")
        check_board_in_lens(camera, pose.apply(target_polygons(target, texels_per_square)[0].reshape(-1, 2)))
        return _distorted_oracle(
            camera,
            target,
            pose,
            (black, white),
            background,
            texels_per_square,
            window if window is not None else (0, 0, camera.width, camera.height),
            chord_tolerance_px,
            subdivisions,
        )
    quads, texel_values = target_polygons(target, texels_per_square)
    camera_points = pose.apply(quads.reshape(-1, 2)).reshape(len(quads), 4, 3)
    pixels = camera.project(camera_points)
    values = np.where(texel_values > 0.5, white, black)
    x, y, w, h = window if window is not None else (0, 0, camera.width, camera.height)
    box = _NO_BOX if occluder is None else np.array(occluder.rectangle, dtype=np.float64)
    radiance = 0.0 if occluder is None else float(occluder.radiance)
    return _rasterise(
        np.ascontiguousarray(pixels), values, float(background), int(w), int(h), int(x), int(y), box, radiance
    )
