"""The checkerpose command."""

from __future__ import annotations

import json

import pytest
from _helpers import paper_figures
from click.testing import CliRunner

from checkerpose.eval.cli import main
from checkerpose.eval.config import presets
from checkerpose.provenance import provenance


@pytest.mark.parametrize(
    "args",
    [
        ["--help"],
        ["montecarlo", "--help"],
        ["render", "--help"],
        ["generate", "--help"],
        ["run", "--help"],
        ["regress", "--help"],
    ],
)
def test_help_on_every_command(args):
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0 and "Usage:" in result.output


def test_montecarlo_prints_the_table_with_the_papers_figures(tmp_path):
    out = tmp_path / "mc.json"
    result = CliRunner().invoke(main, ["montecarlo", "--trials", "200", "--seed", "1", "--json", str(out)])
    assert result.exit_code == 0, result.output
    document = json.loads(out.read_text())
    assert document["schema"] == "checkerpose.montecarlo/1"
    assert document["trials"] == 200 and document["seed"] == 1
    assert {"4", "3"} <= document["crlb"].keys()
    assert document["versions"] == provenance()  # the one provenance record, with every version it holds
    rows = {r["estimator"]: r for r in document["results"]}
    assert {"projective", "perspective", "church", "cv_ippe"} <= rows.keys()
    for key in (
        "n_points",
        "failures",
        "mean_attitude_error_deg",
        "median_attitude_error_deg",
        "p95_attitude_error_deg",
        "mean_translation_error_mm",
        "efficiency",
        "crlb_mean_attitude_error_deg",
    ):
        assert key in rows["perspective"]
    # the paper's figures, as the preset file states them, beside each of its estimators — and no other
    paper = paper_figures("horn1999")
    assert paper.keys() == {"projective", "perspective", "church"}
    for name, row in rows.items():
        assert row["paper_mean_attitude_error_deg"] == paper.get(name), name
    # the printed table: one line per estimator, its last column the paper's figure, its mean° the JSON's
    table = {
        line.split()[0]: line.split() for line in result.output.splitlines() if line.split() and line.split()[0] in rows
    }
    assert table.keys() == rows.keys()
    for name, cells in table.items():
        assert float(cells[3]) == pytest.approx(rows[name]["mean_attitude_error_deg"], abs=5e-5), name
        if name in paper:
            assert float(cells[-1]) == paper[name], name
        else:
            assert len(cells) == 10, cells  # the paper° column is blank
    crlb4 = document["crlb"]["4"]["mean_attitude_error_deg"]
    assert f"CRLB, 4 points, σ = 0.2 px: mean δθ {crlb4:.4f}°" in result.output


def test_existing_json_is_not_overwritten_without_force(tmp_path):
    out = tmp_path / "mc.json"
    out.write_text("precious")
    result = CliRunner().invoke(main, ["montecarlo", "--trials", "10", "--json", str(out)])
    assert result.exit_code == 1 and result.output == f"Error: {out} exist(s); pass --force to overwrite\n"  # no trial
    assert out.read_text() == "precious"
    result = CliRunner().invoke(
        main, ["montecarlo", "--trials", "10", "--json", str(out), "--force", "--estimator", "perspective"]
    )
    assert result.exit_code == 0 and json.loads(out.read_text())["trials"] == 10
    assert not list(tmp_path.glob(".*.tmp"))


def test_sweep_writes_curves(tmp_path):
    out = tmp_path / "sweep.json"
    result = CliRunner().invoke(
        main,
        [
            "montecarlo",
            "--trials",
            "50",
            "--sweep",
            "distance",
            "--estimator",
            "perspective",
            "--estimator",
            "projective",
            "--json",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    document = json.loads(out.read_text())
    assert document["parameter"] == "distance" and len(document["curve"]) == 5


def test_montecarlo_help_lists_every_subset():
    from checkerpose.subsets import SUBSETS

    result = CliRunner().invoke(main, ["montecarlo", "--help"])
    assert "|".join(SUBSETS) in " ".join(result.output.split()).replace("| ", "|")


@pytest.mark.parametrize(
    "args, message",
    [
        (["--estimator", "nope"], "unknown estimator 'nope'"),
        (["--estimator", "church@all"], "cannot run on subset 'all'"),
        (
            ["--estimator", "perspective@bogus"],
            "expected a subset in ('all', 'visible', 'outer4', 'three'), found 'bogus'",
        ),
        (["--estimator", "ransac@"], "expected a subset after '@' in 'ransac@'"),
        (["--sigma", "-1"], "Invalid value for '--sigma'"),
        (["--trials", "0"], "Invalid value for '--trials'"),
    ],
)
def test_user_mistakes_are_clear_errors_not_tracebacks(args, message):
    result = CliRunner().invoke(main, ["montecarlo", "--trials", "2", *args])
    assert result.exit_code == 2  # usage errors, before the first trial
    assert message in result.output
    assert "Traceback" not in result.output


def test_bad_config_file_names_the_key(tmp_path):
    config = tmp_path / "bad.toml"
    config.write_text("[camera]\nfocal_mm = 18.0\npixel_um = 8.4\nwidth = 10\nheight = 10\nlens = 1\n")
    result = CliRunner().invoke(main, ["montecarlo", "--config", str(config)])
    assert result.exit_code == 1 and "['lens'] in [camera]" in result.output and str(config) in result.output


def test_render_writes_an_item_and_refuses_to_overwrite(tmp_path):
    args = ["render", "--out", str(tmp_path), "--spp", "4", "--noise", "low", "--blur", "1.0", "--seed", "3"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    truth = json.loads((tmp_path / "000000.json").read_text())
    assert truth["pattern"] == [7, 6] and len(truth["corners"]) == 42
    assert truth["width"] == 1280 and truth["K"][0][0] == pytest.approx(18 / 8.4e-3)
    assert (tmp_path / "000000.png").exists() and (tmp_path / "000000.exr").exists()
    again = CliRunner().invoke(main, args)
    assert again.exit_code == 1 and f"{tmp_path / '000000.exr'}, " in again.output
    assert "exist(s); pass --force to overwrite" in again.output and "force=True" not in again.output


@pytest.mark.parametrize(
    "args, message",
    [
        (["--tvec", "0", "0", "-50"], "in front of the camera"),
        (["--spp", "0"], "spp to be a positive integer"),
        (["--blur", "-1"], "blur_sigma_px to be a non-negative"),
        (["--variant", "nope"], "Invalid value for '--variant'"),
    ],
)
def test_render_refuses_bad_input_before_rendering(tmp_path, args, message):
    result = CliRunner().invoke(main, ["render", "--out", str(tmp_path / "out"), *args])
    assert result.exit_code in (1, 2) and message in result.output and "Traceback" not in result.output
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_generate_then_run_from_the_command_line(tmp_path):
    out = tmp_path / "data"
    result = CliRunner().invoke(
        main, ["generate", "--preset", "small", "--count", "2", "--format", "bop", "--out", str(out), "--no-progress"]
    )
    assert result.exit_code == 0, result.output
    assert (out / "manifest.json").exists() and (out / "bop" / "test" / "000000" / "scene_gt.json").exists()
    result = CliRunner().invoke(
        main,
        [
            "run",
            str(out),
            "--out",
            str(tmp_path / "r.csv"),
            "--detector",
            "classic",
            "--estimator",
            "perspective",
            "--no-progress",
        ],
    )
    assert result.exit_code == 0, result.output
    lines = (tmp_path / "r.csv").read_text().splitlines()
    assert lines[0].startswith("item,detector,estimator,subset,n_points,ok,reason,rot_err_deg")
    assert len(lines) == 1 + 2 * 3  # two items × three subsets
    again = CliRunner().invoke(main, ["run", str(out), "--out", str(tmp_path / "r.csv")])
    assert (
        again.exit_code == 1
        and f"{tmp_path / 'r.csv'}, {tmp_path / 'r_corners.csv'} exist(s); pass --force" in again.output
    )
    # the summary: one line per detector × subset × estimator, both items scored on each subset
    table = [line.split() for line in result.output.splitlines()[1:4]]
    assert [cells[:4] for cells in table] == [
        ["classic", subset, "perspective", "2/2"] for subset in ("all", "outer4", "three")
    ]
    assert result.output.splitlines()[-1] == (
        f"wrote {tmp_path / 'r.csv'} and r_corners.csv: 6 rows, 6 ok, 0 failed, from 2 items"
    )


@pytest.mark.parametrize(
    "command, kind", [("montecarlo", "montecarlo"), ("render", "montecarlo"), ("generate", "dataset")]
)
def test_the_preset_choices_are_the_shipped_presets(command, kind):
    (option,) = [p for p in main.commands[command].params if p.name == "preset"]
    assert tuple(option.type.choices) == presets(kind) and presets(kind)


@pytest.mark.parametrize(
    "args, message",
    [
        (["generate", "--out", "X"], "exactly one of CONFIG.toml or --preset"),
        (["generate", "nope.toml", "--out", "X"], "expected a TOML config file"),
        (["run", ".", "--out", "r.csv", "--detector", "nope"], "unknown detector 'nope'"),  # before the folder is read
        (
            ["run", ".", "--out", "r.csv"],
            "expected <id>.json ground-truth files (from checkerpose generate), or pass --camera for photographs",
        ),
        (
            ["run", ".", "--out", "r.csv", "--camera", "cam.json", "--target", "2000", "1999", "1"],
            "--target: expected a board of at most",
        ),
    ],
)
def test_generate_and_run_errors_are_clear(tmp_path, args, message, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "cam.json").write_text('{"K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]], "width": 640, "height": 480}')
    result = CliRunner().invoke(main, args)
    assert result.exit_code in (1, 2) and message in result.output and "Traceback" not in result.output


def test_report_baseline_shows_the_comparison_and_refuses_it_as_the_output(tmp_path):
    from _helpers import synthetic_results

    candidate, _, _ = synthetic_results(tmp_path, seed=1, name="candidate.csv")
    baseline, _, _ = synthetic_results(tmp_path, seed=2, name="baseline.csv")
    out = tmp_path / "report.html"
    result = CliRunner().invoke(main, ["report", str(candidate), "--baseline", str(baseline), "--out", str(out)])
    assert result.exit_code == 0, result.output
    page = out.read_text(encoding="utf-8")
    assert (
        '<section id="comparison">' in page
        and "<code>baseline.csv</code> → candidate <code>candidate.csv</code>" in page
    )
    before = baseline.read_bytes()
    refused = CliRunner().invoke(main, ["report", str(candidate), "--baseline", str(baseline), "--out", str(baseline)])
    assert refused.exit_code == 1 and f"--out {baseline} is one of the report's inputs" in refused.output
    assert "Traceback" not in refused.output and baseline.read_bytes() == before
    missing = CliRunner().invoke(
        main, ["report", str(candidate), "--baseline", str(tmp_path / "no.csv"), "--out", str(out)]
    )
    assert missing.exit_code == 2 and "--baseline" in missing.output  # click: the file does not exist


@pytest.mark.parametrize("option", ["--html", "--summary", "--update-baseline"])
def test_regress_help_names_the_report_options(option):
    result = CliRunner().invoke(main, ["regress", "--help"])
    assert result.exit_code == 0 and option in result.output


def test_report_shows_other_warnings_as_one_line_each_and_silences_missing_glyphs(tmp_path, monkeypatch):
    """Python's warnings from the report's libraries are ``warning: MESSAGE`` lines (no source line), its own
    ReportWarnings as they are, and matplotlib's missing-glyph warning not at all."""
    import warnings

    from _helpers import synthetic_results

    from checkerpose.eval import report as report_module
    from checkerpose.eval.report import ReportWarning

    def write_report(*args, **kwargs):
        warnings.warn("Glyph 127919 (\N{DIRECT HIT}) missing from font(s) DejaVu Sans.", UserWarning, stacklevel=1)
        warnings.warn("overflow encountered in square", RuntimeWarning, stacklevel=1)
        warnings.warn("a multi-line\n   library warning", DeprecationWarning, stacklevel=1)
        warnings.warn("the montecarlo table is left out: reason", ReportWarning, stacklevel=1)

    monkeypatch.setattr(report_module, "write_report", write_report)
    results, _, _ = synthetic_results(tmp_path, seed=1, name="candidate.csv")
    result = CliRunner().invoke(main, ["report", str(results), "--out", str(tmp_path / "r.html")])
    assert result.exit_code == 0, result.output
    assert result.stderr.splitlines() == [
        "warning: overflow encountered in square",
        "warning: a multi-line library warning",
        "warning: the montecarlo table is left out: reason",
    ]


@pytest.mark.parametrize(
    "command",
    [["run", "{p}", "--out", "{p}/r.csv"], ["generate", "--preset", "small", "--out", "{p}/o"], ["regress"]],
)
def test_a_call_timeout_that_is_not_a_finite_number_is_refused_naming_the_option(tmp_path, command):
    arguments = [word.format(p=tmp_path) for word in command]
    result = CliRunner().invoke(main, [*arguments, "--call-timeout", "nan"])
    assert result.exit_code == 2 and "--call-timeout" in result.output and "'nan'" in result.output, result.output
    assert list(tmp_path.iterdir()) == []
