"""The result of a corner detector, and image input handling."""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from checkerpose import Target

__all__ = [
    "DETECTOR_DOC",
    "Detection",
    "as_grey8",
    "as_grey_float",
    "detector_docstring",
    "require_checker",
    "why_not_a_detection",
]

STATUSES = ("ok", "not_found", "partial")
#: The smallest image side a detector takes, px.
MIN_IMAGE_SIDE_PX = 8

#: The Parameters, Returns and Raises of every built-in detector (:func:`detector_docstring`): what
#: :func:`as_grey8` and :func:`as_grey_float` take, and what
#: :func:`~checkerpose.detect._grid.oriented_detection` returns.
DETECTOR_DOC = f"""\
Parameters
----------
image : array_like, (H, W) grey (uint8, uint16 or float in [0, 1]) or (H, W, 3|4) colour
    Colour is the mean of the first three channels. H, W ≥ {MIN_IMAGE_SIDE_PX} px.
target : Target
    The board to find; N = its inner corners.

Returns
-------
Detection
    N corners in ``Target.corners()`` order, px (OpenCV convention), each verified against the
    image and its neighbours: ``ok`` when all are, ``partial`` when some are not (their rows NaN,
    ``found`` False there), ``not_found`` with the reason.

Raises
------
ValueError
    An image of another shape, smaller than {MIN_IMAGE_SIDE_PX} px a side, or with NaN or inf."""

F = TypeVar("F", bound=Callable[..., Any])


def detector_docstring(function: F) -> F:
    """Decorator: a built-in detector's own docstring (what it does), then :data:`DETECTOR_DOC`."""
    function.__doc__ = f"{inspect.cleandoc(function.__doc__ or '')}\n\n{DETECTOR_DOC}"
    return function


@dataclass(frozen=True)
class Detection:
    """Corners a detector found, in ``Target.corners()`` order.

    Attributes
    ----------
    corners : ndarray, shape (N, 2)
        Pixels (OpenCV convention). With status ``partial``, rows of corners
        not found are NaN and ``found`` is False there; with ``not_found``,
        every row is NaN.
    status : {"ok", "not_found", "partial"}
    reason : str
        Why the status is not ``ok`` ("" otherwise).
    found : ndarray of bool, shape (N,)
    detector : str
    up_to_symmetry : bool
        True when the corners' labels are known only up to the board's symmetry: on a symmetric target
        (:attr:`~checkerpose.Target.symmetric`) they are one of ``target.labellings()`` applied to the
        truth's — the built-ins return the board as nearly upright as it can be
        (:func:`~checkerpose.detect._grid.canonical_order`). False (the default) on an asymmetric board.
    """

    corners: NDArray[np.float64]
    status: str
    reason: str = ""
    found: NDArray[np.bool_] = field(default=None)  # type: ignore[assignment]
    detector: str = ""
    up_to_symmetry: bool = False

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"expected status in {STATUSES}, found {self.status!r}")
        if self.found is None:
            object.__setattr__(self, "found", np.all(np.isfinite(self.corners), axis=1))

    def __bool__(self) -> bool:
        return self.status == "ok"

    @classmethod
    def not_found(cls, n_corners: int, reason: str, detector: str) -> Detection:
        return cls(np.full((n_corners, 2), np.nan), "not_found", reason, np.zeros(n_corners, bool), detector)


def why_not_a_detection(value: object, target: Target) -> str:
    """Why a detector's return value is not a usable :class:`Detection` of ``target``, or "" when it is.

    The one check of what a detector (a built-in or a user's plugin) returned, before its corners
    are used. The text continues the detector's name, e.g. ``f"{name} {problem}"``.

    Parameters
    ----------
    value : object
        What the detector returned.
    target : Target
        The board it was asked to find; N = its inner corners.

    Returns
    -------
    str
        "" for a :class:`Detection` whose ``corners`` are real numbers of shape (N, 2), finite where
        ``found``; ``found`` booleans of shape (N,); with status ``ok``, every corner found; and
        ``up_to_symmetry`` a bool.
        Otherwise the first problem, in that order, starting with "returned".
    """
    n = target.pattern[0] * target.pattern[1]  # the inner corners, without building them
    if not isinstance(value, Detection):
        return f"returned {type(value).__name__}, expected a checkerpose.detect.Detection"
    corners, found = np.asarray(value.corners), np.asarray(value.found)
    if corners.shape != (n, 2):
        return (
            f"returned corners of shape {corners.shape}, expected ({n}, 2) for a "
            f"{target.squares_x}×{target.squares_y} board"
        )
    if corners.dtype.kind not in "iuf":
        return f"returned corners of dtype {corners.dtype}, expected real numbers (pixels)"
    if found.shape != (n,) or found.dtype != np.bool_:
        return f"returned found of shape {found.shape} ({found.dtype}), expected ({n},) booleans"
    if not np.all(np.isfinite(corners[found])):
        return "returned NaN or inf for corners marked found"
    if value.status == "ok" and not found.all():
        return f"returned status ok with {int(n - found.sum())} corners not found"
    if not isinstance(value.up_to_symmetry, (bool, np.bool_)):
        return f"returned up_to_symmetry {value.up_to_symmetry!r}, expected True or False"
    return ""


#: Full white in an integer image's units; a float image is in [0, 1].
_FULL_SCALE = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}


def _checked_grey(image: object) -> tuple[NDArray, float]:
    """The image as (H, W) — a colour one as the mean of its first three channels — and full white in the
    units of its dtype (255, 65535, or 1.0 for floats)."""
    array = np.asarray(image)
    full_scale = _FULL_SCALE.get(array.dtype, 1.0)
    if array.ndim == 3 and array.shape[2] in (3, 4):
        array = array[..., :3].mean(axis=2)
    if array.ndim != 2 or min(array.shape) < MIN_IMAGE_SIDE_PX:
        raise ValueError(
            f"expected a grey image of shape (H, W) or a colour one (H, W, 3|4), H and W ≥ "
            f"{MIN_IMAGE_SIDE_PX}, found shape {np.shape(image)}"
        )
    if not np.all(np.isfinite(array)):
        raise ValueError("expected a finite image, found NaN or inf")
    return array, full_scale


def require_checker(target: Target, detector: str, min_corners_per_side: int = 1) -> None:
    """Refuse a target a checker detector cannot read: not a checker (a ChArUco board's markers break the
    squares), or fewer inner corners per side than its search takes.

    Raises
    ------
    ValueError
        Naming the detector, what it expects and what it was given.
    """
    if target.kind != "checker":
        raise ValueError(
            f"expected a checker target for the {detector} detector, found kind {target.kind!r} "
            f"(the charuco detector reads ChArUco boards)"
        )
    cols, rows = target.pattern
    if min(cols, rows) < min_corners_per_side:
        raise ValueError(
            f"expected at least {min_corners_per_side} × {min_corners_per_side} inner corners for the {detector} "
            f"detector (OpenCV's chessboard search), found {cols} × {rows} ({target.squares_x} × "
            f"{target.squares_y} squares)"
        )


def as_grey8(image: object) -> NDArray[np.uint8]:
    """An 8-bit grey view of an image: uint8 as is, uint16 scaled by 1/257, floats in [0, 1] by 255.

    A colour image is the mean of its first three channels, scaled as its dtype.
    """
    array, full_scale = _checked_grey(image)
    if array.dtype == np.uint8:
        return array
    if full_scale == 1.0:
        return np.clip(np.rint(array.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
    # 16 bits: 65535 / 255 = 257 digital numbers an 8-bit step (and 1 for a uint8 colour image's channel mean)
    return np.clip(np.rint(array / (full_scale / 255.0)), 0, 255).astype(np.uint8)


def as_grey_float(image: object) -> NDArray[np.float64]:
    """A float grey image in [0, 1] (uint8 / 255, uint16 / 65535, floats as given).

    A colour image is the mean of its first three channels, scaled as its dtype.
    """
    array, full_scale = _checked_grey(image)
    return array.astype(np.float64) if full_scale == 1.0 else array / full_scale
