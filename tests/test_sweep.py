"""The impairment sweep: one key changed per dataset, everything else (poses, seeds) the same."""

from __future__ import annotations

import json

import numpy as np
import pytest

from checkerpose.eval.config import ConfigError, load
from checkerpose.eval.items import find_items
from checkerpose.eval.sweep import set_key, sweep, sweep_figure, write_sweep_csv


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    config = load("dataset", "small").replace_count(3)
    out = tmp_path_factory.mktemp("sweep")
    points = sweep(config, "sensor.blur_sigma_px", [0.7, 3.5], out, detectors=["classic"], estimators=["perspective"])
    return config, out, points


def test_only_the_swept_key_changes(swept):
    _, out, _ = swept
    folders = sorted(p for p in out.iterdir() if p.is_dir())
    assert [f.name for f in folders] == ["00_0.7", "01_3.5"]
    truths = [[json.loads((f / f"{i.name}.json").read_text()) for i in find_items(f)] for f in folders]
    for a, b in zip(*truths, strict=True):  # the same poses, the same seeds
        assert a["R"] == b["R"] and a["t"] == b["t"] and a["seed"] == b["seed"]
        assert (a["sensor"]["blur_sigma_px"], b["sensor"]["blur_sigma_px"]) == (0.7, 3.5)


def test_points_are_the_runs_summaries_with_intervals(swept):
    _, _, points = swept
    assert {(p.value, p.subset) for p in points} >= {("0.7", "all"), ("3.5", "all"), ("0.7", "outer4")}
    for p in points:
        assert p.n == 3 and p.detector == "classic" and p.estimator == "perspective"
        if p.ok >= 2:
            assert p.low_rot_err_deg <= p.mean_rot_err_deg <= p.high_rot_err_deg
        assert p.mean_crlb_rot_deg > 0


def test_a_blur_that_spreads_each_edge_over_7_px_costs_corner_accuracy(swept):
    _, _, points = swept
    rms = {p.value: p.corner_rms_px for p in points if p.subset == "all"}
    assert rms["3.5"] > rms["0.7"]


def test_csv_and_figure(swept, tmp_path):
    _, _, points = swept
    path = tmp_path / "sweep.csv"
    write_sweep_csv(points, path)
    lines = path.read_text().splitlines()
    assert lines[0].startswith("key,value,detector") and len(lines) == len(points) + 1
    with pytest.raises(FileExistsError):
        write_sweep_csv(points, path)
    svg = sweep_figure(points, "all")
    assert svg.lstrip().startswith("<?xml") and "sensor.blur_sigma_px" in svg
    with pytest.raises(ValueError, match="subset 'nine'"):
        sweep_figure(points, "nine")


def test_bad_values_are_refused_before_rendering(tmp_path):
    config = load("dataset", "small")
    with pytest.raises(ConfigError, match="sweep value -1"):
        sweep(config, "sensor.blur_sigma_px", [1.0, -1], tmp_path / "x")
    assert not (tmp_path / "x").exists()
    with pytest.raises(ConfigError, match=r"section\.name"):
        set_key(config.raw, "sensor..bits", 8)
    with pytest.raises(ConfigError, match="at least one value"):
        sweep(config, "sensor.bits", [], tmp_path / "y")


def test_set_key_copies():
    raw = {"sensor": {"bits": 8}}
    changed = set_key(raw, "sensor.bits", 12)
    assert raw == {"sensor": {"bits": 8}} and changed == {"sensor": {"bits": 12}}
    assert np.isclose(set_key(raw, "camera.focal_mm", 6.5)["camera"]["focal_mm"], 6.5)


def test_a_mean_over_survivors_is_marked_on_the_figure():
    from checkerpose.eval.sweep import SweepPoint

    def point(value, ok):
        return SweepPoint(
            "sensor.jpeg_quality",
            value,
            "classic",
            "perspective",
            "all",
            8,
            ok,
            0.01,
            0.008,
            0.012,
            0.005,
            0.1,
            1 - ok / 8,
            0.02,
        )

    svg = sweep_figure([point("90", 8), point("10", 3)], "all")
    assert "5/8 failed" in svg and "0/8 failed" not in svg


def test_the_sweep_command(tmp_path):
    from click.testing import CliRunner

    from checkerpose.eval.cli import main

    out = tmp_path / "s"

    def sweep(values: str, *extra: str):
        return CliRunner().invoke(
            main,
            [
                "sweep",
                "--preset",
                "small",
                "--count",
                "2",
                "--key",
                "sensor.jpeg_quality",
                "--values",
                values,
                "--detector",
                "classic",
                "--estimator",
                "perspective",
                "--out",
                str(out),
                *extra,
            ],
        )

    result = sweep("[90, 10")
    assert result.exit_code == 2 and "expected a TOML array" in result.output
    result = sweep("[90, 10]")  # JPEG needs 8 bits: small has bits = 8
    assert result.exit_code == 0, result.output
    assert "sensor.jpeg_quality = 90: classic + perspective" in result.output
    assert (out / "sweep.csv").exists() and (out / "sweep.svg").read_text().lstrip().startswith("<?xml")
    again = sweep("[90, 10]")
    assert again.exit_code == 1 and "exist" in again.output  # the CSV and SVG are not overwritten without --force
    bad = sweep("[90, 101]", "--force")
    assert bad.exit_code == 2 and "101" in bad.output and "jpeg_quality" in bad.output


def test_the_csv_reads_back_and_is_checked(swept, tmp_path):
    from checkerpose.eval.sweep import read_sweep_csv

    _, _, points = swept
    path = tmp_path / "sweep.csv"
    write_sweep_csv(points, path)
    assert read_sweep_csv(path) == points
    lines = path.read_text().splitlines()
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join([lines[0], lines[1].replace(",3,", ",three,", 1)]) + "\n")
    with pytest.raises(ValueError, match=r"bad\.csv, line 2, column n: expected a finite number"):
        read_sweep_csv(bad)
    bad.write_text("key,value\n")
    with pytest.raises(ValueError, match="expected the header key,value,detector"):
        read_sweep_csv(bad)


def test_the_report_shows_the_sweep(swept, tmp_path):
    from checkerpose.eval.report import build_report
    from checkerpose.eval.results import write_results
    from checkerpose.eval.run import run

    _, out, points = swept
    folder = sorted(p for p in out.iterdir() if p.is_dir())[0]
    results = tmp_path / "results.csv"
    write_results(run(find_items(folder), ["classic"], ["perspective"]), results)
    write_sweep_csv(points, tmp_path / "sweep.csv")
    html = build_report(results, sweeps=[tmp_path / "sweep.csv"])
    section = html[html.index('id="impairments"') : html.index('id="paper"')]
    assert section.count("<svg") == 2 and "sensor.blur_sigma_px" in section and "<?xml" not in section
