"""Pose error against one impairment: a sweep of one dataset-config key.

A sweep renders the same dataset (same seed: the same poses, the same render and noise streams) once
per value of one key — ``sensor.jpeg_quality``, ``sensor.blur_sigma_px``, ``camera.distortion``,
``motion.exposure_ms``, … — scores every value's dataset with the chosen detectors and estimators, and
tabulates each detector × estimator × subset's mean attitude error (with a 95 % bootstrap interval over
the items), the failure rate and the corner RMS against the truth, beside the Cramér–Rao bound. Because
only the swept key changes, a difference between two values is that key's cost in pose accuracy.

The sweep is :func:`checkerpose.eval.dataset.generate` and :func:`checkerpose.eval.run.run` in a loop; it
adds no scoring of its own.
"""

from __future__ import annotations

import copy
import csv
import io
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from checkerpose.eval.config import ConfigError, DatasetConfig
from checkerpose.io import atomic_path, is_finite_number, refuse_existing

# The sweep itself renders and scores (render/, detect/, estimate/ through generate and run): those are imported
# inside `sweep`, so the report reads a sweep's CSV and draws its figure without loading a stage.

__all__ = [
    "BOOTSTRAP_RESAMPLES",
    "SweepPoint",
    "read_sweep_csv",
    "set_key",
    "sweep",
    "sweep_figure",
    "write_sweep_csv",
]

#: Bootstrap resamples of the items for each mean's 95 % interval.
BOOTSTRAP_RESAMPLES = 2000


@dataclass(frozen=True)
class SweepPoint:
    """One value of the swept key, for one detector × estimator × subset.

    Attributes
    ----------
    key : str
        The dotted config key (``section.key``).
    value : str
        The value as JSON text (a list stays a list: ``[-0.2, 0.05, 0, 0, 0]``).
    detector, estimator, subset : str
    n, ok : int
        Items, and items scored ok.
    mean_rot_err_deg : float or None
        Mean attitude error δθ over the items scored ok, degrees.
    low_rot_err_deg, high_rot_err_deg : float or None
        Its 95 % bootstrap interval (percentiles of :data:`BOOTSTRAP_RESAMPLES` resamples of the items).
    mean_crlb_rot_deg : float or None
        Mean Cramér–Rao bound on δθ at each item's true pose, degrees.
    mean_trans_err_mm : float or None
    failure_rate : float
    corner_rms_px : float or None
        The detector's mean corner RMS against the truth, pixels.
    """

    key: str
    value: str
    detector: str
    estimator: str
    subset: str
    n: int
    ok: int
    mean_rot_err_deg: float | None
    low_rot_err_deg: float | None
    high_rot_err_deg: float | None
    mean_crlb_rot_deg: float | None
    mean_trans_err_mm: float | None
    failure_rate: float
    corner_rms_px: float | None


def set_key(raw: dict, key: str, value: object) -> dict:
    """A copy of the config ``raw`` with ``section.key`` (or a top-level ``key``) set to ``value``.

    Raises
    ------
    ConfigError
        If ``key`` is not ``name`` or ``section.name`` of letters, digits and ``_``, or its section is not a
        table in ``raw`` (a missing section is created).
    """
    parts = key.split(".")
    if not 1 <= len(parts) <= 2 or not all(part and part.replace("_", "a").isalnum() for part in parts):
        raise ConfigError(f"expected a config key as section.name (e.g. sensor.jpeg_quality), found {key!r}")
    changed = copy.deepcopy(raw)
    table = changed
    if len(parts) == 2:
        table = changed.setdefault(parts[0], {})
        if not isinstance(table, dict):
            raise ConfigError(f"expected [{parts[0]}] to be a table in the config, found {table!r:.60}")
    table[parts[-1]] = value
    return changed


def _value_text(value: object) -> str:
    return json.dumps(value, separators=(", ", ": "))


def _folder_name(index: int, value: object) -> str:
    text = "".join(ch if ch.isalnum() or ch in "-." else "_" for ch in _value_text(value))
    return f"{index:02d}_{text[:40]}"


def _interval(values: np.ndarray, seed: int) -> tuple[float | None, float | None]:
    if len(values) < 2:
        return None, None
    rng = np.random.default_rng(seed)
    means = values[rng.integers(0, len(values), (BOOTSTRAP_RESAMPLES, len(values)))].mean(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return float(low), float(high)


def _points(key: str, value: object, rows: list[dict], items: list[str], seed: int) -> list[SweepPoint]:
    from checkerpose.eval.results import corner_rms_by_detector, summarise

    rms = corner_rms_by_detector(rows)
    points = []
    for summary in summarise(rows, items):  # an item without an ok row is a failure, even if it has no row
        errors = np.array(
            [
                r["rot_err_deg"]
                for r in rows
                if r["ok"]
                and r["rot_err_deg"] is not None
                and (r["detector"], r["estimator"], r["subset"])
                == (summary.detector, summary.estimator, summary.subset)
            ],
            dtype=np.float64,
        )
        low, high = _interval(errors, seed)
        points.append(
            SweepPoint(
                key,
                _value_text(value),
                summary.detector,
                summary.estimator,
                summary.subset,
                summary.n,
                summary.ok,
                summary.mean_rot_err_deg,
                low,
                high,
                summary.mean_crlb_rot_deg,
                summary.mean_trans_err_mm,
                summary.failure_rate,
                rms.get(summary.detector),
            )
        )
    return points


def sweep(
    config: DatasetConfig,
    key: str,
    values: Sequence[object],
    out_dir: Path | str,
    *,
    detectors: Iterable[str] | None = None,
    estimators: Iterable[str] | None = None,
    workers: int = 1,
    force: bool = False,
) -> list[SweepPoint]:
    """Render ``config`` once per value of ``key`` into ``out_dir/<index>_<value>/`` and score each.

    Parameters
    ----------
    config : DatasetConfig
        The base dataset; every value keeps its count, seed and every other key.
    key : str
        ``section.name`` of the dataset config, e.g. ``"sensor.jpeg_quality"``.
    values : sequence
        TOML-like values (numbers, strings, lists), each validated as the config would be.
    out_dir : path
        One dataset folder per value (resumed as :func:`~checkerpose.eval.dataset.generate` resumes).
    detectors, estimators : iterable of str, optional
        As for :func:`checkerpose.eval.run.run` (None: every built-in).
    workers : int
    force : bool
        As for :func:`~checkerpose.eval.dataset.generate`.

    Returns
    -------
    list of SweepPoint
        In the order of ``values``, then detector, estimator, subset.

    Raises
    ------
    ConfigError
        A value that the config refuses (the message names the value and the key), before anything is
        rendered; or no values.
    """
    from checkerpose.eval.config import parse_dataset
    from checkerpose.eval.dataset import generate
    from checkerpose.eval.items import find_items
    from checkerpose.eval.run import run

    if not values:
        raise ConfigError(f"expected at least one value to sweep {key} over, found none")
    configs = []
    for value in values:
        try:
            configs.append(parse_dataset(set_key(config.raw, key, value), f"sweep value {_value_text(value)}"))
        except ConfigError:
            raise
        except ValueError as error:
            raise ConfigError(f"sweep value {_value_text(value)} of {key}: {error}") from None
    out_dir = Path(out_dir)
    points: list[SweepPoint] = []
    for index, (value, value_config) in enumerate(zip(values, configs, strict=True)):
        folder = out_dir / _folder_name(index, value)
        generate(value_config, folder, workers=workers, force=force)
        items = find_items(folder)
        rows = run(items, detectors, estimators, workers=workers)
        points += _points(key, value, rows, [item.name for item in items], seed=config.seed + index)
    return points


def write_sweep_csv(points: Sequence[SweepPoint], path: Path | str, force: bool = False) -> None:
    """The sweep as CSV (one row per :class:`SweepPoint`, empty cells for None), written atomically."""
    path = Path(path)
    refuse_existing([path], force)
    buffer = io.StringIO()
    names = list(SweepPoint.__dataclass_fields__)
    writer = csv.DictWriter(buffer, names, lineterminator="\n")
    writer.writeheader()
    for point in points:
        writer.writerow({k: "" if v is None else v for k, v in asdict(point).items()})
    with atomic_path(path, force=True) as temporary:
        Path(temporary).write_text(buffer.getvalue())


_INTEGERS = ("n", "ok")
_TEXTS = ("key", "value", "detector", "estimator", "subset")


def read_sweep_csv(path: Path | str) -> list[SweepPoint]:
    """The points of a CSV written by :func:`write_sweep_csv`.

    Raises
    ------
    ValueError
        Not UTF-8, another header, or a cell that is not what its column holds (integers ``n ≥ ok ≥ 0``;
        finite numbers ≥ 0 or empty for the errors, bounds and RMS; a rate in [0, 1]); the message names the
        file, the line and the column.
    """
    path = Path(path)
    names = list(SweepPoint.__dataclass_fields__)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{path}: expected a UTF-8 CSV written by checkerpose sweep, found other bytes") from None
    reader = csv.DictReader(io.StringIO(text))
    if reader.fieldnames != names:
        raise ValueError(f"{path}: expected the header {','.join(names)}, found {reader.fieldnames}")
    points = []
    for line, row in enumerate(reader, start=2):
        values: dict[str, object] = {}
        for name in names:
            cell = row[name]
            if cell is None:
                raise ValueError(f"{path}, line {line}: expected {len(names)} cells, found fewer")
            if name in _TEXTS:
                values[name] = cell
                continue
            if cell == "" and name not in (*_INTEGERS, "failure_rate"):
                values[name] = None
                continue
            try:
                number = int(cell) if name in _INTEGERS else float(cell)
            except ValueError:
                number = None
            if number is None or not is_finite_number(number) or number < 0:
                raise ValueError(f"{path}, line {line}, column {name}: expected a finite number ≥ 0, found {cell!r}")
            values[name] = number
        if values["ok"] > values["n"] or values["failure_rate"] > 1:
            raise ValueError(f"{path}, line {line}: expected ok ≤ n and failure_rate ≤ 1, found {row}")
        points.append(SweepPoint(**values))
    if not points:
        raise ValueError(f"{path}: expected sweep points, found only the header")
    return points


def sweep_figure(points: Sequence[SweepPoint], subset: str, title: str = "") -> str:
    """Mean δθ (log scale, 95 % intervals) against the swept value, one line per detector × estimator of
    ``subset``, the mean CRLB dashed, and "k/n failed" beside every mean that holds only the items scored
    ok; an inline SVG document (matplotlib)."""
    from matplotlib.figure import Figure

    from checkerpose.eval.figures import PALETTE, log_scale
    from checkerpose.eval.figures import literal as _literal

    chosen = [p for p in points if p.subset == subset]
    if not chosen:
        raise ValueError(
            f"expected sweep points of subset {subset!r}, found subsets {sorted({p.subset for p in points})}"
        )
    values = list(dict.fromkeys(p.value for p in chosen))
    x = np.arange(len(values))
    figure = Figure(figsize=(6.4, 3.6), layout="constrained")  # no pyplot: no global state, thread-safe
    axis = figure.subplots()
    colours = PALETTE  # Okabe–Ito: distinguishable with every common colour-vision deficiency
    methods = list(dict.fromkeys((p.detector, p.estimator) for p in chosen))
    for number, (detector, estimator) in enumerate(methods):
        mine = {p.value: p for p in chosen if (p.detector, p.estimator) == (detector, estimator)}
        mean = np.array([_or_nan(mine.get(v), "mean_rot_err_deg") for v in values])
        low = np.array([_or_nan(mine.get(v), "low_rot_err_deg") for v in values])
        high = np.array([_or_nan(mine.get(v), "high_rot_err_deg") for v in values])
        colour = colours[number % len(colours)]
        axis.errorbar(
            x,
            mean,
            yerr=[mean - low, high - mean],
            marker="o",
            capsize=3,
            color=colour,
            label=_literal(f"{detector} + {estimator}"),
        )
        for position, value in zip(x, values, strict=True):  # a mean over survivors is marked as such
            point = mine.get(value)
            if point is not None and point.ok < point.n:
                axis.annotate(
                    f"{point.n - point.ok}/{point.n} failed",
                    (position, mean[position] if np.isfinite(mean[position]) else axis.get_ylim()[0]),
                    textcoords="offset points",
                    xytext=(4, 6 + 9 * number),
                    fontsize=7,
                    color=colour,
                )
        if number == 0:
            bound = np.array([_or_nan(mine.get(v), "mean_crlb_rot_deg") for v in values])
            axis.plot(x, bound, "k--", label="Cramér–Rao bound")
    axis.set_xticks(x, values, rotation=20 if max(len(v) for v in values) > 6 else 0)
    axis.set_xlabel(_literal(chosen[0].key))
    axis.set_ylabel("mean attitude error δθ (°)")
    log_scale(axis, "y")  # plain numbers: 0.01, 0.02, 0.05
    axis.set_title(_literal(title or _sweep_finding(chosen, values, subset)), fontsize=10)
    axis.legend(fontsize=7)
    buffer = io.StringIO()
    figure.savefig(buffer, format="svg", metadata={"Date": None})
    return buffer.getvalue()


def _sweep_finding(points: Sequence[SweepPoint], values: list[str], subset: str) -> str:
    """The sweep figure's title: the swept key and the largest change of a method's mean δθ from the first
    value to the last ("classic + perspective: δθ ×4.2 from 0.7 to 3.5")."""
    key = points[0].key
    changes = []
    for detector, estimator in dict.fromkeys((p.detector, p.estimator) for p in points):
        mine = {p.value: p.mean_rot_err_deg for p in points if (p.detector, p.estimator) == (detector, estimator)}
        first, last = mine.get(values[0]), mine.get(values[-1])
        if first and last and len(values) > 1:
            changes.append((max(last / first, first / last), last / first, f"{detector} + {estimator}"))
    if not changes:
        return f"pose error against {key} ({subset} corners)"
    _, factor, method = max(changes)
    return f"{key} ({subset}): {method} δθ ×{factor:.2g} from {values[0]} to {values[-1]}"


def _or_nan(point: SweepPoint | None, name: str) -> float:
    value = None if point is None else getattr(point, name)
    return math.nan if value is None else float(value)
