"""The target's geometry at every pixel centre: Z depth and silhouette from Mitsuba's ``aov`` integrator.

A :class:`~checkerpose.render.CheckerScene` renders radiance, integrated over each pixel's area. The
geometry images (what a depth camera or a rasteriser gives: the target's Z and whether it is seen) are
sampled at each pixel's centre instead, by a second, small Mitsuba scene of the same camera and target:

* The sensor is the scene's pinhole (a thin lens's centre ray is the pinhole ray), one sample per pixel
  at its centre (``stratified``, 1 spp, no jitter), with a box filter: each pixel holds exactly the
  value of its one centre ray, the same on every run. OpenCV pixel u is Mitsuba film pixel u (centre
  u + ½), as in :mod:`checkerpose.render.scene`.
* The film is a *canvas* larger than the image, so that the part of the silhouette outside the image
  is counted too (BOP counts the silhouette on an image extended by its width and height on each
  side); only the window holding the projected target is traced (``film.crop_offset``/``crop_size``).
* The integrator is ``aov`` with ``depth`` and ``position``. Mitsuba's ``depth`` AOV is ``si.t``: the
  distance along the *unit* ray from the ray's origin, and the perspective sensor starts its rays on
  the near-clip plane, ``near_clip / d_z`` along the ray from the pinhole. So depth is neither Z nor the
  distance from the pinhole: ``Z = depth · d_z + near_clip``. In float32 that loses ~5 ulps of the
  distance (2.5e-4 mm at 700 mm). Z is therefore read from the ``position`` AOV (the hit point), in a
  world frame whose origin is the target's centre rounded to whole millimetres (exact in float32):
  the coordinates Mitsuba computes stay small (≤ the target's size), the camera's position is exact,
  and Z = position.z + that origin's z, in float64, is within ~1e-4 mm of the plane's exact Z (measured
  on the small preset's first six poses and one at 400 mm: ≤ 7.7e-5 mm with llvm_ad_mono, ≤ 1.2e-4 mm
  with scalar_rgb; 1.5e-4 mm with llvm_ad_mono and the camera at the world's origin).
  The depth AOV marks the hits (Mitsuba writes 0 where a ray misses).

Only pinhole geometry is rendered: a camera with lens distortion is refused.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from checkerpose import Pose
from checkerpose.render.scene import CheckerScene, use_variant

__all__ = ["NEAR_CLIP_MM", "GeometryImage", "TargetGeometry"]

#: The near-clip distance of the geometry sensor, mm (the depth AOV is measured from there).
NEAR_CLIP_MM = 1e-3


@dataclass(frozen=True)
class GeometryImage:
    """The target's geometry at the pixel centres of a window (which may extend beyond the image).

    Attributes
    ----------
    window : (x, y, width, height)
        Pixels, in the image's OpenCV pixel coordinates: ``z_mm[r, c]`` is pixel ``(x + c, y + r)``.
    z_mm : ndarray, shape (height, width), float64
        Z (along the optical axis, OpenCV camera frame) of the target's point seen through the pixel
        centre, mm; 0 where the ray misses the target.
    depth_aov_mm : ndarray, shape (height, width), float32
        Mitsuba's ``depth`` AOV as it returns it: the distance along the unit ray from the ray's origin
        on the near-clip plane (:data:`NEAR_CLIP_MM`), mm; 0 where the ray misses.
    """

    window: tuple[int, int, int, int]
    z_mm: NDArray[np.float64]
    depth_aov_mm: NDArray[np.float32]

    @property
    def silhouette(self) -> NDArray[np.bool_]:
        """Pixels whose centre ray hits the target, shape (height, width)."""
        return self.depth_aov_mm > 0

    def in_image(self, width: int, height: int) -> NDArray[np.float64]:
        """Z over the whole image ``width × height`` (0 where the target is not seen), float64, mm."""
        x, y, w, h = self.window
        z = np.zeros((height, width), dtype=np.float64)
        x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + w, width), min(y + h, height)
        if x0 < x1 and y0 < y1:
            z[y0:y1, x0:x1] = self.z_mm[y0 - y : y1 - y, x0 - x : x1 - x]
        return z


class TargetGeometry:
    """Renders :class:`GeometryImage` for the camera and target of an existing :class:`CheckerScene`.

    Parameters
    ----------
    scene : CheckerScene
        Its camera (fx = fy, no distortion), target, variant and placement of the target are used;
        the scene itself is not changed.
    beyond : (int, int), optional
        How far the canvas reaches beyond the image on each side, (columns, rows) of pixels; by
        default the image's width and height (BOP's extended image for the silhouette).

    Raises
    ------
    ValueError
        If the camera has lens distortion, or ``beyond`` is not two non-negative integers.
    """

    def __init__(self, scene: CheckerScene, beyond: tuple[int, int] | None = None) -> None:
        camera = scene.camera
        if getattr(camera, "is_distorted", False):
            raise ValueError(
                "expected a camera without lens distortion for the geometry images (they are a pinhole's), "
                f"found distortion {list(camera.distortion)} ({camera.model})"
            )
        beyond = (camera.width, camera.height) if beyond is None else beyond
        if len(beyond) != 2 or any(int(b) != b or b < 0 for b in beyond):
            raise ValueError(f"expected beyond to be two non-negative integers (columns, rows), found {beyond!r}")
        self.scene = scene
        self.beyond = (int(beyond[0]), int(beyond[1]))
        self._lock = threading.Lock()
        self._mi = use_variant(scene.variant)
        self._scene = self._mi.load_dict(self._scene_dict())
        self._params = self._mi.traverse(self._scene)
        self._integrator = self._mi.load_dict({"type": "aov", "aovs": "dd.y:depth,pp:position"})

    @property
    def canvas(self) -> tuple[int, int, int, int]:
        """The pixels that can be rendered, (x, y, width, height) in image coordinates."""
        bx, by = self.beyond
        return -bx, -by, self.scene.camera.width + 2 * bx, self.scene.camera.height + 2 * by

    def _scene_dict(self) -> dict:
        mi, camera = self._mi, self.scene.camera
        _, _, width, height = self.canvas
        cx, cy = camera.cx + self.beyond[0], camera.cy + self.beyond[1]  # the principal point on the canvas
        sensor = {
            "type": "perspective",
            "fov_axis": "x",
            "fov": float(np.degrees(2.0 * np.arctan(width / (2.0 * camera.fx)))),
            "near_clip": NEAR_CLIP_MM,
            "far_clip": 1e9,
            "to_world": mi.ScalarTransform4f(),  # set per pose (:meth:`render`)
            # cx = W·(½ − ppo_x) − ½ (render/scene.py), on the canvas
            "principal_point_offset_x": float(0.5 - (cx + 0.5) / width),
            "principal_point_offset_y": float(0.5 - (cy + 0.5) / height),
            "film": {
                "type": "hdrfilm",
                "width": width,
                "height": height,
                "rfilter": {"type": "box"},
                "pixel_format": "luminance",
                "component_format": "float32",
            },
            "sampler": {"type": "stratified", "sample_count": 1, "jitter": False},
        }
        return {"type": "scene", "sensor": sensor, "target": {"type": "rectangle"}}

    def window(self, pose: Pose) -> tuple[int, int, int, int] | None:
        """The canvas pixels holding the projected target (a pixel wider on each side), or None when the
        target projects outside the canvas.

        Raises
        ------
        ValueError
            If a corner of the printed target is not in front of the camera.
        """
        w, h = self.scene.target.size_mm
        outline = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
        pixels = self.scene.camera.project(pose.apply(outline))  # refuses a corner behind the camera
        cx, cy, cw, ch = self.canvas
        x0 = max(int(np.floor(pixels[:, 0].min())) - 1, cx)
        y0 = max(int(np.floor(pixels[:, 1].min())) - 1, cy)
        x1 = min(int(np.ceil(pixels[:, 0].max())) + 1, cx + cw - 1)
        y1 = min(int(np.ceil(pixels[:, 1].max())) + 1, cy + ch - 1)
        if x0 > x1 or y0 > y1:
            return None
        return x0, y0, x1 - x0 + 1, y1 - y0 + 1

    def render(self, pose: Pose) -> GeometryImage:
        """The target's Z and silhouette at ``pose`` over :meth:`window` (an empty window when the target
        is outside the canvas).

        Raises
        ------
        ValueError
            If a corner of the printed target is not in front of the camera.
        """
        window = self.window(pose)
        if window is None:
            return GeometryImage((0, 0, 0, 0), np.zeros((0, 0)), np.zeros((0, 0), dtype=np.float32))
        mi = self._mi
        # the world's origin at the target's centre rounded to whole mm: exact in float32, small coordinates
        origin = np.round(np.asarray(pose.t, dtype=np.float64))
        placement = self.scene._placement(pose)  # world_from_rectangle in the camera frame (render/scene.py)
        placement[:3, 3] -= origin
        camera_to_world = mi.ScalarTransform4f().translate((-origin).tolist()) @ mi.ScalarTransform4f().look_at(
            origin=[0, 0, 0], target=[0, 0, 1], up=[0, -1, 0]
        )
        x, y, w, h = window
        cx, cy, _, _ = self.canvas
        with self._lock:
            use_variant(self.scene.variant)
            self._params["target.to_world"] = mi.ScalarTransform4f(placement.tolist())
            self._params["sensor.to_world"] = camera_to_world
            self._params["sensor.film.crop_offset"] = mi.ScalarPoint2u(x - cx, y - cy)
            self._params["sensor.film.crop_size"] = mi.ScalarVector2u(w, h)
            self._params.update()
            channels = np.array(mi.render(self._scene, integrator=self._integrator, spp=1, seed=0), dtype=np.float32)
        depth_aov, position_z = channels[..., 0], channels[..., 3]
        hit = depth_aov > 0
        z = np.where(hit, position_z.astype(np.float64) + origin[2], 0.0)
        return GeometryImage(window, z, np.where(hit, depth_aov, np.float32(0.0)))
