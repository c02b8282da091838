"""LeRobotDataset v3.0 on disk, and the feature table that maps this project's episodes onto it.

The layout (what LeRobot's ``LeRobotDatasetMetadata`` and ``LeRobotDataset`` read)::

    meta/info.json                              codebase_version, fps, features, paths, sizes
    meta/stats.json                             per feature: min, max, mean, std, count, q01…q99
    meta/tasks.parquet                          task text (the instruction) → task_index
    meta/episodes/chunk-000/file-000.parquet    one row per episode: length, tasks, where its
                                                rows and video segments are
    data/chunk-XXX/file-XXX.parquet             one row per frame, every non-video feature
    videos/<key>/chunk-XXX/file-XXX.mp4         the frames of several episodes, one by one

A file holds whole episodes; a new one begins when the raw size of what it holds passes
``data_files_size_in_mb`` / ``video_files_size_in_mb``, and a chunk directory holds
``chunks_size`` files. The features (docs/ARCHITECTURE.md, "LeRobot datasets out and in"):

====================================  ==============  =====================================
key                                   dtype, shape    meaning
====================================  ==============  =====================================
``observation.images.<camera>``       video (H,W,3)   RGB
``observation.depth.<camera>``        float32 (H,W)   metres, 0 = no reading
``observation.segmentation.<camera>`` int32 (H,W)     object ids, −1 background (sim only)
``observation.intrinsics.<camera>``   float64 (3,3)   K, pixels
``observation.extrinsics.<camera>``   float64 (4,4)   camera-to-base T_base_cam, OpenCV axes
``observation.state``                 float64 (J+1,)  joints (rad) + ``gripper_opening`` (m)
``observation.ee_pose``               float64 (7,)    tool xyz (m) + quaternion xyzw, base
``action``                            float64 (9,)    the next keyframe's action (the target)
``keyframe.flag``                     bool            this frame is a keyframe
``keyframe.action``                   float64 (9,)    that keyframe's own action (0 elsewhere)
``source_timestamp``                  float64         the recorded time, seconds
====================================  ==============  =====================================

plus LeRobot's own ``timestamp`` (float32, ``frame_index / fps``: videos are decoded by it),
``frame_index``, ``episode_index``, ``index`` and ``task_index``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

CODEBASE_VERSION = "v3.0"  # LeRobot's dataset format version
DEFAULT_FPS = 20  # the project's camera rate (docs/ARCHITECTURE.md, "rates")
CHUNKS_SIZE = 1000  # files per chunk directory, LeRobot's default
DATA_FILES_SIZE_IN_MB = 100  # LeRobot's defaults
VIDEO_FILES_SIZE_IN_MB = 200

INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"

IMAGES = "observation.images."  # + camera
DEPTH = "observation.depth."
SEGMENTATION = "observation.segmentation."
INTRINSICS = "observation.intrinsics."
EXTRINSICS = "observation.extrinsics."
STATE = "observation.state"
EE_POSE = "observation.ee_pose"
ACTION = "action"
KEYFRAME_FLAG = "keyframe.flag"
KEYFRAME_ACTION = "keyframe.action"
SOURCE_TIMESTAMP = "source_timestamp"

GRIPPER_NAME = "gripper_opening"  # the last name of observation.state, metres
POSE_NAMES = ("x", "y", "z", "qx", "qy", "qz", "qw")
ACTION_NAMES = (*POSE_NAMES, "gripper_open", "ignore_collisions")
IMAGE_NAMES = ("height", "width", "channels")

# LeRobot's bookkeeping columns, in every data file.
INDEX_FEATURES: dict[str, tuple[str, tuple[int, ...]]] = {
    "timestamp": ("float32", (1,)),  # seconds from the episode's first frame: frame_index / fps
    "frame_index": ("int64", (1,)),
    "episode_index": ("int64", (1,)),
    "index": ("int64", (1,)),  # the frame's row in the whole dataset
    "task_index": ("int64", (1,)),
}

# This project's metadata, kept where LeRobot ignores it: info.json["rvaf"] and per-episode
# columns "rvaf/<field>" in the episodes table, so that an import restores the episodes as
# they were (task name, variation, seed, source, success, extra).
RVAF_INFO_KEY = "rvaf"
RVAF_INFO_FORMAT = "rvaf-lerobot-export"
RVAF_INFO_VERSION = 1
RVAF_EPISODE_FIELDS = ("task", "episode_index", "variation", "seed", "source", "success", "extra")


@dataclass(frozen=True)
class Feature:
    """One entry of ``info.json["features"]``."""

    key: str
    dtype: str  # a numpy dtype name ("float32", "bool", ...) or "video"
    shape: tuple[int, ...]  # per frame; (1,) for a scalar, as LeRobot writes it
    names: tuple[str, ...] | None = None  # one name per element of a vector, or the axes

    def __post_init__(self) -> None:
        if not self.shape or not all(isinstance(s, int) and s > 0 for s in self.shape):
            raise ValueError(
                f"feature {self.key!r}: shape must be positive sizes, got {self.shape}"
            )
        if self.dtype != "video":
            np.dtype(self.dtype)  # raises TypeError for a name numpy does not know

    @property
    def is_scalar(self) -> bool:
        return self.shape == (1,)

    @property
    def numpy_dtype(self) -> np.dtype[Any]:
        return np.dtype("uint8" if self.dtype == "video" else self.dtype)

    @property
    def element_shape(self) -> tuple[int, ...]:
        """The shape of one frame's value as an array: () for a scalar."""
        return () if self.is_scalar else self.shape

    def to_json(self, video_info: Mapping[str, object] | None = None) -> dict[str, Any]:
        entry: dict[str, Any] = {
            "dtype": self.dtype,
            "shape": list(self.shape),
            "names": None if self.names is None else list(self.names),
        }
        if video_info is not None:
            entry["info"] = dict(video_info)
        return entry

    @classmethod
    def from_json(cls, key: str, entry: object) -> Feature:
        if not isinstance(entry, dict) or "dtype" not in entry or "shape" not in entry:
            raise ValueError(f"feature {key!r}: needs 'dtype' and 'shape', got {entry!r}")
        names = entry.get("names")
        # LeRobot sometimes writes names as {"motors": [...]}: keep the list.
        if isinstance(names, dict) and len(names) == 1:
            names = next(iter(names.values()))
        listed = tuple(str(n) for n in names) if isinstance(names, list) else None
        return cls(key, str(entry["dtype"]), tuple(int(s) for s in entry["shape"]), listed)


def feature_table(
    cameras: Sequence[str],
    image_size: tuple[int, int],  # (H, W) pixels
    num_joints: int,
    segmented: Sequence[str] = (),  # the cameras that carry a segmentation
) -> dict[str, Feature]:
    """The features an export writes, in the order of the table above (index columns last)."""
    height, width = image_size
    features: list[Feature] = []
    for camera in cameras:
        features.append(Feature(IMAGES + camera, "video", (height, width, 3), IMAGE_NAMES))
    for camera in cameras:
        features.append(Feature(DEPTH + camera, "float32", (height, width), ("height", "width")))
        if camera in segmented:
            names = ("height", "width")
            features.append(Feature(SEGMENTATION + camera, "int32", (height, width), names))
        features.append(Feature(INTRINSICS + camera, "float64", (3, 3), ("row", "column")))
        features.append(Feature(EXTRINSICS + camera, "float64", (4, 4), ("row", "column")))
    joints = tuple(f"joint_{j}" for j in range(num_joints))
    features += [
        Feature(STATE, "float64", (num_joints + 1,), (*joints, GRIPPER_NAME)),
        Feature(EE_POSE, "float64", (7,), POSE_NAMES),
        Feature(ACTION, "float64", (9,), ACTION_NAMES),
        Feature(KEYFRAME_FLAG, "bool", (1,)),
        Feature(KEYFRAME_ACTION, "float64", (9,), ACTION_NAMES),
        Feature(SOURCE_TIMESTAMP, "float64", (1,)),
    ]
    features += [Feature(key, dtype, shape) for key, (dtype, shape) in INDEX_FEATURES.items()]
    return {f.key: f for f in features}


def chunk_and_file(file_number: int, chunks_size: int = CHUNKS_SIZE) -> tuple[int, int]:
    """(chunk_index, file_index) of the ``file_number``-th file of a kind (0-based)."""
    return divmod(file_number, chunks_size)


def camera_of(key: str, prefix: str) -> str | None:
    """The camera name in ``prefix + camera``, or None for another key."""
    return key[len(prefix) :] if key.startswith(prefix) and len(key) > len(prefix) else None
