"""Finding the checkerboard's inner corners in an RGB image, with reasons when it cannot.

``detect_board`` converts the image to gray (RGB, as the project stores images; OpenCV's BGR is
never involved), runs OpenCV's sector-based detector (``findChessboardCornersSB``, subpixel
accurate by itself) and falls back to the classic detector refined by ``cornerSubPix``. It then

* checks the grid against the board's colours: sampled at every square's centre (through a
  homography fitted to the corners), the black squares must be darker than the white ones by
  at least ``MIN_CONTRAST`` gray levels, with at most ``MAX_WRONG_SQUARES`` of them on the wrong
  side of the midpoint, and the white margin, probed a third of a square outside the outer
  squares, must be light all round (a grid shifted by a square onto the board's edge fails
  this: the board needs a white margin of at least a third of a square); else the next
  detector is tried;
* orders the corners as the board frame defines them (``rvaf_robot.calibration.board``): of the
  four labellings of a detected grid, it keeps the one that is right-handed as seen from the
  front and puts a black square diagonally outside corner 0 (so every view agrees on the
  origin, whatever order the detector chose);
* refuses a board that is only partly in the image: its outer squares (the squared area, by a
  homography through the corners) must lie at least ``border_px`` inside the image;
* refuses a blurred board: OpenCV's ``estimateChessboardSharpness`` measures the width of the
  black-to-white edges at the corners, in pixels (about 1.5–2.5 px for a sharp image, by
  OpenCV's documentation and our renders); above ``max_edge_width_px`` (default 4 px) the view
  is refused. When no board is found at all, the image's own sharpness decides between
  "blurred" and "not found": the variance of its Laplacian, normalised by the variance of the
  gray image (a measure that does not depend on exposure), below ``min_laplacian_ratio``
  (default 0.002; a heuristic: a sharp but featureless image can score low too).

Errors: ``BoardNotFoundError``, ``BoardPartlyVisibleError`` (a subclass: some board corners are
found, or the board reaches the image border), ``BoardBlurredError``.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

from rvaf_robot.extras import MissingExtraError

try:
    import cv2
except ImportError as error:
    raise MissingExtraError("calibration", "rvaf_robot.calibration.detection", error) from error
import numpy as np

from rvaf_robot.calibration.board import Checkerboard
from rvaf_robot.calibration.errors import (
    BoardBlurredError,
    BoardNotFoundError,
    BoardPartlyVisibleError,
)

MAX_EDGE_WIDTH_PX = 4.0  # estimateChessboardSharpness: mean edge width above which we refuse
# var(Laplacian) / var(gray) below which an image without a detectable board counts as blurred:
# sharp renders of the scene score 0.013–0.2 with or without the board, a board blurred until
# the detector fails (Gaussian σ ≥ 6 px at 640×480) 0.0003–0.0005.
MIN_LAPLACIAN_RATIO = 0.002
BORDER_PX = 2.0  # the board's squared area must stay this far inside the image
MIN_CONTRAST = 40.0  # gray levels between the board's black and white squares
MAX_WRONG_SQUARES = 0.05  # fraction of squares whose colour may disagree with the board
# Detector flags, tried in turn. Not CALIB_CB_ACCURACY: with NORMALIZE_IMAGE it once snapped a
# whole row of corners onto the board's outer edge (caught by the square-colour check, below).
SB_FLAG_SETS = (
    cv2.CALIB_CB_EXHAUSTIVE,
    cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_NORMALIZE_IMAGE,
)
CLASSIC_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)


@dataclass(frozen=True)
class BoardDetection:
    """The board's inner corners in one image, in the board frame's order."""

    corners: np.ndarray  # (cols·rows, 2) float64 pixel coordinates (u, v), OpenCV's convention
    image_size: tuple[int, int]  # (width, height)
    edge_width_px: float  # estimateChessboardSharpness: mean edge width, pixels
    contrast: float  # gray levels between the black and the white squares


def to_gray(image: np.ndarray) -> np.ndarray:
    """H×W×3 uint8 RGB (or H×W gray) → H×W uint8 gray."""
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise ValueError(f"images must be uint8, got {image.dtype}")
    if image.ndim == 2:
        return np.ascontiguousarray(image)
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    raise ValueError(f"expected an H×W×3 RGB or H×W gray image, got shape {image.shape}")


def laplacian_ratio(gray: np.ndarray) -> float:
    """var(Laplacian) / var(gray): how much of the image's contrast is in fine detail."""
    variance = float(np.var(gray.astype(np.float64)))
    if variance < 1e-9:
        return 0.0
    return float(np.var(cv2.Laplacian(gray, cv2.CV_64F))) / variance


def _candidates(gray: np.ndarray, pattern: tuple[int, int]) -> Iterator[np.ndarray]:
    """Corner grids (cols·rows, 2) that the detectors report, best detector first (lazily)."""
    for flags in SB_FLAG_SETS:
        found, corners = cv2.findChessboardCornersSB(gray, pattern, flags=flags)
        if found:
            yield corners.reshape(-1, 2).astype(np.float64)
    found, corners = cv2.findChessboardCorners(gray, pattern, flags=CLASSIC_FLAGS)
    if found:
        corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), SUBPIX_CRITERIA)
        yield corners.reshape(-1, 2).astype(np.float64)


def _sample(gray: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Mean gray level of the 3×3 pixels around each (u, v) (clipped to the image)."""
    h, w = gray.shape
    u = np.clip(np.rint(uv[:, 0]).astype(int), 1, w - 2)
    v = np.clip(np.rint(uv[:, 1]).astype(int), 1, h - 2)
    total = np.zeros(len(uv))
    for du in (-1, 0, 1):
        for dv in (-1, 0, 1):
            total += gray[v + dv, u + du]
    return total / 9.0


@dataclass(frozen=True)
class _Grid:
    corners: np.ndarray  # (cols·rows, 2) in the board frame's order
    contrast: float  # mean white minus mean black square, gray levels
    wrong_squares: float  # fraction of squares on the wrong side of the black/white midpoint
    dark_margin: int  # probes just outside the squared area darker than the midpoint


def _margin_probes(board: Checkerboard) -> np.ndarray:
    """(M, 2) board-frame points a third of a square outside the squared area, one beside each
    outer square: on the white margin."""
    s = board.square
    xs = (np.arange(board.cols + 1) - 0.5) * s
    ys = (np.arange(board.rows + 1) - 0.5) * s
    low, high_x, high_y = -s - s / 3, board.cols * s + s / 3, board.rows * s + s / 3
    return np.concatenate(
        [
            np.stack([xs, np.full_like(xs, low)], -1),
            np.stack([xs, np.full_like(xs, high_y)], -1),
            np.stack([np.full_like(ys, low), ys], -1),
            np.stack([np.full_like(ys, high_x), ys], -1),
        ]
    )


def _order(gray: np.ndarray, corners: np.ndarray, board: Checkerboard) -> _Grid | None:
    """The corners relabelled to the board frame (None if they form no right-handed grid)."""
    grid = corners.reshape(board.rows, board.cols, 2)
    centres, black = board.square_centres()
    object_xy = board.object_points()[:, :2]
    best: _Grid | None = None
    for candidate in (grid, grid[:, ::-1], grid[::-1, :], grid[::-1, ::-1]):
        # Seen from the front, board x → y turns clockwise in the image (v points down).
        du = candidate[0, -1] - candidate[0, 0]
        dv = candidate[-1, 0] - candidate[0, 0]
        if du[0] * dv[1] - du[1] * dv[0] <= 0:
            continue
        flat = candidate.reshape(-1, 2)
        H, _ = cv2.findHomography(object_xy, flat)
        if H is None:
            continue
        levels = _sample(gray, cv2.perspectiveTransform(centres[None, :, :2], H)[0])
        contrast = float(levels[~black].mean() - levels[black].mean())
        if best is not None and contrast <= best.contrast:
            continue
        middle = (np.median(levels[black]) + np.median(levels[~black])) / 2
        wrong = float(np.mean(np.where(black, levels > middle, levels < middle)))
        margin = _sample(gray, cv2.perspectiveTransform(_margin_probes(board)[None], H)[0])
        best = _Grid(flat.copy(), contrast, wrong, int(np.sum(margin < middle)))
    return best


def detect_board(
    image: np.ndarray,
    board: Checkerboard,
    *,
    max_edge_width_px: float = MAX_EDGE_WIDTH_PX,
    min_laplacian_ratio: float = MIN_LAPLACIAN_RATIO,
    border_px: float = BORDER_PX,
) -> BoardDetection:
    """Find all ``board.cols × board.rows`` inner corners in ``image`` (see the module docs)."""
    gray = to_gray(image)
    h, w = gray.shape
    pattern = board.inner_corners
    found: _Grid | None = None
    rejected: _Grid | None = None
    for raw in _candidates(gray, pattern):
        grid = _order(gray, raw, board)
        if grid is None:
            continue
        H, _ = cv2.findHomography(board.object_points()[:, :2], grid.corners)
        outline = cv2.perspectiveTransform(board.outline()[None, :, :2], H)[0]
        inside = (
            (outline[:, 0] >= border_px)
            & (outline[:, 0] <= w - 1 - border_px)
            & (outline[:, 1] >= border_px)
            & (outline[:, 1] <= h - 1 - border_px)
        )
        if not inside.all():
            raise BoardPartlyVisibleError(
                f"the board's outer squares reach the image border (outline at "
                f"{np.round(outline, 1).tolist()} px in a {w}×{h} image, {border_px} px margin)"
            )
        if (
            grid.contrast >= MIN_CONTRAST
            and grid.wrong_squares <= MAX_WRONG_SQUARES
            and grid.dark_margin == 0
        ):
            found = grid
            break
        rejected = grid
    if found is None and rejected is not None:
        raise BoardNotFoundError(
            f"a {pattern[0]}×{pattern[1]} grid of corners was found but its squares do not "
            f"match the board: contrast {rejected.contrast:.0f} gray levels (≥ {MIN_CONTRAST:.0f} "
            f"wanted), {100 * rejected.wrong_squares:.0f}% of the squares of the wrong colour "
            f"(≤ {100 * MAX_WRONG_SQUARES:.0f}% allowed), {rejected.dark_margin} dark points on "
            "the white margin (0 allowed): a misdetection, bad exposure, a margin narrower than "
            "a third of a square, or another board"
        )
    if found is None:
        ratio = laplacian_ratio(gray)
        if ratio < min_laplacian_ratio:
            raise BoardBlurredError(
                f"no {pattern[0]}×{pattern[1]} board found and the image is blurred: "
                f"var(Laplacian)/var(gray) = {ratio:.4f} < {min_laplacian_ratio}"
            )
        grid = _largest_grid(gray)
        if grid is not None and min(grid) >= min(pattern) and max(grid) >= max(pattern):
            raise BoardNotFoundError(
                f"found a checkerboard of {grid[0]}×{grid[1]} inner corners, not the "
                f"{pattern[0]}×{pattern[1]} one expected: is the board's size configured right?"
            )
        if grid is not None:
            raise BoardPartlyVisibleError(
                f"only part of the {pattern[0]}×{pattern[1]} board is visible: found a grid of "
                f"{grid[0]}×{grid[1]} inner corners; bring the whole board, with its white "
                "margin, into the image"
            )
        raise BoardNotFoundError(
            f"no {pattern[0]}×{pattern[1]} checkerboard found in the {w}×{h} image (is it "
            "in view, flat, lit evenly, with a white margin around it?)"
        )
    corners, contrast = found.corners, found.contrast
    sharpness = cv2.estimateChessboardSharpness(
        gray, pattern, corners.reshape(-1, 1, 2).astype(np.float32)
    )[0]
    edge_width = float(sharpness[0])
    if not np.isfinite(edge_width) or edge_width > max_edge_width_px:
        raise BoardBlurredError(
            f"the board is blurred: mean edge width {edge_width:.2f} px > "
            f"{max_edge_width_px} px (estimateChessboardSharpness); hold it still, refocus"
        )
    return BoardDetection(corners, (w, h), edge_width, contrast)


def _largest_grid(gray: np.ndarray) -> tuple[int, int] | None:
    """(cols, rows) of the largest checkerboard grid of at least 3×3 inner corners that OpenCV
    finds (None if none): with the full board not found, the sign of a board partly in view."""
    found, _, meta = cv2.findChessboardCornersSBWithMeta(
        gray, (3, 3), cv2.CALIB_CB_LARGER | cv2.CALIB_CB_NORMALIZE_IMAGE
    )
    if not found or meta is None or meta.size == 0:
        return None
    return int(meta.shape[1]), int(meta.shape[0])
