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
    that dtype: 8, 16, or None for floats), ``channels`` (1 or 3), ``raw_image`` (the absolute path, a
    string, of the item's raw Bayer mosaic — the truth's ``raw_image``, inside the item's folder — for a
    pipeline that demosaics it itself; None when the item has none, and for a photograph) and
    ``pipeline_at_generate`` (the truth's ``pipeline`` record — ``function``, ``file``, ``sha256``,
    ``dtype`` — when ``generate`` already put the image through a pipeline; None otherwise).

A pipeline is never applied twice: ``run`` (and so ``regress``) with the very pipeline ``generate`` already
applied to an item (the same ``module:function``, or the same function once loaded) fails that item's rows
with the reason (``"pipeline NAME already applied at generate time: …"``) and does not call it; another
pipeline runs on the generated image as usual.

It returns an ndarray of shape (H, W) or (H, W, 3) — the input's height and width —, of dtype uint8,
uint16, float32 or float64. Integers are read at full scale 255 or 65535, floats at 1.0 (as the detectors
read images): a float result must be finite and within [0, 1] (``generate`` writes it as a 16-bit PNG at
that scale; ``run`` gives it to the detectors as it is), else it is refused naming the range found. A colour
result (B, G, R) is made grey for the detectors in one place, :func:`to_grey` (BT.601, the weights of
``cv2.COLOR_BGR2GRAY``: 0.114 B + 0.587 G + 0.299 R).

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
from checkerpose.eval.parallel import in_supervised_worker, plugin_call
from checkerpose.plugins import load_callable

__all__ = [
    "FLOAT_FULL_SCALE",
    "GREY_WEIGHTS_BGR",
    "PIPELINE_DTYPES",
    "PipelineError",
    "already_applied_reason",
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
#: A float image's full scale (the value of white): a pipeline's float output must lie in [0, this].
FLOAT_FULL_SCALE = 1.0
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
    item: str,
    image_name: str,
    camera: Camera,
    sensor: dict | None,
    image: NDArray,
    raw_image: Path | str | None = None,
    pipeline_at_generate: dict | None = None,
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
    raw_image : path, optional
        The item's raw image, the Bayer mosaic ``render`` writes beside a colour-filtered item
        (``<id>_raw.png``: 16-bit, the mosaic's ``bits`` shifted up by the truth's ``sensor.raw_png_shift``);
        None: the item has none.
    pipeline_at_generate : dict, optional
        The record of the pipeline ``generate`` already applied to this image (the truth's ``pipeline``:
        ``function``, ``file``, ``sha256``, ``dtype``); None: none was.

    Returns
    -------
    dict
        ``item``, ``image``, ``camera`` (``K``, ``width``, ``height``, ``dist``, ``model``), ``sensor``,
        ``dtype``, ``bits`` (8, 16 or None for floats), ``channels`` (1 or 3), ``raw_image`` (the raw image's
        absolute path as a string, or None; a user's demosaic reads it, e.g. ``cv2.imread(path,
        cv2.IMREAD_UNCHANGED)``) and ``pipeline_at_generate`` (the record above, or None).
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
        "raw_image": None if raw_image is None else str(Path(raw_image).resolve()),
        "pipeline_at_generate": None if pipeline_at_generate is None else _plain(pipeline_at_generate),
    }


def already_applied_reason(pipeline: str | Callable, pipeline_at_generate: dict | None) -> str:
    """``""`` unless ``pipeline`` is the one ``generate`` already applied to the image (``pipeline_at_generate``,
    the truth's record), else why it is not applied a second time.

    The same pipeline is the recorded ``module:function`` as written, or the function ``pipeline`` loads as
    named so (its ``module:qualname``: a callable ``isp.develop`` is the recorded ``"isp:develop"``). The
    recorded name is never imported: a truth file does not choose what code runs.
    """
    recorded = (pipeline_at_generate or {}).get("function")
    if not isinstance(recorded, str):
        return ""
    if recorded not in (pipeline_name(pipeline), _loaded_name(pipeline)):
        return ""
    return (
        f"{pipeline_label(pipeline)} already applied at generate time: the item's image went through "
        f"{recorded} when it was generated (its truth's pipeline record); expected a pipeline other than that "
        "one, or none, so that it is not applied twice"
    )


def _loaded_name(pipeline: str | Callable) -> str | None:
    """The ``module:qualname`` of the function a pipeline loads as; None when it cannot be loaded."""
    try:
        return pipeline_name(load_pipeline(pipeline))
    except ValueError:
        return None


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
        low, high = float(value.min()), float(value.max())
        if low < 0.0 or high > FLOAT_FULL_SCALE:
            return (
                f"returned {value.dtype} values in [{low:.6g}, {high:.6g}], expected them in [0, 1] "
                "(a float image's full scale is 1.0)"
            )
    return ""


def to_grey(image: NDArray) -> NDArray:
    """The grey image of every colour image checkerpose reads: (H, W) as it is, (H, W, 3) B, G, R as their
    ITU-R BT.601 luma ``0.114 B + 0.587 G + 0.299 R`` (:data:`GREY_WEIGHTS_BGR`, the weights OpenCV documents
    for ``cv2.COLOR_BGR2GRAY``).

    The sum is taken in float64 for every dtype; an integer image's is rounded to the nearest integer (halves
    to even) and kept in its dtype, a float image's kept in its own float dtype. (OpenCV's ``cvtColor`` itself
    uses fixed-point weights on integers, up to 1.5 DN away from these on uint16.) The detectors' image, an
    item's grey read (:func:`checkerpose.eval.items.read_image`) and a pipeline's colour output written to an
    EXR all go through this one conversion.
    """
    if image.ndim == 2:
        return image
    luma = np.asarray(image, dtype=np.float64) @ np.array(GREY_WEIGHTS_BGR)
    if image.dtype.kind in "ui":
        limits = np.iinfo(image.dtype)
        return np.clip(np.rint(luma), limits.min, limits.max).astype(image.dtype)
    return np.ascontiguousarray(luma.astype(image.dtype, copy=False))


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
        Seconds the call may take (:func:`checkerpose.eval.run.call_with_timeout`); None: no limit. In a
        supervised worker (:func:`checkerpose.eval.parallel.supervised_map`) the call is also noted
        (:func:`checkerpose.eval.parallel.plugin_call`), so that the supervisor kills a process stuck past it.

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
    # a KeyboardInterrupt in a supervised worker (which ignores SIGINT) is the pipeline's own doing
    caught = (Exception, SystemExit, KeyboardInterrupt) if in_supervised_worker() else (Exception, SystemExit)
    try:
        with plugin_call(label, timeout_s):  # a supervised worker is killed if the call overruns even this
            value = call_with_timeout(pipeline, (image.copy(), _plain(metadata)), timeout_s)
    except CallTimeout:
        raise PipelineError(f"{label} did not return within {timeout_s:g} s") from None
    except caught as error:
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
