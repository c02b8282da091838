"""The mapping file of ``rvaf import rosbag``: which topics of a bag are the cameras, the arm's
joint states and the gripper, in which frames (JSON, validated when loaded).

    {
      "base_frame": "base_link",           # the robot base: the dataset's base frame
      "tool_frame": "tool0",               # tf frame of the tool point (the keyframe pose)
      "scene_bounds": [-0.05, -0.5, -0.05, 0.95, 0.5, 0.95],  # metres, base frame
      "cameras": {                         # dataset camera name → its topics
        "front": {"color": "/front/color/image_raw",
                  "depth": "/front/aligned_depth_to_color/image_raw",
                  "info": "/front/color/camera_info"}
      },
      "arm": {"topic": "/joint_states", "joints": ["joint1", "joint2", "..."]},
      "gripper": {"topic": "/joint_states", "joint": "finger_joint",
                  "metres_per_unit": 1.0,  # joint position → finger opening in metres
                  "full_opening": 0.085}   # metres; at least half of it counts as open
    }

Optional: ``"camera_sync"`` (seconds between the cameras' frames of one multi-camera frame,
default 0.025), ``"max_state_gap"`` (seconds between a frame and its joint state, 0.02, the
bridge recorder's bound) and ``"max_tf_gap"`` (seconds between a lookup and the nearest
dynamic transform, 0.05). Depth must be registered to the colour image (same size and
intrinsics; the colour image's ``frame_id`` is the camera's optical frame, REP 103).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any


class MappingError(ValueError):
    """The mapping file is unreadable or says something impossible; the message names it."""


@dataclass(frozen=True)
class CameraTopics:
    color: str
    depth: str
    info: str


@dataclass(frozen=True)
class BagMapping:
    base_frame: str
    tool_frame: str
    scene_bounds: tuple[float, ...]
    cameras: dict[str, CameraTopics]
    arm_topic: str
    arm_joints: tuple[str, ...]
    gripper_topic: str
    gripper_joint: str
    metres_per_unit: float = 1.0
    full_opening: float = 0.085
    camera_sync: float = 0.025
    max_state_gap: float = 0.02
    max_tf_gap: float = 0.05

    def topics(self) -> set[str]:
        named = {self.arm_topic, self.gripper_topic}
        for camera in self.cameras.values():
            named |= {camera.color, camera.depth, camera.info}
        return named

    def to_json(self) -> dict[str, Any]:
        return {
            "base_frame": self.base_frame,
            "tool_frame": self.tool_frame,
            "scene_bounds": list(self.scene_bounds),
            "cameras": {
                name: {"color": c.color, "depth": c.depth, "info": c.info}
                for name, c in self.cameras.items()
            },
            "arm": {"topic": self.arm_topic, "joints": list(self.arm_joints)},
            "gripper": {
                "topic": self.gripper_topic,
                "joint": self.gripper_joint,
                "metres_per_unit": self.metres_per_unit,
                "full_opening": self.full_opening,
            },
            "camera_sync": self.camera_sync,
            "max_state_gap": self.max_state_gap,
            "max_tf_gap": self.max_tf_gap,
        }

    @classmethod
    def from_json(cls, data: object, where: str = "mapping") -> BagMapping:
        def need(mapping: object, key: str, kind: type, context: str) -> Any:
            if not isinstance(mapping, dict) or key not in mapping:
                raise MappingError(f"{where}: {context} needs {key!r}")
            value = mapping[key]
            if kind is float and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            if not isinstance(value, kind) or (kind is str and not value):
                raise MappingError(f"{where}: {context}{key!r} must be a {kind.__name__}")
            return value

        def positive(mapping: dict, key: str, default: float) -> float:
            value = mapping.get(key, default)
            if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
                raise MappingError(f"{where}: {key!r} must be a positive number, got {value!r}")
            return float(value)

        if not isinstance(data, dict):
            raise MappingError(f"{where}: the mapping must be a JSON object")
        cameras_data = need(data, "cameras", dict, "")
        if not cameras_data:
            raise MappingError(f"{where}: 'cameras' names no camera")
        cameras = {
            str(name): CameraTopics(
                need(topics, "color", str, f"camera {name!r}: "),
                need(topics, "depth", str, f"camera {name!r}: "),
                need(topics, "info", str, f"camera {name!r}: "),
            )
            for name, topics in cameras_data.items()
        }
        bounds = need(data, "scene_bounds", list, "")
        if len(bounds) != 6 or not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in bounds
        ):
            raise MappingError(f"{where}: 'scene_bounds' must be 6 numbers (min xyz, max xyz)")
        if any(bounds[i] >= bounds[i + 3] for i in range(3)):
            raise MappingError(f"{where}: 'scene_bounds' needs min < max on every axis")
        arm = need(data, "arm", dict, "")
        joints = need(arm, "joints", list, "arm: ")
        if not joints or not all(isinstance(j, str) and j for j in joints):
            raise MappingError(f"{where}: arm: 'joints' must be a non-empty list of joint names")
        gripper = need(data, "gripper", dict, "")
        return cls(
            base_frame=need(data, "base_frame", str, ""),
            tool_frame=need(data, "tool_frame", str, ""),
            scene_bounds=tuple(float(v) for v in bounds),
            cameras=cameras,
            arm_topic=need(arm, "topic", str, "arm: "),
            arm_joints=tuple(joints),
            gripper_topic=need(gripper, "topic", str, "gripper: "),
            gripper_joint=need(gripper, "joint", str, "gripper: "),
            metres_per_unit=positive(gripper, "metres_per_unit", 1.0),
            full_opening=positive(gripper, "full_opening", 0.085),
            camera_sync=positive(data, "camera_sync", 0.025),
            max_state_gap=positive(data, "max_state_gap", 0.02),
            max_tf_gap=positive(data, "max_tf_gap", 0.05),
        )

    @classmethod
    def load(cls, path: Path | str) -> BagMapping:
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except OSError as err:
            raise MappingError(f"{path}: cannot read the mapping file ({err.strerror})") from None
        except json.JSONDecodeError as err:
            raise MappingError(f"{path}: not JSON ({err})") from None
        return cls.from_json(data, str(path))
