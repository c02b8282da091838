"""The four RGB-D cameras of the task suite, placed as RLBench places its cameras.

``front`` faces the robot across the table, ``left_shoulder`` and ``right_shoulder`` look down
over the robot's shoulders, and ``wrist`` rides on the gripper looking along the approach
direction. All are given in the robot base frame (z up, metres); the table top is z = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

CAMERA_NAMES: tuple[str, ...] = ("front", "left_shoulder", "right_shoulder", "wrist")


@dataclass(frozen=True)
class FixedCamera:
    """A camera fixed in the world, aimed at a point."""

    name: str
    position: tuple[float, float, float]  # metres, base frame
    target: tuple[float, float, float]  # the point the optical axis passes through
    fovy_degrees: float  # vertical field of view


FIXED_CAMERAS: tuple[FixedCamera, ...] = (
    FixedCamera("front", (1.15, 0.0, 0.6), (0.45, 0.0, 0.0), 50.0),
    FixedCamera("left_shoulder", (0.2, 0.6, 0.65), (0.5, -0.05, 0.0), 55.0),
    FixedCamera("right_shoulder", (0.2, -0.6, 0.65), (0.5, 0.05, 0.0), 55.0),
)
WRIST_FOVY_DEGREES = 60.0
# Wrist camera mount in the tool frame: behind the fingertips and offset to one side of the
# fingers, so the fingers frame the bottom of the image without hiding the target.
WRIST_OFFSET_IN_TOOL = (0.0, -0.06, -0.10)


@dataclass(frozen=True)
class CameraRigConfig:
    """Image size and rendering options of the rig."""

    width: int = 128  # pixels; RLBench's default
    height: int = 128  # pixels
    shadows: bool = False  # off by default: 30–40 ms a frame with, ~1 ms without (software GL)
    cameras: tuple[str, ...] = CAMERA_NAMES  # which of the rig's cameras to render

    def __post_init__(self) -> None:
        if self.width < 8 or self.height < 8:
            raise ValueError(f"image size must be at least 8×8, got {self.width}×{self.height}")
        unknown = set(self.cameras) - set(CAMERA_NAMES)
        if unknown or not self.cameras:
            raise ValueError(
                f"cameras must be a non-empty subset of {CAMERA_NAMES}, got {self.cameras}"
            )


def look_at_xyaxes(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """MuJoCo ``xyaxes`` (camera x and y axes in the world) of a camera aimed at ``target``.

    MuJoCo cameras look along their −z axis with +y up; the image's right is +x.
    """
    forward = np.asarray(target, dtype=np.float64) - np.asarray(position, dtype=np.float64)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-9:  # looking straight down: pick the base x axis as "up"
        right = np.cross(forward, [1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return np.concatenate([right, up])


def add_fixed_cameras(spec: mujoco.MjSpec) -> None:
    """Add the rig's fixed cameras to a scene's world body."""
    for camera in FIXED_CAMERAS:
        spec.worldbody.add_camera(
            name=camera.name,
            pos=list(camera.position),
            xyaxes=look_at_xyaxes(np.array(camera.position), np.array(camera.target)).tolist(),
            fovy=camera.fovy_degrees,
        )
