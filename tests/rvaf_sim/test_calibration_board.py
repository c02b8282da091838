"""The simulated calibration board (``rvaf_sim.calibration_board``) and ``rvaf calibrate --robot
sim``: the board sits where its mount transform says, moves with the gripper, and a calibration
from its views finds the front camera where MuJoCo has it."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from rvaf_core.geometry import invert_transform, make_transform
from rvaf_robot.calibration import CameraCalibration
from rvaf_robot.calibration.detection import detect_board
from rvaf_robot.kinematics import ARM_JOINTS, pose_error
from rvaf_sim.calibration_board import (
    SIM_BOARD,
    board_pose_in_tool,
    build_calibration_scene,
    simulated_calibration_views,
)
from rvaf_sim.rendering import MultiCameraRenderer, mujoco_camera_params
from rvaf_sim.scene import TOOL_SITE

MAX_POSITION_ERROR = 0.003  # metres, as tests/rvaf_robot/test_calibration.py
MAX_ANGLE_ERROR = math.radians(0.3)


def test_board_geoms_lie_where_the_mount_transform_says() -> None:
    """The black squares' front corners, read back from the compiled model, sit on the board
    frame's grid through T_base_tool · T_tool_board (an independent check of the mount)."""
    model, data, T_tool_board = build_calibration_scene()
    np.testing.assert_allclose(T_tool_board, board_pose_in_tool(SIM_BOARD))
    data.qpos[[model.joint(j).qposadr[0] for j in ARM_JOINTS]] = [0.3, -1.2, 1.4, -1.0, 0.7, 0.4]
    mujoco.mj_forward(model, data)
    site = model.site(TOOL_SITE).id
    T_base_tool = make_transform(data.site_xmat[site].reshape(3, 3), data.site_xpos[site])
    T_board_base = invert_transform(T_base_tool @ T_tool_board)
    geom = model.geom("calibration_board_square_0_0").id  # black, diagonally outside corner 0
    assert model.geom_contype[geom] == 0
    assert model.geom_conaffinity[geom] == 0
    centre = T_board_base[:3, :3] @ data.geom_xpos[geom] + T_board_base[:3, 3]
    axes = T_board_base[:3, :3] @ data.geom_xmat[geom].reshape(3, 3)
    half = model.geom_size[geom]
    s = SIM_BOARD.square
    # Centre at (−s/2, −s/2), the front face (−z side) in the plane z = 0, axes aligned.
    np.testing.assert_allclose(centre[:2], [-s / 2, -s / 2], atol=1e-9)
    assert centre[2] - half[2] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(np.abs(axes), np.eye(3), atol=1e-9)
    np.testing.assert_allclose(half[:2], [s / 2, s / 2])


def test_calibrate_command_writes_a_loadable_file(tmp_path, capsys) -> None:
    from rvaf_cli.commands.calibrate_command import calibrate_command

    out = tmp_path / "front.json"
    calibrate_command(
        robot="sim", camera="front", views=6, out=out, max_rms=1.0, width=640, height=480, seed=3
    )
    printed = capsys.readouterr().out
    assert f"saved to {out}" in printed
    assert "reprojection RMS" in printed
    loaded = CameraCalibration.load(out)
    model, data, _ = build_calibration_scene()
    mujoco.mj_forward(model, data)
    truth = mujoco_camera_params(model, data, "front", 640, 480)
    position_error, angle_error = pose_error(loaded.T_base_cam, truth.extrinsics)
    assert position_error <= MAX_POSITION_ERROR
    assert angle_error <= MAX_ANGLE_ERROR


def test_the_board_pixels_belong_to_the_gripper() -> None:
    """Rendered again from its joint positions, a view shows the board (the gripper's body) at
    every detected corner: the board moves with the arm, nothing hides it."""
    views = simulated_calibration_views("front", 1, seed=0)
    view = views.views[0]
    model, data, _ = build_calibration_scene()
    data.qpos[[model.joint(j).qposadr[0] for j in ARM_JOINTS]] = view.joint_positions
    mujoco.mj_forward(model, data)
    with MultiCameraRenderer(model, ["front"], 640, 480) as renderer:
        frame = renderer.render(data)["front"]
    np.testing.assert_array_equal(frame.rgb, view.rgb)
    corners = np.rint(detect_board(frame.rgb, views.board).corners).astype(int)
    gripper = model.site(TOOL_SITE).bodyid[0]
    assert (frame.segmentation[corners[:, 1], corners[:, 0]] == gripper).all()
