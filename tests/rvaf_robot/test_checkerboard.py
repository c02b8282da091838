"""A checkerboard description is checked where it is built: a board that no print matches, or
whose pose would be ambiguous, is an ``InvalidBoardError`` naming the value."""

from __future__ import annotations

import numpy as np
import pytest

from rvaf_robot.calibration import CalibrationError, Checkerboard, InvalidBoardError


@pytest.mark.parametrize(
    ("corners", "square", "message"),
    [
        ((1, 1), 0.025, "at least 3×3 inner corners, got 1×1"),
        ((2, 3), 0.025, "at least 3×3 inner corners, got 2×3"),
        ((0, -5), 0.025, "at least 3×3 inner corners"),
        ((7, 5), 0.025, "cols \\+ rows must be odd"),
        ((7, 6), -0.5, "square must be a side length in metres in \\(0, 1\\), got -0.5"),
        ((7, 6), 0.0, "got 0.0"),
        ((7, 6), float("nan"), "got nan"),
        ((7, 6), float("inf"), "got inf"),
        ((7, 6), 25, "got 25"),  # millimetres by mistake
        ((7, 6), "0.025", "square must be a number of metres"),
        ((7, 6), True, "square must be a number of metres"),
        ((7.0, 6), 0.025, "two integers"),
        ((7, 6, 1), 0.025, "two integers"),
        (7, 0.025, "two integers"),
        ("76", 0.025, "two integers"),
    ],
)
def test_an_invalid_board_is_refused_naming_the_value(corners, square, message) -> None:
    with pytest.raises(InvalidBoardError, match=message):
        Checkerboard(inner_corners=corners, square=square)


def test_an_invalid_board_is_a_calibration_error_and_a_value_error() -> None:
    with pytest.raises(CalibrationError):
        Checkerboard((1, 1), 0.025)
    with pytest.raises(ValueError, match="3×3"):
        Checkerboard((1, 1), 0.025)


def test_valid_boards_are_normalised() -> None:
    board = Checkerboard([np.int64(9), 6], np.float32(0.02))
    assert board.inner_corners == (9, 6)
    assert isinstance(board.square, float)
    assert board.square == pytest.approx(0.02)
