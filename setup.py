"""Build hook: a wheel (``pip wheel .``, ``pip install .``, ``python -m build``) ships the estimators' compiled kernels.

Everything else about the package is declared in pyproject.toml. After setuptools' ``build_py`` has
copied the sources into the build tree, :class:`BuildPyWithKernels` runs the kernels' warm-up
(``python -m checkerpose.estimate._warm_up``) on that tree, so numba writes its cache (``*.nbi``
index, ``*.nbc`` code) into the build tree's ``checkerpose/estimate/__pycache__``, and the wheel
packs the whole build tree. numba keys the cache by the source file's content (numba ≥ 0.68), its
own version, the Python version, the CPU and the signature: a wheel installed with the same numba
on a machine of the same CPU model loads every kernel in milliseconds on its first call; anywhere
else the kernels miss and compile on first use, as without this hook.

The hook never fails a build: when the build environment cannot run the warm-up (a dependency
missing, any error) it prints one line and the wheel ships without caches. Editable installs
(``pip install -e .``) skip it: the Makefile runs the warm-up on the checkout itself.
``CHECKERPOSE_NO_KERNEL_CACHE=1`` skips it too.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

#: Where the kernels' sources sit in the build tree (pyproject.toml maps estimate/ to this package).
ESTIMATE_PACKAGE = Path("checkerpose", "estimate")
#: numba's cache files: the index of each kernel and the compiled code of each signature.
CACHE_SUFFIXES = (".nbi", ".nbc")
#: Seconds the warm-up may take (it needs ~30–60 CPU-s): past this the wheel ships without caches.
WARM_UP_TIMEOUT_S = 900

# Run in the build tree (imported from there, not from the checkout): the warm-up, after a check that
# it imports the build tree's copy of the package.
_WARM_UP = """
import sys
from pathlib import Path
import checkerpose.estimate
where = Path(checkerpose.estimate.__file__).resolve().parent
if where != Path(sys.argv[1]).resolve():
    sys.exit(f"imported checkerpose.estimate from {where}, not from the build tree")
from checkerpose.estimate._warm_up import main
sys.exit(main())
"""


def _cache_files(package_dir: Path) -> list[Path]:
    """numba's cache files in ``package_dir``'s ``__pycache__``."""
    cache = package_dir / "__pycache__"
    return sorted(path for path in cache.glob("*") if path.suffix in CACHE_SUFFIXES) if cache.is_dir() else []


def compile_kernels(build_lib: Path) -> list[Path]:
    """Run the warm-up on the build tree ``build_lib``, so numba's caches land in it; never raises.

    Returns
    -------
    list of Path
        The cache files written (none when the warm-up could not run: then one line says why).
    """
    try:
        return _compile_kernels(build_lib)
    except Exception as error:  # any failure: the wheel ships without caches and the build goes on
        why = f"{type(error).__name__}: {error}"
    try:
        for partial in _cache_files(build_lib / ESTIMATE_PACKAGE):
            partial.unlink()
    except OSError:
        pass  # caches that cannot be removed are a previous build's or partial: numba checks them on load
    _say_without_caches(why)
    return []


def _say_without_caches(why: str) -> None:
    """The one line a build without precompiled kernels prints."""
    print(f"checkerpose: building without precompiled numba kernels (they compile on first use): {why}")


def _compile_kernels(build_lib: Path) -> list[Path]:
    """:func:`compile_kernels`, which may raise."""
    package_dir = build_lib / ESTIMATE_PACKAGE
    for stale in _cache_files(package_dir):  # a previous build's, for other sources or another numba
        stale.unlink()
    environment = {name: value for name, value in os.environ.items() if name != "NUMBA_CACHE_DIR"}
    environment["PYTHONPATH"] = os.pathsep.join(  # pip's isolated build environment lives on PYTHONPATH too
        [str(build_lib.resolve())] + ([environment["PYTHONPATH"]] if environment.get("PYTHONPATH") else [])
    )
    environment["PYTHONDONTWRITEBYTECODE"] = "1"  # no .pyc in the wheel: the installer compiles those
    try:
        done = subprocess.run(
            [sys.executable, "-c", _WARM_UP, str(package_dir.resolve())],
            cwd=build_lib,
            env=environment,
            capture_output=True,
            text=True,
            timeout=WARM_UP_TIMEOUT_S,
        )
    except (OSError, subprocess.TimeoutExpired) as error:
        why = f"{type(error).__name__}: {error}"
    else:
        lines = (done.stderr.strip() or done.stdout.strip() or f"exit status {done.returncode}").splitlines()
        if done.returncode == 0:
            print(done.stdout.strip())
            return _cache_files(package_dir)
        why = lines[-1]
    for partial in _cache_files(package_dir):
        partial.unlink()
    _say_without_caches(why)
    return []


class BuildPyWithKernels(build_py):
    """``build_py``, then the kernels' warm-up on the build tree (not in editable mode)."""

    def run(self) -> None:
        super().run()
        self._kernel_caches: list[Path] = []
        if self.editable_mode or os.environ.get("CHECKERPOSE_NO_KERNEL_CACHE"):
            return
        self._kernel_caches = compile_kernels(Path(self.build_lib))

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        """setuptools' outputs and the cache files written (install records list them)."""
        return super().get_outputs(include_bytecode) + [str(path) for path in getattr(self, "_kernel_caches", [])]


setup(cmdclass={"build_py": BuildPyWithKernels})
