"""The defocus oracle: the exact pinhole image of a fronto-parallel board blurred by the thin lens.

Mitsuba's ``thinlens`` sensor (src/sensors/thinlens.cpp), as :class:`~checkerpose.render.scene.CheckerScene`
sets it up: a film sample's pinhole ray meets the focal plane ``z = d_f`` (``focus_distance``, the distance
from the aperture along the optical axis) at ``P_f``; the ray then leaves a point ``A = (a_x, a_y, 0)``
drawn uniformly on the aperture disc of radius ``a`` (``aperture_radius``, scene units: mm) towards ``P_f``,
with weight 1.

Derivation of the disc of confusion. A board point ``X`` at depth ``Z`` is seen through aperture point
``A`` by the ray ``A + s (X − A)``, which meets the focal plane at ``P_f = A + (X − A) d_f / Z``; the
pixel it lands on is the pinhole projection of ``P_f``: ``u = f_x P_f,x / d_f + c_x``, i.e.

    u = f_x X_x / Z + c_x + f_x a_x (1/d_f − 1/Z),

(and likewise v). As ``A`` covers the aperture uniformly, X is spread uniformly over a disc centred
on its pinhole image, of radius (pixels)

    r = f_x · a · |1/d_f − 1/Z| = f_x · a · |Z − d_f| / (Z · d_f),

diameter ``c = 2 a f_x |Z − d_f| / (Z d_f)``. This is the thin-lens circle of confusion
``c = A f |Z − d_f| / (Z (d_f − f))`` (aperture diameter A = 2a, focal length f, sensor units) written in
pixels: the sensor sits at the image distance ``v = f d_f / (d_f − f)``, and the camera matrix's focal
length in pixels is ``f_x = v / pitch``, so ``c / pitch = A f_x |Z − d_f| / (Z d_f)``.

For a board at one depth (fronto-parallel) the blur is therefore shift-invariant: the defocused image is
the pinhole image convolved with the uniform disc of radius r, then box-filtered by the pixel. Here
that is computed as: the exact coverage oracle (:func:`~checkerpose.render.oracle.oracle_image`) on a
grid S× finer than the pixels, convolved with the disc's exact-area weights on that grid (each fine
cell's weight is the area of the disc inside it, in closed form), then averaged over each pixel's
S × S cells. The only approximation is that the disc's mass in each fine cell sits at the cell's
centre; it vanishes as S grows (:func:`defocus_oracle_image`).
"""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import NDArray
from scipy.signal import fftconvolve

from checkerpose import Camera, Pose, Target
from checkerpose.render.oracle import oracle_image

__all__ = ["circle_of_confusion_px", "defocus_oracle_image", "disc_kernel"]


def circle_of_confusion_px(
    camera: Camera, depth_mm: float, aperture_radius_mm: float, focus_distance_mm: float
) -> float:
    """The radius r of the disc of confusion of a point at ``depth_mm``, pixels (module docstring).

    ``r = f_x · a · |Z − d_f| / (Z · d_f)``; the diameter is 2r.

    Raises
    ------
    ValueError
        fx ≠ fy (the thin lens has one focal length), lens distortion, or a non-positive depth or focus distance, or a
        negative aperture.
    """
    if abs(camera.fx - camera.fy) > 1e-9 * camera.fx:
        raise ValueError(f"expected fx = fy for the thin lens, found fx = {camera.fx}, fy = {camera.fy}")
    if camera.is_distorted:
        raise ValueError(
            f"expected a camera without lens distortion for the thin lens, found the {camera.model} distortion "
            f"{list(camera.distortion)}"
        )
    for name, value in (("depth_mm", depth_mm), ("focus_distance_mm", focus_distance_mm)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"expected {name} to be a positive finite number, found {value!r}")
    if not (np.isfinite(aperture_radius_mm) and aperture_radius_mm >= 0):
        raise ValueError(
            f"expected aperture_radius_mm to be a non-negative finite number, found {aperture_radius_mm!r}"
        )
    return float(camera.fx * aperture_radius_mm * abs(depth_mm - focus_distance_mm) / (depth_mm * focus_distance_mm))


def _disc_box_area(radius: float, x0: float, x1: float, y0: float, y1: float) -> float:
    """The exact area of the disc |p| ≤ ``radius`` inside the box [x0, x1] × [y0, y1].

    The area is ∫ (clip(h(x), y0, y1) − clip(−h(x), y0, y1)) dx over [x0, x1] ∩ [−r, r], h(x) = √(r² − x²).
    Between the x where ±h(x) crosses y0 or y1, each clip is a constant or ±h, and
    ∫ h = (x h(x) + r² asin(x/r)) / 2.
    """
    a, b = max(x0, -radius), min(x1, radius)
    if a >= b:
        return 0.0
    breaks = [a, b]
    for level in (y0, y1):
        if abs(level) < radius:
            crossing = np.sqrt(radius**2 - level**2)
            breaks += [x for x in (-crossing, crossing) if a < x < b]
    breaks = sorted(breaks)

    def h(x: float) -> float:
        return float(np.sqrt(max(radius**2 - x * x, 0.0)))

    def h_integral(x: float) -> float:
        return 0.5 * (x * h(x) + radius**2 * np.arcsin(np.clip(x / radius, -1.0, 1.0)))

    area = 0.0
    for left, right in itertools.pairwise(breaks):
        middle = h(0.5 * (left + right))
        for sign in (1.0, -1.0):  # the upper arc, then the lower arc (subtracted)
            value = sign * middle
            if value <= y0:
                piece = y0 * (right - left)
            elif value >= y1:
                piece = y1 * (right - left)
            else:
                piece = sign * (h_integral(right) - h_integral(left))
            area += sign * piece
    return area


def disc_kernel(radius: float) -> NDArray[np.float64]:
    """Weights of the uniform disc of ``radius`` (grid cells) on the unit grid, summing to 1.

    Cell (i, j) of the (2m + 1)² kernel, m = ⌈radius + ½⌉, is the square of side 1 centred at offset
    (x, y) = (j − m, i − m); its weight is the exact area of the disc inside it (:func:`_disc_box_area`)
    over the disc's area π r².

    Returns
    -------
    kernel : ndarray, shape (2m + 1, 2m + 1), float64
    """
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"expected a positive finite disc radius, found {radius!r}")
    m = int(np.ceil(radius + 0.5))
    offsets = np.arange(-m, m + 1, dtype=np.float64)
    x, y = np.meshgrid(offsets, offsets)
    near = np.hypot(np.clip(np.abs(x) - 0.5, 0, None), np.clip(np.abs(y) - 0.5, 0, None))
    far = np.hypot(np.abs(x) + 0.5, np.abs(y) + 0.5)
    kernel = np.where(far <= radius, 1.0, 0.0)  # cells wholly inside the disc; those wholly outside: 0
    for i, j in zip(*np.nonzero((near < radius) & (far > radius)), strict=True):
        kernel[i, j] = _disc_box_area(radius, x[i, j] - 0.5, x[i, j] + 0.5, y[i, j] - 0.5, y[i, j] + 0.5)
    return kernel / (np.pi * radius**2)


def defocus_oracle_image(
    camera: Camera,
    target: Target,
    pose: Pose,
    black: float,
    white: float,
    background: float,
    texels_per_square: int,
    aperture_radius_mm: float,
    focus_distance_mm: float,
    supersample: int = 8,
    window: tuple[int, int, int, int] | None = None,
) -> NDArray[np.float64]:
    """The box-filtered image of a fronto-parallel board seen through the thin lens.

    Parameters
    ----------
    camera, target, pose
        The board's plane must be perpendicular to the optical axis (R₃₁ = R₃₂ = 0 to 1e-12): one depth,
        one disc of confusion.
    black, white, background : float
        Radiances, as in :func:`~checkerpose.render.oracle.oracle_image`.
    texels_per_square : int
    aperture_radius_mm, focus_distance_mm : float
        The thin lens (:class:`~checkerpose.render.scene.RenderSettings`' ``aperture_radius_mm`` and the
        focus distance it renders with).
    supersample : int
        S: fine cells per pixel along each axis.
    window : (x, y, width, height), optional
        Only this part of the image (pixels); default the whole image.

    Returns
    -------
    image : ndarray, shape (height, width), float64

    Raises
    ------
    ValueError
        A camera with lens distortion (the oracle has none to draw), a board that is not fronto-parallel, or
        a bad lens (:func:`circle_of_confusion_px`).
    """
    if camera.is_distorted:  # the oracle is the thin lens's pinhole image: a lens's distortion would be dropped
        raise ValueError(
            f"expected a camera without lens distortion for the defocus oracle (the thin lens is a pinhole "
            f"blurred by its disc of confusion), found the {camera.model} distortion {list(camera.distortion)}"
        )
    R = np.asarray(pose.R)
    if abs(R[2, 0]) > 1e-12 or abs(R[2, 1]) > 1e-12:
        raise ValueError(
            "expected a fronto-parallel board (its plane at one depth: R[2, 0] = R[2, 1] = 0) for the defocus "
            f"oracle, found R[2, :2] = {R[2, :2].tolist()}"
        )
    if isinstance(supersample, bool) or int(supersample) != supersample or supersample < 1:
        raise ValueError(f"expected supersample to be a positive integer, found {supersample!r}")
    depth = float(pose.t[2])
    radius = circle_of_confusion_px(camera, depth, aperture_radius_mm, focus_distance_mm)
    x, y, w, h = window if window is not None else (0, 0, camera.width, camera.height)
    if radius == 0:
        return oracle_image(camera, target, pose, black, white, background, texels_per_square, (x, y, w, h))
    s = int(supersample)
    pad = int(np.ceil(radius)) + 1
    # fine pixel centre U ↔ coarse u = (U + ½)/S − ½: f_x' = S f_x, c_x' = S (c_x + ½) − ½
    fine_camera = Camera(
        s * camera.fx,
        s * camera.fy,
        s * (camera.cx + 0.5) - 0.5,
        s * (camera.cy + 0.5) - 0.5,
        s * camera.width,
        s * camera.height,
    )
    fine_window = (s * (x - pad), s * (y - pad), s * (w + 2 * pad), s * (h + 2 * pad))
    fine = oracle_image(fine_camera, target, pose, black, white, background, texels_per_square, fine_window)
    blurred = fftconvolve(fine, disc_kernel(s * radius), mode="same")
    inner = blurred[s * pad : s * (pad + h), s * pad : s * (pad + w)]
    return inner.reshape(h, s, w, s).mean(axis=(1, 3))
