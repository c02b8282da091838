"""Read an RVAF dataset (format version 2, or 1) back into observations and keyframe actions.

Every file is treated as untrusted: the reader reads only regular files that resolve inside the
dataset (a symlink out of it, or a device such as ``/dev/zero``, is refused before a byte is
read), checks each file against the size and SHA-256 in its episode's ``manifest.json``
(version 2), then the format version, the presence, dtype and shape of every array, the frame
counts between arrays, the keyframe indices and the values (finite non-negative depth, rigid
extrinsics, unit quaternions), and raises ``DatasetError`` naming the file and the problem.
Every episode directory is listed, so a damaged one is an error when it is read, never silently
left out; what a crashed writer left (``.new-``/``.old-`` entries) and entries that are not
part of the format are logged.

Training pairs (docs/ARCHITECTURE.md): sample i of an episode is the observation at frame
``keyframe_indices[i - 1]`` (frame 0 for the first) with the target ``keyframe_actions[i]``.
Frames stored between two keyframes (neither frame 0 nor a keyframe) are optional extra pairs,
``Episode.between_samples``: each with the next keyframe's action as its target.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load

from rvaf_core.cameras import CameraParams
from rvaf_core.dataset_format import (
    ARRAYS_FILE,
    DATASET_JSON,
    EPISODE_JSON,
    EPISODES_DIR,
    SOURCES,
    DatasetError,
    DatasetInfo,
    check_arrays,
    episode_dir_name,
    list_task_dir,
    parse_json,
)
from rvaf_core.file_digests import IntegrityError, read_manifest, read_regular_file
from rvaf_core.types import CameraFrame, KeyframeAction, Observation

logger = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Episode:
    """One recorded episode: its metadata, its stored frames and its keyframe targets."""

    task: str
    index: int
    instruction: str  # the language goal given to the policy
    variation: int  # in [0, the task's variation count)
    seed: int
    source: str  # "sim" or "real"
    success: bool  # whether the demonstration reached the goal
    cameras: tuple[str, ...]
    frames: list[Observation]  # the F stored frames (not necessarily every recorded one)
    keyframe_indices: tuple[int, ...]  # (K,) indices into ``frames``, increasing
    keyframe_actions: list[KeyframeAction]  # (K,) targets
    extra: dict[str, Any]  # the writer's additional JSON metadata

    def __post_init__(self) -> None:
        if len(self.keyframe_indices) != len(self.keyframe_actions):
            raise ValueError(
                f"{len(self.keyframe_indices)} keyframe indices but "
                f"{len(self.keyframe_actions)} keyframe actions"
            )
        if any(not 0 <= i < len(self.frames) for i in self.keyframe_indices):
            raise ValueError(
                f"keyframe indices {list(self.keyframe_indices)} out of range for "
                f"{len(self.frames)} frames"
            )

    def samples(self) -> list[tuple[Observation, KeyframeAction]]:
        """The training pairs: (frame ``keyframe_indices[i - 1]``, or 0 for i = 0; action i)."""
        starts = [0, *self.keyframe_indices[:-1]]
        return [
            (self.frames[start], action)
            for start, action in zip(starts, self.keyframe_actions, strict=True)
        ]

    def between_samples(self) -> list[tuple[Observation, KeyframeAction, int]]:
        """The extra training pairs of the frames stored between keyframes: (frame f, the
        action of the first keyframe after f, that keyframe's position i in the list), for
        every f that is neither frame 0 nor a keyframe and comes before the last keyframe.
        ``samples()[i]`` has the same target: these are states on the way to it."""
        pairs: list[tuple[Observation, KeyframeAction, int]] = []
        keyframes = set(self.keyframe_indices)
        target = 0
        for frame in range(1, len(self.frames)):
            while target < len(self.keyframe_indices) and self.keyframe_indices[target] < frame:
                target += 1
            if target == len(self.keyframe_indices):
                break  # after the last keyframe: nothing is left to reach
            if frame not in keyframes:
                pairs.append((self.frames[frame], self.keyframe_actions[target], target))
        return pairs


class Dataset:
    """A dataset directory opened for reading; ``dataset.json`` is checked on opening."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: no such dataset directory")
        self.info = DatasetInfo.read(self.root / DATASET_JSON, within=self.root)
        if self.info.format_version < 2:
            logger.warning(
                "%s: dataset format version %d records no file digests, so its episodes are "
                "read unverified (a bit flip would go unnoticed); collect it again for version 2",
                self.root,
                self.info.format_version,
            )

    @property
    def format_version(self) -> int:
        return self.info.format_version

    @property
    def creator(self) -> str:
        return self.info.creator

    @property
    def cameras(self) -> tuple[str, ...]:
        return self.info.cameras

    @property
    def image_size(self) -> tuple[int, int]:
        """(H, W) pixels."""
        return self.info.image_size

    @property
    def scene_bounds(self) -> np.ndarray:
        """(6,) float64 metres: x_min, y_min, z_min, x_max, y_max, z_max in the base frame."""
        return np.array(self.info.scene_bounds, dtype=np.float64)

    @property
    def tasks(self) -> dict[str, int]:
        """Task name → number of variations."""
        return dict(self.info.tasks)

    @property
    def config(self) -> dict[str, Any]:
        return self.info.config

    def episodes(self, task: str | None = None) -> list[tuple[str, int]]:
        """(task, index) of every episode directory, of one task or of all, sorted.

        Every episode directory is listed, whole or damaged: loading a damaged one names its
        problem. An episode a crash left half-replaced (``.new-``/``.old-`` entries, completed
        by the next writer) and entries foreign to the format are logged as warnings."""
        tasks = sorted(self.info.tasks) if task is None else [self._known(task)]
        found = []
        for t in tasks:
            task_dir = self.root / EPISODES_DIR / t
            listing = list_task_dir(task_dir)
            if listing.pending:
                logger.warning(
                    "%s: a crash interrupted the writing of %s; they are left out until the next "
                    "writer (rvaf collect into this dataset) completes them",
                    task_dir,
                    list(listing.pending),
                )
            if listing.unexpected:
                logger.warning(
                    "%s: ignoring entries that are not episodes: %s",
                    task_dir,
                    list(listing.unexpected[:5]),
                )
            found += [(t, i) for i in listing.indices]
        return found

    def load_episode(self, task: str, index: int) -> Episode:
        """Load and check one episode; ``DatasetError`` names the bad file and the problem."""
        directory = self.root / EPISODES_DIR / self._known(task) / episode_dir_name(index)
        if not directory.is_dir():
            raise DatasetError(f"{directory}: no such episode directory")
        meta_path, arrays_path = directory / EPISODE_JSON, directory / ARRAYS_FILE
        meta_bytes, arrays_bytes = self._read_files(directory, (EPISODE_JSON, ARRAYS_FILE))
        meta = _episode_metadata(
            parse_json(meta_bytes, meta_path), task, index, self.info, meta_path
        )
        arrays = _parse_arrays(arrays_bytes, arrays_path)
        sizes = check_arrays(arrays, self.info.cameras, self.info.image_size, str(arrays_path))
        if sizes["F"] != meta["num_frames"]:
            raise DatasetError(
                f"{arrays_path}: holds {sizes['F']} frames but {meta_path.name} says "
                f"num_frames = {meta['num_frames']}"
            )
        indices = arrays["keyframe_indices"].tolist()
        if indices != meta["keyframe_indices"]:
            raise DatasetError(
                f"{arrays_path}: keyframe_indices {indices} differ from {meta_path.name}'s "
                f"{meta['keyframe_indices']}"
            )
        try:
            frames = [_observation(arrays, self.info, f) for f in range(sizes["F"])]
        except ValueError as err:  # DepthError and the types' checks
            raise DatasetError(f"{arrays_path}: {err}") from err
        actions = []
        for k, row in enumerate(arrays["keyframe_actions"]):
            try:
                actions.append(KeyframeAction.from_vector(row))
            except ValueError as err:
                raise DatasetError(f"{arrays_path}: keyframe_actions row {k}: {err}") from err
        return Episode(
            task=task,
            index=int(index),
            instruction=meta["instruction"],
            variation=meta["variation"],
            seed=meta["seed"],
            source=meta["source"],
            success=meta["success"],
            cameras=self.info.cameras,
            frames=frames,
            keyframe_indices=tuple(indices),
            keyframe_actions=actions,
            extra=meta["extra"],
        )

    def samples(self, task: str, index: int) -> list[tuple[Observation, KeyframeAction]]:
        """The (observation, target action) training pairs of one episode (Episode.samples)."""
        return self.load_episode(task, index).samples()

    def _read_files(self, directory: Path, names: tuple[str, ...]) -> list[bytes]:
        """The contents of the episode's files, each checked against the episode's manifest
        (format version 2) and read only if it is a regular file inside the dataset."""
        try:
            if self.info.format_version < 2:
                return [read_regular_file(directory / n, within=self.root) for n in names]
            manifest = read_manifest(directory, within=self.root)
            return [manifest.read(n, within=self.root) for n in names]
        except IntegrityError as err:
            raise DatasetError(str(err)) from None

    def _known(self, task: str) -> str:
        if task not in self.info.tasks:
            raise DatasetError(
                f"{self.root / DATASET_JSON}: unknown task {task!r}; the tasks are "
                f"{sorted(self.info.tasks)}"
            )
        return task


# episode.json field → the Python types it may have (bool is not accepted as an int).
_EPISODE_FIELDS: dict[str, tuple[type, ...]] = {
    "format_version": (int,),
    "task": (str,),
    "episode_index": (int,),
    "instruction": (str,),
    "variation": (int,),
    "seed": (int,),
    "source": (str,),
    "success": (bool,),
    "num_frames": (int,),
    "keyframe_indices": (list,),
    "cameras": (list,),
    "extra": (dict,),
}


def _episode_metadata(
    meta: dict[str, Any], task: str, index: int, info: DatasetInfo, path: Path
) -> dict[str, Any]:
    for key, types in _EPISODE_FIELDS.items():
        if key not in meta:
            raise DatasetError(f"{path}: missing field {key!r}")
        value = meta[key]
        if not isinstance(value, types) or (bool not in types and isinstance(value, bool)):
            raise DatasetError(
                f"{path}: field {key!r} must be {' or '.join(t.__name__ for t in types)}, "
                f"got {value!r}"
            )
    if meta["format_version"] != info.format_version:
        raise DatasetError(
            f"{path}: format version {meta['format_version']} differs from the dataset's "
            f"version {info.format_version} (dataset.json)"
        )
    if (meta["task"], meta["episode_index"]) != (task, index):
        raise DatasetError(
            f"{path}: describes task {meta['task']!r} episode {meta['episode_index']}, "
            f"expected {task!r} episode {index}"
        )
    if not all(isinstance(c, str) for c in meta["cameras"]):
        raise DatasetError(f"{path}: cameras must be names, got {meta['cameras']}")
    unknown = [c for c in meta["cameras"] if c not in info.cameras]
    if unknown or sorted(meta["cameras"]) != sorted(info.cameras):
        raise DatasetError(
            f"{path}: cameras {meta['cameras']} (unknown: {unknown}) differ from the "
            f"dataset's {list(info.cameras)}"
        )
    if meta["source"] not in SOURCES:
        raise DatasetError(f"{path}: source must be one of {SOURCES}, got {meta['source']!r}")
    if not 0 <= meta["variation"] < info.tasks[task]:
        raise DatasetError(
            f"{path}: variation {meta['variation']} out of range [0, {info.tasks[task]})"
        )
    if not all(isinstance(i, int) and not isinstance(i, bool) for i in meta["keyframe_indices"]):
        raise DatasetError(f"{path}: keyframe_indices must be integers")
    return meta


def _parse_arrays(data: bytes, path: Path) -> dict[str, np.ndarray]:
    try:
        return load(data)
    except (SafetensorError, ValueError, TypeError) as err:  # truncated, garbage, …
        raise DatasetError(f"{path}: not a valid safetensors file ({err})") from err


def _observation(arrays: dict[str, np.ndarray], info: DatasetInfo, f: int) -> Observation:
    """Frame ``f`` as an ``Observation``, its cameras rebuilt from that frame's parameters."""
    height, width = info.image_size
    cameras = {}
    for name in info.cameras:
        seg = arrays.get(f"segmentation/{name}")
        try:
            params = CameraParams(
                name,
                width,
                height,
                arrays[f"intrinsics/{name}"][f],
                arrays[f"extrinsics/{name}"][f],
            )
            cameras[name] = CameraFrame(
                params,
                arrays[f"rgb/{name}"][f],
                arrays[f"depth/{name}"][f],
                None if seg is None else seg[f],
            )
        except ValueError as err:
            raise ValueError(f"frame {f} camera {name!r}: {err}") from err
    try:
        return Observation(
            cameras=cameras,
            joint_positions=arrays["joint_positions"][f],
            gripper_opening=float(arrays["gripper_opening"][f]),
            gripper_pose=arrays["gripper_pose"][f],
            timestamp=float(arrays["timestamps"][f]),
        )
    except ValueError as err:
        raise ValueError(f"frame {f}: {err}") from err
