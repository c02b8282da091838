"""One dataset episode in rerun: cameras, images, depth, the fused cloud, the gripper and the
keyframes, in the base frame, on the timelines ``frame`` (stored frame index) and ``time``
(seconds since the episode's first frame).

Entity paths (docs/ARCHITECTURE.md, "Viewing data"):

    world                              base frame, z up, metres (static)
    world/scene_bounds                 the dataset's scene bounds, a box (static)
    world/cameras/<camera>             camera-to-base transform and pinhole K (per frame)
    world/cameras/<camera>/rgb         RGB image (per frame)
    world/cameras/<camera>/depth       depth image, 1 unit = 1 m (per frame)
    world/point_cloud                  every camera's valid depth pixels fused (per frame)
    world/gripper                      the gripper's pose (per frame)
    world/gripper_path                 the gripper's positions over the stored frames (static)
    world/keyframes/<k>                keyframe k's target pose, a box green = open,
                                       red = closed (static)
    world/keyframe_path                the keyframe positions in order (static)
    plots/gripper_opening              finger opening, metres (per frame)
    episode                            the episode's metadata as markdown (static)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import rerun as rr

from rvaf_cli.viewer.point_cloud import fuse_cameras
from rvaf_cli.viewer.sources import ViewSelectionError
from rvaf_core.dataset import Dataset, Episode
from rvaf_core.types import KeyframeAction

OPEN_COLOUR = (40, 200, 60)  # a keyframe whose gripper is open
CLOSED_COLOUR = (220, 50, 40)  # ... closed
PATH_COLOUR = (90, 140, 255)  # the gripper's path
AXIS_LENGTH = 0.05  # metres: the drawn axes of the gripper and keyframe poses
GRIPPER_HALF_SIZE = (0.01, 0.04, 0.02)  # metres, x y z in the tool frame: a box of finger size
IMAGE_PLANE = 0.1  # metres: how far in front of a camera its image is drawn in 3D


@dataclass(frozen=True)
class LoggedEpisode:
    """What :func:`log_dataset_episode` logged, for the command to report."""

    task: str
    index: int
    frames: int
    keyframes: int
    cameras: tuple[str, ...]
    points: tuple[int, ...]  # fused points per frame


def select_episode(dataset: Dataset, task: str | None, index: int | None) -> tuple[str, int]:
    """The (task, episode index) to show: ``task`` (default the dataset's first task with an
    episode), ``index`` (default its first episode); ``ViewSelectionError`` for one it lacks."""
    if task is not None and task not in dataset.tasks:
        raise ViewSelectionError(
            f"{dataset.root}: no task {task!r}; its tasks are {sorted(dataset.tasks)}"
        )
    listed = dataset.episodes(task)
    if not listed:
        where = f"task {task!r}" if task is not None else "any task"
        raise ViewSelectionError(f"{dataset.root}: no episodes of {where}")
    chosen_task = task if task is not None else listed[0][0]
    indices = [i for t, i in listed if t == chosen_task]
    if index is None:
        return chosen_task, indices[0]
    if index not in indices:
        raise ViewSelectionError(
            f"{dataset.root}: task {chosen_task!r} has no episode {index}; its episodes are "
            f"{_ranges(indices)}"
        )
    return chosen_task, index


def log_dataset_episode(
    stream: rr.RecordingStream, episode: Episode, scene_bounds: np.ndarray
) -> LoggedEpisode:
    """Log ``episode`` (as ``rvaf_core.dataset`` loaded and checked it) to ``stream``;
    ``scene_bounds`` (6,) metres, the dataset's."""
    stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    bounds = np.asarray(scene_bounds, dtype=np.float64)
    stream.log(
        "world/scene_bounds",
        rr.Boxes3D(mins=[bounds[:3]], sizes=[bounds[3:] - bounds[:3]], labels=["scene bounds"]),
        static=True,
    )
    stream.log(
        "episode", rr.TextDocument(_metadata(episode), media_type="text/markdown"), static=True
    )
    _log_keyframes(stream, episode)
    positions = np.array([frame.gripper_pose[:3] for frame in episode.frames])  # (F, 3)
    stream.log(
        "world/gripper_path", rr.LineStrips3D([positions], colors=[PATH_COLOUR]), static=True
    )
    start = episode.frames[0].timestamp
    points = []
    for f, frame in enumerate(episode.frames):
        stream.set_time("frame", sequence=f)
        stream.set_time("time", duration=frame.timestamp - start)
        for name, view in frame.cameras.items():
            camera, path = view.camera, f"world/cameras/{name}"
            stream.log(
                path,
                rr.Transform3D(
                    translation=camera.extrinsics[:3, 3], mat3x3=camera.extrinsics[:3, :3]
                ),
                rr.Pinhole(
                    image_from_camera=camera.intrinsics,
                    resolution=[camera.width, camera.height],
                    camera_xyz=rr.ViewCoordinates.RDF,  # OpenCV's camera axes
                    image_plane_distance=IMAGE_PLANE,
                ),
            )
            stream.log(f"{path}/rgb", rr.Image(view.rgb))
            stream.log(f"{path}/depth", rr.DepthImage(view.depth, meter=1.0))
        cloud = fuse_cameras(frame)
        stream.log("world/point_cloud", rr.Points3D(cloud.points, colors=cloud.colours))
        points.append(len(cloud.points))
        stream.log(
            "world/gripper",
            rr.Transform3D(
                translation=frame.gripper_pose[:3],
                quaternion=rr.Quaternion(xyzw=frame.gripper_pose[3:]),
            ),
            rr.TransformAxes3D(AXIS_LENGTH),
        )
        stream.log("plots/gripper_opening", rr.Scalars(frame.gripper_opening))
    return LoggedEpisode(
        episode.task,
        episode.index,
        len(episode.frames),
        len(episode.keyframe_actions),
        episode.cameras,
        tuple(points),
    )


def keyframe_colour(gripper_open: bool) -> tuple[int, int, int]:
    """The colour of a keyframe by its gripper action: green open, red closed."""
    return OPEN_COLOUR if gripper_open else CLOSED_COLOUR


def _log_keyframes(stream: rr.RecordingStream, episode: Episode) -> None:
    actions: list[KeyframeAction] = episode.keyframe_actions
    for k, (frame, action) in enumerate(zip(episode.keyframe_indices, actions, strict=True)):
        state = "open" if action.gripper_open else "closed"
        stream.log(
            f"world/keyframes/{k}",
            rr.Transform3D(
                translation=action.position, quaternion=rr.Quaternion(xyzw=action.quaternion)
            ),
            rr.TransformAxes3D(AXIS_LENGTH),
            rr.Boxes3D(
                half_sizes=[GRIPPER_HALF_SIZE],
                colors=[keyframe_colour(action.gripper_open)],
                labels=[f"k{k} (frame {frame}) {state}"],
            ),
            static=True,
        )
    if actions:
        stream.log(
            "world/keyframe_path",
            rr.LineStrips3D([np.array([a.position for a in actions])], colors=[(200, 200, 200)]),
            static=True,
        )


def _metadata(episode: Episode) -> str:
    rows = [
        ("task", episode.task),
        ("episode", str(episode.index)),
        ("instruction", episode.instruction),
        ("variation", str(episode.variation)),
        ("seed", str(episode.seed)),
        ("source", episode.source),
        ("demonstration succeeded", "yes" if episode.success else "no"),
        ("stored frames", str(len(episode.frames))),
        ("keyframe frames", ", ".join(str(i) for i in episode.keyframe_indices)),
    ]
    table = "\n".join(f"| {key} | {value} |" for key, value in rows)
    return f"# {episode.task} episode {episode.index}\n\n| field | value |\n|---|---|\n{table}\n"


def _ranges(indices: list[int]) -> str:
    """``[0, 1, 2, 5]`` → ``"0–2, 5"``."""
    spans: list[list[int]] = []
    for i in sorted(indices):
        if spans and i == spans[-1][1] + 1:
            spans[-1][1] = i
        else:
            spans.append([i, i])
    return ", ".join(str(a) if a == b else f"{a}–{b}" for a, b in spans)
