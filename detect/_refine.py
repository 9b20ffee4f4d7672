"""Sub-pixel refinement by the blurred X-junction fit, on the image's full bit depth.

Around an inner corner the board is, exactly, two straight lines crossing inside the 2×2 block of
squares that meet there: a pinhole maps the block's sides to lines, and nothing else of the board
lies within it. The model of :mod:`checkerpose.detect._xcorner` (the crossing blurred by a Gaussian
PSF, plus a linear ramp) is fitted by least squares to every pixel of a disc inside that block, on
the float image (a 12- or 16-bit image is not quantised to 8 bits). The largest such disc gives the
most edge pixels, hence the least noise, without pixels from outside the block, where the model no
longer holds.

The model assumes the block's sides are straight lines (a pinhole camera). Under strong lens
distortion they curve, and the accuracy drops, though the corners stay within a pixel of the truth:
on a 16-bit render at f = 400 px, k₁ = −0.4, k₂ = 0.08, the board 160 mm away, 0.046 px RMS against
0.034 px for cornerSubPix on the same search; at f = 500 px, k₁ = −0.3, 300 mm, the board central,
0.012 against 0.025 px. The steps:

1. **Geometry.** A homography of the grid (grid indices → the search's corners) gives each corner's
   grid directions and the four outer sides of its block (the grid lines one step away, x = i ± 1
   and y = j ± 1); ``d`` is the distance to the nearest (:func:`block_distances`).
2. **Blur.** A first fit on a disc of radius ``d / 2`` (:data:`FIRST_WINDOW_FRACTION`) measures the
   blur σ and moves the start onto the junction.
3. **Fit.** The final fit, started from the first's parameters, uses a disc about the first fit's
   corner of radius ``d′ − (1.5 σ + 1 px)``, ``d′`` the distance from that corner to the block's
   nearest side (:data:`BLUR_MARGIN`, :data:`PIXEL_MARGIN_PX`; at most :data:`MAX_REFINE_RADIUS_PX`,
   at least ``d′ / 2``), clear of a pixel's own footprint and of the neighbouring squares' blurred
   edges but for their tails. Those tails, and under a heavy blur the edges themselves, pull about
   equally from opposite sides: a checker under an affine view is point-symmetric about each inner
   corner (the verification refuses a blur beyond 0.2 of the spacing).

Steps 2 and 3 are :func:`two_stage_fit`, shared with the ``charuco`` detector (whose clearance is the
distance to the nearest marker instead of the block's sides). The model samples the blurred crossing at
pixel centres without integrating over a pixel's area: with a blur σ ≳ 0.5 px that only widens the fitted
σ, but at no blur with the board's edges aligned to the pixel grid it biases the corner even noise-free
(up to 0.14 px at roll 0 on a 16-sample render; 0.013 px RMS at σ = 0.5 px).

A corner is refined only where the fit can be trusted; otherwise it is reported as not found, with
the reason (:data:`REFUSALS`): the block is too small for a disc of :data:`MIN_RADIUS_PX`, the final
fit did not converge (its iteration budget ran out, or it stalled: no step lowered the cost, see
:data:`~checkerpose.detect._xcorner.MAX_DAMPING`), the junction it found is not inside the image with its blurred core
(:data:`CORE_SIGMA` σ + 1 px: beyond the edge the fit extrapolates where the lines cross), or the
fit moved it more than :data:`~checkerpose.detect._verify.AGREEMENT_PX` from the search's corner
(the two disagree, and which one is wrong cannot be told).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from checkerpose import Target
from checkerpose.detect._verify import AGREEMENT_PX, grid_frame, grid_indices
from checkerpose.detect._xcorner import XCornerFit, fit_xcorners

__all__ = ["REFUSALS", "Refinement", "TwoStageFit", "block_distances", "refine_xcorners", "two_stage_fit"]

#: The first fit's window radius as a fraction of the distance to the block's nearest side.
FIRST_WINDOW_FRACTION = 0.5
#: The final window stays this many blur σ … (1.5 rather than the ~3 σ a blurred edge reaches: under
#: a heavy blur the larger window's noise averaging outweighs the neighbouring edges' tails, which
#: pull from opposite sides alike. At 3 px blur and high noise, 6 renders per preset: RMS 0.047 →
#: 0.027 px (small), 0.10 → 0.061 px (horn1999); no change on clean and preset-noise renders.)
BLUR_MARGIN = 1.5
#: … plus this many pixels inside the corner's 2×2 block.
PIXEL_MARGIN_PX = 1.0
#: A junction's blurred core reaches this many σ (plus :data:`PIXEL_MARGIN_PX`) about it: it must lie in
#: the image.
CORE_SIGMA = 3.0
#: The largest final window radius, px: beyond it more pixels add little precision at quadratic cost.
MAX_REFINE_RADIUS_PX = 16.0
#: The smallest window radius, px: a smaller disc holds too few pixels for the fit's nine parameters.
MIN_RADIUS_PX = 3.0
#: The final fit stops once a step moves the corner by less than this, px.
REFINE_TOLERANCE_PX = 1e-4
#: The most Levenberg–Marquardt steps of each fit.
REFINE_ITERATIONS = 30

#: Why a corner's refinement is refused (the keys of :attr:`Refinement.refused`), in the order checked.
REFUSALS = (
    f"its 2×2 block of squares leaves no window of {MIN_RADIUS_PX:g} px radius",
    "the X-junction fit did not converge",
    "its blurred junction (3 σ + 1 px about the fit) is not inside the image",
    f"the X-junction fit moved it more than {AGREEMENT_PX:g} px from the search's corner",
)


@dataclass(frozen=True)
class Refinement:
    """The refined corners, in the order given (N corners).

    Attributes
    ----------
    corners : (N, 2) px, NaN where not refined (not given, or refused)
    refused : dict of str → (N,) bool
        For each reason of :data:`REFUSALS`, the corners refused for it (each corner under its first).
    sigma : (N,) the blur σ of the final fit, px
    contrast : (N,) its contrast b (:class:`~checkerpose.detect._xcorner.XCornerFit`)
    residual_rms : (N,) its residual RMS, image units
    radius : (N,) its window radius, px
    covariance : (N, 2, 2) its corner's covariance, px² (:class:`~checkerpose.detect._xcorner.XCornerFit`)
    """

    corners: NDArray[np.float64]
    refused: dict[str, NDArray[np.bool_]]
    sigma: NDArray[np.float64]
    contrast: NDArray[np.float64]
    residual_rms: NDArray[np.float64]
    radius: NDArray[np.float64]
    covariance: NDArray[np.float64]


def block_distances(H: NDArray, indices: NDArray, points: NDArray) -> NDArray[np.float64]:
    """Distance from each point to the nearest outer side of its corner's 2×2 block of squares.

    Parameters
    ----------
    H : (3, 3) homography, grid indices (i, j) → pixels
    indices : (M, 2) grid indices of the corners
    points : (M, 2) the corners, px

    Returns
    -------
    (M,) px: the smallest distance to the image lines of x = i ± 1 and y = j ± 1.
    """
    inverse_t = np.linalg.inv(H).T  # a line l of the grid maps to H⁻ᵀ l in the image
    ones = np.ones(len(indices))
    zeros = np.zeros(len(indices))
    homogeneous = np.column_stack([points, ones])
    distances = []
    for axis in (0, 1):
        for step in (-1.0, 1.0):
            # the grid line x = i + step (axis 0) or y = j + step (axis 1): (1, 0, −x₀) or (0, 1, −y₀)
            line = np.column_stack(
                [ones if axis == 0 else zeros, zeros if axis == 0 else ones, -(indices[:, axis] + step)]
            )
            image_line = line @ inverse_t.T
            distances.append(
                np.abs(np.sum(image_line * homogeneous, axis=1)) / np.hypot(image_line[:, 0], image_line[:, 1])
            )
    return np.min(distances, axis=0)


@dataclass(frozen=True)
class TwoStageFit:
    """The two-stage X-junction fit of M corners (:func:`two_stage_fit`).

    Attributes
    ----------
    final : XCornerFit
        The final fit (M corners).
    window : (M,) its window radius, px
    failures : tuple of (M,) bool, one per reason of :data:`REFUSALS` in its order (a corner may fail several)
    """

    final: XCornerFit
    window: NDArray[np.float64]
    failures: tuple[NDArray[np.bool_], ...]


def two_stage_fit(
    image: NDArray, start: NDArray, directions: NDArray, clearance: Callable[[NDArray], NDArray]
) -> TwoStageFit:
    """The X-junction fit in two stages (module docstring, steps 2 and 3), each window sized by ``clearance``.

    Parameters
    ----------
    image : (H, W) float grey image
    start : (M, 2) the search's corners, px
    directions : (M, 2, 2) the grid directions at each (:func:`~checkerpose.detect._verify.grid_frame`)
    clearance : callable, (M, 2) px → (M,) px
        The distance from a point near each corner to the nearest thing the model does not describe (the
        2×2 block's outer sides for a checker, :func:`block_distances`; the nearest marker for a ChArUco
        board): the first window is :data:`FIRST_WINDOW_FRACTION` of it at ``start``, the final one that
        clearance at the first fit's corner less ``BLUR_MARGIN σ + PIXEL_MARGIN_PX``, within
        [:data:`FIRST_WINDOW_FRACTION` of it, :data:`MAX_REFINE_RADIUS_PX`].

    Returns
    -------
    TwoStageFit
        The final fit, its windows, and which corners fail each check of :data:`REFUSALS`.
    """
    first = fit_xcorners(image, start, directions, FIRST_WINDOW_FRACTION * clearance(start), REFINE_ITERATIONS)
    moved_on = np.where(np.all(np.isfinite(first.corners), axis=1)[:, None], first.corners, start)
    blur = np.where(np.isfinite(first.sigma), first.sigma, 0.0)
    # the final disc is centred on the first fit's corner, so it is sized from the clearance there
    # (the search's corner may lie closer to the block's middle than the junction does)
    final_clearance = clearance(moved_on)
    window = np.minimum(final_clearance - (BLUR_MARGIN * blur + PIXEL_MARGIN_PX), MAX_REFINE_RADIUS_PX)
    window = np.maximum(window, FIRST_WINDOW_FRACTION * final_clearance)
    # from the first fit's parameters (a corner without them is left unconverged, hence refused)
    final = fit_xcorners(
        image,
        moved_on,
        directions,
        window,
        REFINE_ITERATIONS,
        MAX_REFINE_RADIUS_PX,
        REFINE_TOLERANCE_PX,
        start=first.parameters,
    )
    height, width = image.shape
    core = CORE_SIGMA * final.sigma + PIXEL_MARGIN_PX
    with np.errstate(invalid="ignore"):
        inside = np.all(final.corners - core[:, None] >= -0.5, axis=1) & np.all(
            final.corners + core[:, None] <= np.array([width, height]) - 0.5, axis=1
        )
        failures = (
            ~(window >= MIN_RADIUS_PX),
            ~final.converged,
            ~inside,
            ~(np.linalg.norm(final.corners - start, axis=1) <= AGREEMENT_PX),
        )
    return TwoStageFit(final, window, failures)


def refine_xcorners(image: NDArray, corners: NDArray, target: Target) -> Refinement:
    """Refine each corner by the blurred X-junction fit inside its 2×2 block of squares.

    Parameters
    ----------
    image : (H, W) float grey image (the full bit depth, e.g. ``as_grey_float``)
    corners : (N, 2) px in ``Target.corners()`` order (or any of its flips: the grid directions need
        only be the grid's), NaN where not found; at least 4 found
    target : Target

    Returns
    -------
    Refinement
        Every corner found and not refused (:data:`REFUSALS`) refined; the rest NaN.
    """
    corners = np.asarray(corners, dtype=np.float64)
    n = len(corners)
    indices = grid_indices(target.pattern)
    given = np.all(np.isfinite(corners), axis=1)
    refined = np.full((n, 2), np.nan)
    sigma, contrast, residual_rms, radius = (np.full(n, np.nan) for _ in range(4))
    covariance = np.full((n, 2, 2), np.nan)
    refused = {reason: np.zeros(n, bool) for reason in REFUSALS}
    H = cv2.findHomography(indices[given], corners[given], cv2.LMEDS)[0] if given.sum() >= 4 else None
    if H is None:
        return Refinement(refined, refused, sigma, contrast, residual_rms, radius, covariance)
    rows = np.flatnonzero(given)
    start = corners[rows]
    directions, _ = grid_frame(H, indices[rows])
    fit = two_stage_fit(image, start, directions, lambda points: block_distances(H, indices[rows], points))
    final, window, failures = fit.final, fit.window, fit.failures
    left = np.ones(len(rows), bool)
    for reason, failed in zip(REFUSALS, failures):
        refused[reason][rows[left & failed]] = True
        left &= ~failed
    kept = rows[left]
    refined[kept] = final.corners[left]
    sigma[rows], contrast[rows], residual_rms[rows] = final.sigma, final.contrast, final.residual_rms
    radius[rows], covariance[rows] = window, final.covariance
    return Refinement(refined, refused, sigma, contrast, residual_rms, radius, covariance)
