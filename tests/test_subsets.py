"""The point subsets: on every board the four corner corners (hand-derived indices), on the Monte Carlo
preset the paper's square in its order, and errors that say what was expected and found."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from checkerpose import Target
from checkerpose.subsets import SUBSETS, subset_indices

PRESETS = Path(__file__).resolve().parents[1] / "eval" / "presets"


def _corner_corners(cols: int, rows: int) -> list[int]:
    """Row-major indices of the top-left, top-right, bottom-right, bottom-left inner corners."""
    return [0, cols - 1, rows * cols - 1, (rows - 1) * cols]


def _preset_boards() -> list[Target]:
    """Every board the shipped presets render: the Monte Carlo preset's, the datasets', the CI suite's."""
    boards = []
    for path in sorted(PRESETS.rglob("*.toml")):
        config = tomllib.loads(path.read_text())
        for section in (config.get("render", {}), config.get("target", {})):
            if "squares_x" in section:
                boards.append(Target(section["squares_x"], section["squares_y"], section["square_mm"]))
    return boards


def test_the_presets_have_boards():
    assert len(_preset_boards()) >= 3  # horn1999 (Monte Carlo), the two datasets, the CI suite


BOARDS = [Target(x, y, 10.0) for x in range(2, 13) for y in range(2, 13) if (x + y) % 2 and min(x, y) >= 3]


@pytest.mark.parametrize("target", BOARDS + _preset_boards(), ids=lambda t: f"{t.squares_x}x{t.squares_y}")
def test_outer4_and_three_are_the_corner_corners_of_every_board(target):
    expected = _corner_corners(*target.pattern)
    assert subset_indices(target.corners(), "outer4").tolist() == expected
    assert subset_indices(target.corners()[:, :2], "three").tolist() == expected[:3]
    assert target.outer_corner_indices().tolist() == expected
    assert subset_indices(target.corners(), "all").tolist() == list(range(len(target.corners())))


def test_the_monte_carlo_preset_square_in_its_listed_order():
    """horn1999's points are listed top-left, top-right, bottom-right, bottom-left: outer4 is 0, 1, 2, 3."""
    points = tomllib.loads((PRESETS / "horn1999.toml").read_text())["target"]["points"]
    assert subset_indices(points, "outer4").tolist() == [0, 1, 2, 3]
    assert subset_indices(points, "three").tolist() == [0, 1, 2]


def test_extreme_points_of_a_scattered_set():
    """A square turned a little, vertices A (−9, −10) top-left, B (10, −9) top-right, C (9, 10) bottom-right,
    D (−10, 9) bottom-left, shuffled among interior points: A, B, C, D by position in the array."""
    points = [[0.0, 0.0], [9.0, 10.0], [-9.0, -10.0], [1.0, 2.0], [-10.0, 9.0], [10.0, -9.0], [-1.0, 1.0]]
    assert subset_indices(points, "outer4").tolist() == [2, 5, 1, 4]
    assert subset_indices(np.column_stack([points, np.zeros(7)]), "three").tolist() == [2, 5, 1]


def test_the_names_are_the_vocabulary():
    assert SUBSETS == ("all", "visible", "outer4", "three")


def test_visible_is_the_points_found():
    points = np.column_stack([np.arange(5.0), np.zeros(5)])
    found = np.array([True, False, True, True, False])
    assert subset_indices(points, "visible", found).tolist() == [0, 2, 3]
    assert subset_indices(points, "visible").tolist() == [0, 1, 2, 3, 4]  # no mask: every point seen
    with pytest.raises(ValueError, match=r"expected found as \(5,\) booleans, found int64 of shape \(5,\)"):
        subset_indices(points, "visible", np.ones(5, int))


@pytest.mark.parametrize(
    "points, name, message",
    [
        (np.zeros((4, 2)), "four", r"expected a subset in \('all', 'visible', 'outer4', 'three'\), found 'four'"),
        (np.zeros((4,)), "all", r"expected object points of shape \(N, 2\) or \(N, 3\), found shape \(4,\)"),
        ([[0.0, np.nan], [1.0, 0.0]], "outer4", "expected finite object points, found NaN or inf"),
        (
            [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]],
            "outer4",
            "expected four distinct extreme points for the subset 'outer4'",
        ),
        (np.zeros((0, 2)), "three", "expected four distinct extreme points for the subset 'three', found no points"),
    ],
)
def test_bad_input_says_what_was_expected_and_found(points, name, message):
    with pytest.raises(ValueError, match=message):
        subset_indices(points, name)


def test_a_board_with_one_row_of_inner_corners_has_no_four_corners():
    with pytest.raises(ValueError, match=r"four distinct extreme points .* found indices \[0, 3, 3, 0\]"):
        Target(5, 2, 10.0).outer_corner_indices()
