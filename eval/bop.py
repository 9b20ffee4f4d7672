"""The BOP layout of a generated dataset (https://bop.felk.cvut.cz/, the BOP toolkit's
``docs/bop_datasets_format.md``): what it holds and how it is written.

``bop/`` is a BOP dataset folder (``DATASET_NAME``) holding one object, the target, and one test scene
with every item; BOP's image ids are the items' indices::

    bop/camera.json                       fx, fy, cx, cy, width, height, depth_scale
    bop/models/models_info.json           {"1": diameter, min_x/y/z, size_x/y/z} (mm)
    bop/models/obj_000001.ply             the printed target: a textured rectangle, mm, target frame
    bop/models/obj_000001.png             its texture (RGB, 8 bits: the paper's reflectances)
    bop/test/000000/scene_camera.json     {"<im_id>": cam_K (row-major), depth_scale}
    bop/test/000000/scene_gt.json         {"<im_id>": [{obj_id: 1, cam_R_m2c (row-major), cam_t_m2c (mm)}]}
    bop/test/000000/scene_gt_info.json    {"<im_id>": [{bbox_obj, bbox_visib, px_count_*, visib_fract}]}
    bop/test/000000/depth/<im_id>.png     uint16: Z along the optical axis = value · depth_scale, mm
    bop/test/000000/mask/<im_id>_000000.png        uint8 0/255: the target's silhouette
    bop/test/000000/mask_visib/<im_id>_000000.png  uint8 0/255: its visible part (the same: no occluder)
    bop/test/000000/gray/<im_id>.png      the item's sensor image (PNG or JPEG sensor images only)

The model frame is :class:`checkerpose.Target`'s (x right, y down the printed board, z into it; the
origin is the board's centre), so ``cam_R_m2c``/``cam_t_m2c`` are the truth's R and t. Depth and masks
are sampled at pixel centres by :class:`checkerpose.render.aov.TargetGeometry` (Mitsuba's AOVs); the
gt info follows the toolkit's ``scripts/calc_gt_info.py``: the silhouette is counted on the image
extended by its width and height on each side (``px_count_all``, ``bbox_obj``), boxes are
``[x, y, x_max − x, y_max − y]`` of the pixels, and ``[-1, -1, -1, -1]`` when nothing is visible.

Which files checkerpose may write in a dataset folder is decided by :mod:`checkerpose.eval.dataset`
(:func:`~checkerpose.eval.dataset.write_bop` checks and records them, then calls :func:`write_layout`).
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from checkerpose import Camera, Pose, Target
from checkerpose.eval.config import DatasetConfig, PoseRanges
from checkerpose.io import atomic_path, read_json, write_json
from checkerpose.render import CheckerScene
from checkerpose.render.aov import GeometryImage, TargetGeometry
from checkerpose.render.output import item_paths
from checkerpose.render.texture import target_texture

__all__ = [
    "BOP_FOLDERS",
    "BOP_OBJECT_ID",
    "BOP_ROOT",
    "BOP_SCENE",
    "DEPTH_SCALES",
    "check_exportable",
    "depth_scale",
    "gt_info",
    "layout_files",
    "models_info",
    "write_layout",
    "write_model",
]

#: The target's object id in ``scene_gt.json`` (and its model's name, ``obj_000001``).
BOP_OBJECT_ID = 1
#: The BOP dataset folder, relative to the dataset folder.
BOP_ROOT = "bop"
#: The one scene's folder, relative to the dataset folder.
BOP_SCENE = f"{BOP_ROOT}/test/000000"
_MODELS = f"{BOP_ROOT}/models"
_MODEL = f"obj_{BOP_OBJECT_ID:06d}"
#: The scene's image folders.
_IMAGE_FOLDERS = ("gray", "depth", "mask", "mask_visib")
#: Every folder of the layout, deepest first (the order they can be removed in once empty); the last two
#: are those of checkerpose 0.1's layout (``bop/000000``), removed once empty too.
BOP_FOLDERS = (
    *(f"{BOP_SCENE}/{folder}" for folder in _IMAGE_FOLDERS),
    BOP_SCENE,
    f"{BOP_ROOT}/test",
    _MODELS,
    f"{BOP_ROOT}/000000/gray",
    f"{BOP_ROOT}/000000",
    BOP_ROOT,
)
#: The depth scales a dataset may get (mm per depth unit): 1, 2, 5 times a power of ten.
DEPTH_SCALES = tuple(m * 10.0**k for k in range(-3, 4) for m in (1, 2, 5))
#: The largest value of a depth image.
_DEPTH_MAX = np.iinfo(np.uint16).max
#: The texture's longer side is at least this many pixels (squares and quiet zone stay on whole pixels).
_TEXTURE_MIN_PX = 1024


def _gray_name(item_id: str, sensor_format: str, sensor=None) -> str | None:
    """The scene's copy of the item's sensor image, or None when it is not a PNG or JPEG."""
    suffix = item_paths(Path(), item_id, sensor_format, sensor)["image"].suffix
    return f"{BOP_SCENE}/gray/{item_id}{suffix}" if suffix in (".png", ".jpg") else None


def layout_files(ids: list[str], sensor_format: str, sensor=None) -> list[str]:
    """The files of the layout for items ``ids``, relative to the dataset folder.

    Parameters
    ----------
    ids : list of str
        The items' ids (``"000002"``: BOP image id 2).
    sensor_format : {"png", "exr"}
    sensor : SensorModel, optional
        The dataset's sensor (it decides whether the sensor image is a JPEG); by default PNG or EXR by
        ``sensor_format``.
    """
    dataset = [f"{BOP_ROOT}/camera.json", *(f"{_MODELS}/{name}" for name in _model_files())]
    scene = [f"{BOP_SCENE}/{name}.json" for name in ("scene_camera", "scene_gt", "scene_gt_info")]
    images = []
    for item_id in ids:
        images += [f"{BOP_SCENE}/depth/{item_id}.png", *(f"{BOP_SCENE}/{m}/{_mask_name(item_id)}" for m in _MASKS)]
        gray = _gray_name(item_id, sensor_format, sensor)
        images += [gray] if gray else []
    return [*dataset, *scene, *images]


_MASKS = ("mask", "mask_visib")


def _mask_name(item_id: str) -> str:
    """``IMID_GTID.png``: the target is the image's one annotation, GTID 0."""
    return f"{item_id}_{0:06d}.png"


def _model_files() -> tuple[str, ...]:
    return ("models_info.json", f"{_MODEL}.ply", f"{_MODEL}.png")


# --- the model -----------------------------------------------------------------------------------------
def _outline(target: Target) -> NDArray[np.float64]:
    """The printed target's corners in the target frame, shape (4, 3), mm: top-left, top-right,
    bottom-right, bottom-left (as printed)."""
    w, h = target.size_mm
    return np.array([[-w / 2, -h / 2, 0.0], [w / 2, -h / 2, 0.0], [w / 2, h / 2, 0.0], [-w / 2, h / 2, 0.0]])


def models_info(target: Target) -> dict:
    """``models_info.json``: the target's 3D bounding box and diameter (the largest distance between two
    of its vertices, the diagonal), mm, keyed by the object id as a string."""
    corners = _outline(target)
    low, high = corners.min(axis=0), corners.max(axis=0)
    diameter = max(float(np.linalg.norm(a - b)) for a in corners for b in corners)
    info = {f"min_{axis}": float(low[i]) for i, axis in enumerate("xyz")}
    info |= {f"size_{axis}": float(high[i] - low[i]) for i, axis in enumerate("xyz")}
    return {str(BOP_OBJECT_ID): {"diameter": diameter, **info}}


def write_model(models_dir: Path | str, target: Target, black: float, white: float) -> None:
    """The target as a BOP model in ``models_dir``: ``obj_000001.ply`` and its texture ``obj_000001.png``,
    atomically.

    The PLY (ASCII, as the BOP toolkit's ``inout.load_ply`` reads it) has the four corners of the printed
    target (:func:`_outline`), their normal (0, 0, −1) — the printed side faces −z, towards a camera
    that sees it — and texture coordinates (``texture_u`` = 0 at the left edge, ``texture_v`` = 0 at the
    bottom row of the texture image, OpenGL's convention, which the toolkit's renderers use), and two
    triangles wound counter-clockwise seen from the printed side.

    Parameters
    ----------
    models_dir : path
    target : Target
    black, white : float
        Reflectances of the dark squares and of the paper, in [0, 1]: the texture holds
        ``round(255 · reflectance)``.
    """
    for name, value in (("black", black), ("white", white)):
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"expected the {name} reflectance in [0, 1] for the BOP texture, found {value!r}")
    models_dir = Path(models_dir)
    pattern, _ = target_texture(target)
    scale = max(1, math.ceil(_TEXTURE_MIN_PX / max(pattern.shape)))
    texels = np.where(pattern > 0.5, round(255 * white), round(255 * black)).astype(np.uint8)
    texture = np.repeat(np.repeat(texels, scale, axis=0), scale, axis=1)
    with atomic_path(models_dir / f"{_MODEL}.png", force=True) as temporary:
        if not cv2.imwrite(str(temporary), np.dstack([texture] * 3)):
            raise OSError(f"OpenCV could not write {models_dir / f'{_MODEL}.png'}")
    w, h = target.size_mm
    uv = [(0.0, 1.0), (1.0, 1.0), (1.0, 0.0), (0.0, 0.0)]  # top edge (y = −h/2) is texture row 0: v = 1
    lines = [
        "ply",
        "format ascii 1.0",
        f"comment checkerpose target: {target.squares_x}x{target.squares_y} squares of {target.square_mm:g} mm, "
        f"quiet zone {target.margin_mm:g} mm, {w:g} x {h:g} mm; target frame, mm",
        f"comment TextureFile {_MODEL}.png",
        "element vertex 4",
        *(f"property float {name}" for name in ("x", "y", "z", "nx", "ny", "nz", "texture_u", "texture_v")),
        "element face 2",
        "property list uchar int vertex_indices",
        "end_header",
        *(" ".join(map(repr, [*map(float, p), 0.0, 0.0, -1.0, *q])) for p, q in zip(_outline(target), uv)),
        "3 0 2 1",  # (C − A) × (B − A) = −z: counter-clockwise seen from −z, the printed side
        "3 0 3 2",
    ]
    with atomic_path(models_dir / f"{_MODEL}.ply", force=True) as temporary:
        temporary.write_text("\n".join(lines) + "\n")


# --- depth, masks and gt info --------------------------------------------------------------------------
def _deepest_point_mm(config: DatasetConfig) -> float:
    """An upper bound on the Z of any point of the target in any item of ``config``, mm."""
    corners = _outline(config.target)
    if isinstance(config.poses, PoseRanges):  # |t| ≤ the largest distance; a point is ≤ the half-diagonal away
        return float(config.poses.distance_mm[1] + np.linalg.norm(corners[0]))
    return float(max(pose.apply(corners)[:, 2].max() for pose in config.poses))


def depth_scale(config: DatasetConfig) -> float:
    """The dataset's ``depth_scale`` (mm per depth unit): the finest of :data:`DEPTH_SCALES` at which the
    deepest point of the target any item can have fits a 16-bit depth image. One for the whole dataset,
    from the config alone, so that a resumed dataset keeps it.

    Raises
    ------
    ValueError
        If the target can be farther than the coarsest scale can hold.
    """
    deepest = _deepest_point_mm(config)
    for scale in DEPTH_SCALES:
        if deepest / scale <= _DEPTH_MAX:
            return scale
    raise ValueError(
        f"expected the target within {DEPTH_SCALES[-1] * _DEPTH_MAX:g} mm for BOP's 16-bit depth images, "
        f"found points up to {deepest:g} mm away"
    )


def check_exportable(config: DatasetConfig) -> float:
    """Check that ``config``'s dataset can be written in the BOP layout; returns its :func:`depth_scale`.

    Raises
    ------
    ValueError
        If the camera has lens distortion (BOP's cameras are pinholes: ``cam_K`` only), or the target can
        be too far for a 16-bit depth image.
    """
    camera = config.camera
    if getattr(camera, "is_distorted", False):
        raise ValueError(
            "expected a camera without lens distortion for the BOP layout (BOP's scene_camera has cam_K only: "
            f"[camera].distortion absent or all zero), found distortion {list(camera.distortion)} ({camera.model}) "
            "in [camera].distortion"
        )
    return depth_scale(config)


def _bbox(mask: NDArray[np.bool_], x: int = 0, y: int = 0) -> list[int]:
    """BOP's box of the pixels of ``mask`` (whose pixel [0, 0] is (x, y)): [x, y, x_max − x, y_max − y]."""
    rows, columns = np.nonzero(mask)
    x0, y0 = int(columns.min()) + x, int(rows.min()) + y
    return [x0, y0, int(columns.max()) + x - x0, int(rows.max()) + y - y0]


def gt_info(geometry: GeometryImage, depth: NDArray[np.uint16], width: int, height: int) -> dict:
    """One annotation's entry of ``scene_gt_info.json``, as the toolkit's ``calc_gt_info.py`` defines it.

    Parameters
    ----------
    geometry : GeometryImage
        The target's silhouette over a canvas extended beyond the image.
    depth : ndarray, shape (height, width), uint16
        The depth image as written (``px_count_valid`` counts the silhouette's pixels with depth > 0).
    width, height : int
        The image's size.
    """
    x, y, _, _ = geometry.window
    silhouette = geometry.silhouette
    visible = geometry.in_image(width, height) > 0  # no occluder: the silhouette in the image
    count_all, count_visible = int(silhouette.sum()), int(visible.sum())
    return {
        "bbox_obj": _bbox(silhouette, x, y) if count_visible else [-1, -1, -1, -1],
        "bbox_visib": _bbox(visible) if count_visible else [-1, -1, -1, -1],
        "px_count_all": count_all,
        "px_count_valid": int(np.count_nonzero(depth[visible])),
        "px_count_visib": count_visible,
        "visib_fract": count_visible / count_all if count_all else 0.0,
    }


def _write_png(path: Path, image: NDArray) -> None:
    with atomic_path(path, force=True) as temporary:
        if not cv2.imwrite(str(temporary), image):
            raise OSError(f"OpenCV could not write {path}")


def _write_item(scene_dir: Path, item_id: str, geometry: GeometryImage, camera: Camera, scale: float) -> dict:
    """The item's depth and masks; returns its gt info."""
    z = geometry.in_image(camera.width, camera.height)
    units = np.round(z / scale)
    if units.max(initial=0) > _DEPTH_MAX:  # depth_scale bounds every item's target: a broken invariant
        raise ValueError(f"expected depth within {_DEPTH_MAX} × {scale} mm, found {z.max()} mm in item {item_id}")
    depth = units.astype(np.uint16)
    _write_png(scene_dir / "depth" / f"{item_id}.png", depth)
    mask = np.where(z > 0, 255, 0).astype(np.uint8)
    for folder in _MASKS:  # nothing occludes the target: mask_visib = mask
        _write_png(scene_dir / folder / _mask_name(item_id), mask)
    return gt_info(geometry, depth, camera.width, camera.height)


def write_layout(out_dir: Path | str, ids: list[str], config: DatasetConfig, scene: CheckerScene) -> Path:
    """Write the layout of the items ``ids`` of ``config``'s dataset in ``out_dir`` from their truth files,
    atomically file by file, replacing an earlier export.

    Parameters
    ----------
    out_dir : path
    ids : list of str
    config : DatasetConfig
    scene : CheckerScene
        ``config``'s scene: its camera and target give the depth and masks.

    Returns
    -------
    Path
        The scene folder, ``out_dir/bop/test/000000``.

    Raises
    ------
    ValueError
        As :func:`check_exportable`.
    """
    scale = check_exportable(config)
    camera = config.camera
    out_dir = Path(out_dir)
    scene_dir = out_dir / BOP_SCENE
    geometry = TargetGeometry(scene)
    write_model(out_dir / _MODELS, config.target, config.render.black, config.render.white)
    write_json(out_dir / _MODELS / "models_info.json", models_info(config.target), force=True)
    write_json(out_dir / BOP_ROOT / "camera.json", {**camera.to_dict(), "depth_scale": scale}, force=True)
    scene_camera, scene_gt, scene_gt_info = {}, {}, {}
    for item_id in ids:
        truth = read_json(out_dir / f"{item_id}.json", "the ground truth")
        key = str(int(item_id))
        pose = Pose(np.asarray(truth["R"], dtype=np.float64), np.asarray(truth["t"], dtype=np.float64))
        scene_camera[key] = {"cam_K": np.ravel(truth["K"]).tolist(), "depth_scale": scale}
        scene_gt[key] = [
            {"obj_id": BOP_OBJECT_ID, "cam_R_m2c": np.ravel(truth["R"]).tolist(), "cam_t_m2c": list(truth["t"])}
        ]
        scene_gt_info[key] = [_write_item(scene_dir, item_id, geometry.render(pose), camera, scale)]
        gray = _gray_name(item_id, config.sensor_format, config.sensor)
        if gray:
            with atomic_path(out_dir / gray, force=True) as temporary:
                shutil.copyfile(item_paths(out_dir, item_id, config.sensor_format, config.sensor)["image"], temporary)
    write_json(scene_dir / "scene_camera.json", scene_camera, force=True)
    write_json(scene_dir / "scene_gt.json", scene_gt, force=True)
    write_json(scene_dir / "scene_gt_info.json", scene_gt_info, force=True)
    return scene_dir
