"""The printed target as a texture: squares and quiet zone on one grid of texels.

One texel grid covers the whole printed target (squares and quiet zone), so
the renderer draws it on one rectangle with nearest filtering — every edge
falls on a texel boundary, exactly where the target frame puts it. Square
(column i, row j) is dark when i + j is even: the top-left square is dark.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from checkerpose import Target

__all__ = ["target_texture", "texels_per_square", "texture_shape"]

MAX_TEXELS_PER_SQUARE = 64


def texels_per_square(target: Target) -> int:
    """Smallest k ≤ 64 for which the quiet zone is a whole number of texels of square_mm / k.

    Raises
    ------
    ValueError
        If no such k exists (margin_mm not a multiple of square_mm / 64).
    """
    ratio = target.margin_mm / target.square_mm
    for k in range(1, MAX_TEXELS_PER_SQUARE + 1):
        if abs(ratio * k - round(ratio * k)) <= 1e-9 * max(1.0, ratio * k):
            return k
    raise ValueError(
        f"expected margin_mm to be a multiple of square_mm/{MAX_TEXELS_PER_SQUARE} "
        f"({target.square_mm / MAX_TEXELS_PER_SQUARE:g} mm), found margin_mm = {target.margin_mm:g} mm"
    )


def _margin_texels(target: Target, k: int) -> int:
    """The quiet zone's width in texels of square_mm / k."""
    return round(target.margin_mm / target.square_mm * k)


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
        As :func:`texels_per_square`, when ``k`` is not given and no k fits the margin.
    """
    k = texels_per_square(target) if k is None else int(k)
    margin = _margin_texels(target, k)
    return target.squares_y * k + 2 * margin, target.squares_x * k + 2 * margin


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
        left edge (smallest x).
    texel_mm : float
    """
    k = texels_per_square(target) if k is None else int(k)
    margin = _margin_texels(target, k)
    texture = np.ones(texture_shape(target, k), dtype=np.float32)
    square_row = np.arange(target.squares_y * k) // k
    square_col = np.arange(target.squares_x * k) // k
    dark = (square_row[:, None] + square_col[None, :]) % 2 == 0
    texture[margin : margin + target.squares_y * k, margin : margin + target.squares_x * k][dark] = 0.0
    return texture, target.square_mm / k
