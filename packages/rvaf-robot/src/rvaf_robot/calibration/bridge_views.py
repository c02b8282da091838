"""Calibration views from a robot behind the bridge: the board held by the gripper, the arm
moved by hand (or by its pendant) between views, each view captured on request.

A view is the newest frame of the camera captured after the request (so the arm is where the
joint state says) and the tool pose from forward kinematics of that joint state. The arm must
be still while a view is taken; a view taken while it moves is refused.
"""

from __future__ import annotations

import time

import numpy as np

from rvaf_robot.arm.zenoh_arm import ZenohArm
from rvaf_robot.bridge.observer import CameraObserver
from rvaf_robot.kinematics import ArmKinematics

STILL = 0.01  # rad/s on every joint


def capture_view(
    arm: ZenohArm,
    observer: CameraObserver,
    kinematics: ArmKinematics,
    camera: str,
    *,
    timeout: float = 2.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T_base_tool, RGB image, K) of one view; ``ValueError`` if the arm moves meanwhile."""
    before = arm.joint_state()
    frames = observer.frames_after(time.time(), timeout)
    after = arm.joint_state()
    speed = max(np.abs(before.velocities).max(), np.abs(after.velocities).max())
    moved = np.abs(after.positions - before.positions).max()
    if speed > STILL or moved > 1e-3:
        raise ValueError(
            f"the arm moved while the view was taken ({speed:.3f} rad/s, {moved:.4f} rad); "
            "hold it still"
        )
    frame, _ = frames[camera]
    return kinematics.forward(after.positions), frame.rgb, frame.camera.intrinsics
