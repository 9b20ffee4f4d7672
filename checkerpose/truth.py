"""The ground-truth JSON of one item: the format ``render`` writes and ``run`` reads, and its validation.

A truth document (``<id>.json``, schema :data:`TRUTH_SCHEMA`) holds at least
:data:`TRUTH_KEYS`: the pinhole ``K`` (3 × 3) with the image ``width`` and
``height`` (pixels), the pose ``R`` (3 × 3) and ``t`` (3, mm) mapping target to
camera, the ``target`` (:data:`TARGET_KEYS`), the exact projections
``corners`` (N × 2 pixels, in :meth:`Target.corners` order) and the sensor
``image``'s file name. A distorted camera adds ``dist`` (its coefficients in OpenCV's order) and
``camera_model`` (``"opencv"``, the default, or ``"fisheye"``): the corners are then the projections
through the lens (``cv2.projectPoints`` / ``cv2.fisheye.projectPoints``). ``sensor`` (an object, the
sensor settings the image was made with) is optional and passed on as written; so are ``raw_image`` (the
Bayer mosaic's file name, or null) and ``pipeline`` (the record of the image pipeline ``generate`` applied
to the sensor image: an object with its ``function``, or null). A partial view adds ``occluder`` (null,
or the card in front of the board: ``{"kind": "rectangle", "pinhole_px": [u0, v0, u1, v1], "radiance"}``,
:class:`checkerpose.visibility.Occluder`), ``visible`` (one boolean per corner: in the frame by
``visible_margin_px`` and clear of the occluder, :func:`checkerpose.visibility.visible_corners`) and
``visible_margin_px``; a truth without them (written before partial views) reads as unoccluded, its
``visible`` computed from its corners. A charuco board's ``target`` also names its ``kind``, ``marker_mm``
and ``dictionary``.
:func:`parse_truth` turns one into typed values and refuses, with a :class:`TruthError` naming the
file and what was expected and found, anything that cannot be trusted: a missing key, an unknown
schema, a K that is not a pinhole, a ``dist`` or ``camera_model`` the lens models do not take (or a
distortion that cannot be inverted at a true corner), R not a rotation, a board too large to build, or
corners that are not the target's projections at (R, t) through K.

The core imports no stage; this module is read by ``eval`` and written by
``render`` (:func:`checkerpose.render.output.ground_truth`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from checkerpose import distortion as lens
from checkerpose.camera import Camera
from checkerpose.io import is_finite_number, is_integer, json_kind
from checkerpose.pose import Pose
from checkerpose.projection import project
from checkerpose.target import Target
from checkerpose.visibility import OCCLUDER_KIND, VISIBLE_MARGIN_PX, Occluder, visible_corners

__all__ = [
    "CHARUCO_KEYS",
    "MAX_CORNERS",
    "TARGET_KEYS",
    "TRUTH_CONSISTENCY_PX",
    "TRUTH_KEYS",
    "TRUTH_SCHEMA",
    "TRUTH_SCHEMAS",
    "TRUTH_SCHEMA_PREFIX",
    "Truth",
    "TruthError",
    "camera_from_K",
    "check_board_size",
    "check_lens_over_image",
    "is_truth_schema",
    "lens_fold_reason",
    "number_array",
    "parse_lens",
    "parse_occluder",
    "parse_target",
    "parse_truth",
    "positive_int",
]

#: The ``schema`` of every truth JSON ``render`` writes: what marks a file as a checkerpose item.
TRUTH_SCHEMA = "checkerpose.truth/1"
#: Every version of the truth schema starts with this.
TRUTH_SCHEMA_PREFIX = "checkerpose.truth"
#: The versions this reader knows.
TRUTH_SCHEMAS = (TRUTH_SCHEMA,)
#: Keys every truth JSON must hold (``render`` writes these and more: quaternion, rvec, object_points, …).
TRUTH_KEYS = ("K", "width", "height", "R", "t", "target", "corners", "image")
#: Keys of the ``target`` object (``margin_mm`` optional), as :meth:`Target.to_dict` writes them.
TARGET_KEYS = ("squares_x", "squares_y", "square_mm", "margin_mm")
#: The keys a charuco board's ``target`` object adds (:meth:`Target.to_dict`): ``kind`` and ``dictionary``
#: are strings, ``marker_mm`` a number.
CHARUCO_KEYS = ("kind", "marker_mm", "dictionary")
#: The most inner corners a board may have (a 1001 × 1001 board): checked before any array is built.
MAX_CORNERS = 1_000_000
#: The truth corners must be the projections of the target at (R, t) through K to within this, pixels.
TRUTH_CONSISTENCY_PX = 1e-3


class TruthError(ValueError):
    """A truth (or camera) document that cannot be trusted; the message names the file and what was
    expected and found."""


@dataclass(frozen=True)
class Truth:
    """The typed content of one truth document.

    Attributes
    ----------
    camera : Camera
        From K, width and height, with the lens distortion of ``dist`` and ``camera_model`` (none when absent).
    target : Target
    pose : Pose
        Target to camera, ``X_c = R · X_t + t`` (mm).
    corners : ndarray, shape (N, 2)
        The exact projections of the target's inner corners, pixels (N = columns × rows of the pattern).
    image : str
        The sensor image's file name as written (a non-empty string; whether it lies inside the dataset
        folder is the reader's to check).
    sensor : dict
        The ``sensor`` settings as written (JSON values; empty when the document has none).
    raw_image : str or None
        The raw (Bayer mosaic) image's file name as written; None when the document names none (whether it
        lies inside the dataset folder is the reader's to check, as for ``image``).
    pipeline : dict or None
        The record of the image pipeline the sensor image already went through when it was generated (its
        ``function``, ``module:function``, and what else ``generate`` wrote: ``file``, ``sha256``, ``dtype``);
        None when it went through none.
    visible : ndarray of bool, shape (N,)
        Which corners the image shows (:func:`checkerpose.visibility.visible_corners`): as written, checked
        against the geometry; computed (in the frame by :data:`VISIBLE_MARGIN_PX`) for a truth without it.
    occluder : Occluder or None
        The card in front of the board; None when there is none.
    visible_margin_px : float
        The margin ``visible`` was decided with, pixels.
    """

    camera: Camera
    target: Target
    pose: Pose
    corners: NDArray[np.float64]
    image: str
    sensor: dict = field(default_factory=dict)
    raw_image: str | None = None
    pipeline: dict | None = None
    visible: NDArray[np.bool_] | None = None
    occluder: Occluder | None = None
    visible_margin_px: float = VISIBLE_MARGIN_PX


def is_truth_schema(schema: object) -> bool:
    """Whether ``schema`` names some version of the truth format (known to this reader or not)."""
    return isinstance(schema, str) and schema.startswith(TRUTH_SCHEMA_PREFIX)


def number_array(document: dict, key: str, shape: tuple[int | None, ...], where: str) -> NDArray[np.float64]:
    """``document[key]`` as finite float64 of ``shape`` (None: any length); :class:`TruthError` otherwise.

    ``where`` names the file in the message.
    """
    expected = tuple("N" if s is None else s for s in shape)
    try:
        array = np.asarray(document[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise TruthError(
            f"{where}: expected {key} to be an array of numbers of shape {expected}, found {document[key]!r:.80}"
        ) from None
    if array.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, array.shape)):
        raise TruthError(f"{where}: expected {key} of shape {expected}, found shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise TruthError(f"{where}: expected finite numbers in {key}, found NaN or inf")
    return array


def positive_int(document: dict, key: str, where: str) -> int:
    """``document[key]`` when it is an integer > 0 (pixels; not a boolean); :class:`TruthError` otherwise."""
    value = document[key]
    if not is_integer(value) or value <= 0:
        raise TruthError(f"{where}: expected {key} to be a positive integer (pixels), found {value!r}")
    return value


def camera_from_K(
    K: object, width: int, height: int, distortion: tuple[float, ...] = (), model: str = "opencv"
) -> Camera:
    """The camera of a pinhole K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (pixels; fx, fy > 0, finite), with the
    lens ``distortion`` of ``model`` (as :class:`Camera` takes them; see :func:`parse_lens`).

    Raises
    ------
    ValueError
        Saying what was found otherwise (a shape other than 3 × 3, skew, a projective bottom row, …).
    """
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"expected K of shape (3, 3), found {K.shape}")
    fx, fy = K[0, 0], K[1, 1]
    pinhole = (
        np.all(np.isfinite(K))
        and fx > 0
        and fy > 0
        and K[0, 1] == 0
        and K[1, 0] == 0
        and K[2, 0] == 0
        and K[2, 1] == 0
        and K[2, 2] == 1
    )
    if not pinhole:
        raise ValueError(
            f"expected K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, found "
            f"{[[float(f'{v:.6g}') for v in row] for row in K.tolist()]}"
        )
    return Camera(fx, fy, K[0, 2], K[1, 2], width, height, tuple(distortion), model)


#: What ``dist`` holds for each ``camera_model``, for the messages.
_LENS_COUNTS = {
    "opencv": (
        (4, 5, 8, 12, 14),
        "4, 5, 8, 12 or 14 OpenCV distortion coefficients (k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [τx τy]]]])",
    ),
    "fisheye": ((4,), "the 4 fisheye coefficients (k1 k2 k3 k4)"),
}


def parse_lens(document: dict, where: str) -> tuple[tuple[float, ...], str]:
    """The lens of a truth or camera document: its ``dist`` and ``camera_model`` → (coefficients, model).

    ``dist`` is a list of numbers in OpenCV's order (a 1 × n nested list, as OpenCV writes a calibration, is
    taken too); absent, null or (for ``"opencv"``) empty: none. ``camera_model`` is ``"opencv"`` (absent or
    null: this one) or ``"fisheye"`` (which needs its four coefficients). All-zero OpenCV coefficients are no
    distortion.

    Raises
    ------
    TruthError
        Naming ``where`` and the key: an unknown model, ``dist`` not a list of numbers (a string such as
        ``"0.1"`` or a boolean is not one), not finite, or a count the model does not take.
    """
    model = document.get("camera_model")
    model = "opencv" if model is None else model
    if model not in lens.MODELS:
        raise TruthError(f"{where}: expected camera_model to be one of {list(lens.MODELS)}, found {model!r:.80}")
    value = document.get("dist")
    if value is None:
        if model == "fisheye":
            raise TruthError(
                f"{where}: expected dist to hold {_LENS_COUNTS[model][1]} for camera_model 'fisheye', found none"
            )
        return (), model
    if not isinstance(value, list):
        raise TruthError(f"{where}: expected dist to be a list of numbers, found {value!r:.80}")
    values = _flat_coefficients(value)
    if values is None:
        raise TruthError(f"{where}: expected dist to be a flat list of numbers (or 1 × n), found {value!r:.80}")
    if not values and model == "opencv":  # [] (as pipeline metadata writes a pinhole's): no distortion
        return (), model
    bad = [v for v in values if not is_finite_number(v)]
    if bad:
        raise TruthError(
            f"{where}: expected dist to be a list of numbers (finite; not strings, booleans, NaN or inf), found "
            f"{bad[0]!r:.40} in {value!r:.80}"
        )
    dist = np.asarray(values, dtype=np.float64)
    counts, words = _LENS_COUNTS[model]
    if len(dist) not in counts:
        raise TruthError(f"{where}: expected dist to hold {words}, found {len(dist)}")
    return tuple(float(d) for d in dist), model


def _flat_coefficients(value: list) -> list | None:
    """The elements of a flat list, or of a 1 × n or n × 1 nested one (as OpenCV writes a calibration);
    None for any other nesting. The elements themselves are not checked."""
    if not any(isinstance(v, list) for v in value):
        return value
    if len(value) == 1 and isinstance(value[0], list) and not any(isinstance(v, list) for v in value[0]):
        return value[0]
    if all(isinstance(v, list) and len(v) == 1 and not isinstance(v[0], list) for v in value):
        return [v[0] for v in value]
    return None


def lens_fold_reason(camera: Camera) -> str:
    """Why ``camera``'s lens cannot be inverted over its whole image, or ``""`` when it can (or has no lens).

    Every pixel of a distorted image is traced through the inverse of the lens model, and every estimate
    undistorts its image points: :func:`checkerpose.distortion.check_invertible` over the bounding box of the
    image's four outer corners, ``(-0.5, -0.5)`` … ``(width - 0.5, height - 0.5)``, in normalised coordinates.
    """
    if not camera.is_distorted:
        return ""
    w, h = camera.width, camera.height
    corners = camera.normalise([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
    return lens.check_invertible(camera.distortion, camera.model, corners)


def check_lens_over_image(camera: Camera, where: str) -> None:
    """:class:`TruthError` naming ``where`` and ``dist`` when ``camera``'s lens folds (or its inverse does not
    converge) somewhere in its image (:func:`lens_fold_reason`)."""
    reason = lens_fold_reason(camera)
    if reason:
        raise TruthError(
            f"{where}: dist = {list(camera.distortion)} (camera_model {camera.model!r}) cannot be used over the "
            f"{camera.width}×{camera.height} image (each pixel's ray is found by inverting the lens model): {reason}"
        )


def check_board_size(target: Target, where: str) -> None:
    """:class:`TruthError` for a board of more than :data:`MAX_CORNERS` inner corners (before any array)."""
    cols, rows = target.pattern
    if cols * rows > MAX_CORNERS:
        raise TruthError(
            f"{where}: expected a board of at most {MAX_CORNERS} inner corners, found "
            f"{target.squares_x}×{target.squares_y} squares ({cols * rows} inner corners)"
        )


def parse_target(value: object, where: str) -> Target:
    """The :class:`Target` of a ``target`` object (:data:`TARGET_KEYS`, numbers; a charuco board's also
    :data:`CHARUCO_KEYS`); :class:`TruthError` naming ``where`` for unknown or missing keys, values of the wrong
    kind, a board Target refuses or one too large."""
    if not isinstance(value, dict):
        raise TruthError(f"{where}: expected target to be an object with {list(TARGET_KEYS)}, found {json_kind(value)}")
    unknown = sorted(set(value) - set(TARGET_KEYS) - set(CHARUCO_KEYS))
    missing = [k for k in TARGET_KEYS[:3] if k not in value]
    if unknown or missing:
        raise TruthError(
            f"{where}: expected target keys {list(TARGET_KEYS)} (margin_mm optional; a charuco board's also "
            f"{list(CHARUCO_KEYS)}), found "
            + (f"unknown {unknown}" if unknown else "")
            + (" and " if unknown and missing else "")
            + (f"missing {missing}" if missing else "")
        )
    numbers = {k: v for k, v in value.items() if k in TARGET_KEYS or (k == "marker_mm" and v is not None)}
    if not all(is_finite_number(v) for v in numbers.values()):
        raise TruthError(f"{where}: expected finite numbers in target, found {value!r}")
    for key in ("kind", "dictionary"):
        if key in value and value[key] is not None and not isinstance(value[key], str):
            raise TruthError(f"{where}: expected target {key} to be a string, found {value[key]!r:.80}")
    try:
        target = Target(**value)
    except ValueError as error:
        raise TruthError(f"{where}: target: {error}") from None
    check_board_size(target, where)
    return target


def parse_occluder(value: object, where: str) -> Occluder | None:
    """The truth's ``occluder``: None when absent or null, else ``{"kind": "rectangle", "pinhole_px": [u0, v0,
    u1, v1], "radiance": r}`` (:class:`~checkerpose.visibility.Occluder`); :class:`TruthError` naming ``where``
    otherwise."""
    if value is None:
        return None
    expected = f'an object {{"kind": "{OCCLUDER_KIND}", "pinhole_px": [u0, v0, u1, v1], "radiance": r}} (or null)'
    good = (
        isinstance(value, dict)
        and set(value) == {"kind", "pinhole_px", "radiance"}
        and value["kind"] == OCCLUDER_KIND
        and isinstance(value["pinhole_px"], list)
        and len(value["pinhole_px"]) == 4
    )
    if not good:
        raise TruthError(f"{where}: expected occluder to be {expected}, found {value!r:.120}")
    try:
        return Occluder(*value["pinhole_px"], radiance=value["radiance"])
    except ValueError as error:
        raise TruthError(f"{where}: occluder: {error}") from None


def _visibility(
    document: dict, camera: Camera, target: Target, pose: Pose, corners: NDArray[np.float64], where: str
) -> tuple[NDArray[np.bool_], Occluder | None, float]:
    """The truth's ``visible``, ``occluder`` and ``visible_margin_px``: as written and consistent with the
    geometry (:func:`~checkerpose.visibility.visible_corners` of its corners), or computed where absent."""
    occluder = parse_occluder(document.get("occluder"), where)
    margin = document.get("visible_margin_px", VISIBLE_MARGIN_PX)
    if not is_finite_number(margin) or margin < 0:
        raise TruthError(f"{where}: expected visible_margin_px to be a finite number ≥ 0 (pixels), found {margin!r}")
    exact = visible_corners(camera, target, pose, occluder, float(margin), corners=corners)
    if "visible" not in document:
        return exact, occluder, float(margin)
    written = document["visible"]
    if not isinstance(written, list) or len(written) != len(corners) or not all(isinstance(v, bool) for v in written):
        raise TruthError(
            f"{where}: expected visible to be a list of {len(corners)} booleans (one per corner), found {written!r:.80}"
        )
    visible = np.array(written, dtype=bool)
    wrong = np.flatnonzero(visible != exact)
    if len(wrong):
        first = int(wrong[0])
        raise TruthError(
            f"{where}: expected visible to say which corners lie {float(margin):g} px inside the image and clear "
            f"of the occluder, found {len(wrong)} of {len(corners)} that do not (e.g. corner {first} at "
            f"({corners[first, 0]:.6g}, {corners[first, 1]:.6g}) px marked {bool(visible[first])})"
        )
    return visible, occluder, float(margin)


def parse_truth(document: object, where: str) -> Truth:
    """The typed truth of one truth document; ``where`` (the file's name) starts every message.

    Raises
    ------
    TruthError
        Not an object; a key of :data:`TRUTH_KEYS` missing; a schema other than :data:`TRUTH_SCHEMAS`;
        width or height not a positive integer; K not a finite pinhole; a lens (``dist``, ``camera_model``)
        that does not invert over the whole image (:func:`check_lens_over_image`); a bad target; R not a rotation;
        a corner count other than the board's inner corners; corners farther than
        :data:`TRUTH_CONSISTENCY_PX` from the target's projections at (R, t) through K (eqs. 1–2); an
        image (or a raw_image other than null) that is not a file name; a pipeline record other than null
        without its function; an occluder that is not a rectangle record, or a ``visible`` that is not one
        boolean per corner or disagrees with the geometry (:func:`_visibility`).
    """
    if not isinstance(document, dict):
        raise TruthError(f"{where}: expected a JSON object (the ground truth), found {json_kind(document)}")
    missing = [key for key in TRUTH_KEYS if key not in document]
    if missing:
        raise TruthError(f"{where}: expected the ground-truth keys {list(TRUTH_KEYS)}, missing {missing}")
    schema = document.get("schema")
    if schema is not None and schema not in TRUTH_SCHEMAS:
        raise TruthError(
            f"{where}: expected schema {' or '.join(TRUTH_SCHEMAS)} (a truth file this version of "
            f"checkerpose can read), found {schema!r}"
        )
    width, height = positive_int(document, "width", where), positive_int(document, "height", where)
    K = number_array(document, "K", (3, 3), where)
    distortion, model = parse_lens(document, where)
    try:
        camera = camera_from_K(K, width, height)
    except ValueError as error:
        raise TruthError(f"{where}: K: {error}") from None
    try:
        camera = replace(camera, distortion=distortion, model=model)
    except ValueError as error:  # parse_lens checked the counts; what Camera refuses beyond them
        raise TruthError(f"{where}: dist: {error}") from None
    check_lens_over_image(camera, where)
    target = parse_target(document["target"], where)
    R, t = number_array(document, "R", (3, 3), where), number_array(document, "t", (3,), where)
    try:
        pose = Pose(R, t)
    except ValueError as error:
        raise TruthError(f"{where}: R is not a rotation: {error}") from None
    cols, rows = target.pattern
    corners = number_array(document, "corners", (None, 2), where)
    if len(corners) != cols * rows:
        raise TruthError(
            f"{where}: expected {cols * rows} corners (the inner corners of a {target.squares_x}×"
            f"{target.squares_y} board), found {len(corners)}"
        )
    try:
        exact = project(target.corners(), pose, camera)
    except ValueError as error:
        raise TruthError(f"{where}: the target at R, t cannot be projected: {error}") from None
    deviation = float(np.max(np.abs(exact - corners)))
    if deviation > TRUTH_CONSISTENCY_PX:
        raise TruthError(
            f"{where}: expected corners to be the target's corners projected at R, t through K, "
            f"found them up to {deviation:.3g} px away"
            + (
                f" (through the {camera.model} lens of dist and camera_model: are they the lens the corners were "
                "projected through?)"
                if camera.is_distorted
                else ""
            )
        )
    if camera.is_distorted:
        _check_undistortable(camera, target, pose, corners, where)
    image = document["image"]
    if not isinstance(image, str) or not image:
        raise TruthError(f"{where}: expected image to be a file name, found {image!r}")
    sensor = document.get("sensor")
    if sensor is not None and not isinstance(sensor, dict):
        raise TruthError(f"{where}: expected sensor to be an object (the sensor settings), found {json_kind(sensor)}")
    raw_image = document.get("raw_image")
    if raw_image is not None and (not isinstance(raw_image, str) or not raw_image):
        raise TruthError(f"{where}: expected raw_image to be a file name or null, found {raw_image!r:.80}")
    visible, occluder, margin = _visibility(document, camera, target, pose, corners, where)
    return Truth(
        camera,
        target,
        pose,
        corners,
        image,
        dict(sensor or {}),
        raw_image,
        _pipeline_record(document, where),
        visible,
        occluder,
        margin,
    )


def _pipeline_record(document: dict, where: str) -> dict | None:
    """The truth's ``pipeline`` record (an object whose ``function`` is a non-empty string) or None when absent
    or null; :class:`TruthError` otherwise."""
    record = document.get("pipeline")
    if record is None:
        return None
    function = record.get("function") if isinstance(record, dict) else None
    if not isinstance(function, str) or not function:
        raise TruthError(
            f"{where}: expected pipeline to be an object whose function is the 'module:function' the image went "
            f"through at generate time (or null), found {record!r:.80}"
        )
    return dict(record)


def _check_undistortable(camera: Camera, target: Target, pose: Pose, corners: NDArray[np.float64], where: str) -> None:
    """:class:`TruthError` naming ``dist`` when a true corner is not seen through the principal branch of the lens
    model: undistorting it does not give its pinhole projection (it lies past a fold of the model, where the
    inverse gives another ray or none). Such a truth cannot be scored through its own lens."""
    bad = camera.past_fold(corners, project(target.corners(), pose, camera.pinhole), TRUTH_CONSISTENCY_PX)
    if bad.any():
        first = int(np.argmax(bad))
        raise TruthError(
            f"{where}: dist: expected every true corner within the invertible part of the {camera.model} lens "
            f"model (undistorting it gives its pinhole projection), found {int(np.count_nonzero(bad))} of "
            f"{len(bad)} past a fold of the model (e.g. corner {first} at ({corners[first, 0]:.6g}, "
            f"{corners[first, 1]:.6g}) px)"
        )
