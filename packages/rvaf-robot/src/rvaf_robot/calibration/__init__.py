"""Calibrating cameras to the robot with a checkerboard (no torch, no MuJoCo).

* ``board``: ``Checkerboard`` (inner corners, square size) and its board frame;
* ``modes``: the two set-ups, ``EYE_TO_HAND`` and ``EYE_IN_HAND``;
* ``result``: ``CameraCalibration``, the calibration file (JSON, versioned, atomic writes);
* ``errors``: the ``CalibrationError`` family;
* ``detection`` (OpenCV): ``detect_board``, the corners of one RGB image, or why not;
* ``hand_eye`` (OpenCV): ``calibrate_eye_to_hand`` (fixed camera, board in the gripper) and
  ``calibrate_eye_in_hand`` (wrist camera, board on the table), validated by reprojection;
* ``bridge_views`` (Zenoh): calibration views taken from a robot on the bridge.

This package exports the first four, which need numpy alone: a camera node reads its
calibration file without OpenCV. The solver is imported from its module
(``from rvaf_robot.calibration.hand_eye import calibrate_eye_to_hand``), which needs the
``calibration`` extra (``pip install 'rvaf-robot[calibration]'``) and says so when it is missing.
"""

from rvaf_robot.calibration.board import Checkerboard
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
from rvaf_robot.calibration.modes import EYE_IN_HAND, EYE_TO_HAND, MODES
from rvaf_robot.calibration.result import CameraCalibration

__all__ = [
    "EYE_IN_HAND",
    "EYE_TO_HAND",
    "MODES",
    "BoardBlurredError",
    "BoardNotFoundError",
    "BoardPartlyVisibleError",
    "CalibrationError",
    "CalibrationFileError",
    "CalibrationRejectedError",
    "CameraCalibration",
    "Checkerboard",
    "InvalidBoardError",
    "TooFewViewsError",
]
