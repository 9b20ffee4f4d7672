"""Best-practice linear method: Hartley-normalised DLT by SVD, then the nearest rotation.

It shows that the paper's point does not rest on a weak linear solver: even
the well-conditioned homography ignores the two constraints (eqs. 8–9).

Steps (Hartley & Zisserman, algorithm 4.2; Zhang 2000, appendix):

1. Normalise both point sets: centroid to the origin, mean distance √2.
2. T from the right singular vector of the smallest singular value of the
   2N × 9 system (eq. 17 with all nine unknowns), then de-normalise.
3. In normalised camera coordinates T ∝ [r1 r2 t]: divide by the mean length
   of the first two columns, sign so that the target is in front, and take
   the rotation nearest to [r1 r2 r1×r2] by SVD.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from checkerpose import Camera
from checkerpose.estimate._distortion import lens_aware
from checkerpose.estimate._estimate import MAX_RMS_PX, Estimate, failure, finish
from checkerpose.estimate._inputs import correspondences, degeneracy_reason
from checkerpose.estimate._spec import estimator_metadata
from checkerpose.rotations import nearest_rotation

__all__ = ["normalised_dlt", "projective_svd"]


def _hartley_normalisation(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """3×3 similarity taking ``points`` to centroid 0 and mean distance √2."""
    centroid = points.mean(axis=0)
    mean_distance = np.mean(np.linalg.norm(points - centroid, axis=1))
    s = np.sqrt(2.0) / mean_distance
    return np.array([[s, 0.0, -s * centroid[0]], [0.0, s, -s * centroid[1]], [0.0, 0.0, 1.0]])


def normalised_dlt(source: NDArray[np.float64], destination: NDArray[np.float64]) -> NDArray[np.float64]:
    """Homography H with ``destination ~ H · source`` by the normalised DLT.

    Parameters
    ----------
    source, destination : ndarray, shape (N, 2), N ≥ 4

    Returns
    -------
    H : ndarray, shape (3, 3), unit Frobenius norm (sign arbitrary)
    """
    T_src = _hartley_normalisation(source)
    T_dst = _hartley_normalisation(destination)
    src = source @ T_src[:2, :2].T + T_src[:2, 2]
    dst = destination @ T_dst[:2, :2].T + T_dst[:2, 2]
    n = len(src)
    A = np.zeros((2 * n, 9))
    x, y = src[:, 0], src[:, 1]
    u, v = dst[:, 0], dst[:, 1]
    A[:n, 0], A[:n, 1], A[:n, 2] = x, y, 1.0
    A[:n, 6], A[:n, 7], A[:n, 8] = -x * u, -y * u, -u
    A[n:, 3], A[n:, 4], A[n:, 5] = x, y, 1.0
    A[n:, 6], A[n:, 7], A[n:, 8] = -x * v, -y * v, -v
    # Vt is 9 × 9 either way; full_matrices only for N = 4 (8 rows), never the 2N × 2N U for large N
    _, _, Vt = np.linalg.svd(A, full_matrices=len(A) < A.shape[1])
    H_normalised = Vt[-1].reshape(3, 3)
    H = np.linalg.solve(T_dst, H_normalised @ T_src)
    return H / np.linalg.norm(H)


@lens_aware()
@estimator_metadata(min_points=4, method="Hartley-normalised DLT, nearest rotation by SVD")
def projective_svd(
    object_points: ArrayLike, image_points: ArrayLike, camera: Camera, *, max_rms_px: float = MAX_RMS_PX
) -> Estimate:
    """Pose from a Hartley-normalised DLT homography and the nearest rotation.

    Returns
    -------
    Estimate
    """
    obj, img, camera = correspondences(object_points, image_points, camera, min_points=projective_svd.min_points)
    if reason := degeneracy_reason(obj):
        return failure("projective_svd", reason)
    H = normalised_dlt(obj, camera.normalise(img))  # ∝ [r1 r2 t]
    h1, h2, h3 = H[:, 0], H[:, 1], H[:, 2]
    scale = 0.5 * (np.linalg.norm(h1) + np.linalg.norm(h2))
    if not scale > 0:
        return failure("projective_svd", "degenerate homography (zero first columns)")
    depths = obj @ H[2, :2] + H[2, 2]  # ∝ the points' depths
    if np.mean(depths) < 0:  # sign: the target in front of the camera
        scale = -scale
    r1, r2, t = h1 / scale, h2 / scale, h3 / scale
    R = nearest_rotation(np.column_stack([r1, r2, np.cross(r1, r2)]))
    return finish("projective_svd", [(R, t)], obj, img, camera, max_rms_px=max_rms_px)
