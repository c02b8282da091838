"""The exceptions of camera calibration: one family, so a caller can catch them all at once.

Every error is a ``ValueError`` (bad input, not a bug) and its message carries the numbers that
decided it (pixels, degrees, counts), so that a log line alone says what to fix.
"""

from __future__ import annotations


class CalibrationError(ValueError):
    """Calibration could not be done, or its result is not good enough to use."""


class InvalidBoardError(CalibrationError):
    """A board description that no printed checkerboard can match, or that makes its pose
    ambiguous (too few corners, an even corner sum, a square that is not a positive length)."""


class BoardNotFoundError(CalibrationError):
    """No checkerboard of the expected size in the image."""


class BoardPartlyVisibleError(BoardNotFoundError):
    """A checkerboard is there, but not all of it: corners missing or at the image border."""


class BoardBlurredError(CalibrationError):
    """The image (or the board in it) is too blurred for accurate corners."""


class TooFewViewsError(CalibrationError):
    """Fewer views than the solver needs, or views whose rotations are too alike."""


class CalibrationRejectedError(CalibrationError):
    """A solution was found but fails validation (reprojection error above the threshold).

    ``result`` holds the rejected solution, for inspection.
    """

    def __init__(self, message: str, result: object = None) -> None:
        super().__init__(message)
        self.result = result


class CalibrationFileError(CalibrationError):
    """A calibration file that cannot be read or breaks the format."""
