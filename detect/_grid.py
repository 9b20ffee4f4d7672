"""Ordering detected corners into the board's grid, and resolving the board's orientation.

A board with one odd and one even square count looks different after a
half-turn: the inner square next to the first corner is dark in one order
and white in the other. Of the orders a detector may return — the board's,
reversed (a half-turn), or mirrored along either axis — only one keeps the
image orientation of a board seen from its printed side (the target's x and
y axes keep a positive determinant in the image, whose v axis points down)
and puts a dark inner square where the target has one. Both are checked on
the image; an order that fails either is never returned silently.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from checkerpose import Target
from checkerpose.detect._detection import Detection
from checkerpose.detect._refine import Refinement
from checkerpose.detect._verify import MIN_VERIFIED_FRACTION, verify_corners

__all__ = ["orient", "oriented_detection", "square_contrast"]

#: Smallest |correlation| between sampled square brightness and the board's pattern that counts as verified.
MIN_PATTERN_CORRELATION = 0.5


def _bilinear(image: NDArray, points: NDArray) -> NDArray:
    h, w = image.shape
    x = np.clip(points[:, 0], 0, w - 1.001)
    y = np.clip(points[:, 1], 0, h - 1.001)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    return (
        image[y0, x0] * (1 - fx) * (1 - fy)
        + image[y0, x0 + 1] * fx * (1 - fy)
        + image[y0 + 1, x0] * (1 - fx) * fy
        + image[y0 + 1, x0 + 1] * fx * fy
    )


def square_contrast(image: NDArray, grid: NDArray) -> float:
    """Correlation of the brightness at inner-square centres with the board's dark/white pattern.

    Parameters
    ----------
    image : (H, W) float
    grid : (rows, cols, 2) corners in candidate order

    Returns
    -------
    float in [−1, 1]: +1 when dark squares are where the target has them, −1 when inverted.
    """
    centres = 0.25 * (grid[:-1, :-1] + grid[1:, :-1] + grid[:-1, 1:] + grid[1:, 1:])
    rows, cols = centres.shape[:2]
    r, c = np.mgrid[0:rows, 0:cols]
    # inner square (c, r) is board square (c + 1, r + 1), dark where column + row is even
    expected = np.where((r + c) % 2 == 0, -1.0, 1.0).ravel()
    centres = centres.reshape(-1, 2)
    known = np.all(np.isfinite(centres), axis=1)  # squares whose four corners were all found
    if known.sum() < 2:
        return 0.0
    brightness = _bilinear(image, centres[known])
    expected = expected[known]
    spread = np.std(brightness)
    if spread == 0:
        return 0.0
    return float(np.mean((brightness - brightness.mean()) / spread * expected))


def _handedness(grid: NDArray) -> float:
    """det[x direction, y direction] of the grid in the image (> 0 for the printed side)."""
    steps_x = np.diff(grid, axis=1).reshape(-1, 2)
    steps_y = np.diff(grid, axis=0).reshape(-1, 2)
    steps_x = steps_x[np.all(np.isfinite(steps_x), axis=1)]
    steps_y = steps_y[np.all(np.isfinite(steps_y), axis=1)]
    if len(steps_x) == 0 or len(steps_y) == 0:
        return float("nan")
    x_direction, y_direction = steps_x.mean(axis=0), steps_y.mean(axis=0)
    return float(x_direction[0] * y_direction[1] - x_direction[1] * y_direction[0])


def orient(image: NDArray, corners: NDArray, target: Target) -> tuple[NDArray | None, str]:
    """Put detected corners into ``Target.corners()`` order.

    Parameters
    ----------
    image : (H, W) grey image
    corners : (N, 2) corners in a detector's row-major order for patternSize ``target.pattern``
    target : Target

    Returns
    -------
    corners : (N, 2) in target order, or None
    reason : str
        Why no order was accepted ("" on success).
    """
    cols, rows = target.pattern
    grid = np.asarray(corners, dtype=np.float64).reshape(rows, cols, 2)
    image = np.asarray(image, dtype=np.float64)
    candidates = [grid, grid[::-1, ::-1], grid[::-1, :], grid[:, ::-1]]
    accepted = []
    for candidate in candidates:
        if not _handedness(candidate) > 0:
            continue
        correlation = square_contrast(image, candidate)
        if correlation >= MIN_PATTERN_CORRELATION:
            accepted.append(candidate)
    if len(accepted) != 1:
        return None, (
            "could not verify the board's orientation: the square pattern does not match any order "
            f"({len(accepted)} candidate orders fit)"
        )
    return accepted[0].reshape(-1, 2), ""


def oriented_detection(
    image: NDArray,
    corners: NDArray,
    target: Target,
    detector: str,
    refine: Callable[[NDArray, NDArray, Target], Refinement] | None = None,
) -> Detection:
    """A detector's grid-ordered corners (NaN where missing) → a verified Detection in target order.

    The orientation is resolved (:func:`orient`), the corners are refined if ``refine`` is given
    (e.g. :func:`~checkerpose.detect._refine.refine_xcorners`; a corner it refuses is not found, with
    its reason; the verification judges its fit rather than fitting anew), then every corner is
    checked against the image and the grid (:func:`~checkerpose.detect._verify.verify_corners`);
    corners that fail are not found. ``ok`` when every corner was found and verified, ``partial`` when
    some were not (the reason says which checks failed), ``not_found`` when the orientation cannot be
    verified or fewer than :data:`~checkerpose.detect._verify.MIN_VERIFIED_FRACTION` of the corners remain.
    """
    n = len(target.corners())
    image = np.asarray(image, dtype=np.float64)
    ordered, reason = orient(image, corners, target)
    if ordered is None:
        return Detection.not_found(n, reason, detector)
    reported = np.all(np.isfinite(ordered), axis=1)
    missing = [f"{int(n - reported.sum())} not detected"] if not reported.all() else []
    refinement = None
    if refine is not None:
        refinement = refine(image, ordered, target)
        missing += [f"{int(mask.sum())} {why}" for why, mask in refinement.refused.items() if mask.any()]
        ordered = refinement.corners
        reported = np.all(np.isfinite(ordered), axis=1)
    verified, failures = verify_corners(image, ordered, target, refinement)
    found = reported & verified
    reason = "; ".join(missing + ([failures] if failures else []))
    if found.all():
        return Detection(ordered, "ok", detector=detector)
    if found.sum() < MIN_VERIFIED_FRACTION * n:
        return Detection.not_found(n, f"only {int(found.sum())} of {n} corners verified: {reason}", detector)
    corners_found = np.where(found[:, None], ordered, np.nan)
    return Detection(corners_found, "partial", f"{int(found.sum())} of {n} corners found: {reason}", found, detector)
