"""The wire bytes of every bridge message type, pinned: a change to how messages are encoded
must not change a byte that a node of another version reads.

The digests were recorded from the hand-written encoders that the declarative field specs of
``rvaf_robot.bridge.messages`` replaced; the instances mix numpy and plain Python values (ints
where floats are meant, lists where arrays are) so that the encoders' conversions are pinned too.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from rvaf_core.cameras import CameraParams, pinhole_intrinsics
from rvaf_core.geometry import pose_to_transform
from rvaf_core.types import CameraFrame, KeyframeAction, Observation
from rvaf_robot.bridge.messages import (
    ArmState,
    CameraMessage,
    CommandReply,
    EStop,
    GripperCommand,
    GripperState,
    Heartbeat,
    SimpleCommand,
    SimStatus,
    TrajectoryCommand,
    encode_action,
    encode_observation,
)


def _frame(name: str, seed: int) -> CameraFrame:
    rng = np.random.default_rng(seed)
    extrinsics = pose_to_transform(np.array([0.5, -0.1, 1.2]), np.array([0.0, 0.6, 0.0, 0.8]))
    camera = CameraParams(name, 8, 6, pinhole_intrinsics(0.8, 8, 6), extrinsics)
    rgb = rng.integers(0, 255, (6, 8, 3), dtype=np.uint8)
    depth = rng.uniform(0.2, 2.0, (6, 8))  # float64: the encoder sends float32
    return CameraFrame(camera, rgb, depth.astype(np.float32))


def _observation() -> Observation:
    return Observation(
        cameras={"front": _frame("front", 1), "wrist": _frame("wrist", 2)},
        joint_positions=np.linspace(-1.0, 1.0, 6),
        gripper_opening=0.03,
        gripper_pose=np.array([0.4, 0.0, 0.2, 0.0, 0.0, 0.0, 1.0]),
        timestamp=1767225600.25,
    )


_ACTION = KeyframeAction(np.array([0.4, 0.1, 0.2]), np.array([0.0, 1.0, 0.0, 0.0]), False, True)
_TIMES = np.array([0.0, 0.005, 0.01])
_POSITIONS = np.arange(18.0).reshape(3, 6) / 10

ENCODED = {
    "arm_state": lambda: ArmState(np.arange(6.0), -np.arange(6), 12, True, False, "", 7).encode(
        "arm"
    ),
    "arm_state_fault": lambda: ArmState(
        [0.1] * 6, np.zeros(6, np.float32), 1767225600.5, False, True, "watchdog", -1
    ).encode("arm"),
    "arm_trajectory": lambda: TrajectoryCommand(3, _TIMES, _POSITIONS, _POSITIONS * 0).encode(
        "controller"
    ),
    "arm_trajectory_expiring": lambda: TrajectoryCommand(
        np.int64(4), _TIMES.tolist(), _POSITIONS, np.ones((3, 6), np.float32), expires_in=1
    ).encode("controller"),
    "arm_stop": lambda: SimpleCommand("arm_stop").encode("controller"),
    "estop_reset": lambda: SimpleCommand("estop_reset").encode("operator"),
    "command_reply": lambda: CommandReply(False, "outside the box", "WorkspaceError").encode("arm"),
    "command_reply_accepted": lambda: CommandReply(True).encode("arm"),
    "gripper_command": lambda: GripperCommand(0.04, 20).encode("controller"),
    "gripper_state": lambda: GripperState(0.085, 0, False, "", 3, np.float64(0.085)).encode("arm"),
    "estop": lambda: EStop("operator pressed the button").encode("operator"),
    "heartbeat": lambda: Heartbeat("controller", 4, 2.5, {"accepted": 3, "bad_content": 0}).encode(
        "controller"
    ),
    "camera_frame": lambda: CameraMessage(_frame("front", 0), 5.0).encode("cam-front"),
    "observation": lambda: encode_observation(_observation(), "reach the red target", "controller"),
    "keyframe_action": lambda: encode_action(_ACTION, "policy"),
    "keyframe_action_error": lambda: encode_action(None, "policy", "CUDA out of memory"),
    "sim_status": lambda: SimStatus("reach_target", 5, "reach the red target", True, 1, 3).encode(
        "sim"
    ),
}

SHA256 = {
    "arm_state": "14b37c3c837dd30bd96575ceddddadc32628628c3034162005a5e79759015a67",
    "arm_state_fault": "7cc08e68d6023bb6fa2a733dff8d9c31970c37b7df51134714531990f482589b",
    "arm_stop": "a16918d3f26cd9b3eb2dd88f2ff99d0d8886d2a69218141dfa7de7a67d0a3739",
    "arm_trajectory": "dac3abca98f95a5de41c861e25f3aeaa7597e1c254e63d33a72b601a139a7914",
    "arm_trajectory_expiring": "69dcdf7a4d0b2a34476ab65f261733022104a765a89dbd4c266ec1eecd1e7a7b",
    "camera_frame": "64fef1dddbd80b00142b075278514b3d19187b293a1c4dd4da09ec0c2254fbfd",
    "command_reply": "73da2d71d48ab4a7f74e890593d7ad2b1b8d59ac18c6740799abebc6c14ecf64",
    "command_reply_accepted": "32da8f195b30ffaac11bab317e09b9d2d1644e2d05ab7163a86a16d191505404",
    "estop": "3510c155927c3e0bcf791da4966209b88b662573758a4acd6270a4b27206658d",
    "estop_reset": "a2267ad4a31d3046a1e700ca79f255518a86f4e211f0f581786862fadf0bbfae",
    "gripper_command": "f71687749dedca63e9ced9f6c627562da7738ff151068279e827ff7d97cd328c",
    "gripper_state": "8481af8caecdaf9371f061242af69c7ca3bb89e722f39e11c5df3e065c4dc900",
    "heartbeat": "54d2c143aef4e8b5c8d06a99f3e3b13c5885b4e9493aca819c30e5026eedc03e",
    "keyframe_action": "73b58c3f7f587d30b9a10bbff1f3e19929a30af0ae2cb0a02891bc750c72b896",
    "keyframe_action_error": "8eb95fc898208be297061541cbd9275444fc678b1509ec940c4a13bd966fb41d",
    "observation": "c3ee933c2e3f83318453f6d0cf5309b4d652b8d23ba461843329eb2ec59f4e07",
    "sim_status": "525250b9ae497e8628a27f2ab81f8b19c71b3bacf1c1fe5f66ff9f8a1a1f695e",
}


@pytest.mark.parametrize("name", sorted(ENCODED))
def test_encoded_bytes_are_unchanged(name: str) -> None:
    assert hashlib.sha256(ENCODED[name]()).hexdigest() == SHA256[name]


def test_every_message_type_is_pinned() -> None:
    classes = [ArmState, TrajectoryCommand, CommandReply, GripperCommand, GripperState]
    classes += [EStop, Heartbeat, CameraMessage, SimStatus]
    kinds = {cls.kind for cls in classes}
    kinds |= set(SimpleCommand.kinds) | {"observation", "keyframe_action"}
    assert kinds <= set(ENCODED)
