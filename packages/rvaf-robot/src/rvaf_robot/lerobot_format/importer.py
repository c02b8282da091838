"""A LeRobotDataset v3.0 → this project's dataset (``rvaf import lerobot``).

What an episode of this project's format needs, and so what the LeRobot dataset must carry
(``MissingFeaturesError`` lists every feature that is absent or of the wrong shape, before
anything is written):

* per camera ``C`` with RGB video ``observation.images.C`` (H, W, 3): its depth
  ``observation.depth.C`` (H, W) in metres, its ``observation.intrinsics.C`` (3, 3) and its
  camera-to-base ``observation.extrinsics.C`` (4, 4); cameras of dtype "image" (PNG in
  parquet) are not read;
* ``observation.state`` (J + 1,): joints in radians, and the gripper opening in metres,
  named ``gripper_opening``;
* ``observation.ee_pose`` (7,): the tool's position and quaternion x, y, z, w in the base frame.

Keyframes: where the dataset has ``keyframe.flag`` and ``keyframe.action`` (what ``rvaf export
lerobot`` writes), every frame is stored and those are the keyframes and their actions, so an
exported dataset comes back as it was. Otherwise the episode goes through
``rvaf_robot.recording.episode.build_episode`` as a ROS bag does (``rosbag_import.importer``):
velocities by finite differences of the joints, the measured gripper opening decides open
(at least half of ``full_opening``), keyframes by the project's rule on the 20 Hz grid, the
first frame and one frame per keyframe stored, the tool pose at the keyframe as its action.

The scene bounds come from an export's ``info.json["rvaf"]``, else from the caller. The
dataset is built in a temporary directory beside ``out`` and renamed into place whole.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rvaf_core.cameras import CameraParams
from rvaf_core.dataset import DatasetWriter
from rvaf_core.types import CameraFrame, KeyframeAction, Observation
from rvaf_robot.lerobot_format import layout
from rvaf_robot.lerobot_format.errors import LeRobotFormatError, MissingFeaturesError
from rvaf_robot.lerobot_format.layout import Feature, camera_of
from rvaf_robot.lerobot_format.output_directory import check_new_directory, new_directory
from rvaf_robot.lerobot_format.reader import LeRobotEpisode, LeRobotReader
from rvaf_robot.lerobot_format.tables import pyarrow_modules
from rvaf_robot.recording.bridge_recorder import Recording
from rvaf_robot.recording.episode import FULL_OPENING, RecordedEpisode, build_episode

logger = logging.getLogger(__name__)

CREATOR = "rvaf import lerobot"
KEYFRAMES_FROM_FLAG = "keyframe.flag"
KEYFRAMES_FROM_RULE = "rvaf_robot.recording.episode.build_episode"


@dataclass(frozen=True)
class ImportSummary:
    """What an import wrote."""

    out: Path
    episodes: int
    frames: int  # stored frames, all episodes
    keyframes: int
    cameras: tuple[str, ...]
    keyframes_from: str  # KEYFRAMES_FROM_FLAG or KEYFRAMES_FROM_RULE


@dataclass(frozen=True)
class _Plan:
    """What the import reads, decided from info.json before any episode is read."""

    cameras: tuple[str, ...]
    image_size: tuple[int, int]  # (H, W)
    segmented: tuple[str, ...]
    joints: tuple[int, ...]  # indices into observation.state
    gripper: int  # index into observation.state
    with_flag: bool

    def keys(self, features: dict[str, Feature]) -> list[str]:
        keys = [layout.STATE, layout.EE_POSE]
        for camera in self.cameras:
            keys += [layout.IMAGES + camera, layout.DEPTH + camera]
            keys += [layout.INTRINSICS + camera, layout.EXTRINSICS + camera]
        keys += [layout.SEGMENTATION + c for c in self.segmented]
        if self.with_flag:
            keys += [layout.KEYFRAME_FLAG, layout.KEYFRAME_ACTION]
        keys += [k for k in (layout.SOURCE_TIMESTAMP, "timestamp") if k in features]
        return keys


def plan_import(features: dict[str, Feature], root: object = "") -> _Plan:
    """Check that the features hold what this project's dataset needs (module docstring)."""
    missing: dict[str, str] = {}
    cameras = []
    for key, feature in features.items():
        camera = camera_of(key, layout.IMAGES)
        if camera is None:
            continue
        if feature.dtype != "video" or len(feature.shape) != 3 or feature.shape[2] != 3:
            missing[key] = (
                "an RGB video (dtype 'video', shape (H, W, 3)); got dtype "
                f"{feature.dtype!r} shape {feature.shape} (image features are not read)"
            )
        else:
            cameras.append(camera)
    if not cameras and not missing:
        missing[layout.IMAGES + "<camera>"] = "at least one RGB video feature, shape (H, W, 3)"
    sizes = {features[layout.IMAGES + c].shape[:2] for c in cameras}
    if len(sizes) > 1:
        raise LeRobotFormatError(
            f"{root}: the cameras' videos differ in size ({sorted(sizes)}); this project's "
            "dataset has one image size"
        )
    size = next(iter(sizes), (0, 0))

    def need(key: str, shape: tuple[int, ...], kinds: str, what: str) -> None:
        feature = features.get(key)
        if feature is None:
            missing[key] = what
        elif (
            feature.shape != shape
            or feature.dtype == "video"
            or (feature.numpy_dtype.kind not in kinds)
        ):
            missing[key] = f"{what}; got dtype {feature.dtype!r} shape {feature.shape}"

    for camera in cameras:
        need(layout.DEPTH + camera, size, "fu", f"{size} float, metres, 0 = no reading")
        need(layout.INTRINSICS + camera, (3, 3), "f", "(3, 3) float K in pixels (OpenCV)")
        need(
            layout.EXTRINSICS + camera, (4, 4), "f",
            "(4, 4) float camera-to-base transform, OpenCV camera axes, metres",
        )  # fmt: skip
    state = features.get(layout.STATE)
    state_what = (
        "(J + 1,) float: the joint positions in radians and the gripper opening in metres, "
        f"its names listing {layout.GRIPPER_NAME!r}"
    )
    names = state.names if state is not None else None
    if (
        state is None
        or len(state.shape) != 1
        or names is None
        or len(names) != state.shape[0]
        or layout.GRIPPER_NAME not in names
        or state.shape[0] < 2
    ):
        got = "" if state is None else f"; got shape {state.shape}, names {names}"
        missing[layout.STATE] = state_what + got
    need(
        layout.EE_POSE, (7,), "f",
        "(7,) float tool pose in the base frame: x, y, z (m), quaternion x, y, z, w",
    )  # fmt: skip
    if missing:
        raise MissingFeaturesError(root, missing)
    assert names is not None  # checked above
    gripper = names.index(layout.GRIPPER_NAME)
    segmented = tuple(
        c
        for c in cameras
        if (f := features.get(layout.SEGMENTATION + c)) is not None
        and f.shape == size
        and f.numpy_dtype.kind in "iu"
    )
    flag, own = features.get(layout.KEYFRAME_FLAG), features.get(layout.KEYFRAME_ACTION)
    return _Plan(
        cameras=tuple(cameras),
        image_size=(int(size[0]), int(size[1])),
        segmented=segmented,
        joints=tuple(i for i in range(len(names)) if i != gripper),
        gripper=gripper,
        with_flag=flag is not None and own is not None and own.shape == (9,),
    )


def import_lerobot(
    source: Path | str,
    out: Path | str,
    *,
    task: str | None = None,
    scene_bounds: Sequence[float] | None = None,
    full_opening: float = FULL_OPENING,
) -> ImportSummary:
    """Read the LeRobot dataset at ``source`` and write it as a new dataset at ``out``.

    ``task``: the task name for episodes that do not record one (an export records it);
    default: the source directory's name. ``scene_bounds``: (x_min, y_min, z_min, x_max,
    y_max, z_max) metres, needed when the dataset does not record them. ``full_opening``:
    the gripper's full opening in metres, for the open/closed rule of ``build_episode``."""
    pyarrow_modules()  # the extra, before any work
    out = Path(out)
    reader = LeRobotReader(source)
    plan = plan_import(reader.features, reader.root)
    check_new_directory(out, "a dataset")
    exported = _exported_info(reader)
    bounds = scene_bounds if scene_bounds is not None else exported.get("scene_bounds")
    if bounds is None:
        raise LeRobotFormatError(
            f"{reader.root}: no scene bounds recorded (info.json has no 'rvaf' entry): give them "
            "(x_min, y_min, z_min, x_max, y_max, z_max in metres, base frame; "
            "--scene-bounds on the command line)"
        )
    fallback = task if task is not None else _task_name(reader.root.resolve().name)
    tasks = _task_variations(reader, exported, fallback)
    keys = plan.keys(reader.features)
    counts: dict[str, int] = {}
    stored = keyframes = 0
    with new_directory(out, "a dataset") as staged:
        writer = DatasetWriter(
            staged,
            creator=CREATOR,
            cameras=plan.cameras,
            image_size=plan.image_size,
            scene_bounds=bounds,
            tasks=tasks,
            config={
                "source": "lerobot",
                "lerobot_dataset": str(reader.root),
                "fps": reader.fps,
                "keyframes": KEYFRAMES_FROM_FLAG if plan.with_flag else KEYFRAMES_FROM_RULE,
                "exported_from": {k: exported[k] for k in ("creator", "config") if k in exported},
            },
        )
        for index in range(len(reader.episodes)):
            episode = reader.episode(index, keys)
            where = f"{reader.root}: episode {index}"
            frames, indices, actions = _episode_content(
                episode, plan, reader.fps, full_opening, where
            )
            row = episode.row
            name = str(row.get("rvaf/task") or fallback)
            number = int(row.get("rvaf/episode_index", counts.get(name, 0)))
            counts[name] = max(counts.get(name, 0), number + 1)
            writer.write_episode(
                name,
                number,
                instruction=episode.tasks[0] if episode.tasks else "",
                variation=int(row.get("rvaf/variation", 0)),
                seed=int(row.get("rvaf/seed", index)),
                source=str(row.get("rvaf/source", "real")),
                success=bool(row.get("rvaf/success", True)),
                frames=frames,
                keyframe_indices=indices,
                keyframe_actions=actions,
                extra={
                    **_extra(row),
                    "lerobot_import": {
                        "dataset": str(reader.root),
                        "episode_index": index,
                        "frames": episode.length,
                        "keyframes": KEYFRAMES_FROM_FLAG if plan.with_flag else KEYFRAMES_FROM_RULE,
                    },
                },
            )
            stored += len(frames)
            keyframes += len(indices)
    logger.info("imported %d episodes of %s into %s", len(reader.episodes), reader.root, out)
    return ImportSummary(
        out=out,
        episodes=len(reader.episodes),
        frames=stored,
        keyframes=keyframes,
        cameras=plan.cameras,
        keyframes_from=KEYFRAMES_FROM_FLAG if plan.with_flag else KEYFRAMES_FROM_RULE,
    )


def _exported_info(reader: LeRobotReader) -> dict[str, Any]:
    """The original dataset.json an export recorded (``info.json["rvaf"]["dataset"]``), or {}."""
    entry = reader.info.get(layout.RVAF_INFO_KEY)
    if isinstance(entry, dict) and entry.get("format") == layout.RVAF_INFO_FORMAT:
        dataset = entry.get("dataset")
        if isinstance(dataset, dict):
            return dataset
    return {}


def _task_name(text: str) -> str:
    """A valid task name (rvaf_core.dataset_format.check_name) made from ``text``."""
    name = re.sub(r"[^A-Za-z0-9_.\-]+", "_", text).lstrip(".-")
    return name or "lerobot"


def _task_variations(
    reader: LeRobotReader, exported: dict[str, Any], fallback: str
) -> dict[str, int]:
    listed = exported.get("tasks")
    recorded: dict[str, Any] = listed if isinstance(listed, dict) else {}
    tasks: dict[str, int] = {}
    for row in reader.episodes:
        name = str(row.get("rvaf/task") or fallback)
        variation = int(row.get("rvaf/variation", 0))
        tasks[name] = max(tasks.get(name, 1), int(recorded.get(name, 1)), variation + 1)
    return tasks


def _extra(row: dict[str, Any]) -> dict[str, Any]:
    text = row.get("rvaf/extra")
    if not isinstance(text, str):
        return {}
    try:
        extra = json.loads(text)
    except json.JSONDecodeError:
        return {}
    return extra if isinstance(extra, dict) else {}


def _episode_content(
    episode: LeRobotEpisode, plan: _Plan, fps: float, full_opening: float, where: str
) -> tuple[list[Observation], list[int], list[KeyframeAction]]:
    """The stored frames, keyframe indices and keyframe actions of one episode."""
    values = episode.values
    state = values[layout.STATE].astype(np.float64)  # (F, J + 1)
    joints = state[:, list(plan.joints)]  # (F, J)
    opening = state[:, plan.gripper]  # (F,)
    poses = values[layout.EE_POSE].astype(np.float64)  # (F, 7)
    times_key = layout.SOURCE_TIMESTAMP if layout.SOURCE_TIMESTAMP in values else "timestamp"
    if times_key in values:
        times = values[times_key].astype(np.float64)
    else:
        times = np.arange(episode.length) / fps
    try:
        cameras = [_cameras(values, plan, f) for f in range(episode.length)]
    except ValueError as err:
        raise LeRobotFormatError(f"{where}: {err}") from None
    if plan.with_flag:
        indices = np.flatnonzero(values[layout.KEYFRAME_FLAG].astype(bool))
        try:
            frames = [
                Observation(cameras[f], joints[f], float(opening[f]), poses[f], float(times[f]))
                for f in range(episode.length)
            ]
            actions = [
                KeyframeAction.from_vector(values[layout.KEYFRAME_ACTION][i]) for i in indices
            ]
        except ValueError as err:
            raise LeRobotFormatError(f"{where}: {err}") from None
        return frames, indices.tolist(), actions
    recorded = _through_build_episode(
        cameras, times, joints, opening, poses, fps, full_opening, where
    )
    return recorded.frames, recorded.keyframe_indices, recorded.keyframe_actions


def _cameras(values: dict[str, np.ndarray], plan: _Plan, f: int) -> dict[str, CameraFrame]:
    height, width = plan.image_size
    frame = {}
    for camera in plan.cameras:
        try:
            params = CameraParams(
                camera,
                width,
                height,
                values[layout.INTRINSICS + camera][f].astype(np.float64),
                values[layout.EXTRINSICS + camera][f].astype(np.float64),
            )
            segmentation = (
                values[layout.SEGMENTATION + camera][f].astype(np.int32)
                if camera in plan.segmented
                else None
            )
            frame[camera] = CameraFrame(
                params,
                values[layout.IMAGES + camera][f],
                values[layout.DEPTH + camera][f].astype(np.float32),
                segmentation,
            )
        except ValueError as err:
            raise ValueError(f"frame {f}: {err}") from None
    return frame


def _through_build_episode(
    cameras: list[dict[str, CameraFrame]],
    times: np.ndarray,
    joints: np.ndarray,
    opening: np.ndarray,
    poses: np.ndarray,
    fps: float,
    full_opening: float,
    where: str,
) -> RecordedEpisode:
    """Keyframes by the project's rule: every frame is a camera frame and an arm sample."""
    if len(times) < 2 or np.any(np.diff(times) <= 0):
        raise LeRobotFormatError(
            f"{where}: finding keyframes needs two or more frames with increasing times"
        )
    recording = Recording(
        camera_times=times,
        frames=cameras,
        arm_times=times,
        joint_positions=joints,
        joint_velocities=np.gradient(joints, times, axis=0),  # (F, J) rad/s
        gripper_times=times,
        gripper_opening=opening,
        gripper_target=opening,  # no commanded opening: the measured one decides
        unsynced_frames=0,
    )

    def tool_poses_at(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return poses[samples, :3], poses[samples, 3:]

    try:
        return build_episode(
            recording,
            None,
            tool_poses_at=tool_poses_at,
            # every 20 Hz grid time takes the nearest frame's state, whatever the dataset's rate
            max_state_gap=max(0.02, 0.5 / fps + 1e-6),
            full_opening=full_opening,
        )
    except ValueError as err:
        raise LeRobotFormatError(f"{where}: {err}") from None
