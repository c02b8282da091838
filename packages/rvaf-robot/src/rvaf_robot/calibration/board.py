"""The printed checkerboard: its size and the 3-D coordinates of its inner corners.

Board frame (metres): the origin is inner corner 0, the first corner OpenCV reports; x runs
along a row of inner corners (``cols`` of them), y along a column (``rows`` of them), z = x × y
points *into* the board, away from the printed face. Seen from the front with x to the right,
y points down the image, as OpenCV's calibration examples lay out their object points.

Colours: the squares are indexed (a, b), a = 0…cols, b = 0…rows; square (a, b) covers
x ∈ [(a − 1)·s, a·s], y ∈ [(b − 1)·s, b·s] and is black when a + b is even. So the square
diagonally outside corner 0 (at negative x and y) is black. The corner detector uses this rule
to tell the origin apart from the opposite corner of the board, which is why ``cols + rows``
must be odd: a board with both counts odd or both even looks the same turned half a turn, and
its pose would be ambiguous by 180°.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rvaf_robot.calibration.errors import InvalidBoardError


@dataclass(frozen=True)
class Checkerboard:
    """A checkerboard with ``inner_corners = (cols, rows)`` and squares of ``square`` metres."""

    inner_corners: tuple[int, int]  # (cols, rows): inner corners along x and along y
    square: float  # side of one square, metres

    def __post_init__(self) -> None:
        corners = self.inner_corners
        if (
            isinstance(corners, str | bytes)
            or not hasattr(corners, "__len__")
            or len(corners) != 2
            or not all(isinstance(n, int | np.integer) and not isinstance(n, bool) for n in corners)
        ):
            raise InvalidBoardError(
                f"inner_corners must be two integers (cols, rows), got {corners!r}"
            )
        cols, rows = (int(n) for n in corners)
        # Fewer than 3 corners on a side leave too little of a grid for OpenCV's detector to
        # tell apart from background, and for solvePnP to fix the board's pose.
        if cols < 3 or rows < 3:
            raise InvalidBoardError(f"a board needs at least 3×3 inner corners, got {cols}×{rows}")
        if (cols + rows) % 2 == 0:
            raise InvalidBoardError(
                f"inner corners {cols}×{rows}: cols + rows must be odd (e.g. 7×6 or 9×6); "
                "otherwise the board looks the same turned by 180° and its origin is ambiguous"
            )
        square = self.square
        if not isinstance(square, int | float | np.integer | np.floating) or isinstance(
            square, bool
        ):
            raise InvalidBoardError(f"square must be a number of metres, got {square!r}")
        square = float(square)
        if not math.isfinite(square) or not 0.0 < square < 1.0:
            raise InvalidBoardError(
                f"square must be a side length in metres in (0, 1), got {square}"
            )
        object.__setattr__(self, "inner_corners", (cols, rows))
        object.__setattr__(self, "square", square)

    @property
    def cols(self) -> int:
        return self.inner_corners[0]

    @property
    def rows(self) -> int:
        return self.inner_corners[1]

    @property
    def corner_count(self) -> int:
        return self.cols * self.rows

    @property
    def squares(self) -> tuple[int, int]:
        """Number of squares along x and along y."""
        return self.cols + 1, self.rows + 1

    @property
    def size(self) -> tuple[float, float]:
        """Extent of the squared area (without any white margin) along x and y, metres."""
        return (self.cols + 1) * self.square, (self.rows + 1) * self.square

    def object_points(self) -> np.ndarray:
        """(cols·rows, 3) float64 inner-corner coordinates in the board frame, in OpenCV's order:
        row by row (y), and along each row x grows."""
        y, x = np.meshgrid(np.arange(self.rows), np.arange(self.cols), indexing="ij")
        points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=-1)
        return points * self.square

    def outline(self) -> np.ndarray:
        """(4, 3) corners of the squared area (the outer squares' outer corners), board frame."""
        s = self.square
        x0, y0, x1, y1 = -s, -s, self.cols * s, self.rows * s
        return np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])

    def square_is_black(self, a: int, b: int) -> bool:
        """Colour of square (a, b), a = 0…cols, b = 0…rows (see the module docstring)."""
        if not (0 <= a <= self.cols and 0 <= b <= self.rows):
            raise IndexError(f"square ({a}, {b}) is outside the {self.squares} squares")
        return (a + b) % 2 == 0

    def square_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Centres (N, 3) of every square in the board frame and whether each is black (N,)."""
        b, a = np.meshgrid(np.arange(self.rows + 1), np.arange(self.cols + 1), indexing="ij")
        a, b = a.ravel(), b.ravel()
        centres = np.stack([(a - 0.5) * self.square, (b - 0.5) * self.square, 0.0 * a], axis=-1)
        return centres, (a + b) % 2 == 0

    def to_json(self) -> dict:
        return {"inner_corners": list(self.inner_corners), "square": self.square}

    @classmethod
    def from_json(cls, data: dict) -> Checkerboard:
        return cls(inner_corners=tuple(data["inner_corners"]), square=data["square"])
