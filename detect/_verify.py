"""Every corner a detector reports is checked against the image and the grid before it counts as found.

Four independent checks, in ``Target.corners()`` order:

1. **Image.** The blurred X-junction model (:mod:`checkerpose.detect._xcorner`) is fitted around
   the detector's corner. The corner counts only if the fit lands within :data:`AGREEMENT_PX` of
   it, the fitted contrast has the sign the target's layout puts at that slot (a dark square where
   the target has one — a corner taken from its neighbour has the opposite sign) and stands above
   the fit residual by :data:`MIN_CONTRAST_TO_RESIDUAL`, and the fitted blur is below
   :data:`MAX_BLUR_FRACTION` of the corner spacing. When the corners are a refinement's own fit
   (:func:`~checkerpose.detect._refine.refine_xcorners`), the fit is the corner and is not compared
   with itself: the refinement's refusal of a fit that moved more than :data:`AGREEMENT_PX` from the
   search's corner plays the agreement check's role, and contrast and blur are judged on that fit.
2. **Grid.** Each corner is predicted by a homography fitted to its verified neighbours (grid
   indices within :data:`NEIGHBOURHOOD`, itself left out); a residual over
   :data:`GEOMETRY_FRACTION` of the local corner spacing fails it — a corner in the wrong slot, a
   scrambled grid, a refinement that jumped. Local fits keep lens distortion out of the residual.
   The worst offender is removed and the rest checked again until all pass.
3. **Outline.** The board's quiet zone is white, so one grid step outside the reported grid (the
   board's outer edge, where the outer squares meet the margin) there is no X-junction — only the
   L-corners of the outer squares. Each slot of that ring is predicted by its verified neighbours'
   homography and probed: the four quadrants around an X-junction alternate (opposite ones alike),
   around an L-corner they do not (:func:`quadrant_contrast`). An X-junction there means the
   reported grid is part of a larger checker pattern (a grid shifted by whole rows or columns keeps
   its colours and its geometry), and no corner of it is verified. Ring slots outside the image
   cannot be probed.
4. Enough of the board must survive: fewer than :data:`MIN_VERIFIED_FRACTION` of the corners
   verified makes the whole detection ``not_found``.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import map_coordinates

from checkerpose import Target
from checkerpose.detect._xcorner import fit_xcorners

__all__ = [
    "AGREEMENT_PX",
    "GEOMETRY_FRACTION",
    "grid_frame",
    "grid_indices",
    "local_predictions",
    "quadrant_contrast",
    "verify_corners",
]

#: Largest distance between a detector's corner and the X-junction fit, px.
AGREEMENT_PX = 0.5
#: Smallest |contrast| of the fit over its residual RMS (a flat or noisy patch has no X-junction).
MIN_CONTRAST_TO_RESIDUAL = 4.0
#: Largest fitted blur σ as a fraction of the local corner spacing: beyond it the PSF's ±2.5σ core
#: reaches halfway to the neighbouring corners, the window is no longer one X-junction, and the
#: corner cannot be placed to a pixel.
MAX_BLUR_FRACTION = 0.2
#: Largest residual against the neighbours' homography, as a fraction of the local corner spacing.
GEOMETRY_FRACTION = 0.15
#: Chebyshev radius, in grid steps, of the neighbours that predict a corner.
NEIGHBOURHOOD = 2
#: The X-junction fit's window radius as a fraction of the local corner spacing.
WINDOW_FRACTION = 0.5
#: Fewer verified corners than this fraction of the board: the detection is not found.
MIN_VERIFIED_FRACTION = 0.5
#: An X-junction at a predicted slot (the outline ring here, the growing grid in ``skimage``): the
#: four quadrants around it (sampled :data:`QUADRANT_SAMPLES` grid steps from its lines) alternate,
#: with a contrast (half the difference of the diagonal pairs' means, :func:`quadrant_contrast`)
#: of at least this fraction of the board's own …
MIN_QUADRANT_CONTRAST_FRACTION = 0.5
#: … and opposite quadrants alike: their differences sum to at most this fraction of that
#: contrast. An X-junction gives about 0 (at most 0.14 measured on the shipped presets' renders,
#: high noise and 6 px blur); the L-corners on the board's edge give 2 or more (one dark quadrant
#: against three white ones; 2.0–2.9 measured), the margin's blank corner gives no contrast.
MAX_QUADRANT_ASYMMETRY = 0.5
#: Grid-frame offsets (steps from the corner's lines) of the quadrant samples, per axis.
QUADRANT_SAMPLES = np.linspace(0.1, 0.4, 4)

# the 24 grid offsets of a corner's neighbourhood (itself left out)
_dj, _di = np.mgrid[-NEIGHBOURHOOD : NEIGHBOURHOOD + 1, -NEIGHBOURHOOD : NEIGHBOURHOOD + 1]
_NEIGHBOUR_OFFSETS = np.column_stack([_di.ravel(), _dj.ravel()])
_NEIGHBOUR_OFFSETS = _NEIGHBOUR_OFFSETS[np.any(_NEIGHBOUR_OFFSETS != 0, axis=1)]


def grid_indices(pattern: tuple[int, int]) -> NDArray[np.float64]:
    """(cols · rows, 2) grid indices (i, j) of ``Target.corners()`` order (row-major, i along x)."""
    cols, rows = pattern
    j, i = np.mgrid[0:rows, 0:cols]
    return np.column_stack([i.ravel(), j.ravel()]).astype(np.float64)


def _global_homography(corners: NDArray, indices: NDArray) -> NDArray | None:
    found = np.all(np.isfinite(corners), axis=1)
    if found.sum() < 4:
        return None
    H, _ = cv2.findHomography(indices[found], corners[found], cv2.LMEDS)
    return H


def grid_frame(H: NDArray, indices: NDArray) -> tuple[NDArray, NDArray]:
    """Grid directions (M, 2, 2) (px per step along i and j) and spacing (M,) px at grid indices (M, 2)."""
    half = np.array([[0.5, 0.0], [0.0, 0.5]])
    ends = [
        cv2.perspectiveTransform((indices + sign * h)[None].astype(np.float64), H)[0] for h in half for sign in (1, -1)
    ]
    directions = np.stack([ends[0] - ends[1], ends[2] - ends[3]], axis=1)
    spacing = np.linalg.norm(directions, axis=2).min(axis=1)
    return directions, spacing


def local_predictions(
    corners: NDArray, pattern: tuple[int, int], usable: NDArray, query: NDArray, min_points: int = 5
) -> NDArray:
    """Each query slot predicted by a homography of the usable corners within :data:`NEIGHBOURHOOD`.

    Parameters
    ----------
    corners : (cols · rows, 2) px in ``Target.corners()`` order
    pattern : (cols, rows)
    usable : (cols · rows,) bool, the corners that may predict
    query : (M, 2) int grid indices (i, j), inside the grid or not; a query slot never predicts itself
    min_points : int
        Fewest neighbours a prediction needs; two columns and two rows of them must hold two each.

    Returns
    -------
    (M, 2) px, NaN where too few usable neighbours surround the slot.

    Notes
    -----
    One normalised direct linear transform per slot (Hartley's DLT: grid offsets from the slot,
    pixels centred on and scaled by the neighbours), all slots at once: the smallest eigenvector of
    each 9 × 9 AᵀA.
    """
    cols, rows = pattern
    query = np.asarray(query, dtype=int).reshape(-1, 2)
    slots = query[:, None, :] + _NEIGHBOUR_OFFSETS[None]  # (M, 24, 2)
    inside = (slots[..., 0] >= 0) & (slots[..., 0] < cols) & (slots[..., 1] >= 0) & (slots[..., 1] < rows)
    flat = np.where(inside, slots[..., 1] * cols + slots[..., 0], 0)
    weight = (inside & usable[flat]).astype(np.float64)
    points = np.where(weight[..., None] > 0, corners[flat], 0.0)
    count = weight.sum(axis=1)
    source = _NEIGHBOUR_OFFSETS[None].astype(np.float64) * weight[..., None]
    # determined: two columns and two rows of the neighbourhood hold two neighbours each (four on
    # one line and a fifth off it leave the homography free, and its prediction arbitrary)
    offsets = np.arange(-NEIGHBOURHOOD, NEIGHBOURHOOD + 1)
    per_column = weight @ (_NEIGHBOUR_OFFSETS[:, 0:1] == offsets[None]).astype(np.float64)
    per_row = weight @ (_NEIGHBOUR_OFFSETS[:, 1:2] == offsets[None]).astype(np.float64)
    determined = ((per_column >= 2).sum(axis=1) >= 2) & ((per_row >= 2).sum(axis=1) >= 2)
    mean = points.sum(axis=1) / np.maximum(count, 1)[:, None]
    scale = np.sqrt((((points - mean[:, None]) ** 2).sum(axis=2) * weight).sum(axis=1) / np.maximum(count, 1))
    scale = np.where(scale > 0, scale, 1.0)
    target = (points - mean[:, None]) / scale[:, None, None] * weight[..., None]
    sx, sy, w = source[..., 0], source[..., 1], weight
    zero = np.zeros_like(sx)
    tx, ty = target[..., 0], target[..., 1]
    rows_x = np.stack([-sx, -sy, -w, zero, zero, zero, tx * sx, tx * sy, tx * w], axis=-1)
    rows_y = np.stack([zero, zero, zero, -sx, -sy, -w, ty * sx, ty * sy, ty * w], axis=-1)
    design = np.concatenate([rows_x, rows_y], axis=1)
    _, vectors = np.linalg.eigh(np.einsum("kri,krj->kij", design, design))
    h = vectors[:, :, 0]  # the homography of grid offsets → normalised pixels, up to scale
    with np.errstate(divide="ignore", invalid="ignore"):
        predicted = mean + scale[:, None] * h[:, [2, 5]] / h[:, 8:9]
    predictable = (count >= min_points) & determined & np.all(np.isfinite(predicted), axis=1)
    predicted[~predictable] = np.nan
    return predicted


def quadrant_contrast(image: NDArray, points: NDArray, directions: NDArray) -> tuple[NDArray, NDArray]:
    """The X-junction's contrast and asymmetry from the four quadrants' mean brightness.

    Parameters
    ----------
    image : (H, W) float grey image
    points : (M, 2) px (NaN: not measured)
    directions : (M, 2, 2) grid steps there, px (row 0 along i, row 1 along j)

    Returns
    -------
    contrast : (M,) ((q₊₊ + q₋₋) − (q₊₋ + q₋₊)) / 2 with q the quadrants' means in the grid frame:
        negative where the +i, +j quadrant is dark
    asymmetry : (M,) |q₊₊ − q₋₋| + |q₊₋ − q₋₊| (0 for an X-junction, which is point-symmetric)
    """
    a, b = (grid.ravel() for grid in np.meshgrid(QUADRANT_SAMPLES, QUADRANT_SAMPLES))
    unmeasured = ~(np.all(np.isfinite(points), axis=1) & np.all(np.isfinite(directions), axis=(1, 2)))
    points = np.where(unmeasured[:, None], 0.0, points)
    directions = np.where(unmeasured[:, None, None], 0.0, directions)
    means = []
    for sign_a, sign_b in ((1, 1), (-1, -1), (1, -1), (-1, 1)):
        offsets = (sign_a * a)[None, :, None] * directions[:, None, 0] + (sign_b * b)[None, :, None] * directions[
            :, None, 1
        ]
        samples = points[:, None] + offsets
        values = map_coordinates(
            image, [samples[..., 1].ravel(), samples[..., 0].ravel()], order=1, mode="nearest"
        ).reshape(samples.shape[:2])
        means.append(values.mean(axis=1))
    plus_plus, minus_minus, plus_minus, minus_plus = means
    contrast = 0.5 * (plus_plus + minus_minus - plus_minus - minus_plus)
    asymmetry = np.abs(plus_plus - minus_minus) + np.abs(plus_minus - minus_plus)
    contrast[unmeasured], asymmetry[unmeasured] = np.nan, np.nan
    return contrast, asymmetry


def _outline_ring(pattern: tuple[int, int]) -> NDArray:
    """(2 (cols + rows) + 4, 2) grid indices one step outside the grid."""
    cols, rows = pattern
    j, i = np.mgrid[-1 : rows + 1, -1 : cols + 1]
    ring = (i < 0) | (i >= cols) | (j < 0) | (j >= rows)
    return np.column_stack([i[ring], j[ring]])


def verify_corners(
    image: NDArray, corners: NDArray, target: Target, fit: object | None = None
) -> tuple[NDArray[np.bool_], str]:
    """Which reported corners the image and the grid confirm.

    Parameters
    ----------
    image : (H, W) float grey image
    corners : (N, 2) px in ``Target.corners()`` order, NaN where not found
    target : Target
    fit : optional
        The X-junction fit the corners already are (a
        :class:`~checkerpose.detect._refine.Refinement`: ``corners``, ``contrast``, ``residual_rms`` and
        ``sigma``, (N, …) in the same order), whose contrast, residual and blur check 1 then judges
        instead of fitting anew; its corners must be the reported ones.

    Returns
    -------
    verified : (N,) bool
    reason : str
        What failed, with counts ("" when every reported corner was verified).
    """
    pattern = target.pattern
    cols, _ = pattern
    indices = grid_indices(pattern)
    corners = np.asarray(corners, dtype=np.float64)
    reported = np.all(np.isfinite(corners), axis=1)
    H = _global_homography(corners, indices)
    if H is None:
        return np.zeros(len(corners), bool), "too few corners to check against the grid"
    directions, spacing = grid_frame(H, indices)
    verified = reported.copy()
    contrast, residual_rms, sigma = (np.full(len(corners), np.nan) for _ in range(3))
    fitted = np.full((len(corners), 2), np.nan)
    refined = fit is not None
    if fit is None:
        fit = fit_xcorners(image, corners[reported], directions[reported], WINDOW_FRACTION * spacing[reported])
        fitted[reported], contrast[reported] = fit.corners, fit.contrast
        residual_rms[reported], sigma[reported] = fit.residual_rms, fit.sigma
    else:
        fitted[reported], contrast[reported] = fit.corners[reported], fit.contrast[reported]
        residual_rms[reported], sigma[reported] = fit.residual_rms[reported], fit.sigma[reported]
    # the square in the +x, +y quadrant of corner (i, j) is dark where i + j is even (see _grid.square_contrast)
    expected_sign = np.where(indices.sum(axis=1) % 2 == 0, 1.0, -1.0)
    with np.errstate(invalid="ignore"):
        failures = (
            {}
            if refined
            else {  # a refinement's fit is the corner: its refusals judged the move
                f"the X-junction fit disagrees by more than {AGREEMENT_PX:g} px": ~(
                    np.linalg.norm(fitted - corners, axis=1) <= AGREEMENT_PX
                )
            }
        )
        failures |= {
            "the image shows no X-junction of the expected colours": ~(
                (contrast * expected_sign > 0) & (contrast * expected_sign >= MIN_CONTRAST_TO_RESIDUAL * residual_rms)
            ),  # a flat patch (contrast 0, residual 0) is no junction
            f"blurred beyond {MAX_BLUR_FRACTION:g} of the corner spacing": ~(sigma <= MAX_BLUR_FRACTION * spacing),
        }
    counts: dict[str, int] = {}
    for name, failed in failures.items():
        failed &= verified
        counts[name] = int(failed.sum())
        verified &= ~failed
    geometry = f"off the grid of its neighbours by more than {GEOMETRY_FRACTION:g} of the spacing"
    counts[geometry] = 0
    slots = indices.astype(int)
    while verified.any():
        residuals = np.linalg.norm(local_predictions(corners, pattern, verified, slots) - corners, axis=1) / spacing
        unpredictable = verified & np.isnan(residuals)
        checked = verified & ~unpredictable
        if checked.any():
            worst = int(np.argmax(np.where(checked, residuals, -np.inf)))
            if residuals[worst] > GEOMETRY_FRACTION:
                verified[worst] = False
                counts[geometry] += 1
                continue
        if unpredictable.any():
            verified &= ~unpredictable
            key = "too few verified neighbours to check against the grid"
            counts[key] = counts.get(key, 0) + int(unpredictable.sum())
            continue
        break
    reason = "; ".join(f"{count} {name}" for name, count in counts.items() if count)
    if verified.any():
        ring = _outline_ring(pattern)
        predicted = local_predictions(corners, pattern, verified, ring, min_points=4)
        # probed only next to a verified corner (else the prediction extrapolates two steps or more)
        inward = np.clip(ring, 0, np.array(pattern) - 1)
        predicted[~verified[inward[:, 1] * cols + inward[:, 0]]] = np.nan
        height, width = image.shape
        predicted[
            ~(
                (predicted[:, 0] >= 0)
                & (predicted[:, 0] <= width - 1)
                & (predicted[:, 1] >= 0)
                & (predicted[:, 1] <= height - 1)
            )
        ] = np.nan  # outside the image: cannot be probed
        board_contrast = np.median(np.abs(quadrant_contrast(image, corners[verified], directions[verified])[0]))
        ring_contrast, ring_asymmetry = quadrant_contrast(image, predicted, grid_frame(H, ring.astype(np.float64))[0])
        with np.errstate(invalid="ignore"):
            crossings = (np.abs(ring_contrast) >= MIN_QUADRANT_CONTRAST_FRACTION * board_contrast) & (
                ring_asymmetry <= MAX_QUADRANT_ASYMMETRY * np.abs(ring_contrast)
            )
        if crossings.any():
            where = ", ".join(f"({i}, {j})" for i, j in ring[crossings][:4]) + (" …" if crossings.sum() > 4 else "")
            outline = (
                f"{int(verified.sum())} otherwise verified corners rejected: {int(crossings.sum())} X-junctions "
                f"one grid step outside the reported grid, where the board's white quiet zone should be, at "
                f"slots {where} (the grid is part of a larger checker pattern, e.g. shifted by whole rows)"
            )
            reason = "; ".join([outline] + ([reason] if reason else []))
            verified[:] = False
    return verified, reason
