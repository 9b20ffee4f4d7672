"""Every config checkerpose reads, parsed once into a typed, validated record.

Three kinds, each a TOML file or a shipped preset (the ``.toml`` files of its
folder under ``eval/presets``, found by :func:`presets`):

``montecarlo`` → :class:`Scenario`
    ``[camera] [target] [pose] [noise]``, optional ``[paper]``, ``[render]``
    (the board ``checkerpose render`` photographs) and ``[images]`` (the sensor and the samples per pixel
    of the Monte Carlo on pixels, :class:`ImagesSettings`; needs ``[render]``).
``dataset`` → :class:`DatasetConfig`
    ``[camera] [target]``, optional ``[poses] [occluder] [render] [sensor]`` and the top-level
    ``name``, ``description``, ``count`` and ``seed``.
``suite`` → :class:`SuiteConfig`
    a ``[dataset]`` (a dataset config), ``[[scenarios]]`` (each optionally with a
    ``dataset`` of its own, merged over ``[dataset]``), ``[tolerances]``
    (:class:`Tolerance`), ``call_timeout_s``, ``spread_seeds``.

One schema mechanism checks every section (:class:`Key`: the kind of value a key
takes and its bounds), one parser reads a camera section and one a board, in
whichever kind they appear. Every error is a :class:`ConfigError` (a ValueError)
that names where the config came from (its file, or ``preset NAME``), the key,
what was expected and what was found.

Conventions decided here once:

* The camera section is the stricter of the two that existed (the dataset's):
  unknown keys refused, ``principal_point`` two finite numbers, sides ≤
  :data:`MAX_IMAGE_SIDE_PX` and the image ≤ :data:`MAX_IMAGE_PIXELS`; and the
  Monte Carlo bounds on ``focal_mm`` and ``pixel_um``.
* A config's board has a quiet zone of :data:`DEFAULT_MARGIN_SQUARES` square
  around its outer squares unless ``margin_mm`` says otherwise (:func:`board`);
  :class:`checkerpose.Target` itself defaults to no quiet zone.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.resources
import json
import re
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from checkerpose import Camera, Pose, Target
from checkerpose import distortion as lens
from checkerpose.eval.crlb import MAX_SIGMA_PX, MIN_SIGMA_PX
from checkerpose.io import is_finite_number, is_integer
from checkerpose.render.motion import MAX_EXPOSURE_MS, MAX_SUBFRAMES, MotionBlur
from checkerpose.render.scene import MAX_WAVEFRONT, RenderSettings
from checkerpose.render.sensor import (
    BAYER_PATTERNS,
    DEMOSAIC_METHODS,
    NOISE_LEVELS,
    TONE_CURVES,
    VIGNETTING_MODELS,
    SensorModel,
)
from checkerpose.render.texture import texels_per_square, texture_shape
from checkerpose.rotations import matrix_from_rotation_vector
from checkerpose.subsets import SUBSETS, subset_indices
from checkerpose.target import ARUCO_DICTIONARIES, TARGET_KINDS
from checkerpose.truth import lens_fold_reason

__all__ = [
    "DEFAULT_CALL_TIMEOUT_S",
    "DEFAULT_MARGIN_SQUARES",
    "DEFAULT_SPREAD_MULTIPLE",
    "DEFAULT_SPREAD_SEEDS",
    "KINDS",
    "MAX_COUNT",
    "MAX_IMAGE_PIXELS",
    "MAX_IMAGE_SIDE_PX",
    "MAX_OFFSET_FRACTION",
    "MAX_ROW_SAMPLES",
    "MAX_SAMPLES",
    "MAX_SPP",
    "MAX_SPREAD_SEEDS",
    "MAX_SQUARES",
    "MAX_TEXELS",
    "METRICS",
    "MIN_SPREAD_SEEDS",
    "SENSOR_FORMATS",
    "SUITE_NAME",
    "ConfigError",
    "ConfigNotFound",
    "DatasetConfig",
    "ImagesSettings",
    "Key",
    "OccluderRanges",
    "PoseRanges",
    "Scenario",
    "SuiteConfig",
    "Tolerance",
    "board",
    "check_render_size",
    "lens_camera",
    "load",
    "merge_tables",
    "parse_board",
    "parse_camera",
    "parse_dataset",
    "parse_pipeline",
    "parse_scenario",
    "parse_suite",
    "presets",
    "read_toml",
    "reseeded",
    "seeds_for_spread",
]

#: Upper bounds on what one item may cost, checked before anything is built. A side of 16 384 px and
#: 2**26 pixels (67 Mpx, e.g. 8192 × 8192: more than machine-vision sensors have) bound the film and the
#: sensor image (~40 bytes a pixel at peak: ~2.7 GB); 65 536 samples per pixel is 540× the default 121;
#: 2**34 samples in all (e.g. 1280 × 1024 at 13 000 spp; ~12 min an item on 2 cores, measured at 2.3e7
#: samples/s) bounds the render time, and 2**26 in one row its memory; 1000 squares a side and
#: 2**26 texels (256 MiB of float32, :func:`checkerpose.render.texture.target_texture`) bound the texture.
MAX_IMAGE_SIDE_PX = 16_384
MAX_IMAGE_PIXELS = 2**26
MAX_SPP = 65_536
MAX_SAMPLES = 2**34
#: Samples in one row of pixels: the renderer traces at least a row at once (two of its wavefronts, ~2 GB).
MAX_ROW_SAMPLES = 2 * MAX_WAVEFRONT
MAX_SQUARES = 1000
MAX_TEXELS = 2**26
#: Items one dataset may have.
MAX_COUNT = 10_000_000
#: A board's quiet zone, in squares, when its config gives no ``margin_mm``: one square of white
#: paper around the outer squares, as the shipped boards have (a detector needs the outer squares'
#: edges to end on white). :class:`checkerpose.Target` defaults to 0 (no quiet zone).
DEFAULT_MARGIN_SQUARES = 1.0
#: How a dataset's sensor images may be written.
SENSOR_FORMATS = ("png", "exr")
#: The metrics a suite's ``[tolerances]`` may name (the regression gate's, in its order).
METRICS = ("mean_rot_err_deg", "p95_rot_err_deg", "mean_trans_err_mm", "failure_rate", "corner_rms_px")
#: A suite's name names its render cache folder: letters, digits, ``.``, ``-``, ``_``; no path.
SUITE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
#: Seconds one detector or estimator call may take unless a suite's ``call_timeout_s`` says otherwise.
DEFAULT_CALL_TIMEOUT_S = 60.0
#: The seeds a baseline's seed-to-seed spread is measured at unless a suite's ``spread_seeds`` says otherwise,
#: and the bounds of ``spread_seeds``.
DEFAULT_SPREAD_SEEDS = 3
MIN_SPREAD_SEEDS = 3
MAX_SPREAD_SEEDS = 20
#: A metric's tolerance where its entry names none of ``rtol``, ``atol``, ``spread`` (``metric = {}``): this
#: many of the baseline's seed-to-seed spreads.
DEFAULT_SPREAD_MULTIPLE = 3.0

#: Each kind's preset folder (inside the ``checkerpose.eval`` package) and what its configs are called.
KINDS: dict[str, tuple[str, str]] = {
    "montecarlo": ("presets", "Monte Carlo config"),
    "dataset": ("presets/datasets", "dataset config"),
    "suite": ("presets/suites", "suite"),
}


class ConfigError(ValueError):
    """A config that cannot be used; the message names its file (or preset), the key, what was expected and
    what was found."""


class ConfigNotFound(ConfigError):
    """Neither a preset of the kind nor a file of that name."""


# ----------------------------------------------------------------------------------------------- the schema


def _are_numbers(value: object, n: int) -> bool:
    return isinstance(value, list) and len(value) == n and all(is_finite_number(v) for v in value)


def _is_range(value: object) -> bool:
    return is_finite_number(value) or _are_numbers(value, 2)


@dataclass(frozen=True)
class Key:
    """What one key takes: a kind in words and its test, then optional bounds (inclusive) and their unit.

    ``label`` names the key in messages where the TOML spelling is not ``[section].key`` (``[[scenarios]]``).
    """

    expected: str
    test: Callable[[object], bool]
    low: float | None = None
    high: float | None = None
    unit: str = ""
    label: str = ""

    def within(self, low: float | None = None, high: float | None = None, unit: str = "") -> Key:
        """The same kind, bounded."""
        return dataclasses.replace(self, low=low, high=high, unit=unit)

    def bounds(self) -> str:
        """The bounds in words: ``in [1, 16384] px``, ``≥ 0``, ``≤ 1000 squares``."""
        unit = f" {self.unit}" if self.unit else ""
        if self.low is not None and self.high is not None:
            return f"in [{_number_text(self.low)}, {_number_text(self.high)}]{unit}"
        if self.low is not None:
            return f"≥ {_number_text(self.low)}{unit}"
        return f"≤ {_number_text(self.high)}{unit}"

    def holds(self, value: float) -> bool:
        return (self.low is None or value >= self.low) and (self.high is None or value <= self.high)


def _number_text(value: float) -> str:
    return str(value) if isinstance(value, int) else f"{value:g}"


NUMBER = Key("a finite number", is_finite_number)
INTEGER = Key("an integer", is_integer)
STRING = Key("a string", lambda v: isinstance(v, str))
BOOLEAN = Key("true or false", lambda v: isinstance(v, bool))
TABLE = Key("a table", lambda v: isinstance(v, dict))
RANGE = Key("a finite number or [min, max] of finite numbers", _is_range)
POINT = Key("[cx, cy], two finite numbers (pixels)", lambda v: _are_numbers(v, 2))
POINTS = Key(
    "a list of at least 4 [x, y] pairs of finite numbers (mm)",
    lambda v: isinstance(v, list) and len(v) >= 4 and all(_are_numbers(p, 2) for p in v),
)
POSE_LIST = Key(
    "a non-empty array of {rvec = [3 numbers], tvec = [3 numbers]}", lambda v: isinstance(v, list) and len(v) > 0
)  # the entries are checked one by one
BLUR = Key('a finite number (pixels) or "none"', lambda v: is_finite_number(v) or v == "none")
DISTORTION = Key(
    "an array of finite numbers (the lens's coefficients in OpenCV's order: opencv k1 k2 p1 p2 [k3 [k4 k5 k6 "
    "[s1 s2 s3 s4]]], fisheye k1 k2 k3 k4)",
    lambda v: isinstance(v, list) and all(is_finite_number(c) for c in v),
)
#: ``"module:function"``: a dotted module path, a colon, a dotted attribute path (as
#: :func:`checkerpose.plugins.load_callable` imports it).
PLUGIN_SPEC = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")


PIPELINE = Key(
    "'module:function' (a Python module path, a colon and a function name, e.g. 'my_isp:process')",
    lambda v: isinstance(v, str) and PLUGIN_SPEC.fullmatch(v) is not None,
)


def choice(values: tuple[str, ...]) -> Key:
    """A key that takes one of ``values`` (strings)."""
    return Key(f"one of {list(values)}", lambda v: isinstance(v, str) and v in values)


def _toml_type(value: object) -> str:
    """The TOML name of a value's type, for error messages."""
    for kind, name in (
        (bool, "a boolean"),
        (int, "an integer"),
        (float, "a float"),
        (str, "a string"),
        (list, "an array"),
        (dict, "a table"),
    ):
        if isinstance(value, kind):
            return name
    return type(value).__name__


@dataclass(frozen=True)
class _Where:
    """Where the values being checked come from: the config's source and the sections' prefix.

    ``source`` is the file or ``preset NAME`` ("" for a dict given directly); ``prefix`` is the table the
    config sits in (``dataset.`` inside a suite), so that keys are named as the file spells them.
    """

    source: str = ""
    prefix: str = ""

    def section(self, section: str) -> str:
        """``[camera]``, or ``the top level``."""
        name = (self.prefix + section) if section else self.prefix.rstrip(".")
        return f"[{name}]" if name else "the top level"

    def key(self, section: str, key: str) -> str:
        """``[camera].width``, or ``count`` at the top level."""
        name = (self.prefix + section) if section else self.prefix.rstrip(".")
        return f"[{name}].{key}" if name else key

    def error(self, message: str) -> ConfigError:
        return ConfigError(f"{self.source}: {message}" if self.source else message)

    def build(self, section: str, build: Callable, *args, **kwargs):
        """``build(*args, **kwargs)``; its ValueError names the source, and the section unless it is ""."""
        try:
            return build(*args, **kwargs)
        except ValueError as error:
            raise self.error(f"in {self.section(section)}: {error}" if section else str(error)) from None


def _check(table: object, section: str, schema: dict[str, Key], where: _Where, required: tuple[str, ...] = ()) -> dict:
    """``table`` once every key is known, of its kind and within its bounds, and every ``required`` key given.

    Raises
    ------
    ConfigError
        Naming the key (an unknown key, a value of the wrong kind or out of bounds, a missing key).
    """
    if not isinstance(table, dict):
        raise where.error(f"expected {where.section(section)} to be a table, found {table!r} ({_toml_type(table)})")
    unknown = set(table) - set(schema)
    if unknown:
        raise where.error(
            f"unknown key(s) {sorted(unknown)} in {where.section(section)}; expected some of {sorted(schema)}"
        )
    for key, value in table.items():
        spec = schema[key]
        name = spec.label or where.key(section, key)
        if not spec.test(value):
            raise where.error(f"expected {name} to be {spec.expected}, found {value!r:.200} ({_toml_type(value)})")
        if (spec.low is not None or spec.high is not None) and not spec.holds(value):
            raise where.error(f"expected {name} {spec.bounds()}, found {value!r}")
    for key in required:
        if key not in table:
            raise where.error(f"missing key {where.key(section, key)}")
    return table


def _sections(raw: dict, where: _Where, required: tuple[str, ...]) -> None:
    """Refuse a config without one of the ``required`` sections (the first missing is named)."""
    for section in required:
        if section not in raw:
            raise where.error(f"missing section {where.section(section)}")


def _section(raw: dict, section: str, where: _Where) -> object:
    """``raw[section]``, or a :class:`ConfigError` naming the missing section."""
    _sections(raw, where, (section,))
    return raw[section]


# ----------------------------------------------------------------------------------------------- camera, board, size

#: ``[camera]``, wherever it appears.
CAMERA_KEYS: dict[str, Key] = {
    "focal_mm": NUMBER.within(1e-3, 1e4, "mm"),
    "pixel_um": NUMBER.within(1e-3, 1e3, "µm"),
    "width": INTEGER.within(1, MAX_IMAGE_SIDE_PX, "px"),
    "height": INTEGER.within(1, MAX_IMAGE_SIDE_PX, "px"),
    "principal_point": POINT,
    "distortion": DISTORTION,
    "model": choice(lens.MODELS),
}
#: A board: the dataset's ``[target]``, a Monte Carlo config's ``[render]``. ``kind`` is ``checker`` unless
#: given; a ``charuco`` board needs ``marker_mm`` and ``dictionary`` (a checker takes neither).
BOARD_KEYS: dict[str, Key] = {
    "squares_x": INTEGER.within(2, MAX_SQUARES, "squares"),
    "squares_y": INTEGER.within(2, MAX_SQUARES, "squares"),
    "square_mm": NUMBER,
    "margin_mm": NUMBER,
    "kind": choice(TARGET_KINDS),
    "marker_mm": NUMBER,
    "dictionary": choice(tuple(ARUCO_DICTIONARIES)),
}
#: The keys only a charuco board takes.
CHARUCO_BOARD_KEYS = ("marker_mm", "dictionary")


def parse_camera(table: object, section: str = "camera", where: _Where = _Where()) -> Camera:
    """A camera section: ``focal_mm``, ``pixel_um``, ``width``, ``height`` and optional ``principal_point``.

    Raises
    ------
    ConfigError
        An unknown or missing key, a value of the wrong kind or out of its bounds (:data:`CAMERA_KEYS`), or an
        image of more than :data:`MAX_IMAGE_PIXELS` pixels.
    """
    cam = _check(table, section, CAMERA_KEYS, where, required=("focal_mm", "pixel_um", "width", "height"))
    pixels = cam["width"] * cam["height"]
    if pixels > MAX_IMAGE_PIXELS:
        raise where.error(
            f"expected {where.key(section, 'width')} × {where.key(section, 'height')} ≤ {MAX_IMAGE_PIXELS} pixels "
            f"(e.g. 8192 × 8192), found {cam['width']} × {cam['height']} = {pixels}"
        )
    principal_point = tuple(cam["principal_point"]) if "principal_point" in cam else None
    camera = where.build(
        section, Camera.from_physical, cam["focal_mm"], cam["pixel_um"], cam["width"], cam["height"], principal_point
    )
    if "distortion" not in cam and "model" not in cam:
        return camera
    names = (where.key(section, "distortion"), where.key(section, "model"))
    return where.build("", lens_camera, camera, cam.get("distortion", []), cam.get("model", "opencv"), names)


def lens_camera(
    camera: Camera,
    distortion: Sequence[float],
    model: str = "opencv",
    names: tuple[str, str] = ("distortion", "model"),
) -> Camera:
    """``camera`` with lens distortion, refused unless the lens model can be inverted over the whole image.

    Every pixel of a distorted render is traced through the inverse of the model, and every estimate
    undistorts its image points: a model that folds over, or whose inverse does not converge, somewhere in
    the image is refused here (:func:`checkerpose.truth.lens_fold_reason`, the criterion a truth or camera
    file's lens is held to).

    Parameters
    ----------
    camera : Camera
        The intrinsics; its own distortion, if any, is replaced.
    distortion : sequence of float
        OpenCV's order: ``"opencv"`` k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [τx τy]]]] (4, 5, 8, 12 or 14),
        ``"fisheye"`` k1 k2 k3 k4. Empty (or all zero, ``"opencv"``): no distortion.
    model : {"opencv", "fisheye"}
    names : (str, str)
        What the caller calls ``distortion`` and ``model``, for the messages.

    Raises
    ------
    ValueError
        An unknown model, a number of coefficients the model does not take, a coefficient that is not finite,
        or a distortion not invertible over the image; the message names ``names``, what was expected and what
        was found.
    """
    dist_name, model_name = names
    if not isinstance(model, str) or model not in lens.MODELS:
        raise ValueError(f"expected {model_name} to be one of {list(lens.MODELS)}, found {model!r}")
    values = tuple(distortion)
    if not values and model == "opencv":
        return camera.pinhole
    if not values:
        raise ValueError(
            f"expected {dist_name} to hold the 4 fisheye coefficients (k1 k2 k3 k4) with {model_name} = "
            f"{model!r}, found none"
        )
    try:
        coefficients = lens.coefficients(values, model)
    except ValueError as error:
        raise ValueError(f"{dist_name}: {error}") from None
    distorted = dataclasses.replace(camera, distortion=coefficients, model=model)
    if not distorted.is_distorted:
        return distorted
    w, h = camera.width, camera.height
    reason = lens_fold_reason(distorted)
    if reason:
        raise ValueError(
            f"{dist_name} = {list(coefficients)} ({model_name} {model!r}) cannot be used over the {w}×{h} image "
            f"(each pixel's ray is found by inverting the lens model): {reason}"
        )
    return distorted


def board(
    squares_x: int,
    squares_y: int,
    square_mm: float,
    margin_mm: float | None = None,
    kind: str = "checker",
    marker_mm: float | None = None,
    dictionary: str | None = None,
) -> Target:
    """A config's board: ``margin_mm`` defaults to :data:`DEFAULT_MARGIN_SQUARES` × ``square_mm``; ``kind``,
    ``marker_mm`` and ``dictionary`` as :class:`checkerpose.Target` takes them. A symmetric board (both square
    counts odd, or both even) is taken.

    Raises
    ------
    ValueError
        From :class:`checkerpose.Target` (a size that is not positive, a marker not smaller than a square, …).
    """
    margin = DEFAULT_MARGIN_SQUARES * square_mm if margin_mm is None else margin_mm
    return Target(squares_x, squares_y, square_mm, margin, kind, marker_mm, dictionary)


def _check_board_kind(tgt: dict, section: str, where: _Where) -> None:
    """A charuco board names its ``marker_mm`` and ``dictionary``; a checker names neither."""
    kind = tgt.get("kind", "checker")
    if kind == "charuco":
        for key in CHARUCO_BOARD_KEYS:
            if key not in tgt:
                what = "the side of its ArUco markers, mm" if key == "marker_mm" else "its ArUco dictionary"
                raise where.error(
                    f"missing key {where.key(section, key)} ({what}): expected it with "
                    f"{where.key(section, 'kind')} = 'charuco'"
                )
        return
    given = [key for key in CHARUCO_BOARD_KEYS if key in tgt]
    if given:
        raise where.error(
            f"expected {where.key(section, 'kind')} = 'charuco' with "
            + " and ".join(where.key(section, key) for key in given)
            + f" (only a charuco board has markers), found kind {kind!r}"
        )


def parse_board(table: object, section: str = "target", where: _Where = _Where()) -> Target:
    """A board section: ``squares_x``, ``squares_y``, ``square_mm``, optional ``margin_mm`` (:func:`board`) and
    ``kind`` (``checker``, the default, or ``charuco`` with ``marker_mm`` and ``dictionary``).

    Raises
    ------
    ConfigError
        An unknown or missing key, a value of the wrong kind or out of bounds (:data:`BOARD_KEYS`), a charuco
        board without its marker size or dictionary (or a checker with one), a board
        :class:`~checkerpose.Target` refuses, or one whose texture would exceed :data:`MAX_TEXELS`.
    """
    tgt = _check(table, section, BOARD_KEYS, where, required=("squares_x", "squares_y", "square_mm"))
    _check_board_kind(tgt, section, where)
    target = where.build(
        section,
        board,
        tgt["squares_x"],
        tgt["squares_y"],
        tgt["square_mm"],
        tgt.get("margin_mm"),
        tgt.get("kind", "checker"),
        tgt.get("marker_mm"),
        tgt.get("dictionary"),
    )
    where.build(section, _check_texture, target)
    return target


def _check_texture(target: Target) -> None:
    """Refuse a board whose texture exceeds :data:`MAX_TEXELS`."""
    k = texels_per_square(target)
    rows, cols = texture_shape(target, k)
    if rows * cols > MAX_TEXELS:
        raise ValueError(
            f"expected the board's texture ≤ {MAX_TEXELS} texels, found {cols} × {rows} = {cols * rows} "
            f"(squares_x = {target.squares_x}, squares_y = {target.squares_y} at {k} texels a square, "
            f"margin_mm = {target.margin_mm:g}): use fewer squares or a margin_mm that is a coarser fraction "
            f"of square_mm"
        )


def check_render_size(
    width: int,
    height: int,
    spp: int,
    names: tuple[str, str, str] = ("[camera].width", "[camera].height", "[render].spp"),
    subframes: int = 1,
    subframes_name: str = "[motion].subframes",
) -> None:
    """Refuse a render of more than :data:`MAX_SAMPLES` samples, or :data:`MAX_ROW_SAMPLES` in one row of pixels.

    Parameters
    ----------
    width, height : int
        The image, pixels.
    spp : int
        Samples per pixel.
    names : (str, str, str)
        What the caller calls the three values, for the message.
    subframes : int
        Renders the image is the mean of (motion blur's sub-frames, :class:`~checkerpose.render.motion.MotionBlur`):
        they count together against :data:`MAX_SAMPLES`.
    subframes_name : str
        What the caller calls ``subframes``.

    Raises
    ------
    ValueError
        Naming the values, the bound and the product found.
    """
    w, h, s = names
    samples = width * height * spp * subframes
    if samples > MAX_SAMPLES:
        factors = f"{w} × {h} × {s}" + (f" × {subframes_name}" if subframes > 1 else "")
        values = f"{width} × {height} × {spp}" + (f" × {subframes}" if subframes > 1 else "")
        raise ValueError(
            f"expected {factors} ≤ {MAX_SAMPLES} samples (e.g. 1280 × 1024 at 13 000 spp"
            + ("; each sub-frame is a whole render" if subframes > 1 else "")
            + f"), found {values} = {samples}"
        )
    if width * spp > MAX_ROW_SAMPLES:
        raise ValueError(
            f"expected {w} × {s} ≤ {MAX_ROW_SAMPLES} samples (one row of pixels is traced at once), "
            f"found {width} × {spp} = {width * spp}"
        )


# ----------------------------------------------------------------------------------------------- Monte Carlo


@dataclass(frozen=True)
class Scenario:
    """One Monte Carlo configuration.

    Attributes
    ----------
    name : str
    camera : Camera
    object_points : ndarray, shape (N, 2), mm
    tilt_deg, distance_mm, roll_deg : float
        The pose: roll about the target normal, then tilt about the target x
        axis; the target centre on the optical axis at ``distance_mm``.
    sigma_px : float
        Image noise per coordinate.
    paper : dict of str to float
        The paper's mean attitude errors (deg), by estimator.
    board : Target or None
        The board ``checkerpose render`` photographs (the config's ``[render]``), None without one.
    images : ImagesSettings or None
        The sensor and samples per pixel of the Monte Carlo on pixels (the config's ``[images]``), None without
        one (:attr:`images_settings` then gives the defaults).
    """

    name: str
    camera: Camera
    object_points: NDArray[np.float64]
    tilt_deg: float
    distance_mm: float
    roll_deg: float
    sigma_px: float
    paper: dict[str, float] = field(default_factory=dict)
    board: Target | None = None
    images: ImagesSettings | None = None

    @property
    def images_settings(self) -> ImagesSettings:
        """The config's ``[images]``, or :class:`ImagesSettings`' defaults without one."""
        return ImagesSettings() if self.images is None else self.images

    @property
    def pose(self) -> Pose:
        tilt = matrix_from_rotation_vector([np.radians(self.tilt_deg), 0.0, 0.0])
        roll = matrix_from_rotation_vector([0.0, 0.0, np.radians(self.roll_deg)])
        return Pose(tilt @ roll, [0.0, 0.0, self.distance_mm])

    def subset(self, name: str) -> NDArray[np.intp]:
        """Indices of a point subset (:data:`checkerpose.subsets.SUBSETS`: all, outer4, three)."""
        return subset_indices(self.object_points, name)

    def replace(self, **changes) -> Scenario:
        """A copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "camera": self.camera.to_dict(),
            "object_points": self.object_points.tolist(),
            "tilt_deg": self.tilt_deg,
            "distance_mm": self.distance_mm,
            "roll_deg": self.roll_deg,
            "sigma_px": self.sigma_px,
            "pose": self.pose.to_dict(),
        }


#: The sensor noise levels a Monte Carlo on pixels takes: every named one but ``none`` (no noise, no trials).
IMAGE_NOISE_LEVELS = tuple(level for level in NOISE_LEVELS if NOISE_LEVELS[level][0] is not None)


@dataclass(frozen=True)
class ImagesSettings:
    """The Monte Carlo on pixels' sensor and render (a config's ``[images]``; the defaults are the horn1999
    dataset's sensor and samples per pixel).

    Attributes
    ----------
    noise : {"low", "high"}
        :data:`checkerpose.render.sensor.NOISE_LEVELS`' full well and read noise (``none`` is refused: without
        noise every trial is the same image).
    blur_sigma_px : float
        σ of the Gaussian PSF, pixels (0: none).
    bits : {8, 12, 16}
        The raw image's bit depth.
    spp : int
        Samples per pixel of the one render, in [1, :data:`MAX_SPP`].
    """

    noise: str = "low"
    blur_sigma_px: float = 1.0
    bits: int = 12
    spp: int = RenderSettings.spp

    def __post_init__(self) -> None:
        if self.noise not in IMAGE_NOISE_LEVELS:
            raise ValueError(
                f"expected noise in {list(IMAGE_NOISE_LEVELS)} (a Monte Carlo over the sensor's noise needs noise), "
                f"found {self.noise!r}"
            )
        if isinstance(self.spp, bool) or not is_integer(self.spp) or not 1 <= self.spp <= MAX_SPP:
            raise ValueError(f"expected spp to be an integer in [1, {MAX_SPP}], found {self.spp!r}")
        self.sensor()  # the sensor model's own checks (blur σ ≥ 0 and finite, bits 8, 12 or 16)

    def sensor(self) -> SensorModel:
        """The sensor model: :meth:`~checkerpose.render.sensor.SensorModel.from_names` of these fields."""
        blur = self.blur_sigma_px if self.blur_sigma_px else "none"
        return SensorModel.from_names(self.noise, blur, bits=self.bits)

    def to_dict(self) -> dict:
        return dict(self.__dict__)


SCENARIO_SCHEMA: dict[str, dict[str, Key]] = {
    "": {
        "name": STRING,
        "description": STRING,
        **{s: TABLE for s in ("camera", "target", "pose", "noise", "paper", "render", "images")},
    },
    "target": {"points": POINTS},
    "pose": {
        "tilt_deg": NUMBER.within(0.0, 89.0),
        "distance_mm": NUMBER.within(1e-3, 1e9),
        "roll_deg": NUMBER.within(-360.0, 360.0),
    },
    "noise": {"sigma_px": NUMBER.within(MIN_SIGMA_PX, MAX_SIGMA_PX)},
    "images": {
        "noise": choice(IMAGE_NOISE_LEVELS),
        "blur_sigma_px": NUMBER.within(0.0, unit="px"),
        "bits": Key("one of [8, 12, 16]", lambda v: is_integer(v) and not isinstance(v, bool) and v in (8, 12, 16)),
        "spp": INTEGER.within(1, MAX_SPP, "samples per pixel"),
    },
}


def _images(raw: dict, camera: Camera, where: _Where) -> ImagesSettings | None:
    """``[images]`` (:class:`ImagesSettings`), None without one; it needs a ``[render]`` board to photograph, and
    a PSF and a render the camera's image can take."""
    if "images" not in raw:
        return None
    table = _check(raw["images"], "images", SCENARIO_SCHEMA["images"], where)
    if "render" not in raw:
        raise where.error(
            f"expected a {where.section('render')} section (the board to photograph) with {where.section('images')}, "
            "found none"
        )
    settings = where.build("images", ImagesSettings, **table)
    where.build("images", settings.sensor().check_image_size, camera.width, camera.height)
    names = (where.key("camera", "width"), where.key("camera", "height"), where.key("images", "spp"))
    where.build("", check_render_size, camera.width, camera.height, settings.spp, names)
    return settings


def parse_scenario(raw: dict, source: str = "") -> Scenario:
    """A Monte Carlo :class:`Scenario` from a parsed TOML config; errors name ``source`` and the key.

    ``[paper]`` maps estimator names to the paper's mean attitude errors (finite numbers, degrees);
    ``[render]``, when present, is the board to photograph (:func:`parse_board`); ``[images]``, when present,
    the Monte Carlo on pixels' sensor and samples per pixel (:class:`ImagesSettings`; it needs ``[render]``).
    """
    where = _Where(source)
    _check(raw, "", SCENARIO_SCHEMA[""], where)
    camera = parse_camera(_section(raw, "camera", where), "camera", where)
    target = _check(_section(raw, "target", where), "target", SCENARIO_SCHEMA["target"], where, required=("points",))
    pose = _check(
        _section(raw, "pose", where), "pose", SCENARIO_SCHEMA["pose"], where, required=("tilt_deg", "distance_mm")
    )
    noise = _check(_section(raw, "noise", where), "noise", SCENARIO_SCHEMA["noise"], where, required=("sigma_px",))
    paper = _check(raw.get("paper", {}), "paper", dict.fromkeys(raw.get("paper", {}), NUMBER), where)
    return Scenario(
        name=str(raw.get("name", "custom")),
        camera=camera,
        object_points=np.asarray(target["points"], dtype=np.float64),
        tilt_deg=float(pose["tilt_deg"]),
        distance_mm=float(pose["distance_mm"]),
        roll_deg=float(pose.get("roll_deg", 0.0)),
        sigma_px=float(noise["sigma_px"]),
        paper={str(k): float(v) for k, v in paper.items()},
        board=parse_board(raw["render"], "render", where) if "render" in raw else None,
        images=_images(raw, camera, where),
    )


# ----------------------------------------------------------------------------------------------- datasets


@dataclass(frozen=True)
class PoseRanges:
    """Where a dataset's poses are drawn from: each a (min, max) range, drawn uniformly.

    Attributes
    ----------
    distance_mm : (float, float)
        Camera centre to target centre.
    tilt_deg : (float, float)
        Angle between the target normal and the optical axis.
    roll_deg : (float, float)
        Rotation of the target about its normal, before the tilt.
    azimuth_deg : (float, float)
        Direction of the tilt axis in the target plane.
    offset_fraction : (float, float)
        How far the target centre is from the principal point, as a fraction of the half image (along the
        drawn direction, of the half width in u and the half height in v): 1 puts it on the image's inscribed
        ellipse, beyond 1 (up to :data:`MAX_OFFSET_FRACTION`) outside the frame, so that part of the board is
        out of view (:func:`checkerpose.eval.sampling.item_pose` then redraws a pose that shows fewer than
        :data:`~checkerpose.eval.sampling.MIN_VISIBLE_CORNERS` corners).
    """

    distance_mm: tuple[float, float] = (1600.0, 1600.0)
    tilt_deg: tuple[float, float] = (60.0, 60.0)
    roll_deg: tuple[float, float] = (-180.0, 180.0)
    azimuth_deg: tuple[float, float] = (0.0, 0.0)
    offset_fraction: tuple[float, float] = (0.0, 0.0)


#: The largest ``[poses] offset_fraction``: the board's centre at twice the half image from the principal
#: point (half an image past the edge along an axis).
MAX_OFFSET_FRACTION = 2.0

#: Each pose range's (lowest, highest) allowed value.
POSE_RANGE_BOUNDS: dict[str, tuple[float, float]] = {
    "distance_mm": (1e-3, 1e9),
    "tilt_deg": (0.0, 85.0),
    "roll_deg": (-360.0, 360.0),
    "azimuth_deg": (-360.0, 360.0),
    "offset_fraction": (0.0, MAX_OFFSET_FRACTION),
}


@dataclass(frozen=True)
class OccluderRanges:
    """A dataset's occluder (``[occluder]``): a card in front of the board, drawn anew for every item.

    Each item's card (:func:`checkerpose.eval.sampling.item_occluder`) is a rectangle of the pinhole image
    (:class:`checkerpose.visibility.Occluder`): its width and its height are each drawn uniformly from
    ``size_fraction`` times the width and the height of the bounding box of the board's corners in the frame,
    and its centre uniformly in that box — so it hides a random part of what the image shows of the board.

    Attributes
    ----------
    size_fraction : (float, float)
        In (0, :data:`MAX_OCCLUDER_FRACTION`], min ≤ max.
    radiance : float
        The card's emitted radiance (≥ 0). A dataset with an occluder is rendered with emissive lighting
        only (the configuration refuses ``[render] lighting = "environment"`` with it): under the
        environment the card shades the board around it, so the truth would not be exact.
    """

    size_fraction: tuple[float, float] = (0.3, 0.5)
    radiance: float = 0.5


#: The largest side of an occluder, as a fraction of the bounding box of the board's visible corners.
MAX_OCCLUDER_FRACTION = 1.0

DATASET_SCHEMA: dict[str, dict[str, Key]] = {
    "": {
        "name": STRING,
        "description": STRING,
        "count": INTEGER.within(1, MAX_COUNT),
        "seed": INTEGER.within(0),
        **{s: TABLE for s in ("camera", "target", "poses", "occluder", "render", "sensor", "motion", "pipeline")},
    },
    "poses": {**dict.fromkeys(POSE_RANGE_BOUNDS, RANGE), "list": POSE_LIST},
    "occluder": {"size_fraction": RANGE, "radiance": NUMBER.within(0.0)},
    "render": {
        "spp": INTEGER.within(1, MAX_SPP, "samples per pixel"),
        "lighting": STRING,
        "sampler": STRING,
        "rfilter": STRING,
        "black": NUMBER,
        "white": NUMBER,
        "background": NUMBER,
        "environment": NUMBER,
        "crop": BOOLEAN,
        "aperture_radius_mm": NUMBER,
        "focus_distance_mm": NUMBER,
    },
    "sensor": {
        "noise": STRING,
        "blur_sigma_px": BLUR,
        "bits": INTEGER,
        "exposure": NUMBER,
        "format": STRING,
        "vignetting": choice(VIGNETTING_MODELS),
        "vignetting_falloff": Key(
            "a finite number in [0, 1) (the gain at the farthest corner is 1 − vignetting_falloff)",
            lambda v: is_finite_number(v) and 0 <= v < 1,
        ),
        "bayer": choice(BAYER_PATTERNS),
        "bayer_gains": Key(
            "[r, g, b], three positive finite numbers (the colour filter's sensitivities)",
            lambda v: _are_numbers(v, 3) and all(g > 0 for g in v),
        ),
        "demosaic": choice(DEMOSAIC_METHODS),
        "tone": choice(TONE_CURVES),
        "jpeg_quality": INTEGER.within(0, 100, "(0: no JPEG)"),
    },
    "motion": {
        "velocity_mm_s": Key("[vx, vy, vz], three finite numbers (mm/s, camera frame)", lambda v: _are_numbers(v, 3)),
        "angular_deg_s": Key("[wx, wy, wz], three finite numbers (deg/s, camera frame)", lambda v: _are_numbers(v, 3)),
        "exposure_ms": Key(
            f"a positive finite number ≤ {MAX_EXPOSURE_MS:g} (ms)",
            lambda v: is_finite_number(v) and 0 < v <= MAX_EXPOSURE_MS,
        ),
        "subframes": INTEGER.within(1, MAX_SUBFRAMES, "sub-frames"),
    },
    "pipeline": {"function": PIPELINE},
}


@dataclass(frozen=True)
class DatasetConfig:
    """A parsed, validated dataset configuration (see README, "Datasets").

    Attributes
    ----------
    raw : dict
        The config as read (its canonical JSON is hashed into :attr:`digest` and kept in the manifest).
    name : str
    count : int
        Items.
    seed : int
        The root seed: item i's pose, render and noise come from ``SeedSequence(seed, spawn_key=(i,))``.
    camera : Camera
    target : Target
    render : RenderSettings
    sensor : SensorModel
    sensor_format : {"png", "exr"}
    poses : PoseRanges or tuple of Pose
        The ranges poses are drawn from, or the explicit list (item i takes entry i mod its length).
    motion : MotionBlur or None
        The target's motion during the exposure (``[motion]``); None: a still target.
    pipeline : str or None
        ``"module:function"`` (``[pipeline].function``): the image pipeline each item's sensor image goes
        through before it is written; None: none.
    occluder : OccluderRanges or None
        The card in front of the board (``[occluder]``); None: no occluder.
    """

    raw: dict
    name: str
    count: int
    seed: int
    camera: Camera
    target: Target
    render: RenderSettings
    sensor: SensorModel
    sensor_format: str
    poses: PoseRanges | tuple[Pose, ...] = PoseRanges()
    motion: MotionBlur | None = None
    pipeline: str | None = None
    occluder: OccluderRanges | None = None

    @property
    def digest(self) -> str:
        """SHA-256 of the canonical JSON of the config."""
        return hashlib.sha256(json.dumps(self.raw, sort_keys=True).encode()).hexdigest()

    def replace_count(self, count: int) -> DatasetConfig:
        return parse_dataset(dict(self.raw, count=int(count)))


def _pose_list(entries: list, where: _Where) -> tuple[Pose, ...]:
    poses = []
    for k, entry in enumerate(entries):
        name = where.key("poses", f"list[{k}]")
        if not isinstance(entry, dict) or set(entry) != {"rvec", "tvec"}:
            raise where.error(f"expected {name} to be a table with exactly rvec and tvec, found {entry!r}")
        for key in ("rvec", "tvec"):
            if not _are_numbers(entry[key], 3):
                raise where.error(f"expected {name}.{key} to be 3 finite numbers, found {entry[key]!r}")
        poses.append(Pose.from_rvec(entry["rvec"], entry["tvec"]))
    return tuple(poses)


def _pose_range(table: dict, key: str, where: _Where) -> tuple[float, float]:
    low, high = POSE_RANGE_BOUNDS[key]
    value = table.get(key, list(getattr(PoseRanges, key)))
    pair = [value, value] if is_finite_number(value) else value
    lo, hi = float(pair[0]), float(pair[1])
    if not (low <= lo <= hi <= high):
        raise where.error(
            f"expected {where.key('poses', key)} within [{low:g}, {high:g}] with min ≤ max, found {value!r}"
        )
    return lo, hi


def _poses(table: dict, where: _Where) -> PoseRanges | tuple[Pose, ...]:
    if "list" in table:
        if set(table) != {"list"}:
            raise where.error(
                f"expected {where.section('poses')} to hold either list or the ranges, found both: {sorted(table)}"
            )
        return _pose_list(table["list"], where)
    return PoseRanges(**{key: _pose_range(table, key, where) for key in POSE_RANGE_BOUNDS})


def _occluder(table: object, where: _Where) -> OccluderRanges:
    """``[occluder]``: ``size_fraction`` (required; a number or [min, max] in (0, 1]) and ``radiance``."""
    table = _check(table, "occluder", DATASET_SCHEMA["occluder"], where, required=("size_fraction",))
    value = table["size_fraction"]
    lo, hi = (float(value), float(value)) if is_finite_number(value) else (float(value[0]), float(value[1]))
    if not (0 < lo <= hi <= MAX_OCCLUDER_FRACTION):
        raise where.error(
            f"expected {where.key('occluder', 'size_fraction')} within (0, {MAX_OCCLUDER_FRACTION:g}] with "
            f"min ≤ max (each side of the card, a fraction of the visible board's bounding box), found {value!r}"
        )
    return OccluderRanges((lo, hi), float(table.get("radiance", OccluderRanges.radiance)))


#: ``[sensor]`` keys that act on the Bayer mosaic only: given without a ``bayer`` pattern they would do nothing.
BAYER_ONLY_KEYS = ("demosaic", "bayer_gains")


def _refuse_idle_bayer_keys(table: dict, where: _Where) -> None:
    """A ConfigError naming both keys for a ``demosaic`` or ``bayer_gains`` given (explicitly: the defaults are
    fine) with no colour filter (``bayer`` absent or ``"none"``), which would be recorded as if applied."""
    bayer = table.get("bayer", "none")
    given = [key for key in BAYER_ONLY_KEYS if key in table]
    if bayer != "none" or not given:
        return
    patterns = [p for p in BAYER_PATTERNS if p != "none"]
    raise where.error(
        f"expected {where.key('sensor', 'bayer')} to be one of {patterns} with "
        + " and ".join(where.key("sensor", key) for key in given)
        + f" (they act on the Bayer mosaic only; without a colour filter they do nothing), found bayer {bayer!r}"
    )


def _sensor(table: dict, camera: Camera, where: _Where) -> tuple[SensorModel, str]:
    table = dict(table)
    sensor_format = table.pop("format", "png")
    if sensor_format not in SENSOR_FORMATS:
        raise where.error(
            f"expected {where.key('sensor', 'format')} in {list(SENSOR_FORMATS)}, found {sensor_format!r}"
        )
    noise = table.pop("noise", "none")
    if noise not in NOISE_LEVELS:
        raise where.error(f"expected {where.key('sensor', 'noise')} in {list(NOISE_LEVELS)}, found {noise!r}")
    blur = table.pop("blur_sigma_px", 0.0)
    _refuse_idle_bayer_keys(table, where)
    sensor = where.build("sensor", SensorModel.from_names, noise, blur if blur else "none", **table)
    where.build("sensor", sensor.check_image_size, camera.width, camera.height)
    if sensor.jpeg_quality > 0 and sensor_format != "png":
        raise where.error(
            f"expected {where.key('sensor', 'format')} = 'png' (or absent) with {where.key('sensor', 'jpeg_quality')}"
            f" = {sensor.jpeg_quality} (the sensor image is then the JPEG file), found {sensor_format!r}"
        )
    return sensor, sensor_format


def parse_dataset(raw: dict, source: str = "", prefix: str = "") -> DatasetConfig:
    """A :class:`DatasetConfig` from a parsed TOML config; every error names ``source``, the key, what it
    expected and what it found.

    Parameters
    ----------
    raw : dict
    source : str
        The file or ``preset NAME`` it came from, for messages ("" names none).
    prefix : str
        The table the config sits in, for messages (``"dataset."`` inside a suite).

    Raises
    ------
    ConfigError
        An unknown key, a value of the wrong kind (``width = "640"``, ``crop = "no"``, ``[poses] list = []``),
        or one out of its range (including a blur σ too wide for the image,
        :data:`checkerpose.render.sensor.MAX_BLUR_FRACTION`, and the size bounds :data:`MAX_IMAGE_SIDE_PX` …).
    """
    where = _Where(source, prefix)
    _check(raw, "", DATASET_SCHEMA[""], where)
    _sections(raw, where, ("camera", "target"))
    camera = parse_camera(raw["camera"], "camera", where)
    render_table = _check(raw.get("render", {}), "render", DATASET_SCHEMA["render"], where)
    spp = render_table.get("spp", RenderSettings.spp)
    names = (where.key("camera", "width"), where.key("camera", "height"), where.key("render", "spp"))
    where.build("", check_render_size, camera.width, camera.height, spp, names)
    target = parse_board(raw["target"], "target", where)
    poses = _poses(_check(raw.get("poses", {}), "poses", DATASET_SCHEMA["poses"], where), where)
    render = where.build("render", RenderSettings, **render_table)
    if camera.is_distorted and render.aperture_radius_mm > 0:
        raise where.error(
            f"expected {where.key('render', 'aperture_radius_mm')} = 0 (a pinhole) with "
            f"{where.key('camera', 'distortion')} (a thin lens with distortion is not rendered), "
            f"found {render.aperture_radius_mm:g}"
        )
    sensor, sensor_format = _sensor(
        _check(raw.get("sensor", {}), "sensor", DATASET_SCHEMA["sensor"], where), camera, where
    )
    motion = _motion(raw["motion"], camera, spp, where) if "motion" in raw else None
    pipeline = parse_pipeline(raw["pipeline"], where) if "pipeline" in raw else None
    occluder = _occluder(raw["occluder"], where) if "occluder" in raw else None
    if occluder is not None and render.lighting != "emissive":
        table = f"[{where.prefix}occluder]"
        raise where.error(
            f"expected {where.key('render', 'lighting')} = 'emissive' with an {table} table (under "
            f"{render.lighting!r} lighting the card shades the board around it, so the rendered board would not "
            f"be the one the truth describes), found {render.lighting!r}: render the occluded dataset with "
            f"emissive lighting, or drop its {table} table"
        )
    if pipeline is not None and sensor.jpeg_quality > 0:
        raise where.error(
            f"expected {where.key('sensor', 'jpeg_quality')} = 0 with {where.key('pipeline', 'function')} (the "
            "pipeline's output replaces the sensor image and is written losslessly; a JPEG file would compress "
            f"it again), found {sensor.jpeg_quality}: run the pipeline on the JPEG images when they are scored "
            "instead"
        )
    return DatasetConfig(
        raw,
        str(raw.get("name", "dataset")),
        raw.get("count", 1),
        raw.get("seed", 0),
        camera,
        target,
        render,
        sensor,
        sensor_format,
        poses,
        motion,
        pipeline,
        occluder,
    )


def _motion(table: object, camera: Camera, spp: int, where: _Where) -> MotionBlur:
    """``[motion]``: ``exposure_ms`` (required), ``velocity_mm_s``, ``angular_deg_s``, ``subframes``.

    A moving target costs ``subframes`` renders an item: their samples together are bounded as one render's
    (:func:`check_render_size`). A still target (zero velocities) is taken only when both velocities are
    given, as zeros (a sweep's zero point): a ``[motion]`` whose exposure would move nothing by omission is
    refused.
    """
    table = _check(table, "motion", DATASET_SCHEMA["motion"], where, required=("exposure_ms",))
    motion = where.build("motion", MotionBlur, **table)
    velocities = ("velocity_mm_s", "angular_deg_s")
    if motion.is_static and not all(key in table for key in velocities):
        raise where.error(
            f"expected {where.key('motion', 'velocity_mm_s')} or {where.key('motion', 'angular_deg_s')} to move "
            f"the target (a still [motion] must give both as zeros), found "
            + (" and ".join(f"{key} = {table[key]}" for key in velocities if key in table) or "neither")
            + f": {where.key('motion', 'exposure_ms')} alone does nothing"
        )
    if not motion.is_static:
        names = (where.key("camera", "width"), where.key("camera", "height"), where.key("render", "spp"))
        where.build(
            "",
            check_render_size,
            camera.width,
            camera.height,
            spp,
            names,
            motion.subframes,
            where.key("motion", "subframes"),
        )
    return motion


def parse_pipeline(table: object, where: _Where = _Where()) -> str:
    """``[pipeline]``: ``function = "module:function"``, returned as that string (imported where it is used).

    Raises
    ------
    ConfigError
        A table with another key, or without ``function``, or a ``function`` not of that form.
    """
    return _check(table, "pipeline", DATASET_SCHEMA["pipeline"], where, required=("function",))["function"]


# ----------------------------------------------------------------------------------------------- suites


@dataclass(frozen=True)
class Tolerance:
    """How much worse than its baseline a metric may be: its limit is ``baseline · (1 + rtol) + atol + spread · σ``.

    A suite's ``metric = { rtol, atol, spread }``: each optional, ≥ 0. An entry that names none of them
    (``metric = {}``) is :data:`DEFAULT_SPREAD_MULTIPLE` spreads; one that names rtol or atol and no spread has
    explicit margins only (spread 0).

    Attributes
    ----------
    rtol : float
        The relative term: a fraction of the baseline.
    atol : float
        The absolute term, in the metric's unit.
    spread : float
        The multiple ``k`` of the baseline's seed-to-seed spread σ (the metric's sample standard deviation over
        the seeds the baseline was measured at: how much another draw of the suite's items moves it). A spread
        of 0 can make the margin 0 (:meth:`exact_at`): an exact check.
    """

    rtol: float = 0.0
    atol: float = 0.0
    spread: float = 0.0

    def exact_at(self, baseline: float, sigma: float | None) -> bool:
        """Whether a multiple of the spread was asked for (``spread`` > 0) and the margin (:meth:`margin`) still
        comes out 0 for this baseline value and spread: an exact check, where any increase regresses — e.g.
        ``{ spread = 3 }``, or ``{ rtol = 0.5, spread = 3 }`` against a baseline of 0, where σ is 0. A margin
        of 0 asked for explicitly (``{ rtol = 0, atol = 0 }``) is deliberate, never flagged.

        Parameters
        ----------
        baseline : float
            The baseline's value of the metric.
        sigma : float or None
            The baseline's seed-to-seed spread of the metric; None (unknown): False.
        """
        if not self.spread or sigma is None:
            return False
        return self.margin(baseline, sigma) == 0

    def margin(self, baseline: float, sigma: float | None) -> float:
        """``baseline · rtol + atol + spread · σ``, in the metric's unit.

        Parameters
        ----------
        baseline : float
            The baseline's value of the metric.
        sigma : float or None
            The baseline's seed-to-seed spread of the metric; None: unknown, allowed only where ``spread`` is 0.

        Raises
        ------
        ValueError
            ``spread`` > 0 and ``sigma`` unknown: the margin cannot be known.
        """
        if sigma is None and self.spread:
            raise ValueError(f"a tolerance of {self.spread:g} × spread needs the baseline's seed-to-seed spread")
        return baseline * self.rtol + self.atol + (self.spread * sigma if self.spread else 0.0)


@dataclass(frozen=True)
class SuiteConfig:
    """A regression suite: the datasets to render, the point subsets to score, the tolerances of each metric.

    Attributes
    ----------
    name : str
        :data:`SUITE_NAME`; it names the render cache folders.
    path : Path or None
        The suite file; None for a shipped preset.
    dataset : DatasetConfig
        The suite's ``[dataset]``: every scenario's dataset unless the scenario has one of its own.
    scenarios : tuple of (str, str)
        (name, subset) pairs in the file's order, the subsets from :data:`checkerpose.subsets.SUBSETS`.
    tolerances : dict of str to Tolerance
        metric (:data:`METRICS`) → :class:`Tolerance`: a metric fails when worse than
        baseline · (1 + rtol) + atol + spread · σ. These metrics are checked in every scenario.
    call_timeout_s : float
        Seconds one detector or estimator call may take.
    pipeline : str or None
        ``"module:function"`` (the suite's ``[pipeline].function``): the image pipeline applied to every sensor
        image before detection when the suite is measured; None: none.
    scenario_datasets : dict of str to DatasetConfig
        The scenarios whose dataset differs from :attr:`dataset`: their ``dataset`` table merged key by key over
        the suite's ``[dataset]`` (:func:`merge_tables`). Use :meth:`dataset_of`.
    scenario_tolerances : dict of str to dict of str to Tolerance
        A scenario's ``tolerances`` table: the :class:`Tolerance` of some of the :attr:`tolerances` metrics, each
        in place of the suite's entry whole. Use :meth:`tolerances_of`.
    spread_seeds : int
        The seeds a new baseline is measured at to know its seed-to-seed spread (the suite's own, then
        :func:`seeds_for_spread`), in [:data:`MIN_SPREAD_SEEDS`, :data:`MAX_SPREAD_SEEDS`].
    """

    name: str
    path: Path | None
    dataset: DatasetConfig
    scenarios: tuple[tuple[str, str], ...]
    tolerances: dict[str, Tolerance]
    call_timeout_s: float = DEFAULT_CALL_TIMEOUT_S
    pipeline: str | None = None
    scenario_datasets: dict[str, DatasetConfig] = field(default_factory=dict)
    scenario_tolerances: dict[str, dict[str, Tolerance]] = field(default_factory=dict)
    spread_seeds: int = DEFAULT_SPREAD_SEEDS

    @property
    def default_baseline(self) -> Path:
        """``<suite>_baseline.json`` beside the suite file (or the shipped preset's)."""
        if self.path is None:
            folder = importlib.resources.files("checkerpose.eval").joinpath(KINDS["suite"][0])
            return Path(str(folder.joinpath(f"{self.name}_baseline.json")))
        return self.path.with_name(f"{self.path.stem}_baseline.json")

    def dataset_of(self, scenario: str) -> DatasetConfig:
        """The dataset ``scenario`` is measured on: its own, or the suite's :attr:`dataset`."""
        return self.scenario_datasets.get(scenario, self.dataset)

    def tolerances_of(self, scenario: str) -> dict[str, Tolerance]:
        """``scenario``'s :class:`Tolerance` by metric: the suite's :attr:`tolerances`, with the scenario's own
        in place of some (each replacing the suite's entry whole)."""
        return self.tolerances | self.scenario_tolerances.get(scenario, {})

    @property
    def datasets(self) -> tuple[tuple[DatasetConfig, tuple[str, ...]], ...]:
        """Every distinct dataset the scenarios are measured on (one per :attr:`DatasetConfig.digest`, in the
        order the scenarios first use them), each with the names of its scenarios in the suite's order: a
        dataset is rendered once, whichever scenarios share it."""
        groups: dict[str, tuple[DatasetConfig, list[str]]] = {}
        for scenario, _ in self.scenarios:
            dataset = self.dataset_of(scenario)
            groups.setdefault(dataset.digest, (dataset, []))[1].append(scenario)
        return tuple((dataset, tuple(names)) for dataset, names in groups.values())


SUITE_SCHEMA: dict[str, Key] = {
    "name": STRING,
    "description": STRING,
    "call_timeout_s": NUMBER,
    "spread_seeds": INTEGER.within(MIN_SPREAD_SEEDS, MAX_SPREAD_SEEDS, "seeds"),
    "dataset": TABLE,
    "pipeline": TABLE,
    "scenarios": Key(
        "a non-empty list of tables with a name and a subset",
        lambda v: isinstance(v, list) and len(v) > 0,
        label="[[scenarios]]",
    ),
    "tolerances": Key(
        f"a non-empty table of metric = {{ rtol, atol, spread }} (metrics {list(METRICS)})",
        lambda v: isinstance(v, dict) and len(v) > 0,
        label="[tolerances]",
    ),
}


#: The keys of one ``[[scenarios]]`` table.
SCENARIO_KEYS = ("name", "subset", "dataset", "tolerances")
#: The keys of one metric's tolerance (:class:`Tolerance`): each optional, a finite number ≥ 0.
TOLERANCE_KEYS: dict[str, Key] = {key: NUMBER.within(0) for key in ("rtol", "atol", "spread")}


@dataclass(frozen=True)
class _Scenarios:
    """What ``[[scenarios]]`` holds: (name, subset) pairs, and the datasets and tolerances of their own."""

    pairs: tuple[tuple[str, str], ...]
    datasets: dict[str, DatasetConfig]
    tolerances: dict[str, dict[str, Tolerance]]


def merge_tables(base: dict, override: dict) -> dict:
    """``override`` merged over ``base`` key by key: a table in both is merged the same way (recursively);
    any other value of ``override`` (a number, string, array, or a table where ``base`` has none) replaces
    ``base``'s. Neither argument is changed; no key of ``base`` can be removed.

    Parameters
    ----------
    base, override : dict
        Parsed TOML tables.

    Returns
    -------
    dict
        A new table.
    """
    merged = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = merge_tables(merged[key], value)
        else:
            merged[key] = value
    return merged


def _scenario_dataset(override: object, base: dict, label: str, where: _Where) -> DatasetConfig:
    """A scenario's dataset: its ``dataset`` table merged over the suite's ``[dataset]`` (``base``, as read),
    validated as a dataset; errors name ``label dataset`` and the override's keys as
    ``[scenarios.dataset.SECTION].KEY``."""
    if not isinstance(override, dict):
        raise where.error(
            f"expected {label} dataset to be a table (merged key by key over [dataset]), found {override!r:.200} "
            f"({_toml_type(override)})"
        )
    source = f"{where.source}: {label} dataset" if where.source else f"{label} dataset"
    return parse_dataset(merge_tables(base, override), source, prefix="scenarios.dataset.")


def _scenario_tolerances(
    table: object, checked: dict[str, Tolerance], label: str, where: _Where
) -> dict[str, Tolerance]:
    """A scenario's ``tolerances``: metric = { rtol, atol, spread } for metrics the suite's ``[tolerances]``
    checks."""
    if not isinstance(table, dict):
        raise where.error(
            f"expected {label} tolerances to be a table of metric = {{ rtol, atol }} (any of rtol, atol, spread), "
            f"found {table!r:.200} ({_toml_type(table)})"
        )
    own = _Where(f"{where.source}: {label}" if where.source else label, prefix="scenarios.")
    tolerances = _tolerances(table, own)
    unchecked = sorted(set(tolerances) - set(checked))
    if unchecked:
        raise where.error(
            f"{label} tolerances: {unchecked} are not checked by the suite's [tolerances] ({sorted(checked)}); "
            "a scenario's tolerances replace some of those, they add none"
        )
    return tolerances


def _scenarios(entries: list, where: _Where, dataset: DatasetConfig, tolerances: dict[str, Tolerance]) -> _Scenarios:
    """``[[scenarios]]``: each a name, a subset, and optionally a ``dataset`` merged over the suite's
    ``[dataset]`` (``dataset``) and ``tolerances`` in place of some of the suite's (``tolerances``)."""
    pairs: dict[str, str] = {}
    datasets: dict[str, DatasetConfig] = {}
    own_tolerances: dict[str, dict[str, Tolerance]] = {}
    for k, entry in enumerate(entries):
        good = (
            isinstance(entry, dict)
            and isinstance(entry.get("name"), str)
            and entry["name"]
            and entry.get("subset") in SUBSETS
        )
        if not good:
            raise where.error(
                f"expected scenarios[{k}] to have a name (a non-empty string) and a subset "
                f"({', '.join(SUBSETS)}), found {entry!r:.300}"
            )
        name = entry["name"]
        if not SUITE_NAME.fullmatch(name):  # it is printed in tables, JUnit names and the reports
            raise where.error(
                f"expected scenarios[{k}] name to be 1–64 letters, digits, '.', '-' or '_' (starting with a letter "
                f"or digit), found {name!r:.200}"
            )
        label = f"[[scenarios]] {name}"
        unknown = set(entry) - set(SCENARIO_KEYS)
        if unknown:
            raise where.error(f"unknown key(s) {sorted(unknown)} in {label}; expected some of {list(SCENARIO_KEYS)}")
        if name in pairs:
            raise where.error(f"scenarios[{k}]: the name {name!r} is used twice")
        pairs[name] = entry["subset"]
        if "dataset" in entry:
            own = _scenario_dataset(entry["dataset"], dataset.raw, label, where)
            if own.digest != dataset.digest:  # an override that changes nothing shares the suite's renders
                datasets[name] = own
        if "tolerances" in entry:
            own_tolerances[name] = _scenario_tolerances(entry["tolerances"], tolerances, label, where)
    return _Scenarios(tuple(pairs.items()), datasets, own_tolerances)


def _tolerances(table: dict, where: _Where) -> dict[str, Tolerance]:
    """``[tolerances]`` (or a scenario's ``tolerances``, ``where.prefix`` ``scenarios.``): metric =
    { rtol, atol, spread }, each key optional and a finite number ≥ 0 (:data:`TOLERANCE_KEYS`); an entry that
    names none is :data:`DEFAULT_SPREAD_MULTIPLE` spreads, one with rtol or atol and no spread has spread 0."""
    tolerances = {}
    for metric, value in table.items():
        if metric not in METRICS:
            raise where.error(
                f"expected tolerance {metric!r} to be a metric in {list(METRICS)} = {{ rtol, atol, spread }}, "
                f"found {metric!r} = {value!r:.200}"
            )
        _check(value, f"tolerances.{metric}", TOLERANCE_KEYS, where)
        if not value:
            tolerances[metric] = Tolerance(spread=DEFAULT_SPREAD_MULTIPLE)
        else:
            tolerances[metric] = Tolerance(*(float(value.get(key, 0.0)) for key in TOLERANCE_KEYS))
    return tolerances


def parse_suite(raw: dict, source: str = "", path: Path | None = None, default_name: str = "suite") -> SuiteConfig:
    """A :class:`SuiteConfig` from a parsed TOML suite; errors name ``source`` and the key.

    ``[[scenarios]]`` are tables ``{name, subset}`` with an optional ``dataset`` (merged key by key over the
    suite's ``[dataset]``, :func:`merge_tables`: the scenario is measured on that dataset) and an optional
    ``tolerances`` (some of ``[tolerances]``'s metrics, each with the scenario's own :class:`Tolerance`);
    ``[tolerances]`` maps metrics to ``{ rtol, atol, spread }`` (:func:`_tolerances`: each optional, ≥ 0; an
    empty entry is :data:`DEFAULT_SPREAD_MULTIPLE` spreads); ``name`` (by default ``default_name``, the file's
    stem) names the render cache folders; ``spread_seeds`` (default :data:`DEFAULT_SPREAD_SEEDS`) is how many
    seeds a new baseline is measured at.

    Raises
    ------
    ConfigError
        Naming the key; a scenario's bad ``dataset`` or ``tolerances`` names ``[[scenarios]] NAME dataset``
        (or ``tolerances``) and the key as the override spells it (``[scenarios.dataset.camera].distortion``).
    """
    where = _Where(source)
    _check(raw, "", SUITE_SCHEMA, where)
    _sections(raw, where, ("dataset", "scenarios", "tolerances"))
    name = raw.get("name", default_name)
    if not SUITE_NAME.fullmatch(name) or ".." in name:
        raise where.error(
            f"expected name to be 1–64 letters, digits, '.', '-' or '_' (it names the render cache "
            f"folder; no path), found {name!r}"
        )
    timeout = raw.get("call_timeout_s", DEFAULT_CALL_TIMEOUT_S)
    if not timeout > 0:
        raise where.error(f"expected call_timeout_s to be a positive number of seconds, found {timeout!r}")
    dataset = parse_dataset(raw["dataset"], source, prefix="dataset.")
    tolerances = _tolerances(raw["tolerances"], where)
    scenarios = _scenarios(raw["scenarios"], where, dataset, tolerances)
    return SuiteConfig(
        name,
        path,
        dataset,
        scenarios.pairs,
        tolerances,
        float(timeout),
        parse_pipeline(raw["pipeline"], where) if "pipeline" in raw else None,
        scenarios.datasets,
        scenarios.tolerances,
        raw.get("spread_seeds", DEFAULT_SPREAD_SEEDS),
    )


def seeds_for_spread(seed: int, count: int) -> list[int]:
    """The ``count`` seeds a dataset of seed ``seed`` is measured at for a baseline's seed-to-seed spread:
    ``seed`` itself, then ``SeedSequence([seed, k]).generate_state(1)[0]`` for k = 1, 2, … (32-bit,
    deterministic: the same suite seed gives the same seeds everywhere)."""
    derived = (int(np.random.SeedSequence([seed, k]).generate_state(1, dtype=np.uint32)[0]) for k in range(1, count))
    return [int(seed), *derived]


def reseeded(suite: SuiteConfig, k: int, count: int) -> SuiteConfig:
    """``suite`` with each of its datasets at its ``k``-th of ``count`` spread seeds (:func:`seeds_for_spread`;
    k = 0: the suite as it is). Its datasets keep their other keys, so they render into cache folders of their
    own."""
    if k == 0:
        return suite

    def at_seed(dataset: DatasetConfig) -> DatasetConfig:
        return parse_dataset(dict(dataset.raw, seed=seeds_for_spread(dataset.seed, count)[k]))

    return dataclasses.replace(
        suite,
        dataset=at_seed(suite.dataset),
        scenario_datasets={name: at_seed(dataset) for name, dataset in suite.scenario_datasets.items()},
    )


# ----------------------------------------------------------------------------------------------- presets and files


def _preset_folder(kind: str):
    if kind not in KINDS:
        raise ValueError(f"expected a config kind in {list(KINDS)}, found {kind!r}")
    return importlib.resources.files("checkerpose.eval").joinpath(KINDS[kind][0])


def presets(kind: str) -> tuple[str, ...]:
    """The names of the shipped presets of a kind (``montecarlo``, ``dataset``, ``suite``), sorted.

    A preset is a ``.toml`` file of the kind's folder under ``eval/presets`` (:data:`KINDS`).
    """
    return tuple(
        sorted(
            entry.name[: -len(".toml")]
            for entry in _preset_folder(kind).iterdir()
            if entry.name.endswith(".toml") and entry.is_file()
        )
    )


def read_toml(kind: str, name_or_path: str | Path) -> tuple[dict, str]:
    """The parsed TOML of a preset of ``kind`` (by name) or of a file, and its source for messages.

    Returns
    -------
    raw : dict
    source : str
        ``preset NAME``, or the file's path.

    Raises
    ------
    ConfigNotFound
        ``name_or_path`` is neither a preset of the kind nor a file.
    ConfigError
        The file cannot be read, is not UTF-8, or is not TOML.
    """
    if str(name_or_path) in presets(kind):
        source = f"preset {name_or_path}"
        text = _preset_folder(kind).joinpath(f"{name_or_path}.toml").read_text(encoding="utf-8")
    else:
        path = Path(name_or_path)
        if not path.is_file():
            raise ConfigNotFound(
                f"unknown {KINDS[kind][1]} {str(name_or_path)!r}: expected a TOML config file or a "
                f"preset in {list(presets(kind))}"
            )
        source = str(path)
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError as error:
            raise ConfigError(
                f"cannot read {path}: expected a UTF-8 TOML config, found undecodable bytes ({error})"
            ) from None
        except OSError as error:
            raise ConfigError(f"cannot read {path}: {error.strerror or error}") from None
    try:
        return tomllib.loads(text), source
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"cannot parse {source}: {error}") from None


def load(kind: str, name_or_path: str | Path) -> Scenario | DatasetConfig | SuiteConfig:
    """The config of a preset (by name, :func:`presets`) or a TOML file, parsed and validated.

    Parameters
    ----------
    kind : {"montecarlo", "dataset", "suite"}
    name_or_path : str or path

    Returns
    -------
    Scenario, DatasetConfig or SuiteConfig
        By kind.

    Raises
    ------
    ConfigNotFound
        Neither a preset nor a file.
    ConfigError
        The file cannot be read or parsed, or a value is wrong; the message names the file (or
        ``preset NAME``) and the key.
    """
    raw, source = read_toml(kind, name_or_path)
    if kind == "montecarlo":
        return parse_scenario(raw, source)
    if kind == "dataset":
        return parse_dataset(raw, source)
    path = None if source.startswith("preset ") else Path(name_or_path)
    return parse_suite(raw, source, path, default_name=Path(name_or_path).stem)
