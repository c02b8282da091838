"""This project's dataset → LeRobotDataset v3.0 (``rvaf export lerobot``).

One LeRobot frame per stored frame of an episode (the simulator stores the first frame and
every keyframe; a real recording may store all of its frames). LeRobot's ``timestamp`` is
``frame_index / fps``, the time the videos are decoded at, so ``fps`` is nominal for episodes
whose stored frames are not evenly spaced; the recorded time is kept in ``source_timestamp``.
``action`` is the training target of the frame: the action of the first keyframe after it
(sample i of the dataset format pairs frame ``keyframe_indices[i - 1]`` with
``keyframe_actions[i]``), and the last keyframe's on the frames from the last keyframe on.
``keyframe.flag`` and ``keyframe.action`` keep the keyframes themselves, so that an import
restores ``keyframe_indices`` and ``keyframe_actions`` exactly. The layout and the feature
table are in ``layout``; the codec in ``video``.

The whole export is built in a temporary directory beside ``out`` and renamed into place
once complete (``output_directory``).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rvaf_core.dataset import Dataset, Episode
from rvaf_robot.lerobot_format import layout
from rvaf_robot.lerobot_format.errors import LeRobotFormatError
from rvaf_robot.lerobot_format.layout import Feature
from rvaf_robot.lerobot_format.output_directory import new_directory
from rvaf_robot.lerobot_format.stats import FeatureStats, combine, episode_stats
from rvaf_robot.lerobot_format.tables import (
    pyarrow_modules,
    tasks_table_columns,
    to_column,
    write_table,
)
from rvaf_robot.lerobot_format.video import LOSSLESS_H264_RGB, VideoWriter, video_info

logger = logging.getLogger(__name__)

MB = 1024 * 1024


@dataclass(frozen=True)
class ExportSummary:
    """What an export wrote."""

    out: Path
    episodes: int
    frames: int
    tasks: int  # distinct instructions (LeRobot's tasks)
    cameras: tuple[str, ...]
    codec: str  # the videos' encoder


def export_lerobot(
    dataset: Path | str,
    out: Path | str,
    *,
    fps: int = layout.DEFAULT_FPS,
    chunks_size: int = layout.CHUNKS_SIZE,
    data_files_size_in_mb: int = layout.DATA_FILES_SIZE_IN_MB,
    video_files_size_in_mb: int = layout.VIDEO_FILES_SIZE_IN_MB,
) -> ExportSummary:
    """Write the dataset at ``dataset`` as a LeRobotDataset v3.0 in the new directory ``out``.

    Refuses (``LeRobotFormatError``) an ``out`` that exists and is not empty, a dataset
    without episodes, and episodes that do not share one joint count and one set of
    segmented cameras; the dataset reader's ``DatasetError`` names a damaged episode."""
    for name, value in (
        ("fps", fps),
        ("chunks_size", chunks_size),
        ("data_files_size_in_mb", data_files_size_in_mb),
        ("video_files_size_in_mb", video_files_size_in_mb),
    ):
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise LeRobotFormatError(f"{name} must be a positive integer, got {value!r}")
    pyarrow_modules()  # the extra, before any work
    out = Path(out)
    source = Dataset(dataset)
    keys = source.episodes()
    if not keys:
        raise LeRobotFormatError(f"{source.root}: the dataset has no episodes to export")
    with new_directory(out, "a LeRobot dataset") as staged:
        export = _Export(
            source, staged, fps, chunks_size, data_files_size_in_mb, video_files_size_in_mb
        )
        try:
            for task, index in keys:
                export.add(source.load_episode(task, index))
        finally:
            export.close()
        export.finish()
    logger.info("exported %d episodes of %s to %s", len(keys), source.root, out)
    return ExportSummary(
        out=out,
        episodes=len(keys),
        frames=export.frames,
        tasks=len(export.tasks),
        cameras=source.cameras,
        codec=LOSSLESS_H264_RGB.encoder,
    )


@dataclass
class _FileSlot:
    """The file of one kind (data, or one camera's video) that episodes are going into."""

    number: int = 0  # how many files of this kind came before it
    raw_bytes: int = 0  # the uncompressed size of what it holds
    frames: int = 0
    writer: Any = None  # pq.ParquetWriter or VideoWriter, None before its first episode

    def roll_over_for(self, size: int, limit_mb: int) -> bool:
        """Whether the next episode (``size`` raw bytes) must go into a new file."""
        return self.writer is not None and self.raw_bytes + size > limit_mb * MB


@dataclass
class _Export:
    source: Dataset
    root: Path
    fps: int
    chunks_size: int
    data_mb: int
    video_mb: int
    tasks: dict[str, int] = field(default_factory=dict)  # instruction → task_index
    frames: int = 0
    features: dict[str, Feature] = field(default_factory=dict)  # set by the first episode
    episodes: list[dict[str, Any]] = field(default_factory=list)  # rows of meta/episodes
    stats: dict[str, list[FeatureStats]] = field(default_factory=dict)
    data: _FileSlot = field(default_factory=_FileSlot)
    videos: dict[str, _FileSlot] = field(default_factory=dict)

    # ------------------------------------------------------------------ episodes

    def add(self, episode: Episode) -> None:
        where = f"{self.source.root}: episode {episode.task}/{episode.index:06d}"
        arrays = _episode_arrays(episode, self.fps, where)
        self._check_features(episode, arrays, where)
        length = len(episode.frames)
        task_index = self.tasks.setdefault(episode.instruction, len(self.tasks))
        episode_index = len(self.episodes)
        arrays["episode_index"] = np.full(length, episode_index, np.int64)
        arrays["index"] = np.arange(self.frames, self.frames + length, dtype=np.int64)
        arrays["task_index"] = np.full(length, task_index, np.int64)
        row: dict[str, Any] = {
            "episode_index": episode_index,
            "tasks": [episode.instruction],
            "length": length,
            **self._write_data(arrays),
            "dataset_from_index": self.frames,
            "dataset_to_index": self.frames + length,
        }
        for camera in self.source.cameras:
            row.update(self._write_video(layout.IMAGES + camera, arrays.pop(f"rgb/{camera}")))
        row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = 0, 0
        row.update(
            {
                "rvaf/task": episode.task,
                "rvaf/episode_index": episode.index,
                "rvaf/variation": episode.variation,
                "rvaf/seed": episode.seed,
                "rvaf/source": episode.source,
                "rvaf/success": episode.success,
                "rvaf/extra": json.dumps(episode.extra, sort_keys=True),
            }
        )
        self.episodes.append(row)
        self.frames += length

    def _check_features(self, episode: Episode, arrays: dict[str, np.ndarray], where: str) -> None:
        num_joints = arrays[layout.STATE].shape[1] - 1
        segmented = tuple(c for c in self.source.cameras if layout.SEGMENTATION + c in arrays)
        features = layout.feature_table(
            self.source.cameras, self.source.image_size, num_joints, segmented
        )
        if not self.features:
            self.features = features
        elif features.keys() != self.features.keys() or (
            features[layout.STATE].shape != self.features[layout.STATE].shape
        ):
            first = self.features[layout.STATE].shape[0] - 1
            raise LeRobotFormatError(
                f"{where}: {num_joints} joints and segmented cameras {list(segmented)}, but the "
                f"first episode has {first} joints and segmented cameras "
                f"{[c for c in self.source.cameras if layout.SEGMENTATION + c in self.features]}:"
                " a LeRobot dataset has one feature table"
            )

    def _write_data(self, arrays: dict[str, np.ndarray]) -> dict[str, int]:
        pa, pq, _ = pyarrow_modules()
        columns = {
            key: to_column(arrays[key])
            for key, feature in self.features.items()
            if feature.dtype != "video"
        }
        table = pa.table(columns)
        slot = self.data
        if slot.roll_over_for(table.nbytes, self.data_mb):
            slot.writer.close()
            slot.number, slot.raw_bytes, slot.frames, slot.writer = slot.number + 1, 0, 0, None
        chunk, file = layout.chunk_and_file(slot.number, self.chunks_size)
        if slot.writer is None:
            path = self.root / layout.DATA_PATH.format(chunk_index=chunk, file_index=file)
            path.parent.mkdir(parents=True, exist_ok=True)
            slot.writer = pq.ParquetWriter(path, table.schema)
        slot.writer.write_table(table)
        slot.raw_bytes += table.nbytes
        for key, feature in self.features.items():
            if feature.dtype != "video" and key not in layout.INDEX_FEATURES:
                per_pixel = key.startswith((layout.DEPTH, layout.SEGMENTATION))
                kind = "image" if per_pixel else "vector"
                self.stats.setdefault(key, []).append(episode_stats(arrays[key], kind))
        return {"data/chunk_index": chunk, "data/file_index": file}

    def _write_video(self, key: str, rgb: np.ndarray) -> dict[str, object]:
        slot = self.videos.setdefault(key, _FileSlot())
        if slot.roll_over_for(rgb.nbytes, self.video_mb):
            slot.writer.close()
            slot.number, slot.raw_bytes, slot.frames, slot.writer = slot.number + 1, 0, 0, None
        chunk, file = layout.chunk_and_file(slot.number, self.chunks_size)
        if slot.writer is None:
            path = self.root / layout.VIDEO_PATH.format(
                video_key=key, chunk_index=chunk, file_index=file
            )
            slot.writer = VideoWriter(path, self.fps, self.source.image_size)
        start = slot.frames
        slot.writer.append(rgb)
        slot.frames += len(rgb)
        slot.raw_bytes += rgb.nbytes
        self.stats.setdefault(key, []).append(episode_stats(rgb, "rgb"))
        return {
            f"videos/{key}/chunk_index": chunk,
            f"videos/{key}/file_index": file,
            f"videos/{key}/from_timestamp": start / self.fps,
            f"videos/{key}/to_timestamp": slot.frames / self.fps,
        }

    # ------------------------------------------------------------------ the metadata

    def close(self) -> None:
        """Close every open file (also after an error, so that ffmpeg does not linger)."""
        for slot in [self.data, *self.videos.values()]:
            if slot.writer is not None:
                slot.writer.close()
                slot.writer = None

    def finish(self) -> None:
        pa, _, _ = pyarrow_modules()
        columns = {
            name: pa.array([row[name] for row in self.episodes]) for name in self.episodes[0]
        }
        write_table(self.root / layout.EPISODES_PATH.format(chunk_index=0, file_index=0), columns)
        task_columns, task_metadata = tasks_table_columns(list(self.tasks))
        write_table(self.root / layout.TASKS_PATH, task_columns, task_metadata)
        stats = {key: combine(parts).to_json() for key, parts in self.stats.items()}
        self._write_json(layout.STATS_PATH, stats)
        self._write_json(layout.INFO_PATH, self._info())

    def _info(self) -> dict[str, Any]:
        height, width = self.source.image_size
        codec_info = video_info(LOSSLESS_H264_RGB, self.fps, height, width)
        return {
            "codebase_version": layout.CODEBASE_VERSION,
            "robot_type": None,
            "total_episodes": len(self.episodes),
            "total_frames": self.frames,
            "total_tasks": len(self.tasks),
            "chunks_size": self.chunks_size,
            "data_files_size_in_mb": self.data_mb,
            "video_files_size_in_mb": self.video_mb,
            "fps": self.fps,
            "splits": {"train": f"0:{len(self.episodes)}"},
            "data_path": layout.DATA_PATH,
            "video_path": layout.VIDEO_PATH,
            "features": {
                key: feature.to_json(codec_info if feature.dtype == "video" else None)
                for key, feature in self.features.items()
            },
            layout.RVAF_INFO_KEY: {
                "format": layout.RVAF_INFO_FORMAT,
                "version": layout.RVAF_INFO_VERSION,
                "dataset": self.source.info.to_json(),
                "action": "the action of the first keyframe after the frame (the last "
                "keyframe's from the last keyframe on): keyframe_actions as the dataset "
                "format pairs them with frames",
            },
        }

    def _write_json(self, relative: str, data: object) -> None:
        path = self.root / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data, indent=4, allow_nan=False) + "\n", encoding="utf-8")


def _episode_arrays(episode: Episode, fps: int, where: str) -> dict[str, np.ndarray]:
    """The episode's per-frame columns (F rows each), keyed by feature (RGB by ``rgb/<camera>``)."""
    frames = episode.frames
    length = len(frames)
    if not episode.keyframe_actions:
        raise LeRobotFormatError(
            f"{where}: no keyframes, so no frame has a target action to export"
        )
    arrays: dict[str, np.ndarray] = {}
    for camera in episode.cameras:
        views = [obs.cameras[camera] for obs in frames]
        arrays[f"rgb/{camera}"] = np.stack([v.rgb for v in views])  # (F, H, W, 3)
        arrays[layout.DEPTH + camera] = np.stack([v.depth for v in views])  # (F, H, W)
        if views[0].segmentation is not None:
            arrays[layout.SEGMENTATION + camera] = np.stack([v.segmentation for v in views])
        arrays[layout.INTRINSICS + camera] = np.stack([v.camera.intrinsics for v in views])
        arrays[layout.EXTRINSICS + camera] = np.stack([v.camera.extrinsics for v in views])
    joints = np.stack([obs.joint_positions for obs in frames])  # (F, J)
    opening = np.array([[obs.gripper_opening] for obs in frames])  # (F, 1)
    arrays[layout.STATE] = np.concatenate([joints, opening], axis=1)  # (F, J + 1)
    arrays[layout.EE_POSE] = np.stack([obs.gripper_pose for obs in frames])  # (F, 7)
    indices = np.asarray(episode.keyframe_indices, dtype=np.int64)  # (K,)
    actions = np.stack([a.to_vector() for a in episode.keyframe_actions])  # (K, 9)
    # (F,) the first keyframe after each frame, the last one past the end
    after = np.minimum(np.searchsorted(indices, np.arange(length), side="right"), len(indices) - 1)
    arrays[layout.ACTION] = actions[after]  # (F, 9)
    flag = np.zeros(length, dtype=bool)
    flag[indices] = True
    own = np.zeros((length, 9))
    own[indices] = actions
    arrays[layout.KEYFRAME_FLAG] = flag
    arrays[layout.KEYFRAME_ACTION] = own
    arrays[layout.SOURCE_TIMESTAMP] = np.array([obs.timestamp for obs in frames], np.float64)
    arrays["timestamp"] = (np.arange(length) / fps).astype(np.float32)
    arrays["frame_index"] = np.arange(length, dtype=np.int64)
    return arrays
