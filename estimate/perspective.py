"""The paper's perspective method: "Minimizing the Image Projection Error".

Minimise the sum of squared differences between predicted and measured
image positions over rotation and translation (six parameters). The rotation
is parametrised by the vector part q of a unit quaternion about the current
estimate, q0 = sqrt(1 − |q|²), re-linearised every step; the step is the
Gauss–Newton form of eq. (16), p' = p − H⁻¹g with H ≈ 2JᵀJ and g = 2Jᵀr from
the analytic Jacobian, damped (Levenberg–Marquardt) only when it fails to
lower the error. From a reasonable start it converges to machine precision
in a handful of steps.

Starts: the projective method (the paper's suggestion, the default for
N ≥ 4), Church's solutions (the default for N = 3), or the 60 rotations of
the icosahedral group — the paper's systematic alternative, which escapes
the planar two-fold ambiguity that can trap a single start. With "auto",
a projective start that fails (refused by :func:`finish`'s checks, e.g. a
target whose origin lies behind the camera, where t33 = 1 is degenerate)
falls back to the icosahedral starts; :func:`checkerpose.estimate.perspective_batch`
does the same per trial, by calling this function.

With lens distortion the image error minimised is the one in the distorted pixels of the photograph
(the maximum-likelihood pose for noise there): the method runs on the undistorted points, then
Levenberg–Marquardt refines each minimum through the lens model (:mod:`checkerpose.estimate._distortion`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from checkerpose import Camera, Pose
from checkerpose.estimate import _kernels
from checkerpose.estimate._distortion import lens_aware
from checkerpose.estimate._estimate import (
    MAX_ITERATIONS,
    MAX_RMS_PX,
    Estimate,
    failure,
    finish,
    kept_candidates,
    pose_covariance,
    same_pose,
)
from checkerpose.estimate._inputs import correspondences, degeneracy_reason, require_pinhole
from checkerpose.estimate._single import perspective_fast
from checkerpose.estimate._spec import estimator_metadata
from checkerpose.estimate.church import NO_SOLUTION, church, church_candidates
from checkerpose.estimate.projective import projective, projective_candidates
from checkerpose.rotations import icosahedral_group

__all__ = ["perspective", "translation_for_rotation"]


def translation_for_rotation(obj: NDArray, img: NDArray, camera: Camera, R: NDArray) -> NDArray[np.float64]:
    """Least-squares translation that best images ``obj`` at ``img`` for a given R.

    With p = R·X and normalised image point (a, b), eq. (2) gives the linear
    equations t_x − a·t_z = a·p_z − p_x and t_y − b·t_z = b·p_z − p_y.
    """
    require_pinhole(camera, "translation_for_rotation")
    points = np.column_stack([obj, np.zeros(len(obj))]) if obj.shape[1] == 2 else obj
    p = points @ R.T
    a, b = camera.normalise(img).T
    n = len(obj)
    A = np.zeros((2 * n, 3))
    A[:n, 0], A[:n, 2] = 1.0, -a
    A[n:, 1], A[n:, 2] = 1.0, -b
    rhs = np.concatenate([a * p[:, 2] - p[:, 0], b * p[:, 2] - p[:, 1]])
    return np.linalg.lstsq(A, rhs, rcond=None)[0]


def _checked_starts(
    candidates: list[tuple[NDArray, NDArray]],
    reason: str,
    obj: NDArray,
    img: NDArray,
    camera: Camera,
    *,
    sort: bool = True,
    empty_reason: str = "no candidate pose",
) -> tuple[list[tuple[NDArray, NDArray]], str]:
    """The start method's candidates that :func:`finish` would keep (no RMS limit), or why there are none."""
    if reason:
        return [], reason
    kept, reason = kept_candidates(
        candidates, obj, img, camera, max_rms_px=np.inf, sort=sort, empty_reason=empty_reason
    )
    return ([] if reason else [(R, t) for _, R, t, _ in kept]), reason


def _start_poses(
    obj: NDArray, img: NDArray, camera: Camera, starts: object
) -> tuple[list[tuple[NDArray, NDArray]], str]:
    """The start (R, t) pairs, and a reason if there are none."""
    if isinstance(starts, Pose):
        return [(np.array(starts.R), np.array(starts.t))], ""
    if isinstance(starts, str):
        if starts == "auto":
            if len(obj) == church.exact_points:
                return _start_poses(obj, img, camera, "church")
            pairs, reason = _start_poses(obj, img, camera, "projective")
            return (pairs, reason) if pairs else _start_poses(obj, img, camera, "icosahedral")
        if starts == "projective":
            if len(obj) < projective.min_points:
                raise ValueError(
                    f"expected at least {projective.min_points} points for starts='projective', found {len(obj)}"
                )
            return _checked_starts(*projective_candidates(obj, img, camera), obj, img, camera)
        if starts == "church":
            if len(obj) != church.exact_points:
                raise ValueError(f"expected exactly {church.exact_points} points for starts='church', found {len(obj)}")
            candidates = church_candidates(obj, img, camera, "horn")
            return _checked_starts(candidates, "", obj, img, camera, sort=False, empty_reason=NO_SOLUTION)
        if starts == "icosahedral":
            pairs = []
            for R in icosahedral_group():
                t = translation_for_rotation(obj, img, camera, R)
                depths = np.column_stack([obj, np.zeros(len(obj))]) @ R[2, :] + t[2]
                if np.all(depths > 0):
                    pairs.append((R, t))
            return pairs, "no icosahedral start puts the target in front of the camera"
        raise ValueError(
            f"expected starts 'auto', 'projective', 'church', 'icosahedral', a Pose or a sequence of Poses, "
            f"found {starts!r}"
        )
    if isinstance(starts, Sequence) and all(isinstance(s, Pose) for s in starts):
        return [(np.array(s.R), np.array(s.t)) for s in starts], "no start pose given"
    raise ValueError(f"expected starts to be a name, a Pose or a sequence of Poses, found {type(starts).__name__}")


@lens_aware(refine=True)
@estimator_metadata(min_points=3, several_exact_fits=True, method="minimum image error (Gauss–Newton/LM, quaternions)")
def perspective(
    object_points: ArrayLike,
    image_points: ArrayLike,
    camera: Camera,
    *,
    starts: Literal["auto", "projective", "church", "icosahedral"] | Pose | Sequence[Pose] = "auto",
    max_iterations: int = MAX_ITERATIONS,
    sigma_px: float | None = None,
    max_rms_px: float = MAX_RMS_PX,
) -> Estimate:
    """Pose that minimises the squared image error under perspective projection.

    Parameters
    ----------
    starts : {"auto", "projective", "church", "icosahedral"}, Pose or sequence of Pose
        Where the iteration starts. "auto" is "projective" for N ≥ 4 and
        "church" for N = 3, falling back to "icosahedral" where the
        projective method fails. With several starts, every distinct local minimum
        is kept, the lowest cost first.
    max_iterations : int
        Per start.
    sigma_px : float, optional
        Image noise per coordinate for the covariance; by default estimated
        as σ̂² = cost / (2N − 6) (no covariance for N = 3).

    Returns
    -------
    Estimate
        ``covariance`` is σ²(JᵀJ)⁻¹ over (ω, t): ω a small left rotation
        vector (rad), t in mm.
    """
    fast = perspective_fast(object_points, image_points, camera, starts, max_iterations, sigma_px, max_rms_px)
    if fast is not None:  # the common success, in one compiled call (estimate/_single.py)
        return fast
    obj, img, camera = correspondences(object_points, image_points, camera, min_points=perspective.min_points)
    if int(max_iterations) != max_iterations or max_iterations < 1:
        raise ValueError(f"expected max_iterations to be a positive integer, found {max_iterations!r}")
    if reason := degeneracy_reason(obj):
        return failure("perspective", reason)
    starts_list, no_start_reason = _start_poses(obj, img, camera, starts)
    if not starts_list:
        return failure("perspective", f"no start: {no_start_reason}")
    minima: list[tuple[float, NDArray, NDArray, int]] = []
    reasons: list[str] = []
    JtJ = np.empty((6, 6))
    for R0, t0 in starts_list:
        R = np.ascontiguousarray(R0, dtype=np.float64)
        t = np.ascontiguousarray(t0, dtype=np.float64)
        status, cost, iterations = _kernels.perspective_kernel(
            obj, img, camera.fx, camera.fy, camera.cx, camera.cy, R, t, int(max_iterations), JtJ
        )
        if status != _kernels.OK:
            reasons.append(_kernels.REASONS[status])
            continue
        if not any(same_pose((R, t), (m[1], m[2])) for m in minima):
            minima.append((cost, R.copy(), t.copy(), iterations))
    if not minima:
        return failure("perspective", "; ".join(sorted(set(reasons))))
    minima.sort(key=lambda m: m[0])
    best_cost, best_R, best_t, best_iterations = minima[0]
    dof = 2 * len(obj) - 6
    variance = sigma_px**2 if sigma_px is not None else (best_cost / dof if dof > 0 else None)
    covariance = pose_covariance(obj, Pose(best_R, best_t), camera, variance)
    return finish(
        "perspective",
        [(m[1], m[2]) for m in minima],
        obj,
        img,
        camera,
        iterations=best_iterations,
        max_rms_px=max_rms_px,
        covariance=covariance,
    )
