"""A model fit of the blurred X-junction around each checker corner.

Around an inner corner ``c`` the board is two straight lines crossing, with
opposite quadrants of one brightness. Blurred by a Gaussian PSF of σ pixels
it is, per pixel centre ``x`` (u = x − c, n₁ and n₂ the lines' unit normals),

    I(x) = a + b · erf(n₁·u / (√2 σ)) · erf(n₂·u / (√2 σ)) + g · (x − x₀)

exactly for orthogonal lines and, for oblique ones, up to a term that is
point-symmetric about ``c`` (so it does not move ``c``). The linear ramp
``g`` absorbs the smooth far field — the board's margin and the background
next to the outer corners — which otherwise pulls the saddle of a blurred
image outwards (by more than a pixel at σ = 6 px on a 20 px spacing). The
nine parameters (c, the two line angles, log σ, a, b, g) are fitted by
Levenberg–Marquardt on a disc of pixels, all corners at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.special import erf

__all__ = ["XCornerFit", "fit_xcorners"]

_SQRT2 = np.sqrt(2.0)
_TWO_OVER_SQRT_PI = 2.0 / np.sqrt(np.pi)
#: The largest window radius, px: enough for a PSF of σ ≈ 6 px, and it bounds the cost.
MAX_RADIUS_PX = 12.0
_N_PARAMETERS = 9


@dataclass(frozen=True)
class XCornerFit:
    """Per-corner results of :func:`fit_xcorners` (K corners).

    Attributes
    ----------
    corners : (K, 2) fitted corner, px
    contrast : (K,) b: > 0 when the quadrant between the first direction and the second is dark
    sigma : (K,) fitted blur σ, px
    residual_rms : (K,) RMS of the fit residual, image units
    standard_error : (K,) √(trace of the corner's 2 × 2 covariance), px
    """

    corners: NDArray[np.float64]
    contrast: NDArray[np.float64]
    sigma: NDArray[np.float64]
    residual_rms: NDArray[np.float64]
    standard_error: NDArray[np.float64]


def _model(p: NDArray, offsets: NDArray) -> tuple[NDArray, NDArray]:
    """Model values (K, P) and Jacobian (K, P, 9) at parameters p (K, 9) on pixel offsets (P, 2)."""
    u = offsets[None] - p[:, None, 0:2]
    scale = _SQRT2 * np.exp(p[:, 4])[:, None]
    angle1, angle2 = p[:, 2:3], p[:, 3:4]
    normal1 = np.stack([-np.sin(angle1), np.cos(angle1)], -1)
    normal2 = np.stack([-np.sin(angle2), np.cos(angle2)], -1)
    t1, t2 = (u * normal1).sum(-1) / scale, (u * normal2).sum(-1) / scale
    e1, e2 = erf(t1), erf(t2)
    g1, g2 = _TWO_OVER_SQRT_PI * np.exp(-t1**2), _TWO_OVER_SQRT_PI * np.exp(-t2**2)
    shape = e1 * e2
    b = p[:, 6:7]
    values = p[:, 5:6] + b * shape + p[:, 7:8] * offsets[None, :, 0] + p[:, 8:9] * offsets[None, :, 1]
    jacobian = np.empty(values.shape + (_N_PARAMETERS,))
    for k in range(2):
        jacobian[..., k] = -b * (g1 * e2 * normal1[..., k] + e1 * g2 * normal2[..., k]) / scale
    jacobian[..., 2] = -b * g1 * e2 * (u[..., 0] * np.cos(angle1) + u[..., 1] * np.sin(angle1)) / scale
    jacobian[..., 3] = -b * e1 * g2 * (u[..., 0] * np.cos(angle2) + u[..., 1] * np.sin(angle2)) / scale
    jacobian[..., 4] = -b * (g1 * e2 * t1 + e1 * g2 * t2)
    jacobian[..., 5] = 1.0
    jacobian[..., 6] = shape
    jacobian[..., 7] = offsets[None, :, 0]
    jacobian[..., 8] = offsets[None, :, 1]
    return values, jacobian


def fit_xcorners(image: NDArray, corners: NDArray, directions: NDArray, radius: NDArray,
                 iterations: int = 15) -> XCornerFit:
    """Fit the blurred X-junction model around each corner.

    Parameters
    ----------
    image : (H, W) float grey image
    corners : (K, 2) starting corners, px (OpenCV convention: pixel centres at integers)
    directions : (K, 2, 2) the two grid directions at each corner (any length; row 0 along the
        target's x axis, row 1 along its y axis)
    radius : (K,) window radius, px (capped at :data:`MAX_RADIUS_PX`)
    iterations : int

    Returns
    -------
    XCornerFit
        Rows whose window holds fewer pixels than parameters are NaN.
    """
    image = np.asarray(image, dtype=np.float64)
    height, width = image.shape
    corners = np.asarray(corners, dtype=np.float64)
    radius = np.minimum(np.asarray(radius, dtype=np.float64), MAX_RADIUS_PX)
    reach = int(np.ceil(np.nanmax(radius)))
    oy, ox = np.mgrid[-reach:reach + 1, -reach:reach + 1]
    offsets = np.column_stack([ox.ravel(), oy.ravel()]).astype(np.float64)
    centre = np.rint(corners).astype(int)
    pixels = centre[:, None, :] + offsets[None].astype(int)
    inside = (pixels[..., 0] >= 0) & (pixels[..., 0] < width) & (pixels[..., 1] >= 0) & (pixels[..., 1] < height)
    weight = ((np.linalg.norm(offsets, axis=1)[None] <= radius[:, None]) & inside).astype(np.float64)
    observed = image[np.clip(pixels[..., 1], 0, height - 1), np.clip(pixels[..., 0], 0, width - 1)]
    count = weight.sum(axis=1)
    p = np.zeros((len(corners), _N_PARAMETERS))
    p[:, 0:2] = corners - centre
    p[:, 2:4] = np.arctan2(directions[..., 1], directions[..., 0])
    p[:, 5] = (observed * weight).sum(1) / np.maximum(count, 1)
    # starting contrast: linear least squares with the starting geometry (σ = 1 px)
    _, jacobian = _model(p, offsets)
    shape = jacobian[..., 6]
    centred = (shape - (shape * weight).sum(1, keepdims=True) / np.maximum(count, 1)[:, None]) * weight
    p[:, 6] = (centred * observed).sum(1) / np.maximum((centred * shape).sum(1), 1e-12)
    values, jacobian = _model(p, offsets)
    cost = (((observed - values) * weight) ** 2).sum(1)
    damping = np.full(len(corners), 1e-3)
    log_sigma_bounds = (np.log(0.2), np.log(np.maximum(radius / 2.0, 0.3)))
    for _ in range(iterations):
        weighted = (jacobian * weight[..., None]).transpose(0, 2, 1)
        normal = np.matmul(weighted, jacobian)
        gradient = np.matmul(weighted, (observed - values)[..., None])[..., 0]
        diagonal = np.einsum("kii->ki", normal)
        damped = normal + damping[:, None, None] * (np.eye(_N_PARAMETERS)[None] * (diagonal[:, :, None] + 1e-12))
        step = np.linalg.solve(damped, gradient[..., None])[..., 0]
        trial = p + step
        trial[:, 4] = np.clip(trial[:, 4], *log_sigma_bounds)
        trial_values, trial_jacobian = _model(trial, offsets)
        trial_cost = (((observed - trial_values) * weight) ** 2).sum(1)
        better = trial_cost < cost
        p[better], values[better], jacobian[better], cost[better] = (
            trial[better], trial_values[better], trial_jacobian[better], trial_cost[better])
        damping = np.where(better, damping * 0.3, damping * 10.0)
        if np.all(np.abs(step[:, 0:2]).max(axis=1) < 1e-4):
            break
    weighted = (jacobian * weight[..., None]).transpose(0, 2, 1)
    normal = np.matmul(weighted, jacobian)
    variance = cost / np.maximum(count - _N_PARAMETERS, 1)
    covariance = np.linalg.pinv(normal) * variance[:, None, None]
    standard_error = np.sqrt(np.maximum(covariance[:, 0, 0] + covariance[:, 1, 1], 0.0))
    fitted = centre + p[:, 0:2]
    unusable = count <= _N_PARAMETERS
    fitted[unusable] = np.nan
    return XCornerFit(fitted, np.where(unusable, np.nan, p[:, 6]), np.exp(p[:, 4]),
                      np.sqrt(variance), np.where(unusable, np.nan, standard_error))
