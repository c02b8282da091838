"""ruckig trajectories: right end states, limits at every sample, 200 Hz, chaining, bad input."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from rvaf_robot.kinematics import HOME_Q, ArmKinematics
from rvaf_robot.trajectory import JointLimits, plan_joint_trajectory, plan_through_waypoints

SLACK = 1e-6  # relative tolerance on the limits at the samples


def _assert_within(trajectory, limits: JointLimits) -> None:
    assert np.all(np.abs(trajectory.velocities) <= limits.velocity * (1 + SLACK))
    assert np.all(np.abs(trajectory.accelerations) <= limits.acceleration * (1 + SLACK))
    assert np.all(trajectory.positions >= limits.lower - SLACK)
    assert np.all(trajectory.positions <= limits.upper + SLACK)


@pytest.fixture
def limits(kinematics: ArmKinematics) -> JointLimits:
    return kinematics.joint_limits(acceleration=5.0, jerk=50.0)


def test_start_goal_rate_and_limits(limits: JointLimits, rng: np.random.Generator) -> None:
    for _ in range(10):
        goal = np.clip(HOME_Q + rng.uniform(-2.0, 2.0, 6), limits.lower, limits.upper)
        trajectory = plan_joint_trajectory(HOME_Q, goal, limits)
        np.testing.assert_allclose(trajectory.positions[0], HOME_Q, atol=1e-12)
        np.testing.assert_allclose(trajectory.velocities[0], 0.0, atol=1e-12)
        np.testing.assert_array_equal(trajectory.positions[-1], goal)
        np.testing.assert_array_equal(trajectory.velocities[-1], 0.0)
        np.testing.assert_allclose(np.diff(trajectory.times), 1 / 200, rtol=0, atol=1e-12)
        assert trajectory.times[0] == 0.0
        # the goal is reached within the last control period
        np.testing.assert_allclose(trajectory.positions[-2], goal, atol=1e-3)
        _assert_within(trajectory, limits)


def test_samples_are_consistent_with_their_derivatives(limits: JointLimits) -> None:
    goal = HOME_Q + np.array([1.0, -0.5, 0.4, 0.8, -1.0, 2.0])
    trajectory = plan_joint_trajectory(HOME_Q, goal, limits)
    dt = 1 / trajectory.control_rate_hz
    finite_difference = np.diff(trajectory.positions, axis=0) / dt
    midpoint_velocity = (trajectory.velocities[1:] + trajectory.velocities[:-1]) / 2
    np.testing.assert_allclose(finite_difference, midpoint_velocity, atol=2e-3)


def test_moving_start_velocity_is_honoured(limits: JointLimits) -> None:
    v_start = np.array([1.0, 0.0, -0.5, 0.0, 0.0, 2.0])
    goal = HOME_Q + 0.5
    trajectory = plan_joint_trajectory(HOME_Q, goal, limits, v_start=v_start)
    np.testing.assert_allclose(trajectory.velocities[0], v_start, atol=1e-12)
    np.testing.assert_array_equal(trajectory.positions[-1], goal)
    _assert_within(trajectory, limits)


def test_same_start_and_goal_is_one_sample(limits: JointLimits) -> None:
    trajectory = plan_joint_trajectory(HOME_Q, HOME_Q, limits)
    assert trajectory.positions.shape == (1, 6)
    assert trajectory.duration == 0.0


def test_chaining_stops_at_every_waypoint(limits: JointLimits) -> None:
    waypoints = [HOME_Q, HOME_Q + 0.6, HOME_Q - 0.3, HOME_Q + np.array([1, 0, 0, 0, 0, 0])]
    trajectory = plan_through_waypoints(waypoints, limits)
    single = [plan_joint_trajectory(a, b, limits) for a, b in itertools.pairwise(waypoints)]
    assert len(trajectory.times) == sum(len(s.times) for s in single) - (len(single) - 1)
    np.testing.assert_allclose(np.diff(trajectory.times), 1 / 200, atol=1e-12)
    index = 0
    for segment, waypoint in zip(single, waypoints[1:], strict=True):
        index += len(segment.times) - 1
        np.testing.assert_array_equal(trajectory.positions[index], waypoint)
        np.testing.assert_array_equal(trajectory.velocities[index], 0.0)
    np.testing.assert_allclose(trajectory.duration, sum(s.duration for s in single), atol=1e-9)
    _assert_within(trajectory, limits)


def test_goal_outside_limits_names_the_joint(limits: JointLimits) -> None:
    goal = HOME_Q.copy()
    goal[2] = 3.5  # elbow limit is π
    with pytest.raises(ValueError, match=r"q_goal: elbow = 3\.5"):
        plan_joint_trajectory(HOME_Q, goal, limits)
    with pytest.raises(ValueError, match="elbow"):
        plan_through_waypoints([HOME_Q, HOME_Q + 0.1, goal], limits)


def test_limits_validate_and_name_bad_values() -> None:
    names = ("a", "b")
    with pytest.raises(ValueError, match=r"acceleration limits must be positive.*'b': -1.0"):
        JointLimits([1.0, 1.0], [1.0, -1.0], [1.0, 1.0], joint_names=names)
    with pytest.raises(ValueError, match="one value per joint"):
        JointLimits([1.0, 1.0], [1.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="lower limit must be below"):
        JointLimits([1.0], [1.0], [1.0], lower=[1.0], upper=[0.0])
    with pytest.raises(ValueError, match="finite"):
        JointLimits([np.nan], [1.0], [1.0])
    limits = JointLimits([1.0], [1.0], [1.0])
    with pytest.raises(AttributeError):
        limits.velocity = np.ones(1)  # type: ignore[misc]
    assert not limits.velocity.flags.writeable


def test_unbounded_limits_plan_without_position_checks() -> None:
    limits = JointLimits([2.0, 2.0], [4.0, 4.0], [40.0, 40.0])
    trajectory = plan_joint_trajectory([0.0, 0.0], [10.0, -3.0], limits, control_rate_hz=100.0)
    np.testing.assert_allclose(np.diff(trajectory.times), 0.01, atol=1e-12)
    np.testing.assert_array_equal(trajectory.positions[-1], [10.0, -3.0])


def test_move_on_a_ruckig_profile_boundary_is_planned() -> None:
    """0.1 rad at a = 5, j = 50 is exactly 2·a³/j²: bare ruckig 0.19 raises on it."""
    limits = JointLimits([3.14159], [5.0], [50.0])
    trajectory = plan_joint_trajectory([-1.570796326794897], [-1.470796326794896], limits)
    np.testing.assert_array_equal(trajectory.positions[-1], [-1.470796326794896])
    assert np.all(np.abs(trajectory.accelerations) <= 5.0)
