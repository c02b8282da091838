"""Building blocks of task scenes: placing and adding simple objects, and top-down poses."""

from __future__ import annotations

import mujoco
import numpy as np

from rvaf_core.geometry import euler_xyz_to_matrix, matrix_to_quat
from rvaf_core.types import KeyframeAction

# Region of the table where task objects are placed (base frame, metres): in front of the
# robot, inside the reach of the arm with the tool pointing down.
PLACEMENT_X = (0.35, 0.62)
PLACEMENT_Y = (-0.25, 0.25)
# Tool pointing down with the fingers closing along the base y axis (yaw 0).
_TOP_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def sample_positions(
    rng: np.random.Generator,
    count: int,
    min_distance: float,
    *,
    x_range: tuple[float, float] = PLACEMENT_X,
    y_range: tuple[float, float] = PLACEMENT_Y,
    max_tries: int = 10_000,
) -> np.ndarray:
    """``count`` (x, y) points in the region, pairwise at least ``min_distance`` apart."""
    points: list[np.ndarray] = []
    for _ in range(max_tries):
        candidate = np.array([rng.uniform(*x_range), rng.uniform(*y_range)])
        if all(np.linalg.norm(candidate - p) >= min_distance for p in points):
            points.append(candidate)
            if len(points) == count:
                return np.array(points)
    raise RuntimeError(f"could not place {count} objects {min_distance} m apart")


def yaw_quat_wxyz(yaw: float) -> list[float]:
    """MuJoCo (w, x, y, z) quaternion of a rotation by ``yaw`` radians about z."""
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def add_box(
    spec: mujoco.MjSpec,
    name: str,
    position: tuple[float, float, float] | np.ndarray,
    half_size: tuple[float, float, float],
    rgba: list[float],
    *,
    yaw: float = 0.0,
    mass: float = 0.1,
    free: bool = True,
    friction: tuple[float, float, float] = (1.0, 0.005, 0.0001),
) -> mujoco.MjsBody:
    """A box body (free to move unless ``free`` is false) resting where it is placed."""
    body = spec.worldbody.add_body(name=name, pos=list(position), quat=yaw_quat_wxyz(yaw))
    if free:
        body.add_freejoint(name=f"{name}_joint")
    body.add_geom(
        name=f"{name}_geom",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=list(half_size),
        rgba=rgba,
        mass=mass,
        friction=list(friction),
        condim=4,
    )
    return body


def tool_pose(position: np.ndarray, yaw: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Position and quaternion (x, y, z, w) of the tool pointing down, turned by ``yaw``."""
    rotation = euler_xyz_to_matrix([0.0, 0.0, yaw]) @ _TOP_DOWN
    return np.asarray(position, dtype=np.float64), matrix_to_quat(rotation)


def top_down_action(
    position: np.ndarray,
    yaw: float = 0.0,
    *,
    gripper_open: bool,
    ignore_collisions: bool,
) -> KeyframeAction:
    """A keyframe with the tool pointing down at ``position`` (metres, base frame)."""
    pos, quat = tool_pose(position, yaw)
    return KeyframeAction(pos, quat, gripper_open=gripper_open, ignore_collisions=ignore_collisions)


def grasp_yaw(object_yaw: float) -> float:
    """A tool yaw that grasps a box across its faces: the object's yaw folded into ±45°.

    A box looks the same every quarter turn, and the gripper every half turn, so the nearest
    of the equivalent yaws keeps the wrist from winding up.
    """
    return float((object_yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4)
