"""The one dataset writer that simulated and real recordings both go through (format version 2).

Each episode is built in a staged directory beside its final place: ``arrays.safetensors``,
``episode.json``, then ``manifest.json`` with their sizes and SHA-256 digests; it is published
with ``rvaf_core.atomic_files.publish_directory`` (fsync of every file and of the directories,
renames under a lock), so a crash leaves either the whole episode or none, never touches the
episodes already written, and an interrupted replace (``overwrite=True``) is completed by the
next writer. ``dataset.json`` is replaced atomically too. Reopening an existing dataset checks
that it is compatible, so collection can resume where it stopped; the next writer in a
directory completes interrupted replaces and deletes the temporary entries of crashed writers.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeGuard, cast

import numpy as np
from safetensors.numpy import save

from rvaf_core.atomic_files import (
    TEMP_PREFIX,
    RecoveryError,
    fsync_dir,
    publish_directory,
    recover_all,
    recover_directory,
    remove_stale_temps,
    staged_directory,
    write_file_synced,
    write_json_atomic,
)
from rvaf_core.cameras import DepthError, check_depth
from rvaf_core.dataset_format import (
    ARRAYS_FILE,
    DATASET_JSON,
    EPISODE_JSON,
    EPISODES_DIR,
    FORMAT_VERSION,
    SOURCES,
    DatasetError,
    DatasetInfo,
    check_arrays,
    check_name,
    episode_dir_name,
    list_task_dir,
    to_json_text,
)
from rvaf_core.file_digests import write_manifest
from rvaf_core.types import KeyframeAction, Observation

logger = logging.getLogger(__name__)


class DatasetWriter:
    """Create a dataset directory, or reopen a compatible one, and write episodes into it."""

    def __init__(
        self,
        root: str | os.PathLike[str],
        *,
        creator: str,
        cameras: Sequence[str],
        image_size: tuple[int, int],  # (H, W) pixels
        scene_bounds: Sequence[float],  # (x_min, y_min, z_min, x_max, y_max, z_max) metres
        tasks: Mapping[str, int],  # task name → number of variations
        config: Mapping[str, object],  # the writer's configuration, stored in dataset.json
    ) -> None:
        self.root = Path(root)
        wanted = DatasetInfo(
            creator=creator,
            cameras=tuple(cameras),
            image_size=image_size,  # DatasetInfo makes it a tuple of two ints
            scene_bounds=tuple(scene_bounds),
            tasks=dict(tasks),
            config=dict(config),
        )
        path = self.root / DATASET_JSON
        if path.exists():
            existing = DatasetInfo.read(path, within=self.root)
            self.info = _resumed(existing, wanted, path)
            if self.info != existing:
                write_json_atomic(path, self.info.to_json(), "dataset.json")
        else:
            self.root.mkdir(parents=True, exist_ok=True)
            foreign = [e.name for e in self.root.iterdir() if not e.name.startswith(TEMP_PREFIX)]
            if foreign:
                raise DatasetError(
                    f"{self.root}: not a dataset (no {DATASET_JSON}) and not empty: "
                    f"{sorted(foreign)[:5]}; refusing to write into it"
                )
            write_json_atomic(path, wanted.to_json(), "dataset.json")
            self.info = wanted
        remove_stale_temps(self.root)
        episodes = self.root / EPISODES_DIR
        episodes.mkdir(exist_ok=True)
        for task_dir in sorted(episodes.iterdir()):
            if task_dir.name.startswith(".") or not task_dir.is_dir():
                continue
            try:  # what crashed writers left: interrupted replaces completed, temporaries gone
                recover_all(task_dir)
            except RecoveryError as err:
                raise DatasetError(str(err)) from None

    def has_episode(self, task: str, index: int) -> bool:
        """Whether episode ``index`` of ``task`` is on disk."""
        return index in self.episode_indices(task)

    def episode_indices(self, task: str) -> list[int]:
        """Sorted indices of the episodes of ``task`` on disk.

        Episodes are published whole, so each of these was complete when written; one damaged
        since is reported by the reader (naming the file), and is replaced only on request
        (``overwrite=True``), never re-recorded behind the user's back."""
        return list(list_task_dir(self.root / EPISODES_DIR / check_name(task, "task")).indices)

    def write_episode(
        self,
        task: str,
        episode_index: int,
        *,
        instruction: str,
        variation: int,
        seed: int,
        source: str,  # "sim" or "real"
        success: bool,
        frames: Sequence[Observation],  # the stored frames, F ≥ 1
        keyframe_indices: Sequence[int],  # indices into ``frames``, increasing
        keyframe_actions: Sequence[KeyframeAction],  # one target per keyframe
        extra: Mapping[str, object] | None = None,  # more JSON-able metadata
        overwrite: bool = False,
    ) -> Path:
        """Write one episode atomically and return its directory.

        Everything is checked before anything touches the disk; an existing complete episode
        is kept (``DatasetError``) unless ``overwrite`` is true.
        """
        if task not in self.info.tasks:
            raise DatasetError(
                f"unknown task {task!r}; the dataset's tasks are {sorted(self.info.tasks)}"
            )
        name = episode_dir_name(episode_index)
        task_dir = self.root / EPISODES_DIR / task
        final = task_dir / name
        where = str(final)
        meta = self._metadata(
            task, int(episode_index), instruction, variation, seed, source, success, extra, where
        )
        arrays = _episode_arrays(frames, keyframe_indices, keyframe_actions, self.info, where)
        sizes = check_arrays(arrays, self.info.cameras, self.info.image_size, where)
        meta["num_frames"] = sizes["F"]
        meta["keyframe_indices"] = arrays["keyframe_indices"].tolist()
        episode_json = (to_json_text(meta, f"{where}: metadata") + "\n").encode("utf-8")
        arrays_bytes = save(arrays)

        if not task_dir.is_dir():
            task_dir.mkdir(parents=True)
            fsync_dir(task_dir.parent)
        exists = f"{where}: episode already exists; pass overwrite=True to replace it"
        try:
            recover_directory(final)
            if final.exists() and not overwrite:  # before the work of staging it
                raise DatasetError(exists)
            with staged_directory(final) as staged:
                write_file_synced(staged / ARRAYS_FILE, arrays_bytes)
                write_file_synced(staged / EPISODE_JSON, episode_json)
                write_manifest(staged, [ARRAYS_FILE, EPISODE_JSON])  # last: it vouches for both
                publish_directory(staged, final, replace=overwrite)
        except FileExistsError:  # another process published it meanwhile
            raise DatasetError(exists) from None
        except RecoveryError as err:
            raise DatasetError(str(err)) from None
        logger.debug("wrote %s (%d frames)", final, sizes["F"])
        return final

    def _metadata(
        self,
        task: str,
        index: int,
        instruction: object,
        variation: object,
        seed: object,
        source: object,
        success: object,
        extra: Mapping[str, object] | None,
        where: str,
    ) -> dict[str, Any]:
        if not isinstance(instruction, str) or not instruction:
            raise DatasetError(
                f"{where}: instruction must be a non-empty string, got {instruction!r}"
            )
        count = self.info.tasks[task]
        if not _is_int(variation) or not 0 <= variation < count:
            raise DatasetError(
                f"{where}: variation must be an integer in [0, {count}), got {variation!r}"
            )
        if not _is_int(seed):
            raise DatasetError(f"{where}: seed must be an integer, got {seed!r}")
        if source not in SOURCES:
            raise DatasetError(f"{where}: source must be one of {SOURCES}, got {source!r}")
        if not isinstance(success, bool | np.bool_):
            raise DatasetError(f"{where}: success must be a bool, got {success!r}")
        if extra is not None and not isinstance(extra, Mapping):
            raise DatasetError(f"{where}: extra must be a dict, got {type(extra).__name__}")
        return {
            "format_version": FORMAT_VERSION,
            "task": task,
            "episode_index": index,
            "instruction": instruction,
            "variation": int(variation),
            "seed": int(seed),
            "source": source,
            "success": bool(success),
            "num_frames": None,  # filled in once the arrays are checked
            "keyframe_indices": None,
            "cameras": list(self.info.cameras),
            "extra": dict(extra or {}),
        }


def _is_int(value: object) -> TypeGuard[int | np.integer]:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def _resumed(existing: DatasetInfo, wanted: DatasetInfo, path: Path) -> DatasetInfo:
    """The info to continue with when reopening: refuse what would mix incompatible episodes."""
    differences = [
        f"{what}: the dataset has {old}, this writer has {new}"
        for what, old, new in (
            ("cameras", list(existing.cameras), list(wanted.cameras)),
            ("image_size", existing.image_size, wanted.image_size),
            ("scene_bounds", existing.scene_bounds, wanted.scene_bounds),
        )
        if old != new
    ]
    differences += [
        f"task {task!r} variations: the dataset has {existing.tasks[task]}, this writer has {n}"
        for task, n in wanted.tasks.items()
        if task in existing.tasks and existing.tasks[task] != n
    ]
    if existing.format_version != FORMAT_VERSION:
        # Appending version-2 episodes (with manifests) to a version-1 dataset would make one
        # dataset of two formats; rewriting the old episodes' digests would vouch for files
        # this writer never wrote.
        raise DatasetError(
            f"{path}: cannot resume writing: the dataset has format version "
            f"{existing.format_version}, this writer writes version {FORMAT_VERSION}; collect "
            "into a new directory"
        )
    if differences:
        raise DatasetError(f"{path}: cannot resume writing: " + "; ".join(differences))
    if (existing.creator, existing.config) != (wanted.creator, wanted.config):
        logger.warning("%s: keeping the dataset's creator and config, not this writer's", path)
    # New tasks may join a resumed dataset; the tasks already there keep their counts.
    return dataclasses.replace(existing, tasks={**wanted.tasks, **existing.tasks})


def _episode_arrays(
    frames: Sequence[Observation],
    keyframe_indices: Sequence[int],
    keyframe_actions: Sequence[KeyframeAction],
    info: DatasetInfo,
    where: str,
) -> dict[str, np.ndarray]:
    """Stack the frames into the format's arrays, checking what the types cannot see."""
    if len(frames) == 0:
        raise DatasetError(f"{where}: an episode needs at least one frame")
    height, width = info.image_size
    with_segmentation = {
        c: frames[0].cameras[c].segmentation is not None
        for c in info.cameras
        if c in frames[0].cameras
    }
    num_joints = None
    for f, obs in enumerate(frames):
        if not isinstance(obs, Observation):
            raise DatasetError(f"{where}: frame {f} is a {type(obs).__name__}, not an Observation")
        unknown = sorted(set(obs.cameras) - set(info.cameras))
        missing = [c for c in info.cameras if c not in obs.cameras]
        if unknown or missing:
            raise DatasetError(
                f"{where}: frame {f}: unknown cameras {unknown}, missing cameras {missing}; "
                f"the dataset's cameras are {list(info.cameras)}"
            )
        for name, cam in obs.cameras.items():
            if (cam.camera.height, cam.camera.width) != (height, width):
                raise DatasetError(
                    f"{where}: frame {f} camera {name!r} is {cam.camera.height}×"
                    f"{cam.camera.width}, the dataset's image size is {height}×{width}"
                )
            if (cam.segmentation is not None) != with_segmentation[name]:
                raise DatasetError(
                    f"{where}: frame {f} camera {name!r}: segmentation must be present in "
                    "every frame or in none"
                )
            try:  # again: the arrays may have been changed since the frame was built
                check_depth(cam.depth, cam.camera)
            except DepthError as err:
                raise DatasetError(f"{where}: frame {f}: {err}") from err
        if num_joints is None:
            num_joints = obs.joint_positions.shape[0]
        elif obs.joint_positions.shape[0] != num_joints:
            raise DatasetError(
                f"{where}: frame {f} has {obs.joint_positions.shape[0]} joint positions, "
                f"frame 0 has {num_joints}"
            )
    indices = np.asarray(keyframe_indices)
    if indices.ndim != 1 or not (indices.size == 0 or np.issubdtype(indices.dtype, np.integer)):
        raise DatasetError(f"{where}: keyframe_indices must be a list of integers, got {indices}")
    if len(keyframe_actions) != indices.size:
        raise DatasetError(
            f"{where}: {indices.size} keyframe indices but {len(keyframe_actions)} actions"
        )
    if not all(isinstance(a, KeyframeAction) for a in keyframe_actions):
        raise DatasetError(f"{where}: keyframe_actions must all be KeyframeAction")

    arrays: dict[str, np.ndarray] = {}
    for name in info.cameras:
        views = [obs.cameras[name] for obs in frames]
        arrays[f"rgb/{name}"] = np.stack([v.rgb for v in views])  # (F, H, W, 3)
        arrays[f"depth/{name}"] = np.stack([v.depth for v in views])  # (F, H, W)
        if with_segmentation[name]:
            # checked above: every view of this camera has a segmentation
            arrays[f"segmentation/{name}"] = np.stack(
                [cast(np.ndarray, v.segmentation) for v in views]
            )
        arrays[f"intrinsics/{name}"] = np.stack([v.camera.intrinsics for v in views])
        arrays[f"extrinsics/{name}"] = np.stack([v.camera.extrinsics for v in views])
    arrays["timestamps"] = np.array([obs.timestamp for obs in frames], dtype=np.float64)
    arrays["joint_positions"] = np.stack([obs.joint_positions for obs in frames])  # (F, J)
    arrays["gripper_opening"] = np.array([obs.gripper_opening for obs in frames], np.float64)
    arrays["gripper_pose"] = np.stack([obs.gripper_pose for obs in frames])  # (F, 7)
    arrays["keyframe_indices"] = indices.astype(np.int64).reshape(-1)  # (K,)
    actions = [a.to_vector() for a in keyframe_actions]
    arrays["keyframe_actions"] = np.array(actions, dtype=np.float64).reshape(-1, 9)  # (K, 9)
    return arrays
