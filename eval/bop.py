"""The BOP layout of a generated dataset (https://bop.felk.cvut.cz/): what it holds and how it is written.

``bop/000000/scene_camera.json`` (cam_K row-major, depth_scale 1: no depth maps),
``bop/000000/scene_gt.json`` (cam_R_m2c row-major, cam_t_m2c in mm; the target is object
:data:`BOP_OBJECT_ID`) and, for PNG sensor images, ``bop/000000/gray/<id>.png`` — copies of the items'
images. One scene holds every item; BOP's image ids are the items' indices.

Which files checkerpose may write in a dataset folder is decided by :mod:`checkerpose.eval.dataset`
(:func:`~checkerpose.eval.dataset.write_bop` checks and records them, then calls :func:`write_layout`).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from checkerpose.io import atomic_path, read_json, write_json
from checkerpose.render.output import item_paths

__all__ = ["BOP_FOLDERS", "BOP_OBJECT_ID", "BOP_SCENE", "layout_files", "write_layout"]

#: The target's object id in ``scene_gt.json``.
BOP_OBJECT_ID = 1
#: The one scene's folder, relative to the dataset folder.
BOP_SCENE = "bop/000000"
#: Every folder of the layout, deepest first (the order they can be removed in once empty).
BOP_FOLDERS = (f"{BOP_SCENE}/gray", BOP_SCENE, "bop")


def layout_files(ids: list[str], sensor_format: str) -> list[str]:
    """The files of the layout for items ``ids``, relative to the dataset folder (gray images for PNG only)."""
    gray = [f"{BOP_SCENE}/gray/{item_id}.png" for item_id in ids] if sensor_format == "png" else []
    return [f"{BOP_SCENE}/scene_camera.json", f"{BOP_SCENE}/scene_gt.json", *gray]


def write_layout(out_dir: Path | str, ids: list[str], sensor_format: str) -> Path:
    """Write the layout of the items ``ids`` of the dataset in ``out_dir`` from their truth files, atomically,
    replacing an earlier export.

    Returns
    -------
    Path
        The scene folder, ``out_dir/bop/000000``.
    """
    out_dir = Path(out_dir)
    scene_dir = out_dir / BOP_SCENE
    gray = scene_dir / "gray"
    gray.mkdir(parents=True, exist_ok=True)
    scene_camera, scene_gt = {}, {}
    for item_id in ids:
        truth = read_json(out_dir / f"{item_id}.json", "the ground truth")
        key = str(int(item_id))
        scene_camera[key] = {"cam_K": np.ravel(truth["K"]).tolist(), "depth_scale": 1.0}
        scene_gt[key] = [
            {"obj_id": BOP_OBJECT_ID, "cam_R_m2c": np.ravel(truth["R"]).tolist(), "cam_t_m2c": list(truth["t"])}
        ]
        if sensor_format == "png":
            with atomic_path(gray / f"{item_id}.png", force=True) as temporary:
                shutil.copyfile(item_paths(out_dir, item_id)["image"], temporary)
    write_json(scene_dir / "scene_camera.json", scene_camera, force=True)
    write_json(scene_dir / "scene_gt.json", scene_gt, force=True)
    return scene_dir
