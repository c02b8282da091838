"""`rvaf calibrate --robot sim --board-corners C R --square S` calibrates with a simulated board
of that size (issue 16, point 14: they were silently ignored), and still finds the camera."""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
from typer.testing import CliRunner

from rvaf_cli.app import app
from rvaf_robot.calibration import CameraCalibration, Checkerboard
from rvaf_robot.kinematics import pose_error
from rvaf_sim.calibration_board import board_pose_in_tool, build_calibration_scene
from rvaf_sim.rendering import mujoco_camera_params

MAX_POSITION_ERROR = 0.003  # metres, as tests/rvaf_robot/test_calibration.py
MAX_ANGLE_ERROR = math.radians(0.3)


@pytest.mark.parametrize(("cols", "rows", "square"), [(9, 6, 0.02), (5, 4, 0.04)])
def test_the_simulated_board_is_the_one_the_options_describe(
    tmp_path: Path, cols: int, rows: int, square: float
) -> None:
    out = tmp_path / "front.json"
    args = ["calibrate", "--robot", "sim", "--views", "6", "--seed", "3", "--out", str(out)]
    args += ["--board-corners", str(cols), str(rows), "--square", str(square)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    calibration = CameraCalibration.load(out)
    board = Checkerboard((cols, rows), square)
    assert calibration.board == board
    # The board's mount in the file is the one of a board of this size, solved from images of it.
    position_error, angle_error = pose_error(calibration.board_pose, board_pose_in_tool(board))
    assert position_error <= MAX_POSITION_ERROR
    assert angle_error <= MAX_ANGLE_ERROR
    model, data, _ = build_calibration_scene(board)
    mujoco.mj_forward(model, data)
    truth = mujoco_camera_params(model, data, "front", 640, 480)
    position_error, angle_error = pose_error(calibration.T_base_cam, truth.extrinsics)
    assert position_error <= MAX_POSITION_ERROR
    assert angle_error <= MAX_ANGLE_ERROR
    assert np.isfinite(calibration.rms_px)
