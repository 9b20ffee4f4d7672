"""Reading the reports' inputs safely: files only from inside the dataset folder, truth corners checked,
sensor images as 8-bit grey for thumbnails.

Shared by the error report, its per-item sections, the comparison and the gate's HTML; every problem is a
:class:`ReportError` (a ValueError) naming the file and the key, or a reason returned to be shown.
"""

from __future__ import annotations

import unicodedata
from pathlib import Path

import numpy as np

from checkerpose.eval.results import ResultsError
from checkerpose.io import JSONFileError, WordedError, path_inside, read_json

__all__ = ["ReportError", "grey8", "inside", "isolate", "read_json_file", "read_table", "truth_corners"]


class ReportError(WordedError, ValueError):
    """An input of the report is not what it should be; the message names the file and the column or key
    (a :class:`~checkerpose.io.WordedError`: it may name the arguments ``out_path`` and ``dataset``)."""


def read_table(reader, path: Path):
    """``reader(path)`` (:func:`~checkerpose.eval.results.read_results` or
    :func:`~checkerpose.eval.results.read_corners`), its :class:`~checkerpose.eval.results.ResultsError` raised
    as the report's :class:`ReportError` with the same message."""
    try:
        return reader(path)
    except ResultsError as error:
        raise ReportError(str(error)) from error


def read_json_file(path: Path, what: str):
    """The document of a strict JSON file (:func:`checkerpose.io.read_json`); :class:`ReportError` otherwise."""
    try:
        return read_json(path, what)
    except FileNotFoundError as error:
        raise ReportError(f"cannot read {what} {path}: no such file") from error
    except JSONFileError as error:
        raise ReportError(str(error)) from error


def inside(folder: Path, name: str) -> tuple[Path | None, str]:
    """``folder / name`` if that file lies inside ``folder`` (:func:`checkerpose.io.path_inside`); else None
    and why."""
    if not name:
        return None, "no image named"
    try:
        path = path_inside(folder, name)
    except ValueError as error:
        return None, f"{name!r} is not a file inside the dataset folder ({error}), not read"
    if not path.is_file():
        return None, f"{name!r} is not in {folder}"
    return path.resolve(), ""


def truth_corners(path: Path) -> np.ndarray:
    """The truth file's ``corners``, shape (N, 2), pixels; :class:`ReportError` where they are not N finite
    [u, v] pairs."""
    truth = read_json_file(path, "the ground truth")
    corners = truth.get("corners") if isinstance(truth, dict) else None
    try:
        array = np.asarray(corners, dtype=np.float64)
    except (TypeError, ValueError):
        array = np.empty((0,))
    if array.ndim != 2 or array.shape[1] != 2 or not len(array) or not np.isfinite(array).all():
        raise ReportError(
            f"{path}: key 'corners': expected a list of [u, v] pixel positions, found "
            f"{'no such key' if corners is None else repr(corners)[:80]}"
        )
    return array


def grey8(image: np.ndarray) -> np.ndarray:
    """An 8-bit copy of a grey sensor image (H, W): 8-bit as is, 16-bit by its top byte, float (EXR) stretched
    from its minimum to its maximum."""
    if image.dtype == np.uint8:
        return image
    if image.dtype == np.uint16:
        return (image >> 8).astype(np.uint8)
    low, high = float(image.min()), float(image.max())
    return np.clip((image - low) * (255.0 / max(high - low, 1e-12)), 0, 255).astype(np.uint8)


#: Bidirectional classes that can reorder the text around a name: right-to-left letters and digits, and the
#: explicit embeddings, overrides and isolates (Unicode's UAX #9).
_BIDI_CLASSES = frozenset({"R", "AL", "AN", "LRE", "RLE", "LRO", "RLO", "PDF", "LRI", "RLI", "FSI", "PDI"})
_FIRST_STRONG_ISOLATE, _POP_DIRECTIONAL_ISOLATE = "\u2068", "\u2069"
_ISOLATE_INITIATORS = frozenset("\u2066\u2067\u2068")


def isolate(name: str) -> str:
    """``name`` as it should be embedded in a sentence: unchanged where it holds no right-to-left character
    and no bidi control, else wrapped in FIRST STRONG ISOLATE … POP DIRECTIONAL ISOLATE (U+2068 … U+2069) so
    that it cannot reorder the rest of the sentence (a detector named "a\u202eb", a right-to-left override,
    would otherwise reverse everything after it).

    The wrapping holds against the name's own isolates: a stray POP DIRECTIONAL ISOLATE inside the name,
    which would close the wrapping early, is matched by one more FIRST STRONG ISOLATE before it, and every
    isolate the name leaves open is closed after it (a closing PDI also ends the name's embeddings and
    overrides).

    Parameters
    ----------
    name : str
        A detector, estimator, subset or item name, or a failure's reason.

    Returns
    -------
    str
        ``name``, or ``"\u2068" * k + name + "\u2069" * m`` (k = 1 + the name's stray PDIs, m the isolates
        open at its end).
    """
    text = str(name)
    if not any(unicodedata.bidirectional(ch) in _BIDI_CLASSES for ch in text):
        return text
    depth = stray = 0
    for ch in text:
        if ch in _ISOLATE_INITIATORS:
            depth += 1
        elif ch == _POP_DIRECTIONAL_ISOLATE:
            if depth:
                depth -= 1
            else:
                stray += 1
    return _FIRST_STRONG_ISOLATE * (1 + stray) + text + _POP_DIRECTIONAL_ISOLATE * (1 + depth)
