"""Typed bridge messages over the ``rvaf_core.wire`` codec (docs/ARCHITECTURE.md, "Wire format").

Each message type has a ``kind`` string, an ``encode(sender)`` method returning one wire frame,
and a ``decode(message)`` class method that checks every field and raises ``MessageError`` with
a reason code when something is missing or of the wrong type. Every frame carries its sender's
node name in ``meta["sender"]``; receivers that accept commands check it (see ``Inbox``).

Times are float64 seconds since the epoch; joint values radians; lengths metres; forces newtons.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import numpy as np

from rvaf_core.cameras import CameraParams
from rvaf_core.types import CameraFrame, KeyframeAction, Observation
from rvaf_core.wire import Message, encode_message

# Reasons a well-formed frame is still refused, beyond the codec's own (rvaf_core.wire.REASONS).
CONTENT_REASONS = ("wrong_kind", "bad_content", "unknown_sender")


class MessageError(ValueError):
    """A decoded frame whose content is not a valid message of the expected kind."""

    def __init__(self, reason: str, message: str) -> None:
        if reason not in CONTENT_REASONS:
            raise ValueError(f"unknown MessageError reason {reason!r}")
        super().__init__(message)
        self.reason = reason


def _meta(message: Message, name: str, types: type | tuple[type, ...]) -> Any:
    if name not in message.meta:
        raise MessageError("bad_content", f"{message.kind} message lacks meta field {name!r}")
    value = message.meta[name]
    # bool is an int: a flag field must be a bool, a number field must not be one.
    is_bool = isinstance(value, bool)
    wants_bool = types is bool or (isinstance(types, tuple) and bool in types)
    if not isinstance(value, types) or (is_bool and not wants_bool):
        raise MessageError(
            "bad_content", f"{message.kind} meta {name!r} has the wrong type: {value!r:.60}"
        )
    if isinstance(value, float) and not math.isfinite(value):
        raise MessageError("bad_content", f"{message.kind} meta {name!r} is not finite")
    return value


def _array(
    message: Message, name: str, dtype: str, shape: tuple[int | None, ...], *, finite: bool = True
) -> np.ndarray:
    if name not in message.arrays:
        raise MessageError("bad_content", f"{message.kind} message lacks array {name!r}")
    array = message.arrays[name]
    if array.dtype.name != dtype:
        raise MessageError(
            "bad_content", f"{message.kind} array {name!r} is {array.dtype.name}, not {dtype}"
        )
    if len(array.shape) != len(shape) or any(
        want is not None and got != want for got, want in zip(array.shape, shape, strict=True)
    ):
        raise MessageError(
            "bad_content", f"{message.kind} array {name!r} has shape {array.shape}, not {shape}"
        )
    if finite and array.dtype.kind == "f" and not np.all(np.isfinite(array)):
        raise MessageError("bad_content", f"{message.kind} array {name!r} holds NaN or inf")
    return array


def _check_kind(message: Message, kind: str) -> None:
    if message.kind != kind:
        raise MessageError("wrong_kind", f"expected a {kind!r} message, got {message.kind!r}")


def sender_of(message: Message) -> str:
    sender = message.meta.get("sender")
    if not isinstance(sender, str) or not sender:
        raise MessageError("bad_content", f"{message.kind} message carries no sender")
    return sender


T = TypeVar("T")


@dataclass(frozen=True, eq=False)
class ArmState:
    kind: ClassVar[str] = "arm_state"
    positions: np.ndarray  # (J,) rad
    velocities: np.ndarray  # (J,) rad/s
    time: float  # s since the epoch
    moving: bool  # a trajectory is being executed
    estopped: bool  # latched by an e-stop until reset
    fault: str  # "" or why the arm stopped on its own (watchdog, refused command, …)
    trajectory_id: int  # the trajectory being (or last) executed, −1 for none

    def encode(self, sender: str) -> bytes:
        return encode_message(
            self.kind,
            {
                "positions": np.asarray(self.positions, np.float64),
                "velocities": np.asarray(self.velocities, np.float64),
            },
            {
                "sender": sender,
                "time": float(self.time),
                "moving": bool(self.moving),
                "estopped": bool(self.estopped),
                "fault": self.fault,
                "trajectory_id": int(self.trajectory_id),
            },
        )

    @classmethod
    def decode(cls, message: Message) -> ArmState:
        _check_kind(message, cls.kind)
        positions = _array(message, "positions", "float64", (None,))
        velocities = _array(message, "velocities", "float64", positions.shape)
        return cls(
            positions.copy(),
            velocities.copy(),
            float(_meta(message, "time", (int, float))),
            _meta(message, "moving", bool),
            _meta(message, "estopped", bool),
            _meta(message, "fault", str),
            _meta(message, "trajectory_id", int),
        )


@dataclass(frozen=True, eq=False)
class TrajectoryCommand:
    """Execute joint positions at ``times`` (seconds from the start, first 0, increasing).

    ``expires_in``: seconds after the command reaches the arm node within which it may start;
    later it is refused, so a command whose reply the client no longer waits for never runs.
    Optional on the wire (``meta.expires_in``); without it the node's own limit applies.
    """

    kind: ClassVar[str] = "arm_trajectory"
    trajectory_id: int
    times: np.ndarray  # (N,)
    positions: np.ndarray  # (N, J) rad
    velocities: np.ndarray  # (N, J) rad/s
    expires_in: float | None = None  # s after arrival; None: the arm node's limit

    def encode(self, sender: str) -> bytes:
        meta: dict[str, Any] = {"sender": sender, "trajectory_id": int(self.trajectory_id)}
        if self.expires_in is not None:
            meta["expires_in"] = float(self.expires_in)
        return encode_message(
            self.kind,
            {
                "times": np.asarray(self.times, np.float64),
                "positions": np.asarray(self.positions, np.float64),
                "velocities": np.asarray(self.velocities, np.float64),
            },
            meta,
        )

    @staticmethod
    def sample_count(message: Message) -> int:
        """How many samples the frame holds, read from its header before anything is copied."""
        times = message.arrays.get("times")
        return 0 if times is None or times.ndim != 1 else int(times.shape[0])

    @classmethod
    def decode(cls, message: Message) -> TrajectoryCommand:
        _check_kind(message, cls.kind)
        times = _array(message, "times", "float64", (None,))
        positions = _array(message, "positions", "float64", (times.shape[0], None))
        velocities = _array(message, "velocities", "float64", positions.shape)
        if times.shape[0] < 2:
            raise MessageError("bad_content", "a trajectory needs at least 2 samples")
        if times[0] != 0.0 or not np.all(np.diff(times) > 0):
            raise MessageError(
                "bad_content", "trajectory times must start at 0 and strictly increase"
            )
        expires_in = None
        if "expires_in" in message.meta:
            expires_in = float(_meta(message, "expires_in", (int, float)))
            if not expires_in > 0:
                raise MessageError("bad_content", f"expires_in must be > 0 s, got {expires_in}")
        return cls(
            _meta(message, "trajectory_id", int),
            times.copy(),
            positions.copy(),
            velocities.copy(),
            expires_in,
        )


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
class CommandReply:
    kind: ClassVar[str] = "command_reply"
    accepted: bool
    error: str = ""  # why it was refused
    error_type: str = ""  # the exception class on the arm side, e.g. "WorkspaceError"

    def encode(self, sender: str) -> bytes:
        return encode_message(
            self.kind,
            {},
            {
                "sender": sender,
                "accepted": self.accepted,
                "error": self.error,
                "error_type": self.error_type,
            },
        )

    @classmethod
    def decode(cls, message: Message) -> CommandReply:
        _check_kind(message, cls.kind)
        return cls(
            _meta(message, "accepted", bool),
            _meta(message, "error", str),
            _meta(message, "error_type", str),
        )


@dataclass(frozen=True)
class GripperCommand:
    """Move the fingers to ``opening``, squeezing with at most ``force`` (to the arm node).

    The arm node hands it to its backend's ``set_gripper``. Not the CAN driver's device-level
    command (code, sequence, speed), which is ``rvaf_robot.gripper.CanGripperCommand``.
    """

    kind: ClassVar[str] = "gripper_command"
    opening: float  # metres between the fingers to move to
    force: float  # newtons, the most the fingers may squeeze with

    def encode(self, sender: str) -> bytes:
        return encode_message(
            self.kind,
            {},
            {"sender": sender, "opening": float(self.opening), "force": float(self.force)},
        )

    @classmethod
    def decode(cls, message: Message) -> GripperCommand:
        _check_kind(message, cls.kind)
        opening = float(_meta(message, "opening", (int, float)))
        force = float(_meta(message, "force", (int, float)))
        if opening < 0 or force < 0:
            raise MessageError(
                "bad_content", f"opening {opening} m and force {force} N must be ≥ 0"
            )
        return cls(opening, force)


@dataclass(frozen=True)
class GripperState:
    kind: ClassVar[str] = "gripper_state"
    opening: float  # metres
    force: float  # newtons
    moving: bool
    fault: str  # "" when fine
    time: float
    target: float  # metres: the opening last commanded (its open/closed state labels demos)

    def encode(self, sender: str) -> bytes:
        return encode_message(
            self.kind,
            {},
            {
                "sender": sender,
                "opening": float(self.opening),
                "force": float(self.force),
                "moving": bool(self.moving),
                "fault": self.fault,
                "time": float(self.time),
                "target": float(self.target),
            },
        )

    @classmethod
    def decode(cls, message: Message) -> GripperState:
        _check_kind(message, cls.kind)
        return cls(
            float(_meta(message, "opening", (int, float))),
            float(_meta(message, "force", (int, float))),
            _meta(message, "moving", bool),
            _meta(message, "fault", str),
            float(_meta(message, "time", (int, float))),
            float(_meta(message, "target", (int, float))),
        )


@dataclass(frozen=True)
class EStop:
    kind: ClassVar[str] = "estop"
    reason: str

    def encode(self, sender: str) -> bytes:
        return encode_message(self.kind, {}, {"sender": sender, "reason": self.reason})

    @classmethod
    def decode(cls, message: Message) -> EStop:
        _check_kind(message, cls.kind)
        return cls(_meta(message, "reason", str))


@dataclass(frozen=True)
class Heartbeat:
    kind: ClassVar[str] = "heartbeat"
    node: str
    sequence: int
    time: float
    counters: dict[str, int]

    def encode(self, sender: str) -> bytes:
        return encode_message(
            self.kind,
            {},
            {
                "sender": sender,
                "node": self.node,
                "sequence": int(self.sequence),
                "time": float(self.time),
                "counters": dict(self.counters),
            },
        )

    @classmethod
    def decode(cls, message: Message) -> Heartbeat:
        _check_kind(message, cls.kind)
        counters = _meta(message, "counters", dict)
        if not all(isinstance(v, int) for v in counters.values()):
            raise MessageError("bad_content", "heartbeat counters must be ints")
        return cls(
            _meta(message, "node", str),
            _meta(message, "sequence", int),
            float(_meta(message, "time", (int, float))),
            counters,
        )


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
        _check_kind(message, cls.kind)
        rgb = _array(message, "rgb", "uint8", (None, None, 3))
        height, width = rgb.shape[:2]
        # NaN depth is refused here so that no node downstream has to guess what it means.
        depth = _array(message, "depth", "float32", (height, width))
        try:
            camera = CameraParams(
                name=_meta(message, "camera", str),
                width=width,
                height=height,
                intrinsics=_array(message, "intrinsics", "float64", (3, 3)).copy(),
                extrinsics=_array(message, "extrinsics", "float64", (4, 4)).copy(),
            )
            frame = CameraFrame(camera=camera, rgb=rgb.copy(), depth=depth.copy())
        except ValueError as error:
            raise MessageError("bad_content", f"camera frame: {error}") from error
        return cls(frame, float(_meta(message, "time", (int, float))))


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
    _check_kind(message, "observation")
    cameras = _meta(message, "cameras", list)
    if not cameras or not all(isinstance(name, str) for name in cameras):
        raise MessageError("bad_content", "observation lists no cameras")
    frames = {}
    try:
        for name in cameras:
            rgb = _array(message, f"{name}.rgb", "uint8", (None, None, 3))
            h, w = rgb.shape[:2]
            camera = CameraParams(
                name=name,
                width=w,
                height=h,
                intrinsics=_array(message, f"{name}.intrinsics", "float64", (3, 3)).copy(),
                extrinsics=_array(message, f"{name}.extrinsics", "float64", (4, 4)).copy(),
            )
            depth = _array(message, f"{name}.depth", "float32", (h, w)).copy()
            frames[name] = CameraFrame(camera=camera, rgb=rgb.copy(), depth=depth)
        observation = Observation(
            cameras=frames,
            joint_positions=_array(message, "joint_positions", "float64", (None,)).copy(),
            gripper_opening=float(_meta(message, "gripper_opening", (int, float))),
            gripper_pose=_array(message, "gripper_pose", "float64", (7,)).copy(),
            timestamp=float(_meta(message, "timestamp", (int, float))),
        )
    except ValueError as error:
        if isinstance(error, MessageError):
            raise
        raise MessageError("bad_content", f"observation: {error}") from error
    return observation, _meta(message, "instruction", str)


def encode_action(action: KeyframeAction | None, sender: str, error: str = "") -> bytes:
    """The policy's answer: a ``keyframe_action`` frame, or the error that stopped it."""
    arrays = {} if action is None else {"action": action.to_vector()}
    return encode_message("keyframe_action", arrays, {"sender": sender, "error": error})


def decode_action(message: Message) -> KeyframeAction:
    """The action of a ``keyframe_action`` frame; a policy-side error raises ``RuntimeError``."""
    _check_kind(message, "keyframe_action")
    error = _meta(message, "error", str)
    if error:
        raise RuntimeError(f"the policy server failed: {error}")
    try:
        return KeyframeAction.from_vector(_array(message, "action", "float64", (9,)).copy())
    except ValueError as err:
        if isinstance(err, MessageError):
            raise
        raise MessageError("bad_content", f"keyframe action: {err}") from err


@dataclass(frozen=True)
class SimStatus:
    """What only a simulator knows: the task, its episode seed and whether it is solved."""

    kind: ClassVar[str] = "sim_status"
    task: str
    seed: int
    instruction: str
    success: bool
    time: float
    variation: int

    def encode(self, sender: str) -> bytes:
        return encode_message(
            self.kind,
            {},
            {
                "sender": sender,
                "task": self.task,
                "seed": int(self.seed),
                "variation": int(self.variation),
                "instruction": self.instruction,
                "success": bool(self.success),
                "time": float(self.time),
            },
        )

    @classmethod
    def decode(cls, message: Message) -> SimStatus:
        _check_kind(message, cls.kind)
        return cls(
            _meta(message, "task", str),
            _meta(message, "seed", int),
            _meta(message, "instruction", str),
            _meta(message, "success", bool),
            float(_meta(message, "time", (int, float))),
            _meta(message, "variation", int),
        )
