"""End-to-end scoring: every item × detector × estimator × point subset against the truth.

Items are a generated dataset (``<id>.json`` ground truth beside each sensor
image) or a folder of photographs with a camera file (K and OpenCV
distortion coefficients); detected corners are undistorted before
estimation. Without ground truth each row reports the reprojection error and
the agreement with the perspective estimate instead of the errors.

Subsets: ``all`` (every corner found), ``outer4`` (the four outer corners,
the paper's case) and ``three`` (top-left, top-right, bottom-right: Church's
method). The bound of each row is the CRLB of that item and subset at the
measured corner noise σ = corner RMS / √2 (per coordinate); it scales
linearly with σ, so it is computed once per item and subset.

Nothing untrusted is scored, and one bad item never stops a run: a truth
file that is not valid, an image that cannot be read or whose size differs
from its truth, and a detector or estimator that raises, returns the wrong
type or does not return in time each become failed rows (``ok`` false) with
a reason naming the file and what was expected and found. A row that is a
plugin's fault has a reason starting with :data:`PLUGIN_ERROR_PREFIX`.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import signal
import tempfile
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Executor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path, PurePath

import cv2
import numpy as np
from tqdm import tqdm

from checkerpose import Camera, Pose, Target
from checkerpose.detect import DETECTORS, Detection, get_detector
from checkerpose.estimate import ESTIMATORS, MIN_POINTS, Estimate, get_estimator
from checkerpose.eval.crlb import cramer_rao_bound
from checkerpose.eval.metrics import attitude_error_deg, translation_error_mm, translation_error_percent
from checkerpose.eval.dataset import configure_threads
from checkerpose.eval.parallel import in_supervised_worker, parallel_map, plugin_call, supervised_map
from checkerpose.io import atomic_path
from checkerpose.projection import project

__all__ = ["COLUMNS", "CORNER_COLUMNS", "Item", "find_items", "score_item", "run", "write_results", "SUBSETS",
           "PLUGIN_ERROR_PREFIX", "SkippedFilesWarning", "check_out_path", "corners_path", "matching_corners",
           "read_csv", "read_image", "is_plugin_error"]

SUBSETS = ("all", "outer4", "three")
EXACT_POINTS = {"church": 3, "church4": 4}
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".exr")

#: Reasons of rows that are a detector's or estimator's fault (it raised, returned the wrong type or
#: did not return in time) start with this, then the plugin's name and the message.
PLUGIN_ERROR_PREFIX = "plugin error: "

#: Keys every ground-truth JSON must hold (render/output.py writes these and more).
TRUTH_KEYS = ("K", "width", "height", "R", "t", "target", "corners", "image")
#: A truth JSON's ``schema`` (when it has one) starts with this; the versions this reader knows.
TRUTH_SCHEMA_PREFIX = "checkerpose.truth"
TRUTH_SCHEMAS = ("checkerpose.truth/1",)
#: The most inner corners a board may have (a 1001 × 1001 board): checked before any array is built.
MAX_CORNERS = 1_000_000
#: Files of a dataset folder that are not items.
RESERVED_FILES = ("manifest.json", "failures.json")
#: The truth corners must be the projections of the target at (R, t) through K to within this, pixels.
TRUTH_CONSISTENCY_PX = 1e-3
#: Numbers of OpenCV distortion coefficients (k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [τx τy]]]]).
DISTORTION_LENGTHS = (0, 4, 5, 8, 12, 14)

#: Result columns, in order (README, "Results"). ``run_id`` is shared with the corner file of the same run.
COLUMNS = (
    "item", "detector", "estimator", "subset", "n_points", "ok", "reason",
    "rot_err_deg", "trans_err_mm", "trans_err_percent", "reproj_rms_px", "agreement_deg",
    "corner_rms_px", "corner_sigma_px", "crlb_rot_deg", "detect_status",
    "true_rvec_x", "true_rvec_y", "true_rvec_z", "true_tx_mm", "true_ty_mm", "true_tz_mm",
    "tilt_deg", "distance_mm", "image", "run_id",
)

#: Columns of the per-corner residual file written beside the results (``<RESULTS>_corners.csv``).
CORNER_COLUMNS = ("item", "detector", "corner", "u_true", "v_true", "du", "dv", "run_id")

#: Columns read back as text by :func:`read_csv`.
TEXT_COLUMNS = ("item", "detector", "estimator", "subset", "reason", "image", "detect_status", "run_id")


class SkippedFilesWarning(UserWarning):
    """Files in a dataset folder that are not checkerpose items (no truth schema) were skipped."""


@dataclass(frozen=True)
class Item:
    """One image to score: its path, camera, target, distortion and (optionally) its truth.

    An item whose files could not be trusted has ``problem`` set (and possibly no camera or target):
    it is recorded as failed rows with that reason, never scored.
    """

    name: str
    image_path: str
    camera: Camera | None
    target: Target | None
    distortion: tuple[float, ...] = ()
    pose: Pose | None = None
    corners: np.ndarray | None = None  # exact projections (ground truth), (N, 2)
    problem: str = ""
    source: str = ""  # the file the camera (and size) came from: <id>.json or the camera file


class ItemError(ValueError):
    """A truth file that cannot be trusted; the message names the file and what was expected and found."""


class PluginError(Exception):
    """A detector or estimator that raised, returned the wrong type or did not return in time."""


class PluginTimeout(PluginError):
    """A detector or estimator that did not return in time."""


class CallTimeout(BaseException):
    """Raised in a call that overran its time limit.

    A BaseException, like KeyboardInterrupt, so that a plugin's ``except Exception`` cannot swallow it
    (a user plugin's worker process is killed if it swallows even this: see :func:`run`)."""


# --- reading items ------------------------------------------------------------------------------

def _kind(value: object) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean", int: "a number",
            float: "a number", type(None): "null"}.get(type(value), type(value).__name__)


def _read_json(path: Path) -> tuple[object, str]:
    """(document, "") or (None, what is wrong with the file)."""
    try:
        return json.loads(path.read_text(), parse_constant=_refuse_constant), ""
    except (json.JSONDecodeError, UnicodeDecodeError, ValueError) as error:
        return None, f"not valid JSON ({error})"
    except OSError as error:
        return None, f"cannot be read ({error.strerror or error})"


def _refuse_constant(name: str):
    raise ValueError(f"non-standard JSON constant {name}")


def _array(document: dict, key: str, shape: tuple[int | None, ...], where: str) -> np.ndarray:
    try:
        array = np.asarray(document[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise ItemError(f"{where}: expected {key} to be an array of numbers of shape "
                        f"{tuple('N' if s is None else s for s in shape)}, found {document[key]!r:.80}") from None
    if array.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, array.shape)):
        expected = tuple("N" if s is None else s for s in shape)
        raise ItemError(f"{where}: expected {key} of shape {expected}, found shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ItemError(f"{where}: expected finite numbers in {key}, found NaN or inf")
    return array


def _positive_int(document: dict, key: str, where: str) -> int:
    value = document[key]
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise ItemError(f"{where}: expected {key} to be a positive integer (pixels), found {value!r}")
    return value


def _target(value: object, where: str) -> Target:
    fields = ("squares_x", "squares_y", "square_mm", "margin_mm")
    if not isinstance(value, dict):
        raise ItemError(f"{where}: expected target to be an object with {list(fields)}, found {_kind(value)}")
    unknown = sorted(set(value) - set(fields))
    missing = [k for k in fields[:3] if k not in value]
    if unknown or missing:
        raise ItemError(f"{where}: expected target keys {list(fields)} (margin_mm optional), found "
                        + (f"unknown {unknown}" if unknown else "") + (" and " if unknown and missing else "")
                        + (f"missing {missing}" if missing else ""))
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value.values()):
        raise ItemError(f"{where}: expected numbers in target, found {value!r}")
    try:
        target = Target(**value)
    except ValueError as error:
        raise ItemError(f"{where}: target: {error}") from None
    _check_board_size(target, where)
    return target


def _check_board_size(target: Target, where: str) -> None:
    """:class:`ItemError` for a board of more than :data:`MAX_CORNERS` inner corners (before any array)."""
    cols, rows = target.pattern
    if cols * rows > MAX_CORNERS:
        raise ItemError(f"{where}: expected a board of at most {MAX_CORNERS} inner corners, found "
                        f"{target.squares_x}×{target.squares_y} squares ({cols * rows} inner corners)")


def _inside(folder: Path, relative: object, where: str) -> Path:
    """``folder / relative``, refusing a path that leaves ``folder`` (absolute, ``..``, a symlink out)."""
    if not isinstance(relative, str) or not relative:
        raise ItemError(f"{where}: expected image to be a file name, found {relative!r}")
    pure = PurePath(relative)
    path = folder / relative
    leaves = pure.is_absolute() or pure.drive or ".." in pure.parts
    if not leaves:
        try:
            path.resolve().relative_to(folder.resolve())
        except ValueError:
            leaves = True
    if leaves:
        raise ItemError(f"{where}: image {relative!r} leaves the dataset folder; expected a file inside {folder}")
    return path


def _truth_item(folder: Path, truth_path: Path, document: object, problem: str) -> Item:
    """The item of one truth JSON; :class:`ItemError` names the file and what is wrong."""
    where = truth_path.name
    if problem:
        raise ItemError(f"{where}: {problem}")
    if not isinstance(document, dict):
        raise ItemError(f"{where}: expected a JSON object (the ground truth), found {_kind(document)}")
    missing = [key for key in TRUTH_KEYS if key not in document]
    if missing:
        raise ItemError(f"{where}: expected the ground-truth keys {list(TRUTH_KEYS)}, missing {missing}")
    schema = document.get("schema")
    if schema is not None and schema not in TRUTH_SCHEMAS:
        raise ItemError(f"{where}: expected schema {' or '.join(TRUTH_SCHEMAS)} (a truth file this version of "
                        f"checkerpose can read), found {schema!r}")
    width, height = _positive_int(document, "width", where), _positive_int(document, "height", where)
    K = _array(document, "K", (3, 3), where)
    try:
        camera = _camera_from_K(K, width, height)
    except ValueError as error:
        raise ItemError(f"{where}: K: {error}") from None
    target = _target(document["target"], where)
    R, t = _array(document, "R", (3, 3), where), _array(document, "t", (3,), where)
    try:
        pose = Pose(R, t)
    except ValueError as error:
        raise ItemError(f"{where}: R is not a rotation: {error}") from None
    cols, rows = target.pattern
    n_corners = cols * rows
    corners = _array(document, "corners", (None, 2), where)
    if len(corners) != n_corners:
        raise ItemError(f"{where}: expected {n_corners} corners (the inner corners of a {target.squares_x}×"
                        f"{target.squares_y} board), found {len(corners)}")
    try:
        exact = project(target.corners(), pose, camera)
    except ValueError as error:
        raise ItemError(f"{where}: the target at R, t cannot be projected: {error}") from None
    deviation = float(np.max(np.abs(exact - corners)))
    if deviation > TRUTH_CONSISTENCY_PX:
        raise ItemError(f"{where}: expected corners to be the target's corners projected at R, t through K, "
                        f"found them up to {deviation:.3g} px away")
    image_path = _inside(folder, document["image"], where)
    return Item(truth_path.stem, str(image_path), camera, target, pose=pose, corners=corners, source=where)


def _camera_from_K(K, width: int, height: int) -> Camera:
    """The camera of a pinhole K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (fx, fy > 0, finite); a
    ValueError says what was found otherwise (skew, a projective bottom row, …)."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"expected K of shape (3, 3), found {K.shape}")
    fx, fy = K[0, 0], K[1, 1]
    form_ok = (np.all(np.isfinite(K)) and fx > 0 and fy > 0 and K[0, 1] == 0 and K[1, 0] == 0
               and K[2, 0] == 0 and K[2, 1] == 0 and K[2, 2] == 1)
    if not form_ok:
        raise ValueError(f"expected K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, found "
                         f"{[[float(f'{v:.6g}') for v in row] for row in K.tolist()]}")
    return Camera(fx, fy, K[0, 2], K[1, 2], width, height)


def _manifest(folder: Path) -> tuple[set[str], dict]:
    """Item ids a checkerpose manifest lists, and the reasons in failures.json (empty if none)."""
    document, _ = _read_json(folder / "manifest.json")
    if not (isinstance(document, dict) and str(document.get("schema", "")).startswith("checkerpose.dataset")):
        return set(), {}
    listed = {i for i in document.get("items", []) if isinstance(i, str)}
    failures, _ = _read_json(folder / "failures.json")
    return listed, failures if isinstance(failures, dict) else {}


def _is_item(folder: Path, stem: str, document: object, listed: set[str]) -> bool:
    """Whether ``<stem>.json`` is meant as a checkerpose item (then a broken one is a failed row):
    the manifest lists it, or its schema is checkerpose's truth, or its image is beside it, or it holds
    the truth's K and corners (datasets written before the schema key)."""
    if stem in listed:
        return True
    schema = document.get("schema") if isinstance(document, dict) else None
    if schema is not None:
        return isinstance(schema, str) and schema.startswith(TRUTH_SCHEMA_PREFIX)
    if any((folder / name).exists() for name in (f"{stem}.png", f"{stem}.exr", f"{stem}_sensor.exr")):
        return True
    return isinstance(document, dict) and {"K", "corners"} <= set(document)


def _dataset_items(folder: Path) -> list[Item]:
    listed, failures = _manifest(folder)
    items, skipped = [], []
    for truth_path in sorted(folder.glob("[!.]*.json")):
        if truth_path.name in RESERVED_FILES or not truth_path.is_file():
            continue
        document, problem = _read_json(truth_path)
        if not _is_item(folder, truth_path.stem, document, listed):
            skipped.append(truth_path.name)
            continue
        try:
            items.append(_truth_item(folder, truth_path, document, problem))
        except ItemError as error:
            items.append(Item(truth_path.stem, "", None, None, problem=str(error), source=truth_path.name))
    present = {item.name for item in items}
    for stem in sorted(listed - present):
        why = failures.get(stem)
        items.append(Item(stem, "", None, None, source="manifest.json", problem=(
            f"{stem}.json: listed in manifest.json but missing"
            + (f" (not rendered: {why})" if why else " (an interrupted or incomplete generate?)"))))
    if skipped:
        warnings.warn(f"skipped {len(skipped)} file(s) in {folder} that are not checkerpose items (no truth "
                      f"schema, not in the manifest, no image beside them): {', '.join(skipped)}",
                      SkippedFilesWarning, stacklevel=3)
    if not items:
        raise ValueError(f"no items in {folder}: expected <id>.json ground-truth files "
                         "(from checkerpose generate), or pass --camera for photographs")
    return sorted(items, key=lambda item: item.name)


def _photo_camera(camera_file: Path, target: Target | None) -> tuple[Camera, tuple[float, ...], Target]:
    """Camera, distortion and board of a camera file; a usage error (ValueError) names the file and key."""
    where = f"the camera file {camera_file}"
    spec, problem = _read_json(camera_file)
    if problem:
        raise ValueError(f"{where}: {problem}")
    if not isinstance(spec, dict):
        raise ValueError(f"{where}: expected a JSON object with K, width, height (dist, target), found {_kind(spec)}")
    for key in ("K", "width", "height"):
        if key not in spec:
            raise ValueError(f"expected key {key!r} in {where}, found {sorted(spec)}")
    try:
        width, height = _positive_int(spec, "width", where), _positive_int(spec, "height", where)
        camera = _camera_from_K(_array(spec, "K", (3, 3), where), width, height)
        distortion = ()
        if spec.get("dist") is not None:
            try:
                dist = np.ravel(np.asarray(spec["dist"], dtype=np.float64))
            except (TypeError, ValueError):
                raise ValueError(f"{where}: expected dist to be a list of numbers, found {spec['dist']!r:.80}") from None
            if not np.all(np.isfinite(dist)):
                raise ValueError(f"{where}: expected finite numbers in dist, found NaN or inf")
            if len(dist) not in DISTORTION_LENGTHS:
                raise ValueError(f"{where}: expected dist to hold 4, 5, 8, 12 or 14 OpenCV distortion coefficients "
                                 f"(k1 k2 p1 p2 [k3 …]), found {len(dist)}")
            distortion = tuple(float(d) for d in dist) if np.any(dist) else ()
        if target is None:
            if "target" not in spec:
                raise ValueError("expected the board: pass --target or put 'target' in the camera file")
            target = _target(spec["target"], where)
    except ItemError as error:
        raise ValueError(str(error)) from None
    except ValueError as error:
        if str(error).startswith(where) or "--target" in str(error):
            raise
        raise ValueError(f"{where}: {error}") from None
    return camera, distortion, target


def find_items(folder: Path | str, camera_file: Path | str | None = None,
               target: Target | None = None) -> list[Item]:
    """The items of a dataset folder (truth JSONs), or of a folder of photographs with a camera file.

    In a dataset folder, a ``<id>.json`` is an item when the checkerpose manifest lists it, its
    ``schema`` is checkerpose's truth, its image (``<id>.png``, ``<id>_sensor.exr``) or radiance
    (``<id>.exr``) is beside it, or it holds the truth's ``K`` and ``corners``. An item whose truth
    cannot be trusted (not JSON, missing keys, wrong corner count, R not a rotation, an image path
    leaving the folder, …) is returned with its ``problem`` set; other JSON files are skipped with
    one :class:`SkippedFilesWarning`.

    Raises
    ------
    ValueError
        Not a folder, no items, or an unusable camera file (a usage error: it applies to every image).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"expected a folder of items, found {str(folder)!r} (not a folder)")
    if camera_file is None:
        return _dataset_items(folder)
    if target is not None:
        _check_board_size(target, "--target")
    camera, distortion, target = _photo_camera(Path(camera_file), target)
    items = [Item(path.stem, str(path), camera, target, distortion, source=Path(camera_file).name)
             for path in sorted(folder.iterdir())
             if path.suffix.lower() in IMAGE_SUFFIXES and not path.name.startswith(".") and path.is_file()]
    if not items:
        raise ValueError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {folder}")
    return items


def _read_exr(path: Path) -> np.ndarray:
    """The grey channel of an EXR (``Y``, the only channel, or the mean of R, G, B), float."""
    import OpenEXR  # the bundled OpenCV is built without OpenEXR

    try:
        with OpenEXR.File(str(path)) as exr:
            channels = {name: np.array(channel.pixels) for name, channel in exr.channels().items()}
    except (RuntimeError, OSError) as error:
        raise ValueError(f"cannot read image {path.name} (missing, truncated or not an EXR: {error})") from None
    if "Y" in channels:
        return channels["Y"]
    if len(channels) == 1:
        return next(iter(channels.values()))
    for name in ("RGB", "RGBA"):
        if name in channels and channels[name].ndim == 3:
            return channels[name][..., :3].mean(axis=2)
    raise ValueError(f"cannot read image {path.name}: expected a Y (grey) or RGB channel, found {sorted(channels)}")


def read_image(path: Path | str) -> np.ndarray:
    """A grey image, shape (H, W): 8/16-bit as stored (OpenCV), float for EXR (OpenEXR).

    Raises
    ------
    ValueError
        A missing, truncated or unreadable file, or an image with NaN or inf pixels.
    """
    path = Path(path)
    if path.suffix.lower() == ".exr":
        image = _read_exr(path)
    else:
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None
        if image is None:
            raise ValueError(f"cannot read image {path.name} (missing, truncated or not an image)")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    elif image.ndim == 3 and image.shape[2] in (3, 4):
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY) \
            if path.suffix.lower() != ".exr" else image[..., :3].mean(axis=2)
    if image.ndim != 2:
        raise ValueError(f"cannot read image {path.name}: expected a grey or colour image, found shape {image.shape}")
    if image.dtype.kind == "f" and not np.all(np.isfinite(image)):
        raise ValueError(f"image {path.name} has NaN or inf pixels")
    return image


# --- calling plugins ----------------------------------------------------------------------------

def _raise_timeout(signum, frame):
    raise CallTimeout()


def call_with_timeout(function: Callable, args: tuple, timeout_s: float | None):
    """``function(*args)``, raising :class:`CallTimeout` if it does not return within ``timeout_s`` seconds.

    In a process's main thread (in-process runs, the local pool's spawned workers) a SIGALRM timer
    interrupts the call: Python code stops at once, a long C call when it next returns to Python.
    Elsewhere (dask runs tasks in worker threads, where signals cannot be set) the call runs in a
    helper thread that is abandoned when it overruns: the caller goes on, the stuck call keeps its
    (daemon) thread until it ends or the worker exits.
    """
    if timeout_s is None:
        return function(*args)
    if threading.current_thread() is threading.main_thread() and hasattr(signal, "setitimer"):
        previous = signal.signal(signal.SIGALRM, _raise_timeout)
        start = time.monotonic()
        outer_delay, outer_interval = signal.setitimer(signal.ITIMER_REAL, timeout_s)
        try:
            return function(*args)
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)
            if outer_delay > 0:  # someone else's timer was running: give it back what is left of it
                left = max(outer_delay - (time.monotonic() - start), 1e-6)
                signal.setitimer(signal.ITIMER_REAL, left, outer_interval)
    outcome: dict = {}

    def target():
        try:
            outcome["value"] = function(*args)
        except BaseException as error:  # handed to the caller below
            outcome["error"] = error

    helper = threading.Thread(target=target, name="checkerpose-plugin-call", daemon=True)
    helper.start()
    helper.join(timeout_s)
    if helper.is_alive():
        raise CallTimeout()
    if "error" in outcome:
        raise outcome["error"]
    return outcome["value"]


def _name(plugin: str | Callable) -> str:
    if isinstance(plugin, str):
        return plugin
    return f"{getattr(plugin, '__module__', '?')}:{getattr(plugin, '__qualname__', repr(plugin))}"


def is_plugin_error(reason: str | None) -> bool:
    """Whether a row's reason says a detector or estimator was at fault."""
    return bool(reason) and reason.startswith(PLUGIN_ERROR_PREFIX)


def _call_plugin(name: str, function: Callable, args: tuple, timeout_s: float | None, builtin: bool):
    """Call a detector or estimator; :class:`PluginError` if it raised or overran.

    A ``ValueError`` from a built-in method is its documented refusal of an input (degenerate
    corners, an image too small) and is passed on; from a user's plugin it is the plugin's fault.
    """
    # a KeyboardInterrupt in a supervised worker (which ignores SIGINT) is the plugin's own doing
    caught = (Exception, SystemExit, KeyboardInterrupt) if in_supervised_worker() else (Exception, SystemExit)
    try:
        with plugin_call(name, timeout_s):
            return call_with_timeout(function, args, timeout_s)
    except CallTimeout:
        raise PluginTimeout(f"{PLUGIN_ERROR_PREFIX}{name} did not return within {timeout_s:g} s") from None
    except ValueError as error:
        if builtin:
            raise
        raise PluginError(f"{PLUGIN_ERROR_PREFIX}{name} raised ValueError: {error}") from None
    except caught as error:
        raise PluginError(f"{PLUGIN_ERROR_PREFIX}{name} raised {type(error).__name__}: {error}") from None


def _check_detection(name: str, detection: object, target: Target) -> Detection:
    n = target.pattern[0] * target.pattern[1]  # the inner corners, without building them
    problem = ""
    if not isinstance(detection, Detection):
        problem = f"returned {type(detection).__name__}, expected a checkerpose.detect.Detection"
    else:
        corners, found = np.asarray(detection.corners), np.asarray(detection.found)
        if corners.shape != (n, 2) or not np.issubdtype(corners.dtype, np.number):
            problem = (f"returned corners of shape {corners.shape}, expected ({n}, 2) for a "
                       f"{target.squares_x}×{target.squares_y} board")
        elif corners.dtype.kind not in "iuf":
            problem = f"returned corners of dtype {corners.dtype}, expected real numbers (pixels)"
        elif found.shape != (n,) or found.dtype != np.bool_:
            problem = f"returned found of shape {found.shape} ({found.dtype}), expected ({n},) booleans"
        elif not np.all(np.isfinite(corners[found])):
            problem = "returned NaN or inf for corners marked found"
        elif detection.status == "ok" and not found.all():
            problem = f"returned status ok with {int(n - found.sum())} corners not found"
    if problem:
        raise PluginError(f"{PLUGIN_ERROR_PREFIX}{name} {problem}")
    return detection


def _check_estimate(name: str, estimate: object) -> Estimate:
    problem = ""
    if not isinstance(estimate, Estimate):
        problem = f"returned {type(estimate).__name__}, expected a checkerpose.estimate.Estimate"
    elif not isinstance(estimate.ok, (bool, np.bool_)):
        problem = f"returned ok={estimate.ok!r} ({type(estimate.ok).__name__}), expected True or False"
    elif not isinstance(estimate.reason, str):
        problem = f"returned reason={estimate.reason!r:.80} ({type(estimate.reason).__name__}), expected a string"
    elif estimate.ok:
        poses = estimate.poses
        rms = estimate.rms
        if not isinstance(poses, (tuple, list)) or not poses or not all(isinstance(p, Pose) for p in poses):
            problem = "returned ok=True without a pose (expected poses=(Pose(R, t), …))"
        elif rms is not None and (isinstance(rms, bool) or not isinstance(rms, (int, float, np.floating))
                                  or not math.isfinite(rms) or rms < 0):
            problem = f"returned rms={rms!r}, expected a finite non-negative number of pixels or None"
    if problem:
        raise PluginError(f"{PLUGIN_ERROR_PREFIX}{name} {problem}")
    return estimate


# --- scoring ------------------------------------------------------------------------------------

def subset_indices(target: Target, subset: str) -> np.ndarray:
    outer = target.outer_corner_indices()
    if subset == "all":
        return np.arange(len(target.corners()))
    if subset == "outer4":
        return outer
    if subset == "three":
        return outer[:3]
    raise ValueError(f"expected a subset in {SUBSETS}, found {subset!r}")


def _applicable(name: str, n: int) -> bool:
    if name in EXACT_POINTS:
        return EXACT_POINTS[name] == n
    return MIN_POINTS.get(name, 3) <= n


def _pose_columns(pose: Pose | None) -> dict:
    if pose is None:
        return {k: None for k in ("true_rvec_x", "true_rvec_y", "true_rvec_z", "true_tx_mm", "true_ty_mm",
                                  "true_tz_mm", "tilt_deg", "distance_mm")}
    rvec = pose.rvec
    tilt = math.degrees(math.acos(min(1.0, abs(float(pose.R[2, 2])))))
    return {"true_rvec_x": rvec[0], "true_rvec_y": rvec[1], "true_rvec_z": rvec[2],
            "true_tx_mm": pose.t[0], "true_ty_mm": pose.t[1], "true_tz_mm": pose.t[2],
            "tilt_deg": tilt, "distance_mm": float(np.linalg.norm(pose.t))}


def _check_timeout(call_timeout_s: float | None) -> None:
    if call_timeout_s is not None and (isinstance(call_timeout_s, bool) or not isinstance(call_timeout_s, (int, float))
                                       or not 0 < call_timeout_s < math.inf):
        raise ValueError(f"expected call_timeout_s to be a positive number of seconds or None, found {call_timeout_s!r}")


def score_item(item: Item, detectors: Iterable[str], estimators: Iterable[str], threads: int = 1,
               with_corners: bool = False, *, call_timeout_s: float | None = None
               ) -> list[dict] | tuple[list[dict], list[dict]]:
    """Every detector × subset × estimator row of one item (a worker task).

    With ``with_corners`` also the per-corner detection residuals (:data:`CORNER_COLUMNS`). Never
    raises for a bad item or a broken plugin: those are failed rows with their reason. A detector or
    estimator call that does not return within ``call_timeout_s`` seconds is a plugin error (and that
    plugin is not called again for this item).
    """
    _check_timeout(call_timeout_s)
    rows, corner_rows = _score_item(item, [_name(d) for d in detectors], [_name(e) for e in estimators],
                                    threads, call_timeout_s)
    return (rows, corner_rows) if with_corners else rows


def _failed(base: dict, detector: str, reason: str, **columns) -> dict:
    return dict(base, detector=detector, estimator=columns.pop("estimator", ""), subset=columns.pop("subset", ""),
                n_points=columns.pop("n_points", 0), ok=False, reason=reason, **columns)


def _finish(rows: list[dict]) -> list[dict]:
    return [{column: (" ".join(row["reason"].split()) if column == "reason" and row.get("reason") else row.get(column))
             for column in COLUMNS} for row in rows]


def _score_item(item: Item, detectors: list[str], estimators: list[str], threads: int,
                call_timeout_s: float | None, broken: dict[str, str] | None = None) -> tuple[list[dict], list[dict]]:
    """``broken``: plugins not to call on this item (they ended or hung their worker process), with the
    reason of their rows."""
    configure_threads(threads)
    base = {"item": item.name, "image": Path(item.image_path).name if item.image_path else None,
            **_pose_columns(item.pose)}
    if item.problem:
        return _finish([_failed(base, d, item.problem) for d in detectors]), []
    try:
        image = read_image(item.image_path)
    except ValueError as error:
        return _finish([_failed(base, d, str(error)) for d in detectors]), []
    if image.shape != (item.camera.height, item.camera.width):
        reason = (f"size mismatch: {Path(item.image_path).name} is {image.shape[1]}×{image.shape[0]} px, expected "
                  f"{item.camera.width}×{item.camera.height} px (from {item.source or 'the camera'})")
        return _finish([_failed(base, d, reason) for d in detectors]), []
    rows: list[dict] = []
    corner_rows: list[dict] = []
    unit_bounds: dict[str, float] = {}  # CRLB mean attitude error at σ = 1 px, per subset
    hung: dict[str, str] = dict(broken or {})  # plugin → the reason of its rows: not called (again) on this item
    for detector_name in detectors:
        mine: list[dict] = []
        mine_corners: list[dict] = []
        try:
            _score_detector(item, image, detector_name, estimators, base, call_timeout_s, unit_bounds, hung,
                            mine, mine_corners)
        except Exception as error:  # a checkerpose bug must not stop the run: a recorded failure
            mine = [_failed(base, detector_name, f"internal error scoring {item.name} with {detector_name}: "
                                                 f"{type(error).__name__}: {error}")]
            mine_corners = []
        rows.extend(mine)
        corner_rows.extend(mine_corners)
    return _finish(rows), corner_rows


def _not_again(reason: str, name: str) -> str:
    return f"{PLUGIN_ERROR_PREFIX}{name} not called again on this item: {reason.removeprefix(PLUGIN_ERROR_PREFIX)}"


def _behind(obj: np.ndarray, pose: Pose) -> int:
    """How many target points ``obj`` (N, 3) lie on or behind the camera's image plane (z ≤ 0) at ``pose``."""
    return int(np.sum(pose.apply(obj)[:, 2] <= 0))


def _reprojection_rms(obj: np.ndarray, img: np.ndarray, pose: Pose, camera: Camera) -> float:
    """``sqrt(Σ‖π(R X_i + t) − u_i‖² / N)``, pixels (eqs. 1–2): run's own figure, whatever the estimator says."""
    return float(np.sqrt(np.mean(np.sum((project(obj, pose, camera) - img) ** 2, axis=1))))


def _score_detector(item: Item, image: np.ndarray, detector_name: str, estimators: list[str], base: dict,
                    call_timeout_s: float | None, unit_bounds: dict, hung: dict, rows: list, corner_rows: list) -> None:
    """Rows (and corner residuals) of one detector on one item, appended to ``rows`` and ``corner_rows``."""
    if detector_name in hung:
        rows.append(_failed(base, detector_name, hung[detector_name]))
        return
    try:
        # each detector its own copy: one that writes into the image cannot change what the next one sees
        detection = _call_plugin(detector_name, get_detector(detector_name), (image.copy(), item.target),
                                 call_timeout_s, DETECTORS.get(detector_name) is not None)
        detection = _check_detection(detector_name, detection, item.target)
    except PluginError as error:
        if isinstance(error, PluginTimeout):
            hung[detector_name] = _not_again(str(error), detector_name)
        rows.append(_failed(base, detector_name, str(error)))
        return
    except ValueError as error:  # a built-in detector refusing the image
        rows.append(_failed(base, detector_name, f"{detector_name}: {error}"))
        return
    corners = np.asarray(detection.corners, dtype=np.float64)
    found = np.asarray(detection.found)
    if item.distortion and found.any():
        undistorted = cv2.undistortPoints(corners[found].reshape(-1, 1, 2), item.camera.K,
                                          np.array(item.distortion), P=item.camera.K).reshape(-1, 2)
        corners = corners.copy()
        corners[found] = undistorted
    corner_rms = sigma = None
    if item.corners is not None and found.any():
        errors = corners[found] - item.corners[found]
        corner_rms = float(np.sqrt(np.mean(np.sum(errors**2, axis=1))))
        sigma = corner_rms / math.sqrt(2.0)
        for k in np.flatnonzero(found):
            corner_rows.append({"item": item.name, "detector": detector_name, "corner": int(k),
                                "u_true": float(item.corners[k, 0]), "v_true": float(item.corners[k, 1]),
                                "du": float(corners[k, 0] - item.corners[k, 0]),
                                "dv": float(corners[k, 1] - item.corners[k, 1])})
    detector_row = dict(base, detector=detector_name, detect_status=detection.status,
                        corner_rms_px=corner_rms, corner_sigma_px=sigma)
    if detection.status == "not_found" or not found.any():
        rows.append(dict(detector_row, estimator="", subset="", n_points=0, ok=False,
                         reason=detection.reason or f"{detector_name}: board not found"))
        return
    object_points = item.target.corners()
    for subset in SUBSETS:
        index = subset_indices(item.target, subset)
        index = index[found[index]]
        if subset != "all" and len(index) < len(subset_indices(item.target, subset)):
            rows.append(dict(detector_row, estimator="", subset=subset, n_points=len(index), ok=False,
                             reason=f"subset {subset} incomplete: corners not found"))
            continue
        obj, img = object_points[index], corners[index]
        crlb = None
        if item.pose is not None and sigma:
            if subset not in unit_bounds:
                unit_bounds[subset] = cramer_rao_bound(obj, item.pose, item.camera, 1.0,
                                                       samples=50_000).mean_attitude_error_deg
            crlb = unit_bounds[subset] * sigma
        subset_rows: list[dict] = []
        estimates: dict[str, Pose] = {}  # the scored pose of each estimator that succeeded
        for name in estimators:
            if not _applicable(name, len(index)):
                continue
            row = dict(detector_row, estimator=name, subset=subset, n_points=len(index), crlb_rot_deg=crlb)
            if name in hung:
                subset_rows.append(dict(row, ok=False, reason=hung[name]))
                continue
            try:
                estimate = _call_plugin(name, get_estimator(name), (obj, img, item.camera), call_timeout_s,
                                        ESTIMATORS.get(name) is not None)
                estimate = _check_estimate(name, estimate)
            except PluginError as error:
                if isinstance(error, PluginTimeout):
                    hung[name] = _not_again(str(error), name)
                subset_rows.append(dict(row, ok=False, reason=str(error)))
                continue
            except ValueError as error:  # a built-in estimator refusing its input, e.g. degenerate corners
                subset_rows.append(dict(row, ok=False, reason=str(error)))
                continue
            row.update(ok=bool(estimate.ok), reason=estimate.reason or ("" if estimate.ok else f"{name} failed (no reason)"))
            if estimate.ok:
                # three points: up to four exact fits, none preferred; any in front of the camera may be scored
                candidates = [p for p in estimate.poses if not _behind(obj, p)] if subset == "three" \
                    else estimate.poses[:1]
                if not candidates or _behind(obj, candidates[0]):
                    behind = _behind(obj, estimate.poses[0])
                    subset_rows.append(dict(row, ok=False, reason=(
                        f"{name}'s pose puts {behind} of {len(obj)} target points behind the camera (z ≤ 0): "
                        "not a solution, not scored")))
                    continue
                pose = candidates[0]
                if subset == "three" and item.pose is not None:  # the candidate nearest the truth
                    pose = min(candidates, key=lambda p: attitude_error_deg(item.pose.R, p.R))
                row["reproj_rms_px"] = _reprojection_rms(obj, img, pose, item.camera)
                row["_pose"] = pose
                estimates[name] = pose
                if item.pose is not None:
                    row["rot_err_deg"] = float(attitude_error_deg(item.pose.R, pose.R))
                    row["trans_err_mm"] = float(translation_error_mm(item.pose.t, pose.t))
                    row["trans_err_percent"] = float(translation_error_percent(item.pose.t, pose.t))
            subset_rows.append(row)
        reference = estimates.get("perspective")
        for row in subset_rows:
            pose = row.pop("_pose", None)
            if pose is not None and reference is not None:
                row["agreement_deg"] = float(attitude_error_deg(reference.R, pose.R))
        rows.extend(subset_rows)


def _score_task(item: Item, detectors: list[str], estimators: list[str], call_timeout_s: float | None,
                broken: dict[str, str], threads: int):
    try:
        return _score_item(item, detectors, estimators, threads, call_timeout_s, broken)
    except Exception as error:  # e.g. a thread setting failing in a worker: the item fails, the run goes on
        return _internal_failure(item, detectors, f"{type(error).__name__}: {error}")


def _internal_failure(item: Item, detectors: list[str], why: str) -> tuple[list[dict], list[dict]]:
    base = {"item": item.name, "image": Path(item.image_path).name if item.image_path else None}
    return _finish([_failed(base, d, f"internal error scoring {item.name}: {why}") for d in detectors]), []


def _on_worker_death(task: tuple, plugin: str | None, why: str) -> tuple:
    """A supervised worker died or hung on ``task``: score the item again without that plugin (its rows
    carry the reason), or — if it died outside any plugin call — fail the item."""
    item, detectors, estimators, call_timeout_s, broken = task
    if plugin is None or plugin in broken:
        return "result", _internal_failure(item, detectors, f"its worker process failed outside any detector or "
                                                            f"estimator call: it {why}")
    reason = f"{PLUGIN_ERROR_PREFIX}{plugin} {why} while scoring {item.name}"
    return "task", (item, detectors, estimators, call_timeout_s, {**broken, plugin: reason})


def is_builtin(name: str) -> bool:
    """Whether ``name`` is a built-in detector or estimator (run in this process); else a user's plugin."""
    return DETECTORS.get(name) is not None or ESTIMATORS.get(name) is not None


def _sort_key(row: dict) -> tuple:
    return (row["item"], row["detector"], row["subset"] or "", row["estimator"] or "")


def run(items: list[Item], detectors: Iterable[str] = tuple(DETECTORS), estimators: Iterable[str] = tuple(ESTIMATORS),
        *, workers: int = 1, executor: Executor | None = None, progress: bool = False,
        corners: list[dict] | None = None, call_timeout_s: float | None = None) -> list[dict]:
    """Score every item; rows sorted by item, detector, subset, estimator.

    If ``corners`` is a list, it is extended with the per-corner detection residuals. Bad items and
    broken plugins are failed rows (see :func:`score_item`); ``call_timeout_s`` bounds each detector
    and estimator call.

    When a user's plugin (not a built-in) is named and no executor is given, every item is scored in a
    supervised child process (``workers`` of them; the first costs a few seconds to start): a plugin
    that ends its process (``os._exit``, a segfault) or does not return within ``call_timeout_s`` plus
    :data:`~checkerpose.eval.parallel.KILL_GRACE_S` (its process is killed, even if it catches
    :class:`CallTimeout`) is a plugin error on that item, whose rows of the other methods are scored
    again in a fresh process; the run goes on.

    Raises
    ------
    ValueError
        An unknown detector or estimator name, or a bad ``call_timeout_s`` (usage errors).
    """
    _check_timeout(call_timeout_s)
    detectors = [_name(d) for d in detectors]
    estimators = [_name(e) for e in estimators]
    for name in detectors:
        get_detector(name)
    for name in estimators:
        get_estimator(name)
    rows: list[dict] = []
    tasks = [(item, detectors, estimators, call_timeout_s, {}) for item in items]
    supervised = executor is None and not all(is_builtin(name) for name in detectors + estimators)
    results = supervised_map(_score_task, tasks, workers, _on_worker_death) if supervised \
        else parallel_map(_score_task, tasks, workers, executor)
    with tqdm(total=len(items), desc="run", unit="image", disable=not progress) as bar:
        try:
            for item_rows, item_corners in results:
                rows.extend(item_rows)
                if corners is not None:
                    corners.extend(item_corners)
                bar.update(1)
        except BrokenProcessPool as error:
            raise ValueError(f"a worker process died while scoring ({error}): a detector or estimator may have "
                             "crashed the interpreter; rerun with --workers 1 to see which item") from error
    if corners is not None:
        corners.sort(key=lambda c: (c["item"], c["detector"], c["corner"]))
    return sorted(rows, key=_sort_key)


# --- writing and reading results ----------------------------------------------------------------

def _cell(value) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return ""
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return str(value)


def corners_path(results_path: Path | str) -> Path:
    """Where the per-corner residuals of ``RESULTS.csv|parquet`` go: ``RESULTS_corners.csv``."""
    results_path = Path(results_path)
    return results_path.with_name(f"{results_path.stem}_corners.csv")


def check_out_path(path: Path | str, force: bool = False) -> Path:
    """Validate a results path before any work: ``.csv`` or ``.parquet`` (with pyarrow), in an existing
    writable folder, and neither it nor its ``_corners.csv`` existing unless ``force``.

    Raises
    ------
    ValueError
        A wrong suffix, a missing or unwritable folder, a folder in the way, or no pyarrow for Parquet.
    FileExistsError
        The results or the corner file exists and ``force`` is false.
    """
    path = Path(path)
    if path.suffix not in (".csv", ".parquet"):
        raise ValueError(f"expected RESULTS.csv or RESULTS.parquet, found {path.name!r}")
    if path.suffix == ".parquet":
        try:
            import pyarrow.parquet  # noqa: F401
        except ImportError:
            raise ValueError("Parquet output needs pyarrow: pip install 'checkerpose[parquet]' (or write .csv)") from None
    parent = path.parent
    if not parent.is_dir():
        raise ValueError(f"cannot write {path}: the folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"cannot write {path}: the folder {parent} is not writable")
    try:  # access() can say yes where writing fails (/proc, a read-only mount, ACLs): try it
        with tempfile.NamedTemporaryFile(dir=parent, prefix=f".{path.name}.", suffix=".probe"):
            pass
    except OSError as error:
        raise ValueError(f"cannot write {path}: a file cannot be created in the folder {parent} "
                         f"({error.strerror or error})") from None
    targets = (path, corners_path(path))
    for target in targets:
        if target.is_dir():
            raise ValueError(f"cannot write {target}: it is a folder")
    existing = [str(t) for t in targets if t.exists() or t.is_symlink()]
    if existing and not force:
        raise FileExistsError(f"{' and '.join(existing)} exist(s); pass --force to overwrite "
                              f"(it replaces {path.name} and {corners_path(path).name}, nothing else)")
    return path


def _table_lines(columns: tuple[str, ...], rows: list[dict]) -> Iterator[list[str]]:
    yield list(columns)
    for row in rows:
        yield [_cell(row.get(c)) for c in columns]


def _write_csv_to(temporary: Path, columns: tuple[str, ...], rows: list[dict]) -> None:
    with open(temporary, "w", newline="") as stream:
        csv.writer(stream).writerows(_table_lines(columns, rows))


def _run_id(rows: list[dict], corner_rows: list[dict]) -> str:
    """16 hex digits of the SHA-256 of the run's rows and corner rows (without the id): the results and
    corner files of one run carry the same id, files of different outputs different ones."""
    digest = hashlib.sha256()
    for columns, table in ((COLUMNS[:-1], rows), (CORNER_COLUMNS[:-1], corner_rows)):
        buffer = io.StringIO()
        csv.writer(buffer).writerows(_table_lines(columns, table))
        digest.update(buffer.getvalue().encode())
    return digest.hexdigest()[:16]


def write_results(rows: list[dict], path: Path | str, force: bool = False,
                  corner_rows: list[dict] | None = None) -> str:
    """CSV or Parquet (``.parquet``, needs pyarrow), written atomically; empty cells are missing values.

    With ``corner_rows`` (a list, possibly empty) also ``<RESULTS>_corners.csv``: both files are written
    to temporary names and renamed together, and both carry the same ``run_id`` (the reader of one
    checks the other's). Returns the run id ("" without ``corner_rows``: the rows' own ids are kept).

    Raises
    ------
    ValueError, FileExistsError
        See :func:`check_out_path`; nothing is written then.
    """
    path = check_out_path(path, force)
    run_id = ""
    if corner_rows is not None:
        run_id = _run_id(rows, corner_rows)
        rows = [dict(row, run_id=run_id) for row in rows]
        corner_rows = [dict(row, run_id=run_id) for row in corner_rows]
    with atomic_path(path, force=True) as temporary:
        if corner_rows is None:
            _write_table(temporary, rows)
        else:
            with atomic_path(corners_path(path), force=True) as corner_temporary:
                _write_table(temporary, rows)
                _write_csv_to(corner_temporary, CORNER_COLUMNS, corner_rows)
            # the corner file is in place; the results follow as the context closes
    return run_id


def _write_table(temporary: Path, rows: list[dict]) -> None:
    if temporary.suffix == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.Table.from_pylist([{c: row.get(c) for c in COLUMNS} for row in rows])
        pq.write_table(table, str(temporary))
    else:
        _write_csv_to(temporary, COLUMNS, rows)


def read_csv(path: Path | str) -> list[dict]:
    """Rows of a results CSV, with numbers and booleans parsed (empty cells: None)."""
    def parse(value: str):
        if value == "":
            return None
        if value in ("true", "false"):
            return value == "true"
        try:
            number = float(value)
        except ValueError:
            return value
        return int(number) if value.lstrip("-").isdigit() else number

    with open(path, newline="") as stream:
        reader = csv.DictReader(stream)
        return [{key: (parse(v) if key not in TEXT_COLUMNS else v) for key, v in row.items()} for row in reader]


def matching_corners(results_path: Path | str, rows: list[dict]) -> tuple[list[dict], str]:
    """The corner rows of ``RESULTS_corners.csv`` if they belong to ``rows`` (the results read from
    ``results_path``), else ``[]`` and why not.

    They belong when every results row and every corner row carries one and the same non-empty
    ``run_id``. A missing file, a file from another run (a stale one), or files written before run ids
    existed give no corner rows: nothing that cannot be matched is shown.
    """
    corner_file = corners_path(results_path)
    if not corner_file.is_file():
        return [], f"no corner file {corner_file.name}"
    ids = {str(row.get("run_id") or "") for row in rows}
    if len(ids) != 1 or ids == {""}:
        return [], f"{Path(results_path).name} has no single run_id, so {corner_file.name} cannot be matched to it"
    corner_rows = read_csv(corner_file)
    corner_ids = {str(row.get("run_id") or "") for row in corner_rows}
    if corner_rows and corner_ids != ids:
        return [], (f"{corner_file.name} is from another run (run_id {', '.join(sorted(corner_ids))[:40]}, "
                    f"results {next(iter(ids))}): not shown")
    return corner_rows, ""
