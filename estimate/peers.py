"""The peers' solvers as estimators, registered when ``checkerpose[peers]`` is installed.

:func:`peer_estimators` names each peer's estimator whose library imports here (PoseLib, pycolmap); a
missing library registers nothing and says nothing.

=================  ==================================================================================
``poselib``        ``poselib.refine_absolute_pose``: least squares (PoseLib's Levenberg–Marquardt, its
                   ``TRIVIAL`` loss) over every point, started from checkerpose's linear estimate —
                   the projective method (Horn's DLT with t33 = 1, vanishing points) on a planar
                   target, a DLT of the 3 × 4 camera matrix on a non-planar one
``poselib_ransac`` ``poselib.estimate_absolute_pose``: PoseLib's LO-RANSAC over its P3P solver, then its
                   refinement on the inliers (PoseLib's own Cauchy loss); ``Estimate.inliers`` re-selected
``pycolmap``       ``pycolmap.estimate_and_refine_absolute_pose``: COLMAP's LO-RANSAC (P3P, EPnP)
                   and its Ceres refinement on the inliers; ``Estimate.inliers`` re-selected
=================  ==================================================================================

The pose conventions agree: PoseLib's ``CameraPose`` and COLMAP's ``cam_from_world`` map a target
point X to ``R X + t`` in the camera, as :class:`~checkerpose.Pose` does; their camera models take
pixels as given (K applied to normalised coordinates), so the pixels go in unchanged.

A camera with lens distortion is given to the peer as its own model of the same lens: OpenCV's
model with k1 k2 p1 p2 [k3 [k4 k5 k6]] is ``FULL_OPENCV`` (the same polynomial, in OpenCV's order),
OpenCV's fisheye is ``OPENCV_FISHEYE``, and the peer minimises the error in the distorted pixels
itself. Thin-prism or tilt coefficients (s1…s4, τx, τy) have no counterpart there: the estimate is a
failure saying so. As for every built-in, a pixel the lens model cannot undistort is a failure
naming it, and each pose is judged by :func:`~checkerpose.estimate._estimate.finish` in distorted
pixels (for a robust peer, its RMS over the inliers it kept).

The robust peers take the same keyword-only tuning as checkerpose's own, with its defaults and its checks
(:func:`~checkerpose.estimate._robust_lens.check_robust_options`): ``threshold_px`` (the inlier threshold on
the reprojection error, px), ``confidence``, ``max_iterations`` and ``seed`` (fixed by default, so a run is
reproducible). Their inliers follow checkerpose's definition, not the peer's mask: the points within τ of
the pose the peer returns (its mask is its RANSAC stage's, from before its refinement moved the pose, and
disagrees with r ≤ τ on a point now and then), judged by the rule of every robust estimator
(:mod:`checkerpose.estimate._support`: at least 4, more than chance gives over the points' own region, not
near one line) and, on N ≤ 6 points, by ``ransac``'s ambiguity check re-run on the peer's pose
(:func:`~checkerpose.estimate.ransac.few_point_ambiguity_reason`: every triple solved; "ambiguous: …" where a
three-point fit more than 10° away scores better, or where the best supported pose lies more than 10° from the
peer's).
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
from collections.abc import Callable
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from checkerpose import Camera
from checkerpose.estimate._estimate import MAX_RMS_PX, Estimate, failure, finish, kept_candidates
from checkerpose.estimate._inputs import correspondences, degeneracy_reason
from checkerpose.estimate._robust_lens import check_robust_options, distorted_squared_residuals, undistorted_or_reason
from checkerpose.estimate._spec import estimator_metadata
from checkerpose.estimate._support import MIN_INLIERS, support_reason
from checkerpose.estimate.projective import projective_candidates
from checkerpose.estimate.ransac import (
    DEFAULT_CONFIDENCE,
    DEFAULT_MAX_ITERATIONS,
    DEFAULT_THRESHOLD_PX,
    few_point_ambiguity_reason,
)
from checkerpose.plugins import installed_plugins, missing_plugins

__all__ = [
    "DEFAULT_THRESHOLD_PX",
    "MIN_INLIERS",
    "POSELIB_REFINEMENT",
    "missing_peer_estimators",
    "peer_estimators",
    "peer_lens_model",
    "poselib_ransac",
    "poselib_refine",
    "pycolmap_ransac",
]

#: PoseLib's refinement options for ``poselib``: plain least squares (the objective of ``perspective``) run
#: to machine precision. PoseLib's defaults (gradient_tol 1e-10, step_tol 1e-8) stop it about 1e-10 rad from
#: the minimum on noise-free views; at 1e-16 it converges in about 6 steps to 1e-16 rad.
POSELIB_REFINEMENT = {"loss_type": "TRIVIAL", "gradient_tol": 1e-16, "step_tol": 1e-16, "max_iterations": 100}
#: PoseLib's options for the refinement that ends ``poselib_ransac``: its own loss (Cauchy, scale 1 px) run to
#: the same precision (its default tolerances leave 2e-9 px of RMS on a noise-free distorted view).
POSELIB_RANSAC_REFINEMENT = {"gradient_tol": 1e-16, "step_tol": 1e-16}
#: The peers' model of each lens (checkerpose model → peer model name and its coefficient count).
_PEER_MODELS = {"opencv": ("FULL_OPENCV", 8), "fisheye": ("OPENCV_FISHEYE", 4)}


def peer_lens_model(camera: Camera) -> tuple[str, list[float]] | str:
    """The peers' camera model of ``camera`` (PoseLib's and COLMAP's names and parameters), or why there is none.

    Returns
    -------
    (model, params) : (str, list of float)
        ``PINHOLE`` (fx, fy, cx, cy); ``FULL_OPENCV`` (fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6) for
        OpenCV's model; ``OPENCV_FISHEYE`` (fx, fy, cx, cy, k1, k2, k3, k4) for the fisheye one.
    str
        Why the lens has no peer model: OpenCV's thin-prism or tilt coefficients that are not zero.
    """
    intrinsics = [camera.fx, camera.fy, camera.cx, camera.cy]
    if not camera.is_distorted:
        return "PINHOLE", intrinsics
    model, count = _PEER_MODELS[camera.model]
    coefficients = list(camera.distortion)
    if any(coefficients[count:]):
        return (
            f"the peers' {model} model has no thin-prism or tilt terms (s1…s4, τx, τy), and this camera's "
            f"{camera.model} coefficients {coefficients[count:]} after the first {count} are not zero"
        )
    return model, intrinsics + coefficients[:count] + [0.0] * (count - len(coefficients[:count]))


def _through_the_lens(name: str) -> Callable[[Callable[..., Estimate]], Callable[..., Estimate]]:
    """Decorator of the estimator registered as ``name``: a distorted camera reaches the peer only when every
    pixel undistorts and the peer has its lens model (else a failure with the reason); a pinhole camera
    passes straight through."""
    return functools.partial(_lens_checked, name)


def _lens_checked(name: str, function: Callable[..., Estimate]) -> Callable[..., Estimate]:
    @functools.wraps(function)
    def estimator(object_points, image_points, camera, **options):
        if not getattr(camera, "distortion", ()):  # a pinhole camera, or not a Camera (refused in its words)
            return function(object_points, image_points, camera, **options)
        obj, img, _ = correspondences(object_points, image_points, camera.pinhole, function.min_points, False)
        _, reason = undistorted_or_reason(img, camera)
        if reason:
            return failure(name, reason)
        if isinstance(model := peer_lens_model(camera), str):
            return failure(name, model)
        return function(obj, img, camera, **options)

    return estimator


def _validated(function: Callable, object_points, image_points, camera) -> tuple:
    """The inputs checked for ``function``: obj (N, 3) mm (z = 0 appended to planar points), img (N, 2) px, the
    image points undistorted (N, 2) px (``img`` itself on a pinhole camera), and why the target is too close to
    degenerate for a pose ("" when it is not)."""
    obj, img, _ = correspondences(
        object_points, image_points, getattr(camera, "pinhole", camera), function.min_points, False
    )
    if obj.shape[1] == 2:
        obj = np.column_stack([obj, np.zeros(len(obj))])
    ideal = camera.undistort_pixels(img)[0] if camera.is_distorted else img
    return obj, img, ideal, degeneracy_reason(obj)


def _linear_start(obj: NDArray, ideal: NDArray, camera: Camera) -> tuple[list[tuple[NDArray, NDArray]], str]:
    """checkerpose's linear estimate on undistorted pixels: the projective method for a planar target (z = 0),
    else a DLT of the 3 × 4 camera matrix (N ≥ 6) with its nearest rotation; ([], why) when it has none."""
    pinhole = camera.pinhole
    if not np.any(obj[:, 2]):
        candidates, reason = projective_candidates(np.ascontiguousarray(obj[:, :2]), ideal, pinhole)
        return candidates, f"the linear start (the projective method) failed: {reason}" if reason else ""
    if len(obj) < 6:
        return (
            [],
            "the linear start for a non-planar target (a DLT of the 3 × 4 camera matrix) needs at least 6 "
            f"points, found {len(obj)}",
        )
    centre = obj.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((obj - centre) ** 2, axis=1))))
    X = np.column_stack([(obj - centre) / scale, np.ones(len(obj))])
    x, y = pinhole.normalise(ideal).T
    A = np.zeros((2 * len(obj), 12))
    A[0::2, 0:4], A[0::2, 8:12] = X, -x[:, None] * X
    A[1::2, 4:8], A[1::2, 8:12] = X, -y[:, None] * X
    P = np.linalg.svd(A)[2][-1].reshape(3, 4)
    if np.linalg.det(P[:, :3]) < 0:
        P = -P
    U, S, Vt = np.linalg.svd(P[:, :3])
    R = U @ Vt
    t = scale * P[:, 3] / S.mean() - R @ centre
    return [(R, t)], ""


def _robust_estimate(
    name: str,
    R: NDArray,
    t: NDArray,
    obj: NDArray,
    img: NDArray,
    camera: Camera,
    threshold_px: float,
    max_rms_px: float,
) -> Estimate:
    """The robust peer's pose with its inliers re-selected at that pose: r ≤ τ in the (distorted) pixels, the
    definition of every robust estimator here (the peer's own mask is its RANSAC stage's, before its refinement
    moved the pose); every point in front of the camera, the inliers judged by
    :func:`~checkerpose.estimate._support.support_reason` and by ``finish`` (their RMS)."""
    R, t = np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64)
    r2 = distorted_squared_residuals(obj, img, camera, R, t)
    inliers = r2 <= float(threshold_px) ** 2
    if reason := support_reason(obj, img, inliers, threshold_px, r2) or few_point_ambiguity_reason(
        obj, img, camera, R, threshold_px
    ):
        return failure(name, f"at the peer's pose: {reason}")
    _, reason = kept_candidates([(R, t)], obj, img, camera, max_rms_px=np.inf)
    if reason:
        return failure(name, reason)
    estimate = finish(name, [(R, t)], obj[inliers], img[inliers], camera, max_rms_px=max_rms_px)
    return dataclasses.replace(estimate, inliers=inliers) if estimate else estimate


def _peer(module: str) -> ModuleType:
    """The peer's library (``poselib``, ``pycolmap``): imported by :func:`peer_estimators` before any of its
    estimators is registered."""
    return importlib.import_module(module)


def _poselib_camera(camera: Camera) -> dict[str, Any]:
    model, params = peer_lens_model(camera)  # a lens without one was refused by _through_the_lens
    return {"model": model, "width": camera.width, "height": camera.height, "params": params}


@_through_the_lens("poselib")
@estimator_metadata(min_points=4, planar_only=False, method="PoseLib least squares from checkerpose's linear start")
def poselib_refine(
    object_points: ArrayLike, image_points: ArrayLike, camera: Camera, *, max_rms_px: float = MAX_RMS_PX
) -> Estimate:
    """``poselib.refine_absolute_pose`` (least squares, :data:`POSELIB_REFINEMENT`) over every point, from
    checkerpose's linear estimate (the projective method; a 3 × 4 DLT for a non-planar target)."""
    poselib = _peer("poselib")
    obj, img, ideal, reason = _validated(poselib_refine, object_points, image_points, camera)
    if reason:
        return failure("poselib", reason)
    starts, reason = _linear_start(obj, ideal, camera)
    if reason:
        return failure("poselib", reason)
    start = poselib.CameraPose()
    start.R, start.t = starts[0]
    pose, info = poselib.refine_absolute_pose(img, obj, start, _poselib_camera(camera), dict(POSELIB_REFINEMENT))
    return finish(
        "poselib", [(pose.R, pose.t)], obj, img, camera, iterations=int(info["iterations"]), max_rms_px=max_rms_px
    )


@_through_the_lens("poselib_ransac")
@estimator_metadata(min_points=4, planar_only=False, method="PoseLib LO-RANSAC (P3P), refined on the inliers")
def poselib_ransac(
    object_points: ArrayLike,
    image_points: ArrayLike,
    camera: Camera,
    *,
    threshold_px: float = DEFAULT_THRESHOLD_PX,
    confidence: float = DEFAULT_CONFIDENCE,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    seed: int = 0,
    max_rms_px: float = MAX_RMS_PX,
) -> Estimate:
    """``poselib.estimate_absolute_pose``: LO-RANSAC over P3P, then PoseLib's refinement (its default
    Cauchy loss, :data:`POSELIB_RANSAC_REFINEMENT`) on the inliers; ``inliers`` the points within τ of
    PoseLib's pose (re-selected after its refinement), the RMS over them.

    Parameters
    ----------
    threshold_px : float
        PoseLib's ``max_reproj_error``: a point is an inlier within this reprojection error, px.
    confidence : float
        PoseLib's ``success_prob``.
    max_iterations : int
        PoseLib's ``max_iterations`` (and at most its ``min_iterations``).
    seed : int
        PoseLib's ``seed``.
    """
    poselib = _peer("poselib")
    check_robust_options(threshold_px, confidence, max_iterations, seed)
    obj, img, _, reason = _validated(poselib_ransac, object_points, image_points, camera)
    if reason:
        return failure("poselib_ransac", reason)
    ransac = {
        "max_reproj_error": float(threshold_px),
        "success_prob": float(confidence),
        "max_iterations": int(max_iterations),
        "min_iterations": min(int(max_iterations), poselib.RansacOptions()["min_iterations"]),
        "seed": int(seed),
    }
    pose, info = poselib.estimate_absolute_pose(
        img, obj, _poselib_camera(camera), ransac, dict(POSELIB_RANSAC_REFINEMENT)
    )
    estimate = _robust_estimate("poselib_ransac", pose.R, pose.t, obj, img, camera, threshold_px, max_rms_px)
    return dataclasses.replace(estimate, iterations=int(info["iterations"]))


@_through_the_lens("pycolmap")
@estimator_metadata(min_points=4, planar_only=False, method="COLMAP LO-RANSAC (P3P, EPnP), refined on the inliers")
def pycolmap_ransac(
    object_points: ArrayLike,
    image_points: ArrayLike,
    camera: Camera,
    *,
    threshold_px: float = DEFAULT_THRESHOLD_PX,
    confidence: float = DEFAULT_CONFIDENCE,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    seed: int = 0,
    max_rms_px: float = MAX_RMS_PX,
) -> Estimate:
    """``pycolmap.estimate_and_refine_absolute_pose``: COLMAP's LO-RANSAC, then its refinement on the
    inliers; ``inliers`` the points within τ of COLMAP's pose (re-selected after its refinement), the RMS
    over them.

    Parameters
    ----------
    threshold_px : float
        COLMAP's ``ransac.max_error``, px.
    confidence : float
        COLMAP's ``ransac.confidence``.
    max_iterations : int
        COLMAP's ``ransac.max_num_trials`` (and at most its ``min_num_trials``).
    seed : int
        COLMAP's ``ransac.random_seed`` (its default, −1, seeds from the clock).
    """
    pycolmap = _peer("pycolmap")
    check_robust_options(threshold_px, confidence, max_iterations, seed)
    obj, img, _, reason = _validated(pycolmap_ransac, object_points, image_points, camera)
    if reason:
        return failure("pycolmap", reason)
    model, params = peer_lens_model(camera)
    peer_camera = pycolmap.Camera(model=model, width=camera.width, height=camera.height, params=params)
    options = pycolmap.AbsolutePoseEstimationOptions()
    options.ransac.max_error = float(threshold_px)
    options.ransac.confidence = float(confidence)
    options.ransac.max_num_trials = int(max_iterations)
    options.ransac.min_num_trials = min(int(max_iterations), options.ransac.min_num_trials)
    options.ransac.random_seed = int(seed)
    refinement = pycolmap.AbsolutePoseRefinementOptions()
    refinement.gradient_tolerance = COLMAP_GRADIENT_TOLERANCE
    answer = pycolmap.estimate_and_refine_absolute_pose(img, obj, peer_camera, options, refinement)
    if answer is None:
        return failure("pycolmap", "COLMAP found no pose")
    matrix = answer["cam_from_world"].matrix()
    return _robust_estimate("pycolmap", matrix[:, :3], matrix[:, 3], obj, img, camera, threshold_px, max_rms_px)


#: COLMAP's refinement stops when Ceres' gradient norm falls below this (its default, 1, stops ~1e-9 rad short
#: of the minimum of a noise-free view).
COLMAP_GRADIENT_TOLERANCE = 1e-12


#: The estimators of each peer library, by the name each is registered under.
_BY_LIBRARY: dict[str, dict[str, Callable[..., Estimate]]] = {
    "poselib": {"poselib": poselib_refine, "poselib_ransac": poselib_ransac},
    "pycolmap": {"pycolmap": pycolmap_ransac},
}


def peer_estimators() -> dict[str, Callable[..., Estimate]]:
    """Name → estimator function of every peer whose library imports here (none without ``checkerpose[peers]``)."""
    return installed_plugins(_BY_LIBRARY)


#: What to install for each peer library's estimators.
_INSTALL = {"poselib": "checkerpose[peers] (PoseLib)", "pycolmap": "checkerpose[peers] (pycolmap)"}


def missing_peer_estimators() -> dict[str, str]:
    """Name → what to install, for every peer estimator :func:`peer_estimators` did not register here (the
    ``missing`` of :func:`checkerpose.plugins.resolve`, so that asking for one says what to install)."""
    return missing_plugins(_BY_LIBRARY, _INSTALL)
