"""Plain-text tables for a terminal: what ``checkerpose run``, ``regress``, ``montecarlo`` and
``generate`` print.

Formatting only: the figures are :func:`checkerpose.eval.results.summarise`'s and the failure counts
:func:`checkerpose.eval.results.failure_reasons`'s, the same the report and the gate use; the gate's checks
are :func:`checkerpose.eval.regress.compare`'s and its metrics :func:`checkerpose.eval.regress.measure`'s;
the Monte Carlo figures :func:`checkerpose.eval.montecarlo.run_monte_carlo`'s,
:func:`~checkerpose.eval.montecarlo.run_sweep`'s and (on pixels)
:func:`checkerpose.eval.montecarlo_images.run_image_monte_carlo`'s; a dataset's failed items
:func:`checkerpose.eval.dataset.generate`'s. This module imports none of them (nor any stage) at run time.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Protocol

import numpy as np

from checkerpose.eval.outliers import count_caption, outlier_count
from checkerpose.eval.results import Summary, failure_reasons, is_plugin_error

if TYPE_CHECKING:  # montecarlo imports the estimators: for the annotations only
    from checkerpose.eval.montecarlo import MonteCarloResult

__all__ = [
    "SHOWN_ITEM_REASONS",
    "SHOWN_REASONS",
    "GateCheck",
    "format_baseline_changes",
    "format_checks",
    "format_failed_items",
    "format_failures",
    "format_image_monte_carlo",
    "format_inliers",
    "format_monte_carlo",
    "format_outcome",
    "format_summary",
    "format_sweep",
]

#: How many of the most common failure reasons :func:`format_failures` shows.
SHOWN_REASONS = 5


def _figure(value: float | None, width: int, digits: int) -> str:
    """``value`` right-aligned in ``width`` characters with ``digits`` decimals; "–" for None (no figure)."""
    return f"{value:{width}.{digits}f}" if value is not None else f"{'–':>{width}}"


def format_summary(summaries: Iterable[Summary]) -> str:
    """One line per detector × subset × estimator (in that order): rows ok of rows, then the means over the
    rows scored ok of δθ (°), the CRLB's δθ (°), ‖Δt‖ (mm) and the reprojection RMS (px); "–" for none."""
    lines = [
        f"{'detector':<9} {'subset':<7} {'estimator':<15} {'ok':>7} {'mean°':>9} {'CRLB°':>9} {'trans mm':>9} "
        f"{'reproj px':>9}"
    ]
    for s in sorted(summaries, key=lambda s: (s.detector, s.subset, s.estimator)):
        lines.append(
            f"{s.detector:<9} {s.subset:<7} {s.estimator:<15} {s.ok:>3}/{s.n:<3} {_figure(s.mean_rot_err_deg, 9, 4)} "
            f"{_figure(s.mean_crlb_rot_deg, 9, 4)} {_figure(s.mean_trans_err_mm, 9, 4)} "
            f"{_figure(s.mean_reproj_rms_px, 9, 4)}"
        )
    return "\n".join(lines)


def format_failures(rows: Iterable[dict], shown: int = SHOWN_REASONS) -> list[str]:
    """``failed ×COUNT: REASON`` for the ``shown`` most common reasons rows failed, the most common first."""
    return [f"failed ×{count}: {reason}" for reason, count in failure_reasons(rows)[:shown]]


def format_inliers(rows: Iterable[dict]) -> list[str]:
    """With outlier injection (rows carrying ``n_outliers``): a header, then one line per detector × subset ×
    estimator — the rows, the moved corners given (sum of ``n_outliers``) and, over the rows scored ok that
    have them, the mean ``inlier_precision`` and ``inlier_recall`` ("–" for a method that returns no kept
    points). Nothing without injection."""
    groups: dict[tuple[str, str, str], list[dict]] = {}
    for row in rows:
        if row.get("estimator") and row.get("n_outliers") is not None:
            groups.setdefault((row["detector"], row["subset"], row["estimator"]), []).append(row)
    if not groups:
        return []
    lines = [f"{'detector':<9} {'subset':<7} {'estimator':<15} {'rows':>5} {'moved':>6} {'precision':>9} {'recall':>8}"]
    for (detector, subset, estimator), group in sorted(groups.items()):
        good = [r for r in group if r["ok"]]
        precision = [r["inlier_precision"] for r in good if r.get("inlier_precision") is not None]
        recall = [r["inlier_recall"] for r in good if r.get("inlier_recall") is not None]
        lines.append(
            f"{detector:<9} {subset:<7} {estimator:<15} {len(group):>5} {sum(r['n_outliers'] for r in group):>6} "
            f"{_figure(float(np.mean(precision)) if precision else None, 9, 4)} "
            f"{_figure(float(np.mean(recall)) if recall else None, 8, 4)}"
        )
    return lines


def format_outcome(rows: list[dict]) -> str:
    """``N rows, K ok, F failed`` and, when some are, how many failures are plugin errors."""
    failed = [r for r in rows if not r["ok"]]
    plugin = sum(1 for r in failed if is_plugin_error(r["reason"]))
    return f"{len(rows)} rows, {len(rows) - len(failed)} ok, {len(failed)} failed" + (
        f" ({plugin} plugin error{'s' if plugin > 1 else ''})" if plugin else ""
    )


class GateCheck(Protocol):
    """What :func:`format_checks` reads of a check (:class:`checkerpose.eval.regress.Check`)."""

    scenario: str
    metric: str
    value: float
    baseline: float
    limit: float
    status: str
    exact_by_zero_spread: bool


def format_checks(checks: Iterable[GateCheck]) -> str:
    """The gate's table: a header, then one line per check in the given order — scenario, metric, the
    measured value, the baseline's, the limit it must not exceed (6 significant digits at most) and the
    status (pass, improved or regressed), ``(exact: spread 0)`` after it where a tolerance of spreads only meets
    a recorded spread of 0 (the limit is the baseline itself)."""
    lines = [f"{'scenario':<16} {'metric':<18} {'value':>10} {'baseline':>10} {'limit':>10}  status"]
    lines += [
        f"{c.scenario:<16} {c.metric:<18} {c.value:10.5g} {c.baseline:10.5g} {c.limit:10.5g}  {c.status}"
        + (" (exact: spread 0)" if c.exact_by_zero_spread else "")
        for c in checks
    ]
    return "\n".join(lines)


def format_baseline_changes(
    measured: Mapping[str, Mapping[str, float]], old: Mapping[str, Mapping[str, float]] | None
) -> list[str]:
    """One line per measured scenario × metric, as a rewritten baseline changes it: ``OLD → NEW``, or
    ``new`` where ``old`` (the old baseline's ``metrics``, None without one) has no value.

    Parameters
    ----------
    measured, old : dict of scenario to dict of metric to float
        The new figures (:func:`checkerpose.eval.regress.measure`) and the old baseline's, in the same units.
    """
    lines = []
    for scenario, values in measured.items():
        for metric, value in values.items():
            before = (old or {}).get(scenario, {}).get(metric)
            change = "new" if before is None else f"{before:.6g} → {value:.6g}"
            lines.append(f"  {scenario:<16} {metric:<18} {change}")
    return lines


# --- Monte Carlo ------------------------------------------------------------------------------------------


def format_monte_carlo(result: MonteCarloResult) -> str:
    """The Monte Carlo table as plain text: one row per method, the bounds, then every method's failures.

    A row: estimator, points, failed trials, the mean, median and 95th percentile of δθ (°), the mean ‖Δt‖
    (mm), the CRLB's ‖Δt‖ (mm) and δθ (°), the efficiency and the paper's mean δθ (°, blank without one).
    A method that failed every trial has no figures: its row says so instead.
    """
    width = max([15] + [len(r.estimator) for r in result.results])
    header = (
        f"{'estimator':<{width}} {'points':>6} {'fail':>5} {'mean°':>8} {'median°':>8} {'p95°':>8} "
        f"{'trans mm':>9} {'CRLB mm':>8} {'CRLB°':>8} {'effic.':>7} {'paper°':>7}"
    )
    lines = [header, "-" * len(header)]
    for r in result.results:
        paper = (
            _figure(r.paper_mean_attitude_error_deg, 7, 2) if r.paper_mean_attitude_error_deg is not None else " " * 7
        )
        start = f"{r.estimator:<{width}} {r.n_points:>6} {r.failures:>5} "
        if r.all_failed:
            lines.append(f"{start}all {r.trials} trials failed: no figures (reasons below)")
            continue
        lines.append(
            start + f"{_figure(r.mean_attitude_error_deg, 8, 4)} {_figure(r.median_attitude_error_deg, 8, 4)} "
            f"{_figure(r.p95_attitude_error_deg, 8, 4)} {_figure(r.mean_translation_error_mm, 9, 3)} "
            f"{r.crlb_mean_translation_error_mm:8.3f} {r.crlb_mean_attitude_error_deg:8.4f} "
            f"{_figure(r.efficiency, 7, 3)} {paper}"
        )
    for n, bound in sorted(result.crlb.items(), reverse=True):
        lines.append(
            f"CRLB, {n} points, σ = {bound.sigma_px:g} px: mean δθ {bound.mean_attitude_error_deg:.4f}°, "
            f"σ(ω) = {np.array2string(bound.rotation_std_deg, precision=4)}°, "
            f"σ(t) = {np.array2string(bound.translation_std_mm, precision=3)} mm"
        )
    lines += _inlier_lines(result)
    for r in result.results:
        if r.failures:
            lines.append(f"{r.estimator} ({r.subset}): {r.failures} of {r.trials} trials failed:")
            lines.extend(f"    {count:>6} × {reason}" for reason, count in r.failure_reasons.items())
    return "\n".join(lines)


def _inlier_lines(result: MonteCarloResult) -> list[str]:
    """With outlier injection: its settings, then per method the outliers it was given and, for a method that
    returns its kept points, the mean inlier precision and recall and the true inliers kept and outliers
    rejected (over its successful trials); nothing without injection."""
    if result.outliers is None:
        return []
    low, high = result.outliers.px_range
    width = max([15] + [len(r.estimator) for r in result.results])
    lines = [
        f"outliers: {count_caption(result.outliers.fraction, len(result.scenario.object_points))} of every "
        f"trial moved {low:g}–{high:g} px (seed {result.outliers.seed})"
        + ("; paper° left empty: the paper's figures had no outliers" if _moved_any(result) else ""),
        f"{'estimator':<{width}} {'subset':<7} {'moved':>8} {'precision':>9} {'recall':>8} "
        f"{'true inliers kept':>22} {'outliers rejected':>20}",
    ]
    for r in result.results:
        start = f"{r.estimator:<{width}} {r.subset:<7} {r.outliers_injected:>8} "
        if not r.inlier_trials:
            lines.append(
                start
                + (
                    "every trial failed: no inlier figures"
                    if r.all_failed
                    else "no kept points returned (the method uses every point)"
                )
            )
            continue
        lines.append(
            start + f"{_figure(r.mean_inlier_precision, 9, 5)} {_figure(r.mean_inlier_recall, 8, 5)} "
            f"{f'{r.true_inliers_kept} of {r.true_inliers_total}':>22} "
            f"{f'{r.outliers_rejected} of {r.outliers_total}':>20}"
            + (f"  (over {r.inlier_trials} of {r.trials} trials)" if r.inlier_trials < r.trials else "")
        )
    return lines


def _moved_any(result: MonteCarloResult) -> bool:
    """Whether outlier injection moved any point of the result's trials."""
    return any(r.outliers_injected for r in result.results)


def format_sweep(document: Mapping) -> str:
    """A sweep (:func:`checkerpose.eval.montecarlo.run_sweep`'s document) as plain text: a title, a header,
    then per value the CRLB's mean δθ (°) and every method's (°, "–" where every trial failed), with outlier
    injection the points moved per value and every method's mean inlier precision / recall ("–" for a method
    that returns no kept points), then one line per value and method with failures."""
    names = [f"{r['estimator']}/{r['n_points']}" for r in document["curve"][0]["results"]]
    header = f"{document['parameter']:>9} {'CRLB°':>8} " + " ".join(f"{n:>16}" for n in names)
    lines = [f"mean attitude error (deg) against {document['parameter']}, {document['trials']} trials each", header]
    failures = []
    for point in document["curve"]:
        crlb = point["crlb"][str(point["n_points"])]["mean_attitude_error_deg"]
        cells = " ".join(_figure(r["mean_attitude_error_deg"], 16, 4) for r in point["results"])
        lines.append(f"{point['value']:>9g} {crlb:8.4f} {cells}")
        failures += [
            f"{point['value']:g}: {r['estimator']} failed {r['failures']} of {r['trials']} trials, e.g. "
            f"{r['first_failure_reason']}"
            for r in point["results"]
            if r["failures"]
        ]
    return "\n".join(lines + _sweep_inlier_lines(document, names) + failures)


def _sweep_inlier_lines(document: Mapping, names: list[str]) -> list[str]:
    """With outlier injection: its settings, then per value the points moved and every method's mean inlier
    precision / recall; nothing without injection."""
    settings = document.get("outliers")
    if not settings:
        return []
    lines = [
        f"outliers: fraction {settings['fraction']:g} of the points moved {settings['px_min']:g}–"
        f"{settings['px_max']:g} px (seed {settings['seed']}); mean inlier precision / recall "
        "(– : the method uses every point)",
        f"{document['parameter']:>9} {'moved':>8} " + " ".join(f"{n:>16}" for n in names),
    ]
    for point in document["curve"]:
        n = point["n_points"]
        moved = f"{outlier_count(settings['fraction'], n)} of {n}"
        cells = " ".join(
            f"{'–':>16}"
            if r.get("mean_inlier_precision") is None and r.get("mean_inlier_recall") is None
            else f"{_figure(r.get('mean_inlier_precision'), 7, 4).strip()} / "
            f"{_figure(r.get('mean_inlier_recall'), 6, 4).strip()}".rjust(16)
            for r in point["results"]
        )
        lines.append(f"{point['value']:>9g} {moved:>8} {cells}")
    return lines


# --- the Monte Carlo on pixels ---------------------------------------------------------------------------


def _g(value: float | None, width: int, digits: int = 3) -> str:
    """``value`` in ``digits`` significant digits, right-aligned in ``width``; "–" for None."""
    return f"{value:{width}.{digits}g}" if value is not None else f"{'–':>{width}}"


def _with_interval(value: float | None, interval: list | tuple | None, digits: int = 3) -> str:
    """``value [low, high]`` in ``digits`` significant digits; "–" for no value."""
    if value is None:
        return "–"
    text = f"{value:.{digits}g}"
    return text + (f" [{interval[0]:.{digits}g}, {interval[1]:.{digits}g}]" if interval else "")


def format_image_monte_carlo(document: Mapping) -> str:
    """The Monte Carlo on pixels as plain text, from its document (``checkerpose.montecarlo.images/1``).

    A head (the bound, the render's own error as the maximum-likelihood fit of its noise-free image measures
    it), one line per detector (the RMS σ of its corner errors, their fixed part and random σ, the corner-based
    CRLB at that σ, the detector efficiency CRLB(σ) / bound — or why a figure below 1 is none — and the fixed
    error's own effect: δθ of the perspective pose from the mean corners / bound), one line per detector ×
    estimator (trials ok, mean δθ with its 95 % interval, the pipeline efficiency mean δθ / bound and the
    estimator efficiency mean δθ / CRLB(σ), both with intervals), the idealised maximum-likelihood row, then
    every row's failures with their reasons. δθ in degrees, three significant digits; "–" for no figure.
    """
    bound = document["photometric_bound"]
    bound_deg = bound["mean_attitude_error_deg"]
    equivalent = bound.get("corner_equivalent_sigma_px")
    lines = [
        f"photometric bound: mean δθ {bound_deg:.4g}°, mean ‖δt‖ {bound['mean_translation_error_mm']:.4g} mm "
        "(a perfect corner detector's σ: "
        + (f"{equivalent:.3g} px)" if equivalent is not None else "– : the corners in view do not fix the pose)")
    ]
    bias = document.get("render_bias") or {}
    source = (document.get("render") or {}).get("source", "")
    if "attitude_error_deg" in bias:
        lines.append(
            f"the image's own error ({source or 'its source'}; measured through the maximum-likelihood fit of its "
            f"noise-free image): δθ {bias['attitude_error_deg']:.3g}° = {bias['attitude_error_deg'] / bound_deg:.2f}"
            f" × the bound, ‖δt‖ {bias['translation_error_mm']:.3g} mm"
        )
    elif bias:
        lines.append(f"the image's own error: not measured ({bias.get('reason', 'no reason')})")
    detectors = document["detectors"]
    name_width = max(
        [9] + [len(d["detector"]) for d in detectors] + [len(r["detector"] or "") for r in document["results"]]
    )
    header = (
        f"{'detector':<{name_width}} {'found':>9} {'RMS σ px':>9} {'fixed px':>9} {'random σ px':>11} "
        f"{'CRLB(σ)°':>9} {'fixed δθ/bound':>14}  detector eff. [95 %]"
    )
    lines += ["", header, "-" * len(header)]
    for d in detectors:
        efficiency = d.get("detector_efficiency_note") or _with_interval(
            d["detector_efficiency"], d["detector_efficiency_interval"]
        )
        lines.append(
            f"{d['detector']:<{name_width}} {d['detected']:>4}/{d['trials']:<4} {_g(d['corner_rms_sigma_px'], 9)} "
            f"{_g(d['corner_bias_rms_px'], 9)} {_g(d['corner_sigma_px'], 11)} "
            f"{_g(d['crlb_mean_attitude_error_deg'], 9)} {_g(d.get('fixed_error_efficiency'), 14)}  {efficiency}"
        )
    lines.append(
        "σ: per coordinate; fixed: the RMS of each corner's mean error over the trials; CRLB(σ): of every corner at "
        "the random σ; detector eff. = CRLB(σ) / bound; fixed δθ/bound: δθ of the perspective pose from the mean "
        "corners (the fixed error's own effect), / bound"
    )
    rows = document["results"]
    width = max([15] + [len(r["estimator"]) for r in rows])
    header = (
        f"{'detector':<{name_width}} {'estimator':<{width}} {'subset':<7} {'ok':>9} {'mean δθ° [95 %]':<30} "
        f"{'pipeline eff. [95 %]':<24} estimator eff. [95 %]"
    )
    lines += ["", header, "-" * len(header)]
    for r in rows:
        detector = r["detector"] if r["detector"] is not None else "(pixels)"
        start = f"{detector:<{name_width}} {r['estimator']:<{width}} {r['subset']:<7} {r['ok']:>4}/{r['trials']:<4} "
        if r["mean_attitude_error_deg"] is None:
            lines.append(f"{start}all {r['trials']} trials failed: no figures (reasons below)")
            continue
        estimator = (
            "–"
            if r["detector"] is None
            else r.get("efficiency_note")
            or _with_interval(r["estimator_efficiency"], r["estimator_efficiency_interval"])
        )
        lines.append(
            start + f"{_with_interval(r['mean_attitude_error_deg'], r['mean_attitude_error_interval']):<30} "
            f"{_with_interval(r['pipeline_efficiency'], r['pipeline_efficiency_interval']):<24} {estimator}"
        )
    lines.append(
        "pipeline eff. = mean δθ / bound; estimator eff. = mean δθ / CRLB(random σ): it includes the effect of the "
        "detector's fixed corner error; [95 %]: bootstrap over the trials, none under 20"
    )
    for r in rows:
        if r["detector"] is None and r.get("starts"):
            starts = ", ".join(f"{count} from the {where}" for where, count in r["starts"].items())
            lines.append(
                f"{r['estimator']}: idealised (knows the board, the sensor and its noise); fits started {starts}"
            )
    for r in rows:
        if r["failures"]:
            name = f"{r['detector']} × {r['estimator']}" if r["detector"] else r["estimator"]
            lines.append(f"{name} ({r['subset']}): {r['failures']} of {r['trials']} trials failed:")
            lines.extend(f"    {count:>6} × {reason}" for reason, count in r["failure_reasons"].items())
    return "\n".join(lines)


# --- a dataset's failed items -----------------------------------------------------------------------------

#: How many of the most common reasons :func:`format_failed_items` shows.
SHOWN_ITEM_REASONS = 3


def format_failed_items(failures: Mapping[int, str], shown: int = SHOWN_ITEM_REASONS) -> str:
    """The ``shown`` most common reasons items failed (``failures``: item index → reason, as
    :func:`checkerpose.eval.dataset.generate` returns them) on one line, ``N× REASON; …``, the most common
    first, then ``; K more with other reasons`` for the rest; "" for none."""
    counts = Counter(failures.values()).most_common()
    text = "; ".join(f"{n}× {reason}" for reason, n in counts[:shown])
    rest = sum(n for _, n in counts[shown:])
    return text + (f"; {rest} more with other reasons" if rest else "")
