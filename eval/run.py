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
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from checkerpose import Camera, Pose, Target
from checkerpose.detect import DETECTORS, get_detector
from checkerpose.estimate import ESTIMATORS, MIN_POINTS, get_estimator
from checkerpose.eval.crlb import cramer_rao_bound
from checkerpose.eval.metrics import attitude_error_deg, translation_error_mm, translation_error_percent
from checkerpose.eval.dataset import configure_threads
from checkerpose.eval.parallel import parallel_map
from checkerpose.io import atomic_path

__all__ = ["COLUMNS", "Item", "find_items", "score_item", "run", "write_results", "SUBSETS"]

SUBSETS = ("all", "outer4", "three")
EXACT_POINTS = {"church": 3, "church4": 4}
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")

#: Result columns, in order (README, "Results").
COLUMNS = (
    "item", "detector", "estimator", "subset", "n_points", "ok", "reason",
    "rot_err_deg", "trans_err_mm", "trans_err_percent", "reproj_rms_px", "agreement_deg",
    "corner_rms_px", "corner_sigma_px", "crlb_rot_deg", "detect_status",
    "true_rvec_x", "true_rvec_y", "true_rvec_z", "true_tx_mm", "true_ty_mm", "true_tz_mm",
    "tilt_deg", "distance_mm", "image",
)

#: Columns of the per-corner residual file written beside the results (``<RESULTS>_corners.csv``).
CORNER_COLUMNS = ("item", "detector", "corner", "u_true", "v_true", "du", "dv")


@dataclass(frozen=True)
class Item:
    """One image to score: its path, camera, target, distortion and (optionally) its truth."""

    name: str
    image_path: str
    camera: Camera
    target: Target
    distortion: tuple[float, ...] = ()
    pose: Pose | None = None
    corners: np.ndarray | None = None  # exact projections (ground truth), (N, 2)


def _camera_from_K(K, width: int, height: int) -> Camera:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"expected K of shape (3, 3), found {K.shape}")
    return Camera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width, height)


def find_items(folder: Path | str, camera_file: Path | str | None = None,
               target: Target | None = None) -> list[Item]:
    """The items of a dataset folder (truth JSONs), or of a folder of photographs with a camera file.

    Raises
    ------
    ValueError
        An empty folder, a missing camera file for photographs, or an unreadable camera file.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"expected a folder of items, found {str(folder)!r} (not a folder)")
    items = []
    if camera_file is None:
        for truth_path in sorted(folder.glob("[!.]*.json")):
            if truth_path.name in ("manifest.json", "failures.json"):
                continue
            truth = json.loads(truth_path.read_text())
            camera = _camera_from_K(truth["K"], truth["width"], truth["height"])
            items.append(Item(
                name=truth_path.stem, image_path=str(folder / truth["image"]), camera=camera,
                target=Target(**truth["target"]), pose=Pose(truth["R"], truth["t"]),
                corners=np.array(truth["corners"]),
            ))
        if not items:
            raise ValueError(f"no items in {folder}: expected <id>.json ground-truth files "
                             "(from checkerpose generate), or pass --camera for photographs")
        return items
    spec = json.loads(Path(camera_file).read_text())
    for key in ("K", "width", "height"):
        if key not in spec:
            raise ValueError(f"expected key {key!r} in the camera file {camera_file}, found {sorted(spec)}")
    camera = _camera_from_K(spec["K"], spec["width"], spec["height"])
    distortion = tuple(float(d) for d in np.ravel(spec.get("dist", [])))
    if target is None:
        if "target" not in spec:
            raise ValueError("expected the board: pass --target or put 'target' in the camera file")
        target = Target(**spec["target"])
    for image_path in sorted(folder.iterdir()):
        if image_path.suffix.lower() in IMAGE_SUFFIXES and not image_path.name.startswith("."):
            items.append(Item(image_path.stem, str(image_path), camera, target, distortion))
    if not items:
        raise ValueError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {folder}")
    return items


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


def _read_image(path: str) -> np.ndarray:
    image = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError(f"cannot read image {path} (missing, truncated or not an image)")
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return image


def score_item(item: Item, detectors: Iterable[str], estimators: Iterable[str], threads: int = 1,
               with_corners: bool = False) -> list[dict] | tuple[list[dict], list[dict]]:
    """Every detector × subset × estimator row of one item (a worker task).

    With ``with_corners`` also the per-corner detection residuals (:data:`CORNER_COLUMNS`).
    """
    rows, corner_rows = _score_item(item, list(detectors), list(estimators), threads)
    return (rows, corner_rows) if with_corners else rows


def _score_item(item: Item, detectors: list[str], estimators: list[str], threads: int) -> tuple[list[dict], list[dict]]:
    configure_threads(threads)
    base = {"item": item.name, "image": Path(item.image_path).name, **_pose_columns(item.pose)}
    corner_rows: list[dict] = []
    try:
        image = _read_image(item.image_path)
    except ValueError as error:
        return [{c: row.get(c) for c in COLUMNS} for row in (
            dict(base, detector=d, estimator="", subset="", n_points=0, ok=False, reason=str(error),
                 detect_status="not_found") for d in detectors)], []
    object_points = item.target.corners()
    unit_bounds: dict[str, float] = {}  # CRLB mean attitude error at σ = 1 px, per subset
    rows = []
    for detector_name in detectors:
        detection = get_detector(detector_name)(image, item.target)
        corners = detection.corners
        if item.distortion and detection.found.any():
            found = detection.found
            undistorted = cv2.undistortPoints(corners[found].reshape(-1, 1, 2), item.camera.K,
                                              np.array(item.distortion), P=item.camera.K).reshape(-1, 2)
            corners = corners.copy()
            corners[found] = undistorted
        corner_rms = sigma = None
        if item.corners is not None and detection.found.any():
            errors = corners[detection.found] - item.corners[detection.found]
            corner_rms = float(np.sqrt(np.mean(np.sum(errors**2, axis=1))))
            sigma = corner_rms / math.sqrt(2.0)
            for k in np.flatnonzero(detection.found):
                corner_rows.append({"item": item.name, "detector": detector_name, "corner": int(k),
                                    "u_true": float(item.corners[k, 0]), "v_true": float(item.corners[k, 1]),
                                    "du": float(corners[k, 0] - item.corners[k, 0]),
                                    "dv": float(corners[k, 1] - item.corners[k, 1])})
        detector_row = dict(base, detector=detector_name, detect_status=detection.status,
                            corner_rms_px=corner_rms, corner_sigma_px=sigma)
        if detection.status == "not_found":
            rows.append(dict(detector_row, estimator="", subset="", n_points=0, ok=False, reason=detection.reason))
            continue
        for subset in SUBSETS:
            index = subset_indices(item.target, subset)
            index = index[detection.found[index]]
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
            estimates = {}
            for name in estimators:
                if not _applicable(name, len(index)):
                    continue
                try:
                    estimate = get_estimator(name)(obj, img, item.camera)
                except ValueError as error:  # e.g. degenerate detected corners
                    estimates[name] = None
                    rows.append(dict(detector_row, estimator=name, subset=subset, n_points=len(index), ok=False,
                                     reason=str(error), crlb_rot_deg=crlb))
                    continue
                estimates[name] = estimate
                row = dict(detector_row, estimator=name, subset=subset, n_points=len(index), ok=bool(estimate),
                           reason=estimate.reason, crlb_rot_deg=crlb)
                if estimate:
                    pose = estimate.pose
                    if subset == "three" and item.pose is not None:
                        # three points: up to four exact fits, none preferred; score the one nearest the truth
                        pose = min(estimate.poses, key=lambda p: attitude_error_deg(item.pose.R, p.R))
                    row["reproj_rms_px"] = estimate.rms
                    row["_pose"] = pose
                    if item.pose is not None:
                        row["rot_err_deg"] = float(attitude_error_deg(item.pose.R, pose.R))
                        row["trans_err_mm"] = float(translation_error_mm(item.pose.t, pose.t))
                        row["trans_err_percent"] = float(translation_error_percent(item.pose.t, pose.t))
                rows.append(row)
            reference = estimates.get("perspective")
            for row in rows:
                pose = row.pop("_pose", None)
                if pose is not None and reference:
                    row["agreement_deg"] = float(attitude_error_deg(reference.pose.R, pose.R))
    return [{column: row.get(column) for column in COLUMNS} for row in rows], corner_rows


def _score_task(item: Item, detectors: list[str], estimators: list[str], threads: int):
    return score_item(item, detectors, estimators, threads, with_corners=True)


def _sort_key(row: dict) -> tuple:
    return (row["item"], row["detector"], row["subset"] or "", row["estimator"] or "")


def run(items: list[Item], detectors: Iterable[str] = tuple(DETECTORS), estimators: Iterable[str] = tuple(ESTIMATORS),
        *, workers: int = 1, executor: Executor | None = None, progress: bool = False,
        corners: list[dict] | None = None) -> list[dict]:
    """Score every item; rows sorted by item, detector, subset, estimator.

    If ``corners`` is a list, it is extended with the per-corner detection residuals.
    """
    detectors = [d for d in detectors]
    estimators = [e for e in estimators]
    for name in detectors:
        get_detector(name)
    for name in estimators:
        get_estimator(name)
    rows: list[dict] = []
    tasks = [(item, detectors, estimators) for item in items]
    with tqdm(total=len(items), desc="run", unit="image", disable=not progress) as bar:
        for item_rows, item_corners in parallel_map(_score_task, tasks, workers, executor):
            rows.extend(item_rows)
            if corners is not None:
                corners.extend(item_corners)
            bar.update(1)
    return sorted(rows, key=_sort_key)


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


def write_csv(path: Path, columns: tuple[str, ...], rows: list[dict], force: bool) -> None:
    with atomic_path(path, force) as temporary:
        with open(temporary, "w", newline="") as stream:
            writer = csv.writer(stream)
            writer.writerow(columns)
            for row in rows:
                writer.writerow([_cell(row.get(c)) for c in columns])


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
        return [{key: (parse(v) if key not in ("item", "detector", "estimator", "subset", "reason", "image",
                                               "detect_status") else v) for key, v in row.items()} for row in reader]


def write_results(rows: list[dict], path: Path | str, force: bool = False) -> None:
    """CSV (always) or Parquet (``.parquet``, needs pyarrow), written atomically; empty cells are missing values."""
    path = Path(path)
    if path.suffix == ".parquet":
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError as error:
            raise ValueError("Parquet output needs pyarrow: pip install 'checkerpose[parquet]' "
                             "(or write .csv)") from error
        table = pa.Table.from_pylist([{c: row.get(c) for c in COLUMNS} for row in rows])
        with atomic_path(path, force) as temporary:
            pq.write_table(table, str(temporary))
        return
    if path.suffix != ".csv":
        raise ValueError(f"expected RESULTS.csv or RESULTS.parquet, found {path.name!r}")
    write_csv(path, COLUMNS, rows, force)
