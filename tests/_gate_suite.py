"""A tiny regression suite for the gate's tests (``from _gate_suite import ...``): 2 items of 160 × 120 at
4 spp, two scenarios, tolerances of every kind (rtol/atol, a multiple of the spread, both), rendered at 3
seeds in a few seconds."""

from __future__ import annotations

from pathlib import Path

import pytest

#: The suite's file: a tolerance of each shape ({ rtol, atol }, { spread }, all three, { atol, spread }).
TINY_SUITE = """\
name = "spread"
spread_seeds = 3
[tolerances]
mean_rot_err_deg = { spread = 3.0 }
p95_rot_err_deg = { rtol = 0.15, atol = 0.004 }
mean_trans_err_mm = { rtol = 0.10, atol = 0.02, spread = 1.0 }
failure_rate = { rtol = 0.0, atol = 0.0 }
corner_rms_px = { atol = 0.002, spread = 2.0 }

[[scenarios]]
name = "all"
subset = "all"

[[scenarios]]
name = "four"
subset = "outer4"

[dataset]
name = "spread"
count = 2
seed = 11

[dataset.camera]
focal_mm = 6.0
pixel_um = 30.0
width = 160
height = 120

[dataset.target]
squares_x = 6
squares_y = 5
square_mm = 25.0
margin_mm = 25.0

[dataset.poses]
distance_mm = [450.0, 550.0]
tilt_deg = [15.0, 35.0]

[dataset.render]
spp = 4

[dataset.sensor]
noise = "low"
blur_sigma_px = 0.8
bits = 8
"""

#: (rtol, atol, multiple of the spread) of each metric, as TINY_SUITE writes them (by hand).
TINY_TOLERANCES = {
    "mean_rot_err_deg": (0.0, 0.0, 3.0),
    "p95_rot_err_deg": (0.15, 0.004, 0.0),
    "mean_trans_err_mm": (0.10, 0.02, 1.0),
    "failure_rate": (0.0, 0.0, 0.0),
    "corner_rms_px": (0.0, 0.002, 2.0),
}
TINY_SCENARIOS = {"all": "all", "four": "outer4"}


def write_tiny_suite(folder: Path) -> Path:
    """The tiny suite's file, ``folder/spread.toml`` (its baseline: ``spread_baseline.json`` beside it)."""
    path = Path(folder) / "spread.toml"
    path.write_text(TINY_SUITE, encoding="utf-8")
    return path


def module_cache(tmp_path_factory):
    """A module's own render cache (``$CHECKERPOSE_CACHE``): its suites are rendered once for the module,
    whichever tests ran before. Use as ``cache = pytest.fixture(autouse=True, scope="module")(module_cache)``."""
    folder = tmp_path_factory.mktemp("cache")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("CHECKERPOSE_CACHE", str(folder))
        yield folder


#: The environment variable naming the file :func:`fails_first_call` creates on its first call.
FAIL_ONCE_VARIABLE = "CHECKERPOSE_TEST_FAIL_ONCE"


def fails_first_call(image, target):
    """A detector (``_gate_suite:fails_first_call``) that reports the board not found on its first call — the
    one that creates the file named by ``$CHECKERPOSE_TEST_FAIL_ONCE`` (any process) — and is the classic
    detector on every other: a detection that fails on one item of the suite."""
    import os

    from checkerpose.detect import Detection, classic

    try:
        with open(os.environ[FAIL_ONCE_VARIABLE], "x"):
            pass
    except FileExistsError:
        return classic(image, target)
    return Detection.not_found(len(target.corners()), "failed on purpose", "fails_first_call")
