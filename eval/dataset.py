"""Dataset generation: a config → N rendered items with exact ground truth, deterministic and resumable.

* Each item's seed is ``SeedSequence(root_seed, spawn_key=(i,))``: its pose,
  its render and its noise depend on nothing but the config and i — not on
  the worker that made it or when.
* Every file is written to a temporary name and renamed; an item's JSON is
  written last, so an item is complete exactly when its JSON exists. Re-running
  skips complete items and removes temporary files a killed run left.
* ``manifest.json`` holds the config, its hash, the root seed, the versions and
  every file checkerpose wrote. The same config with a count no smaller resumes
  (a larger count adds items); another config is refused unless ``force``, and
  ``force`` removes only the files the manifest lists. A ``manifest.json`` that
  is not checkerpose's is refused even with ``force``; a file checkerpose did not
  write is never deleted or overwritten.
* Work goes through a ``concurrent.futures.Executor``: a local process pool,
  or ``dask.distributed.Client(address).get_executor()``. Each worker sets
  its own thread counts (Dr.Jit, OpenCV, numba) so workers × threads ≤ cores.
"""

from __future__ import annotations

import hashlib
import importlib.resources
import json
import re
import shutil
import tomllib
from collections import Counter
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np
from tqdm import tqdm

from checkerpose import Camera, Pose, Target, __version__
from checkerpose.eval.manifest import FAILURES_FILE, MANIFEST_FILE, MANIFEST_SCHEMA, Manifest, ManifestError, \
    read_manifest
from checkerpose.eval.parallel import parallel_map
from checkerpose.io import atomic_path, path_inside, write_json
from checkerpose.render import CheckerScene, RenderSettings
from checkerpose.render.output import item_paths, photograph
from checkerpose.render.scene import MAX_WAVEFRONT
from checkerpose.render.texture import texels_per_square
from checkerpose.render.sensor import NOISE_LEVELS, SensorModel
from checkerpose.rotations import matrix_from_rotation_vector

__all__ = ["DatasetConfig", "load_dataset_config", "generate", "DATASET_PRESETS", "item_pose", "BOP_OBJECT_ID",
           "read_own_manifest", "write_bop", "MANIFEST_SCHEMA", "summarise_failures"]

DATASET_PRESETS = ("horn1999", "small")
BOP_OBJECT_ID = 1

# --- the config schema: every key of every section, with the kind of value it takes --------------
def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and bool(np.isfinite(value))


def _is_integer(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_numbers(value, n: int) -> bool:
    return isinstance(value, list) and len(value) == n and all(_is_number(v) for v in value)


def _is_range(value) -> bool:
    return _is_number(value) or _is_numbers(value, 2)


def _is_pose_list(value) -> bool:  # the entries are checked one by one
    return isinstance(value, list) and len(value) > 0


_A_NUMBER = ("a finite number", _is_number)
_AN_INTEGER = ("an integer", _is_integer)
_A_STRING = ("a string", lambda v: isinstance(v, str))
_A_RANGE = ("a finite number or [min, max] of finite numbers", _is_range)

#: section → key → (what it takes, in words; the test). "" is the top level.
_SCHEMA: dict[str, dict[str, tuple[str, object]]] = {
    "": {"name": _A_STRING, "description": _A_STRING, "count": _AN_INTEGER, "seed": _AN_INTEGER,
         **{table: ("a table", lambda v: isinstance(v, dict))
            for table in ("camera", "target", "poses", "render", "sensor")}},
    "camera": {"focal_mm": _A_NUMBER, "pixel_um": _A_NUMBER, "width": _AN_INTEGER, "height": _AN_INTEGER,
               "principal_point": ("[cx, cy], two finite numbers (pixels)", lambda v: _is_numbers(v, 2))},
    "target": {"squares_x": _AN_INTEGER, "squares_y": _AN_INTEGER, "square_mm": _A_NUMBER, "margin_mm": _A_NUMBER},
    "poses": {"distance_mm": _A_RANGE, "tilt_deg": _A_RANGE, "roll_deg": _A_RANGE, "azimuth_deg": _A_RANGE,
              "offset_fraction": _A_RANGE,
              "list": ("a non-empty array of {rvec = [3 numbers], tvec = [3 numbers]}", _is_pose_list)},
    "render": {"spp": _AN_INTEGER, "lighting": _A_STRING, "sampler": _A_STRING, "rfilter": _A_STRING,
               "black": _A_NUMBER, "white": _A_NUMBER, "background": _A_NUMBER, "environment": _A_NUMBER,
               "crop": ("true or false", lambda v: isinstance(v, bool)), "aperture_radius_mm": _A_NUMBER},
    "sensor": {"noise": _A_STRING, "blur_sigma_px": ("a finite number (pixels) or \"none\"",
                                                     lambda v: _is_number(v) or v == "none"),
               "bits": _AN_INTEGER, "exposure": _A_NUMBER, "format": _A_STRING},
}
_KEYS = {section: set(keys) for section, keys in _SCHEMA.items()}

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

#: Pose ranges: key → (lowest, highest, default).
_RANGES = {
    "distance_mm": (1e-3, 1e9, (1600.0, 1600.0)),
    "tilt_deg": (0.0, 85.0, (60.0, 60.0)),
    "roll_deg": (-360.0, 360.0, (-180.0, 180.0)),
    "azimuth_deg": (-360.0, 360.0, (0.0, 0.0)),
    "offset_fraction": (0.0, 1.0, (0.0, 0.0)),
}


def _toml_type(value) -> str:
    """The TOML name of a value's type, for error messages."""
    for kind, name in ((bool, "a boolean"), (int, "an integer"), (float, "a float"), (str, "a string"),
                       (list, "an array"), (dict, "a table")):
        if isinstance(value, kind):
            return name
    return type(value).__name__


def _key_name(section: str, key: str) -> str:
    return f"[{section}].{key}" if section else key


def _check(table: dict, section: str) -> None:
    """Refuse unknown keys and values of the wrong kind in one section, naming the key."""
    if not isinstance(table, dict):
        where = f"[{section}]" if section else "the config"
        raise ValueError(f"expected {where} to be a table, found {table!r} ({_toml_type(table)})")
    unknown = set(table) - _KEYS[section]
    if unknown:
        where = f"[{section}]" if section else "the top level"
        raise ValueError(f"unknown key(s) {sorted(unknown)} in {where}; expected some of {sorted(_KEYS[section])}")
    for key, value in table.items():
        expected, test = _SCHEMA[section][key]
        if not test(value):
            raise ValueError(f"expected {_key_name(section, key)} to be {expected}, found {value!r} "
                             f"({_toml_type(value)})")


def _check_pose_list(entries: list) -> None:
    for k, entry in enumerate(entries):
        if not isinstance(entry, dict) or set(entry) != {"rvec", "tvec"}:
            raise ValueError(f"expected [poses].list[{k}] to be a table with exactly rvec and tvec, found {entry!r}")
        for key in ("rvec", "tvec"):
            if not _is_numbers(entry[key], 3):
                raise ValueError(f"expected [poses].list[{k}].{key} to be 3 finite numbers, found {entry[key]!r}")


def _range(table: dict, key: str) -> tuple[float, float]:
    low, high, default = _RANGES[key]
    value = table.get(key, list(default))
    if not _is_range(value):
        raise ValueError(f"expected [poses].{key} to be {_A_RANGE[0]}, found {value!r} ({_toml_type(value)})")
    if _is_number(value):
        value = [value, value]
    lo, hi = float(value[0]), float(value[1])
    if not (low <= lo <= hi <= high):
        raise ValueError(f"expected [poses].{key} within [{low:g}, {high:g}] with min ≤ max, found {value!r}")
    return lo, hi


def _check_limits(raw: dict) -> None:
    """Refuse an image, a sample count or a board too large to make (:data:`MAX_IMAGE_SIDE_PX` …), naming the key.

    Called once the kinds of the values are checked, before any array is built.
    """
    cam, tgt, render = raw.get("camera", {}), raw.get("target", {}), raw.get("render", {})
    for section, table, keys, high, unit in (  # the lower bounds: Camera, RenderSettings and Target
        ("camera", cam, ("width", "height"), MAX_IMAGE_SIDE_PX, "px"),
        ("render", render, ("spp",), MAX_SPP, "samples per pixel"),
        ("target", tgt, ("squares_x", "squares_y"), MAX_SQUARES, "squares"),
    ):
        for key in keys:
            if key in table and table[key] > high:
                raise ValueError(f"expected [{section}].{key} ≤ {high} {unit}, found {table[key]!r}")
    if "width" in cam and "height" in cam:
        pixels = cam["width"] * cam["height"]
        if pixels > MAX_IMAGE_PIXELS:
            raise ValueError(f"expected [camera].width × [camera].height ≤ {MAX_IMAGE_PIXELS} pixels (e.g. 8192 × 8192), "
                             f"found {cam['width']} × {cam['height']} = {pixels}")
        spp = render.get("spp", RenderSettings.spp)
        if pixels * spp > MAX_SAMPLES:
            raise ValueError(f"expected [camera].width × [camera].height × [render].spp ≤ {MAX_SAMPLES} samples "
                             f"(e.g. 1280 × 1024 at 13 000 spp), found {cam['width']} × {cam['height']} × {spp} = "
                             f"{pixels * spp}")
        if cam["width"] * spp > MAX_ROW_SAMPLES:
            raise ValueError(f"expected [camera].width × [render].spp ≤ {MAX_ROW_SAMPLES} samples (one row of pixels "
                             f"is traced at once), found {cam['width']} × {spp} = {cam['width'] * spp}")


def _check_texture(target: Target) -> None:
    """Refuse a board whose texture (:func:`checkerpose.render.texture.target_texture`) exceeds :data:`MAX_TEXELS`."""
    k = texels_per_square(target)
    margin = int(round(target.margin_mm / target.square_mm * k))
    rows, cols = target.squares_y * k + 2 * margin, target.squares_x * k + 2 * margin
    if rows * cols > MAX_TEXELS:
        raise ValueError(
            f"expected the board's texture ≤ {MAX_TEXELS} texels, found {cols} × {rows} = {cols * rows} "
            f"([target].squares_x = {target.squares_x}, squares_y = {target.squares_y} at {k} texels a square, "
            f"margin_mm = {target.margin_mm:g}): use fewer squares or a margin_mm that is a coarser fraction "
            f"of square_mm")


def _in_section(section: str, build, *args, **kwargs):
    """``build(*args, **kwargs)``, its ValueError prefixed with the section it came from."""
    try:
        return build(*args, **kwargs)
    except ValueError as error:
        raise ValueError(f"in [{section}]: {error}") from None


@dataclass(frozen=True)
class DatasetConfig:
    """A parsed, validated dataset configuration (see README, "Datasets")."""

    raw: dict
    name: str
    count: int
    seed: int
    camera: Camera
    target: Target
    render: RenderSettings
    sensor: SensorModel
    sensor_format: str

    @property
    def digest(self) -> str:
        """SHA-256 of the canonical JSON of the config."""
        return hashlib.sha256(json.dumps(self.raw, sort_keys=True).encode()).hexdigest()

    def replace_count(self, count: int) -> "DatasetConfig":
        raw = dict(self.raw, count=int(count))
        return parse_dataset_config(raw)


def parse_dataset_config(raw: dict) -> DatasetConfig:
    """Validate a config dict; every error names the key, what it expected and what it found.

    Raises
    ------
    ValueError
        An unknown key, a value of the wrong kind (``width = "640"``, ``crop = "no"``, ``[poses] list = []``),
        or one out of its range (including a blur σ too wide for the image, :data:`checkerpose.render.sensor.MAX_BLUR_FRACTION`).
    """
    _check(raw, "")
    for section in ("camera", "target"):
        if section not in raw:
            raise ValueError(f"missing section [{section}]")
    for section in ("camera", "target", "poses", "render", "sensor"):
        _check(raw.get(section, {}), section)
    _check_limits(raw)
    count = raw.get("count", 1)
    if not 1 <= count <= 10_000_000:
        raise ValueError(f"expected count to be an integer in [1, 10000000], found {count!r}")
    seed = raw.get("seed", 0)
    if seed < 0:
        raise ValueError(f"expected seed to be a non-negative integer, found {seed!r}")
    cam = raw["camera"]
    for key in ("focal_mm", "pixel_um", "width", "height"):
        if key not in cam:
            raise ValueError(f"missing key [camera].{key}")
    camera = _in_section("camera", Camera.from_physical, cam["focal_mm"], cam["pixel_um"], cam["width"],
                         cam["height"], tuple(cam["principal_point"]) if "principal_point" in cam else None)
    tgt = raw["target"]
    for key in ("squares_x", "squares_y", "square_mm"):
        if key not in tgt:
            raise ValueError(f"missing key [target].{key}")
    target = _in_section("target", Target, tgt["squares_x"], tgt["squares_y"], tgt["square_mm"],
                         tgt.get("margin_mm", tgt["square_mm"]))
    _in_section("target", _check_texture, target)
    poses = raw.get("poses", {})
    if "list" in poses:
        if set(poses) != {"list"}:
            raise ValueError(f"expected [poses] to hold either list or the ranges, found both: {sorted(poses)}")
        _check_pose_list(poses["list"])
    else:
        for key in _RANGES:
            _range(poses, key)
    render = _in_section("render", RenderSettings, **raw.get("render", {}))
    sensor_table = dict(raw.get("sensor", {}))
    sensor_format = sensor_table.pop("format", "png")
    if sensor_format not in ("png", "exr"):
        raise ValueError(f"expected [sensor].format 'png' or 'exr', found {sensor_format!r}")
    noise = sensor_table.pop("noise", "none")
    if noise not in NOISE_LEVELS:
        raise ValueError(f"expected [sensor].noise in {list(NOISE_LEVELS)}, found {noise!r}")
    blur = sensor_table.pop("blur_sigma_px", 0.0)
    sensor = _in_section("sensor", SensorModel.from_names, noise, blur if blur else "none", **sensor_table)
    _in_section("sensor", sensor.check_image_size, camera.width, camera.height)
    return DatasetConfig(raw, str(raw.get("name", "dataset")), count, seed, camera, target, render, sensor,
                         sensor_format)


def load_dataset_config(path_or_preset: str | Path) -> DatasetConfig:
    """A TOML file, or the name of a shipped preset (:data:`DATASET_PRESETS`)."""
    if str(path_or_preset) in DATASET_PRESETS:
        text = importlib.resources.files("checkerpose.eval").joinpath(
            f"presets/datasets/{path_or_preset}.toml").read_text()
    else:
        path = Path(path_or_preset)
        if not path.is_file():
            raise ValueError(f"expected a TOML config file or a preset in {list(DATASET_PRESETS)}, found {str(path)!r}")
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError as error:
            raise ValueError(f"cannot read {path}: expected a UTF-8 TOML config, found undecodable bytes "
                             f"({error})") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"cannot parse {path_or_preset}: {error}") from error
    return parse_dataset_config(raw)


def item_seed(config: DatasetConfig, index: int) -> np.random.SeedSequence:
    return np.random.SeedSequence(config.seed, spawn_key=(index,))


def item_pose(config: DatasetConfig, index: int) -> Pose:
    """The pose of item ``index``: from the explicit list, or drawn from the item's own seed."""
    poses = config.raw.get("poses", {})
    if "list" in poses:
        entry = poses["list"][index % len(poses["list"])]
        return Pose.from_rvec(entry["rvec"], entry["tvec"])
    pose_stream = item_seed(config, index).spawn(1)[0]
    rng = np.random.default_rng(pose_stream)
    distance = rng.uniform(*_range(poses, "distance_mm"))
    tilt = np.radians(rng.uniform(*_range(poses, "tilt_deg")))
    roll = np.radians(rng.uniform(*_range(poses, "roll_deg")))
    azimuth = np.radians(rng.uniform(*_range(poses, "azimuth_deg")))
    offset = _range(poses, "offset_fraction")
    # roll about the target normal, then tilt about an in-plane axis at the azimuth
    R = matrix_from_rotation_vector([tilt * np.cos(azimuth), tilt * np.sin(azimuth), 0.0]) @ \
        matrix_from_rotation_vector([0.0, 0.0, roll])
    camera = config.camera
    fraction = rng.uniform(*offset)
    angle = rng.uniform(0.0, 2 * np.pi)
    u = camera.cx + fraction * np.cos(angle) * camera.width / 2
    v = camera.cy + fraction * np.sin(angle) * camera.height / 2
    ray = np.array([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0])
    return Pose(R, distance * ray / np.linalg.norm(ray))


# --- workers ------------------------------------------------------------------------------------
_SCENES: dict[str, CheckerScene] = {}


def configure_threads(threads: int) -> None:
    """Thread counts of every library a worker uses: Dr.Jit, OpenCV, numba and BLAS (threadpoolctl).

    Idle OpenBLAS threads spin: two workers with two BLAS threads each on two
    cores would throttle each other.
    """
    import cv2
    import drjit as dr
    import numba
    from threadpoolctl import threadpool_limits

    dr.set_thread_count(int(threads))
    cv2.setNumThreads(int(threads))
    numba.set_num_threads(min(int(threads), numba.config.NUMBA_NUM_THREADS))
    threadpool_limits(limits=int(threads))


def _scene_for(config: DatasetConfig) -> CheckerScene:
    scene = _SCENES.get(config.digest)
    if scene is None:
        scene = CheckerScene(config.camera, config.target, config.render)
        _SCENES.clear()
        _SCENES[config.digest] = scene
    return scene


def make_item(raw_config: dict, index: int, out_dir: str, threads: int) -> tuple[int, str]:
    """Render item ``index`` into ``out_dir`` (a worker task); returns (index, "" or the reason it failed)."""
    configure_threads(threads)
    config = parse_dataset_config(raw_config)
    item_id = f"{index:06d}"
    try:
        photograph(_scene_for(config), item_pose(config, index), config.sensor,
                   int(item_seed(config, index).generate_state(1)[0]), out_dir, item_id,
                   sensor_format=config.sensor_format, force=True)
    except ValueError as error:  # e.g. a listed pose with the target outside the view
        return index, str(error)
    except Exception as error:  # a renderer or library failure on this item: recorded, the rest is made
        return index, f"{type(error).__name__} while rendering item {item_id}: {error}"
    return index, ""


def _complete(out_dir: Path, index: int, sensor_format: str) -> bool:
    return all(p.exists() for p in item_paths(out_dir, f"{index:06d}", sensor_format).values())


# --- the folder: what checkerpose owns there -------------------------------------------------------
_MANIFEST = MANIFEST_FILE
_FAILURES = FAILURES_FILE
_BOP_SCENE = "bop/000000"
#: The temporary name :func:`checkerpose.io.atomic_path` gives ``<stem><suffix>`` (mkstemp's 8 characters).
_TEMPORARY = re.compile(r"\.(?P<stem>.+)\.[a-z0-9_]{8}\.tmp(?P<suffix>\.[A-Za-z0-9]+)")


def _versions() -> dict:
    import drjit as dr
    import mitsuba as mi

    return {"checkerpose": __version__, "mitsuba": mi.__version__, "drjit": dr.__version__}


def _item_files(ids: list[str], sensor_format: str) -> list[str]:
    """The names of the items' files, relative to the dataset folder."""
    return [path.name for item_id in ids for path in item_paths(Path(), item_id, sensor_format).values()]


def _bop_files(ids: list[str], sensor_format: str) -> list[str]:
    """What :func:`write_bop` writes for items ``ids``, relative to the dataset folder."""
    gray = [f"{_BOP_SCENE}/gray/{item_id}.png" for item_id in ids] if sensor_format == "png" else []
    return [f"{_BOP_SCENE}/scene_camera.json", f"{_BOP_SCENE}/scene_gt.json", *gray]


def manifest_document(config: DatasetConfig, files: list[str] = ()) -> dict:
    """The manifest of ``config``'s dataset.

    ``items`` and ``sensor_format`` name the items' files (:func:`checkerpose.render.output.item_paths`);
    ``files`` lists every other path checkerpose has written (or is writing) in the folder, relative to
    it: ``failures.json``, the BOP export. These, the items' files and the manifest are all that
    ``generate --force`` ever removes.
    """
    return {
        "schema": MANIFEST_SCHEMA,
        "name": config.name,
        "config": config.raw,
        "config_sha256": config.digest,
        "seed": config.seed,
        "count": config.count,
        "items": [f"{i:06d}" for i in range(config.count)],
        "sensor_format": config.sensor_format,
        "files": sorted(set(files)),
        "versions": _versions(),
    }


def read_own_manifest(out_dir: Path | str) -> Manifest | None:
    """The checkerpose manifest of ``out_dir`` (:func:`checkerpose.eval.manifest.read_manifest`); None when
    there is no ``manifest.json``.

    Raises
    ------
    FileExistsError
        If ``manifest.json`` is not checkerpose's (not JSON, a schema other than ``checkerpose.dataset/…``)
        or is damaged (its list of items or files cannot be trusted to say what checkerpose wrote):
        checkerpose touches nothing in such a folder, even with ``force``.
    """
    try:
        return read_manifest(out_dir)
    except ManifestError as error:
        if error.foreign:
            raise FileExistsError(f"{error}; checkerpose touches nothing in {out_dir}, even with --force: choose "
                                  f"another --out folder") from None
        raise FileExistsError(f"{error}; checkerpose cannot tell its files from yours and touches nothing in "
                              f"{out_dir}: remove them yourself") from None


def _owned(manifest: Manifest) -> set[str]:
    """Every path, relative to the folder, that ``manifest`` says checkerpose wrote."""
    items, sensor_format = list(manifest.items), manifest.sensor_format
    owned = {_MANIFEST, *_item_files(items, sensor_format), *manifest.files}
    if not manifest.files_recorded:  # written before manifests recorded their other files
        owned.update([_FAILURES, *_bop_files(items, sensor_format)])
    return owned


def _inside(out_dir: Path, relative: str) -> bool:
    """Whether ``out_dir/relative`` lies in ``out_dir`` once its folders' links are followed (a link at
    ``relative`` itself is checkerpose's to remove, never followed)."""
    try:
        path_inside(out_dir, relative, follow_last_link=False)
    except ValueError:
        return False
    return True


def _existing(out_dir: Path, names) -> list[str]:
    return sorted(n for n in names if (out_dir / n).exists() or (out_dir / n).is_symlink())


def _remove_owned(out_dir: Path, owned: set[str]) -> None:
    """Delete the files checkerpose wrote (never a folder's other contents), then its folders if empty."""
    for name in sorted(owned - {_MANIFEST}):
        path = out_dir / name
        if _inside(out_dir, name) and (path.is_symlink() or path.is_file()):
            path.unlink()
    for folder in (f"{_BOP_SCENE}/gray", _BOP_SCENE, "bop"):
        if (out_dir / folder).is_dir() and not (out_dir / folder).is_symlink() and not any((out_dir / folder).iterdir()):
            (out_dir / folder).rmdir()


def _remove_temporaries(out_dir: Path, owned: set[str]) -> None:
    """Delete the temporary files a killed run left — only those of files checkerpose owns."""
    for folder in {name.rpartition("/")[0] or "." for name in owned}:
        if not (out_dir / folder).is_dir() or not _inside(out_dir, f"{folder}/x"):
            continue
        for leftover in (out_dir / folder).glob(".*.tmp*"):
            match = _TEMPORARY.fullmatch(leftover.name)
            target = str(PurePosixPath(folder) / f"{match['stem']}{match['suffix']}") if match else None
            if target in owned and leftover.is_file():
                leftover.unlink(missing_ok=True)


def _differences(old: dict, new: dict) -> list[str]:
    """What differs between two raw configs, one line per key (sections compared key by key)."""
    lines = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            lines += [f"[{key}].{k}: {a.get(k)!r} → {b.get(k)!r}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
        elif json.dumps(a, sort_keys=True) != json.dumps(b, sort_keys=True):
            lines.append(f"{key}: {a!r} → {b!r}")
    return lines


def _why_not_resumable(manifest: Manifest, config: DatasetConfig) -> str | None:
    """Why the dataset ``manifest`` describes cannot be resumed into ``config``'s; None when it can.

    Resumable: the same config (the count aside) and versions, and a count no smaller.
    """
    old = {k: v for k, v in manifest.config.items() if k != "count"}
    new = {k: v for k, v in config.raw.items() if k != "count"}
    if json.dumps(old, sort_keys=True) != json.dumps(new, sort_keys=True):
        return "another config: " + "; ".join(_differences(old, new))
    count = len(manifest.items)
    if config.count < count:
        return f"another config: {count} items, this one asks for {config.count} (a larger count resumes)"
    versions, current = manifest.versions, _versions()
    if versions != current:
        return f"another config: rendered with {versions}, this is {current}"
    return None


def _prepare_folder(config: DatasetConfig, out_dir: Path, force: bool, export_bop: bool) -> set[str]:
    """Check that ``out_dir`` can take ``config``'s dataset, clear what ``force`` allows, write the manifest.

    Returns
    -------
    set of str
        The paths checkerpose owns in the folder now, relative to it.
    """
    if out_dir.exists() and not out_dir.is_dir():
        raise FileExistsError(f"expected --out to be a folder, found a file: {out_dir}")
    manifest = read_own_manifest(out_dir)
    replace = False
    if manifest is None:
        owned: set[str] = set()
        if out_dir.exists() and any(out_dir.iterdir()) and not force:
            raise FileExistsError(
                f"{out_dir} is not empty and has no checkerpose manifest; pass --force to write the dataset beside "
                f"its files (checkerpose never deletes or overwrites a file it did not write)")
    else:
        owned = _owned(manifest)
        reason = _why_not_resumable(manifest, config)
        if reason is not None and not force:
            raise FileExistsError(f"{out_dir} holds a dataset made from {reason}; pass --force to replace it "
                                  f"(only the files its manifest lists are removed)")
        replace = reason is not None
    ids = [f"{i:06d}" for i in range(config.count)]
    planned = {_MANIFEST, _FAILURES, *_item_files(ids, config.sensor_format)}
    if export_bop:
        planned.update(_bop_files(ids, config.sensor_format))
    foreign = [n for n in _existing(out_dir, planned) if n not in owned or not _inside(out_dir, n)]
    if foreign:
        shown = ", ".join(foreign[:5]) + (f" and {len(foreign) - 5} more" if len(foreign) > 5 else "")
        raise FileExistsError(f"{out_dir} holds files checkerpose did not write where it would write its own: "
                              f"{shown}; move them away (even --force never overwrites them)")
    out_dir.mkdir(parents=True, exist_ok=True)
    _remove_temporaries(out_dir, owned)
    if replace:
        _remove_owned(out_dir, owned)
    kept = [] if manifest is None or replace else sorted(_existing(out_dir, owned - {_MANIFEST} - set(
        _item_files(list(manifest.items), config.sensor_format))))
    write_json(out_dir / _MANIFEST, manifest_document(config, kept), force=True)
    return {_MANIFEST, *_item_files(ids, config.sensor_format), *kept}


def _record(out_dir: Path, names: list[str], removed: list[str] = ()) -> None:
    """Add ``names`` to the manifest's ``files`` before they are written (a killed write stays checkerpose's);
    drop ``removed`` after they are deleted."""
    manifest = read_own_manifest(out_dir)
    files = sorted((set(manifest.files) | set(names)) - set(removed))
    if not manifest.files_recorded or files != list(manifest.files):
        write_json(out_dir / _MANIFEST, dict(manifest.document, files=files), force=True)


def generate(
    config: DatasetConfig,
    out_dir: Path | str,
    *,
    workers: int = 1,
    executor: Executor | None = None,
    force: bool = False,
    progress: bool = False,
    export_bop: bool = False,
) -> dict[int, str]:
    """Render every missing item of ``config`` into ``out_dir``.

    A folder with this config's manifest is resumed (a larger count adds items); one with another
    config's (a smaller count, another seed or setting, other versions) is refused unless ``force``,
    which removes only the files that manifest lists. A ``manifest.json`` that is not checkerpose's is
    refused even with ``force``. A non-empty folder without a manifest takes the dataset beside its
    files only with ``force``. Files checkerpose did not write are never deleted or overwritten: one at
    a name it would write is refused.

    Parameters
    ----------
    config : DatasetConfig
    out_dir : path
    workers : int
        Local worker processes when no executor is given (1: in this process).
    executor : Executor, optional
        e.g. ``dask.distributed.Client(address).get_executor()``.
    force : bool
        Replace checkerpose's dataset of another config; write into a non-empty folder without a manifest.
    progress : bool
    export_bop : bool
        Also write the BOP layout under ``out_dir/bop``.

    Returns
    -------
    dict of int to str
        Items that could not be made, with the reason.

    Raises
    ------
    FileExistsError
        The folder holds another config's dataset (without ``force``), a manifest that is not
        checkerpose's, or a file checkerpose did not write at a name it would write.
    """
    out_dir = Path(out_dir)
    if int(workers) != workers or workers < 1:
        raise ValueError(f"expected workers to be a positive integer, found {workers!r}")
    owned = _prepare_folder(config, out_dir, force, export_bop)
    todo = [(config.raw, i, str(out_dir)) for i in range(config.count) if not _complete(out_dir, i, config.sensor_format)]
    failures: dict[int, str] = {}
    with tqdm(total=len(todo), desc=f"generate {config.name}", unit="image", disable=not progress) as bar:
        for index, reason in parallel_map(make_item, todo, workers, executor):
            if reason:
                failures[index] = reason
            bar.update(1)
    if failures:
        _record(out_dir, [_FAILURES])
        write_json(out_dir / _FAILURES, {f"{i:06d}": r for i, r in sorted(failures.items())}, force=True)
    elif _FAILURES in owned:  # every item is made now: an earlier run's failures no longer hold
        (out_dir / _FAILURES).unlink(missing_ok=True)
        _record(out_dir, [], removed=[_FAILURES])
    if export_bop:
        write_bop(config, out_dir)
    return failures


def summarise_failures(failures: dict[int, str], shown: int = 3) -> str:
    """The ``shown`` most common reasons items failed, with their counts, on one line (for the CLI)."""
    counts = Counter(failures.values()).most_common()
    text = "; ".join(f"{n}× {reason}" for reason, n in counts[:shown])
    rest = sum(n for _, n in counts[shown:])
    return text + (f"; {rest} more with other reasons" if rest else "")


def write_bop(config: DatasetConfig, out_dir: Path | str) -> Path:
    """The BOP layout of a generated dataset: ``bop/000000/{scene_camera,scene_gt}.json, gray/*.png``.

    cam_K row-major, depth_scale 1 (no depth maps), cam_R_m2c row-major, cam_t_m2c in mm; the
    target is object ``BOP_OBJECT_ID``. The files are recorded in the manifest before they are written.

    Raises
    ------
    ValueError
        If ``out_dir`` has no checkerpose manifest.
    FileExistsError
        If a file checkerpose did not write is where the export goes.
    """
    out_dir = Path(out_dir)
    manifest = read_own_manifest(out_dir)
    if manifest is None:
        raise ValueError(f"expected a generated dataset in {out_dir}, found no {_MANIFEST}")
    made = [f"{i:06d}" for i in range(config.count) if (out_dir / f"{i:06d}.json").exists()]
    names = _bop_files(made, config.sensor_format)
    owned = _owned(manifest)  # once: it lists every item's files
    foreign = [n for n in _existing(out_dir, names) if n not in owned or not _inside(out_dir, n)]
    if foreign:
        raise FileExistsError(f"{out_dir} holds files checkerpose did not write where the BOP export goes: "
                              f"{', '.join(foreign[:5])}; move them away")
    _record(out_dir, names)
    scene_dir = out_dir / _BOP_SCENE
    gray = scene_dir / "gray"
    gray.mkdir(parents=True, exist_ok=True)
    scene_camera, scene_gt = {}, {}
    for item_id in made:
        truth = json.loads((out_dir / f"{item_id}.json").read_text())
        key = str(int(item_id))
        scene_camera[key] = {"cam_K": np.ravel(truth["K"]).tolist(), "depth_scale": 1.0}
        scene_gt[key] = [{"obj_id": BOP_OBJECT_ID, "cam_R_m2c": np.ravel(truth["R"]).tolist(),
                          "cam_t_m2c": list(truth["t"])}]
        if config.sensor_format == "png":
            with atomic_path(gray / f"{item_id}.png", force=True) as temporary:
                shutil.copyfile(item_paths(out_dir, item_id)["image"], temporary)
    write_json(scene_dir / "scene_camera.json", scene_camera, force=True)
    write_json(scene_dir / "scene_gt.json", scene_gt, force=True)
    return scene_dir
