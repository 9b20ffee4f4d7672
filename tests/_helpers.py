"""Helpers the tests import (``from _helpers import ...``); conftest.py holds only fixtures.

- :func:`random_configuration`: a random planar view in OpenCV's test protocol, exact projections.
- :func:`html_tables`: the tables of an HTML page, cell text by row, each under the id of the nearest
  element with an ``id`` before it — so a test reads the cell of one estimator's row, not a substring.
- :func:`paper_figures`: the paper's mean attitude errors as the preset file itself states them.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from checkerpose import Camera, Pose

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
