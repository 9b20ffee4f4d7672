"""First call of each estimator in a fresh environment: a new process, its numba cache empty or from a wheel.

Each entry point runs in its own interpreter, in two environments (interleaved, entry point by entry point):

* **empty numba cache** — this environment with ``NUMBA_CACHE_DIR`` a new empty folder: the call compiles
  every kernel it needs. What a first call costs where no kernel could be precompiled: the wheel's
  caches missed (another CPU model, numba or Python version, a read-only site-packages, a user's
  ``NUMBA_CACHE_DIR``), or an editable install before ``make install``'s warm-up.
* **installed from a wheel built here** — the project's build step (``pip wheel``: setup.py's
  ``build_py`` compiles the kernels into the wheel) on a copy of the sources, the wheel installed with
  ``--no-deps`` into a new virtual environment that finds its dependencies in this one's site-packages
  (a ``.pth``), ``NUMBA_CACHE_DIR`` unset: what a first call costs after ``pip install`` of the wheel
  (or ``pip install .``) on the machine that built it. The column also says how many kernels that
  process compiled (numba's cache misses: 0 when every kernel loaded from the wheel).

Run with ``make bench`` (or ``python bench/bench_first_call.py [--repeats N]``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import sysconfig
import tempfile
import time
import tomllib
from pathlib import Path

from _machine import load_average, machine

ENTRY_POINTS = ("perspective", "projective", "church", "perspective_batch", "projective_batch")
#: The checkout: what the wheel is built from.
ROOT = Path(__file__).resolve().parents[1]

# One entry point's first call on the horn1999 view, timed (imports excluded), then how many kernels the
# process compiled (numba's cache misses over checkerpose.estimate's cached kernels).
_ONE_CALL = """
import json, time, numpy as np
from checkerpose.eval.config import load
from checkerpose.projection import project
from checkerpose.estimate import ESTIMATORS, perspective_batch, projective_batch
from checkerpose.estimate._warm_up import kernel_report
scenario = load("montecarlo", "horn1999")
obj = np.column_stack([scenario.object_points, np.zeros(len(scenario.object_points))])
img = project(obj, scenario.pose, scenario.camera)
name = {name!r}
start = time.perf_counter()
batches = {{"perspective_batch": perspective_batch, "projective_batch": projective_batch}}
if name in batches:
    batches[name](obj, img[None], scenario.camera)
elif name == "church":
    ESTIMATORS[name](obj[:3], img[:3], scenario.camera)
else:
    ESTIMATORS[name](obj, img, scenario.camera)
seconds = time.perf_counter() - start
print(json.dumps([seconds, sum(entry["misses"] for entry in kernel_report().values())]))
"""


def fresh_environment(**variables: str) -> dict[str, str]:
    """This process's environment without ``NUMBA_CACHE_DIR`` and ``PYTHONPATH`` (a new interpreter finds
    what its own site-packages holds), plus ``variables``."""
    return {name: value for name, value in os.environ.items() if name not in ("NUMBA_CACHE_DIR", "PYTHONPATH")} | (
        variables
    )


def copy_sources(destination: Path) -> Path:
    """Copy what the build needs (pyproject.toml, setup.py, the readme, the packages' folders) into
    ``destination``, without any ``__pycache__`` (no numba cache of the checkout's); returns it."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    folders = set(project["tool"]["setuptools"]["package-dir"].values())
    for name in ("pyproject.toml", "setup.py", project["project"]["readme"]):
        shutil.copy2(ROOT / name, destination / name)
    for folder in folders:
        shutil.copytree(ROOT / folder, destination / folder, ignore=shutil.ignore_patterns("__pycache__"))
    return destination


def build_wheel(workdir: Path) -> Path:
    """The project's build step on a copy of the sources in ``workdir``: ``pip wheel --no-deps``, without
    build isolation (this environment's setuptools and numba, the runtime's). Returns the wheel."""
    sources = copy_sources(Path(tempfile.mkdtemp(prefix="sources-", dir=workdir)))
    wheels = workdir / "wheels"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", "-w", wheels, sources],
        env=fresh_environment(),
        check=True,
        capture_output=True,
    )
    (wheel,) = wheels.glob("checkerpose-*.whl")
    return wheel


def install_in_new_venv(wheel: Path, venv: Path) -> Path:
    """A new virtual environment at ``venv`` with ``wheel`` installed (``--no-deps``) and this environment's
    site-packages appended to its path for the dependencies (a ``.pth``; that folder's own ``.pth`` files,
    an editable checkerpose among them, are not run). Returns its python."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", venv], check=True)
    python = venv / "bin" / "python"
    site = subprocess.run(
        [python, "-P", "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    dependencies = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    Path(site, "checkerpose-dependencies.pth").write_text("".join(f"{path}\n" for path in sorted(dependencies)))
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", python, "install", "--quiet", "--no-deps", wheel],
        env=fresh_environment(),
        check=True,
        capture_output=True,
    )
    return python


def first_call(name: str, python: str | Path = sys.executable, cache_dir: str | None = None) -> tuple[float, int]:
    """(Seconds of ``name``'s first call in a new interpreter ``python``, the kernels it compiled).

    ``cache_dir``: numba's cache folder (``NUMBA_CACHE_DIR``), else numba's default (beside the sources).
    ``-P``: the working directory is not on the path, so a checkout's ``checkerpose/`` folder cannot
    shadow the installed package.
    """
    variables = {"NUMBA_CACHE_DIR": cache_dir} if cache_dir else {}
    result = subprocess.run(
        [python, "-P", "-c", _ONE_CALL.format(name=name)],
        env=fresh_environment(**variables),
        capture_output=True,
        text=True,
        check=True,
    )
    seconds, compiled = json.loads(result.stdout.strip().splitlines()[-1])
    return seconds, compiled


def empty_cache_first_call(name: str) -> tuple[float, int]:
    """:func:`first_call` in this environment with an empty numba cache (a new folder)."""
    with tempfile.TemporaryDirectory() as cache:
        return first_call(name, cache_dir=cache)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=1, help="first calls per cell (median reported)")
    repeats = parser.parse_args().repeats
    print(f"machine: {machine()}; {load_average()}")
    with tempfile.TemporaryDirectory() as workdir:
        start = time.perf_counter()
        wheel = build_wheel(Path(workdir))
        built = time.perf_counter() - start
        python = install_in_new_venv(wheel, Path(workdir, "venv"))
        print(f"wheel built here in {built:.0f} s (its build step compiled the kernels): {wheel.name}")
        print("| entry point | first call, empty numba cache (s) | first call, installed from a wheel built here (s) |")
        print("|---|---:|---:|")
        for name in ENTRY_POINTS:
            empty, installed = [], []
            for _ in range(repeats):  # interleaved: both columns see the same load
                empty.append(empty_cache_first_call(name))
                installed.append(first_call(name, python))
            compiled = max(count for _, count in installed)
            print(
                f"| {name} | {statistics.median(s for s, _ in empty):.1f} | "
                f"{statistics.median(s for s, _ in installed):.2f} ({compiled} kernels compiled) |"
            )
    print(f"after: {load_average()}")


if __name__ == "__main__":
    main()
