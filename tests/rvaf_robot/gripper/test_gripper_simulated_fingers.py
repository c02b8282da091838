"""The simulated finger mechanics, stepped by hand (no threads, no bus)."""

from __future__ import annotations

import pytest

from rvaf_robot.gripper import CanGripperCommand, CommandCode, FaultCode, SimulatedFingers


def _move(position_m: float, force_n: float = 30.0, speed_m_s: float = 0.1) -> CanGripperCommand:
    return CanGripperCommand(CommandCode.MOVE, 1, position_m, force_n, speed_m_s)


def _close(force_n: float = 30.0, speed_m_s: float = 0.1) -> CanGripperCommand:
    return CanGripperCommand(CommandCode.CLOSE, 1, 0.0, force_n, speed_m_s)


def test_moves_at_the_commanded_speed_and_stops_on_target() -> None:
    fingers = SimulatedFingers(0.085)
    fingers.apply(_move(0.045, speed_m_s=0.1))
    assert fingers.moving
    fingers.step(0.1)
    assert fingers.position_m == pytest.approx(0.075)
    assert fingers.moving
    fingers.step(1.0)  # would overshoot: stops on the target
    assert fingers.position_m == pytest.approx(0.045)
    assert not fingers.moving
    assert fingers.force_n == 0.0


def test_open_and_close_go_to_the_ends() -> None:
    fingers = SimulatedFingers(0.04)
    fingers.apply(CanGripperCommand(CommandCode.OPEN, 1, 0.0, 20.0, 0.15))
    fingers.step(1.0)
    assert fingers.position_m == 0.085
    fingers.apply(_close())
    fingers.step(1.0)
    assert fingers.position_m == 0.0
    assert fingers.fault is FaultCode.NONE


def test_closing_on_an_obstacle_stops_there_at_the_force_limit() -> None:
    fingers = SimulatedFingers(0.085)
    fingers.obstacle_width_m = 0.03
    fingers.apply(_close(force_n=55.0))
    assert fingers.step(0.2) is None  # 0.065, still free
    assert fingers.force_n == 0.0
    assert fingers.step(0.5) is FaultCode.OBSTRUCTED
    assert fingers.position_m == 0.03
    assert fingers.force_n == 55.0
    assert not fingers.moving
    assert fingers.fault is FaultCode.OBSTRUCTED
    # squeezing again from the object blocks at once; opening releases it and clears the fault
    fingers.apply(_close(force_n=70.0))
    assert fingers.step(0.01) is FaultCode.OBSTRUCTED
    assert fingers.force_n == 70.0
    fingers.apply(_move(0.05))
    assert fingers.fault is FaultCode.NONE
    fingers.step(0.01)
    assert fingers.force_n == 0.0
    assert fingers.position_m > 0.03


def test_an_obstacle_does_not_block_opening_or_a_target_above_it() -> None:
    fingers = SimulatedFingers(0.02)
    fingers.obstacle_width_m = 0.03
    fingers.apply(_move(0.06))
    fingers.step(1.0)
    assert fingers.position_m == pytest.approx(0.06)
    fingers.apply(_move(0.04))
    fingers.step(1.0)
    assert fingers.position_m == pytest.approx(0.04)
    assert fingers.fault is FaultCode.NONE


def test_a_latching_fault_blocks_motion_until_cleared() -> None:
    fingers = SimulatedFingers(0.085)
    fingers.apply(_move(0.0))
    fingers.step(0.1)
    fingers.raise_fault(FaultCode.OVERCURRENT)
    stopped_at = fingers.position_m
    assert not fingers.moving
    fingers.apply(_move(0.01))
    fingers.step(1.0)
    assert fingers.position_m == stopped_at
    fingers.apply(CanGripperCommand(CommandCode.CLEAR_FAULT, 2))
    assert fingers.fault is FaultCode.NONE
    fingers.apply(_move(0.01))
    fingers.step(1.0)
    assert fingers.position_m == pytest.approx(0.01)


def test_stop_holds_the_position() -> None:
    fingers = SimulatedFingers(0.085)
    fingers.apply(_close())
    fingers.step(0.1)
    fingers.apply(CanGripperCommand(CommandCode.STOP, 2))
    fingers.step(1.0)
    assert fingers.position_m == pytest.approx(0.075)
    assert not fingers.moving


@pytest.mark.parametrize("width", [0.0, -0.01, 0.09, float("nan")])
def test_obstacle_width_is_validated(width: float) -> None:
    with pytest.raises(ValueError, match=r"obstacle|position_m"):
        SimulatedFingers().obstacle_width_m = width
