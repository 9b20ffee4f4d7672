"""checkerpose.estimate: corners + target + camera → pose(s).

Every estimator has the signature ``fn(object_points (N, 2|3), image_points
(N, 2), camera) -> Estimate``; :data:`ESTIMATORS` maps names to them and
:func:`get_estimator` also accepts a user's ``module:function``.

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
========================  =====================================================  ========

Every estimator refuses — a falsy :class:`Estimate` with the reason — a target
too close to degenerate for any pose to be trusted: three points near one
line, or all but one of N ≥ 4 points near one line (conditioning below
:data:`MIN_CONDITIONING`, see :func:`checkerpose.estimate._inputs.target_conditioning`).
"""

from __future__ import annotations

from collections.abc import Callable

from checkerpose.plugins import resolve
from checkerpose.estimate._estimate import MAX_RMS_PX, Estimate
from checkerpose.estimate._inputs import MIN_CONDITIONING
from checkerpose.estimate.batch import BatchEstimate, perspective_batch, projective_batch
from checkerpose.estimate.church import church, church4
from checkerpose.estimate.opencv import cv_ap3p, cv_epnp, cv_ippe, cv_iterative, cv_sqpnp
from checkerpose.estimate.perspective import perspective
from checkerpose.estimate.projective import projective
from checkerpose.estimate.projective_svd import projective_svd

ESTIMATORS: dict[str, Callable[..., Estimate]] = {
    "projective": projective,
    "projective_svd": projective_svd,
    "perspective": perspective,
    "church": church,
    "church4": church4,
    "cv_iterative": cv_iterative,
    "cv_ippe": cv_ippe,
    "cv_sqpnp": cv_sqpnp,
    "cv_epnp": cv_epnp,
    "cv_ap3p": cv_ap3p,
}

#: Fewest points each estimator accepts (and, for church/church4, exactly that many).
MIN_POINTS = {
    "projective": 4, "projective_svd": 4, "perspective": 3, "church": 3, "church4": 4,
    "cv_iterative": 4, "cv_ippe": 4, "cv_sqpnp": 3, "cv_epnp": 4, "cv_ap3p": 3,
}


def get_estimator(name: str | Callable[..., Estimate]) -> Callable[..., Estimate]:
    """A registered name, ``"module:function"``, or a callable → the estimator."""
    return resolve(name, ESTIMATORS, "estimator")


__all__ = [
    "ESTIMATORS", "MIN_POINTS", "MAX_RMS_PX", "MIN_CONDITIONING", "Estimate", "BatchEstimate", "get_estimator",
    "projective", "projective_svd", "perspective", "church", "church4",
    "cv_iterative", "cv_ippe", "cv_sqpnp", "cv_epnp", "cv_ap3p",
    "perspective_batch", "projective_batch",
]
