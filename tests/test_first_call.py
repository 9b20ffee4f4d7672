"""The first call in a fresh environment compiles only what it runs, once, and a cached kernel is not recompiled;
a wheel ships the kernels compiled, and an environment it is installed into loads them without compiling.

Each process of the first test starts with its own numba cache directory (``NUMBA_CACHE_DIR``), as an
install whose caches miss does; the second builds a wheel with the project's build step and installs it
into a new virtual environment (numba's default cache location: beside the installed sources). What is
compiled is read from numba's dispatchers (their signatures and cache statistics), not timed.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import setuptools

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))  # the wheel build and venv helpers

from bench_first_call import build_wheel, fresh_environment, install_in_new_venv  # bench/ is a folder of scripts

# A fresh process: one `perspective` call on an exact 3 × 3 grid seen from 600 mm, then, per cached kernel of
# checkerpose.estimate (every module's, named "module.function") that holds compiled code, its signature count
# and numba's cache misses / hits (a miss compiles, a hit loads from the cache directory).
_FIRST_CALL = """
import json
import numpy as np
from checkerpose import Camera, Pose
from checkerpose.estimate import perspective
from checkerpose.estimate._warm_up import cached_kernels
from checkerpose.projection import project
camera = Camera(fx=800.0, fy=800.0, cx=320.0, cy=240.0, width=640, height=480)
pose = Pose(np.eye(3), np.array([10.0, -5.0, 600.0]))
grid = np.array([[x, y] for y in (-40.0, 0.0, 40.0) for x in (-40.0, 0.0, 40.0)])
assert perspective(grid, project(grid, pose, camera), camera)
print(json.dumps({
    name.removeprefix("checkerpose.estimate."):
    [len(kernel.signatures), sum(kernel.stats.cache_misses.values()), sum(kernel.stats.cache_hits.values())]
    for name, kernel in cached_kernels().items() if kernel.signatures
}))
"""

#: What a single `perspective` call runs (estimate/_kernels.py): the projective start (the partitioned
#: least squares of N > 4 points), Levenberg–Marquardt, and the check of the candidates.
PERSPECTIVE_ENTRY_KERNELS = {
    "_kernels.projective_kernel",
    "_kernels.perspective_kernel",
    "_kernels.check_candidates_kernel",
}
#: Kernels a single `perspective` call must not compile: the batches' parallel loops and Church's method.
NOT_PERSPECTIVE = {
    "_kernels.projective_batch_kernel",
    "_kernels.perspective_batch_kernel",
    "_church_kernels.church_kernel",
    "_p3p_kernels.p3p_leg_lengths_kernel",
    "_p3p_kernels.p3p_leg_lengths_batch_kernel",
}


def _first_call(cache_dir) -> dict[str, list[int]]:
    environment = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir)}
    done = subprocess.run(
        [sys.executable, "-c", _FIRST_CALL], env=environment, capture_output=True, text=True, check=True
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_perspective_compiles_only_its_kernels_once_and_then_loads_them_from_the_cache(tmp_path):
    fresh = _first_call(tmp_path)
    assert PERSPECTIVE_ENTRY_KERNELS <= fresh.keys()
    assert not NOT_PERSPECTIVE & fresh.keys(), "a single call compiled a batch or Church kernel"
    for name in PERSPECTIVE_ENTRY_KERNELS:
        signatures, misses, hits = fresh[name]
        assert (signatures, misses, hits) == (1, 1, 0), f"{name}: one signature compiled, nothing cached yet"
    again = _first_call(tmp_path)  # a second fresh process, the same cache directory: an installed environment
    for name in PERSPECTIVE_ENTRY_KERNELS:
        signatures, misses, hits = again[name]
        assert (signatures, misses, hits) == (1, 0, 1), f"{name}: loaded from the cache, not recompiled"


# In the new environment: where checkerpose was imported from, then the warm-up's calls (every estimator
# with a compiled kernel) and, per kernel of the package, what it compiled and loaded, its cache index and
# the kernels its code calls (compiled into it, so loaded with it: no signature of their own here).
_FROM_THE_WHEEL = """
import json
import checkerpose
from checkerpose.estimate import _warm_up
_warm_up.warm_up()
print(json.dumps({"package": checkerpose.__file__, "kernels": _warm_up.kernel_report()}))
"""


def test_a_wheel_ships_every_kernel_compiled_and_an_install_loads_them_without_compiling(tmp_path):
    """The project's build step (``pip wheel``) on a copy of the sources; the wheel installed into a new
    virtual environment; there, every estimator's first call loads its kernels from the wheel's caches."""
    wheel = build_wheel(tmp_path)
    with zipfile.ZipFile(wheel) as archive:
        shipped = {name for name in archive.namelist() if name.endswith((".nbi", ".nbc"))}
    assert shipped, "the wheel has no numba cache"
    assert all(name.startswith("checkerpose/estimate/__pycache__/") for name in shipped)

    python = install_in_new_venv(wheel, tmp_path / "venv")
    # -P: not the working directory (a checkout) first on the path, but the installed package
    done = subprocess.run(
        [python, "-P", "-c", _FROM_THE_WHEEL], env=fresh_environment(), capture_output=True, text=True, check=True
    )
    found = json.loads(done.stdout.strip().splitlines()[-1])
    installed = Path(found["package"]).resolve().parent
    assert installed.is_relative_to((tmp_path / "venv").resolve()), f"checkerpose imported from {installed}"
    kernels = found["kernels"]
    assert {f"checkerpose.estimate.{name}" for name in PERSPECTIVE_ENTRY_KERNELS} <= kernels.keys()

    called = {name for name, entry in kernels.items() if entry["signatures"]}  # by the warm-up's calls
    assert called, "the warm-up called no kernel"
    compiled = called | {callee for name in called for callee in kernels[name]["calls"]}  # into the callers
    for name in compiled:  # each one's index is the wheel's, installed beside the sources
        assert kernels[name]["index"], f"{name}: no cache index in the wheel"
        index = Path(kernels[name]["index"]).resolve()
        assert f"checkerpose/estimate/__pycache__/{index.name}" in shipped, name
        assert index.is_relative_to(installed / "estimate")
    on_disk = {
        path.name for path in (installed / "estimate" / "__pycache__").iterdir() if path.suffix in (".nbi", ".nbc")
    }
    assert on_disk == {Path(name).name for name in shipped}, "the first calls wrote numba caches of their own"
    for name in called:
        entry = kernels[name]
        assert (entry["misses"], entry["hits"]) == (0, entry["signatures"]), f"{name} compiled: {entry}"


def _build_hook(monkeypatch):
    """setup.py as a module, its ``setup()`` call a no-op."""
    monkeypatch.setattr(setuptools, "setup", lambda **_: None)
    spec = importlib.util.spec_from_file_location("checkerpose_setup", Path(__file__).resolve().parents[1] / "setup.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("failure", ["a stale cache that cannot be removed", "the warm-up cannot start"])
def test_the_build_hook_never_fails_the_build(tmp_path, monkeypatch, capsys, failure):
    """Any error in the warm-up step (not only OSError or a timeout): one line, no caches, no exception."""
    hook = _build_hook(monkeypatch)
    cache = tmp_path / hook.ESTIMATE_PACKAGE / "__pycache__"
    cache.mkdir(parents=True)
    (cache / "stale.nbi").write_bytes(b"")

    def refuse(*_, **__):
        raise PermissionError("refused") if failure.startswith("a stale") else RuntimeError("no interpreter")

    if failure.startswith("a stale"):
        monkeypatch.setattr(Path, "unlink", refuse)
    else:
        monkeypatch.setattr(subprocess, "run", refuse)
    assert hook.compile_kernels(tmp_path) == []
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("checkerpose: building without precompiled numba kernels")
    assert ("PermissionError" if failure.startswith("a stale") else "RuntimeError") in lines[0]
