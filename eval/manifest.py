"""The one reader of a dataset folder's ``manifest.json`` (and its ``failures.json``).

``checkerpose generate`` writes the manifest (:mod:`checkerpose.eval.dataset`); generate itself (to know
which files it owns), ``run`` (to know which items to expect) and ``report`` (for the image size and the
provenance) read it here. This module imports no stage: reading a manifest loads no renderer,
detector or estimator.

A manifest is *foreign* when it is not checkerpose's (not JSON, not an object, another schema) and
*damaged* when it is checkerpose's but a key cannot be trusted; both raise :class:`ManifestError`,
whose ``foreign`` attribute tells them apart, so that each caller can say what it does about it (a
damaged one's ``document`` is the JSON object as read, for a caller that can still use a key of it).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

from checkerpose.io import JSONFileError, is_integer, json_kind, read_json, relative_path

__all__ = [
    "FAILURES_FILE",
    "ITEM_ID",
    "MANIFEST_FILE",
    "MANIFEST_SCHEMA",
    "MANIFEST_SCHEMA_PREFIX",
    "SENSOR_FORMATS",
    "Manifest",
    "ManifestError",
    "read_failures",
    "read_manifest",
]

MANIFEST_SCHEMA = "checkerpose.dataset/1"
#: Every version of the manifest's schema starts so; any other ``schema`` is another tool's file.
MANIFEST_SCHEMA_PREFIX = "checkerpose.dataset/"
MANIFEST_FILE = "manifest.json"
#: Beside the manifest: item id → why it could not be made (written only when some failed).
FAILURES_FILE = "failures.json"
#: An item's id: its index, zero-padded to six digits (more past a million items).
ITEM_ID = re.compile(r"[0-9]{6,}")
#: What the items' sensor images may be written as.
SENSOR_FORMATS = ("png", "exr")


class ManifestError(ValueError):
    """A ``manifest.json`` that is not checkerpose's (``foreign``) or is damaged; the message names the file
    and, for a damaged one, the key, what was expected and what was found.

    Attributes
    ----------
    path : Path
        The manifest.
    foreign : bool
        True when the file is not a checkerpose manifest at all (not JSON, not an object, another schema).
    document : dict or None
        A damaged manifest's JSON object as read (None for a foreign one).
    """

    def __init__(self, path: Path, message: str, foreign: bool, document: dict | None = None):
        self.path, self.foreign, self.document = path, foreign, document
        super().__init__(message)


@dataclass(frozen=True)
class Manifest:
    """A dataset folder's manifest, read and checked.

    Attributes
    ----------
    path : Path
        The ``manifest.json`` it was read from.
    schema : str
        ``checkerpose.dataset/N``.
    name : str
        The dataset's name (``""`` if the manifest names none).
    config : dict
        The dataset config as parsed from its TOML (every section; ``config["camera"]`` has positive
        integer ``width`` and ``height``).
    config_sha256 : str or None
        SHA-256 of the config's canonical JSON.
    seed, count : int or None
        The root seed and the item count.
    items : tuple of str
        The ids (:data:`ITEM_ID`) of every item the dataset is to have — each index below its count, made or
        not: the files checkerpose owns in the folder are these items' (a failed item's renders included,
        so that ``force`` removes them and a resume does not take them for a user's), and ``run`` fails an
        item listed here that has no JSON, or one that ``failures.json`` names, with its reason. Which items
        could not be made is ``failures``, not this list.
    sensor_format : {"png", "exr"}
        How the items' sensor images are written (manifests older than the key: their config's
        ``[sensor].format``, ``png`` by default).
    files : tuple of str
        Every other path checkerpose wrote (or is writing) in the folder, relative to it.
    files_recorded : bool
        False for a manifest written before ``files`` was recorded: ``failures.json`` and the BOP export
        may be checkerpose's then although ``files`` is empty.
    versions : dict of str to str
        The versions of checkerpose, Mitsuba and Dr.Jit that rendered the items.
    failures : dict of str to str
        ``failures.json`` beside the manifest: item id → why it could not be made (empty when there is
        none, or when it is not a JSON object).
    document : dict
        The manifest's JSON as read, for a writer that updates one key and keeps the rest.
    """

    path: Path
    schema: str
    name: str
    config: dict
    config_sha256: str | None
    seed: int | None
    count: int | None
    items: tuple[str, ...]
    sensor_format: str
    files: tuple[str, ...]
    files_recorded: bool
    versions: dict
    failures: dict = field(default_factory=dict)
    document: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def width(self) -> int:
        """The items' image width (px), ``config.camera.width``."""
        return self.config["camera"]["width"]

    @property
    def height(self) -> int:
        """The items' image height (px), ``config.camera.height``."""
        return self.config["camera"]["height"]


def _file_problem(name: object) -> str:
    """Why a ``files`` entry is not a POSIX path below the folder ("" when it is)."""
    if isinstance(name, str) and "\\" in name:
        return f"{name!r} has a backslash (expected '/' between folders)"
    try:
        relative_path(name)
    except ValueError as error:
        return str(error)
    return ""


def _sensor_format(document: dict) -> object:
    """The sensor format a manifest names; older manifests: their config's ``[sensor].format`` (png)."""
    if "sensor_format" in document:
        return document["sensor_format"]
    config = document.get("config")
    sensor = config.get("sensor", {}) if isinstance(config, dict) else None
    return sensor.get("format", "png") if isinstance(sensor, dict) else None


def _damage(document: dict) -> str:
    """What is wrong with a checkerpose manifest's keys, as "key 'K': expected …, found …"; "" if nothing."""
    config = document.get("config")
    if not isinstance(config, dict):
        return f"key 'config': expected an object with 'config.camera', found {config!r:.80}"
    camera = config.get("camera")
    if not isinstance(camera, dict):
        return f"key 'config.camera': expected an object, found {camera!r:.80}"
    for key in ("width", "height"):
        value = camera.get(key)
        if not is_integer(value) or value < 1:
            return f"key 'config.camera.{key}': expected a positive integer (pixels), found {value!r}"
    items = document.get("items")
    if not isinstance(items, list) or not all(isinstance(i, str) and ITEM_ID.fullmatch(i) for i in items):
        return f"key 'items': expected a list of item ids (6 or more digits), found {items!r:.80}"
    sensor_format = _sensor_format(document)
    if sensor_format not in SENSOR_FORMATS:
        return f"key 'sensor_format': expected one of {list(SENSOR_FORMATS)}, found {sensor_format!r}"
    files = document.get("files", [])
    if not isinstance(files, list):
        return f"key 'files': expected a list of paths inside the folder, found {json_kind(files)}"
    for k, name in enumerate(files):
        problem = _file_problem(name)
        if problem:
            return f"key 'files[{k}]': {problem}"
    for key, test, expected in (
        ("versions", lambda v: isinstance(v, dict), "an object"),
        ("name", lambda v: isinstance(v, str), "a string"),
        ("config_sha256", lambda v: isinstance(v, str), "a string"),
        ("seed", is_integer, "an integer"),
        ("count", is_integer, "an integer"),
    ):
        if key in document and not test(document[key]):
            return f"key '{key}': expected {expected}, found {document[key]!r:.80}"
    return ""


def read_failures(folder: Path | str) -> dict[str, str]:
    """``failures.json`` beside a manifest: item id → why it could not be made; empty when there is none or it
    is not a JSON object."""
    try:
        document = read_json(Path(folder) / FAILURES_FILE, "the list of failed items")
    except (FileNotFoundError, JSONFileError):
        return {}
    return {str(k): str(v) for k, v in document.items()} if isinstance(document, dict) else {}


def read_manifest(folder: Path | str) -> Manifest | None:
    """The checkerpose manifest of a dataset folder; None when the folder has no ``manifest.json``.

    Parameters
    ----------
    folder : path
        A folder ``checkerpose generate`` may have written.

    Returns
    -------
    Manifest or None

    Raises
    ------
    ManifestError
        ``foreign`` when ``manifest.json`` is not checkerpose's: it cannot be read, is not JSON, is not an
        object, or its ``schema`` does not start with :data:`MANIFEST_SCHEMA_PREFIX`. Otherwise damaged: a
        key of the wrong kind (the message names it), so that the files the manifest says checkerpose
        wrote cannot be trusted.
    """
    path = Path(folder) / MANIFEST_FILE
    if not path.exists() and not path.is_symlink():
        return None

    def foreign(why: str) -> ManifestError:
        return ManifestError(path, f"{path} is not a checkerpose dataset manifest ({why})", foreign=True)

    try:
        document = read_json(path, "the dataset manifest")
    except FileNotFoundError:  # a symbolic link to nothing
        raise foreign("a symbolic link to a file that does not exist") from None
    except JSONFileError as error:
        raise foreign(f"not JSON: {error.problem}") from None
    if not isinstance(document, dict):
        raise foreign(f"expected a JSON object, found {json_kind(document)}")
    schema = document.get("schema")
    if not isinstance(schema, str) or not schema.startswith(MANIFEST_SCHEMA_PREFIX):
        found = f"{schema!r}" if "schema" in document else "no schema"
        raise foreign(f"key 'schema': expected '{MANIFEST_SCHEMA_PREFIX}N', found {found}")
    damage = _damage(document)
    if damage:
        raise ManifestError(path, f"{path} is damaged: {damage}", foreign=False, document=document)
    return Manifest(
        path=path,
        schema=schema,
        name=document.get("name", ""),
        config=document["config"],
        config_sha256=document.get("config_sha256"),
        seed=document.get("seed"),
        count=document.get("count"),
        items=tuple(document["items"]),
        sensor_format=_sensor_format(document),
        files=tuple(document.get("files", [])),
        files_recorded="files" in document,
        versions=document.get("versions", {}),
        failures=read_failures(path.parent),
        document=document,
    )
