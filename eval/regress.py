"""The regression gate: render a fixed suite, run a pipeline, compare every metric with a baseline.

One-sided: a metric fails only when it is worse than ``baseline · (1 + rtol) +
atol + k · spread`` (its :class:`~checkerpose.eval.config.Tolerance`); a better
value is reported as an improvement, never a failure. Each
scenario is measured on its dataset: the suite's ``[dataset]``, or its own
(:meth:`~checkerpose.eval.config.SuiteConfig.dataset_of`). Each distinct dataset
is rendered once, into a cache folder named by the hash of its config, so CI
renders it once and the scenarios that share it share its renders. A JUnit XML
file holds one testcase per scenario × metric with the numbers in the failure
text.

The baseline (:data:`BASELINE_SCHEMA`) records the hash of the suite's
``[dataset]`` (``suite_sha256``) and, for each scenario with a dataset of its
own, that dataset's hash (``scenario_sha256``: scenario → SHA-256); a baseline
whose hashes are not the suite's is refused. It records each metric at the
suite's own seeds (``metrics``), and its seed-to-seed spread: the sample standard
deviation of the metric over the suite rendered at ``spread_seeds`` seeds
(:func:`measure_spread`; ``spread``, ``spread_seeds``). A tolerance may be a
multiple ``k`` of that spread (a suite's ``{ spread = k }``, and by default); a
baseline of schema ``checkerpose.baseline/1`` has no spread: it is refused where
a tolerance is a multiple of it, and otherwise its checks say it is unknown.

The spread is seed-to-seed, not run-to-run noise: the candidate is scored on the
baseline's own renders, so an unchanged pipeline compares equal; σ says how much
the metric moves with another draw of the suite's few items. A tolerance of
``k · σ`` is a chosen effect size — a change larger than ``k`` times what
another draw of the items would give. From 3 seeds (2 degrees of freedom) the
measured σ is a rough estimate: the true one may be up to 6.3 times it or 0.52
times it (95 %, χ² with 2 degrees of freedom), so a limit of k measured spreads
may be only k / 6.3 true ones — more seeds give firmer limits
(:func:`checkerpose.eval.gate_report.spread_range` for any number of seeds). A
tolerance with a multiple of the spread whose margin still comes out 0 with the
baseline's values (a spread of 0, naturally a failure rate of 0 at every seed,
and no atol) is an exact check: loaded, said in the check's text and warned of
(:func:`exact_by_zero_spread`); an explicit margin of 0 is deliberate, not
warned of.

A broken plugin is an error, never a regression: a detector, estimator or image
pipeline (the user's ISP, :mod:`checkerpose.eval.pipeline`) that raises, returns
the wrong type or overruns the per-call timeout stops the gate with
:class:`PluginFault` (exit 2), and every testcase of the JUnit file then carries
an ``<error>`` with the plugin's message.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
import shutil
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree

from checkerpose.detect import detectors_for, get_detector, target_kinds
from checkerpose.estimate import get_estimator
from checkerpose.eval.config import SUITE_NAME, DatasetConfig, SuiteConfig, Tolerance, reseeded, seeds_for_spread
from checkerpose.eval.dataset import generate
from checkerpose.eval.items import find_items
from checkerpose.eval.manifest import ManifestError, read_manifest
from checkerpose.eval.pipeline import load_pipeline, pipeline_provenance
from checkerpose.eval.results import corner_rms_by_detector, is_plugin_error, summarise_group
from checkerpose.eval.run import run
from checkerpose.eval.tables import format_failed_items
from checkerpose.io import (
    Argument,
    JSONFileError,
    WordedError,
    atomic_path,
    is_finite_number,
    json_kind,
    read_json,
    write_json,
    write_problem,
)

__all__ = [
    "BASELINE_SCHEMA",
    "BASELINE_SCHEMA_1",
    "JUNIT_SUITE_PREFIX",
    "CacheWarning",
    "Check",
    "Evidence",
    "PluginFault",
    "RegressError",
    "baseline_spread",
    "check_baseline_path",
    "check_baseline_values",
    "check_junit_path",
    "compare",
    "exact_by_zero_spread",
    "exact_by_zero_spread_warning",
    "load_baseline",
    "measure",
    "measure_spread",
    "read_baseline_document",
    "rewritten_checks",
    "write_baseline",
    "write_junit",
    "write_junit_error",
]

BASELINE_SCHEMA = "checkerpose.baseline/2"
#: The schema of baselines written before the seed-to-seed spread was recorded: still read, without a spread.
BASELINE_SCHEMA_1 = "checkerpose.baseline/1"
#: Characters XML 1.0 cannot hold (even escaped).
_NOT_XML = re.compile("[^\t\n\r\u0020-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


#: The ``name`` of the ``<testsuite>`` of every JUnit file checkerpose writes starts with this; a file
#: at ``--junit`` that does not is not replaced.
JUNIT_SUITE_PREFIX = "checkerpose regress "


class CacheWarning(UserWarning):
    """The suite's cached renders did not match the hashes recorded when they were made: re-rendered."""


# Named in messages (checkerpose.io.WordedError); a command's option may word them.
_UPDATE_BASELINE = Argument("update_baseline", words="write_baseline()")
_JUNIT = Argument("junit", words="the JUnit file")


class RegressError(WordedError, ValueError):
    """A usage error of the gate (malformed baseline, a plugin that cannot be imported, a JUnit path that
    cannot be written): exit 2. A :class:`~checkerpose.io.WordedError` whose message may name the arguments
    ``update_baseline`` (writing a new baseline) and ``junit`` (the JUnit file)."""


class PluginFault(RegressError):
    """A detector, estimator or pipeline that raised, returned the wrong type or hung: exit 2, never a
    regression.

    Attributes
    ----------
    messages : list of str
        The distinct plugin-error reasons, each starting with ``"plugin error: "``.
    """

    def __init__(self, messages: list[str]):
        self.messages = messages
        more = f" (and {len(messages) - 1} other message(s))" if len(messages) > 1 else ""
        super().__init__(f"{messages[0]}{more}; this is an error in the plugin, not a regression")


def read_baseline_document(path: Path | str) -> dict:
    """A baseline file's document, checked only for being one (strict JSON, the schema, a metrics table).

    Raises
    ------
    RegressError
        ``no baseline at PATH`` (saying how to make one) where there is no file; ``malformed baseline PATH:
        …`` where it cannot be read, is not strict JSON (:func:`checkerpose.io.read_json`: finite numbers
        only, UTF-8), or is not an object of schema :data:`BASELINE_SCHEMA` (or :data:`BASELINE_SCHEMA_1`)
        with ``metrics``.
    """
    path = Path(path)
    try:
        document = read_json(path, "the baseline")
    except FileNotFoundError as error:
        raise RegressError(f"no baseline at {path}: create it with ", _UPDATE_BASELINE) from error
    except JSONFileError as error:
        raise RegressError(f"malformed baseline {path}: {error.problem}") from error
    if (
        not isinstance(document, dict)
        or document.get("schema") not in (BASELINE_SCHEMA, BASELINE_SCHEMA_1)
        or not isinstance(document.get("metrics"), dict)
    ):
        raise RegressError(
            f"malformed baseline {path}: expected schema {BASELINE_SCHEMA!r} (or {BASELINE_SCHEMA_1!r}) with 'metrics'"
        )
    return document


def _scenario_digests(suite: SuiteConfig) -> dict[str, str]:
    """The SHA-256 of each scenario's own dataset, for the scenarios that have one (a baseline's
    ``scenario_sha256``)."""
    return {scenario: dataset.digest for scenario, dataset in suite.scenario_datasets.items()}


def _check_scenario_digests(path: Path, document: dict, suite: SuiteConfig) -> None:
    """Refuse a baseline whose ``scenario_sha256`` is not a table of strings, or whose hash of a scenario's
    dataset (the suite's ``[dataset]``'s where it records none) is not the suite's."""
    recorded = document.get("scenario_sha256", {})
    if not isinstance(recorded, dict) or not all(isinstance(v, str) for v in recorded.values()):
        raise RegressError(
            f"malformed baseline {path}: expected scenario_sha256 to be an object of scenario names to SHA-256 "
            f"hashes, found {recorded!r:.200}"
        )
    for scenario, _ in suite.scenarios:
        expected = suite.dataset_of(scenario).digest
        found = recorded.get(scenario, document["suite_sha256"])
        if found == expected:
            continue
        if scenario not in recorded:
            why = (
                f"it records no dataset of its own for scenario {scenario!r} (made when the scenario was measured "
                f"on [dataset], or before it existed), and the scenario's dataset is {expected[:16]}…"
            )
        elif scenario in suite.scenario_datasets:
            why = f"its scenario_sha256 of {scenario!r} is {found[:16]!r}…, the scenario's dataset is {expected[:16]}…"
        else:
            why = f"it records a dataset of its own for scenario {scenario!r} ({found[:16]!r}…), which has none now"
        raise RegressError(f"baseline {path} is not from this suite: {why}; make one for it with ", _UPDATE_BASELINE)


def load_baseline(path: Path | str, suite: SuiteConfig) -> dict:
    """The baseline's metrics by scenario; a malformed file, or one made for another suite config, is a
    :class:`RegressError`.

    A baseline made for the same suite config loads, whichever checkerpose wrote it; one without
    ``scenario_sha256`` (written before scenarios could have a dataset of their own) loads for a suite whose
    scenarios all use its ``[dataset]``, and is refused, naming the scenario, for one where a scenario has a
    dataset of its own.
    """
    path = Path(path)
    document = read_baseline_document(path)
    if document.get("suite_sha256") != suite.dataset.digest:
        raise RegressError(
            f"baseline {path} is not from this suite: its suite_sha256 is "
            f"{str(document.get('suite_sha256'))[:16]!r}…, suite {suite.name}'s dataset is "
            f"{suite.dataset.digest[:16]}…; make one for it with ",
            _UPDATE_BASELINE,
        )
    _check_scenario_digests(path, document, suite)
    for scenario, _ in suite.scenarios:
        values = document["metrics"].get(scenario)
        if not isinstance(values, dict) or not all(is_finite_number(values.get(m)) for m in suite.tolerances):
            raise RegressError(
                f"malformed baseline {path}: scenario {scenario!r} lacks finite numbers for "
                f"{sorted(suite.tolerances)} (found {values!r:.200})"
            )
        negative = {m: values[m] for m in suite.tolerances if values[m] < 0}
        if negative:  # errors, rates and RMS are never negative: such a baseline would fail every run
            raise RegressError(
                f"malformed baseline {path}: scenario {scenario!r}: expected metrics ≥ 0, found {negative}"
            )
        if document["schema"] != BASELINE_SCHEMA_1:
            _check_spread(path, document, scenario, suite)
    _refuse_unknown_spread(document, suite, f"baseline {path}")
    return document


def _refuse_unknown_spread(baseline: dict, suite: SuiteConfig, named: str) -> None:
    """Refuse (:class:`RegressError`) a baseline without a seed-to-seed spread (:data:`BASELINE_SCHEMA_1`) for a
    suite where some tolerance is a multiple of it: that term would silently count 0 (a metric of
    ``{ spread = k }`` would have to equal its baseline exactly). ``named``: the baseline, for the message."""
    if baseline.get("schema") != BASELINE_SCHEMA_1 and "spread" in baseline:
        return
    multiples = [
        f"{scenario} {metric} ({tolerance.spread:g} × spread)"
        for scenario, _ in suite.scenarios
        for metric, tolerance in suite.tolerances_of(scenario).items()
        if tolerance.spread
    ]
    if multiples:
        raise RegressError(
            f"{named} records no seed-to-seed spread (schema {BASELINE_SCHEMA_1}), and the suite's tolerances of "
            f"{', '.join(multiples[:6])}{' …' * (len(multiples) > 6)} are multiples of it: update the baseline with ",
            _UPDATE_BASELINE,
            " so that it records the spread, or give those metrics rtol and atol instead of spread",
        )


def _scenario_table(path: Path, document: dict, key: str, holding: str) -> dict:
    """A baseline's ``key``, an object of scenario names to ``holding`` (words); refused where it is not one."""
    table = document.get(key)
    if not isinstance(table, dict):
        raise RegressError(
            f"malformed baseline {path}: expected {key} to be an object of scenario names to {holding}, found "
            f"{table!r:.200} ({json_kind(table)})"
        )
    return table


def _check_spread(path: Path, document: dict, scenario: str, suite: SuiteConfig) -> None:
    """Refuse a baseline of :data:`BASELINE_SCHEMA` without a finite spread ≥ 0 of each of ``scenario``'s
    metrics, or without the seeds (2 or more integers) it was measured at."""
    spread = _scenario_table(path, document, "spread", "each metric's seed-to-seed spread")
    values = spread.get(scenario)
    if not isinstance(values, dict):
        raise RegressError(
            f"malformed baseline {path}: scenario {scenario!r} lacks a spread (finite numbers ≥ 0) of "
            f"{sorted(suite.tolerances)} (found {values!r:.200})"
        )
    bad = [
        f"{metric} = {values[metric]!r:.40}" if metric in values else f"{metric} missing"
        for metric in suite.tolerances
        if not (is_finite_number(values.get(metric)) and values[metric] >= 0)
    ]
    if bad:
        raise RegressError(
            f"malformed baseline {path}: scenario {scenario!r}: expected the spread of each metric to be a finite "
            f"number ≥ 0, found {', '.join(bad)}"
        )
    recorded = _scenario_table(
        path, document, "spread_seeds", "the 2 or more integer seeds each spread was measured at"
    )
    seeds = recorded.get(scenario)
    if not (isinstance(seeds, list) and len(seeds) >= 2 and all(type(s) is int for s in seeds)):
        found = f"{len(seeds)} seed(s), {seeds!r:.200}" if isinstance(seeds, list) else f"{seeds!r:.200}"
        raise RegressError(
            f"malformed baseline {path}: scenario {scenario!r}: expected spread_seeds to list the 2 or more "
            f"integer seeds its spread was measured at, found {found}"
        )


def baseline_spread(baseline: dict, scenario: str, metric: str) -> tuple[float | None, int]:
    """The seed-to-seed spread of ``scenario``'s ``metric`` a loaded baseline records and how many seeds it was
    measured at; ``(None, 0)`` for a baseline without one (:data:`BASELINE_SCHEMA_1`)."""
    if baseline.get("schema") == BASELINE_SCHEMA_1 or "spread" not in baseline:
        return None, 0
    return float(baseline["spread"][scenario][metric]), len(baseline["spread_seeds"][scenario])


def exact_by_zero_spread(baseline: dict, suite: SuiteConfig) -> list[str]:
    """``"scenario metric"`` for each check whose tolerance asks for a multiple of the spread while its margin
    comes out 0 with the baseline's value and spread (:meth:`~checkerpose.eval.config.Tolerance.exact_at`: a
    spread of 0, and rtol against a baseline of 0 or none, and no atol): its limit is the baseline itself (any
    increase regresses). Such a baseline is loaded — an exact check never passes a change — and the caller
    warns. An explicit margin of 0 (no multiple of the spread) is not listed."""
    found = []
    for scenario, _ in suite.scenarios:
        for metric, tolerance in suite.tolerances_of(scenario).items():
            spread, _ = baseline_spread(baseline, scenario, metric)
            if tolerance.exact_at(float(baseline["metrics"][scenario][metric]), spread):
                found.append(f"{scenario} {metric}")
    return found


def exact_by_zero_spread_warning(cases: list[str]) -> str:
    """The warning for :func:`exact_by_zero_spread`'s cases ("" for none)."""
    if not cases:
        return ""
    shown = ", ".join(cases[:6]) + " …" * (len(cases) > 6)
    return (
        f"the baseline's seed-to-seed spread is 0 for {shown}, whose tolerance is a multiple of the spread and "
        "whose margin (baseline · rtol + atol + k · spread) is then 0: each is an exact check (any increase "
        "regresses); give it an atol for a margin"
    )


def cache_folder(suite: SuiteConfig, dataset: DatasetConfig | None = None) -> Path:
    """Where the renders of one of the suite's datasets (by default its ``[dataset]``) are cached:
    ``$CHECKERPOSE_CACHE`` or ``~/.cache/checkerpose``, then ``suites/<suite name>-<the dataset's config
    hash>``."""
    dataset = suite.dataset if dataset is None else dataset
    root = Path(os.environ.get("CHECKERPOSE_CACHE", Path.home() / ".cache" / "checkerpose")) / "suites"
    folder = root / f"{suite.name}-{dataset.digest[:16]}"
    if not SUITE_NAME.fullmatch(suite.name) or ".." in suite.name:  # no separator: stays directly under root
        raise RegressError(f"suite name {suite.name!r} would leave the cache folder {root}")
    return folder


def _file_hashes(folder: Path) -> dict[str, str]:
    """SHA-256 of every file under ``folder``, by path relative to it."""
    return {
        str(path.relative_to(folder)): hashlib.sha256(path.read_bytes()).hexdigest()
        for path in sorted(folder.rglob("*"))
        if path.is_file()
    }


def _read_hash_record(record: Path) -> tuple[dict[str, str] | None, str]:
    """The hashes a suite's hash record holds (file name → SHA-256), or None and why it cannot be trusted:
    there is none, it is not strict JSON (:func:`checkerpose.io.read_json`), or not an object of strings."""
    try:
        expected = read_json(record, "the hash record")
    except FileNotFoundError:
        return None, f"no record of its files' hashes ({record.name})"
    except JSONFileError as error:
        return None, f"its hash record {record.name} cannot be read ({error.problem})"
    if not isinstance(expected, dict) or not all(isinstance(h, str) for h in expected.values()):
        found = json_kind(expected) if not isinstance(expected, dict) else f"{expected!r:.80}"
        return None, (
            f"its hash record {record.name} is damaged: expected an object of file names to SHA-256 hashes, "
            f"found {found}"
        )
    return expected, ""


def cached_renders(
    suite: SuiteConfig,
    workers: int = 1,
    dataset: DatasetConfig | None = None,
    call_timeout_s: float | None = None,
) -> Path:
    """The renders of one of the suite's datasets (by default its ``[dataset]``; one of
    :attr:`~checkerpose.eval.config.SuiteConfig.datasets`) in the cache, verified: rendered if absent;
    re-rendered (with a :class:`CacheWarning`) if any file differs from the SHA-256 recorded when they were
    made, or no record exists, or — for a dataset with a ``[pipeline]`` — the pipeline's file no longer has
    the SHA-256 the renders' manifest records (the images were made with another pipeline). The record is
    ``<cache folder>.sha256.json`` beside the folder (:func:`cache_folder`). ``call_timeout_s``: the seconds
    the dataset's pipeline may take on one item (None: no limit).

    Raises
    ------
    RegressError
        Items that could not be rendered (their pipeline raised, overran ``call_timeout_s`` or ended its
        process), or a dataset pipeline that cannot be loaded.
    """
    dataset = suite.dataset if dataset is None else dataset
    folder = cache_folder(suite, dataset)
    record = folder.with_name(f"{folder.name}.sha256.json")
    if folder.exists():
        expected, problem = _read_hash_record(record)
        if not problem and dataset.pipeline is not None:
            problem = _pipeline_changed(folder, dataset.pipeline)
        if expected is not None:
            found = _file_hashes(folder)
            changed = sorted(set(expected) ^ set(found) | {k for k in expected if found.get(k) != expected[k]})
            if changed:
                problem = f"{len(changed)} file(s) differ from when they were rendered: {', '.join(changed[:5])}"
        if problem:
            warnings.warn(
                f"the cached renders in {folder} cannot be trusted ({problem}): rendering them again",
                CacheWarning,
                stacklevel=2,
            )
            shutil.rmtree(folder)  # the cache folder is checkerpose's own, named by the suite's hash
            record.unlink(missing_ok=True)
    if not folder.exists():
        if dataset.pipeline is not None:
            try:
                load_pipeline(dataset.pipeline)
            except ValueError as error:
                raise RegressError(f"the suite's dataset {dataset.name!r}: {error}") from None
        failures = generate(dataset, folder, workers=workers, force=True, call_timeout_s=call_timeout_s)
        if failures:
            raise RegressError(
                f"the suite's renders failed: {len(failures)} of {dataset.count} item(s) of its dataset "
                f"{dataset.name!r} could not be made: {format_failed_items(failures)}"
            )
        write_json(record, _file_hashes(folder), force=True)
    return folder


def _pipeline_changed(folder: Path, pipeline: str) -> str:
    """Why renders in ``folder`` were not made with ``pipeline`` as its file is now ("" when they were): the
    SHA-256 of the pipeline's file differs from the one the folder's manifest records, or it records none."""
    try:
        recorded = read_manifest(folder)
    except ManifestError:
        recorded = None
    record = recorded.document.get("pipeline") if recorded is not None else None
    old = record.get("sha256") if isinstance(record, dict) else None
    try:
        now = pipeline_provenance(pipeline)
    except ValueError as error:
        raise RegressError(f"the suite's dataset pipeline: {error}") from None
    if old == now["pipeline_sha256"] and old is not None:
        return ""
    return (
        f"made with another pipeline: {pipeline}'s file {now['pipeline_file']} has SHA-256 "
        f"{str(now['pipeline_sha256'])[:16]}…, the renders were made with {str(old)[:16]}…"
    )


def measure(
    suite: SuiteConfig,
    detector: str,
    estimator: str,
    workers: int = 1,
    call_timeout_s: float | None = None,
    pipeline: str | None = None,
    evidence: dict | None = None,
    notes: dict | None = None,
) -> dict[str, dict[str, float]]:
    """Render (or reuse) the suite's datasets, run ``pipeline`` → ``detector`` × ``estimator`` on each, and
    compute every metric per scenario on its dataset (``corner_rms_px``: over the items of the scenario's
    dataset).

    ``evidence``: a dict to fill with each scenario's :class:`Evidence` (its renders' folder, its scored rows
    and the detector's corner residuals), for the HTML report's thumbnails; None: nothing kept. ``notes``: a
    dict to fill, per scenario where no item was scored ok, with the most common reasons its rows failed
    (:func:`check_baseline_values` says them); None: nothing kept.

    Each detector, estimator and pipeline call may take ``call_timeout_s`` seconds (default: the suite's).
    ``pipeline`` is the user's image pipeline, ``"module:function"`` (:mod:`checkerpose.eval.pipeline`), run
    on each sensor image before the detector; None: the suite's (``suite.pipeline``, its ``[pipeline]``), and
    without one the sensor images as rendered.

    Raises
    ------
    RegressError
        A detector that takes none of the suite's target kinds (:func:`refuse_unfit_detector`), a scenario
        whose subset has no row at all (:func:`refuse_empty_subset`), a plugin or pipeline that cannot be
        imported, or renders that failed (a dataset's ``[pipeline]`` that
        raised, returned no image, overran ``call_timeout_s`` or ended its worker process).
    PluginFault
        A plugin or pipeline that raised, returned the wrong type (a pipeline: no image of the input's
        size, dtype and finite values) or did not return in time. The first item of the first dataset is
        scored on its own first, so that a plugin broken everywhere is reported after one item; each dataset
        is scored in turn, and a fault stops the gate before the next.
    """
    for name, getter, kind in ((detector, get_detector, "detector"), (estimator, get_estimator, "estimator")):
        try:
            getter(name)
        except ValueError as error:
            raise RegressError(f"cannot use {kind} {name!r}: {error}") from error
    refuse_unfit_detector(suite, detector)
    pipeline = suite.pipeline if pipeline is None else pipeline
    if pipeline is not None:
        try:
            load_pipeline(pipeline)
        except ValueError as error:
            raise RegressError(str(error)) from error
    timeout = suite.call_timeout_s if call_timeout_s is None else call_timeout_s
    subsets = dict(suite.scenarios)
    metrics: dict[str, dict[str, float]] = {}
    for k, (dataset, scenarios) in enumerate(suite.datasets):
        folder = cached_renders(suite, workers, dataset, timeout)
        items = find_items(folder)
        # a user's plugin runs in a supervised child process (see run.run): one that ends or hangs it is a
        # plugin error too
        first, rest = (items[:1], items[1:]) if k == 0 else ([], items)
        corners: list[dict] = []
        options = {"call_timeout_s": timeout, "pipeline": pipeline, "corners": corners}
        rows = run(first, [detector], [estimator], **options) if first else []
        _raise_plugin_faults(rows)
        rows += run(rest, [detector], [estimator], workers=workers, **options)
        _raise_plugin_faults(rows)
        for scenario in scenarios:
            refuse_empty_subset(rows, scenario, dataset.name, detector, estimator, subsets[scenario])
            metrics[scenario] = _metrics(rows, [item.name for item in items], detector, estimator, subsets[scenario])
            if notes is not None:
                notes[scenario] = _none_ok_note(rows, estimator, subsets[scenario])
            if evidence is not None:
                evidence[scenario] = Evidence(
                    folder, _evidence_rows(rows, detector, estimator, subsets[scenario]), corners
                )
    return {scenario: metrics[scenario] for scenario, _ in suite.scenarios}


def method_mismatch_warnings(baseline: dict, detector: str, estimator: str) -> list[str]:
    """A line per method (detector, estimator) that differs from the one ``baseline`` recorded (its
    ``detector`` and ``estimator`` keys; none where it recorded none): the gate then compares another method
    with the baseline's figures."""
    lines = []
    for kind, used in (("detector", detector), ("estimator", estimator)):
        recorded = baseline.get(kind)
        if isinstance(recorded, str) and recorded and recorded != str(used):
            lines.append(
                f"the baseline was measured with {kind} {recorded!r}, this run uses {str(used)!r}: it compares "
                f"another {kind} with the baseline's figures"
            )
    return lines


def refuse_unfit_detector(suite: SuiteConfig, detector: str) -> None:
    """:class:`RegressError` when ``detector`` takes none of the target kinds of a suite's dataset
    (:func:`checkerpose.detect.target_kinds`: a detector's ``target_kinds`` attribute, ``("checker",)``
    without one): it would refuse every item, which is an unfit choice, never a regression."""
    taken = target_kinds(get_detector(detector))
    for dataset, scenarios in suite.datasets:
        kind = dataset.target.kind
        if kind not in taken:
            fit = ", ".join(detectors_for(kind)) or "none registered"
            raise RegressError(
                f"detector {detector!r} takes {' and '.join(taken)} targets, but the suite's dataset "
                f"{dataset.name!r} (scenarios {', '.join(scenarios)}) has a {kind} target: it would refuse every "
                f"item; the detectors for a {kind} target: {fit}"
            )


def refuse_empty_subset(
    rows: list[dict], scenario: str, dataset: str, detector: str, estimator: str, subset: str
) -> None:
    """:class:`RegressError` when the scenario's ``subset`` has no row of ``detector`` × ``estimator`` on its
    dataset while it has rows of another subset: ``visible`` rows exist only where a detection found some of
    the corners but not all (one that found every corner is scored as ``all``), so a suite of boards wholly in
    view has none, and a partial view is scored as ``visible``, not ``all``. Without any row of the estimator
    (no detection gave it corners), nothing is refused: the metrics are inf, a regression."""
    if any(r["subset"] == subset and r["estimator"] == estimator and r["detector"] == detector for r in rows):
        return
    scored = [r for r in rows if r["estimator"] == estimator and r["detector"] == detector]
    if not scored:  # no detection gave the estimator anything (a detector that finds nothing): inf, as before
        return
    ok = {s: sum(1 for r in scored if r["subset"] == s and r["ok"]) for s in dict.fromkeys(r["subset"] for r in scored)}
    found = "; ".join(f"{s}: {n} of {sum(1 for r in scored if r['subset'] == s)} ok" for s, n in ok.items())
    why = (
        "visible rows exist only where a detection found some of the corners, not all (a detection that found "
        'every corner is scored as subset all): give the scenario subset = "all", or a dataset with partial '
        "views"
        if subset == "visible"
        else "partial views are scored as subset visible (a detection that found only some of the corners, "
        'with the rest out of view or hidden): give the scenario subset = "visible"'
        if "visible" in ok
        else "the estimator cannot run on it"
    )
    raise RegressError(
        f"scenario {scenario!r} scores subset {subset!r}, but {detector} × {estimator} on dataset {dataset!r} "
        f"has no row of that subset ({found or 'no rows'}): {why}"
    )


def _none_ok_note(rows: list[dict], estimator: str, subset: str) -> str:
    """Why no row of ``subset`` was scored ok: its most common failure reasons (up to 2) with their counts, and
    where a reason is a partial view's, that partial views are scored as subset visible; "" when one was ok."""
    failed = [r["reason"] for r in rows if r["subset"] == subset and r["estimator"] == estimator]
    if not failed or any(r["ok"] for r in rows if r["subset"] == subset and r["estimator"] == estimator):
        return ""
    text = "; ".join(f"{n}× {reason}" for reason, n in Counter(failed).most_common(2))
    if subset != "visible" and any("scored as subset visible" in reason for reason in failed):
        text += ' — partial views are scored as subset visible: give the scenario subset = "visible"'
    return text


def _evidence_rows(rows: list[dict], detector: str, estimator: str, subset: str) -> list[dict]:
    """A scenario's rows for its thumbnails: the estimator's rows on ``subset``, and the detector's rows without
    an estimator (a failed detection, subset ""; the subset that could not be taken, subset ``subset``) —
    so an item whose detection failed is shown too."""
    return [
        r
        for r in rows
        if r["detector"] == detector
        and (
            (r["estimator"] == estimator and r["subset"] == subset)
            or (not r["estimator"] and r["subset"] in ("", subset))
        )
    ]


@dataclass(frozen=True)
class Evidence:
    """What one scenario was measured on, for the HTML report's thumbnails.

    Attributes
    ----------
    folder : Path
        The scenario's renders (the cache folder).
    rows : list of dict
        The scenario's results rows (:data:`~checkerpose.eval.results.RESULT_COLUMNS`): the estimator's on its
        subset, and the detector's rows without an estimator (failed detections, a subset that could not be
        taken).
    corners : list of dict
        The detector's corner residuals on the scenario's dataset (item, detector, corner, u_true, v_true,
        du, dv; pixels), found corners only.
    """

    folder: Path
    rows: list[dict]
    corners: list[dict]


def measure_spread(
    suite: SuiteConfig,
    detector: str,
    estimator: str,
    own: dict[str, dict[str, float]],
    seeds: int,
    **options,
) -> tuple[dict[str, dict[str, float]], dict[str, list[int]]]:
    """The seed-to-seed spread of every metric: the suite measured (:func:`measure`) at each of its datasets'
    other ``seeds - 1`` spread seeds (:func:`~checkerpose.eval.config.seeds_for_spread`), and ``own``, its
    measurement at its own seeds.

    Parameters
    ----------
    suite : SuiteConfig
    detector, estimator : str
    own : dict of scenario to dict of metric to float
        :func:`measure` of ``suite`` as it is (the baseline's values).
    seeds : int
        How many seeds in all (≥ 2).
    **options
        :func:`measure`'s ``workers``, ``call_timeout_s``, ``pipeline``.

    Returns
    -------
    spread : dict of scenario to dict of metric to float
        The sample standard deviation (``ddof=1``) of each metric over the seeds, in the metric's unit; inf
        where a seed's metric is not finite.
    seeds : dict of scenario to list of int
        The seeds of each scenario's dataset, its own first.

    Raises
    ------
    RegressError, PluginFault
        As :func:`measure`, at any seed.
    """
    per_seed = [own] + [measure(reseeded(suite, k, seeds), detector, estimator, **options) for k in range(1, seeds)]
    spread = {
        scenario: {metric: _sample_std([measured[scenario][metric] for measured in per_seed]) for metric in values}
        for scenario, values in own.items()
    }
    used = {scenario: seeds_for_spread(suite.dataset_of(scenario).seed, seeds) for scenario in own}
    return spread, used


def _sample_std(values: list[float]) -> float:
    """The sample standard deviation (n − 1); inf where a value is not finite."""
    if not all(math.isfinite(v) for v in values):
        return math.inf
    mean = math.fsum(values) / len(values)
    return math.sqrt(math.fsum((v - mean) ** 2 for v in values) / (len(values) - 1))


def _metrics(rows: list[dict], items: list[str], detector: str, estimator: str, subset: str) -> dict[str, float]:
    """The gate's metrics of one scenario: ``rows`` of one dataset's ``items``, scored on ``subset``."""
    scored = summarise_group(
        detector,
        estimator,
        subset,
        (r for r in rows if r["subset"] == subset and r["estimator"] == estimator),
        items,
    )
    return {
        "mean_rot_err_deg": _or_inf(scored.mean_rot_err_deg),
        "p95_rot_err_deg": _or_inf(scored.p95_rot_err_deg),
        "mean_trans_err_mm": _or_inf(scored.mean_trans_err_mm),
        "failure_rate": scored.failure_rate,
        "corner_rms_px": corner_rms_by_detector(rows).get(detector, math.inf),
    }


def _or_inf(value: float | None) -> float:
    """A metric of no item scored ok (None) is infinite: worse than any baseline, never a pass."""
    return math.inf if value is None else value


def _raise_plugin_faults(rows: list[dict]) -> None:
    messages = list(dict.fromkeys(r["reason"] for r in rows if is_plugin_error(r["reason"])))
    if messages:
        raise PluginFault(messages)


@dataclass(frozen=True)
class Check:
    """One scenario × metric of the gate.

    Attributes
    ----------
    scenario, metric : str
    value : float
        The candidate's value (NaN where it was not measured: an error); status ``rewritten``: the new
        baseline's value.
    baseline : float
        The baseline's value; status ``rewritten``: the old baseline's (NaN where it had none).
    limit : float
        The value the candidate must not exceed: ``baseline · (1 + rtol) + atol + k · spread``; status
        ``rewritten``: the new baseline's limit, for the next candidates.
    status : {"pass", "improved", "regressed", "error", "rewritten"}
        ``rewritten``: ``--update-baseline`` replaced the baseline (:func:`rewritten_checks`), nothing compared.
    tolerance : Tolerance
        The tolerance the limit is made of.
    spread : float or None
        The baseline's seed-to-seed spread (sample standard deviation over its seeds); None: unknown (a
        baseline of schema ``checkerpose.baseline/1``).
    seeds : int
        How many seeds the spread was measured at (0: unknown).
    """

    scenario: str
    metric: str
    value: float
    baseline: float
    limit: float
    status: str
    tolerance: Tolerance = field(default_factory=Tolerance)
    spread: float | None = None
    seeds: int = 0

    @property
    def exact_by_zero_spread(self) -> bool:
        """A tolerance with a multiple of the spread whose margin is 0 with the baseline's value and a recorded
        spread of 0 (:meth:`~checkerpose.eval.config.Tolerance.exact_at`; status ``rewritten``: the new
        baseline's): an exact check."""
        reference = self.value if self.status == "rewritten" else self.baseline
        return self.tolerance.exact_at(reference, self.spread)

    @property
    def tolerance_text(self) -> str:
        """The limit's terms, e.g. ``rtol 0.1, atol 0.002, 3 × spread`` (``exact`` where all are 0; ``3 × spread
        = exact (spread 0)`` where a multiple of the spread still leaves a margin of 0:
        :attr:`exact_by_zero_spread`)."""
        t = self.tolerance
        terms = [f"rtol {t.rtol:g}"] * bool(t.rtol) + [f"atol {t.atol:g}"] * bool(t.atol)
        terms += [f"{t.spread:g} × spread"] * bool(t.spread)
        text = ", ".join(terms) or "exact"
        return f"{text} = exact (spread 0)" if self.exact_by_zero_spread else text

    @property
    def spread_text(self) -> str:
        """The baseline's seed-to-seed spread, or why it is unknown."""
        if self.spread is None:
            return f"seed-to-seed spread unknown (a {BASELINE_SCHEMA_1} baseline records none)"
        return f"seed-to-seed spread {self.spread:.3g} over {self.seeds} seeds"

    @property
    def text(self) -> str:
        if self.status == "rewritten":
            old = "none" if math.isnan(self.baseline) else f"{self.baseline:.6g}"
            return (
                f"{self.scenario} {self.metric}: baseline rewritten, {old} → {self.value:.6g} (new limit "
                f"{self.limit:.6g}: {self.tolerance_text}; {self.spread_text})"
            )
        return (
            f"{self.scenario} {self.metric}: {self.value:.6g} against baseline {self.baseline:.6g} "
            f"(limit {self.limit:.6g}: {self.tolerance_text}; {self.spread_text})"
        )


def compare(measured: dict, baseline: dict, suite: SuiteConfig) -> list[Check]:
    """One-sided comparison of every scenario × metric with the scenario's tolerances
    (:meth:`~checkerpose.eval.config.SuiteConfig.tolerances_of`: rtol, atol and a multiple of the baseline's
    spread; NaN or inf measured: regressed).

    Raises
    ------
    RegressError
        A baseline without a spread (:data:`BASELINE_SCHEMA_1`) where a tolerance is a multiple of it.
    """
    _refuse_unknown_spread(baseline, suite, "the baseline")
    checks = []
    for scenario, _ in suite.scenarios:
        for metric, tolerance in suite.tolerances_of(scenario).items():
            value = measured[scenario][metric]
            reference = float(baseline["metrics"][scenario][metric])
            spread, seeds = baseline_spread(baseline, scenario, metric)
            margin = tolerance.margin(reference, spread)
            limit = reference + margin
            if not value <= limit:
                status = "regressed"
            elif value < reference - margin:
                status = "improved"
            else:
                status = "pass"
            checks.append(Check(scenario, metric, value, reference, limit, status, tolerance, spread, seeds))
    return checks


def rewritten_checks(
    measured: dict[str, dict[str, float]], old: dict | None, new: dict, suite: SuiteConfig
) -> list[Check]:
    """What a rewritten baseline changed, as checks of status ``rewritten`` (never a comparison of the new
    baseline with itself): each scenario × metric with the old baseline's value (NaN where ``old`` has none),
    the new one, the new baseline's limit and seed-to-seed spread.

    Parameters
    ----------
    measured : dict of scenario to dict of metric to float
        The new baseline's figures.
    old : dict or None
        The old baseline's document (:func:`read_baseline_document`), None without one.
    new : dict
        The new baseline's document, as written.
    suite : SuiteConfig
    """
    checks = []
    for scenario, _ in suite.scenarios:
        for metric, tolerance in suite.tolerances_of(scenario).items():
            before = ((old or {}).get("metrics") or {}).get(scenario, {})
            before = before.get(metric) if isinstance(before, dict) else None
            value = measured[scenario][metric]
            spread, seeds = baseline_spread(new, scenario, metric)
            limit = value + tolerance.margin(value, spread)
            reference = float(before) if is_finite_number(before) else math.nan
            checks.append(Check(scenario, metric, value, reference, limit, "rewritten", tolerance, spread, seeds))
    return checks


def xml_safe(text: object) -> str:
    """``text`` with every character XML 1.0 cannot hold written as ``\\xNN``/``\\uNNNN`` (escaping of
    ``&<>"`` is ElementTree's)."""
    return _NOT_XML.sub(lambda m: ascii(m.group())[1:-1], str(text))


def _testsuite(suite_name: str, tests: int, failures: int, errors: int) -> ElementTree.Element:
    return ElementTree.Element(
        "testsuite",
        name=xml_safe(f"{JUNIT_SUITE_PREFIX}{suite_name}"),
        tests=str(tests),
        failures=str(failures),
        errors=str(errors),
        skipped="0",
    )


def check_baseline_path(path: Path | str) -> None:
    """Refuse (:class:`RegressError`, naming the file) a baseline path that a new baseline cannot be written to
    (:func:`~checkerpose.io.write_problem`: its folder, or the first of its folders that exists, not
    writable), or where a read-only file stands: before anything is measured."""
    path = Path(path)
    existing = next((folder for folder in path.parents if folder.exists()), path.parent)
    # the baseline's missing folders are made (as write_json does): the first that exists must be writable
    problem = write_problem(path if existing == path.parent else existing / "_")
    if not problem and path.is_file() and not os.access(path, os.W_OK):
        problem = "the file is read-only (permission denied)"
    if problem:
        raise RegressError(f"cannot write the baseline {path}: {problem}; nothing was measured")


def refuse_unwritable(path: Path, argument: Argument, append: bool = False) -> None:
    """Refuse (:class:`RegressError`, naming ``argument``) an output path that cannot be written — its folder
    missing or not writable, a folder, a read-only file to append to (:func:`~checkerpose.io.write_problem`) —
    before anything is measured; each of the gate's outputs is checked by it."""
    problem = write_problem(path, append)
    if problem:
        raise RegressError("cannot write ", argument, f" {path}: {problem}")


def check_junit_path(path: Path | str) -> None:
    """Refuse (:class:`RegressError`) a ``--junit`` path whose folder is missing or not writable
    (:func:`~checkerpose.io.write_problem`), or where a file stands
    that is not a JUnit report checkerpose wrote (its ``<testsuite name>`` starts with
    :data:`JUNIT_SUITE_PREFIX`): the user's files are never replaced."""
    path = Path(path)
    refuse_unwritable(path, _JUNIT)
    if not (path.exists() or path.is_symlink()):
        return
    try:
        root = ElementTree.parse(path).getroot()
        ours = root.tag == "testsuite" and str(root.get("name", "")).startswith(JUNIT_SUITE_PREFIX)
    except (ElementTree.ParseError, OSError, UnicodeDecodeError):
        ours = False
    if not ours:
        raise RegressError(
            _JUNIT,
            f" {path} exists and is not a JUnit report written by checkerpose regress "
            f'(expected <testsuite name="{JUNIT_SUITE_PREFIX}…">): not replaced; '
            "remove it or choose another path",
        )


def _write_tree(testsuite: ElementTree.Element, path: Path | str, force: bool) -> None:
    tree = ElementTree.ElementTree(testsuite)
    ElementTree.indent(tree)
    with atomic_path(path, force) as temporary:
        tree.write(temporary, encoding="utf-8", xml_declaration=True)


def write_junit(checks: list[Check], path: Path | str, suite: SuiteConfig, force: bool = True) -> None:
    """JUnit XML: one testcase per scenario × metric; the numbers in the failure text."""
    failures = sum(1 for c in checks if c.status == "regressed")
    testsuite = _testsuite(suite.name, len(checks), failures, 0)
    for check in checks:
        case = ElementTree.SubElement(
            testsuite, "testcase", classname=xml_safe(f"{suite.name}.{check.scenario}"), name=xml_safe(check.metric)
        )
        if check.status == "regressed":  # a "rewritten" check (update_baseline) is a passing testcase
            failure = ElementTree.SubElement(
                case, "failure", message=xml_safe(f"regressed: {check.text}"), type="regression"
            )
            failure.text = xml_safe(check.text)
        else:
            ElementTree.SubElement(case, "system-out").text = xml_safe(f"{check.status}: {check.text}")
    _write_tree(testsuite, path, force)


def write_junit_error(
    path: Path | str,
    suite_name: str,
    message: str,
    details: list[str] | None = None,
    cases: list[tuple[str, str]] | None = None,
    kind: str = "error",
    force: bool = True,
) -> None:
    """JUnit XML for a gate that could not measure: every testcase carries ``<error>``.

    Parameters
    ----------
    path : path
    suite_name : str
    message : str
        The error (e.g. the plugin's message), in each ``<error message=…>``.
    details : list of str, optional
        Every message, one a line, as the error's text.
    cases : list of (scenario, metric), optional
        The testcases; by default one, ``setup``.
    kind : str
        The error's ``type``: "plugin error" or "usage error".
    """
    cases = cases or [("regress", "setup")]
    testsuite = _testsuite(suite_name, len(cases), 0, len(cases))
    for scenario, metric in cases:
        case = ElementTree.SubElement(
            testsuite, "testcase", classname=xml_safe(f"{suite_name}.{scenario}"), name=xml_safe(metric)
        )
        error = ElementTree.SubElement(case, "error", message=xml_safe(message), type=kind)
        error.text = xml_safe("\n".join(details or [message]))
    _write_tree(testsuite, path, force)


def check_baseline_values(
    path: Path | str,
    measured: dict[str, dict[str, float]],
    spread: dict[str, dict[str, float]] | None = None,
    notes: dict[str, str] | None = None,
) -> None:
    """Refuse (:class:`RegressError`, with the reason) metrics or spreads a baseline cannot hold: any that is
    not finite (inf: no item was scored ok, or no corner was found); ``notes`` (:func:`measure`'s) says, per
    scenario, why its rows failed."""
    tables = [("", measured)] + ([("the spread of ", spread)] if spread is not None else [])
    bad = [
        f"{what}{scenario} {metric} = {value}"
        for what, table in tables
        for scenario, values in table.items()
        for metric, value in values.items()
        if not math.isfinite(value)
    ]
    if bad:
        why = "; ".join(f"scenario {scenario}: {note}" for scenario, note in (notes or {}).items() if note)
        raise RegressError(
            f"cannot write the baseline {path}: {'; '.join(bad)} — a baseline holds finite numbers "
            "only (inf: no item was scored ok, or no corner was found); fix the pipeline or the suite"
            + (f". Why no item was scored ok: {why}" if why else "")
        )


def write_baseline(
    path: Path | str,
    suite: SuiteConfig,
    measured: dict,
    detector: str,
    estimator: str,
    pipeline: str | None = None,
    spread: dict[str, dict[str, float]] | None = None,
    seeds: dict[str, list[int]] | None = None,
) -> None:
    """Write the baseline (strict JSON); a non-finite metric or spread is refused with the reason, nothing
    written.

    The baseline records the hash of the suite's ``[dataset]`` (``suite_sha256``) and, where some scenarios
    have a dataset of their own, each one's hash (``scenario_sha256``). With a ``pipeline`` it records that
    too (``pipeline``: its name, ``pipeline_sha256``: its module file's SHA-256,
    :func:`~checkerpose.eval.pipeline.pipeline_provenance`). ``spread`` and ``seeds``
    (:func:`measure_spread`) are recorded as ``spread`` and ``spread_seeds`` (schema :data:`BASELINE_SCHEMA`);
    without them the baseline is of schema :data:`BASELINE_SCHEMA_1`."""
    if (spread is None) != (seeds is None):
        raise ValueError("write_baseline: expected both spread and seeds, or neither")
    check_baseline_values(path, measured, spread)
    document = {
        "schema": BASELINE_SCHEMA if spread is not None else BASELINE_SCHEMA_1,
        "suite": suite.name,
        "suite_sha256": suite.dataset.digest,
        "detector": str(detector),
        "estimator": str(estimator),
    }
    own_datasets = _scenario_digests(suite)
    if own_datasets:  # a suite whose scenarios all use [dataset] keeps the one-dataset form
        document["scenario_sha256"] = own_datasets
    if pipeline is not None:
        try:
            made_with = pipeline_provenance(pipeline)
        except ValueError as error:
            raise RegressError(str(error)) from error
        document |= {"pipeline": made_with["pipeline"], "pipeline_sha256": made_with["pipeline_sha256"]}
    document["metrics"] = measured
    if spread is not None:
        document |= {"spread": spread, "spread_seeds": seeds}
    write_json(path, document, force=True)
