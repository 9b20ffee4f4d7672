"""Vectorised estimators over B trials of the same target: the Monte Carlo workhorse.

The trials run through the same compiled kernels as :func:`projective` and
:func:`perspective` (``checkerpose.estimate._kernels``), in a parallel
compiled loop; no Python runs per trial.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from checkerpose import Camera
from checkerpose.estimate import _kernels
from checkerpose.estimate._estimate import MAX_RMS_PX
from checkerpose.estimate._inputs import correspondences, degeneracy_reason

__all__ = ["BatchEstimate", "perspective_batch", "projective_batch"]


@dataclass(frozen=True)
class BatchEstimate:
    """Estimates of B trials.

    Attributes
    ----------
    R : ndarray, shape (B, 3, 3)
    t : ndarray, shape (B, 3), mm
    ok : ndarray of bool, shape (B,)
    rms : ndarray, shape (B,)
        Reprojection RMS, pixels (inf where the kernel failed).
    iterations : ndarray of int, shape (B,)
    status : ndarray of int, shape (B,)
        Kernel status codes; :meth:`reason` turns one into words.
    max_rms_px : float
    target_reason : str
        Why the target itself was refused (every trial then fails), or "".
    """

    R: NDArray[np.float64]
    t: NDArray[np.float64]
    ok: NDArray[np.bool_]
    rms: NDArray[np.float64]
    iterations: NDArray[np.int64]
    status: NDArray[np.int64]
    max_rms_px: float = MAX_RMS_PX
    target_reason: str = ""

    def __len__(self) -> int:
        return len(self.ok)

    def reason(self, index: int) -> str:
        """Why trial ``index`` failed ("" if it did not)."""
        if self.ok[index]:
            return ""
        if self.status[index] == _kernels.DEGENERATE_TARGET and self.target_reason:
            return self.target_reason
        if self.status[index] != _kernels.OK:
            return _kernels.REASONS[int(self.status[index])]
        return f"reprojection RMS {self.rms[index]:.4g} px exceeds the plausibility limit {self.max_rms_px:g} px"


def _run(kernel, object_points, image_points, camera, max_iterations: int, max_rms_px: float) -> BatchEstimate:
    """Validate, allocate the outputs, run a batch kernel, and flag implausible trials."""
    obj, img, camera = correspondences(object_points, image_points, camera, min_points=4, batch=True)
    B = len(img)
    if reason := degeneracy_reason(obj):
        return BatchEstimate(np.full((B, 3, 3), np.nan), np.full((B, 3), np.nan), np.zeros(B, dtype=bool),
                             np.full(B, np.inf), np.zeros(B, dtype=np.int64),
                             np.full(B, _kernels.DEGENERATE_TARGET, dtype=np.int64), max_rms_px, reason)
    R = np.empty((B, 3, 3))
    t = np.empty((B, 3))
    status = np.empty(B, dtype=np.int64)
    cost = np.empty(B)
    iterations = np.empty(B, dtype=np.int64)
    kernel(obj, img, camera.fx, camera.fy, camera.cx, camera.cy, int(max_iterations), R, t, status, cost, iterations)
    rms = np.sqrt(cost / len(obj))
    ok = (status == _kernels.OK) & np.isfinite(rms) & (rms <= max_rms_px)
    ok &= np.all(np.isfinite(R), axis=(1, 2)) & np.all(np.isfinite(t), axis=1)
    return BatchEstimate(R, t, ok, rms, iterations, status, max_rms_px)


def projective_batch(
    object_points: ArrayLike, image_points: ArrayLike, camera: Camera, *, max_rms_px: float = MAX_RMS_PX
) -> BatchEstimate:
    """:func:`~checkerpose.estimate.projective` over trials.

    Parameters
    ----------
    object_points : array_like, shape (N, 2) or (N, 3)
        The same planar target points for every trial, mm; N ≥ 4.
    image_points : array_like, shape (B, N, 2)
        Pixels.
    camera : Camera

    Returns
    -------
    BatchEstimate
    """
    return _run(_kernels.projective_batch_kernel, object_points, image_points, camera, 0, max_rms_px)


def perspective_batch(
    object_points: ArrayLike,
    image_points: ArrayLike,
    camera: Camera,
    *,
    max_iterations: int = 50,
    max_rms_px: float = MAX_RMS_PX,
) -> BatchEstimate:
    """:func:`~checkerpose.estimate.perspective` (projective start) over trials.

    Parameters
    ----------
    object_points : array_like, shape (N, 2) or (N, 3)
        The same planar target points for every trial, mm; N ≥ 4.
    image_points : array_like, shape (B, N, 2)
        Pixels.
    camera : Camera
    max_iterations : int

    Returns
    -------
    BatchEstimate
    """
    if int(max_iterations) != max_iterations or max_iterations < 1:
        raise ValueError(f"expected max_iterations to be a positive integer, found {max_iterations!r}")
    return _run(_kernels.perspective_batch_kernel, object_points, image_points, camera, max_iterations, max_rms_px)
