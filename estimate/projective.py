"""The paper's projective method: "Estimating Object Attitude and Position using Projective Geometry".

1. Appendix A: the homography T from eq. (17) with t33 = 1 — the 8 × 8
   solve of eq. (20) for N = 4, least squares for N > 4 — in image
   coordinates referred to the principal point.
2. "Recovery of Orientation": the target axes from the vanishing points
   (eqs. 10–12), made orthogonal by the α adjustment (eqs. 14–15).
3. "Recovery of Translation": the direction of eq. (13), scaled by the
   magnification of a target line parallel to the image plane.

Two places in the printed text need care; both are corrected (and commented)
in :func:`checkerpose.estimate._kernels.projective_kernel`:

(a) the line (−z2, z1, 0) is a direction in camera coordinates, while T maps
    target-plane coordinates, so it is taken to the target frame (Rᵀ·d)
    before T maps it;
(b) the printed scale M/(f·t33) contradicts the paper's own t_z = f/M; the
    scale that gives t_z = f/M is 1/(M·t33).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from checkerpose import Camera
from checkerpose.estimate import _kernels
from checkerpose.estimate._distortion import lens_aware
from checkerpose.estimate._estimate import MAX_RMS_PX, Estimate, failure, finish
from checkerpose.estimate._inputs import correspondences, degeneracy_reason, require_pinhole
from checkerpose.estimate._single import projective_fast
from checkerpose.estimate._spec import estimator_metadata

__all__ = ["projective"]


@lens_aware()
@estimator_metadata(min_points=4, method="Horn (1999): DLT with t33 = 1, vanishing points")
def projective(
    object_points: ArrayLike, image_points: ArrayLike, camera: Camera, *, max_rms_px: float = MAX_RMS_PX
) -> Estimate:
    """Pose from the homography, exactly as Horn (1999) describes it.

    For fx ≠ fy, image coordinates are made square at focal length fx.

    Returns
    -------
    Estimate
        One pose; ``iterations`` is 0.
    """
    fast = projective_fast(object_points, image_points, camera, max_rms_px)
    if fast is not None:  # the common success, in one compiled call (estimate/_single.py)
        return fast
    obj, img, camera = correspondences(object_points, image_points, camera, min_points=projective.min_points)
    if reason := degeneracy_reason(obj):
        return failure("projective", reason)
    candidates, reason = projective_candidates(obj, img, camera)
    if reason:
        return failure("projective", reason)
    return finish("projective", candidates, obj, img, camera, max_rms_px=max_rms_px)


def projective_candidates(obj: NDArray, img: NDArray, camera: Camera) -> tuple[list[tuple[NDArray, NDArray]], str]:
    """:func:`projective`'s one (R, t), unchecked, on inputs that already passed its checks.

    For callers that validated the same points themselves (:func:`~checkerpose.estimate.perspective`'s start).

    Parameters
    ----------
    obj : ndarray, shape (N, 2), mm, and img : ndarray, shape (N, 2), px
        As ``correspondences`` returns them, N ≥ 4, not near-degenerate (``degeneracy_reason``).
    camera : Camera

    Returns
    -------
    candidates : list of (R (3, 3), t (3,) mm)
        One pair, or none when the kernel fails.
    reason : str
        The kernel's reason for failing, else "".
    """
    require_pinhole(camera, "projective_candidates")
    xn = camera.normalise(img)
    R = np.empty((3, 3))
    t = np.empty(3)
    status = _kernels.projective_kernel(obj, np.ascontiguousarray(xn), R, t)
    if status != _kernels.OK:
        return [], _kernels.REASONS[status]
    return [(R, t)], ""
