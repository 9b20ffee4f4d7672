"""The planar checker target.

Target frame
------------
The target lies in its plane z = 0; units are millimetres. Seen upright (as
printed, first square row at the top), x points right along a row of
squares and y points down the columns, so z = x × y points into the target,
away from a camera that faces it: the identity :class:`~checkerpose.Pose`
with ``t = (0, 0, d)`` is an upright, fronto-parallel target at distance d.
The origin is the centre of the grid of inner corners.

Inner corners are ordered row-major, as OpenCV returns them for an upright
board: row 0 is the top row (smallest y), each row runs left to right
(increasing x). ``pattern = (corners per row, rows)`` is OpenCV's patternSize.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from checkerpose.subsets import subset_indices

__all__ = ["Target"]


@dataclass(frozen=True)
class Target:
    """A checkerboard of ``squares_x × squares_y`` squares with a white quiet zone.

    Parameters
    ----------
    squares_x, squares_y : int
        Squares per row and per column (≥ 2 each); one odd and one even, so
        that the board's orientation is unique.
    square_mm : float
        Side of a square, millimetres.
    margin_mm : float
        Width of the white quiet zone around the squares, millimetres.
    """

    squares_x: int
    squares_y: int
    square_mm: float
    margin_mm: float = 0.0

    def __post_init__(self) -> None:
        for name in ("squares_x", "squares_y"):
            value = getattr(self, name)
            if int(value) != value or int(value) < 2:
                raise ValueError(f"expected {name} to be an integer ≥ 2, found {value!r}")
            object.__setattr__(self, name, int(value))
        if (self.squares_x + self.squares_y) % 2 == 0:
            raise ValueError(
                "expected one square count odd and one even (so the board's orientation is unique), "
                f"found squares_x={self.squares_x}, squares_y={self.squares_y}"
            )
        if not np.isfinite(self.square_mm) or self.square_mm <= 0:
            raise ValueError(f"expected square_mm to be a positive finite number, found {self.square_mm!r}")
        if not np.isfinite(self.margin_mm) or self.margin_mm < 0:
            raise ValueError(f"expected margin_mm to be a non-negative finite number, found {self.margin_mm!r}")
        object.__setattr__(self, "square_mm", float(self.square_mm))
        object.__setattr__(self, "margin_mm", float(self.margin_mm))

    @property
    def pattern(self) -> tuple[int, int]:
        """OpenCV's patternSize: (inner corners per row, rows of inner corners)."""
        return (self.squares_x - 1, self.squares_y - 1)

    def corners(self) -> NDArray[np.float64]:
        """Inner corners, shape (N, 3), z = 0, millimetres, row-major from the top-left."""
        cols, rows = self.pattern
        x = (np.arange(cols) - (cols - 1) / 2.0) * self.square_mm
        y = (np.arange(rows) - (rows - 1) / 2.0) * self.square_mm
        xx, yy = np.meshgrid(x, y)  # row-major: y outer, x inner
        return np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], axis=-1)

    def outer_corner_indices(self) -> NDArray[np.intp]:
        """Indices into :meth:`corners` of the four extreme inner corners:
        top-left, top-right, bottom-right, bottom-left — the ``outer4`` subset
        (:func:`checkerpose.subsets.subset_indices`): for ``pattern = (cols, rows)``,
        ``[0, cols − 1, rows·cols − 1, (rows − 1)·cols]``.

        Raises
        ------
        ValueError
            For a board with a single row or column of inner corners (no four distinct corners).
        """
        return subset_indices(self.corners(), "outer4")

    def outer_corners(self) -> NDArray[np.float64]:
        """The four extreme inner corners (the paper's 4-point case), shape (4, 3)."""
        return self.corners()[self.outer_corner_indices()]

    @property
    def size_mm(self) -> tuple[float, float]:
        """Outer size of the printed target including the quiet zone, (width, height) mm."""
        return (
            self.squares_x * self.square_mm + 2 * self.margin_mm,
            self.squares_y * self.square_mm + 2 * self.margin_mm,
        )

    def to_dict(self) -> dict:
        return {
            "squares_x": self.squares_x,
            "squares_y": self.squares_y,
            "square_mm": self.square_mm,
            "margin_mm": self.margin_mm,
        }
