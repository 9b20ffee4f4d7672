"""The gate's reports for people: a self-contained HTML comparison (``regress --html``) and a Markdown
summary (``regress --summary``, fit for ``$GITHUB_STEP_SUMMARY`` and a GitLab artefact or MR note).

Both say the verdict first (passed, N regressions, an error, or a baseline rewritten), then each scenario ×
metric: baseline, candidate, the limit and its terms (rtol, atol, a multiple of the baseline's seed-to-seed
spread), the spread and the verdict. The HTML adds the worst items' thumbnails of each scenario (largest
attitude error δθ, true and detected corners, from the suite's cached renders) and the provenance. Every
name is escaped (a plugin's name may be anything); the HTML loads nothing (CSP ``default-src 'none'``).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

from checkerpose.eval.regress import Check, Evidence, RegressError, refuse_unwritable
from checkerpose.io import Argument, atomic_path

__all__ = [
    "HTML_GENERATOR",
    "SPREAD_CONFIDENCE",
    "GateOutcome",
    "check_html_path",
    "check_summary_path",
    "is_gate_html",
    "markdown_summary",
    "render_html",
    "spread_range",
    "spread_sentence",
    "with_outputs_lost",
    "write_html",
    "write_summary",
]

#: The ``<meta name="generator">`` of every HTML report the gate writes; a file at ``--html`` without it in
#: its first :data:`_SNIFF_BYTES` bytes is not replaced.
HTML_GENERATOR = "checkerpose regress"
_SNIFF_BYTES = 4096
#: Worst items shown per scenario.
WORST_ITEMS = 3
#: A thumbnail's longest side, pixels.
THUMBNAIL_SIDE = 240
#: Verdicts in the order the summary lists them: what needs attention first.
_ORDER = {"error": 0, "regressed": 1, "improved": 2, "pass": 3, "rewritten": 4}

#: The confidence of the range :func:`spread_range` gives the true spread in.
SPREAD_CONFIDENCE = 0.95


def spread_range(seeds: int, confidence: float = SPREAD_CONFIDENCE) -> tuple[float, float]:
    """The range the true seed-to-seed spread σ lies in, as multiples of the spread s measured at ``seeds`` seeds.

    With ν = seeds − 1 degrees of freedom, ν s² / σ² follows χ²_ν (normal metrics), so σ / s lies between
    √(ν / χ²_ν(1 − α/2)) and √(ν / χ²_ν(α/2)) with probability 1 − α = ``confidence``.

    Parameters
    ----------
    seeds : int
        Seeds the spread was measured at, ≥ 2.
    confidence : float
        In (0, 1).

    Returns
    -------
    low, high : float
        σ / s at the interval's ends (3 seeds, 95 %: 0.52 and 6.3).
    """
    from scipy.stats import chi2

    if seeds < 2:
        raise ValueError(f"a spread's range needs at least 2 seeds, found {seeds}")
    dof, tail = seeds - 1, (1 - confidence) / 2
    return math.sqrt(dof / chi2.ppf(1 - tail, dof)), math.sqrt(dof / chi2.ppf(tail, dof))


def spread_sentence(seeds: int) -> str:
    """What the spread is and what a multiple of it means, in both reports: how uncertain a spread measured at
    ``seeds`` seeds is (:func:`spread_range`; left out where ``seeds`` is unknown, < 2)."""
    text = (
        "Spread: the seed-to-seed spread σ, the sample standard deviation of the metric over the suite rendered "
        "at the baseline's seeds — how much another draw of the suite's items moves it (the candidate is scored "
        "on the same renders: σ is not run-to-run noise). k · σ is a chosen effect size: a change larger than k "
        "times what another draw of the suite's items would give"
    )
    if seeds >= 2:
        low, high = spread_range(seeds)
        dof = seeds - 1
        text += (
            f"; with {seeds} seeds the true spread may be up to {high:.2g} times the measured one or {low:.2g} "
            f"times it ({SPREAD_CONFIDENCE * 100:g} % interval, χ² with {dof} degree{'s' * (dof != 1)} of freedom), so "
            f"a limit of k measured spreads may be only k / {high:.2g} true ones: raise spread_seeds for firmer "
            "limits"
        )
    return text + (
        ". “exact (spread 0)”: a tolerance with a multiple of the spread whose margin, baseline · rtol + atol + k · "
        "spread, still comes out 0 (a spread of 0, no atol, and no rtol or a baseline of 0) — any increase regresses."
    )


def _seeds_of(outcome: GateOutcome) -> int:
    """The seeds the baseline's spread was measured at (0: unknown)."""
    return max((c.seeds for c in outcome.checks), default=0)


_HTML = Argument("html", words="the HTML report")
_SUMMARY = Argument("summary", words="the Markdown summary")


@dataclass
class GateOutcome:
    """What one run of the gate found, for its reports.

    Attributes
    ----------
    suite : str
        The suite's name.
    verdict : {"passed", "regressed", "error", "rewritten", "running"}
        ``rewritten``: a new baseline was written (the checks, of status ``rewritten``, say old → new:
        :func:`~checkerpose.eval.regress.rewritten_checks`);
        ``running``: the page written before measuring, replaced by the verdict's when the run ends.
    checks : list of Check
        Every scenario × metric; on an error, the cases it could not measure (status ``error``).
    methods : dict of str to str
        ``detector``, ``estimator`` and ``pipeline`` ("" for none) of the candidate.
    baseline_file : str
    baseline_methods : dict of str to str
        What the baseline was made with (its ``detector``, ``estimator``, ``pipeline``), where known.
    message : str
        The error (verdict ``error``), or a note.
    details : list of str
        Every message of the error (e.g. each plugin error).
    measured : bool
        Verdict ``error``: whether the gate had measured before it failed (a file it could not write).
    notes : list of str
        What went wrong beside the verdict (another report that could not be written), shown after it.
    evidence : dict of str to Evidence
        Each scenario's renders and rows, for the thumbnails; empty without.
    """

    suite: str
    verdict: str
    checks: list[Check] = field(default_factory=list)
    methods: dict[str, str] = field(default_factory=dict)
    baseline_file: str = ""
    baseline_methods: dict[str, str] = field(default_factory=dict)
    message: str = ""
    details: list[str] = field(default_factory=list)
    evidence: dict[str, Evidence] = field(default_factory=dict)
    measured: bool = False
    notes: list[str] = field(default_factory=list)

    @property
    def regressions(self) -> list[Check]:
        return [c for c in self.checks if c.status == "regressed"]

    @property
    def headline(self) -> str:
        """The verdict in a few words: ``passed``, ``3 regressions``, ``error``, ``baseline rewritten``."""
        if self.verdict == "regressed":
            n = len(self.regressions)
            return f"{n} regression{'s' * (n != 1)}"
        return {"rewritten": "baseline rewritten", "running": "in progress"}.get(self.verdict, self.verdict)

    @property
    def sentence(self) -> str:
        """One line after the headline: what was compared, how many checks, or the error."""
        if self.verdict == "error":
            what = "the gate measured, then failed" if self.measured else "the gate could not measure"
            said = "not a regression" in self.message  # a plugin's fault says so itself
            told = self.message if self.message.startswith("the gate ") else f"{what}: {self.message}"
            return told + ("" if said else "; this is neither a pass nor a regression")
        if self.verdict == "running":
            return (
                "the gate is measuring; if this page remains, the run stopped before it could write its verdict "
                "(killed, or its report could not be written): this is neither a pass nor a regression"
            )
        improved = sum(c.status == "improved" for c in self.checks)
        methods = describe_methods(self.methods)
        if self.verdict == "rewritten":
            return f"{self.baseline_file} rewritten for {methods} ({len(self.checks)} figures)"
        return (
            f"{methods} against {self.baseline_file}: {len(self.checks)} checks, {len(self.regressions)} "
            f"regressed, {improved} improved"
        )


def with_outputs_lost(outcome: GateOutcome, lost: list[str]) -> GateOutcome:
    """The outcome the remaining reports say once another output could not be written at the end (the gate's
    exit is then 2, an error): a verdict of ``passed`` or ``rewritten`` becomes ``error`` — its measured checks
    kept, the message ``the gate passed its checks but could not write …`` — so that no report reads as a pass;
    any other verdict is kept (a regression or an error already says so), each lost output a note.

    Parameters
    ----------
    outcome : GateOutcome
        The verdict as measured (not changed).
    lost : list of str
        Each output lost, as ``cannot write OUTPUT PATH: why``.

    Returns
    -------
    GateOutcome
        ``outcome`` itself where nothing was lost.
    """
    if not lost:
        return outcome
    if outcome.verdict not in ("passed", "rewritten"):
        return replace(outcome, notes=[*outcome.notes, *lost])
    done = "passed its checks" if outcome.verdict == "passed" else f"rewrote the baseline {outcome.baseline_file}"
    said = [re.sub(r"^cannot ", "could not ", message) for message in lost]
    return replace(outcome, verdict="error", measured=True, message=f"the gate {done} but {'; '.join(said)}")


def describe_methods(methods: dict[str, str]) -> str:
    """``detector × estimator`` (``after pipeline P`` with one)."""
    text = f"{methods.get('detector', '?')} × {methods.get('estimator', '?')}"
    return text + (f" after pipeline {methods['pipeline']}" if methods.get("pipeline") else "")


# --- paths, checked before anything is measured ----------------------------------------------------------


def is_gate_html(path: Path | str) -> bool:
    """Whether ``path`` is a file the gate wrote (its ``<meta name="generator">`` is :data:`HTML_GENERATOR`,
    within its first bytes)."""
    path = Path(path)
    if not path.is_file():
        return False
    try:
        with open(path, "rb") as handle:
            start = handle.read(_SNIFF_BYTES).decode("utf-8", errors="replace")
    except OSError:
        return False
    return f'<meta name="generator" content="{HTML_GENERATOR}">' in start


def check_html_path(path: Path | str) -> None:
    """Refuse (:class:`RegressError`) an HTML path whose folder is missing or not writable, that is a folder, or
    where a file
    stands that the gate did not write (no ``<meta name="generator" content="checkerpose regress">`` near its
    start): the user's files are never replaced."""
    path = Path(path)
    refuse_unwritable(path, _HTML)
    if not (path.exists() or path.is_symlink()):
        return
    if not is_gate_html(path):
        raise RegressError(
            _HTML,
            f" {path} exists and is not an HTML report written by checkerpose regress (expected "
            f'<meta name="generator" content="{HTML_GENERATOR}">): not replaced; remove it or choose another path',
        )


def check_summary_path(path: Path | str) -> None:
    """Refuse (:class:`RegressError`) a summary path whose folder is missing, that is a folder, an existing file
    that cannot be appended to (it is appended to, never replaced), or a new one whose folder is not
    writable."""
    refuse_unwritable(Path(path), _SUMMARY, append=True)


# --- numbers as both reports write them ----------------------------------------------------------------------


def number(value: float | None) -> str:
    """4 significant digits; ``—`` for None or NaN (not measured), ``inf`` as is."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    return f"{value:.4g}"


def limit_cell(check: Check) -> str:
    """The limit as both reports write it, ``(exact: spread 0)`` after it where a spread-only tolerance meets a
    recorded spread of 0."""
    return number(check.limit) + (" (exact: spread 0)" if check.exact_by_zero_spread else "")


def column_names(outcome: GateOutcome) -> tuple[str, str, str, str]:
    """The names of the baseline, candidate, limit and spread columns: a rewritten baseline's are ``old
    baseline``, ``new baseline``, ``new limit``, ``new spread`` (also where an output lost made it an error)."""
    if outcome.verdict == "rewritten" or any(c.status == "rewritten" for c in outcome.checks):  # or, lost
        return ("old baseline", "new baseline", "new limit", "new spread")
    return ("baseline", "candidate", "limit", "spread")


def _ordered(checks: list[Check]) -> list[Check]:
    return sorted(checks, key=lambda c: _ORDER.get(c.status, len(_ORDER)))


# --- Markdown ------------------------------------------------------------------------------------------------

_MARKDOWN_SPECIAL = re.compile(r"([\\`*_\[\]|~])")


def _md(text: object) -> str:
    """``text`` for a Markdown table cell: no line breaks, HTML's ``&<>`` as entities (GitHub renders HTML in
    Markdown), Markdown's punctuation escaped with a backslash."""
    plain = " ".join(str(text).split())
    plain = plain.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    return _MARKDOWN_SPECIAL.sub(r"\\\1", plain)


def _md_code(text: object) -> str:
    """``text`` as a Markdown code span for a table cell: shown literally (no HTML, no emphasis), its
    backticks as ``'`` and its ``|`` escaped (GitHub splits table cells on it even in code)."""
    plain = " ".join(str(text).split()).replace("`", "'").replace("|", "\\|")
    return f"`{plain}`"


def markdown_summary(outcome: GateOutcome) -> str:
    """The summary: a heading line with the verdict, one sentence, then a table of every check (scenario,
    metric, baseline, candidate, limit, spread, verdict), errors and regressions first; ends with a newline."""
    icon = {"passed": "✅", "rewritten": "📝"}.get(outcome.verdict, "❌")
    lines = [
        f"### {icon} checkerpose regress {_md(outcome.suite)}: {_md(outcome.headline)}",
        "",
        _md(outcome.sentence),
        "",
    ]
    if outcome.details and outcome.verdict == "error":
        lines += [f"- {_md(detail)}" for detail in outcome.details[:20]] + [""]
    lines += [f"- ⚠️ {_md(note)}" for note in outcome.notes] + [""] * bool(outcome.notes)
    if outcome.checks:
        header = " | ".join(column_names(outcome))
        lines += [f"| scenario | metric | {header} | verdict |", "|---|---|---:|---:|---:|---:|---|"]
        for c in _ordered(outcome.checks):
            spread = "unknown" if c.spread is None else number(c.spread)
            verdict = f"**{c.status}**" if c.status in ("regressed", "error") else c.status
            cells = (
                _md_code(c.scenario),
                _md_code(c.metric),
                number(c.baseline),
                number(c.value),
                limit_cell(c),
                spread,
            )
            lines.append(f"| {' | '.join(cells)} | {verdict} |")
        lines.append("")
        lines.append(f"limit = baseline · (1 + rtol) + atol + k · spread. {spread_sentence(_seeds_of(outcome))}")
        lines.append("")
    return "\n".join(lines) + "\n"


def write_summary(path: Path | str, outcome: GateOutcome) -> None:
    """Append the summary (:func:`markdown_summary`) to ``path`` (what it holds is kept: CI runners expect
    steps to append to ``$GITHUB_STEP_SUMMARY``); create it, atomically, where there is none."""
    path = Path(path)
    text = markdown_summary(outcome)
    if path.exists():
        with open(path, "a", encoding="utf-8") as handle:
            handle.write(("\n" if path.stat().st_size else "") + text)
        return
    with atomic_path(path) as temporary:
        temporary.write_text(text, encoding="utf-8")


# --- HTML ----------------------------------------------------------------------------------------------------


def thumbnails(evidence: Evidence, count: int = WORST_ITEMS) -> tuple[list[dict], list[str]]:
    """The scenario's ``count`` worst items (failed ones first — a failed detection before a failed estimate —
    then the largest δθ) as thumbnails with true and detected corners
    (:func:`~checkerpose.eval.report_items.item_thumbnails`), and a note for each one left out (why).

    Returns
    -------
    thumbs : list of dict
        ``item``, ``png`` (base64), ``caption``, ``anchor``.
    notes : list of str
    """
    from checkerpose.eval.report_items import item_thumbnails

    def badness(row: dict) -> tuple[bool, bool, float]:
        error = row["rot_err_deg"] if row["rot_err_deg"] is not None else math.inf
        return (bool(row["ok"]), bool(row["estimator"]), -error)

    return item_thumbnails(
        sorted(evidence.rows, key=badness),
        evidence.corners,
        evidence.folder,
        limit=count,
        max_side=THUMBNAIL_SIDE,
        broken_truth="note",
    )


def _check_cells(check: Check) -> dict:
    t = check.tolerance
    return {
        "scenario": check.scenario,
        "metric": check.metric,
        "baseline": number(check.baseline),
        "candidate": number(check.value),
        "rtol": f"{t.rtol:g}",
        "atol": f"{t.atol:g}",
        "k": f"{t.spread:g}",
        "limit": limit_cell(check),
        "spread": "unknown" if check.spread is None else number(check.spread),
        "seeds": str(check.seeds) if check.seeds else "—",
        "status": check.status,
        "text": check.text if check.status != "error" else "",
    }


def _regressed_by_scenario(checks: list[Check]) -> dict[str, list[str]]:
    """The regressed metrics of each scenario that has some, in the checks' order."""
    regressed: dict[str, list[str]] = {}
    for check in checks:
        if check.status == "regressed":
            regressed.setdefault(check.scenario, []).append(check.metric)
    return regressed


def render_html(outcome: GateOutcome, provenance: dict[str, str] | None = None) -> str:
    """The HTML report's text (autoescaped Jinja, :data:`HTML_GENERATOR` in its ``<meta name="generator">``)."""
    from jinja2 import Environment, PackageLoader, select_autoescape

    from checkerpose.provenance import provenance as versions

    scenarios = []
    for scenario in dict.fromkeys(c.scenario for c in outcome.checks):
        checks = [c for c in outcome.checks if c.scenario == scenario]
        thumbs, notes = thumbnails(outcome.evidence[scenario]) if scenario in outcome.evidence else ([], [])
        scenarios.append(
            {
                "name": scenario,
                "worst": min((_ORDER.get(c.status, 9) for c in checks), default=9),
                "checks": [_check_cells(c) for c in checks],
                "thumbs": thumbs,
                "notes": notes,
            }
        )
    environment = Environment(
        loader=PackageLoader("checkerpose.eval", "templates"),
        autoescape=select_autoescape(["html", "j2"], default=True),
    )
    return environment.get_template("gate.html.j2").render(
        generator=HTML_GENERATOR,
        outcome=outcome,
        methods=outcome.methods,
        baseline_methods=outcome.baseline_methods,
        scenarios=scenarios,
        regressed_by_scenario=_regressed_by_scenario(outcome.checks),
        columns=column_names(outcome),
        provenance=versions() if provenance is None else provenance,
        spread_sentence=spread_sentence(_seeds_of(outcome)),
        has_thumbs=bool(outcome.evidence),
    )


def write_html(path: Path | str, outcome: GateOutcome) -> None:
    """Write the HTML report atomically, replacing one the gate wrote (call :func:`check_html_path` first)."""
    text = render_html(outcome)
    with atomic_path(path, force=True) as temporary:
        temporary.write_text(text, encoding="utf-8")
