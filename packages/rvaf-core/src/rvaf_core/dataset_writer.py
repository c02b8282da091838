"""The one dataset writer that simulated and real recordings both go through (format version 1).

Each episode is written into a temporary directory beside its final place (same filesystem),
its files are fsynced, and the directory is renamed into place: a crash leaves either the whole
episode or none, and never touches the episodes already written. ``dataset.json`` is replaced
the same way (temporary file, fsync, ``os.replace``). Reopening an existing dataset checks that
it is compatible, so collection can resume where it stopped; temporary entries of crashed
writers are deleted by the next writer that works in their directory.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from safetensors.numpy import save

from rvaf_core.cameras import DepthError, check_depth
from rvaf_core.dataset_files import (
    fsync_dir,
    remove_stale_temps,
    remove_tree,
    temp_name,
    write_file_synced,
    write_json_atomic,
)
from rvaf_core.dataset_format import (
    ARRAYS_FILE,
    DATASET_JSON,
    EPISODE_JSON,
    EPISODES_DIR,
    FORMAT_VERSION,
    SOURCES,
    TEMP_PREFIX,
    DatasetError,
    DatasetInfo,
    check_arrays,
    check_name,
    complete_episode_indices,
    episode_dir_name,
    to_json_text,
)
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
            image_size=tuple(image_size),
            scene_bounds=tuple(scene_bounds),
            tasks=dict(tasks),
            config=dict(config),
        )
        path = self.root / DATASET_JSON
        if path.exists():
            existing = DatasetInfo.read(path)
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
        (self.root / EPISODES_DIR).mkdir(exist_ok=True)

    def has_episode(self, task: str, index: int) -> bool:
        """Whether episode ``index`` of ``task`` is complete on disk."""
        return index in self.episode_indices(task)

    def episode_indices(self, task: str) -> list[int]:
        """Sorted indices of the complete episodes of ``task``."""
        return complete_episode_indices(self.root / EPISODES_DIR / check_name(task, "task"))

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

        if final.exists() and not overwrite:
            raise DatasetError(
                f"{where}: episode already exists; pass overwrite=True to replace it"
            )
        if not task_dir.is_dir():
            task_dir.mkdir(parents=True)
            fsync_dir(task_dir.parent)
        remove_stale_temps(task_dir)
        temp = task_dir / temp_name(name)
        old = task_dir / temp_name(f"{name}.old")
        try:
            temp.mkdir()
            write_file_synced(temp / ARRAYS_FILE, arrays_bytes)
            write_file_synced(temp / EPISODE_JSON, episode_json)
            fsync_dir(temp)
            # POSIX rename cannot replace a non-empty directory: move the old episode aside
            # first. A crash between the two renames loses the old episode (never half of one).
            if final.exists():
                os.rename(final, old)
            os.rename(temp, final)
            fsync_dir(task_dir)
        except BaseException:
            if old.exists() and not final.exists():
                os.rename(old, final)  # an error, not a crash: put the old episode back
            remove_tree(temp)
            raise
        remove_tree(old)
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
    ) -> dict:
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


def _is_int(value: object) -> bool:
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
            arrays[f"segmentation/{name}"] = np.stack([v.segmentation for v in views])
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
