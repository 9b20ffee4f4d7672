"""checkerpose.detect: image + target → corners in ``Target.corners()`` order.

Every detector has the signature ``fn(image, target) -> Detection``;
:data:`DETECTORS` maps names to them and :func:`get_detector` also accepts a
user's ``module:function``.

=============  ===============================================================
``classic``    cv2.findChessboardCorners (on smoothed copies) + cornerSubPix (on 8
               bits) as the start of the blurred X-junction fit inside each corner's
               2×2 block of squares, on the full bit depth
               (:func:`refine_xcorners`)
``sb``         cv2.findChessboardCornersSB + cornerSubPix (full bit depth), then the
               same X-junction fit
``skimage``    scikit-image Hessian saddles seed a grid grown by X-junction probes
               (:func:`~checkerpose.detect.harris.saddle_grid`), then the same fit
``charuco``    a ChArUco board only: cv2.aruco.CharucoDetector (markers decoded, corners
               by id, cornerSubPix), then the X-junction fit clear of the markers
               (:mod:`~checkerpose.detect.charuco`); ``partial`` names the corners seen
=============  ===============================================================

Each detector takes the target kinds of its ``target_kinds`` attribute (a tuple of
:data:`~checkerpose.target.TARGET_KINDS`; a function without one takes a checker):
:func:`detectors_for` lists the registered names that take a kind. ``charuco`` refuses a
checker target (ValueError, naming the kind).

The board's orientation is resolved from its layout and verified on the image: one square
count odd and one even make it unique; a symmetric board (both odd, or both even) is
returned as its canonical labelling — the board as nearly upright as its symmetry allows —
with ``Detection.up_to_symmetry`` set (:meth:`Target.labellings`). A detection whose order
cannot be verified is reported as not found, never silently flipped or shifted. Every
corner is then verified against the image and its neighbours, and the grid
against the board's outline (:mod:`checkerpose.detect._verify`); a corner that
fails is not found. A plugin detector gets the same orientation and checks by
returning :func:`oriented_detection` of its corners in row-major grid order, and the
built-ins' refinement too with ``oriented_detection(image, corners, target, name,
refine_xcorners)`` (``run`` scores a plugin's Detection as it is returned).

With ``checkerpose[peers]`` installed, the peers' detectors ``cbdetect`` (libcbdetect) and ``chess``
(chess-corners, assembled by checkerpose's grid growth) are registered after these
(:mod:`checkerpose.detect.peers`); asking for one that is not installed says what to install.
"""

from __future__ import annotations

from collections.abc import Callable

from checkerpose.detect._detection import Detection, why_not_a_detection
from checkerpose.detect._grid import oriented_detection
from checkerpose.detect._refine import refine_xcorners
from checkerpose.detect.charuco import charuco
from checkerpose.detect.classic import classic
from checkerpose.detect.harris import saddle_grid
from checkerpose.detect.peers import missing_peer_detectors, peer_detectors
from checkerpose.detect.sb import sb
from checkerpose.plugins import resolve

DETECTORS: dict[str, Callable[..., Detection]] = {
    "classic": classic,
    "sb": sb,
    "skimage": saddle_grid,
    "charuco": charuco,
}
# The peers' detectors (checkerpose[peers]), after the built-ins, where their libraries are installed.
DETECTORS.update(peer_detectors())


def get_detector(name: str | Callable[..., Detection]) -> Callable[..., Detection]:
    """A registered name, ``"module:function"``, or a callable → the detector."""
    return resolve(name, DETECTORS, "detector", missing_peer_detectors())


def target_kinds(detector: Callable[..., Detection]) -> tuple[str, ...]:
    """The target kinds a detector takes: its ``target_kinds`` attribute, ``("checker",)`` without one."""
    return tuple(getattr(detector, "target_kinds", ("checker",)))


def detectors_for(kind: str) -> list[str]:
    """The registered detectors (names, in :data:`DETECTORS` order) that take a target of ``kind``."""
    return [name for name, detector in DETECTORS.items() if kind in target_kinds(detector)]


__all__ = [
    "DETECTORS",
    "Detection",
    "charuco",
    "classic",
    "detectors_for",
    "get_detector",
    "oriented_detection",
    "refine_xcorners",
    "saddle_grid",
    "sb",
    "target_kinds",
    "why_not_a_detection",
]
