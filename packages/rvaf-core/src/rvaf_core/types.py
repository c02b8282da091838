"""Observation and keyframe-action types: what the simulator, the robot, the dataset and the
policy hand each other.

Conventions (docs/ARCHITECTURE.md, "Frame and unit conventions"): everything is in the robot
base frame, metres and radians; quaternions are unit (x, y, z, w), scalar last; RGB is H×W×3
uint8; depth is H×W float32 metres with 0 = no reading (NaN and negative values are rejected);
segmentation is H×W int32 object ids with −1 = background; times are float64 seconds since the
epoch. Each type checks its fields once, in ``__post_init__``, and names the bad value.

The dataclasses are frozen (fields cannot be rebound) but the numpy arrays they hold are not
copied and stay writable: a caller that mutates one after construction bypasses the checks,
which is why the dataset writer checks the arrays again before it stores them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rvaf_core.cameras import CameraParams, check_depth
from rvaf_core.geometry import normalize_quat

# Layout of KeyframeAction.to_vector(), the order of the dataset's `keyframe_actions` rows.
ACTION_VECTOR_SIZE = 9  # position (3), quaternion x, y, z, w (4), gripper open (1), ignore (1)

# A quaternion whose norm is this close to 1 and whose w ≥ 0 is kept bit for bit, so that
# to_vector → from_vector (and so a dataset round trip) is exact; dividing an already unit
# quaternion by its computed norm can change the last bit.
_UNIT_QUAT_ATOL = 1e-12


def _finite_vector(value: object, size: int | None, what: str) -> np.ndarray:
    """``value`` as a finite float64 1-D array (of ``size`` elements when given)."""
    array = np.asarray(value, dtype=np.float64)
    if array.ndim != 1 or (size is not None and array.shape[0] != size):
        expected = f"({size},)" if size is not None else "(n,)"
        raise ValueError(f"{what} must have shape {expected}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{what} must be finite, got {array.tolist()}")
    return array


def _finite_float(value: object, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{what} must be a number, got {value!r}")
    result = float(value)
    if not np.isfinite(result):
        raise ValueError(f"{what} must be finite, got {result}")
    return result


def _flag(value: object, what: str) -> bool:
    # Only real booleans: a float 0.3 or the string "False" is a bug upstream, not a flag.
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"{what} must be a bool, got {value!r}")
    return bool(value)


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """One camera's images at one instant, with the camera's parameters at that instant."""

    camera: CameraParams  # intrinsics (pixels) and camera-to-base extrinsics (metres)
    rgb: np.ndarray  # (H, W, 3) uint8 RGB
    depth: np.ndarray  # (H, W) float32 metres, 0 = no reading; float64 input is converted
    segmentation: np.ndarray | None = None  # (H, W) int32 object ids, −1 = background (sim)

    def __post_init__(self) -> None:
        name, size = self.camera.name, (self.camera.height, self.camera.width)
        rgb = np.asarray(self.rgb)
        if rgb.dtype != np.uint8 or rgb.shape != (*size, 3):
            raise ValueError(
                f"camera {name!r}: rgb must be {(*size, 3)} uint8, got {rgb.shape} {rgb.dtype}"
            )
        object.__setattr__(self, "rgb", rgb)
        object.__setattr__(self, "depth", check_depth(self.depth, self.camera))
        if self.segmentation is not None:
            seg = np.asarray(self.segmentation)
            if seg.dtype != np.int32 or seg.shape != size:
                raise ValueError(
                    f"camera {name!r}: segmentation must be {size} int32, "
                    f"got {seg.shape} {seg.dtype}"
                )
            object.__setattr__(self, "segmentation", seg)


@dataclass(frozen=True, eq=False)
class Observation:
    """Everything the robot senses at one instant: one or more cameras and the arm's state."""

    cameras: dict[str, CameraFrame]  # camera name → frame; 1 to N cameras, any names
    joint_positions: np.ndarray  # (J,) float64 radians, in the robot description's joint order
    gripper_opening: float  # finger opening in metres (state, not the 0/1 action)
    gripper_pose: np.ndarray  # (7,) float64: position (3) metres + quaternion x, y, z, w (4)
    timestamp: float  # capture time, float64 seconds since the epoch

    def __post_init__(self) -> None:
        if not isinstance(self.cameras, dict) or not self.cameras:
            raise ValueError(f"cameras must be a non-empty dict, got {self.cameras!r}")
        for name, frame in self.cameras.items():
            if not isinstance(frame, CameraFrame):
                raise ValueError(f"camera {name!r}: expected a CameraFrame, got {type(frame)}")
            if frame.camera.name != name:
                raise ValueError(
                    f"camera key {name!r} does not match its parameters' name {frame.camera.name!r}"
                )
        # A copy, so that adding a camera to the caller's dict later does not change this one.
        object.__setattr__(self, "cameras", dict(self.cameras))
        joints = _finite_vector(self.joint_positions, None, "joint_positions")
        if joints.shape[0] == 0:
            raise ValueError("joint_positions must hold at least one joint")
        object.__setattr__(self, "joint_positions", joints)
        opening = _finite_float(self.gripper_opening, "gripper_opening")
        if opening < 0:
            raise ValueError(f"gripper_opening is metres and must be ≥ 0, got {opening}")
        object.__setattr__(self, "gripper_opening", opening)
        pose = _finite_vector(self.gripper_pose, 7, "gripper_pose")
        norm = float(np.linalg.norm(pose[3:]))
        if abs(norm - 1.0) > 1e-3:
            raise ValueError(
                f"gripper_pose quaternion (x, y, z, w) must be unit, got {pose[3:].tolist()} "
                f"(norm {norm})"
            )
        object.__setattr__(self, "gripper_pose", pose)
        object.__setattr__(self, "timestamp", _finite_float(self.timestamp, "timestamp"))


@dataclass(frozen=True, eq=False)
class KeyframeAction:
    """A keyframe target: the gripper pose to reach, its open state and the collision flag."""

    position: np.ndarray  # (3,) float64 metres, base frame
    quaternion: np.ndarray  # (4,) x, y, z, w; stored unit with w ≥ 0 (normalize_quat)
    gripper_open: bool  # True = open (action 1), False = closed (action 0)
    ignore_collisions: bool  # True = the motion may make contact (PerAct)

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _finite_vector(self.position, 3, "position"))
        quat = _finite_vector(self.quaternion, 4, "quaternion")
        canonical = normalize_quat(quat)  # raises on a zero quaternion
        already_canonical = abs(np.linalg.norm(quat) - 1.0) <= _UNIT_QUAT_ATOL and quat[3] >= 0
        object.__setattr__(self, "quaternion", quat if already_canonical else canonical)
        object.__setattr__(self, "gripper_open", _flag(self.gripper_open, "gripper_open"))
        object.__setattr__(
            self, "ignore_collisions", _flag(self.ignore_collisions, "ignore_collisions")
        )

    def to_vector(self) -> np.ndarray:
        """(9,) float64: position (3), quaternion x, y, z, w (4), gripper open, ignore."""
        flags = [float(self.gripper_open), float(self.ignore_collisions)]
        return np.concatenate([self.position, self.quaternion, flags])

    @classmethod
    def from_vector(cls, vector: np.ndarray) -> KeyframeAction:
        """Inverse of :meth:`to_vector`. The two flags must be exactly 0 or 1: this reads stored
        actions; a network's continuous outputs are thresholded by the model, not here."""
        v = _finite_vector(vector, ACTION_VECTOR_SIZE, "action vector")
        for i, what in ((7, "gripper_open"), (8, "ignore_collisions")):
            if v[i] not in (0.0, 1.0):
                raise ValueError(f"action vector {what} (element {i}) must be 0 or 1, got {v[i]}")
        return cls(v[:3].copy(), v[3:7].copy(), bool(v[7] == 1.0), bool(v[8] == 1.0))
