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

import cv2
import numpy as np

from checkerpose import Target
from checkerpose.detect._detection import Detection, as_grey8, as_grey_float, detector_docstring
from checkerpose.detect._grid import oriented_detection
from checkerpose.detect._refine import refine_xcorners
from checkerpose.detect._subpix import corner_spacing, refine_corners

__all__ = ["classic"]

#: σ (px) of the Gaussians the quad search sees, in turn until one finds the board.
SEARCH_SMOOTHING_PX = (1.5, 0.75)


@detector_docstring
def classic(image: object, target: Target) -> Detection:
    """Detect the inner corners with OpenCV's classic detector, start them with cornerSubPix (on 8 bits) and
    place them by the blurred X-junction fit (on the full bit depth)."""
    grey = as_grey8(image)
    n = len(target.corners())
    for sigma in SEARCH_SMOOTHING_PX:
        found, corners = cv2.findChessboardCorners(
            cv2.GaussianBlur(grey, (0, 0), sigma),
            target.pattern,
            flags=cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_NORMALIZE_IMAGE,
        )
        if found:
            break
    if not found:
        return Detection.not_found(n, "cv2.findChessboardCorners found no complete board", "classic")
    start = refine_corners(grey, corners, corner_spacing(corners, target.pattern))
    return oriented_detection(as_grey_float(image), start.astype(np.float64), target, "classic", refine_xcorners)
