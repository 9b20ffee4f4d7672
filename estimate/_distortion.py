"""Lens distortion for every estimator: undistort, solve on the pinhole, judge (and refine) in distorted pixels.

A :class:`~checkerpose.Camera` with distortion (``camera.is_distorted``) images a point at
``K · distort(x/z, y/z)`` (``cv2.projectPoints``). Every built-in estimator takes such a camera through
one mechanism, :func:`lens_aware` (and :func:`lens_aware_batch` for the batched forms), applied where
each estimator is defined:

1. The image points are undistorted with the camera's own model (``camera.undistort_pixels``: Newton to
   1e-12 in normalised units, about 1e-9 px). A point that cannot be undistorted — beyond a fold of the
   model or where Newton does not converge — makes the estimate a failure whose reason names the point
   (in a batch: that trial's failure); nothing goes on with a NaN.
2. The estimator's pinhole method runs on the undistorted points with ``camera.pinhole`` (the same K,
   no distortion) and no RMS limit: exactly the method it is on a pinhole camera, fast paths and
   compiled kernels included. Those kernels read fx, fy, cx, cy only, so a distorted camera never
   reaches them (:func:`~checkerpose.estimate._inputs.require_pinhole` guards every entry).
3. ``perspective`` / ``perspective_batch`` only (``refine=True``): each pose is refined by
   Levenberg–Marquardt on the reprojection error in the *distorted* pixels, with the analytic
   Jacobian through the lens model (:func:`refine_in_distorted_pixels`). That is the paper's "true
   image error" when the noise is in the photograph: the undistorted residual weights each point's
   noise by the inverse lens Jacobian, which differs from point to point under strong distortion, so
   its minimum is not the maximum-likelihood pose. The refinement starts from the undistorted
   minimum — on horn1999's camera at 400 mm with k1 = −0.25, k2 = 0.08 its projections are within
   0.006 px of the distorted minimum's — and converges in three steps. The covariance
   is σ²(JᵀJ)⁻¹ with J the distorted Jacobian (:func:`checkerpose.projection.pose_jacobian`), and σ²
   estimated from the distorted residual unless given.
4. Every candidate is judged by the estimators' own checks (:func:`~checkerpose.estimate._estimate.finish`)
   on the original image points with the distorted camera: the RMS, its plausibility limit and the
   order of the candidates are in distorted pixels for every estimator.

The OpenCV baselines take the same path: they get the points undistorted exactly by the model rather
than ``distCoeffs``. ``cv2.solvePnP`` with ``distCoeffs`` undistorts with ``cv2.undistortPoints``' default
criteria (fixed-point iterations: 7e-5 px off at the image corners of the lens above, more under a
stronger one), and the fisheye model needs another entry point (``cv2.fisheye.solvePnP``); exact
undistortion gives every baseline its best input and one treatment for both models. ``cv_iterative``
then minimises the undistorted image error — its own method — not the distorted one.

A pinhole camera passes straight through: one attribute test per call.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from checkerpose import Camera, Pose
from checkerpose import distortion as lens
from checkerpose.estimate._estimate import (
    MAX_ITERATIONS,
    MAX_RMS_PX,
    Estimate,
    failure,
    finish,
    judge_each,
    pose_covariance,
    same_pose,
)
from checkerpose.estimate._inputs import correspondences

__all__ = [
    "lens_aware",
    "lens_aware_batch",
    "not_undistorted_reason",
    "refine_in_distorted_pixels",
]

F = TypeVar("F", bound=Callable[..., Any])

#: A refinement step whose largest component (rad; mm relative to ‖t‖) is below this has converged.
STEP_TOLERANCE = 1e-12
#: Below this an undamped Gauss–Newton step is taken without a cost test (the cost difference is rounding).
TRUSTED_STEP = 1e-7
#: Most points named in a failure's reason.
_NAMED_POINTS = 5


def not_undistorted_reason(bad: NDArray[np.intp], camera: Camera) -> str:
    """Why a set of image points cannot be estimated from: the points ``bad`` do not undistort."""
    named = ", ".join(str(int(i)) for i in bad[:_NAMED_POINTS])
    more = f" and {len(bad) - _NAMED_POINTS} more" if len(bad) > _NAMED_POINTS else ""
    which = "image point" if len(bad) == 1 else "image points"
    return (
        f"{which} {named}{more} cannot be undistorted: beyond the region where the camera's {camera.model} "
        f"lens model is invertible (past a fold, or Newton did not converge)"
    )


def _finite_pixels(image_points: object, ndim: int) -> NDArray[np.float64] | None:
    """The image points as a finite float array of ``ndim`` dimensions ending in 2, else None (the
    pinhole method then refuses them in its own words)."""
    try:
        img = np.asarray(image_points, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if img.ndim != ndim or img.shape[-1] != 2 or not np.all(np.isfinite(img)):
        return None
    return img


def _points3(object_points: object) -> NDArray[np.float64]:
    """Already validated target points (N, 2|3) as (N, 3), z = 0 appended to planar ones."""
    obj = np.asarray(object_points, dtype=np.float64)
    return np.column_stack([obj, np.zeros(len(obj))]) if obj.shape[1] == 2 else obj


# ---------------------------------------------------------------------------------------------- refinement


def _left_rotations(omega: NDArray[np.float64]) -> NDArray[np.float64]:
    """exp([ω]×) (B, 3, 3) of rotation vectors ω (B, 3), rad, through the unit quaternion."""
    angle = np.linalg.norm(omega, axis=1)
    w = np.cos(0.5 * angle)
    x, y, z = ((0.5 * np.sinc(0.5 * angle / np.pi))[:, None] * omega).T  # sin(θ/2)/θ · ω, accurate near 0
    norm = np.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=1,
    )


def _residuals(points: NDArray, img: NDArray, camera: Camera, R: NDArray, t: NDArray, jacobian: bool):
    """Distorted reprojection residuals of B poses and, with ``jacobian``, their Jacobian over (ω, t).

    Parameters
    ----------
    points : (N, 3) mm; img : (B, N, 2) px; R : (B, 3, 3); t : (B, 3) mm

    Returns
    -------
    cost : (B,)
        Σ‖û − u‖², px²; inf where a point is at depth ≤ 0 or the value is not finite.
    residual : (B, 2N) px, ordered (u₀, v₀, u₁, …)
    J : (B, 2N, 6) or None
        ∂û/∂(ω, t), ω a small rotation applied on the left (rad), t in mm.
    """
    rotated = np.einsum("bij,nj->bni", R, points)
    camera_points = rotated + t[:, None, :]
    z = camera_points[..., 2]
    front = np.all(z > 0, axis=1)
    z = np.where(z > 0, z, 1.0)
    ideal = camera_points[..., :2] / z[..., None]
    flat = ideal.reshape(-1, 2)
    focal = np.array([camera.fx, camera.fy])
    if jacobian:
        distorted, lens_jacobian = lens.distort_with_jacobian(flat, camera.distortion, camera.model)
    else:
        distorted = lens.distort(flat, camera.distortion, camera.model)
    predicted = distorted.reshape(ideal.shape) * focal + np.array([camera.cx, camera.cy])
    residual = (predicted - img).reshape(len(R), -1)
    with np.errstate(invalid="ignore", over="ignore"):
        cost = np.einsum("bk,bk->b", residual, residual)
    cost = np.where(front & np.isfinite(cost), cost, np.inf)
    if not jacobian:
        return cost, residual, None
    B, N = ideal.shape[:2]
    d_normal = np.zeros((B, N, 2, 3))  # ∂(x/z, y/z)/∂X_c
    d_normal[..., 0, 0] = d_normal[..., 1, 1] = 1 / z
    d_normal[..., 0, 2] = -ideal[..., 0] / z
    d_normal[..., 1, 2] = -ideal[..., 1] / z
    d_pixel = np.einsum("bnij,bnjk->bnik", lens_jacobian.reshape(B, N, 2, 2), d_normal) * focal[:, None]
    px, py, pz = rotated[..., 0], rotated[..., 1], rotated[..., 2]
    minus_cross = np.zeros((B, N, 3, 3))  # ∂X_c/∂ω = −[p]× (a left rotation); ∂X_c/∂t = I
    minus_cross[..., 0, 1], minus_cross[..., 0, 2] = pz, -py
    minus_cross[..., 1, 0], minus_cross[..., 1, 2] = -pz, px
    minus_cross[..., 2, 0], minus_cross[..., 2, 1] = py, -px
    J = np.concatenate([np.einsum("bnij,bnjk->bnik", d_pixel, minus_cross), d_pixel], axis=-1)
    return cost, residual, J.reshape(B, 2 * N, 6)


def refine_in_distorted_pixels(
    object_points: NDArray, image_points: NDArray, camera: Camera, R: NDArray, t: NDArray, max_iterations: int
) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
    """Levenberg–Marquardt on the distorted reprojection error, B problems at once.

    The perspective kernel's iteration (``_kernels._refine``) in numpy over trials: Gauss–Newton
    (λ = 0), damped by λ·diag(JᵀJ) only when a step fails to lower the cost; a tiny undamped step
    (< :data:`TRUSTED_STEP`) is taken without a cost test; converged when the step is below
    :data:`STEP_TOLERANCE` (rad, and relative to ‖t‖), or when no damping lowers the cost (λ > 1e12).

    Parameters
    ----------
    object_points : ndarray, shape (N, 2) or (N, 3)
        Target points, mm.
    image_points : ndarray, shape (B, N, 2)
        Distorted pixels.
    camera : Camera
        With distortion.
    R : ndarray, shape (B, 3, 3); t : ndarray, shape (B, 3), mm
        Starts (not modified).
    max_iterations : int
        Accepted steps allowed per problem.

    Returns
    -------
    R : (B, 3, 3), t : (B, 3) mm
    cost : (B,)
        Σ‖û − u‖² at the result, px².
    iterations : (B,) int
        Accepted steps.
    converged : (B,) bool
        False where the limit was reached first, or the start had a point behind the camera.
    """
    points = _points3(object_points)
    R, t = np.array(R, dtype=np.float64), np.array(t, dtype=np.float64)
    B = len(R)
    cost, residual, J = _residuals(points, image_points, camera, R, t, True)
    lam = np.zeros(B)
    iterations = np.zeros(B, dtype=np.int64)
    converged = np.zeros(B, dtype=bool)
    previous = np.full(B, np.inf)
    active = np.isfinite(cost)
    while active.any():
        a = np.flatnonzero(active)
        H = np.einsum("bki,bkj->bij", J[a], J[a])
        g = np.einsum("bki,bk->bi", J[a], residual[a])
        damped = H + lam[a, None, None] * (H * np.eye(6))
        with np.errstate(all="ignore"):
            try:
                step = -np.linalg.solve(damped, g[..., None])[..., 0]
            except np.linalg.LinAlgError:  # one singular system: solve them one by one
                step = np.array([_solve_or_nan(m, v) for m, v in zip(damped, g)])
        size = np.maximum(
            np.linalg.norm(step[:, :3], axis=1), np.linalg.norm(step[:, 3:], axis=1) / np.linalg.norm(t[a], axis=1)
        )
        size = np.where(np.isfinite(size), size, np.inf)
        sane = size < 0.5
        R_new, t_new = R[a].copy(), t[a].copy()
        R_new[sane] = _left_rotations(step[sane, :3]) @ R[a][sane]
        t_new[sane] = t[a][sane] + step[sane, 3:]
        new_cost = np.full(len(a), np.inf)
        new_cost[sane] = _residuals(points, image_points[a][sane], camera, R_new[sane], t_new[sane], False)[0]
        trusted = (lam[a] == 0.0) & (size < TRUSTED_STEP)
        accepted = sane & np.isfinite(new_cost) & ((new_cost <= cost[a]) | trusted)
        done = accepted & ((size < STEP_TOLERANCE) | (trusted & (size < 1e-10) & (size > 0.25 * previous[a])))
        taken = a[accepted]
        R[taken], t[taken], cost[taken] = R_new[accepted], t_new[accepted], new_cost[accepted]
        previous[taken] = size[accepted]
        iterations[taken] += 1
        lam[taken] = np.where(lam[taken] <= 1e-6, 0.0, lam[taken] / 10.0)
        refused = a[~accepted]
        lam[refused] = np.where(lam[refused] == 0.0, 1e-6, lam[refused] * 10.0)
        stalled = refused[lam[refused] > 1e12]  # no descent direction left: a stationary point
        converged[a[done]] = True
        converged[stalled] = True
        active[a[done]] = False
        active[stalled] = False
        active &= iterations < max_iterations
        if taken.size:
            update = taken[active[taken]]
            if update.size:
                _, residual[update], J[update] = _residuals(
                    points, image_points[update], camera, R[update], t[update], True
                )
    return R, t, cost, iterations, converged


def _solve_or_nan(matrix: NDArray, vector: NDArray) -> NDArray:
    try:
        return -np.linalg.solve(matrix, vector)
    except np.linalg.LinAlgError:
        return np.full(6, np.nan)


# ---------------------------------------------------------------------------------------------- single calls


def _distorted_estimate(
    function: Callable, refine: bool, object_points, image_points, camera: Camera, options
) -> Estimate:
    """Steps 1–4 of the module docstring for one call of ``function`` on a distorted camera."""
    name = function.__name__
    max_rms_px = options.pop("max_rms_px", MAX_RMS_PX)
    img = _finite_pixels(image_points, 2)
    if img is None:  # the pinhole method refuses them, in its own words
        return function(object_points, image_points, camera.pinhole, max_rms_px=max_rms_px, **options)
    ideal, undistorted = camera.undistort_pixels(img)
    if not undistorted.all():  # the inputs' own refusals (shapes, counts, coincident points) come first
        correspondences(object_points, img, camera.pinhole, function.min_points, function.planar_only)
        return failure(name, not_undistorted_reason(np.flatnonzero(~undistorted), camera))
    pinhole = function(object_points, ideal, camera.pinhole, max_rms_px=np.inf, **options)
    if not pinhole:
        return pinhole
    obj = _points3(object_points)
    candidates = [(np.array(pose.R), np.array(pose.t)) for pose in pinhole.poses]
    iterations, covariance = pinhole.iterations, None
    if refine:
        max_iterations = int(options.get("max_iterations", MAX_ITERATIONS))
        R, t, cost, steps, converged = refine_in_distorted_pixels(
            obj,
            np.broadcast_to(img, (len(candidates), *img.shape)),
            camera,
            np.array([R for R, _ in candidates]),
            np.array([t for _, t in candidates]),
            max_iterations,
        )
        minima: list[tuple[float, NDArray, NDArray]] = []
        for k in np.argsort(cost, kind="stable"):
            if converged[k] and not any(same_pose((R[k], t[k]), (m[1], m[2])) for m in minima):
                minima.append((float(cost[k]), R[k], t[k]))
        if not minima:
            return failure(
                name, "the refinement on the distorted image error did not converge within the iteration limit"
            )
        candidates = [(m[1], m[2]) for m in minima]
        iterations += int(steps[np.argsort(cost, kind="stable")[0]])
        sigma_px = options.get("sigma_px")
        dof = 2 * len(obj) - 6
        variance = float(sigma_px) ** 2 if sigma_px is not None else (minima[0][0] / dof if dof > 0 else None)
        covariance = pose_covariance(obj, Pose(*candidates[0]), camera, variance)
    return finish(
        name,
        candidates,
        obj,
        img,
        camera,
        iterations=iterations,
        max_rms_px=max_rms_px,
        covariance=covariance,
        sort=len(obj) > 3,
    )


# ---------------------------------------------------------------------------------------------- batches


def _distorted_batch(function: Callable, refine: bool, object_points, image_points, camera: Camera, options):
    """Steps 1–4 over B trials: trial by trial the verdict, reason and best pose of the single estimator."""
    max_rms_px = options.pop("max_rms_px", MAX_RMS_PX)
    img = _finite_pixels(image_points, 3)
    if img is None:
        return function(object_points, image_points, camera.pinhole, max_rms_px=max_rms_px, **options)
    ideal, undistorted = camera.undistort_pixels(img)
    failed_undistortion = ~undistorted.all(axis=1)
    ideal[failed_undistortion] = img[failed_undistortion]  # finite stand-ins: their verdict is replaced below
    pinhole = function(object_points, ideal, camera.pinhole, max_rms_px=np.inf, **options)
    R, t = pinhole.R.copy(), pinhole.t.copy()
    rms = np.full(len(img), np.inf)
    reasons = pinhole.reasons.copy()
    iterations = pinhole.iterations.copy()
    obj = _points3(object_points)
    ran = np.flatnonzero(pinhole.ok & ~failed_undistortion)
    if refine and ran.size:
        R[ran], t[ran], _, steps, converged = refine_in_distorted_pixels(
            obj, img[ran], camera, R[ran], t[ran], int(options.get("max_iterations", MAX_ITERATIONS))
        )
        iterations[ran] += steps
        stuck = ran[~converged]
        reasons[stuck] = "the refinement on the distorted image error did not converge within the iteration limit"
        ran = ran[converged]
    if ran.size:
        rms[ran], reasons[ran] = judge_each(R[ran], t[ran], obj, img[ran], camera, max_rms_px)
    for b in np.flatnonzero(failed_undistortion):
        reasons[b] = not_undistorted_reason(np.flatnonzero(~undistorted[b]), camera)
    ok = reasons == ""
    R[~ok], t[~ok] = np.nan, np.nan
    return type(pinhole)(R, t, ok, rms, iterations, reasons, pinhole.restarted & ~failed_undistortion, max_rms_px)


def _lens_decorator(distorted: Callable, refine: bool) -> Callable[[F], F]:
    """The decorator that sends a call with a distorted camera to ``distorted`` (a pinhole one straight on)."""

    def decorate(function: F) -> F:
        @functools.wraps(function)
        def estimator(object_points, image_points, camera, **options):
            try:  # the pinhole call first, at the least cost (~0.1 µs): no getattr default, no empty **{}
                lens_coefficients = camera.distortion
            except AttributeError:  # not a Camera: the method refuses it in its own words
                lens_coefficients = ()
            if not lens_coefficients:
                if options:
                    return function(object_points, image_points, camera, **options)
                return function(object_points, image_points, camera)
            return distorted(function, refine, object_points, image_points, camera, options)

        return estimator  # type: ignore[return-value]

    return decorate


def lens_aware(refine: bool = False) -> Callable[[F], F]:
    """Decorator: the estimator takes a distorted camera (module docstring); a pinhole one passes straight through.

    Parameters
    ----------
    refine : bool
        Refine each pose on the distorted image error (the perspective method: its ``max_iterations``
        and ``sigma_px`` options apply to the refinement and the covariance).
    """
    return _lens_decorator(_distorted_estimate, refine)


def lens_aware_batch(refine: bool = False) -> Callable[[F], F]:
    """Decorator: :func:`lens_aware` for a batched estimator (image points (B, N, 2), a ``BatchEstimate``)."""
    return _lens_decorator(_distorted_batch, refine)
