"""Plain-text tables for a terminal: what ``checkerpose run`` and ``checkerpose regress`` print.

Formatting only: the figures are :func:`checkerpose.eval.results.summarise`'s and the failure counts
:func:`checkerpose.eval.results.failure_reasons`'s, the same the report and the gate use; the gate's checks
are :func:`checkerpose.eval.regress.compare`'s and its metrics :func:`checkerpose.eval.regress.measure`'s.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Protocol

from checkerpose.eval.results import Summary, failure_reasons, is_plugin_error

__all__ = [
    "SHOWN_REASONS",
    "GateCheck",
    "format_baseline_changes",
    "format_checks",
    "format_failures",
    "format_outcome",
    "format_summary",
]

#: How many of the most common failure reasons :func:`format_failures` shows.
SHOWN_REASONS = 5


def _mean(value: float | None) -> str:
    return f"{value:9.4f}" if value is not None else f"{'–':>9}"


def format_summary(summaries: Iterable[Summary]) -> str:
    """One line per detector × subset × estimator (in that order): rows ok of rows, then the means over the
    rows scored ok of δθ (°), the CRLB's δθ (°), ‖Δt‖ (mm) and the reprojection RMS (px); "–" for none."""
    lines = [
        f"{'detector':<9} {'subset':<7} {'estimator':<15} {'ok':>7} {'mean°':>9} {'CRLB°':>9} {'trans mm':>9} "
        f"{'reproj px':>9}"
    ]
    for s in sorted(summaries, key=lambda s: (s.detector, s.subset, s.estimator)):
        lines.append(
            f"{s.detector:<9} {s.subset:<7} {s.estimator:<15} {s.ok:>3}/{s.n:<3} {_mean(s.mean_rot_err_deg)} "
            f"{_mean(s.mean_crlb_rot_deg)} {_mean(s.mean_trans_err_mm)} {_mean(s.mean_reproj_rms_px)}"
        )
    return "\n".join(lines)


def format_failures(rows: Iterable[dict], shown: int = SHOWN_REASONS) -> list[str]:
    """``failed ×COUNT: REASON`` for the ``shown`` most common reasons rows failed, the most common first."""
    return [f"failed ×{count}: {reason}" for reason, count in failure_reasons(rows)[:shown]]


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


def format_checks(checks: Iterable[GateCheck]) -> str:
    """The gate's table: a header, then one line per check in the given order — scenario, metric, the
    measured value, the baseline's, the limit it must not exceed (6 significant digits at most) and the
    status (pass, improved or regressed)."""
    lines = [f"{'scenario':<16} {'metric':<18} {'value':>10} {'baseline':>10} {'limit':>10}  status"]
    lines += [
        f"{c.scenario:<16} {c.metric:<18} {c.value:10.5g} {c.baseline:10.5g} {c.limit:10.5g}  {c.status}"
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
