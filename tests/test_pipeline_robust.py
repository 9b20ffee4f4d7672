"""A user's pipeline (or plugin) that is broken in the ways a fuzzer found: a module that cannot be imported
(a SyntaxError, an exception or ``sys.exit`` at import), a generate-time pipeline that raised, hung or ended
its process, and a suite pipeline whose file changed after its renders were cached.

References: the module files written here (their SHA-256 by hashlib), the truth files on disk, and the
pipelines' own documented behaviour (an inverted image is full scale minus the rendered one).
"""

from __future__ import annotations

import hashlib
import json
import re
import tomllib
from pathlib import Path
from xml.etree import ElementTree

import cv2
import numpy as np
import pytest

from checkerpose.detect import get_detector
from checkerpose.eval import regress as gate
from checkerpose.eval.config import parse_dataset, parse_suite
from checkerpose.eval.dataset import generate
from checkerpose.eval.items import find_items
from checkerpose.eval.pipeline import load_pipeline
from checkerpose.eval.run import run
from checkerpose.plugins import load_callable

#: A 160 × 120 dataset of 2 items at 2 spp (a 5 × 4 board, 12 inner corners).
DATASET_TOML = """\
name = "robust"
count = 2
seed = 3
[camera]
focal_mm = 6.0
pixel_um = 37.5
width = 160
height = 120
[target]
squares_x = 5
squares_y = 4
square_mm = 30.0
margin_mm = 20.0
[poses]
distance_mm = [320.0, 340.0]
tilt_deg = [10.0, 20.0]
[render]
spp = 2
[sensor]
noise = "low"
bits = 8
"""
DATASET = tomllib.loads(DATASET_TOML)

#: Modules broken at import, and the words their refusal must carry.
BROKEN_MODULES = {
    "robust_syntax": ("def f(image, metadata)\n    return image\n", "SyntaxError"),
    "robust_raises": ('raise RuntimeError("module import failed")\n', "RuntimeError: module import failed"),
    "robust_exits": ("import sys\nsys.exit(5)\n", "SystemExit: 5"),
}

PIPELINES = """\
import os, time
import numpy as np
def raises(image, metadata): raise RuntimeError("my ISP exploded")
def hangs(image, metadata): time.sleep(1000)
def exits(image, metadata): os._exit(0)
def identity(image, metadata): return image
"""


@pytest.fixture
def modules(tmp_path, monkeypatch):
    """A folder on sys.path with the broken modules and ``robust_pipelines``."""
    folder = tmp_path / "modules"
    folder.mkdir()
    for name, (text, _) in BROKEN_MODULES.items():
        (folder / f"{name}.py").write_text(text)
    (folder / "robust_pipelines.py").write_text(PIPELINES)
    monkeypatch.syspath_prepend(str(folder))
    return folder


# --- 4. a module broken at import is a worded usage error --------------------------------------------------


@pytest.mark.parametrize("module", sorted(BROKEN_MODULES))
def test_a_module_broken_at_import_is_a_worded_value_error_for_every_loader(modules, module):
    words = BROKEN_MODULES[module][1]
    with pytest.raises(ValueError, match=rf"cannot import module '{module}'.*{words}"):
        load_callable(f"{module}:f")
    with pytest.raises(ValueError, match=rf"cannot use pipeline '{module}:f': cannot import module.*{words}"):
        load_pipeline(f"{module}:f")
    with pytest.raises(ValueError, match=rf"cannot import module '{module}' for detector.*{words}"):
        get_detector(f"{module}:f")


def test_cli_commands_refuse_a_module_broken_at_import_with_their_usage_codes(modules, tmp_path):
    from click.testing import CliRunner

    from checkerpose.eval.cli import main

    runner = CliRunner()
    (tmp_path / "d.toml").write_text(DATASET_TOML + '[pipeline]\nfunction = "robust_raises:f"\n')
    generated = runner.invoke(main, ["generate", str(tmp_path / "d.toml"), "--out", str(tmp_path / "g")])
    assert generated.exit_code == 1 and "cannot import module 'robust_raises'" in generated.output
    assert "Traceback" not in generated.output and not (tmp_path / "g").exists()
    flag = runner.invoke(
        main, ["generate", str(tmp_path / "d.toml"), "--out", str(tmp_path / "g"), "--pipeline", "robust_exits:f"]
    )
    assert flag.exit_code == 2 and "SystemExit: 5" in flag.output
    junit = tmp_path / "j.xml"
    gated = runner.invoke(main, ["regress", "--pipeline", "robust_syntax:f", "--junit", str(junit)])
    assert gated.exit_code == 2 and "cannot import module 'robust_syntax'" in gated.output
    assert "internal error" not in gated.output
    errors = [case.find("error") for case in ElementTree.parse(junit).getroot().iter("testcase")]
    assert errors and all(e is not None and "SyntaxError" in e.get("message", "") + (e.text or "") for e in errors)


# --- 2, 3, 5: a generate-time pipeline that raised, hung or ended its process -------------------------------


def test_items_whose_generate_pipeline_failed_are_failed_rows_not_scored(modules, tmp_path):
    config = parse_dataset(DATASET | {"pipeline": {"function": "robust_pipelines:raises"}})
    failures = generate(config, tmp_path / "d")
    assert set(failures) == {0, 1} and all("my ISP exploded" in r for r in failures.values())
    assert all((tmp_path / "d" / f"00000{i}.json").exists() for i in range(2))  # the renders are there
    items = find_items(tmp_path / "d")
    assert [item.name for item in items] == ["000000", "000001"]
    for item in items:
        assert "incomplete: the dataset's pipeline robust_pipelines:raises" in item.problem
        assert "did not run on this item" in item.problem and "my ISP exploded" in item.problem
    rows = run(items, ["classic"], ["perspective"])
    assert rows and not any(row["ok"] for row in rows)
    # the manifest lists every item the dataset is to have (their files are checkerpose's), failures.json
    # those that could not be made
    assert json.loads((tmp_path / "d" / "manifest.json").read_text())["items"] == ["000000", "000001"]
    assert sorted(json.loads((tmp_path / "d" / "failures.json").read_text())) == ["000000", "000001"]


def test_an_item_that_failures_json_names_is_never_scored(tmp_path):
    assert generate(parse_dataset(DATASET | {"count": 1}), tmp_path / "d") == {}
    assert not find_items(tmp_path / "d")[0].problem
    (tmp_path / "d" / "failures.json").write_text(json.dumps({"000000": "a renderer failure"}))
    (item,) = find_items(tmp_path / "d")
    assert item.problem == "000000.json: listed in failures.json: not made: a renderer failure"


def test_a_generate_pipeline_that_ends_its_process_fails_each_item_and_generate_goes_on(modules, tmp_path):
    config = parse_dataset(DATASET | {"pipeline": {"function": "robust_pipelines:exits"}})
    for workers in (1, 2):
        failures = generate(config, tmp_path / f"w{workers}", workers=workers)
        assert sorted(failures) == [0, 1]
        assert all(r.startswith("pipeline robust_pipelines:exits ended its worker process") for r in failures.values())
        recorded = json.loads((tmp_path / f"w{workers}" / "failures.json").read_text())
        assert sorted(recorded) == ["000000", "000001"]


def test_a_generate_pipeline_past_its_time_limit_fails_the_item(modules, tmp_path):
    config = parse_dataset(DATASET | {"count": 1, "pipeline": {"function": "robust_pipelines:hangs"}})
    failures = generate(config, tmp_path / "h", call_timeout_s=1.0)
    assert failures == {0: "pipeline robust_pipelines:hangs did not return within 1 s"}
    with pytest.raises(ValueError, match=r"call_timeout_s.*positive"):
        generate(config, tmp_path / "h", call_timeout_s=0.0)


# --- 1, 3, 14: the gate and a scenario's pipeline ------------------------------------------------------------

SUITE_HEAD = """\
name = "robust"
call_timeout_s = 10.0
[tolerances]
failure_rate = { rtol = 0.0, atol = 0.0 }
corner_rms_px = { rtol = 0.10, atol = 0.002 }

[[scenarios]]
name = "isp"
subset = "all"
[scenarios.dataset.pipeline]
function = "FUNCTION"
"""


def _suite(tmp_path: Path, function: str):
    """The suite above (its one scenario's pipeline ``function``) on :data:`DATASET`, and its file."""
    dataset = re.sub(r"^\[", "[dataset.", DATASET_TOML, flags=re.MULTILINE)
    text = SUITE_HEAD.replace("FUNCTION", function) + "\n[dataset]\n" + dataset
    path = tmp_path / "suite.toml"
    path.write_text(text)
    return parse_suite(tomllib.loads(text), str(path), path, "robust"), path


def test_the_gate_renders_again_when_a_scenarios_pipeline_file_changes(modules, tmp_path, monkeypatch):
    monkeypatch.setenv("CHECKERPOSE_CACHE", str(tmp_path / "cache"))
    isp = modules / "robust_isp.py"
    isp.write_text("def f(image, metadata):\n    return image\n")
    suite, _ = _suite(tmp_path, "robust_isp:f")
    dataset = suite.datasets[0][0]
    folder = gate.cached_renders(suite, dataset=dataset)
    plain = cv2.imread(str(folder / "000000.png"), cv2.IMREAD_UNCHANGED)
    isp.write_text("def f(image, metadata):\n    return 255 - image  # now a negative\n")
    with pytest.warns(gate.CacheWarning, match="made with another pipeline"):
        again = gate.cached_renders(suite, dataset=dataset)
    manifest = json.loads((again / "manifest.json").read_text())
    assert manifest["pipeline"]["sha256"] == hashlib.sha256(isp.read_bytes()).hexdigest()
    inverted = cv2.imread(str(again / "000000.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(inverted, 255 - plain)  # made with the new file, not a cached module


def test_a_scenarios_hanging_pipeline_is_stopped_by_the_gates_call_timeout(modules, tmp_path, monkeypatch):
    monkeypatch.setenv("CHECKERPOSE_CACHE", str(tmp_path / "cache"))
    suite, _ = _suite(tmp_path, "robust_pipelines:hangs")
    with pytest.raises(gate.RegressError) as refused:
        gate.measure(suite, "classic", "perspective", call_timeout_s=1.0)
    message = str(refused.value)
    assert "2 of 2 item(s)" in message and "pipeline robust_pipelines:hangs did not return within 1 s" in message
    assert "{" not in message  # worded, not a Python dict


def test_update_baseline_says_nothing_of_replacing_when_the_renders_fail(modules, tmp_path, monkeypatch):
    from click.testing import CliRunner

    from checkerpose.eval.cli import main

    monkeypatch.setenv("CHECKERPOSE_CACHE", str(tmp_path / "cache"))
    _, path = _suite(tmp_path, "robust_pipelines:raises")
    old = tmp_path / "b.json"
    old.write_text(json.dumps({"schema": "checkerpose.baseline/1", "suite": "another", "metrics": {}}))
    before = old.read_bytes()
    result = CliRunner().invoke(main, ["regress", "--suite", str(path), "--baseline", str(old), "--update-baseline"])
    assert result.exit_code == 2, result.output
    assert "replaced" not in result.output and old.read_bytes() == before
    assert "2 of 2 item(s)" in result.output and "my ISP exploded" in result.output and "{0:" not in result.output
