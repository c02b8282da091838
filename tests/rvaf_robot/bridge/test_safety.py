"""The arm-side safety checks: what is refused, and that a plain safe trajectory passes."""

from __future__ import annotations

import numpy as np
import pytest

from rvaf_robot.kinematics import HOME_Q, ArmKinematics
from rvaf_robot.safety import (
    JointLimitError,
    SafetyConfig,
    SafetyError,
    WorkspaceBox,
    WorkspaceError,
    check_trajectory,
)
from rvaf_robot.trajectory import plan_joint_trajectory


def _check(kinematics: ArmKinematics, trajectory, current, config=None) -> None:  # type: ignore[no-untyped-def]
    check_trajectory(
        trajectory.times,
        trajectory.positions,
        trajectory.velocities,
        current,
        kinematics.joint_limits(),
        kinematics,
        config or SafetyConfig(),
    )


def _home_tool(kinematics: ArmKinematics) -> np.ndarray:
    return kinematics.forward(HOME_Q)[:3, 3]


def test_a_small_motion_inside_the_box_passes(kinematics: ArmKinematics) -> None:
    box = WorkspaceBox((-1.5, -1.5, -0.5), (1.5, 1.5, 1.5))
    goal = HOME_Q + np.array([0.2, -0.1, 0.1, 0.0, 0.0, 0.3])
    trajectory = plan_joint_trajectory(HOME_Q, goal, kinematics.joint_limits())
    _check(kinematics, trajectory, HOME_Q, SafetyConfig(workspace=box))


def test_leaving_the_box_is_refused_not_clamped(kinematics: ArmKinematics) -> None:
    tool = _home_tool(kinematics)
    # A box that holds the start but not where the shoulder pan swings the tool to.
    box = WorkspaceBox(tuple(tool - 0.05), tuple(tool + 0.05))
    goal = HOME_Q + np.array([0.8, 0, 0, 0, 0, 0])
    trajectory = plan_joint_trajectory(HOME_Q, goal, kinematics.joint_limits())
    with pytest.raises(WorkspaceError, match="outside the workspace box"):
        _check(kinematics, trajectory, HOME_Q, SafetyConfig(workspace=box))


def test_a_trajectory_that_starts_elsewhere_is_refused(kinematics: ArmKinematics) -> None:
    trajectory = plan_joint_trajectory(HOME_Q, HOME_Q + 0.1, kinematics.joint_limits())
    with pytest.raises(SafetyError, match="starts"):
        _check(kinematics, trajectory, HOME_Q + 0.2)


def test_joint_position_and_velocity_limits(kinematics: ArmKinematics) -> None:
    limits = kinematics.joint_limits()
    config = SafetyConfig(workspace=WorkspaceBox((-2, -2, -2), (2, 2, 2)))
    trajectory = plan_joint_trajectory(HOME_Q, HOME_Q + 0.3, limits)
    beyond = trajectory.positions.copy()
    beyond[-1, 0] = limits.upper[0] + 0.1
    with pytest.raises(JointLimitError, match="shoulder_pan"):
        check_trajectory(
            trajectory.times, beyond, trajectory.velocities, HOME_Q, limits, kinematics, config
        )
    fast = trajectory.velocities.copy()
    fast[5, 2] = limits.velocity[2] * 2
    with pytest.raises(JointLimitError, match="commanded velocity of elbow"):
        check_trajectory(
            trajectory.times, trajectory.positions, fast, HOME_Q, limits, kinematics, config
        )
    # Positions that jump although the velocities claim rest.
    jump = trajectory.positions.copy()
    jump[1:, 3] += 0.2
    with pytest.raises(JointLimitError, match="implied velocity of wrist_1"):
        check_trajectory(
            trajectory.times, jump, trajectory.velocities, HOME_Q, limits, kinematics, config
        )


def test_box_and_config_validation() -> None:
    with pytest.raises(ValueError, match="lower < upper"):
        WorkspaceBox((0, 0, 0), (1, -1, 1))
    with pytest.raises(ValueError, match="watchdog_timeout"):
        SafetyConfig(watchdog_timeout=0)
