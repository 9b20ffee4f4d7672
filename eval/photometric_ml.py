"""The idealised maximum-likelihood pose: a fit of the expected raw image to the noisy raw pixels.

The estimator the photometric bound (:mod:`checkerpose.eval.photometric`) is tight for. It knows everything a
pipeline does not: the board, the radiances, the sensor's chain and its noise model. It fits the pose θ so
that the expected raw image μ(θ) — the exact oracle's box-filtered radiance at θ
(:meth:`checkerpose.render.image_jacobian.ImageModel.image`) through the sensor's linear chain
(:meth:`checkerpose.render.sensor.SensorModel.expected_raw`: vignetting, PSF, exposure, colour filter, full
scale) — matches the observed raw image y, DN, by Gauss–Newton on the weighted least squares

    min_θ Σ_p (y_p − μ_p(θ))² / var_p(θ),     var_p = shot + read² + quantisation (:meth:`SensorModel.raw_variance`),

which is the maximum likelihood under the bound's Gaussian noise model (the weights recomputed at every
iterate; the log-determinant of the θ-dependent variance is left out, as in iteratively reweighted least
squares: its gradient is ~1/(mean electrons) of the data term's, ≤ 1e-4 here). The Jacobian ∂μ/∂θ is
:func:`checkerpose.render.image_jacobian.oracle_jacobian`'s (central differences of the exact oracle) through
:meth:`SensorModel.linear_response`. A step (δω, δt) moves the pose as the bound's parameters do:
``R ← exp([δω]×) · R``, ``t ← t + δt``.

Convergence is judged in the noise's own units: a step whose Mahalanobis length ``√(δᵀ I δ)`` (I = JᵀΣ⁻¹J, the
Fisher information) is below ``tolerance`` standard deviations is tiny; the fit stops there.

The Jacobian is recomputed at every step (``jacobian="every"``, the default), so that the fit solves the normal
equations of the maximum likelihood, ``J(θ)ᵀ Σ⁻¹ (y − μ(θ)) = 0``, at the pose it returns. Computing it once at
the start (``jacobian="once"``, a chord method: each later step costs one oracle image instead of 2·6 + 1)
solves ``J(θ₀)ᵀ Σ⁻¹ (y − μ(θ)) = 0`` instead, which is another point: measured on the horn1999 scene from the
perspective pose of the classic detector's corners (10 noisy images), its fits lay 0.01–0.4 standard deviations
(Mahalanobis) from the maximum likelihood, for 0.4 of the time. With noise the Gauss–Newton steps shrink
linearly, by ~0.08 a step (the residual's curvature term Σ rₚ ∇²μₚ / var ≠ 0), so a fit from there takes 2–4
steps to a step of 0.01 standard deviations (3–6 to 0.001); the default :data:`TOLERANCE_STD` stops at 0.1.

Only the pixels of a fixed window (the board's image at the start pose plus a margin that holds the PSF's
tails) are fitted, and of those only the pixels the sensor did not clip (0 < y < 2^bits − 1: a clipped pixel's
value is not Gaussian about μ). A failed fit is a falsy :class:`PhotometricFit` carrying its reason (singular
normal equations, a step that leaves the window or diverges, no convergence, a pose the oracle cannot draw).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from checkerpose import Pose
from checkerpose.eval.photometric import window_margin_px
from checkerpose.render.image_jacobian import POSE_PARAMETERS, ImageJacobian, ImageModel, oracle_jacobian
from checkerpose.render.sensor import SensorModel
from checkerpose.rotations import matrix_from_rotation_vector

__all__ = [
    "JACOBIAN_MODES",
    "MAX_ITERATIONS",
    "TOLERANCE_STD",
    "PhotometricFit",
    "fit_pose_to_pixels",
]

#: Gauss–Newton iterations at most.
MAX_ITERATIONS = 30
#: A step shorter than this many standard deviations of the pose (its Mahalanobis length) ends the fit: the steps
#: shrink by ~0.08 each (the module docstring), so the fit then is ~0.01 standard deviations from its limit
#: (measured on 12 noisy horn1999 images from the truth: at most 0.012 from the fit to 1e-4, in 2–3 steps).
TOLERANCE_STD = 0.1
#: When the Jacobian is computed: at every step (Gauss–Newton), or once at the start (a chord method).
JACOBIAN_MODES = ("every", "once")
#: The largest rotation step (rad) taken as a step, not a divergence: a fit that starts near the optimum moves
#: by far less.
MAX_ROTATION_STEP_RAD = 0.2
#: The largest condition number of the column-scaled weighted Jacobian that is solved.
MAX_CONDITION = 1e10


@dataclass(frozen=True, eq=False)
class PhotometricFit:
    """The result of :func:`fit_pose_to_pixels`; falsy when the fit failed, then with its reason.

    Attributes
    ----------
    ok : bool
    reason : str
        Why the fit failed ("" when it converged).
    pose : Pose or None
        The fitted pose (None on failure).
    iterations : int
        Gauss–Newton steps taken.
    jacobians : int
        Jacobians computed (each 2·6 oracle images).
    chi2 : float or None
        ``Σ (y − μ)² / var`` over the fitted pixels at the last iterate before the final step (the fit stops
        when that step is under ``tolerance`` standard deviations, so the fitted pose is that close to it;
        evaluating at the fitted pose itself would cost one more Jacobian).
    pixels : int
        The pixels fitted (the window's, less the clipped ones).
    window : (x, y, w, h)
        The fitted window, pixels.
    covariance : ndarray, shape (6, 6), or None
        ``(Jᵀ Σ⁻¹ J)⁻¹`` with the Jacobian of the last iterate before the final step (as ``chi2``), over (ω rad,
        t mm): the bound of the image the fit saw.
    """

    ok: bool
    reason: str = ""
    pose: Pose | None = None
    iterations: int = 0
    jacobians: int = 0
    chi2: float | None = None
    pixels: int = 0
    window: tuple[int, int, int, int] = (0, 0, 0, 0)
    covariance: NDArray[np.float64] | None = field(default=None, repr=False)

    def __bool__(self) -> bool:
        return self.ok


def _psf_reach_px(sensor: SensorModel) -> int:
    """How far the PSF spreads a change, pixels (scipy truncates the Gaussian at 4 σ)."""
    return math.ceil(4.0 * float(sensor.blur_sigma_px))


def _moved(pose: Pose, step: NDArray[np.float64]) -> Pose:
    """``pose`` moved by ``step`` = (δω rad, δt mm): ``R ← exp([δω]×) R``, ``t ← t + δt``."""
    return Pose(matrix_from_rotation_vector(step[:3]) @ pose.R, pose.t + step[3:])


def _inside(inner: tuple[int, int, int, int], outer: tuple[int, int, int, int]) -> bool:
    x, y, w, h = inner
    X, Y, W, H = outer
    return X <= x and Y <= y and x + w <= X + W and y + h <= Y + H


def _failed(reason: str, iterations: int, jacobians: int, window: tuple[int, int, int, int]) -> PhotometricFit:
    return PhotometricFit(False, reason, iterations=iterations, jacobians=jacobians, window=window)


def fit_pose_to_pixels(
    raw_dn: NDArray,
    model: ImageModel,
    sensor: SensorModel,
    start: Pose,
    *,
    iterations: int = MAX_ITERATIONS,
    tolerance: float = TOLERANCE_STD,
    jacobian: str = "every",
    margin_px: int | None = None,
    start_jacobian: ImageJacobian | None = None,
) -> PhotometricFit:
    """The maximum-likelihood pose of the board in the raw image ``raw_dn`` (the module docstring).

    Parameters
    ----------
    raw_dn : ndarray, shape (H, W)
        The observed raw image, digital numbers (:attr:`checkerpose.render.sensor.SensorImages.raw`, or its
        expected value as floats), of the camera's size.
    model : ImageModel
        The camera (a pinhole), the board and the radiances the film sees; its pose is not used (the fit
        starts at ``start``).
    sensor : SensorModel
        The chain from radiance to raw DN, with noise (``full_well_e``).
    start : Pose
        Where the fit starts (e.g. a detector's corners' perspective pose); the fitted window is the board's
        image there.
    iterations : int
        Gauss–Newton steps at most.
    tolerance : float
        A step shorter than this many standard deviations (Mahalanobis length) is tiny.
    jacobian : {"every", "once"}
        Compute the Jacobian at every step (the maximum likelihood) or once at the start (faster, not the
        maximum likelihood: the module docstring).
    margin_px : int, optional
        Pixels around the board's image at ``start`` (default
        :func:`checkerpose.eval.photometric.window_margin_px`: the pixels the bound counts).
    start_jacobian : ImageJacobian, optional
        :func:`~checkerpose.render.image_jacobian.oracle_jacobian` of ``model`` at ``start`` over the pose
        parameters on the fit's window (``model.window(margin)`` at ``start``), when already computed — e.g. one
        for many fits from the same start: the same numbers the first step would compute, so the fit is the
        same. A window or parameters other than the fit's is a ValueError.

    Returns
    -------
    PhotometricFit
        Falsy with a reason when the fit failed.

    Raises
    ------
    ValueError
        A ``raw_dn`` that is not a finite image of the camera's size, a sensor without noise, a bad
        ``iterations``, ``tolerance``, ``jacobian`` or ``margin_px`` (the caller's mistakes, not a failed fit).
    """
    camera = model.camera
    observed = np.asarray(raw_dn, dtype=np.float64)
    if observed.shape != (camera.height, camera.width):
        raise ValueError(
            f"expected raw_dn of the camera's size {camera.height}×{camera.width} (rows × columns), found shape "
            f"{observed.shape}"
        )
    if not np.all(np.isfinite(observed)):
        raise ValueError("expected raw_dn to be finite, found NaN or inf")
    if sensor.full_well_e is None:
        raise ValueError("expected a sensor with noise (full_well_e) to weigh the pixels by, found none")
    if isinstance(iterations, bool) or int(iterations) != iterations or iterations < 1:
        raise ValueError(f"expected iterations to be a positive integer, found {iterations!r}")
    if not (isinstance(tolerance, (int, float)) and math.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"expected tolerance to be a positive number of standard deviations, found {tolerance!r}")
    if jacobian not in JACOBIAN_MODES:
        raise ValueError(f"expected jacobian in {list(JACOBIAN_MODES)}, found {jacobian!r}")
    margin = window_margin_px(sensor) if margin_px is None else margin_px
    if isinstance(margin, bool) or int(margin) != margin or margin < 0:
        raise ValueError(f"expected margin_px to be a non-negative integer, found {margin_px!r}")

    pose = start
    at = replace(model, pose=pose)
    try:
        window = at.window(int(margin))
    except ValueError as error:
        return _failed(f"the start pose cannot be drawn: {error}", 0, 0, (0, 0, 0, 0))
    x, y, w, h = window
    data = observed[y : y + h, x : x + w]
    used = (data > 0) & (data < sensor.max_dn)  # clipped pixels are not Gaussian about the mean
    pixels = int(used.sum())
    if pixels < len(POSE_PARAMETERS):
        return _failed(f"only {pixels} unclipped pixels in the window {window}", 0, 0, window)
    data = data[used]
    if start_jacobian is not None and (
        tuple(start_jacobian.window) != tuple(window) or tuple(start_jacobian.parameters) != POSE_PARAMETERS
    ):
        raise ValueError(
            f"expected start_jacobian on the fit's window {window} over {list(POSE_PARAMETERS)}, found window "
            f"{tuple(start_jacobian.window)} over {list(start_jacobian.parameters)}"
        )
    response = None  # ∂μ/∂θ on the used pixels, DN per rad | mm
    jacobians = 0
    information = None  # Jᵀ Σ⁻¹ J at the last Jacobian
    for step_count in range(1, int(iterations) + 1):
        try:
            fresh = response is None or jacobian == "every"
            if fresh:
                given = start_jacobian is not None and step_count == 1
                derivatives = start_jacobian if given else oracle_jacobian(at, POSE_PARAMETERS, window=window)
                radiance = derivatives.mean
                response = sensor.linear_response(derivatives.jacobian, camera, window)[used]
                jacobians += 1
            else:
                radiance = at.image(window)
        except ValueError as error:
            return _failed(
                f"the oracle cannot draw the board at step {step_count}: {error}", step_count, jacobians, window
            )
        mean = sensor.expected_raw(radiance, camera, window)[used]
        root_weight = 1.0 / np.sqrt(sensor.raw_variance(mean))
        weighted = response * root_weight[:, None]
        residual = (data - mean) * root_weight
        scale = np.linalg.norm(weighted, axis=0)
        if not np.all(scale > 0):
            return _failed(
                f"the image does not change with {[p for p, s in zip(POSE_PARAMETERS, scale) if not s > 0]} "
                f"(singular normal equations) at step {step_count}",
                step_count,
                jacobians,
                window,
            )
        solution, _, _, singular = np.linalg.lstsq(weighted / scale, residual, rcond=None)
        condition = singular[0] / singular[-1] if singular[-1] > 0 else math.inf
        if not condition < MAX_CONDITION:
            return _failed(
                f"singular normal equations at step {step_count} (condition {condition:.3g} of the scaled "
                "weighted Jacobian)",
                step_count,
                jacobians,
                window,
            )
        step = solution / scale
        length = float(np.linalg.norm((weighted / scale) @ solution))  # √(δᵀ I δ), standard deviations
        if not np.all(np.isfinite(step)) or np.linalg.norm(step[:3]) > MAX_ROTATION_STEP_RAD:
            return _failed(
                f"diverged at step {step_count}: a rotation step of {np.degrees(np.linalg.norm(step[:3])):.3g}°",
                step_count,
                jacobians,
                window,
            )
        if fresh:
            information = weighted.T @ weighted
        try:
            moved = _moved(pose, step)
            moved_window = replace(model, pose=moved).window(min(_psf_reach_px(sensor), int(margin)))
        except ValueError as error:
            return _failed(f"diverged at step {step_count}: {error}", step_count, jacobians, window)
        if not _inside(moved_window, window):
            return _failed(
                f"diverged at step {step_count}: the board's image {moved_window} left the fitted window {window}",
                step_count,
                jacobians,
                window,
            )
        tiny = length < tolerance
        if tiny:  # converged (with "every": the normal equations hold with the Jacobian at this pose)
            chi2 = float(residual @ residual)
            covariance = None if information is None else np.linalg.inv(information)
            return PhotometricFit(True, "", moved, step_count, jacobians, chi2, pixels, window, covariance)
        pose, at = moved, replace(model, pose=moved)
    return _failed(
        f"did not converge in {int(iterations)} steps (the last {length:.3g} standard deviations long)",
        int(iterations),
        jacobians,
        window,
    )
