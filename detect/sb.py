"""``sb``: cv2.findChessboardCornersSB (the sector-based detector), then cornerSubPix, then the X-junction fit.

findChessboardCornersSB's own sub-pixel estimate (CALIB_CB_ACCURACY) is biased at the board's
outer row and column of inner corners, next to the quiet zone: 0.3–0.8 px on clean renders of the
shipped presets where the interior is within 0.1 px. Its kernel reaches past the outer squares
into the margin, whose uniform white breaks the checker's point symmetry about those corners. It
also costs 4–5× the search itself (it works on an upsampled image: on a 1280×1024 render the
search takes 320 ms with it, 67 ms without), so it is not asked for: the search finds the same
boards without it on both shipped presets' renders (``make bench``).
cornerSubPix with a half-window of a quarter of the corner spacing stays inside the four squares
around each corner; it starts from SB's corners and is kept only where it moved a corner by less
than :data:`MAX_REFINEMENT_FRACTION` of the spacing (a larger move is a refinement that slid away
under heavy blur; SB's corner stands). From there the blurred X-junction fit places each corner
on the full bit depth (:func:`~checkerpose.detect._refine.refine_xcorners`, as for ``classic``); a
corner the fit cannot trust is not found, with the reason.
"""

from __future__ import annotations

import cv2
import numpy as np

from checkerpose import Target
from checkerpose.detect._detection import Detection, as_grey8, as_grey_float, detector_docstring, require_checker
from checkerpose.detect._grid import oriented_detection
from checkerpose.detect._refine import refine_xcorners
from checkerpose.detect._subpix import corner_spacing, refine_corners
from checkerpose.detect.classic import OPENCV_MIN_CORNERS_PER_SIDE

__all__ = ["sb"]

#: A refinement that moves a corner further than this fraction of the spacing is not used.
MAX_REFINEMENT_FRACTION = 0.1


@detector_docstring
def sb(image: object, target: Target) -> Detection:
    """Detect the inner corners with ``cv2.findChessboardCornersSB`` (on 8 bits), start them with cornerSubPix
    and place them by the blurred X-junction fit (both on the image's full bit depth)."""
    require_checker(target, "sb", OPENCV_MIN_CORNERS_PER_SIDE)
    grey = as_grey8(image)
    n = len(target.corners())
    found, corners = cv2.findChessboardCornersSB(grey, target.pattern, flags=0)
    if not found:
        return Detection.not_found(n, "cv2.findChessboardCornersSB found no complete board", "sb")
    # the full bit depth: a 12- or 16-bit image is not quantised to 8 bits for the refinement
    fine = as_grey_float(image)
    spacing = corner_spacing(corners, target.pattern)
    refined = refine_corners(fine.astype(np.float32), corners, spacing)
    corners = corners.reshape(-1, 2)
    moved = np.linalg.norm(refined - corners, axis=1) > MAX_REFINEMENT_FRACTION * spacing
    refined[moved] = corners[moved]
    return oriented_detection(fine, refined.astype(np.float64), target, "sb", refine_xcorners)


#: The target kinds ``sb`` takes (:func:`checkerpose.detect.target_kinds`).
sb.target_kinds = ("checker",)  # type: ignore[attr-defined]
