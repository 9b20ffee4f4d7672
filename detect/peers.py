"""The peers' corner detectors as detectors, registered when ``checkerpose[peers]`` is installed.

:func:`peer_detectors` names each peer's detector whose library imports here (libcbdetect,
chess-corners); a missing library registers nothing and says nothing.

============  ==========================================================================================
``cbdetect``  libcbdetect (``libCBDetect.Checkerboard``, Geiger et al. 2012): its corner search and its
              board growth on the full bit depth; its grid of corners, as it places them
``chess``     chess-corners (``chess_corners.Detector``, the ChESS response, sub-pixel refined) on 8
              bits: its corners, strongest first, seed checkerpose's grid growth (that of ``skimage``),
              and each slot of the grown grid takes the chess-corners corner within
              :data:`SNAP_FRACTION` of the spacing (none there: the corner is not detected)
============  ==========================================================================================

Neither peer knows the board's orientation: the grid goes to
:func:`~checkerpose.detect._grid.oriented_detection`, which resolves it from the board's layout and
verifies every corner against the image, the grid and the outline, exactly as for the built-ins. The
peers' corner positions are kept as they placed them (no X-junction refit), so a comparison measures
the peers' localisation.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from checkerpose import Target
from checkerpose.detect._detection import Detection, as_grey8, as_grey_float, detector_docstring, require_checker
from checkerpose.detect._grid import oriented_detection
from checkerpose.plugins import installed_plugins, missing_plugins

__all__ = ["MIN_CBDETECT_CORNERS", "SNAP_FRACTION", "cbdetect", "chess", "missing_peer_detectors", "peer_detectors"]

#: A slot of the grown grid takes the nearest chess-corners corner within this fraction of its spacing.
SNAP_FRACTION = 0.25
#: libcbdetect's board growth starts from a 3 × 3 block of corners; with fewer corners found it is not run
#: (on an image without corners libcbdetect 1.0.5 stops the process with a floating-point exception).
MIN_CBDETECT_CORNERS = 9


def _cbdetect_grid(grey: NDArray[np.float64]) -> tuple[NDArray | None, str]:
    """libcbdetect on a float image in [0, 1]: its board as a (rows, cols, 2) grid of px, or None and why."""
    Checkerboard = importlib.import_module("libCBDetect").Checkerboard
    board = Checkerboard()  # a fresh one: its rows, cols and boards persist between calls
    board.show_processing = False  # its defaults otherwise (no local contrast normalisation: on renders it
    # moves the corners, 0.14 px at worst against 0.04 px without)
    height, width = grey.shape
    board.array_norm_to_image(np.ascontiguousarray(grey), height, width)  # the float image, as it is
    board.find_corners()
    # the corners it found: it writes as many as it has into arrays large enough for one per pixel
    u, v = np.full(height * width, np.nan), np.full(height * width, np.nan)
    board.get_corners(u, v)
    count = int(np.isfinite(u).sum())
    if count < MIN_CBDETECT_CORNERS:
        return None, f"libcbdetect found {count} corners, fewer than the {MIN_CBDETECT_CORNERS} a board grows from"
    board.find_board_from_corners()
    rows, cols = int(board.rows), int(board.cols)
    if rows < 2 or cols < 2:
        return None, f"libcbdetect grew no board from its {count} corners"
    u, v = np.full((rows, cols), np.nan), np.full((rows, cols), np.nan)
    board.get_board_corners(u, v)
    return np.stack([u, v], axis=-1), ""


def _as_pattern(grid: NDArray, target: Target) -> NDArray | None:
    """A (rows, cols, 2) grid as the board's (pattern rows, pattern cols, 2), transposed if need be; None when it
    spans another number of corners."""
    cols, rows = target.pattern
    if grid.shape[:2] == (rows, cols):
        return grid
    if grid.shape[:2] == (cols, rows):
        return grid.transpose(1, 0, 2)
    return None


@detector_docstring
def cbdetect(image: object, target: Target) -> Detection:
    """Detect the inner corners with libcbdetect (its corners and board growth, on the full bit depth); the
    orientation resolved and every corner verified by checkerpose."""
    require_checker(target, "cbdetect")
    grey = as_grey_float(image)
    n = len(target.corners())
    grid, reason = _cbdetect_grid(grey)
    if grid is None:
        return Detection.not_found(n, reason, "cbdetect")
    ordered = _as_pattern(grid, target)
    if ordered is None:
        cols, rows = target.pattern
        return Detection.not_found(
            n,
            f"libcbdetect's board has {grid.shape[1]} × {grid.shape[0]} corners, not the board's {cols} × {rows}",
            "cbdetect",
        )
    return oriented_detection(grey, ordered.reshape(-1, 2), target, "cbdetect")


def _chess_corners(grey8: NDArray[np.uint8]) -> NDArray[np.float64]:
    """chess-corners' corners (M, 2) px, strongest response first."""
    detections = importlib.import_module("chess_corners").Detector().detect(np.ascontiguousarray(grey8))
    points = np.asarray(detections.xy, dtype=np.float64).reshape(-1, 2)
    order = np.argsort(-np.asarray(detections.response, dtype=np.float64), kind="stable")
    return points[order]


def _snapped(grid: NDArray, corners: NDArray) -> NDArray:
    """Each slot of a grid (rows, cols, 2) replaced by the nearest of ``corners`` (M, 2) within
    :data:`SNAP_FRACTION` of the local spacing, NaN where none is (or two slots claim one)."""
    flat = grid.reshape(-1, 2)
    steps = np.concatenate(
        [np.linalg.norm(np.diff(grid, axis=0), axis=2).ravel(), np.linalg.norm(np.diff(grid, axis=1), axis=2).ravel()]
    )
    spacing = float(np.nanmedian(steps))
    distance, nearest = cKDTree(corners).query(np.where(np.isfinite(flat), flat, -1e9))
    taken = distance <= SNAP_FRACTION * spacing
    claimed = np.bincount(nearest[taken], minlength=len(corners))
    taken &= claimed[nearest] == 1
    return np.where(taken[:, None], corners[nearest], np.nan).reshape(grid.shape)


@detector_docstring
def chess(image: object, target: Target) -> Detection:
    """Detect the inner corners with chess-corners (the ChESS detector, on 8 bits), assembled into the board's
    grid by checkerpose's grid growth; the orientation resolved and every corner verified by checkerpose."""
    from checkerpose.detect.harris import _assemble

    require_checker(target, "chess")
    grey = as_grey_float(image)
    n = len(target.corners())
    corners = _chess_corners(as_grey8(image))
    if len(corners) < 3:
        return Detection.not_found(n, f"chess-corners found {len(corners)} corners, too few to seed a grid", "chess")
    grid, reason = _assemble(grey, corners, target.pattern)
    if grid is None:
        return Detection.not_found(n, f"from chess-corners' corners: {reason}", "chess")
    return oriented_detection(grey, _snapped(grid, corners).reshape(-1, 2), target, "chess")


#: The detectors of each peer library, by the name each is registered under.
_BY_LIBRARY: dict[str, dict[str, Callable[..., Detection]]] = {
    "libCBDetect": {"cbdetect": cbdetect},
    "chess_corners": {"chess": chess},
}
#: What to install for each peer library's detectors.
_INSTALL = {"libCBDetect": "checkerpose[peers] (libCBDetect)", "chess_corners": "checkerpose[peers] (chess-corners)"}


def peer_detectors() -> dict[str, Callable[..., Detection]]:
    """Name → detector function of every peer whose library imports here (none without ``checkerpose[peers]``)."""
    return installed_plugins(_BY_LIBRARY)


def missing_peer_detectors() -> dict[str, str]:
    """Name → what to install, for every peer detector :func:`peer_detectors` did not register here (the
    ``missing`` of :func:`checkerpose.plugins.resolve`, so that asking for one says what to install)."""
    return missing_plugins(_BY_LIBRARY, _INSTALL)


#: The target kinds the peers' detectors take (:func:`checkerpose.detect.target_kinds`).
cbdetect.target_kinds = chess.target_kinds = ("checker",)  # type: ignore[attr-defined]
