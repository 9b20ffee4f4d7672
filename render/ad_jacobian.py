"""The derivative of the expected image from Mitsuba 3's differentiable rendering: the check of the oracle's.

:func:`mitsuba_jacobian` renders the board of an :class:`~checkerpose.render.image_jacobian.ImageModel` and the
derivative of every pixel of a window with respect to the pose (and optionally the intrinsics), in Dr.Jit's
forward mode: one pass per parameter, each a Monte Carlo estimate of the boundary integral along the projected
edges (Mitsuba's ``direct_projective`` integrator, its primary-visibility term).

How the scene differs from :class:`~checkerpose.render.scene.CheckerScene`'s, and why:

* **The squares are geometry.** A bitmap texture's value changes in steps, so its derivative with respect to
  where it sits is zero almost everywhere: the derivative of a pixel lives in the motion of the edges across it,
  which only a visibility discontinuity (a shape's silhouette) carries. The board is one white emitting mesh (the
  printed rectangle), and the dark regions (the merged texels of :func:`~checkerpose.render.oracle.target_polygons`
  of value 0, welded into one mesh on the grid of their own edges, so that two dark texels side by side share an
  edge that is no silhouette) a second emitting mesh.
* **The dark mesh is in front of the white one.** Two coplanar meshes that share edges give wrong edge
  derivatives: the projective integrator traces the far side of a silhouette past both meshes to the background.
  So the dark mesh is moved towards the camera — by scaling its camera-frame vertices by ``1 − κ`` about the
  camera centre (:data:`DEPTH_SEPARATION` κ = 1e-4: 0.06 mm at 600 mm, some 20× Mitsuba's ray-spawn offset
  there and ~1000 float32 ulps of the distance). A scaling about the centre of projection leaves every projected
  point where it was: the image and its derivatives are exactly those of the coplanar board.
* **Every parameter moves geometry.** The vertices are built in Dr.Jit from the parameters: the board at
  ``R(ω) = exp([ω]×)·R``, ``t + δt`` (left-multiplied rotation about the camera axes, rad; mm), and the
  intrinsics through the equivalent geometry — a pixel u = fx·X/Z + cx is the same pixel of a camera
  (fx, fx, cx, cy) looking at the point ((fx + δfx)/fx·X + δcx·Z/fx, …): Mitsuba's ``perspective`` sensor has one
  focal length, and an emissive board of constant radiance looks the same whatever its depth, so fx ≠ fy, and
  derivatives in fx, fy, cx and cy, are all exact. A card in front (:class:`~checkerpose.visibility.Occluder`)
  is a third emitting mesh, fixed in the image (it moves with no parameter), placed as
  :class:`~checkerpose.render.scene.CheckerScene` places it (half the depth of the board's nearest corner).

Mitsuba ↔ OpenCV as in :mod:`checkerpose.render.scene`: Mitsuba's world frame is the OpenCV camera frame, film
pixel i spans [i, i + 1) (its centre i + ½ is OpenCV's u = i), so the OpenCV window (x, y, w, h) is the film's
crop (offset (x, y), size (w, h)). The film is ``hdrfilm`` with the box filter (pixel-area integration, as the
oracle) and ``sample_border`` (edges entering the window from outside).

The estimate's noise: the derivative is a Monte Carlo integral over the silhouettes with ``spp`` × (window
pixels) samples; its error per pixel falls like 1/√spp. The mean image is the primal render at the same spp.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from checkerpose.render.image_jacobian import (
    INTRINSIC_PARAMETERS,
    POSE_PARAMETERS,
    ImageJacobian,
    ImageModel,
    check_parameters,
)
from checkerpose.render.oracle import target_polygons
from checkerpose.render.scene import choose_variant, use_variant
from checkerpose.render.texture import texels_per_square

__all__ = ["DEPTH_SEPARATION", "INTEGRATOR", "mitsuba_jacobian", "mitsuba_mean_image"]

#: κ: the dark mesh's camera-frame vertices are scaled by 1 − κ about the camera centre (in front of the white
#: board by κ × its distance; the projection is unchanged).
DEPTH_SEPARATION = 1e-4
#: The integrator: only the primary-visibility boundary term (``sppp``, the edges seen directly) carries the
#: derivative of an emitter seen directly; the interior term (``sppc``) and the indirect one (``sppi``) are zero
#: here and are switched off.
INTEGRATOR = {"type": "direct_projective", "sppc": 0, "sppi": 0}


def _ad_variant(variant: str | None) -> str:
    """The Mitsuba variant to differentiate in: a JIT (``*_ad_*``) one.

    Raises
    ------
    ValueError
        If only the scalar variant is available or was asked for.
    """
    chosen = choose_variant(variant)
    if chosen.startswith("scalar"):
        raise ValueError(
            f"expected a differentiable Mitsuba variant (llvm_ad_mono or cuda_ad_mono), found {chosen!r}: scalar "
            "variants have no automatic differentiation (the LLVM variant needs libLLVM: install libllvm19, or set "
            "DRJIT_LIBLLVM_PATH)"
        )
    return chosen


def _check_model(model: ImageModel) -> None:
    """Refuse what the scene cannot model: an :class:`ImageModel` of a pinhole camera, the board in front of it."""
    if not isinstance(model, ImageModel):
        raise ValueError(f"expected an ImageModel, found {type(model).__name__}")
    if model.camera.is_distorted:
        raise ValueError(
            "expected a pinhole camera (Mitsuba's perspective sensor), found the "
            f"{model.camera.model} lens distortion {list(model.camera.distortion)}"
        )
    outline = _outline(model)
    camera_centre = -model.pose.R.T @ model.pose.t  # in the target frame
    if np.any(outline[:, 2] <= 0) or camera_centre[2] == 0:
        raise ValueError(
            "expected the whole board in front of the camera and not seen edge-on, found its corners at depth "
            f"{outline[:, 2].round(3).tolist()} mm"
        )


def _outline(model: ImageModel) -> NDArray[np.float64]:
    """The printed board's corners in the camera frame (4, 3), mm."""
    w, h = model.target.size_mm
    corners = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
    return model.pose.apply(corners)


def _dark_mesh(model: ImageModel) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """The dark regions as one welded mesh in the target frame: vertices (V, 2) mm and triangles (F, 3).

    The merged texels of value 0 cut along the grid of their own edges' coordinates; a cell of that grid is dark
    when a dark texel covers it. Neighbouring dark cells share their vertices, so their common side is an
    interior edge of the mesh (no silhouette), and no T-junction leaves a crack.
    """
    quads, values = target_polygons(model.target, texels_per_square(model.target))
    dark = quads[values < 0.5]
    xs, ys = np.unique(dark[:, :, 0]), np.unique(dark[:, :, 1])
    cells = np.zeros((len(ys) - 1, len(xs) - 1), dtype=bool)
    for quad in dark:
        i0, i1 = np.searchsorted(xs, [quad[:, 0].min(), quad[:, 0].max()])
        j0, j1 = np.searchsorted(ys, [quad[:, 1].min(), quad[:, 1].max()])
        cells[j0:j1, i0:i1] = True
    rows, columns = np.nonzero(cells)
    corner_ids = np.stack(
        [rows * len(xs) + columns, rows * len(xs) + columns + 1, (rows + 1) * len(xs) + columns + 1]
        + [(rows + 1) * len(xs) + columns],
        axis=1,
    )
    used, inverse = np.unique(corner_ids, return_inverse=True)
    corner_ids = inverse.reshape(corner_ids.shape)
    vertices = np.column_stack([xs[used % len(xs)], ys[used // len(xs)]])
    triangles = np.concatenate([corner_ids[:, [0, 1, 2]], corner_ids[:, [0, 2, 3]]])
    return vertices, triangles


def _facing_camera(vertices: NDArray[np.float64], triangles: NDArray[np.int64]) -> NDArray[np.int64]:
    """``triangles`` wound so that each one's normal (p1 − p0) × (p2 − p0) points towards the camera centre (the
    origin of ``vertices``' frame): an area emitter emits on its normal's side only."""
    p0, p1, p2 = (vertices[triangles[:, k]] for k in range(3))
    away = np.einsum("ij,ij->i", np.cross(p1 - p0, p2 - p0), p0) > 0
    return np.where(away[:, None], triangles[:, [0, 2, 1]], triangles)


def _render_frame(model: ImageModel) -> NDArray[np.float64]:
    """A (3,) scaling of camera-frame points into the render's frame: Mitsuba's camera has focal length fx on
    both axes, so Y is scaled by fy/fx (the same pixels)."""
    return np.array([1.0, model.camera.fy / model.camera.fx, 1.0])


def _tangents(model: ImageModel, points_target: NDArray[np.float64], parameters: tuple[str, ...]) -> NDArray:
    """The render-frame velocity of each point (N, 3) per parameter: (P, N, 3), mm per rad | mm | px."""
    camera, pose = model.camera, model.pose
    rotated = points_target @ pose.R.T  # R p: exp([ω]×) R p + t moves by e_k × R p per rad of ω_k at ω = 0
    camera_points = rotated + pose.t
    scale = _render_frame(model)
    zeros = np.zeros(len(points_target))
    tangents = []
    for name in parameters:
        if name in POSE_PARAMETERS[:3]:
            axis = np.eye(3)[POSE_PARAMETERS.index(name)]
            tangents.append(np.cross(axis, rotated) * scale)
        elif name in POSE_PARAMETERS[3:]:
            tangents.append(np.tile(np.eye(3)[POSE_PARAMETERS.index(name) - 3] * scale, (len(points_target), 1)))
        else:  # u = fx X/Z + cx is the render camera's (fx, fx, cx, cy) pixel of ((fx + δfx)/fx X + δcx Z/fx, …)
            x, y, z = camera_points.T
            velocity = {
                "f": (x / camera.fx, y / camera.fx, zeros),  # fx and fy together
                "fx": (x / camera.fx, zeros, zeros),
                "fy": (zeros, y / camera.fx, zeros),
                "cx": (z / camera.fx, zeros, zeros),
                "cy": (zeros, z / camera.fx, zeros),
            }[name]
            tangents.append(np.column_stack(velocity))
    return np.array(tangents).reshape(len(parameters), len(points_target), 3)


def _occluder_corners(model: ImageModel) -> NDArray[np.float64]:
    """The card's corners in the render frame (4, 3), mm: fronto-parallel at half the depth of the board's nearest
    corner, spanning the rays through the occluder's pinhole rectangle (as CheckerScene places it)."""
    occluder, camera = model.occluder, model.camera
    depth = 0.5 * float(_outline(model)[:, 2].min())
    u = np.array([occluder.u0, occluder.u1, occluder.u1, occluder.u0])
    v = np.array([occluder.v0, occluder.v0, occluder.v1, occluder.v1])
    # the render camera's focal length is fx on both axes
    return np.column_stack(
        [(u - camera.cx) / camera.fx * depth, (v - camera.cy) / camera.fx * depth, np.full(4, depth)]
    )


def _mesh(mi, name: str, vertices: NDArray[np.float64], triangles: NDArray[np.int64], radiance: float):
    """An emitting Mitsuba mesh (area emitter of constant ``radiance`` on the camera's side, reflecting nothing)."""
    props = mi.Properties()
    props["emitter"] = mi.load_dict({"type": "area", "radiance": float(radiance)})
    props["bsdf"] = mi.load_dict({"type": "diffuse", "reflectance": 0.0})
    mesh = mi.Mesh(name, len(vertices), len(triangles), props=props)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(np.asarray(vertices, dtype=np.float32).ravel())
    params["faces"] = mi.UInt32(np.asarray(_facing_camera(vertices, triangles), dtype=np.uint32).ravel())
    params.update()
    return mesh


class _Scene:
    """The Mitsuba scene of one model on one window: the meshes, the sensor cropped to the window, and the
    tangents of the board's vertices (render frame) for each parameter."""

    def __init__(self, model: ImageModel, window: tuple[int, int, int, int], parameters: tuple[str, ...], mi):
        self.mi = mi
        camera = model.camera
        w_mm, h_mm = model.target.size_mm
        white_target = np.array([[-w_mm / 2, -h_mm / 2], [w_mm / 2, -h_mm / 2], [w_mm / 2, h_mm / 2]])
        white_target = np.vstack([white_target, [[-w_mm / 2, h_mm / 2]]])
        dark_target, dark_triangles = _dark_mesh(model)
        self.parts = {}  # name -> (vertices (N, 3) render frame, tangents (P, N, 3), scale)
        scale = _render_frame(model)
        for name, points, factor in (("white", white_target, 1.0), ("dark", dark_target, 1.0 - DEPTH_SEPARATION)):
            planar = np.column_stack([points, np.zeros(len(points))])
            vertices = model.pose.apply(planar) * scale * factor
            self.parts[name] = (vertices, _tangents(model, planar, parameters) * factor)
        # the window as a film of its own: a camera of principal point (cx − x, cy − y) and w × h pixels (Mitsuba
        # 3.9's boundary term splats into a cropped film without its crop offset, so no crop is used)
        x, y, w, h = window
        scene = {
            "type": "scene",
            "integrator": dict(INTEGRATOR),
            "sensor": {
                "type": "perspective",
                "fov_axis": "x",
                "fov": float(np.degrees(2.0 * np.arctan(w / (2.0 * camera.fx)))),
                "near_clip": 1e-3,
                "far_clip": 1e9,
                # cx = W·(½ − ppo_x) − ½ (render/scene.py), with the render camera's focal length fx on both axes
                "principal_point_offset_x": float(0.5 - (camera.cx - x + 0.5) / w),
                "principal_point_offset_y": float(0.5 - (camera.cy - y + 0.5) / h),
                "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 0], target=[0, 0, 1], up=[0, -1, 0]),
                "film": {
                    "type": "hdrfilm",
                    "width": int(w),
                    "height": int(h),
                    "rfilter": {"type": "box"},
                    "pixel_format": "luminance",
                    "component_format": "float32",
                    "sample_border": True,
                },
                "sampler": {"type": "multijitter", "sample_count": 1},
            },
            "environment": {"type": "constant", "radiance": float(model.background)},
            "white": _mesh(mi, "white", self.parts["white"][0], np.array([[0, 1, 2], [0, 2, 3]]), model.white),
            "dark": _mesh(mi, "dark", self.parts["dark"][0], dark_triangles, model.dark),
        }
        if model.occluder is not None:
            card = _occluder_corners(model)
            scene["occluder"] = _mesh(mi, "occluder", card, np.array([[0, 1, 2], [0, 2, 3]]), model.occluder.radiance)
        self.scene = mi.load_dict(scene)
        self.params = mi.traverse(self.scene)
        self.integrator = self.scene.integrator()

    def mean(self, spp: int, seed: int) -> NDArray[np.float64]:
        """The primal render of the window (h, w)."""
        image = self.integrator.render(self.scene, sensor=0, seed=int(seed), spp=int(spp))
        return np.array(image, dtype=np.float64)[..., 0]

    def derivative(self, k: int, spp: int, seed: int) -> NDArray[np.float64]:
        """∂image/∂(parameter k) on the window (h, w): one forward-mode pass."""
        import drjit as dr

        mi = self.mi
        theta = mi.Float(0.0)
        dr.enable_grad(theta)
        for name, (vertices, tangents) in self.parts.items():
            base = mi.Point3f(*(mi.Float(np.asarray(vertices[:, i], dtype=np.float32)) for i in range(3)))
            velocity = mi.Vector3f(*(mi.Float(np.asarray(tangents[k][:, i], dtype=np.float32)) for i in range(3)))
            self.params[f"{name}.vertex_positions"] = dr.ravel(base + theta * velocity)
        self.params.update()
        dr.set_grad(theta, 1.0)
        gradient = self.integrator.render_forward(self.scene, params=self.params, sensor=0, seed=int(seed), spp=spp)
        return np.array(gradient, dtype=np.float64)[..., 0]


def _check_settings(spp, seed, margin_px, threads) -> None:
    for name, value, least in (("spp", spp, 1), ("seed", seed, 0), ("margin_px", margin_px, 0)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
            raise ValueError(f"expected {name} to be an integer ≥ {least}, found {value!r}")
    if seed >= 2**32:
        raise ValueError(f"expected seed < 2³², found {seed!r}")
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1):
        raise ValueError(f"expected threads to be a positive integer or None, found {threads!r}")


def _check_window(model: ImageModel, window) -> tuple[int, int, int, int]:
    try:
        x, y, w, h = (int(v) for v in window)
    except (TypeError, ValueError):
        raise ValueError(f"expected window (x, y, width, height) of integers, found {window!r}") from None
    camera = model.camera
    if w < 1 or h < 1 or x < 0 or y < 0 or x + w > camera.width or y + h > camera.height:
        raise ValueError(
            f"expected a window (x, y, width, height) inside the {camera.width}×{camera.height} image with "
            f"width, height ≥ 1, found {window!r}"
        )
    return x, y, w, h


def _prepare(model, parameters, window, margin_px, spp, seed, variant, threads):
    """Check everything and build the scene: (scene, parameters, window)."""
    _check_model(model)
    parameters = check_parameters(parameters)
    _check_settings(spp, seed, margin_px, threads)
    if model.occluder is not None and set(parameters) & set(INTRINSIC_PARAMETERS):
        raise ValueError(
            "expected pose parameters only with an occluder (its card is placed through the intrinsics, so moving "
            f"them moves it), found {list(parameters)}"
        )
    window = model.window(margin_px) if window is None else _check_window(model, window)
    mi = use_variant(_ad_variant(variant))
    if threads is not None:
        import drjit as dr

        dr.set_thread_count(int(threads))
    return _Scene(model, window, parameters, mi), parameters, window


def mitsuba_jacobian(
    model: ImageModel,
    parameters: tuple[str, ...] = POSE_PARAMETERS,
    window: tuple[int, int, int, int] | None = None,
    margin_px: int = 8,
    spp: int = 256,
    seed: int = 0,
    variant: str | None = None,
    threads: int | None = None,
) -> ImageJacobian:
    """The expected radiance and its derivatives by Mitsuba 3's differentiable rendering (forward mode).

    Parameters
    ----------
    model : ImageModel
        A pinhole camera, the board, the pose and the radiances (and optionally a card in front).
    parameters : tuple of str
        Of :data:`~checkerpose.render.image_jacobian.POSE_PARAMETERS` (ω rad about the camera axes, left-multiplied;
        t mm) and :data:`~checkerpose.render.image_jacobian.INTRINSIC_PARAMETERS` (f, fx, fy, cx, cy px; not with an
        occluder).
    window : (x, y, w, h), optional
        OpenCV pixels; default :meth:`ImageModel.window` with ``margin_px``.
    margin_px : int
    spp : int
        Samples per pixel of the mean image and of each derivative's boundary integral (``spp`` × window
        pixels samples on the silhouettes).
    seed : int
        Of Mitsuba's sampler, 0 ≤ seed < 2³² (the same for every parameter's pass).
    variant : str, optional
        ``llvm_ad_mono`` (default when libLLVM is present) or ``cuda_ad_mono``.
    threads : int, optional
        Dr.Jit's thread count (``drjit.set_thread_count``; it stays set for the process).

    Returns
    -------
    ImageJacobian
        ``mean`` (h, w) and ``jacobian`` (h, w, P) on ``window``, ``method`` "mitsuba"; float64 copies of
        float32 renders.

    Raises
    ------
    ValueError
        Unknown or repeated parameters, intrinsics with an occluder, lens distortion (a pinhole only), a board behind
        the camera or edge-on, a window outside the image, bad spp / seed / margin / threads, or no differentiable
        variant (scalar only).
    """
    scene, parameters, window = _prepare(model, parameters, window, margin_px, spp, seed, variant, threads)
    mean = scene.mean(spp, seed)
    jacobian = np.stack([scene.derivative(k, spp, seed) for k in range(len(parameters))], axis=-1)
    return ImageJacobian(mean, jacobian, parameters, window, "mitsuba")


def mitsuba_mean_image(
    model: ImageModel,
    window: tuple[int, int, int, int] | None = None,
    margin_px: int = 8,
    spp: int = 256,
    seed: int = 0,
    variant: str | None = None,
    threads: int | None = None,
) -> NDArray[np.float64]:
    """The expected radiance on ``window`` (h, w) rendered by the scene of :func:`mitsuba_jacobian` (no
    derivative): what a finite difference of converged renders takes (at ``model.perturbed(...)``)."""
    scene, _, window = _prepare(model, POSE_PARAMETERS, window, margin_px, spp, seed, variant, threads)
    return scene.mean(spp, seed)
