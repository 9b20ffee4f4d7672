"""The machine a benchmark ran on, and the optional peers it compares with (shared by the bench scripts)."""

from __future__ import annotations

import importlib
import os
import platform
from importlib import metadata
from types import ModuleType


def machine(*versions: str) -> str:
    """``"<CPU model>, <cores> cores, Python x.y.z[, <versions>…]"``.

    The model is read from /proc/cpuinfo where there is one.
    """
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as stream:
            for line in stream:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return ", ".join([f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}", *versions])


def load_average() -> str:
    """``"load 0.42 0.90 0.92"`` (1, 5 and 15 minutes), or ``"load unknown"`` where the OS has none."""
    try:
        return "load " + " ".join(f"{value:.2f}" for value in os.getloadavg())
    except OSError:
        return "load unknown"


def version(distribution: str) -> str:
    """``"<distribution> x.y.z"``, or ``"<distribution> not installed"``."""
    try:
        return f"{distribution} {metadata.version(distribution)}"
    except metadata.PackageNotFoundError:
        return f"{distribution} not installed"


def optional_peer(module: str, distribution: str) -> ModuleType | None:
    """Import a peer of the optional ``peers`` extra, or say in one line that it is skipped.

    Parameters
    ----------
    module : str
        The name to import (``"poselib"``).
    distribution : str
        Its package on the index, for the message (``"poselib"``).

    Returns
    -------
    module or None
        None, after printing why, when it cannot be imported.
    """
    try:
        return importlib.import_module(module)
    except Exception as error:  # an ImportError, or a broken binary wheel raising anything else on import
        print(
            f"skipping {distribution}: cannot import {module} ({type(error).__name__}: {error}); "
            f"install the extra with pip install -e '.[peers]' (make bench does)"
        )
        return None
