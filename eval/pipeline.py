"""A user's image pipeline: their ISP, denoiser, sharpener or compressor, run on the sensor image.

A pipeline is a function ``fn(image, metadata) -> image``, named ``"package.module:function"`` (loaded as
detector and estimator plugins are, :func:`checkerpose.plugins.load_callable`) or given as a callable. It
runs once per item, on the sensor image as read, before any detector: every detector then sees the same
processed image (each its own copy).

The contract
------------
image : ndarray, shape (H, W) or (H, W, 3)
    The sensor image as stored (:func:`checkerpose.eval.items.read_image` with ``grey=False``): uint8 or
    uint16 for PNG/JPEG/TIFF, float for EXR; a colour image in OpenCV's B, G, R order. The pipeline's own
    copy: it may change it in place.
metadata : dict
    Plain values (str, int, float, lists, dicts; a fresh copy each call), see :func:`pipeline_metadata`:
    ``item`` (its id), ``image`` (the file name), ``camera`` (``K`` 3 × 3, ``width``, ``height``, ``dist``
    — OpenCV's order, ``[]`` for none —, ``model``: ``"opencv"`` or ``"fisheye"``), ``sensor`` (the sensor
    settings the truth records — bits, noise, Bayer pattern, JPEG quality, … as the renderer wrote them;
    ``{}`` for a photograph), ``dtype`` (the image's, e.g. ``"uint16"``), ``bits`` (bits per sample of
    that dtype: 8, 16, or None for floats) and ``channels`` (1 or 3).

It returns an ndarray of shape (H, W) or (H, W, 3) — the input's height and width —, of dtype uint8,
uint16, float32 or float64, with finite values. Integers are read at full scale 255 or 65535, floats at
1.0 (as the detectors read images). A colour result (B, G, R) is made grey for the detectors in one
place, :func:`to_grey` (``cv2.COLOR_BGR2GRAY``: 0.114 B + 0.587 G + 0.299 R).

A pipeline changes what the detectors see, so it can change which corners they report, not only where:
a negative (black and white squares swapped), for one, leaves every X-junction where it was but moves the
board's first corner, so ``sb`` numbers the same points from another corner of the board (a corner RMS of
the board's size) and ``classic``, which needs the white quiet zone, does not find the board.

What else it returns, an exception it raises, or a call past the run's per-call time limit is the
pipeline's fault: in ``run`` every row of that item fails with the reason (``"plugin error: pipeline
NAME raised ValueError: …"``, ``"… returned shape (10, 10), expected (480, 640) or (480, 640, 3)"``),
the run goes on; in the regression gate it is an error (exit 2), never a regression; in ``generate``
:func:`apply_pipeline` raises :class:`PipelineError` with the same words.
"""

from __future__ import annotations

import hashlib
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from checkerpose import Camera
from checkerpose.plugins import load_callable

__all__ = [
    "PIPELINE_DTYPES",
    "PipelineError",
    "apply_pipeline",
    "load_pipeline",
    "pipeline_label",
    "pipeline_metadata",
    "pipeline_name",
    "pipeline_provenance",
    "to_grey",
    "why_not_an_image",
]

#: The dtypes a pipeline may return.
PIPELINE_DTYPES = (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.float32), np.dtype(np.float64))
#: OpenCV's ``COLOR_BGR2GRAY`` weights, in B, G, R order (ITU-R BT.601 luma).
GREY_WEIGHTS_BGR = (0.114, 0.587, 0.299)


class PipelineError(ValueError):
    """A pipeline that raised, returned something other than an image of the input's size, or overran its time
    limit; the message says which pipeline and what was expected and found (``"pipeline NAME …"``)."""


def pipeline_name(pipeline: str | Callable) -> str:
    """The name a pipeline goes by in messages and records: a string as given, a callable's
    ``module:qualname``."""
    if isinstance(pipeline, str):
        return pipeline
    return f"{getattr(pipeline, '__module__', '?')}:{getattr(pipeline, '__qualname__', repr(pipeline))}"


def pipeline_label(pipeline: str | Callable) -> str:
    """``"pipeline NAME"``: how reasons name the pipeline (and the plugin name its calls go by)."""
    return f"pipeline {pipeline_name(pipeline)}"


def load_pipeline(pipeline: str | Callable) -> Callable:
    """A ``"package.module:function"`` or a callable → the callable.

    Raises
    ------
    ValueError
        Saying ``cannot use pipeline …`` and why: not of that form, the module cannot be imported, the
        attribute is missing or not callable.
    """
    if callable(pipeline):
        return pipeline
    if not isinstance(pipeline, str):
        raise ValueError(f"cannot use pipeline {pipeline!r}: expected 'module:function' or a callable")
    try:
        return load_callable(pipeline)
    except ValueError as error:
        raise ValueError(f"cannot use pipeline {pipeline!r}: {error}") from None


def _bits(dtype: np.dtype) -> int | None:
    return 8 * dtype.itemsize if dtype.kind in "ui" else None


def pipeline_metadata(
    item: str, image_name: str, camera: Camera, sensor: dict | None, image: NDArray
) -> dict[str, object]:
    """The ``metadata`` a pipeline is called with (plain values, a fresh dict).

    Parameters
    ----------
    item : str
        The item's id.
    image_name : str
        The sensor image's file name.
    camera : Camera
        The item's camera, with its lens distortion.
    sensor : dict or None
        The sensor settings the truth records (copied; ``{}`` when None).
    image : ndarray, shape (H, W) or (H, W, 3)
        The image the pipeline gets (for ``dtype``, ``bits``, ``channels``).

    Returns
    -------
    dict
        ``item``, ``image``, ``camera`` (``K``, ``width``, ``height``, ``dist``, ``model``), ``sensor``,
        ``dtype``, ``bits`` (8, 16 or None for floats), ``channels`` (1 or 3).
    """
    return {
        "item": str(item),
        "image": str(image_name),
        "camera": {
            "K": camera.K.tolist(),
            "width": camera.width,
            "height": camera.height,
            "dist": list(camera.distortion),
            "model": camera.model,
        },
        "sensor": _plain(sensor or {}),
        "dtype": str(image.dtype),
        "bits": _bits(image.dtype),
        "channels": 1 if image.ndim == 2 else int(image.shape[2]),
    }


def _plain(value: object) -> object:
    """A deep copy of JSON values (dicts and lists copied), so that a pipeline cannot change the item's."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def why_not_an_image(value: object, height: int, width: int) -> str:
    """``""`` when ``value`` is an image a pipeline may return for an (height, width) input, else what it
    returned and what was expected (``"returned shape (10, 10), expected (480, 640) or (480, 640, 3)"``)."""
    if not isinstance(value, np.ndarray):
        return f"returned {type(value).__name__}, expected a numpy ndarray of shape ({height}, {width}) or " + (
            f"({height}, {width}, 3)"
        )
    if value.shape not in ((height, width), (height, width, 3)):
        return f"returned shape {value.shape}, expected ({height}, {width}) or ({height}, {width}, 3)"
    if value.dtype not in PIPELINE_DTYPES:
        return f"returned dtype {value.dtype}, expected {', '.join(map(str, PIPELINE_DTYPES[:-1]))} or float64"
    if value.dtype.kind == "f":
        bad = int(np.count_nonzero(~np.isfinite(value)))
        if bad:
            return f"returned {bad} NaN or inf pixel value(s), expected finite values"
    return ""


def to_grey(image: NDArray) -> NDArray:
    """The detectors' grey image: (H, W) as it is, (H, W, 3) B, G, R through ``cv2.COLOR_BGR2GRAY``.

    uint8, uint16 and float32 go through OpenCV; float64 (which ``cvtColor`` does not take) by the same
    weights :data:`GREY_WEIGHTS_BGR`, in float64. The dtype is kept.
    """
    if image.ndim == 2:
        return image
    if image.dtype == np.float64:
        return np.ascontiguousarray(image @ np.array(GREY_WEIGHTS_BGR))
    import cv2

    return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGR2GRAY)


def apply_pipeline(
    function: str | Callable, image: NDArray, metadata: dict, *, timeout_s: float | None = None
) -> NDArray:
    """Run a pipeline on ``image`` and check what it returns (for ``generate`` and callers outside ``run``).

    Parameters
    ----------
    function : str or callable
        ``"package.module:function"`` or the function.
    image : ndarray, shape (H, W) or (H, W, 3)
        Given to the pipeline as a copy.
    metadata : dict
        As :func:`pipeline_metadata` makes it; given as a copy.
    timeout_s : float, optional
        Seconds the call may take (:func:`checkerpose.eval.run.call_with_timeout`); None: no limit.

    Returns
    -------
    ndarray
        The pipeline's image (checked: :func:`why_not_an_image`).

    Raises
    ------
    PipelineError
        ``"pipeline NAME raised TypeError: …"``, ``"… did not return within 5 s"``, ``"… returned shape …,
        expected …"``; also when the pipeline cannot be loaded.
    """
    from checkerpose.eval.run import CallTimeout, call_with_timeout  # run imports this module

    label = pipeline_label(function)
    try:
        pipeline = load_pipeline(function)
    except ValueError as error:
        raise PipelineError(str(error)) from None
    try:
        value = call_with_timeout(pipeline, (image.copy(), _plain(metadata)), timeout_s)
    except CallTimeout:
        raise PipelineError(f"{label} did not return within {timeout_s:g} s") from None
    except (Exception, SystemExit) as error:
        raise PipelineError(f"{label} raised {type(error).__name__}: {error}") from None
    problem = why_not_an_image(value, *image.shape[:2])
    if problem:
        raise PipelineError(f"{label} {problem}")
    return value


def pipeline_provenance(pipeline: str | Callable | None) -> dict[str, str | None]:
    """What a record says of the pipeline a result was made with.

    Returns
    -------
    dict
        ``pipeline`` (its name; None without one), ``pipeline_file`` (its module's file, None when it has
        none) and ``pipeline_sha256`` (that file's SHA-256, None without a file).

    Raises
    ------
    ValueError
        A pipeline that cannot be loaded (:func:`load_pipeline`).
    """
    if pipeline is None:
        return {"pipeline": None, "pipeline_file": None, "pipeline_sha256": None}
    function = load_pipeline(pipeline)
    module = sys.modules.get(getattr(function, "__module__", None) or "")
    path = getattr(module, "__file__", None)
    digest = None
    if path and Path(path).is_file():
        digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    return {"pipeline": pipeline_name(pipeline), "pipeline_file": path, "pipeline_sha256": digest}
