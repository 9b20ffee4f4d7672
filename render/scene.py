"""One Mitsuba 3 scene of the checker target, reused across poses.

Mitsuba ↔ OpenCV (docs/design.md, verified by the oracle tests):

* The sensor sits at the origin with ``look_at(origin=0, target=+z, up=−y)``,
  so Mitsuba's world frame *is* the OpenCV camera frame (Mitsuba's camera-local
  frame is OpenCV's rotated 180° about z). A pose moves the target: its
  rectangle's ``to_world`` is ``[R | t] · (target-local placement)``, changed
  through ``mi.traverse``, never by reloading the scene.
* Film pixel i spans [i, i + 1) with its centre at i + ½: OpenCV u = Mitsuba u − ½.
* ``perspective`` has one focal length: ``x_fov = 2·atan(W / (2 fx))``; fx ≠ fy
  is refused. ``principal_point_offset_x/y`` are fractions of the film size
  moving the principal point left/up: cx = W·(½ − ppo_x) − ½, cy = H·(½ − ppo_y) − ½.
* ``thinlens`` has no principal-point offset: an off-centre principal point
  is refused for it rather than silently shifting the truth.
* A ``rectangle`` spans [−1, 1]² with normal +z; uv (0, 0) at local (−1, −1), v
  along +y, and a bitmap's row 0 at v = 0 — so texture row 0 lands on the
  target's top edge (smallest y) without a flip. The normal +z points away
  from a camera that faces the target, hence ``flip_normals`` for the
  emitter, and a two-sided BSDF.
* The built-in ``checkerboard`` texture has opposite parity in two code paths:
  a ``bitmap`` with ``filter_type: nearest`` is used instead.
* An occluder (:class:`checkerpose.visibility.Occluder`, a rectangle of the pinhole image) is a second
  ``rectangle``, fronto-parallel at half the depth of the board's nearest point, spanning exactly the rays
  through that rectangle: it hides the corners whose pinhole projections it covers, whatever the lens. It is
  in the scene only when the scene is made with ``occluder_radiance``; each render places it anew. Only
  with emissive lighting is the rest of the board rendered exactly as without the card: under
  ``environment`` lighting the card also shades the board around it (at 16 spp, pixels 3–60 px from the
  card about 0.002 darker on average, single pixels up to 0.06), so a dataset's configuration refuses an
  occluder there.
* A camera with lens distortion uses :mod:`~checkerpose.render.distorted_sensor`'s sensor instead of
  ``perspective``: it shoots its rays from the world origin in the OpenCV camera frame (the world frame
  above) and handles fx, fy, cx, cy itself, so ``to_world`` and the principal-point offset are not used.
"""

from __future__ import annotations

import threading
import warnings
from dataclasses import dataclass, field
from types import ModuleType

import numpy as np
from numpy.typing import NDArray

from checkerpose import Camera, Pose, Target
from checkerpose.provenance import provenance
from checkerpose.render import distorted_sensor
from checkerpose.render.distorted_sensor import distorted_outline
from checkerpose.render.texture import target_texture, texels_per_square
from checkerpose.visibility import Occluder

__all__ = [
    "VARIANTS",
    "CheckerScene",
    "OccludedView",
    "RenderSettings",
    "choose_variant",
    "deterministic_film",
    "occluder_window",
    "target_window",
    "use_variant",
]

VARIANTS = ("llvm_ad_mono", "scalar_rgb", "cuda_ad_mono")
LIGHTING = ("emissive", "environment")
SAMPLERS = ("stratified", "multijitter")
FILTERS = ("box", "gaussian")


@dataclass(frozen=True)
class RenderSettings:
    """How the target is photographed.

    Attributes
    ----------
    spp : int
        Samples per pixel (> 0). The default, 121 (11²), is the smallest tested at which the render
        agrees with the exact oracle to 0.01 px RMS in corner position (``make bench``).
    sampler : {"stratified", "multijitter"}
        Multi-jittered (the default) converges a little faster at edges than stratified.
    rfilter : {"box", "gaussian"}
        Box is exact pixel-area integration (what the oracle computes). Gaussian is Mitsuba's
        (σ = 0.5 px), about 9× slower here (every pixel gathers its 5×5 neighbours' samples in a fixed
        order), and refused by the scalar_rgb variant, whose film would add it in thread order.
    lighting : {"emissive", "environment"}
        ``emissive``: the target emits its reflectance pattern as radiance —
        exact radiometry, noise only from pixel-area sampling (for the truth
        tests). ``environment``: a diffuse, two-sided target lit by a uniform
        environment of radiance ``environment``, which is also the background.
    black, white : float
        Reflectances of the dark squares and of the white paper (printed paper: ~0.05 and ~0.85).
    background : float
        Radiance behind the target in emissive mode.
    environment : float
        Radiance of the environment in environment mode.
    crop : bool
        Render only the window that holds the target plus ``crop_margin_px``; the rest is background.
    crop_margin_px : int
    aperture_radius_mm : float
        > 0 selects Mitsuba's ``thinlens`` (defocus blur); 0 is a pinhole.
    focus_distance_mm : float or None
        Thin-lens focus distance; by default the target's distance at each pose.
    """

    spp: int = 121
    sampler: str = "multijitter"
    rfilter: str = "box"
    lighting: str = "emissive"
    black: float = 0.05
    white: float = 0.85
    background: float = 0.2
    environment: float = 1.0
    crop: bool = True
    crop_margin_px: int = 8
    aperture_radius_mm: float = 0.0
    focus_distance_mm: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.spp, bool) or int(self.spp) != self.spp or self.spp <= 0:
            raise ValueError(f"expected spp to be a positive integer, found {self.spp!r}")
        for name, allowed in (("sampler", SAMPLERS), ("rfilter", FILTERS), ("lighting", LIGHTING)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"expected {name} in {list(allowed)}, found {getattr(self, name)!r}")
        for name in ("black", "white", "background", "environment", "aperture_radius_mm"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"expected {name} to be a non-negative finite number, found {value!r}")
        if not self.black < self.white:
            raise ValueError(f"expected black < white, found black = {self.black}, white = {self.white}")
        if self.focus_distance_mm is not None and not self.focus_distance_mm > 0:
            raise ValueError(f"expected focus_distance_mm > 0, found {self.focus_distance_mm!r}")
        if int(self.crop_margin_px) != self.crop_margin_px or self.crop_margin_px < 0:
            raise ValueError(f"expected crop_margin_px to be a non-negative integer, found {self.crop_margin_px!r}")

    @property
    def radiances(self) -> tuple[float, float, float]:
        """(dark, white, background) radiance as the film sees them."""
        if self.lighting == "emissive":
            return self.black, self.white, self.background
        return self.black * self.environment, self.white * self.environment, self.environment

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def _llvm_problem() -> str | None:
    """Why Dr.Jit's LLVM backend cannot be used here, or None."""
    import drjit as dr

    if not dr.has_backend(dr.JitBackend.LLVM):
        return "Dr.Jit found no libLLVM"
    version = dr.detail.llvm_version()
    if version[0] < 16:
        return f"Dr.Jit found LLVM {'.'.join(map(str, version))}, and drjit 1.5 aborts on LLVM < 16"
    return None


def choose_variant(requested: str | None = None) -> str:
    """The Mitsuba variant to use: the request, or llvm_ad_mono with a fall-back to scalar_rgb.

    Raises
    ------
    ValueError
        An unknown variant, or an explicitly requested variant whose backend is missing.
    """
    if requested is not None and requested not in VARIANTS:
        raise ValueError(f"unknown variant {requested!r}: expected one of {list(VARIANTS)}")
    import drjit as dr

    if requested == "cuda_ad_mono":
        if not dr.has_backend(dr.JitBackend.CUDA):
            raise ValueError("variant 'cuda_ad_mono' requested, but Dr.Jit found no CUDA device/driver")
        return requested
    if requested == "scalar_rgb":
        return requested
    problem = _llvm_problem()
    if problem is None:
        return "llvm_ad_mono"
    if requested == "llvm_ad_mono":
        raise ValueError(
            f"variant 'llvm_ad_mono' requested, but {problem}; install libllvm19 "
            "(Debian: apt-get install libllvm19) or set DRJIT_LIBLLVM_PATH"
        )
    warnings.warn(
        f"checkerpose.render: using scalar_rgb (slow) because {problem}; fix: install libllvm19 "
        "(Debian: apt-get install libllvm19, which `make` does as root) or set DRJIT_LIBLLVM_PATH",
        RuntimeWarning,
        stacklevel=2,
    )
    return "scalar_rgb"


_VARIANT_LOCK = threading.Lock()


def use_variant(variant: str) -> ModuleType:
    """Mitsuba with ``variant`` active: ``mi.set_variant`` only when another variant (or none) is.

    Mitsuba's variant is global to the process and ``mi.set_variant`` re-initialises its plugins, so
    it is set once per process — again only when a scene of another variant renders in between.
    Scenes of two variants therefore must not render at the same time in two threads.

    Returns
    -------
    module
        ``mitsuba``.
    """
    import mitsuba as mi

    with _VARIANT_LOCK:
        if mi.variant() != variant:
            mi.set_variant(variant)
    return mi


def target_window(camera: Camera, target: Target, pose: Pose, margin_px: int) -> tuple[int, int, int, int]:
    """Pixel window (x, y, width, height) holding the projected printed target plus a margin.

    With lens distortion the target's edges are curves: its outline is sampled densely (chords within
    :data:`~checkerpose.render.distorted_sensor.OUTLINE_TOLERANCE_PX` of the curve) and projected through
    the lens, and the target must not reach past a fold of the lens model into the image
    (:func:`~checkerpose.render.distorted_sensor.check_board_in_lens`), nor have an inner corner past one
    anywhere (:func:`~checkerpose.render.distorted_sensor.check_corners_in_lens`, the criterion with which
    ``run`` refuses a truth).

    Raises
    ------
    ValueError
        If a corner of the printed target is behind the camera, the target is outside the view, or (with
        distortion) part of it is seen past a fold of the lens model, or an inner corner lies past one.
    """
    w, h = target.size_mm
    outline = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
    camera_points = pose.apply(outline)
    if np.any(camera_points[:, 2] <= 0):
        raise ValueError(
            "expected the target in front of the camera, found corners at depth "
            f"{camera_points[:, 2].round(3).tolist()} mm"
        )
    if camera.is_distorted:
        pixels, slack = distorted_outline(camera, target, pose)
    else:
        pixels, slack = camera.project(camera_points), 0.0
    x0 = int(np.floor(pixels[:, 0].min() - slack + 0.5)) - margin_px
    x1 = int(np.floor(pixels[:, 0].max() + slack + 0.5)) + margin_px
    y0 = int(np.floor(pixels[:, 1].min() - slack + 0.5)) - margin_px
    y1 = int(np.floor(pixels[:, 1].max() + slack + 0.5)) + margin_px
    if x1 < 0 or y1 < 0 or x0 >= camera.width or y0 >= camera.height:
        raise ValueError(
            f"expected the target inside the {camera.width}×{camera.height} view, found it at "
            f"u ∈ [{pixels[:, 0].min():.1f}, {pixels[:, 0].max():.1f}], "
            f"v ∈ [{pixels[:, 1].min():.1f}, {pixels[:, 1].max():.1f}]"
        )
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, camera.width - 1), min(y1, camera.height - 1)
    return x0, y0, x1 - x0 + 1, y1 - y0 + 1


def occluder_window(camera: Camera, occluder: Occluder, margin_px: int) -> tuple[int, int, int, int] | None:
    """Pixel window (x, y, width, height) holding ``occluder``'s image plus a margin, clipped to the image;
    None when it lies outside the image. Through a lens its outline is curved: the whole image."""
    if camera.is_distorted:
        return 0, 0, camera.width, camera.height
    x0 = int(np.floor(occluder.u0 + 0.5)) - margin_px
    x1 = int(np.floor(occluder.u1 + 0.5)) + margin_px
    y0 = int(np.floor(occluder.v0 + 0.5)) - margin_px
    y1 = int(np.floor(occluder.v1 + 0.5)) + margin_px
    if x1 < 0 or y1 < 0 or x0 >= camera.width or y0 >= camera.height:
        return None
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, camera.width - 1), min(y1, camera.height - 1)
    return x0, y0, x1 - x0 + 1, y1 - y0 + 1


def _union(a: tuple[int, int, int, int], b: tuple[int, int, int, int] | None) -> tuple[int, int, int, int]:
    """The smallest window (x, y, width, height) holding both."""
    if b is None:
        return a
    x0, y0 = min(a[0], b[0]), min(a[1], b[1])
    x1, y1 = max(a[0] + a[2], b[0] + b[2]), max(a[1] + a[3], b[1] + b[3])
    return x0, y0, x1 - x0, y1 - y0


#: Most samples traced in one wavefront: 2²⁵ samples keep its per-sample buffer at 128 MiB. A larger
#: window is traced in bands of whole rows; how it is cut depends only on its size and spp.
MAX_WAVEFRONT = 1 << 25


def deterministic_film(scene, window: tuple[int, int, int, int], seed: int) -> NDArray[np.float32]:
    """The developed film of a loaded JIT-variant scene, summed in a fixed order: shape (h, w), float32.

    Every sample is traced as Mitsuba's ``SamplingIntegrator::render_sample`` traces it — the
    sensor's own sampler seeded by ``seed`` (so multi-jittered stratification is kept), the same
    sample dimensions in the same order, the same rays, the integrator's ``sample`` — but its
    radiance goes into its own slot instead of an atomic scatter-add onto the film. Each pixel then
    adds its samples in float64 in sample order (the box filter), or its neighbours' samples weighted
    by the reconstruction filter in a fixed order (other filters). No result depends on the order in
    which Dr.Jit's threads run, so the bytes are the same at any thread count.

    Parameters
    ----------
    scene : mitsuba.Scene
        Its film's crop window must be ``window``.
    window : (x, y, width, height)
        Pixels.
    seed : int
        0 ≤ seed < 2³².

    Returns
    -------
    crop : ndarray, shape (height, width), float32
    """
    import drjit as dr
    import mitsuba as mi

    sensor = scene.sensors()[0]
    rfilter = sensor.film().rfilter()
    spp = int(sensor.sampler().sample_count())
    _x, _y, w, h = window
    if not rfilter.is_box_filter():
        if w * h * spp > MAX_WAVEFRONT * 8:
            raise ValueError(
                f"expected at most {MAX_WAVEFRONT * 8} samples with a filter wider than the box, "
                f"found {w}×{h} pixels × {spp} spp; use the box filter or fewer samples"
            )
        value, position = _trace_samples(scene, window, 0, h, seed, with_position=True)
        return _filtered_film(value, position, window, spp, rfilter)
    rows_per_band = max(1, MAX_WAVEFRONT // (w * spp))
    bands = []
    for band, top in enumerate(range(0, h, rows_per_band)):
        rows = min(rows_per_band, h - top)
        # band 0 keeps the caller's seed (one band: the very samples of mi.render); the others get
        # independent streams, since Mitsuba's sampler seeds its per-pixel permutations by the pixel's
        # index within the wavefront
        band_seed = seed if band == 0 else int(np.random.SeedSequence([seed, band]).generate_state(1)[0])
        value, _ = _trace_samples(scene, window, top, rows, band_seed, with_position=False)
        first = dr.arange(mi.UInt32, w * rows) * dr.opaque(mi.UInt32, spp)
        total = _sum_in_order(value, first, spp)
        bands.append(np.array(total / spp, dtype=np.float64))
    return np.concatenate(bands).reshape(h, w).astype(np.float32)


def _sum_in_order(value, first, spp: int):
    """Σ_{s < spp} value[first + s] per lane, in float64, s = 0, 1, … in turn (a symbolic loop)."""
    import drjit as dr
    import mitsuba as mi

    def body(sample, total):
        return sample + 1, total + mi.Float64(dr.gather(mi.Float, value, first + sample))

    _, total = dr.while_loop(
        (mi.UInt32(0), dr.zeros(mi.Float64, dr.width(first))), lambda sample, total: sample < spp, body
    )
    return total


def _trace_samples(scene, window: tuple[int, int, int, int], top: int, rows: int, seed: int, with_position: bool):
    """Radiance (and film position) of every sample of rows [top, top + rows) of the window.

    Returns
    -------
    value : mi.Float, shape (rows · width · spp,)
        Lane ``(row · width + column) · spp + s`` is sample ``s`` of that pixel (Mitsuba's order).
    position : mi.Point2f or None
        The sample's position on the film, pixels (pixel i spans [i, i + 1)); None unless
        ``with_position`` (only filters wider than the box need it).
    """
    import drjit as dr
    import mitsuba as mi

    sensor = scene.sensors()[0]
    sampler = sensor.sampler().clone()
    spp = int(sampler.sample_count())
    sampler.set_samples_per_wavefront(spp)
    x, y, w, h = window
    lanes = w * rows * spp
    if lanes >= 2**32:
        raise ValueError(f"expected fewer than 2^32 samples per wavefront, found {lanes}")
    sampler.seed(dr.opaque(mi.UInt32, seed), lanes)
    # lane → (row, column) in float64 rather than by integer vector division (which is scalarised):
    # (lane + ½)/spp lies ≥ ½/spp from an integer and is off by ≤ 2⁻²⁰ for lane < 2³²
    lane = mi.Float64(dr.arange(mi.UInt32, lanes)) + 0.5
    pixel = dr.floor(lane * dr.opaque(mi.Float64, 1.0 / spp))
    row = dr.floor((pixel + 0.5) * dr.opaque(mi.Float64, 1.0 / w))
    column = pixel - row * dr.opaque(mi.Float64, w)
    pixel_corner = mi.Point2f(mi.Float(column) + dr.opaque(mi.Float, x), mi.Float(row) + dr.opaque(mi.Float, y + top))
    # SamplingIntegrator::render_sample, step by step (mono: no wavelength sample)
    position = pixel_corner + sampler.next_2d()
    scale = np.float32(1.0) / np.array([w, h], dtype=np.float32)
    offset = -np.array([x, y], dtype=np.float32) * scale
    adjusted = dr.fma(
        position,
        mi.Point2f(dr.opaque(mi.Float, scale[0]), dr.opaque(mi.Float, scale[1])),
        mi.Point2f(dr.opaque(mi.Float, offset[0]), dr.opaque(mi.Float, offset[1])),
    )
    aperture = sampler.next_2d() if sensor.needs_aperture_sample() else mi.Point2f(0.5)
    if sensor.shutter_open_time() > 0:
        raise ValueError("expected an instantaneous shutter (the scene sets none)")
    ray, ray_weight = sensor.sample_ray_differential(mi.Float(sensor.shutter_open()), mi.Float(0.0), adjusted, aperture)
    ray.scale_differential(float(1.0 / np.sqrt(np.float32(spp))))
    spectrum, _, _ = scene.integrator().sample(scene, sampler, ray, None, True)
    value = mi.Float((ray_weight * spectrum)[0])
    if not with_position:  # the box filter needs only the radiance: no buffer of 2 floats per sample
        dr.eval(value)
        return value, None
    dr.eval(value, position)
    return value, position


def _filtered_film(value, position, window: tuple[int, int, int, int], spp: int, rfilter):
    """Σ w·L / Σ w per pixel over every sample within the filter's radius, in a fixed order.

    Output pixel p (centre p + ½ in film coordinates) gathers sample s of each neighbour
    q = p + (dx, dy), |dx|, |dy| ≤ ⌈radius + ½⌉, in the order s, then dy, then dx, weighting it by
    ``rfilter.eval`` of the distance in x times that in y (Mitsuba's separable splat).
    """
    import drjit as dr
    import mitsuba as mi

    x, y, w, h = window
    reach = int(np.ceil(rfilter.radius() + 0.5))
    index = dr.arange(mi.UInt32, w * h)
    row = mi.Int32(index // dr.opaque(mi.UInt32, w))
    column = mi.Int32(index) - row * dr.opaque(mi.Int32, w)
    centre = mi.Point2f(mi.Float(column) + dr.opaque(mi.Float, x + 0.5), mi.Float(row) + dr.opaque(mi.Float, y + 0.5))

    def body(sample, numerator, denominator):
        for dy in range(-reach, reach + 1):
            for dx in range(-reach, reach + 1):
                source_row, source_column = row + dy, column + dx
                inside = (source_row >= 0) & (source_row < h) & (source_column >= 0) & (source_column < w)
                lane = mi.UInt32(source_row * w + source_column) * spp + sample
                where = dr.gather(mi.Point2f, position, lane, inside)
                weight = rfilter.eval(where.x - centre.x, inside) * rfilter.eval(where.y - centre.y, inside)
                weight = dr.select(inside, weight, 0.0)
                numerator += mi.Float64(weight * dr.gather(mi.Float, value, lane, inside))
                denominator += mi.Float64(weight)
        return sample + 1, numerator, denominator

    _, numerator, denominator = dr.while_loop(
        (mi.UInt32(0), dr.zeros(mi.Float64, w * h), dr.zeros(mi.Float64, w * h)),
        lambda sample, numerator, denominator: sample < spp,
        body,
    )
    film = np.array(numerator, dtype=np.float64) / np.maximum(np.array(denominator, dtype=np.float64), 1e-300)
    return film.reshape(h, w).astype(np.float32)


@dataclass
class CheckerScene:
    """A Mitsuba scene of one camera and one target; poses change by ``mi.traverse``.

    Parameters
    ----------
    camera : Camera
        Without distortion fx must equal fy (Mitsuba's perspective sensor has one focal length). With
        distortion (``camera.is_distorted``) the scene photographs through the lens exactly
        (:mod:`~checkerpose.render.distorted_sensor`: every sample undistorted, then a pinhole ray; fx ≠ fy
        allowed); the lens must be invertible over the whole image, and a thin lens is refused.
    target : Target
    settings : RenderSettings
    variant : str, optional
        ``llvm_ad_mono`` (default), ``scalar_rgb`` (automatic fall-back when
        Dr.Jit's LLVM backend is missing) or ``cuda_ad_mono``.
    threads : int, optional
        Dr.Jit's thread count.
    occluder_radiance : float, optional
        Put an occluder card in the scene, of this radiance (emissive lighting) or reflectance (environment
        lighting); each :meth:`render` then takes the :class:`~checkerpose.visibility.Occluder` it shows
        (:meth:`with_occluder`). None (the default): the scene has no card. Under environment lighting the
        card also shades the board around it (not exact: see the module docstring).
    """

    camera: Camera
    target: Target
    settings: RenderSettings = field(default_factory=RenderSettings)
    variant: str | None = None
    threads: int | None = None
    occluder_radiance: float | None = None

    def __post_init__(self) -> None:
        camera = self.camera
        thin_lens = self.settings.aperture_radius_mm > 0
        if camera.is_distorted and thin_lens:
            raise ValueError(
                f"expected a pinhole (aperture_radius_mm = 0) with lens distortion, found aperture_radius_mm = "
                f"{self.settings.aperture_radius_mm} and the {camera.model} distortion {list(camera.distortion)}: "
                "a thin lens with distortion is not rendered"
            )
        if not camera.is_distorted and abs(camera.fx - camera.fy) > 1e-9 * camera.fx:
            raise ValueError(
                "expected fx = fy (Mitsuba's perspective sensor has one focal length), "
                f"found fx = {camera.fx}, fy = {camera.fy}"
            )
        centre = ((camera.width - 1) / 2.0, (camera.height - 1) / 2.0)
        if thin_lens and (abs(camera.cx - centre[0]) > 1e-9 or abs(camera.cy - centre[1]) > 1e-9):
            raise ValueError(
                f"expected the principal point at the image centre {centre} for a thin lens (Mitsuba's thinlens "
                f"has no principal-point offset), found ({camera.cx}, {camera.cy})"
            )
        self.texels_per_square = texels_per_square(self.target)
        self.variant = choose_variant(self.variant)
        # the lens must be invertible over the image; the sensor's Newton steps (float32, float64) are fixed here
        single = not self.variant.startswith("scalar")
        self.newton_steps = distorted_sensor.newton_steps(camera, single) if camera.is_distorted else (0, 0)
        if self.variant.startswith("scalar") and self.settings.rfilter != "box":
            raise ValueError(
                f"expected rfilter 'box' with the {self.variant} variant, found {self.settings.rfilter!r}: "
                "its film adds "
                "the overlapping blocks of a wider filter in thread order, so the image would change from run to run; "
                "use the box filter, or the llvm_ad_mono variant (install libllvm19)"
            )
        if self.threads is not None and (int(self.threads) != self.threads or self.threads < 1):
            raise ValueError(f"expected threads to be a positive integer, found {self.threads!r}")
        if self.occluder_radiance is not None and not (
            np.isfinite(self.occluder_radiance) and self.occluder_radiance >= 0
        ):
            raise ValueError(
                f"expected occluder_radiance to be a non-negative finite number, found {self.occluder_radiance!r}"
            )
        import drjit as dr

        mi = use_variant(self.variant)
        if camera.is_distorted:
            distorted_sensor.register(mi)
        if self.threads is not None:
            dr.set_thread_count(int(self.threads))
        self._mi = mi
        self._scene = mi.load_dict(self._scene_dict())
        self._params = mi.traverse(self._scene)
        self._window: tuple[int, int, int, int] | None = None
        self._lock = threading.Lock()

    # --- construction -------------------------------------------------------------------------
    def _scene_dict(self) -> dict:
        mi = self._mi
        camera, settings = self.camera, self.settings
        W, H = camera.width, camera.height
        sensor = {
            "type": "thinlens" if settings.aperture_radius_mm > 0 else "perspective",
            "fov_axis": "x",
            "fov": float(np.degrees(2.0 * np.arctan(W / (2.0 * camera.fx)))),
            "near_clip": 1e-3,
            "far_clip": 1e9,
            "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 0], target=[0, 0, 1], up=[0, -1, 0]),
            "film": {
                "type": "hdrfilm",
                "width": W,
                "height": H,
                "rfilter": {"type": settings.rfilter},
                "pixel_format": "luminance",
                "component_format": "float32",
            },
            "sampler": {"type": settings.sampler, "sample_count": int(settings.spp)},
        }
        if camera.is_distorted:  # every sample undistorted, then a pinhole ray: distorted_sensor
            lens = distorted_sensor.lens_parameters(camera)
            sensor = {
                "type": distorted_sensor.PLUGIN,
                "film": sensor["film"],
                "sampler": sensor["sampler"],
                "model": camera.model,
                "terms": len(camera.distortion),
                "single_steps": int(self.newton_steps[0]),
                "double_steps": int(self.newton_steps[1]),
                "fx": camera.fx,
                "fy": camera.fy,
                "cx": camera.cx,
                "cy": camera.cy,
                **{f"c{i}": float(value) for i, value in enumerate(lens)},
            }
        elif settings.aperture_radius_mm > 0:
            sensor["aperture_radius"] = float(settings.aperture_radius_mm)
            sensor["focus_distance"] = float(settings.focus_distance_mm or 1000.0)
        else:
            # cx = W·(½ − ppo_x) − ½  ⇔  ppo_x = ½ − (cx + ½)/W (and likewise for y)
            sensor["principal_point_offset_x"] = float(0.5 - (camera.cx + 0.5) / W)
            sensor["principal_point_offset_y"] = float(0.5 - (camera.cy + 0.5) / H)
        texture, _ = target_texture(self.target, self.texels_per_square)
        dark, white, background = settings.radiances
        pattern = np.where(texture > 0.5, white, dark).astype(np.float32)
        bitmap = {"type": "bitmap", "bitmap": mi.Bitmap(pattern[..., None]), "filter_type": "nearest", "raw": True}
        target = {"type": "rectangle", "to_world": mi.ScalarTransform4f()}
        if settings.lighting == "emissive":
            target["flip_normals"] = True
            target["emitter"] = {"type": "area", "radiance": bitmap}
            target["bsdf"] = {"type": "diffuse", "reflectance": 0.0}
            integrator = {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0}
            environment = {"type": "constant", "radiance": float(background)}
        else:
            # reflectance pattern (not the radiance), lit by the environment
            reflectance = dict(
                bitmap,
                bitmap=mi.Bitmap(np.where(texture > 0.5, settings.white, settings.black).astype(np.float32)[..., None]),
            )
            target["bsdf"] = {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": reflectance}}
            integrator = {"type": "path", "max_depth": 2}
            environment = {"type": "constant", "radiance": float(settings.environment)}
        scene = {
            "type": "scene",
            "integrator": integrator,
            "sensor": sensor,
            "target": target,
            "environment": environment,
        }
        if self.occluder_radiance is not None:
            scene["occluder"] = self._occluder_dict(settings.lighting == "emissive")
        return scene

    def _occluder_dict(self, emissive: bool) -> dict:
        """The occluder card: a rectangle parked behind the camera until a render places it."""
        mi = self._mi
        card = {"type": "rectangle", "to_world": mi.ScalarTransform4f(self._parked().tolist())}
        radiance = float(self.occluder_radiance)
        if emissive:  # like the target: it emits towards the camera, reflects nothing
            card["flip_normals"] = True
            card["emitter"] = {"type": "area", "radiance": radiance}
            card["bsdf"] = {"type": "diffuse", "reflectance": 0.0}
        else:
            card["bsdf"] = {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": radiance}}
        return card

    @staticmethod
    def _parked() -> NDArray[np.float64]:
        """4×4 placement of a card no camera ray meets (a micrometre square 1 mm behind the camera)."""
        return np.diag([1e-3, 1e-3, 1.0, 1.0]) + np.array([[0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, -1.0], [0, 0, 0, 0]])

    def _occluder_placement(self, pose: Pose, occluder: Occluder) -> NDArray[np.float64]:
        """4×4 world_from_rectangle of the card: fronto-parallel at half the depth of the board's nearest
        outline corner, spanning the rays through ``occluder``'s pinhole rectangle (its corners at
        ``z · K⁻¹ (u, v, 1)``)."""
        w, h = self.target.size_mm
        outline = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
        depth = 0.5 * float(pose.apply(outline)[:, 2].min())
        camera = self.camera
        x0, x1 = ((occluder.u0 - camera.cx) / camera.fx * depth, (occluder.u1 - camera.cx) / camera.fx * depth)
        y0, y1 = ((occluder.v0 - camera.cy) / camera.fy * depth, (occluder.v1 - camera.cy) / camera.fy * depth)
        placement = np.diag([(x1 - x0) / 2, (y1 - y0) / 2, 1.0, 1.0])
        placement[:3, 3] = [(x0 + x1) / 2, (y0 + y1) / 2, depth]
        return placement

    # --- rendering ----------------------------------------------------------------------------
    def _placement(self, pose: Pose) -> NDArray[np.float64]:
        """4×4 world_from_rectangle: the pose times the rectangle's scale to the printed size."""
        w, h = self.target.size_mm
        local = np.diag([w / 2.0, h / 2.0, 1.0, 1.0])
        world_from_target = np.eye(4)
        world_from_target[:3, :3] = pose.R
        world_from_target[:3, 3] = pose.t
        return world_from_target @ local

    def window(self, pose: Pose, occluder: Occluder | None = None) -> tuple[int, int, int, int]:
        """The pixel window rendered for ``pose`` (the whole image when crop is off): the target's, clipped to
        the image (:func:`target_window`; a board partly out of the frame is rendered where it is in it),
        and with ``occluder`` the card's too (:func:`occluder_window`)."""
        margin = int(self.settings.crop_margin_px)
        window = target_window(self.camera, self.target, pose, margin)
        if not self.settings.crop:
            return 0, 0, self.camera.width, self.camera.height
        if occluder is not None:
            window = _union(window, occluder_window(self.camera, occluder, margin))
        return window

    def with_occluder(self, occluder: Occluder | None) -> CheckerScene | OccludedView:
        """This scene as one whose every :meth:`render` and :meth:`window` shows ``occluder`` (itself when
        None): what :func:`checkerpose.render.output.photograph` takes to photograph an occluded item."""
        if occluder is None:
            return self
        self._check_occluder(occluder)
        return OccludedView(self, occluder)

    def _check_occluder(self, occluder: Occluder | None) -> None:
        if occluder is not None and self.occluder_radiance is None:
            raise ValueError("expected a scene made with occluder_radiance to render an occluder, found none")
        if occluder is not None and occluder.radiance != self.occluder_radiance:
            raise ValueError(
                f"expected the occluder's radiance to be the scene's occluder_radiance = {self.occluder_radiance:g}, "
                f"found {occluder.radiance:g}"
            )

    def render(self, pose: Pose, seed: int = 0, occluder: Occluder | None = None) -> NDArray[np.float32]:
        """The noise-free linear radiance image at ``pose``, the same bytes on every run.

        Parameters
        ----------
        pose : Pose
        seed : int
            Seed of Mitsuba's sampler, 0 ≤ seed < 2³².
        occluder : Occluder, optional
            The card in front of the board (the scene must be made with its ``occluder_radiance``); none by
            default (a scene with a card parks it out of sight).

        Returns
        -------
        image : ndarray, shape (height, width), float32
            Pixels outside the rendered window hold the background radiance.

        Raises
        ------
        ValueError
            If the target is behind the camera or outside the view, or an occluder is given to a scene
            without a card (or of another radiance).

        Notes
        -----
        Safe to call from several threads at once (e.g. a dask worker with several threads sharing a
        cached scene): renders of one scene take turns, since a pose is set on the scene itself.
        Mitsuba's film adds the samples of a pixel by atomic scatter-adds in whatever order Dr.Jit's
        threads reach them, so float32 rounding changed ~1 ulp in a few hundred pixels from run to run.
        Here every sample is traced exactly as ``mi.render`` traces it (the same sampler, the same
        stratification, the same rays) into its own slot, and each pixel sums its own samples in
        float64 in sample order (:func:`deterministic_film`). The scalar variant renders each pixel in
        one thread already, so there ``mi.render`` is used as it is.
        """
        self._check_occluder(occluder)
        with self._lock:  # one pose at a time: the scene's parameters are shared by every caller's thread
            use_variant(self.variant)  # a scene of another variant may have been made since
            window = self._pose_scene(pose, occluder)
            if self.variant.startswith("scalar"):
                crop = self._mitsuba_film(seed)
            else:
                crop = deterministic_film(self._scene, window, int(seed))
        _, _, background = self.settings.radiances
        image = np.full((self.camera.height, self.camera.width), background, dtype=np.float32)
        x, y, w, h = window
        image[y : y + h, x : x + w] = crop
        return image

    def _pose_scene(self, pose: Pose, occluder: Occluder | None = None) -> tuple[int, int, int, int]:
        """Move the target to ``pose`` and the card to ``occluder`` (and the film's crop window, and the focus);
        returns the window."""
        mi = self._mi
        window = self.window(pose, occluder)
        self._params["target.to_world"] = mi.ScalarTransform4f(self._placement(pose).tolist())
        if self.occluder_radiance is not None:
            card = self._parked() if occluder is None else self._occluder_placement(pose, occluder)
            self._params["occluder.to_world"] = mi.ScalarTransform4f(card.tolist())
        if window != self._window:
            x, y, w, h = window
            self._params["sensor.film.crop_offset"] = mi.ScalarPoint2u(x, y)
            self._params["sensor.film.crop_size"] = mi.ScalarVector2u(w, h)
            self._window = window
        if self.settings.aperture_radius_mm > 0 and self.settings.focus_distance_mm is None:
            self._params["sensor.focus_distance"] = float(pose.t[2])
        self._params.update()
        return window

    def _mitsuba_film(self, seed: int) -> NDArray[np.float32]:
        """The crop window as ``mi.render`` develops it (atomic film accumulation), shape (h, w)."""
        crop = np.array(self._mi.render(self._scene, seed=int(seed)), dtype=np.float32)
        return crop[..., 0] if crop.ndim == 3 else crop

    @property
    def versions(self) -> dict[str, str]:
        """The renderer's versions (:func:`checkerpose.provenance.provenance`'s ``mitsuba`` and ``drjit``) and
        what only this scene knows: the Mitsuba ``variant`` it renders with."""
        return {**provenance(("mitsuba", "drjit")), "variant": self.variant}


class OccludedView:
    """A :class:`CheckerScene` that shows one occluder: ``render(pose, seed)`` and ``window(pose)`` are the
    scene's with the card; every other attribute is the scene's (:meth:`CheckerScene.with_occluder`).

    Parameters
    ----------
    scene : CheckerScene
        Made with ``occluder_radiance``.
    occluder : Occluder
    """

    def __init__(self, scene: CheckerScene, occluder: Occluder) -> None:
        self.scene = scene
        self.occluder = occluder

    def render(self, pose: Pose, seed: int = 0) -> NDArray[np.float32]:
        """:meth:`CheckerScene.render` with the card."""
        return self.scene.render(pose, seed, self.occluder)

    def window(self, pose: Pose) -> tuple[int, int, int, int]:
        """:meth:`CheckerScene.window` with the card."""
        return self.scene.window(pose, self.occluder)

    def __getattr__(self, name: str):
        return getattr(self.scene, name)
