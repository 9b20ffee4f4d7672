"""Files: writing them safely, reading JSON strictly, judging the values read, resolving a name inside a
folder, and errors that name the caller's arguments.

Writing goes to a temporary name in the same folder, then an atomic rename:
an interrupted write never leaves a half-written file under the final name,
and nothing a user already has is overwritten unless ``force`` is given.
Reading JSON refuses what Python's ``json`` accepts beyond the standard
(``NaN``, ``Infinity``) and undecodable bytes. A value read from a JSON or TOML file is judged by one
set of predicates (:func:`is_finite_number`, :func:`is_integer`) and named in messages by
:func:`json_kind`. A name read from a file is turned into a path only if it stays inside its folder.

A refusal that tells the caller what to pass (``force=True``, another ``out_dir``) is a
:class:`WordedError`: its message names the argument as Python spells it, and
:meth:`WordedError.worded` names it as the caller does (the command line's ``--force``, ``--out``), so
that the library never names a command-line option and the command never re-words a message.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path, PurePath

__all__ = [
    "FORCE",
    "Argument",
    "ExistingFileError",
    "JSONFileError",
    "WordedError",
    "WordedValueError",
    "atomic_path",
    "is_finite_number",
    "is_integer",
    "json_kind",
    "path_inside",
    "read_json",
    "refuse_existing",
    "relative_path",
    "write_json",
    "write_problem",
]


@dataclass(frozen=True)
class Argument:
    """An argument of the refused call, named inside a :class:`WordedError`'s message.

    Attributes
    ----------
    name : str
        The parameter (``"force"``, ``"out_dir"``): the key a caller's wording is looked up by.
    value : object, optional
        The value to pass, if the message says one (``True`` for ``force``, ``1`` for ``workers``).
    words : str, optional
        How the library says it when that is not ``name`` or ``name=value`` (e.g. ``"the JUnit report"``).
    """

    name: str
    value: object = None
    words: str | None = None

    def library_words(self) -> str:
        """``words``, else ``name`` (``name=value`` with a value): ``force=True``, ``workers=1``, ``out_dir``."""
        if self.words is not None:
            return self.words
        return self.name if self.value is None else f"{self.name}={self.value!r}"

    def option_words(self, option: str) -> str:
        """The argument as an option spells it: ``--force`` (a value True or none), ``--workers 1``."""
        return option if self.value is None or self.value is True else f"{option} {self.value}"


#: ``force=True``, the argument most refusals name.
FORCE = Argument("force", True)


class WordedError(Exception):
    """A refusal whose message names arguments of the refused call (:class:`Argument` parts).

    ``str(error)`` names them as the library does (``force=True``); :meth:`worded` as a caller does.
    Mixed into the built-in error it is (:class:`ExistingFileError`, a ``ValueError`` of eval's).

    Parameters
    ----------
    *parts : str or Argument
        The message, text and arguments in order.
    """

    def __init__(self, *parts: str | Argument):
        self.parts = parts
        super().__init__(self.worded())

    def worded(self, options: Mapping[str, str] | None = None) -> str:
        """The message with each argument as ``options[argument.name]`` spells it (a command line's option,
        :meth:`Argument.option_words`), or as the library does where ``options`` has no entry."""
        options = options or {}
        return "".join(
            part
            if isinstance(part, str)
            else part.option_words(options[part.name])
            if part.name in options
            else part.library_words()
            for part in self.parts
        )


class ExistingFileError(WordedError, FileExistsError):
    """Something is where a write would go; the message says what and what the caller may pass.

    Attributes
    ----------
    paths : tuple of Path
        The files in the way, when they are named (else empty).
    """

    def __init__(self, *parts: str | Argument, paths: tuple[Path, ...] = ()):
        self.paths = tuple(Path(p) for p in paths)
        super().__init__(*parts)


class WordedValueError(WordedError, ValueError):
    """A ValueError (a usage error: a bad argument) whose message names arguments of the refused call."""


def refuse_existing(paths: list[Path], force: bool, what_force_does: str = "overwrite") -> None:
    """Raise :class:`ExistingFileError` naming the files (or links) that exist, unless ``force``.

    The message: ``"{paths} exist(s); pass force=True to {what_force_does}"``.
    """
    existing = [Path(p) for p in paths if Path(p).exists() or Path(p).is_symlink()]
    if existing and not force:
        raise ExistingFileError(
            f"{', '.join(map(str, existing))} exist(s); pass ", FORCE, f" to {what_force_does}", paths=tuple(existing)
        )


@contextmanager
def atomic_path(path: Path | str, force: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (same suffix); rename it onto ``path`` on success.

    Raises
    ------
    FileExistsError
        If ``path`` exists and ``force`` is false.
    """
    path = Path(path)
    refuse_existing([path], force)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(handle)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(temporary, 0o666 & ~umask)  # mkstemp's 0600 would stay on the final file
    try:
        yield Path(temporary)
        os.replace(temporary, path)
    finally:
        Path(temporary).unlink(missing_ok=True)


def write_problem(path: Path | str, append: bool = False) -> str:
    """Why ``path`` cannot be written as :func:`atomic_path` writes it (a new file in its folder, renamed onto
    it) or, with ``append``, appended to where it exists; "" where it can (:func:`os.access`, before any work).

    Returns
    -------
    str
        e.g. ``"the folder out is not writable (permission denied)"``; no argument is named.
    """
    path = Path(path)
    folder = path.parent
    if not folder.is_dir():
        return f"the folder {folder} does not exist"
    if path.is_dir():
        return "it is a folder"
    if append and path.exists():
        if not os.access(path, os.W_OK):
            return "the file is read-only (permission denied), and it is appended to"
        return ""
    if not os.access(folder, os.W_OK | os.X_OK):
        return f"the folder {folder} is not writable (permission denied)"
    return ""


def write_json(path: Path | str, document: dict, force: bool = False) -> None:
    """Write ``document`` as indented JSON (no NaN), atomically."""
    with atomic_path(path, force) as temporary:
        temporary.write_text(json.dumps(document, indent=2, allow_nan=False) + "\n")


class JSONFileError(ValueError):
    """A JSON file that cannot be read, decoded or parsed (:func:`read_json`).

    Attributes
    ----------
    path : Path
    problem : str
        What is wrong, without the file's name (e.g. ``"Expecting value: line 1 column 1 (char 0)"``).
    """

    def __init__(self, path: Path, what: str, problem: str):
        self.path, self.problem = path, problem
        super().__init__(f"cannot read {what} {path}: {problem}")


def _refuse_constant(name: str):
    raise ValueError(f"expected finite numbers (standard JSON), found the constant {name}")


def read_json(path: Path | str, what: str) -> object:
    """The document of a strict JSON file (UTF-8; no ``NaN``, ``Infinity`` or ``-Infinity``).

    Parameters
    ----------
    path : path
    what : str
        What the file is, for the message (e.g. ``"the dataset manifest"``).

    Raises
    ------
    FileNotFoundError
        If there is no file at ``path`` (unchanged, so that a caller can say how to make one).
    JSONFileError
        A ValueError, ``"cannot read {what} {path}: {problem}"``, where the file cannot be read (a folder,
        no permission), holds bytes that are not UTF-8, is not JSON, or holds a non-standard constant.
    """
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
        return json.loads(text, parse_constant=_refuse_constant)
    except FileNotFoundError:
        raise
    except OSError as error:
        raise JSONFileError(path, what, str(error.strerror or error)) from None
    except UnicodeDecodeError as error:
        raise JSONFileError(path, what, f"expected UTF-8 text, found undecodable bytes ({error})") from None
    except ValueError as error:  # json.JSONDecodeError is a ValueError, and so is a refused constant
        raise JSONFileError(path, what, str(error)) from None


def is_finite_number(value: object) -> bool:
    """Whether ``value``, read from a file, is a finite real number: an ``int`` or ``float`` (not a boolean)
    that is not NaN or ±inf and that a float holds (JSON's ``1e400`` reads as inf, and an integer of 400
    digits is beyond any float)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an int beyond the range of a float
        return False


def is_integer(value: object) -> bool:
    """Whether ``value``, read from a file, is an integer (an ``int``, not a boolean; ``3.0`` is not one)."""
    return isinstance(value, int) and not isinstance(value, bool)


def json_kind(value: object) -> str:
    """What a JSON value is, in words ("an object", "a list", "a number", …), for messages."""
    return {
        dict: "an object",
        list: "a list",
        str: "a string",
        bool: "a boolean",
        int: "a number",
        float: "a number",
        type(None): "null",
    }.get(type(value), type(value).__name__)


def relative_path(relative: object) -> PurePath:
    """``relative`` as a path that stays below the folder it is relative to, judged by its text alone.

    Raises
    ------
    ValueError
        If ``relative`` is not a non-empty string, is absolute (or has a drive), has a ``..`` part, or
        names the folder itself (``"."``).
    """
    if not isinstance(relative, str) or not relative:
        raise ValueError(f"expected a non-empty relative path, found {relative!r}")
    pure = PurePath(relative)
    if pure.is_absolute() or pure.drive:
        raise ValueError(f"expected a relative path, found the absolute path {relative!r}")
    if ".." in pure.parts:
        raise ValueError(f"expected a path that stays inside its folder, found {relative!r}, which has a '..' part")
    if not pure.parts:
        raise ValueError(f"expected a path below its folder, found {relative!r}, which names the folder itself")
    return pure


def path_inside(folder: Path | str, relative: object, *, follow_last_link: bool = True) -> Path:
    """``folder / relative`` when that names something inside ``folder``; a ValueError says why not.

    Refused: what :func:`relative_path` refuses, and a path that leads out of ``folder`` once symbolic
    links are followed (``folder``'s own links are followed too, so a folder reached through a link is
    fine).

    Parameters
    ----------
    folder : path
    relative : object
        A name read from a file (e.g. a manifest's ``files`` entry or a truth file's ``image``).
    follow_last_link : bool
        Whether the last component is followed when it is a symbolic link. False for a caller that
        acts on the link itself (removes it), never on what it points to: only its folders must lie
        inside ``folder``.

    Returns
    -------
    Path
        ``folder / relative``, not resolved.
    """
    folder = Path(folder)
    path = folder / relative_path(relative)
    reached = path.resolve() if follow_last_link else path.parent.resolve() / path.name
    if not reached.is_relative_to(folder.resolve()):
        raise ValueError(
            f"expected a path inside {folder}, found {relative!r}, which leads out of it through a "
            f"symbolic link (to {reached})"
        )
    return path
