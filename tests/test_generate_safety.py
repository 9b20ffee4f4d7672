"""generate deletes nothing that is not its own, resumes a larger count, its workers die with it, and a config
of the wrong type is a clear error."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from checkerpose.eval.cli import main
from checkerpose.eval.config import load, parse_dataset
from checkerpose.eval.dataset import generate
from checkerpose.io import Argument, ExistingFileError, WordedError, WordedValueError, refuse_existing
from checkerpose.render.sensor import SensorModel


def _tree(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (hidden ones included), by relative path, with its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _item_names(ids, sensor="png") -> set[str]:
    return {f"{i}.{ext}" for i in ids for ext in ("exr", sensor, "json")}


@pytest.fixture(scope="module")
def small():
    return load("dataset", "small").replace_count(2)


def _user_files(folder: Path) -> dict[str, bytes]:
    """A user's own files in ``folder``: some beside the dataset, one in a subfolder, one hidden, one inside bop/."""
    files = {
        "notes.txt": b"my notes",
        "mine/data.bin": b"\x00\x01precious",
        ".draft.tmp": b"hidden draft",
        ".notes.abcd1234.tmp.json": b"looks like a temporary, is not checkerpose's",
        "000099.png": b"not an item of this dataset",
        "bop/mine.txt": b"my own BOP notes",
    }
    for name, content in files.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(content)
    return files


# --- what --force touches -----------------------------------------------------------------------------------
def test_force_removes_only_the_files_the_manifest_lists(small, tmp_path):
    out = tmp_path / "data"
    generate(small, out, export_bop=True)
    user = _user_files(out)
    manifest = json.loads((out / "manifest.json").read_text())
    assert {"bop/test/000000/scene_gt.json", "bop/test/000000/gray/000001.png"} <= set(manifest["files"])
    other = parse_dataset(dict(small.raw, seed=99, count=1))
    with pytest.raises(FileExistsError, match="another config: seed: 7 → 99"):
        generate(other, out)
    generate(other, out, force=True)
    # hand-derived: the user's files, byte for byte, plus the new dataset's one item and its manifest
    after = _tree(out)
    assert {k: after[k] for k in user} == user
    assert set(after) == set(user) | _item_names(["000000"]) | {"manifest.json"}
    assert json.loads((out / "manifest.json").read_text())["seed"] == 99
    assert (out / "mine").is_dir() and (out / "bop").is_dir()  # bop/ holds the user's file: kept


def test_a_manifest_from_before_files_were_recorded_still_owns_its_export(small, tmp_path):
    generate(small, tmp_path, export_bop=True)
    (tmp_path / "failures.json").write_text("{}")
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    del manifest["files"], manifest["sensor_format"]  # as checkerpose 0.1.0 wrote it
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    (tmp_path / "keep.txt").write_text("mine")
    generate(parse_dataset(dict(small.raw, count=1, seed=5)), tmp_path, force=True)
    assert set(_tree(tmp_path)) == {"keep.txt", "manifest.json"} | _item_names(["000000"])
    assert not (tmp_path / "bop").exists()


@pytest.mark.parametrize(
    "content",
    [
        '{"name": "another tool", "items": ["000000"]}',
        '{"schema": "othertool.dataset/1", "items": ["000000"], "config": {}}',
        "this is not JSON {",
        "[1, 2, 3]",
    ],
)
def test_a_manifest_that_is_not_checkerposes_is_refused_even_with_force(small, tmp_path, content):
    out = tmp_path / "theirs"
    out.mkdir()
    (out / "manifest.json").write_text(content)
    (out / "000000.json").write_text('{"their": "data"}')
    before = _tree(out)
    for force in (False, True):  # the library names its arguments, the command its options
        with pytest.raises(
            ExistingFileError,
            match=r"is not a checkerpose dataset manifest .*even with force=True: choose another out_dir$",
        ) as refused:
            generate(small, out, force=force)
        assert refused.value.paths == (out / "manifest.json",) and _tree(out) == before
    result = CliRunner().invoke(main, ["generate", "--preset", "small", "--count", "1", "--out", str(out), "--force"])
    assert result.exit_code == 1 and "not a checkerpose dataset manifest" in result.output
    assert "even with --force: choose another --out\n" in result.output and "force=True" not in result.output
    assert isinstance(result.exception, SystemExit) and _tree(out) == before


def _manifest_document(**change) -> dict:
    """A manifest as generate writes it, by hand, with some keys changed (None: removed)."""
    document = {
        "schema": "checkerpose.dataset/1",
        "name": "mine",
        "config": {"camera": {"width": 64, "height": 48}},
        "config_sha256": "0" * 64,
        "seed": 0,
        "count": 1,
        "items": ["000000"],
        "sensor_format": "png",
        "files": [],
        "versions": {},
    }
    document.update(change)
    return {k: v for k, v in document.items() if v is not None}


@pytest.mark.parametrize(
    "change, key",
    [
        ({"items": ["0001"]}, "'items'"),
        ({"items": "000000"}, "'items'"),
        ({"config": 5}, "'config'"),
        ({"config": {"camera": {"width": "64", "height": 48}}}, "'config.camera.width'"),
        ({"config": {}}, "'config.camera'"),
        ({"sensor_format": "tiff"}, "'sensor_format'"),
        ({"files": ["../outside.txt"]}, "'files[0]'"),
        ({"files": ["/etc/passwd"]}, "'files[0]'"),
        ({"files": ["bop\\000000\\scene_gt.json"]}, "'files[0]'"),
        ({"files": "failures.json"}, "'files'"),
        ({"versions": []}, "'versions'"),
    ],
)
def test_a_damaged_manifest_names_its_key_and_generate_touches_nothing_even_with_force(small, tmp_path, change, key):
    from checkerpose.eval.manifest import ManifestError, read_manifest

    (tmp_path / "manifest.json").write_text(json.dumps(_manifest_document(**change)))
    (tmp_path / "000000.json").write_text('{"their": "data"}')
    with pytest.raises(ManifestError, match=re.escape(key)) as error:
        read_manifest(tmp_path)
    assert not error.value.foreign and str(tmp_path / "manifest.json") in str(error.value)
    before = _tree(tmp_path)
    for force in (False, True):
        with pytest.raises(FileExistsError, match=f"is damaged: key {re.escape(key)}.*touches nothing"):
            generate(small, tmp_path, force=force)
        assert _tree(tmp_path) == before


def test_the_manifest_reader_returns_what_the_file_says(tmp_path):
    from checkerpose.eval.manifest import read_manifest

    assert read_manifest(tmp_path) is None
    document = _manifest_document(items=["000000", "000001"], files=["failures.json"])
    (tmp_path / "manifest.json").write_text(json.dumps(document))
    (tmp_path / "failures.json").write_text('{"000001": "the target is outside the view"}')
    manifest = read_manifest(tmp_path)
    assert (manifest.items, manifest.files, manifest.sensor_format) == (("000000", "000001"), ("failures.json",), "png")
    assert (manifest.width, manifest.height, manifest.name, manifest.files_recorded) == (64, 48, "mine", True)
    assert manifest.failures == {"000001": "the target is outside the view"}
    # as checkerpose 0.1.0 wrote it: no files, the sensor format in the config
    legacy = _manifest_document(
        files=None, sensor_format=None, config={"camera": {"width": 64, "height": 48}, "sensor": {"format": "exr"}}
    )
    (tmp_path / "manifest.json").write_text(json.dumps(legacy))
    manifest = read_manifest(tmp_path)
    assert (manifest.files, manifest.files_recorded, manifest.sensor_format) == ((), False, "exr")


@pytest.mark.parametrize(
    "content, words",
    [
        (b"[1, 2]", "expected a JSON object, found a list"),
        (b'{"schema": "other/1"}', "key 'schema': expected 'checkerpose.dataset/N', found 'other/1'"),
        (b'{"items": []}', "found no schema"),
        (b'{"schema": "checkerpose.dataset/1", "seed": NaN}', "not JSON: expected finite numbers"),
        (b'{"schema": "checkerpose.dataset/1", "name": "\xff"}', "not JSON: expected UTF-8 text"),
        (b"{", "not JSON: Expecting property name"),
    ],
)
def test_a_foreign_manifest_is_told_apart_from_a_damaged_one(tmp_path, content, words):
    from checkerpose.eval.manifest import ManifestError, read_manifest

    (tmp_path / "manifest.json").write_bytes(content)
    with pytest.raises(ManifestError, match=re.escape(words)) as error:
        read_manifest(tmp_path)
    assert error.value.foreign and "is not a checkerpose dataset manifest" in str(error.value)


@pytest.mark.parametrize(
    "relative, why",
    [
        ("", "non-empty"),
        (None, "non-empty"),
        (3, "non-empty"),
        (".", "names the folder itself"),
        ("/etc/passwd", "absolute"),
        ("../x.png", "'..'"),
        ("a/../../x.png", "'..'"),
        ("out/x.png", "symbolic link"),
        ("link.png", "symbolic link"),
    ],
)
def test_path_inside_refuses_what_leaves_the_folder_and_says_why(tmp_path, relative, why):
    from checkerpose.io import path_inside

    folder, outside = tmp_path / "data", tmp_path / "elsewhere"
    folder.mkdir(), outside.mkdir()
    (outside / "x.png").write_bytes(b"not yours")
    (folder / "out").symlink_to(outside)
    (folder / "link.png").symlink_to(outside / "x.png")
    with pytest.raises(ValueError, match=re.escape(why)):
        path_inside(folder, relative)


def test_path_inside_takes_names_below_the_folder_and_a_link_itself_when_asked(tmp_path):
    from checkerpose.io import path_inside

    (tmp_path / "real").mkdir()
    (tmp_path / "via").symlink_to(tmp_path / "real")  # the folder reached through a link: still inside
    (tmp_path / "real" / "link.png").symlink_to("/etc/hostname")
    assert path_inside(tmp_path, "sub/a.png") == tmp_path / "sub" / "a.png"
    assert path_inside(tmp_path / "via", "x.json") == tmp_path / "via" / "x.json"
    assert path_inside(tmp_path / "real", "link.png", follow_last_link=False) == tmp_path / "real" / "link.png"
    with pytest.raises(ValueError, match="symbolic link"):
        path_inside(tmp_path / "real", "link.png")


@pytest.mark.parametrize(
    "content, words",
    [
        (b'{"a": NaN}', "constant NaN"),
        (b"[Infinity]", "constant Infinity"),
        (b'{"a": -Infinity}', "-Infinity"),
        (b'"\xff"', "undecodable bytes"),
        (b"{'a': 1}", "Expecting property name"),
    ],
)
def test_read_json_is_strict_and_names_the_file_and_what_it_is(tmp_path, content, words):
    from checkerpose.io import read_json

    path = tmp_path / "thing.json"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=re.escape(f"cannot read the thing {path}: ") + ".*" + re.escape(words)):
        read_json(path, "the thing")


@pytest.mark.parametrize(
    "value, finite_number, integer",
    [
        (0, True, True),
        (-3, True, True),
        (2.5, True, False),
        (3.0, True, False),  # a float is no integer, even a whole one
        (10**308, True, True),  # 1e308 < the largest float, 1.797…e308
        (10**309, False, True),  # an integer beyond every float (JSON allows one)
        (1e308 * 10, False, False),  # inf, as JSON's 1e400 reads
        (float("nan"), False, False),
        (-float("inf"), False, False),
        (True, False, False),  # a boolean is no number in a file
        ("1", False, False),
        (None, False, False),
        ([1], False, False),
    ],
)
def test_the_value_predicates_take_numbers_but_no_boolean_and_finite_ones_only(value, finite_number, integer):
    from checkerpose.io import is_finite_number, is_integer

    assert is_finite_number(value) is finite_number
    assert is_integer(value) is integer


def test_json_kind_names_each_json_value_in_words():
    from checkerpose.io import json_kind

    assert [json_kind(v) for v in ({}, [], "", True, 1, 1.5, None)] == [
        "an object",
        "a list",
        "a string",
        "a boolean",
        "a number",
        "a number",
        "null",
    ]


def test_read_json_reads_standard_json_and_leaves_a_missing_file_to_the_caller(tmp_path):
    from checkerpose.io import read_json

    (tmp_path / "a.json").write_text('{"x": [1, 2.5, null, "é"]}', encoding="utf-8")
    assert read_json(tmp_path / "a.json", "a") == {"x": [1, 2.5, None, "é"]}
    with pytest.raises(FileNotFoundError):
        read_json(tmp_path / "missing.json", "a")
    with pytest.raises(ValueError, match="cannot read a folder"):
        read_json(tmp_path, "a folder")


def test_refuse_existing_names_the_files_and_force_as_the_library_spells_it_or_as_a_caller_does(tmp_path):
    (tmp_path / "a.json").write_text("mine")
    (tmp_path / "gone.json").symlink_to(tmp_path / "nowhere")  # a dangling link is in the way too
    refuse_existing([tmp_path / "new.json"], force=False)
    refuse_existing([tmp_path / "a.json"], force=True)
    with pytest.raises(ExistingFileError) as refused:
        refuse_existing([tmp_path / "a.json", tmp_path / "new.json", tmp_path / "gone.json"], force=False)
    error = refused.value
    assert isinstance(error, FileExistsError) and error.paths == (tmp_path / "a.json", tmp_path / "gone.json")
    assert str(error) == f"{tmp_path / 'a.json'}, {tmp_path / 'gone.json'} exist(s); pass force=True to overwrite"
    assert (
        error.worded({"force": "--force"})
        == f"{tmp_path / 'a.json'}, {tmp_path / 'gone.json'} exist(s); pass --force to overwrite"
    )


def test_a_worded_error_names_each_argument_as_the_library_or_as_the_caller_spells_it():
    import pickle

    error = WordedValueError(
        "rerun with ",
        Argument("workers", 1),
        " or write to ",
        Argument("out_dir"),
        " or ",
        Argument("junit", words="the JUnit file"),
    )
    assert isinstance(error, ValueError) and isinstance(error, WordedError)
    assert str(error) == "rerun with workers=1 or write to out_dir or the JUnit file"
    assert (
        error.worded({"workers": "--workers", "junit": "--junit"})
        == "rerun with --workers 1 or write to out_dir or --junit"
    )  # an argument the caller has no option for: as is
    assert str(pickle.loads(pickle.dumps(error))) == str(error)  # crosses a process boundary intact


def test_a_non_empty_folder_without_manifest_takes_the_dataset_beside_its_files_only_with_force(small, tmp_path):
    out = tmp_path / "mixed"
    out.mkdir()
    user = _user_files(out)
    with pytest.raises(ExistingFileError, match="not empty and has no checkerpose manifest; pass force=True to write"):
        generate(small, out)
    refused = CliRunner().invoke(main, ["generate", "--preset", "small", "--count", "2", "--out", str(out)])
    assert (
        refused.exit_code == 1 and "not empty and has no checkerpose manifest; pass --force to write" in refused.output
    )
    assert _tree(out) == user
    assert generate(small, out, force=True) == {}
    after = _tree(out)
    assert {k: after[k] for k in user} == user
    assert set(after) == set(user) | _item_names(["000000", "000001"]) | {"manifest.json"}
    # the dataset is checkerpose's now: another config with --force removes its files, never the user's
    generate(parse_dataset(dict(small.raw, seed=3, count=1)), out, force=True)
    assert set(_tree(out)) == set(user) | _item_names(["000000"]) | {"manifest.json"}


def test_a_file_where_the_dataset_folder_goes_is_refused(small, tmp_path):
    (tmp_path / "a_file").write_text("mine")
    with pytest.raises(
        ExistingFileError, match=re.escape(f"expected out_dir to be a folder, found a file: {tmp_path / 'a_file'}")
    ):
        generate(small, tmp_path / "a_file", force=True)
    assert (tmp_path / "a_file").read_text() == "mine"


def test_a_users_file_where_an_item_goes_is_never_overwritten(small, tmp_path):
    out = tmp_path / "collide"
    out.mkdir()
    (out / "000001.png").write_bytes(b"my photo")
    for force in (False, True):
        with pytest.raises(FileExistsError):
            generate(small, out, force=force)
    assert _tree(out) == {"000001.png": b"my photo"}
    # … nor one at the name of an item a larger count would add
    generate(small.replace_count(1), tmp_path / "grow")
    (tmp_path / "grow" / "000001.json").write_text('{"mine": 1}')
    with pytest.raises(FileExistsError, match=r"did not write where it would write its own: 000001\.json"):
        generate(small, tmp_path / "grow", force=True)
    assert (tmp_path / "grow" / "000001.json").read_text() == '{"mine": 1}'


# --- resume -------------------------------------------------------------------------------------------------
def test_a_larger_count_resumes_and_adds_items(tmp_path):
    out, whole = tmp_path / "grown", tmp_path / "whole"
    runner = CliRunner()
    base = ["generate", "--preset", "small", "--no-progress", "--out"]
    assert runner.invoke(main, base + [str(out), "--count", "2"]).exit_code == 0
    first = {p.name: p.stat().st_mtime_ns for p in out.glob("00000[01].*")}
    result = runner.invoke(main, base + [str(out), "--count", "3"])
    assert result.exit_code == 0, result.output
    assert "3 of 3 items" in result.output
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("00000[01].*")} == first  # not rendered again
    assert runner.invoke(main, base + [str(whole), "--count", "3"]).exit_code == 0
    grown, reference = _tree(out), _tree(whole)
    assert {k: v for k, v in grown.items() if k != "manifest.json"} == {
        k: v for k, v in reference.items() if k != "manifest.json"
    }
    manifest = json.loads(grown["manifest.json"])
    expected = load("dataset", "small").replace_count(3)
    assert manifest["count"] == 3 and manifest["items"] == ["000000", "000001", "000002"]
    assert manifest["config_sha256"] == expected.digest == json.loads(reference["manifest.json"])["config_sha256"]


def test_horn1999_resumes_a_larger_count_beside_the_users_files(tmp_path):
    horn = load("dataset", "horn1999").replace_count(1)
    (tmp_path / "README.txt").write_text("my shoot")
    generate(horn, tmp_path, force=True)
    first = (tmp_path / "000000.png").stat().st_mtime_ns
    generate(horn.replace_count(2), tmp_path)  # no --force needed to add items
    assert (tmp_path / "000000.png").stat().st_mtime_ns == first
    assert set(_tree(tmp_path)) == {"README.txt", "manifest.json"} | _item_names(["000000", "000001"])
    assert json.loads((tmp_path / "manifest.json").read_text())["items"] == ["000000", "000001"]
    assert (tmp_path / "README.txt").read_text() == "my shoot"


@pytest.mark.parametrize(
    "change, reason",
    [
        ({"count": 1}, "2 items, this one asks for 1"),
        ({"seed": 8}, "seed: 7 → 8"),
        ({"sensor": {"noise": "high", "blur_sigma_px": 1.0, "bits": 8}}, r"\[sensor\].noise: 'low' → 'high'"),
        ({"render": {"spp": 4}}, r"\[render\].spp: 16 → 4"),
    ],
)
def test_a_smaller_count_or_other_settings_is_another_config(small, tmp_path_factory, change, reason):
    out = tmp_path_factory.mktemp("made")
    generate(small, out)
    before = _tree(out)
    other = parse_dataset({**json.loads(json.dumps(small.raw)), **change})
    with pytest.raises(FileExistsError, match="another config: " + reason):
        generate(other, out)
    assert _tree(out) == before


def test_force_with_a_smaller_count_leaves_an_accurate_manifest(small, tmp_path):
    generate(small, tmp_path)
    generate(small.replace_count(1), tmp_path, force=True)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["count"] == 1 and manifest["items"] == ["000000"] and manifest["files"] == []
    assert set(_tree(tmp_path)) == _item_names(["000000"]) | {"manifest.json"}


# --- workers exit with the parent ---------------------------------------------------------------------------
def _children(pid: int) -> list[int]:
    children = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            children += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return children


def _start_time(pid: int) -> str | None:
    """The process's start time (field 22 of /proc/PID/stat), None when it is gone or a zombie."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return None if fields[0] in ("Z", "X") else fields[19]


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
def test_workers_exit_when_the_parent_is_killed(tmp_path):
    out = tmp_path / "orphans"
    command = [
        sys.executable,
        "-m",
        "checkerpose.eval.cli",
        "generate",
        "--preset",
        "small",
        "--count",
        "400",
        "--workers",
        "2",
        "--out",
        str(out),
        "--no-progress",
    ]
    parent = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers: dict[int, str] = {}
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not (len(list(out.glob("0*.json"))) >= 2 and len(workers) >= 2):
            workers.update({c: _start_time(c) for c in _children(parent.pid) if _start_time(c)})
            time.sleep(0.05)
        assert len(workers) >= 2 and parent.poll() is None, "the workers never started rendering"
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        deadline = time.time() + 10
        while time.time() < deadline and any(_start_time(w) == start for w, start in workers.items()):
            time.sleep(0.05)
        alive = [w for w, start in workers.items() if _start_time(w) == start]
        assert not alive, f"workers {alive} outlived their parent"
        assert len(list(out.glob("0*.json"))) < 400
    finally:
        for w, start in workers.items():
            if _start_time(w) == start:
                os.kill(w, signal.SIGKILL)
        if parent.poll() is None:
            parent.kill()


# --- config errors ------------------------------------------------------------------------------------------
BAD_VALUES = [
    # (section, key, value, what the message must say it expected)
    ("", "name", 5, "a string"),
    ("", "description", ["x"], "a string"),
    ("", "count", "4", "an integer"),
    ("", "count", 2.5, "an integer"),
    ("", "seed", "7", "an integer"),
    ("", "seed", True, "an integer"),
    ("", "camera", 5, "a table"),
    ("", "render", "fast", "a table"),
    ("camera", "focal_mm", "6", "a finite number"),
    ("camera", "focal_mm", float("nan"), "a finite number"),
    ("camera", "pixel_um", [7.5], "a finite number"),
    ("camera", "width", "640", "an integer"),
    ("camera", "width", 640.0, "an integer"),
    ("camera", "height", True, "an integer"),
    ("camera", "principal_point", [1], "two finite numbers"),
    ("camera", "principal_point", ["a", "b"], "two finite"),
    ("camera", "principal_point", 320.0, "two finite numbers"),
    ("target", "squares_x", "9", "an integer"),
    ("target", "squares_y", 8.0, "an integer"),
    ("target", "square_mm", "20", "a finite number"),
    ("target", "margin_mm", [20], "a finite number"),
    ("poses", "list", [], "a non-empty array"),
    ("poses", "list", "poses.csv", "a non-empty array"),
    ("poses", "distance_mm", "far", "[min, max]"),
    ("poses", "tilt_deg", [10, 20, 30], "[min, max]"),
    ("poses", "roll_deg", {"min": 0}, "[min, max]"),
    ("poses", "azimuth_deg", [0, "x"], "[min, max]"),
    ("poses", "offset_fraction", True, "[min, max]"),
    ("render", "spp", "16", "an integer"),
    ("render", "spp", 16.5, "an integer"),
    ("render", "lighting", 5, "a string"),
    ("render", "sampler", True, "a string"),
    ("render", "rfilter", [], "a string"),
    ("render", "black", "0.05", "a finite number"),
    ("render", "white", float("inf"), "a finite number"),
    ("render", "background", "x", "a finite number"),
    ("render", "environment", [1.0], "a finite number"),
    ("render", "crop", "no", "true or false"),
    ("render", "crop", 1, "true or false"),
    ("render", "aperture_radius_mm", "0", "a finite number"),
    ("sensor", "noise", 1, "a string"),
    ("sensor", "blur_sigma_px", "1", "a finite number"),
    ("sensor", "bits", "8", "an integer"),
    ("sensor", "bits", 8.0, "an integer"),
    ("sensor", "exposure", "x", "a finite number"),
    ("sensor", "exposure", [1.0], "a finite number"),
    ("sensor", "format", 1, "a string"),
]


def _toml(value) -> str:
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + "}"
    if isinstance(value, float) and not np.isfinite(value):
        return "nan" if np.isnan(value) else "inf"
    return json.dumps(value)  # JSON strings, numbers, booleans and arrays of them are TOML too


def _with(raw: dict, section: str, key: str, value) -> dict:
    """A copy of ``raw`` with ``[section].key = value`` (the pose list replaces the ranges)."""
    raw = json.loads(json.dumps(raw))
    if key == "list":
        raw["poses"] = {"list": value}
    elif section:
        raw.setdefault(section, {})[key] = value
    else:
        raw[key] = value
    return raw


@pytest.mark.parametrize(
    "section, key, value, expected", BAD_VALUES, ids=[f"{s}.{k}={v!r}" for s, k, v, _ in BAD_VALUES]
)
def test_a_value_of_the_wrong_type_names_the_key_what_was_expected_and_what_was_found(
    small, tmp_path, section, key, value, expected
):
    raw = _with(small.raw, section, key, value)
    name = f"[{section}].{key}" if section else key
    for base in (raw, _with(load("dataset", "horn1999").raw, section, key, value)):
        with pytest.raises(ValueError) as error:
            parse_dataset(base)
        message = str(error.value)
        assert f"expected {name} to be" in message and expected in message and f"found {value!r}" in message
    # the command line: the same message, exit status 1 like every other bad input, no traceback, no folder
    lines = [f"{k} = {_toml(v)}" for k, v in raw.items() if not isinstance(v, dict)]
    lines += [
        f"[{s}]\n" + "\n".join(f"{k} = {_toml(v)}" for k, v in t.items()) for s, t in raw.items() if isinstance(t, dict)
    ]
    (tmp_path / "bad.toml").write_text("\n".join(lines) + "\n")
    result = CliRunner().invoke(main, ["generate", str(tmp_path / "bad.toml"), "--out", str(tmp_path / "out")])
    assert result.exit_code == 1 and isinstance(result.exception, SystemExit), result.output
    assert f"Error: {tmp_path / 'bad.toml'}: expected {name} to be" in result.output, result.output  # names the file
    assert "Traceback" not in result.output
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "entry, found",
    [
        ({"rvec": [0, 0], "tvec": [0, 0, 700]}, "[poses].list[0].rvec to be 3 finite numbers"),
        ({"rvec": [0, 0, 0], "tvec": [0, 0, "a"]}, "[poses].list[0].tvec to be 3 finite numbers"),
        ({"rvec": [0, 0, 0]}, "[poses].list[0] to be a table with exactly rvec and tvec"),
        (1, "[poses].list[0] to be a table"),
    ],
)
def test_a_bad_pose_list_entry_names_it(small, entry, found):
    raw = dict(json.loads(json.dumps(small.raw)), poses={"list": [entry]})
    with pytest.raises(ValueError, match=re.escape(found)):
        parse_dataset(raw)


@pytest.mark.parametrize("sigma", [1e6, 48.5, float("inf"), -1.0])
def test_a_blur_far_beyond_any_lens_is_refused_before_rendering(small, tmp_path, sigma):
    raw = json.loads(json.dumps(small.raw))
    raw["sensor"]["blur_sigma_px"] = sigma
    # small is 640 × 480: the bound is a tenth of 480 px, 48 px
    with pytest.raises(ValueError, match="blur_sigma_px"):
        parse_dataset(raw)
    if sigma == 1e6:
        with pytest.raises(ValueError, match="≤ 48 px"):
            parse_dataset(raw)


def test_the_blur_bound_names_the_argument_and_the_command_its_option(tmp_path):
    # horn1999 is 1280 × 1024: the bound is a tenth of 1024 px
    expected = (
        "expected blur_sigma_px (σ of the PSF, {}) ≤ 102.4 px (0.1 of the shorter side of the 1280×1024 "
        "image; a wider PSF leaves no board to detect), found 1e+06"
    )
    with pytest.raises(ValueError) as error:
        SensorModel(blur_sigma_px=1e6).check_image_size(1280, 1024)
    assert str(error.value) == expected.format("blur")
    result = CliRunner().invoke(
        main, ["render", "--preset", "horn1999", "--blur", "1e6", "--spp", "1", "--out", str(tmp_path / "r")]
    )
    # a bad option value: exit 2 (render's epilog)
    assert result.exit_code == 2 and expected.format("--blur") in result.output, result.output


def test_the_blur_bound_is_a_tenth_of_the_shorter_side_and_apply_keeps_it():
    image = np.zeros((40, 60))
    SensorModel(blur_sigma_px=4.0).apply(image, 0)  # 0.1 × 40 px: allowed
    with pytest.raises(ValueError, match="≤ 4 px"):
        SensorModel(blur_sigma_px=4.01).apply(image, 0)
    with pytest.raises(ValueError, match="exposure to be a number, found 'x'"):
        SensorModel(exposure="x")


@pytest.mark.parametrize(
    "blur, message",
    [("1e6", "≤ 102.4 px"), ("abc", "blur to be 'none' or a σ in pixels"), ("nan", "non-negative finite")],
)
def test_render_refuses_a_blur_out_of_bounds_before_rendering(tmp_path, blur, message):
    started = time.perf_counter()
    result = CliRunner().invoke(
        main, ["render", "--preset", "horn1999", "--blur", blur, "--spp", "1", "--out", str(tmp_path / "r")]
    )
    assert result.exit_code == 2 and message in result.output and "Traceback" not in result.output
    assert time.perf_counter() - started < 20 and not (tmp_path / "r").exists()


# --- one bad item never stops generate ------------------------------------------------------------------------
def test_a_renderer_error_on_one_item_is_a_recorded_failure_and_the_rest_is_made(small, tmp_path, monkeypatch):
    import checkerpose.eval.dataset as dataset

    real = dataset.photograph

    def photograph_failing_on_item_1(scene, pose, sensor, seed, out_dir, item_id, **kwargs):
        if item_id == "000001":
            raise RuntimeError("simulated Dr.Jit failure")
        return real(scene, pose, sensor, seed, out_dir, item_id, **kwargs)

    monkeypatch.setattr(dataset, "photograph", photograph_failing_on_item_1)
    failures = generate(small, tmp_path)  # one worker: in this process, so the patch applies
    assert set(failures) == {1}
    assert "RuntimeError" in failures[1] and "000001" in failures[1] and "simulated Dr.Jit failure" in failures[1]
    assert (tmp_path / "000000.json").is_file() and not (tmp_path / "000001.json").exists()
    recorded = json.loads((tmp_path / "failures.json").read_text())
    assert set(recorded) == {"000001"}


# --- sizes that would exhaust the machine are refused before anything is built ------------------------------
#: (section, key, value, what the message says): past each bound by the smallest step, and far past it.
TOO_LARGE = [
    ("camera", "width", 16_385, "[camera].width in [1, 16384] px"),
    ("camera", "width", 1_000_000, "[camera].width in [1, 16384] px"),
    ("camera", "height", 16_385, "[camera].height in [1, 16384] px"),
    ("render", "spp", 65_537, "[render].spp in [1, 65536] samples per pixel"),
    ("render", "spp", 100_000_000, "[render].spp in [1, 65536] samples per pixel"),
    ("target", "squares_x", 1001, "[target].squares_x in [2, 1000] squares"),
    ("target", "squares_x", 100_001, "[target].squares_x in [2, 1000] squares"),
    ("target", "squares_y", 100_000, "[target].squares_y in [2, 1000] squares"),
    # and the lower bounds, named the same way
    ("camera", "width", 0, "[camera].width in [1, 16384] px"),
    ("render", "spp", 0, "[render].spp in [1, 65536] samples per pixel"),
    ("target", "squares_y", 1, "[target].squares_y in [2, 1000] squares"),
    ("", "count", 0, "count in [1, 10000000]"),
    ("", "seed", -1, "seed ≥ 0"),
]


@pytest.mark.parametrize("preset", ["small", "horn1999"])
@pytest.mark.parametrize("section, key, value, expected", TOO_LARGE, ids=[f"{k}={v}" for _, k, v, _ in TOO_LARGE])
def test_a_size_beyond_its_bound_is_refused_naming_the_key(preset, section, key, value, expected):
    raw = _with(load("dataset", preset).raw, section, key, value)
    with pytest.raises(ValueError) as error:
        parse_dataset(raw)
    assert f"expected {expected}" in str(error.value) and f"found {value!r}" in str(error.value)


@pytest.mark.parametrize("preset", ["small", "horn1999"])
def test_image_samples_and_texture_totals_are_bounded(preset):
    raw = load("dataset", preset).raw
    # every side within its bound, the total past it: 16384 × 4097 > 2**26 = 16384 × 4096 pixels
    with pytest.raises(ValueError, match=re.escape("width × [camera].height ≤ 67108864 pixels")):
        parse_dataset(_with(_with(raw, "camera", "width", 16_384), "camera", "height", 4097))
    # 1280 × 1024 (horn1999) or 640 × 480 (small) at the largest spp: past 2**34 = 17179869184 samples
    width, height = raw["camera"]["width"], raw["camera"]["height"]
    with pytest.raises(ValueError, match=re.escape(f"found {width} × {height} × 65536 = {width * height * 65536}")):
        parse_dataset(_with(raw, "render", "spp", 65_536))
    # 1000 × 999 squares with a quiet zone of 1 + 1/64 squares: 64 texels a square, 65 in each quiet zone,
    # 1000·64 + 2·65 = 64130 by 999·64 + 2·65 = 64066 texels (hand-derived), past 2**26 in all
    square = raw["target"]["square_mm"]
    board = _with(
        _with(_with(raw, "target", "squares_x", 1000), "target", "squares_y", 999),
        "target",
        "margin_mm",
        square * (1 + 1 / 64),
    )
    with pytest.raises(ValueError, match=re.escape("found 64130 × 64066 = 4108552580")):
        parse_dataset(board)


@pytest.mark.parametrize("preset", ["small", "horn1999"])
def test_samples_in_one_row_are_bounded(preset):
    raw = _with(_with(load("dataset", preset).raw, "camera", "width", 16_384), "camera", "height", 16)
    with pytest.raises(ValueError, match=re.escape("found 16384 × 4097 = 67125248")):  # past 2**26 = 16384 × 4096
        parse_dataset(_with(raw, "render", "spp", 4097))
    assert parse_dataset(_with(raw, "render", "spp", 4096)).render.spp == 4096


@pytest.mark.parametrize("preset", ["small", "horn1999"])
def test_sizes_at_their_bounds_are_accepted(preset):
    raw = load("dataset", preset).raw
    at_bounds = _with(_with(_with(raw, "camera", "width", 16_384), "camera", "height", 4096), "render", "spp", 256)
    config = parse_dataset(at_bounds)  # 2**26 pixels × 256 spp = 2**34 samples: both totals exactly
    assert (config.camera.width, config.camera.height, config.render.spp) == (16_384, 4096, 256)
    board = _with(_with(raw, "target", "squares_x", 1000), "target", "squares_y", 999)
    assert parse_dataset(board).target.squares_x == 1000  # margin = 1 square: 1002 × 1001 texels
    small_image = _with(_with(_with(raw, "camera", "width", 512), "camera", "height", 512), "render", "spp", 65_536)
    assert parse_dataset(small_image).render.spp == 65_536


@pytest.mark.parametrize("preset", ["small", "horn1999"])
def test_generate_refuses_a_huge_image_at_once_with_exit_1(preset, tmp_path):
    raw = _with(load("dataset", preset).raw, "camera", "width", 1_000_000)
    lines = [f"{k} = {_toml(v)}" for k, v in raw.items() if not isinstance(v, dict)]
    lines += [
        f"[{s}]\n" + "\n".join(f"{k} = {_toml(v)}" for k, v in t.items()) for s, t in raw.items() if isinstance(t, dict)
    ]
    (tmp_path / "huge.toml").write_text("\n".join(lines) + "\n")
    started = time.perf_counter()
    result = CliRunner().invoke(main, ["generate", str(tmp_path / "huge.toml"), "--out", str(tmp_path / "out")])
    assert result.exit_code == 1 and "[camera].width" in result.output and "found 1000000" in result.output
    assert time.perf_counter() - started < 10 and not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "spp, code, message",
    [
        ("65537", 2, "Invalid value for '--spp'"),
        ("0", 2, "Invalid value for '--spp'"),
        ("65536", 2, "1280 × 1024 × 65536 = 85899345920"),  # horn1999's camera: past 2**34 samples
    ],
)
def test_render_bounds_spp_before_rendering(tmp_path, spp, code, message):
    started = time.perf_counter()
    result = CliRunner().invoke(main, ["render", "--preset", "horn1999", "--spp", spp, "--out", str(tmp_path / "r")])
    assert result.exit_code == code and message in result.output and "Traceback" not in result.output
    assert time.perf_counter() - started < 10 and not (tmp_path / "r").exists()


def test_a_config_that_is_not_utf8_is_an_error_naming_the_file(tmp_path):
    (tmp_path / "latin1.toml").write_bytes('name = "caméra"\n'.encode("latin-1"))
    with pytest.raises(ValueError, match=re.escape(f"cannot read {tmp_path / 'latin1.toml'}: expected a UTF-8")):
        load("dataset", tmp_path / "latin1.toml")
    result = CliRunner().invoke(main, ["generate", str(tmp_path / "latin1.toml"), "--out", str(tmp_path / "out")])
    assert result.exit_code == 1 and str(tmp_path / "latin1.toml") in result.output and "UTF-8" in result.output


# --- generate's exit status: 1 when not one item could be made, 0 when some were -----------------------------
def _pose_list_config(small, tvecs) -> dict:
    return dict(
        json.loads(json.dumps(small.raw)),
        count=len(tvecs),
        poses={"list": [{"rvec": [0.0, 0.0, 0.0], "tvec": list(t)} for t in tvecs]},
    )


def _write_toml(path: Path, raw: dict) -> None:
    """``raw`` as a TOML file: top-level keys, then one table per section, the pose list inline."""
    path.write_text(
        "\n".join(f"{k} = {_toml(v)}" for k, v in raw.items() if not isinstance(v, dict))
        + "\n"
        + "\n".join(
            f"[{s}]\n" + "\n".join(f"{k} = {_toml(v)}" for k, v in t.items())
            for s, t in raw.items()
            if isinstance(t, dict) and s != "poses"
        )
        + "\n[poses]\nlist = ["
        + ", ".join(_toml(e) for e in raw["poses"]["list"])
        + "]\n"
    )


def test_generate_exits_1_when_every_item_failed_with_the_reasons(small, tmp_path):
    behind = _pose_list_config(small, [(0.0, 0.0, -500.0), (0.0, 0.0, -700.0)])  # the target behind the camera
    _write_toml(tmp_path / "behind.toml", behind)
    result = CliRunner().invoke(main, ["generate", str(tmp_path / "behind.toml"), "--out", str(tmp_path / "out")])
    assert result.exit_code == 1 and "Traceback" not in result.output, result.output
    assert "no item could be made, all 2 failed" in result.output
    recorded = json.loads((tmp_path / "out" / "failures.json").read_text())
    assert set(recorded) == {"000000", "000001"}
    for reason in recorded.values():  # the summary gives each distinct reason with its count
        assert reason in result.output


def test_generate_exits_0_when_some_items_were_made(small, tmp_path):
    partial = _pose_list_config(small, [(0.0, 0.0, -500.0), (0.0, 0.0, 700.0)])  # item 0 behind, item 1 in view
    _write_toml(tmp_path / "partial.toml", partial)
    result = CliRunner().invoke(main, ["generate", str(tmp_path / "partial.toml"), "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert "1 of 2 items; 1 failed (see failures.json)" in result.output
    assert set(json.loads((tmp_path / "out" / "failures.json").read_text())) == {"000000"}
    assert (tmp_path / "out" / "000001.json").is_file()
