"""Finding the items to score and reading their images.

An item is a generated one (``<id>.json`` ground truth, :mod:`checkerpose.truth`, beside its sensor
image) or a photograph in a folder with a camera file (K, image size, lens distortion, the board). Either
way the item's :class:`~checkerpose.Camera` carries the lens distortion (``dist`` and ``camera_model``,
:func:`checkerpose.truth.parse_lens`). An item whose files cannot be trusted is still an :class:`Item`,
with ``problem`` set: the run records it as failed rows with that reason and never scores it.

This module imports no stage (no detector, estimator or renderer); OpenCV and OpenEXR only to read an
image.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from checkerpose import Camera, Pose, Target
from checkerpose.eval.manifest import FAILURES_FILE, MANIFEST_FILE, ManifestError, read_failures, read_manifest
from checkerpose.eval.pipeline import to_grey
from checkerpose.io import (
    Argument,
    JSONFileError,
    WordedError,
    WordedValueError,
    json_kind,
    path_inside,
    read_json,
)
from checkerpose.truth import (
    TruthError,
    camera_from_K,
    check_board_size,
    check_lens_over_image,
    is_truth_schema,
    number_array,
    parse_lens,
    parse_target,
    parse_truth,
    positive_int,
)
from checkerpose.visibility import Occluder

__all__ = [
    "IMAGE_SUFFIXES",
    "RESERVED_FILES",
    "Item",
    "ManifestWarning",
    "SkippedFilesWarning",
    "find_items",
    "read_image",
]

# The arguments of find_items named in messages (checkerpose.io.WordedError); a command's option may word them.
_CAMERA_FILE, _TARGET = Argument("camera_file"), Argument("target")

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".exr")
#: Files of a dataset folder that are not items.
RESERVED_FILES = (MANIFEST_FILE, FAILURES_FILE)


class SkippedFilesWarning(UserWarning):
    """Files in a dataset folder that are not checkerpose items (no truth schema) were skipped."""


class ManifestWarning(UserWarning):
    """A dataset folder's checkerpose manifest is damaged: only the items it lists are used (the message names
    the file and the damaged key)."""


@dataclass(frozen=True)
class Item:
    """One image to score: its path, camera (with its lens distortion), target and (optionally) its truth.

    Attributes
    ----------
    name : str
        The item's id (its file stem).
    image_path : str
        The sensor image ("" when the item has a problem before one is known).
    camera : Camera or None
        The intrinsics and the lens distortion (``camera.is_distorted``): the truth's or the camera file's.
    target : Target or None
    pose : Pose or None
        The true pose (generated items).
    corners : ndarray, shape (N, 2), or None
        The exact projections of the target's inner corners (ground truth), pixels.
    problem : str
        Why the item cannot be scored ("" when it can); then camera and target may be None.
    source : str
        The file the camera (and size) came from: ``<id>.json`` or the camera file.
    sensor : dict
        The sensor settings the truth records (its ``sensor`` object, JSON values; empty for a photograph).
    raw_image_path : str or None
        The raw image (the Bayer mosaic ``render`` writes beside a colour-filtered item): the truth's
        ``raw_image`` inside the item's folder (refused, like ``image``, when it leads out of it); None when the
        truth names none, and for a photograph.
    visible : ndarray of bool, shape (N,), or None
        Which corners the image shows, from the truth's exact geometry (in the frame by its margin and clear of
        an occluder: :func:`checkerpose.visibility.visible_corners`); None for a photograph.
    pipeline : dict or None
        The truth's ``pipeline`` record: the image pipeline ``generate`` already applied to the sensor image
        (``function``, ``file``, ``sha256``, ``dtype``); None when it applied none, and for a photograph.
    render : dict or None
        The truth's ``render`` record as written (the renderer's settings: radiances, spp, aperture, …, JSON
        values): what the photometric bound models the image with (:mod:`checkerpose.eval.photometric`); None
        when the truth has none, and for a photograph. Kept as written even when it is not an object: only the
        bound reads it, and it says why it cannot use it.
    motion : dict or None
        The truth's ``motion`` record as written (the target's motion during the exposure, kept as written like
        ``render``); None for a still target (``null`` or absent), and for a photograph.
    occluder : Occluder or None
        The card in front of the board (:class:`checkerpose.visibility.Occluder`), from the truth; None when
        there is none, and for a photograph.
    """

    name: str
    image_path: str
    camera: Camera | None
    target: Target | None
    pose: Pose | None = None
    corners: np.ndarray | None = None
    problem: str = ""
    source: str = ""
    sensor: dict = field(default_factory=dict)
    raw_image_path: str | None = None
    pipeline: dict | None = None
    visible: np.ndarray | None = None
    render: dict | object | None = None
    motion: dict | object | None = None
    occluder: Occluder | None = None


def _read_json(path: Path, what: str) -> tuple[object, str]:
    """(document, "") or (None, what is wrong with the file, without its name)."""
    try:
        return read_json(path, what), ""
    except FileNotFoundError as error:
        return None, f"cannot be read ({error.strerror or error})"
    except JSONFileError as error:
        readable = path.is_file() and os.access(path, os.R_OK)
        return None, f"not valid JSON ({error.problem})" if readable else f"cannot be read ({error.problem})"


def _listed(folder: Path) -> tuple[set[str], dict[str, str]]:
    """Item ids the folder's checkerpose manifest lists and the reasons in its failures.json.

    Both are empty without a manifest or with one that is not checkerpose's. A damaged one (a key that
    cannot be trusted) still lists its ``items`` when they are a list of strings, with a
    :class:`ManifestWarning` naming the file and the damaged key, so that an item it lists without its
    JSON is still a failed row; a :class:`~checkerpose.eval.manifest.ManifestError` (a ValueError) naming
    ``items`` when they are not.
    """
    try:
        manifest = read_manifest(folder)
    except ManifestError as error:
        if error.foreign:
            return set(), {}
        items = error.document.get("items")
        if not isinstance(items, list) or not all(isinstance(item, str) for item in items):
            found = f"{items!r:.80}" if "items" in error.document else "no such key"
            raise ManifestError(
                error.path,
                f"{error.path} is damaged: key 'items': expected a list of item ids (strings), found {found}; "
                "cannot tell which items to expect",
                foreign=False,
                document=error.document,
            ) from None
        warnings.warn(
            f"{error}; the {len(items)} item(s) it lists are expected (one listed without its JSON is a failed "
            "row), the rest of it is not used",
            ManifestWarning,
            stacklevel=4,
        )
        return set(items), read_failures(folder)
    return (set(manifest.items), dict(manifest.failures)) if manifest is not None else (set(), {})


def _is_item(folder: Path, stem: str, document: object, listed: set[str]) -> bool:
    """Whether ``<stem>.json`` is meant as a checkerpose item (then a broken one is a failed row):
    the manifest lists it, or its schema is checkerpose's truth, or its image is beside it, or it holds
    the truth's K and corners (datasets written before the schema key)."""
    if stem in listed:
        return True
    schema = document.get("schema") if isinstance(document, dict) else None
    if schema is not None:
        return is_truth_schema(schema)
    if any((folder / name).exists() for name in (f"{stem}.png", f"{stem}.jpg", f"{stem}.exr", f"{stem}_sensor.exr")):
        return True
    return isinstance(document, dict) and {"K", "corners"} <= set(document)


def _truth_item(folder: Path, truth_path: Path, document: object, problem: str) -> Item:
    """The item of one truth JSON; :class:`~checkerpose.truth.TruthError` names the file and what is wrong."""
    where = truth_path.name
    if problem:
        raise TruthError(f"{where}: {problem}")
    truth = parse_truth(document, where)
    image_path = _inside(folder, "image", truth.image, where)
    raw_path = None if truth.raw_image is None else _inside(folder, "raw_image", truth.raw_image, where)
    return Item(
        truth_path.stem,
        str(image_path),
        truth.camera,
        truth.target,
        pose=truth.pose,
        corners=truth.corners,
        source=where,
        sensor=truth.sensor,
        raw_image_path=None if raw_path is None else str(raw_path.resolve()),
        pipeline=truth.pipeline,
        visible=truth.visible,
        render=_record(document, "render"),
        motion=_record(document, "motion"),
        occluder=truth.occluder,
    )


def _record(document: dict, key: str) -> dict | object | None:
    """The truth's ``key`` record as written (an object copied), None when absent or null. Read only by the
    photometric bound, which refuses one that is not an object with the reason (never reads it as absent)."""
    value = document.get(key)
    return dict(value) if isinstance(value, dict) else value


def _inside(folder: Path, key: str, name: str, where: str) -> Path:
    """``folder / name`` for the truth's ``key`` (``image``, ``raw_image``); :class:`TruthError` when it leads out
    of the folder (:func:`checkerpose.io.path_inside`: ``..``, an absolute path, a symbolic link out)."""
    try:
        return path_inside(folder, name)
    except ValueError:
        raise TruthError(
            f"{where}: {key} {name!r} leaves the dataset folder; expected a file inside {folder}"
        ) from None


def _dataset_items(folder: Path) -> list[Item]:
    listed, failures = _listed(folder)
    try:  # the pipeline the manifest says generate applied to every item (its function), or None
        manifest = read_manifest(folder)
    except ManifestError:
        manifest = None
    record = manifest.document.get("pipeline") if manifest is not None else None
    dataset_pipeline = record.get("function") if isinstance(record, dict) else None
    items, skipped = [], []
    for truth_path in sorted(folder.glob("[!.]*.json")):
        if truth_path.name in RESERVED_FILES or not truth_path.is_file():
            continue
        document, problem = _read_json(truth_path, "the ground truth")
        if not _is_item(folder, truth_path.stem, document, listed):
            skipped.append(truth_path.name)
            continue
        try:
            item = _truth_item(folder, truth_path, document, problem)
        except TruthError as error:
            item = Item(truth_path.stem, "", None, None, problem=str(error), source=truth_path.name)
        ran, why = (item.pipeline or {}).get("function"), failures.get(item.name)
        if not item.problem and dataset_pipeline is not None and ran != dataset_pipeline:
            item = dataclasses.replace(
                item,
                problem=(
                    f"{truth_path.name}: incomplete: the dataset's pipeline {dataset_pipeline} (its {MANIFEST_FILE}) "
                    "did not run on this item: its truth has "
                    + ("no pipeline record" if ran is None else f"the pipeline record of {ran!r}")
                    + (f" (not made: {why})" if why else " (an interrupted or incomplete generate?)")
                ),
            )
        elif not item.problem and why:  # generate says it could not make this item: never scored
            item = dataclasses.replace(item, problem=f"{truth_path.name}: listed in {FAILURES_FILE}: not made: {why}")
        items.append(item)
    present = {item.name for item in items}
    for stem in sorted(listed - present):
        why = failures.get(stem)
        items.append(
            Item(
                stem,
                "",
                None,
                None,
                source=MANIFEST_FILE,
                problem=(
                    f"{stem}.json: listed in {MANIFEST_FILE} but missing"
                    + (f" (not rendered: {why})" if why else " (an interrupted or incomplete generate?)")
                ),
            )
        )
    if skipped:
        warnings.warn(
            f"skipped {len(skipped)} file(s) in {folder} that are not checkerpose items (no truth "
            f"schema, not in the manifest, no image beside them): {', '.join(skipped)}",
            SkippedFilesWarning,
            stacklevel=3,
        )
    if not items:
        raise WordedValueError(
            f"no items in {folder}: expected <id>.json ground-truth files (from checkerpose generate), or pass ",
            _CAMERA_FILE,
            " for photographs",
        )
    return sorted(items, key=lambda item: item.name)


#: The keys of a camera file (photographs), in the order the messages list them.
CAMERA_FILE_KEYS = ("K", "width", "height", "dist", "camera_model", "target")
#: A dataset config's names for the lens, and the camera file's.
_CONFIG_LENS_NAMES = {"distortion": "dist", "model": "camera_model"}


def _refuse_unknown_camera_keys(spec: dict, where: str) -> None:
    """A usage error (ValueError) naming the first key of a camera file outside :data:`CAMERA_FILE_KEYS`: an
    unknown key (a misspelt lens above all) would be ignored and the camera scored as a pinhole."""
    unknown = sorted(set(spec) - set(CAMERA_FILE_KEYS))
    if not unknown:
        return
    key = next((k for k in unknown if k in _CONFIG_LENS_NAMES), unknown[0])
    hint = (
        f" (the camera file spells the config's distortion and model as dist and camera_model: write "
        f"{_CONFIG_LENS_NAMES[key]!r})"
        if key in _CONFIG_LENS_NAMES
        else ""
    )
    raise ValueError(f"{where}: unknown key {key!r}; expected some of {', '.join(CAMERA_FILE_KEYS)}{hint}")


def _photo_camera(camera_file: Path, target: Target | None) -> tuple[Camera, Target]:
    """Camera (with its lens) and board of a camera file; a usage error (ValueError) names the file and key."""
    where = f"the camera file {camera_file}"
    spec, problem = _read_json(camera_file, "the camera file")
    if problem:
        raise ValueError(f"{where}: {problem}")
    if not isinstance(spec, dict):
        raise ValueError(
            f"{where}: expected a JSON object with K, width, height (dist, camera_model, target), "
            f"found {json_kind(spec)}"
        )
    _refuse_unknown_camera_keys(spec, where)
    for key in ("K", "width", "height"):
        if key not in spec:
            raise ValueError(f"expected key {key!r} in {where}, found {sorted(spec)}")
    try:
        width, height = positive_int(spec, "width", where), positive_int(spec, "height", where)
        distortion, model = parse_lens(spec, where)
        camera = camera_from_K(number_array(spec, "K", (3, 3), where), width, height, distortion, model)
        check_lens_over_image(camera, where)
        if target is None:
            if "target" not in spec:
                raise WordedValueError("expected the board: pass ", _TARGET, " or put 'target' in the camera file")
            target = parse_target(spec["target"], where)
    except TruthError as error:
        raise ValueError(str(error)) from None
    except ValueError as error:
        if str(error).startswith(where) or isinstance(error, WordedError):
            raise
        raise ValueError(f"{where}: {error}") from None
    return camera, target


def find_items(folder: Path | str, camera_file: Path | str | None = None, target: Target | None = None) -> list[Item]:
    """The items of a dataset folder (truth JSONs), or of a folder of photographs with a camera file.

    In a dataset folder, a ``<id>.json`` is an item when the checkerpose manifest lists it, its
    ``schema`` is checkerpose's truth, its image (``<id>.png``, ``<id>.jpg``, ``<id>_sensor.exr``) or radiance
    (``<id>.exr``) is beside it, or it holds the truth's ``K`` and ``corners``. An item whose truth
    cannot be trusted (not JSON, missing keys, wrong corner count, R not a rotation, an image path
    leaving the folder, …, see :func:`checkerpose.truth.parse_truth`) is returned with its ``problem``
    set; other JSON files are skipped with one :class:`SkippedFilesWarning`. An item the manifest lists
    without its ``<id>.json`` is returned with its ``problem`` set too.

    Raises
    ------
    ValueError
        Not a folder, no items, an unusable camera file (a usage error: it applies to every image), or a
        damaged checkerpose manifest whose ``items`` are not a list of strings
        (:class:`~checkerpose.eval.manifest.ManifestError`).

    Warns
    -----
    ManifestWarning
        A damaged checkerpose manifest (a key of the wrong kind; the message names the file and the key):
        only the ``items`` it lists are used.
    SkippedFilesWarning
        JSON files that are not items.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"expected a folder of items, found {str(folder)!r} (not a folder)")
    if camera_file is None:
        return _dataset_items(folder)
    if target is not None:
        try:
            check_board_size(target, _TARGET.name)
        except TruthError as error:
            raise WordedValueError(_TARGET, str(error).removeprefix(_TARGET.name)) from None
    camera, target = _photo_camera(Path(camera_file), target)
    items = [
        Item(path.stem, str(path), camera, target, source=Path(camera_file).name)
        for path in sorted(folder.iterdir())
        if path.suffix.lower() in IMAGE_SUFFIXES and not path.name.startswith(".") and path.is_file()
    ]
    if not items:
        raise ValueError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {folder}")
    return items


def _read_exr(path: Path, grey: bool) -> np.ndarray:
    """The pixels of an EXR, float: ``Y`` or the only channel; an RGB(A) one as B, G, R (OpenCV's channel
    order, as :func:`read_image` gives every colour image), or with ``grey`` their BT.601 grey
    (:func:`checkerpose.eval.pipeline.to_grey`, as for every colour image)."""
    import OpenEXR  # the bundled OpenCV is built without OpenEXR

    try:
        with OpenEXR.File(str(path)) as exr:
            channels = {name: np.array(channel.pixels) for name, channel in exr.channels().items()}
    except (RuntimeError, OSError) as error:
        raise ValueError(f"cannot read image {path.name} (missing, truncated or not an EXR: {error})") from None
    if "Y" in channels:
        return channels["Y"]
    if len(channels) == 1 and next(iter(channels.values())).ndim == 2:
        return next(iter(channels.values()))
    for name in ("RGB", "RGBA"):
        if name in channels and channels[name].ndim == 3:
            bgr = np.ascontiguousarray(channels[name][..., 2::-1])
            return to_grey(bgr) if grey else bgr
    raise ValueError(f"cannot read image {path.name}: expected a Y (grey) or RGB channel, found {sorted(channels)}")


def read_image(path: Path | str, grey: bool = True) -> np.ndarray:
    """An image as stored: 8/16-bit PNG, JPEG, TIFF, BMP (OpenCV), float EXR (OpenEXR).

    Parameters
    ----------
    path : path
    grey : bool
        True: a colour image (an EXR's RGB too) is converted to grey, shape (H, W), by the one conversion
        every grey image of a colour one goes through: :func:`checkerpose.eval.pipeline.to_grey` (BT.601,
        0.114 B + 0.587 G + 0.299 R). False: a colour image is kept, shape (H, W, 3), in OpenCV's B, G, R
        order (an alpha channel dropped); a grey one is (H, W) either way.

    Raises
    ------
    ValueError
        A missing, truncated or unreadable file, or an image with NaN or inf pixels.
    """
    import cv2  # here, so that finding items (and the report) loads no OpenCV

    path = Path(path)
    exr = path.suffix.lower() == ".exr"
    if exr:
        image = _read_exr(path, grey)
    else:
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None
        if image is None:
            raise ValueError(f"cannot read image {path.name} (missing, truncated or not an image)")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    elif image.ndim == 3 and image.shape[2] in (3, 4) and not exr:
        image = np.ascontiguousarray(image[..., :3])  # B, G, R (an alpha channel dropped)
        if grey:
            image = to_grey(image)
    if image.ndim != 2 and not (not grey and image.ndim == 3 and image.shape[2] == 3):
        raise ValueError(f"cannot read image {path.name}: expected a grey or colour image, found shape {image.shape}")
    if image.dtype.kind == "f" and not np.all(np.isfinite(image)):
        raise ValueError(f"image {path.name} has NaN or inf pixels")
    return image
