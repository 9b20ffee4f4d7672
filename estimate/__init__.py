"""checkerpose.estimate: corners + target + camera → pose(s).

Every estimator has the signature ``fn(object_points (N, 2|3), image_points
(N, 2), camera) -> Estimate``. :data:`ESTIMATOR_SPECS` holds one
:class:`EstimatorSpec` per estimator (function, point counts, planarity,
batched form, whether it returns several exact fits), built from the metadata
each function declares (:func:`~checkerpose.estimate._spec.estimator_metadata`);
:data:`ESTIMATORS` and :data:`MIN_POINTS` are views of it, and
:func:`get_estimator` / :func:`estimator_spec` also accept a user's
``module:function``. The table below is checked against the specs
(tests/test_registry.py). The last three are the peers' (:mod:`checkerpose.estimate.peers`), registered
where ``checkerpose[peers]`` is installed.

========================  =====================================================  ========
name                      method                                                 points
========================  =====================================================  ========
``projective``            Horn (1999): DLT with t33 = 1, vanishing points          ≥ 4
``projective_svd``        Hartley-normalised DLT, nearest rotation by SVD          ≥ 4
``perspective``           minimum image error (Gauss–Newton/LM, quaternions)       ≥ 3
``church``                Church's tripod method, all solutions                    3
``church4``               Church on three points, the fourth chooses               4
``cv_iterative``          cv2.SOLVEPNP_ITERATIVE                                  ≥ 4
``cv_ippe``               cv2.SOLVEPNP_IPPE (both poses)                          ≥ 4
``cv_sqpnp``              cv2.SOLVEPNP_SQPNP                                      ≥ 3
``cv_epnp``               cv2.SOLVEPNP_EPNP                                       ≥ 4
``cv_ap3p``               cv2.solveP3P, AP3P                                      ≥ 3
``ransac``                LO-RANSAC, MSAC score, P3P, perspective on inliers     ≥ 4
``cv_ransac``             cv2.solvePnPRansac, USAC_MAGSAC                        ≥ 4
``poselib``               PoseLib least squares from checkerpose's linear start  ≥ 4
``poselib_ransac``        PoseLib LO-RANSAC (P3P), refined on the inliers        ≥ 4
``pycolmap``              COLMAP LO-RANSAC (P3P, EPnP), refined on the inliers   ≥ 4
========================  =====================================================  ========

On three points ``perspective``, ``church``, ``cv_sqpnp`` and ``cv_ap3p``
return several poses that fit exactly, in no order of preference
(:attr:`EstimatorSpec.several_exact_fits`): the data cannot choose among them.

Every estimator takes a camera with lens distortion (``Camera(..., distortion=..., model=...)``,
OpenCV's model or its fisheye) and the image points as photographed, in distorted pixels
(:mod:`checkerpose.estimate._distortion`): the points are undistorted exactly with the camera's model,
the method runs on ``camera.pinhole``, and every candidate is judged — RMS, plausibility limit, order —
in distorted pixels; ``perspective`` (and ``perspective_batch``) then minimise the image error in the
distorted pixels themselves, with the covariance from the distorted Jacobian. A point the model cannot
undistort (past a fold) makes the estimate a failure naming the point.

The robust estimators ``ransac`` and ``cv_ransac`` return the points they kept in
:attr:`Estimate.inliers` (a bool (N,) mask), their RMS over those; keyword-only ``threshold_px``,
``confidence``, ``max_iterations`` and ``seed`` (deterministic for a seed).

Every estimator refuses — a falsy :class:`Estimate` with the reason — a target
too close to degenerate for any pose to be trusted: three points near one
line, or all but one of N ≥ 4 points near one line (conditioning below
:data:`MIN_CONDITIONING`, see :func:`checkerpose.estimate._inputs.target_conditioning`).
"""

from __future__ import annotations

from checkerpose.estimate._estimate import MAX_RMS_PX, Estimate, why_not_an_estimate
from checkerpose.estimate._inputs import MIN_CONDITIONING
from checkerpose.estimate._spec import EstimatorSpec, estimator_metadata
from checkerpose.estimate.batch import BatchEstimate, perspective_batch, projective_batch
from checkerpose.estimate.church import church, church4
from checkerpose.estimate.opencv import cv_ap3p, cv_epnp, cv_ippe, cv_iterative, cv_ransac, cv_sqpnp
from checkerpose.estimate.perspective import perspective
from checkerpose.estimate.projective import projective
from checkerpose.estimate.projective_svd import projective_svd
from checkerpose.estimate.ransac import ransac
from checkerpose.estimate.registry import ESTIMATOR_SPECS, ESTIMATORS, MIN_POINTS, estimator_spec, get_estimator

__all__ = [
    "ESTIMATORS",
    "ESTIMATOR_SPECS",
    "MAX_RMS_PX",
    "MIN_CONDITIONING",
    "MIN_POINTS",
    "BatchEstimate",
    "Estimate",
    "EstimatorSpec",
    "church",
    "church4",
    "cv_ap3p",
    "cv_epnp",
    "cv_ippe",
    "cv_iterative",
    "cv_ransac",
    "cv_sqpnp",
    "estimator_metadata",
    "estimator_spec",
    "get_estimator",
    "perspective",
    "perspective_batch",
    "projective",
    "projective_batch",
    "projective_svd",
    "ransac",
    "why_not_an_estimate",
]
