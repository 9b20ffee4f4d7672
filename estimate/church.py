"""Church's tripod method for three correspondences (Appendix B, eqs. 21–27).

1. The leg lengths r1, r2, r3 from the three cosine-law equations (21).
   Newton's method (eq. 22) from one guess finds one root; there may be up to
   four positive solutions. All of them come from the quartic the system
   reduces to (Grunert 1841; Haralick et al. 1994): with r2 = u·r1 and
   r3 = v·r1, eliminating r1 and u leaves a polynomial of degree four in v.
   Each real positive root is then polished with the paper's Newton step.
2. The camera-frame points r_i · b̂_i (b̂_i the unit rays), and the pose
   from the two point sets by Horn's (1987) absolute orientation (default)
   or the paper's ``R = M_c M_o⁻¹``.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.polynomial import polynomial as P
from numpy.typing import ArrayLike, NDArray

from checkerpose import Camera
from checkerpose.estimate._estimate import MAX_RMS_PX, Estimate, finish
from checkerpose.estimate._inputs import correspondences
from checkerpose.estimate.absolute_orientation import absolute_orientation, matrix_orientation

__all__ = ["church", "church4", "leg_lengths"]

_NEWTON_STEPS = 8


def _cosine_law_residuals(r: NDArray, cosines: NDArray, distances_sq: NDArray) -> tuple[NDArray, NDArray]:
    """e and D of eqs. (21)–(22); pairs ordered (1,2), (2,3), (3,1)."""
    r1, r2, r3 = r
    c12, c23, c31 = cosines
    e = np.array(
        [
            r1 * r1 + r2 * r2 - 2 * r1 * r2 * c12,
            r2 * r2 + r3 * r3 - 2 * r2 * r3 * c23,
            r3 * r3 + r1 * r1 - 2 * r3 * r1 * c31,
        ]
    ) - distances_sq
    D = np.array(
        [
            [2 * r1 - 2 * r2 * c12, 2 * r2 - 2 * r1 * c12, 0.0],
            [0.0, 2 * r2 - 2 * r3 * c23, 2 * r3 - 2 * r2 * c23],
            [2 * r1 - 2 * r3 * c31, 0.0, 2 * r3 - 2 * r1 * c31],
        ]
    )
    return e, D


def _newton_polish(r: NDArray, cosines: NDArray, distances_sq: NDArray) -> NDArray:
    """Eq. (22): r' = r − D⁻¹ e, a few steps (quadratic convergence from a near root)."""
    for _ in range(_NEWTON_STEPS):
        e, D = _cosine_law_residuals(r, cosines, distances_sq)
        try:
            step = np.linalg.solve(D, e)
        except np.linalg.LinAlgError:
            break
        r = r - step
        if np.max(np.abs(step)) <= 1e-15 * np.max(np.abs(r)):
            break
    return r


def leg_lengths(rays: NDArray[np.float64], object_points: NDArray[np.float64]) -> list[NDArray[np.float64]]:
    """Every positive solution (r1, r2, r3) of eqs. (21).

    Parameters
    ----------
    rays : ndarray, shape (3, 3)
        Unit vectors from the centre of projection towards the three image points.
    object_points : ndarray, shape (3, 3)
        The three target points, mm.

    Returns
    -------
    solutions : list of ndarray, shape (3,)
        Leg lengths in mm, up to four.
    """
    cos_12 = float(rays[0] @ rays[1])
    cos_23 = float(rays[1] @ rays[2])
    cos_31 = float(rays[2] @ rays[0])
    d12_sq = float(np.sum((object_points[0] - object_points[1]) ** 2))
    d23_sq = float(np.sum((object_points[1] - object_points[2]) ** 2))
    d31_sq = float(np.sum((object_points[2] - object_points[0]) ** 2))
    cosines = np.array([cos_12, cos_23, cos_31])
    distances_sq = np.array([d12_sq, d23_sq, d31_sq])

    # r2 = u r1, r3 = v r1. With K(v) = 1 + v² − 2v cos31 and r1² = d31²/K(v):
    #   (A) u² + v² − 2uv cos23 = (d23²/d31²) K(v)
    #   (B) 1 + u² − 2u cos12   = (d12²/d31²) K(v)
    # (A) − (B) is linear in u: u = Nu(v) / Du(v); substituting into (B)·Du²
    # gives the quartic  Nu² − 2 cos12 Nu Du + Du² (1 − (d12²/d31²) K) = 0.
    # Polynomials in v, coefficients lowest degree first (numpy.polynomial).
    K = np.array([1.0, -2.0 * cos_31, 1.0])
    Nu = P.polysub(np.array([-1.0, 0.0, 1.0]), ((d23_sq - d12_sq) / d31_sq) * K)
    Du = np.array([-2.0 * cos_12, 2.0 * cos_23])
    quartic = P.polyadd(
        P.polysub(P.polymul(Nu, Nu), 2.0 * cos_12 * P.polymul(Nu, Du)),
        P.polymul(P.polymul(Du, Du), P.polysub(np.array([1.0]), (d12_sq / d31_sq) * K)),
    )
    roots = P.polyroots(quartic)
    scale = np.sqrt(np.max(distances_sq))
    solutions: list[NDArray[np.float64]] = []
    for root in roots:
        if abs(root.imag) > 1e-6 * (1.0 + abs(root.real)):
            continue
        v = root.real
        if v <= 0:
            continue
        k_v = P.polyval(v, K)
        if k_v <= 0:
            continue
        du = P.polyval(v, Du)
        if abs(du) > 1e-10:
            u_candidates = [P.polyval(v, Nu) / du]
        else:  # Nu/Du undefined: take u from (B) directly
            disc = cos_12**2 - 1.0 + (d12_sq / d31_sq) * k_v
            u_candidates = [cos_12 + s * np.sqrt(max(disc, 0.0)) for s in (1.0, -1.0)]
        for u in u_candidates:
            if u <= 0:
                continue
            r1 = np.sqrt(d31_sq / k_v)
            r = _newton_polish(np.array([r1, u * r1, v * r1]), cosines, distances_sq)
            e, _ = _cosine_law_residuals(r, cosines, distances_sq)
            if np.all(r > 0) and np.max(np.abs(e)) <= 1e-8 * scale * scale:
                if not any(np.max(np.abs(r - s)) <= 1e-9 * scale for s in solutions):
                    solutions.append(r)
    return solutions


NO_SOLUTION = "the cosine-law equations (21) have no positive real solution"


def _church_candidates(
    obj3: NDArray, img3: NDArray, camera: Camera, rotation: str
) -> list[tuple[NDArray, NDArray]]:
    if rotation not in ("horn", "matrix"):
        raise ValueError(f"expected rotation 'horn' or 'matrix', found {rotation!r}")
    normalised = camera.normalize(img3)
    rays = np.column_stack([normalised, np.ones(3)])
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    object_3d = np.column_stack([obj3, np.zeros(3)])
    orient = absolute_orientation if rotation == "horn" else matrix_orientation
    candidates = []
    for r in leg_lengths(rays, object_3d):
        camera_points = rays * r[:, None]  # the three points in the camera frame
        candidates.append(orient(object_3d, camera_points))
    return candidates


def church(
    object_points: ArrayLike,
    image_points: ArrayLike,
    camera: Camera,
    *,
    rotation: Literal["horn", "matrix"] = "horn",
    max_rms_px: float = MAX_RMS_PX,
) -> Estimate:
    """All poses that image three target points exactly (Appendix B).

    Parameters
    ----------
    object_points : array_like, shape (3, 2) or (3, 3)
        Three planar target points, mm.
    image_points : array_like, shape (3, 2)
        Pixels.
    camera : Camera
    rotation : {"horn", "matrix"}
        Horn's (1987) quaternion absolute orientation (default), or the
        paper's ``R = M_c M_o⁻¹``.
    max_rms_px : float

    Returns
    -------
    Estimate
        Up to four poses. Each fits the three points exactly, so their order
        carries no preference: choose with a fourth point (:func:`church4`)
        or a prior.
    """
    obj, img, camera = correspondences(object_points, image_points, camera, min_points=3)
    if len(obj) != 3:
        raise ValueError(f"expected exactly 3 points for church (use church4 for 4), found {len(obj)}")
    candidates = _church_candidates(obj, img, camera, rotation)
    return finish(
        "church", candidates, obj, img, camera, sort=False, max_rms_px=max_rms_px,
        empty_reason=NO_SOLUTION,
    )


def church4(
    object_points: ArrayLike,
    image_points: ArrayLike,
    camera: Camera,
    *,
    rotation: Literal["horn", "matrix"] = "horn",
    max_rms_px: float = MAX_RMS_PX,
) -> Estimate:
    """Church's method on the first three points; the fourth picks the solution.

    Parameters
    ----------
    object_points : array_like, shape (4, 2) or (4, 3)
    image_points : array_like, shape (4, 2)
    camera : Camera
    rotation : {"horn", "matrix"}
    max_rms_px : float

    Returns
    -------
    Estimate
        All of Church's solutions, sorted by reprojection RMS over the four points.
    """
    obj, img, camera = correspondences(object_points, image_points, camera, min_points=4)
    if len(obj) != 4:
        raise ValueError(f"expected exactly 4 points for church4, found {len(obj)}")
    candidates = _church_candidates(obj[:3], img[:3], camera, rotation)
    return finish(
        "church4", candidates, obj, img, camera, max_rms_px=max_rms_px,
        empty_reason=NO_SOLUTION,
    )
