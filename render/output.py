"""Photograph one item: render, apply the sensor, write radiance EXR, sensor PNG/EXR and ground truth JSON.

Files per item in the output folder (every one written to a temporary name
and renamed):

* ``<id>.exr`` — the noise-free linear radiance, float32, channel ``Y``;
  header attributes ``checkerpose_K``, ``checkerpose_pose`` (JSON strings,
  full precision) and ``checkerpose_version``.
* ``<id>.png`` — the sensor image, 16-bit: DN · 2^(16 − bits) (bits of the sensor image: 8 after
  the sRGB tone curve); or ``<id>_sensor.exr`` (float32 DN / (2^bits − 1)) with
  ``sensor_format="exr"``; or ``<id>.jpg`` (8-bit grey) with a sensor's ``jpeg_quality`` > 0.
* ``<id>_raw.png`` — with a sensor's ``bayer`` set: the raw Bayer mosaic, 16-bit, DN · 2^(16 − bits).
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
from checkerpose.render.motion import TRUTH_AT, MotionBlur, check_subframes, render_motion_blur
from checkerpose.render.scene import CheckerScene
from checkerpose.render.sensor import SensorModel
from checkerpose.truth import TRUTH_SCHEMA  # the format run reads: checkerpose/truth.py

__all__ = ["item_file_names", "item_paths", "photograph", "read_exr", "stale_files", "write_exr"]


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


def item_paths(
    out_dir: Path, item_id: str, sensor_format: str = "png", sensor: SensorModel | None = None
) -> dict[str, Path]:
    """The item's files: ``radiance``, ``image``, ``raw_image`` (only with a Bayer ``sensor``) and ``truth``.

    ``image`` is ``<id>.jpg`` for a ``sensor`` with ``jpeg_quality`` > 0, else ``<id>.png``
    (``sensor_format="png"``) or ``<id>_sensor.exr``; ``raw_image`` is ``<id>_raw.png``, the Bayer mosaic.
    Without ``sensor``: the files of a sensor at its defaults (no JPEG, no mosaic).
    """
    if sensor is not None and sensor.jpeg_quality > 0:
        sensor_name = f"{item_id}.jpg"
    else:
        sensor_name = f"{item_id}.png" if sensor_format == "png" else f"{item_id}_sensor.exr"
    paths = {"radiance": out_dir / f"{item_id}.exr", "image": out_dir / sensor_name}
    if sensor is not None and sensor.bayer != "none":
        paths["raw_image"] = out_dir / f"{item_id}_raw.png"
    return paths | {"truth": out_dir / f"{item_id}.json"}


#: Ids an item may not take: ``<id>.json`` would be a dataset's manifest or failure list.
RESERVED_IDS = frozenset({"manifest", "failures"})

#: The truth's keys that name the files of an item.
FILE_KEYS = ("image", "raw_image", "radiance")


def item_file_names(item_id: str) -> set[str]:
    """Every image file name :func:`photograph` may write for ``item_id`` (whatever its sensor and format)."""
    return {f"{item_id}{tail}" for tail in (".exr", ".png", "_sensor.exr", ".jpg", "_raw.png")}


def stale_files(out_dir: Path, item_id: str, keep: list[Path]) -> list[Path]:
    """The files the item's existing truth JSON names (:data:`FILE_KEYS`) that a new item would not write.

    Only names :func:`photograph` writes for ``item_id`` (:func:`item_file_names`), directly in ``out_dir``,
    are returned, and only when the truth is one :func:`photograph` wrote — the truth schema is not enough (a
    user may write truth files for their own photographs): it must also name ``<id>.exr`` as its radiance and
    carry the renderer's ``render`` settings and ``versions`` (with mitsuba's). A truth that cannot be read,
    is not a render's, or names any other path leaves nothing to remove. ``keep``: the new item's files.
    """
    truth_path = out_dir / f"{item_id}.json"
    try:
        document = json.loads(truth_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []
    if not isinstance(document, dict) or document.get("schema") != TRUTH_SCHEMA:
        return []
    versions = document.get("versions")
    rendered = (
        document.get("radiance") == f"{item_id}.exr"
        and isinstance(document.get("render"), dict)
        and isinstance(versions, dict)
        and "mitsuba" in versions
    )
    if not rendered:  # a truth checkerpose's renderer did not write: its files are the user's
        return []
    names = {document.get(key) for key in FILE_KEYS} & item_file_names(item_id)
    kept = {path.name for path in keep}
    return [out_dir / name for name in sorted(names - kept) if (out_dir / name).is_file()]


def ground_truth(camera: Camera, target: Target, pose: Pose) -> dict:
    """The geometric ground truth: intrinsics, pose, object points and their exact projections.

    The format (schema :data:`checkerpose.truth.TRUTH_SCHEMA`, the keys ``run`` requires) is defined and
    validated in :mod:`checkerpose.truth`.

    With lens distortion it also holds ``dist`` (the coefficients in OpenCV's order, as
    ``cv2.projectPoints`` / ``cv2.fisheye.projectPoints`` take them) and ``camera_model`` (``"opencv"`` or
    ``"fisheye"``), and ``corners`` are the distorted projections, exactly OpenCV's.

    Raises
    ------
    ValueError
        With distortion, if an inner corner is past a fold of the lens model, in the image or out of it
        (:func:`~checkerpose.render.distorted_sensor.check_corners_in_lens`: the criterion with which ``run``
        refuses a truth), or one that projects into the image is not the point seen there
        (:func:`~checkerpose.render.distorted_sensor.check_board_in_lens`).
    """
    from checkerpose.render.distorted_sensor import check_board_in_lens, check_corners_in_lens

    object_points = target.corners()
    if camera.is_distorted:  # a corner past a fold of the lens would be reported where it is not seen
        check_corners_in_lens(camera, target, pose)
        check_board_in_lens(camera, pose.apply(object_points))
    lens = {"dist": list(camera.distortion), "camera_model": camera.model} if camera.is_distorted else {}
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
    } | lens


def _write_png16(path: Path, digital: np.ndarray, bits: int) -> None:
    """``digital`` (DN of ``bits`` bits) as a 16-bit PNG, DN · 2^(16 − bits), atomically (overwriting)."""
    with atomic_path(path, force=True) as temporary:
        shifted = (digital.astype(np.uint32) << (16 - bits)).astype(np.uint16)
        if not cv2.imwrite(str(temporary), shifted):
            raise OSError(f"OpenCV could not write {path}")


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
    motion: MotionBlur | None = None,
) -> dict:
    """Render ``pose``, apply ``sensor`` and write the item's files (:func:`item_paths`).

    Parameters
    ----------
    scene : CheckerScene
    pose : Pose
        The target's pose; with ``motion``, its pose at mid-exposure (the ground truth).
    sensor : SensorModel
        Its chain runs with the scene's camera (vignetting). With ``bayer`` set, the raw mosaic is written
        too (``<id>_raw.png``, 16-bit, DN · 2^(16 − bits)); with ``jpeg_quality`` > 0 the sensor image is
        the JPEG file itself (``<id>.jpg``, 8-bit grey).
    seed : int
        Root seed of the item: Mitsuba's sampler and the sensor noise draw
        independent streams from ``SeedSequence(seed)``.
    out_dir : path
    item_id : str
        File stem; letters, digits, ``-`` and ``_``.
    sensor_format : {"png", "exr"}
        How a sensor image without JPEG is written; JPEG needs "png" (the default).
    force : bool
        Overwrite existing files of the same item, and remove those of its files the existing truth JSON
        names that this item does not write (:func:`stale_files`: a JPEG or a mosaic of an earlier render).
    motion : MotionBlur, optional
        The target's motion during the exposure: the radiance is the mean of the sub-frame renders
        (:func:`~checkerpose.render.motion.render_motion_blur`), recorded in the truth as ``motion``.

    Returns
    -------
    dict
        The ground truth as written: ``image`` and ``raw_image`` (None without a mosaic) name the files
        written; ``motion`` is the motion's fields and ``"truth": "pose at mid-exposure"`` (None when still).

    Raises
    ------
    ValueError
        Bad id or format, target behind the camera or outside the view (at any sub-frame) — before anything
        is rendered.
    checkerpose.io.ExistingFileError
        If an item file exists and ``force`` is false (a FileExistsError).
    """
    if not item_id or not all(ch.isalnum() or ch in "-_" for ch in item_id):
        raise ValueError(f"expected an item id of letters, digits, '-' and '_', found {item_id!r}")
    if item_id.lower() in RESERVED_IDS:  # its truth would replace a dataset's own file
        raise ValueError(
            f"expected an item id other than {sorted(RESERVED_IDS)} (a dataset's own files), found {item_id!r}"
        )
    if sensor_format not in ("png", "exr"):
        raise ValueError(f"expected sensor_format 'png' or 'exr', found {sensor_format!r}")
    if sensor.jpeg_quality > 0 and sensor_format != "png":
        raise ValueError(
            f"expected sensor_format 'png' with jpeg_quality {sensor.jpeg_quality} (the sensor image is then the "
            f"JPEG file), found {sensor_format!r}"
        )
    out_dir = Path(out_dir)
    paths = item_paths(out_dir, item_id, sensor_format, sensor)
    scene.window(pose)  # refuses a target behind the camera or outside the view before rendering
    if motion is not None and not motion.is_static:
        check_subframes(scene, motion, pose)
    sensor.check_camera(scene.camera)
    refuse_existing(list(paths.values()), force)
    stale = stale_files(out_dir, item_id, list(paths.values())) if force else []
    render_stream, noise_stream = np.random.SeedSequence(seed).spawn(2)
    render_seed = int(render_stream.generate_state(1)[0])
    if motion is None:
        radiance = scene.render(pose, seed=render_seed)
    else:
        radiance = render_motion_blur(scene, motion, pose, render_seed)
    developed = sensor.develop(radiance, noise_stream, camera=scene.camera)
    digital = developed.image

    versions = scene.versions | provenance(("checkerpose",))  # the renderer's, then checkerpose's
    truth = ground_truth(scene.camera, scene.target, pose)
    jpeg = sensor.jpeg_quality > 0
    truth.update(
        image=paths["image"].name,
        raw_image=paths["raw_image"].name if "raw_image" in paths else None,
        radiance=paths["radiance"].name,
        render=scene.settings.to_dict()
        | {"texels_per_square": scene.texels_per_square, "window": list(scene.window(pose))},
        sensor=sensor.to_dict()
        | {
            "format": "jpeg" if jpeg else sensor_format,
            "png_shift": 16 - developed.image_bits if sensor_format == "png" and not jpeg else None,
            "image_bits": developed.image_bits,
            "raw_png_shift": 16 - developed.raw_bits if "raw_image" in paths else None,
        },
        motion=None if motion is None else motion.to_dict() | {"truth": TRUTH_AT},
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
    if "raw_image" in paths:
        _write_png16(paths["raw_image"], developed.raw, developed.raw_bits)
    if jpeg:  # the very JPEG file the chain decoded its sensor image from
        with atomic_path(paths["image"], force=True) as temporary:
            temporary.write_bytes(developed.jpeg)
    elif sensor_format == "png":
        _write_png16(paths["image"], digital, developed.image_bits)
    else:
        write_exr(paths["image"], digital.astype(np.float32) / (2**developed.image_bits - 1), attributes, force=True)
    write_json(paths["truth"], truth, force=True)  # last: a complete JSON marks a complete item
    for path in stale:  # the replaced item's files this one does not write (its JPEG, its mosaic)
        path.unlink(missing_ok=True)
    return truth
