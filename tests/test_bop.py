"""The BOP export: every file against the BOP format's documented fields (the BOP toolkit's
docs/bop_datasets_format.md and scripts/calc_gt_info.py), and the depth, masks and boxes against the
analytic board: the plane's Z along each pixel-centre ray and the board's outline projected with the truth.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from checkerpose import Camera, Pose
from checkerpose.eval import bop
from checkerpose.eval.config import PoseRanges, load
from checkerpose.eval.dataset import generate
from checkerpose.render import CheckerScene
from checkerpose.render.aov import NEAR_CLIP_MM, TargetGeometry
from checkerpose.rotations import matrix_from_rotation_vector

SCENE = "bop/test/000000"
#: The small preset's board: 9 × 8 squares of 20 mm with a 20 mm quiet zone (eval/presets/datasets/small.toml).
BOARD_W, BOARD_H = 9 * 20.0 + 2 * 20.0, 8 * 20.0 + 2 * 20.0


@pytest.fixture(scope="module")
def small():
    return load("dataset", "small").replace_count(2)


@pytest.fixture(scope="module")
def exported(small, tmp_path_factory):
    out = tmp_path_factory.mktemp("bop")
    assert generate(small, out, export_bop=True) == {}
    return out


@pytest.fixture(scope="module")
def geometry(small):
    return TargetGeometry(CheckerScene(small.camera, small.target, small.render))


def _json(path: Path):
    return json.loads(path.read_text())


def _truth(out: Path, im_id: int) -> dict:
    return _json(out / f"{im_id:06d}.json")


def _image(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert image is not None, path
    return image


# --- the analytic board ------------------------------------------------------------------------------------
def _plane(camera: Camera, R: np.ndarray, t: np.ndarray, u: np.ndarray, v: np.ndarray):
    """Z of the board plane along the pinhole ray through pixel (u, v), and the target-frame (x, y) of
    that point: n · X = n · t with n = R e_z, X = Z · ((u − cx)/fx, (v − cy)/fy, 1)."""
    ray = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u, dtype=float)], -1)
    n = R[:, 2]
    z = (n @ t) / (ray @ n)
    local = (z[..., None] * ray - t) @ R  # R^T (X − t), row-wise
    return z, local[..., 0], local[..., 1]


def _on_board(x, y, margin_mm: float):
    return (np.abs(x) < BOARD_W / 2 - margin_mm) & (np.abs(y) < BOARD_H / 2 - margin_mm)


def _off_board(x, y, margin_mm: float):
    return (np.abs(x) > BOARD_W / 2 + margin_mm) | (np.abs(y) > BOARD_H / 2 + margin_mm)


def _pixel_grid(x0: int, y0: int, width: int, height: int):
    return np.meshgrid(np.arange(x0, x0 + width, dtype=float), np.arange(y0, y0 + height, dtype=float))


def _fully_on_board(camera, R, t, u, v):
    """Pixels whose whole square (all four corners) sees the board."""
    inside = np.ones(u.shape, dtype=bool)
    for du in (-0.5, 0.5):
        for dv in (-0.5, 0.5):
            _, x, y = _plane(camera, R, t, u + du, v + dv)
            inside &= _on_board(x, y, 0.0)
    return inside


# --- the layout and its JSON files --------------------------------------------------------------------------
def test_the_export_holds_the_documented_files_and_the_manifest_lists_them(exported):
    expected = {
        "bop/camera.json",
        "bop/models/models_info.json",
        "bop/models/obj_000001.ply",
        "bop/models/obj_000001.png",
        *(f"{SCENE}/{name}.json" for name in ("scene_camera", "scene_gt", "scene_gt_info")),
        *(f"{SCENE}/{folder}/{i:06d}.png" for i in (0, 1) for folder in ("gray", "depth")),
        *(f"{SCENE}/{folder}/{i:06d}_000000.png" for i in (0, 1) for folder in ("mask", "mask_visib")),
    }
    found = {str(p.relative_to(exported)) for p in (exported / "bop").rglob("*") if p.is_file()}
    assert found == expected
    assert expected <= set(_json(exported / "manifest.json")["files"])


def test_camera_json_and_scene_camera(exported):
    truth = _truth(exported, 1)
    K = np.array(truth["K"])
    camera = _json(exported / "bop/camera.json")
    assert set(camera) == {"fx", "fy", "cx", "cy", "width", "height", "depth_scale"}
    assert [camera[k] for k in ("fx", "fy", "cx", "cy")] == [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]
    assert (camera["width"], camera["height"]) == (truth["width"], truth["height"]) == (640, 480)
    scene_camera = _json(exported / SCENE / "scene_camera.json")
    assert list(scene_camera) == ["0", "1"]  # image ids as strings
    for entry in scene_camera.values():
        assert set(entry) == {"cam_K", "depth_scale"} and len(entry["cam_K"]) == 9
        assert isinstance(entry["depth_scale"], float) and entry["depth_scale"] == camera["depth_scale"]
    np.testing.assert_array_equal(np.reshape(scene_camera["1"]["cam_K"], (3, 3)), K)  # row-major


def test_depth_scale_is_the_finest_that_holds_the_deepest_board_point(small):
    # hand-derived: poses at ≤ 800 mm from the camera, board points ≤ √(110² + 100²) = 148.66 mm from its
    # centre: Z ≤ 948.66 mm; 948.66 / 0.01 = 94866 > 65535, 948.66 / 0.02 = 47433 ≤ 65535
    assert bop.depth_scale(small) == 0.02
    near = dataclasses.replace(small, poses=PoseRanges(distance_mm=(300.0, 500.0)))  # ≤ 648.66 mm: 0.01
    assert bop.depth_scale(near) == 0.01
    far = dataclasses.replace(small, poses=PoseRanges(distance_mm=(1e6, 1e9)))
    with pytest.raises(ValueError, match=r"expected the target within 3\.27675e\+08 mm .* found points up to 1e\+09"):
        bop.check_exportable(far)


def test_scene_gt_is_the_truth_pose_and_projects_as_opencv(exported):
    scene_gt = _json(exported / SCENE / "scene_gt.json")
    assert list(scene_gt) == ["0", "1"]
    for key, entries in scene_gt.items():
        truth = _truth(exported, int(key))
        (annotation,) = entries
        assert set(annotation) == {"obj_id", "cam_R_m2c", "cam_t_m2c"} and annotation["obj_id"] == 1
        R, t = np.reshape(annotation["cam_R_m2c"], (3, 3)), np.array(annotation["cam_t_m2c"])
        # BOP: s · p_i = K [R_m2c | t_m2c] p_m, model = target frame, mm: OpenCV's projection of the corners
        rvec, _ = cv2.Rodrigues(R)
        projected, _ = cv2.projectPoints(np.array(truth["object_points"]), rvec, t, np.array(truth["K"]), None)
        np.testing.assert_allclose(projected[:, 0], truth["corners"], atol=1e-9)


def test_models_info_is_the_boards_box_and_diagonal(exported):
    info = _json(exported / "bop/models/models_info.json")
    assert list(info) == ["1"]
    assert info["1"] == pytest.approx(
        {
            "diameter": math.hypot(220.0, 200.0),
            "min_x": -110.0,
            "min_y": -100.0,
            "min_z": 0.0,
            "size_x": 220.0,
            "size_y": 200.0,
            "size_z": 0.0,
        },
        abs=1e-12,
    )


def _read_ply(path: Path) -> tuple[list[str], list[tuple[str, str]], np.ndarray, np.ndarray]:
    """An ASCII PLY of one vertex element and one face element of triangles: header lines, vertex
    properties (type, name), vertices (n, properties) and faces (m, 3)."""
    lines = path.read_text().splitlines()
    assert lines[:2] == ["ply", "format ascii 1.0"]
    end = lines.index("end_header")
    header = lines[:end]
    counts = {line.split()[1]: int(line.split()[2]) for line in header if line.startswith("element")}
    properties = [tuple(line.split()[1:]) for line in header if line.startswith("property ") and "list" not in line]
    body = lines[end + 1 :]
    vertices = np.array([[float(value) for value in line.split()] for line in body[: counts["vertex"]]])
    faces = np.array([[int(value) for value in line.split()] for line in body[counts["vertex"] :]])
    assert len(faces) == counts["face"] and np.all(faces[:, 0] == 3)
    return header, properties, vertices, faces[:, 1:]


def test_the_ply_is_the_printed_board_textured_as_printed(exported, small):
    models = exported / "bop/models"
    header, properties, vertices, faces = _read_ply(models / "obj_000001.ply")
    names = [name for _, name in properties]
    assert names == ["x", "y", "z", "nx", "ny", "nz", "texture_u", "texture_v"]
    assert "comment TextureFile obj_000001.png" in header
    assert "property list uchar int vertex_indices" in header
    xyz, normal, uv = vertices[:, :3], vertices[:, 3:6], vertices[:, 6:]
    # the printed board: 220 × 200 mm centred on the target frame's origin, z = 0
    assert sorted(map(tuple, xyz.tolist())) == sorted(
        [(-110.0, -100.0, 0.0), (110.0, -100.0, 0.0), (110.0, 100.0, 0.0), (-110.0, 100.0, 0.0)]
    )
    np.testing.assert_array_equal(normal, np.tile([0.0, 0.0, -1.0], (4, 1)))  # the printed side faces −z
    for a, b, c in faces:  # counter-clockwise seen from the printed side: the winding's normal is −z
        winding = np.cross(xyz[b] - xyz[a], xyz[c] - xyz[a])
        assert winding[2] < 0 and winding[0] == winding[1] == 0
    covered = sum(np.linalg.norm(np.cross(xyz[b] - xyz[a], xyz[c] - xyz[a])) / 2 for a, b, c in faces)
    assert covered == pytest.approx(220.0 * 200.0, abs=1e-9)
    texture = _image(models / "obj_000001.png")
    assert texture.dtype == np.uint8 and texture.ndim == 3 and texture.shape[2] == 3
    rows, cols = texture.shape[:2]

    def shade(x: float, y: float) -> int:
        """The texel at target point (x, y): uv interpolated on the face holding it, v = 0 the bottom row."""
        for a, b, c in faces:
            weights = np.linalg.solve(np.vstack([xyz[[a, b, c], :2].T, np.ones(3)]), [x, y, 1.0])
            if np.all(weights >= 0):
                u, v = weights @ uv[[a, b, c]]
                texel = texture[min(int((1.0 - v) * rows), rows - 1), min(int(u * cols), cols - 1)]
                assert texel[0] == texel[1] == texel[2]
                return int(texel[0])
        raise AssertionError(f"({x}, {y}) is on no face")

    dark, white = round(255 * small.render.black), round(255 * small.render.white)  # 13, 217
    # square (column i, row j) of the 9 × 8 squares has its centre at (−80 + 20 i, −70 + 20 j); the top-left
    # square (smallest x and y) is dark, and the colours alternate
    assert shade(-80.0, -70.0) == dark and shade(-60.0, -70.0) == white and shade(-80.0, -50.0) == white
    assert shade(80.0, 70.0) == white and shade(60.0, 70.0) == dark  # (8, 7): i + j odd; (7, 7): even
    assert shade(-105.0, -95.0) == white and shade(105.0, 95.0) == white  # the quiet zone


# --- depth, masks and gt info against the analytic board ----------------------------------------------------
def test_depth_png_is_z_in_units_of_depth_scale(exported, small):
    scale = _json(exported / SCENE / "scene_camera.json")["0"]["depth_scale"]
    for im_id in (0, 1):
        truth = _truth(exported, im_id)
        R, t = np.array(truth["R"]), np.array(truth["t"])
        depth = _image(exported / SCENE / "depth" / f"{im_id:06d}.png")
        assert depth.dtype == np.uint16 and depth.shape == (480, 640)
        u, v = _pixel_grid(0, 0, 640, 480)
        z, x, y = _plane(small.camera, R, t, u, v)
        on = _fully_on_board(small.camera, R, t, u, v)
        assert on.sum() > 10000
        # quantised to the nearest unit; 1e-4 mm for the float depth before rounding
        assert np.abs(depth[on] * scale - z[on]).max() <= scale / 2 + 1e-4
        assert np.all(depth[_off_board(x, y, 0.01)] == 0)


def _poses(exported) -> list[Pose]:
    """The dataset's two poses and one by hand, nearer (400 mm) and tilted 50° about a skew axis."""
    poses = [Pose(np.array(_truth(exported, i)["R"]), np.array(_truth(exported, i)["t"])) for i in (0, 1)]
    axis = np.array([0.6, 0.8, 0.0])
    return [*poses, Pose(matrix_from_rotation_vector(np.radians(50.0) * axis), np.array([12.0, -7.0, 400.0]))]


def test_the_aovs_z_is_the_planes_to_1e_4_mm_and_its_depth_the_distance_from_the_near_clip(exported, small, geometry):
    camera = small.camera
    for pose in _poses(exported):
        image = geometry.render(pose)
        x0, y0, w, h = image.window
        u, v = _pixel_grid(x0, y0, w, h)
        z, _, _ = _plane(camera, pose.R, pose.t, u, v)
        on = _fully_on_board(camera, pose.R, pose.t, u, v)
        assert on.sum() > 10000
        assert np.abs(image.z_mm[on] - z[on]).max() <= 1e-4
        # Mitsuba's depth AOV: distance along the unit ray, from the ray's origin on the near-clip plane
        # (NEAR_CLIP_MM / d_z from the pinhole); half the near-clip distance tells the two origins apart
        along = np.sqrt(1.0 + ((u - camera.cx) / camera.fx) ** 2 + ((v - camera.cy) / camera.fy) ** 2)
        expected = z * along - NEAR_CLIP_MM * along
        if pose.t[2] < 500:  # float32's step at < 512 mm is 3e-5 mm: the test resolves the near-clip offset
            assert np.abs(image.depth_aov_mm[on] - expected[on]).max() < NEAR_CLIP_MM / 2


def test_masks_are_the_projected_board(exported, small):
    for im_id in (0, 1):
        truth = _truth(exported, im_id)
        R, t = np.array(truth["R"]), np.array(truth["t"])
        mask = _image(exported / SCENE / "mask" / f"{im_id:06d}_000000.png")
        visible = _image(exported / SCENE / "mask_visib" / f"{im_id:06d}_000000.png")
        assert mask.dtype == np.uint8 and mask.shape == (480, 640) and set(np.unique(mask)) == {0, 255}
        np.testing.assert_array_equal(visible, mask)  # nothing occludes the board
        u, v = _pixel_grid(0, 0, 640, 480)
        _, x, y = _plane(small.camera, R, t, u, v)
        # pixel centres 0.01 mm (~0.01 px) or more inside or outside the board's edges
        assert np.all(mask[_on_board(x, y, 0.01)] == 255) and np.all(mask[_off_board(x, y, 0.01)] == 0)
        depth = _image(exported / SCENE / "depth" / f"{im_id:06d}.png")
        np.testing.assert_array_equal(mask > 0, depth > 0)


def _projected_extent(camera, pose, margin_mm, region):
    """BOP boxes and counts of the pixel centres of ``region`` (x0, y0, w, h) that see the board ``margin_mm``
    inside its edges (margin > 0) or do not see it ``margin_mm`` outside them (margin < 0)."""
    u, v = _pixel_grid(*region)
    _, x, y = _plane(camera, pose.R, pose.t, u, v)
    seen = _on_board(x, y, margin_mm) if margin_mm > 0 else ~_off_board(x, y, -margin_mm)
    us, vs = u[seen].astype(int), v[seen].astype(int)
    return [us.min(), vs.min(), us.max() - us.min(), vs.max() - vs.min()], int(seen.sum())


def _between(inner: list[int], box: list[int], outer: list[int]) -> bool:
    """``box`` holds ``inner`` and lies in ``outer`` (BOP boxes: x, y, x_max − x, y_max − y)."""
    corners = [(b[0], b[1], b[0] + b[2], b[1] + b[3]) for b in (inner, box, outer)]
    (ia, ib, ic, id_), (ba, bb, bc, bd), (oa, ob, oc, od) = corners
    return oa <= ba <= ia and ob <= bb <= ib and ic <= bc <= oc and id_ <= bd <= od


def test_scene_gt_info_is_the_projected_board_as_calc_gt_info_counts_it(exported, small):
    info = _json(exported / SCENE / "scene_gt_info.json")
    assert list(info) == ["0", "1"]
    keys = {"bbox_obj", "bbox_visib", "px_count_all", "px_count_valid", "px_count_visib", "visib_fract"}
    for key, (entry,) in info.items():
        assert set(entry) == keys
        assert all(isinstance(entry[k], int) for k in keys - {"bbox_obj", "bbox_visib", "visib_fract"})
        assert all(isinstance(b, int) for b in entry["bbox_obj"] + entry["bbox_visib"])
        mask = _image(exported / SCENE / "mask" / f"{int(key):06d}_000000.png") > 0
        # the small preset's boards lie inside the image: every count is the mask's, the boxes the same
        assert entry["px_count_all"] == entry["px_count_visib"] == entry["px_count_valid"] == mask.sum()
        assert entry["visib_fract"] == 1.0 and entry["bbox_obj"] == entry["bbox_visib"]
        truth = _truth(exported, int(key))
        pose = Pose(np.array(truth["R"]), np.array(truth["t"]))
        inner, _ = _projected_extent(small.camera, pose, 0.01, (0, 0, 640, 480))
        outer, _ = _projected_extent(small.camera, pose, -0.01, (0, 0, 640, 480))
        assert _between(inner, entry["bbox_obj"], outer)


def test_a_board_across_the_image_edge_is_counted_beyond_it(small, geometry):
    # hand-placed: the board's centre at u = 800 · (−260 / 500) + 319.5 = −96.5 px, its half-width ~176 px
    pose = Pose(matrix_from_rotation_vector([0.3, -0.2, 0.4]), np.array([-260.0, 30.0, 500.0]))
    image = geometry.render(pose)
    assert image.window[0] < 0
    z = image.in_image(640, 480)
    depth = np.round(z / 0.02).astype(np.uint16)
    entry = bop.gt_info(image, depth, 640, 480)
    # the analytic pixels: the box of the board's corners projected by OpenCV, 2 px wider on each side
    corners, _ = cv2.projectPoints(
        np.array([[sx * 110.0, sy * 100.0, 0.0] for sx in (-1, 1) for sy in (-1, 1)]),
        cv2.Rodrigues(pose.R)[0],
        pose.t,
        small.camera.K,
        None,
    )
    low, high = np.floor(corners[:, 0].min(axis=0)) - 2, np.ceil(corners[:, 0].max(axis=0)) + 2
    canvas = (int(low[0]), int(low[1]), int(high[0] - low[0]) + 1, int(high[1] - low[1]) + 1)
    (inner_all, inner_count), (outer_all, outer_count) = (
        _projected_extent(small.camera, pose, m, canvas) for m in (0.01, -0.01)
    )
    (inner_visible, inner_seen), (outer_visible, outer_seen) = (
        _projected_extent(small.camera, pose, m, (0, 0, 640, 480)) for m in (0.01, -0.01)
    )
    assert inner_count <= entry["px_count_all"] <= outer_count
    assert inner_seen <= entry["px_count_visib"] == entry["px_count_valid"] <= outer_seen
    assert entry["px_count_visib"] < entry["px_count_all"]
    assert entry["visib_fract"] == entry["px_count_visib"] / entry["px_count_all"]
    assert entry["bbox_obj"][0] < 0 <= entry["bbox_visib"][0] == 0
    assert _between(inner_all, entry["bbox_obj"], outer_all)
    assert _between(inner_visible, entry["bbox_visib"], outer_visible)


def test_a_board_outside_the_image_is_invisible_as_bop_says(small, geometry):
    # centre at u = 800 · (−500 / 500) + 319.5 = −480.5 px, half-width 176 px: left of the image, on the canvas
    pose = Pose(np.eye(3), np.array([-500.0, 0.0, 500.0]))
    image = geometry.render(pose)
    entry = bop.gt_info(image, np.zeros((480, 640), np.uint16), 640, 480)
    assert entry["px_count_visib"] == entry["px_count_valid"] == 0 and entry["px_count_all"] > 0
    assert entry["bbox_obj"] == entry["bbox_visib"] == [-1, -1, -1, -1] and entry["visib_fract"] == 0.0


# --- refusals, resumption ------------------------------------------------------------------------------------
def test_a_distorted_camera_is_refused_before_anything_is_rendered(small, tmp_path):
    distorted = dataclasses.replace(small, camera=dataclasses.replace(small.camera, distortion=(-0.1, 0.01, 0.0, 0.0)))
    with pytest.raises(ValueError, match=r"without lens distortion for the BOP layout .* found distortion \[-0\.1"):
        generate(distorted, tmp_path / "d", export_bop=True)
    assert not (tmp_path / "d").exists() or not list((tmp_path / "d").iterdir())
    with pytest.raises(ValueError, match="without lens distortion for the geometry images"):
        TargetGeometry(SimpleNamespace(camera=distorted.camera))  # refused before the scene is looked at


def test_a_resumed_export_adds_the_new_items_and_keeps_the_old_bytes(small, exported, tmp_path):
    out = tmp_path / "resumed"
    generate(small.replace_count(1), out, export_bop=True)
    first = (out / SCENE / "depth/000000.png").read_bytes()
    generate(small, out, export_bop=True)
    assert (out / SCENE / "depth/000000.png").read_bytes() == first
    for name in ("depth/000001.png", "mask/000001_000000.png", "scene_gt_info.json", "scene_camera.json"):
        assert (out / SCENE / name).read_bytes() == (exported / SCENE / name).read_bytes(), name
    assert f"{SCENE}/depth/000001.png" in _json(out / "manifest.json")["files"]


def test_the_bop_toolkit_reads_the_export(exported):
    """The toolkit's own readers (optional: bop_toolkit_lib is not on the package registries)."""
    inout = pytest.importorskip("bop_toolkit_lib.inout")
    scenewise = pytest.importorskip("bop_toolkit_lib.dataset.bop_scenewise")
    camera = inout.load_cam_params(exported / "bop/camera.json")
    assert camera["im_size"] == (640, 480)
    model = inout.load_ply(exported / "bop/models/obj_000001.ply")
    assert model["pts"].shape == (4, 3) and model["texture_file"] == "obj_000001.png"
    data = scenewise.load_image_data(
        exported / SCENE, 1, load_rgb=False, load_mask=True, load_gt=True, load_gt_info=True
    )
    truth = _truth(exported, 1)
    np.testing.assert_array_equal(data["gt"][0]["cam_R_m2c"], truth["R"])
    assert data["mask"].shape == data["mask_visib"].shape == (1, 480, 640)
    assert data["gt_info"][0]["px_count_all"] == int((data["mask"][0] > 0).sum())
