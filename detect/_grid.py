"""Ordering detected corners into the board's grid, and resolving the board's orientation.

A board with one odd and one even square count looks different after a
half-turn: the inner square next to the first corner is dark in one order
and white in the other. Of the orders a detector may return — the board's,
reversed (a half-turn), or mirrored along either axis (and, on a square
grid, transposed) — only one keeps the image orientation of a board seen
from its printed side (the target's x and y axes keep a positive
determinant in the image, whose v axis points down) and puts a dark inner
square where the target has one. Both are checked on the image; an order
that fails either is never returned silently.

A symmetric board (:attr:`~checkerpose.Target.symmetric`: both square
counts odd, or both even) looks the same after a half turn, and a square one
of odd counts after a quarter turn: exactly K = ``len(target.labellings())``
orders pass both checks, one per labelling, and which one is the truth's
cannot be told from the image. The canonical one is returned
(:func:`canonical_order`): the board **as nearly upright as its symmetry
allows** — the order whose x and y axes, as mean unit grid steps in the
image, lie nearest the image's u (right) and v (down) axes (largest
x̂·û + ŷ·v̂: the board's in-image rotation nearest 0, within ±90° for K = 2
and ±45° for K = 4), so corner 0 is the top-left one of the board as it is
seen. The same rule for every detector, whatever order its search returned;
for a board seen within a few degrees of a quarter turn (K = 2) or an eighth
(K = 4) off upright, image noise may tip the choice either way. Each
corner is then verified exactly as on an asymmetric board (the colours
around every corner agree under the symmetry); the Detection says
``up_to_symmetry``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from checkerpose import Target
from checkerpose.detect._detection import Detection
from checkerpose.detect._refine import Refinement
from checkerpose.detect._verify import MIN_VERIFIED_FRACTION, verify_corners

__all__ = ["canonical_order", "orient", "oriented_detection", "square_contrast"]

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


def _mean_steps(grid: NDArray) -> tuple[NDArray, NDArray] | None:
    """Mean grid steps (2,), (2,) px along the grid's x (a row) and y (a column) directions, None without both."""
    means = []
    for axis in (1, 0):
        steps = np.diff(grid, axis=axis).reshape(-1, 2)
        steps = steps[np.all(np.isfinite(steps), axis=1)]
        if len(steps) == 0:
            return None
        means.append(steps.mean(axis=0))
    return means[0], means[1]


def _handedness(grid: NDArray) -> float:
    """det[x direction, y direction] of the grid in the image (> 0 for the printed side)."""
    steps = _mean_steps(grid)
    if steps is None:
        return float("nan")
    x_direction, y_direction = steps
    return float(x_direction[0] * y_direction[1] - x_direction[1] * y_direction[0])


def canonical_order(candidates: list[NDArray]) -> NDArray:
    """The order of a symmetric board returned as its labelling: the board as nearly upright as it can be.

    Parameters
    ----------
    candidates : list of (rows, cols, 2) px
        Orders of the same corners that the image cannot tell apart (one per labelling of the board).

    Returns
    -------
    (rows, cols, 2)
        The candidate of largest x̂·û + ŷ·v̂ (x̂, ŷ its mean unit grid steps along a row and down a column,
        û = (1, 0), v̂ = (0, 1) the image's axes): its in-image rotation nearest 0. A tie (equal to the last
        bit) goes to the one whose corner 0 has the smallest v, then u — never to the detector's own order.
    """

    def key(grid: NDArray) -> tuple[float, float, float]:
        x_axis, y_axis = (step / np.linalg.norm(step) for step in _mean_steps(grid))  # a candidate has both
        first = grid.reshape(-1, 2)[np.all(np.isfinite(grid.reshape(-1, 2)), axis=1)][0]
        return (-float(x_axis[0] + y_axis[1]), float(first[1]), float(first[0]))

    return min(candidates, key=key)


def _candidate_orders(grid: NDArray) -> list[NDArray]:
    """The grid's orders a detector may have returned: as is, half-turned, mirrored along either axis, and on
    a square grid the same four transposed (its quarter turns and diagonal mirrors)."""
    orders = [grid, grid[::-1, ::-1], grid[::-1, :], grid[:, ::-1]]
    if grid.shape[0] == grid.shape[1]:
        orders += [order.transpose(1, 0, 2) for order in orders]
    return orders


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
        On a symmetric board, the canonical one of its labellings (:func:`canonical_order`).
    reason : str
        Why no order was accepted ("" on success).

    Notes
    -----
    Every candidate order (:func:`_candidate_orders`) is kept that has the printed side's handedness and
    whose inner squares' brightness correlates with the target's dark/white pattern by at least
    :data:`MIN_PATTERN_CORRELATION`. Exactly as many must be kept as the board has labellings
    (``len(target.labellings())``: 1 on an asymmetric board); any other count is refused.
    """
    cols, rows = target.pattern
    grid = np.asarray(corners, dtype=np.float64).reshape(rows, cols, 2)
    image = np.asarray(image, dtype=np.float64)
    accepted = []
    for candidate in _candidate_orders(grid):
        if not _handedness(candidate) > 0:
            continue
        correlation = square_contrast(image, candidate)
        if correlation >= MIN_PATTERN_CORRELATION:
            accepted.append(candidate)
    expected = len(target.labellings())
    if len(accepted) != expected:
        per_labelling = ", one per labelling of the symmetric board" if expected > 1 else ""
        return None, (
            "could not verify the board's orientation: the square pattern does not match any order "
            f"({len(accepted)} candidate orders fit, expected {expected}{per_labelling})"
        )
    return (accepted[0] if expected == 1 else canonical_order(accepted)).reshape(-1, 2), ""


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
    On a symmetric board the corners are the canonical labelling (:func:`canonical_order`) and the
    Detection's ``up_to_symmetry`` is True.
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
    symmetric = target.symmetric
    if found.all():
        return Detection(ordered, "ok", detector=detector, up_to_symmetry=symmetric)
    if found.sum() < MIN_VERIFIED_FRACTION * n:
        return Detection.not_found(n, f"only {int(found.sum())} of {n} corners verified: {reason}", detector)
    corners_found = np.where(found[:, None], ordered, np.nan)
    reason = f"{int(found.sum())} of {n} corners found: {reason}"
    return Detection(corners_found, "partial", reason, found, detector, up_to_symmetry=symmetric)
