"""``skimage``: scikit-image's Harris corners, saddle-filtered, grown into the board's grid, model-refined.

1. Candidates: ``corner_harris`` + ``corner_peaks`` at the scales :data:`SCALES` (σ px; the larger
   ones for blurred images); only saddle points (negative Hessian determinant at the same scale)
   are kept, and of those only the ones whose patch is symmetric under a half-turn about them —
   the X-corners inside the board, not the T- and L-corners of its outline.
2. Grid: from a seed candidate and its two nearest non-parallel neighbours (the local grid steps),
   the grid grows one step at a time: each empty neighbouring slot is predicted by a homography of
   the slots already taken around it (an affine step where too few are), and takes the candidate
   nearest the prediction within :data:`MATCH_FRACTION` of the local spacing. Seeds are tried from
   the middle of the candidates outwards until a grid spans exactly the board's ``pattern`` (either
   way round). A grid that spans less is not the whole board — which of its slots is which cannot
   be known — and is not used.
3. Each corner is refined by the blurred X-junction fit (:mod:`checkerpose.detect._xcorner`);
   :func:`~checkerpose.detect._grid.oriented_detection` resolves the orientation and verifies
   every corner against the image and the grid.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import map_coordinates
from scipy.spatial import cKDTree
from skimage.feature import corner_harris, corner_peaks, hessian_matrix

from checkerpose import Target
from checkerpose.detect._detection import Detection, as_grey_float
from checkerpose.detect._grid import oriented_detection
from checkerpose.detect._verify import WINDOW_FRACTION
from checkerpose.detect._xcorner import fit_xcorners

__all__ = ["skimage"]

#: Gaussian σ (px) of the Harris and Hessian filters; candidates of every scale are pooled.
SCALES = (1.5, 3.0, 5.0)
#: A predicted slot takes the nearest candidate within this fraction of the local corner spacing.
MATCH_FRACTION = 0.3
#: Seeds tried (from the candidates nearest their median outwards).
MAX_SEEDS = 12
#: Candidates closer than this (px) are one.
MERGE_PX = 3.0
#: Patch radius of the point-symmetry test, as a fraction of the median nearest-candidate distance.
SYMMETRY_FRACTION = 0.3
#: Smallest point symmetry of a candidate: an X-junction is symmetric under a half-turn about
#: itself (≈ 1), the T- and L-junctions of the board's outline are not (≤ 0.5).
MIN_POINT_SYMMETRY = 0.7


def _candidates(grey: NDArray) -> NDArray:
    """Saddle points (M, 2) in (x, y) px, pooled over :data:`SCALES`."""
    found = []
    for sigma in SCALES:
        response = corner_harris(grey, sigma=sigma)
        peaks = corner_peaks(response, min_distance=max(3, int(round(sigma))), threshold_rel=0.01)
        if len(peaks) == 0:
            continue
        Hrr, Hrc, Hcc = hessian_matrix(grey, sigma=sigma, order="rc", use_gaussian_derivatives=True)
        det = (Hrr * Hcc - Hrc**2)[peaks[:, 0], peaks[:, 1]]
        if det.min() < 0:
            found.append(peaks[det < 0.02 * det.min()][:, ::-1].astype(np.float64))
    if not found:
        return np.empty((0, 2))
    points = _merge(np.concatenate(found))  # the same corner seen at several scales: the finest scale's
    if len(points) < 2:
        return points
    nearest = cKDTree(points).query(points, k=2)[0][:, 1]
    radius = max(3, int(round(SYMMETRY_FRACTION * np.median(nearest))))
    # a Harris peak of a blurred corner may sit a pixel or two off it: the best nearby centre counts
    shifts = np.array([(dx, dy) for dx in range(-2, 3) for dy in range(-2, 3)], dtype=np.float64)
    scores = np.stack([_point_symmetry(grey, points + shift, radius) for shift in shifts])
    best = np.argmax(scores, axis=0)
    symmetric = scores[best, np.arange(len(points))] >= MIN_POINT_SYMMETRY
    return _merge((points + shifts[best])[symmetric])


def _merge(points: NDArray) -> NDArray:
    """One point of each cluster closer than :data:`MERGE_PX` (the first listed wins)."""
    keep = np.ones(len(points), bool)
    for a, b in sorted(cKDTree(points).query_pairs(MERGE_PX)):
        if keep[a]:
            keep[b] = False
    return points[keep]


def _point_symmetry(grey: NDArray, points: NDArray, radius: int) -> NDArray:
    """1 − |P − P rotated 180°|² / (2 |P − mean P|²) of the disc patch around each point (1: an X-junction)."""
    oy, ox = np.mgrid[-radius:radius + 1, -radius:radius + 1]
    disc = ox**2 + oy**2 <= radius**2
    offsets = np.column_stack([ox[disc], oy[disc]]).astype(np.float64)
    x = points[:, None, 0] + offsets[None, :, 0]
    y = points[:, None, 1] + offsets[None, :, 1]
    patch = map_coordinates(grey, [y.ravel(), x.ravel()], order=1, mode="nearest").reshape(x.shape)
    mirrored = map_coordinates(grey, [(2 * points[:, None, 1] - y).ravel(), (2 * points[:, None, 0] - x).ravel()],
                               order=1, mode="nearest").reshape(x.shape)
    spread = ((patch - patch.mean(axis=1, keepdims=True)) ** 2).sum(axis=1)
    return 1.0 - ((patch - mirrored) ** 2).sum(axis=1) / np.maximum(2.0 * spread, 1e-12)


def _predict(grid: dict, slot: tuple[int, int], steps: NDArray) -> tuple[NDArray, float] | None:
    """Where an empty slot should be, and the local spacing, from the taken slots around it."""
    i, j = slot
    near = [(a, b) for a in range(i - 2, i + 3) for b in range(j - 2, j + 3) if (a, b) in grid]
    if len(near) >= 5 and len({a for a, _ in near}) > 1 and len({b for _, b in near}) > 1:
        source = np.array(near, dtype=np.float64)
        H, _ = cv2.findHomography(source, np.array([grid[s] for s in near]), 0)
        if H is not None:
            ends = cv2.perspectiveTransform(np.array([[[i, j]], [[i + 1, j]], [[i, j + 1]]], np.float64), H)[:, 0]
            return ends[0], float(min(np.linalg.norm(ends[1] - ends[0]), np.linalg.norm(ends[2] - ends[0])))
    for (di, dj), step in (((1, 0), steps[0]), ((-1, 0), -steps[0]), ((0, 1), steps[1]), ((0, -1), -steps[1])):
        if (i - di, j - dj) in grid:
            return grid[(i - di, j - dj)] + step, float(np.linalg.norm(steps, axis=1).min())
    return None


def _grow(points: NDArray, tree: cKDTree, seed: int, pattern: tuple[int, int]) -> dict | None:
    """The grid grown from one seed: {(i, j): point}, or None when it outgrows the board."""
    distances, neighbours = tree.query(points[seed], k=min(9, len(points)))
    vectors = points[neighbours[1:]] - points[seed]
    if len(vectors) < 2:
        return None
    first = vectors[0]
    second = next((v for v in vectors[1:] if abs(np.dot(v, first)) < 0.7 * np.linalg.norm(v) * np.linalg.norm(first)),
                  None)
    if second is None:
        return None
    steps = np.array([first, second])
    grid = {(0, 0): points[seed]}
    used = {seed}
    longest = max(pattern)
    while True:
        added = False
        frontier = {(i + di, j + dj) for i, j in grid for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))} - set(grid)
        for slot in sorted(frontier):
            prediction = _predict(grid, slot, steps)
            if prediction is None:
                continue
            where, spacing = prediction
            distance, index = tree.query(where)
            if distance <= MATCH_FRACTION * spacing and index not in used:
                grid[slot] = points[index]
                used.add(index)
                added = True
        i_values, j_values = [s[0] for s in grid], [s[1] for s in grid]
        if max(i_values) - min(i_values) >= longest or max(j_values) - min(j_values) >= longest:
            return None  # wider than the board: stray saddles outside it, or a wrong step
        if not added:
            return grid


def _assemble(points: NDArray, pattern: tuple[int, int]) -> tuple[NDArray | None, str]:
    """Candidates → (rows, cols, 2) corners in a row-major grid order (NaN in holes), or None and why."""
    cols, rows = pattern
    tree = cKDTree(points)
    order = np.argsort(np.linalg.norm(points - np.median(points, axis=0), axis=1))
    best = 0
    for seed in order[:MAX_SEEDS]:
        grid = _grow(points, tree, int(seed), pattern)
        if grid is None:
            continue
        best = max(best, len(grid))
        i0, j0 = min(s[0] for s in grid), min(s[1] for s in grid)
        width = max(s[0] for s in grid) - i0 + 1
        height = max(s[1] for s in grid) - j0 + 1
        if (width, height) not in ((cols, rows), (rows, cols)):
            continue
        array = np.full((height, width, 2), np.nan)
        for (i, j), point in grid.items():
            array[j - j0, i - i0] = point
        if (width, height) != (cols, rows):
            array = array.transpose(1, 0, 2)
        return array, ""
    return None, f"no grid of the board's {cols} × {rows} corners among {len(points)} saddle points (largest {best})"


def skimage(image: object, target: Target) -> Detection:
    """Detect the inner corners with scikit-image and order them into the target's grid.

    Parameters
    ----------
    image : array_like, (H, W) grey (uint8, uint16 or float in [0, 1]) or H×W×3
    target : Target

    Returns
    -------
    Detection
        ``partial`` when slots of the board's grid hold no saddle point or fail verification.
    """
    grey = as_grey_float(image)
    n = len(target.corners())
    points = _candidates(grey)
    if len(points) < 4:
        return Detection.not_found(n, f"found {len(points)} saddle corners, need the {n} of the board", "skimage")
    grid, reason = _assemble(points, target.pattern)
    if grid is None:
        return Detection.not_found(n, reason, "skimage")
    corners = grid.reshape(-1, 2)
    taken = np.all(np.isfinite(corners), axis=1)
    step_x = np.gradient(grid, axis=1).reshape(-1, 2)
    step_y = np.gradient(grid, axis=0).reshape(-1, 2)
    usable = taken & np.all(np.isfinite(step_x), axis=1) & np.all(np.isfinite(step_y), axis=1)
    spacing = np.minimum(np.linalg.norm(step_x, axis=1), np.linalg.norm(step_y, axis=1))
    refined = np.full_like(corners, np.nan)
    if usable.any():
        fit = fit_xcorners(grey, corners[usable], np.stack([step_x, step_y], axis=1)[usable],
                           WINDOW_FRACTION * spacing[usable])
        refined[usable] = fit.corners
    # a slot whose neighbours are missing keeps its Harris peak; verification decides
    refined[taken & ~usable] = corners[taken & ~usable]
    return oriented_detection(grey, refined, target, "skimage")
