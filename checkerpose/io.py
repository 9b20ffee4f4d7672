"""Writing files safely: a temporary name in the same folder, then an atomic rename.

An interrupted write never leaves a half-written file under the final name,
and nothing a user already has is overwritten unless ``force`` is given.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_path", "write_json", "refuse_existing"]


def refuse_existing(paths: list[Path], force: bool) -> None:
    """Raise ``FileExistsError`` naming the files that exist, unless ``force``."""
    existing = [str(p) for p in paths if Path(p).exists()]
    if existing and not force:
        raise FileExistsError(f"{', '.join(existing)} exist(s); pass --force (force=True) to overwrite")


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


def write_json(path: Path | str, document: dict, force: bool = False) -> None:
    """Write ``document`` as indented JSON (no NaN), atomically."""
    with atomic_path(path, force) as temporary:
        temporary.write_text(json.dumps(document, indent=2, allow_nan=False) + "\n")
