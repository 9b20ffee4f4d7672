"""Variants of the paper's projective method and of its Monte Carlo, to test why it reports 4.3°.

Each function is one hypothesis about a choice the paper (Horn 1999) leaves open, vectorised over B
trials of the four-point square. Shapes: ``(B, N, 2)`` image points, ``(B, 3)`` direction vectors,
``(B, 3, 3)`` rotations (or near-rotations). Directions and homographies are in normalised image
coordinates (f = 1, origin at the principal point, as eq. 7 requires) unless a function says otherwise.

Hypotheses (see ``bench/paper_differences.py`` for the table):

(a) noise models: :func:`gaussian_noise` (σ per coordinate, checkerpose's), :func:`fixed_radius_noise`
    (every point displaced by exactly r in a uniform direction) and :func:`rayleigh_radius_noise`
    (isotropic Gaussian with mean displacement length r);
(b) :func:`line_vanishing_points`: the vanishing points as intersections of the images of opposite
    sides, without the DLT;
(c) :func:`alpha_then_normalise` (the order of checkerpose's kernel), :func:`normalise_then_alpha`,
    :func:`uncorrected`, and for comparison :func:`gram_schmidt` and :func:`svd_nearest`;
(d) :func:`axis_angles_deg` (the angle of each target axis, the normal's included) and
    :func:`rotation_vector_components_deg` (the rotation error about each camera axis), beside the
    rotation angle :func:`rotation_angle_deg`;
(e) :func:`paper_dlt` in ``float32`` (eq. 20 with t33 = 1) and :func:`projective_rotations` with
    ``dtype=np.float32``;
(f) :func:`diagonal_tilt_pose`: the square tilted about its diagonal (the scenario's ``roll_deg``
    covers rolls about the normal).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from checkerpose import Pose
from checkerpose.estimate.projective_svd import normalised_dlt
from checkerpose.rotations import attitude_error, matrix_from_rotation_vector, nearest_rotation

__all__ = [
    "ORTHOGONALISATIONS",
    "ORTHONORMAL_TOLERANCE",
    "alpha_then_normalise",
    "axes_from_homographies",
    "axis_angles_deg",
    "bound_mean_deg",
    "diagonal_tilt_pose",
    "fixed_radius_noise",
    "gaussian_noise",
    "gram_schmidt",
    "homographies",
    "line_vanishing_points",
    "mean_interval",
    "normalise_then_alpha",
    "paper_dlt",
    "projective_rotations",
    "ratio_interval",
    "rayleigh_radius_noise",
    "rotation_angle_deg",
    "rotation_vector_components_deg",
    "svd_nearest",
    "uncorrected",
]

Array = NDArray[np.floating]

#: Largest max|RᵀR − I| scored as a rotation by :func:`rotation_angle_deg` (float32 results pass).
ORTHONORMAL_TOLERANCE = 1e-5


# ------------------------------------------------------------------------------------- (a) noise models


def gaussian_noise(standard: Array, sigma_px: float) -> Array:
    """Independent Gaussian noise of σ per coordinate (checkerpose's model).

    Parameters
    ----------
    standard : ndarray, shape (B, N, 2)
        Standard normal draws (the common random numbers every model is built from).
    sigma_px : float
        Standard deviation per coordinate, px.

    Returns
    -------
    ndarray, shape (B, N, 2), px
    """
    return sigma_px * standard


def fixed_radius_noise(standard: Array, radius_px: float) -> Array:
    """Every point displaced by exactly ``radius_px``, in a uniformly random direction.

    The direction of an isotropic Gaussian pair is uniform on the circle, so ``r · g/‖g‖`` has
    ‖d‖ = r exactly and E[d] = 0, per-coordinate variance r²/2.

    Parameters
    ----------
    standard : ndarray, shape (B, N, 2)
        Standard normal draws.
    radius_px : float
        The displacement length, px ("an error in image position of 1/5 pixel" read as a length).

    Returns
    -------
    ndarray, shape (B, N, 2), px
    """
    return radius_px * standard / np.linalg.norm(standard, axis=-1, keepdims=True)


def rayleigh_radius_noise(standard: Array, mean_radius_px: float) -> Array:
    """Isotropic Gaussian noise whose mean displacement length E‖d‖ is ``mean_radius_px``.

    ‖d‖ is Rayleigh with scale σ, E‖d‖ = σ·√(π/2); so σ = r·√(2/π) per coordinate.

    Parameters
    ----------
    standard : ndarray, shape (B, N, 2)
        Standard normal draws.
    mean_radius_px : float
        E‖d‖, px.

    Returns
    -------
    ndarray, shape (B, N, 2), px
    """
    return mean_radius_px * np.sqrt(2.0 / np.pi) * standard


# ----------------------------------------------------------------------- the homography (Appendix A)


def homographies(object_points: Array, normalised_images: Array) -> Array:
    """T of every trial by checkerpose's normalised DLT, scaled to t33 = 1 (Appendix A, eq. 20).

    For N = 4 every DLT gives the same T (it maps the four points exactly); t33 = 1 fixes scale and
    sign (t33 = z_o/f > 0, eq. 7, the target's origin in front of the camera).

    Parameters
    ----------
    object_points : ndarray, shape (N, 2), mm
    normalised_images : ndarray, shape (B, N, 2)
        ((u − cx)/fx, (v − cy)/fy).

    Returns
    -------
    T : ndarray, shape (B, 3, 3), float64
    """
    T = np.stack([normalised_dlt(object_points, image) for image in normalised_images])
    return T / T[:, 2:3, 2:3]


def paper_dlt(object_points: Array, image_points: Array, dtype: type = np.float64) -> Array:
    """T from the paper's 8 × 8 system (eq. 20, eq. 17 with t33 = 1), solved in ``dtype``.

    Parameters
    ----------
    object_points : ndarray, shape (4, 2), mm
    image_points : ndarray, shape (B, 4, 2)
        Image coordinates about the principal point, in any unit (px about (cx, cy) with f in px, as
        the paper's "origin at the principal point").
    dtype : numpy floating type
        ``np.float32`` for single precision: the system is built and solved (LAPACK ``sgesv``) in it.

    Returns
    -------
    T : ndarray, shape (B, 3, 3), ``dtype``
    """
    obj = np.asarray(object_points, dtype=dtype)
    img = np.asarray(image_points, dtype=dtype)
    B, n = img.shape[0], obj.shape[0]
    x, y = obj[:, 0], obj[:, 1]
    u, v = img[..., 0], img[..., 1]
    A = np.zeros((B, 2 * n, 8), dtype=dtype)
    # eq. (17): x t11 + y t12 + t13 − x u t31 − y u t32 = u t33, and the same for v, t33 = 1
    A[:, :n, 0], A[:, :n, 1], A[:, :n, 2] = x, y, 1
    A[:, :n, 6], A[:, :n, 7] = -x * u, -y * u
    A[:, n:, 3], A[:, n:, 4], A[:, n:, 5] = x, y, 1
    A[:, n:, 6], A[:, n:, 7] = -x * v, -y * v
    rhs = np.concatenate([u, v], axis=1)
    t = np.linalg.solve(A, rhs[..., None])[..., 0]
    return np.concatenate([t, np.ones((B, 1), dtype=dtype)], axis=1).reshape(B, 3, 3)


def axes_from_homographies(T: Array, focal: float = 1.0) -> tuple[Array, Array]:
    """The directions of the target's x and y axes, eq. (11): x = (t11, t21, f t31), y = (t12, t22, f t32).

    Parameters
    ----------
    T : ndarray, shape (B, 3, 3)
        With t33 > 0 (the target's origin in front).
    focal : float
        f in the unit of T's image coordinates (1 for normalised coordinates, fx for pixels).

    Returns
    -------
    x, y : ndarray, shape (B, 3) each, not normalised, in T's dtype
    """
    scale = np.array([1.0, 1.0, focal], dtype=T.dtype)
    return T[:, :, 0] * scale, T[:, :, 1] * scale


# ------------------------------------------------------------ (b) vanishing points from the image lines


def line_vanishing_points(normalised_images: Array) -> tuple[Array, Array]:
    """The x and y vanishing points as intersections of the images of opposite sides of the square.

    For the square's corners in ``horn1999`` order (−,−), (+,−), (+,+), (−,+): the x axis's vanishing
    point is the meet of lines 1–2 and 4–3, the y axis's of lines 1–4 and 2–3 (lines and meets are
    cross products in homogeneous coordinates, so a point at infinity needs no special case). The
    vector from the centre of projection to a vanishing point is parallel to the axis (eq. 10's
    discussion); its sign is chosen so that it points from the first corner of the side towards the
    second: the axis d lies in the plane of the rays m1, m2 of a side with d ∝ λ2 m2 − λ1 m1 (λ > 0
    the depths), so (m1 × d)·(m1 × m2) > 0.

    Parameters
    ----------
    normalised_images : ndarray, shape (B, 4, 2)
        The four corners, normalised image coordinates.

    Returns
    -------
    x, y : ndarray, shape (B, 3) each
        Directions of the target's x and y axes (camera frame, arbitrary length; f = 1).
    """
    m = np.concatenate([normalised_images, np.ones(normalised_images.shape[:-1] + (1,))], axis=-1)
    m1, m2, m3, m4 = m[:, 0], m[:, 1], m[:, 2], m[:, 3]

    def meet(a, b, c, d):
        vanishing = np.cross(np.cross(a, b), np.cross(c, d))
        sign = np.sign(np.einsum("bi,bi->b", np.cross(a, vanishing), np.cross(a, b)))
        return vanishing * sign[:, None]

    return meet(m1, m2, m4, m3), meet(m1, m4, m2, m3)


# -------------------------------------------------------------- (c) making the two axes orthogonal


def _unit(v: Array) -> Array:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _frame(x: Array, y: Array) -> Array:
    """R = (x̂ ŷ ẑ), eq. (12), with x̂, ŷ unit and ẑ = x̂ × ŷ made unit; shape (B, 3, 3)."""
    x, y = _unit(x), _unit(y)
    return np.stack([x, y, _unit(np.cross(x, y))], axis=-1)


def _alpha(x: Array, y: Array) -> Array:
    """The root of eq. (15) of smallest magnitude, α²(x·y) + α(x·x + y·y) + x·y = 0, shape (B, 1).

    In the cancellation-free form α = −2c / (b + √(b² − 4c²)) (c = x·y, b = x·x + y·y), which avoids
    the ill-conditioning the paper notes.
    """
    c = np.einsum("bi,bi->b", x, y)
    b = np.einsum("bi,bi->b", x, x) + np.einsum("bi,bi->b", y, y)
    return (-2 * c / (b + np.sqrt(b * b - 4 * c * c)))[:, None]


def alpha_then_normalise(x: Array, y: Array) -> Array:
    """Eq. (14) x' = x + αy, y' = y + αx on the vectors of eq. (11) as they come, then unit (eq. 12).

    checkerpose's ``projective`` kernel does this. x' ⊥ y' exactly, so R is a rotation.
    """
    alpha = _alpha(x, y)
    return _frame(x + alpha * y, y + alpha * x)


def normalise_then_alpha(x: Array, y: Array) -> Array:
    """x̂, ŷ made unit first (as the paper's text does before eq. 12), then eq. (14)–(15), then unit again."""
    x, y = _unit(x), _unit(y)
    alpha = _alpha(x, y)
    return _frame(x + alpha * y, y + alpha * x)


def uncorrected(x: Array, y: Array) -> Array:
    """(x̂ ŷ x̂×ŷ/‖x̂×ŷ‖), eq. (12) without eqs. (14)–(15): not orthonormal when x̂·ŷ ≠ 0.

    Score it with :func:`rotation_angle_deg` (``arccos`` of the trace, Horn's Trace(dR) = 1 + 2 cos δθ)."""
    return _frame(x, y)


def gram_schmidt(keep: str) -> Callable[[Array, Array], Array]:
    """Gram–Schmidt keeping the x (``keep="x"``) or the y axis's direction, the other made orthogonal to it."""
    if keep not in ("x", "y"):
        raise ValueError(f"expected keep 'x' or 'y', found {keep!r}")

    def orthogonalise(x: Array, y: Array) -> Array:
        if keep == "x":
            x = _unit(x)
            return _frame(x, y - np.einsum("bi,bi->b", y, x)[:, None] * x)
        y = _unit(y)
        return _frame(x - np.einsum("bi,bi->b", x, y)[:, None] * y, y)

    return orthogonalise


def svd_nearest(x: Array, y: Array) -> Array:
    """The rotation nearest (Frobenius, by SVD) to (x̂ ŷ x̂×ŷ/‖x̂×ŷ‖)."""
    return np.stack([nearest_rotation(M) for M in uncorrected(x, y)])


#: Name → (x, y) → R of every orthogonalisation, in display order.
ORTHOGONALISATIONS: dict[str, Callable[[Array, Array], Array]] = {
    "α on raw x, y, then unit (checkerpose, eqs. 14–15)": alpha_then_normalise,
    "unit x̂, ŷ, then α (eqs. 14–15)": normalise_then_alpha,
    "no correction (eq. 12 as is)": uncorrected,
    "Gram–Schmidt keeping x": gram_schmidt("x"),
    "Gram–Schmidt keeping y": gram_schmidt("y"),
    "nearest rotation by SVD": svd_nearest,
}


def projective_rotations(
    object_points: Array,
    image_points: Array,
    focal: float,
    orthogonalise: Callable[[Array, Array], Array] = alpha_then_normalise,
    dtype: type = np.float64,
) -> Array:
    """The paper's projective attitude, wholly in ``dtype``: eq. (20) → eq. (11) → eqs. (14)–(15), (12).

    Parameters
    ----------
    object_points : ndarray, shape (4, 2), mm
    image_points : ndarray, shape (B, 4, 2)
        About the principal point, in the unit of ``focal``.
    focal : float
        f in that unit.
    orthogonalise : callable
        One of :data:`ORTHOGONALISATIONS`.
    dtype : numpy floating type

    Returns
    -------
    R : ndarray, shape (B, 3, 3), float64 (computed in ``dtype``)
    """
    x, y = axes_from_homographies(paper_dlt(object_points, image_points, dtype), dtype(focal))
    return np.asarray(orthogonalise(x, y), dtype=np.float64)


# --------------------------------------------------------------------------- (d) the error measures


def rotation_angle_deg(R_true: Array, R_estimated: Array) -> Array:
    """δθ of dR = R_true R_estimatedᵀ (the paper's measure), degrees, shape (B,).

    A matrix orthonormal to single precision (max|RᵀR − I| ≤ 1e-5) is scored with
    :func:`checkerpose.rotations.attitude_error` (full precision at small angles); one that is not a
    rotation (:func:`uncorrected`) by Horn's Trace(dR) = 1 + 2 cos δθ. The two agree to ~1e-5 rad at
    that tolerance.
    """
    R_true = np.asarray(R_true, dtype=np.float64)
    R_estimated = np.asarray(R_estimated, dtype=np.float64)
    deviation = np.max(np.abs(np.swapaxes(R_estimated, -1, -2) @ R_estimated - np.eye(3)), axis=(-2, -1))
    with np.errstate(invalid="ignore"):  # NaN rows (failed trials) stay NaN
        angle = attitude_error(R_true, R_estimated)
        trace = np.trace(R_true @ np.swapaxes(R_estimated, -1, -2), axis1=-2, axis2=-1)
        by_trace = np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))
    return np.degrees(np.where(deviation > ORTHONORMAL_TOLERANCE, by_trace, angle))


def axis_angles_deg(R_true: Array, R_estimated: Array) -> Array:
    """The angle between each true target axis and its estimate (columns x, y and the normal z), degrees.

    Returns
    -------
    ndarray, shape (B, 3)
        [:, 2] is the angle of the target's normal.
    """
    true_axes = np.swapaxes(np.asarray(R_true, dtype=np.float64), -1, -2)  # [..., k, :] = column k
    estimated_axes = _unit(np.swapaxes(np.asarray(R_estimated, dtype=np.float64), -1, -2))
    cosine = np.sum(true_axes * estimated_axes, axis=-1)
    # the sine from the cross product keeps precision at small angles (arccos does not)
    sine = np.linalg.norm(np.cross(true_axes, estimated_axes), axis=-1)
    return np.degrees(np.arctan2(sine, cosine))


def rotation_vector_components_deg(R_true: Array, R_estimated: Array) -> Array:
    """|ω_x|, |ω_y|, |ω_z| of the error rotation R_estimated R_trueᵀ = exp([ω]×), camera axes, degrees.

    The CRLB's ω (left-multiplied, camera frame, :func:`checkerpose.projection.pose_jacobian`).

    Returns
    -------
    ndarray, shape (B, 3)
    """
    dR = R_estimated @ np.swapaxes(R_true, -1, -2)
    antisym = np.stack(
        [dR[..., 2, 1] - dR[..., 1, 2], dR[..., 0, 2] - dR[..., 2, 0], dR[..., 1, 0] - dR[..., 0, 1]], axis=-1
    )
    sine2 = np.linalg.norm(antisym, axis=-1, keepdims=True)  # 2 sin δθ
    angle = np.arctan2(sine2, np.trace(dR, axis1=-2, axis2=-1)[..., None] - 1.0)
    axis = np.divide(antisym, sine2, out=np.zeros_like(antisym), where=sine2 > 0)
    return np.degrees(np.abs(axis * angle))


# ----------------------------------------------------------------------------------- (f) the pose


def diagonal_tilt_pose(tilt_deg: float, distance_mm: float) -> Pose:
    """The square tilted by ``tilt_deg`` about its diagonal (1, 1, 0)/√2, its centre on the optical axis.

    The normal is at ``tilt_deg`` to the optical axis, as in the paper; the tilt axis is a diagonal
    instead of an edge direction (checkerpose's scenario tilts about the target's x axis).
    """
    axis = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)
    return Pose(matrix_from_rotation_vector(np.radians(tilt_deg) * axis), [0.0, 0.0, distance_mm])


# ------------------------------------------------------------------------- the bound and the intervals


def bound_mean_deg(
    rotation_covariance: Array,
    R_true: Array,
    measure: Callable[[Array, Array], Array],
    seed: int = 0,
    samples: int = 200_000,
) -> Array:
    """The mean of ``measure`` for an efficient estimator: ω ~ N(0, C_ωω), R = exp([ω]×) R_true.

    Parameters
    ----------
    rotation_covariance : ndarray, shape (3, 3), rad²
        The CRLB's C_ωω (:class:`checkerpose.eval.crlb.CramerRaoBound`'s ``covariance[:3, :3]``; ω
        left-multiplied, camera frame).
    R_true : ndarray, shape (3, 3)
    measure : callable
        (R_true, R (S, 3, 3)) → (S,) or (S, k) degrees.
    seed, samples : int
        Fixed-seed sampling; relative precision ≈ 0.5/√samples.

    Returns
    -------
    ndarray, shape () or (k,), degrees
    """
    from scipy.spatial.transform import Rotation

    omega = np.random.default_rng(seed).multivariate_normal(np.zeros(3), rotation_covariance, size=samples)
    return np.mean(measure(R_true, Rotation.from_rotvec(omega).as_matrix() @ R_true), axis=0)


def mean_interval(values: Array, z: float = 1.959964) -> tuple[float, float, float]:
    """Mean and its normal-approximation interval (95 % by default): (mean, low, high)."""
    values = np.asarray(values, dtype=np.float64)
    mean = float(np.mean(values))
    half = z * float(np.std(values, ddof=1)) / np.sqrt(len(values))
    return mean, mean - half, mean + half


def ratio_interval(numerator: Array, denominator: Array, z: float = 1.959964) -> tuple[float, float, float]:
    """mean(a)/mean(b) of paired samples and its delta-method interval: (ratio, low, high).

    Var(ā/b̄) ≈ (Var a − 2ρ Cov(a, b) + ρ² Var b) / (n b̄²), ρ = ā/b̄; the pairing (common random numbers)
    enters through Cov(a, b).
    """
    a, b = np.asarray(numerator, dtype=np.float64), np.asarray(denominator, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"expected paired samples of one shape, found {a.shape} and {b.shape}")
    ratio = float(np.mean(a) / np.mean(b))
    covariance = np.cov(a, b)
    variance = (covariance[0, 0] - 2 * ratio * covariance[0, 1] + ratio**2 * covariance[1, 1]) / (
        len(a) * np.mean(b) ** 2
    )
    half = z * float(np.sqrt(variance))
    return ratio, ratio - half, ratio + half
