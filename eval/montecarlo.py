"""Monte Carlo over image noise: every estimator beside the Cramér–Rao bound.

Target + Pose + Camera → exact projections + Gaussian noise (σ px per
coordinate) → every estimator → attitude and translation errors → mean,
median and 95th percentile, and the efficiency against the bound.

All estimators see the same noisy images (common random numbers), drawn from
``numpy.random.SeedSequence(seed)``. Point subsets: ``all`` (every point),
``four`` (the four extreme points, for church4) and ``three`` (three of them,
for Church's 3-point method and AP3P).

A trial is a failure, with its reason, when the estimator fails, raises,
returns something that is not an :class:`~checkerpose.estimate.Estimate`,
or reports success with no pose or a pose that is not finite or not a
rotation. Failures are counted per method with their most common reasons;
a method that fails every trial has no figures (None, null in JSON), never
a NaN mean.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import tomllib
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from checkerpose import Camera, Pose, Target
from checkerpose.estimate import MIN_POINTS, Estimate, get_estimator, perspective_batch, projective_batch
from checkerpose.eval.crlb import MAX_SIGMA_PX, MIN_SIGMA_PX, CramerRaoBound, cramer_rao_bound
from checkerpose.eval.metrics import attitude_error_deg, translation_error_mm, translation_error_percent
from checkerpose.projection import project
from checkerpose.rotations import matrix_from_rotation_vector

__all__ = [
    "Scenario", "MethodResult", "MonteCarloResult", "DEFAULT_METHODS", "load_preset", "scenario_from_config",
    "run_monte_carlo", "run_sweep", "SWEEPS", "PRESETS", "format_table", "format_sweep", "load_config",
]

PRESETS = ("horn1999",)

#: (estimator, point subset) pairs of the default table, in display order.
DEFAULT_METHODS: tuple[tuple[str, str], ...] = (
    ("projective", "all"),
    ("projective_svd", "all"),
    ("perspective", "all"),
    ("church", "three"),
    ("church4", "four"),
    ("cv_iterative", "all"),
    ("cv_ippe", "all"),
    ("cv_sqpnp", "all"),
    ("cv_epnp", "all"),
    ("cv_ap3p", "four"),
)

#: Vectorised equivalents used for speed: trial by trial the single estimator's verdict, reason and pose
#: (see checkerpose.estimate.batch; perspective_batch re-solves failed starts with perspective itself).
_BATCH = {"projective": projective_batch, "perspective": perspective_batch}

#: Values of each sweep: σ (px), tilt (deg), distance (mm), points per side of a grid.
SWEEPS: dict[str, tuple[float, ...]] = {
    "sigma": (0.05, 0.1, 0.2, 0.5, 1.0, 2.0),
    "tilt": (0.0, 15.0, 30.0, 45.0, 60.0, 75.0),
    "distance": (400.0, 800.0, 1600.0, 3200.0, 6400.0),
    "points": (2, 3, 4, 5, 7),
}


@dataclass(frozen=True)
class Scenario:
    """One Monte Carlo configuration.

    Attributes
    ----------
    name : str
    camera : Camera
    object_points : ndarray, shape (N, 2), mm
    tilt_deg, distance_mm, roll_deg : float
        The pose: roll about the target normal, then tilt about the target x
        axis; the target centre on the optical axis at ``distance_mm``.
    sigma_px : float
        Image noise per coordinate.
    paper : dict of str to float
        The paper's mean attitude errors (deg), by estimator.
    """

    name: str
    camera: Camera
    object_points: NDArray[np.float64]
    tilt_deg: float
    distance_mm: float
    roll_deg: float
    sigma_px: float
    paper: dict[str, float] = field(default_factory=dict)

    @property
    def pose(self) -> Pose:
        tilt = matrix_from_rotation_vector([np.radians(self.tilt_deg), 0.0, 0.0])
        roll = matrix_from_rotation_vector([0.0, 0.0, np.radians(self.roll_deg)])
        return Pose(tilt @ roll, [0.0, 0.0, self.distance_mm])

    def subset(self, name: str) -> NDArray[np.intp]:
        """Indices of a point subset: ``all``, ``four`` (extreme points) or ``three``."""
        points = self.object_points
        if name == "all":
            return np.arange(len(points))
        s, d = points[:, 0] + points[:, 1], points[:, 0] - points[:, 1]
        extreme = [int(np.argmin(s)), int(np.argmax(d)), int(np.argmax(s)), int(np.argmin(d))]
        if len(set(extreme)) < 4:
            raise ValueError(f"expected four distinct extreme points for the subset {name!r}, found {extreme}")
        if name == "four":
            return np.array(extreme)
        if name == "three":
            return np.array(extreme[:3])
        raise ValueError(f"expected a subset 'all', 'four' or 'three', found {name!r}")

    def replace(self, **changes) -> "Scenario":
        """A copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "camera": self.camera.to_dict(),
            "object_points": self.object_points.tolist(),
            "tilt_deg": self.tilt_deg,
            "distance_mm": self.distance_mm,
            "roll_deg": self.roll_deg,
            "sigma_px": self.sigma_px,
            "pose": self.pose.to_dict(),
        }


_CONFIG_KEYS = {
    "": {"name", "description", "camera", "target", "pose", "noise", "paper", "render"},
    "camera": {"focal_mm", "pixel_um", "width", "height", "principal_point"},
    "target": {"points"},
    "pose": {"tilt_deg", "distance_mm", "roll_deg"},
    "noise": {"sigma_px"},
    "render": {"squares_x", "squares_y", "square_mm", "margin_mm"},
}


def _check_keys(table: dict, section: str) -> None:
    unknown = set(table) - _CONFIG_KEYS[section]
    if unknown:
        where = f"[{section}]" if section else "the top level"
        raise ValueError(f"unknown key(s) {sorted(unknown)} in {where}; expected some of {sorted(_CONFIG_KEYS[section])}")


def _number(table: dict, section: str, key: str, low: float, high: float, default: float | None = None) -> float:
    if key not in table:
        if default is None:
            raise ValueError(f"missing key [{section}].{key}")
        return default
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
        raise ValueError(f"expected [{section}].{key} in [{low:g}, {high:g}], found {value!r}")
    return float(value)


def _integer(table: dict, section: str, key: str, low: int, high: int) -> int:
    value = table.get(key)
    if key in table and (isinstance(value, bool) or not isinstance(value, int)):
        raise ValueError(f"expected [{section}].{key} to be an integer in [{low}, {high}], found {value!r}")
    return int(_number(table, section, key, low, high))


def _points(target: dict) -> NDArray[np.float64]:
    """``[target].points``: at least 4 [x, y] pairs of finite numbers (mm)."""
    if "points" not in target:
        raise ValueError("missing key [target].points")
    value = target["points"]
    pairs = isinstance(value, list) and all(
        isinstance(p, list) and len(p) == 2
        and all(isinstance(c, (int, float)) and not isinstance(c, bool) and np.isfinite(c) for c in p)
        for p in value)
    if not pairs or len(value) < 4:
        raise ValueError(f"expected [target].points to be a list of at least 4 [x, y] pairs of finite numbers (mm), "
                         f"found {value!r:.200}")
    return np.asarray(value, dtype=np.float64)


def load_config(path: Path | str) -> dict:
    """The parsed TOML of a Monte Carlo config file; errors name the file.

    Raises
    ------
    ValueError
        If the file is not UTF-8 or not TOML.
    """
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as error:
        raise ValueError(f"cannot read {path}: expected a UTF-8 TOML config, found undecodable bytes ({error})") from None
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"cannot parse {path}: {error}") from None


def scenario_from_config(config: dict) -> Scenario:
    """Build a Scenario from a parsed TOML config; errors name the offending key."""
    _check_keys(config, "")
    for section in ("camera", "target", "pose", "noise"):
        if section not in config:
            raise ValueError(f"missing section [{section}]")
        _check_keys(config[section], section)
    cam = config["camera"]
    camera = Camera.from_physical(
        _number(cam, "camera", "focal_mm", 1e-3, 1e4),
        _number(cam, "camera", "pixel_um", 1e-3, 1e3),
        _integer(cam, "camera", "width", 1, 1_000_000),
        _integer(cam, "camera", "height", 1, 1_000_000),
        tuple(cam["principal_point"]) if "principal_point" in cam else None,
    )
    points = _points(config["target"])
    pose = config["pose"]
    return Scenario(
        name=str(config.get("name", "custom")),
        camera=camera,
        object_points=points,
        tilt_deg=_number(pose, "pose", "tilt_deg", 0.0, 89.0),
        distance_mm=_number(pose, "pose", "distance_mm", 1e-3, 1e9),
        roll_deg=_number(pose, "pose", "roll_deg", -360.0, 360.0, default=0.0),
        sigma_px=_number(config["noise"], "noise", "sigma_px", MIN_SIGMA_PX, MAX_SIGMA_PX),
        paper={str(k): float(v) for k, v in config.get("paper", {}).items()},
    )


def preset_config(name: str) -> dict:
    """The parsed TOML of a shipped preset (see :data:`PRESETS`)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}: expected one of {list(PRESETS)}")
    return tomllib.loads(importlib.resources.files("checkerpose.eval").joinpath(f"presets/{name}.toml").read_text())


def load_preset(name: str) -> Scenario:
    """The Monte Carlo scenario of a shipped preset."""
    return scenario_from_config(preset_config(name))


def render_target_from_config(config: dict) -> Target:
    """The checker board of a config's ``[render]`` section."""
    if "render" not in config:
        raise ValueError("missing section [render] (the board to photograph)")
    table = config["render"]
    _check_keys(table, "render")
    missing = {"squares_x", "squares_y", "square_mm"} - set(table)
    if missing:
        raise ValueError(f"missing key(s) {sorted(missing)} in [render]")
    return Target(table["squares_x"], table["squares_y"], table["square_mm"], table.get("margin_mm", table["square_mm"]))


#: Distinct failure reasons kept per method (the most common); the rest are counted as "other reasons".
MAX_REASONS = 5


@dataclass(frozen=True)
class MethodResult:
    """Errors of one estimator on one point subset over all trials.

    The error figures are over the successful trials only, and None when
    every trial failed. ``failure_reasons`` maps the most common reasons
    (up to :data:`MAX_REASONS`, then "other reasons") to their counts.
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

    def to_dict(self) -> dict:
        return {
            "schema": "checkerpose.montecarlo/1",
            "scenario": self.scenario.to_dict(),
            "trials": self.trials,
            "seed": self.seed,
            "crlb": {str(n): bound.to_dict() for n, bound in self.crlb.items()},
            "results": [r.to_dict() for r in self.results],
        }


def _noisy_images(scenario: Scenario, trials: int, seed: int) -> tuple[NDArray, NDArray]:
    exact = project(scenario.object_points, scenario.pose, scenario.camera)
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    noise = rng.standard_normal((trials, len(exact), 2)) * scenario.sigma_px
    return exact, exact[None] + noise


def _checked_poses(estimate: object) -> tuple[tuple[Pose, ...], str]:
    """The poses of a successful Estimate, or () and why the trial failed."""
    if not isinstance(estimate, Estimate):
        return (), f"the estimator returned {type(estimate).__name__}, expected a checkerpose Estimate"
    if not estimate:
        return (), estimate.reason or "the estimator failed without a reason"
    if not estimate.poses:
        return (), "the estimator reported success without a pose"
    for pose in estimate.poses:
        if not isinstance(pose, Pose):
            return (), f"the estimator reported a {type(pose).__name__} as a pose, expected a checkerpose Pose"
        R, t = np.asarray(pose.R, dtype=float), np.asarray(pose.t, dtype=float)
        if R.shape != (3, 3) or t.shape != (3,) or not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            return (), "the estimator reported success with a non-finite pose (NaN or inf)"
        if np.max(np.abs(R.T @ R - np.eye(3))) > 1e-6 or np.linalg.det(R) <= 0:
            return (), "the estimator reported success with a rotation that is not orthonormal"
    return tuple(estimate.poses), ""


def _loop(
    estimator: Callable, obj: NDArray, images: NDArray, camera: Camera, truth: Pose, pick_nearest: bool,
    progress: tqdm | None,
) -> tuple[NDArray, NDArray, NDArray, list[str]]:
    """Run a per-trial estimator; return R (B,3,3), t (B,3), ok (B,), and the reason of each failed trial.

    An estimator that raises, returns the wrong type or an unusable pose fails that trial, with the
    reason; the run goes on.
    """
    B = len(images)
    R = np.full((B, 3, 3), np.nan)
    t = np.full((B, 3), np.nan)
    ok = np.zeros(B, dtype=bool)
    reasons: list[str] = []
    for b in range(B):
        try:
            poses, reason = _checked_poses(estimator(obj, images[b], camera))
        except Exception as error:  # a plugin's bug fails its trial, never the run
            poses, reason = (), f"the estimator raised {type(error).__name__}: {error}"
        if poses:
            if pick_nearest:  # several exact solutions: score the one nearest the truth
                errors = [attitude_error_deg(truth.R, p.R) for p in poses]
                chosen = poses[int(np.argmin(errors))]
            else:
                chosen = poses[0]
            R[b], t[b], ok[b] = chosen.R, chosen.t, True
        else:
            reasons.append(reason)
        if progress is not None:
            progress.update(1)
    return R, t, ok, reasons


def _reason_counts(reasons: list[str]) -> dict[str, int]:
    """The most common reasons with their counts (:data:`MAX_REASONS`), the rest as "other reasons"."""
    counts = Counter(reasons).most_common()
    kept = dict(counts[:MAX_REASONS])
    rest = sum(count for _, count in counts[MAX_REASONS:])
    if rest:
        kept["other reasons"] = rest
    return kept


def run_monte_carlo(
    scenario: Scenario,
    trials: int = 10_000,
    seed: int = 0,
    methods: Iterable[tuple[str, str]] = DEFAULT_METHODS,
    progress: bool = False,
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

    Returns
    -------
    MonteCarloResult
    """
    if int(trials) != trials or trials < 1:
        raise ValueError(f"expected trials to be a positive integer, found {trials!r}")
    methods = [(name, subset) for name, subset in methods]
    truth = scenario.pose
    camera = scenario.camera
    _, images = _noisy_images(scenario, int(trials), seed)
    bounds: dict[int, CramerRaoBound] = {}
    plan = []
    for name, subset in methods:
        index = scenario.subset(subset)
        needed = MIN_POINTS.get(name, 3)
        if len(index) < needed or (name == "church" and len(index) != 3) or (name == "church4" and len(index) != 4):
            raise ValueError(f"estimator {name!r} cannot run on subset {subset!r} of {len(index)} points")
        plan.append((name, subset, index))
        if len(index) not in bounds:
            bounds[len(index)] = cramer_rao_bound(scenario.object_points[index], truth, camera, scenario.sigma_px)
    loop_trials = sum(trials for name, subset, _ in plan if not (name in _BATCH and subset == "all"))
    bar = tqdm(total=loop_trials, desc="monte carlo", unit="solve", disable=not progress, leave=False)
    results = []
    try:
        for name, subset, index in plan:
            obj = scenario.object_points[index]
            imgs = np.ascontiguousarray(images[:, index])
            reasons: list[str] = []
            if name in _BATCH and subset == "all":
                batch = _BATCH[name](obj, imgs, camera)
                R, t, ok = batch.R, batch.t, batch.ok
                reasons = [batch.reason(i) for i in np.flatnonzero(~ok)]
            else:
                R, t, ok, reasons = _loop(
                    get_estimator(name), obj, imgs, camera, truth, pick_nearest=(name == "church"), progress=bar
                )
            bound = bounds[len(index)]
            figures: dict[str, float | None] = dict.fromkeys(
                ("mean_attitude_error_deg", "median_attitude_error_deg", "p95_attitude_error_deg",
                 "mean_translation_error_mm", "mean_translation_error_percent", "efficiency"))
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
                    estimator=name if isinstance(name, str) else getattr(name, "__name__", str(name)),
                    subset=subset,
                    n_points=len(index),
                    trials=int(trials),
                    failures=int(np.sum(~ok)),
                    crlb_mean_attitude_error_deg=bound.mean_attitude_error_deg,
                    crlb_mean_translation_error_mm=bound.mean_translation_error_mm,
                    paper_mean_attitude_error_deg=scenario.paper.get(name),
                    first_failure_reason=reasons[0] if reasons else "",
                    failure_reasons=_reason_counts(reasons),
                    **figures,
                )
            )
    finally:
        bar.close()
    return MonteCarloResult(scenario, int(trials), seed, bounds, results)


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
) -> dict:
    """Mean errors and the bound as a function of one parameter.

    Parameters
    ----------
    parameter : {"sigma", "tilt", "distance", "points"}
        ``points`` replaces the target by an n × n grid over the same square.
    values : sequence, optional
        Defaults to :data:`SWEEPS` [parameter].

    Returns
    -------
    dict
        Schema ``checkerpose.montecarlo.sweep/1`` (see README).
    """
    if parameter not in SWEEPS:
        raise ValueError(f"unknown sweep {parameter!r}: expected one of {sorted(SWEEPS)}")
    values = SWEEPS[parameter] if values is None else tuple(values)
    methods = list(methods)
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
        usable = [(n, s) for n, s in methods if not (n == "church4" and len(varied.subset("all")) < 4)]
        result = run_monte_carlo(varied, trials=trials, seed=seed, methods=usable)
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
        "curve": curve,
    }


def _cell(value: float | None, width: int, digits: int) -> str:
    return f"{value:{width}.{digits}f}" if value is not None else f"{'–':>{width}}"


def format_table(result: MonteCarloResult) -> str:
    """The Monte Carlo table as plain text: one row per method, the bounds, then every method's failures.

    A method that failed every trial has no figures: its row says so instead.
    """
    width = max([15] + [len(r.estimator) for r in result.results])
    header = (
        f"{'estimator':<{width}} {'points':>6} {'fail':>5} {'mean°':>8} {'median°':>8} {'p95°':>8} "
        f"{'trans mm':>9} {'CRLB mm':>8} {'CRLB°':>8} {'effic.':>7} {'paper°':>7}"
    )
    lines = [header, "-" * len(header)]
    for r in result.results:
        paper = _cell(r.paper_mean_attitude_error_deg, 7, 2) if r.paper_mean_attitude_error_deg is not None else " " * 7
        start = f"{r.estimator:<{width}} {r.n_points:>6} {r.failures:>5} "
        if r.all_failed:
            lines.append(f"{start}all {r.trials} trials failed: no figures (reasons below)")
            continue
        lines.append(
            start + f"{_cell(r.mean_attitude_error_deg, 8, 4)} {_cell(r.median_attitude_error_deg, 8, 4)} "
            f"{_cell(r.p95_attitude_error_deg, 8, 4)} {_cell(r.mean_translation_error_mm, 9, 3)} "
            f"{r.crlb_mean_translation_error_mm:8.3f} {r.crlb_mean_attitude_error_deg:8.4f} "
            f"{_cell(r.efficiency, 7, 3)} {paper}"
        )
    for n, bound in sorted(result.crlb.items(), reverse=True):
        lines.append(
            f"CRLB, {n} points, σ = {bound.sigma_px:g} px: mean δθ {bound.mean_attitude_error_deg:.4f}°, "
            f"σ(ω) = {np.array2string(bound.rotation_std_deg, precision=4)}°, "
            f"σ(t) = {np.array2string(bound.translation_std_mm, precision=3)} mm"
        )
    for r in result.results:
        if r.failures:
            lines.append(f"{r.estimator} ({r.subset}): {r.failures} of {r.trials} trials failed:")
            lines.extend(f"    {count:>6} × {reason}" for reason, count in r.failure_reasons.items())
    return "\n".join(lines)


def format_sweep(document: dict) -> str:
    """A sweep (:func:`run_sweep`) as plain text: mean attitude error per value and method, "–" where every
    trial failed, then the failure counts."""
    names = [f"{r['estimator']}/{r['n_points']}" for r in document["curve"][0]["results"]]
    header = f"{document['parameter']:>9} {'CRLB°':>8} " + " ".join(f"{n:>16}" for n in names)
    lines = [f"mean attitude error (deg) against {document['parameter']}, {document['trials']} trials each", header]
    failures = []
    for point in document["curve"]:
        crlb = point["crlb"][str(point["n_points"])]["mean_attitude_error_deg"]
        cells = " ".join(_cell(r["mean_attitude_error_deg"], 16, 4) for r in point["results"])
        lines.append(f"{point['value']:>9g} {crlb:8.4f} {cells}")
        failures += [f"{point['value']:g}: {r['estimator']} failed {r['failures']} of {r['trials']} trials, e.g. "
                     f"{r['first_failure_reason']}" for r in point["results"] if r["failures"]]
    return "\n".join(lines + failures)
