"""OpenCV's lens distortion models as pure functions on normalised image coordinates.

Normalised coordinates are ``(x, y) = (X / Z, Y / Z)`` in the camera frame (OpenCV's: x right, y down);
pixels are ``u = fx · x + cx``. Two models, as OpenCV writes them:

* ``"opencv"`` (``cv2.projectPoints``): coefficients ``k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3, s4[, τx,
  τy]]]]`` (4, 5, 8, 12 or 14 of them; missing ones are zero). The last two tilt the sensor (Scheimpflug):
  the distorted point goes through OpenCV's ``computeTiltProjectionMatrix(τx, τy)`` homography, angles in
  radians.
* ``"fisheye"`` (``cv2.fisheye.projectPoints``, Kannala–Brandt): ``k1, k2, k3, k4``.

``undistort`` inverts either by Newton's method with the analytic Jacobian, to a residual of at most
``TOLERANCE`` = 1e-12 in normalised units (1e-9 px at f = 1000 px); a point where Newton does not converge,
or where the map is not locally invertible (Jacobian determinant ≤ 0), comes back NaN and flagged.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["MODELS", "TOLERANCE", "check_invertible", "coefficients", "distort", "distort_with_jacobian", "undistort"]

#: Newton's stopping residual |distort(x) - x_d|, normalised units (1e-9 px at f = 1000 px).
TOLERANCE = 1e-12
#: Newton steps allowed before a point is declared not converged.
MAX_STEPS = 100
#: Points on the ray from the centre to each root where det J (fisheye: dθ_d/dθ) must be > 0.
RAY_SAMPLES = 32
# points evaluated per call of the model in the principal-branch check (memory: ~100 bytes each)
_SAMPLES_PER_CALL = 1 << 18
_COUNTS = {"opencv": (4, 5, 8, 12, 14), "fisheye": (4,)}
#: The lens models, by name: OpenCV's rational/thin-prism model and OpenCV's fisheye (Kannala–Brandt).
MODELS = tuple(_COUNTS)


def _coefficients(coefficients: Sequence[float] | ArrayLike, model: str) -> NDArray[np.float64]:
    """Validate and return the coefficients padded to 12 (opencv) or 4 (fisheye)."""
    if model not in _COUNTS:
        raise ValueError(f"expected a distortion model in {sorted(_COUNTS)}, found {model!r}")
    c = np.asarray(coefficients, dtype=np.float64).ravel()
    if c.size not in _COUNTS[model]:
        raise ValueError(
            f"expected {' or '.join(map(str, _COUNTS[model]))} {model} distortion coefficients, found {c.size}"
        )
    if not np.all(np.isfinite(c)):
        raise ValueError(f"expected finite distortion coefficients, found {c.tolist()}")
    return np.pad(c, (0, 14 - c.size)) if model == "opencv" else c


def coefficients(values: Sequence[float] | ArrayLike, model: str) -> tuple[float, ...]:
    """Validated coefficients as given (not padded): 4, 5, 8, 12 or 14 for ``"opencv"``, 4 for ``"fisheye"``.

    Raises
    ------
    ValueError
        An unknown model, a count the model does not take, or a value that is not finite; the message says
        what was expected and what was found.
    """
    checked = _coefficients(values, model)
    return tuple(float(v) for v in checked[: np.asarray(values, dtype=np.float64).size])


def _points(xy: ArrayLike) -> NDArray[np.float64]:
    p = np.asarray(xy, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"expected points of shape (N, 2), found {p.shape}")
    return p


def tilt_matrix(tau_x: float, tau_y: float) -> NDArray[np.float64]:
    """OpenCV's ``computeTiltProjectionMatrix``: the 3 × 3 homography of a sensor tilted by τx, τy (radians).

    ``R = R_y(τy) · R_x(τx)`` and ``H = [[R₂₂, 0, −R₀₂], [0, R₂₂, −R₁₂], [0, 0, 1]] · R``: the distorted point
    ``(x, y, 1)`` maps to ``H (x, y, 1)ᵀ``, divided by its third component.
    """
    cx, sx, cy, sy = np.cos(tau_x), np.sin(tau_x), np.cos(tau_y), np.sin(tau_y)
    rot_x = np.array([[1.0, 0.0, 0.0], [0.0, cx, sx], [0.0, -sx, cx]])
    rot_y = np.array([[cy, 0.0, -sy], [0.0, 1.0, 0.0], [sy, 0.0, cy]])
    rot = rot_y @ rot_x
    projection = np.array([[rot[2, 2], 0.0, -rot[0, 2]], [0.0, rot[2, 2], -rot[1, 2]], [0.0, 0.0, 1.0]])
    return projection @ rot


def _homography(p: NDArray[np.float64], h: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(N, 2)`` points through the homography ``h`` and its 2 × 2 Jacobian (N, 2, 2)."""
    x, y = p[:, 0], p[:, 1]
    num_x, num_y = h[0, 0] * x + h[0, 1] * y + h[0, 2], h[1, 0] * x + h[1, 1] * y + h[1, 2]
    w = h[2, 0] * x + h[2, 1] * y + h[2, 2]
    u, v = num_x / w, num_y / w
    jac = np.empty((len(p), 2, 2))
    jac[:, 0, 0], jac[:, 0, 1] = (h[0, 0] - u * h[2, 0]) / w, (h[0, 1] - u * h[2, 1]) / w
    jac[:, 1, 0], jac[:, 1, 1] = (h[1, 0] - v * h[2, 0]) / w, (h[1, 1] - v * h[2, 1]) / w
    return np.column_stack([u, v]), jac


def _opencv(p: NDArray[np.float64], c: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """OpenCV's model and its 2 × 2 Jacobian: (N, 2) ideal → (N, 2) distorted, (N, 2, 2)."""
    distorted, jac = _opencv_untilted(p, c)
    if c[12] == 0.0 and c[13] == 0.0:
        return distorted, jac
    tilted, tilt_jac = _homography(distorted, tilt_matrix(c[12], c[13]))
    return tilted, tilt_jac @ jac


def _opencv_untilted(p: NDArray[np.float64], c: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The radial, tangential and thin-prism part of OpenCV's model (coefficients 0–11) and its Jacobian."""
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = c[:12].tolist()  # Python floats: cheaper scalar arithmetic
    x, y = p[:, 0], p[:, 1]
    r2 = x * x + y * y
    # radial factor R = (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶), and dR/d(r²)
    a, b = 1 + r2 * (k1 + r2 * (k2 + r2 * k3)), 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
    da, db = k1 + r2 * (2 * k2 + 3 * k3 * r2), k4 + r2 * (2 * k5 + 3 * k6 * r2)
    radial, dradial = a / b, (da * b - a * db) / (b * b)
    # x_d = x R + 2 p1 x y + p2 (r² + 2x²) + s1 r² + s2 r⁴
    # y_d = y R + p1 (r² + 2y²) + 2 p2 x y + s3 r² + s4 r⁴
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + r2 * (s1 + s2 * r2)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + r2 * (s3 + s4 * r2)
    # ∂/∂x and ∂/∂y, with ∂r²/∂x = 2x, ∂r²/∂y = 2y
    sx, sy = s1 + 2 * s2 * r2, s3 + 2 * s4 * r2
    jac = np.empty((len(p), 2, 2))
    jac[:, 0, 0] = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x + 2 * x * sx
    jac[:, 0, 1] = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y + 2 * y * sx
    jac[:, 1, 0] = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y + 2 * x * sy
    jac[:, 1, 1] = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x + 2 * y * sy
    return np.column_stack([xd, yd]), jac


def _theta_d(theta: NDArray[np.float64], c: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Kannala–Brandt θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸) and dθ_d/dθ."""
    k1, k2, k3, k4 = c
    t2 = theta * theta
    value = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    slope = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
    return value, slope


def distort(xy: ArrayLike, coefficients: Sequence[float] | ArrayLike, model: str = "opencv") -> NDArray[np.float64]:
    """Map ideal normalised points to distorted normalised points, as ``cv2.projectPoints`` does.

    Parameters
    ----------
    xy : array_like, shape (N, 2)
        Ideal (pinhole) normalised coordinates ``(X / Z, Y / Z)``, dimensionless.
    coefficients : sequence of float
        ``"opencv"``: 4, 5, 8, 12 or 14 coefficients in OpenCV's order; ``"fisheye"``: k1–k4.
    model : {"opencv", "fisheye"}

    Returns
    -------
    ndarray, shape (N, 2)
        Distorted normalised coordinates (pixels are ``fx · x + cx``).
    """
    c, p = _coefficients(coefficients, model), _points(xy)
    if model == "opencv":
        return _opencv(p, c)[0]
    return p * _fisheye_scale(p, c)[0][:, None]


def _fisheye_scale(
    p: NDArray[np.float64], c: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Fisheye ``x_d = s(r) x`` with θ = atan r, s = θ_d(θ)/r (→ 1 as r → 0): s, r, θ_d and dθ_d/dθ, each (N,)."""
    r = np.hypot(p[:, 0], p[:, 1])
    value, slope = _theta_d(np.arctan(r), c)
    scale = np.divide(value, r, out=np.ones_like(r), where=r > 0)
    return scale, r, value, slope


def distort_with_jacobian(
    xy: ArrayLike, coefficients: Sequence[float] | ArrayLike, model: str = "opencv"
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """`distort` and its Jacobian ``∂(x_d, y_d)/∂(x, y)``.

    Parameters
    ----------
    xy : array_like, shape (N, 2)
        Ideal normalised coordinates, dimensionless.
    coefficients : sequence of float
        As for `distort`.
    model : {"opencv", "fisheye"}

    Returns
    -------
    distorted : ndarray, shape (N, 2)
    jacobian : ndarray, shape (N, 2, 2)
        ``jacobian[i, a, b] = ∂x_d[i, a] / ∂x[i, b]``.
    """
    c, p = _coefficients(coefficients, model), _points(xy)
    if model == "opencv":
        return _opencv(p, c)
    # fisheye: x_d = s(r) x with s = θ_d(atan r) / r; ∂x_d/∂x = s I + s'(r) x xᵀ / r
    scale, r, value, slope = _fisheye_scale(p, c)
    safe = np.where(r > 0, r, 1.0)
    # s'(r) = (θ_d'(θ) r / (1 + r²) − θ_d) / r²; s'(r) / r → 0 as r → 0 (s is even in r)
    ds_over_r = np.where(r > 1e-8, (slope * r / (1 + r * r) - value) / safe**3, 0.0)
    jac = scale[:, None, None] * np.eye(2) + ds_over_r[:, None, None] * p[:, :, None] * p[:, None, :]
    return p * scale[:, None], jac


def undistort(
    xy_distorted: ArrayLike, coefficients: Sequence[float] | ArrayLike, model: str = "opencv"
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Invert `distort` by Newton's method with the analytic Jacobian.

    Parameters
    ----------
    xy_distorted : array_like, shape (N, 2)
        Distorted normalised coordinates, dimensionless.
    coefficients : sequence of float
        As for `distort`.
    model : {"opencv", "fisheye"}

    Returns
    -------
    xy : ndarray, shape (N, 2)
        Ideal normalised coordinates with ``|distort(xy) - xy_distorted| ≤ TOLERANCE`` (1e-12, i.e. 1e-9 px at
        f = 1000 px); NaN where ``ok`` is False.
    ok : ndarray of bool, shape (N,)
        False where Newton did not converge within ``MAX_STEPS``, or the root is not on the principal branch:
        the Jacobian determinant (fisheye: dθ_d/dθ) is ≤ 0 at one of ``RAY_SAMPLES`` points on the ray from
        the centre to it (so a root beyond a fold is never returned).
    """
    c, target = _coefficients(coefficients, model), _points(xy_distorted)
    if model == "fisheye":
        return _undistort_fisheye(target, c)
    if c[12] != 0.0 or c[13] != 0.0:  # a tilted sensor: undo its homography in closed form, then Newton
        target = _homography(target, np.linalg.inv(tilt_matrix(c[12], c[13])))[0]
        c = np.concatenate([c[:12], [0.0, 0.0]])
    x = target.copy()
    polished = np.zeros(len(x), dtype=bool)  # reached TOLERANCE and took one more step (to ~1e-16)
    for _ in range(MAX_STEPS + 1):
        value, jac = _opencv(x, c)
        residual = value - target
        if np.all(polished | ~np.isfinite(residual).all(axis=1)):
            break
        # Newton: x ← x − J⁻¹ (distort(x) − x_d), the 2 × 2 inverse written out
        det = jac[:, 0, 0] * jac[:, 1, 1] - jac[:, 0, 1] * jac[:, 1, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            dx = (jac[:, 1, 1] * residual[:, 0] - jac[:, 0, 1] * residual[:, 1]) / det
            dy = (jac[:, 0, 0] * residual[:, 1] - jac[:, 1, 0] * residual[:, 0]) / det
        x = x - np.where(polished[:, None], 0.0, np.column_stack([dx, dy]))
        polished |= np.max(np.abs(residual), axis=1) <= TOLERANCE
    ok = np.max(np.abs(_opencv(x, c)[0] - target), axis=1) <= TOLERANCE
    # the root must be on the principal branch: det J > 0 all along the ray from the centre to it (a root past a
    # fold, e.g. the point-reflected one of r_d = r − 0.5 r³, has det J > 0 too but is the wrong answer)
    fractions = np.linspace(1, 0, RAY_SAMPLES, endpoint=False)
    per_call = max(1, _SAMPLES_PER_CALL // max(len(x), 1))  # several ray samples per call, bounded memory
    for first in range(0, RAY_SAMPLES, per_call):
        block = fractions[first : first + per_call]
        jac = _opencv((block[:, None, None] * x[None]).reshape(-1, 2), c)[1]
        ok &= np.all((jac[:, 0, 0] * jac[:, 1, 1] - jac[:, 0, 1] * jac[:, 1, 0]).reshape(len(block), -1) > 0, axis=0)
    return np.where(ok[:, None], x, np.nan), ok


def _undistort_fisheye(target: NDArray[np.float64], c: NDArray[np.float64]):
    """Newton on θ: solve θ_d(θ) = r_d for θ ∈ [0, π/2), then r = tan θ and x = (r / r_d) x_d."""
    rd = np.hypot(target[:, 0], target[:, 1])
    theta = np.minimum(rd, 1.5)
    polished = np.zeros(len(rd), dtype=bool)  # reached TOLERANCE and took one more step
    for _ in range(MAX_STEPS + 1):
        value, slope = _theta_d(theta, c)
        residual = value - rd
        if np.all(polished | ~np.isfinite(residual)):
            break
        with np.errstate(divide="ignore", invalid="ignore"):
            theta = np.where(polished, theta, theta - residual / slope)
        polished |= np.abs(residual) <= TOLERANCE
    ok = (np.abs(_theta_d(theta, c)[0] - rd) <= TOLERANCE) & (theta >= 0) & (theta < np.pi / 2)
    fractions = np.linspace(1, 0, RAY_SAMPLES, endpoint=False)  # dθ_d/dθ > 0 on [0, θ]: the principal branch
    ok &= np.all(_theta_d(fractions[:, None] * theta[None], c)[1] > 0, axis=0)
    with np.errstate(invalid="ignore"):
        scale = np.divide(np.tan(theta), rd, out=np.ones_like(rd), where=rd > 0)
    return np.where(ok[:, None], target * scale[:, None], np.nan), ok


def check_invertible(
    coefficients: Sequence[float] | ArrayLike, model: str, corners_xy: ArrayLike, samples: int = 257
) -> str:
    """Whether the distortion can be inverted over a region of the (distorted) image.

    The region's bounding box is sampled along its edges (``samples`` points each) and on a
    ``samples // 4`` square interior grid; every sample must undistort (`undistort`'s ``ok``), and the radial
    profile must increase from the centre out to the farthest ideal radius found (``dr_d/dr > 0``, opencv's
    radial part; fisheye: ``dθ_d/dθ > 0``).

    Parameters
    ----------
    coefficients : sequence of float
        As for `distort`.
    model : {"opencv", "fisheye"}
    corners_xy : array_like, shape (M, 2)
        Distorted normalised points whose bounding box is the region (e.g. the image's four corners).
    samples : int
        Samples per edge.

    Returns
    -------
    str
        ``""`` if invertible over the region, else a reason naming what was expected and found.
    """
    c, box = _coefficients(coefficients, model), _points(corners_xy)
    (x0, y0), (x1, y1) = box.min(axis=0), box.max(axis=0)
    s, g = np.linspace(0, 1, samples), np.linspace(0, 1, max(samples // 4, 2))
    edges = [np.column_stack([x0 + (x1 - x0) * s, np.full_like(s, y)]) for y in (y0, y1)]
    edges += [np.column_stack([np.full_like(s, x), y0 + (y1 - y0) * s]) for x in (x0, x1)]
    gx, gy = np.meshgrid(x0 + (x1 - x0) * g, y0 + (y1 - y0) * g)
    points = np.vstack([*edges, np.column_stack([gx.ravel(), gy.ravel()])])
    ideal, ok = undistort(points, c, model)
    if not ok.all():
        worst = points[np.argmax(~ok)]
        return (
            f"expected the distortion to be invertible over x in [{x0:.4g}, {x1:.4g}], y in [{y0:.4g}, {y1:.4g}] "
            f"(normalised), found {np.count_nonzero(~ok)} of {len(points)} samples where Newton does not converge "
            f"or the Jacobian determinant is <= 0, e.g. at ({worst[0]:.4g}, {worst[1]:.4g})"
        )
    r = np.linspace(0, np.max(np.hypot(ideal[:, 0], ideal[:, 1])), 4 * samples)
    if model == "fisheye":
        r = np.arctan(r)
        slope, name = _theta_d(r, c)[1], "dθ_d/dθ"
    else:  # d/dr of r R(r²) = R + 2 r² dR/d(r²), from the radial part of the Jacobian along the x axis
        jac = _opencv(np.column_stack([r, np.zeros_like(r)]), np.concatenate([c[:2], [0, 0], c[4:8], [0] * 6]))[1]
        slope, name = jac[:, 0, 0], "dr_d/dr"
    if np.any(slope <= 0):
        i = int(np.argmax(slope <= 0))
        return (
            f"expected the radial distortion to increase ({name} > 0) out to {r[-1]:.4g}, "
            f"found {name} = {slope[i]:.4g} at {r[i]:.4g}"
        )
    return ""
