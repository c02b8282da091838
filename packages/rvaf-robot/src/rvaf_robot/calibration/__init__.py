"""Calibrating cameras to the robot with a checkerboard (OpenCV; no torch, no MuJoCo).

* ``board``: ``Checkerboard`` (inner corners, square size) and its board frame;
* ``detection``: ``detect_board``, the corners of one RGB image, or why not;
* ``hand_eye``: ``calibrate_eye_to_hand`` (fixed camera, board in the gripper) and
  ``calibrate_eye_in_hand`` (wrist camera, board on the table), validated by reprojection;
* ``result``: ``CameraCalibration``, the calibration file (JSON, versioned, atomic writes);
* ``errors``: the ``CalibrationError`` family.
"""

from rvaf_robot.calibration.board import Checkerboard
from rvaf_robot.calibration.detection import BoardDetection, detect_board
from rvaf_robot.calibration.errors import (
    BoardBlurredError,
    BoardNotFoundError,
    BoardPartlyVisibleError,
    CalibrationError,
    CalibrationFileError,
    CalibrationRejectedError,
    InvalidBoardError,
    TooFewViewsError,
)
from rvaf_robot.calibration.hand_eye import (
    EYE_IN_HAND,
    EYE_TO_HAND,
    HandEyeResult,
    calibrate_eye_in_hand,
    calibrate_eye_to_hand,
)
from rvaf_robot.calibration.result import CameraCalibration

__all__ = [
    "EYE_IN_HAND",
    "EYE_TO_HAND",
    "BoardBlurredError",
    "BoardDetection",
    "BoardNotFoundError",
    "BoardPartlyVisibleError",
    "CalibrationError",
    "CalibrationFileError",
    "CalibrationRejectedError",
    "CameraCalibration",
    "Checkerboard",
    "HandEyeResult",
    "InvalidBoardError",
    "TooFewViewsError",
    "calibrate_eye_in_hand",
    "calibrate_eye_to_hand",
    "detect_board",
]
