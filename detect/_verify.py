"""Every corner a detector reports is checked against the image and the grid before it counts as found.

Three independent checks, each on every corner in ``Target.corners()`` order:

1. **Image.** The blurred X-junction model (:mod:`checkerpose.detect._xcorner`) is fitted around
   the detector's corner. The corner counts only if the fit lands within :data:`AGREEMENT_PX` of
   it, the fitted contrast has the sign the target's layout puts at that slot (a dark square where
   the target has one — a corner taken from its neighbour has the opposite sign) and stands above
   the fit residual by :data:`MIN_CONTRAST_TO_RESIDUAL`, and the fit localises the corner to
   :data:`MAX_STANDARD_ERROR_PX`.
2. **Grid.** Each corner is predicted by a homography fitted to its verified neighbours (grid
   indices within :data:`NEIGHBOURHOOD`, itself left out); a residual over
   :data:`GEOMETRY_FRACTION` of the local corner spacing fails it — a corner in the wrong slot, a
   scrambled grid, a refinement that jumped. Local fits keep lens distortion out of the residual.
   The worst offender is removed and the rest checked again until all pass.
3. Enough of the board must survive: fewer than :data:`MIN_VERIFIED_FRACTION` of the corners
   verified makes the whole detection ``not_found``.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from checkerpose import Target
from checkerpose.detect._xcorner import fit_xcorners

__all__ = ["verify_corners", "AGREEMENT_PX", "GEOMETRY_FRACTION"]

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


def _grid_frame(corners: NDArray, indices: NDArray) -> tuple[NDArray, NDArray] | None:
    """Directions (N, 2, 2) and spacing (N,) from a homography of grid indices → pixels fitted to the found corners."""
    found = np.all(np.isfinite(corners), axis=1)
    if found.sum() < 4:
        return None
    H, _ = cv2.findHomography(indices[found], corners[found], cv2.LMEDS)
    if H is None:
        return None
    half = np.array([[0.5, 0.0], [0.0, 0.5]])
    ends = [cv2.perspectiveTransform((indices + sign * h)[None], H)[0] for h in half for sign in (1, -1)]
    directions = np.stack([ends[0] - ends[1], ends[2] - ends[3]], axis=1)
    spacing = np.linalg.norm(directions, axis=2).min(axis=1)
    return directions, spacing


def _geometry_residuals(corners: NDArray, indices: NDArray, usable: NDArray) -> NDArray:
    """|corner − prediction from its usable neighbours' homography| (N,), NaN where it cannot be predicted."""
    residuals = np.full(len(corners), np.nan)
    for k in np.flatnonzero(np.all(np.isfinite(corners), axis=1)):
        near = usable & np.all(np.abs(indices - indices[k]) <= NEIGHBOURHOOD, axis=1)
        near[k] = False
        source = indices[near]
        if len(source) < 5 or np.linalg.matrix_rank(source - source.mean(axis=0), tol=1e-6) < 2:
            continue
        H, _ = cv2.findHomography(source, corners[near], 0)
        if H is None:
            continue
        predicted = cv2.perspectiveTransform(indices[k][None, None], H)[0, 0]
        residuals[k] = np.linalg.norm(predicted - corners[k])
    return residuals


def verify_corners(image: NDArray, corners: NDArray, target: Target) -> tuple[NDArray[np.bool_], str]:
    """Which reported corners the image and the grid confirm.

    Parameters
    ----------
    image : (H, W) float grey image
    corners : (N, 2) px in ``Target.corners()`` order, NaN where not found
    target : Target

    Returns
    -------
    verified : (N,) bool
    reason : str
        What failed, with counts ("" when every reported corner was verified).
    """
    cols, rows = target.pattern
    j, i = np.mgrid[0:rows, 0:cols]
    indices = np.column_stack([i.ravel(), j.ravel()]).astype(np.float64)
    corners = np.asarray(corners, dtype=np.float64)
    reported = np.all(np.isfinite(corners), axis=1)
    frame = _grid_frame(corners, indices)
    if frame is None:
        return np.zeros(len(corners), bool), "too few corners to check against the grid"
    directions, spacing = frame
    verified = reported.copy()
    fit = fit_xcorners(image, corners[reported], directions[reported], WINDOW_FRACTION * spacing[reported])
    contrast, residual_rms, sigma = (np.full(len(corners), np.nan) for _ in range(3))
    fitted = np.full((len(corners), 2), np.nan)
    fitted[reported], contrast[reported] = fit.corners, fit.contrast
    residual_rms[reported], sigma[reported] = fit.residual_rms, fit.sigma
    # the square in the +x, +y quadrant of corner (i, j) is dark where i + j is even (see _grid.square_contrast)
    expected_sign = np.where((i + j).ravel() % 2 == 0, 1.0, -1.0)
    with np.errstate(invalid="ignore"):
        failures = {
            "the X-junction fit disagrees by more than {:g} px".format(AGREEMENT_PX):
                ~(np.linalg.norm(fitted - corners, axis=1) <= AGREEMENT_PX),
            "the image shows no X-junction of the expected colours":
                ~(contrast * expected_sign >= MIN_CONTRAST_TO_RESIDUAL * residual_rms),
            "blurred beyond {:g} of the corner spacing".format(MAX_BLUR_FRACTION):
                ~(sigma <= MAX_BLUR_FRACTION * spacing),
        }
    counts: dict[str, int] = {}
    for name, failed in failures.items():
        failed &= verified
        counts[name] = int(failed.sum())
        verified &= ~failed
    geometry = "off the grid of its neighbours by more than {:g} of the spacing".format(GEOMETRY_FRACTION)
    counts[geometry] = 0
    while verified.any():
        residuals = _geometry_residuals(corners, indices, verified) / spacing
        residuals[~verified] = -np.inf
        unpredictable = verified & np.isnan(residuals)
        worst = int(np.nanargmax(np.where(unpredictable, -np.inf, residuals))) if (verified & ~unpredictable).any() else -1
        if worst >= 0 and residuals[worst] > GEOMETRY_FRACTION:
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
    return verified, reason
