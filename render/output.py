"""Photograph one item: render, apply the sensor, write radiance EXR, sensor PNG/EXR and ground truth JSON.

Files per item in the output folder (every one written to a temporary name
and renamed):

* ``<id>.exr`` — the noise-free linear radiance, float32, channel ``Y``;
  header attributes ``checkerpose_K``, ``checkerpose_pose`` (JSON strings,
  full precision) and ``checkerpose_version``.
* ``<id>.png`` — the sensor image, 16-bit: DN · 2^(16 − bits); or
  ``<id>_sensor.exr`` (float32 DN / (2^bits − 1)) with ``sensor_format="exr"``.
* ``<id>.json`` — the ground truth (see README, "Rendering").
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import OpenEXR

from checkerpose import Camera, Pose, Target
from checkerpose.io import atomic_path, refuse_existing, write_json
from checkerpose.projection import project
from checkerpose.provenance import provenance
from checkerpose.render.scene import CheckerScene
from checkerpose.render.sensor import SensorModel
from checkerpose.truth import TRUTH_SCHEMA  # the format run reads: checkerpose/truth.py

__all__ = ["item_paths", "photograph", "read_exr", "write_exr"]


def write_exr(path: Path, image: np.ndarray, attributes: dict[str, str], force: bool = False) -> None:
    """A single-channel float32 EXR (channel ``Y``) with string header attributes, atomically."""
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage, **attributes}
    with atomic_path(path, force) as temporary:
        with OpenEXR.File(header, {"Y": np.ascontiguousarray(image, dtype=np.float32)}) as exr:
            exr.write(str(temporary))


def read_exr(path: Path) -> tuple[np.ndarray, dict]:
    """The ``Y`` channel and the header of an EXR written by :func:`write_exr`."""
    with OpenEXR.File(str(path)) as exr:
        return np.array(exr.channels()["Y"].pixels), dict(exr.header())


def item_paths(out_dir: Path, item_id: str, sensor_format: str = "png") -> dict[str, Path]:
    sensor_name = f"{item_id}.png" if sensor_format == "png" else f"{item_id}_sensor.exr"
    return {
        "radiance": out_dir / f"{item_id}.exr",
        "image": out_dir / sensor_name,
        "truth": out_dir / f"{item_id}.json",
    }


def ground_truth(camera: Camera, target: Target, pose: Pose) -> dict:
    """The geometric ground truth: intrinsics, pose, object points and their exact projections.

    The format (schema :data:`checkerpose.truth.TRUTH_SCHEMA`, the keys ``run`` requires) is defined and
    validated in :mod:`checkerpose.truth`."""
    object_points = target.corners()
    return {
        "schema": TRUTH_SCHEMA,
        "K": camera.K.tolist(),
        "width": camera.width,
        "height": camera.height,
        "R": pose.R.tolist(),
        "t": pose.t.tolist(),
        "quaternion": pose.quaternion.tolist(),
        "rvec": pose.rvec.tolist(),
        "target": target.to_dict(),
        "pattern": list(target.pattern),
        "object_points": object_points.tolist(),
        "corners": project(object_points, pose, camera).tolist(),
        "conventions": "OpenCV camera frame and pixel centres at integers; X_c = R X_t + t, mm; "
        "quaternion (w, x, y, z); corners in Target.corners() order (row-major from the top-left)",
    }


def photograph(
    scene: CheckerScene,
    pose: Pose,
    sensor: SensorModel,
    seed: int,
    out_dir: Path | str,
    item_id: str,
    *,
    sensor_format: str = "png",
    force: bool = False,
) -> dict:
    """Render ``pose``, apply ``sensor`` and write the item's three files.

    Parameters
    ----------
    scene : CheckerScene
    pose : Pose
    sensor : SensorModel
    seed : int
        Root seed of the item: Mitsuba's sampler and the sensor noise draw
        independent streams from ``SeedSequence(seed)``.
    out_dir : path
    item_id : str
        File stem; letters, digits, ``-`` and ``_``.
    sensor_format : {"png", "exr"}
    force : bool
        Overwrite existing files of the same item.

    Returns
    -------
    dict
        The ground truth as written.

    Raises
    ------
    ValueError
        Bad id or format, target behind the camera or outside the view — before anything is rendered.
    checkerpose.io.ExistingFileError
        If an item file exists and ``force`` is false (a FileExistsError).
    """
    if not item_id or not all(ch.isalnum() or ch in "-_" for ch in item_id):
        raise ValueError(f"expected an item id of letters, digits, '-' and '_', found {item_id!r}")
    if sensor_format not in ("png", "exr"):
        raise ValueError(f"expected sensor_format 'png' or 'exr', found {sensor_format!r}")
    out_dir = Path(out_dir)
    paths = item_paths(out_dir, item_id, sensor_format)
    scene.window(pose)  # refuses a target behind the camera or outside the view before rendering
    refuse_existing(list(paths.values()), force)
    render_stream, noise_stream = np.random.SeedSequence(seed).spawn(2)
    render_seed = int(render_stream.generate_state(1)[0])
    radiance = scene.render(pose, seed=render_seed)
    digital = sensor.apply(radiance, noise_stream)

    versions = scene.versions | provenance(("checkerpose",))  # the renderer's, then checkerpose's
    truth = ground_truth(scene.camera, scene.target, pose)
    truth.update(
        image=paths["image"].name,
        radiance=paths["radiance"].name,
        render=scene.settings.to_dict()
        | {"texels_per_square": scene.texels_per_square, "window": list(scene.window(pose))},
        sensor=sensor.to_dict()
        | {"format": sensor_format, "png_shift": 16 - sensor.bits if sensor_format == "png" else None},
        seed=int(seed),
        versions=versions,
    )
    attributes = {
        "checkerpose_K": json.dumps(truth["K"]),
        "checkerpose_pose": json.dumps({"R": truth["R"], "t": truth["t"]}),
        "checkerpose_version": versions["checkerpose"],
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    write_exr(paths["radiance"], radiance, attributes, force=True)
    if sensor_format == "png":
        with atomic_path(paths["image"], force=True) as temporary:
            shifted = (digital.astype(np.uint32) << (16 - sensor.bits)).astype(np.uint16)
            if not cv2.imwrite(str(temporary), shifted):
                raise OSError(f"OpenCV could not write {paths['image']}")
    else:
        write_exr(paths["image"], digital.astype(np.float32) / sensor.max_dn, attributes, force=True)
    write_json(paths["truth"], truth, force=True)  # last: a complete JSON marks a complete item
    return truth
