"""Training samples from a dataset: point clouds, instructions and targets, kept in memory.

Each sample is (observation at the previous keyframe → target keyframe action), as the dataset
format defines. Point clouds are fused and cropped once (``point_cloud.fuse_observation``) and
subsampled to ``max_points`` with a generator seeded by the sample's position, so a dataset
always gives the same samples.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from rvaf_core.dataset import Dataset, DatasetError
from rvaf_core.types import KeyframeAction, Observation
from rvaf_model.batch import Batch
from rvaf_model.config import RVAFConfig
from rvaf_model.point_cloud import base_to_cube, fuse_observation, pad_point_clouds
from rvaf_model.text_encoder import TextEncoder

logger = logging.getLogger(__name__)
GRIPPER_MAX_OPENING = 0.085  # metres: normalises the opening in the proprioception
STEP_SCALE = 10.0  # keyframe steps: normalises the step index in the proprioception


@dataclass(frozen=True)
class Sample:
    points: np.ndarray  # (n, 3) float32 cube coordinates
    colours: np.ndarray  # (n, 3) float32 in [0, 1]
    instruction: str
    proprio: np.ndarray  # (2,) float32
    target_position: np.ndarray  # (3,) float32 cube coordinates
    target_quaternion: np.ndarray  # (4,) float64 x, y, z, w
    gripper_open: int
    ignore_collisions: int
    task: str


def proprioception(observation: Observation, step: int) -> np.ndarray:
    return np.array(
        [observation.gripper_opening / GRIPPER_MAX_OPENING, step / STEP_SCALE], dtype=np.float32
    )


def observation_cloud(
    observation: Observation, config: RVAFConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Fused, cropped and subsampled cloud of an observation."""
    points, colours = fuse_observation(observation, config.scene_bounds)
    if len(points) > config.max_points:
        keep = rng.choice(len(points), config.max_points, replace=False)
        points, colours = points[keep], colours[keep]
    return points, colours


def make_sample(
    observation: Observation,
    action: KeyframeAction,
    instruction: str,
    step: int,
    config: RVAFConfig,
    rng: np.random.Generator,
    task: str = "",
) -> Sample:
    points, colours = observation_cloud(observation, config, rng)
    target = base_to_cube(action.position[None], config.scene_bounds)[0].astype(np.float32)
    return Sample(
        points=points,
        colours=colours,
        instruction=instruction,
        proprio=proprioception(observation, step),
        target_position=target,
        target_quaternion=np.asarray(action.quaternion, dtype=np.float64),
        gripper_open=int(action.gripper_open),
        ignore_collisions=int(action.ignore_collisions),
        task=task,
    )


def load_samples(
    data: Path | str, config: RVAFConfig, *, tasks: list[str] | None = None, progress: bool = True
) -> list[Sample]:
    """Every training sample of the dataset at ``data``; raises ``DatasetError`` up front for an
    empty dataset or an unreadable episode."""
    dataset = Dataset(data)
    episodes = [e for e in dataset.episodes() if tasks is None or e[0] in tasks]
    if not episodes:
        raise DatasetError(
            f"{data}: the dataset has no complete episode" + (f" of tasks {tasks}" if tasks else "")
        )
    samples: list[Sample] = []
    for position, (task, index) in enumerate(
        tqdm(episodes, desc="load dataset", unit="episode", disable=not progress)
    ):
        episode = dataset.load_episode(task, index)
        rng = np.random.default_rng(position)
        for step, (observation, action) in enumerate(episode.samples()):
            samples.append(
                make_sample(observation, action, episode.instruction, step, config, rng, task)
            )
    logger.info("loaded %d samples from %d episodes", len(samples), len(episodes))
    return samples


def collate(samples: list[Sample], text_encoder: TextEncoder, rotation_bins) -> Batch:
    """Stack samples into a Batch; ``rotation_bins`` maps (4,) quaternions to (3,) bins."""
    points, colours, valid = pad_point_clouds([(s.points, s.colours) for s in samples])
    text, text_mask = text_encoder.encode([s.instruction for s in samples])
    return Batch(
        points=points,
        colours=colours,
        valid=valid,
        text=text,
        text_mask=text_mask,
        proprio=torch.as_tensor(np.stack([s.proprio for s in samples])),
        target_position=torch.as_tensor(np.stack([s.target_position for s in samples])),
        rotation_bins=torch.as_tensor(
            np.stack([rotation_bins(s.target_quaternion) for s in samples])
        ),
        gripper_open=torch.tensor([s.gripper_open for s in samples]),
        ignore_collisions=torch.tensor([s.ignore_collisions for s in samples]),
    )
