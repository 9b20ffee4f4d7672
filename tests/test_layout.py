"""The house rules: imports run one way, and a non-editable install imports every subpackage."""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"checkerpose": "core", "render": "render", "detect": "detect", "estimate": "estimate", "eval": "eval"}
ALLOWED = {  # stage → stages it may import
    "core": set(),
    "render": {"core"},
    "detect": {"core"},
    "estimate": {"core"},
    "eval": {"core", "render", "detect", "estimate"},
}


def _stage_of(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "checkerpose":
        return None
    return parts[1] if len(parts) > 1 and parts[1] in ALLOWED and parts[1] != "core" else "core"


@pytest.mark.parametrize("folder", sorted(FOLDERS))
def test_imports_run_one_way(folder):
    stage = FOLDERS[folder]
    for path in (ROOT / folder).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            for name in names:
                imported = _stage_of(name)
                if imported is None or imported == stage:
                    continue
                # "checkerpose.rotations" etc. are the core; a stage name after checkerpose. is that stage
                assert imported in ALLOWED[stage], f"{path.relative_to(ROOT)} imports {name} ({stage} → {imported})"


#: eval modules that read and write files only: they import no stage, so that reading results, a manifest or
#: a truth file loads no detector, estimator or renderer.
STAGE_FREE = (
    "eval/results.py",
    "eval/report.py",
    "eval/verdict.py",
    "eval/compare.py",
    "eval/report_items.py",
    "eval/figures.py",
    "eval/report_files.py",
    "eval/bootstrap.py",
    "eval/manifest.py",
    "eval/items.py",
    "eval/tables.py",
)
#: What importing them must not load (cv2 only lazily, for the report's thumbnails and reading an image).
NOT_LOADED = ("checkerpose.detect", "checkerpose.estimate", "checkerpose.render", "mitsuba", "drjit", "numba", "cv2")


def _imported_modules(path: Path) -> list[str]:
    names = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
    return names


@pytest.mark.parametrize("module", STAGE_FREE)
def test_the_readers_and_the_report_import_no_stage(module):
    stages = {name for name in _imported_modules(ROOT / module) if _stage_of(name) in ("render", "detect", "estimate")}
    assert not stages, f"{module} imports {sorted(stages)}"


@pytest.mark.parametrize(
    "module", [f"checkerpose.{Path(path).with_suffix('').as_posix().replace('/', '.')}" for path in STAGE_FREE]
)
def test_importing_a_reader_or_the_report_loads_no_stage_and_no_heavy_library(module):
    code = (
        f"import sys, {module}; "
        f"print('\\n'.join(sorted(m for m in sys.modules if m.split('.')[0] in {NOT_LOADED!r} "
        f"or m.startswith({NOT_LOADED!r}))))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == [], f"import {module} loads {done.stdout.split()}"


#: A command-line option inside a string: ``--force``, ``--out`` (not ``k--``, a matplotlib line style).
OPTION = re.compile(r"(?<![\w-])--[a-z][a-z-]*")


def _docstrings(tree: ast.AST) -> set[int]:
    return {
        id(node.body[0].value)
        for node in ast.walk(tree)
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
        and node.body
        and isinstance(node.body[0], ast.Expr)
        and isinstance(node.body[0].value, ast.Constant)
    }


@pytest.mark.parametrize("folder", ["checkerpose", "render", "detect", "estimate", "eval"])
def test_the_library_names_no_command_line_option(folder):
    """Only the CLI speaks of options; the library's messages and the report's templates name its arguments
    (checkerpose.io.WordedError)."""
    assert folder != "eval" or any((ROOT / folder).rglob("*.j2")), "expected the report's templates in eval/"
    found = []
    for path in sorted((ROOT / folder).rglob("*.py")):
        if path.relative_to(ROOT).as_posix() == "eval/cli.py":
            continue
        tree = ast.parse(path.read_text())
        docstrings = _docstrings(tree)
        found += [
            f"{path.relative_to(ROOT)}:{node.lineno}: {node.value!r:.80}"
            for node in ast.walk(tree)
            if isinstance(node, ast.Constant)
            and isinstance(node.value, str)
            and id(node) not in docstrings
            and OPTION.search(node.value)
        ]
    for path in sorted((ROOT / folder).rglob("*.j2")):  # the report's page is the library's words too
        found += [
            f"{path.relative_to(ROOT)}:{number}: {line.strip():.80}"
            for number, line in enumerate(path.read_text().splitlines(), start=1)
            if OPTION.search(line)
        ]
    assert not found, "\n".join(found)


def test_non_editable_install_imports_every_subpackage(tmp_path):
    # build from a copy, so that no build/ folder is left in (or reused from) the checkout
    source = tmp_path / "source"
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(".venv", ".git", "build", "*.egg-info", "__pycache__"))
    target = tmp_path / "site"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--quiet",
            "--no-deps",
            "--no-build-isolation",
            "--target",
            str(target),
            str(source),
        ],
        check=True,
        capture_output=True,
        env={
            **os.environ,
            "CHECKERPOSE_NO_KERNEL_CACHE": "1",
        },  # the imports need no compiled kernels (test_first_call)
    )
    code = (
        "import checkerpose, checkerpose.render, checkerpose.detect, checkerpose.estimate, checkerpose.eval, "
        "checkerpose.eval.cli, checkerpose.estimate.perspective; import sys; "
        "paths = [m.__file__ for n, m in sys.modules.items() if n.startswith('checkerpose')]; "
        f"assert all(p.startswith({str(target)!r}) for p in paths), paths; "
        "from checkerpose.eval.config import load; print(load('montecarlo', 'horn1999').name)"
    )
    env = {**os.environ, "PYTHONPATH": str(target)}
    result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "horn1999"
