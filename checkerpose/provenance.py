"""Provenance: the versions a result is made with, in one record for every writer.

:func:`provenance` is the one source: the Monte Carlo JSON and the report carry all of it, a dataset
manifest the versions its renders depend on (checkerpose, Mitsuba, Dr.Jit), a truth file those and the
Mitsuba variant (which only the renderer knows). Versions are those of the installed distributions,
read with :mod:`importlib.metadata`, so recording them imports neither OpenCV, numba nor the renderer.
The peers whose detectors and estimators ``checkerpose[peers]`` registers (:data:`PEER_DISTRIBUTIONS`)
are recorded only where installed: a result made without them names none.
"""

from __future__ import annotations

import functools
import importlib.metadata
import os
import platform
from collections.abc import Iterable

from checkerpose import __version__

__all__ = ["NOT_INSTALLED", "PEER_DISTRIBUTIONS", "PROVENANCE_DISTRIBUTIONS", "provenance"]

#: The distributions whose versions :func:`provenance` records, by key (the first one installed is taken).
PROVENANCE_DISTRIBUTIONS: dict[str, tuple[str, ...]] = {
    "numpy": ("numpy",),
    "scipy": ("scipy",),
    "numba": ("numba",),
    "opencv": ("opencv-contrib-python-headless", "opencv-contrib-python", "opencv-python-headless", "opencv-python"),
    "mitsuba": ("mitsuba",),
    "drjit": ("drjit",),
    "openexr": ("OpenEXR",),
}
#: The peers' distributions (``checkerpose[peers]``), by key: recorded after the others, each only if installed.
PEER_DISTRIBUTIONS: dict[str, tuple[str, ...]] = {
    "poselib": ("poselib",),
    "pycolmap": ("pycolmap",),
    "libcbdetect": ("libCBDetect",),
    "chess_corners": ("chess_corners",),
}
#: The version recorded for a distribution that is not installed.
NOT_INSTALLED = "not installed"


def _installed_version(distributions: tuple[str, ...]) -> str:
    for distribution in distributions:
        try:
            return importlib.metadata.version(distribution)
        except importlib.metadata.PackageNotFoundError:
            continue
    return NOT_INSTALLED


@functools.cache
def _provenance() -> tuple[tuple[str, str], ...]:
    return (
        ("checkerpose", __version__),
        ("python", platform.python_version()),
        *((key, _installed_version(names)) for key, names in PROVENANCE_DISTRIBUTIONS.items()),
        *(
            (key, version)
            for key, names in PEER_DISTRIBUTIONS.items()
            if (version := _installed_version(names)) != NOT_INSTALLED
        ),
        ("machine", f"{platform.machine()} {platform.system()}, {os.cpu_count()} cores"),
    )


def provenance(keys: Iterable[str] | None = None) -> dict[str, str]:
    """The versions a result is made with.

    Parameters
    ----------
    keys : iterable of str, optional
        The entries wanted, in this order (e.g. ``("checkerpose", "mitsuba", "drjit")``); all by default.

    Returns
    -------
    dict of str to str
        ``checkerpose`` (its ``__version__``), ``python``, the versions of the installed distributions
        :data:`PROVENANCE_DISTRIBUTIONS` names (numpy, scipy, numba, opencv, mitsuba, drjit, openexr;
        :data:`NOT_INSTALLED` for one that is not), the versions of the peers :data:`PEER_DISTRIBUTIONS` names
        that are installed (poselib, pycolmap, libcbdetect, chess_corners; absent otherwise) and ``machine``
        (architecture, system, cores).

    Raises
    ------
    ValueError
        A key that is not one of those; a peer's key where that peer is not installed says so.
    """
    record = dict(_provenance())
    if keys is None:
        return record
    keys = tuple(keys)
    absent = [key for key in keys if key in PEER_DISTRIBUTIONS and key not in record]
    if absent:
        raise ValueError(
            f"provenance keys {absent} name peers that are not installed here (install checkerpose[peers]); "
            f"expected keys among {list(record)}"
        )
    unknown = [key for key in keys if key not in record]
    if unknown:
        raise ValueError(f"expected provenance keys among {list(record)}, found {unknown}")
    return {key: record[key] for key in keys}
