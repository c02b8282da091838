"""One bag → one demonstration in this project's dataset.

1. Read the mapped topics and ``/tf``, ``/tf_static`` (``rosbags.highlevel.AnyReader``: ROS 1
   bags, ROS 2 sqlite3 and MCAP bags). Times are the messages' header stamps; every topic's
   must be non-decreasing.
2. A multi-camera frame is each colour image of the first camera with, for every camera, the
   colour image nearest in time and the depth image nearest that (both within
   ``camera_sync``); frames missing one are dropped and counted. Intrinsics come from the
   camera's CameraInfo, extrinsics from tf: ``base_frame`` → the colour image's ``frame_id``
   at the frame's time.
3. Arm and gripper samples come from their JointState topics (velocities from the message, or
   by finite differences where it carries none); the tool pose of a sample is tf
   ``base_frame`` → ``tool_frame`` at its time.
4. ``rvaf_robot.recording.episode.build_episode`` pairs frames with states, finds the
   keyframes and picks the stored frames: the bridge recorder's rule and bounds, the same
   keyframe rule as the simulator. A bag has no commanded gripper opening: the measured one
   decides open or closed.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rvaf_core.cameras import CameraParams
from rvaf_core.dataset_writer import DatasetWriter
from rvaf_core.geometry import matrix_to_quat
from rvaf_core.types import CameraFrame
from rvaf_robot.extras import MissingExtraError
from rvaf_robot.recording.alignment import nearest_samples
from rvaf_robot.recording.bridge_recorder import Recording
from rvaf_robot.recording.episode import RecordedEpisode, build_episode
from rvaf_robot.rosbag_import.errors import BagError
from rvaf_robot.rosbag_import.images import color_image, depth_image, intrinsics, stamp_seconds
from rvaf_robot.rosbag_import.mapping import BagMapping
from rvaf_robot.rosbag_import.transforms import TransformError, TransformTree

CREATOR = "rvaf import rosbag"
TF_TOPICS = ("/tf", "/tf_static")


@dataclass
class _Stream:
    times: list[float] = field(default_factory=list)
    messages: list[Any] = field(default_factory=list)


def _read(bag: Path, mapping: BagMapping) -> tuple[dict[str, _Stream], TransformTree]:
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError as error:
        raise MissingExtraError("rosbag", "reading ROS bags", error) from None
    if not bag.exists():
        raise BagError(f"{bag}: no such bag")
    streams: dict[str, _Stream] = defaultdict(_Stream)
    tree = TransformTree()
    try:
        reader_context = AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        with reader_context as reader:
            present = {c.topic for c in reader.connections}
            missing = sorted(mapping.topics() - present)
            if missing:
                raise BagError(
                    f"{bag}: the mapping names topic(s) the bag does not have: {missing}; "
                    f"the bag's topics: {sorted(present)}"
                )
            wanted = [c for c in reader.connections if c.topic in mapping.topics() | set(TF_TOPICS)]
            for connection, _, raw in reader.messages(connections=wanted):
                message = reader.deserialize(raw, connection.msgtype)
                if connection.topic in TF_TOPICS:
                    tree.add_message(message, static=connection.topic == "/tf_static")
                    continue
                stream = streams[connection.topic]
                stream.times.append(stamp_seconds(message.header))
                stream.messages.append(message)
    except BagError:
        raise
    except Exception as err:  # rosbags' reader errors have no common base worth naming
        raise BagError(f"{bag}: cannot read the bag ({type(err).__name__}: {err})") from None
    for topic, stream in streams.items():
        steps = np.diff(np.asarray(stream.times))
        if np.any(steps < 0):
            first = int(np.argmax(steps < 0)) + 1
            raise BagError(
                f"{bag}: {topic}: header stamps go back in time at message {first} "
                f"({stream.times[first - 1]:.6f} s, then {stream.times[first]:.6f} s)"
            )
    return streams, tree


def _joint_samples(
    stream: _Stream, names: tuple[str, ...], topic: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times (S,), positions (S, J), velocities (S, J) of the named joints."""
    positions, velocities, has_velocity = [], [], True
    for message in stream.messages:
        index = {name: i for i, name in enumerate(message.name)}
        absent = [n for n in names if n not in index]
        if absent:
            raise BagError(f"{topic}: joint(s) {absent} not in the message's {list(message.name)}")
        order = [index[n] for n in names]
        positions.append(np.asarray(message.position, dtype=np.float64)[order])
        if len(message.velocity) == len(message.name):
            velocities.append(np.asarray(message.velocity, dtype=np.float64)[order])
        else:
            has_velocity = False
    times = np.asarray(stream.times)
    joints = np.array(positions)
    if has_velocity:
        speeds = np.array(velocities)
    elif len(times) >= 2 and np.all(np.diff(times) > 0):
        speeds = np.gradient(joints, times, axis=0)
    else:
        raise BagError(f"{topic}: no velocities, and too few distinct stamps to estimate them")
    return times, joints, speeds


def _camera_frames(
    streams: dict[str, _Stream], mapping: BagMapping, tree: TransformTree
) -> tuple[np.ndarray, list[dict[str, CameraFrame]], int]:
    names = list(mapping.cameras)
    reference = streams[mapping.cameras[names[0]].color]
    frame_times = np.asarray(reference.times)
    pairs = {}
    for name, topics in mapping.cameras.items():
        color, depth = streams[topics.color], streams[topics.depth]
        to_color = nearest_samples(frame_times, np.asarray(color.times), mapping.camera_sync)
        to_depth = nearest_samples(
            np.asarray(color.times), np.asarray(depth.times), mapping.camera_sync
        )
        pairs[name] = (to_color, to_depth)
    infos = {name: streams[t.info].messages[0] for name, t in mapping.cameras.items()}
    kept_times, frames, unsynced = [], [], 0
    for f, time in enumerate(frame_times):
        if not all(
            pairs[n][0].kept[f] and pairs[n][1].kept[pairs[n][0].state_index[f]] for n in names
        ):
            unsynced += 1
            continue
        frame = {}
        for name, topics in mapping.cameras.items():
            c = int(pairs[name][0].state_index[f])
            color_msg = streams[topics.color].messages[c]
            depth_msg = streams[topics.depth].messages[int(pairs[name][1].state_index[c])]
            rgb = color_image(color_msg, topics.color)
            depth = depth_image(depth_msg, topics.depth)
            info = infos[name]
            if depth.shape != rgb.shape[:2] or (info.height, info.width) != rgb.shape[:2]:
                raise BagError(
                    f"camera {name!r}: colour {rgb.shape[1]}×{rgb.shape[0]}, depth "
                    f"{depth.shape[1]}×{depth.shape[0]}, camera info {info.width}×{info.height}:"
                    " the depth must be registered to the colour image (same size)"
                )
            try:
                extrinsics = tree.lookup(
                    mapping.base_frame, color_msg.header.frame_id, time, mapping.max_tf_gap
                )
            except TransformError as err:
                raise BagError(f"camera {name!r} at t = {time:.3f} s: {err}") from None
            params = CameraParams(
                name, rgb.shape[1], rgb.shape[0], intrinsics(info, topics.info), extrinsics
            )
            frame[name] = CameraFrame(camera=params, rgb=rgb, depth=depth)
        kept_times.append(time)
        frames.append(frame)
    if not frames:
        raise BagError(
            f"no multi-camera frame: the cameras' images are never within "
            f"{mapping.camera_sync * 1000:.0f} ms of each other"
        )
    return np.asarray(kept_times), frames, unsynced


def read_bag(bag: Path | str, mapping: BagMapping) -> RecordedEpisode:
    """The demonstration in ``bag``, ready for the dataset writer (see the module docstring)."""
    bag = Path(bag)
    streams, tree = _read(bag, mapping)
    camera_times, frames, unsynced = _camera_frames(streams, mapping, tree)
    arm_times, joints, velocities = _joint_samples(
        streams[mapping.arm_topic], mapping.arm_joints, mapping.arm_topic
    )
    gripper_times, gripper_units, _ = _joint_samples(
        streams[mapping.gripper_topic], (mapping.gripper_joint,), mapping.gripper_topic
    )
    opening = gripper_units[:, 0] * mapping.metres_per_unit
    recording = Recording(
        camera_times=camera_times,
        frames=frames,
        arm_times=arm_times,
        joint_positions=joints,
        joint_velocities=velocities,
        gripper_times=gripper_times,
        gripper_opening=opening,
        gripper_target=opening,  # a bag has no commanded opening: the measured one decides
        unsynced_frames=unsynced,
    )

    def tool_poses_at(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        positions, quaternions = [], []
        for sample in samples:
            try:
                T = tree.lookup(
                    mapping.base_frame,
                    mapping.tool_frame,
                    float(arm_times[sample]),
                    mapping.max_tf_gap,
                )
            except TransformError as err:
                raise BagError(f"the tool pose at t = {arm_times[sample]:.3f} s: {err}") from None
            positions.append(T[:3, 3])
            quaternions.append(matrix_to_quat(T[:3, :3]))
        return np.array(positions), np.array(quaternions)

    try:
        return build_episode(
            recording,
            None,
            tool_poses_at=tool_poses_at,
            max_state_gap=mapping.max_state_gap,
            full_opening=mapping.full_opening,
            time_origin=float(camera_times[0]),
        )
    except ValueError as err:
        if isinstance(err, BagError):
            raise
        raise BagError(f"{bag}: {err}") from None


def import_rosbag(
    bag: Path | str, mapping: BagMapping, out: Path | str, *, task: str, instruction: str
) -> Path:
    """Read ``bag`` and write it as the next episode of ``task`` in the dataset at ``out``
    (created, or reopened when its cameras, image size and bounds agree); returns the episode's
    directory. Nothing is written unless the whole bag reads."""
    episode = read_bag(bag, mapping)
    first = next(iter(episode.frames[0].cameras.values())).camera
    writer = DatasetWriter(
        out,
        creator=CREATOR,
        cameras=tuple(mapping.cameras),
        image_size=(first.height, first.width),
        scene_bounds=mapping.scene_bounds,
        tasks={task: 1},
        config={"source": "rosbag", "mapping": mapping.to_json()},
    )
    index = len(writer.episode_indices(task))
    return writer.write_episode(
        task,
        index,
        instruction=instruction,
        variation=0,
        seed=0,
        source="real",
        success=True,
        frames=episode.frames,
        keyframe_indices=episode.keyframe_indices,
        keyframe_actions=episode.keyframe_actions,
        extra={
            "recorder": "rosbag",
            "bag": str(bag),
            "recorded_frames": episode.recorded_frames,
            "dropped_frames": episode.dropped_frames,
            "unsynced_frames": episode.unsynced_frames,
            "max_state_gap_s": episode.max_gap,
            "keyframe_times_s": episode.keyframe_times,
            "ignore_collisions": "unknown for recorded demonstrations; stored as true",
        },
    )
