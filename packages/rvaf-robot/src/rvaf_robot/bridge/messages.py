"""Typed bridge messages over the ``rvaf_core.wire`` codec (docs/ARCHITECTURE.md, "Wire format").

Each message type has a ``kind`` string, an ``encode(sender)`` method returning one wire frame,
and a ``decode(message)`` class method that checks every field and raises ``MessageError`` with
a reason code when something is missing or of the wrong type. Every frame carries its sender's
node name in ``meta["sender"]``; receivers that accept commands check it (see ``Inbox``).

Most types only declare their ``fields`` (``message_fields``: name, scalar kind or dtype and
shape, in wire order) and inherit the one generic encoder and decoder; the camera frame, the
observation and the action nest core types, so they keep their own pair, built from the same
field readers.

Times are float64 seconds since the epoch; joint values radians; lengths metres; forces newtons.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from rvaf_core.cameras import CameraParams
from rvaf_core.types import CameraFrame, KeyframeAction, Observation
from rvaf_core.wire import Message, encode_message
from rvaf_robot.bridge.message_fields import (
    Array,
    FieldMessage,
    MessageError,
    Meta,
    check_kind,
    read_array,
    read_meta,
)


@dataclass(frozen=True, eq=False)
class ArmState(FieldMessage):
    kind: ClassVar[str] = "arm_state"
    fields: ClassVar = (
        Array("positions", "float64", ("J",)),
        Array("velocities", "float64", ("J",)),
        Meta("time", "float"),
        Meta("moving", "bool"),
        Meta("estopped", "bool"),
        Meta("fault", "str"),
        Meta("trajectory_id", "int"),
    )
    positions: np.ndarray  # (J,) rad
    velocities: np.ndarray  # (J,) rad/s
    time: float  # s since the epoch
    moving: bool  # a trajectory is being executed
    estopped: bool  # latched by an e-stop until reset
    fault: str  # "" or why the arm stopped on its own (watchdog, refused command, …)
    trajectory_id: int  # the trajectory being (or last) executed, −1 for none


@dataclass(frozen=True, eq=False)
class TrajectoryCommand(FieldMessage):
    """Execute joint positions at ``times`` (seconds from the start, first 0, increasing).

    ``expires_in``: seconds after the command reaches the arm node within which it may start;
    later it is refused, so a command whose reply the client no longer waits for never runs.
    Optional on the wire (``meta.expires_in``); without it the node's own limit applies.
    """

    kind: ClassVar[str] = "arm_trajectory"
    fields: ClassVar = (
        Meta("trajectory_id", "int"),
        Meta("expires_in", "float", optional=True),
        Array("times", "float64", ("N",)),
        Array("positions", "float64", ("N", "J")),
        Array("velocities", "float64", ("N", "J")),
    )
    trajectory_id: int
    times: np.ndarray  # (N,)
    positions: np.ndarray  # (N, J) rad
    velocities: np.ndarray  # (N, J) rad/s
    expires_in: float | None = None  # s after arrival; None: the arm node's limit

    @staticmethod
    def sample_count(message: Message) -> int:
        """How many samples the frame holds, read from its header before anything is copied."""
        times = message.arrays.get("times")
        return 0 if times is None or times.ndim != 1 else int(times.shape[0])

    def check(self) -> None:
        if self.times.shape[0] < 2:
            raise MessageError("bad_content", "a trajectory needs at least 2 samples")
        if self.times[0] != 0.0 or not np.all(np.diff(self.times) > 0):
            raise MessageError(
                "bad_content", "trajectory times must start at 0 and strictly increase"
            )
        if self.expires_in is not None and not self.expires_in > 0:
            raise MessageError("bad_content", f"expires_in must be > 0 s, got {self.expires_in}")


@dataclass(frozen=True)
class SimpleCommand:
    """A command without arrays: ``arm_stop`` (decelerate and hold) or ``estop_reset``."""

    kinds: ClassVar[tuple[str, ...]] = ("arm_stop", "estop_reset")
    command: str

    def encode(self, sender: str) -> bytes:
        if self.command not in self.kinds:
            raise ValueError(f"unknown command {self.command!r}; expected one of {self.kinds}")
        return encode_message(self.command, {}, {"sender": sender})


@dataclass(frozen=True)
class CommandReply(FieldMessage):
    kind: ClassVar[str] = "command_reply"
    fields: ClassVar = (Meta("accepted", "bool"), Meta("error", "str"), Meta("error_type", "str"))
    accepted: bool
    error: str = ""  # why it was refused
    error_type: str = ""  # the exception class on the arm side, e.g. "WorkspaceError"


@dataclass(frozen=True)
class GripperCommand(FieldMessage):
    """Move the fingers to ``opening``, squeezing with at most ``force`` (to the arm node).

    The arm node hands it to its backend's ``set_gripper``. Not the CAN driver's device-level
    command (code, sequence, speed), which is ``rvaf_robot.gripper.CanGripperCommand``.
    """

    kind: ClassVar[str] = "gripper_command"
    fields: ClassVar = (Meta("opening", "float"), Meta("force", "float"))
    opening: float  # metres between the fingers to move to
    force: float  # newtons, the most the fingers may squeeze with

    def check(self) -> None:
        if self.opening < 0 or self.force < 0:
            raise MessageError(
                "bad_content", f"opening {self.opening} m and force {self.force} N must be ≥ 0"
            )


@dataclass(frozen=True)
class GripperState(FieldMessage):
    kind: ClassVar[str] = "gripper_state"
    fields: ClassVar = (
        Meta("opening", "float"),
        Meta("force", "float"),
        Meta("moving", "bool"),
        Meta("fault", "str"),
        Meta("time", "float"),
        Meta("target", "float"),
    )
    opening: float  # metres
    force: float  # newtons
    moving: bool
    fault: str  # "" when fine
    time: float
    target: float  # metres: the opening last commanded (its open/closed state labels demos)


@dataclass(frozen=True)
class EStop(FieldMessage):
    kind: ClassVar[str] = "estop"
    fields: ClassVar = (Meta("reason", "str"),)
    reason: str


@dataclass(frozen=True)
class Heartbeat(FieldMessage):
    kind: ClassVar[str] = "heartbeat"
    fields: ClassVar = (
        Meta("node", "str"),
        Meta("sequence", "int"),
        Meta("time", "float"),
        Meta("counters", "dict"),
    )
    node: str
    sequence: int
    time: float
    counters: dict[str, int]

    def check(self) -> None:
        if not all(isinstance(v, int) for v in self.counters.values()):
            raise MessageError("bad_content", "heartbeat counters must be ints")


@dataclass(frozen=True, eq=False)
class CameraMessage:
    kind: ClassVar[str] = "camera_frame"
    frame: CameraFrame
    time: float  # capture time

    def encode(self, sender: str) -> bytes:
        camera = self.frame.camera
        return encode_message(
            self.kind,
            {
                "rgb": self.frame.rgb,
                "depth": np.asarray(self.frame.depth, np.float32),
                "intrinsics": camera.intrinsics,
                "extrinsics": camera.extrinsics,
            },
            {"sender": sender, "camera": camera.name, "time": float(self.time)},
        )

    @classmethod
    def decode(cls, message: Message) -> CameraMessage:
        check_kind(message, cls.kind)
        rgb = read_array(message, "rgb", "uint8", (None, None, 3))
        height, width = rgb.shape[:2]
        # NaN depth is refused here so that no node downstream has to guess what it means.
        depth = read_array(message, "depth", "float32", (height, width))
        try:
            camera = CameraParams(
                name=read_meta(message, "camera", str),
                width=width,
                height=height,
                intrinsics=read_array(message, "intrinsics", "float64", (3, 3)).copy(),
                extrinsics=read_array(message, "extrinsics", "float64", (4, 4)).copy(),
            )
            frame = CameraFrame(camera=camera, rgb=rgb.copy(), depth=depth.copy())
        except ValueError as error:
            raise MessageError("bad_content", f"camera frame: {error}") from error
        return cls(frame, float(read_meta(message, "time", (int, float))))


def encode_observation(observation: Observation, instruction: str, sender: str) -> bytes:
    """An observation and the instruction, as one ``observation`` frame (for ``rvaf serve``)."""
    arrays: dict[str, np.ndarray] = {
        "joint_positions": observation.joint_positions,
        "gripper_pose": observation.gripper_pose,
    }
    cameras = []
    for name, frame in observation.cameras.items():
        arrays[f"{name}.rgb"] = frame.rgb
        arrays[f"{name}.depth"] = np.asarray(frame.depth, np.float32)
        arrays[f"{name}.intrinsics"] = frame.camera.intrinsics
        arrays[f"{name}.extrinsics"] = frame.camera.extrinsics
        cameras.append(name)
    meta = {
        "sender": sender,
        "instruction": instruction,
        "cameras": cameras,
        "gripper_opening": float(observation.gripper_opening),
        "timestamp": float(observation.timestamp),
    }
    return encode_message("observation", arrays, meta)


def decode_observation(message: Message) -> tuple[Observation, str]:
    check_kind(message, "observation")
    cameras = read_meta(message, "cameras", list)
    if not cameras or not all(isinstance(name, str) for name in cameras):
        raise MessageError("bad_content", "observation lists no cameras")
    frames = {}
    try:
        for name in cameras:
            rgb = read_array(message, f"{name}.rgb", "uint8", (None, None, 3))
            h, w = rgb.shape[:2]
            camera = CameraParams(
                name=name,
                width=w,
                height=h,
                intrinsics=read_array(message, f"{name}.intrinsics", "float64", (3, 3)).copy(),
                extrinsics=read_array(message, f"{name}.extrinsics", "float64", (4, 4)).copy(),
            )
            depth = read_array(message, f"{name}.depth", "float32", (h, w)).copy()
            frames[name] = CameraFrame(camera=camera, rgb=rgb.copy(), depth=depth)
        observation = Observation(
            cameras=frames,
            joint_positions=read_array(message, "joint_positions", "float64", (None,)).copy(),
            gripper_opening=float(read_meta(message, "gripper_opening", (int, float))),
            gripper_pose=read_array(message, "gripper_pose", "float64", (7,)).copy(),
            timestamp=float(read_meta(message, "timestamp", (int, float))),
        )
    except ValueError as error:
        if isinstance(error, MessageError):
            raise
        raise MessageError("bad_content", f"observation: {error}") from error
    return observation, read_meta(message, "instruction", str)


def encode_action(action: KeyframeAction | None, sender: str, error: str = "") -> bytes:
    """The policy's answer: a ``keyframe_action`` frame, or the error that stopped it."""
    arrays = {} if action is None else {"action": action.to_vector()}
    return encode_message("keyframe_action", arrays, {"sender": sender, "error": error})


def decode_action(message: Message) -> KeyframeAction:
    """The action of a ``keyframe_action`` frame; a policy-side error raises ``RuntimeError``."""
    check_kind(message, "keyframe_action")
    error = read_meta(message, "error", str)
    if error:
        raise RuntimeError(f"the policy server failed: {error}")
    try:
        return KeyframeAction.from_vector(read_array(message, "action", "float64", (9,)).copy())
    except ValueError as err:
        if isinstance(err, MessageError):
            raise
        raise MessageError("bad_content", f"keyframe action: {err}") from err


@dataclass(frozen=True)
class SimStatus(FieldMessage):
    """What only a simulator knows: the task, its episode seed and whether it is solved."""

    kind: ClassVar[str] = "sim_status"
    fields: ClassVar = (
        Meta("task", "str"),
        Meta("seed", "int"),
        Meta("variation", "int"),
        Meta("instruction", "str"),
        Meta("success", "bool"),
        Meta("time", "float"),
    )
    task: str
    seed: int
    instruction: str
    success: bool
    time: float
    variation: int
