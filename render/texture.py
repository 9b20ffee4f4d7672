"""The printed target as a texture: squares, markers and quiet zone on one grid of texels.

One texel grid covers the whole printed target (squares, markers and quiet zone), so
the renderer draws it on one rectangle with nearest filtering — every edge
falls on a texel boundary, exactly where the target frame puts it. Square
(column i, row j) is dark when i + j is even: the top-left square is dark.

A ``charuco`` target is OpenCV's ``cv2.aruco.CharucoBoard`` layout (OpenCV ≥ 4.6, not its legacy
pattern), texel for texel as ``CharucoBoard.generateImage`` draws it at ``square_mm / k`` a pixel:
the same dark squares (the top-left one dark, on every board), and in each white square, taken
row-major from the top-left, the next ArUco marker of the dictionary (ids 0, 1, …), of side
``marker_mm``, centred, with a black border of one cell and its bits as
``cv2.aruco.getPredefinedDictionary(...).generateImageMarker`` draws them. OpenCV's chessboard
corner ids are then row-major from the top-left too: id i is ``Target.corners()[i]``.
"""

from __future__ import annotations

from fractions import Fraction

import cv2
import numpy as np
from numpy.typing import NDArray

from checkerpose import Target

__all__ = ["charuco_marker_bits", "target_texture", "texels_per_square", "texture_shape"]

#: The largest k a checker's texture takes: its only constraint is the quiet zone.
MAX_TEXELS_PER_SQUARE = 64
#: The largest k a charuco board's texture takes: its margin, marker offset and marker cell must all be whole
#: texels (e.g. marker_mm = 0.7 · square_mm with 4×4 bits needs k = 60). At 256 a 12 × 9 board is 3072 × 2304
#: texels (28 MB of float32); the renderer's bitmap and the oracle's polygons grow as k².
MAX_CHARUCO_TEXELS_PER_SQUARE = 256
#: Relative tolerance of "a whole number of texels" (millimetres given as decimals).
_WHOLE_TOLERANCE = 1e-9
#: The width of a marker's black border, in cells (OpenCV's default borderBits).
MARKER_BORDER_BITS = 1


def _is_whole(value: float) -> bool:
    return abs(value - round(value)) <= _WHOLE_TOLERANCE * max(1.0, abs(value))


def _marker_cells(target: Target) -> int:
    """A marker's side in cells: its dictionary's bits plus the black border on both sides."""
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, target.dictionary))
    return int(dictionary.markerSize) + 2 * MARKER_BORDER_BITS


#: The names of :func:`_texel_fractions`' lengths (they name them in messages too).
_MARGIN = "margin_mm"
_OFFSET = "the marker's offset (square_mm − marker_mm) / 2"


def _cell_name(target: Target) -> str:
    """The name of a marker cell's length in :func:`_texel_fractions`."""
    return f"a marker cell marker_mm / {_marker_cells(target)}"


def _texel_fractions(target: Target) -> dict[str, float]:
    """The lengths that must be whole texels, as fractions of square_mm (a texel is square_mm / k)."""
    fractions = {_MARGIN: target.margin_mm / target.square_mm}
    if target.kind == "charuco":
        fractions[_OFFSET] = (target.square_mm - target.marker_mm) / 2 / target.square_mm
        fractions[_cell_name(target)] = target.marker_mm / _marker_cells(target) / target.square_mm
    return fractions


def texels_per_square(target: Target) -> int:
    """Smallest k for which every length of the target's texture is a whole number of texels of square_mm / k.

    A checker: the quiet zone (k ≤ :data:`MAX_TEXELS_PER_SQUARE`). A charuco board: the quiet zone, the
    marker's offset in its square ((square_mm − marker_mm) / 2) and a marker cell (marker_mm / (bits + 2))
    (k ≤ :data:`MAX_CHARUCO_TEXELS_PER_SQUARE`).

    Raises
    ------
    ValueError
        If no such k exists, naming each length and the k it would need on its own.
    """
    limit = MAX_CHARUCO_TEXELS_PER_SQUARE if target.kind == "charuco" else MAX_TEXELS_PER_SQUARE
    fractions = _texel_fractions(target)
    for k in range(1, limit + 1):
        if all(_is_whole(fraction * k) for fraction in fractions.values()):
            return k
    if target.kind == "checker":
        raise ValueError(
            f"expected margin_mm to be a multiple of square_mm/{limit} "
            f"({target.square_mm / limit:g} mm), found margin_mm = {target.margin_mm:g} mm"
        )
    cells = _marker_cells(target)
    needs = []
    for name, fraction in fractions.items():
        alone = next((k for k in range(1, limit + 1) if _is_whole(fraction * k)), None)
        approx = Fraction(fraction).limit_denominator(10**6)
        needs.append(
            f"{name} = {fraction * target.square_mm:g} mm = {approx} of square_mm "
            + (f"(k = {alone} alone)" if alone else f"(no k ≤ {limit})")
        )
    raise ValueError(
        f"expected a charuco board whose lengths are whole texels of square_mm / k for one k ≤ {limit}, found "
        f"square_mm = {target.square_mm:g}, marker_mm = {target.marker_mm:g}, margin_mm = {target.margin_mm:g}: "
        + "; ".join(needs)
        + "; choose marker_mm and margin_mm as simple fractions of square_mm (e.g. marker_mm = "
        f"{Fraction(cells, cells + 2)} · square_mm = {target.square_mm * cells / (cells + 2):.12g} mm, whose cell "
        f"equals its offset, k = {cells + 2}, and margin_mm a multiple of square_mm / {cells + 2})"
    )


def _whole_texels(target: Target, k: int) -> dict[str, int]:
    """Each length of :func:`_texel_fractions` in texels of square_mm / k, refusing a k that leaves a fraction."""
    texels = {}
    for name, fraction in _texel_fractions(target).items():
        if not _is_whole(fraction * k) and target.kind == "charuco":
            raise ValueError(
                f"expected k (texels a square) to make {name} a whole number of texels, found k = {k}: "
                f"{fraction * k:g} texels (texels_per_square gives {texels_per_square(target)})"
            )
        texels[name] = round(fraction * k)
    return texels


def texture_shape(target: Target, k: int | None = None) -> tuple[int, int]:
    """The shape of :func:`target_texture`'s texture (same parameters), without building it.

    Returns
    -------
    (rows, cols) : (int, int)
        Texels: the squares plus the quiet zone on both sides, ``squares_y · k + 2 · margin`` by
        ``squares_x · k + 2 · margin`` with ``margin = margin_mm / square_mm · k``.

    Raises
    ------
    ValueError
        As :func:`texels_per_square`, when ``k`` is not given and no k fits; for a charuco board, a ``k``
        that leaves a length of the board a fraction of a texel.
    """
    k = texels_per_square(target) if k is None else int(k)
    margin = _whole_texels(target, k)[_MARGIN]
    return target.squares_y * k + 2 * margin, target.squares_x * k + 2 * margin


def charuco_marker_bits(target: Target, marker_id: int) -> NDArray[np.float32]:
    """One marker of a charuco target's dictionary, one value a cell: 0 black, 1 white.

    Returns
    -------
    ndarray, shape (bits + 2, bits + 2), float32
        Its black border of one cell and its bits, as ``generateImageMarker`` draws them (row 0 at the top).
    """
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, target.dictionary))
    cells = _marker_cells(target)
    image = dictionary.generateImageMarker(int(marker_id), cells, borderBits=MARKER_BORDER_BITS)
    return (image > 127).astype(np.float32)


def _draw_markers(squares: NDArray[np.float32], target: Target, k: int) -> None:
    """Draw a charuco board's markers into its squares' texels (``squares``: squares_y·k by squares_x·k)."""
    texels = _whole_texels(target, k)
    offset, cell = texels[_OFFSET], texels[_cell_name(target)]
    marker_id = 0
    for row in range(target.squares_y):
        for col in range(target.squares_x):
            if (row + col) % 2 == 0:  # dark square: no marker
                continue
            marker = np.kron(charuco_marker_bits(target, marker_id), np.ones((cell, cell), np.float32))
            top, left = row * k + offset, col * k + offset
            squares[top : top + marker.shape[0], left : left + marker.shape[1]] = marker
            marker_id += 1


def target_texture(target: Target, k: int | None = None) -> tuple[NDArray[np.float32], float]:
    """The target's reflectance pattern: 0 for dark texels, 1 for white.

    Parameters
    ----------
    target : Target
    k : int, optional
        Texels per square side; by default :func:`texels_per_square`.

    Returns
    -------
    texture : ndarray, shape (rows, cols) (:func:`texture_shape`), float32
        Row 0 is the top edge of the printed target (smallest y), column 0 its
        left edge (smallest x). A charuco board's markers sit in its white squares (module docstring).
    texel_mm : float

    Raises
    ------
    ValueError
        As :func:`texture_shape`.
    """
    k = texels_per_square(target) if k is None else int(k)
    margin = _whole_texels(target, k)[_MARGIN]
    texture = np.ones(texture_shape(target, k), dtype=np.float32)
    square_row = np.arange(target.squares_y * k) // k
    square_col = np.arange(target.squares_x * k) // k
    dark = (square_row[:, None] + square_col[None, :]) % 2 == 0
    squares = texture[margin : margin + target.squares_y * k, margin : margin + target.squares_x * k]
    squares[dark] = 0.0
    if target.kind == "charuco":
        _draw_markers(squares, target, k)
    return texture, target.square_mm / k
