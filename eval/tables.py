"""Plain-text tables of scored results, for a terminal (what ``checkerpose run`` prints).

Formatting only: the figures are :func:`checkerpose.eval.results.summarise`'s and the failure counts
:func:`checkerpose.eval.results.failure_reasons`'s, the same the report and the gate use.
"""

from __future__ import annotations

from collections.abc import Iterable

from checkerpose.eval.results import Summary, failure_reasons, is_plugin_error

__all__ = ["format_summary", "format_failures", "format_outcome", "SHOWN_REASONS"]

#: How many of the most common failure reasons :func:`format_failures` shows.
SHOWN_REASONS = 5


def _mean(value: float | None) -> str:
    return f"{value:9.4f}" if value is not None else f"{'–':>9}"


def format_summary(summaries: Iterable[Summary]) -> str:
    """One line per detector × subset × estimator (in that order): rows ok of rows, then the means over the
    rows scored ok of δθ (°), the CRLB's δθ (°), ‖Δt‖ (mm) and the reprojection RMS (px); "–" for none."""
    lines = [f"{'detector':<9} {'subset':<7} {'estimator':<15} {'ok':>7} {'mean°':>9} {'CRLB°':>9} {'trans mm':>9} "
             f"{'reproj px':>9}"]
    for s in sorted(summaries, key=lambda s: (s.detector, s.subset, s.estimator)):
        lines.append(f"{s.detector:<9} {s.subset:<7} {s.estimator:<15} {s.ok:>3}/{s.n:<3} {_mean(s.mean_rot_err_deg)} "
                     f"{_mean(s.mean_crlb_rot_deg)} {_mean(s.mean_trans_err_mm)} {_mean(s.mean_reproj_rms_px)}")
    return "\n".join(lines)


def format_failures(rows: Iterable[dict], shown: int = SHOWN_REASONS) -> list[str]:
    """``failed ×COUNT: REASON`` for the ``shown`` most common reasons rows failed, the most common first."""
    return [f"failed ×{count}: {reason}" for reason, count in failure_reasons(rows)[:shown]]


def format_outcome(rows: list[dict]) -> str:
    """``N rows, K ok, F failed`` and, when some are, how many failures are plugin errors."""
    failed = [r for r in rows if not r["ok"]]
    plugin = sum(1 for r in failed if is_plugin_error(r["reason"]))
    return (f"{len(rows)} rows, {len(rows) - len(failed)} ok, {len(failed)} failed"
            + (f" ({plugin} plugin error{'s' if plugin > 1 else ''})" if plugin else ""))
