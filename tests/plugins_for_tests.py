"""Plugins for the regression-gate tests, loaded as ``plugins_for_tests:NAME`` (tests/ is on sys.path)."""

from __future__ import annotations

from checkerpose.detect import Detection, classic


def biased(image, target):
    """The classic detector with every corner moved by +0.3 px in u: a pipeline regression."""
    detection = classic(image, target)
    corners = detection.corners.copy()
    corners[:, 0] += 0.3
    return Detection(corners, detection.status, detection.reason, detection.found, "biased")
