"""``charuco``: cv2.aruco.CharucoDetector, then the X-junction model fit inside each corner's marker-free zone.

A ChArUco board names its corners: every inner corner is labelled by the ArUco markers around it, so
the board may be partly outside the image or hidden and the corners seen still carry their ids.
OpenCV's detector finds and decodes the markers on the 8-bit image (and looks again, with
``tryRefineMarkers``, for those the board's layout predicts but the first pass missed: at steep views
it recovers several a board), interpolates the chessboard corners between them and refines them by
cornerSubPix (its ids are the indices of ``Target.corners()``: :mod:`checkerpose.render.texture` draws
OpenCV's layout), with OpenCV's default parameters otherwise (a cornerSubPix stopping at 10⁻³ px rather
than its 0.1 px changed the corners' RMS error by under 0.003 px on 8 renders).

Then each corner is placed by the blurred X-junction fit on the full bit depth, the two-stage fit of
``classic``'s refinement (:func:`~checkerpose.detect._refine.two_stage_fit`: the same windows, tolerance
and checks), in a disc about the corner that stays clear of the markers: around an inner corner only the
two squares' edges cross until the nearest marker of its two white squares, ``(square_mm − marker_mm) / 2``
from each of their sides. The clearance is the image distance to the nearest such marker (the projected
marker squares of a homography of the found corners, :func:`marker_clearance`) in place of the checker's
distance to the 2×2 block's sides; the final disc is that less ``1.5 σ + 1 px`` of blur and pixel
footprint, within [half of it, :data:`~checkerpose.detect._refine.MAX_REFINE_RADIUS_PX`]. Where that
leaves less than :data:`~checkerpose.detect._refine.MIN_RADIUS_PX`, where the fit does not converge or
its blurred junction (:data:`~checkerpose.detect._refine.CORE_SIGMA` σ + 1 px about it) is not inside the
image, OpenCV's corner is kept as it is (:func:`charuco_refinement` says which were fitted). Two outcomes
make a corner not found, with the reason: the fit moves it more than
:data:`~checkerpose.detect._verify.AGREEMENT_PX` from OpenCV's (the two disagree, and which one is wrong
cannot be told), or its residual RMS exceeds :data:`RESIDUAL_FACTOR` times the median of the image's
fits (something the model does not describe lies in its window: a card over part of the junction, a
marker's edge). That median is the image's own measure of what its noise leaves, so the check needs no
sensor model; it is a heuristic with limits: an 8 px card 1–2 px from a junction is refused at blur
0–1 px, one 3 px away is accepted (its residual within the factor) with errors up to 0.09 px.

The model's bias. The X-junction model is a Gaussian-blurred crossing sampled at pixel centres: it does
not integrate over a pixel's area. With a blur σ ≳ 0.5 px that area only widens the fitted σ; at no blur
with the board's edges aligned to the pixel grid the fit is biased even noise-free (a board at roll 0:
errors up to 0.19–0.20 px; ``classic``'s refinement, the same model, 0.14 px on the same pose; at blur
0.5 px 0.021 px RMS, and 0.009 px at roll 0.3 rad without blur). The model is left as it is.

Boards of OpenCV's legacy pattern (``CharucoBoard.setLegacyPattern(True)``, the layout of OpenCV < 4.6 for
an even number of rows, whose top-left square is white) are not supported: :mod:`checkerpose.render.texture`
draws, and this detector looks for, the current layout only.

A detection of fewer than :data:`MIN_CORNERS` corners is not found: fewer do not fix a planar pose.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

from checkerpose import Target
from checkerpose.detect._detection import Detection, as_grey8, as_grey_float, detector_docstring
from checkerpose.detect._refine import two_stage_fit
from checkerpose.detect._verify import AGREEMENT_PX, grid_frame, grid_indices

__all__ = [
    "MIN_CORNERS",
    "RESIDUAL_FACTOR",
    "CharucoRefinement",
    "charuco",
    "charuco_board",
    "charuco_refinement",
    "refinement_detection",
]

NAME = "charuco"
#: The fewest corners a detection reports: a planar pose needs four.
MIN_CORNERS = 4
#: A fitted corner whose residual RMS exceeds this many times the median of the image's fits is refused
#: (:attr:`CharucoRefinement.rough`). The median measures what the image's noise and the model's own error
#: leave (a fit's residual RMS over its ~100–800 pixels varies by only ~1/√(2 n) ≈ 5 % from noise alone).
#: On 11 views under noise none, low and high and blur 0–1 px (1 658 corners) the corners clear of any card
#: reached at most 1.70 times it; a junction partly covered by an 8 px card 1–2 px away 2.5–9 times. The
#: check runs where at least :data:`MIN_CORNERS` fits converged (fewer give no median to trust).
RESIDUAL_FACTOR = 2.0


@lru_cache(maxsize=16)
def charuco_board(target: Target) -> cv2.aruco.CharucoBoard:
    """OpenCV's board of a charuco ``target``: its squares, square and marker sides (mm) and dictionary.

    Raises
    ------
    ValueError
        If ``target`` is not a charuco target.
    """
    _check_charuco(target)
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, target.dictionary))
    return cv2.aruco.CharucoBoard((target.squares_x, target.squares_y), target.square_mm, target.marker_mm, dictionary)


def _check_charuco(target: Target) -> None:
    if getattr(target, "kind", None) != "charuco":
        raise ValueError(
            f"expected a charuco target (kind 'charuco', with marker_mm and dictionary) for the charuco detector, "
            f"found kind {getattr(target, 'kind', None)!r}"
        )


def _detector(target: Target) -> cv2.aruco.CharucoDetector:
    charuco_parameters = cv2.aruco.CharucoParameters()
    charuco_parameters.tryRefineMarkers = True  # look again for the board's missed markers where its layout puts them
    return cv2.aruco.CharucoDetector(charuco_board(target), charuco_parameters, cv2.aruco.DetectorParameters())


def opencv_corners(grey: NDArray[np.uint8], target: Target) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """OpenCV's detection: corners (N, 2) px in ``Target.corners()`` order, NaN where not found, and ``found`` (N,)."""
    n = target.pattern[0] * target.pattern[1]
    corners, found = np.full((n, 2), np.nan), np.zeros(n, bool)
    charuco_corners, charuco_ids, _, _ = _detector(target).detectBoard(grey)
    if charuco_ids is None or len(charuco_ids) == 0:
        return corners, found
    ids = np.asarray(charuco_ids).ravel()
    points = np.asarray(charuco_corners, dtype=np.float64).reshape(-1, 2)
    valid = (ids >= 0) & (ids < n) & np.all(np.isfinite(points), axis=1)
    unique, counts = np.unique(ids[valid], return_counts=True)
    once = np.isin(ids, unique[counts == 1]) & valid  # an id given twice names neither corner
    corners[ids[once]], found[ids[once]] = points[once], True
    return corners, found


def _segment_distances(points: NDArray, a: NDArray, b: NDArray) -> NDArray[np.float64]:
    """Distance (M,) from each point (M, 2) to its segment from a (M, 2) to b (M, 2)."""
    ab, ap = b - a, points - a
    t = np.clip(np.sum(ap * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(ap - t[:, None] * ab, axis=1)


def marker_clearance(H: NDArray, indices: NDArray, points: NDArray, target: Target) -> NDArray[np.float64]:
    """Image distance from each corner to the nearest marker of the two white squares around it.

    Parameters
    ----------
    H : (3, 3) homography, corner grid indices (i, j) → px
    indices : (M, 2) grid indices of the corners (``Target.corners()`` row-major: i along x)
    points : (M, 2) the corners, px
    target : Target (charuco)

    Returns
    -------
    (M,) px: the distance to the nearest side of the projected marker squares (0 inside one).
    """
    offset = (target.square_mm - target.marker_mm) / 2 / target.square_mm
    nearest = np.full(len(points), np.inf)
    for d_col, d_row in ((0, 0), (1, 0), (0, 1), (1, 1)):
        # square (col, row) of the board, in square units; corner (i, j) is the grid point (i + 1, j + 1)
        col, row = indices[:, 0] + d_col, indices[:, 1] + d_row
        white = (col + row) % 2 == 1
        # that square spans [col − 1, col] × [row − 1, row] in corner-grid units; its marker lies inside by offset
        x0, x1, y0, y1 = col - 1 + offset, col - offset, row - 1 + offset, row - offset
        quad = np.stack([np.column_stack(xy) for xy in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))], axis=1)  # (M, 4, 2)
        image_quad = cv2.perspectiveTransform(quad.reshape(1, -1, 2).astype(np.float64), H)[0].reshape(-1, 4, 2)
        distance = np.min(
            [_segment_distances(points, image_quad[:, e], image_quad[:, (e + 1) % 4]) for e in range(4)], axis=0
        )
        nearest = np.where(white, np.minimum(nearest, distance), nearest)
    return nearest


@dataclass(frozen=True)
class CharucoRefinement:
    """OpenCV's corners and the X-junction fit's, in ``Target.corners()`` order (N corners).

    Attributes
    ----------
    opencv : (N, 2) OpenCV's corners (cornerSubPix), px, NaN where not found
    corners : (N, 2) the reported corners: the fit's where ``fitted``, else OpenCV's
    fitted : (N,) bool, the corners the fit placed
    disagreed : (N,) bool, the corners whose converged fit lies more than
        :data:`~checkerpose.detect._verify.AGREEMENT_PX` from OpenCV's: which one is wrong cannot be
        told, so :func:`charuco` reports them as not found (``corners`` holds OpenCV's there)
    rough : (N,) bool, the corners whose converged fit leaves a residual RMS above :data:`RESIDUAL_FACTOR`
        times the median of the image's converged fits: something the model does not describe lies in the
        window (a card over part of the junction, a marker's edge); :func:`charuco` reports them as not
        found (``corners`` holds OpenCV's there)
    radius : (N,) the fit's window radius, px (NaN where not tried)
    residual_rms : (N,) the final fit's residual RMS, image units (NaN where not tried)
    """

    opencv: NDArray[np.float64]
    corners: NDArray[np.float64]
    fitted: NDArray[np.bool_]
    disagreed: NDArray[np.bool_]
    rough: NDArray[np.bool_]
    radius: NDArray[np.float64]
    residual_rms: NDArray[np.float64]


def charuco_refinement(image: object, target: Target, refine: bool = True) -> CharucoRefinement:
    """OpenCV's detection of a charuco ``target`` and, with ``refine``, the X-junction fit in the markers' clearance.

    Parameters
    ----------
    image : as :func:`charuco`
    target : Target (charuco)
    refine : bool
        False: OpenCV's corners only (a reference for measuring the fit).
    """
    _check_charuco(target)
    opencv, found = opencv_corners(as_grey8(image), target)
    n = len(found)
    corners, fitted, disagreed, rough = opencv.copy(), np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool)
    radius, residual_rms = np.full(n, np.nan), np.full(n, np.nan)
    indices = grid_indices(target.pattern)
    if not refine or found.sum() < MIN_CORNERS:
        return CharucoRefinement(opencv, corners, fitted, disagreed, rough, radius, residual_rms)
    # least squares: the ids name every corner (no outliers), and LMEDS fails on two rows or columns
    H = cv2.findHomography(indices[found], opencv[found], 0)[0]
    if H is None:
        return CharucoRefinement(opencv, corners, fitted, disagreed, rough, radius, residual_rms)
    grey = as_grey_float(image)
    rows = np.flatnonzero(found)
    start = opencv[rows]
    directions, _ = grid_frame(H, indices[rows])
    fit = two_stage_fit(grey, start, directions, lambda points: marker_clearance(H, indices[rows], points, target))
    too_small, unconverged, outside, moved = fit.failures
    trusted = ~(too_small | unconverged | outside)
    residual = fit.final.residual_rms
    poor = np.zeros(len(rows), bool)
    if trusted.sum() >= MIN_CORNERS:  # the image's own measure of what its noise and the model leave
        with np.errstate(invalid="ignore"):
            poor = trusted & ~(residual <= RESIDUAL_FACTOR * np.median(residual[trusted]))
    good = trusted & ~moved & ~poor
    corners[rows[good]] = fit.final.corners[good]
    fitted[rows[good]] = True
    disagreed[rows[trusted & moved & ~poor]] = True
    rough[rows[poor]] = True
    radius[rows], residual_rms[rows] = fit.window, residual
    return CharucoRefinement(opencv, corners, fitted, disagreed, rough, radius, residual_rms)


@detector_docstring
def charuco(image: object, target: Target) -> Detection:
    """Detect a ChArUco board's corners by their markers with cv2.aruco.CharucoDetector (cornerSubPix on 8 bits),
    then place each by the blurred X-junction fit clear of the markers (on the full bit depth). A corner
    whose markers are outside the image, hidden or not decoded, or whose fit disagrees with OpenCV's corner or
    leaves a residual the image's noise does not explain, is not found: ``partial`` names the corners seen.
    A target that is not a charuco board is refused (ValueError)."""
    return refinement_detection(charuco_refinement(image, target))


def refinement_detection(refinement: CharucoRefinement) -> Detection:
    """The :class:`Detection` :func:`charuco` reports from a :func:`charuco_refinement` (refine=True)."""
    corners = refinement.corners
    found = np.all(np.isfinite(corners), axis=1) & ~refinement.disagreed & ~refinement.rough
    n, seen = len(found), int(found.sum())
    disagreed, rough = int(refinement.disagreed.sum()), int(refinement.rough.sum())
    refused = (
        f"; {disagreed} refused: the X-junction fit and OpenCV's corner more than {AGREEMENT_PX:g} px apart"
        if disagreed
        else ""
    ) + (
        f"; {rough} refused: the X-junction fit's residual RMS above {RESIDUAL_FACTOR:g} times the image's "
        "median (something besides the junction in its window: a card over part of it?)"
        if rough
        else ""
    )
    if seen < MIN_CORNERS:
        return Detection.not_found(
            n,
            f"cv2.aruco.CharucoDetector found {seen} of {n} corners, fewer than the {MIN_CORNERS} a pose needs"
            + refused,
            NAME,
        )
    if seen == n:
        return Detection(corners, "ok", "", found, NAME)
    reason = f"{seen} of {n} corners found (the others' markers outside the image, hidden or not decoded){refused}"
    return Detection(np.where(found[:, None], corners, np.nan), "partial", reason, found, NAME)


#: The target kinds ``charuco`` takes (:func:`checkerpose.detect.target_kinds`).
charuco.target_kinds = ("charuco",)  # type: ignore[attr-defined]
