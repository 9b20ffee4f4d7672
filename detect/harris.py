"""``skimage``: scikit-image's Harris corners, saddle-filtered, refined and ordered into the grid.

1. ``corner_harris`` + ``corner_peaks``; only saddle points (negative Hessian
   determinant) are kept — the X-corners inside the board, not the L-corners
   of its outline.
2. ``corner_subpix`` refines each; points where it does not converge are dropped.
3. Ordering: the convex hull of the points is reduced to four vertices, the
   extreme corners of the grid; a homography from grid indices through them
   predicts every corner, each is matched to the nearest detection within a
   third of the local spacing, and the homography is refitted on all matches
   and matched again. Of the hull's assignments, the one that matches most
   corners is kept; stray hull points that fit no grid position (corners of
   the board's outline) are dropped and the hull is taken again; :func:`~checkerpose.detect._grid.orient` then resolves the
   board's orientation from its square pattern.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray
from skimage.feature import corner_harris, corner_peaks, corner_subpix, hessian_matrix

from checkerpose import Target
from checkerpose.detect._detection import Detection, as_grey_float
from checkerpose.detect._grid import oriented_detection

__all__ = ["skimage"]

MATCH_FRACTION = 1.0 / 3.0  # of the local corner spacing
MIN_PARTIAL_FRACTION = 0.5


def _candidates(grey: NDArray) -> NDArray:
    response = corner_harris(grey, sigma=1.5)
    peaks = corner_peaks(response, min_distance=3, threshold_rel=0.02)
    if len(peaks) == 0:
        return np.empty((0, 2))
    Hrr, Hrc, Hcc = hessian_matrix(grey, sigma=1.5, order="rc", use_gaussian_derivatives=True)
    det = (Hrr * Hcc - Hrc**2)[peaks[:, 0], peaks[:, 1]]
    saddles = peaks[det < 0.1 * det.min()] if det.min() < 0 else peaks[:0]
    if len(saddles) == 0:
        return np.empty((0, 2))
    refined = corner_subpix(grey, saddles, window_size=7)
    refined = refined[np.all(np.isfinite(refined), axis=1)]
    return refined[:, ::-1].astype(np.float64)  # (row, col) → (x, y)


def _quadrilateral(points: NDArray) -> NDArray | None:
    hull = cv2.convexHull(points.astype(np.float32)).reshape(-1, 2)
    perimeter = cv2.arcLength(hull, True)
    for fraction in (0.01, 0.02, 0.04, 0.06, 0.08):
        approximation = cv2.approxPolyDP(hull, fraction * perimeter, True).reshape(-1, 2)
        if len(approximation) == 4:
            return approximation.astype(np.float64)
    return None


def _match(points: NDArray, predicted: NDArray, spacing: NDArray) -> NDArray:
    """Index of the detection nearest each predicted corner, or −1 beyond the tolerance; one-to-one."""
    distances = np.linalg.norm(predicted[:, None] - points[None], axis=-1)
    nearest = np.argmin(distances, axis=1)
    close = distances[np.arange(len(predicted)), nearest] <= MATCH_FRACTION * spacing
    index = np.where(close, nearest, -1)
    values, counts = np.unique(index[index >= 0], return_counts=True)
    for duplicate in values[counts > 1]:
        index[index == duplicate] = -1
    return index


def _fit(points: NDArray, quad: NDArray, cols: int, rows: int, assignment: list[int]):
    grid = np.array([[0, 0], [cols - 1, 0], [cols - 1, rows - 1], [0, rows - 1]], dtype=np.float64)
    H = cv2.getPerspectiveTransform(grid.astype(np.float32), quad[assignment].astype(np.float32))
    j, i = np.mgrid[0:rows, 0:cols]
    indices = np.column_stack([i.ravel(), j.ravel()]).astype(np.float64)
    index = None
    for _ in range(3):
        predicted = cv2.perspectiveTransform(indices[None], H)[0]
        grid_view = predicted.reshape(rows, cols, 2)
        spacing = np.minimum(
            np.linalg.norm(np.gradient(grid_view, axis=1), axis=-1),
            np.linalg.norm(np.gradient(grid_view, axis=0), axis=-1),
        ).ravel()
        index = _match(points, predicted, spacing)
        matched = index >= 0
        if matched.sum() < 4:
            return index
        H, _ = cv2.findHomography(indices[matched], points[index[matched]], 0)
        if H is None:
            return index
    return index


def skimage(image: object, target: Target) -> Detection:
    """Detect the inner corners with scikit-image and order them into the target's grid.

    Parameters
    ----------
    image : array_like, (H, W) grey (uint8, uint16 or float in [0, 1]) or H×W×3
    target : Target

    Returns
    -------
    Detection
        ``partial`` when at least half of the corners were matched to the grid.
    """
    grey = as_grey_float(image)
    cols, rows = target.pattern
    n = cols * rows
    points = _candidates(grey)
    if len(points) < 4:
        return Detection.not_found(n, f"found {len(points)} saddle corners, need the {n} of the board", "skimage")
    best = None
    for _ in range(4):  # drop stray hull points (board-outline corners) that fit no grid position
        quad = _quadrilateral(points)
        if quad is None:
            return Detection.not_found(n, "the detected corners do not outline a four-sided grid", "skimage")
        best = max(
            (_fit(points, quad, cols, rows, [(start + step * k) % 4 for k in range(4)])
             for start in range(4) for step in (1, -1)),
            key=lambda index: int((index >= 0).sum()),
        )
        unmatched = np.setdiff1d(np.arange(len(points)), best[best >= 0])
        hull = cv2.convexHull(points.astype(np.float32), returnPoints=False).ravel()
        stray = np.intersect1d(unmatched, hull)
        if (best >= 0).all() or len(stray) == 0:
            break
        keep = np.setdiff1d(np.arange(len(points)), stray)
        points = points[keep]
    matched = best >= 0
    if matched.sum() < MIN_PARTIAL_FRACTION * n:
        return Detection.not_found(n, f"only {int(matched.sum())} of {n} corners fit the grid", "skimage")
    corners = np.full((n, 2), np.nan)
    corners[matched] = points[best[matched]]
    return oriented_detection(grey, corners, target, "skimage")
