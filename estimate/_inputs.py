"""Validation of estimator inputs: what was expected and what was found.

User mistakes — wrong shapes, too few points, NaN or inf, coincident or
collinear points, non-planar points for a planar method, a camera that is not
a :class:`~checkerpose.Camera` — raise ``ValueError`` before any arithmetic.
Every check is O(N log N) or better (coincident points by a k-d tree), so
100 000 points are validated in well under a second.

A target that is not exactly degenerate but too close to it for the pose to
be determined — three points near one line, or all but one of N ≥ 4 points
near one line — is not a user mistake but a configuration no estimator can be
trusted on: :func:`degeneracy_reason` says why, and every estimator returns
a failed :class:`~checkerpose.estimate.Estimate` with that reason instead of
a pose (see :data:`MIN_CONDITIONING`).
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist

from checkerpose import Camera

__all__ = [
    "MIN_CONDITIONING",
    "check_camera",
    "correspondences",
    "degeneracy_reason",
    "kernel_layout",
    "object_points_array",
    "remembered_planar_target",
    "require_pinhole",
    "target_conditioning",
]

_RELATIVE_TOL = 1e-9

#: Smallest accepted conditioning of the target points (:func:`target_conditioning`): the spread of the
#: points across their best-fit line relative to the spread along it. At 1e-3 a target that fills a
#: 1000-pixel image is less than 1 pixel thick in the image, so the rotation about that line rests on
#: sub-pixel differences. On noise-free views OpenCV ITERATIVE, IPPE and church4 report successes with
#: up to 178° error at conditioning ≤ 1e-5, ITERATIVE still 13° at 1e-4. Every subset (all corners, the
#: outer four, three of them) of the shipped boards is above 0.55.
MIN_CONDITIONING = 1e-3


def check_camera(camera: object) -> Camera:
    if not isinstance(camera, Camera):
        raise ValueError(f"expected a checkerpose.Camera, found {type(camera).__name__}")
    return camera


def require_pinhole(camera: object, where: str) -> None:
    """Refuse a distorted camera where only the pinhole intrinsics fx, fy, cx, cy are read (the methods
    themselves and their compiled kernels; :mod:`checkerpose.estimate._distortion` hands them the
    undistorted points and ``camera.pinhole``).

    Raises
    ------
    ValueError
        ``camera`` has lens distortion: the code at ``where`` would silently treat it as a pinhole.
    """
    if getattr(camera, "distortion", None):
        raise ValueError(
            f"expected a pinhole camera in {where}, found one with {camera.model} lens distortion: "
            f"estimate through the public estimator, which undistorts the points first"
        )


def _check_spread(points: NDArray, what: str) -> None:
    """Refuse coincident points and points on one line; O(N log N).

    Coincident: two points within 1e-9 of the extent — among up to
    ``_PAIRWISE_MAX_POINTS`` points from all pairwise distances, above that
    equal ones by sorting and near ones by a k-d tree; the pair with the
    lowest index is named. Collinear: the second singular value of the
    centred points below 1e-9 of the first.
    """
    centred = points - np.add.reduce(points, axis=0) / len(points)  # the mean, as ndarray.mean computes it
    extent = float(np.sqrt(np.max(np.add.reduce(centred * centred, axis=1))))  # the largest norm
    if extent == 0.0:
        raise ValueError(f"expected distinct {what}, found all {len(points)} at one position")
    if len(points) <= _PAIRWISE_MAX_POINTS:
        _check_distinct_pairwise(centred, extent, what)
    else:
        _check_distinct_sorted(centred, extent, what)
    # the singular values themselves (not the scatter's eigenvalues, whose rounding ~1e-16·σ₁² would hide
    # an exact line at the tolerance σ₂ ≤ 1e-9·σ₁)
    singular = np.linalg.svd(centred, compute_uv=False)
    if singular[1] <= _RELATIVE_TOL * singular[0]:
        raise ValueError(f"expected {what} not all on one line, found them collinear")


#: Up to this many points coincident pairs are found from all pairwise distances (cheaper than building a
#: k-d tree below a few hundred points); above it by sorting and a k-d tree, O(N log N).
_PAIRWISE_MAX_POINTS = 256
#: Up to this many the pairwise distances are one broadcast N × N array (the same squared distances as
#: scipy's ``pdist``, at a third of its call overhead); above it ``pdist``'s N(N − 1)/2.
_BROADCAST_MAX_POINTS = 16


def _raise_coincident(pairs: NDArray, what: str) -> None:
    if len(pairs):
        i, j = (int(k) for k in pairs[np.lexsort(pairs.T[::-1])[0]])
        raise ValueError(f"expected distinct {what}, found points {i} and {j} coincident")


def _check_distinct_pairwise(centred: NDArray, extent: float, what: str) -> None:
    """Coincident points among few: every pair i < j within 1e-9 of the extent (equal ones included)."""
    tolerance_sq = (_RELATIVE_TOL * extent) ** 2
    if len(centred) <= _BROADCAST_MAX_POINTS:
        difference = centred[:, None, :] - centred[None, :, :]
        close_matrix = (difference * difference).sum(axis=2) <= tolerance_sq  # the diagonal always
        if np.count_nonzero(close_matrix) > len(centred):  # the pairs (i, j), i < j, only on the way to the error
            _raise_coincident(np.argwhere(np.triu(close_matrix, k=1)), what)
        return
    close = np.flatnonzero(pdist(centred, "sqeuclidean") <= tolerance_sq)
    if len(close):  # condensed index → (i, j), i < j, only on the way to the error
        i, j = np.triu_indices(len(centred), k=1)
        _raise_coincident(np.column_stack([i[close], j[close]]), what)


def _check_distinct_sorted(centred: NDArray, extent: float, what: str) -> None:
    """Coincident points among many, O(N log N)."""
    # exact duplicates by sorting (a k-d tree cannot split a pile of identical points) ...
    order = np.lexsort(centred.T[::-1])
    duplicate = np.flatnonzero(np.all(centred[order[1:]] == centred[order[:-1]], axis=1))
    pairs = np.sort(np.column_stack([order[duplicate], order[duplicate + 1]]), axis=1)
    if not len(pairs):
        # ... then distinct points closer than the tolerance, each point's nearest neighbour within it
        tree = cKDTree(centred, balanced_tree=False, compact_nodes=False)  # the fastest build for one query
        distances, neighbours = tree.query(centred, k=2, distance_upper_bound=_RELATIVE_TOL * extent)
        close = np.flatnonzero(np.isfinite(distances[:, 1]))
        pairs = np.sort(np.column_stack([close, neighbours[close, 1]]), axis=1)
    _raise_coincident(pairs, what)


def _conditioning_of_scatter(scatter: NDArray) -> NDArray:
    """σ₂/σ₁ of point sets from their scatter matrices (..., d, d): sqrt of the eigenvalue ratio."""
    if scatter.shape[-1] == 2:  # closed form: λ = m ± √(((a − c)/2)² + b²), m = (a + c)/2 (no LAPACK call per set)
        a, b, c = scatter[..., 0, 0], scatter[..., 0, 1], scatter[..., 1, 1]
        mean, radius = 0.5 * (a + c), np.hypot(0.5 * (a - c), b)
        largest, second = mean + radius, np.clip(mean - radius, 0.0, None)
        return np.sqrt(second / np.where(largest > 0, largest, np.inf))
    eigenvalues = np.linalg.eigvalsh(scatter)  # ascending
    largest = eigenvalues[..., -1]
    second = np.clip(eigenvalues[..., -2], 0.0, None)
    return np.sqrt(second / np.where(largest > 0, largest, np.inf))


def target_conditioning(object_points: ArrayLike) -> tuple[float, int | None]:
    """How far the target points are from a degenerate (collinear) configuration.

    The conditioning of a point set is σ₂/σ₁, the ratio of the second to the
    largest singular value of the centred points: the spread across the
    best-fit line relative to the spread along it (1 for a square grid, 0
    for points on a line). Three points need it themselves. N ≥ 4 points
    need it with any one point left out as well: when all but one lie on a
    line, the plane's homography (8 parameters) is not determined — the
    line gives at most 5 constraints and the last point 2 — and the pose
    rests on a single point off the line.

    Parameters
    ----------
    object_points : array_like, shape (N, 2) or (N, 3), N ≥ 3
        Target points, mm.

    Returns
    -------
    conditioning : float
        The smallest ratio found, in [0, 1].
    left_out : int or None
        The point whose removal gives it (None: the full set).

    Notes
    -----
    O(N): the scatter without point i is S − N/(N − 1)·dᵢdᵢᵀ, dᵢ the point's
    offset from the centroid, and its eigenvalues are taken for all i at once.
    """
    points = np.asarray(object_points, dtype=np.float64)
    if points.shape[1] == 3 and not points[:, 2].any():
        points = points[:, :2]  # on the target plane z = 0: the 2 × 2 scatter has a closed form
    n = len(points)
    offsets = points - points.mean(axis=0)
    scatter = offsets.T @ offsets
    full = float(_conditioning_of_scatter(scatter))
    if n < 4:
        return full, None
    downdated = scatter[None] - (n / (n - 1.0)) * offsets[:, :, None] * offsets[:, None, :]
    ratios = _conditioning_of_scatter(downdated)
    i = int(np.argmin(ratios))
    if ratios[i] < full:
        return float(ratios[i]), i
    return full, None


#: Target point sets up to this many points have their verdicts (:func:`_check_spread` passed,
#: :func:`degeneracy_reason`) remembered by value — the last :data:`_REMEMBERED_TARGETS` sets — so a
#: loop of single calls on one target checks it once. A refusal is never remembered: it is raised anew.
_REMEMBER_MAX_POINTS = 1024
_REMEMBERED_TARGETS = 16


@functools.lru_cache(maxsize=_REMEMBERED_TARGETS)
def _spread_passed(shape: tuple[int, ...], data: bytes, what: str) -> None:
    """:func:`_check_spread` of the float64 points with these bytes (remembered only when it passes)."""
    _check_spread(np.frombuffer(data).reshape(shape), what)


@functools.lru_cache(maxsize=_REMEMBERED_TARGETS)
def _remembered_degeneracy_reason(shape: tuple[int, ...], data: bytes, min_conditioning: float) -> str:
    return _degeneracy_reason(np.frombuffer(data).reshape(shape), min_conditioning)


def degeneracy_reason(object_points: ArrayLike, min_conditioning: float = MIN_CONDITIONING) -> str:
    """Why the target is too close to degenerate for any estimator, or "" when it is not.

    Parameters
    ----------
    object_points : array_like, shape (N, 2) or (N, 3), N ≥ 3
        Target points, mm (already validated).
    min_conditioning : float
        See :data:`MIN_CONDITIONING` and :func:`target_conditioning`.

    Returns
    -------
    str
        The reason, naming the conditioning found and the threshold.
    """
    points = np.ascontiguousarray(object_points, dtype=np.float64)
    if points.ndim == 2 and len(points) <= _REMEMBER_MAX_POINTS:
        return _remembered_degeneracy_reason(points.shape, points.tobytes(), min_conditioning)
    return _degeneracy_reason(points, min_conditioning)


def _degeneracy_reason(object_points: NDArray[np.float64], min_conditioning: float) -> str:
    conditioning, left_out = target_conditioning(object_points)
    if conditioning >= min_conditioning:
        return ""
    n = len(object_points)
    if left_out is None:
        which = f"the {n} target points lie near one line"
    else:
        which = f"all target points but point {left_out} lie near one line (the pose rests on that one point)"
    return (
        f"near-degenerate target: {which}, conditioning σ2/σ1 = {conditioning:.3g} "
        f"(expected ≥ {min_conditioning:g}); the pose cannot be trusted"
    )


def object_points_array(object_points: ArrayLike, min_points: int, planar: bool = True) -> NDArray[np.float64]:
    """Validate target points; return them as (N, 2) when ``planar``, else as (N, 3).

    Raises
    ------
    ValueError
        Wrong shape, non-finite values, fewer than ``min_points``, |z| ≠ 0
        (when ``planar``), coincident or collinear points.
    """
    obj = np.asarray(object_points, dtype=np.float64)
    if obj.ndim != 2 or obj.shape[1] not in (2, 3):
        raise ValueError(f"expected object points of shape (N, 2) or (N, 3), found shape {obj.shape}")
    if not np.all(np.isfinite(obj)):
        raise ValueError("expected finite object points, found NaN or inf")
    if len(obj) < min_points:
        raise ValueError(f"expected at least {min_points} points, found {len(obj)}")
    if planar and obj.shape[1] == 3:
        scale = max(float(np.max(np.abs(obj[:, :2]))), 1e-300)
        max_z = float(np.max(np.abs(obj[:, 2])))
        if max_z > _RELATIVE_TOL * scale:
            raise ValueError(
                f"expected planar target points (z = 0 in the target frame), found max|z| = {max_z:.6g} mm"
            )
        obj = obj[:, :2]
    elif not planar and obj.shape[1] == 2:
        obj = np.column_stack([obj, np.zeros(len(obj))])
    obj = kernel_layout(obj)
    if len(obj) <= _REMEMBER_MAX_POINTS:
        _spread_passed(obj.shape, obj.tobytes(), "object points")
    else:
        _check_spread(obj, "object points")
    return obj


@functools.lru_cache(maxsize=_REMEMBERED_TARGETS)
def _remembered_planar_target(shape: tuple[int, ...], data: bytes) -> tuple[NDArray[np.float64], str]:
    """:func:`object_points_array` (planar) and :func:`degeneracy_reason` of the float64 points with these bytes."""
    obj = object_points_array(np.frombuffer(data).reshape(shape), min_points=1)  # a writable copy
    return obj, degeneracy_reason(obj)


def remembered_planar_target(object_points: ArrayLike) -> tuple[NDArray[np.float64], str] | None:
    """A planar target's validated points and degeneracy verdict, remembered by value (the single-call fast paths).

    Parameters
    ----------
    object_points : array_like, shape (N, 2) or (N, 3), mm

    Returns
    -------
    (obj, reason) or None
        ``obj`` (N, 2) float64, C-contiguous, as :func:`object_points_array` returns it with
        ``planar=True`` — shared by every call with these values: never to be written — and
        :func:`degeneracy_reason`'s verdict on it; None when the points are refused (the caller's
        general path raises the error) or more than ``_REMEMBER_MAX_POINTS``. The count is not
        checked against an estimator's minimum here.
    """
    try:
        obj = np.asarray(object_points, dtype=np.float64)
        if obj.ndim != 2 or len(obj) > _REMEMBER_MAX_POINTS:
            return None
        return _remembered_planar_target(obj.shape, obj.tobytes())
    except (TypeError, ValueError):
        return None


def _image_points(image_points: ArrayLike, n: int, leading: tuple[int, ...] = ()) -> NDArray[np.float64]:
    img = np.asarray(image_points, dtype=np.float64)
    expected = leading + (n, 2)
    if img.shape[-2:] != (n, 2) or img.ndim != len(expected):
        shape = "(N, 2)" if not leading else "(B, N, 2)"
        raise ValueError(
            f"expected image points of shape {shape} with N = {n} (one per object point), found shape {img.shape}"
        )
    if not np.all(np.isfinite(img)):
        count = int(np.sum(~np.isfinite(img)))
        raise ValueError(f"expected finite image points, found {count} NaN or inf values")
    return kernel_layout(img)


def kernel_layout(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """``points`` C-contiguous, aligned and writable — copied where not: the one array type the kernels are
    compiled for (numba compiles a read-only or unaligned array as another type, seconds on a first call)."""
    flags = points.flags
    return points if flags.c_contiguous and flags.aligned and flags.writeable else np.array(points, order="C")


def correspondences(
    object_points: ArrayLike,
    image_points: ArrayLike,
    camera: object,
    min_points: int,
    planar: bool = True,
    batch: bool = False,
) -> tuple[NDArray[np.float64], NDArray[np.float64], Camera]:
    """Validate a set of 2D–3D correspondences.

    Parameters
    ----------
    object_points : array_like, (N, 2) or (N, 3), mm
    image_points : array_like, (N, 2) pixels — or (B, N, 2) with ``batch``
    camera : Camera
    min_points : int
    planar : bool
        Require z = 0 and return (N, 2); otherwise return (N, 3).
    batch : bool

    Returns
    -------
    object_points, image_points, camera
    """
    camera = check_camera(camera)
    require_pinhole(camera, "an estimator's pinhole method")
    obj = object_points_array(object_points, min_points, planar)
    leading = (np.shape(image_points)[0],) if batch and np.ndim(image_points) == 3 else ()
    if batch and not leading:
        raise ValueError(f"expected image points of shape (B, N, 2), found shape {np.shape(image_points)}")
    img = _image_points(image_points, len(obj), leading)
    if not batch:
        _check_spread(img, "image points")
    return obj, img, camera
