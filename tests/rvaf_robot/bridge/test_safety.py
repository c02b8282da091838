"""The arm-side safety checks: what is refused, and that a plain safe trajectory passes."""

from __future__ import annotations

import numpy as np
import pytest

from rvaf_robot.kinematics import HOME_Q, ArmKinematics
from rvaf_robot.safety import (
    GripperLimitError,
    GripperRange,
    JointLimitError,
    SafetyConfig,
    SafetyError,
    TrajectorySizeError,
    WorkspaceBox,
    WorkspaceError,
    check_trajectory,
    check_trajectory_size,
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
    with pytest.raises(ValueError, match="must be finite"):
        WorkspaceBox((0, 0, -float("inf")), (1, 1, 1))
    with pytest.raises(ValueError, match="watchdog_timeout"):
        SafetyConfig(watchdog_timeout=0)
    with pytest.raises(ValueError, match="max_trajectory_samples"):
        SafetyConfig(max_trajectory_samples=1)
    with pytest.raises(ValueError, match="command_expiry"):
        SafetyConfig(command_expiry=0.0)


def test_the_workspace_check_names_the_first_sample_outside() -> None:
    box = WorkspaceBox((0, 0, 0), (1, 1, 1))
    points = np.full((10, 3), 0.5)
    box.check_all(points, "sample")
    points[[4, 7], 2] = [1.5, -0.5]
    with pytest.raises(WorkspaceError, match=r"sample 4: tool position \[0.5, 0.5, 1.5\]"):
        box.check_all(points, "sample")


def test_trajectories_are_bounded_in_samples_and_seconds(kinematics: ArmKinematics) -> None:
    config = SafetyConfig(max_trajectory_samples=50, max_trajectory_duration=1.0)
    check_trajectory_size(50, 1.0, config)
    with pytest.raises(TrajectorySizeError, match="51 samples; this arm takes at most 50"):
        check_trajectory_size(51, 0.25, config)
    with pytest.raises(TrajectorySizeError, match=r"lasts 1\.5 s"):
        check_trajectory_size(10, 1.5, config)
    goal = HOME_Q + np.array([0.6, 0, 0, 0, 0, 0])
    long = plan_joint_trajectory(HOME_Q, goal, kinematics.joint_limits())  # > 50 samples
    with pytest.raises(TrajectorySizeError):
        _check(kinematics, long, HOME_Q, config)


@pytest.mark.parametrize(
    ("opening", "force", "named"),
    [
        (-0.001, 10.0, "opening"),
        (0.0851, 10.0, "opening"),
        (float("nan"), 10.0, "opening"),
        (0.04, 0.0, "force"),
        (0.04, 60.5, "force"),
        (0.04, float("inf"), "force"),
    ],
)
def test_gripper_commands_outside_the_range_are_refused(
    opening: float, force: float, named: str
) -> None:
    limits = GripperRange(max_opening=0.085, max_force=60.0)
    limits.check(0.085, 60.0)
    limits.check(0.0, 1e-3)
    with pytest.raises(GripperLimitError, match=f"gripper {named}"):
        limits.check(opening, force)


def test_gripper_range_validation() -> None:
    for bad in ({"max_opening": 0.0, "max_force": 1.0}, {"max_opening": 0.1, "max_force": 0.0}):
        with pytest.raises(ValueError, match="gripper range"):
            GripperRange(**bad)
    with pytest.raises(ValueError, match="gripper range"):
        GripperRange(max_opening=0.1, max_force=float("inf"))
