"""README's CI jobs (GitHub Actions, GitLab): valid YAML whose checkerpose commands parse with the CLI's own
options, and whose artefacts are the files the gate writes, published also when the gate fails."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
import yaml

from checkerpose.eval.cli import main

README = Path(__file__).resolve().parents[1] / "README.md"
_BLOCK = re.compile(r"```yaml\n(# (\S+)\n.*?)```", re.DOTALL)


def _jobs() -> dict[str, dict]:
    blocks = {name: yaml.safe_load(text) for text, name in _BLOCK.findall(README.read_text(encoding="utf-8"))}
    assert {".github/workflows/pose-accuracy.yml", ".gitlab-ci.yml"} <= blocks.keys(), sorted(blocks)
    return blocks


def _regress_arguments(script_lines: list[str]) -> list[str]:
    commands = [line for line in script_lines if isinstance(line, str) and line.lstrip().startswith("checkerpose ")]
    assert len(commands) == 1, commands
    words = shlex.split(commands[0].replace("$GITHUB_STEP_SUMMARY", "summary.md"))
    assert words[:2] == ["checkerpose", "regress"]
    return words[2:]


def _parsed(arguments: list[str]) -> dict:
    """The options as click parses them for ``regress`` (an unknown option or a bad value raises)."""
    command = main.commands["regress"]
    with command.make_context("regress", list(arguments)) as context:
        return dict(context.params)


def test_the_github_job_runs_the_gate_and_uploads_its_reports_always():
    workflow = _jobs()[".github/workflows/pose-accuracy.yml"]
    steps = workflow["jobs"]["gate"]["steps"]
    params = _parsed(_regress_arguments([step.get("run", "") for step in steps]))
    assert str(params["summary_path"]) == "summary.md"  # $GITHUB_STEP_SUMMARY: appended to
    upload = next(step for step in steps if str(step.get("uses", "")).startswith("actions/upload-artifact"))
    assert upload["if"] == "always()"  # a failing gate is when the report matters
    published = upload["with"]["path"].split()
    assert str(params["html_path"]) in published and str(params["junit_path"]) in published


def test_the_gitlab_job_publishes_junit_html_and_summary_on_every_exit():
    job = _jobs()[".gitlab-ci.yml"]["pose-accuracy"]
    params = _parsed(_regress_arguments(job["script"]))
    artifacts = job["artifacts"]
    assert artifacts["when"] == "always"
    assert artifacts["reports"]["junit"] == str(params["junit_path"])
    assert {str(params["html_path"]), str(params["summary_path"])} <= set(artifacts["paths"])


@pytest.mark.parametrize("name", [".github/workflows/pose-accuracy.yml", ".gitlab-ci.yml"])
def test_both_jobs_install_debians_llvm_for_the_baselines_renderer(name):
    text = yaml.safe_dump(_jobs()[name])
    assert "libllvm19" in text and "bookworm" in text
