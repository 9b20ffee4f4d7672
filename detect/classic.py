"""``classic``: cv2.findChessboardCorners, then cornerSubPix, then the X-junction model fit on the full bit depth.

The quad search runs on the image smoothed by a Gaussian, of σ = 1.5 px and, if that finds no
board, of 0.75 px (:data:`SEARCH_SMOOTHING_PX`): on a noisy image its thresholds break into
thousands of small contours, and on the horn1999 preset's 1280×1024 renders with high noise the
unsmoothed search took 8–15 s to give up on one image (both passes: about 2 s). On 12 such renders
(high noise, 3 px blur) the two passes find 9 boards, the unsmoothed search 8, σ = 1.5 px alone 8
(``make bench``); clean and low-noise renders of both shipped presets are found in the first pass.
cornerSubPix (on the unsmoothed 8-bit image) brings the search's corners to within about a tenth
of a pixel; from there the blurred X-junction fit places each one on the full bit depth
(:func:`~checkerpose.detect._refine.refine_xcorners`), and a corner the fit cannot trust is not
found, with the reason.
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np
from numpy.typing import NDArray

from checkerpose import Target
from checkerpose.detect._detection import Detection, as_grey8, as_grey_float, detector_docstring, require_checker
from checkerpose.detect._grid import oriented_detection
from checkerpose.detect._refine import refine_xcorners
from checkerpose.detect._subpix import corner_spacing, refine_corners

__all__ = ["classic", "classic_cornersubpix", "quad_search"]

#: σ (px) of the Gaussians the quad search sees, in turn until one finds the board.
SEARCH_SMOOTHING_PX = (1.5, 0.75)
#: cv2.findChessboardCorners and findChessboardCornersSB take a pattern of at least this many inner corners a side.
OPENCV_MIN_CORNERS_PER_SIDE = 3
#: The reason when no pass found the board.
NOT_FOUND = "cv2.findChessboardCorners found no complete board"


def quad_search(grey: NDArray[np.uint8], target: Target) -> NDArray[np.float32] | None:
    """cv2.findChessboardCorners on the image smoothed at each σ of :data:`SEARCH_SMOOTHING_PX` in turn.

    Parameters
    ----------
    grey : (H, W) uint8
    target : Target

    Returns
    -------
    (N, 1, 2) float32 corners in OpenCV's order for ``target.pattern``, px, or None if no pass found the board.
    """
    for sigma in SEARCH_SMOOTHING_PX:
        found, corners = cv2.findChessboardCorners(
            cv2.GaussianBlur(grey, (0, 0), sigma),
            target.pattern,
            flags=cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_NORMALIZE_IMAGE,
        )
        if found:
            return corners
    return None


def _searched_and_refined(image: object, target: Target, name: str, refine: Callable | None) -> Detection:
    """The quad search, cornerSubPix on 8 bits, then ``refine`` (if any) and the verification."""
    require_checker(target, name, OPENCV_MIN_CORNERS_PER_SIDE)
    grey = as_grey8(image)
    corners = quad_search(grey, target)
    if corners is None:
        return Detection.not_found(len(target.corners()), NOT_FOUND, name)
    start = refine_corners(grey, corners, corner_spacing(corners, target.pattern))
    return oriented_detection(as_grey_float(image), start.astype(np.float64), target, name, refine)


@detector_docstring
def classic(image: object, target: Target) -> Detection:
    """Detect the inner corners with OpenCV's classic detector, start them with cornerSubPix (on 8 bits) and
    place them by the blurred X-junction fit (on the full bit depth)."""
    return _searched_and_refined(image, target, "classic", refine_xcorners)


#: The target kinds ``classic`` takes (:func:`checkerpose.detect.target_kinds`).
classic.target_kinds = ("checker",)  # type: ignore[attr-defined]


@detector_docstring
def classic_cornersubpix(image: object, target: Target) -> Detection:
    """``classic`` without its X-junction fit: the search's corners refined by cornerSubPix on 8 bits and
    verified, as ``classic`` reported them before (a reference for the benchmark; not registered)."""
    return _searched_and_refined(image, target, "classic_cornersubpix", None)
