"""Point subsets: which of a target's points an estimator is given.

One vocabulary for Monte Carlo, end-to-end scoring, the report and the gate:

``all``
    every point — on a detection, every corner of the board (a detection that found only some is scored as
    ``visible`` instead, never as both);
``visible``
    the points seen (``found``): on a partial view (a board partly outside the frame or occluded, a ChArUco
    detection that names the corners it found) the corners found, fewer than all; without a mask, every point;
``outer4``
    the four extreme points — the paper's four-point case (for ``church4``);
``three``
    the first three of them — the minimal set (for ``church`` and the P3P solvers).

The extreme points of a planar point set, in the target frame (x right, y
down, see :mod:`checkerpose.target`): top-left = argmin(x + y), top-right =
argmax(x − y), bottom-right = argmax(x + y), bottom-left = argmin(x − y). On a
checkerboard's inner corners they are its four corner corners, in the order
of :meth:`checkerpose.Target.outer_corner_indices`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["SUBSETS", "subset_indices"]

#: Every subset name, in display order.
SUBSETS: tuple[str, ...] = ("all", "visible", "outer4", "three")


def _extreme_points(points: NDArray[np.float64], name: str) -> NDArray[np.intp]:
    """Indices of the top-left, top-right, bottom-right and bottom-left points (first index on ties)."""
    s, d = points[:, 0] + points[:, 1], points[:, 0] - points[:, 1]
    extreme = [int(np.argmin(s)), int(np.argmax(d)), int(np.argmax(s)), int(np.argmin(d))]
    if len(set(extreme)) < 4:
        raise ValueError(
            f"expected four distinct extreme points for the subset {name!r}, found indices {extreme} "
            f"(of {len(points)} points: fewer than four, or all on one line)"
        )
    return np.array(extreme, dtype=np.intp)


def subset_indices(object_points: ArrayLike, name: str, found: ArrayLike | None = None) -> NDArray[np.intp]:
    """Indices of the named subset of a planar point set.

    Parameters
    ----------
    object_points : array_like, shape (N, 2) or (N, 3)
        Target points, mm (z, if given, is ignored: the points lie in the plane z = 0).
    name : {"all", "visible", "outer4", "three"}
        See :data:`SUBSETS`.
    found : array_like of bool, shape (N,), optional
        Which points were seen (``visible`` only; default: every point).

    Returns
    -------
    ndarray of intp
        ``all``: 0 … N − 1; ``visible``: the indices where ``found``; ``outer4``: the four extreme points
        (top-left, top-right, bottom-right, bottom-left); ``three``: the first three of those.

    Raises
    ------
    ValueError
        An unknown name, points that are not a finite (N, 2|3) array, or — for ``outer4`` and
        ``three`` — fewer than four distinct extreme points.
    """
    if name not in SUBSETS:
        raise ValueError(f"expected a subset in {SUBSETS}, found {name!r}")
    points = np.asarray(object_points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise ValueError(f"expected object points of shape (N, 2) or (N, 3), found shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("expected finite object points, found NaN or inf")
    if name == "all":
        return np.arange(len(points), dtype=np.intp)
    if name == "visible":
        if found is None:
            return np.arange(len(points), dtype=np.intp)
        seen = np.asarray(found)
        if seen.dtype != np.bool_ or seen.shape != (len(points),):
            raise ValueError(f"expected found as ({len(points)},) booleans, found {seen.dtype} of shape {seen.shape}")
        return np.flatnonzero(seen).astype(np.intp)
    if len(points) == 0:
        raise ValueError(f"expected four distinct extreme points for the subset {name!r}, found no points")
    extreme = _extreme_points(points, name)
    return extreme if name == "outer4" else extreme[:3]
