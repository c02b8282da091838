"""`rvaf import rosbag`: bags that the test writes with `rosbags` itself (ROS 2, sqlite3 and
MCAP) become episodes with the right geometry, units and keyframes, and `rvaf train` trains on
them; a bag that cannot be read is refused naming what is wrong, and nothing is written."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from cli_runner import rvaf, rvaf_ok

pytest.importorskip("rosbags")
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from rvaf_core.dataset import Dataset
from rvaf_core.geometry import make_transform
from rvaf_robot.rosbag_import.importer import BagError, import_rosbag
from rvaf_robot.rosbag_import.mapping import BagMapping

TYPES = get_typestore(Stores.ROS2_HUMBLE)
SIZE = 32  # pixels
JOINTS = ("j1", "j2", "j3")
# camera optical frames looking straight down from 0.8 m, via a mount frame for "front"
MOUNT = make_transform(np.eye(3), [0.4, 0.0, 0.8])
DOWN = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # z down, OpenCV axes
FRONT_IN_MOUNT = make_transform(DOWN, [0.0, 0.0, 0.0])
SIDE = make_transform(DOWN, [0.5, 0.2, 0.8])
MAPPING = {
    "base_frame": "base_link",
    "tool_frame": "tool0",
    "scene_bounds": [-0.05, -0.5, -0.05, 0.95, 0.5, 0.95],
    "cameras": {
        "front": {"color": "/front/color", "depth": "/front/depth", "info": "/front/info"},
        "side": {"color": "/side/color", "depth": "/side/depth", "info": "/side/info"},
    },
    "arm": {"topic": "/joint_states", "joints": list(JOINTS)},
    "gripper": {"topic": "/gripper", "joint": "finger", "full_opening": 0.08},
}


def _header(t: float, frame: str = ""):
    sec = int(t)
    return TYPES.types["std_msgs/msg/Header"](
        stamp=TYPES.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((t - sec) * 1e9)),
        frame_id=frame,
    )


def _transform(t: float, parent: str, child: str, matrix: np.ndarray):
    from rvaf_core.geometry import matrix_to_quat

    x, y, z = matrix[:3, 3]
    qx, qy, qz, qw = matrix_to_quat(matrix[:3, :3])
    T = TYPES.types
    return T["geometry_msgs/msg/TransformStamped"](
        header=_header(t, parent),
        child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
            rotation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        ),
    )


def tool_position(t: float) -> np.ndarray:
    """Move 2 s, stop 1 s (the gripper closes), move 2 s, stop: two keyframes and the end."""
    progress = np.clip(t / 2.0, 0, 1) + np.clip((t - 3.0) / 2.0, 0, 1)
    return np.array([0.3 + 0.1 * progress, -0.1 + 0.05 * progress, 0.3 - 0.05 * progress])


def joints_at(t: float) -> np.ndarray:
    return np.array([0.5, -0.25, 0.25]) * (np.clip(t / 2.0, 0, 1) + np.clip((t - 3.0) / 2.0, 0, 1))


def finger_at(t: float) -> float:
    return 0.08 if t < 2.4 else 0.01


def write_bag(
    path: Path,
    *,
    storage: StoragePlugin = StoragePlugin.SQLITE3,
    color_encoding: str = "rgb8",
    camera_frame: str = "front_optical",
    reverse_joint_stamps: bool = False,
    duration: float = 6.0,
) -> Path:
    """A demonstration: two RGB-D cameras at 10 Hz (16UC1 mm and 32FC1 m depth), joint states
    and the gripper at 100 Hz, the tool on /tf at 100 Hz, the cameras on /tf_static."""
    T = TYPES.types
    Image, JointState = T["sensor_msgs/msg/Image"], T["sensor_msgs/msg/JointState"]
    start = 1_700_000_000.0
    rng = np.random.default_rng(0)
    with Writer(path, version=8, storage_plugin=storage) as writer:
        topics = {}
        for topic, msgtype in [
            ("/front/color", Image),
            ("/front/depth", Image),
            ("/front/info", T["sensor_msgs/msg/CameraInfo"]),
            ("/side/color", Image),
            ("/side/depth", Image),
            ("/side/info", T["sensor_msgs/msg/CameraInfo"]),
            ("/joint_states", JointState),
            ("/gripper", JointState),
            ("/tf", T["tf2_msgs/msg/TFMessage"]),
            ("/tf_static", T["tf2_msgs/msg/TFMessage"]),
        ]:
            topics[topic] = writer.add_connection(topic, msgtype.__msgtype__, typestore=TYPES)

        def put(topic: str, t: float, message) -> None:
            ns = round(t * 1e9)
            writer.write(topics[topic], ns, TYPES.serialize_cdr(message, message.__msgtype__))

        statics = [
            _transform(start, "base_link", "mount", MOUNT),
            _transform(start, "mount", "front_optical", FRONT_IN_MOUNT),
            _transform(start, "base_link", "side_optical", SIDE),
        ]
        put("/tf_static", start, T["tf2_msgs/msg/TFMessage"](transforms=statics))
        K = [40.0, 0, SIZE / 2 - 0.5, 0, 40.0, SIZE / 2 - 0.5, 0, 0, 1]
        for camera, frame in (("front", camera_frame), ("side", "side_optical")):
            info = T["sensor_msgs/msg/CameraInfo"](
                header=_header(start, frame),
                height=SIZE,
                width=SIZE,
                distortion_model="plumb_bob",
                d=np.zeros(5),
                k=np.array(K),
                r=np.eye(3).ravel(),
                p=np.zeros(12),
                binning_x=0,
                binning_y=0,
                roi=T["sensor_msgs/msg/RegionOfInterest"](
                    x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
                ),
            )
            put(f"/{camera}/info", start, info)
        steps = np.arange(0.0, duration, 0.01)
        stamps = steps[::-1] if reverse_joint_stamps else steps
        for dt in steps:
            t = start + dt
            tool = make_transform(np.eye(3), tool_position(dt))
            put(
                "/tf",
                t,
                T["tf2_msgs/msg/TFMessage"](transforms=[_transform(t, "base_link", "tool0", tool)]),
            )
            put(
                "/gripper",
                t,
                JointState(
                    header=_header(t),
                    name=["finger"],
                    position=np.array([finger_at(dt)]),
                    velocity=np.array([]),
                    effort=np.array([]),
                ),
            )
        for received, dt in zip(steps, stamps, strict=True):  # bag time always increases
            t = start + dt
            put(
                "/joint_states",
                start + received,
                JointState(
                    header=_header(t),
                    name=["j3", "j1", "j2"],
                    position=joints_at(dt)[[2, 0, 1]],
                    velocity=np.array([]),
                    effort=np.array([]),
                ),
            )
        for dt in np.arange(0.0, duration, 0.1):
            t = start + dt + 0.003  # cameras a few ms off the state clock
            colour = rng.integers(0, 255, (SIZE, SIZE, 3), dtype=np.uint8)
            data = colour[..., ::-1] if color_encoding == "bgr8" else colour
            for camera, frame in (("front", camera_frame), ("side", "side_optical")):
                put(
                    f"/{camera}/color",
                    t,
                    Image(
                        header=_header(t, frame),
                        height=SIZE,
                        width=SIZE,
                        encoding=color_encoding,
                        is_bigendian=0,
                        step=SIZE * 3,
                        data=data.ravel(),
                    ),
                )
            millimetres = np.full((SIZE, SIZE), 800, dtype=np.uint16)
            put(
                "/front/depth",
                t,
                Image(
                    header=_header(t, camera_frame),
                    height=SIZE,
                    width=SIZE,
                    encoding="16UC1",
                    is_bigendian=0,
                    step=SIZE * 2,
                    data=millimetres.view(np.uint8).ravel(),
                ),
            )
            metres = np.full((SIZE, SIZE), 0.8, dtype=np.float32)
            metres[0, :4] = np.nan  # no reading (REP 118)
            put(
                "/side/depth",
                t,
                Image(
                    header=_header(t, "side_optical"),
                    height=SIZE,
                    width=SIZE,
                    encoding="32FC1",
                    is_bigendian=0,
                    step=SIZE * 4,
                    data=metres.view(np.uint8).ravel(),
                ),
            )
    return path


@pytest.fixture(scope="module")
def mapping() -> BagMapping:
    return BagMapping.from_json(MAPPING)


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
def test_a_bag_becomes_an_episode_in_the_base_frame(tmp_path, mapping, storage) -> None:
    bag = write_bag(tmp_path / "demo", storage=storage, color_encoding="bgr8")
    out = tmp_path / "dataset"
    import_rosbag(bag, mapping, out, task="lift", instruction="lift the cube")
    dataset = Dataset(out)
    episode = dataset.load_episode("lift", 0)
    first = episode.frames[0]
    np.testing.assert_allclose(
        first.cameras["front"].camera.extrinsics, MOUNT @ FRONT_IN_MOUNT, atol=1e-9
    )
    np.testing.assert_allclose(first.cameras["side"].camera.extrinsics, SIDE, atol=1e-9)
    assert first.cameras["front"].depth.max() == pytest.approx(0.8)  # millimetres → metres
    assert (first.cameras["side"].depth[0, :4] == 0).all()  # NaN → no reading
    # keyframes: the stop where the gripper closes, and the end
    positions = np.array([a.position for a in episode.keyframe_actions])
    assert len(positions) >= 2
    np.testing.assert_allclose(positions[-1], tool_position(6.0), atol=2e-3)
    assert any(np.allclose(p, tool_position(2.5), atol=2e-3) for p in positions[:-1])
    assert [a.gripper_open for a in episode.keyframe_actions][-1] is False
    # the joint order is the mapping's, not the message's
    np.testing.assert_allclose(episode.frames[-1].joint_positions, joints_at(6.0), atol=1e-6)


def test_rvaf_train_trains_on_an_imported_bag(tmp_path) -> None:
    bag = write_bag(tmp_path / "demo")
    (tmp_path / "mapping.json").write_text(json.dumps(MAPPING))
    out = tmp_path / "dataset"
    for task in ("lift", "lift"):  # a second bag of the task becomes its episode 1
        rvaf_ok(
            "import",
            "rosbag",
            bag,
            "--out",
            out,
            "--task",
            task,
            "-i",
            "lift the cube",
            "--mapping",
            tmp_path / "mapping.json",
        )
    assert Dataset(out).episodes() == [("lift", 0), ("lift", 1)]
    trained = rvaf_ok(
        "train",
        "--data",
        out,
        "--out",
        tmp_path / "run",
        "--preset",
        "tiny",
        "--steps",
        "2",
        timeout=900,
    )
    assert "trained 2 steps" in trained.stdout


@pytest.mark.parametrize(
    ("bag_options", "mapping_change", "message"),
    [
        (
            {},
            {"arm": {"topic": "/arm_states", "joints": list(JOINTS)}},
            "topic(s) the bag does not have: ['/arm_states']",
        ),
        ({"color_encoding": "yuv422"}, {}, "colour encoding 'yuv422' is not supported"),
        ({"camera_frame": "lost_optical"}, {}, "no transform names frame(s) ['lost_optical']"),
        ({"reverse_joint_stamps": True}, {}, "/joint_states: header stamps go back in time"),
        (
            {},
            {"arm": {"topic": "/joint_states", "joints": ["j1", "elbow"]}},
            "joint(s) ['elbow'] not in",
        ),
    ],
)
def test_a_bag_that_cannot_be_read_is_refused_and_nothing_is_written(
    tmp_path, bag_options, mapping_change, message
) -> None:
    bag = write_bag(tmp_path / "demo", duration=2.0, **bag_options)
    with pytest.raises(BagError) as caught:
        import_rosbag(
            bag,
            BagMapping.from_json({**MAPPING, **mapping_change}),
            tmp_path / "out",
            task="lift",
            instruction="x",
        )
    assert message in str(caught.value)
    assert not (tmp_path / "out").exists()


def test_the_cli_refuses_a_bad_mapping_with_exit_code_2(tmp_path) -> None:
    (tmp_path / "mapping.json").write_text(json.dumps({**MAPPING, "scene_bounds": [0, 0, 0]}))
    result = rvaf(
        "import",
        "rosbag",
        tmp_path / "nowhere",
        "--out",
        tmp_path / "d",
        "--task",
        "t",
        "-i",
        "x",
        "--mapping",
        tmp_path / "mapping.json",
    )
    assert result.returncode == 2
    assert "'scene_bounds' must be 6 numbers" in result.stderr
