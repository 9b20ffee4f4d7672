"""The Cramér–Rao lower bound on the pose from image points with Gaussian noise.

With independent Gaussian noise of σ pixels on each image coordinate, the
Fisher information of the pose parameters (ω, t) is JᵀJ/σ², J the analytic
Jacobian of the projections at the true pose
(:func:`checkerpose.projection.pose_jacobian`); no unbiased estimator has a
smaller covariance than C = σ²(JᵀJ)⁻¹. The expected mean attitude error of
an efficient estimator is E‖ω‖ for ω ~ N(0, C_ωω), found by sampling.

With lens distortion the noise is in the distorted pixels of the photograph, and J is the
Jacobian of the distorted projection ``K · distort(x/z, y/z)``: ``pose_jacobian`` chains the lens
model's 2 × 2 Jacobian at each point (the camera's ``distortion`` and ``model``), so the bound is
that of the distorted camera — the one the perspective method's distortion-aware refinement
attains (:mod:`checkerpose.estimate._distortion`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from checkerpose import Camera, Pose
from checkerpose.projection import pose_jacobian

__all__ = ["CramerRaoBound", "cramer_rao_bound", "expected_norm"]

#: The σ (pixels) a bound is computed for: the range Monte Carlo configs and ``--sigma`` accept.
MIN_SIGMA_PX, MAX_SIGMA_PX = 1e-9, 1e3

#: Samples (fixed seed) for the expected mean errors: ~0.1 % relative precision.
SAMPLES = 400_000


@dataclass(frozen=True)
class CramerRaoBound:
    """The bound for one configuration.

    Attributes
    ----------
    covariance : ndarray, shape (6, 6)
        σ²(JᵀJ)⁻¹ over (ω rad, t mm).
    rotation_std_deg : ndarray, shape (3,)
        Standard deviations of the rotation about the camera x, y, z axes, degrees.
    translation_std_mm : ndarray, shape (3,)
    mean_attitude_error_deg : float
        E[δθ] of an efficient estimator, degrees.
    mean_translation_error_mm : float
        E‖δt‖ of an efficient estimator, mm.
    sigma_px : float
    """

    covariance: NDArray[np.float64]
    rotation_std_deg: NDArray[np.float64]
    translation_std_mm: NDArray[np.float64]
    mean_attitude_error_deg: float
    mean_translation_error_mm: float
    sigma_px: float

    def efficiency(self, mean_attitude_error_deg: float) -> float:
        """Mean attitude error relative to the bound (1 is efficient).

        Raises
        ------
        ValueError
            If the bound is not a positive finite number (it is, for every σ :func:`cramer_rao_bound` accepts).
        """
        if not (np.isfinite(self.mean_attitude_error_deg) and self.mean_attitude_error_deg > 0):
            raise ValueError(f"expected a positive finite bound, found {self.mean_attitude_error_deg!r}")
        return float(mean_attitude_error_deg / self.mean_attitude_error_deg)

    def to_dict(self) -> dict:
        return {
            "sigma_px": self.sigma_px,
            "mean_attitude_error_deg": self.mean_attitude_error_deg,
            "mean_translation_error_mm": self.mean_translation_error_mm,
            "rotation_std_deg": self.rotation_std_deg.tolist(),
            "translation_std_mm": self.translation_std_mm.tolist(),
        }


def expected_norm(covariance: NDArray[np.float64], seed: int, samples: int = SAMPLES) -> float:
    """E‖x‖ for x ~ N(0, covariance), by sampling with a fixed seed."""
    eigenvalues, eigenvectors = np.linalg.eigh(covariance)
    standard = np.random.default_rng(seed).standard_normal((samples, len(covariance)))
    samples = (standard * np.sqrt(np.clip(eigenvalues, 0.0, None))) @ eigenvectors.T
    return float(np.mean(np.linalg.norm(samples, axis=1)))


def cramer_rao_bound(
    object_points: ArrayLike, pose: Pose, camera: Camera, sigma_px: float, seed: int = 0, samples: int = SAMPLES
) -> CramerRaoBound:
    """The CRLB of a configuration.

    Parameters
    ----------
    object_points : array_like, shape (N, 2) or (N, 3)
        Target points, mm; N ≥ 3.
    pose : Pose
        The true pose.
    camera : Camera
        With or without lens distortion (σ is then per coordinate of the distorted pixels).
    sigma_px : float
        Standard deviation of the image noise per coordinate, pixels, in [:data:`MIN_SIGMA_PX`, :data:`MAX_SIGMA_PX`].
    seed : int
        Seed of the sampling of the expected mean errors.
    samples : int
        Draws for the expected mean errors (relative precision ≈ 0.5/√samples).

    Raises
    ------
    ValueError
        If σ is outside [:data:`MIN_SIGMA_PX`, :data:`MAX_SIGMA_PX`], or the configuration does not determine the pose
        (singular Fisher information).
    """
    if not (MIN_SIGMA_PX <= sigma_px <= MAX_SIGMA_PX):  # also refuses NaN
        raise ValueError(f"expected sigma_px in [{MIN_SIGMA_PX:g}, {MAX_SIGMA_PX:g}] px, found {sigma_px!r}")
    J = pose_jacobian(object_points, pose, camera)
    information = J.T @ J
    condition = np.linalg.cond(information)
    if not condition < 1e14:
        raise ValueError(
            f"expected a configuration that determines the pose, found Fisher information of condition {condition:.3g}"
        )
    # The bound at σ = 1 px, then scaled: covariance by σ², standard deviations and mean errors by σ
    # (E‖σx‖ = σ E‖x‖), so no σ in range underflows the sampling or overflows σ².
    unit = np.linalg.inv(information)
    sigma = float(sigma_px)
    return CramerRaoBound(
        covariance=sigma**2 * unit,
        rotation_std_deg=sigma * np.degrees(np.sqrt(np.diag(unit)[:3])),
        translation_std_mm=sigma * np.sqrt(np.diag(unit)[3:]),
        mean_attitude_error_deg=sigma * float(np.degrees(expected_norm(unit[:3, :3], seed, samples))),
        mean_translation_error_mm=sigma * expected_norm(unit[3:, 3:], seed + 1, samples),
        sigma_px=sigma,
    )
