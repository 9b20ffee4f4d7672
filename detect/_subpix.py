"""Sub-pixel refinement by ``cv2.cornerSubPix``, shared by ``classic`` and ``sb``.

The half-window is a quarter of the corner spacing (:data:`SUBPIX_WINDOW_FRACTION`): it stays
inside the four squares around each corner, which is where cornerSubPix works best (docs/design.md).
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["SUBPIX_WINDOW_FRACTION", "corner_spacing", "refine_corners"]

#: cornerSubPix half-window as a fraction of the corner spacing (a quarter stays inside the four squares
#: around the corner).
SUBPIX_WINDOW_FRACTION = 0.25
#: cornerSubPix stops after this many iterations or a move below this many pixels.
_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)


def corner_spacing(corners: NDArray, pattern: tuple[int, int]) -> float:
    """Median distance (px) between neighbouring corners, given (cols · rows, [1,] 2) in row-major order."""
    cols, rows = pattern
    grid = np.asarray(corners).reshape(rows, cols, 2)
    return float(
        np.median(
            np.concatenate(
                [
                    np.linalg.norm(np.diff(grid, axis=1), axis=-1).ravel(),
                    np.linalg.norm(np.diff(grid, axis=0), axis=-1).ravel(),
                ]
            )
        )
    )


def refine_corners(image: NDArray, corners: NDArray, spacing: float) -> NDArray[np.float32]:
    """Corners refined by cornerSubPix with a half-window of a quarter of their spacing.

    Parameters
    ----------
    image : ndarray, (H, W) uint8 or float32
        The image cornerSubPix works on.
    corners : ndarray, (M, 1, 2) or (M, 2), float32
        Start positions, px; not modified.
    spacing : float
        The corners' spacing, px (:func:`corner_spacing`).

    Returns
    -------
    ndarray, (M, 2) float32, px
    """
    half = max(2, round(SUBPIX_WINDOW_FRACTION * spacing))
    start = np.array(corners, dtype=np.float32).reshape(-1, 1, 2)  # a copy: cornerSubPix writes in place
    return cv2.cornerSubPix(image, start, (half, half), (-1, -1), _CRITERIA).reshape(-1, 2)
