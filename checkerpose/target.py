"""The planar target: a checkerboard, or a ChArUco board (a checkerboard with ArUco markers in its white squares).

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

__all__ = ["ARUCO_DICTIONARIES", "TARGET_KINDS", "Target"]

#: The kinds of target.
TARGET_KINDS = ("checker", "charuco")
#: OpenCV's predefined ArUco dictionaries (``cv2.aruco.getPredefinedDictionary``) → their number of markers.
ARUCO_DICTIONARIES: dict[str, int] = {
    f"DICT_{bits}X{bits}_{size}": size for bits in (4, 5, 6, 7) for size in (50, 100, 250, 1000)
} | {
    "DICT_ARUCO_ORIGINAL": 1024,
    "DICT_APRILTAG_16h5": 30,
    "DICT_APRILTAG_25h9": 35,
    "DICT_APRILTAG_36h10": 2320,
    "DICT_APRILTAG_36h11": 587,
    "DICT_ARUCO_MIP_36h12": 250,
}


@dataclass(frozen=True)
class Target:
    """A board of ``squares_x × squares_y`` squares with a white quiet zone.

    Parameters
    ----------
    squares_x, squares_y : int
        Squares per row and per column (≥ 2 each). With one odd and one even the
        board's orientation is unique; with both odd or both even it is
        :attr:`symmetric` (a half turn, and on a square board of odd counts a
        quarter turn, maps it onto itself: see :meth:`labellings`).
    square_mm : float
        Side of a square, millimetres.
    margin_mm : float
        Width of the white quiet zone around the squares, millimetres.
    kind : {"checker", "charuco"}
        ``checker``: black and white squares, the top-left one black. ``charuco``:
        OpenCV's ``cv2.aruco.CharucoBoard`` layout — the same inner corners, an ArUco
        marker in each white square; its corner ids are the indices of :meth:`corners`
        (row-major from the top-left), so a detector that finds only some corners names them.
    marker_mm : float or None
        ``charuco`` only: side of a marker, millimetres, below ``square_mm``.
    dictionary : str or None
        ``charuco`` only: the ArUco dictionary, one of :data:`ARUCO_DICTIONARIES`
        (``"DICT_4X4_50"`` …), with at least as many markers as the board's white squares.
    """

    squares_x: int
    squares_y: int
    square_mm: float
    margin_mm: float = 0.0
    kind: str = "checker"
    marker_mm: float | None = None
    dictionary: str | None = None

    def __post_init__(self) -> None:
        for name in ("squares_x", "squares_y"):
            value = getattr(self, name)
            if int(value) != value or int(value) < 2:
                raise ValueError(f"expected {name} to be an integer ≥ 2, found {value!r}")
            object.__setattr__(self, name, int(value))
        if not np.isfinite(self.square_mm) or self.square_mm <= 0:
            raise ValueError(f"expected square_mm to be a positive finite number, found {self.square_mm!r}")
        if not np.isfinite(self.margin_mm) or self.margin_mm < 0:
            raise ValueError(f"expected margin_mm to be a non-negative finite number, found {self.margin_mm!r}")
        object.__setattr__(self, "square_mm", float(self.square_mm))
        object.__setattr__(self, "margin_mm", float(self.margin_mm))
        self._check_kind()

    def _check_kind(self) -> None:
        """The kind and its fields: a checker has no marker or dictionary; a ChArUco board has both."""
        if self.kind not in TARGET_KINDS:
            raise ValueError(f"expected kind in {TARGET_KINDS}, found {self.kind!r}")
        if self.kind == "checker":
            for name in ("marker_mm", "dictionary"):
                if getattr(self, name) is not None:
                    raise ValueError(
                        f"expected no {name} on a checker target (only a charuco has one), found "
                        f"{getattr(self, name)!r}"
                    )
            return
        if self.dictionary not in ARUCO_DICTIONARIES:
            raise ValueError(
                f"expected a charuco dictionary in {sorted(ARUCO_DICTIONARIES)}, found {self.dictionary!r}"
            )
        marker = self.marker_mm
        if isinstance(marker, bool) or not isinstance(marker, (int, float)) or not np.isfinite(marker):
            raise ValueError(f"expected marker_mm to be a finite number of millimetres, found {marker!r}")
        if not 0 < marker < self.square_mm:
            raise ValueError(f"expected 0 < marker_mm < square_mm = {self.square_mm:g}, found {marker!r}")
        object.__setattr__(self, "marker_mm", float(marker))
        markers, available = (self.squares_x * self.squares_y) // 2, ARUCO_DICTIONARIES[self.dictionary]
        if markers > available:
            raise ValueError(
                f"expected a dictionary with at least {markers} markers for {self.squares_x}×{self.squares_y} "
                f"squares, found {self.dictionary} with {available}"
            )

    @property
    def symmetric(self) -> bool:
        """Whether a rotation of the board in its plane maps it onto itself (both square counts odd, or both
        even, on a checker), so that its corners' labels cannot be told from an image; a ChArUco board's
        markers make it never symmetric."""
        return self.kind == "checker" and (self.squares_x + self.squares_y) % 2 == 0

    def labellings(self) -> NDArray[np.intp]:
        """Every labelling of the corners an image cannot tell apart, shape (K, N), identity first.

        Row k maps index i of :meth:`corners` to the corner a rotation k of the board in its plane puts
        there: K = 1 on an asymmetric board, 2 (the half turn: i → N − 1 − i) on a symmetric one, 4 on a
        square checker of odd counts (the quarter turns too, whose colours also agree).
        """
        cols, rows = self.pattern
        grid = np.arange(cols * rows, dtype=np.intp).reshape(rows, cols)
        turns = [grid, grid[::-1, ::-1]] if self.symmetric else [grid]
        if self.symmetric and cols == rows and self.squares_x % 2 == 1:
            turns += [np.rot90(grid, 1), np.rot90(grid, -1)]
        return np.stack([turn.ravel() for turn in turns])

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
        """The fields that rebuild it (``Target(**d)``); a checker's as before ChArUco boards existed."""
        fields = {
            "squares_x": self.squares_x,
            "squares_y": self.squares_y,
            "square_mm": self.square_mm,
            "margin_mm": self.margin_mm,
        }
        if self.kind != "checker":
            fields.update(kind=self.kind, marker_mm=self.marker_mm, dictionary=self.dictionary)
        return fields
