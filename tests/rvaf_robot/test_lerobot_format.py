"""LeRobotDataset v3.0 out and in (``rvaf_robot.lerobot_format``, ``rvaf export lerobot``,
``rvaf import lerobot``; docs/ARCHITECTURE.md, "LeRobot datasets out and in").

A simulated dataset (``rvaf_sim.collect``, 32×32 images, two cameras) and a recording-like one
(every 20 Hz frame stored, epoch times, per-pixel colour noise) go out and come back with the
same arrays; the RGB error of the video codec is measured (lossless: 0). LeRobot's own reader
is checked in tests/lerobot_env (its own environment, interop/lerobot)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from cli_refusals import assert_refused, run_in_process, snapshot
from recorded_datasets import BOUNDS, CAMERAS, H, W, write_recording

from rvaf_core.dataset import Dataset
from rvaf_robot.lerobot_format import (
    LeRobotFormatError,
    MissingFeaturesError,
    export_lerobot,
    import_lerobot,
    layout,
)

RGB_TOLERANCE = 0  # levels: the codec is lossless (rvaf_robot.lerobot_format.video)


# ---------------------------------------------------------------------- datasets


@pytest.fixture(scope="module")
def sim_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from rvaf_sim.camera_rig import CameraRigConfig
    from rvaf_sim.collect import CollectConfig, collect
    from rvaf_sim.simulation import SimConfig

    out = tmp_path_factory.mktemp("sim") / "dataset"
    rig = CameraRigConfig(width=W, height=H, cameras=CAMERAS)
    config = CollectConfig(
        tasks=("reach_target", "pick_and_lift"), episodes=1, out=out, sim=SimConfig(rig=rig)
    )
    report = collect(config, progress=False)
    assert len(report.written) == 2
    assert not report.failed
    return out


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_recording(tmp_path_factory.mktemp("recording") / "dataset")


@pytest.fixture(scope="module")
def sim_export(sim_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim_export") / "lerobot"
    export_lerobot(sim_dataset, out, fps=10)
    return out


@pytest.fixture(scope="module")
def recording_export(recording: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("recording_export") / "lerobot"
    export_lerobot(recording, out)
    return out


def copy_without(source: Path, out: Path, *features: str, foreign: bool = False) -> Path:
    """A copy of an exported dataset without ``features`` (in info.json and the data files);
    ``foreign``: also without this project's metadata, as another tool would write it."""
    import shutil

    shutil.copytree(source, out)
    info_path = out / layout.INFO_PATH
    info = json.loads(info_path.read_text())
    for key in features:
        del info["features"][key]
    if foreign:
        del info[layout.RVAF_INFO_KEY]
    info_path.write_text(json.dumps(info))
    for path in (out / "data").glob("*/*.parquet"):
        pq.write_table(pq.read_table(path).drop_columns(list(features)), path)
    if foreign:
        for path in (out / "meta" / "episodes").glob("*/*.parquet"):
            table = pq.read_table(path)
            rvaf = [c for c in table.column_names if c.startswith("rvaf/")]
            pq.write_table(table.drop_columns(rvaf), path)
    return out


# ---------------------------------------------------------------------- the layout


def test_an_export_is_laid_out_as_lerobot_v3(sim_dataset: Path, sim_export: Path) -> None:
    source = Dataset(sim_dataset)
    episodes = [source.load_episode(t, i) for t, i in source.episodes()]
    total = sum(len(e.frames) for e in episodes)
    info = json.loads((sim_export / layout.INFO_PATH).read_text())
    assert info["codebase_version"] == "v3.0"
    assert (info["fps"], info["total_episodes"], info["total_frames"]) == (10, 2, total)
    assert info["total_tasks"] == len({e.instruction for e in episodes})
    assert info["splits"] == {"train": "0:2"}
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["chunks_size"] == 1000
    features = info["features"]
    for camera in CAMERAS:
        video = features[f"observation.images.{camera}"]
        assert (video["dtype"], video["shape"]) == ("video", [H, W, 3])
        assert video["info"]["video.codec"] == "h264"
        assert features[f"observation.depth.{camera}"] == {
            "dtype": "float32",
            "shape": [H, W],
            "names": ["height", "width"],
        }
        assert features[f"observation.intrinsics.{camera}"]["shape"] == [3, 3]
        assert features[f"observation.extrinsics.{camera}"]["shape"] == [4, 4]
        assert (sim_export / f"videos/observation.images.{camera}/chunk-000/file-000.mp4").is_file()
    joints = episodes[0].frames[0].joint_positions.shape[0]
    assert features["observation.state"]["shape"] == [joints + 1]
    assert features["observation.state"]["names"][-1] == "gripper_opening"
    assert features["action"]["names"] == list(layout.ACTION_NAMES)
    assert features["timestamp"]["dtype"] == "float32"

    rows = pq.read_table(sim_export / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [r["length"] for r in rows] == [len(e.frames) for e in episodes]
    assert [r["tasks"] for r in rows] == [[e.instruction] for e in episodes]
    assert rows[1]["dataset_from_index"] == rows[0]["dataset_to_index"] == len(episodes[0].frames)
    key = "videos/observation.images.front"
    assert rows[1][f"{key}/from_timestamp"] == rows[0][f"{key}/to_timestamp"]
    assert rows[0][f"{key}/to_timestamp"] == pytest.approx(len(episodes[0].frames) / 10)

    data = pq.read_table(sim_export / "data/chunk-000/file-000.parquet")
    assert data.num_rows == total
    assert data.column("index").to_pylist() == list(range(total))
    np.testing.assert_allclose(
        data.column("timestamp").to_numpy()[: len(episodes[0].frames)],
        np.arange(len(episodes[0].frames)) / 10,
    )
    tasks = pq.read_table(sim_export / layout.TASKS_PATH)
    assert sorted(tasks.column("task").to_pylist()) == sorted({e.instruction for e in episodes})
    stats = json.loads((sim_export / layout.STATS_PATH).read_text())
    assert set(stats) == {k for k in features if k not in layout.INDEX_FEATURES}
    assert np.array(stats["observation.images.front"]["mean"]).shape == (3, 1, 1)
    assert stats["observation.state"]["count"] == [total]


def test_action_is_the_next_keyframes_action_and_the_flag_marks_keyframes(
    recording: Path, recording_export: Path
) -> None:
    episode = Dataset(recording).load_episode("stack_cups", 0)
    data = pq.read_table(recording_export / "data/chunk-000/file-000.parquet")
    rows = data.filter(data.column("episode_index").to_numpy() == 0)
    action = np.stack(rows.column("action").to_numpy(zero_copy_only=False))
    targets = np.array([a.to_vector() for a in episode.keyframe_actions])  # (3, 9)
    np.testing.assert_array_equal(action[:17], np.broadcast_to(targets[0], (17, 9)))
    np.testing.assert_array_equal(action[17:20], np.broadcast_to(targets[1], (3, 9)))
    np.testing.assert_array_equal(action[20:], np.broadcast_to(targets[2], (20, 9)))
    flag = rows.column("keyframe.flag").to_numpy(zero_copy_only=False)
    assert np.flatnonzero(flag).tolist() == [17, 20, 39]
    times = rows.column("source_timestamp").to_numpy()
    np.testing.assert_array_equal(times, [o.timestamp for o in episode.frames])


# ---------------------------------------------------------------------- round trips


def _assert_same_episodes(before: Path, after: Path) -> float:
    """Every array and the metadata of every episode equal; returns the largest RGB error."""
    a, b = Dataset(before), Dataset(after)
    assert (a.cameras, a.image_size, a.tasks) == (b.cameras, b.image_size, b.tasks)
    np.testing.assert_array_equal(a.scene_bounds, b.scene_bounds)
    assert a.episodes() == b.episodes()
    worst = 0.0
    for task, index in a.episodes():
        x, y = a.load_episode(task, index), b.load_episode(task, index)
        for field in ("instruction", "variation", "seed", "source", "success", "keyframe_indices"):
            assert getattr(x, field) == getattr(y, field), field
        assert {k: v for k, v in y.extra.items() if k != "lerobot_import"} == x.extra
        np.testing.assert_array_equal(
            [k.to_vector() for k in x.keyframe_actions], [k.to_vector() for k in y.keyframe_actions]
        )
        assert len(x.frames) == len(y.frames)
        for p, q in zip(x.frames, y.frames, strict=True):
            np.testing.assert_array_equal(p.joint_positions, q.joint_positions)
            np.testing.assert_array_equal(p.gripper_pose, q.gripper_pose)
            assert (p.gripper_opening, p.timestamp) == (q.gripper_opening, q.timestamp)
            for camera in a.cameras:
                u, v = p.cameras[camera], q.cameras[camera]
                error = np.abs(u.rgb.astype(int) - v.rgb.astype(int)).max()
                worst = max(worst, float(error))
                np.testing.assert_array_equal(u.depth, v.depth)
                np.testing.assert_array_equal(u.camera.intrinsics, v.camera.intrinsics)
                np.testing.assert_array_equal(u.camera.extrinsics, v.camera.extrinsics)
                if u.segmentation is None:
                    assert v.segmentation is None
                else:
                    np.testing.assert_array_equal(u.segmentation, v.segmentation)
    return worst


def test_a_sim_dataset_comes_back_with_the_same_arrays(
    sim_dataset: Path, sim_export: Path, tmp_path: Path
) -> None:
    summary = import_lerobot(sim_export, tmp_path / "back")
    assert summary.keyframes_from == "keyframe.flag"
    assert _assert_same_episodes(sim_dataset, tmp_path / "back") <= RGB_TOLERANCE


def test_a_recording_comes_back_with_the_same_arrays_and_metadata(
    recording: Path, recording_export: Path, tmp_path: Path
) -> None:
    """Two episodes in one video file (the second from 2 s on), noise images, epoch times."""
    rows = pq.read_table(recording_export / "meta/episodes/chunk-000/file-000.parquet")
    assert rows.column("videos/observation.images.front/from_timestamp").to_pylist() == [0.0, 2.0]
    summary = import_lerobot(recording_export, tmp_path / "back")
    assert (summary.episodes, summary.frames, summary.keyframes) == (2, 80, 6)
    assert _assert_same_episodes(recording, tmp_path / "back") <= RGB_TOLERANCE


def test_without_the_keyframe_flag_the_projects_rule_finds_the_keyframes(
    recording_export: Path, tmp_path: Path
) -> None:
    foreign = copy_without(
        recording_export, tmp_path / "foreign", "keyframe.flag", "keyframe.action", foreign=True
    )
    summary = import_lerobot(foreign, tmp_path / "back", scene_bounds=BOUNDS)
    assert summary.keyframes_from == "rvaf_robot.recording.episode.build_episode"
    dataset = Dataset(tmp_path / "back")
    assert dataset.tasks == {"foreign": 1}  # named after the directory
    episode = dataset.load_episode("foreign", 0)
    assert episode.instruction == "stack the cups"
    # the pause, the gripper closing and the end; the still start is left out
    assert [a.gripper_open for a in episode.keyframe_actions] == [True, False, False]
    # the frame before the first motion, the pause (the arm stops at 16 and stays until the
    # close: a run's frame is where the arm's hold ends, settled_runs), the close, the end
    stored = [2, 19, 20, 39]
    times = np.array([f.timestamp for f in episode.frames])
    np.testing.assert_allclose((times - 1.8e9) / 0.05, stored, atol=1e-3)
    for frame, action in zip(episode.frames[1:], episode.keyframe_actions, strict=True):
        np.testing.assert_array_equal(frame.gripper_pose[:3], action.position)
        np.testing.assert_allclose(np.abs(frame.gripper_pose[3:] @ action.quaternion), 1.0)


# ---------------------------------------------------------------------- refusals


@pytest.mark.parametrize(
    ("removed", "fragments"),
    [
        (("observation.depth.front",), ["observation.depth.front", "metres"]),
        (("observation.intrinsics.wrist",), ["observation.intrinsics.wrist", "(3, 3)"]),
        (
            ("observation.depth.wrist", "observation.extrinsics.front", "observation.ee_pose"),
            ["3 feature(s)", "observation.depth.wrist", "camera-to-base", "tool pose"],
        ),
        (("observation.state",), ["observation.state", "gripper_opening"]),
    ],
)
def test_an_import_without_what_the_dataset_needs_names_it_and_writes_nothing(
    recording_export: Path, tmp_path: Path, removed: tuple[str, ...], fragments: list[str]
) -> None:
    source = copy_without(recording_export, tmp_path / "lacking", *removed)
    with pytest.raises(MissingFeaturesError) as caught:
        import_lerobot(source, tmp_path / "out")
    assert set(caught.value.missing) == set(removed)
    for fragment in fragments:
        assert fragment in str(caught.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lacking"]


def test_an_import_refuses_another_codebase_version(recording_export: Path, tmp_path: Path):
    source = copy_without(recording_export, tmp_path / "old")
    info = json.loads((source / layout.INFO_PATH).read_text())
    (source / layout.INFO_PATH).write_text(json.dumps(info | {"codebase_version": "v2.1"}))
    with pytest.raises(LeRobotFormatError, match=r"codebase_version 'v2\.1'.*v3\.0 only"):
        import_lerobot(source, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_a_foreign_import_needs_scene_bounds(recording_export: Path, tmp_path: Path) -> None:
    source = copy_without(recording_export, tmp_path / "foreign", foreign=True)
    with pytest.raises(LeRobotFormatError, match="no scene bounds"):
        import_lerobot(source, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_export_and_import_refuse_a_non_empty_output_and_leave_it_alone(
    recording: Path, recording_export: Path, tmp_path: Path
) -> None:
    out = tmp_path / "taken"
    out.mkdir()
    (out / "notes.txt").write_text("mine\n")
    before = snapshot(tmp_path)
    with pytest.raises(LeRobotFormatError, match=r"not empty \(\['notes.txt'\]\)"):
        export_lerobot(recording, out)
    with pytest.raises(LeRobotFormatError, match="not empty"):
        import_lerobot(recording_export, out)
    assert snapshot(tmp_path) == before


def test_an_export_into_an_empty_directory_is_allowed(sim_dataset: Path, tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    export_lerobot(sim_dataset, tmp_path / "empty")
    assert (tmp_path / "empty" / layout.INFO_PATH).is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty"]  # no temporary left


# ---------------------------------------------------------------------- the command line


def test_rvaf_export_and_import_lerobot(sim_dataset: Path, tmp_path: Path) -> None:
    exported = run_in_process("export", "lerobot", sim_dataset, "--out", tmp_path / "lr")
    assert exported.code == 0, exported.stderr
    assert exported.stdout.startswith(f"wrote {tmp_path / 'lr'}: 2 episodes")
    assert json.loads((tmp_path / "lr" / layout.INFO_PATH).read_text())["fps"] == 20
    imported = run_in_process("import", "lerobot", tmp_path / "lr", "--out", tmp_path / "back")
    assert imported.code == 0, imported.stderr
    assert "from keyframe.flag" in imported.stdout
    _assert_same_episodes(sim_dataset, tmp_path / "back")


def test_rvaf_import_lerobot_refuses_with_exit_code_2(
    recording_export: Path, tmp_path: Path
) -> None:
    source = copy_without(recording_export, tmp_path / "lacking", "observation.depth.front")
    before = snapshot(tmp_path)
    outcome = run_in_process("import", "lerobot", source, "--out", tmp_path / "out")
    assert_refused(outcome, "observation.depth.front", "metres")
    bad = run_in_process(
        "import", "lerobot", source, "--out", tmp_path / "o", "--scene-bounds", "1,2"
    )
    assert_refused(bad, "--scene-bounds", "six")
    assert snapshot(tmp_path) == before


def test_the_cli_default_fps_is_the_librarys() -> None:
    from rvaf_cli.commands.export_commands import DEFAULT_FPS

    assert DEFAULT_FPS == layout.DEFAULT_FPS


# ---------------------------------------------------------------------- without the extra


@pytest.mark.parametrize("hidden", ["pyarrow", "imageio_ffmpeg"])
def test_without_the_extra_the_package_imports_and_a_call_names_the_extra(
    recording: Path, tmp_path: Path, hidden: str
) -> None:
    code = (
        f"import sys; sys.modules[{hidden!r}] = None\n"
        "import rvaf_robot.lerobot_format as m\n"
        "try:\n"
        f"    m.export_lerobot({str(recording)!r}, {str(tmp_path / 'out')!r})\n"
        "except ImportError as error:\n"
        "    print(type(error).__name__, error.name, error, sep='|')\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    kind, name, message = result.stdout.strip().split("|")
    assert (kind, name) == ("MissingExtraError", hidden)
    assert "pip install 'rvaf-robot[lerobot]'" in message
    assert not (tmp_path / "out").exists()
