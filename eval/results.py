"""The results of ``checkerpose run``: their columns, writing and reading them, summarising them.

One row per item × detector × estimator × point subset (:data:`COLUMNS`), and
beside ``RESULTS.csv|parquet`` the per-corner detection residuals
``RESULTS_corners.csv`` (:data:`CORNER_COLUMNS`); both files of one run carry
the same ``run_id``. Every column has one type (:class:`Column`) used both to
write it (empty cells and Parquet nulls are missing values) and to read it
back: :func:`read_results` checks every cell and types it (``ok`` is a bool
whether it was written true/false, True/False or 1/0), and its errors name the
file, the line (row) and the column.

:func:`summarise` is the one aggregation of result rows (per detector ×
estimator × subset) behind the CLI's table, the report's summary and the
regression gate, :func:`failure_reasons` the one count of why rows failed, :func:`photometric_coverage` the one
count of which items have a photometric bound and why the others have none. A
row's ``reason`` starts with :data:`PLUGIN_ERROR_PREFIX` when a detector or
estimator was at fault (:func:`is_plugin_error`).

This module reads and writes tables only: it imports no stage (no detector,
estimator or renderer), nor OpenCV, Mitsuba or numba.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import io
import math
import os
import tempfile
from collections import defaultdict
from collections.abc import Callable, Collection, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from checkerpose.io import atomic_path, refuse_existing

__all__ = [
    "COLUMNS",
    "CORNER_COLUMNS",
    "CORNER_COLUMN_TYPES",
    "PLUGIN_ERROR_PREFIX",
    "POSE_COLUMNS",
    "RESULT_COLUMNS",
    "RESULT_KEY",
    "TEXT_COLUMNS",
    "Column",
    "PhotometricCoverage",
    "ResultsError",
    "Summary",
    "check_out_path",
    "corner_columns",
    "corner_rms_by_detector",
    "corners_path",
    "corners_problem",
    "failure_reasons",
    "is_plugin_error",
    "matching_corners",
    "outliers_path",
    "photometric_coverage",
    "read_corners",
    "read_csv",
    "read_results",
    "run_id",
    "summarise",
    "summarise_group",
    "write_results",
]


@dataclass(frozen=True)
class Column:
    """What one column holds, for writing and for reading.

    Attributes
    ----------
    kind : str
        ``text``, ``flag`` (a bool: written true/false; read from true/false, True/False or 1/0),
        ``count`` (an integer ≥ 0) or ``number`` (a finite float; empty when missing).
    required : bool
        An empty cell is an error.
    minimum : float or None
        Smallest value allowed (numbers).
    maximum : float or None
        Largest value allowed (numbers): 180 for an angle between two rotations.
    optional : bool
        A file may lack the column (then every cell reads as empty): the columns nothing downstream
        needs and those added after files were first written (``run_id``, the estimated pose).
    """

    kind: str
    required: bool = False
    minimum: float | None = None
    optional: bool = False
    maximum: float | None = None


_TEXT, _ERROR, _COORDINATE = Column("text"), Column("number", minimum=0.0), Column("number", optional=True)
#: The angle of R_a·R_bᵀ: in [0°, 180°] (a larger one is not an attitude error).
_ANGLE = Column("number", minimum=0.0, maximum=180.0)

#: The columns of RESULTS.csv|parquet, in order (README, "Scoring"), with their types. ``run_id`` is last:
#: it is the digest of the others (:func:`run_id`).
RESULT_COLUMNS: dict[str, Column] = {
    "item": Column("text", required=True),
    "detector": Column("text", required=True),
    "estimator": _TEXT,  # empty on the one row of a detection that gave nothing to estimate from
    "subset": _TEXT,
    "n_points": Column("count", required=True),
    "ok": Column("flag", required=True),
    "reason": Column("text", optional=True),
    "rot_err_deg": _ANGLE,  # δθ against the truth
    "trans_err_mm": _ERROR,
    "trans_err_percent": Column("number", minimum=0.0, optional=True),
    "reproj_rms_px": Column("number", minimum=0.0, optional=True),  # by run (eqs. 1–2); robust: on its inliers
    "agreement_deg": Column("number", minimum=0.0, maximum=180.0, optional=True),  # δθ from the perspective estimate
    "corner_rms_px": Column("number", minimum=0.0, optional=True),
    "corner_sigma_px": _ERROR,  # per coordinate: corner RMS / √2
    "crlb_rot_deg": _ERROR,  # the CRLB's mean δθ at corner_sigma_px
    # the photometric bound's mean δθ: the least any pipeline can reach on the item's pixels (one per item)
    "photometric_crlb_rot_deg": Column("number", minimum=0.0, optional=True),
    "photometric_reason": Column("text", optional=True),  # why the item has no photometric bound ("" with one)
    "detect_status": Column("text", optional=True),
    "true_rvec_x": _COORDINATE,
    "true_rvec_y": _COORDINATE,
    "true_rvec_z": _COORDINATE,  # rad (Rodrigues)
    "true_tx_mm": _COORDINATE,
    "true_ty_mm": _COORDINATE,
    "true_tz_mm": _COORDINATE,
    "est_rvec_x": _COORDINATE,
    "est_rvec_y": _COORDINATE,
    "est_rvec_z": _COORDINATE,  # the scored estimate
    "est_tx_mm": _COORDINATE,
    "est_ty_mm": _COORDINATE,
    "est_tz_mm": _COORDINATE,
    "n_solutions": Column("count", optional=True),  # poses the estimator returned
    "n_outliers": Column("count", optional=True),  # of the n_points given, how many were moved by outlier injection
    "n_inliers": Column("count", optional=True),  # of the n_points given, how many a robust estimator kept
    "inlier_precision": Column("number", minimum=0.0, maximum=1.0, optional=True),  # kept ∩ true inliers / kept
    "inlier_recall": Column("number", minimum=0.0, maximum=1.0, optional=True),  # kept ∩ true inliers / true inliers
    "fraction_seen": Column("number", minimum=0.0, maximum=1.0, optional=True),  # corners found / target's corners
    "fraction_visible": Column("number", minimum=0.0, maximum=1.0, optional=True),  # truth: corners in view / all
    "symmetric": Column("flag", optional=True),  # a symmetric board: pose and labels up to its symmetry
    "tilt_deg": _ERROR,
    "distance_mm": _ERROR,
    "image": _TEXT,
    "run_id": Column("text", optional=True),
}

#: The columns of ``RESULTS_corners.csv`` (every cell required but ``outlier``'s and ``run_id``'s). ``outlier``
#: is written only by a run with outlier injection (then on every row); files without it still read.
CORNER_COLUMN_TYPES: dict[str, Column] = {
    "item": Column("text", required=True),
    "detector": Column("text", required=True),
    "corner": Column("count", required=True),  # index in Target.corners() order
    "u_true": Column("number", required=True),
    "v_true": Column("number", required=True),
    "du": Column("number", required=True),  # detected − true, pixels
    "dv": Column("number", required=True),
    "outlier": Column("flag", optional=True),  # moved by outlier injection (du, dv: the detector's own error)
    "run_id": Column("text", optional=True),
}

COLUMNS = tuple(RESULT_COLUMNS)
#: The columns every corner file has, in order (``outlier`` only with injection: :func:`corner_columns`).
CORNER_COLUMNS = tuple(name for name in CORNER_COLUMN_TYPES if name != "outlier")
TEXT_COLUMNS = tuple(name for name, column in RESULT_COLUMNS.items() if column.kind == "text")
#: The columns that name a result row: at most one row per key in a results file.
RESULT_KEY = ("item", "detector", "estimator", "subset")
#: The pose columns of a prefix ("true" or "est"): Rodrigues vector (rad), then translation (mm).
POSE_COLUMNS = {
    prefix: tuple(f"{prefix}_{suffix}" for suffix in ("rvec_x", "rvec_y", "rvec_z", "tx_mm", "ty_mm", "tz_mm"))
    for prefix in ("true", "est")
}

_TRUE, _FALSE = ("true", "1"), ("false", "0")

#: How a row's reason starts when a detector or estimator was at fault (it raised, returned the wrong type,
#: overran its time limit or ended its worker process): ``"plugin error: NAME …"``.
PLUGIN_ERROR_PREFIX = "plugin error: "


def is_plugin_error(reason: str | None) -> bool:
    """Whether a row's reason says a detector or estimator was at fault (:data:`PLUGIN_ERROR_PREFIX`)."""
    return bool(reason) and reason.startswith(PLUGIN_ERROR_PREFIX)


class ResultsError(ValueError):
    """A results or corner file that is not what ``checkerpose run`` writes; the message names the file, the
    line (or row) and the column."""


# ----------------------------------------------------------------------------------------------- writing


def _cell(value) -> str:
    """One CSV cell: empty for a missing or non-finite value, true/false, floats at full precision."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return ""
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, np.floating):
        return repr(float(value)) if math.isfinite(value) else ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _parquet_value(value, column: Column):
    """One Parquet value of ``column``'s type (None for a missing or non-finite value)."""
    if value is None or (isinstance(value, (float, np.floating)) and not math.isfinite(value)):
        return None
    return {"text": str, "flag": bool, "count": int, "number": float}[column.kind](value)


def corners_path(results_path: Path | str) -> Path:
    """Where the per-corner residuals of ``RESULTS.csv|parquet`` go: ``RESULTS_corners.csv``."""
    results_path = Path(results_path)
    return results_path.with_name(f"{results_path.stem}_corners.csv")


def outliers_path(results_path: Path | str) -> Path:
    """Where a run with outlier injection records its settings beside ``RESULTS.csv|parquet``:
    ``RESULTS_outliers.json`` (with the run's ``run_id``, so one left from another run is told apart)."""
    results_path = Path(results_path)
    return results_path.with_name(f"{results_path.stem}_outliers.json")


def check_out_path(path: Path | str, force: bool = False) -> Path:
    """Validate a results path before any work: ``.csv`` or ``.parquet`` (with pyarrow), in an existing
    writable folder, and neither it nor its ``_corners.csv`` existing unless ``force``.

    Raises
    ------
    ValueError
        A wrong suffix, a missing or unwritable folder, a folder in the way, or no pyarrow for Parquet.
    checkerpose.io.ExistingFileError
        The results or the corner file exists and ``force`` is false (a FileExistsError).
    """
    path = Path(path)
    if path.suffix not in (".csv", ".parquet"):
        raise ValueError(f"expected RESULTS.csv or RESULTS.parquet, found {path.name!r}")
    if path.suffix == ".parquet":
        try:
            import pyarrow.parquet  # noqa: F401
        except ImportError:
            raise ValueError(
                "Parquet output needs pyarrow: pip install 'checkerpose[parquet]' (or write .csv)"
            ) from None
    parent = path.parent
    if not parent.is_dir():
        raise ValueError(f"cannot write {path}: the folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"cannot write {path}: the folder {parent} is not writable")
    try:  # access() can say yes where writing fails (/proc, a read-only mount, ACLs): try it
        with tempfile.NamedTemporaryFile(dir=parent, prefix=f".{path.name}.", suffix=".probe"):
            pass
    except OSError as error:
        raise ValueError(
            f"cannot write {path}: a file cannot be created in the folder {parent} ({error.strerror or error})"
        ) from None
    targets = (path, corners_path(path))
    for target in targets:
        if target.is_dir():
            raise ValueError(f"cannot write {target}: it is a folder")
    refuse_existing(
        list(targets), force, f"overwrite (it replaces {path.name} and {corners_path(path).name}, nothing else)"
    )
    return path


def _table_lines(columns: tuple[str, ...], rows: list[dict]) -> Iterator[list[str]]:
    yield list(columns)
    for row in rows:
        yield [_cell(row.get(c)) for c in columns]


def _write_csv(path: Path, columns: tuple[str, ...], rows: list[dict]) -> None:
    with open(path, "w", newline="") as stream:
        csv.writer(stream).writerows(_table_lines(columns, rows))


def _write_parquet(path: Path, rows: list[dict]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    types = {"text": pa.string(), "flag": pa.bool_(), "count": pa.int64(), "number": pa.float64()}
    schema = pa.schema([(name, types[column.kind]) for name, column in RESULT_COLUMNS.items()])
    table = pa.Table.from_pylist(
        [{name: _parquet_value(row.get(name), column) for name, column in RESULT_COLUMNS.items()} for row in rows],
        schema=schema,
    )
    pq.write_table(table, str(path))


def corner_columns(corner_rows: list[dict]) -> tuple[str, ...]:
    """The columns a corner file of ``corner_rows`` is written with: :data:`CORNER_COLUMNS`, and ``outlier``
    before ``run_id`` when a row carries it (a run with outlier injection)."""
    if not any("outlier" in row for row in corner_rows):
        return CORNER_COLUMNS
    return tuple(CORNER_COLUMN_TYPES)


def run_id(rows: list[dict], corner_rows: list[dict]) -> str:
    """16 hex digits of the SHA-256 of a run's rows and corner rows (their CSV text without the id): the
    results and corner files of one run carry the same id, files of different outputs different ones."""
    digest = hashlib.sha256()
    for columns, table in ((COLUMNS[:-1], rows), (corner_columns(corner_rows)[:-1], corner_rows)):
        buffer = io.StringIO()
        csv.writer(buffer).writerows(_table_lines(columns, table))
        digest.update(buffer.getvalue().encode())
    return digest.hexdigest()[:16]


def write_results(
    rows: list[dict], path: Path | str, force: bool = False, corner_rows: list[dict] | None = None
) -> str:
    """CSV or Parquet (``.parquet``, needs pyarrow), written atomically; empty cells are missing values.

    Parameters
    ----------
    rows : list of dict
        Result rows; keys of :data:`COLUMNS` (others ignored, absent ones empty).
    path : path
        ``RESULTS.csv`` or ``RESULTS.parquet``.
    force : bool
        Replace existing files.
    corner_rows : list of dict, optional
        With a list (possibly empty) also ``<RESULTS>_corners.csv`` (:data:`CORNER_COLUMNS`): both files
        are written to temporary names and renamed together, and both carry the same ``run_id`` (the
        reader of one checks the other's).

    Returns
    -------
    str
        The run id ("" without ``corner_rows``: the rows' own ids are kept).

    Raises
    ------
    ValueError, FileExistsError
        See :func:`check_out_path`; nothing is written then.
    """
    path = check_out_path(path, force)
    identity = ""
    if corner_rows is not None:
        identity = run_id(rows, corner_rows)
        rows = [dict(row, run_id=identity) for row in rows]
        corner_rows = [dict(row, run_id=identity) for row in corner_rows]
    write = _write_parquet if path.suffix == ".parquet" else functools.partial(_write_csv, columns=COLUMNS)
    with atomic_path(path, force=True) as temporary:
        if corner_rows is None:
            write(temporary, rows=rows)
        else:
            with atomic_path(corners_path(path), force=True) as corner_temporary:
                write(temporary, rows=rows)
                _write_csv(corner_temporary, corner_columns(corner_rows), corner_rows)
            # the corner file is in place; the results follow as the context closes
    return identity


# ----------------------------------------------------------------------------------------------- reading


def _parse_cell(value, column: Column):
    """One cell (a CSV string or a Parquet value) as its column's type; ``ValueError`` says what was found."""
    if value is None or (isinstance(value, str) and not value.strip()):
        if column.required:
            raise ValueError("expected a value, found an empty cell")
        return "" if column.kind == "text" else None
    if column.kind == "text":
        return str(value)
    if column.kind == "flag":
        if isinstance(value, (bool, np.bool_)):
            return bool(value)
        text = str(value).strip().lower()
        if text in _TRUE or text in _FALSE:
            return text in _TRUE
        raise ValueError(f"expected true/false (also True/False or 1/0), found {value!r}")
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"expected a number, found the boolean {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"expected a number, found {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"expected a finite number (an empty cell for a missing value), found {value!r}")
    if column.minimum is not None and number < column.minimum:
        raise ValueError(f"expected a number ≥ {column.minimum:g}, found {value!r}")
    if column.maximum is not None and number > column.maximum:
        raise ValueError(f"expected a number ≤ {column.maximum:g}, found {value!r}")
    if column.kind == "count":
        if not number.is_integer() or number < 0:
            raise ValueError(f"expected an integer ≥ 0, found {value!r}")
        return int(number)
    return number


def _fast_numbers(values: list, column: Column) -> np.ndarray | None:
    """All cells of a required numeric column at once, or None when any needs a closer look."""
    if not column.required or column.kind not in ("number", "count"):
        return None
    try:
        array = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if array.ndim != 1 or not np.isfinite(array).all():
        return None
    if column.minimum is not None and (array < column.minimum).any():
        return None
    if column.maximum is not None and (array > column.maximum).any():
        return None
    if column.kind == "count" and ((array < 0).any() or (array != np.round(array)).any()):
        return None
    return array.astype(np.int64) if column.kind == "count" else array


def _read_parquet(path: Path, expected: dict[str, Column], what: str) -> tuple[list[str], dict[str, list], int]:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as error:
        raise ResultsError(f"{path}: reading Parquet needs pyarrow (pip install 'checkerpose[parquet]')") from error
    try:
        table = pq.read_table(path)
    except (OSError, ValueError, pa.ArrowException) as error:
        raise ResultsError(f"{path}: expected a Parquet file of {what}, cannot read it: {error}") from error
    found = list(table.column_names)
    return found, {name: table.column(name).to_pylist() for name in expected if name in found}, table.num_rows


def _looks_like_json(path: Path) -> bool:
    """Whether the file's first non-blank character (after a byte-order mark) opens a JSON object or array."""
    with open(path, encoding="utf-8-sig", errors="replace") as stream:
        while chunk := stream.read(4096):
            text = chunk.lstrip()
            if text:
                return text[0] in "{["
    return False


def _read_csv_cells(path: Path, expected: dict[str, Column], what: str) -> tuple[list[str], dict[str, list], list[int]]:
    try:
        with open(path, newline="", encoding="utf-8-sig") as stream:  # a byte-order mark (Excel) is not a name
            reader = csv.reader(stream)
            header = next(reader, None)
            if header is None:
                raise ResultsError(f"{path}: expected a CSV of {what} with a header line, found an empty file")
            found = [name.strip() for name in header]
            if _looks_like_json(path) and not all(n in found for n, c in expected.items() if not c.optional):
                raise ResultsError(f"{path}: expected a CSV of {what} with a header line, found JSON")
            records, lines = [], []
            for record in reader:
                if not record:
                    continue
                if len(record) != len(found):
                    raise ResultsError(
                        f"{path}, line {reader.line_num}: expected {len(found)} cells as in the "
                        f"header, found {len(record)} (a truncated or hand-edited file?)"
                    )
                records.append(record)
                lines.append(reader.line_num)
    except UnicodeDecodeError as error:
        raise ResultsError(f"{path}: expected a UTF-8 CSV of {what}, found undecodable bytes ({error})") from error
    except csv.Error as error:
        raise ResultsError(f"{path}: expected a CSV of {what}, cannot parse it: {error}") from error
    index = {name: k for k, name in enumerate(found)}
    return found, {name: [record[index[name]] for record in records] for name in expected if name in index}, lines


def _read_columns(path: Path, expected: dict[str, Column], what: str) -> tuple[dict[str, list], Callable[[int], str]]:
    """The expected columns of a CSV or Parquet file, raw, and how to name row ``i`` in a message."""
    if path.suffix == ".parquet":
        found, columns, n_rows = _read_parquet(path, expected, what)
        where = lambda i: f"row {i + 1}"  # noqa: E731
    else:
        found, columns, lines = _read_csv_cells(path, expected, what)
        n_rows = len(lines)
        where = lambda i: f"line {lines[i]}"  # noqa: E731
    missing = [name for name, column in expected.items() if name not in found and not column.optional]
    if missing:
        raise ResultsError(
            f"{path}: missing column(s) {missing}; expected {what} with the columns "
            f"{[name for name, column in expected.items() if not column.optional]}"
        )
    for name in expected:
        columns.setdefault(name, [None] * n_rows)
    return columns, where


def _typed_columns(
    path: Path, expected: dict[str, Column], what: str
) -> tuple[dict[str, list | np.ndarray], Callable[[int], str]]:
    """The expected columns, each cell checked and typed, and how to name row ``i`` in a message."""
    columns, where = _read_columns(path, expected, what)
    typed: dict[str, list | np.ndarray] = {}
    for name, column in expected.items():
        values = columns[name]
        fast = _fast_numbers(values, column)
        if fast is not None:
            typed[name] = fast
            continue
        parsed = []
        for i, value in enumerate(values):
            try:
                parsed.append(_parse_cell(value, column))
            except ValueError as error:
                raise ResultsError(f"{path}, {where(i)}, column {name!r}: {error}") from None
        typed[name] = parsed
    return typed, where


def _as_rows(columns: dict[str, list | np.ndarray]) -> list[dict]:
    """Columns (lists or arrays of one length) as rows of plain Python values."""
    names = list(columns)
    cells = (columns[n].tolist() if isinstance(columns[n], np.ndarray) else columns[n] for n in names)
    return [dict(zip(names, values)) for values in zip(*cells)]


def read_results(path: Path | str) -> list[dict]:
    """The rows of a RESULTS.csv or RESULTS.parquet, every column of :data:`RESULT_COLUMNS` checked and typed.

    Text cells are str ("" when empty), ``ok`` a bool however it was written (true/false, True/False, 1/0,
    a Parquet bool), counts int, numbers float; empty cells of other columns are None. Columns marked
    ``optional`` may be absent (all empty); columns not in :data:`RESULT_COLUMNS` are ignored.

    Raises
    ------
    ResultsError
        No such file, a missing column, a cell that is not what its column holds (a non-number, NaN or
        infinity, a negative error, an ``ok`` that is not true/false or 1/0), or two rows of one
        :data:`RESULT_KEY`; the message names the file, the line (row) and the column.
    """
    path = Path(path)
    if not path.is_file():
        raise ResultsError(f"expected a results file (RESULTS.csv or .parquet), found {str(path)!r}")
    columns, where = _typed_columns(path, RESULT_COLUMNS, "`checkerpose run` results")
    rows = _as_rows(columns)
    first_seen: dict[tuple, int] = {}
    for i, row in enumerate(rows):  # a row counted twice would weigh its item twice in every figure
        key = tuple(row[name] or "" for name in RESULT_KEY)
        if key in first_seen:
            shown = ", ".join(f"{name} {value!r}" for name, value in zip(RESULT_KEY, key))
            raise ResultsError(
                f"{path}, {where(i)}: duplicate row ({shown}), first at {where(first_seen[key])}; "
                f"expected one row per (item, detector, estimator, subset), as `checkerpose run` "
                f"writes (two results files concatenated?)"
            )
        first_seen[key] = i
    _check_photometric(path, rows, where)
    return rows


def _check_photometric(path: Path, rows: list[dict], where: Callable[[int], str]) -> None:
    """Refuse photometric cells no run writes: a bound that is not > 0, a bound beside a reason for having none,
    or two bounds for one item (the bound depends on the item alone)."""
    by_item: dict[str, tuple[float, int]] = {}
    for i, row in enumerate(rows):
        value, reason = row.get("photometric_crlb_rot_deg"), row.get("photometric_reason") or ""
        if value is None:
            continue
        if value <= 0 or reason:
            found = f"{value!r}" + (f" with the reason {reason!r}" if reason else "")
            raise ResultsError(
                f"{path}, {where(i)}, column 'photometric_crlb_rot_deg': expected a bound > 0 and no "
                f"photometric_reason beside it, found {found}"
            )
        first = by_item.setdefault(row["item"], (value, i))
        if first[0] != value:
            raise ResultsError(
                f"{path}, {where(i)}, column 'photometric_crlb_rot_deg': expected one bound per item (it depends on "
                f"the item alone), found {value!r} for item {row['item']!r} and {first[0]!r} at {where(first[1])}"
            )


def read_corners(path: Path | str) -> dict[str, np.ndarray]:
    """The per-corner residuals ``RESULTS_corners.csv`` as arrays of length N: item, detector, run_id (str; ""
    when absent), corner (int), u_true, v_true, du, dv (px, float64) and, in the file of a run with outlier
    injection, outlier (bool). Raises :class:`ResultsError` as :func:`read_results` does."""
    columns, _ = _typed_columns(Path(path), CORNER_COLUMN_TYPES, "per-corner residuals (`checkerpose run`)")
    if all(flag is None for flag in columns["outlier"]):  # a run without injection: no such column
        del columns["outlier"]
    return {
        name: np.asarray(values, dtype=object if CORNER_COLUMN_TYPES[name].kind == "text" else None)
        for name, values in columns.items()
    }


def read_csv(path: Path | str) -> list[dict]:
    """The typed rows of a results file or of a corner file (told apart by the corner file's ``du``
    column): :func:`read_results`, or :func:`read_corners` row by row."""
    path = Path(path)
    with open(path, newline="", encoding="utf-8-sig") as stream:
        header = {name.strip() for name in next(csv.reader(stream), [])}
    if {"corner", "du"} <= header and "estimator" not in header:
        return _as_rows(read_corners(path))
    return read_results(path)


def corners_problem(
    corner_file: Path | str, corners: dict[str, np.ndarray], results_path: Path | str, rows: list[dict]
) -> str:
    """Why ``corners`` (read from ``corner_file``) are not the residuals of ``rows`` (read from
    ``results_path``); "" when they are and may be shown.

    Every corner row's (item, detector, run_id) must be a row of the results: ``run`` gives the results
    and the corner file of one run the same ``run_id``, so a corner file left from another run (other
    items, detectors or run) is never shown. Files written before run ids existed (no ``run_id`` in
    either) must also not be older than the results, as the ``run`` of that time wrote them last.
    """
    corner_file, results_path = Path(corner_file), Path(results_path)
    ids = [str(r.get("run_id") or "") for r in rows]
    detections = {(r["item"], r["detector"], i) for r, i in zip(rows, ids)}
    corner_ids = [str(i or "") for i in corners["run_id"]]
    foreign = sorted(set(zip(corners["item"], corners["detector"], corner_ids)) - detections)
    if foreign:
        results_ids, found_ids = {i for i in ids if i}, {i for i in corner_ids if i}
        if results_ids != found_ids:

            def name(keys: set[str]) -> str:
                return ", ".join(sorted(keys))[:60] or "none"

            return (
                f"{corner_file.name} is not shown: it is from another run (its run_id {name(found_ids)}, "
                f"{results_path.name}'s {name(results_ids)})"
            )
        shown = ", ".join(f"{i}/{d}" for i, d, _ in foreign[:3]) + (" …" if len(foreign) > 3 else "")
        return (
            f"{corner_file.name} is not shown: {len(foreign)} of its item/detector pairs are not detections "
            f"of {results_path.name} ({shown}), so it is from another run"
        )
    legacy = not any(corner_ids) and not any(ids)
    if legacy and corner_file.stat().st_mtime < results_path.stat().st_mtime:
        return (
            f"{corner_file.name} is not shown: it has no run_id and is older than {results_path.name}, so it "
            f"may be from an earlier run (rerun `checkerpose run` to write both)"
        )
    return ""


def matching_corners(results_path: Path | str, rows: list[dict]) -> tuple[list[dict], str]:
    """The corner rows of ``RESULTS_corners.csv`` if they belong to ``rows`` (the results read from
    ``results_path``, :func:`corners_problem`), else ``[]`` and why not (also: no corner file)."""
    corner_file = corners_path(results_path)
    if not corner_file.is_file():
        return [], f"no corner file {corner_file.name}"
    corners = read_corners(corner_file)
    problem = corners_problem(corner_file, corners, results_path, rows)
    return ([], problem) if problem else (_as_rows(corners), "")


# ----------------------------------------------------------------------------------------------- summary


@dataclass(frozen=True)
class Summary:
    """The aggregate of one detector × estimator × subset.

    Statistics are over the rows scored ok that hold the figure (errors need ground truth); None where
    there is none. Percentiles are numpy's (linear interpolation).

    Attributes
    ----------
    detector, estimator, subset : str
    n : int
        Rows of the group (or, with ``items``, the items expected in it).
    ok : int
        Of these, the rows scored ok.
    mean_rot_err_deg, median_rot_err_deg, p95_rot_err_deg : float or None
        Attitude error δθ against the truth, degrees.
    mean_trans_err_mm, median_trans_err_mm, p95_trans_err_mm : float or None
        ‖Δt‖ against the truth, mm.
    mean_crlb_rot_deg : float or None
        Mean of the rows' CRLB mean δθ, degrees.
    mean_reproj_rms_px : float or None
        Mean reprojection RMS, pixels.
    mean_photometric_crlb_rot_deg : float or None
        Mean of the rows' photometric bound (``photometric_crlb_rot_deg``: the least mean δθ any detector +
        estimator can reach on the item's pixels), degrees, over the rows scored ok that have one.
    pipeline_efficiency : float or None
        Mean δθ over the mean photometric bound, both over the rows scored ok that have both (1 is the bound:
        the whole pipeline uses all the information in the pixels); None without such a row or with a zero
        bound.
    n_photometric : int
        The rows scored ok that have both (what :attr:`pipeline_efficiency` is over).
    """

    detector: str
    estimator: str
    subset: str
    n: int
    ok: int
    mean_rot_err_deg: float | None = None
    median_rot_err_deg: float | None = None
    p95_rot_err_deg: float | None = None
    mean_trans_err_mm: float | None = None
    median_trans_err_mm: float | None = None
    p95_trans_err_mm: float | None = None
    mean_crlb_rot_deg: float | None = None
    mean_reproj_rms_px: float | None = None
    mean_photometric_crlb_rot_deg: float | None = None
    pipeline_efficiency: float | None = None
    n_photometric: int = 0

    @property
    def failures(self) -> int:
        """Rows (items) of the group not scored ok."""
        return self.n - self.ok

    @property
    def failure_rate(self) -> float:
        """``failures / n``; 1.0 for an empty group (nothing was scored)."""
        return self.failures / self.n if self.n else 1.0

    @property
    def efficiency(self) -> float | None:
        """Mean δθ over the mean CRLB (1 is the bound); None without both or with a zero bound."""
        if self.mean_rot_err_deg is None or not self.mean_crlb_rot_deg:
            return None
        return self.mean_rot_err_deg / self.mean_crlb_rot_deg


def _values(rows: Iterable[dict], column: str) -> np.ndarray:
    return np.array([r[column] for r in rows if r.get(column) is not None], dtype=np.float64)


def _statistic(values: np.ndarray, function: Callable[[np.ndarray], float]) -> float | None:
    return float(function(values)) if len(values) else None


def _p95(values: np.ndarray) -> float:
    return np.percentile(values, 95)


def summarise_group(
    detector: str, estimator: str, subset: str, rows: Iterable[dict], items: Collection[str] | None = None
) -> Summary:
    """The :class:`Summary` of ``rows``, all of one detector × estimator × subset (not checked).

    With ``items``, ``n`` is the number of those items and only their rows count: an item without an ok row
    is a failure (its detection may have given no row for this subset at all) — the gate's failure rate.
    """
    rows = list(rows)
    if items is not None:
        expected = set(items)
        rows = list({r["item"]: r for r in rows if r["item"] in expected}.values())
    good = [r for r in rows if r["ok"]]
    rot, trans = _values(good, "rot_err_deg"), _values(good, "trans_err_mm")
    paired = [r for r in good if r.get("rot_err_deg") is not None and r.get("photometric_crlb_rot_deg") is not None]
    paired_bound = _statistic(_values(paired, "photometric_crlb_rot_deg"), np.mean)
    return Summary(
        detector,
        estimator,
        subset,
        n=len(rows) if items is None else len(set(items)),
        ok=len(good),
        mean_rot_err_deg=_statistic(rot, np.mean),
        median_rot_err_deg=_statistic(rot, np.median),
        p95_rot_err_deg=_statistic(rot, _p95),
        mean_trans_err_mm=_statistic(trans, np.mean),
        median_trans_err_mm=_statistic(trans, np.median),
        p95_trans_err_mm=_statistic(trans, _p95),
        mean_crlb_rot_deg=_statistic(_values(good, "crlb_rot_deg"), np.mean),
        mean_reproj_rms_px=_statistic(_values(good, "reproj_rms_px"), np.mean),
        mean_photometric_crlb_rot_deg=_statistic(_values(good, "photometric_crlb_rot_deg"), np.mean),
        pipeline_efficiency=(
            _statistic(_values(paired, "rot_err_deg"), np.mean) / paired_bound if paired_bound else None
        ),
        n_photometric=len(paired),
    )


def summarise(rows: Iterable[dict], items: Collection[str] | None = None) -> list[Summary]:
    """One :class:`Summary` per detector × estimator × subset of ``rows`` that ran an estimator, sorted by
    (detector, estimator, subset); ``items`` as in :func:`summarise_group`."""
    groups: dict[tuple[str, str, str], list[dict]] = defaultdict(list)
    for row in rows:
        if row["estimator"]:
            groups[(row["detector"], row["estimator"], row["subset"])].append(row)
    return [summarise_group(*key, group, items) for key, group in sorted(groups.items())]


def corner_rms_by_detector(rows: Iterable[dict]) -> dict[str, float]:
    """Per detector, the mean over its items of the item's corner RMS against the truth (px): one value per
    item × detector (every row of a detection carries it); detectors with none are left out."""
    per_item: dict[str, dict[str, float]] = defaultdict(dict)
    for row in rows:
        if row.get("corner_rms_px") is not None:
            per_item[row["detector"]].setdefault(row["item"], row["corner_rms_px"])
    return {detector: float(np.mean(list(values.values()))) for detector, values in sorted(per_item.items())}


@dataclass(frozen=True)
class PhotometricCoverage:
    """Which items of a run have a photometric bound (``photometric_crlb_rot_deg``), and why the others have none.

    Attributes
    ----------
    items : int
        Distinct items of the rows.
    with_bound : int
        Of these, the items with a bound.
    reasons : tuple of (str, int)
        Each distinct ``photometric_reason`` of the items without a bound, with the number of items it is given
        for, the most common first (ties by reason); an item whose rows carry neither a bound nor a reason counts
        as ``"(no reason)"``.
    recorded : bool
        Whether any row carries a bound or a reason: False for results written before the columns existed (they
        read as empty), which then say nothing of the bound.
    """

    items: int
    with_bound: int
    reasons: tuple[tuple[str, int], ...]
    recorded: bool

    @property
    def without_bound(self) -> int:
        """Items without a bound."""
        return self.items - self.with_bound


def photometric_coverage(rows: Iterable[dict]) -> PhotometricCoverage:
    """The :class:`PhotometricCoverage` of result rows (as :func:`read_results` returns them, or as ``run``
    gives them): an item has a bound when any of its rows carries one."""
    bound: dict[str, bool] = {}
    why: dict[str, set[str]] = defaultdict(set)
    recorded = False
    for row in rows:
        value, reason = row.get("photometric_crlb_rot_deg"), row.get("photometric_reason") or ""
        recorded = recorded or value is not None or bool(reason)
        bound[row["item"]] = bound.get(row["item"], False) or value is not None
        if value is None:
            why[row["item"]].add(reason)
    counts: dict[str, int] = defaultdict(int)
    for item, has in bound.items():
        if not has:
            for reason in why[item] - {""} or {"(no reason)"}:
                counts[reason] += 1
    return PhotometricCoverage(
        items=len(bound),
        with_bound=sum(bound.values()),
        reasons=tuple(sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))),
        recorded=recorded,
    )


def failure_reasons(rows: Iterable[dict]) -> list[tuple[str, int]]:
    """Why rows failed: each distinct reason of the rows not scored ok, with its count, the most common first
    (ties by reason); a failed row without a reason counts as ``"(no reason)"``."""
    counts: dict[str, int] = defaultdict(int)
    for row in rows:
        if not row["ok"]:
            counts[row["reason"] or "(no reason)"] += 1
    return sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))
