"""The machine a benchmark ran on, for the figures' caption (shared by the bench scripts)."""

from __future__ import annotations

import os
import platform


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
