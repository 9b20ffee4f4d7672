"""A robust estimator: LO-RANSAC with an MSAC score over Church's method, the perspective method on the inliers.

Real detectors mislabel corners. A least-squares method (``perspective``) gives every point the same
weight, so one corner 20 px off moves the pose by degrees. RANSAC (Fischler & Bolles 1981) instead
draws minimal sets — three correspondences, solved by Church's tripod method (Appendix B, every
solution of eqs. 21) — and keeps the pose most points agree with; here in the form of LO-RANSAC
(Chum, Matas & Kittler 2003) with the MSAC score (Torr & Zisserman 2000):

* score Σ min(r_i², τ²) (a truncated quadratic: an inlier counts by how well it fits, an outlier
  by τ² whatever its error), lower is better; ties (exact fits whose other points all lie outside τ)
  go to the lower squared error over all points;
* every new best hypothesis is locally optimised — the paper's perspective method (eq. 16,
  Gauss–Newton/LM) on its inliers, inliers re-selected, repeated — so the score compares minima, not
  raw minimal fits, and few draws suffice;
* the draws stop once an all-inlier triple has been drawn with probability ``confidence``:
  k = log(1 − p) / log(1 − w³) for the best inlier fraction w;
* the final pose is the perspective method on the inliers of the best, refined until the inlier set
  is stable: the maximum-likelihood pose of the inliers.

Few points (N ≤ :data:`EXHAUSTIVE_MAX_POINTS`) are not drawn: every triple is solved, every
solution (and the projective method's pose on all points, the homography start) refined on its
consistent points, and the lowest score wins, then the lowest full-set error. Throughout (drawn or
not) a hypothesis needs :data:`MIN_INLIERS` inliers to be chosen: a wrong solution of one triple fits
those three exactly, and with the fourth point outside τ its MSAC score can undercut the true pose's;
PoseLib and pycolmap return such poses on four points, with exactly three inliers — far off, by an
angle that grows with the tilt (a median ~56° at 30° tilt, ~86° at 45°, ~117° at 60° in
horn1999-like trials; tests/test_ransac.py measures PoseLib's rate beside ours). But the hypotheses
with fewer inliers still compete for the best score overall: where the best of them beats the chosen
pose and lies more than ``AMBIGUITY_DEG`` (10°) from it, the data support materially different poses —
on four points with one outlier, the true pose fitting three exactly and a wrong P3P branch keeping all
four within τ — and the estimate is a failure, "ambiguous: …", never either pose
(:mod:`checkerpose.estimate._ransac_kernels`, step 4b). :func:`few_point_ambiguity_reason` re-runs that
check on another estimator's result (``cv_ransac`` and the peers, N ≤ :data:`EXHAUSTIVE_MAX_POINTS`).

The result is judged by one rule shared with every robust estimator
(:mod:`checkerpose.estimate._support`): the inliers, r ≤ τ at the returned pose, must be at least
:data:`MIN_INLIERS`, more than points spread at random over the points' own region (their convex hull,
or the outliers' spread about the pose) would give within the inliers' largest residual ε (number of
false alarms NFA = (N − 3) · 4 · C(N, 3) · C(N − 3, k − 3) · (πε²/A)^(k − 3) < 1e-2) and not near one
line; else a failure saying which.

The kernels are compiled (:mod:`checkerpose.estimate._ransac_kernels`); the draws come from
numba's generator seeded with ``seed``, so a call is deterministic.

With lens distortion (:mod:`checkerpose.estimate._robust_lens`) the points are undistorted exactly by
the camera's model (a point that cannot be is a failure naming it, as for every built-in), the robust
estimate runs on the pinhole, and its pose is then refined on the reprojection error of its inliers
in the distorted pixels, the inliers re-selected there: τ, the RMS and the plausibility limit are in
distorted pixels.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from checkerpose import Camera, Pose
from checkerpose.estimate import _input_kernels, _kernels, _ransac_kernels
from checkerpose.estimate._estimate import MAX_RMS_PX, Estimate, failure, implausible_rms_reason
from checkerpose.estimate._inputs import check_camera, correspondences, degeneracy_reason, remembered_planar_target
from checkerpose.estimate._robust_lens import check_robust_options, robust_lens_aware
from checkerpose.estimate._spec import estimator_metadata
from checkerpose.estimate._support import MIN_INLIERS, support_reason
from checkerpose.rotations import _ORTHONORMAL_TOL, attitude_error

__all__ = [
    "DEFAULT_CONFIDENCE",
    "DEFAULT_MAX_ITERATIONS",
    "DEFAULT_THRESHOLD_PX",
    "EXHAUSTIVE_MAX_POINTS",
    "MIN_INLIERS",
    "few_point_ambiguity_reason",
    "ransac",
]

#: Default inlier threshold τ, px: a point whose reprojection error exceeds it is an outlier. 10σ at the
#: suite's σ = 0.2 px (a true corner is rejected with probability e^(−τ²/2σ²), nil), 4σ at 0.5 px
#: (3e-4), and under half the smallest displacement the issue's outliers have (5 px).
DEFAULT_THRESHOLD_PX = 2.0
#: Default probability that an all-inlier triple is drawn before the draws stop.
DEFAULT_CONFIDENCE = 0.9999
#: Default most triples drawn (w = 0.3 needs ~340 at the default confidence, w = 0.1 ~9 200).
DEFAULT_MAX_ITERATIONS = 10_000
#: Up to this many points every triple is solved (C(6, 3) = 20) instead of drawn: ``confidence`` and
#: ``max_iterations`` are then not used.
EXHAUSTIVE_MAX_POINTS = 6


def _validated(object_points: ArrayLike, image_points: ArrayLike, camera: object):
    """(obj (N, 2) mm, img (N, 2) px, camera, degeneracy reason): the checks every estimator makes, the
    compiled ones first; anything they do not pass goes to ``correspondences``, which raises in its words."""
    target = remembered_planar_target(object_points)
    if type(camera) is Camera and not camera.distortion and target is not None and len(target[0]) >= ransac.min_points:
        obj, reason = target
        img = np.asarray(image_points, dtype=np.float64) if not isinstance(image_points, np.ndarray) else image_points
        if img.dtype == np.float64 and img.shape == obj.shape:
            img = np.ascontiguousarray(img)
            if _input_kernels.image_points_code(img) == _input_kernels.POINTS_OK:
                return obj, img, camera, reason
    obj, img, camera = correspondences(object_points, image_points, check_camera(camera), ransac.min_points)
    return obj, img, camera, degeneracy_reason(obj)


def _pinhole_ransac(obj: NDArray, img: NDArray, camera: Camera, threshold_px, confidence, max_iterations, seed):
    """The compiled estimate on a pinhole camera: (status, R, t, squared residuals (N,) px², draws, rival (3,):
    the angle °, inlier count and score of the rival that makes it ambiguous)."""
    R = np.empty((3, 3))
    t = np.empty(3)
    r2 = np.empty(len(obj))
    rival = np.empty(3)
    status, draws = _ransac_kernels.ransac_kernel(
        obj,
        img,
        camera.fx,
        camera.fy,
        camera.cx,
        camera.cy,
        float(threshold_px),
        float(confidence),
        int(max_iterations),
        int(seed),
        len(obj) <= EXHAUSTIVE_MAX_POINTS,
        R,
        t,
        r2,
        rival,
    )
    return status, R, t, r2, int(draws), rival


def _ambiguity_text(count: int, threshold_px: float, rival: NDArray) -> str:
    return (
        f"ambiguous: a pose with {count} points within {threshold_px:g} px and a pose {rival[0]:.1f}° from it "
        f"fitting {int(rival[1])} points with a lower score (MSAC {rival[2]:.3g} px²) are both supported by the "
        f"data (poses more than {_ransac_kernels.AMBIGUITY_DEG:g}° apart are materially different)"
    )


def few_point_ambiguity_reason(object_points: NDArray, image_points: NDArray, camera: Camera, R: NDArray, threshold_px):
    """Why another robust estimator's rotation ``R`` on few points is not the answer, or "" (the check of
    ``ransac``'s step 4b, re-run on its result).

    For N ≤ :data:`EXHAUSTIVE_MAX_POINTS` points of a planar target (N, 2) or (N, 3) with z = 0 mm, image points
    (N, 2) px: every triple is solved and refined as in :func:`ransac`; "ambiguous: …" when the data support
    materially different poses (a three-point fit beats the best pose with :data:`MIN_INLIERS` inliers and lies
    more than ``AMBIGUITY_DEG`` from it), or when that best pose lies more than ``AMBIGUITY_DEG`` from ``R``. More
    points, a non-planar target, or no pose with MIN_INLIERS inliers: "" (the support rule judges those). With
    lens distortion the search runs on the exactly undistorted pixels (τ there).
    """
    obj = np.asarray(object_points, dtype=np.float64)
    if len(obj) > EXHAUSTIVE_MAX_POINTS or (obj.shape[1] == 3 and obj[:, 2].any()):
        return ""
    obj = np.ascontiguousarray(obj[:, :2])
    img = np.ascontiguousarray(image_points, dtype=np.float64)
    if camera.is_distorted:
        img, undistorted = camera.undistort_pixels(img)
        if not undistorted.all():
            return ""
        img, camera = np.ascontiguousarray(img), camera.pinhole
    status, R_ours, _, r2, _, rival = _pinhole_ransac(
        obj, img, camera, threshold_px, DEFAULT_CONFIDENCE, DEFAULT_MAX_ITERATIONS, 0
    )
    if status == _ransac_kernels.AMBIGUOUS:
        return _ambiguity_text(int(np.sum(r2 <= threshold_px**2)), threshold_px, rival)
    if status == _ransac_kernels.OK:
        angle = float(np.degrees(attitude_error(R_ours, np.asarray(R))))
        if angle > _ransac_kernels.AMBIGUITY_DEG:
            return (
                f"ambiguous: every triple of the {len(obj)} points solved, the best pose with {MIN_INLIERS} or more "
                f"points within {threshold_px:g} px lies {angle:.1f}° from this one (poses more than "
                f"{_ransac_kernels.AMBIGUITY_DEG:g}° apart are materially different)"
            )
    return ""


@robust_lens_aware(refine=True)
@estimator_metadata(min_points=4, method="LO-RANSAC, MSAC score, P3P, perspective on inliers")
def ransac(
    object_points: ArrayLike,
    image_points: ArrayLike,
    camera: Camera,
    *,
    threshold_px: float = DEFAULT_THRESHOLD_PX,
    confidence: float = DEFAULT_CONFIDENCE,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    seed: int = 0,
    max_rms_px: float = MAX_RMS_PX,
) -> Estimate:
    """The pose most points agree with, refined on them; the outliers named (module docstring).

    Parameters
    ----------
    threshold_px : float
        Inlier threshold τ on the reprojection error, px (default :data:`DEFAULT_THRESHOLD_PX`).
    confidence : float
        Probability in (0, 1) that an all-inlier triple was drawn when the draws stop (default
        :data:`DEFAULT_CONFIDENCE`); not used for N ≤ :data:`EXHAUSTIVE_MAX_POINTS` (every triple).
    max_iterations : int
        Most triples drawn (default :data:`DEFAULT_MAX_ITERATIONS`); not used for N ≤
        :data:`EXHAUSTIVE_MAX_POINTS` (every triple is solved).
    seed : int
        Seed of the draws, in [0, 2³² − 1]: the same inputs and seed give the same result.

    Returns
    -------
    Estimate
        One pose; ``inliers`` (N,) bool marks the points within τ of it (r ≤ τ at the returned pose);
        ``rms`` is over the inliers (px, distorted pixels with lens distortion); ``iterations`` the
        triples tried; no covariance. A failure, with the reason, when the inliers are no evidence of the
        pose (:func:`~checkerpose.estimate._support.support_reason`: fewer than :data:`MIN_INLIERS`, as
        many as points at random over the points' own region would give, or near one line), and
        "ambiguous: …" when a three-point fit more than 10° away scores better (module docstring).
    """
    check_robust_options(threshold_px, confidence, max_iterations, seed)
    obj, img, camera, reason = _validated(object_points, image_points, camera)
    if reason:
        return failure("ransac", reason)
    status, R, t, r2, draws, rival = _pinhole_ransac(obj, img, camera, threshold_px, confidence, max_iterations, seed)
    if status == _ransac_kernels.NO_HYPOTHESIS:
        return failure(
            "ransac",
            f"no pose of any triple of points has {MIN_INLIERS} points within {threshold_px:g} px (a pose fits "
            "any three points exactly, so three are no evidence)",
        )
    if status == _ransac_kernels.AMBIGUOUS:
        return failure("ransac", _ambiguity_text(int(np.sum(r2 <= threshold_px**2)), threshold_px, rival), draws)
    inliers = r2 <= threshold_px**2
    count = int(inliers.sum())
    if reason := support_reason(obj, img, inliers, threshold_px, r2):
        return failure("ransac", reason, draws)
    rms = np.empty(1)
    codes = np.empty(1, dtype=np.int64)
    points = np.zeros((count, 3))
    points[:, :2] = obj[inliers]
    _kernels.check_candidates_kernel(
        R[None],
        t[None],
        points,
        img[inliers][None],
        camera.fx,
        camera.fy,
        camera.cx,
        camera.cy,
        _ORTHONORMAL_TOL,
        rms,
        codes,
    )  # finite, a rotation, every inlier in front; the RMS over the inliers
    if codes[0] != _kernels.CANDIDATE_OK:
        return failure("ransac", "the robust estimate is not a proper pose with its inliers in front of the camera")
    inlier_rms = float(rms[0])
    if reason := implausible_rms_reason(inlier_rms, max_rms_px):
        return failure("ransac", reason, draws)
    return Estimate(
        ok=True,
        poses=(Pose._of_checked(R, t),),
        rms=inlier_rms,
        rms_all=(inlier_rms,),
        iterations=draws,
        method="ransac",
        inliers=inliers,
    )
