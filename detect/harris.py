"""``skimage`` (:func:`saddle_grid`): scikit-image saddle points seed the board's grid, which grows by probing.

1. **Candidates.** Saddle points of the image: local maxima of −det H, the Hessian of the image
   smoothed at :data:`SADDLE_SCALE_PX` (``skimage.feature.hessian_matrix``,
   ``skimage.feature.peak_local_max``). A checker corner is a saddle (a dark and a white pair of
   opposite quadrants); so are the L-corners of the board's outline and some clutter, which the
   probes below reject. Large images are first reduced by whole factors
   (``skimage.transform.downscale_local_mean``) to about :data:`CANDIDATE_PIXELS` pixels.
2. **Seeds.** Strongest candidates first. A seed's two lines come from the brightness on a small
   circle around it (four sectors, opposite ones alike); its grid steps are the nearest candidates
   along each line; it must pass the X-junction probe below.
3. **Growth.** Slot by slot, in waves: each empty slot next to the grid is predicted — by a
   homography of the taken slots within two steps (:func:`~checkerpose.detect._verify.local_predictions`),
   else by one of all taken slots — and probed: the four quadrants around it must alternate with
   the colours the slot's parity gives (:func:`~checkerpose.detect._verify.quadrant_contrast`), and
   the blurred X-junction fit (:mod:`checkerpose.detect._xcorner`) started there must stay within
   :data:`PROBE_MATCH_FRACTION` of the spacing. The probe, not a
   candidate list, finds each corner, so growth does not depend on how many saddles survived the
   noise. It stops at the board's outline (the quiet zone has no X-junctions). A grid that spans
   exactly the board's ``pattern`` (either way round) is the board; one that spans less or more is
   not used — which of its slots is which cannot be known — and the next seed is tried.
4. The probes' fits start the blurred X-junction fit inside each corner's 2×2 block of squares
   (:func:`~checkerpose.detect._refine.refine_xcorners`, as for ``classic``; a corner it cannot trust
   is not found, with the reason); :func:`~checkerpose.detect._grid.oriented_detection` resolves the
   orientation and verifies every corner against the image, the grid and the outline.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import map_coordinates
from scipy.spatial import cKDTree
from skimage.feature import hessian_matrix, peak_local_max
from skimage.transform import downscale_local_mean

from checkerpose import Target
from checkerpose.detect._detection import Detection, as_grey_float, detector_docstring, require_checker
from checkerpose.detect._grid import oriented_detection
from checkerpose.detect._refine import refine_xcorners
from checkerpose.detect._verify import (
    MAX_QUADRANT_ASYMMETRY,
    MIN_QUADRANT_CONTRAST_FRACTION,
    WINDOW_FRACTION,
    grid_frame,
    local_predictions,
    quadrant_contrast,
)
from checkerpose.detect._xcorner import fit_xcorners

__all__ = ["saddle_grid"]

#: σ (px, full resolution) of the Hessian whose −det peaks are the candidates.
SADDLE_SCALE_PX = 3.0
#: Candidates are peaks above this fraction of the strongest.
SADDLE_THRESHOLD = 0.05
#: Images larger than about this many pixels are reduced by a whole factor before the candidates.
CANDIDATE_PIXELS = 300_000
#: Seeds tried, strongest candidate first.
MAX_SEEDS = 10
#: Largest angle (degrees) between a seed's line and the candidate taken as its grid step.
STEP_ANGLE_DEG = 15.0
#: A probe's fit must stay within this fraction of the spacing of the predicted slot.
PROBE_MATCH_FRACTION = 0.25
#: Sectors on the circle around a seed (its lines are placed to half a sector: 7.5°).
_RING_SECTORS = 48


def _candidates(grey: NDArray) -> NDArray:
    """Saddle points (M, 2) in (x, y) px, strongest first."""
    factor = max(1, int(np.sqrt(grey.size / CANDIDATE_PIXELS)))
    reduced = downscale_local_mean(grey, (factor, factor)) if factor > 1 else grey
    Hrr, Hrc, Hcc = hessian_matrix(reduced, sigma=SADDLE_SCALE_PX / factor, order="rc", use_gaussian_derivatives=False)
    saddle = np.maximum(-(Hrr * Hcc - Hrc**2), 0.0)
    if not saddle.any():
        return np.empty((0, 2))
    peaks = peak_local_max(saddle, min_distance=2, threshold_rel=SADDLE_THRESHOLD, exclude_border=False)
    strength = saddle[peaks[:, 0], peaks[:, 1]]
    order = np.argsort(-strength, kind="stable")
    # the centre of a reduced pixel: factor · index + (factor − 1) / 2 in full-resolution pixels
    return peaks[order, ::-1] * float(factor) + (factor - 1) / 2.0


def _seed_lines(grey: NDArray, point: NDArray, radius: float) -> NDArray:
    """Unit directions (2, 2) of the two lines crossing at ``point``, from a circle of brightness around it.

    The circle's brightness, averaged with its half-turn (an X-junction is point-symmetric), is split
    into the two arcs of most different mean; the lines run through the arcs' ends.
    """
    half = _RING_SECTORS // 2
    angles = (np.arange(_RING_SECTORS) + 0.5) * 2.0 * np.pi / _RING_SECTORS
    x, y = point[0] + radius * np.cos(angles), point[1] + radius * np.sin(angles)
    profile = map_coordinates(grey, [y, x], order=1, mode="nearest")
    profile = 0.5 * (profile[:half] + profile[half:])
    profile -= profile.mean()
    cumulative = np.concatenate([[0.0], np.cumsum(profile)])
    a, b = np.triu_indices(half + 1, k=1)
    inner = b - a
    keep = (inner > 0) & (inner < half)
    a, b, inner = a[keep], b[keep], inner[keep]
    # mean of one arc minus the other's (the profile's mean is zero)
    contrast = (cumulative[b] - cumulative[a]) * half / (inner * (half - inner))
    best = int(np.argmax(np.abs(contrast)))
    line_angles = np.array([a[best], b[best]]) * np.pi / half
    return np.column_stack([np.cos(line_angles), np.sin(line_angles)])


def _seed_steps(grey: NDArray, points: NDArray, tree: cKDTree, seed: int) -> NDArray | None:
    """The seed's two grid steps (2, 2) px: the nearest candidate along each of its lines."""
    distances, neighbours = tree.query(points[seed], k=min(13, len(points)))
    distances, neighbours = distances[1:], neighbours[1:]
    if len(neighbours) < 2 or not distances[0] > 0:
        return None
    radius = float(np.clip(0.35 * distances[0], 3.0, 10.0))
    lines = _seed_lines(grey, points[seed], radius)
    vectors = points[neighbours] - points[seed]
    cosines = np.abs(vectors @ lines.T) / np.linalg.norm(vectors, axis=1)[:, None]
    steps = []
    for k in range(2):
        along = np.flatnonzero(cosines[:, k] >= np.cos(np.radians(STEP_ANGLE_DEG)))
        if len(along) == 0:
            return None
        steps.append(vectors[along[0]])  # neighbours come nearest first
    return np.array(steps)


def _homography(slots: NDArray, points: NDArray) -> NDArray | None:
    """A homography (3, 3) of grid slots → px from every taken slot (an affine map from three)."""
    if len(slots) >= 4:
        H, _ = cv2.findHomography(slots.astype(np.float64), points, 0)
        if H is not None and np.all(np.isfinite(H)) and abs(np.linalg.det(H)) > 1e-12:
            return H
    if len(slots) >= 3:
        design = np.column_stack([slots, np.ones(len(slots))])
        affine, _, rank, _ = np.linalg.lstsq(design, points, rcond=None)
        if rank == 3:
            return np.vstack([affine.T, [0.0, 0.0, 1.0]])
    return None


def _probe(
    grey: NDArray, points: NDArray, directions: NDArray, spacing: NDArray, polarity: NDArray, board_contrast: float
) -> tuple[NDArray[np.bool_], NDArray]:
    """Which predicted slots (M, 2) hold an X-junction of the expected polarity (M,) (the sign of
    :func:`~checkerpose.detect._verify.quadrant_contrast` there), and the fitted corners (M, 2)."""
    height, width = grey.shape
    found = (
        np.all(np.isfinite(points), axis=1)
        & (points[:, 0] >= 0)
        & (points[:, 0] <= width - 1)
        & (points[:, 1] >= 0)
        & (points[:, 1] <= height - 1)
    )
    fitted = np.full_like(points, np.nan)
    contrast, asymmetry = quadrant_contrast(grey, np.where(found[:, None], points, np.nan), directions)
    with np.errstate(invalid="ignore"):
        found &= (contrast * polarity >= MIN_QUADRANT_CONTRAST_FRACTION * board_contrast) & (
            asymmetry <= MAX_QUADRANT_ASYMMETRY * np.abs(contrast)
        )
    if found.any():
        fit = fit_xcorners(grey, points[found], directions[found], WINDOW_FRACTION * spacing[found])
        with np.errstate(invalid="ignore"):
            agree = (np.linalg.norm(fit.corners - points[found], axis=1) <= PROBE_MATCH_FRACTION * spacing[found]) & (
                fit.contrast * polarity[found] < 0
            )  # b > 0 where the +i, +j quadrant is dark: c < 0
        fitted[found] = fit.corners
        found[np.flatnonzero(found)[~agree]] = False
    return found, fitted


def _fits_board(extent: tuple[int, int], pattern: tuple[int, int]) -> bool:
    (width, height), (cols, rows) = extent, pattern
    return (width <= cols and height <= rows) or (width <= rows and height <= cols)


def _grow(grey: NDArray, seed_point: NDArray, steps: NDArray, pattern: tuple[int, int]) -> dict | None:
    """The grid grown from a seed: {(i, j): px}, or None when the seed is no X-junction or the grid
    outgrows the board."""
    cols, rows = pattern
    reach = max(cols, rows) + 1
    size = 2 * reach + 1
    grid = np.full((size * size, 2), np.nan)  # slot (i, j) at row (j + reach) · size + (i + reach)

    def flat(slots: NDArray) -> NDArray:
        return (slots[:, 1] + reach) * size + slots[:, 0] + reach

    seed_directions = np.array([steps])
    seed_contrast, seed_asymmetry = quadrant_contrast(grey, seed_point[None], seed_directions)
    if not (np.isfinite(seed_contrast[0]) and seed_asymmetry[0] <= MAX_QUADRANT_ASYMMETRY * abs(seed_contrast[0])):
        return None
    board_contrast, sign = abs(float(seed_contrast[0])), float(np.sign(seed_contrast[0]))
    # the first wave: the seed and its cross, from the seed's steps
    frontier = np.array([(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)])
    predicted = seed_point + frontier @ steps
    directions = np.repeat(seed_directions, len(frontier), axis=0)
    spacing = np.full(len(frontier), np.linalg.norm(steps, axis=1).min())
    support: dict[tuple[int, int], int] = {}  # taken neighbours of a slot when it was last probed
    around = np.array([(di, dj) for dj in (-1, 0, 1) for di in (-1, 0, 1) if di or dj])
    first = True
    while True:
        polarity = sign * np.where(frontier.sum(axis=1) % 2 == 0, 1.0, -1.0)
        found, fitted = _probe(grey, predicted, directions, spacing, polarity, board_contrast)
        if first and not found[0]:
            return None  # the seed itself is no X-junction
        first = False
        grid[flat(frontier[found])] = fitted[found]
        taken = np.all(np.isfinite(grid), axis=1)
        slots = np.column_stack([np.flatnonzero(taken) % size - reach, np.flatnonzero(taken) // size - reach])
        extent = tuple(int(v) for v in slots.max(axis=0) - slots.min(axis=0) + 1)
        if not _fits_board(extent, pattern):
            return None  # wider than the board: a larger checker pattern, or clutter
        # the next wave: the empty slots next to the grid, again where more of their neighbours are taken
        near = np.unique((slots[:, None, :] + around[None]).reshape(-1, 2), axis=0)
        near = near[np.all(np.abs(near) < reach, axis=1)]
        near = near[~taken[flat(near)]]
        count = taken[flat((near[:, None, :] + around[None]).reshape(-1, 2))].reshape(len(near), -1).sum(axis=1)
        fresh = np.array([count[k] > support.get((int(i), int(j)), 0) for k, (i, j) in enumerate(near)], bool)
        frontier, count = near[fresh], count[fresh]
        H = _homography(slots, grid[taken]) if len(frontier) else None
        if H is None:
            break
        support.update({(int(i), int(j)): int(c) for (i, j), c in zip(frontier, count)})
        frontier_slots = frontier.astype(np.float64)
        global_points = cv2.perspectiveTransform(frontier_slots[None], H)[0]
        directions, spacing = grid_frame(H, frontier_slots)
        predicted = local_predictions(grid, (size, size), taken, frontier + reach, min_points=5)
        predicted = np.where(np.isfinite(predicted), predicted, global_points)
    return {(int(k % size - reach), int(k // size - reach)): grid[k] for k in np.flatnonzero(taken)}


def _assemble(grey: NDArray, points: NDArray, pattern: tuple[int, int]) -> tuple[NDArray | None, str]:
    """Candidates → (rows, cols, 2) corners in a row-major grid order (NaN in holes), or None and why."""
    cols, rows = pattern
    tree = cKDTree(points)
    covered = np.zeros(len(points), bool)  # inside a grid already grown (and not the board)
    largest, seeds = (0, 0), 0
    for seed in range(len(points)):
        if seeds == MAX_SEEDS:
            break
        if covered[seed]:
            continue
        steps = _seed_steps(grey, points, tree, seed)
        if steps is None:
            continue
        seeds += 1
        grid = _grow(grey, points[seed], steps, pattern)
        if grid is None:
            continue
        slots = np.array(list(grid))
        i0, j0 = slots.min(axis=0)
        width, height = (int(v) for v in slots.max(axis=0) - slots.min(axis=0) + 1)
        if (width, height) in ((cols, rows), (rows, cols)):
            array = np.full((height, width, 2), np.nan)
            for (i, j), point in grid.items():
                array[j - j0, i - i0] = point
            return (array if (width, height) == (cols, rows) else array.transpose(1, 0, 2)), ""
        largest = max(largest, (width, height), key=lambda e: e[0] * e[1])
        grown = np.array(list(grid.values()))
        covered |= cKDTree(grown).query(points)[0] <= 0.25 * np.median(np.linalg.norm(steps, axis=1))
    return None, (
        f"no grid of the board's {cols} × {rows} corners grew from {seeds} seeds among {len(points)} "
        f"saddle points (largest {largest[0]} × {largest[1]})"
    )


@detector_docstring
def saddle_grid(image: object, target: Target) -> Detection:
    """Detect the inner corners with scikit-image saddle points and grid growth by X-junction probes.

    ``partial`` also where slots of the board's grid hold no X-junction.
    """
    require_checker(target, "skimage")
    grey = as_grey_float(image)
    n = len(target.corners())
    points = _candidates(grey)
    if len(points) < 3:
        return Detection.not_found(n, f"found {len(points)} saddle points, too few to seed a grid", "skimage")
    grid, reason = _assemble(grey, points, target.pattern)
    if grid is None:
        return Detection.not_found(n, reason, "skimage")
    return oriented_detection(grey, grid.reshape(-1, 2), target, "skimage", refine_xcorners)


#: The target kinds ``skimage`` takes (:func:`checkerpose.detect.target_kinds`).
saddle_grid.target_kinds = ("checker",)  # type: ignore[attr-defined]
