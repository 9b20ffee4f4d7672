"""A Mitsuba sensor that photographs through OpenCV's lens models exactly.

Every pixel *sample* is traced back through the inverse of the distortion: its film position
``(u, v)`` (OpenCV pixels) becomes the distorted normalised point ``((u − cx)/fx, (v − cy)/fy)``;
a tilted sensor (OpenCV's 14-coefficient model: τx, τy) is undone first, in closed form, by the
inverse of its homography (:func:`checkerpose.distortion.tilt_matrix`); Newton's method then undoes
the radial, tangential and thin-prism part (a fixed number of steps, the last in float64, chosen and
checked when the scene is built, so that the ideal normalised point of every sample in the image is
within :data:`checkerpose.distortion.TOLERANCE`, 1e-12, of the exact inverse), and a pinhole ray is
shot through the ideal point. The image is thus the distorted photograph itself, not a warped pinhole
image: every pixel integrates the radiance its distorted footprint sees.

The ray itself is float32, as every Mitsuba ray is (``mi.Vector3f``; the pinhole ``perspective``
sensor's too): casting the float64 direction and normalising it in float32 leaves each component of
the unit direction within ~3e-8 (a few float32 ulps, ~1e-7 relative) of the exact ray. Where such a ray
lands through the lens is within ~3e-8 · f of the sample's own position: at most 1.2e-5 px at f = 400 px
(320 × 240), 2.4e-5 px at f = 600–800 px (640 × 480), 4.2e-5 px at f = 1400 px (1280 × 960) — measured
over 200 000 random samples per camera against the float64 inverse — far below the 0.01 px the render is
held to against the oracle, and below 1e-4 px up to f ≈ 3000 px.

The rays leave the origin of Mitsuba's world frame, which :mod:`checkerpose.render.scene` makes the
OpenCV camera frame (``look_at(0, +z, up −y)``); the sensor's own ``to_world`` is not used, and the
principal point is handled here (Mitsuba's ``principal_point_offset`` is not used either).

The same Newton iteration is written once, on plain arithmetic, and runs on numpy arrays (to check
its convergence over the image when the scene is built) and on Dr.Jit's float64 arrays (in the
sensor), so what is checked is what renders. The intrinsics, coefficients and crop window enter the
kernel as ``dr.opaque`` values, never as literals.

Cost (``bench/bench_render.py``, whole frames): llvm_ad_mono 1.1–1.3× the pinhole's CPU time from
640 × 480 up (1.5× at 320 × 240 and 4 spp, where the fixed cost of tracing the kernel shows). In
scalar_rgb, Mitsuba calls this Python sensor once per sample (~35 µs each, measured on a loaded 2-core
machine: 80 × 60 pixels at 16 spp take ~1.6 s), so there a distorted image is for small tests only.
"""

from __future__ import annotations

from types import ModuleType, SimpleNamespace

import numpy as np
from numpy.typing import NDArray

from checkerpose import Camera, Pose, Target
from checkerpose import distortion as lens
from checkerpose.projection import project
from checkerpose.truth import TRUTH_CONSISTENCY_PX  # run's fold criterion: checkerpose/truth.py

__all__ = [
    "MAX_NEWTON_STEPS",
    "OUTLINE_TOLERANCE_PX",
    "PLUGIN",
    "array_ops",
    "check_board_in_lens",
    "check_corners_in_lens",
    "distorted_outline",
    "lens_parameters",
    "newton_steps",
    "parameter_count",
    "register",
    "subdivided_lines",
    "undistort_newton",
]

#: The name the sensor is registered under (``mi.register_sensor``).
PLUGIN = "checkerpose_distorted"
#: Most Newton steps the sensor may unroll; a lens that needs more over the image is refused.
MAX_NEWTON_STEPS = 24
#: Chords of the target's projected outline stay within this distance of the curve (pixels).
OUTLINE_TOLERANCE_PX = 1e-3
#: Most doublings of a line's subdivision before :func:`subdivided_lines` gives up.
MAX_DOUBLINGS = 16
#: Grid spacing (pixels) of the convergence check over the image; its border is sampled every pixel.
CHECK_SPACING_PX = 4

_NUMPY = SimpleNamespace(
    sqrt=np.sqrt,
    sin=np.sin,
    cos=np.cos,
    select=np.where,
    single=lambda a: np.asarray(a, dtype=np.float32),
    double=lambda a: np.asarray(a, dtype=np.float64),
)


def parameter_count(model: str, terms: int) -> int:
    """How many numbers :func:`lens_parameters` gives for a camera of ``model`` with ``terms`` coefficients:
    fisheye 4; opencv 12, and 21 with the tilted sensor (``terms`` = 14)."""
    if model != "opencv":
        return 4
    return 12 + 9 * (terms == 14)


def lens_parameters(camera: Camera) -> tuple[float, ...]:
    """The lens as the sensor takes it.

    ``"fisheye"``: k1–k4. ``"opencv"``: k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4 (the missing ones zero); with
    14 coefficients (a tilted sensor) followed by the 9 entries, row by row, of the inverse of
    :func:`checkerpose.distortion.tilt_matrix` (τx, τy), the homography that takes the distorted normalised
    point back to the untilted one — 21 numbers (:func:`parameter_count`).
    """
    distortion = tuple(float(c) for c in camera.distortion)
    if camera.model != "opencv":
        return distortion
    radial = distortion[:12] + (0.0,) * (12 - min(len(distortion), 12))
    if len(distortion) < 14:
        return radial
    inverse_tilt = np.linalg.inv(lens.tilt_matrix(distortion[12], distortion[13]))
    return radial + tuple(float(h) for h in inverse_tilt.ravel())


def _untilt(xd, yd, h):
    """The distorted normalised point through the homography ``h`` (9 numbers, row by row): ``(x, y)``."""
    w = h[6] * xd + h[7] * yd + h[8]
    return (h[0] * xd + h[1] * yd + h[2]) / w, (h[3] * xd + h[4] * yd + h[5]) / w


def _opencv_step(x, y, xd, yd, c, terms: int):
    """One Newton step on OpenCV's model (``checkerpose.distortion``'s formulas): (x, y) → (x, y).

    ``terms`` is how many coefficients the camera has (4, 5, 8, 12, 14): the rational and thin-prism parts
    are left out of the code when absent (a structural choice; the values stay opaque). ``c`` is
    :func:`lens_parameters`; only its first 12 (the untilted model) enter here.
    """
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = c[:12]
    r2 = x * x + y * y
    if terms >= 5:
        a, da = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3)), k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    else:
        a, da = 1.0 + r2 * (k1 + r2 * k2), k1 + 2.0 * k2 * r2
    if terms >= 8:
        b, db = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)), k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2)
        inverse_b = 1.0 / b
        radial = a * inverse_b
        dradial = (da * b - a * db) * inverse_b * inverse_b
    else:
        radial, dradial = a, da
    xy = x * y
    ex = x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x * x) - xd
    ey = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * xy - yd
    j00 = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
    j01 = 2.0 * xy * dradial + 2.0 * p1 * x + 2.0 * p2 * y
    j10 = j01
    j11 = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
    if terms >= 12:
        sx, sy = s1 + 2.0 * s2 * r2, s3 + 2.0 * s4 * r2
        ex = ex + r2 * (s1 + s2 * r2)
        ey = ey + r2 * (s3 + s4 * r2)
        j00, j01 = j00 + 2.0 * x * sx, j01 + 2.0 * y * sx
        j10, j11 = j10 + 2.0 * x * sy, j11 + 2.0 * y * sy
    inverse_det = 1.0 / (j00 * j11 - j01 * j10)
    return x - (j11 * ex - j01 * ey) * inverse_det, y - (j00 * ey - j10 * ex) * inverse_det


def undistort_newton(xd, yd, coefficients, model: str, terms: int, steps: tuple[int, int], ops=_NUMPY):
    """The sensor's inverse of the lens: distorted normalised (xd, yd) → the ideal ray's direction.

    Newton's method (fisheye: on θ) from the distorted point with its radial k1, k2 part inverted to first
    order: ``steps[0]`` steps in float32 (twice the SIMD lanes of float64), then ``steps[1]`` in float64
    against the float64 target, each of which squares the error (a float32 start at ~1e-7 is within
    ~1e-14 after one). A tilted sensor (opencv, 14 coefficients) is undone first, in float64 and in closed
    form: the distorted point goes through the inverse tilt homography (:func:`lens_parameters`' last 9),
    as :func:`checkerpose.distortion.undistort` does, and Newton inverts the 12-coefficient model from there.

    Parameters
    ----------
    xd, yd : ndarray or Dr.Jit array, float64
        Distorted normalised coordinates, dimensionless.
    coefficients : (sequence, sequence)
        :func:`lens_parameters` in float32 and in float64 (numbers, or opaque Dr.Jit scalars).
    model : {"opencv", "fisheye"}
    terms : int
        How many coefficients the camera has (opencv: 4, 5, 8, 12 or 14).
    steps : (int, int)
        Newton steps in float32, then in float64, unrolled.
    ops : namespace
        ``sqrt``, ``sin``, ``cos``, ``select``, ``single`` and ``double`` (casts) of the array type (numpy by
        default).

    Returns
    -------
    x, y, z : float64
        An (unnormalised) direction of the ideal ray in the OpenCV camera frame: ``(x, y, 1)`` with the
        ideal normalised point for ``"opencv"``; ``(sin θ · x_d / r_d, sin θ · y_d / r_d, cos θ)`` for
        ``"fisheye"``.
    """
    single_steps, double_steps = steps
    c32, c64 = coefficients
    if model == "opencv":
        if terms == 14:  # the tilted sensor's homography undone in float64: Newton's target is untilted
            xd, yd = _untilt(xd, yd, c64[12:21])
        xs, ys = ops.single(xd), ops.single(yd)
        # start: the radial part k1, k2 inverted to first order, x ≈ x_d / (1 + k1 r_d² + k2 r_d⁴)
        r2 = xs * xs + ys * ys
        start = 1.0 / (1.0 + r2 * (c32[0] + r2 * c32[1]))
        x, y = xs * start, ys * start
        for _ in range(single_steps):
            x, y = _opencv_step(x, y, xs, ys, c32, terms)
        x, y = ops.double(x), ops.double(y)
        for _ in range(double_steps):
            x, y = _opencv_step(x, y, xd, yd, c64, terms)
        return x, y, 1.0 + 0.0 * x
    rd = ops.sqrt(xd * xd + yd * yd)
    rs = ops.single(rd)
    theta = rs / (1.0 + rs * rs * (c32[0] + rs * rs * c32[1]))  # θ_d = θ (1 + k1 θ² + …) inverted to first order
    for _ in range(single_steps):
        theta = _fisheye_step(theta, rs, c32)
    theta = ops.double(theta)
    for _ in range(double_steps):
        theta = _fisheye_step(theta, rd, c64)
    # sin θ / r_d → 1 as r_d → 0 (θ ≈ r_d there)
    factor = ops.select(rd > 1e-300, ops.sin(theta) / ops.select(rd > 1e-300, rd, 1.0), 1.0)
    return xd * factor, yd * factor, ops.cos(theta)


def _fisheye_step(theta, rd, c):
    """One Newton step on Kannala–Brandt's θ_d(θ) = r_d (``checkerpose.distortion``'s formulas)."""
    k1, k2, k3, k4 = c
    t2 = theta * theta
    value = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    slope = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
    return theta - (value - rd) / slope


def _image_samples(camera: Camera) -> NDArray[np.float64]:
    """Distorted normalised points covering the image: its border every pixel, the inside every few."""
    W, H = camera.width, camera.height
    us = np.concatenate([np.arange(-0.5, W - 0.5, 1.0), [W - 0.5]])
    vs = np.concatenate([np.arange(-0.5, H - 0.5, 1.0), [H - 0.5]])
    border = np.vstack(
        [
            np.column_stack([us, np.full_like(us, -0.5)]),
            np.column_stack([us, np.full_like(us, H - 0.5)]),
            np.column_stack([np.full_like(vs, -0.5), vs]),
            np.column_stack([np.full_like(vs, W - 0.5), vs]),
        ]
    )
    gu, gv = np.meshgrid(np.arange(-0.5, W, CHECK_SPACING_PX), np.arange(-0.5, H, CHECK_SPACING_PX))
    return camera.normalise(np.vstack([border, np.column_stack([gu.ravel(), gv.ravel()])]))


def _describe(camera: Camera) -> str:
    return f"the {camera.model} distortion {list(camera.distortion)}"


def newton_steps(camera: Camera, single: bool = True) -> tuple[int, int]:
    """How many Newton steps (float32, float64) the sensor needs over the whole image, checked against
    the exact inverse.

    The lens must be invertible over the image (:func:`checkerpose.distortion.check_invertible` on
    the image's outline, pixel edges included); then the sensor's own iteration (:func:`undistort_newton`,
    here on numpy) runs on the image's border (every pixel) and a 4 px grid inside it, and the smallest
    step count at which every point's ray is within :data:`checkerpose.distortion.TOLERANCE` (normalised)
    of :func:`checkerpose.distortion.undistort`'s is taken, plus one step unless it is 100× within
    (Newton's convergence is quadratic: the extra step takes it to rounding). With ``single`` (the JIT
    variants) the steps but the last are float32 and the margin is a float32 step; otherwise (scalar_rgb)
    every step is float64.

    Returns
    -------
    (int, int)
        Newton steps in float32, then in float64 (:func:`undistort_newton`'s ``steps``).

    Raises
    ------
    ValueError
        If the distortion is not invertible over the image, or Newton from the distorted point needs
        more than :data:`MAX_NEWTON_STEPS` somewhere in it; the message names the coefficients.
    """
    W, H = camera.width, camera.height
    outline = camera.normalise(np.array([[-0.5, -0.5], [W - 0.5, -0.5], [W - 0.5, H - 0.5], [-0.5, H - 0.5]]))
    reason = lens.check_invertible(camera.distortion, camera.model, outline)
    if reason:
        raise ValueError(
            f"expected a lens that can be inverted over the {W}×{H} image, found {_describe(camera)}: {reason}"
        )
    points = _image_samples(camera)
    exact, ok = lens.undistort(points, camera.distortion, camera.model)
    if not ok.all():  # check_invertible samples the box more coarsely than this
        worst = points[np.argmax(~ok)]
        raise ValueError(
            f"expected a lens that can be inverted over the {W}×{H} image, found {_describe(camera)} "
            f"not invertible at normalised ({worst[0]:.6g}, {worst[1]:.6g})"
        )
    if camera.model == "opencv":
        ex, ey, ez = exact[:, 0], exact[:, 1], np.ones(len(exact))
    else:  # the fisheye direction (sin θ · x / r, …, cos θ) of the exact ideal point
        r = np.hypot(exact[:, 0], exact[:, 1])
        theta = np.arctan(r)
        factor = np.divide(np.sin(theta), r, out=np.ones_like(r), where=r > 0)
        ex, ey, ez = exact[:, 0] * factor, exact[:, 1] * factor, np.cos(theta)
    c64 = lens_parameters(camera)
    coefficients, terms = (tuple(np.float32(c) for c in c64), c64), len(camera.distortion)
    worst = np.inf
    for count in range(1, MAX_NEWTON_STEPS + 1):
        steps = (count - 1, 1) if single else (0, count)
        with np.errstate(all="ignore"):
            x, y, z = undistort_newton(points[:, 0], points[:, 1], coefficients, camera.model, terms, steps)
            # compare the rays' ideal normalised points (x/z, y/z): the unit the tolerance is stated in
            error = np.maximum(np.abs(x / z - ex / ez), np.abs(y / z - ey / ez))
        worst = float(np.max(np.where(np.isfinite(error), error, np.inf)))
        if worst <= lens.TOLERANCE:
            margin = int(worst > lens.TOLERANCE / 100)  # one more step unless already 100× inside
            return (steps[0] + margin, 1) if single else (0, count + margin)
    raise ValueError(
        f"expected Newton's method from the distorted point to invert {_describe(camera)} over the {W}×{H} "
        f"image within {MAX_NEWTON_STEPS} steps, found an error of {worst:.3g} (normalised) after "
        f"{MAX_NEWTON_STEPS - 1}"
    )


def subdivided_lines(
    camera: Camera,
    pose: Pose,
    starts_mm: NDArray[np.float64],
    ends_mm: NDArray[np.float64],
    units: int,
    tolerance_px: float,
    m: int | None = None,
) -> tuple[NDArray[np.float64], int]:
    """Straight lines of the target, projected through the lens as polylines whose chords follow the curves.

    Each line is cut into ``units · m`` equal parts (so the ends of its ``units`` equal pieces, e.g. texel
    boundaries, are vertices); ``m`` doubles from 1 until every chord is within ``tolerance_px`` of the
    projected line at its middle (the perpendicular distance of the projected midpoint from the chord),
    where a chord's distance from the smooth curve is largest to first order.

    Parameters
    ----------
    camera : Camera
    pose : Pose
    starts_mm, ends_mm : ndarray, shape (L, 2)
        The lines' ends on the target plane (target frame, z = 0), mm.
    units : int
        Pieces every line is first cut into (≥ 1).
    tolerance_px : float
        Largest distance of a chord from the curve, pixels.
    m : int, optional
        Use this subdivision as it is (no search, ``tolerance_px`` unused): the polylines of nearby poses then
        have the same vertices on the target, so the image is a smooth function of the pose (for its
        derivatives by central differences).

    Returns
    -------
    pixels : ndarray, shape (L, units · m + 1, 2)
        The vertices, distortion included (:meth:`Camera.project`), in order from start to end.
    m : int

    Raises
    ------
    ValueError
        If no ``m`` up to 2^16 meets the tolerance (a line through a singularity of the lens model).
    """
    starts, ends = np.asarray(starts_mm, dtype=np.float64), np.asarray(ends_mm, dtype=np.float64)

    def project(count: int) -> NDArray[np.float64]:
        s = np.arange(count + 1) / count
        board = starts[:, None, :] + s[None, :, None] * (ends - starts)[:, None, :]
        return camera.project(pose.apply(board.reshape(-1, 2))).reshape(len(starts), count + 1, 2)

    if m is not None:
        return project(units * int(m)), int(m)
    m = 1
    for _ in range(MAX_DOUBLINGS + 1):
        fine = project(2 * units * m)
        a, b, middle = fine[:, 0:-1:2], fine[:, 2::2], fine[:, 1::2]
        chord = b - a
        length = np.maximum(np.hypot(chord[..., 0], chord[..., 1]), 1e-300)
        offset = middle - a
        sag = np.abs(chord[..., 0] * offset[..., 1] - chord[..., 1] * offset[..., 0]) / length
        if np.max(sag, initial=0.0) <= tolerance_px:
            return fine[:, ::2], m
        m *= 2
    raise ValueError(
        f"expected the target's edges to be smooth curves through {_describe(camera)}, found chords "
        f"{np.max(sag):.3g} px from the curve after {units * m // 2} cuts per line"
    )


def distorted_outline(camera: Camera, target: Target, pose: Pose) -> tuple[NDArray[np.float64], float]:
    """The printed target's outline in pixels through the lens, and how far the true curve may stray from it.

    Returns
    -------
    pixels : ndarray, shape (N, 2)
        Vertices of the four edges, chords within :data:`OUTLINE_TOLERANCE_PX` of the curves.
    slack : float
        :data:`OUTLINE_TOLERANCE_PX`: the curve lies within it of the polyline.

    Raises
    ------
    ValueError
        As :func:`check_board_in_lens` and :func:`check_corners_in_lens`.
    """
    w, h = target.size_mm
    corners = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
    lines, _ = subdivided_lines(camera, pose, corners, np.roll(corners, -1, axis=0), 1, OUTLINE_TOLERANCE_PX)
    # the fold check: the outline every 1/256 of an edge, a 17 × 17 grid inside, the corners
    s = np.linspace(0, 1, 257)[:, None, None]
    edge_points = (corners[None] + s * (np.roll(corners, -1, axis=0) - corners)[None]).reshape(-1, 2)
    gx, gy = np.meshgrid(np.linspace(-w / 2, w / 2, 17), np.linspace(-h / 2, h / 2, 17))
    inner = np.column_stack([gx.ravel(), gy.ravel()])
    check_board_in_lens(camera, pose.apply(np.vstack([edge_points, inner, target.corners()[:, :2]])))
    check_corners_in_lens(camera, target, pose)
    return lines.reshape(-1, 2), OUTLINE_TOLERANCE_PX


def check_corners_in_lens(camera: Camera, target: Target, pose: Pose) -> None:
    """Refuse a pose where an inner corner of the target lies past a fold of the lens model, in or out of the image.

    The very criterion and tolerance with which ``run`` refuses a truth (``_check_undistortable`` in
    :mod:`checkerpose.truth`): every corner's projection through the lens, undistorted
    (:meth:`Camera.undistort_pixels`), must give back its pinhole projection within
    :data:`checkerpose.truth.TRUTH_CONSISTENCY_PX`. A corner past a fold fails it wherever it lands — even
    outside the image, where :func:`check_board_in_lens` does not look — and an item with such a truth
    could not be read back, so none is rendered.

    Raises
    ------
    ValueError
        If a corner is past a fold; the message names the distortion, how many corners and one of them.
    """
    if not camera.is_distorted:
        return
    object_points = target.corners()
    corners = project(object_points, pose, camera)
    ideal = project(object_points, pose, camera.pinhole)
    bad = camera.past_fold(corners, ideal, TRUTH_CONSISTENCY_PX)
    if bad.any():
        first = int(np.argmax(bad))
        raise ValueError(
            f"expected every inner corner of the target within the invertible part of {_describe(camera)} "
            f"(undistorting its projection gives its pinhole projection), found {int(np.count_nonzero(bad))} of "
            f"{len(bad)} past a fold of the model (e.g. corner {first} at ({corners[first, 0]:.6g}, "
            f"{corners[first, 1]:.6g}) px, whose pinhole pixel is ({ideal[first, 0]:.6g}, {ideal[first, 1]:.6g})); "
            "move the target into the lens's field of view"
        )


def check_board_in_lens(camera: Camera, board_points: NDArray[np.float64]) -> None:
    """Refuse a board that reaches past a fold of the lens model into the image.

    A point whose projection (distortion included) lands inside the image must be the point that
    pixel's ray sees: undistorting its pixel must give back its pinhole pixel. Past a fold of the model
    (e.g. a barrel lens's radius turning back beyond the field of view) a far point projects into the
    image where the photograph shows something else; its truth would be wrong.

    Parameters
    ----------
    board_points : ndarray, shape (N, 3)
        Points of the board in the camera frame, mm (e.g. its outline, a grid over it and its corners).

    Raises
    ------
    ValueError
        If such a point exists; the message names the distortion and the point.
    """
    if not camera.is_distorted:
        return
    board_points = np.asarray(board_points, dtype=np.float64)
    pixels = camera.project(board_points)
    inside = (
        (pixels[:, 0] >= -0.5)
        & (pixels[:, 0] <= camera.width - 0.5)
        & (pixels[:, 1] >= -0.5)
        & (pixels[:, 1] <= camera.height - 0.5)
    )
    if not inside.any():
        return
    pinhole = camera.pinhole.project(board_points[inside])
    wrong = camera.past_fold(pixels[inside], pinhole, 1e-6)
    if wrong.any():
        i = int(np.argmax(wrong))
        raise ValueError(
            f"expected every point of the target that projects into the image to be seen there, found "
            f"{int(wrong.sum())} past a fold of {_describe(camera)} (e.g. at pixel "
            f"({pixels[inside][i, 0]:.1f}, {pixels[inside][i, 1]:.1f}), whose pinhole pixel is "
            f"({pinhole[i, 0]:.1f}, {pinhole[i, 1]:.1f})); move the target into the lens's field of view"
        )


_REGISTERED: set[str] = set()


def array_ops(mi: ModuleType) -> SimpleNamespace:
    """:func:`undistort_newton`'s ``ops`` for Mitsuba's current variant: Dr.Jit's (JIT variants) or Python's
    ``math`` (scalar variants, where every step is float64: ``newton_steps(camera, single=False)``)."""
    if mi.variant().startswith("scalar"):
        import math

        return SimpleNamespace(
            sqrt=math.sqrt,
            sin=math.sin,
            cos=math.cos,
            select=lambda condition, a, b: a if condition else b,
            single=float,
            double=float,
        )
    import drjit as dr

    return SimpleNamespace(sqrt=dr.sqrt, sin=dr.sin, cos=dr.cos, select=dr.select, single=mi.Float, double=mi.Float64)


def register(mi: ModuleType) -> str:
    """Register the sensor plugin for Mitsuba's current variant (once per variant); returns its name."""
    variant = mi.variant()
    if variant in _REGISTERED:
        return PLUGIN
    import drjit as dr

    scalar = variant.startswith("scalar")
    ops = array_ops(mi)

    class DistortedSensor(mi.Sensor):
        """Pinhole rays through the undistorted position of every sample (see the module's docstring).

        Properties: ``fx, fy, cx, cy`` (pixels), ``model`` ("opencv"/"fisheye"), ``terms`` (the camera's
        coefficient count), ``c0 …`` (:func:`lens_parameters`, :func:`parameter_count` of them),
        ``single_steps`` and ``double_steps`` (:func:`newton_steps`); and a film and a sampler as for any sensor.
        """

        def __init__(self, props):
            mi.Sensor.__init__(self, props)
            self.model = str(props["model"])
            self.terms = int(props["terms"])
            self.steps = (int(props["single_steps"]), int(props["double_steps"]))
            if scalar and self.steps[0]:
                raise ValueError(f"expected no float32 Newton steps in {variant}, found {self.steps[0]}")
            size = parameter_count(self.model, self.terms)
            values = [float(props[f"c{i}"]) for i in range(size)]
            intrinsics = [float(props[name]) for name in ("fx", "fy", "cx", "cy")]
            if scalar:
                self.coefficients, self.intrinsics = (values, values), intrinsics
            else:  # opaque: a change of camera reuses the compiled kernel
                self.coefficients = (
                    [dr.opaque(mi.Float, v) for v in values],
                    [dr.opaque(mi.Float64, v) for v in values],
                )
                self.intrinsics = [dr.opaque(mi.Float64, v) for v in intrinsics]
            self.m_needs_sample_3 = False

        def _direction(self, position_sample):
            film = self.film()
            offset, size = film.crop_offset(), film.crop_size()
            if scalar:
                ox, oy, sx, sy = float(offset[0]), float(offset[1]), float(size[0]), float(size[1])
                px, py = float(position_sample[0]), float(position_sample[1])
            else:
                ox, oy = dr.opaque(mi.Float64, float(offset[0])), dr.opaque(mi.Float64, float(offset[1]))
                sx, sy = dr.opaque(mi.Float64, float(size[0])), dr.opaque(mi.Float64, float(size[1]))
                px, py = mi.Float64(position_sample.x), mi.Float64(position_sample.y)
            fx, fy, cx, cy = self.intrinsics
            # film pixel coordinates (pixel i spans [i, i + 1)); OpenCV u = film u − ½
            u = px * sx + ox - 0.5
            v = py * sy + oy - 0.5
            xd, yd = (u - cx) / fx, (v - cy) / fy
            x, y, z = undistort_newton(xd, yd, self.coefficients, self.model, self.terms, self.steps, ops)
            if scalar:
                return mi.Vector3f(dr.normalize(mi.ScalarVector3d(x, y, z)))
            return dr.normalize(mi.Vector3f(mi.Float(x), mi.Float(y), mi.Float(z)))

        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            ray = mi.Ray3f(mi.Point3f(0.0), self._direction(sample2))
            ray.time = time
            return ray, mi.Spectrum(1.0)

        def sample_ray_differential(self, time, sample1, sample2, sample3, active=True):
            ray, weight = self.sample_ray(time, sample1, sample2, sample3, active)
            differential = mi.RayDifferential3f(ray)
            differential.has_differentials = False
            return differential, weight

        def bbox(self):
            return mi.ScalarBoundingBox3f(mi.ScalarPoint3f(0.0))

        def to_string(self):
            return f"DistortedSensor[model={self.model}, terms={self.terms}, newton_steps={self.steps}]"

    mi.register_sensor(PLUGIN, lambda props: DistortedSensor(props))
    _REGISTERED.add(variant)
    return PLUGIN
