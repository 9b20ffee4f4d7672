"""Dataset generation: a config → N rendered items with exact ground truth, deterministic and resumable.

* Each item's seed is ``SeedSequence(root_seed, spawn_key=(i,))``: its pose,
  its render and its noise depend on nothing but the config and i — not on
  the worker that made it or when.
* Every file is written to a temporary name and renamed; an item's JSON is
  written last, so an item is complete exactly when its JSON exists. Re-running
  skips complete items and removes temporary files a killed run left.
* ``manifest.json`` holds the config, its hash, the root seed and the
  versions; a folder made from another config is refused unless ``force``.
* Work goes through a ``concurrent.futures.Executor``: a local process pool,
  or ``dask.distributed.Client(address).get_executor()``. Each worker sets
  its own thread counts (Dr.Jit, OpenCV, numba) so workers × threads ≤ cores.
"""

from __future__ import annotations

import hashlib
import importlib.resources
import json
import shutil
import tomllib
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from checkerpose import Camera, Pose, Target, __version__
from checkerpose.eval.parallel import parallel_map
from checkerpose.io import write_json
from checkerpose.render import CheckerScene, RenderSettings
from checkerpose.render.output import item_paths, photograph
from checkerpose.render.sensor import NOISE_LEVELS, SensorModel
from checkerpose.rotations import matrix_from_rotation_vector

__all__ = ["DatasetConfig", "load_dataset_config", "generate", "DATASET_PRESETS", "item_pose", "BOP_OBJECT_ID"]

DATASET_PRESETS = ("horn1999", "small")
BOP_OBJECT_ID = 1

_KEYS = {
    "": {"name", "description", "count", "seed", "camera", "target", "poses", "render", "sensor"},
    "camera": {"focal_mm", "pixel_um", "width", "height", "principal_point"},
    "target": {"squares_x", "squares_y", "square_mm", "margin_mm"},
    "poses": {"distance_mm", "tilt_deg", "roll_deg", "azimuth_deg", "offset_fraction", "list"},
    "render": {"spp", "lighting", "sampler", "rfilter", "black", "white", "background", "environment", "crop",
               "aperture_radius_mm"},
    "sensor": {"noise", "blur_sigma_px", "bits", "exposure", "format"},
}


def _check(table: dict, section: str) -> None:
    if not isinstance(table, dict):
        raise ValueError(f"expected [{section}] to be a table, found {type(table).__name__}")
    unknown = set(table) - _KEYS[section]
    if unknown:
        where = f"[{section}]" if section else "the top level"
        raise ValueError(f"unknown key(s) {sorted(unknown)} in {where}; expected some of {sorted(_KEYS[section])}")


def _range(table: dict, key: str, low: float, high: float, default: tuple[float, float]) -> tuple[float, float]:
    value = table.get(key, list(default))
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value, value]
    if (not isinstance(value, list) or len(value) != 2
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        raise ValueError(f"expected [poses].{key} to be a number or [min, max], found {value!r}")
    lo, hi = float(value[0]), float(value[1])
    if not (low <= lo <= hi <= high):
        raise ValueError(f"expected [poses].{key} within [{low:g}, {high:g}] with min ≤ max, found {value!r}")
    return lo, hi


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
    """Validate a config dict; errors name the key."""
    _check(raw, "")
    for section in ("camera", "target"):
        if section not in raw:
            raise ValueError(f"missing section [{section}]")
    for section in ("camera", "target", "poses", "render", "sensor"):
        _check(raw.get(section, {}), section)
    count = raw.get("count", 1)
    if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= 10_000_000:
        raise ValueError(f"expected count to be an integer in [1, 10000000], found {count!r}")
    seed = raw.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"expected seed to be a non-negative integer, found {seed!r}")
    cam = raw["camera"]
    for key in ("focal_mm", "pixel_um", "width", "height"):
        if key not in cam:
            raise ValueError(f"missing key [camera].{key}")
    camera = Camera.from_physical(cam["focal_mm"], cam["pixel_um"], cam["width"], cam["height"],
                                  tuple(cam["principal_point"]) if "principal_point" in cam else None)
    tgt = raw["target"]
    for key in ("squares_x", "squares_y", "square_mm"):
        if key not in tgt:
            raise ValueError(f"missing key [target].{key}")
    target = Target(tgt["squares_x"], tgt["squares_y"], tgt["square_mm"], tgt.get("margin_mm", tgt["square_mm"]))
    poses = raw.get("poses", {})
    if "list" in poses:
        for k, entry in enumerate(poses["list"]):
            if set(entry) != {"rvec", "tvec"} or len(entry["rvec"]) != 3 or len(entry["tvec"]) != 3:
                raise ValueError(f"expected [poses].list[{k}] to have rvec [3] and tvec [3], found {entry!r}")
    else:
        _range(poses, "distance_mm", 1e-3, 1e9, (1600.0, 1600.0))
        _range(poses, "tilt_deg", 0.0, 85.0, (60.0, 60.0))
        _range(poses, "roll_deg", -360.0, 360.0, (-180.0, 180.0))
        _range(poses, "azimuth_deg", -360.0, 360.0, (0.0, 0.0))
        _range(poses, "offset_fraction", 0.0, 1.0, (0.0, 0.0))
    render = RenderSettings(**raw.get("render", {}))
    sensor_table = dict(raw.get("sensor", {}))
    sensor_format = sensor_table.pop("format", "png")
    if sensor_format not in ("png", "exr"):
        raise ValueError(f"expected [sensor].format 'png' or 'exr', found {sensor_format!r}")
    noise = sensor_table.pop("noise", "none")
    if noise not in NOISE_LEVELS:
        raise ValueError(f"expected [sensor].noise in {list(NOISE_LEVELS)}, found {noise!r}")
    blur = sensor_table.pop("blur_sigma_px", 0.0)
    sensor = SensorModel.from_names(noise, blur if blur else "none", **sensor_table)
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
        text = path.read_text()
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
    distance = rng.uniform(*_range(poses, "distance_mm", 1e-3, 1e9, (1600.0, 1600.0)))
    tilt = np.radians(rng.uniform(*_range(poses, "tilt_deg", 0.0, 85.0, (60.0, 60.0))))
    roll = np.radians(rng.uniform(*_range(poses, "roll_deg", -360.0, 360.0, (-180.0, 180.0))))
    azimuth = np.radians(rng.uniform(*_range(poses, "azimuth_deg", -360.0, 360.0, (0.0, 0.0))))
    offset = _range(poses, "offset_fraction", 0.0, 1.0, (0.0, 0.0))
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
    return index, ""


def _complete(out_dir: Path, index: int, sensor_format: str) -> bool:
    return all(p.exists() for p in item_paths(out_dir, f"{index:06d}", sensor_format).values())


def _remove_temporaries(out_dir: Path) -> None:
    for leftover in out_dir.glob(".*.tmp*"):
        leftover.unlink(missing_ok=True)


def manifest_document(config: DatasetConfig) -> dict:
    import drjit as dr
    import mitsuba as mi

    return {
        "schema": "checkerpose.dataset/1",
        "name": config.name,
        "config": config.raw,
        "config_sha256": config.digest,
        "seed": config.seed,
        "count": config.count,
        "items": [f"{i:06d}" for i in range(config.count)],
        "versions": {"checkerpose": __version__, "mitsuba": mi.__version__, "drjit": dr.__version__},
    }


def _prepare_folder(config: DatasetConfig, out_dir: Path, force: bool) -> None:
    manifest = out_dir / "manifest.json"
    if manifest.exists():
        existing = json.loads(manifest.read_text())
        if existing.get("config_sha256") != config.digest:
            if not force:
                raise FileExistsError(
                    f"{out_dir} holds a dataset made from another config (sha256 {existing.get('config_sha256', '?')[:12]}…, "
                    f"this one {config.digest[:12]}…); pass --force to replace it"
                )
            for path in out_dir.iterdir():
                if path.is_dir():
                    shutil.rmtree(path)
                else:
                    path.unlink()
    elif out_dir.exists() and any(out_dir.iterdir()) and not force:
        raise FileExistsError(f"{out_dir} is not empty and has no checkerpose manifest; pass --force to use it")
    out_dir.mkdir(parents=True, exist_ok=True)
    _remove_temporaries(out_dir)
    write_json(manifest, manifest_document(config), force=True)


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

    Parameters
    ----------
    config : DatasetConfig
    out_dir : path
    workers : int
        Local worker processes when no executor is given (1: in this process).
    executor : Executor, optional
        e.g. ``dask.distributed.Client(address).get_executor()``.
    force : bool
        Replace a dataset made from another config.
    progress : bool
    export_bop : bool
        Also write the BOP layout under ``out_dir/bop``.

    Returns
    -------
    dict of int to str
        Items that could not be made, with the reason.
    """
    out_dir = Path(out_dir)
    if int(workers) != workers or workers < 1:
        raise ValueError(f"expected workers to be a positive integer, found {workers!r}")
    _prepare_folder(config, out_dir, force)
    todo = [(config.raw, i, str(out_dir)) for i in range(config.count) if not _complete(out_dir, i, config.sensor_format)]
    failures: dict[int, str] = {}
    with tqdm(total=len(todo), desc=f"generate {config.name}", unit="image", disable=not progress) as bar:
        for index, reason in parallel_map(make_item, todo, workers, executor):
            if reason:
                failures[index] = reason
            bar.update(1)
    if failures:
        write_json(out_dir / "failures.json", {f"{i:06d}": r for i, r in sorted(failures.items())}, force=True)
    if export_bop:
        write_bop(config, out_dir)
    return failures


def write_bop(config: DatasetConfig, out_dir: Path) -> Path:
    """The BOP layout of a generated dataset: ``bop/000000/{scene_camera,scene_gt}.json, gray/*.png``.

    cam_K row-major, depth_scale 1 (no depth maps), cam_R_m2c row-major, cam_t_m2c in mm; the
    target is object ``BOP_OBJECT_ID``.
    """
    scene_dir = out_dir / "bop" / "000000"
    gray = scene_dir / "gray"
    gray.mkdir(parents=True, exist_ok=True)
    scene_camera, scene_gt = {}, {}
    for index in range(config.count):
        truth_path = out_dir / f"{index:06d}.json"
        if not truth_path.exists():
            continue
        truth = json.loads(truth_path.read_text())
        key = str(index)
        scene_camera[key] = {"cam_K": np.ravel(truth["K"]).tolist(), "depth_scale": 1.0}
        scene_gt[key] = [{"obj_id": BOP_OBJECT_ID, "cam_R_m2c": np.ravel(truth["R"]).tolist(),
                          "cam_t_m2c": list(truth["t"])}]
        if truth["image"].endswith(".png"):
            shutil.copyfile(out_dir / truth["image"], gray / f"{index:06d}.png")
    write_json(scene_dir / "scene_camera.json", scene_camera, force=True)
    write_json(scene_dir / "scene_gt.json", scene_gt, force=True)
    return scene_dir
