"""eval/config.py: every shipped preset loads, and a bad value of every kind of key is refused with a message
that names the file, the key, what was expected and what was found."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from checkerpose import Target
from checkerpose.eval import config
from checkerpose.eval.config import (
    ConfigError,
    ConfigNotFound,
    DatasetConfig,
    PoseRanges,
    Scenario,
    SuiteConfig,
    Tolerance,
)

MONTECARLO = """\
name = "mine"
[camera]
focal_mm = 18.0
pixel_um = 8.4
width = 1280
height = 1024
[target]
points = [[-84.0, -84.0], [84.0, -84.0], [84.0, 84.0], [-84.0, 84.0]]
[pose]
tilt_deg = 60.0
distance_mm = 1600.0
[noise]
sigma_px = 0.2
[paper]
projective = 4.3
[render]
squares_x = 8
squares_y = 7
square_mm = 28.0
"""

DATASET = """\
name = "mine"
count = 3
seed = 5
[camera]
focal_mm = 6.0
pixel_um = 7.5
width = 640
height = 480
[target]
squares_x = 9
squares_y = 8
square_mm = 20.0
[poses]
distance_mm = [600.0, 800.0]
tilt_deg = 30.0
[render]
spp = 4
crop = true
[sensor]
noise = "low"
blur_sigma_px = 1.0
bits = 8
"""

SUITE = """\
name = "mine"
call_timeout_s = 5.0
[tolerances]
failure_rate = { rtol = 0.0, atol = 0.0 }
[[scenarios]]
name = "four-corners"
subset = "outer4"
[dataset]
count = 2
[dataset.camera]
focal_mm = 6.0
pixel_um = 7.5
width = 640
height = 480
[dataset.target]
squares_x = 9
squares_y = 8
square_mm = 20.0
"""

BASES = {"montecarlo": MONTECARLO, "dataset": DATASET, "suite": SUITE}


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _edit(text: str, old: str, new: str) -> str:
    assert old in text, old  # the edit must hit the line it means to change
    return text.replace(old, new, 1)


# --- the presets --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kind, expected",
    [
        ("montecarlo", ("grid48", "horn1999")),
        ("dataset", ("charuco_partial", "horn1999", "realism", "small")),
        ("suite", ("ci",)),
    ],
)
def test_presets_are_the_toml_files_of_each_kinds_folder_as_a_sorted_tuple(kind, expected):
    folder = Path(config.__file__).parent / config.KINDS[kind][0]
    on_disk = tuple(sorted(p.stem for p in folder.glob("*.toml")))  # the folder listed here, independently
    assert config.presets(kind) == on_disk == expected


def test_every_shipped_preset_loads_into_its_typed_config():
    kinds = {"montecarlo": Scenario, "dataset": DatasetConfig, "suite": SuiteConfig}
    for kind, record in kinds.items():
        for name in config.presets(kind):
            assert isinstance(config.load(kind, name), record), (kind, name)


def test_the_shipped_presets_hold_what_their_files_say():
    horn = config.load("montecarlo", "horn1999")
    assert horn.camera.fx == pytest.approx(18.0 / 8.4e-3) and (horn.camera.width, horn.camera.height) == (1280, 1024)
    assert (horn.tilt_deg, horn.distance_mm, horn.roll_deg, horn.sigma_px) == (60.0, 1600.0, 0.0, 0.2)
    assert horn.paper == {"projective": 4.3, "perspective": 0.18, "church": 0.23}
    assert horn.board == Target(8, 7, 28.0, 28.0)
    small = config.load("dataset", "small")
    assert (small.count, small.seed, small.sensor_format, small.render.spp) == (6, 7, "png", 16)
    assert small.poses == PoseRanges((600.0, 800.0), (20.0, 45.0), (-180.0, 180.0), (-180.0, 180.0), (0.0, 0.2))
    ci = config.load("suite", "ci")
    assert ci.path is None and ci.scenarios == (
        ("paper-4-points", "outer4"),
        ("all-corners", "all"),
        ("lens-distortion", "all"),
        ("bayer-demosaic", "all"),
        ("jpeg-75", "all"),
    )
    assert ci.default_baseline.name == "ci_baseline.json" and ci.default_baseline.is_file()
    assert ci.tolerances == {  # as ci.toml writes them
        "mean_rot_err_deg": Tolerance(spread=3.0),
        "p95_rot_err_deg": Tolerance(spread=3.0),
        "mean_trans_err_mm": Tolerance(spread=3.0),
        "failure_rate": Tolerance(0.0, 0.0, 0.0),
        "corner_rms_px": Tolerance(0.10, 0.002, 0.0),
    }
    assert ci.call_timeout_s == 60.0 and ci.spread_seeds == 3


def test_the_hand_written_configs_load(tmp_path):
    scenario = config.load("montecarlo", _write(tmp_path, MONTECARLO))
    assert scenario.roll_deg == 0.0 and scenario.board.margin_mm == 28.0  # the defaults
    dataset = config.load("dataset", _write(tmp_path, DATASET))
    assert dataset.poses.tilt_deg == (30.0, 30.0) and dataset.poses.roll_deg == (-180.0, 180.0)
    suite = config.load("suite", _write(tmp_path, SUITE))
    assert suite.name == "mine" and suite.path == tmp_path / "bad.toml"
    assert suite.default_baseline == tmp_path / "bad_baseline.json" and suite.dataset.count == 2


# --- one bad value per kind of key: the file, the key, what was expected, what was found ---------------------
BAD = [
    # (kind, line of the base, its replacement, what the message says after "<file>: ")
    ("dataset", "count = 3", 'count = "3"', "expected count to be an integer, found '3' (a string)"),
    ("dataset", "count = 3", "count = 2.0", "expected count to be an integer, found 2.0 (a float)"),
    ("dataset", "count = 3", "count = 0", "expected count in [1, 10000000], found 0"),
    ("dataset", "seed = 5", "seed = -5", "expected seed ≥ 0, found -5"),
    ("dataset", 'name = "mine"', "name = 7", "expected name to be a string, found 7 (an integer)"),
    ("dataset", "focal_mm = 6.0", 'focal_mm = "6"', "expected [camera].focal_mm to be a finite number, found '6'"),
    ("dataset", "focal_mm = 6.0", "focal_mm = nan", "expected [camera].focal_mm to be a finite number, found nan"),
    ("dataset", "focal_mm = 6.0", "focal_mm = 1e5", "expected [camera].focal_mm in [0.001, 10000] mm, found 100000.0"),
    ("dataset", "width = 640", "width = 640.0", "expected [camera].width to be an integer, found 640.0 (a float)"),
    ("dataset", "width = 640", "width = 20000", "expected [camera].width in [1, 16384] px, found 20000"),
    (
        "dataset",
        "height = 480",
        "height = 480\nprincipal_point = [1.0]",
        "expected [camera].principal_point to be [cx, cy], two finite numbers (pixels), found [1.0] (an array)",
    ),
    ("dataset", "height = 480", "height = 480\nlens = 1", "unknown key(s) ['lens'] in [camera]; expected some of"),
    ("dataset", "pixel_um = 7.5\n", "", "missing key [camera].pixel_um"),
    ("dataset", "square_mm = 20.0", "square_mm = [20.0]", "expected [target].square_mm to be a finite number"),
    ("dataset", "squares_x = 9", "squares_x = 1001", "expected [target].squares_x in [2, 1000] squares, found 1001"),
    ("dataset", "crop = true", 'crop = "yes"', "expected [render].crop to be true or false, found 'yes' (a string)"),
    ("dataset", "spp = 4", "spp = 70000", "expected [render].spp in [1, 65536] samples per pixel, found 70000"),
    ("dataset", "spp = 4", 'spp = 4\nsampler = "sobol"', "in [render]: expected sampler in"),
    (
        "dataset",
        "tilt_deg = 30.0",
        'tilt_deg = "steep"',
        "expected [poses].tilt_deg to be a finite number or [min, max] of finite numbers, found 'steep'",
    ),
    (
        "dataset",
        "tilt_deg = 30.0",
        "tilt_deg = [40.0, 30.0]",
        "expected [poses].tilt_deg within [0, 85] with min ≤ max, found [40.0, 30.0]",
    ),
    ("dataset", "tilt_deg = 30.0", "tilt_deg = 30.0\nlist = []", "expected [poses].list to be a non-empty array"),
    (
        "dataset",
        "distance_mm = [600.0, 800.0]\ntilt_deg = 30.0",
        "list = [{rvec = [0.0, 0.0], tvec = [0.0, 0.0, 700.0]}]",
        "expected [poses].list[0].rvec to be 3 finite numbers",
    ),
    (
        "dataset",
        "blur_sigma_px = 1.0",
        'blur_sigma_px = "wide"',
        "expected [sensor].blur_sigma_px to be a finite number (pixels) or \"none\", found 'wide'",
    ),
    ("dataset", 'noise = "low"', 'noise = "loud"', "expected [sensor].noise in ['none', 'low', 'high'], found 'loud'"),
    ("dataset", "bits = 8", 'bits = 8\nformat = "tiff"', "expected [sensor].format in ['png', 'exr'], found 'tiff'"),
    ("dataset", "[target]\nsquares_x = 9\nsquares_y = 8\nsquare_mm = 20.0\n", "", "missing section [target]"),
    ("montecarlo", "tilt_deg = 60.0", "tilt_deg = 120.0", "expected [pose].tilt_deg in [0, 89], found 120.0"),
    ("montecarlo", "sigma_px = 0.2", "sigma_px = 0.0", "expected [noise].sigma_px in [1e-09, 1000], found 0.0"),
    ("montecarlo", "distance_mm = 1600.0\n", "", "missing key [pose].distance_mm"),
    (
        "montecarlo",
        "points = [[-84.0, -84.0], [84.0, -84.0], [84.0, 84.0], [-84.0, 84.0]]",
        "points = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]",
        "expected [target].points to be a list of at least 4 [x, y] pairs of finite numbers (mm)",
    ),
    ("montecarlo", "projective = 4.3", 'projective = "4.3"', "expected [paper].projective to be a finite number"),
    ("montecarlo", "square_mm = 28.0", "square_mm = 28.0\nlens = 1", "unknown key(s) ['lens'] in [render]"),
    ("montecarlo", "width = 1280", "width = 1280.5", "expected [camera].width to be an integer, found 1280.5"),
    ("suite", 'name = "mine"', 'name = "../up"', "expected name to be 1–64 letters, digits, '.', '-' or '_'"),
    ("suite", "call_timeout_s = 5.0", "call_timeout_s = 0", "expected call_timeout_s to be a positive number"),
    (
        "suite",
        'subset = "outer4"',
        'subset = "four"',
        "expected scenarios[0] to have a name (a non-empty string) and a subset (all, visible, outer4, three), found",
    ),
    (
        "suite",
        "failure_rate = { rtol = 0.0, atol = 0.0 }",
        "speed = { rtol = 0.0, atol = 0.0 }",
        "expected tolerance 'speed' to be a metric in",
    ),
    (
        "suite",
        "failure_rate = { rtol = 0.0, atol = 0.0 }",
        "failure_rate = { rtol = -1.0, atol = 0.0 }",
        "expected [tolerances.failure_rate].rtol ≥ 0, found -1.0",
    ),
    (
        "suite",
        "failure_rate = { rtol = 0.0, atol = 0.0 }",
        "failure_rate = { spread = -3.0 }",
        "expected [tolerances.failure_rate].spread ≥ 0, found -3.0",
    ),
    (
        "suite",
        "failure_rate = { rtol = 0.0, atol = 0.0 }",
        "failure_rate = { atol = nan }",
        "expected [tolerances.failure_rate].atol to be a finite number, found nan (a float)",
    ),
    (
        "suite",
        "failure_rate = { rtol = 0.0, atol = 0.0 }",
        "failure_rate = { spread = inf }",
        "expected [tolerances.failure_rate].spread to be a finite number, found inf (a float)",
    ),
    (
        "suite",
        "failure_rate = { rtol = 0.0, atol = 0.0 }",
        "failure_rate = { rtol = 0.0, k = 3.0 }",
        "unknown key(s) ['k'] in [tolerances.failure_rate]; expected some of ['atol', 'rtol', 'spread']",
    ),
    (
        "suite",
        "failure_rate = { rtol = 0.0, atol = 0.0 }",
        "failure_rate = 3.0",
        "expected [tolerances.failure_rate] to be a table, found 3.0 (a float)",
    ),
    (
        "suite",
        "[tolerances]\nfailure_rate = { rtol = 0.0, atol = 0.0 }",
        "tolerances = {}",
        "expected [tolerances] to be a non-empty table of metric = { rtol, atol, spread }",
    ),
    ("suite", "call_timeout_s = 5.0", "spread_seeds = 2", "expected spread_seeds in [3, 20] seeds, found 2"),
    ("suite", "call_timeout_s = 5.0", "spread_seeds = 21", "expected spread_seeds in [3, 20] seeds, found 21"),
    (
        "suite",
        "call_timeout_s = 5.0",
        "spread_seeds = 3.5",
        "expected spread_seeds to be an integer, found 3.5 (a float)",
    ),
    ("suite", "width = 640", 'width = "640"', "expected [dataset.camera].width to be an integer, found '640'"),
    ("suite", "count = 2", "count = 2\ncolour = 1", "unknown key(s) ['colour'] in [dataset]"),
    ("suite", "count = 2", "count = 0", "expected [dataset].count in [1, 10000000], found 0"),
]


@pytest.mark.parametrize(
    "kind, old, new, message", BAD, ids=[f"{k}:{(n.splitlines() or ['removed'])[-1]}" for k, _, n, _ in BAD]
)
def test_a_bad_value_names_the_file_the_key_what_was_expected_and_found(tmp_path, kind, old, new, message):
    path = _write(tmp_path, _edit(BASES[kind], old, new))
    with pytest.raises(ConfigError) as error:
        config.load(kind, path)
    assert str(error.value).startswith(f"{path}: ") and message in str(error.value), str(error.value)


def test_a_section_given_as_a_value_is_refused(tmp_path):
    text = "render = 5\n" + DATASET.replace("[render]\nspp = 4\ncrop = true\n", "")
    with pytest.raises(ConfigError, match=re.escape("expected render to be a table, found 5 (an integer)")):
        config.load("dataset", _write(tmp_path, text))


def test_a_config_that_is_not_a_preset_nor_a_file_says_what_exists(tmp_path):
    with pytest.raises(
        ConfigNotFound,
        match=re.escape(
            "unknown dataset config 'nope.toml': expected a TOML config file or a preset in "
            "['charuco_partial', 'horn1999', 'realism', 'small']"
        ),
    ):
        config.load("dataset", "nope.toml")
    with pytest.raises(ConfigNotFound, match=re.escape("unknown suite 'nightly'")):
        config.load("suite", "nightly")
    with pytest.raises(ValueError, match=re.escape("expected a config kind in ['montecarlo', 'dataset', 'suite']")):
        config.presets("report")


@pytest.mark.parametrize(
    "content, message",
    [
        ('name = "caméra"\n'.encode("latin-1"), "expected a UTF-8 TOML config, found undecodable bytes"),
        (b"name = \n", "cannot parse"),
    ],
)
def test_a_file_that_is_not_utf8_toml_is_named(tmp_path, content, message):
    (tmp_path / "bad.toml").write_bytes(content)
    for kind in config.KINDS:
        with pytest.raises(ConfigError, match=re.escape(message)) as error:
            config.load(kind, tmp_path / "bad.toml")
        assert str(tmp_path / "bad.toml") in str(error.value)


def test_a_preset_is_named_as_such_in_messages():
    raw, source = config.read_toml("dataset", "small")
    assert source == "preset small"
    raw["camera"]["width"] = "640"
    with pytest.raises(ConfigError, match=re.escape("preset small: expected [camera].width to be an integer")):
        config.parse_dataset(raw, source)


# --- conventions decided once ----------------------------------------------------------------------------------
def test_a_board_without_margin_has_a_one_square_quiet_zone_where_target_has_none():
    assert config.board(9, 8, 20.0) == Target(9, 8, 20.0, 20.0)
    assert config.board(9, 8, 20.0, 0.0).margin_mm == 0.0 and Target(9, 8, 20.0).margin_mm == 0.0
    parsed = config.parse_board({"squares_x": 9, "squares_y": 8, "square_mm": 12.5})
    assert parsed.margin_mm == 12.5 * config.DEFAULT_MARGIN_SQUARES == 12.5


def test_the_texture_limit_counts_the_texels_of_the_texture_the_renderer_builds(monkeypatch):
    from checkerpose.render.texture import target_texture

    # a quarter-square quiet zone: 4 texels a square, 9·4 + 2 by 8·4 + 2 texels (hand-derived)
    section = {"squares_x": 9, "squares_y": 8, "square_mm": 20.0, "margin_mm": 5.0}
    texels = target_texture(config.parse_board(section))[0].size
    assert texels == 38 * 34
    monkeypatch.setattr(config, "MAX_TEXELS", texels)
    assert config.parse_board(section).squares_x == 9  # exactly at the limit: accepted
    monkeypatch.setattr(config, "MAX_TEXELS", texels - 1)
    with pytest.raises(ConfigError, match=re.escape(f"found 38 × 34 = {texels}")):
        config.parse_board(section)


def test_the_camera_section_is_parsed_by_one_parser_in_every_kind(tmp_path):
    # the same camera section in a Monte Carlo config and a dataset config: the same camera, the same refusal
    scenario = config.load(
        "montecarlo",
        _write(
            tmp_path,
            MONTECARLO.replace("width = 1280", "width = 640")
            .replace("height = 1024", "height = 480")
            .replace("focal_mm = 18.0", "focal_mm = 6.0")
            .replace("pixel_um = 8.4", "pixel_um = 7.5"),
        ),
    )
    dataset = config.load("dataset", _write(tmp_path, DATASET))
    assert scenario.camera == dataset.camera
    assert dataset.camera.fx == pytest.approx(6.0 / 7.5e-3) and dataset.camera.cx == pytest.approx(319.5)
    for kind in ("montecarlo", "dataset"):
        bad = _edit(BASES[kind], "[camera]\n", "[camera]\nprincipal_point = 320.0\n")
        with pytest.raises(ConfigError, match=re.escape("expected [camera].principal_point to be [cx, cy]")):
            config.load(kind, _write(tmp_path, bad))


def test_pose_ranges_are_parsed_once_into_the_config(tmp_path):
    text = _edit(
        DATASET,
        "distance_mm = [600.0, 800.0]\ntilt_deg = 30.0",
        "distance_mm = 1000.0\ntilt_deg = 30.0\nroll_deg = 0.0\nazimuth_deg = 0.0\noffset_fraction = 0.0",
    )
    parsed = config.load("dataset", _write(tmp_path, text))
    assert parsed.poses == PoseRanges((1000.0, 1000.0), (30.0, 30.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    from checkerpose.eval.sampling import item_pose

    # the draw reads the parsed ranges, not the raw dict: a raw dict changed afterwards changes nothing
    parsed.raw["poses"]["tilt_deg"] = 80.0
    pose = item_pose(parsed, 2)
    c, s = np.cos(np.radians(30.0)), np.sin(np.radians(30.0))
    np.testing.assert_allclose(pose.R, [[1, 0, 0], [0, c, -s], [0, s, c]], atol=1e-12)  # 30° about x, by hand
    np.testing.assert_allclose(pose.t, [0.0, 0.0, 1000.0], atol=1e-9)


def test_a_pose_list_is_parsed_into_poses(tmp_path):
    text = _edit(
        DATASET,
        "distance_mm = [600.0, 800.0]\ntilt_deg = 30.0",
        "list = [{rvec = [0.0, 0.0, 0.0], tvec = [0.0, 0.0, 700.0]}, "
        "{rvec = [0.0, 0.0, 1.5707963267948966], tvec = [10.0, 0.0, 800.0]}]",
    )
    parsed = config.load("dataset", _write(tmp_path, text))
    from checkerpose.eval.sampling import item_pose

    assert len(parsed.poses) == 2
    np.testing.assert_allclose(item_pose(parsed, 2).t, [0.0, 0.0, 700.0])  # item 2 takes entry 2 mod 2
    np.testing.assert_allclose(item_pose(parsed, 1).R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)  # 90° about z


@pytest.mark.parametrize(
    "width, height, spp, message",
    [
        (1280, 1024, 13_108, "found 1280 × 1024 × 13108 = 17180917760"),  # past 2**34 = 17179869184 by hand
        (16_384, 16, 4097, "found 16384 × 4097 = 67125248"),  # one row past 2**26 = 67108864
    ],
)
def test_the_render_size_bound_is_one_function_with_the_callers_names(width, height, spp, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        config.check_render_size(width, height, spp)
    with pytest.raises(ValueError, match=re.escape("expected width × ") + ".*" + re.escape("--spp")):
        config.check_render_size(width, height, spp, names=("width", "height", "--spp"))
    config.check_render_size(1280, 1024, 13_107)  # 1280 · 1024 · 13107 = 17179607040 ≤ 2**34: accepted


@pytest.mark.parametrize(
    "entry, expected",
    [  # a metric's entry as a suite writes it, and its (rtol, atol, spread) worked out by hand
        ("{}", (0.0, 0.0, 3.0)),  # none named: DEFAULT_SPREAD_MULTIPLE spreads
        ("{ rtol = 0.1 }", (0.1, 0.0, 0.0)),  # explicit margins only
        ("{ atol = 0.002 }", (0.0, 0.002, 0.0)),
        ("{ rtol = 0.1, atol = 0.002 }", (0.1, 0.002, 0.0)),
        ("{ spread = 1.5 }", (0.0, 0.0, 1.5)),
        ("{ spread = 0 }", (0.0, 0.0, 0.0)),  # exact
        ("{ rtol = 0.1, atol = 0.002, spread = 2 }", (0.1, 0.002, 2.0)),
    ],
)
def test_each_tolerance_shape_is_parsed_with_the_spread_default_only_where_none_is_named(tmp_path, entry, expected):
    text = _edit(SUITE, "failure_rate = { rtol = 0.0, atol = 0.0 }", f"mean_rot_err_deg = {entry}")
    suite = config.load("suite", _write(tmp_path, text))
    assert suite.tolerances == {"mean_rot_err_deg": Tolerance(*expected)}
    assert config.DEFAULT_SPREAD_MULTIPLE == 3.0 and suite.spread_seeds == 3  # the defaults


@pytest.mark.parametrize(
    "tolerance, baseline, sigma, exact",
    [
        (Tolerance(spread=3.0), 0.2, 0.0, True),  # spreads only, a spread of 0: margin 0
        (Tolerance(rtol=0.5, spread=3.0), 0.0, 0.0, True),  # rtol against a baseline of 0: margin 0 too
        (Tolerance(rtol=0.5, spread=3.0), 0.2, 0.0, False),  # margin 0.1
        (Tolerance(atol=1e-6, spread=3.0), 0.0, 0.0, False),  # margin 1e-6
        (Tolerance(spread=3.0), 0.0, 1e-9, False),  # margin 3e-9
        (Tolerance(0.0, 0.0, 0.0), 0.0, 0.0, False),  # an explicit margin of 0 (ci's failure_rate): deliberate
        (Tolerance(0.0, 0.0, 0.0), 0.0, None, False),
        (Tolerance(spread=3.0), 0.0, None, False),  # the spread unknown: no margin known
    ],
)
def test_a_tolerance_is_exact_where_a_spread_was_asked_for_and_the_margin_is_still_0(tolerance, baseline, sigma, exact):
    assert tolerance.exact_at(baseline, sigma) is exact


def test_a_scenarios_tolerance_replaces_the_suites_entry_whole_and_spread_seeds_is_read(tmp_path):
    text = _edit(SUITE, "failure_rate = { rtol = 0.0, atol = 0.0 }", "corner_rms_px = { atol = 0.002, spread = 2.0 }")
    text = _edit(text, 'subset = "outer4"', 'subset = "outer4"\ntolerances = { corner_rms_px = {} }')
    text = _edit(text, "call_timeout_s = 5.0", "call_timeout_s = 5.0\nspread_seeds = 20")
    text += '[[scenarios]]\nname = "own"\nsubset = "all"\ntolerances = { corner_rms_px = { rtol = 0.5 } }\n'
    suite = config.load("suite", _write(tmp_path, text))
    assert suite.tolerances_of("four-corners") == {"corner_rms_px": Tolerance(0.0, 0.0, 3.0)}  # {}: the default
    assert suite.tolerances_of("own") == {"corner_rms_px": Tolerance(0.5, 0.0, 0.0)}  # no atol, no spread kept
    assert suite.tolerances == {"corner_rms_px": Tolerance(0.0, 0.002, 2.0)} and suite.spread_seeds == 20
    bad = text.replace("{ rtol = 0.5 }", "{ rtol = 0.5, spread = -1 }")
    with pytest.raises(
        ConfigError, match=re.escape("[[scenarios]] own: expected [scenarios.tolerances.corner_rms_px]")
    ):
        config.load("suite", _write(tmp_path, bad))


def test_tolerance_margin_is_rtol_atol_and_k_spreads_and_needs_a_known_spread():
    assert Tolerance(0.1, 0.002, 3.0).margin(0.5, 0.01) == pytest.approx(0.05 + 0.002 + 0.03, abs=1e-15)
    assert Tolerance(0.1, 0.002).margin(0.5, None) == pytest.approx(0.052, abs=1e-15)  # no spread term: unknown is fine
    with pytest.raises(ValueError, match="a tolerance of 3 × spread needs the baseline's seed-to-seed spread"):
        Tolerance(spread=3.0).margin(0.5, None)


def test_a_suite_dataset_is_a_dataset_config_with_its_keys_named_as_the_file_spells_them(tmp_path):
    suite = config.load("suite", _write(tmp_path, SUITE))
    assert suite.dataset.count == 2 and suite.dataset.name == "dataset"  # the dataset defaults
    assert suite.dataset.target == Target(9, 8, 20.0, 20.0)  # the one margin default here too
    assert suite.dataset.poses == PoseRanges()  # no [dataset.poses]: the documented default ranges


def test_the_thin_lens_focus_distance_is_a_render_key():
    raw = dict(config.load("dataset", "small").raw)
    raw["render"] = dict(raw["render"], aperture_radius_mm=1.0, focus_distance_mm=500.0)
    assert config.parse_dataset(raw).render.focus_distance_mm == 500.0
    raw["render"]["focus_distance_mm"] = 0
    with pytest.raises(config.ConfigError, match="expected focus_distance_mm > 0, found 0"):
        config.parse_dataset(raw)


def test_an_absurd_exposure_is_refused_naming_it():
    from checkerpose.render.sensor import SensorModel

    with pytest.raises(ValueError, match=r"expected exposure in \(0, 1e\+06\]"):
        SensorModel(exposure=1e300, full_well_e=20000.0)


@pytest.mark.parametrize(
    "name",
    ["two\nlines", "<img src=x onerror=alert(1)>", "`code`", "a" * 65, "-leading", "with space"],
)
def test_a_scenario_name_is_1_to_64_letters_digits_dots_dashes_or_underscores(name):
    import tomllib

    raw = tomllib.loads(SUITE)
    raw["scenarios"] = [{"name": "fine_1.a-b", "subset": "all"}, {"name": name, "subset": "outer4"}]
    with pytest.raises(ConfigError) as refused:
        config.parse_suite(raw, "s.toml")
    assert str(refused.value) == (
        "s.toml: expected scenarios[1] name to be 1–64 letters, digits, '.', '-' or '_' (starting with a letter "
        f"or digit), found {name!r}"
    )
    raw["scenarios"] = raw["scenarios"][:1] + [{"name": "a" * 64, "subset": "outer4"}]
    assert [n for n, _ in config.parse_suite(raw, "s.toml").scenarios] == ["fine_1.a-b", "a" * 64]
