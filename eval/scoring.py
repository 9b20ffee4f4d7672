"""Scoring one item, in three steps: detect, estimate, score.

0. The item's sensor image is read (grey or colour) and, when the run names one, given to the user's
   image pipeline (:mod:`checkerpose.eval.pipeline`) once; its image, made grey
   (:func:`~checkerpose.eval.pipeline.to_grey`), is what every detector sees.
1. :func:`detect` calls a detector, checks what it returned
   (:func:`checkerpose.detect._detection.why_not_a_detection`) and measures the corners against the true
   corners (both in the image's own, distorted pixels) → a :class:`DetectionResult`; through a lens,
   each corner is also undistorted (:meth:`Camera.undistort_pixels`, exact to 1e-12 normalised).
2. :func:`estimate` calls an estimator on one point subset (:mod:`checkerpose.subsets`), checks what
   it returned (:func:`checkerpose.estimate._estimate.why_not_an_estimate`), chooses the pose to score
   or refuses one behind the camera (:func:`checkerpose.eval.metrics.scored_pose`) and recomputes its
   reprojection RMS → an :class:`EstimateResult`.
3. :func:`score` measures the chosen pose against the truth, beside the CRLB of that item and subset
   at the measured corner noise, and against the perspective estimate of the same corners → one
   result row (:data:`checkerpose.eval.results.COLUMNS`).

With ``photometric``, :func:`score_item` also computes the item's photometric bound once
(:func:`photometric_columns`: the least mean δθ any unbiased detector + estimator can reach on the item's raw
pixels on average over the noise, from its truth alone) and puts it on every row of the item
(``photometric_crlb_rot_deg``), or why there is none (``photometric_reason``).

:func:`score_item` runs the three for every detector × subset × estimator of an item. Nothing
untrusted is scored and nothing raises for a bad item or a broken plugin (detector, estimator or
pipeline): each becomes a failed row (``ok`` false) with its reason. How a plugin is called (in this
process or a supervised worker, with a time limit) is the caller's: the steps take a
:data:`PluginCall`, and :class:`PluginCalls` remembers which plugins are not to be called again on
this item.

Lens distortion
---------------
With a distorted camera (``item.camera.is_distorted``) a built-in estimator is given the distorted
detected corners and the distorted camera (it handles the lens itself); a user's estimator is given the
corners undistorted (:meth:`Camera.undistort_pixels`) and the pinhole camera (:attr:`Camera.pinhole`), so
that a plugin written for eq. 2 needs to know nothing of the lens. A detected corner where the lens model
cannot be inverted (past a fold of the model) is used by no estimator; the rows say how many. The
reprojection RMS is measured in the image's distorted pixels whichever the estimator, through the lens.

Outliers
--------
With outlier injection (:class:`checkerpose.eval.outliers.OutlierSettings`) the found corners of each
detection have ``round(fraction · found)`` of them moved after detection (:func:`with_outliers`), from the
stream of that item × detector (``settings.rng(item name, detector)``: the same whatever the worker or
order). The estimators get the moved corners (through a lens, undistorted again); the corner residuals
(``du``, ``dv``, ``corner_rms_px``) stay the detector's own error, each corner row flagged ``outlier``. A
row carries ``n_outliers`` (moved corners among those given), and for an estimator that returns its kept
points (:attr:`checkerpose.estimate.Estimate.inliers`) ``n_inliers`` and, with injection,
``inlier_precision`` and ``inlier_recall`` (:func:`checkerpose.eval.outliers.inlier_scores`). Such an
estimator's ``reproj_rms_px`` is measured on the points it kept (with or without injection).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from checkerpose import Camera, Pose
from checkerpose.detect import get_detector
from checkerpose.detect._detection import why_not_a_detection
from checkerpose.estimate import ESTIMATOR_SPECS, EstimatorSpec, estimator_spec
from checkerpose.estimate._estimate import why_not_an_estimate
from checkerpose.eval.crlb import cramer_rao_bound
from checkerpose.eval.items import Item, read_image
from checkerpose.eval.metrics import attitude_error_deg, scored_pose, translation_error_mm, translation_error_percent
from checkerpose.eval.outliers import OutlierSettings, inlier_scores
from checkerpose.eval.pipeline import (
    already_applied_reason,
    load_pipeline,
    pipeline_label,
    pipeline_metadata,
    to_grey,
    why_not_an_image,
)
from checkerpose.eval.results import COLUMNS, PLUGIN_ERROR_PREFIX, POSE_COLUMNS
from checkerpose.eval.symmetry import attitude_error_up_to_symmetry, nearest_labelling
from checkerpose.projection import project
from checkerpose.subsets import SUBSETS, subset_indices

__all__ = [
    "CRLB_SAMPLES",
    "PHOTOMETRIC_NOT_SCORED",
    "PHOTOMETRIC_OFF",
    "REFERENCE_ESTIMATOR",
    "DetectionResult",
    "EstimateResult",
    "ItemScore",
    "PluginCall",
    "PluginCalls",
    "PluginError",
    "PluginTimeout",
    "detect",
    "estimate",
    "failed_rows",
    "is_builtin_estimator",
    "photometric_columns",
    "score",
    "score_item",
    "with_outliers",
]

#: The estimator every other one is compared with (``agreement_deg``: what photographs without truth report).
REFERENCE_ESTIMATOR = "perspective"
#: Draws of the CRLB's expected mean attitude error (relative precision ≈ 0.5/√samples ≈ 0.2 %).
CRLB_SAMPLES = 50_000


class PluginError(Exception):
    """A detector, estimator or pipeline that raised, returned the wrong type or did not return in time; the
    message starts with :data:`~checkerpose.eval.results.PLUGIN_ERROR_PREFIX`."""


class PluginTimeout(PluginError):
    """A detector, estimator or pipeline that did not return in time."""


#: ``call(name, function, args) -> value``: calls a plugin. Raises :class:`PluginError` (or
#: :class:`PluginTimeout`) for a plugin at fault, and passes on a built-in's ValueError (its documented
#: refusal of an input, e.g. degenerate corners).
PluginCall = Callable[[str, Callable, tuple], object]


@dataclass
class PluginCalls:
    """Calls plugins for one item, and does not call again one that did not return in time.

    Attributes
    ----------
    call : PluginCall
    not_again : dict of str to str
        Plugin → the reason of its rows: not called (again) on this item. Starts with the plugins
        that ended or hung a worker process before (their reasons given by the caller).
    """

    call: PluginCall
    not_again: dict[str, str] = field(default_factory=dict)

    def __call__(self, name: str, function: Callable, args: tuple) -> object:
        """``function(*args)`` through :attr:`call`; :class:`PluginError` with the recorded reason for a
        plugin not to be called again."""
        if name in self.not_again:
            raise PluginError(self.not_again[name])
        try:
            return self.call(name, function, args)
        except PluginTimeout as error:
            self.not_again[name] = (
                f"{PLUGIN_ERROR_PREFIX}{name} not called again on this item: "
                f"{str(error).removeprefix(PLUGIN_ERROR_PREFIX)}"
            )
            raise


# ----------------------------------------------------------------------------------------------- records


@dataclass(frozen=True)
class DetectionResult:
    """What one detector gave on one image.

    Attributes
    ----------
    detector : str
    reason : str
        Why nothing can be estimated from it ("" when some corners were found).
    status : str or None
        The detection's status (ok, partial, not_found); None when the detector gave no usable detection.
    corners : ndarray, shape (N, 2), or None
        Detected corners in :meth:`Target.corners` order, pixels, as detected (through the lens: distorted).
    found : ndarray of bool, shape (N,), or None
    corner_rms_px : float or None
        ``sqrt(mean ‖detected − true‖²)`` over the found corners, with ground truth (distorted pixels through
        a lens: the detected and the true corners as the image shows them).
    corner_sigma_px : float or None
        The corner noise per coordinate, ``corner_rms_px / √2``.
    residuals : list of dict
        One row per found corner (:data:`checkerpose.eval.results.CORNER_COLUMNS` without ``run_id``),
        with ground truth.
    usable : ndarray of bool, shape (N,), or None
        The found corners the estimators get: all found ones, but (through a lens) those where the lens model
        cannot be inverted. None: as ``found``.
    undistorted : ndarray, shape (N, 2), or None
        Through a lens, the pinhole pixels of the same rays as ``corners`` (NaN where not ``usable``): what a
        user's estimator gets. None without distortion.
    note : str
        Said on every row of this detection (e.g. corners left out where the lens cannot be undistorted).
    outliers : ndarray of bool, shape (N,), or None
        The corners outlier injection moved (:func:`with_outliers`; ``corners`` holds them moved); None
        without injection.
    """

    detector: str
    reason: str = ""
    status: str | None = None
    corners: NDArray[np.float64] | None = None
    found: NDArray[np.bool_] | None = None
    corner_rms_px: float | None = None
    corner_sigma_px: float | None = None
    residuals: list[dict] = field(default_factory=list)
    usable: NDArray[np.bool_] | None = None
    undistorted: NDArray[np.float64] | None = None
    note: str = ""
    outliers: NDArray[np.bool_] | None = None

    @property
    def estimated_from(self) -> NDArray[np.bool_] | None:
        """The corners the estimators get (:attr:`usable`, else :attr:`found`)."""
        return self.found if self.usable is None else self.usable

    @property
    def columns(self) -> dict:
        """The detection's columns of every row it gives."""
        return {
            "detector": self.detector,
            "detect_status": self.status,
            "corner_rms_px": self.corner_rms_px,
            "corner_sigma_px": self.corner_sigma_px,
            "fraction_seen": None if self.found is None or not len(self.found) else float(self.found.mean()),
        }


@dataclass(frozen=True)
class EstimateResult:
    """What one estimator gave on one point subset.

    Attributes
    ----------
    estimator : str
        The estimator as the caller named it (the row's ``estimator``), not necessarily its spec's name.
    ok : bool
        Whether a pose is scored.
    reason : str
        Why not ("" when ok).
    pose : Pose or None
        The pose scored: one the estimator returned, in front of the camera, chosen by
        :func:`~checkerpose.eval.metrics.scored_pose`.
    n_solutions : int or None
        How many poses the estimator returned (None when it returned no usable Estimate).
    reproj_rms_px : float or None
        The scored pose's reprojection RMS on the given corners, recomputed here (eqs. 1–2), pixels; for an
        estimator that returns its kept points (``inliers``, at least one), on those.
    inliers : ndarray of bool, shape (N,), or None
        The given points the estimator kept (:attr:`checkerpose.estimate.Estimate.inliers`), when a pose is
        scored and the estimator returns them.
    """

    estimator: str
    ok: bool
    reason: str = ""
    pose: Pose | None = None
    n_solutions: int | None = None
    reproj_rms_px: float | None = None
    inliers: NDArray[np.bool_] | None = None


@dataclass(frozen=True)
class ItemScore:
    """The result rows of one item (:data:`~checkerpose.eval.results.COLUMNS`) and its per-corner residuals."""

    rows: list[dict]
    corners: list[dict] = field(default_factory=list)


# ----------------------------------------------------------------------------------------------- columns


def _pose_columns(prefix: str, pose: Pose | None) -> dict:
    """``{prefix}_rvec_x/y/z`` (rad) and ``{prefix}_tx/ty/tz_mm`` of ``pose`` (None when there is none)."""
    values = (None,) * 6 if pose is None else (*map(float, pose.rvec), *map(float, pose.t))
    return dict(zip(POSE_COLUMNS[prefix], values))


def _item_columns(item: Item) -> dict:
    """The item's columns of every row: its name, image, true pose, tilt and distance."""
    tilt = distance = None
    if item.pose is not None:
        tilt = math.degrees(math.acos(min(1.0, abs(float(item.pose.R[2, 2])))))
        distance = float(np.linalg.norm(item.pose.t))
    return {
        "item": item.name,
        "image": Path(item.image_path).name if item.image_path else None,
        **_pose_columns("true", item.pose),
        "tilt_deg": tilt,
        "distance_mm": distance,
        "symmetric": None if item.target is None else item.target.symmetric,
        "fraction_visible": None if item.visible is None or not len(item.visible) else float(item.visible.mean()),
    }


def _finish(rows: list[dict], photometric: dict | None = None) -> list[dict]:
    """Rows with every column (in order), the item's ``photometric`` columns (:func:`photometric_columns`;
    None: :data:`PHOTOMETRIC_NOT_SCORED`) and reasons on one line."""
    photometric = photometric or {"photometric_crlb_rot_deg": None, "photometric_reason": PHOTOMETRIC_NOT_SCORED}
    one_line = ("reason", "photometric_reason")
    return [
        {
            column: (" ".join(row[column].split()) if column in one_line and row.get(column) else row.get(column))
            for column in COLUMNS
        }
        for row in (row | photometric for row in rows)
    ]


# ----------------------------------------------------------------------------------------------- the pixels' bound

#: The ``photometric_reason`` of an item the run did not score (its rows say why): no bound was computed.
PHOTOMETRIC_NOT_SCORED = "not computed: the item was not scored"
#: The ``photometric_reason`` of every item of a run told not to compute the bound.
PHOTOMETRIC_OFF = "not computed: the photometric bound was turned off for this run"


def _no_bound(reason: str) -> dict:
    return {"photometric_crlb_rot_deg": None, "photometric_reason": reason}


def photometric_columns(item: Item) -> dict:
    """The item's ``photometric_crlb_rot_deg`` (degrees) and ``photometric_reason`` (its row columns): the mean
    attitude error δθ of an efficient estimator on the item's raw pixels
    (:func:`checkerpose.eval.photometric.photometric_bound` of the item: its truth's ``sensor``, ``render`` and
    ``motion`` records, with its occluder) and "", or None and why there is none.

    The bound depends on the truth alone (neither the image file nor a detector), so it is computed once per
    item and is the same at any worker count. The bound's own refusal
    (:class:`~checkerpose.eval.photometric.UnmodelledImage`: no sensor noise, motion blur, defocus, …) is the
    reason as it words it; any other exception is a checkerpose bug, recorded as ``internal error …`` and never
    as a number; so is a bound that is not a finite number > 0.
    """
    from checkerpose.eval.photometric import UnmodelledImage, photometric_bound

    try:  # the bound reads the item's truth records itself, and words why it cannot use them
        value = float(photometric_bound(item).mean_attitude_error_deg)
    except UnmodelledImage as error:
        return _no_bound(str(error) or type(error).__name__)
    except Exception as error:  # a checkerpose bug: said as the reason, never a number
        return _no_bound(f"internal error computing the photometric bound: {type(error).__name__}: {error}")
    if not math.isfinite(value) or value <= 0:
        return _no_bound(f"internal error computing the photometric bound: it is {value!r}, not a finite number > 0")
    return {"photometric_crlb_rot_deg": value, "photometric_reason": ""}


def _failed_row(base: dict, reason: str, **columns) -> dict:
    return {**base, "estimator": "", "subset": "", "n_points": 0, **columns, "ok": False, "reason": reason}


def failed_rows(item: Item, detectors: Iterable[str], reason: str, photometric: dict | None = None) -> list[dict]:
    """One failed row per detector of ``item``, all with ``reason`` (an item that cannot be scored); the
    ``photometric`` columns (:func:`photometric_columns`) default to :data:`PHOTOMETRIC_NOT_SCORED`."""
    base = _item_columns(item)
    return _finish([_failed_row(base, reason, detector=d) for d in detectors], photometric)


# ----------------------------------------------------------------------------------------------- step 1


def _through_the_lens(
    corners: NDArray[np.float64], found: NDArray[np.bool_], camera: Camera
) -> tuple[NDArray[np.bool_], NDArray[np.float64], str]:
    """The usable corners, their pinhole pixels (:meth:`Camera.undistort_pixels`, NaN where unusable) and a
    note naming the found corners where the lens model cannot be inverted ("" when there are none)."""
    undistorted = np.full_like(corners, np.nan)
    ok = np.zeros(len(corners), dtype=bool)
    if found.any():
        undistorted[found], ok[found] = camera.undistort_pixels(corners[found])
    lost = found & ~ok
    if not lost.any():
        return found.copy(), undistorted, ""
    first = int(np.flatnonzero(lost)[0])
    note = (
        f"{int(lost.sum())} of {int(found.sum())} found corners not used: the {camera.model} lens model cannot be "
        f"undistorted there (past a fold of the model; e.g. corner {first} at ({corners[first, 0]:.6g}, "
        f"{corners[first, 1]:.6g}) px)"
    )
    return found & ok, undistorted, note


def detect(item: Item, image: np.ndarray, name: str, calls: PluginCalls) -> DetectionResult:
    """Step 1: detector ``name`` on ``image`` (its own copy) → a :class:`DetectionResult`.

    A plugin error, a built-in's refusal, a board not found or no corner found give a result with a
    ``reason``; otherwise the corners as detected, their undistorted pixels through a lens (a corner where
    the lens model cannot be inverted is not used, with a ``note``) and, with ground truth, their residuals
    against it (distorted pixels: the detected and true corners as the image shows them).
    """
    function = get_detector(name)
    kinds = getattr(function, "target_kinds", None)  # declared: refused before the call, whoever wrote it
    if kinds is not None and item.target.kind not in kinds:
        return DetectionResult(
            name,
            f"{name}: expected a target of kind {' or '.join(map(repr, kinds))} for the {name} detector, found "
            f"kind {item.target.kind!r}",
        )
    try:
        # each detector its own copy: one that writes into the image cannot change what the next one sees
        value = calls(name, function, (image.copy(), item.target))
    except PluginError as error:
        return DetectionResult(name, str(error))
    except ValueError as error:  # a built-in detector refusing the image
        return DetectionResult(name, f"{name}: {error}")
    problem = why_not_a_detection(value, item.target)
    if problem:
        return DetectionResult(name, f"{PLUGIN_ERROR_PREFIX}{name} {problem}")
    found = np.asarray(value.found)
    corners = np.asarray(value.corners, dtype=np.float64)
    if item.target.symmetric and item.corners is not None:
        # a symmetric board's labels are known only up to its symmetry: score the labelling nearest the truth
        corners, found, _ = nearest_labelling(corners, found, item.corners, item.target)
    usable, undistorted, note = found, None, ""
    if item.camera.is_distorted:
        usable, undistorted, note = _through_the_lens(corners, found, item.camera)
    rms = sigma = None
    residuals = []
    if item.corners is not None and found.any():
        errors = corners[found] - item.corners[found]
        rms = float(np.sqrt(np.mean(np.sum(errors**2, axis=1))))
        sigma = rms / math.sqrt(2.0)
        residuals = [
            {
                "item": item.name,
                "detector": name,
                "corner": int(k),
                "u_true": float(item.corners[k, 0]),
                "v_true": float(item.corners[k, 1]),
                "du": float(corners[k, 0] - item.corners[k, 0]),
                "dv": float(corners[k, 1] - item.corners[k, 1]),
            }
            for k in np.flatnonzero(found)
        ]
    reason = ""
    if value.status == "not_found" or not found.any():
        reason = value.reason or f"{name}: board not found"
    elif not usable.any():
        reason = f"{name}: {note}"
    return DetectionResult(name, reason, value.status, corners, found, rms, sigma, residuals, usable, undistorted, note)


# ----------------------------------------------------------------------------------------------- step 2


def _reprojection_rms(
    object_points: NDArray[np.float64], image_points: NDArray[np.float64], pose: Pose, camera: Camera
) -> float:
    """``sqrt(Σ‖π(R X_i + t) − u_i‖² / N)``, pixels (eqs. 1–2): run's own figure, whatever the estimator says."""
    return float(np.sqrt(np.mean(np.sum((project(object_points, pose, camera) - image_points) ** 2, axis=1))))


def estimate(
    spec: EstimatorSpec,
    object_points: NDArray[np.float64],
    image_points: NDArray[np.float64],
    camera: Camera,
    calls: PluginCalls,
    R_true: NDArray[np.float64] | None = None,
    *,
    name: str | None = None,
    measured: tuple[NDArray[np.float64], Camera] | None = None,
) -> EstimateResult:
    """Step 2: estimator ``spec`` on N correspondences → an :class:`EstimateResult`.

    Parameters
    ----------
    spec : EstimatorSpec
    object_points : ndarray, shape (N, 3)
        Target points, mm.
    image_points : ndarray, shape (N, 2)
        Their detected images as the estimator gets them, pixels.
    camera : Camera
        The camera the estimator gets.
    calls : PluginCalls
    R_true : ndarray, shape (3, 3), or None
        The true rotation, which :func:`~checkerpose.eval.metrics.scored_pose` uses to choose among several
        exact fits.
    name : str, optional
        The estimator as the caller named it (a registered name or ``module:function``): the result's
        ``estimator``, the name its plugin calls go by and its reasons say (default ``spec.name``).
    measured : (ndarray (N, 2), Camera), optional
        The image points and camera the reprojection RMS is measured with (default: ``image_points`` and
        ``camera``): the distorted corners and camera when the estimator was given undistorted ones.

    A pose that puts a target point on or behind the camera (z ≤ 0) is not a solution
    (:func:`~checkerpose.eval.metrics.scored_pose`): the estimator's first pose is refused when it is one,
    and of several exact fits on three points those behind are dropped (none left: refused).
    """
    name = spec.name if name is None else name
    try:
        value = calls(name, spec.function, (object_points, image_points, camera))
    except PluginError as error:
        return EstimateResult(name, False, str(error))
    except ValueError as error:  # a built-in estimator refusing its input, e.g. degenerate corners
        return EstimateResult(name, False, str(error))
    problem = why_not_an_estimate(value, len(object_points))
    if problem:
        return EstimateResult(name, False, f"{PLUGIN_ERROR_PREFIX}{name} {problem}")
    solutions = len(value.poses) if isinstance(value.poses, (tuple, list)) else 0  # a failure may carry none
    if not value.ok:
        return EstimateResult(name, False, value.reason or f"{name} failed (no reason)", n_solutions=solutions)
    pose, why_not = scored_pose(spec, value.poses, object_points, R_true, name=name)
    if pose is None:
        return EstimateResult(name, False, why_not, n_solutions=solutions)
    measured_points, measured_camera = (image_points, camera) if measured is None else measured
    inliers = None if value.inliers is None else np.asarray(value.inliers, dtype=bool)
    fitted = slice(None) if inliers is None or not inliers.any() else inliers  # a robust estimator: what it kept
    return EstimateResult(
        name,
        True,
        value.reason,
        pose,
        solutions,
        _reprojection_rms(object_points[fitted], measured_points[fitted], pose, measured_camera),
        inliers,
    )


def is_builtin_estimator(spec: EstimatorSpec) -> bool:
    """Whether ``spec`` is one of checkerpose's estimators (however it was named): given a lens, a built-in
    handles it itself; a user's estimator gets undistorted corners and the pinhole camera."""
    return any(spec.function is builtin.function for builtin in ESTIMATOR_SPECS.values())


# ----------------------------------------------------------------------------------------------- step 3


def score(
    item: Item,
    detection: DetectionResult,
    subset: str,
    n_points: int,
    result: EstimateResult,
    crlb_rot_deg: float | None,
    reference: Pose | None,
    outliers: NDArray[np.bool_] | None = None,
) -> dict:
    """Step 3: the result row of ``result`` — its errors against the item's truth (when it has one), its
    agreement with the ``reference`` (perspective) pose of the same corners and, with ``outliers`` (the
    moved ones of the ``n_points`` corners given) or kept points, its inlier columns."""
    pose = result.pose
    row = {
        **_item_columns(item),
        **detection.columns,
        "estimator": result.estimator,
        "subset": subset,
        "n_points": n_points,
        "ok": result.ok,
        "reason": result.reason,
        "crlb_rot_deg": crlb_rot_deg,
        "reproj_rms_px": result.reproj_rms_px,
        "n_solutions": result.n_solutions,
        **_pose_columns("est", pose),
    }
    if pose is not None and item.pose is not None:
        if item.target.symmetric and item.corners is None:  # no true corners to relabel against: up to symmetry
            row["rot_err_deg"] = float(attitude_error_up_to_symmetry(item.pose.R, pose.R, item.target)[0])
        else:
            row["rot_err_deg"] = float(attitude_error_deg(item.pose.R, pose.R))
        row["trans_err_mm"] = float(translation_error_mm(item.pose.t, pose.t))
        row["trans_err_percent"] = float(translation_error_percent(item.pose.t, pose.t))
    if pose is not None and reference is not None:
        row["agreement_deg"] = float(attitude_error_deg(reference.R, pose.R))
    return row | _inlier_columns(result.inliers, outliers)


def _inlier_columns(inliers: NDArray[np.bool_] | None, outliers: NDArray[np.bool_] | None) -> dict:
    """``n_outliers`` (with injection), ``n_inliers`` (with kept points) and, with both, ``inlier_precision``
    and ``inlier_recall`` (None where undefined: nothing kept, or every point moved)."""
    columns: dict = {}
    if outliers is not None:
        columns["n_outliers"] = int(np.sum(outliers))
    if inliers is not None:
        columns["n_inliers"] = int(np.sum(inliers))
        if outliers is not None:
            scores = inlier_scores(inliers, outliers)
            columns |= {"inlier_precision": scores.precision, "inlier_recall": scores.recall}
    return columns


# ----------------------------------------------------------------------------------------------- one item


class _Bounds:
    """The CRLB mean attitude error of an item's point sets at σ = 1 px, each computed once (it scales
    linearly with σ)."""

    def __init__(self, item: Item):
        self.item, self.unit = item, {}

    def at(self, index: NDArray[np.intp], sigma_px: float | None) -> float | None:
        """The bound for the target points ``index`` at ``sigma_px`` (None without truth or σ)."""
        if self.item.pose is None or not sigma_px:
            return None
        key = index.tobytes()
        if key not in self.unit:
            self.unit[key] = cramer_rao_bound(
                self.item.target.corners()[index], self.item.pose, self.item.camera, 1.0, samples=CRLB_SAMPLES
            ).mean_attitude_error_deg
        return self.unit[key] * sigma_px


#: An estimator as the caller named it, and its spec.
NamedSpec = tuple[str, EstimatorSpec]


def _subset_rows(
    item: Item, detection: DetectionResult, subset: str, specs: list[NamedSpec], calls: PluginCalls, bounds: _Bounds
) -> list[dict]:
    """The rows of every estimator that accepts the subset's point count, on one detection; the agreement is
    with the reference estimator's function (:data:`REFERENCE_ESTIMATOR`), however it was named."""
    complete = bool(detection.found.all())  # every corner of the board found (the lens may still lose some)
    if subset == "all" and not complete:  # a partial view: did the detector miss corners the image shows?
        return _missed_in_view(item, detection)
    if subset == "visible" and complete:
        return []  # a whole board is scored as ``all``, a partial view as ``visible``: one of the two, never both
    try:
        index = subset_indices(item.target.corners(), subset, detection.found)
    except ValueError as error:  # e.g. a board of one row has no four outer corners
        return [_failed_row({**_item_columns(item), **detection.columns}, f"subset {subset}: {error}", subset=subset)]
    usable = index[detection.estimated_from[index]]
    if subset not in ("all", "visible") and len(usable) < len(index):  # all: lens-lost corners noted, not failed
        missing = index[~detection.found[index]]
        if item.visible is not None and not item.visible[missing].all():
            return []  # a corner of the subset is out of view (the truth says so): nothing to ask of the detector
        lens_lost = detection.found[index].sum() > len(usable)
        found = int(detection.found[index].sum())
        return [
            _failed_row(
                {**_item_columns(item), **detection.columns},
                f"subset {subset} incomplete: {found} of {len(index)} corners found"
                + (f" ({detection.note})" if lens_lost else ""),
                subset=subset,
                n_points=len(usable),
            )
        ]
    object_points, image_points = item.target.corners()[usable], detection.corners[usable]
    camera = item.camera
    R_true = item.pose.R if item.pose is not None else None
    accepting = [(name, spec) for name, spec in specs if spec.accepts(len(usable))]
    results = []
    for name, spec in accepting:
        if camera.is_distorted and not is_builtin_estimator(spec):  # a user's estimator: eq. 2's pinhole view
            pinhole = detection.undistorted[usable]
            given = estimate(
                spec,
                object_points,
                pinhole,
                camera.pinhole,
                calls,
                R_true,
                name=name,
                measured=(image_points, camera),
            )
        else:
            given = estimate(spec, object_points, image_points, camera, calls, R_true, name=name)
        results.append(given)
    reference_function = estimator_spec(REFERENCE_ESTIMATOR).function
    reference = next(
        (result.pose for (_, spec), result in zip(accepting, results) if spec.function is reference_function), None
    )
    crlb = bounds.at(usable, detection.corner_sigma_px)
    moved = None if detection.outliers is None else detection.outliers[usable]
    rows = [score(item, detection, subset, len(usable), result, crlb, reference, moved) for result in results]
    if detection.note:
        for row in rows:
            row["reason"] = "; ".join(part for part in (row["reason"], detection.note) if part)
    return rows


def with_outliers(item: Item, detection: DetectionResult, settings: OutlierSettings) -> DetectionResult:
    """``detection`` with outliers injected into its found corners (:meth:`OutlierSettings.inject`, stream
    ``(item.name, detector)``): the corners moved, :attr:`DetectionResult.outliers` set, each residual row
    flagged ``outlier`` (its ``du``, ``dv`` still the detector's own error) and, through a lens, the moved
    corners undistorted again (a moved corner where the lens model cannot be inverted is not used)."""
    found = detection.found
    corners = detection.corners.copy()
    moved_found, mask_found = settings.inject(corners[found], item.name, detection.detector)
    corners[found] = moved_found
    outliers = np.zeros(len(corners), dtype=bool)
    outliers[np.flatnonzero(found)[mask_found]] = True
    residuals = [row | {"outlier": bool(outliers[row["corner"]])} for row in detection.residuals]
    usable, undistorted, note = detection.usable, detection.undistorted, detection.note
    if item.camera.is_distorted:
        usable, undistorted, note = _through_the_lens(corners, found, item.camera)
    return dataclasses.replace(
        detection,
        corners=corners,
        residuals=residuals,
        usable=usable,
        undistorted=undistorted,
        note=note,
        outliers=outliers,
    )


def _missed_in_view(item: Item, detection: DetectionResult) -> list[dict]:
    """The ``all`` row of a partial detection: a failure when the detector missed corners the truth says the
    image shows (its corners found are scored as ``visible`` all the same), none when every corner it missed
    is out of view or hidden, or when there is no truth of what is in view (a photograph)."""
    if item.visible is None:
        return []
    missed = int((item.visible & ~detection.found).sum())
    if not missed:
        return []
    in_view = int(item.visible.sum())
    return [
        _failed_row(
            {**_item_columns(item), **detection.columns},
            f"subset all incomplete: {missed} of the {in_view} corners in view not found (the "
            f"{int(detection.found.sum())} found are scored as subset visible)",
            subset="all",
            n_points=int(detection.found.sum()),
        )
    ]


def _detector_score(
    item: Item,
    image: np.ndarray,
    detector: str,
    specs: list[NamedSpec],
    calls: PluginCalls,
    bounds: _Bounds,
    outliers: OutlierSettings | None = None,
) -> ItemScore:
    detection = detect(item, image, detector, calls)
    if outliers is not None and not detection.reason:
        detection = with_outliers(item, detection, outliers)
    if detection.reason:
        return ItemScore(
            [_failed_row({**_item_columns(item), **detection.columns}, detection.reason)], detection.residuals
        )
    rows = [row for subset in SUBSETS for row in _subset_rows(item, detection, subset, specs, calls, bounds)]
    return ItemScore(rows, detection.residuals)


def _image(item: Item) -> np.ndarray:
    """The item's sensor image as stored (grey (H, W) or colour (H, W, 3)); ValueError when it cannot be read
    or its size is not the camera's."""
    image = read_image(item.image_path, grey=False)
    if image.shape[:2] != (item.camera.height, item.camera.width):
        raise ValueError(
            f"size mismatch: {Path(item.image_path).name} is {image.shape[1]}×{image.shape[0]} px, "
            f"expected {item.camera.width}×{item.camera.height} px (from {item.source or 'the camera'})"
        )
    return image


def _through_pipeline(item: Item, image: np.ndarray, pipeline: str, calls: PluginCalls) -> np.ndarray:
    """The user's pipeline on the item's image (its own copy), checked; :class:`PluginError` with the reason
    (``plugin error: pipeline NAME …``) when it cannot be loaded, raised, overran or returned no image."""
    label = pipeline_label(pipeline)
    try:
        function = load_pipeline(pipeline)
    except ValueError as error:  # loaded by the caller before: here only if a worker cannot import it
        raise PluginError(f"{PLUGIN_ERROR_PREFIX}{error}") from None
    metadata = pipeline_metadata(
        item.name, Path(item.image_path).name, item.camera, item.sensor, image, item.raw_image_path, item.pipeline
    )
    value = calls(label, function, (image.copy(), metadata))
    problem = why_not_an_image(value, *image.shape[:2])
    if problem:
        raise PluginError(f"{PLUGIN_ERROR_PREFIX}{label} {problem}")
    return value


def score_item(
    item: Item,
    detectors: list[str],
    estimators: list[str],
    call: PluginCall,
    not_again: dict[str, str] | None = None,
    pipeline: str | None = None,
    outliers: OutlierSettings | None = None,
    photometric: bool = False,
) -> ItemScore:
    """Every detector × subset × estimator row of one item, and its corner residuals.

    Parameters
    ----------
    item : Item
    detectors, estimators : list of str
        Names (registered or ``module:function``), already known to resolve.
    call : PluginCall
        How to call a plugin (see :data:`PluginCall`); the pipeline is called through it too, as
        ``"pipeline NAME"`` (:func:`~checkerpose.eval.pipeline.pipeline_label`).
    not_again : dict of str to str, optional
        Plugins not to call on this item (they ended or hung a worker process), with the reason of
        their rows.
    pipeline : str, optional
        The user's image pipeline, ``module:function`` (:mod:`checkerpose.eval.pipeline`): run once on the
        sensor image before the detectors. Its failure fails every row of the item, with its reason; so does
        the very pipeline ``generate`` already applied to the item's image (``item.pipeline``,
        :func:`~checkerpose.eval.pipeline.already_applied_reason`), which is not called a second time.
    outliers : OutlierSettings, optional
        Inject outliers into each detection's found corners (see the module's "Outliers").
    photometric : bool
        Compute the item's photometric bound (:func:`photometric_columns`, once, for every row of the item);
        False: its rows say :data:`PHOTOMETRIC_OFF`. An item not scored says :data:`PHOTOMETRIC_NOT_SCORED`.

    Never raises for a bad item or a broken plugin: those are failed rows with their reason; an
    internal error while scoring one detector fails that detector's rows only.
    """
    if item.problem:
        return ItemScore(failed_rows(item, detectors, item.problem))
    twice = "" if pipeline is None else already_applied_reason(pipeline, item.pipeline)
    if twice:
        return ItemScore(failed_rows(item, detectors, twice))
    try:
        image = _image(item)
    except ValueError as error:
        return ItemScore(failed_rows(item, detectors, str(error)))
    calls, bounds = PluginCalls(call, dict(not_again or {})), _Bounds(item)
    if pipeline is not None:
        try:
            image = _through_pipeline(item, image, pipeline, calls)
        except PluginError as error:
            return ItemScore(failed_rows(item, detectors, str(error)))
    pixels_bound = photometric_columns(item) if photometric else _no_bound(PHOTOMETRIC_OFF)
    image = to_grey(image)  # the one conversion of a colour image for the detectors
    specs = [(name, estimator_spec(name)) for name in estimators]  # rows carry the name as given
    rows, corners = [], []
    for detector in detectors:
        try:
            scored = _detector_score(item, image, detector, specs, calls, bounds, outliers)
        except Exception as error:  # a checkerpose bug must not stop the run: a recorded failure
            scored = ItemScore(
                [
                    _failed_row(
                        _item_columns(item),
                        f"internal error scoring {item.name} with {detector}: {type(error).__name__}: {error}",
                        detector=detector,
                    )
                ]
            )
        rows += scored.rows
        corners += scored.corners
    return ItemScore(_finish(rows, pixels_bound), corners)
