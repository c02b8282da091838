"""The on-disk layout of an RVAF dataset (format version 1), shared by its writer and reader.

docs/ARCHITECTURE.md, "Dataset format (version 1)", is the specification:

    <dataset>/dataset.json                           DatasetInfo (below)
    <dataset>/episodes/<task>/<index:06d>/episode.json
    <dataset>/episodes/<task>/<index:06d>/arrays.safetensors

Safetensors and JSON only, so loading a dataset never executes code. Anything whose name starts
with ``.`` is not part of the dataset: the writer's temporary directories and files are named
``.tmp-<label>-<pid>-<random>`` and readers never look at them. This module holds the names,
the dataset-level metadata, the array schema and its checker, and the listing of complete
episodes, which both sides use, so the two cannot drift apart (the atomic-write helpers are in
``dataset_files``).
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

FORMAT_VERSION = 1
DATASET_JSON = "dataset.json"
EPISODES_DIR = "episodes"
EPISODE_JSON = "episode.json"
ARRAYS_FILE = "arrays.safetensors"
SOURCES = ("sim", "real")
MAX_EPISODES_PER_TASK = 1_000_000  # episode directories are six zero-padded digits
TEMP_PREFIX = ".tmp-"

# Task and camera names become directory names and array-key parts: keep them to one safe path
# component that cannot start with "." (hidden and temporary entries) or contain "/".
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]*")
_EPISODE_DIR = re.compile(r"\d{6}")

# Array schema: key → (dtype, shape). Letters are sizes fixed per episode (F frames,
# K keyframes, J joints, H×W image); every array must agree on them.
PER_CAMERA = {
    "rgb": (np.uint8, ("F", "H", "W", 3)),
    "depth": (np.float32, ("F", "H", "W")),
    "segmentation": (np.int32, ("F", "H", "W")),  # optional, per camera
    "intrinsics": (np.float64, ("F", 3, 3)),
    "extrinsics": (np.float64, ("F", 4, 4)),
}
OPTIONAL_PER_CAMERA = frozenset({"segmentation"})
PER_EPISODE = {
    "timestamps": (np.float64, ("F",)),  # first, so that F is named after it in messages
    "joint_positions": (np.float64, ("F", "J")),
    "gripper_opening": (np.float64, ("F",)),
    "gripper_pose": (np.float64, ("F", 7)),
    "keyframe_indices": (np.int64, ("K",)),
    "keyframe_actions": (np.float64, ("K", 9)),
}


class DatasetError(ValueError):
    """A dataset that breaks the format: the message names the file and the problem."""


def check_name(name: object, what: str) -> str:
    """``name`` if it is a valid task or camera name, else ``DatasetError``."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise DatasetError(
            f"{what} {name!r} is not a valid name: use letters, digits, '_', '.', '-', "
            "not starting with '.' or '-'"
        )
    return name


def episode_dir_name(index: object) -> str:
    """Directory name of episode ``index``: six zero-padded digits."""
    if isinstance(index, bool) or not isinstance(index, int | np.integer):
        raise DatasetError(f"episode index must be an integer, got {index!r}")
    if not 0 <= index < MAX_EPISODES_PER_TASK:
        raise DatasetError(
            f"episode index must be in [0, {MAX_EPISODES_PER_TASK}), got {int(index)}"
        )
    return f"{int(index):06d}"


@dataclass(frozen=True)
class DatasetInfo:
    """The contents of ``dataset.json``: what every episode of the dataset shares."""

    creator: str  # who wrote it, e.g. "rvaf_sim.collect 0.1.0"
    cameras: tuple[str, ...]  # camera names, in the order their arrays are listed
    image_size: tuple[int, int]  # (H, W) pixels, the same for every camera
    scene_bounds: tuple[float, ...]  # (x_min, y_min, z_min, x_max, y_max, z_max) metres, base
    tasks: dict[str, int] = field(default_factory=dict)  # task name → number of variations
    config: dict = field(default_factory=dict)  # the writer's configuration, JSON-able
    format_version: int = FORMAT_VERSION

    def __post_init__(self) -> None:
        if not isinstance(self.creator, str):
            raise DatasetError(f"creator must be a string, got {self.creator!r}")
        if isinstance(self.cameras, str):
            raise DatasetError(f"cameras must be a list of names, got the string {self.cameras!r}")
        cameras = tuple(check_name(c, "camera") for c in self.cameras)
        if not cameras or len(set(cameras)) != len(cameras):
            raise DatasetError(f"cameras must be one or more distinct names, got {cameras}")
        object.__setattr__(self, "cameras", cameras)
        size = tuple(self.image_size)
        if len(size) != 2 or not all(_is_int(s) and s > 0 for s in size):
            raise DatasetError(f"image_size must be (H, W) positive integers, got {size}")
        object.__setattr__(self, "image_size", (int(size[0]), int(size[1])))
        try:
            bounds = np.asarray(self.scene_bounds, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise DatasetError(f"scene_bounds must be 6 numbers, got {self.scene_bounds}") from err
        if bounds.shape != (6,) or not np.all(np.isfinite(bounds)):
            raise DatasetError(f"scene_bounds must be 6 finite numbers, got {self.scene_bounds}")
        if not np.all(bounds[:3] < bounds[3:]):
            raise DatasetError(
                f"scene_bounds must be (x_min, y_min, z_min, x_max, y_max, z_max) with each "
                f"min < max, got {bounds.tolist()}"
            )
        object.__setattr__(self, "scene_bounds", tuple(bounds.tolist()))
        if not isinstance(self.tasks, dict):
            raise DatasetError(f"tasks must be a dict of task → variation count, got {self.tasks}")
        for task, count in self.tasks.items():
            check_name(task, "task")
            if not _is_int(count) or count < 1:
                raise DatasetError(f"task {task!r}: variation count must be ≥ 1, got {count!r}")
        object.__setattr__(self, "tasks", {t: int(c) for t, c in self.tasks.items()})
        if not isinstance(self.config, dict):
            raise DatasetError(f"config must be a dict, got {type(self.config).__name__}")
        to_json_text(self.config, "config")

    def to_json(self) -> dict:
        return {
            "format_version": self.format_version,
            "creator": self.creator,
            "cameras": list(self.cameras),
            "image_size": list(self.image_size),
            "scene_bounds": list(self.scene_bounds),
            "tasks": dict(self.tasks),
            "config": self.config,
        }

    @classmethod
    def read(cls, path: Path) -> DatasetInfo:
        """Read and check ``dataset.json``; ``DatasetError`` names the file and the problem."""
        data = read_json(path)
        if "format_version" not in data:
            raise DatasetError(f"{path}: missing field 'format_version'")
        version = data["format_version"]
        if not _is_int(version) or version != FORMAT_VERSION:
            raise DatasetError(
                f"{path}: format version {version!r} is not supported; this reader reads "
                f"version {FORMAT_VERSION}"
            )
        keys = ("creator", "cameras", "image_size", "scene_bounds", "tasks", "config")
        missing = [k for k in keys if k not in data]
        if missing:
            raise DatasetError(f"{path}: missing fields {missing}")
        try:
            return cls(**{k: data[k] for k in keys})
        except (DatasetError, TypeError) as err:
            raise DatasetError(f"{path}: {err}") from err


def _is_int(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def to_json_text(data: object, what: str) -> str:
    """Strict JSON text of ``data`` (no NaN, no objects), or ``DatasetError`` naming ``what``."""
    try:
        return json.dumps(data, indent=2, allow_nan=False, sort_keys=False)
    except (TypeError, ValueError) as err:
        raise DatasetError(f"{what} is not JSON-serialisable: {err}") from err


def read_json(path: Path) -> dict:
    """The JSON object in ``path``; ``DatasetError`` if it is missing, not JSON or not an object."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise DatasetError(f"{path}: missing file") from err
    except (OSError, UnicodeDecodeError) as err:
        raise DatasetError(f"{path}: cannot be read: {err}") from err
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise DatasetError(f"{path}: invalid JSON: {err}") from err
    if not isinstance(data, dict):
        raise DatasetError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


def check_arrays(
    arrays: Mapping[str, np.ndarray],
    cameras: Sequence[str],
    image_size: tuple[int, int],
    where: str,
) -> dict[str, int]:
    """Check the keys, dtypes and shapes of an episode's arrays and the keyframe indices.

    Returns the sizes (F, K, J, H, W). Values are checked where the arrays become
    ``Observation`` and ``KeyframeAction`` objects (finite depth, rigid extrinsics, …).
    """
    schema = dict(PER_EPISODE)
    for camera in cameras:
        for kind, spec in PER_CAMERA.items():
            key = f"{kind}/{camera}"
            if kind not in OPTIONAL_PER_CAMERA or key in arrays:
                schema[key] = spec
    for key in arrays:
        if key not in schema:
            kind, _, camera = key.partition("/")
            if kind in PER_CAMERA and camera not in cameras:
                raise DatasetError(
                    f"{where}: array {key!r} is for unknown camera {camera!r}; "
                    f"the cameras are {list(cameras)}"
                )
            raise DatasetError(f"{where}: unexpected array {key!r}")
    missing = [key for key in schema if key not in arrays]
    if missing:
        raise DatasetError(f"{where}: missing arrays {missing}")
    sizes: dict[str, tuple[int, str]] = {
        "H": (image_size[0], "dataset.json image_size"),
        "W": (image_size[1], "dataset.json image_size"),
    }
    for key, (dtype, shape) in schema.items():
        array = arrays[key]
        if array.dtype != dtype or array.ndim != len(shape):
            raise DatasetError(
                f"{where}: array {key!r} must be {np.dtype(dtype).name} with {len(shape)} "
                f"dimensions {shape}, got {array.dtype} {array.shape}"
            )
        for axis, (dim, n) in enumerate(zip(shape, array.shape, strict=True)):
            if isinstance(dim, int):
                if n != dim:
                    raise DatasetError(
                        f"{where}: array {key!r} axis {axis} must be {dim}, got shape {array.shape}"
                    )
            elif dim not in sizes:
                sizes[dim] = (n, key)
            elif sizes[dim][0] != n:
                value, source = sizes[dim]
                raise DatasetError(
                    f"{where}: array {key!r} has {dim} = {n} (shape {array.shape}) but "
                    f"{source} has {dim} = {value}"
                )
    frames = sizes["F"][0]
    indices = arrays["keyframe_indices"]
    if frames == 0 or indices.shape[0] == 0:
        raise DatasetError(f"{where}: an episode needs at least one frame and one keyframe")
    if indices.min() < 0 or indices.max() >= frames:
        raise DatasetError(
            f"{where}: keyframe index out of range [0, {frames}): {indices.tolist()}"
        )
    if np.any(np.diff(indices) <= 0):
        raise DatasetError(f"{where}: keyframe indices must increase, got {indices.tolist()}")
    return {dim: n for dim, (n, _) in sizes.items()}


def complete_episode_indices(task_dir: Path) -> list[int]:
    """Sorted indices of the episodes in ``task_dir`` that have both of their files."""
    if not task_dir.is_dir():
        return []
    return sorted(
        int(entry.name)
        for entry in task_dir.iterdir()
        if _EPISODE_DIR.fullmatch(entry.name)
        and (entry / EPISODE_JSON).is_file()
        and (entry / ARRAYS_FILE).is_file()
    )
