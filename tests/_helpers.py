"""Helpers the tests import (``from _helpers import ...``); conftest.py holds only fixtures.

- :func:`random_configuration`: a random planar view in OpenCV's test protocol, exact projections.
- :func:`html_tables`: the tables of an HTML page, cell text by row, each under the id of the nearest
  element with an ``id`` before it — so a test reads the cell of one estimator's row, not a substring.
- :func:`paper_figures`: the paper's mean attitude errors as the preset file itself states them.
- :func:`synthetic_results`: RESULTS.csv and its corner file of a made-up run (seeded), as ``run`` writes them.
- :func:`offline_chromium` and :func:`open_offline`: Playwright driving the system's Chromium, every request but
  the page's own file refused, console messages and page errors collected.
"""

from __future__ import annotations

import contextlib
import csv
import math
import shutil
import time
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, field
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from checkerpose import Camera, Pose
from checkerpose.eval import results as results_module

PRESETS = Path(__file__).resolve().parents[1] / "eval" / "presets"


@dataclass
class Configuration:
    camera: Camera
    pose: Pose
    object_points: np.ndarray  # (N, 3), z = 0
    image_points: np.ndarray  # (N, 2), exact


def random_configuration(rng: np.random.Generator, n_points: int = 30, max_tilt_deg: float = 80.0) -> Configuration:
    """OpenCV's planar protocol: points in [-1, 1]², a random pose in front, random intrinsics.

    The pose is an independent reference: a uniformly random rotation from
    scipy (its target normal kept within ``max_tilt_deg`` of the optical
    axis, either facing the camera or not) and a translation with depth 3–10.
    """
    camera = Camera(
        fx=rng.uniform(400, 2000),
        fy=rng.uniform(400, 2000),
        cx=rng.uniform(200, 440),
        cy=rng.uniform(150, 330),
        width=640,
        height=480,
    )
    while True:
        R = Rotation.random(random_state=rng).as_matrix()
        if abs(R[2, 2]) >= np.cos(np.radians(max_tilt_deg)):
            break
    t = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(3, 10)])
    obj = np.column_stack([rng.uniform(-1, 1, (n_points, 2)), np.zeros(n_points)])
    camera_points = obj @ R.T + t
    u = camera.fx * camera_points[:, 0] / camera_points[:, 2] + camera.cx
    v = camera.fy * camera_points[:, 1] / camera_points[:, 2] + camera.cy
    return Configuration(camera, Pose(R, t), obj, np.column_stack([u, v]))


def paper_figures(preset: str = "horn1999") -> dict[str, float]:
    """The ``[paper]`` table of a Monte Carlo preset file: mean attitude error (deg) by estimator."""
    with open(PRESETS / f"{preset}.toml", "rb") as stream:
        return {name: float(value) for name, value in tomllib.load(stream)["paper"].items()}


@dataclass
class Table:
    """One HTML table: the id it stands under, its header cells and its body rows (cell text)."""

    section: str | None
    header: list[str]
    rows: list[list[str]]

    def row(self, first_cell: str) -> dict[str, str]:
        """The one row whose first cell is ``first_cell``, as {header: cell}."""
        matches = [row for row in self.rows if row and row[0] == first_cell]
        assert len(matches) == 1, f"expected one row {first_cell!r} in table {self.section!r}, found {len(matches)}"
        return dict(zip(self.header, matches[0], strict=True))


class _TableParser(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tables: list[Table] = []
        self._section: str | None = None
        self._row: list[str] | None = None
        self._cell: list[str] | None = None
        self._in_header = False

    def handle_starttag(self, tag, attrs):
        attributes = dict(attrs)
        if tag == "table":
            self.tables.append(Table(self._section, [], []))
        elif "id" in attributes:
            self._section = attributes["id"]
        if tag == "thead":
            self._in_header = True
        elif tag == "tr":
            self._row = []
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None and self._row is not None:
            self._row.append("".join(self._cell).strip())
            self._cell = None
        elif tag == "tr" and self._row is not None and self.tables:
            table = self.tables[-1]
            if self._in_header:
                table.header = self._row
            else:
                table.rows.append(self._row)
            self._row = None
        elif tag == "thead":
            self._in_header = False

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def html_tables(html: str) -> list[Table]:
    """Every ``<table>`` of a page, in order (see :class:`Table`)."""
    parser = _TableParser()
    parser.feed(html)
    return parser.tables


# ----------------------------------------------------------------------------------------------- results

DETECTORS = ("classic", "sb")
#: (subset, points, estimators) of one detection, as run scores a 9×8 board (56 inner corners)
SUBSET_PLAN = (
    ("all", 56, ("perspective", "projective")),
    ("outer4", 4, ("perspective", "projective", "church4")),
    ("three", 3, ("church",)),
)
RESULT_FIELDS = tuple(dict.fromkeys((*results_module.COLUMNS, "run_id")))
CORNER_FIELDS = tuple(dict.fromkeys((*results_module.CORNER_COLUMNS, "run_id")))


def synthetic_results(
    folder: Path,
    items: int = 4,
    corners: int = 56,
    seed: int = 0,
    run_id: str = "",
    corner_run_id: str | None = None,
    name: str = "results.csv",
) -> tuple[Path, list[dict], list[dict]]:
    """RESULTS.csv and RESULTS_corners.csv of a made-up run: every row ok, errors near a made-up CRLB."""
    rng = np.random.default_rng(seed)
    rows, corner_rows = [], []
    for i in range(items):
        item = f"{i:06d}"
        tilt, distance = rng.uniform(20, 45), rng.uniform(600, 800)
        for detector in DETECTORS:
            sigma = rng.uniform(0.02, 0.1)
            for subset, n, estimators in SUBSET_PLAN:
                crlb = sigma * rng.uniform(0.2, 0.6) * math.sqrt(corners / n)
                for estimator in estimators:
                    rows.append(
                        {
                            "item": item,
                            "detector": detector,
                            "estimator": estimator,
                            "subset": subset,
                            "n_points": n,
                            "ok": "true",
                            "rot_err_deg": crlb * rng.lognormal(0, 0.5),
                            "trans_err_mm": rng.lognormal(-3, 1),
                            "crlb_rot_deg": crlb,
                            "corner_sigma_px": sigma,
                            "corner_rms_px": sigma * math.sqrt(2),
                            "detect_status": "ok",
                            "tilt_deg": tilt,
                            "distance_mm": distance,
                            "image": f"{item}.png",
                            "run_id": run_id,
                        }
                    )
            u0, v0 = rng.uniform(100, 400), rng.uniform(100, 300)
            for k in range(corners):
                corner_rows.append(
                    {
                        "item": item,
                        "detector": detector,
                        "corner": k,
                        "u_true": u0 + 20 * (k % 8),
                        "v_true": v0 + 20 * (k // 8),
                        "du": rng.normal(0.01, sigma),
                        "dv": rng.normal(-0.01, sigma),
                        "run_id": run_id if corner_run_id is None else corner_run_id,
                    }
                )
    results = folder / name
    write_table(results, RESULT_FIELDS, rows)
    write_table(results_module.corners_path(results), CORNER_FIELDS, corner_rows)
    return results, rows, corner_rows


def write_table(path: Path, fields: tuple[str, ...], rows: list[dict]) -> Path:
    with open(path, "w", newline="") as stream:
        writer = csv.DictWriter(stream, fieldnames=list(fields), extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})
    return path


# ----------------------------------------------------------------------------------------------- a browser


@contextlib.contextmanager
def offline_chromium() -> Iterator:
    """A Playwright browser: the system's Chromium (Playwright downloads none), closed on exit."""
    from playwright.sync_api import sync_playwright

    path = shutil.which("chromium") or shutil.which("chromium-browser")
    assert path, (
        "Chromium is needed for this test: `make test` installs Debian's chromium as root; or apt-get install chromium"
    )
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=path, args=["--no-sandbox"])
        try:
            yield browser
        finally:
            browser.close()


@dataclass
class OpenedPage:
    """A page opened by :func:`open_offline`: the Playwright page, what it logged and what it asked for."""

    page: object
    messages: list[str] = field(default_factory=list)  # console messages, "type: text"
    errors: list[str] = field(default_factory=list)  # uncaught exceptions
    refused: list[str] = field(default_factory=list)  # requests other than the page's own file
    load_seconds: float = 0.0


def open_offline(browser, path: Path, width: int = 1280, height: int = 800) -> OpenedPage:
    """Open ``path`` in a new page of ``width`` × ``height`` CSS pixels with every request but ``path`` itself
    aborted, and wait until its script has run (``<body data-ready="1">``)."""
    page = browser.new_page(viewport={"width": width, "height": height})
    opened = OpenedPage(page)
    page.on("console", lambda message: opened.messages.append(f"{message.type}: {message.text}"))
    page.on("pageerror", lambda error: opened.errors.append(str(error)))
    own = path.resolve().as_uri()

    def route(request_route) -> None:
        url = request_route.request.url
        if url == own or url.startswith("data:"):
            request_route.continue_()
        else:
            opened.refused.append(url)
            request_route.abort()

    page.route("**/*", route)
    start = time.perf_counter()
    page.goto(own)
    page.wait_for_selector("body[data-ready='1']", state="attached", timeout=30_000)
    opened.load_seconds = time.perf_counter() - start
    return opened
