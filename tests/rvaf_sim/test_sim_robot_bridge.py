"""The simulated arm behind the Zenoh bridge, on loopback: commands, safety, the watchdog, the
e-stop, and what malformed or foreign messages do (nothing but a counter)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator

import numpy as np
import pytest
from waiting import wait_for, wait_ticks

from rvaf_robot.arm.interface import ArmError
from rvaf_robot.arm.zenoh_arm import ZenohArm
from rvaf_robot.bridge.keys import RobotKeys
from rvaf_robot.bridge.messages import EStop, TrajectoryCommand
from rvaf_robot.bridge.session import BridgeConfig, free_loopback_endpoint, open_session
from rvaf_robot.safety import SafetyConfig, WorkspaceBox
from rvaf_robot.trajectory import JointTrajectory, plan_joint_trajectory
from rvaf_sim.sim_robot import SimRobot

KEYS = RobotKeys("sim")
STILL = 1e-3  # rad/s: the arm counts as still below this on every joint


@pytest.fixture
def endpoint() -> str:
    return free_loopback_endpoint()


@pytest.fixture
def robot(endpoint: str) -> Iterator[SimRobot]:
    with SimRobot("reach_target", 1_000_001, BridgeConfig.server(endpoint)) as sim_robot:
        yield sim_robot


@pytest.fixture
def arm(robot: SimRobot, endpoint: str) -> Iterator[ZenohArm]:
    with ZenohArm(KEYS, BridgeConfig.client(endpoint)) as client:
        yield client


def _plan(robot: SimRobot, start: np.ndarray, delta: list[float]) -> JointTrajectory:
    return plan_joint_trajectory(start, start + np.array(delta), robot.sim.trajectory_limits)


def _speed(robot: SimRobot) -> float:
    return float(np.max(np.abs(robot.backend.read()[1])))


def _positions(robot: SimRobot) -> np.ndarray:
    return robot.backend.read()[0]


def test_a_trajectory_executes_and_the_state_streams(robot: SimRobot, arm: ZenohArm) -> None:
    start = arm.joint_state().positions
    trajectory = _plan(robot, start, [0.3, -0.1, 0.1, 0, 0, 0.2])
    trajectory_id = arm.send_trajectory(trajectory)
    state = arm.wait_until_done(trajectory_id, trajectory.duration + 5)
    np.testing.assert_allclose(state.positions, trajectory.positions[-1], atol=2e-3)
    assert state.fault == ""
    assert not state.estopped
    closed = arm.move_gripper(0.0, 30.0)
    assert closed.opening < 0.01
    counters = robot.arm.inbox.counters()
    assert counters["accepted"] > 0
    assert sum(v for k, v in counters.items() if k.startswith("rejected")) == 0


def test_out_of_box_targets_are_refused_with_the_reason(endpoint: str) -> None:
    safety = SafetyConfig(workspace=WorkspaceBox((0.0, -0.3, 0.05), (0.8, 0.3, 0.8)))
    with (
        SimRobot("reach_target", 1_000_002, BridgeConfig.server(endpoint), safety=safety) as robot,
        ZenohArm(KEYS, BridgeConfig.client(endpoint)) as arm,
    ):
        start = arm.joint_state().positions
        # Pan the arm by 2 rad: the tool sweeps out of the box at |y| > 0.3 m.
        with pytest.raises(ArmError, match=r"WorkspaceError.*outside the workspace box"):
            arm.send_trajectory(_plan(robot, start, [2.0, 0, 0, 0, 0, 0]))
        wait_ticks(lambda: robot.arm.ticks, 20)  # time for a motion to show, had one begun
        np.testing.assert_allclose(_positions(robot), start, atol=1e-3)


def test_unknown_senders_and_wrong_keys_have_no_effect(
    robot: SimRobot, arm: ZenohArm, endpoint: str
) -> None:
    start = arm.joint_state().positions
    planned = _plan(robot, start, [0.4, 0, 0, 0, 0, 0])
    command = TrajectoryCommand(99, planned.times, planned.positions, planned.velocities)
    with (
        ZenohArm(KEYS, BridgeConfig.client(endpoint), node="intruder") as intruder,
        pytest.raises(ArmError, match="refused"),
    ):
        intruder.send_trajectory(_plan(robot, start, [0.4, 0, 0, 0, 0, 0]))
    session = open_session(BridgeConfig.client(endpoint))
    try:
        # A put (not a query) on the command key, and queries on keys that are not the arm's.
        session.put(KEYS.arm_command, command.encode("controller"))
        for key in ("rvaf/other/arm/command", "rvaf/sim/arm/command/extra", "rvaf/sim/arm"):
            replies = list(session.get(key, payload=command.encode("controller"), timeout=0.3))
            assert all(reply.ok is None for reply in replies), key
    finally:
        session.close()
    wait_ticks(lambda: robot.arm.ticks, 40)  # time for a motion to show, had one begun
    np.testing.assert_allclose(_positions(robot), start, atol=1e-3)
    assert robot.arm.inbox.counters()["rejected_unknown_sender"] >= 1
    assert arm.joint_state().trajectory_id == -1


def test_malformed_and_wrong_version_frames_are_counted_and_ignored(
    robot: SimRobot, arm: ZenohArm, endpoint: str
) -> None:
    good = EStop("test").encode("controller")
    wrong_version = bytearray(good)
    wrong_version[4:6] = (7).to_bytes(2, "little")
    garbage = [b"", b"\x00" * 3, b"RVAF" + b"\xff" * 40, bytes(wrong_version), b"not a frame" * 9]
    session = open_session(BridgeConfig.client(endpoint))
    try:
        for payload in garbage:
            session.put(KEYS.estop, payload)
            session.put(KEYS.health("controller"), payload)
            list(session.get(KEYS.arm_command, payload=payload, timeout=1.0))
    finally:
        session.close()

    def rejected() -> int:
        return sum(v for k, v in robot.arm.inbox.counters().items() if k.startswith("rejected"))

    wait_for(lambda: rejected() >= 3 * len(garbage), "every bad frame counted")
    assert robot.arm.inbox.counters()["rejected_bad_version"] >= 3
    assert not robot.arm.estopped  # none of them was taken for an e-stop
    # The node is still up and obeys its controller.
    start = arm.joint_state().positions
    trajectory = _plan(robot, start, [0.1, 0, 0, 0, 0, 0])
    arm.wait_until_done(arm.send_trajectory(trajectory), trajectory.duration + 5)


def test_estop_stops_at_once_and_latches(robot: SimRobot, arm: ZenohArm) -> None:
    """Counted in the node's own control ticks, not in wall time: the tick after the e-stop
    arrived finds the arm braked, and it stays where it stopped."""
    start = arm.joint_state().positions
    arm.send_trajectory(_plan(robot, start, [1.2, 0, 0, 0, 0, 0]))
    wait_for(lambda: _speed(robot) > 0.2, "the arm moving")
    arm.estop("test")
    wait_for(lambda: robot.arm.estopped, "the node latching the e-stop")
    # A tick takes the node's lock, which the brake holds: one tick on, the brake is applied.
    wait_ticks(lambda: robot.arm.ticks, 1)
    assert _speed(robot) <= STILL, "the tick after the e-stop still found the arm moving"
    stopped_at = _positions(robot)
    wait_ticks(lambda: robot.arm.ticks, 60)
    np.testing.assert_allclose(_positions(robot), stopped_at, atol=2e-3)  # held, not drifting
    assert arm.joint_state().estopped
    now = arm.joint_state().positions
    with pytest.raises(ArmError, match="e-stopped"):
        arm.send_trajectory(_plan(robot, now, [0.1, 0, 0, 0, 0, 0]))
    arm.reset_estop()
    wait_for(lambda: not arm.joint_state().estopped, "the client seeing the e-stop reset")
    now = arm.joint_state().positions
    trajectory = _plan(robot, now, [-0.1, 0, 0, 0, 0, 0])
    arm.wait_until_done(arm.send_trajectory(trajectory), trajectory.duration + 5)


CONTROLLER = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from rvaf_robot.arm.zenoh_arm import ZenohArm
    from rvaf_robot.bridge.keys import RobotKeys
    from rvaf_robot.bridge.session import BridgeConfig
    from rvaf_robot.kinematics import ArmKinematics
    from rvaf_robot.trajectory import JointLimits, plan_joint_trajectory

    arm = ZenohArm(RobotKeys("sim"), BridgeConfig.client(sys.argv[1]))
    arm.connect(timeout=30)
    start = arm.joint_state().positions
    base = ArmKinematics().joint_limits()
    limits = JointLimits(np.full(6, 1.5), np.full(6, 4.0), np.full(6, 40.0), base.lower,
                         base.upper, base.joint_names)
    arm.send_trajectory(plan_joint_trajectory(start, start + [1.5, 0, 0, 0, 0, 0], limits))
    print("sent", flush=True)
    time.sleep(60)
    """
)


def test_killing_the_controller_mid_motion_stops_the_arm_at_the_watchdogs_first_chance(
    robot: SimRobot, endpoint: str
) -> None:
    """On the node's own clock: the watchdog trips at the first tick whose reading finds the
    controller silent for longer than its timeout (the tick before found it within), and that
    tick brakes the arm. Wall time from the kill is not asserted: on a busy machine the node's
    ticks, or the child's heartbeats, may themselves come late."""
    child = subprocess.Popen(
        [sys.executable, "-c", CONTROLLER, endpoint], stdout=subprocess.PIPE, text=True
    )
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "sent"
        wait_for(lambda: _speed(robot) > 0.5, "the arm moving near top speed")
        child.kill()
        child.wait()
        wait_for(lambda: robot.arm.watchdog_trip is not None, "the watchdog tripping")
        wait_ticks(lambda: robot.arm.ticks, 1)
        assert _speed(robot) <= STILL
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        if child.stdout is not None:
            child.stdout.close()
    assert robot.arm.watchdog_trip is not None
    tick, silence = robot.arm.watchdog_trip
    timeout = robot.arm.safety.watchdog_timeout
    assert silence > timeout
    # The tick before the trip read its clock tick_periods[tick - 1] earlier: silent for at most
    # the timeout then, or it would have tripped itself.
    assert silence - robot.arm.tick_periods[tick - 1] <= timeout, "the watchdog tripped late"
    assert "watchdog" in robot.arm.fault


def test_shutdown_leaves_the_arm_still(endpoint: str) -> None:
    with (
        SimRobot("reach_target", 1_000_003, BridgeConfig.server(endpoint)) as robot,
        ZenohArm(KEYS, BridgeConfig.client(endpoint)) as arm,
    ):
        start = arm.joint_state().positions
        arm.send_trajectory(_plan(robot, start, [1.0, 0, 0, 0, 0, 0]))
        wait_for(lambda: _speed(robot) > 0.2, "the arm moving")
        robot.arm.close()
        assert _speed(robot) <= STILL
        held = _positions(robot)
        for _ in range(50):  # the physics goes on; the arm must not move
            robot.backend.apply(held)
        assert _speed(robot) <= 1e-2


def test_a_client_without_a_running_arm_times_out_clearly() -> None:
    arm = ZenohArm(KEYS, BridgeConfig.client(free_loopback_endpoint()))
    with pytest.raises(TimeoutError, match="no state from arm node"):
        arm.connect(timeout=0.5)


def test_default_sessions_find_no_one_by_themselves() -> None:
    """Peer mode with scouting off: two sessions without endpoints never meet."""
    received: list[bytes] = []
    first, second = open_session(BridgeConfig()), open_session(BridgeConfig())
    try:
        subscriber = second.declare_subscriber(
            "rvaf/scout-test", lambda sample: received.append(sample.payload.to_bytes())
        )
        for _ in range(10):
            first.put("rvaf/scout-test", b"hello?")
            time.sleep(0.1)
        subscriber.undeclare()
    finally:
        first.close()
        second.close()
    assert received == []
