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
Levenberg–Marquardt on a disc of pixels, each corner on its own: a compiled kernel accumulates
every corner's normal equations (JᵀJ, Jᵀr) in one pass over its pixels, without forming the
Jacobian, and corners leave the iteration as they converge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = ["XCornerFit", "fit_xcorners"]

_SQRT2 = math.sqrt(2.0)
_TWO_OVER_SQRT_PI = 2.0 / math.sqrt(math.pi)
#: The largest window radius, px: enough for a PSF of σ ≈ 6 px, and it bounds the cost.
MAX_RADIUS_PX = 12.0
_N_PARAMETERS = 9
#: Beyond this many √2 σ from a line, erf is ±1 and exp(−t²) below 10⁻¹⁵ in double precision
#: (erfc(6) ≈ 2·10⁻¹⁷): the pixel's model needs neither (:func:`_normal_equations`).
_PLATEAU = 6.0
#: A corner whose accepted Levenberg–Marquardt step moves it by less than this (px, each axis) has converged.
STEP_TOLERANCE_PX = 1e-3
#: The damping λ (relative to JᵀJ's diagonal) of the first step; ×0.3 after a step that lowers the
#: cost, ×10 after one that does not.
INITIAL_DAMPING = 1e-3
#: A small accepted step counts as convergence only at a damping up to this: the step is then within
#: about a factor 1/(1 + λ) of the Gauss–Newton step, not one shrunk by rejections.
CONVERGED_DAMPING = 1.0
#: A damping beyond this (eight rejections in a row from :data:`CONVERGED_DAMPING`) is a stalled fit:
#: no step lowers the cost, and the corner leaves the iteration unconverged.
MAX_DAMPING = 1e8


@dataclass(frozen=True)
class XCornerFit:
    """Per-corner results of :func:`fit_xcorners` (K corners).

    Attributes
    ----------
    corners : (K, 2) fitted corner, px
    contrast : (K,) b: > 0 when the quadrant between the first direction and the second is dark
    sigma : (K,) fitted blur σ, px
    residual_rms : (K,) RMS of the fit residual, image units
    iterations : (K,) Levenberg–Marquardt steps taken
    converged : (K,) bool, an accepted step (one that lowered the cost) at a damping of at most
        :data:`CONVERGED_DAMPING` moved the corner by less than the tolerance
    covariance : (K, 2, 2) the corner's covariance, px²: the residual variance times the corner block of
        (JᵀJ)⁻¹ at the fit (Gauss–Newton; white noise assumed)
    parameters : (K, 9) the fitted model in image pixels: corner x, y, the two lines' angles (rad),
        log σ, a, b, g_x, g_y of ``a + b · erf · erf + g · x`` (x in image pixels)
    """

    corners: NDArray[np.float64]
    contrast: NDArray[np.float64]
    sigma: NDArray[np.float64]
    residual_rms: NDArray[np.float64]
    iterations: NDArray[np.int64]
    converged: NDArray[np.bool_]
    covariance: NDArray[np.float64]
    parameters: NDArray[np.float64]


def _absolute(p: NDArray, centre: NDArray) -> NDArray:
    """Parameters about window centres (K, 2) → in image pixels: the corner, and the offset a at pixel (0, 0)."""
    out = p.copy()
    out[:, 0:2] += centre
    out[:, 5] -= p[:, 7] * centre[:, 0] + p[:, 8] * centre[:, 1]
    return out


def _relative(parameters: NDArray, centre: NDArray) -> NDArray:
    """The inverse of :func:`_absolute`."""
    p = parameters.copy()
    p[:, 0:2] -= centre
    p[:, 5] += parameters[:, 7] * centre[:, 0] + parameters[:, 8] * centre[:, 1]
    return p


@njit(cache=True)
def _normal_equations(p, offsets, observed, inside, count, active, normal, gradient, cost):
    """Each active corner's JᵀJ (K, 9, 9), Jᵀr (K, 9) and Σr² (K,) at parameters p (K, 9), in place.

    ``offsets`` (P, 2) are sorted by distance from the window centre; corner k uses the first
    ``count[k]`` of them, where ``inside[k]`` (the pixel lies in the image). A pixel farther than
    :data:`_PLATEAU` (in units of √2 σ) from both lines lies where erf is ±1 and its derivative 0 in
    double precision: its model is a ± b + g·x, and only the linear parameters' block is accumulated
    (the same sums, without the two erf and two exp).
    """
    jac = np.empty(9)
    for k in range(p.shape[0]):
        if not active[k]:
            continue
        cx, cy, angle1, angle2 = p[k, 0], p[k, 1], p[k, 2], p[k, 3]
        scale = _SQRT2 * math.exp(p[k, 4])
        a, b, gx, gy = p[k, 5], p[k, 6], p[k, 7], p[k, 8]
        c1, s1, c2, s2 = math.cos(angle1), math.sin(angle1), math.cos(angle2), math.sin(angle2)
        for i in range(9):
            gradient[k, i] = 0.0
            for j in range(9):
                normal[k, i, j] = 0.0
        total = 0.0
        for q in range(count[k]):
            if not inside[k, q]:
                continue
            x, y = offsets[q, 0], offsets[q, 1]
            ux, uy = x - cx, y - cy
            t1 = (-s1 * ux + c1 * uy) / scale
            t2 = (-s2 * ux + c2 * uy) / scale
            if abs(t1) > _PLATEAU and abs(t2) > _PLATEAU:
                shape = 1.0 if (t1 > 0.0) == (t2 > 0.0) else -1.0
                residual = observed[k, q] - (a + b * shape + gx * x + gy * y)
                jac[5], jac[6], jac[7], jac[8] = 1.0, shape, x, y
                for i in range(5, 9):
                    gradient[k, i] += jac[i] * residual
                    for j in range(5, i + 1):
                        normal[k, i, j] += jac[i] * jac[j]
                total += residual * residual
                continue
            e1, e2 = math.erf(t1), math.erf(t2)
            g1 = _TWO_OVER_SQRT_PI * math.exp(-t1 * t1)
            g2 = _TWO_OVER_SQRT_PI * math.exp(-t2 * t2)
            shape = e1 * e2
            residual = observed[k, q] - (a + b * shape + gx * x + gy * y)
            d1, d2 = g1 * e2, e1 * g2
            jac[0] = -b * (d1 * -s1 + d2 * -s2) / scale
            jac[1] = -b * (d1 * c1 + d2 * c2) / scale
            jac[2] = -b * d1 * (ux * c1 + uy * s1) / scale
            jac[3] = -b * d2 * (ux * c2 + uy * s2) / scale
            jac[4] = -b * (d1 * t1 + d2 * t2)
            jac[5] = 1.0
            jac[6] = shape
            jac[7] = x
            jac[8] = y
            for i in range(9):
                gradient[k, i] += jac[i] * residual
                for j in range(i + 1):
                    normal[k, i, j] += jac[i] * jac[j]
            total += residual * residual
        for i in range(9):
            for j in range(i):
                normal[k, j, i] = normal[k, i, j]
        cost[k] = total


def fit_xcorners(
    image: NDArray,
    corners: NDArray,
    directions: NDArray,
    radius: NDArray,
    iterations: int = 15,
    max_radius: float = MAX_RADIUS_PX,
    tolerance: float = STEP_TOLERANCE_PX,
    start: NDArray | None = None,
) -> XCornerFit:
    """Fit the blurred X-junction model around each corner.

    Parameters
    ----------
    image : (H, W) float grey image
    corners : (K, 2) starting corners, px (OpenCV convention: pixel centres at integers)
    directions : (K, 2, 2) the two grid directions at each corner (any length; row 0 along the
        target's x axis, row 1 along its y axis)
    radius : (K,) window radius, px (capped at ``max_radius``)
    iterations : int
        The most Levenberg–Marquardt steps per corner; a corner stops earlier once an accepted step
        moves it by less than ``tolerance`` (converged) or its damping passes :data:`MAX_DAMPING`
        (stalled: not converged).
    max_radius : float
        The largest window radius, px (:data:`MAX_RADIUS_PX` by default: it bounds the cost).
    tolerance : float
        An accepted step that moves the corner by less than this (px, each axis) ends its iteration
        (:data:`STEP_TOLERANCE_PX` by default).
    start : (K, 9), optional
        An earlier fit's :attr:`XCornerFit.parameters` to start from (its corner, lines, blur and
        linear terms; ``corners`` then only places the window). Default: the corners and directions
        given, σ = 1 px, and the linear terms fitted to them.

    Returns
    -------
    XCornerFit
        Rows whose window holds fewer pixels than parameters are NaN.
    """
    image = np.asarray(image, dtype=np.float64)
    height, width = image.shape
    corners = np.asarray(corners, dtype=np.float64).reshape(-1, 2)
    n = len(corners)
    if n == 0:
        empty = np.empty(0)
        return XCornerFit(
            np.empty((0, 2)),
            empty,
            empty,
            empty,
            np.empty(0, int),
            np.empty(0, bool),
            np.empty((0, 2, 2)),
            np.empty((0, _N_PARAMETERS)),
        )
    radius = np.minimum(np.asarray(radius, dtype=np.float64), max_radius)
    reach = int(np.ceil(np.nanmax(radius)))
    oy, ox = np.mgrid[-reach : reach + 1, -reach : reach + 1]
    offsets = np.column_stack([ox.ravel(), oy.ravel()]).astype(np.float64)
    distance = np.hypot(offsets[:, 0], offsets[:, 1])
    order = np.argsort(distance, kind="stable")
    offsets, distance = offsets[order], distance[order]
    window = np.searchsorted(distance, radius, side="right")  # pixels of each corner's disc
    centre = np.rint(corners).astype(int)
    pixels = centre[:, None, :] + offsets[None].astype(int)
    inside = (pixels[..., 0] >= 0) & (pixels[..., 0] < width) & (pixels[..., 1] >= 0) & (pixels[..., 1] < height)
    in_disc = np.arange(len(offsets))[None] < window[:, None]
    count = (inside & in_disc).sum(axis=1)
    observed = image[np.clip(pixels[..., 1], 0, height - 1), np.clip(pixels[..., 0], 0, width - 1)]
    normal, gradient, cost = np.zeros((n, 9, 9)), np.zeros((n, 9)), np.zeros(n)
    usable = count > _N_PARAMETERS
    if start is None:
        p = np.zeros((n, _N_PARAMETERS))
        p[:, 0:2] = corners - centre
        p[:, 2:4] = np.arctan2(directions[..., 1], directions[..., 0])
        # the linear parameters (a, b, g) by linear least squares at the starting geometry (σ = 1 px):
        # with them zero the residual is the image itself
        _normal_equations(p, offsets, observed, inside, window, usable, normal, gradient, cost)
        linear = np.linalg.solve(normal[usable][:, 5:, 5:] + 1e-12 * np.eye(4), gradient[usable][:, 5:, None])[..., 0]
        p[np.flatnonzero(usable)[:, None], np.arange(5, 9)[None]] = linear
    else:
        p = _relative(np.asarray(start, dtype=np.float64), centre)
        usable &= np.all(np.isfinite(p), axis=1)
    _normal_equations(p, offsets, observed, inside, window, usable, normal, gradient, cost)
    damping = np.full(n, INITIAL_DAMPING)
    log_sigma_bounds = (np.log(0.2), np.log(np.maximum(radius / 2.0, 0.3)))
    active = usable.copy()
    trial = p.copy()
    trial_normal, trial_gradient, trial_cost = normal.copy(), gradient.copy(), cost.copy()
    eye = np.eye(_N_PARAMETERS)
    steps = np.zeros(n, int)
    converged = np.zeros(n, bool)
    for _ in range(iterations):
        rows = np.flatnonzero(active)
        if len(rows) == 0:
            break
        diagonal = np.einsum("kii->ki", normal[rows])
        damped = normal[rows] + damping[rows, None, None] * (eye[None] * (diagonal[:, :, None] + 1e-12))
        step = np.linalg.solve(damped, gradient[rows][..., None])[..., 0]
        steps[rows] += 1
        trial[rows] = p[rows] + step
        trial[rows, 4] = np.clip(trial[rows, 4], log_sigma_bounds[0], log_sigma_bounds[1][rows])
        _normal_equations(trial, offsets, observed, inside, window, active, trial_normal, trial_gradient, trial_cost)
        better = np.zeros(n, bool)
        better[rows] = trial_cost[rows] < cost[rows]
        p[better], normal[better], gradient[better], cost[better] = (
            trial[better],
            trial_normal[better],
            trial_gradient[better],
            trial_cost[better],
        )
        # converged: a step that lowered the cost, moved the corner by less than the tolerance, and was
        # not shrunk by the damping (a rejected step says nothing: after rejections every step is small)
        small = np.abs(step[:, 0:2]).max(axis=1) < tolerance
        done = rows[better[rows] & small & (damping[rows] <= CONVERGED_DAMPING)]
        active[done], converged[done] = False, True
        damping[rows] = np.where(better[rows], damping[rows] * 0.3, damping[rows] * 10.0)
        active[rows[damping[rows] > MAX_DAMPING]] = False  # stalled: no step lowers the cost
    fitted = centre + p[:, 0:2]
    fitted[~usable] = np.nan
    residual_rms = np.sqrt(cost / np.maximum(count - _N_PARAMETERS, 1))
    covariance = np.full((n, 2, 2), np.nan)
    # normal holds JᵀJ at the accepted parameters: cov(c) = s² [(JᵀJ)⁻¹]₀:₂,₀:₂ (Gauss–Newton)
    rows = np.flatnonzero(usable)
    inverse = np.linalg.pinv(normal[rows], hermitian=True)[:, 0:2, 0:2]
    covariance[rows] = residual_rms[rows, None, None] ** 2 * inverse
    parameters = _absolute(p, centre)
    parameters[~usable] = np.nan
    return XCornerFit(
        fitted,
        np.where(usable, p[:, 6], np.nan),
        np.where(usable, np.exp(p[:, 4]), np.nan),
        np.where(usable, residual_rms, np.nan),
        steps,
        converged & usable,
        covariance,
        parameters,
    )
