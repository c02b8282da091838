"""Training samples from a dataset: point clouds, instructions and targets, kept in memory.

Each sample is (observation at the previous keyframe → target keyframe action), as the dataset
format defines; with ``between_keyframe_samples``, also (a frame stored between two keyframes →
the next keyframe's action), whose proprioception carries the step of that keyframe's own
sample. Point clouds are fused and cropped once
(``geometry.point_cloud.fuse_observation``) and subsampled to ``max_points`` with a generator
seeded by the sample's position, so a dataset always gives the same samples.

The model's cube is the config's ``scene_bounds``: it must lie inside the cube the dataset was
recorded in (a tighter one is a crop of the same scene; one reaching outside it is refused),
and a target outside the model's cube is refused too (its translation heatmap would be all
zero, a sample that teaches nothing but noise). Failed demonstrations (``success`` false in
``episode.json``) are left out unless asked for, and how many were is logged.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from rvaf_core.dataset import Dataset, DatasetError
from rvaf_core.dataset_format import DATASET_JSON, EPISODES_DIR, episode_dir_name
from rvaf_core.types import KeyframeAction, Observation
from rvaf_model.config import RVAFConfig
from rvaf_model.encoders.text_encoder import TextEncoder
from rvaf_model.geometry.point_cloud import (
    base_to_cube,
    bounds_inside,
    cube_points,
    fuse_observation_base,
    pad_point_clouds,
    unit_colours,
)
from rvaf_model.network.batch import STEP_SCALE, Batch

logger = logging.getLogger(__name__)
GRIPPER_MAX_OPENING = 0.085  # metres: normalises the opening in the proprioception


@dataclass(frozen=True)
class Sample:
    points: np.ndarray  # (n, 3) float32 cube coordinates
    # (n, 3) uint8 RGB as the cameras recorded it, turned into [0, 1] floats by ``collate``:
    # a quarter of the bytes of float32, and the suite's 12,500 samples of 200 demonstrations
    # per task are held in memory by every training process. float32 [0, 1] is accepted too.
    colours: np.ndarray
    instruction: str
    proprio: np.ndarray  # (2,) float32
    target_position: np.ndarray  # (3,) float32 cube coordinates
    target_quaternion: np.ndarray  # (4,) float64 x, y, z, w
    gripper_open: int
    ignore_collisions: int
    task: str
    # True where the target is the episode's first keyframe (the policy's first decision, from
    # the scene as it was set up): the samples ``first_keyframe_weight`` draws more often.
    toward_first_keyframe: bool = False
    # (n,) bool: the points the augmentation left inside the cube (None: all of them). Points
    # outside stay in the arrays, never drawn: cheaper than copying the rest out.
    inside: np.ndarray | None = None


def proprioception(observation: Observation, step: int) -> np.ndarray:
    return np.array(
        [observation.gripper_opening / GRIPPER_MAX_OPENING, step / STEP_SCALE], dtype=np.float32
    )


def observation_cloud(
    observation: Observation, config: RVAFConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Fused, cropped and subsampled cloud of an observation, in the cube (float32) with [0, 1]
    colours: ``fuse_observation`` subsampled, converted after the subsample (the same values)."""
    points, colours = compact_observation_cloud(observation, config, rng)
    return points, unit_colours(colours)


def compact_observation_cloud(
    observation: Observation, config: RVAFConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """``observation_cloud`` with its colours left as the cameras' uint8 RGB (what a training
    sample keeps): the same points, the same draw of ``rng``."""
    points, colours = fuse_observation_base(observation, config.scene_bounds)
    if len(points) > config.max_points:
        keep = rng.choice(len(points), config.max_points, replace=False)
        points, colours = points[keep], colours[keep]
    return cube_points(points, config.scene_bounds), colours


def make_sample(
    observation: Observation,
    action: KeyframeAction,
    instruction: str,
    step: int,
    config: RVAFConfig,
    rng: np.random.Generator,
    task: str = "",
) -> Sample:
    points, colours = compact_observation_cloud(observation, config, rng)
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
        toward_first_keyframe=step == 0,
    )


def check_scene_bounds(dataset: Dataset, config: RVAFConfig) -> None:
    """``DatasetError`` unless the config's scene cube lies inside the cube the dataset was
    recorded in.

    The dataset stores camera images and base-frame targets, so a model cube inside the
    recorded one is a crop of the same scene (a tighter cube gives each object more pixels).
    A cube reaching outside it is refused rather than warned about: there the recorder vouched
    for nothing (other data's clouds, the robot's own body), and a model trained on it looks
    fine in its loss curve and fails on the robot. A target outside the model's cube is
    refused sample by sample (``check_target``).
    """
    recorded = np.asarray(dataset.scene_bounds, dtype=np.float64)
    model = np.asarray(config.scene_bounds, dtype=np.float64)
    if not bounds_inside(model, recorded):
        raise DatasetError(
            f"{dataset.root / DATASET_JSON}: the model config's scene_bounds {model.tolist()} "
            f"reach outside the dataset's {recorded.tolist()}; train with a cube inside the "
            "dataset's (dataclasses.replace(config, scene_bounds=...), rvaf train --set "
            "scene_bounds=[...])"
        )


def check_target(action: KeyframeAction, bounds: tuple[float, ...], where: str) -> None:
    """``DatasetError`` naming ``where`` if the action's position is outside the bounds."""
    lower, upper = np.asarray(bounds[:3]), np.asarray(bounds[3:])
    position = np.asarray(action.position, dtype=np.float64)
    if np.any(position < lower) or np.any(position > upper):
        raise DatasetError(
            f"{where}: target position {np.round(position, 4).tolist()} m is outside the scene "
            f"bounds {list(bounds)}: its translation target would be an all-zero heatmap"
        )


def load_samples(
    data: Path | str,
    config: RVAFConfig,
    *,
    tasks: list[str] | None = None,
    progress: bool = True,
    include_failed: bool = False,
) -> list[Sample]:
    """Every training sample of the dataset at ``data``; raises ``DatasetError`` up front for
    other scene bounds, an empty dataset, an unreadable episode or a target outside the
    bounds. Failed demonstrations are left out (and counted in the log) unless
    ``include_failed``."""
    dataset = Dataset(data)
    check_scene_bounds(dataset, config)
    episodes = [e for e in dataset.episodes() if tasks is None or e[0] in tasks]
    if not episodes:
        raise DatasetError(
            f"{data}: the dataset has no complete episode" + (f" of tasks {tasks}" if tasks else "")
        )
    samples: list[Sample] = []
    failed: list[tuple[str, int]] = []
    for position, (task, index) in enumerate(
        tqdm(episodes, desc="load dataset", unit="episode", disable=not progress)
    ):
        episode = dataset.load_episode(task, index)
        if not episode.success and not include_failed:
            failed.append((task, index))
            continue
        rng = np.random.default_rng(position)
        for step, (observation, action) in enumerate(episode.samples()):
            where = (
                f"{dataset.root / EPISODES_DIR / task / episode_dir_name(index)}: keyframe {step}"
            )
            check_target(action, config.scene_bounds, where)
            samples.append(
                make_sample(observation, action, episode.instruction, step, config, rng, task)
            )
        if config.between_keyframe_samples:
            for observation, action, step in episode.between_samples():
                samples.append(
                    make_sample(observation, action, episode.instruction, step, config, rng, task)
                )
    if failed:
        logger.warning(
            "%s: left out %d failed demonstrations (success = false), e.g. %s; "
            "include_failed=True (rvaf train --include-failed) trains on them too",
            data,
            len(failed),
            [f"{t}/{episode_dir_name(i)}" for t, i in failed[:3]],
        )
    if not samples:
        raise DatasetError(
            f"{data}: no training samples"
            + (f": all {len(failed)} demonstrations failed (success = false)" if failed else "")
        )
    logger.info("loaded %d samples from %d episodes", len(samples), len(episodes) - len(failed))
    return samples


def sample_colours(sample: Sample) -> np.ndarray:
    """A sample's colours as float32 in [0, 1] (the renderer's input)."""
    if sample.colours.dtype == np.uint8:
        return unit_colours(sample.colours)
    return sample.colours


def collate(samples: list[Sample], text_encoder: TextEncoder, rotation_bins) -> Batch:
    """Stack samples into a Batch; ``rotation_bins`` maps (4,) quaternions to (3,) bins."""
    points, colours, valid = pad_point_clouds(
        [(s.points, sample_colours(s)) for s in samples], keep=[s.inside for s in samples]
    )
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
