"""What every figure of the reports shares: a pyplot-free matplotlib figure, inline SVG, a colour-blind-safe
palette, literal text and log axes labelled with plain numbers.

Figures are drawn with :class:`matplotlib.figure.Figure` (no pyplot: no global state, thread-safe) inside
:func:`svg_context` (text kept as text, deterministic ids) and written by :func:`svg` as an inline ``<svg>``
element. Names from data are drawn through :func:`literal`, so a ``$`` never starts mathtext.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import math
import re
from collections.abc import Iterator

__all__ = [
    "KEPT_TAIL",
    "LONGEST_WORD",
    "PALETTE",
    "RASTER_ABOVE",
    "RASTER_DPI",
    "dense",
    "inline",
    "literal",
    "log_label",
    "log_scale",
    "new_figure",
    "svg",
    "svg_context",
    "unique_ids",
]

#: Okabe & Ito's colour-blind-safe palette (Color Universal Design, 2008): orange, sky blue, bluish green,
#: yellow, blue, vermillion, reddish purple, black — distinguishable with every common colour-vision deficiency.
PALETTE = ("#E69F00", "#56B4E9", "#009E73", "#F0E442", "#0072B2", "#D55E00", "#CC79A7", "#000000")
#: Artists with more points than this are rasterised inside the SVG (one image instead of one element per point).
RASTER_ABOVE = 500
RASTER_DPI = 150


@contextlib.contextmanager
def svg_context() -> Iterator[None]:
    """matplotlib's settings for the reports' SVG: text stays text (escaped by matplotlib), ids are
    deterministic (the same input gives the same file), no TeX."""
    import matplotlib

    with matplotlib.rc_context({"svg.fonttype": "none", "svg.hashsalt": "checkerpose", "text.usetex": False}):
        yield


def new_figure(**kwargs):
    """A :class:`matplotlib.figure.Figure` (keyword arguments as its own), not registered with pyplot."""
    from matplotlib.figure import Figure

    return Figure(**kwargs)


def svg(figure) -> str:
    """``figure`` as an inline ``<svg>`` element (tight bounding box, no date, rasterised parts at
    :data:`RASTER_DPI`)."""
    buffer = io.StringIO()
    figure.savefig(buffer, format="svg", bbox_inches="tight", metadata={"Date": None}, dpi=RASTER_DPI)
    return inline(buffer.getvalue())


def inline(text: str) -> str:
    """An SVG document as an inline ``<svg>`` element: no XML prolog, no RDF metadata, and its element ids
    prefixed by a hash of the document (:func:`unique_ids`), so that several figures in one HTML page never
    share an id (matplotlib numbers ``patch_1``, ``line2d_1`` … afresh in every figure)."""
    text = text[text.index("<svg") :]
    if "<metadata>" in text:  # RDF boilerplate (namespace URLs, creator): not needed inline
        text = text[: text.index("<metadata>")] + text[text.index("</metadata>") + len("</metadata>") :]
    return unique_ids(text)


_ID = re.compile(r'\bid="([^"]+)"')


def unique_ids(text: str) -> str:
    """``text`` (SVG markup) with every ``id="x"`` and every reference to it (``url(#x)``, ``href="#x"``)
    renamed ``f<hash>-x``, the hash the first 10 hex digits of the markup's SHA-1: deterministic (the same
    figure gives the same markup), different for different figures."""
    ids = set(_ID.findall(text))
    if not ids:
        return text
    prefix = "f" + hashlib.sha1(text.encode("utf-8")).hexdigest()[:10] + "-"
    reference = re.compile(
        r'(\bid="|url\(#|href="#)(' + "|".join(re.escape(i) for i in sorted(ids, key=len, reverse=True)) + r')(?=[")])'
    )
    return reference.sub(lambda m: m.group(1) + prefix + m.group(2), text)


#: A run of more characters than this without a space (a long name) is shortened in figures (ending "…");
#: tables show names whole.
LONGEST_WORD = 60
_LONG_WORD = re.compile(rf"\S{{{LONGEST_WORD + 1},}}")


#: Characters a shortened word keeps from its end (names that differ only at the end, such as
#: ``pkg.module:detect_v1`` and ``…_v2``, stay apart).
KEPT_TAIL = 20


def literal(text: object) -> str:
    """``text`` as matplotlib draws it literally: every ``$`` escaped, so no name is read as mathtext; each run
    of more than :data:`LONGEST_WORD` characters without a space shortened to that many — its head, "…" and its
    last :data:`KEPT_TAIL` characters — so that a long name cannot squeeze a figure's axes to nothing."""
    head = LONGEST_WORD - 1 - KEPT_TAIL
    text = _LONG_WORD.sub(lambda match: match.group(0)[:head] + "…" + match.group(0)[-KEPT_TAIL:], str(text))
    return text.replace("$", r"\$")


def log_label(value: float, low: float, high: float) -> str:
    """The tick label of ``value`` on a log axis spanning [low, high]: every power of ten, and 2× and 5× it
    where the axis spans little more than a decade (else no label); plain numbers, no mathtext."""
    if not (value > 0 and low > 0 and high > low):
        return ""
    mantissa = round(value / 10 ** math.floor(math.log10(value) + 1e-9), 6)
    if mantissa == 1 or (mantissa in (2, 5) and math.log10(high / low) < 1.5):
        return f"{value:g}"
    return ""


def log_scale(ax, which: str) -> None:
    """A log scale on ``ax``'s ``which`` ("x" or "y") axis labelled with plain numbers (0.01, 0.02, 0.05)."""
    from matplotlib.ticker import FuncFormatter

    getattr(ax, f"set_{which}scale")("log")
    axis = ax.xaxis if which == "x" else ax.yaxis
    formatter = FuncFormatter(lambda value, _: log_label(value, *sorted(axis.get_view_interval())))
    axis.set_major_formatter(formatter)
    axis.set_minor_formatter(formatter)


def dense(n: int) -> bool:
    """Whether an artist of ``n`` points is rasterised (more than :data:`RASTER_ABOVE`)."""
    return n > RASTER_ABOVE
