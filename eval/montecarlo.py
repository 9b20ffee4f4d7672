"""Monte Carlo over image noise: every estimator beside the Cramér–Rao bound.

Target + Pose + Camera → exact projections + Gaussian noise (σ px per
coordinate) → every estimator → attitude and translation errors → mean,
median and 95th percentile, and the efficiency against the bound.

With lens distortion (the scenario's camera ``is_distorted``) the exact projections are the distorted
ones (``cv2.projectPoints``'s), the noise is added in distorted pixels and the bound is the distorted
camera's (:mod:`checkerpose.eval.crlb`). As in ``run``, a built-in estimator gets the distorted points
and camera (it undistorts them and, for the perspective method, refines on the distorted image error:
:mod:`checkerpose.estimate._distortion`); a user's estimator gets the points undistorted exactly with
the camera's model and ``camera.pinhole``, and a trial with a point the model cannot undistort is that
estimator's failure, with the reason.

All estimators see the same noisy images (common random numbers), drawn from
``numpy.random.SeedSequence(seed)`` (:func:`checkerpose.eval.sampling.noisy_images`).
Point subsets (:mod:`checkerpose.subsets`): ``all`` (every point), ``outer4``
(the four extreme points, for church4) and ``three`` (three of them, for
Church's 3-point method and AP3P). What each estimator accepts, and its
batched form, come from its spec (:func:`checkerpose.estimate.estimator_spec`);
the pose scored is :func:`checkerpose.eval.metrics.scored_pose`'s, as in
``run`` (a pose behind the camera is refused, of several exact fits on three
points the one nearest the truth is scored). An estimator with a batched form
runs batched on ``all`` of more than three points (the same kernels, trial by
trial the single estimator's verdict, reason and pose, see
:mod:`checkerpose.estimate.batch`; its candidates behind the camera are
dropped there).

A trial is a failure, with its reason, when the estimator fails, raises,
or returns what :func:`checkerpose.estimate.why_not_an_estimate` refuses
(not an :class:`~checkerpose.estimate.Estimate`, success with no pose or a
pose that is not finite or not a rotation). Failures are counted per method
with their most common reasons; a method that fails every trial has no
figures (None, null in JSON), never a NaN mean.

Outliers
--------
With ``outliers`` (:class:`checkerpose.eval.outliers.OutlierSettings`) each trial's noisy image of every
point has ``round(fraction · N)`` points moved (:func:`checkerpose.eval.outliers.inject_outliers`), drawn
from the settings' own stream (``outliers.rng("montecarlo")``, seeded by ``outliers.seed``; the noise is
the same as without outliers): every method sees the same moved points (common random numbers), a
method on a subset the subset of them. An estimator that returns its kept points
(:attr:`checkerpose.estimate.Estimate.inliers`) is scored on them over its successful trials: mean
precision and recall, true inliers kept and outliers rejected (:class:`MethodResult`). A batched form
(:mod:`checkerpose.estimate.batch`) returns no kept points: a robust estimator runs trial by trial. A
method that does not reject outliers is scored as any other: its large errors, or the failures its
implausible reprojection RMS gives, are its figures.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from checkerpose import Camera, Pose
from checkerpose.estimate import EstimatorSpec, estimator_spec, why_not_an_estimate
from checkerpose.estimate._distortion import not_undistorted_reason
from checkerpose.eval.config import Scenario
from checkerpose.eval.crlb import CramerRaoBound, cramer_rao_bound
from checkerpose.eval.metrics import (
    MINIMAL_POINTS,
    attitude_error_deg,
    scored_pose,
    translation_error_mm,
    translation_error_percent,
)
from checkerpose.eval.outliers import OutlierSettings, check_leaves_inliers, inject_outliers, inlier_scores
from checkerpose.eval.sampling import noisy_images
from checkerpose.eval.scoring import is_builtin_estimator
from checkerpose.plugins import refuse_repeated
from checkerpose.subsets import SUBSETS

__all__ = [
    "DEFAULT_METHODS",
    "SWEEPS",
    "MethodResult",
    "MonteCarloResult",
    "parse_method",
    "run_monte_carlo",
    "run_sweep",
]

#: (estimator, point subset) pairs of the default table, in display order.
DEFAULT_METHODS: tuple[tuple[str, str], ...] = (
    ("projective", "all"),
    ("projective_svd", "all"),
    ("perspective", "all"),
    ("church", "three"),
    ("church4", "outer4"),
    ("cv_iterative", "all"),
    ("cv_ippe", "all"),
    ("cv_sqpnp", "all"),
    ("cv_epnp", "all"),
    ("cv_ap3p", "outer4"),
)

#: Values of each sweep: σ (px), tilt (deg), distance (mm), points per side of a grid.
SWEEPS: dict[str, tuple[float, ...]] = {
    "sigma": (0.05, 0.1, 0.2, 0.5, 1.0, 2.0),
    "tilt": (0.0, 15.0, 30.0, 45.0, 60.0, 75.0),
    "distance": (400.0, 800.0, 1600.0, 3200.0, 6400.0),
    "points": (2, 3, 4, 5, 7),
}


def parse_method(text: str) -> tuple[str, str]:
    """``NAME`` or ``NAME@SUBSET`` → an (estimator, subset) pair of :func:`run_monte_carlo`'s ``methods``.

    Without a subset, the estimator's in :data:`DEFAULT_METHODS`, else ``all``; ``NAME@`` (an empty subset)
    is a ValueError. Neither name is checked here:
    :func:`run_monte_carlo` refuses an unknown estimator (:func:`checkerpose.estimate.estimator_spec`) or
    subset, and one that cannot run on the subset, before the first trial.
    """
    name, at, subset = text.partition("@")
    if at and not subset:
        raise ValueError(f"expected a subset after '@' in {text!r} (one of {', '.join(SUBSETS)}), found none")
    return name, subset or dict(DEFAULT_METHODS).get(name, "all")


#: Distinct failure reasons kept per method (the most common); the rest are counted as "other reasons".
MAX_REASONS = 5


@dataclass(frozen=True)
class MethodResult:
    """Errors of one estimator on one point subset over all trials.

    The error figures are over the successful trials only, and None when
    every trial failed. ``failure_reasons`` maps the most common reasons
    (up to :data:`MAX_REASONS`, then "other reasons") to their counts.

    With outlier injection, ``outliers_injected`` is the number of moved points the method was given over
    all trials; the inlier figures are over ``inlier_trials``, its successful trials that returned kept
    points (None for a method that returns none, or without injection): the mean precision (kept true
    inliers / kept) and recall (kept true inliers / true inliers) per trial, and the sums of true inliers
    kept of ``true_inliers_total`` and of outliers rejected of ``outliers_total``.
    """

    estimator: str
    subset: str
    n_points: int
    trials: int
    failures: int
    mean_attitude_error_deg: float | None
    median_attitude_error_deg: float | None
    p95_attitude_error_deg: float | None
    mean_translation_error_mm: float | None
    mean_translation_error_percent: float | None
    crlb_mean_attitude_error_deg: float
    crlb_mean_translation_error_mm: float
    efficiency: float | None
    paper_mean_attitude_error_deg: float | None
    first_failure_reason: str = ""
    failure_reasons: dict[str, int] = field(default_factory=dict)
    outliers_injected: int | None = None
    inlier_trials: int | None = None
    mean_inlier_precision: float | None = None
    mean_inlier_recall: float | None = None
    true_inliers_kept: int | None = None
    true_inliers_total: int | None = None
    outliers_rejected: int | None = None
    outliers_total: int | None = None

    @property
    def all_failed(self) -> bool:
        return self.failures == self.trials

    def to_dict(self) -> dict:
        return {key: (dict(value) if isinstance(value, dict) else value) for key, value in self.__dict__.items()}


@dataclass(frozen=True)
class MonteCarloResult:
    scenario: Scenario
    trials: int
    seed: int
    crlb: dict[int, CramerRaoBound]
    results: list[MethodResult]
    outliers: OutlierSettings | None = None

    def to_dict(self) -> dict:
        return {
            "schema": "checkerpose.montecarlo/1",
            "scenario": self.scenario.to_dict(),
            "trials": self.trials,
            "seed": self.seed,
            "outliers": None if self.outliers is None else self.outliers.to_dict(),
            "crlb": {str(n): bound.to_dict() for n, bound in self.crlb.items()},
            "results": [r.to_dict() for r in self.results],
        }


def _trial_pose(
    name: str, spec: EstimatorSpec, obj: NDArray, image: NDArray, camera: Camera, truth: Pose
) -> tuple[Pose | None, str, NDArray | None]:
    """The pose one trial scores (:func:`~checkerpose.eval.metrics.scored_pose`), or None and why it failed,
    and the estimator's kept points (None when it returns none or the trial failed).

    An estimator that raises, returns what :func:`~checkerpose.estimate.why_not_an_estimate` refuses
    (kept points of another shape than the points' included), fails, or whose pose
    :func:`~checkerpose.eval.metrics.scored_pose` refuses (behind the camera) fails that trial, with the
    reason; the run goes on.
    """
    try:
        estimate = spec.function(obj, image, camera)
    except Exception as error:  # a plugin's bug fails its trial, never the run
        return None, f"the estimator raised {type(error).__name__}: {error}", None
    problem = why_not_an_estimate(estimate, len(obj))
    if problem:
        return None, f"the estimator {problem}", None
    if not estimate.ok:
        return None, estimate.reason or "the estimator failed without a reason", None
    pose, reason = scored_pose(spec, estimate.poses, obj, truth.R, name=name)
    return pose, reason, None if pose is None or estimate.inliers is None else np.asarray(estimate.inliers)


def _loop(
    name: str,
    spec: EstimatorSpec,
    obj: NDArray,
    images: NDArray,
    camera: Camera,
    truth: Pose,
    progress: tqdm | None,
    refused: dict[int, str] | None = None,
) -> tuple[NDArray, NDArray, NDArray, list[str], dict[int, NDArray]]:
    """Run a per-trial estimator; return R (B,3,3), t (B,3), ok (B,), the reason of each failed trial and
    the kept points (N,) of each successful trial whose estimate had them (trial → mask).

    ``refused`` maps trials the estimator is not called on to their reason (failures)."""
    B = len(images)
    R = np.full((B, 3, 3), np.nan)
    t = np.full((B, 3), np.nan)
    ok = np.zeros(B, dtype=bool)
    reasons: list[str] = []
    kept: dict[int, NDArray] = {}
    refused = refused or {}
    for b in range(B):
        if b in refused:
            pose, reason, inliers = None, refused[b], None
        else:
            pose, reason, inliers = _trial_pose(name, spec, obj, images[b], camera, truth)
        if pose is not None:
            R[b], t[b], ok[b] = pose.R, pose.t, True
            if inliers is not None:
                kept[b] = inliers
        else:
            reasons.append(reason)
        if progress is not None:
            progress.update(1)
    return R, t, ok, reasons, kept


#: A measured figure in a reason (a number with decimals): reasons that differ only in these are one reason.
_MEASURED = re.compile(r"\d+\.\d+(?:e[+-]?\d+)?")


def _reason_counts(reasons: list[str]) -> dict[str, int]:
    """The most common reasons with their counts (:data:`MAX_REASONS`), the rest as "other reasons"; reasons
    that differ only in a measured figure ("reprojection RMS 13.47 px exceeds …" and "… 15.19 px …") are counted
    as one, the figure shown as "…"."""
    counts = Counter(_MEASURED.sub("…", reason) for reason in reasons).most_common()
    kept = dict(counts[:MAX_REASONS])
    rest = sum(count for _, count in counts[MAX_REASONS:])
    if rest:
        kept["other reasons"] = rest
    return kept


def _plugin_view(spec: EstimatorSpec, images: NDArray, camera: Camera) -> tuple[NDArray, Camera, dict[int, str]]:
    """What an estimator is given: a built-in (or any estimator on a pinhole camera) the images and camera
    as they are; a user's estimator through a lens the images undistorted (:meth:`Camera.undistort_pixels`)
    and ``camera.pinhole``, with the trials where a point cannot be undistorted refused (trial → reason)."""
    if not camera.is_distorted or is_builtin_estimator(spec):
        return images, camera, {}
    undistorted, ok = camera.undistort_pixels(images)
    refused = {int(b): not_undistorted_reason(np.flatnonzero(~ok[b]), camera) for b in np.flatnonzero(~ok.all(axis=1))}
    return undistorted, camera.pinhole, refused


def _batched(spec: EstimatorSpec, subset: str, n_points: int) -> bool:
    """Whether a method runs batched: an estimator with a batched form, on every point, more than three of
    them (the batched forms start from the projective method, N ≥ 4; on three points the single estimator
    runs, and the rule for several exact fits chooses its pose)."""
    return spec.batched is not None and subset == "all" and n_points > MINIMAL_POINTS


def _outlier_masks(images: NDArray, outliers: OutlierSettings | None) -> tuple[NDArray, NDArray | None]:
    """The images with each trial's outliers moved (a copy) and the masks (B, N), from one stream
    (``outliers.rng("montecarlo")``, trial by trial); the images as they are and None without outliers."""
    if outliers is None:
        return images, None
    rng = outliers.rng("montecarlo")
    moved, masks = np.empty_like(images), np.zeros(images.shape[:2], dtype=bool)
    for b, image in enumerate(images):
        moved[b], masks[b] = inject_outliers(image, outliers.fraction, outliers.px_range, rng)
    return moved, masks


def _inlier_figures(kept: dict[int, NDArray], masks: NDArray | None) -> dict:
    """:class:`MethodResult`'s inlier fields from the kept points per trial against the trials' outlier masks
    (B, N); all None without injection (``masks`` None)."""
    if masks is None:
        return {}
    figures: dict = {"outliers_injected": int(masks.sum()), "inlier_trials": len(kept)}
    if not kept:
        return figures
    scores = [inlier_scores(inliers, masks[b]) for b, inliers in sorted(kept.items())]
    precision = [s.precision for s in scores if s.precision is not None]
    recall = [s.recall for s in scores if s.recall is not None]
    return figures | {
        "mean_inlier_precision": float(np.mean(precision)) if precision else None,
        "mean_inlier_recall": float(np.mean(recall)) if recall else None,
        "true_inliers_kept": sum(s.true_inliers_kept for s in scores),
        "true_inliers_total": sum(s.true_inliers for s in scores),
        "outliers_rejected": sum(s.outliers_rejected for s in scores),
        "outliers_total": sum(s.outliers for s in scores),
    }


def run_monte_carlo(
    scenario: Scenario,
    trials: int = 10_000,
    seed: int = 0,
    methods: Iterable[tuple[str, str]] = DEFAULT_METHODS,
    progress: bool = False,
    outliers: OutlierSettings | None = None,
) -> MonteCarloResult:
    """Run every (estimator, subset) on the same noisy images.

    Parameters
    ----------
    scenario : Scenario
    trials : int
    seed : int
    methods : iterable of (estimator name or ``module:function``, subset)
    progress : bool
        Show a progress bar over the per-trial estimators.
    outliers : OutlierSettings, optional
        Move some points of every trial's image (see the module's "Outliers"); its own ``seed`` seeds them.

    Returns
    -------
    MonteCarloResult
    """
    if int(trials) != trials or trials < 1:
        raise ValueError(f"expected trials to be a positive integer, found {trials!r}")
    methods = [(name, subset) for name, subset in methods]
    check_outliers_leave_inliers(scenario, outliers)
    truth = scenario.pose
    camera = scenario.camera
    _, images = noisy_images(scenario, int(trials), seed)
    images, masks = _outlier_masks(images, outliers)
    plan = check_methods(scenario, methods)
    paper = {} if masks is not None and masks.any() else scenario.paper  # the paper's figures had no outliers
    bounds: dict[int, CramerRaoBound] = {}
    for _, _, _, index in plan:
        if len(index) not in bounds:
            bounds[len(index)] = cramer_rao_bound(scenario.object_points[index], truth, camera, scenario.sigma_px)
    loop_trials = sum(trials for _, spec, subset, index in plan if not _batched(spec, subset, len(index)))
    bar = tqdm(total=loop_trials, desc="monte carlo", unit="solve", disable=not progress, leave=False)
    results = []
    try:
        for name, spec, subset, index in plan:
            obj = scenario.object_points[index]
            imgs = np.ascontiguousarray(images[:, index])
            kept: dict[int, NDArray] = {}
            if _batched(spec, subset, len(index)):
                batch = spec.batched(obj, imgs, camera)
                R, t, ok = batch.R, batch.t, batch.ok
                reasons = [batch.reason(i) for i in np.flatnonzero(~ok)]
            else:
                given, given_camera, refused = _plugin_view(spec, imgs, camera)
                R, t, ok, reasons, kept = _loop(name, spec, obj, given, given_camera, truth, bar, refused)
            bound = bounds[len(index)]
            figures: dict[str, float | None] = dict.fromkeys(
                (
                    "mean_attitude_error_deg",
                    "median_attitude_error_deg",
                    "p95_attitude_error_deg",
                    "mean_translation_error_mm",
                    "mean_translation_error_percent",
                    "efficiency",
                )
            )
            if ok.any():
                rot = attitude_error_deg(truth.R, R[ok])
                figures.update(
                    mean_attitude_error_deg=float(np.mean(rot)),
                    median_attitude_error_deg=float(np.median(rot)),
                    p95_attitude_error_deg=float(np.percentile(rot, 95)),
                    mean_translation_error_mm=float(np.mean(translation_error_mm(truth.t, t[ok]))),
                    mean_translation_error_percent=float(np.mean(translation_error_percent(truth.t, t[ok]))),
                    efficiency=bound.efficiency(float(np.mean(rot))),
                )
            results.append(
                MethodResult(
                    estimator=name,
                    subset=subset,
                    n_points=len(index),
                    trials=int(trials),
                    failures=int(np.sum(~ok)),
                    crlb_mean_attitude_error_deg=bound.mean_attitude_error_deg,
                    crlb_mean_translation_error_mm=bound.mean_translation_error_mm,
                    paper_mean_attitude_error_deg=paper.get(spec.name),  # a built-in however named
                    first_failure_reason=reasons[0] if reasons else "",
                    failure_reasons=_reason_counts(reasons),
                    **figures,
                    **_inlier_figures(kept, None if masks is None else masks[:, index]),
                )
            )
    finally:
        bar.close()
    return MonteCarloResult(scenario, int(trials), seed, bounds, results, outliers)


def check_methods(
    scenario: Scenario, methods: Iterable[tuple[str, str]]
) -> list[tuple[str, EstimatorSpec, str, NDArray]]:
    """The plan of :func:`run_monte_carlo`: per method its label (as the caller named it), spec, subset and
    point indices; ValueError for an unknown estimator or subset, one that cannot run on its subset, or one
    function twice on a subset (a row twice)."""
    plan = []
    for name, subset in methods:
        spec = estimator_spec(name)
        index = scenario.subset(subset)
        if not spec.accepts(len(index)):
            raise ValueError(f"estimator {name!r} cannot run on subset {subset!r} of {len(index)} points")
        label = name if isinstance(name, str) else getattr(name, "__name__", str(name))
        plan.append((label, spec, subset, index))
    for subset in dict.fromkeys(subset for _, _, subset, _ in plan):
        on_subset = [(label, spec.function) for label, spec, used, _ in plan if used == subset]
        refuse_repeated(on_subset, "estimator", f" on subset {subset!r}")
    return plan


def check_outliers_leave_inliers(
    scenario: Scenario,
    outliers: OutlierSettings | None,
    parameter: str | None = None,
    values: Sequence[float] | None = None,
) -> None:
    """ValueError (:func:`checkerpose.eval.outliers.check_leaves_inliers`) when ``outliers`` would move every
    point of the scenario, or, for a ``points`` sweep over ``values``, of any of its n × n grids."""
    if outliers is None:
        return
    counts = [len(scenario.object_points)]
    if parameter == "points":
        counts = [int(value) ** 2 for value in (SWEEPS["points"] if values is None else values)]
    for n in counts:
        check_leaves_inliers(outliers.fraction, n)


def _grid_points(extent_points: NDArray, per_side: int) -> NDArray:
    """A per_side × per_side grid spanning the bounding box of ``extent_points``."""
    low, high = extent_points.min(axis=0), extent_points.max(axis=0)
    xs = np.linspace(low[0], high[0], per_side)
    ys = np.linspace(low[1], high[1], per_side)
    xx, yy = np.meshgrid(xs, ys)
    return np.column_stack([xx.ravel(), yy.ravel()])


def run_sweep(
    scenario: Scenario,
    parameter: str,
    values: Sequence[float] | None = None,
    trials: int = 2_000,
    seed: int = 0,
    methods: Iterable[tuple[str, str]] = DEFAULT_METHODS,
    progress: bool = False,
    outliers: OutlierSettings | None = None,
) -> dict:
    """Mean errors and the bound as a function of one parameter.

    Parameters
    ----------
    parameter : {"sigma", "tilt", "distance", "points"}
        ``points`` replaces the target by an n × n grid over the same square.
    values : sequence, optional
        Defaults to :data:`SWEEPS` [parameter].
    outliers : OutlierSettings, optional
        As for :func:`run_monte_carlo`, at every value.

    Returns
    -------
    dict
        Schema ``checkerpose.montecarlo.sweep/1`` (see README).
    """
    if parameter not in SWEEPS:
        raise ValueError(f"unknown sweep {parameter!r}: expected one of {sorted(SWEEPS)}")
    values = SWEEPS[parameter] if values is None else tuple(values)
    methods = list(methods)
    check_outliers_leave_inliers(scenario, outliers, parameter, values)  # every value before the first trial
    curve = []
    for value in tqdm(values, desc=f"sweep {parameter}", disable=not progress, leave=False):
        if parameter == "sigma":
            varied = scenario.replace(sigma_px=float(value))
        elif parameter == "tilt":
            varied = scenario.replace(tilt_deg=float(value))
        elif parameter == "distance":
            varied = scenario.replace(distance_mm=float(value))
        else:
            varied = scenario.replace(object_points=_grid_points(scenario.object_points, int(value)))
        result = run_monte_carlo(varied, trials=trials, seed=seed, methods=methods, outliers=outliers)
        curve.append(
            {
                "value": value,
                "n_points": len(varied.object_points),
                "crlb": {str(n): b.to_dict() for n, b in result.crlb.items()},
                "results": [r.to_dict() for r in result.results],
            }
        )
    return {
        "schema": "checkerpose.montecarlo.sweep/1",
        "parameter": parameter,
        "values": list(values),
        "scenario": scenario.to_dict(),
        "trials": trials,
        "seed": seed,
        "outliers": None if outliers is None else outliers.to_dict(),
        "curve": curve,
    }
