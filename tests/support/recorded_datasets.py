"""A small dataset shaped like a real recording, for the LeRobot export tests of both
environments (tests/rvaf_robot/test_lerobot_format.py in the workspace, tests/lerobot_env in
interop/lerobot): every 20 Hz frame stored, epoch times, 32×32 images of per-pixel colour noise
(the hardest input for a video codec), depth with pixels without a reading, a moving wrist
camera. On the test path through ``[tool.pytest.ini_options] pythonpath``."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rvaf_core.cameras import CameraParams, pinhole_intrinsics
from rvaf_core.dataset import DatasetWriter
from rvaf_core.geometry import euler_xyz_to_matrix, make_transform
from rvaf_core.types import CameraFrame, KeyframeAction, Observation

H = W = 32
BOUNDS = (-0.3, -0.5, 0.0, 0.7, 0.5, 1.0)
CAMERAS = ("front", "wrist")


def _frame(rng: np.random.Generator, t: float, joints: np.ndarray, opening: float) -> Observation:
    cameras = {}
    for c, name in enumerate(CAMERAS):
        extrinsics = make_transform(
            euler_xyz_to_matrix(rng.uniform(-np.pi, np.pi, 3)), rng.normal(size=3)
        )
        depth = rng.uniform(0.2, 2.0, (H, W)).astype(np.float32)
        depth[c, :5] = 0.0  # pixels without a reading
        cameras[name] = CameraFrame(
            CameraParams(name, W, H, pinhole_intrinsics(45.0 + 10 * c, W, H), extrinsics),
            rng.integers(0, 256, (H, W, 3), dtype=np.uint8),  # noise: the hardest for a codec
            depth,
        )
    quat = rng.normal(size=4)
    return Observation(
        cameras=cameras,
        joint_positions=joints,
        gripper_opening=opening,
        gripper_pose=np.concatenate([rng.normal(size=3), quat / np.linalg.norm(quat)]),
        timestamp=t,
    )


def _motion(frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Joints (F, 6) and gripper openings (F,) at 20 Hz: still, move, pause, close, move."""
    speed = np.zeros((frames, 6))
    speed[4:16] = 0.5  # rad/s
    speed[21:] = -0.4
    joints = np.cumsum(speed, axis=0) / 20.0
    opening = np.where(np.arange(frames) < 20, 0.08, 0.0)
    return joints, opening


def write_recording(
    out: Path, episodes: int = 2, frames: int = 40, scene_bounds: Sequence[float] = BOUNDS
) -> Path:
    """A dataset as a real recording stores it: every 20 Hz frame, epoch times."""
    writer = DatasetWriter(
        out,
        creator="tests",
        cameras=CAMERAS,
        image_size=(H, W),
        scene_bounds=scene_bounds,
        tasks={"stack_cups": 2, "wipe": 1},
        config={"note": "recording-like"},
    )
    joints, opening = _motion(frames)
    for e in range(episodes):
        rng = np.random.default_rng(e)
        observations = [
            _frame(rng, 1.8e9 + 0.05 * f + 7.0 * e, joints[f], float(opening[f]))
            for f in range(frames)
        ]
        indices = [17, 20, frames - 1]
        actions = [
            KeyframeAction(rng.normal(size=3), rng.normal(size=4), bool(k % 2), k == 1)
            for k in range(len(indices))
        ]
        writer.write_episode(
            ("stack_cups", "wipe")[e % 2],
            e,
            instruction=("stack the cups", "wipe the table")[e % 2],
            variation=0 if e % 2 else 1,
            seed=100 + e,
            source="real",
            success=e == 0,
            frames=observations,
            keyframe_indices=indices,
            keyframe_actions=actions,
            extra={"operator": "test", "episode": e},
        )
    return out
