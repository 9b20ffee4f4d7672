"""The regression gate: render a fixed suite, run a pipeline, compare every metric with a baseline.

One-sided: a metric fails only when it is worse than ``baseline · (1 + rtol) +
atol``; a better value is reported as an improvement, never a failure. The
suite's renders are cached by the hash of their config, so CI renders them
once. A JUnit XML file holds one testcase per scenario × metric with the
numbers in the failure text.
"""

from __future__ import annotations

import importlib.resources
import json
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree

import numpy as np

from checkerpose.detect import get_detector
from checkerpose.estimate import get_estimator
from checkerpose.eval.dataset import DatasetConfig, generate, parse_dataset_config
from checkerpose.eval.run import find_items, run
from checkerpose.io import atomic_path, write_json

__all__ = ["Suite", "load_suite", "load_baseline", "measure", "compare", "write_junit", "METRICS", "SUITES",
           "RegressError"]

SUITES = ("ci",)
METRICS = ("mean_rot_err_deg", "p95_rot_err_deg", "mean_trans_err_mm", "failure_rate", "corner_rms_px")
BASELINE_SCHEMA = "checkerpose.baseline/1"


class RegressError(ValueError):
    """A usage error of the gate (unknown suite, malformed file, plugin that cannot be imported): exit 2."""


@dataclass(frozen=True)
class Suite:
    name: str
    path: Path | None  # None for a built-in suite read from the package
    dataset: DatasetConfig
    scenarios: tuple[tuple[str, str], ...]  # (name, subset)
    tolerances: dict[str, tuple[float, float]]  # metric → (rtol, atol)

    @property
    def default_baseline(self) -> Path:
        if self.path is None:
            return Path(str(importlib.resources.files("checkerpose.eval").joinpath(f"presets/suites/{self.name}_baseline.json")))
        return self.path.with_name(f"{self.path.stem}_baseline.json")


def load_suite(name_or_path: str) -> Suite:
    """A built-in suite by name (:data:`SUITES`) or a suite TOML file."""
    if name_or_path in SUITES:
        text = importlib.resources.files("checkerpose.eval").joinpath(f"presets/suites/{name_or_path}.toml").read_text()
        path = None
    else:
        path = Path(name_or_path)
        if not path.is_file():
            raise RegressError(f"unknown suite {name_or_path!r}: expected one of {list(SUITES)} or a suite .toml file")
        text = path.read_text()
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise RegressError(f"malformed suite {name_or_path}: {error}") from error
    unknown = set(raw) - {"name", "description", "tolerances", "scenarios", "dataset"}
    if unknown:
        raise RegressError(f"malformed suite {name_or_path}: unknown key(s) {sorted(unknown)}")
    for key in ("dataset", "scenarios", "tolerances"):
        if key not in raw:
            raise RegressError(f"malformed suite {name_or_path}: missing [{key}]")
    try:
        dataset = parse_dataset_config(raw["dataset"])
    except ValueError as error:
        raise RegressError(f"malformed suite {name_or_path}: [dataset]: {error}") from error
    scenarios = []
    for k, scenario in enumerate(raw["scenarios"]):
        if not isinstance(scenario, dict) or set(scenario) != {"name", "subset"} or \
                scenario["subset"] not in ("all", "outer4", "three"):
            raise RegressError(f"malformed suite {name_or_path}: scenarios[{k}] needs a name and a subset "
                               f"(all, outer4 or three), found {scenario!r}")
        scenarios.append((str(scenario["name"]), scenario["subset"]))
    tolerances = {}
    for metric, value in raw["tolerances"].items():
        if metric not in METRICS or not isinstance(value, dict) or set(value) != {"rtol", "atol"} or \
                not all(isinstance(v, (int, float)) and v >= 0 for v in value.values()):
            raise RegressError(f"malformed suite {name_or_path}: tolerance {metric!r} = {value!r}; expected a "
                               f"metric in {list(METRICS)} with non-negative rtol and atol")
        tolerances[metric] = (float(value["rtol"]), float(value["atol"]))
    return Suite(str(raw.get("name", Path(name_or_path).stem)), path, dataset, tuple(scenarios), tolerances)


def load_baseline(path: Path | str, suite: Suite) -> dict:
    """The baseline's metrics by scenario; a malformed file is a :class:`RegressError`."""
    path = Path(path)
    try:
        document = json.loads(path.read_text())
    except FileNotFoundError as error:
        raise RegressError(f"no baseline at {path}: create it with --update-baseline") from error
    except (OSError, json.JSONDecodeError) as error:
        raise RegressError(f"malformed baseline {path}: {error}") from error
    if not isinstance(document, dict) or document.get("schema") != BASELINE_SCHEMA or \
            not isinstance(document.get("metrics"), dict):
        raise RegressError(f"malformed baseline {path}: expected schema {BASELINE_SCHEMA!r} with 'metrics'")
    for scenario, _ in suite.scenarios:
        values = document["metrics"].get(scenario)
        if not isinstance(values, dict) or not all(isinstance(values.get(m), (int, float)) for m in suite.tolerances):
            raise RegressError(f"malformed baseline {path}: scenario {scenario!r} lacks numbers for "
                               f"{sorted(suite.tolerances)}")
    return document


def cache_folder(suite: Suite) -> Path:
    """Where the suite's renders are cached: $CHECKERPOSE_CACHE or ~/.cache/checkerpose, by config hash."""
    root = Path(os.environ.get("CHECKERPOSE_CACHE", Path.home() / ".cache" / "checkerpose"))
    return root / "suites" / f"{suite.name}-{suite.dataset.digest[:16]}"


def measure(suite: Suite, detector: str, estimator: str, workers: int = 1) -> dict[str, dict[str, float]]:
    """Render (or reuse) the suite, run ``detector`` × ``estimator``, and compute every metric per scenario."""
    for name, getter, kind in ((detector, get_detector, "detector"), (estimator, get_estimator, "estimator")):
        try:
            getter(name)
        except ValueError as error:
            raise RegressError(f"cannot use {kind} {name!r}: {error}") from error
    folder = cache_folder(suite)
    failures = generate(suite.dataset, folder, workers=workers, force=True)
    if failures:
        raise RegressError(f"the suite's renders failed: {failures}")
    rows = run(find_items(folder), [detector], [estimator], workers=workers)
    items = sorted({r["item"] for r in rows})
    metrics = {}
    for scenario, subset in suite.scenarios:
        mine = {r["item"]: r for r in rows if r["subset"] == subset and r["estimator"] == estimator}
        ok = [mine[i] for i in items if i in mine and mine[i]["ok"]]
        rot = np.array([r["rot_err_deg"] for r in ok])
        corner = list({r["item"]: r["corner_rms_px"] for r in rows if r.get("corner_rms_px") is not None}.values())
        metrics[scenario] = {
            "mean_rot_err_deg": float(np.mean(rot)) if len(rot) else float("inf"),
            "p95_rot_err_deg": float(np.percentile(rot, 95)) if len(rot) else float("inf"),
            "mean_trans_err_mm": float(np.mean([r["trans_err_mm"] for r in ok])) if ok else float("inf"),
            "failure_rate": 1.0 - len(ok) / len(items),
            "corner_rms_px": float(np.mean(corner)) if corner else float("inf"),
        }
    return metrics


@dataclass(frozen=True)
class Check:
    scenario: str
    metric: str
    value: float
    baseline: float
    limit: float
    status: str  # "pass", "improved", "regressed"

    @property
    def text(self) -> str:
        return (f"{self.scenario} {self.metric}: {self.value:.6g} against baseline {self.baseline:.6g} "
                f"(limit {self.limit:.6g})")


def compare(measured: dict, baseline: dict, suite: Suite) -> list[Check]:
    """One-sided comparison of every scenario × metric."""
    checks = []
    for scenario, _ in suite.scenarios:
        for metric, (rtol, atol) in suite.tolerances.items():
            value = measured[scenario][metric]
            reference = float(baseline["metrics"][scenario][metric])
            limit = reference * (1 + rtol) + atol
            if not value <= limit:
                status = "regressed"
            elif value < reference * (1 - rtol) - atol:
                status = "improved"
            else:
                status = "pass"
            checks.append(Check(scenario, metric, value, reference, limit, status))
    return checks


def write_junit(checks: list[Check], path: Path | str, suite: Suite, force: bool = True) -> None:
    """JUnit XML: one testcase per scenario × metric; the numbers in the failure text."""
    failures = sum(1 for c in checks if c.status == "regressed")
    testsuite = ElementTree.Element("testsuite", name=f"checkerpose regress {suite.name}", tests=str(len(checks)),
                                    failures=str(failures), errors="0", skipped="0")
    for check in checks:
        case = ElementTree.SubElement(testsuite, "testcase", classname=f"{suite.name}.{check.scenario}",
                                      name=check.metric)
        if check.status == "regressed":
            failure = ElementTree.SubElement(case, "failure", message=f"regressed: {check.text}", type="regression")
            failure.text = check.text
        else:
            ElementTree.SubElement(case, "system-out").text = f"{check.status}: {check.text}"
    tree = ElementTree.ElementTree(testsuite)
    ElementTree.indent(tree)
    with atomic_path(path, force) as temporary:
        tree.write(temporary, encoding="utf-8", xml_declaration=True)


def write_baseline(path: Path | str, suite: Suite, measured: dict, detector: str, estimator: str) -> None:
    write_json(path, {"schema": BASELINE_SCHEMA, "suite": suite.name, "suite_sha256": suite.dataset.digest,
                      "detector": str(detector), "estimator": str(estimator), "metrics": measured}, force=True)
