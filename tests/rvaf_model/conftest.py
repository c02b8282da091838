"""Shared fixtures of the model tests: a small synthetic dataset in the documented format, and
random batches for the model's forward and backward passes.

The scenes are synthetic (a coloured box on a table seen by two pinhole cameras) so that the
model tests do not depend on the simulator; the format is the one ``rvaf collect`` writes.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

from rvaf_core.cameras import CameraParams, pinhole_intrinsics
from rvaf_core.dataset import DatasetWriter
from rvaf_core.geometry import euler_xyz_to_matrix, make_transform, matrix_to_quat
from rvaf_core.types import CameraFrame, KeyframeAction, Observation
from rvaf_model.config import RVAFConfig
from rvaf_model.network.batch import Batch

TEXT_DIM = 24  # width of the random instruction embeddings of ``random_batch``

BOUNDS = (-0.05, -0.5, -0.05, 0.95, 0.5, 0.95)
SIZE = 48


def _camera(name: str, position: list[float], roll: float) -> CameraParams:
    # Looking down at the table from above, turned about the optical axis by ``roll``.
    rotation = euler_xyz_to_matrix([np.pi, 0.0, roll])
    return CameraParams(
        name, SIZE, SIZE, pinhole_intrinsics(70.0, SIZE, SIZE), make_transform(rotation, position)
    )


CAMERAS = (_camera("top_a", [0.45, 0.0, 1.0], 0.0), _camera("top_b", [0.5, 0.1, 0.9], 0.5))


def synthetic_observation(box_xy: np.ndarray, colour: tuple[int, int, int]) -> Observation:
    """A table at z = 0 with a 10 cm box of ``colour`` at ``box_xy``, ray-cast exactly."""
    frames = {}
    for camera in CAMERAS:
        K, T = camera.intrinsics, camera.extrinsics
        v, u = np.meshgrid(np.arange(SIZE), np.arange(SIZE), indexing="ij")
        rays = (
            np.stack(
                [(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, dtype=float)],
                axis=-1,
            )
            @ T[:3, :3].T
        )  # (H, W, 3) base-frame directions
        origin = T[:3, 3]
        depth_table = (0.0 - origin[2]) / rays[..., 2]  # camera z = depth for unit-z rays
        depth_box = (0.1 - origin[2]) / rays[..., 2]
        hit_box = origin[:2] + depth_box[..., None] * rays[..., :2]
        on_box = np.all(np.abs(hit_box - box_xy) <= 0.05, axis=-1)
        depth = np.where(on_box, depth_box, depth_table).astype(np.float32)
        rgb = np.where(on_box[..., None], np.array(colour, np.uint8), np.uint8(180))
        frames[camera.name] = CameraFrame(camera, rgb.astype(np.uint8), depth)
    return Observation(frames, np.zeros(6), 0.085, np.array([0.4, 0, 0.4, 0, 0, 0, 1.0]), 0.0)


def synthetic_writer(root: Path, variations: int = 2) -> DatasetWriter:
    """A dataset writer for the synthetic scenes: task ``reach_box``, the two cameras."""
    return DatasetWriter(
        root,
        creator="tests",
        cameras=[c.name for c in CAMERAS],
        image_size=(SIZE, SIZE),
        scene_bounds=BOUNDS,
        tasks={"reach_box": variations},
        config={},
    )


def write_synthetic_dataset(root: Path, episodes: int = 4) -> Path:
    """Episodes of 'reach the red/blue box': one keyframe above the named box."""
    writer = synthetic_writer(root)
    rng = np.random.default_rng(0)
    down = matrix_to_quat(euler_xyz_to_matrix([np.pi, 0.0, 0.0]))
    for index in range(episodes):
        variation = index % 2
        xy = np.array([rng.uniform(0.3, 0.6), rng.uniform(-0.25, 0.25)])
        colour = (220, 30, 30) if variation == 0 else (30, 30, 220)
        observation = synthetic_observation(xy, colour)
        action = KeyframeAction(
            np.array([*xy, 0.15]), down, gripper_open=variation == 0, ignore_collisions=False
        )
        writer.write_episode(
            "reach_box",
            index,
            instruction=f"reach the box {index}",
            variation=variation,
            seed=index,
            source="sim",
            success=True,
            frames=[observation, observation],
            keyframe_indices=[1],
            keyframe_actions=[action],
        )
    return root


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_synthetic_dataset(tmp_path_factory.mktemp("data") / "synthetic")


def _random_batch(config: RVAFConfig, b: int = 2, n: int = 500, seed: int = 0) -> Batch:
    """b ≤ 2 samples of n random points in the scene box, 5 text tokens (the second sample's
    last two padded) and random targets."""
    g = torch.Generator().manual_seed(seed)
    return Batch(
        points=torch.rand(b, n, 3, generator=g) * 1.6 - 0.8,
        colours=torch.rand(b, n, 3, generator=g),
        valid=torch.ones(b, n, dtype=torch.bool),
        text=torch.randn(b, 5, TEXT_DIM, generator=g),
        text_mask=torch.tensor([[True] * 5, [True, True, True, False, False]][:b]),
        proprio=torch.rand(b, 2, generator=g),
        target_position=torch.rand(b, 3, generator=g) * 1.2 - 0.6,
        rotation_bins=torch.randint(0, config.rotation_bins, (b, 3), generator=g),
        gripper_open=torch.tensor([0, 1][:b]),
        ignore_collisions=torch.tensor([1, 0][:b]),
    )


@pytest.fixture
def random_batch() -> Callable[..., Batch]:
    """``random_batch(config, b=2, n=500, seed=0)``: a random training batch for ``config``."""
    return _random_batch
