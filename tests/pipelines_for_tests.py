"""Image pipelines (and one estimator) for the pipeline and distortion tests, loaded as
``pipelines_for_tests:NAME`` (tests/ is on sys.path). A pipeline is ``fn(image, metadata) -> image``."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import cv2
import numpy as np

from checkerpose.estimate import Estimate
from checkerpose.pose import Pose

#: Where :func:`records_metadata` writes what it was given (one JSON per item), when set.
METADATA_FOLDER_VARIABLE = "CHECKERPOSE_TEST_PIPELINE_METADATA"


def _full_scale(image: np.ndarray) -> float:
    return float(np.iinfo(image.dtype).max) if image.dtype.kind == "u" else 1.0


def invert(image, metadata):
    """A negative: full scale minus the image (black squares white and white ones black)."""
    return (_full_scale(image) - image).astype(image.dtype)


def shift_half_pixel(image, metadata):
    """The image moved by +0.5 px in u (bilinear): every corner moves by exactly +0.5 px in u."""
    height, width = image.shape[:2]
    moved = np.float32([[1, 0, 0.5], [0, 1, 0]])
    return cv2.warpAffine(image, moved, (width, height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def blur(image, metadata):
    """A strong Gaussian blur (σ = 3 px): an ISP that smears the corners."""
    return cv2.GaussianBlur(image, (0, 0), 3.0)


def to_colour(image, metadata):
    """The grey image as three equal B, G, R channels: made grey again, it is the same image."""
    return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)


def to_float(image, metadata):
    """The image as float32 at full scale 1.0."""
    return (image / _full_scale(image)).astype(np.float32)


def records_metadata(image, metadata):
    """The image unchanged; the metadata (and the image's shape and dtype) written to
    ``$CHECKERPOSE_TEST_PIPELINE_METADATA/<item>.json``."""
    folder = Path(os.environ[METADATA_FOLDER_VARIABLE])
    record = {"metadata": metadata, "shape": list(image.shape), "dtype": str(image.dtype)}
    (folder / f"{metadata['item']}.json").write_text(json.dumps(record))
    return image


def records_metadata_again(image, metadata):
    """:func:`records_metadata` under another name: another pipeline, to run after it."""
    return records_metadata(image, metadata)


# --- broken pipelines: each must be a recorded "plugin error: pipeline …" row in `run`, exit 2 in `regress` ---


def raises(image, metadata):
    """A pipeline that raises."""
    raise ValueError("the ISP lost its tuning file")


def wrong_shape(image, metadata):
    """A pipeline that returns a 10 × 10 image."""
    return np.zeros((10, 10), np.uint8)


def transposed(image, metadata):
    """A pipeline that returns the image transposed (W, H)."""
    return np.ascontiguousarray(image.T)


def wrong_dtype(image, metadata):
    """A pipeline that returns int64 pixels."""
    return image.astype(np.int64)


def returns_nan(image, metadata):
    """A pipeline that returns float pixels, one of them NaN."""
    result = image.astype(np.float64) / _full_scale(image)
    result[0, 0] = np.nan
    return result


def past_full_scale(image, metadata):
    """A pipeline that returns float32 pixels outside [0, 1]: one at 1.5 (brighter than white), one at −0.25."""
    result = (image / _full_scale(image)).astype(np.float32)
    result[0, 0], result[0, 1] = 1.5, -0.25
    return result


def returns_list(image, metadata):
    """A pipeline that returns nested lists instead of an array."""
    return image.tolist()


def hangs(image, metadata):
    """A pipeline that never returns (sleeps for an hour)."""
    time.sleep(3600)


def exits(image, metadata):
    """A pipeline that ends its interpreter."""
    os._exit(4)


# --- an estimator plugin written for the pinhole (eq. 2): it must be given undistorted corners ---


def pinhole_pnp(object_points, image_points, camera):
    """cv2.solvePnP (iterative) with K and no distortion; refuses a distorted camera (a user's estimator is
    promised the pinhole view)."""
    if camera.is_distorted:
        raise AssertionError(f"expected the pinhole camera, found distortion {camera.distortion}")
    object_points = np.asarray(object_points, dtype=np.float64)
    if object_points.shape[1] == 2:
        object_points = np.column_stack([object_points, np.zeros(len(object_points))])
    ok, rvec, tvec = cv2.solvePnP(object_points, np.asarray(image_points, dtype=np.float64), camera.K, None)
    if not ok:
        return Estimate(ok=False, reason="solvePnP failed", method="pinhole_pnp")
    pose = Pose.from_rvec(rvec.ravel(), tvec.ravel())
    return Estimate(ok=True, poses=(pose,), rms=0.0, method="pinhole_pnp")


pinhole_pnp.min_points = 4
