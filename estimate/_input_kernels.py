"""Compiled verdicts on image points, for the single-call fast paths.

:func:`image_points_code` returns, for a C-contiguous float64 (N, 2) array, the verdict that
:mod:`checkerpose.estimate._inputs` reaches on the same points (``_image_points`` then
``_check_spread``) as a code, without wording it: a caller that gets anything but :data:`POINTS_OK`
runs the Python check, which raises the exact ``ValueError`` (or, for :data:`NOT_DECIDED`, passes).

The arithmetic of the finite and coincidence checks is the Python check's, operation for operation
(the mean summed row by row as ``np.add.reduce(points, axis=0)`` does, the squared distances of the
centred points, the same tolerance), so those verdicts agree bit for bit. The collinearity verdict
rests on σ₂/σ₁ of the centred points, which LAPACK's SVD and the closed form here compute with
different roundings (both to an absolute error of a few ε·σ₁): within a factor
:data:`UNDECIDED_FACTOR` of the tolerance the code is :data:`NOT_DECIDED` and the caller asks LAPACK.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "ALL_AT_ONE_POSITION",
    "COINCIDENT",
    "COLLINEAR",
    "MAX_CHECKED_POINTS",
    "NON_FINITE",
    "NOT_DECIDED",
    "POINTS_OK",
    "UNDECIDED_FACTOR",
    "image_points_code",
    "prepared_image_points",
]

# Verdicts of image_points_code.
NOT_DECIDED = -1  # not decided here (N > MAX_CHECKED_POINTS, σ₂/σ₁ near the tolerance, overflow)
POINTS_OK = 0
NON_FINITE = 1  # some value NaN or inf
ALL_AT_ONE_POSITION = 2
COINCIDENT = 3  # two points within 1e-9 of the extent
COLLINEAR = 4  # σ₂ ≤ 1e-9·σ₁ of the centred points

#: The relative tolerance of ``_inputs._check_spread`` (its ``_RELATIVE_TOL``).
RELATIVE_TOL = 1e-9
#: Above this many points the O(N²) pairwise check is left to ``_inputs`` (its k-d tree).
MAX_CHECKED_POINTS = 256
#: σ₂/σ₁ within this factor of :data:`RELATIVE_TOL` (either side) is left to LAPACK's SVD.
UNDECIDED_FACTOR = 2.0


@njit(inline="always")  # compiled into its caller: no library of its own to link
def centred_points(img, centred):
    """``centred[:] = img − mean`` with the mean of ``np.add.reduce(img, axis=0) / N`` (rows summed in order).

    Parameters
    ----------
    img : ndarray, shape (N, 2), float64
    centred : ndarray, shape (N, 2), float64, written
    """
    n = img.shape[0]
    sum_x = img[0, 0]
    sum_y = img[0, 1]
    for i in range(1, n):
        sum_x += img[i, 0]
        sum_y += img[i, 1]
    mean_x = sum_x / n
    mean_y = sum_y / n
    for i in range(n):
        centred[i, 0] = img[i, 0] - mean_x
        centred[i, 1] = img[i, 1] - mean_y


@njit(inline="always")
def singular_value_ratio(centred):
    """σ₂/σ₁ of the (N, 2) matrix ``centred`` (0 when σ₁ = 0; NaN on overflow).

    Givens rotations reduce the rows to an upper triangular [[a, b], [0, d]] with the same singular
    values (an orthogonal transformation, backward stable); then σ₁ in closed form and σ₂ = |a·d|/σ₁,
    both to a few ε relative — not the scatter matrix's eigenvalues, whose rounding (~ε·σ₁²) would
    hide an exact line at σ₂ ≤ 1e-9·σ₁.
    """
    a = 0.0
    b = 0.0
    d = 0.0
    for i in range(centred.shape[0]):
        x = centred[i, 0]
        y = centred[i, 1]
        rho = np.hypot(a, x)  # rotate (a, b) and (x, y) so that x becomes 0
        if rho > 0.0:
            c = a / rho
            s = x / rho
            a, b, y = rho, c * b + s * y, c * y - s * b
        d = np.hypot(d, y)  # then (d) and (y): y becomes 0
    p = np.hypot(a + d, b)  # a, d ≥ 0: σ₁ = (√((a + d)² + b²) + √((a − d)² + b²)) / 2
    q = np.hypot(a - d, b)
    largest = 0.5 * (p + q)
    if largest == 0.0:
        return 0.0
    return (a / largest) * d / largest  # σ₂/σ₁ = a·d / σ₁², without forming σ₁²


@njit(cache=True)
def image_points_code(img):
    """The verdict of ``_inputs`` on image points, as a code (see the module's constants).

    Parameters
    ----------
    img : ndarray, shape (N, 2), float64, C-contiguous
        Pixels.

    Returns
    -------
    int
        :data:`POINTS_OK`, :data:`NON_FINITE`, :data:`ALL_AT_ONE_POSITION`, :data:`COINCIDENT`,
        :data:`COLLINEAR` (checked in that order, as ``_inputs`` does), or :data:`NOT_DECIDED`.
    """
    n = img.shape[0]
    for i in range(n):
        if not (np.isfinite(img[i, 0]) and np.isfinite(img[i, 1])):
            return NON_FINITE
    if n > MAX_CHECKED_POINTS or n == 0:
        return NOT_DECIDED
    centred = np.empty((n, 2))
    centred_points(img, centred)
    largest_sq = 0.0
    for i in range(n):
        norm_sq = centred[i, 0] * centred[i, 0] + centred[i, 1] * centred[i, 1]
        if norm_sq > largest_sq or not norm_sq == norm_sq:
            largest_sq = norm_sq
    extent = np.sqrt(largest_sq)
    if not np.isfinite(extent):
        return NOT_DECIDED
    if extent == 0.0:
        return ALL_AT_ONE_POSITION
    tolerance = RELATIVE_TOL * extent
    tolerance_sq = tolerance * tolerance
    for i in range(n):
        for j in range(i + 1, n):
            dx = centred[i, 0] - centred[j, 0]
            dy = centred[i, 1] - centred[j, 1]
            if dx * dx + dy * dy <= tolerance_sq:
                return COINCIDENT
    ratio = singular_value_ratio(centred)
    if not np.isfinite(ratio):
        return NOT_DECIDED
    if ratio <= RELATIVE_TOL / UNDECIDED_FACTOR:
        return COLLINEAR
    if ratio <= RELATIVE_TOL * UNDECIDED_FACTOR:
        return NOT_DECIDED
    return POINTS_OK


@njit(cache=True)
def prepared_image_points(obj, img, fx, fy, cx, cy, xn, points):
    """:func:`image_points_code`, and where it is :data:`POINTS_OK` the arrays a single estimate starts from.

    Parameters
    ----------
    obj : ndarray, shape (N, 2), float64
        Target points, mm.
    img : ndarray, shape (N, 2), float64, C-contiguous
        Pixels.
    fx, fy, cx, cy : float
        The camera's intrinsics, px.
    xn : ndarray, shape (N, 2), float64
        Written with the normalised image points ((u − cx)/fx, (v − cy)/fy): ``Camera.normalise``'s
        two operations per coordinate.
    points : ndarray, shape (N, 3), float64
        Written with the target points, z = 0.

    Returns
    -------
    int
        :func:`image_points_code`'s verdict.
    """
    code = image_points_code(img)
    if code != POINTS_OK:
        return code
    for i in range(img.shape[0]):
        xn[i, 0] = (img[i, 0] - cx) / fx
        xn[i, 1] = (img[i, 1] - cy) / fy
        points[i, 0] = obj[i, 0]
        points[i, 1] = obj[i, 1]
        points[i, 2] = 0.0
    return POINTS_OK
