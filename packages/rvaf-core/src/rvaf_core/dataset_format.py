"""The on-disk layout of an RVAF dataset (format version 2), shared by its writer and reader.

docs/ARCHITECTURE.md, "Dataset format (version 2)", is the specification:

    <dataset>/dataset.json                           DatasetInfo (below)
    <dataset>/episodes/<task>/<index:06d>/episode.json
    <dataset>/episodes/<task>/<index:06d>/arrays.safetensors
    <dataset>/episodes/<task>/<index:06d>/manifest.json   size and SHA-256 of the two above

Version 2 added the per-episode ``manifest.json`` (``rvaf_core.file_digests``); version 1
datasets are still read, unverified, with a warning. Safetensors and JSON only, so loading a
dataset never executes code. Anything whose name starts with ``.`` is not part of the dataset:
the writer's temporary and intermediate entries (``.tmp-``, ``.new-``, ``.old-``;
``rvaf_core.atomic_files``) are never read as episodes. This module holds the names, the
dataset-level metadata, the array schema and its checker, and the listing of the episode
directories, which both sides use, so the two cannot drift apart.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rvaf_core.atomic_files import NEW_PREFIX, OLD_PREFIX, TEMP_PREFIX
from rvaf_core.file_digests import MANIFEST_FILE, IntegrityError, read_regular_file

FORMAT_VERSION = 2  # what the writer writes
READABLE_VERSIONS = (1, 2)  # 1: no manifest.json per episode, so nothing to verify
DATASET_JSON = "dataset.json"
EPISODES_DIR = "episodes"
EPISODE_JSON = "episode.json"
ARRAYS_FILE = "arrays.safetensors"
SOURCES = ("sim", "real")
EPISODE_MANIFEST = MANIFEST_FILE
MAX_EPISODES_PER_TASK = 1_000_000  # episode directories are six zero-padded digits

# Task and camera names become directory names and array-key parts: keep them to one safe path
# component that cannot start with "." (hidden and temporary entries) or contain "/".
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]*")
_EPISODE_DIR = re.compile(r"\d{6}")

# Array schema: key → (dtype, shape). Letters are sizes fixed per episode (F frames,
# K keyframes, J joints, H×W image); every array must agree on them.
ArraySpec = tuple[type[np.generic], tuple[str | int, ...]]
PER_CAMERA: dict[str, ArraySpec] = {
    "rgb": (np.uint8, ("F", "H", "W", 3)),
    "depth": (np.float32, ("F", "H", "W")),
    "segmentation": (np.int32, ("F", "H", "W")),  # optional, per camera
    "intrinsics": (np.float64, ("F", 3, 3)),
    "extrinsics": (np.float64, ("F", 4, 4)),
}
OPTIONAL_PER_CAMERA = frozenset({"segmentation"})
PER_EPISODE: dict[str, ArraySpec] = {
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
    config: dict[str, Any] = field(default_factory=dict)  # the writer's configuration, JSON-able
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
        if not _is_int(self.format_version) or self.format_version not in READABLE_VERSIONS:
            raise DatasetError(
                f"format version {self.format_version!r} is not supported; this reader reads "
                f"versions {list(READABLE_VERSIONS)}"
            )

    def to_json(self) -> dict[str, Any]:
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
    def read(cls, path: Path, *, within: Path | None = None) -> DatasetInfo:
        """Read and check ``dataset.json``; ``DatasetError`` names the file and the problem.

        ``within``: the dataset's root, which the file must not resolve outside of."""
        data = read_json(path, within=within)
        if "format_version" not in data:
            raise DatasetError(f"{path}: missing field 'format_version'")
        version = data["format_version"]
        if not _is_int(version) or version not in READABLE_VERSIONS:
            raise DatasetError(
                f"{path}: format version {version!r} is not supported; this reader reads "
                f"versions {list(READABLE_VERSIONS)}"
            )
        keys = ("creator", "cameras", "image_size", "scene_bounds", "tasks", "config")
        missing = [k for k in keys if k not in data]
        if missing:
            raise DatasetError(f"{path}: missing fields {missing}")
        try:
            return cls(**{k: data[k] for k in keys}, format_version=version)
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


def read_json(path: Path, *, within: Path | None = None) -> dict[str, Any]:
    """The JSON object in ``path``; ``DatasetError`` if it is missing, not a regular file (or,
    with ``within``, resolves outside that directory), not JSON or not an object."""
    try:
        data = read_regular_file(path, within=within)
    except IntegrityError as err:
        raise DatasetError(str(err)) from None
    return parse_json(data, path)


def parse_json(data: bytes, path: Path) -> dict[str, Any]:
    """The JSON object in ``data`` (the contents of ``path``), or ``DatasetError``."""
    try:
        parsed = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetError(f"{path}: invalid JSON: {err}") from err
    if not isinstance(parsed, dict):
        raise DatasetError(f"{path}: expected a JSON object, got {type(parsed).__name__}")
    return parsed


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


@dataclass(frozen=True)
class TaskListing:
    """What a task directory holds: its episodes and what else a reader should hear about."""

    indices: tuple[int, ...]  # every episode directory (complete or not: reading one checks it)
    pending: tuple[str, ...]  # names whose replace a crash interrupted (.new-/.old- entries)
    unexpected: tuple[str, ...]  # entries that are neither episodes nor writers' entries


def list_task_dir(task_dir: Path) -> TaskListing:
    """The episode directories of ``task_dir`` (``<index:06d>``), sorted.

    An episode directory counts whatever it holds: the writer publishes episodes whole, so one
    with a missing or damaged file was damaged afterwards, and reading it says which file
    (it is never silently skipped). Temporary entries of writers at work are not listed.
    """
    if not task_dir.is_dir():
        return TaskListing((), (), ())
    indices, pending, unexpected = [], set(), []
    for entry in task_dir.iterdir():
        name = entry.name
        if _EPISODE_DIR.fullmatch(name) and entry.is_dir():
            indices.append(int(name))
        elif name.startswith((NEW_PREFIX, OLD_PREFIX)):
            pending.add(name.split("-", 1)[1])
        elif not name.startswith(TEMP_PREFIX):
            unexpected.append(name)
    return TaskListing(tuple(sorted(indices)), tuple(sorted(pending)), tuple(sorted(unexpected)))
