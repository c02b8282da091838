"""Bridge messages: every type round-trips; bad content, kinds and senders are refused and
counted by the Inbox, never raised."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from rvaf_core.cameras import CameraParams, pinhole_intrinsics
from rvaf_core.types import CameraFrame, KeyframeAction, Observation
from rvaf_core.wire import decode_message, encode_message
from rvaf_robot.bridge.inbox import Inbox
from rvaf_robot.bridge.keys import RobotKeys
from rvaf_robot.bridge.messages import (
    ArmState,
    CameraMessage,
    CommandReply,
    EStop,
    GripperCommand,
    GripperState,
    Heartbeat,
    MessageError,
    SimStatus,
    TrajectoryCommand,
    decode_action,
    decode_observation,
    encode_action,
    encode_observation,
)


def _frame(name: str = "front", seed: int = 0) -> CameraFrame:
    rng = np.random.default_rng(seed)
    camera = CameraParams(name, 8, 6, pinhole_intrinsics(0.8, 8, 6), np.eye(4))
    rgb = rng.integers(0, 255, (6, 8, 3), dtype=np.uint8)
    depth = rng.uniform(0.2, 2.0, (6, 8)).astype(np.float32)
    return CameraFrame(camera, rgb, depth)


def _decode(payload: bytes, decode):  # type: ignore[no-untyped-def]
    return decode(decode_message(payload))


def test_arm_state_and_trajectory_round_trip() -> None:
    state = ArmState(np.arange(6.0), -np.arange(6.0), 12.5, True, False, "", 7)
    back = _decode(state.encode("arm"), ArmState.decode)
    np.testing.assert_array_equal(back.positions, state.positions)
    np.testing.assert_array_equal(back.velocities, state.velocities)
    assert (back.time, back.moving, back.estopped, back.trajectory_id) == (12.5, True, False, 7)

    times = np.array([0.0, 0.005, 0.01])
    positions = np.arange(18.0).reshape(3, 6)
    command = TrajectoryCommand(3, times, positions, positions * 0)
    back = _decode(command.encode("controller"), TrajectoryCommand.decode)
    np.testing.assert_array_equal(back.positions, positions)
    assert back.trajectory_id == 3
    assert back.expires_in is None  # optional on the wire: the arm node's limit applies
    expiring = TrajectoryCommand(4, times, positions, positions * 0, expires_in=0.25)
    assert _decode(expiring.encode("controller"), TrajectoryCommand.decode).expires_in == 0.25
    frame = decode_message(expiring.encode("controller"))
    assert TrajectoryCommand.sample_count(frame) == 3
    for bad in (0.0, -1.0):
        stale = TrajectoryCommand(5, times, positions, positions * 0, expires_in=bad)
        with pytest.raises(MessageError, match="expires_in"):
            _decode(stale.encode("controller"), TrajectoryCommand.decode)


@pytest.mark.parametrize(
    "message",
    [
        CommandReply(False, "nope", "WorkspaceError"),
        GripperCommand(0.04, 20.0),
        GripperState(0.085, 0.0, False, "", 3.0, 0.085),
        EStop("operator"),
        Heartbeat("controller", 4, 2.0, {"accepted": 3}),
        SimStatus("reach_target", 5, "reach the red target", True, 1.0, 3),
    ],
)
def test_simple_messages_round_trip(message: object) -> None:
    back = _decode(message.encode("node"), type(message).decode)  # type: ignore[attr-defined]
    assert back == message


def test_camera_frame_round_trip_and_nan_depth_refused() -> None:
    frame = _frame()
    back = _decode(CameraMessage(frame, 5.0).encode("cam"), CameraMessage.decode)
    np.testing.assert_array_equal(back.frame.rgb, frame.rgb)
    np.testing.assert_array_equal(back.frame.depth, frame.depth)
    np.testing.assert_allclose(back.frame.camera.intrinsics, frame.camera.intrinsics)
    bad_depth = frame.depth.copy()
    bad_depth[0, 0] = np.nan
    payload = encode_message(
        "camera_frame",
        {
            "rgb": frame.rgb,
            "depth": bad_depth,
            "intrinsics": frame.camera.intrinsics,
            "extrinsics": frame.camera.extrinsics,
        },
        {"sender": "cam", "camera": "front", "time": 1.0},
    )
    with pytest.raises(MessageError, match="NaN") as error:
        _decode(payload, CameraMessage.decode)
    assert error.value.reason == "bad_content"


def test_observation_and_action_round_trip() -> None:
    observation = Observation(
        cameras={"front": _frame("front"), "wrist": _frame("wrist", 1)},
        joint_positions=np.linspace(-1, 1, 6),
        gripper_opening=0.03,
        gripper_pose=np.array([0.4, 0.0, 0.2, 0.0, 0.0, 0.0, 1.0]),
        timestamp=99.0,
    )
    back, instruction = decode_observation(
        decode_message(encode_observation(observation, "reach it", "controller"))
    )
    assert instruction == "reach it"
    assert set(back.cameras) == {"front", "wrist"}
    np.testing.assert_array_equal(back.cameras["wrist"].rgb, observation.cameras["wrist"].rgb)
    np.testing.assert_array_equal(back.joint_positions, observation.joint_positions)

    action = KeyframeAction(np.array([0.4, 0.1, 0.2]), np.array([0, 1, 0, 0.0]), False, True)
    again = decode_action(decode_message(encode_action(action, "policy")))
    np.testing.assert_array_equal(again.to_vector(), action.to_vector())
    with pytest.raises(RuntimeError, match="CUDA out of memory"):
        decode_action(decode_message(encode_action(None, "policy", "CUDA out of memory")))


def test_trajectory_with_unordered_times_is_refused() -> None:
    command = TrajectoryCommand(1, np.array([0.0, 0.01, 0.005]), np.zeros((3, 6)), np.zeros((3, 6)))
    with pytest.raises(MessageError, match="strictly increase"):
        _decode(command.encode("controller"), TrajectoryCommand.decode)


def test_inbox_counts_every_kind_of_refusal() -> None:
    inbox = Inbox()
    good = ArmState(np.zeros(6), np.zeros(6), 1.0, False, False, "", -1).encode("arm")
    assert inbox.receive(good, ArmState.decode, senders={"arm"}) is not None
    wrong_version = bytearray(good)
    struct.pack_into("<H", wrong_version, 4, 99)
    missing_field = encode_message("arm_state", {"positions": np.zeros(6)}, {"sender": "arm"})
    no_sender = encode_message("arm_state", {}, {})
    refusals = {
        "bad_magic": b"GARBAGE" * 4,
        "truncated": b"RV",
        "bad_version": bytes(wrong_version),
        "wrong_kind": EStop("x").encode("arm"),
        "unknown_sender": ArmState(np.zeros(6), np.zeros(6), 1.0, False, False, "", -1).encode(
            "intruder"
        ),
        "bad_content": missing_field,
    }
    for reason, payload in refusals.items():
        assert inbox.receive(payload, ArmState.decode, senders={"arm"}) is None, reason
        assert inbox.counters()[f"rejected_{reason}"] >= 1, reason
    assert inbox.receive(no_sender, ArmState.decode) is None
    counters = inbox.counters()
    assert counters["accepted"] == 1
    assert inbox.rejected_total == len(refusals) + 1


def test_keys_refuse_names_that_would_widen_the_key() -> None:
    keys = RobotKeys("lab-arm")
    assert keys.camera_frame("front") == "rvaf/lab-arm/camera/front/frame"
    assert keys.camera_name("rvaf/lab-arm/camera/front/frame") == "front"
    for bad in ("*", "a/b", "**", "", "x y"):
        with pytest.raises(ValueError, match="Zenoh key"):
            RobotKeys(bad)
    with pytest.raises(ValueError, match="not a camera frame key"):
        keys.camera_name("rvaf/other/camera/front/frame")
