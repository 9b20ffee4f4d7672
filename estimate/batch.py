"""Vectorised estimators over B trials of the same target: the Monte Carlo workhorse.

One contract with the single estimators: trial ``b`` of
``projective_batch`` / ``perspective_batch`` succeeds exactly when
:func:`~checkerpose.estimate.projective` / :func:`~checkerpose.estimate.perspective`
on ``image_points[b]`` succeeds, with the same reason when it fails and the
same (best) pose when it does.

* The closed form and the refinement run through the same compiled kernels
  (``checkerpose.estimate._kernels``) in a parallel compiled loop.
* Every result passes the single estimators' own check,
  :func:`checkerpose.estimate._estimate.judge_each` (finite, a rotation, in
  front of the camera, plausible RMS), with the same messages.
* ``perspective_batch``: a trial whose projective start fails (the start is
  refused by the same check) is re-solved by
  :func:`~checkerpose.estimate.perspective` itself, which falls back to the
  60 icosahedral starts. That runs in Python, a few ms per such trial; with
  Gaussian noise on a sane target it is rare (``restarted`` says which).
* With lens distortion both take the single estimators' path trial by trial
  (:func:`checkerpose.estimate._distortion.lens_aware_batch`): the points undistorted, the pinhole
  kernels, for ``perspective_batch`` the refinement on the distorted image error (vectorised over the
  trials), the check in distorted pixels; a trial with a point the lens cannot undistort fails alone.
* Where the single estimator would refuse a trial's input with a ValueError
  (its image points on one line), the batch records that message as the
  trial's failure instead of stopping every trial.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from checkerpose import Camera
from checkerpose.estimate import _kernels
from checkerpose.estimate._distortion import lens_aware_batch
from checkerpose.estimate._estimate import MAX_ITERATIONS, MAX_RMS_PX, judge_each
from checkerpose.estimate._inputs import correspondences, degeneracy_reason
from checkerpose.estimate._spec import estimator_docstring
from checkerpose.estimate.perspective import perspective
from checkerpose.estimate.projective import projective

__all__ = ["BatchEstimate", "perspective_batch", "projective_batch"]


@dataclass(frozen=True)
class BatchEstimate:
    """Estimates of B trials.

    Attributes
    ----------
    R : ndarray, shape (B, 3, 3)
        The (best) rotation of each trial; NaN where the trial failed.
    t : ndarray, shape (B, 3), mm
        NaN where the trial failed.
    ok : ndarray of bool, shape (B,)
    rms : ndarray, shape (B,)
        Reprojection RMS, pixels (distorted ones with a distorted camera): the single estimator's ``rms`` on success;
        on failure the refused pose's RMS, or inf where no pose got that far.
    iterations : ndarray of int, shape (B,)
    reasons : ndarray of str, shape (B,)
        Why each trial failed, in the single estimator's words ("" on success).
    restarted : ndarray of bool, shape (B,)
        Trials whose projective start failed and that were re-solved by the
        single estimator (its icosahedral fallback); all False for ``projective_batch``.
    max_rms_px : float
    """

    R: NDArray[np.float64]
    t: NDArray[np.float64]
    ok: NDArray[np.bool_]
    rms: NDArray[np.float64]
    iterations: NDArray[np.int64]
    reasons: NDArray[np.object_]
    restarted: NDArray[np.bool_]
    max_rms_px: float = MAX_RMS_PX

    def __len__(self) -> int:
        return len(self.ok)

    def reason(self, index: int) -> str:
        """Why trial ``index`` failed ("" if it did not)."""
        return str(self.reasons[index])


def _inputs(object_points: ArrayLike, image_points: ArrayLike, camera: Camera) -> tuple[NDArray, NDArray, Camera]:
    # both batches start from the projective method, so both need its points
    obj, img, camera = correspondences(
        object_points, image_points, camera, min_points=projective.min_points, batch=True
    )
    return obj, np.ascontiguousarray(img), camera


def _refused(trials: int, reason: str, max_rms_px: float) -> BatchEstimate:
    """Every trial failed for one reason (the target itself is refused)."""
    return BatchEstimate(
        np.full((trials, 3, 3), np.nan),
        np.full((trials, 3), np.nan),
        np.zeros(trials, dtype=bool),
        np.full(trials, np.inf),
        np.zeros(trials, dtype=np.int64),
        np.full(trials, reason, dtype=object),
        np.zeros(trials, dtype=bool),
        max_rms_px,
    )


def _projective_starts(obj: NDArray, img: NDArray, camera: Camera) -> tuple[NDArray, NDArray, NDArray]:
    """The projective kernel on every trial: R (B, 3, 3), t (B, 3), status (B,)."""
    B = len(img)
    R = np.full((B, 3, 3), np.nan)
    t = np.full((B, 3), np.nan)
    status = np.empty(B, dtype=np.int64)
    _kernels.projective_batch_kernel(obj, img, camera.fx, camera.fy, camera.cx, camera.cy, R, t, status)
    return R, t, status


#: The kernels' status codes in words, indexable by a status array.
_KERNEL_REASONS = np.array([_kernels.REASONS[code] for code in range(max(_kernels.REASONS) + 1)], dtype=object)


def _judge(
    R: NDArray, t: NDArray, status: NDArray, obj: NDArray, img: NDArray, camera: Camera, max_rms_px: float
) -> tuple[NDArray, NDArray]:
    """Kernel failures in the kernels' words, the rest through ``finish``'s check: rms (B,), reasons (B,)."""
    ran = status == _kernels.OK
    if ran.all():  # the common case: every trial checked, without copying the arrays out
        return judge_each(R, t, obj, img, camera, max_rms_px)
    reasons = _KERNEL_REASONS[status]
    rms = np.full(len(status), np.inf)
    if ran.any():
        rms[ran], reasons[ran] = judge_each(R[ran], t[ran], obj, img[ran], camera, max_rms_px)
    return rms, reasons


def _input_refusals(obj: NDArray, img: NDArray, camera: Camera, reasons: NDArray) -> None:
    """Where the single estimator would refuse a failed trial's input (e.g. image points on one line), its message."""
    for b in np.flatnonzero(reasons != ""):
        try:
            correspondences(obj, img[b], camera, min_points=projective.min_points)
        except ValueError as error:
            reasons[b] = str(error)


def _result(R, t, rms, iterations, reasons, restarted, max_rms_px) -> BatchEstimate:
    ok = reasons == ""
    R[~ok] = np.nan
    t[~ok] = np.nan
    return BatchEstimate(R, t, ok, rms, iterations, reasons, restarted, max_rms_px)


@lens_aware_batch()
@estimator_docstring(min_points=projective.min_points, trials=True)
def projective_batch(
    object_points: ArrayLike, image_points: ArrayLike, camera: Camera, *, max_rms_px: float = MAX_RMS_PX
) -> BatchEstimate:
    """:func:`~checkerpose.estimate.projective` over trials, trial by trial the same verdict.

    Returns
    -------
    BatchEstimate
    """
    obj, img, camera = _inputs(object_points, image_points, camera)
    B = len(img)
    if reason := degeneracy_reason(obj):
        return _refused(B, reason, max_rms_px)
    R, t, status = _projective_starts(obj, img, camera)
    rms, reasons = _judge(R, t, status, obj, img, camera, max_rms_px)
    _input_refusals(obj, img, camera, reasons)
    return _result(R, t, rms, np.zeros(B, dtype=np.int64), reasons, np.zeros(B, dtype=bool), max_rms_px)


@lens_aware_batch(refine=True)
@estimator_docstring(min_points=projective.min_points, trials=True)
def perspective_batch(
    object_points: ArrayLike,
    image_points: ArrayLike,
    camera: Camera,
    *,
    max_iterations: int = MAX_ITERATIONS,
    max_rms_px: float = MAX_RMS_PX,
) -> BatchEstimate:
    """:func:`~checkerpose.estimate.perspective` (``starts="auto"``, N ≥ 4) over trials: trial by trial
    the same verdict.

    The projective start of every trial is checked as the single estimator
    checks it; where it fails, the trial is solved by ``perspective`` itself
    (icosahedral starts) and ``restarted`` is set.

    Parameters
    ----------
    max_iterations : int
        At most this many Gauss–Newton/LM iterations for each trial (and of each start where a trial is re-solved).

    Returns
    -------
    BatchEstimate
        R, t, rms are those of the single estimator's best pose.
    """
    if int(max_iterations) != max_iterations or max_iterations < 1:
        raise ValueError(f"expected max_iterations to be a positive integer, found {max_iterations!r}")
    obj, img, camera = _inputs(object_points, image_points, camera)
    B = len(img)
    if reason := degeneracy_reason(obj):
        return _refused(B, reason, max_rms_px)
    R, t, start_status = _projective_starts(obj, img, camera)
    # the start is the single projective(..., max_rms_px=inf): refused by the same check
    _, start_reasons = _judge(R, t, start_status, obj, img, camera, np.inf)
    good_start = start_reasons == ""
    status = np.full(B, _kernels.OK, dtype=np.int64)
    iterations = np.zeros(B, dtype=np.int64)
    _kernels.perspective_batch_kernel(
        obj, img, camera.fx, camera.fy, camera.cx, camera.cy, int(max_iterations), good_start, R, t, status, iterations
    )
    rms, reasons = _judge(R, t, status, obj, img, camera, max_rms_px)
    restarted = ~good_start
    for b in np.flatnonzero(restarted):
        try:
            single = perspective(obj, img[b], camera, max_iterations=int(max_iterations), max_rms_px=max_rms_px)
        except ValueError as error:  # e.g. this trial's image points on one line: its failure, not the batch's
            reasons[b], rms[b] = str(error), np.inf
            continue
        reasons[b] = single.reason
        iterations[b] = single.iterations
        if single:
            R[b], t[b], rms[b] = single.pose.R, single.pose.t, single.rms
        else:
            rms[b] = np.inf
    _input_refusals(obj, img, camera, reasons)
    return _result(R, t, rms, iterations, reasons, restarted, max_rms_px)
