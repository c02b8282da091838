"""The arm node under attack, over loopback against the simulated arm (issue 16, points 1–5, 16).

Each test is a case an adversarial probe found broken: an e-stop that lost a race with a
trajectory check, a check that stalled the node, gripper commands past every rule, a force
limit that only ever fell, an expert that obeyed strangers, a flood that went uncounted.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
import zenoh
from waiting import wait_for, wait_ticks

from rvaf_core.wire import decode_message, encode_message
from rvaf_robot.arm import server as arm_server
from rvaf_robot.arm.interface import ArmError, ArmTimeoutError
from rvaf_robot.arm.zenoh_arm import ZenohArm
from rvaf_robot.bridge.keys import RobotKeys
from rvaf_robot.bridge.messages import (
    ArmState,
    CommandReply,
    GripperCommand,
    TrajectoryCommand,
)
from rvaf_robot.bridge.session import BridgeConfig, free_loopback_endpoint, open_session
from rvaf_robot.safety import SafetyConfig
from rvaf_robot.trajectory import JointTrajectory
from rvaf_sim.sim_robot import SimRobot

KEYS = RobotKeys("sim")
RATE = 200.0  # Hz, the simulated arm's control rate


@pytest.fixture
def endpoint() -> str:
    return free_loopback_endpoint()


@pytest.fixture
def robot(endpoint: str) -> Iterator[SimRobot]:
    with SimRobot(
        "reach_target", 1_000_011, BridgeConfig.server(endpoint), serve_expert=True
    ) as sim_robot:
        yield sim_robot


@pytest.fixture
def arm(robot: SimRobot, endpoint: str) -> Iterator[ZenohArm]:
    with ZenohArm(KEYS, BridgeConfig.client(endpoint)) as client:
        yield client


@pytest.fixture
def session(robot: SimRobot, endpoint: str) -> Iterator[zenoh.Session]:
    """A raw session, for frames no well-behaved client would send."""
    raw = open_session(BridgeConfig.client(endpoint))
    time.sleep(0.2)  # let the routes settle before the first query
    yield raw
    raw.close()


def slow_ramp(
    start: np.ndarray, seconds: float, joint: int = 0, delta: float = 0.3
) -> JointTrajectory:
    """A slow, safe linear ramp of one joint, sampled at the control rate."""
    samples = round(seconds * RATE) + 1
    times = np.arange(samples) / RATE
    positions = np.repeat(start[None], samples, axis=0)
    positions[:, joint] += delta * times / times[-1]
    velocities = np.zeros_like(positions)
    velocities[:, joint] = delta / times[-1]
    return JointTrajectory(times, positions, velocities, np.zeros_like(positions), RATE)


def delayed_check(monkeypatch: pytest.MonkeyPatch, seconds: float) -> threading.Event:
    """Make the node's trajectory check take ``seconds`` longer; the event is set when a check
    has begun (so a test can act inside the check's window, deterministically)."""
    started = threading.Event()
    check = arm_server.check_trajectory

    def slow(*args: object, **kwargs: object) -> None:
        started.set()
        time.sleep(seconds)
        check(*args, **kwargs)

    monkeypatch.setattr(arm_server, "check_trajectory", slow)
    return started


def record_states(session: zenoh.Session) -> tuple[list[ArmState], Callable[[], None]]:
    states: list[ArmState] = []

    def on_state(sample: zenoh.Sample) -> None:
        states.append(ArmState.decode(decode_message(sample.payload.to_bytes())))

    subscriber = session.declare_subscriber(KEYS.arm_state, on_state)
    return states, subscriber.undeclare


def send_in_background(call: Callable[[], object]) -> tuple[threading.Thread, list[object]]:
    outcome: list[object] = []

    def run() -> None:
        try:
            outcome.append(call())
        except Exception as error:  # the test inspects it
            outcome.append(error)

    thread = threading.Thread(target=run)
    thread.start()
    return thread, outcome


def query_reply(session: zenoh.Session, key: str, payload: bytes, timeout: float = 3.0) -> bytes:
    for reply in session.get(key, payload=payload, timeout=timeout):
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
    raise AssertionError(f"no reply on {key}")


# ---------------------------------------------------------------- 1. the e-stop always wins


def test_an_estop_during_the_check_voids_the_trajectory(
    robot: SimRobot, arm: ZenohArm, session: zenoh.Session, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The probe's race, made deterministic: the e-stop lands while the node checks."""
    checking = delayed_check(monkeypatch, 0.4)
    start = arm.joint_state().positions
    states, stop_recording = record_states(session)
    thread, outcome = send_in_background(lambda: arm.send_trajectory(slow_ramp(start, 60.0)))
    assert checking.wait(5.0)
    time.sleep(0.05)
    arm.estop("probe: during the check")
    thread.join(10.0)
    wait_ticks(lambda: robot.arm.ticks, 60)  # states of a motion, had one begun
    stop_recording()
    (error,) = outcome
    assert isinstance(error, ArmError), error
    assert "stopped" in str(error)
    assert "not executed" in str(error)
    np.testing.assert_allclose(robot.backend.read()[0], start, atol=1e-3)
    assert states
    assert not any(s.moving for s in states if s.estopped)
    assert robot.arm.estopped


def test_an_arm_stop_during_the_check_voids_the_trajectory_too(
    robot: SimRobot, arm: ZenohArm, monkeypatch: pytest.MonkeyPatch
) -> None:
    checking = delayed_check(monkeypatch, 0.4)
    start = arm.joint_state().positions
    thread, outcome = send_in_background(lambda: arm.send_trajectory(slow_ramp(start, 5.0)))
    assert checking.wait(5.0)
    arm.stop()
    thread.join(10.0)
    (error,) = outcome
    assert isinstance(error, ArmError), error
    assert "not executed" in str(error)
    wait_ticks(lambda: robot.arm.ticks, 40)  # time for a motion to show, had one begun
    np.testing.assert_allclose(robot.backend.read()[0], start, atol=1e-3)
    assert not arm.joint_state().moving


def test_the_probes_estop_50_ms_after_a_60_s_trajectory_stops_the_arm(
    robot: SimRobot, arm: ZenohArm, session: zenoh.Session
) -> None:
    """Undelayed: whichever way the race goes, no state is e-stopped and moving at once, and
    the arm is still within a tick or two of the e-stop."""
    start = arm.joint_state().positions
    states, stop_recording = record_states(session)
    thread, _ = send_in_background(lambda: arm.send_trajectory(slow_ramp(start, 60.0)))
    time.sleep(0.05)
    arm.estop("probe: 50 ms later")
    thread.join(10.0)
    wait_ticks(lambda: robot.arm.ticks, 100)  # states of a motion, had one begun
    stop_recording()
    estopped = [s for s in states if s.estopped]
    assert estopped, "no state reported the e-stop"
    assert not any(s.moving for s in estopped)
    # Still from the first e-stopped state on (a 60 s ramp moves 0.005 rad/s: any motion shows).
    np.testing.assert_allclose(estopped[-1].positions, estopped[0].positions, atol=2e-4)
    assert float(np.max(np.abs(robot.backend.read()[1]))) < 1e-3


# ---------------------------------------------------------------- 2. bounded, cheap checks


def test_an_oversized_trajectory_is_refused_at_once_and_never_runs(
    robot: SimRobot, arm: ZenohArm
) -> None:
    start = arm.joint_state().positions
    # Today: no answer within the client's 2 s (ArmTimeoutError), then the arm ran it.
    with pytest.raises(ArmError, match=r"TrajectorySizeError.*200001 samples"):
        arm.send_trajectory(slow_ramp(start, 1000.0))  # 200 001 samples
    wait_ticks(lambda: robot.arm.ticks, 60)  # time for a motion to show, had one begun
    np.testing.assert_allclose(robot.backend.read()[0], start, atol=1e-3)
    assert arm.joint_state().trajectory_id == -1


def test_a_trajectory_longer_than_the_limit_in_seconds_is_refused(endpoint: str) -> None:
    safety = SafetyConfig(max_trajectory_duration=2.0)
    with (
        SimRobot("reach_target", 1_000_012, BridgeConfig.server(endpoint), safety=safety),
        ZenohArm(KEYS, BridgeConfig.client(endpoint)) as arm,
    ):
        start = arm.joint_state().positions
        with pytest.raises(ArmError, match=r"TrajectorySizeError.*lasts 3 s"):
            arm.send_trajectory(slow_ramp(start, 3.0))


def test_checking_the_largest_trajectory_leaves_the_control_loop_on_time(
    robot: SimRobot, arm: ZenohArm, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Today 100k samples took 6.2 s with 132 ms gaps: now the largest allowed trajectory is
    checked in milliseconds of CPU and off the control thread (the loop ticks on while a check,
    slowed here, runs), and an oversized one is refused from its header. CPU time of the
    checking thread, and the node's tick count, do not depend on how busy the machine is."""
    start = arm.joint_state().positions
    largest = slow_ramp(start, 60.0)  # 12 001 samples, the default maximum
    oversized = slow_ramp(start, 500.0)  # 100 001 samples
    check = arm_server.check_trajectory
    checks: list[tuple[float, int]] = []  # (CPU seconds, control ticks) of each check

    def measured(*args: object, **kwargs: object) -> None:
        cpu, ticks = time.thread_time(), robot.arm.ticks
        check(*args, **kwargs)
        cpu = time.thread_time() - cpu
        time.sleep(0.1)  # a slow check, as far as the control loop can tell
        checks.append((cpu, robot.arm.ticks - ticks))

    monkeypatch.setattr(arm_server, "check_trajectory", measured)
    with pytest.raises(ArmError, match="TrajectorySizeError"):
        arm.send_trajectory(oversized)
    assert checks == [], "the oversized trajectory was checked sample by sample"
    arm.send_trajectory(largest)
    arm.stop()
    ((cpu, ticks),) = checks
    assert cpu < 0.5, f"checking the largest trajectory took {cpu:.2f} s of CPU"
    assert ticks > 0, "the control loop stood still while the trajectory was checked"


def test_a_command_past_its_expiry_is_refused_not_run(
    robot: SimRobot, arm: ZenohArm, session: zenoh.Session, monkeypatch: pytest.MonkeyPatch
) -> None:
    delayed_check(monkeypatch, 0.3)
    start = arm.joint_state().positions
    ramp = slow_ramp(start, 2.0)
    command = TrajectoryCommand(7, ramp.times, ramp.positions, ramp.velocities, expires_in=0.1)
    reply = CommandReply.decode(
        decode_message(query_reply(session, KEYS.arm_command, command.encode("controller")))
    )
    assert not reply.accepted
    assert reply.error_type == "CommandExpiredError", reply
    wait_ticks(lambda: robot.arm.ticks, 40)  # time for a motion to show, had one begun
    np.testing.assert_allclose(robot.backend.read()[0], start, atol=1e-3)


def test_a_client_that_gave_up_waiting_never_sees_its_trajectory_run(
    robot: SimRobot, endpoint: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The probe's 200k-sample case, in essence: the reply comes after the client's timeout.
    The node refuses what it cannot start within half the client's timeout, and the client,
    hearing nothing, stops the arm and says so."""
    delayed_check(monkeypatch, 1.0)
    with ZenohArm(KEYS, BridgeConfig.client(endpoint), command_timeout=0.6) as arm:
        start = arm.joint_state().positions
        with pytest.raises(ArmTimeoutError, match="arm_stop was sent"):
            arm.send_trajectory(slow_ramp(start, 2.0))
        time.sleep(1.0)  # the node's check ends meanwhile
        np.testing.assert_allclose(robot.backend.read()[0], start, atol=1e-3)
        assert arm.joint_state().trajectory_id == -1


# ---------------------------------------------------------------- 3, 4. the gripper


def test_gripper_commands_need_the_controllers_heartbeat(
    robot: SimRobot, session: zenoh.Session
) -> None:
    target = robot.backend.read_gripper()[4]
    payload = GripperCommand(0.01, 30.0).encode("controller")  # right name, no heartbeat
    reply = CommandReply.decode(decode_message(query_reply(session, KEYS.gripper_command, payload)))
    assert not reply.accepted
    assert "no heartbeat" in reply.error
    wait_ticks(lambda: robot.arm.ticks, 20)  # time for a command to show, had one been taken
    assert robot.backend.read_gripper()[4] == target


@pytest.mark.parametrize(
    ("opening", "force", "named"),
    [
        (1e300, 30.0, "opening"),
        (0.02, 1e300, "force"),
        (0.09, 30.0, "opening"),
        (0.02, 0.0, "force"),
    ],
)
def test_gripper_commands_outside_the_grippers_range_are_refused(
    robot: SimRobot, arm: ZenohArm, opening: float, force: float, named: str
) -> None:
    target = robot.backend.read_gripper()[4]
    with pytest.raises(ArmError, match=rf"GripperLimitError.*gripper {named}"):
        arm.move_gripper(opening, force)
    assert robot.backend.read_gripper()[4] == target


def test_the_simulated_grippers_force_limit_comes_back_up(robot: SimRobot) -> None:
    gripper = robot.sim.model.actuator("gripper").id
    full = float(robot.sim.model.actuator_forcerange[gripper][1])
    robot.backend.set_gripper(0.02, 1e-9)
    assert robot.sim.model.actuator_forcerange[gripper][1] == pytest.approx(1e-9)
    robot.backend.set_gripper(0.02, 100.0)  # over the description's limit: clipped to it
    assert robot.sim.model.actuator_forcerange[gripper][1] == pytest.approx(full)
    robot.backend.set_gripper(0.02, 20.0)
    assert robot.sim.model.actuator_forcerange[gripper][1] == pytest.approx(20.0)


# ---------------------------------------------------------------- 5. the expert's clients


def test_the_expert_refuses_a_stranger(robot: SimRobot, session: zenoh.Session) -> None:
    assert robot.expert is not None
    for kind in ("policy_reset", "observation"):
        answer = decode_message(
            query_reply(session, KEYS.policy, encode_message(kind, {}, {"sender": "stranger"}))
        )
        assert answer.kind == "keyframe_action"
        assert "unknown_sender" in answer.meta["error"]
    assert robot.expert.inbox.counters()["rejected_unknown_sender"] == 2
    assert robot.expert.answered == 0
    # The controller is still obeyed.
    answer = decode_message(
        query_reply(
            session, KEYS.policy, encode_message("policy_reset", {}, {"sender": "controller"})
        )
    )
    assert answer.kind == "policy_reset_done"


# ---------------------------------------------------------------- 16. a flood is counted whole


def test_a_flood_of_malformed_heartbeats_is_counted_frame_for_frame(
    robot: SimRobot, session: zenoh.Session
) -> None:
    flood = 5000
    publisher = session.declare_publisher(
        KEYS.health("controller"), congestion_control=zenoh.CongestionControl.BLOCK
    )

    def seen() -> int:
        counters = robot.arm.inbox.counters()
        return sum(v for k, v in counters.items() if k.startswith(("rejected_", "dropped_")))

    before = seen()
    ticks_before = robot.arm.ticks
    for index in range(flood):
        publisher.put(b"RVAF" + index.to_bytes(4, "little") + b"\xff" * 24)
    publisher.undeclare()
    wait_for(lambda: seen() - before >= flood, "every frame of the flood counted")
    assert seen() - before == flood  # refused or dropped, every frame is in the counters
    # And the node kept ticking through it (each tick drains a bounded queue of beats).
    assert robot.arm.ticks > ticks_before
