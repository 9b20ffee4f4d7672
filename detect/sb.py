"""``sb``: cv2.findChessboardCornersSB (the sector-based detector), with its accuracy flag."""

from __future__ import annotations

import cv2

from checkerpose import Target
from checkerpose.detect._detection import Detection, as_grey8
from checkerpose.detect._grid import oriented_detection

__all__ = ["sb"]


def sb(image: object, target: Target) -> Detection:
    """Detect the inner corners with ``cv2.findChessboardCornersSB(…, CALIB_CB_ACCURACY)``.

    Parameters
    ----------
    image : array_like, (H, W) grey (uint8, uint16 or float in [0, 1]) or H×W×3
    target : Target

    Returns
    -------
    Detection
    """
    grey = as_grey8(image)
    n = len(target.corners())
    found, corners = cv2.findChessboardCornersSB(grey, target.pattern, flags=cv2.CALIB_CB_ACCURACY)
    if not found:
        return Detection.not_found(n, "cv2.findChessboardCornersSB found no complete board", "sb")
    return oriented_detection(grey, corners.reshape(-1, 2), target, "sb")
