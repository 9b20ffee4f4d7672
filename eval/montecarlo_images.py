"""The Monte Carlo on pixels: many noisy sensor images of one rendered scene, every detector × estimator scored
against the photometric bound.

A scenario's ``[render]`` board at its pose is rendered **once** (:class:`checkerpose.render.CheckerScene`, at the
``[images]`` samples per pixel); trial i develops that radiance through the sensor
(:meth:`checkerpose.render.sensor.SensorModel.develop`, noise seeded by ``SeedSequence(seed, spawn_key=(1, i))``,
so a trial's image is the same at any worker count), and then

* every detector (the built-in ones that take the board's kind, :func:`checkerpose.eval.run.default_detectors`)
  reads the sensor image as ``run`` reads an item's 16-bit PNG (DN · 2^(16 − bits)), through
  :func:`checkerpose.eval.scoring.detect` — its corners in :meth:`Target.corners` order, measured against the
  exact projections;
* every estimator on its point subset (:data:`checkerpose.eval.montecarlo.DEFAULT_METHODS`) gets the detected
  corners of its subset (all of them found, else the trial is that method's failure, with the reason) through
  :func:`checkerpose.eval.scoring.estimate`, and its pose's δθ and ‖δt‖ against the truth are recorded;
* the idealised maximum-likelihood estimator (:func:`checkerpose.eval.photometric_ml.fit_pose_to_pixels`, the row
  ``photometric_ml``) fits the expected raw image to the trial's raw image, starting from the perspective
  estimate of the first detector (in the detectors' order) whose every corner was found and whose perspective
  estimate succeeded in that trial, or from the truth where none did (the row counts each start).

The photometric bound (:func:`checkerpose.eval.photometric.photometric_bound`) is computed once.

Figures per detector × estimator, over its successful trials (a failure — no detection, an incomplete subset,
an estimator's failure — is counted with its reason, never averaged in):

* mean δθ with a 95 % interval, and the pipeline efficiency = mean δθ / photometric bound;
* the detector's random corner σ (per coordinate, about each corner's mean error over the trials; its fixed
  part, the RMS of those means, and the RMS σ of both are reported beside it: :class:`DetectorFigures`) and the
  corner-based CRLB at that σ of every corner of the board (:func:`checkerpose.eval.crlb.cramer_rao_bound`);
* the decomposition of the pipeline efficiency into the detector efficiency CRLB(σ) / photometric bound (what
  the detector's corners keep of the pixels' information) and the estimator efficiency mean δθ / CRLB(σ) (what
  the estimator, on its subset, keeps of the corners' — it includes the effect of the detector's fixed corner
  error, which the random σ leaves out); their product is the pipeline efficiency. A detector efficiency below
  1 (corners that do not vary with the noise, e.g. a constant output) is no efficiency: both are None, with a
  note (:data:`BELOW_ONE_NOTE`);
* the fixed error's own effect: δθ of the perspective pose from the detector's mean corners over the trials, in
  units of the bound.

The intervals are a joint percentile bootstrap over the trials (:data:`BOOTSTRAP_RESAMPLES` resamples of a fixed
seed, the same resamples for every row), read at :func:`checkerpose.eval.bootstrap.expanded_percentiles` (none
under :data:`MIN_INTERVAL_TRIALS` trials, nor where more than :data:`MAX_UNDEFINED_RESAMPLES` of the resamples
have no value): each resample recomputes the row's mean δθ over its successful trials and the detector's σ over
its trials, so the efficiencies' intervals carry both. The photometric bound and the CRLB at σ = 1 px are exact up to
their sampling of E‖δω‖ (~0.1 %) and are taken as fixed.

The render's own error — the Mitsuba image at finite spp is not the exact box-filtered oracle the bound and the
maximum-likelihood fit model — is the same in every trial: the fit of the noise-free expected raw image of the
render (``render_bias``) measures the pose error it alone causes.
"""

from __future__ import annotations

import math
import pickle
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from checkerpose import Camera, Pose, Target
from checkerpose.estimate import estimator_spec
from checkerpose.eval.bootstrap import expanded_percentiles
from checkerpose.eval.config import Scenario
from checkerpose.eval.crlb import cramer_rao_bound
from checkerpose.eval.items import Item
from checkerpose.eval.metrics import attitude_error_deg, translation_error_mm
from checkerpose.eval.montecarlo import DEFAULT_METHODS, _reason_counts
from checkerpose.eval.photometric import window_margin_px
from checkerpose.eval.photometric_ml import fit_pose_to_pixels
from checkerpose.eval.run import call_plugin
from checkerpose.eval.scoring import DetectionResult, PluginCalls, detect, estimate
from checkerpose.projection import project
from checkerpose.render.image_jacobian import POSE_PARAMETERS, ImageJacobian, ImageModel, oracle_jacobian
from checkerpose.render.scene import RenderSettings
from checkerpose.render.sensor import SensorImages, SensorModel
from checkerpose.subsets import subset_indices

__all__ = [
    "BOOTSTRAP_RESAMPLES",
    "DEFAULT_IMAGE_TRIALS",
    "ML_ESTIMATOR",
    "DetectorFigures",
    "ImageMonteCarloResult",
    "PipelineFigures",
    "check_image_detectors",
    "check_image_methods",
    "detector_image",
    "run_image_monte_carlo",
]

#: Trials of the Monte Carlo on pixels unless told otherwise (each ~1 s on one core: detectors, estimators and a
#: maximum-likelihood fit).
DEFAULT_IMAGE_TRIALS = 200
#: The row of the idealised maximum-likelihood estimator.
ML_ESTIMATOR = "photometric_ml"
#: Bootstrap resamples of the intervals, and their seed.
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 20260
CONFIDENCE = 0.95
#: Fewest trials (successful ones, or trials a detector found corners in) with an interval, and the largest share
#: of bootstrap resamples without a value an interval is read from.
MIN_INTERVAL_TRIALS = 20
MAX_UNDEFINED_RESAMPLES = 0.01
#: Why a detector efficiency below 1 is no efficiency (the table and JSON say it instead of the figure).
BELOW_ONE_NOTE = "below 1: its corners do not vary with the noise — not an efficiency"
#: ``spawn_key`` heads of the root seed's streams: the render's sampler, and each trial's sensor noise.
RENDER_STREAM, NOISE_STREAM = 0, 1
#: The estimator whose pose starts the maximum-likelihood fit.
START_ESTIMATOR = "perspective"
#: Draws of the CRLB's expected mean attitude error.
CRLB_SAMPLES = 200_000


@dataclass(frozen=True)
class DetectorFigures:
    """One detector over the trials.

    The corner-based CRLB assumes independent noise on every corner, so it is taken at the detector's *random*
    corner error: each corner's error splits into its mean over the trials (fixed: the same in every trial, the
    detector's own bias on this image — and the render's error, when the image is Mitsuba's) and the deviation
    from it (random). The fixed part moves the pose too, but not as noise of that σ would (measured on horn1999:
    the built-in detectors' corners are 0.0075 px RMS fixed and 0.0023 px random; the CRLB at their RMS σ
    0.0058 px is 2.4 times the perspective method's mean δθ on them, so it bounds nothing).

    Attributes
    ----------
    detector : str
    trials : int
    detected : int
        Trials with corners to estimate from.
    failure_reasons : dict of str to int
        Why the other trials gave none (the most common reasons).
    corner_sigma_px : float or None
        The random corner error per coordinate: the σ of every found corner's error about that corner's mean over
        the trials (corners found in at least two trials), px.
    corner_sigma_interval : (float, float) or None
    crlb_mean_attitude_error_deg : float or None
        The corner-based CRLB of every corner of the board at ``corner_sigma_px``.
    detector_efficiency : float or None
        ``crlb_mean_attitude_error_deg`` / the photometric bound's mean attitude error: how much of the pixels'
        information the detector's corners keep (1: all of it).
    detector_efficiency_interval : (float, float) or None
    corner_rms_sigma_px : float or None
        The RMS corner error over every found corner of every trial, / √2 (fixed and random parts together).
    corner_bias_rms_px : float or None
        The fixed part, per coordinate: the RMS over the corners seen in some trial of each corner's mean error
        over the trials, / √2, px.
    fixed_error_attitude_deg : float or None
        The fixed error's own effect: δθ of the perspective pose from the trials' mean corners (every corner
        found in some trial), deg; None when a corner was never found or the estimate failed.
    fixed_error_efficiency : float or None
        ``fixed_error_attitude_deg`` / the photometric bound. The estimator efficiency (mean δθ / CRLB(random σ))
        includes this effect.
    detector_efficiency_note : str
        "" or why ``detector_efficiency`` is not an efficiency (below 1: the corners do not vary with the noise
        as an efficient detector's would — e.g. a constant output); the table prints the note, not the figure.
    """

    detector: str
    trials: int
    detected: int
    failure_reasons: dict[str, int]
    corner_sigma_px: float | None
    corner_sigma_interval: tuple[float, float] | None
    crlb_mean_attitude_error_deg: float | None
    detector_efficiency: float | None
    detector_efficiency_interval: tuple[float, float] | None
    corner_rms_sigma_px: float | None = None
    corner_bias_rms_px: float | None = None
    fixed_error_attitude_deg: float | None = None
    fixed_error_efficiency: float | None = None
    detector_efficiency_note: str = ""

    def to_dict(self) -> dict:
        return {key: (list(value) if isinstance(value, tuple) else value) for key, value in self.__dict__.items()}


@dataclass(frozen=True)
class PipelineFigures:
    """One detector × estimator (or the maximum-likelihood row, detector None) over the trials.

    Attributes
    ----------
    detector : str or None
        None for :data:`ML_ESTIMATOR` (it reads the pixels, not a detector's corners).
    estimator, subset : str
    n_points : int
        Corners the estimator is given (0 for the maximum-likelihood row).
    trials, failures : int
    failure_reasons : dict of str to int
    mean_attitude_error_deg : float or None
        Over the successful trials; None when all failed (so are the other figures).
    mean_attitude_error_interval : (float, float) or None
        95 % (bootstrap, see the module docstring).
    median_attitude_error_deg, mean_translation_error_mm : float or None
    photometric_bound_deg : float
        The photometric bound's mean attitude error.
    pipeline_efficiency : float or None
        Mean δθ / the photometric bound (1: all the pixels' information).
    pipeline_efficiency_interval : (float, float) or None
    corner_sigma_px : float or None
        The detector's random corner σ (:class:`DetectorFigures`).
    crlb_mean_attitude_error_deg : float or None
        The corner-based CRLB of every corner of the board at the detector's σ.
    subset_crlb_mean_attitude_error_deg : float or None
        The CRLB of the subset's corners at that σ.
    detector_efficiency, estimator_efficiency : float or None
        CRLB(σ) / photometric bound and mean δθ / CRLB(σ); their product is ``pipeline_efficiency``.
    detector_efficiency_interval, estimator_efficiency_interval : (float, float) or None
    starts : dict of str to int
        The maximum-likelihood row: where its fits started (``perspective of DETECTOR``, ``truth``) and how often.
    efficiency_note : str
        "" or why the detector and estimator efficiencies are None (:attr:`DetectorFigures.detector_efficiency_note`).
    """

    detector: str | None
    estimator: str
    subset: str
    n_points: int
    trials: int
    failures: int
    failure_reasons: dict[str, int]
    mean_attitude_error_deg: float | None
    mean_attitude_error_interval: tuple[float, float] | None
    median_attitude_error_deg: float | None
    mean_translation_error_mm: float | None
    photometric_bound_deg: float
    pipeline_efficiency: float | None
    pipeline_efficiency_interval: tuple[float, float] | None
    corner_sigma_px: float | None = None
    crlb_mean_attitude_error_deg: float | None = None
    subset_crlb_mean_attitude_error_deg: float | None = None
    detector_efficiency: float | None = None
    detector_efficiency_interval: tuple[float, float] | None = None
    estimator_efficiency: float | None = None
    estimator_efficiency_interval: tuple[float, float] | None = None
    starts: dict[str, int] = field(default_factory=dict)
    efficiency_note: str = ""

    @property
    def ok(self) -> int:
        return self.trials - self.failures

    def to_dict(self) -> dict:
        return {
            key: (list(value) if isinstance(value, tuple) else dict(value) if isinstance(value, dict) else value)
            for key, value in self.__dict__.items()
        } | {"ok": self.ok}


@dataclass(frozen=True, eq=False)
class ImageMonteCarloResult:
    """What :func:`run_image_monte_carlo` measured (``to_dict``: schema ``checkerpose.montecarlo.images/1``)."""

    scenario: Scenario
    trials: int
    seed: int
    sensor: SensorModel
    render: dict
    bound: object  # checkerpose.eval.photometric.PhotometricBound
    render_bias: dict
    detectors: list[DetectorFigures]
    results: list[PipelineFigures]

    def to_dict(self) -> dict:
        """The document: the scenario without its corner σ and object points (this mode photographs the board:
        ``board``; its noise is the sensor's: ``images``, ``sensor``), what was photographed and the figures."""
        scenario = {
            key: value for key, value in self.scenario.to_dict().items() if key not in ("sigma_px", "object_points")
        }
        images = self.scenario.images_settings
        return {
            "schema": "checkerpose.montecarlo.images/1",
            "scenario": scenario,
            "board": self.scenario.board.to_dict(),
            "images": {
                "noise": images.noise,
                "blur_sigma_px": float(images.blur_sigma_px),
                "bits": int(images.bits),
                "spp": int(self.render["spp"]) if "spp" in self.render else None,
                "radiance": self.render.get("source"),
            },
            "trials": self.trials,
            "seed": self.seed,
            "sensor": self.sensor.to_dict(),
            "render": dict(self.render),
            "photometric_bound": self.bound.to_dict(),
            "render_bias": dict(self.render_bias),
            "interval": {
                "confidence": CONFIDENCE,
                "method": "expanded percentile bootstrap over trials",
                "resamples": BOOTSTRAP_RESAMPLES,
                "seed": BOOTSTRAP_SEED,
            },
            "detectors": [d.to_dict() for d in self.detectors],
            "results": [r.to_dict() for r in self.results],
        }


# ----------------------------------------------------------------------------------------------- one trial


def detector_image(developed: SensorImages) -> NDArray:
    """The sensor image as ``run`` reads an item's file: a JPEG's 8 bits as they are, else the 16-bit PNG's
    DN · 2^(16 − image bits)."""
    if developed.jpeg is not None:
        return developed.image.astype(np.uint8)
    return (developed.image.astype(np.uint32) << (16 - developed.image_bits)).astype(np.uint16)


@dataclass(frozen=True)
class _Plan:
    """What every trial needs (sent once per task to a worker)."""

    camera: Camera
    target: Target
    pose: Pose
    radiance: NDArray[np.float32]
    sensor: SensorModel
    model: ImageModel
    seed: int
    detectors: tuple[str, ...]
    methods: tuple[tuple[str, str], ...]
    ml: bool


@dataclass
class _Trial:
    """One trial's record: per method (in the plan's detector-major order) δθ, ‖δt‖ (NaN when failed) and the
    failure reason; per detector each corner's error (N, 2), px (NaN where not found), or why it found nothing; the
    maximum-likelihood fit's errors, reason and start."""

    index: int
    attitude: list[float]
    translation: list[float]
    reasons: list[str]
    corner_errors: list[NDArray[np.float64]]
    detector_reasons: list[str]
    ml_attitude: float = math.nan
    ml_translation: float = math.nan
    ml_reason: str = ""
    ml_start: str = ""


def _trial(plan: _Plan, index: int) -> _Trial:
    """Trial ``index``: its sensor image, every detector and method on it, and the maximum-likelihood fit."""
    developed = plan.sensor.develop(
        plan.radiance, np.random.SeedSequence(plan.seed, spawn_key=(NOISE_STREAM, index)), plan.camera
    )
    image = detector_image(developed)
    object_points = plan.target.corners()
    truth = plan.pose
    item = Item(
        name=f"trial{index}",
        image_path="",
        camera=plan.camera,
        target=plan.target,
        pose=truth,
        corners=project(object_points, truth, plan.camera),
    )
    calls = PluginCalls(call_plugin)
    record = _Trial(index, [], [], [], [], [])
    start: Pose | None = None
    for detector in plan.detectors:
        detection = detect(item, image, detector, calls)
        record.detector_reasons.append(detection.reason)
        found = detection.found if detection.found is not None else np.zeros(len(object_points), dtype=bool)
        errors = np.full((len(object_points), 2), np.nan)
        if detection.corners is not None:
            errors[found] = detection.corners[found] - item.corners[found]
        record.corner_errors.append(errors)
        for name, subset in plan.methods:
            reason, pose = _method_pose(detection, found, name, subset, item, calls)
            record.reasons.append(reason)
            record.attitude.append(math.nan if pose is None else float(attitude_error_deg(truth.R, pose.R)))
            record.translation.append(math.nan if pose is None else float(translation_error_mm(truth.t, pose.t)))
        if plan.ml and start is None and not detection.reason and found.all():
            first = estimate(estimator_spec(START_ESTIMATOR), object_points, detection.corners, plan.camera, calls)
            if first.ok:
                start, record.ml_start = first.pose, f"{START_ESTIMATOR} of {detector}"
    if plan.ml:
        if start is None:
            start, record.ml_start = truth, "truth"
        shared = _truth_jacobian(plan) if start is truth else None
        fit = fit_pose_to_pixels(developed.raw, plan.model, plan.sensor, start, start_jacobian=shared)
        if fit:
            record.ml_attitude = float(attitude_error_deg(truth.R, fit.pose.R))
            record.ml_translation = float(translation_error_mm(truth.t, fit.pose.t))
        else:
            record.ml_reason = fit.reason
    return record


#: This process's oracle Jacobian at the truth (one entry: the plan it was computed for, pickled, and it).
_TRUTH_JACOBIAN: list = [None, None]


def _truth_jacobian(plan: _Plan) -> ImageJacobian:
    """The oracle Jacobian of the plan's model at the true pose on the fit's window, computed once per process:
    every fit that starts at the truth would compute these same numbers first."""
    key = pickle.dumps((plan.model, plan.sensor))
    if _TRUTH_JACOBIAN[0] != key:
        window = plan.model.window(window_margin_px(plan.sensor))
        _TRUTH_JACOBIAN[:] = [key, oracle_jacobian(plan.model, POSE_PARAMETERS, window=window)]
    return _TRUTH_JACOBIAN[1]


def _method_pose(
    detection: DetectionResult, found: NDArray[np.bool_], name: str, subset: str, item: Item, calls: PluginCalls
) -> tuple[str, Pose | None]:
    """("", the pose) of one estimator on its subset of one detection, or (why not, None)."""
    if detection.reason:
        return detection.reason, None
    object_points = item.target.corners()
    index = subset_indices(object_points, subset)
    if not found[index].all():
        return f"subset {subset} incomplete: {int(found[index].sum())} of {len(index)} corners found", None
    result = estimate(
        estimator_spec(name),
        object_points[index],
        detection.corners[index],
        item.camera,
        calls,
        item.pose.R,
        name=name,
    )
    return ("", result.pose) if result.ok else (result.reason or f"{name} failed (no reason)", None)


def _trials_task(plan: _Plan, indices: Sequence[int], threads: int) -> list[_Trial]:
    """A worker's task: the trials ``indices``, with ``threads`` threads for its libraries."""
    from checkerpose.eval.parallel import configure_threads

    configure_threads(threads)
    return [_trial(plan, int(i)) for i in indices]


# ----------------------------------------------------------------------------------------------- figures


def _interval(values: NDArray[np.float64], n: int) -> tuple[float, float] | None:
    """The expanded percentile interval of bootstrap ``values`` of a statistic of ``n`` items; None under
    :data:`MIN_INTERVAL_TRIALS` items (a bootstrap of so few says little) or where more than
    :data:`MAX_UNDEFINED_RESAMPLES` of the resamples have no value (e.g. a random σ of 0: the interval of the
    others would be conditional on the data, not a confidence interval)."""
    finite = np.isfinite(values)
    if n < MIN_INTERVAL_TRIALS or not len(values) or np.mean(~finite) > MAX_UNDEFINED_RESAMPLES:
        return None
    values = values[finite]
    low, high = np.percentile(values, expanded_percentiles(n, CONFIDENCE))
    return float(low), float(high)


def _weighted_mean(values: NDArray[np.float64], weights: NDArray[np.float64]) -> NDArray[np.float64]:
    """The mean of the finite ``values`` (T,) under each resample's trial counts ``weights`` (B, T); NaN where a
    resample holds none."""
    ok = np.isfinite(values)
    counts = weights @ ok
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, (weights @ np.where(ok, values, 0.0)) / counts, np.nan)


@dataclass(frozen=True)
class _CornerStatistics:
    """A detector's corner errors over the trials: the RMS σ (``rms``/√2), the fixed part (the RMS over the
    corners of each corner's mean error) and the random part (σ about those means), px; the random σ of each
    bootstrap resample (NaN where it has none)."""

    rms_sigma: float | None
    fixed: float | None
    random: float | None
    random_resampled: NDArray[np.float64]


def _corner_statistics(errors: NDArray[np.float64], weights: NDArray[np.float64]) -> _CornerStatistics:
    """:class:`_CornerStatistics` of one detector's corner errors (T, N, 2), px, NaN where not found; the resamples'
    from the trial counts ``weights`` (B, T) through the sums Σ w e, Σ w e², Σ w of each corner coordinate (a
    corner seen in fewer than two trials of a resample has no spread there)."""
    seen = np.isfinite(errors[..., 0])  # (T, N)
    values = np.where(seen[..., None], errors, 0.0).reshape(len(errors), -1)  # (T, 2N)
    counts = np.repeat(seen.astype(np.float64), 2, axis=1)  # (T, 2N)

    def spread(w: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray]:
        """(Σ of squared deviations about each coordinate's mean, Σ (count − 1), the means) under weights w (…, T)."""
        n, s, q = w @ counts, w @ values, w @ values**2
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(n > 0, s / np.maximum(n, 1), np.nan)
        several = n >= 2
        deviations = np.where(several, q - np.where(several, s * mean, 0.0), 0.0).sum(axis=-1)
        return deviations, np.where(several, n - 1, 0.0).sum(axis=-1), mean

    if not seen.any():
        return _CornerStatistics(None, None, None, np.full(len(weights), np.nan))
    rms_sigma = math.sqrt(float(np.sum(values**2)) / float(np.sum(counts)))  # per coordinate: RMS / √2
    deviations, degrees, mean = spread(np.ones(len(errors)))
    # per coordinate, over the corners seen at all (a corner never seen has no mean error, not a zero one)
    fixed = math.sqrt(float(np.nanmean(np.sum(mean.reshape(-1, 2) ** 2, axis=1))) / 2.0)
    # a constant corner's deviations sum to a rounding error of either sign: σ 0, not a math domain error
    random = math.sqrt(max(float(deviations), 0.0) / float(degrees)) if degrees > 0 else None
    deviations_b, degrees_b, _ = spread(weights)
    with np.errstate(invalid="ignore", divide="ignore"):
        random_b = np.where(degrees_b > 0, np.sqrt(np.maximum(deviations_b, 0.0) / np.maximum(degrees_b, 1)), np.nan)
    return _CornerStatistics(rms_sigma, fixed, random, random_b)


def _quotient(numerator: NDArray[np.float64], denominator: NDArray[np.float64]) -> NDArray[np.float64]:
    """``numerator / denominator``, NaN where the denominator is 0 (a resample of one trial repeated has no
    spread)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(denominator > 0, numerator / np.where(denominator > 0, denominator, 1.0), np.nan)


def _ratio(numerator: float | None, denominator: float | None) -> float | None:
    return None if numerator is None or not denominator else float(numerator / denominator)


#: The figures of a row whose every trial failed.
_EMPTY = (
    "mean_attitude_error_deg",
    "mean_attitude_error_interval",
    "median_attitude_error_deg",
    "mean_translation_error_mm",
    "pipeline_efficiency",
    "pipeline_efficiency_interval",
)


def _errors_row(errors: NDArray, translation: NDArray, weights: NDArray, bound_deg: float) -> tuple[dict, NDArray]:
    """A row's δθ figures over its successful trials (the finite ``errors``), and its resamples' mean δθ."""
    ok = np.isfinite(errors)
    if not ok.any():
        return dict.fromkeys(_EMPTY), np.full(len(weights), np.nan)
    mean, mean_b, n_ok = float(np.mean(errors[ok])), _weighted_mean(errors, weights), int(ok.sum())
    return {
        "mean_attitude_error_deg": mean,
        "mean_attitude_error_interval": _interval(mean_b, n_ok),
        "median_attitude_error_deg": float(np.median(errors[ok])),
        "mean_translation_error_mm": float(np.mean(translation[ok])),
        "pipeline_efficiency": mean / bound_deg,
        "pipeline_efficiency_interval": _interval(mean_b / bound_deg, n_ok),
    }, mean_b


def _figures(
    plan: _Plan, records: list[_Trial], bound_deg: float, crlb_unit: dict[str, float]
) -> tuple[list[DetectorFigures], list[PipelineFigures]]:
    """Per detector and per detector × method, from the trials' records (in trial order)."""
    trials, n_points = len(records), len(plan.target.corners())
    resamples = np.random.default_rng(BOOTSTRAP_SEED).integers(0, trials, size=(BOOTSTRAP_RESAMPLES, trials))
    weights = np.zeros((BOOTSTRAP_RESAMPLES, trials))
    np.add.at(weights, (np.arange(BOOTSTRAP_RESAMPLES)[:, None], resamples), 1.0)
    columns = len(plan.detectors) * len(plan.methods)
    attitude = np.array([r.attitude for r in records], dtype=np.float64).reshape(trials, columns)
    translation = np.array([r.translation for r in records], dtype=np.float64).reshape(trials, columns)
    corner_errors = np.array([r.corner_errors for r in records], dtype=np.float64).reshape(
        trials, len(plan.detectors), n_points, 2
    )
    all_unit = crlb_unit["all"]
    detectors, rows = [], []
    for d, detector in enumerate(plan.detectors):
        corners = _corner_statistics(corner_errors[:, d], weights)
        sigma, sigma_b = corners.random, corners.random_resampled
        seen = int(np.count_nonzero(np.isfinite(corner_errors[:, d, :, 0]).any(axis=1)))
        crlb = None if sigma is None else all_unit * sigma
        efficiency = _ratio(crlb, bound_deg)
        note = BELOW_ONE_NOTE if efficiency is not None and efficiency < 1.0 else ""
        fixed_deg = _fixed_error_attitude_deg(plan, corner_errors[:, d])
        figures = DetectorFigures(
            detector=detector,
            trials=trials,
            detected=sum(1 for r in records if not r.detector_reasons[d]),
            failure_reasons=_reason_counts([r.detector_reasons[d] for r in records if r.detector_reasons[d]]),
            corner_sigma_px=sigma,
            corner_sigma_interval=None if sigma is None else _interval(sigma_b, seen),
            crlb_mean_attitude_error_deg=crlb,
            detector_efficiency=None if note else efficiency,
            detector_efficiency_interval=None
            if sigma is None or note
            else _interval(all_unit * sigma_b / bound_deg, seen),
            corner_rms_sigma_px=corners.rms_sigma,
            corner_bias_rms_px=corners.fixed,
            fixed_error_attitude_deg=fixed_deg,
            fixed_error_efficiency=_ratio(fixed_deg, bound_deg),
            detector_efficiency_note=note,
        )
        detectors.append(figures)
        for m, (name, subset) in enumerate(plan.methods):
            column = d * len(plan.methods) + m
            errors, row_translation = attitude[:, column], translation[:, column]
            measured, mean_b = _errors_row(errors, row_translation, weights, bound_deg)
            mean, n_ok = measured["mean_attitude_error_deg"], int(np.isfinite(errors).sum())
            rows.append(
                PipelineFigures(
                    detector=detector,
                    estimator=name,
                    subset=subset,
                    n_points=len(subset_indices(plan.target.corners(), subset)),
                    trials=trials,
                    failures=trials - n_ok,
                    failure_reasons=_reason_counts([r.reasons[column] for r in records if r.reasons[column]]),
                    photometric_bound_deg=bound_deg,
                    corner_sigma_px=sigma,
                    crlb_mean_attitude_error_deg=crlb,
                    subset_crlb_mean_attitude_error_deg=None if sigma is None else crlb_unit[subset] * sigma,
                    detector_efficiency=figures.detector_efficiency,
                    detector_efficiency_interval=figures.detector_efficiency_interval,
                    estimator_efficiency=None if note else _ratio(mean, crlb),
                    estimator_efficiency_interval=None
                    if crlb is None or mean is None or note
                    else _interval(_quotient(mean_b, all_unit * sigma_b), n_ok),
                    efficiency_note=note,
                    **measured,
                )
            )
    if plan.ml:
        rows.append(_ml_figures(records, weights, bound_deg))
    return detectors, rows


def _fixed_error_attitude_deg(plan: _Plan, errors: NDArray[np.float64]) -> float | None:
    """δθ, deg, of the perspective pose from one detector's mean corners over the trials (``errors`` (T, N, 2), px,
    NaN where not found, about the exact projections): the pose error its fixed corner error alone causes. None
    when a corner was never found or the estimate fails."""
    seen = np.isfinite(errors[..., 0])
    if not seen.any(axis=0).all():
        return None
    object_points = plan.target.corners()
    with np.errstate(invalid="ignore"):
        mean_error = np.nanmean(errors, axis=0)
    corners = project(object_points, plan.pose, plan.camera) + mean_error
    result = estimate(estimator_spec(START_ESTIMATOR), object_points, corners, plan.camera, PluginCalls(call_plugin))
    return float(attitude_error_deg(plan.pose.R, result.pose.R)) if result.ok else None


def _ml_figures(records: list[_Trial], weights: NDArray[np.float64], bound_deg: float) -> PipelineFigures:
    """The maximum-likelihood row."""
    errors = np.array([r.ml_attitude for r in records])
    measured, _ = _errors_row(errors, np.array([r.ml_translation for r in records]), weights, bound_deg)
    starts: dict[str, int] = {}
    for r in records:
        starts[r.ml_start] = starts.get(r.ml_start, 0) + 1
    return PipelineFigures(
        detector=None,
        estimator=ML_ESTIMATOR,
        subset="pixels",
        n_points=0,
        trials=len(records),
        failures=int(np.sum(~np.isfinite(errors))),
        failure_reasons=_reason_counts([r.ml_reason for r in records if r.ml_reason]),
        photometric_bound_deg=bound_deg,
        starts=starts,
        **measured,
    )


# ----------------------------------------------------------------------------------------------- the run


def _render(scenario: Scenario, spp: int, seed: int, variant: str | None) -> tuple[NDArray[np.float32], dict, object]:
    """The scenario's board at its pose, rendered once: (radiance, the render's record, the scene)."""
    from checkerpose.render import CheckerScene

    settings = RenderSettings(spp=int(spp))
    scene = CheckerScene(scenario.camera, scenario.board, settings, variant=variant)
    render_seed = int(np.random.SeedSequence(seed, spawn_key=(RENDER_STREAM,)).generate_state(1)[0])
    radiance = scene.render(scenario.pose, seed=render_seed)
    record = (
        {"source": "mitsuba"} | settings.to_dict() | {"seed": render_seed, "window": list(scene.window(scenario.pose))}
    )
    record |= scene.versions
    return radiance, record, scene


def _chunks(trials: int, workers: int) -> list[list[int]]:
    """The trials in contiguous chunks: about 50 (a progress bar's steps) in this process, four per worker on a
    pool (each chunk sends the radiance image once)."""
    count = min(trials, 50 if workers == 1 else 4 * workers)
    return [list(chunk) for chunk in np.array_split(np.arange(trials), count) if len(chunk)]


def check_image_methods(scenario: Scenario, methods: Iterable[tuple[str, str]]) -> tuple[tuple[str, str], ...]:
    """The (estimator, subset) pairs, each checked to run on its subset of the scenario's board
    (:func:`checkerpose.eval.montecarlo.check_methods`); ValueError naming the one that cannot."""
    from checkerpose.eval.montecarlo import check_methods

    methods = tuple((name, subset) for name, subset in methods)
    if scenario.board is not None:
        check_methods(scenario.replace(object_points=scenario.board.corners()[:, :2]), methods)
    return methods


def check_image_detectors(scenario: Scenario, detectors: Iterable[str] | None) -> tuple[str, ...]:
    """The detectors to score: the given names, each checked to resolve (:func:`checkerpose.detect.get_detector`)
    and none twice, or (None) every built-in one that takes the board's kind
    (:func:`checkerpose.eval.run.default_detectors`)."""
    from checkerpose.detect import get_detector, target_kinds
    from checkerpose.eval.run import default_detectors
    from checkerpose.plugins import refuse_repeated

    kind = scenario.board.kind if scenario.board is not None else "checker"
    detectors = tuple(default_detectors((kind,)) if detectors is None else detectors)
    functions = [(name, get_detector(name)) for name in detectors]
    refuse_repeated(functions, "detector")
    for name, function in functions:
        if kind not in target_kinds(function):
            raise ValueError(
                f"expected a detector that takes a {kind} board, found {name!r} (it takes "
                f"{', '.join(target_kinds(function))})"
            )
    return detectors


def run_image_monte_carlo(
    scenario: Scenario,
    trials: int = DEFAULT_IMAGE_TRIALS,
    seed: int = 0,
    *,
    methods: Iterable[tuple[str, str]] = DEFAULT_METHODS,
    detectors: Iterable[str] | None = None,
    sensor: SensorModel | None = None,
    spp: int | None = None,
    ml: bool = True,
    workers: int = 1,
    progress: bool = False,
    radiance: NDArray | None = None,
    radiance_source: str = "given radiance image (not rendered)",
    variant: str | None = None,
) -> ImageMonteCarloResult:
    """The Monte Carlo on pixels of ``scenario`` (the module docstring).

    Parameters
    ----------
    scenario : Scenario
        Its ``[render]`` board (``scenario.board``) at its pose; its ``[images]`` give the default sensor and spp.
    trials : int
        Noisy images.
    seed : int
        Root seed: the render's sampler and every trial's noise.
    methods : iterable of (estimator, subset)
        As :func:`checkerpose.eval.montecarlo.run_monte_carlo` takes them (built-in names or ``module:function``).
    detectors : iterable of str, optional
        Default: every built-in detector that takes the board's kind (:func:`checkerpose.eval.run.default_detectors`).
    sensor : SensorModel, optional
        Default: the scenario's ``[images]`` sensor. It must have noise.
    spp : int, optional
        Samples per pixel of the render (default: the scenario's ``[images]``).
    ml : bool
        Run the maximum-likelihood row.
    workers : int
        Local worker processes (the trials are split among them; the figures do not depend on it).
    progress : bool
    radiance : ndarray, shape (H, W), optional
        The noise-free radiance to develop instead of rendering it (e.g. the exact oracle image).
    radiance_source : str
        What ``radiance`` is, for the result's ``render`` record (``source``).
    variant : str, optional
        The Mitsuba variant.

    Returns
    -------
    ImageMonteCarloResult

    Raises
    ------
    ValueError
        A scenario without a board, a bad trial count, worker count, sensor (no noise), detector, estimator or
        subset; or a bound the image model cannot give (:class:`checkerpose.eval.photometric.UnmodelledImage`).
    """
    from checkerpose.eval.parallel import parallel_map
    from checkerpose.eval.photometric import photometric_bound

    if isinstance(trials, bool) or int(trials) != trials or trials < 1:
        raise ValueError(f"expected trials to be a positive integer, found {trials!r}")
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"expected workers to be a positive integer, found {workers!r}")
    if scenario.board is None:
        raise ValueError(f"scenario {scenario.name!r} has no [render] section: it names no board to photograph")
    settings = scenario.images_settings
    sensor = settings.sensor() if sensor is None else sensor
    if sensor.full_well_e is None:
        raise ValueError("expected a sensor with noise (full_well_e): without noise every trial is the same image")
    sensor.check_image_size(scenario.camera.width, scenario.camera.height)
    spp = settings.spp if spp is None else spp
    methods = check_image_methods(scenario, methods)
    detectors = check_image_detectors(scenario, detectors)
    model = ImageModel.from_settings(scenario.camera, scenario.board, scenario.pose, RenderSettings(spp=int(spp)))
    if radiance is None:
        radiance, render, scene = _render(scenario, spp, seed, variant)
        bound = photometric_bound(scene, scenario.pose, sensor=sensor)
    else:
        radiance = np.asarray(radiance, dtype=np.float32)
        if radiance.shape != (scenario.camera.height, scenario.camera.width):
            raise ValueError(
                f"expected a radiance image of the camera's size {scenario.camera.height}×{scenario.camera.width}, "
                f"found shape {radiance.shape}"
            )
        render = {"source": str(radiance_source)}
        bound = photometric_bound(model, sensor=sensor)
    bias = fit_pose_to_pixels(sensor.expected_raw(radiance, scenario.camera), model, sensor, scenario.pose)
    render_bias = (
        {
            "attitude_error_deg": float(attitude_error_deg(scenario.pose.R, bias.pose.R)),
            "translation_error_mm": float(translation_error_mm(scenario.pose.t, bias.pose.t)),
        }
        if bias
        else {"reason": bias.reason}
    )
    plan = _Plan(
        scenario.camera, scenario.board, scenario.pose, radiance, sensor, model, int(seed), detectors, methods, ml
    )
    crlb_unit = {
        subset: cramer_rao_bound(
            scenario.board.corners()[subset_indices(scenario.board.corners(), subset)],
            scenario.pose,
            scenario.camera,
            1.0,
            samples=CRLB_SAMPLES,
        ).mean_attitude_error_deg
        for subset in {"all"} | {subset for _, subset in methods}
    }
    records: list[_Trial] = []
    bar = tqdm(total=int(trials), desc="monte carlo on pixels", unit="trial", disable=not progress, leave=False)
    try:
        for done in parallel_map(_trials_task, [(plan, chunk) for chunk in _chunks(int(trials), workers)], workers):
            records += done
            bar.update(len(done))
    finally:
        bar.close()
    records.sort(key=lambda r: r.index)
    detector_figures, rows = _figures(plan, records, bound.mean_attitude_error_deg, crlb_unit)
    return ImageMonteCarloResult(
        scenario, int(trials), int(seed), sensor, render, bound, render_bias, detector_figures, rows
    )
