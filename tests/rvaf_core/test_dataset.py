"""The dataset format round-trips episodes exactly, resumes after a crash, and names every
corruption it finds (docs/ARCHITECTURE.md, "Dataset format (version 2)"). The adversarial cases
(digests, symlinks, devices, crash points) are in tests/adversarial/test_datasets.py."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load, save

from rvaf_core.atomic_files import temp_name
from rvaf_core.cameras import CameraParams, pinhole_intrinsics
from rvaf_core.dataset import FORMAT_VERSION, Dataset, DatasetError, DatasetWriter
from rvaf_core.file_digests import MANIFEST_FILE, write_manifest
from rvaf_core.geometry import euler_xyz_to_matrix, make_transform
from rvaf_core.types import CameraFrame, KeyframeAction, Observation

FOUR = ["front", "left_shoulder", "right_shoulder", "wrist"]
H, W = 6, 8
TASK = "open_drawer"


def _observation(rng: np.random.Generator, cameras: list[str], t: int) -> Observation:
    frames = {}
    for c, name in enumerate(cameras):
        extrinsics = make_transform(
            euler_xyz_to_matrix(rng.uniform(-np.pi, np.pi, 3)), rng.normal(size=3)
        )
        intrinsics = pinhole_intrinsics(40.0 + 10 * c, W, H)
        depth = rng.uniform(0.1, 2.0, (H, W)).astype(np.float32)
        depth[0, c] = 0.0  # a pixel without a reading
        seg = rng.integers(-1, 20, (H, W)).astype(np.int32) if c % 2 == 0 else None
        frames[name] = CameraFrame(
            CameraParams(name, W, H, intrinsics, extrinsics),
            rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
            depth,
            seg,
        )
    quat = rng.normal(size=4)
    return Observation(
        cameras=frames,
        joint_positions=rng.normal(size=7),
        gripper_opening=float(rng.uniform(0.0, 0.08)),
        gripper_pose=np.concatenate([rng.normal(size=3), quat / np.linalg.norm(quat)]),
        timestamp=1.7e9 + 0.05 * t,
    )


def _action(rng: np.random.Generator) -> KeyframeAction:
    return KeyframeAction(rng.normal(size=3), rng.normal(size=4), bool(rng.integers(2)), False)


def _episode(cameras: list[str], seed: int = 0, frames: int = 7) -> dict:
    rng = np.random.default_rng(seed)
    indices = [2, 4, frames - 1]
    return {
        "instruction": "open the top drawer",
        "variation": seed % 3,
        "seed": seed,
        "source": "sim",
        "success": True,
        "frames": [_observation(rng, cameras, t) for t in range(frames)],
        "keyframe_indices": indices,
        "keyframe_actions": [_action(rng) for _ in indices],
        "extra": {"expert": "scripted", "attempts": 1},
    }


def _writer(root: Path, cameras: list[str] = FOUR, **changes: object) -> DatasetWriter:
    fields: dict = {
        "creator": "tests",
        "cameras": cameras,
        "image_size": (H, W),
        "scene_bounds": (-0.3, -0.5, 0.6, 0.7, 0.5, 1.6),
        "tasks": {TASK: 3},
        "config": {"frames": "keyframes"},
    }
    fields.update(changes)
    return DatasetWriter(root, **fields)


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


@pytest.mark.parametrize("cameras", [FOUR, ["head"]], ids=["4 cameras", "1 camera"])
def test_round_trip_is_bit_identical(tmp_path: Path, cameras: list[str]) -> None:
    written = _episode(cameras, seed=5)
    _writer(tmp_path, cameras).write_episode(TASK, 17, **written)
    assert (tmp_path / "episodes" / TASK / "000017" / "arrays.safetensors").is_file()

    dataset = Dataset(tmp_path)
    assert dataset.cameras == tuple(cameras)
    assert dataset.image_size == (H, W)
    assert dataset.tasks == {TASK: 3}
    assert dataset.config == {"frames": "keyframes"}
    assert dataset.episodes() == [(TASK, 17)]
    episode = dataset.load_episode(TASK, 17)
    assert (episode.task, episode.index, episode.instruction) == (TASK, 17, written["instruction"])
    assert (episode.variation, episode.seed, episode.source, episode.success) == (2, 5, "sim", True)
    assert episode.extra == written["extra"]
    assert episode.keyframe_indices == tuple(written["keyframe_indices"])
    assert len(episode.frames) == len(written["frames"])
    for got, want in zip(episode.frames, written["frames"], strict=True):
        assert list(got.cameras) == cameras
        for name in cameras:
            g, w = got.cameras[name], want.cameras[name]
            for a, b in [
                (g.rgb, w.rgb),
                (g.depth, w.depth),
                (g.camera.intrinsics, w.camera.intrinsics),
                (g.camera.extrinsics, w.camera.extrinsics),
            ]:
                assert a.dtype == b.dtype
                assert np.array_equal(a, b)
            assert (g.segmentation is None) == (w.segmentation is None)
            if w.segmentation is not None:
                assert np.array_equal(g.segmentation, w.segmentation)
        assert np.array_equal(got.joint_positions, want.joint_positions)
        assert np.array_equal(got.gripper_pose, want.gripper_pose)
        assert got.gripper_opening == want.gripper_opening
        assert got.timestamp == want.timestamp
    for got_a, want_a in zip(episode.keyframe_actions, written["keyframe_actions"], strict=True):
        assert np.array_equal(got_a.to_vector(), want_a.to_vector())


def test_samples_pair_the_previous_keyframe_with_the_next_action(tmp_path: Path) -> None:
    written = _episode(["front"], frames=7)  # keyframes at frames 2, 4, 6
    _writer(tmp_path, ["front"]).write_episode(TASK, 0, **written)
    samples = Dataset(tmp_path).samples(TASK, 0)
    frames, actions = written["frames"], written["keyframe_actions"]
    # Sample i: observation at keyframe_indices[i - 1] (frame 0 for the first), target i.
    expected = [(0, 0), (2, 1), (4, 2)]
    assert len(samples) == len(expected)
    for (observation, target), (frame, action) in zip(samples, expected, strict=True):
        assert observation.timestamp == frames[frame].timestamp
        assert np.array_equal(target.to_vector(), actions[action].to_vector())


def test_between_samples_pair_each_stored_frame_with_the_next_keyframe(tmp_path: Path) -> None:
    written = _episode(["front"], frames=9)  # keyframes at frames 2, 4, 8
    _writer(tmp_path, ["front"]).write_episode(TASK, 0, **written)
    episode = Dataset(tmp_path).load_episode(TASK, 0)
    frames, actions = written["frames"], written["keyframe_actions"]
    # frames 1 (toward keyframe 0), 3 (toward 1), 5, 6, 7 (toward 2); 0 and keyframes are not
    expected = [(1, 0), (3, 1), (5, 2), (6, 2), (7, 2)]
    pairs = episode.between_samples()
    assert [step for _, _, step in pairs] == [a for _, a in expected]
    for (observation, target, _), (frame, action) in zip(pairs, expected, strict=True):
        assert observation.timestamp == frames[frame].timestamp
        assert np.array_equal(target.to_vector(), actions[action].to_vector())
    assert len(episode.samples()) == 3  # the keyframe pairs are unchanged


def test_an_episode_of_keyframes_only_has_no_between_samples(tmp_path: Path) -> None:
    written = _episode(["front"], frames=4)
    written["keyframe_indices"] = [1, 2, 3]
    _writer(tmp_path, ["front"]).write_episode(TASK, 0, **written)
    assert Dataset(tmp_path).load_episode(TASK, 0).between_samples() == []


def test_collection_resumes_after_a_crash(tmp_path: Path) -> None:
    writer = _writer(tmp_path)
    for index in range(3):
        writer.write_episode(TASK, index, **_episode(FOUR, seed=index, frames=6))
    # A crash while writing episode 3: its temporary directory holds a half-written file, and
    # a dataset.json update was cut off too.
    task_dir = tmp_path / "episodes" / TASK
    leftover = task_dir / temp_name("000003", pid=_dead_pid())
    leftover.mkdir()
    (leftover / "arrays.safetensors").write_bytes(b'\x10\x00\x00\x00\x00\x00\x00\x00{"a')
    stray = tmp_path / temp_name("dataset.json", pid=_dead_pid())
    stray.write_text('{"format_ver')
    busy = task_dir / temp_name("000009")  # a live writer (this process): left alone
    busy.mkdir()
    assert Dataset(tmp_path).episodes() == [(TASK, i) for i in range(3)]

    writer = _writer(tmp_path)
    assert writer.episode_indices(TASK) == [0, 1, 2]
    for index in range(3, 5):
        assert not writer.has_episode(TASK, index)
        writer.write_episode(TASK, index, **_episode(FOUR, seed=index, frames=6))

    dataset = Dataset(tmp_path)
    assert dataset.episodes() == [(TASK, i) for i in range(5)]
    assert not leftover.exists()
    assert not stray.exists()
    assert busy.exists()
    assert dataset.load_episode(TASK, 3).seed == 3


def test_an_existing_episode_is_only_replaced_on_request(tmp_path: Path) -> None:
    writer = _writer(tmp_path)
    writer.write_episode(TASK, 0, **_episode(FOUR, seed=1))
    with pytest.raises(DatasetError, match=r"000000: episode already exists; pass overwrite"):
        writer.write_episode(TASK, 0, **_episode(FOUR, seed=2))
    assert Dataset(tmp_path).load_episode(TASK, 0).seed == 1

    writer.write_episode(TASK, 0, **_episode(FOUR, seed=2), overwrite=True)
    assert Dataset(tmp_path).load_episode(TASK, 0).seed == 2
    assert sorted(p.name for p in (tmp_path / "episodes" / TASK).iterdir()) == ["000000"]


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"cameras": ["front"]}, r"cameras: the dataset has \['front', 'left_shoulder'"),
        ({"image_size": (4, 4)}, r"image_size: the dataset has \(6, 8\), this writer has \(4, 4\)"),
        ({"tasks": {TASK: 5}}, "task 'open_drawer' variations: the dataset has 3"),
    ],
)
def test_an_incompatible_reopen_is_refused(tmp_path: Path, changes: dict, match: str) -> None:
    _writer(tmp_path)
    with pytest.raises(DatasetError, match=f"dataset.json: cannot resume writing: {match}"):
        _writer(tmp_path, **changes)


def test_a_reopen_may_add_tasks(tmp_path: Path) -> None:
    _writer(tmp_path)
    _writer(tmp_path, tasks={"stack_blocks": 2})
    assert Dataset(tmp_path).tasks == {TASK: 3, "stack_blocks": 2}


def test_a_foreign_directory_is_not_taken_over(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match=r"not a dataset .* not empty"):
        _writer(tmp_path)


def test_the_writer_refuses_nan_depth_and_leaves_nothing(tmp_path: Path) -> None:
    episode = _episode(FOUR)
    episode["frames"][3].cameras["wrist"].depth[1, 1] = np.nan  # changed after validation
    writer = _writer(tmp_path)
    with pytest.raises(
        DatasetError, match=r"000000: frame 3: camera 'wrist': 1 depth pixels are NaN"
    ):
        writer.write_episode(TASK, 0, **episode)
    assert not (tmp_path / "episodes" / TASK).exists()


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"keyframe_indices": [2, 4, 7]}, r"keyframe index out of range \[0, 7\)"),
        ({"keyframe_indices": [4, 2, 6]}, "keyframe indices must increase"),
        ({"keyframe_indices": [2, 4]}, "2 keyframe indices but 3 actions"),
        ({"source": "lab"}, "source must be one of"),
        ({"variation": 3}, r"variation must be an integer in \[0, 3\)"),
        ({"extra": {"bad": np.float32(1)}}, "not JSON-serialisable"),
    ],
)
def test_the_writer_names_bad_episode_arguments(tmp_path: Path, changes: dict, match: str) -> None:
    with pytest.raises(DatasetError, match=match):
        _writer(tmp_path).write_episode(TASK, 0, **{**_episode(FOUR), **changes})


def test_the_writer_refuses_an_unknown_camera(tmp_path: Path) -> None:
    episode = _episode(["front", "ghost"])
    with pytest.raises(DatasetError, match=r"frame 0: unknown cameras \['ghost'\]"):
        _writer(tmp_path, ["front"]).write_episode(TASK, 0, **episode)


# Corruptions: each edits a written 4-camera episode and names the file the error must cite.


def _edit_arrays(path: Path, edit: Callable[[dict], None]) -> None:
    arrays = dict(load(path.read_bytes()))
    edit(arrays)
    path.write_bytes(save(arrays))


def _edit_json(path: Path, edit: Callable[[dict], None]) -> None:
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def _nan_depth(a: dict) -> None:
    depth = a["depth/left_shoulder"].copy()
    depth[2, 0, 0] = np.nan
    a["depth/left_shoulder"] = depth


def _flag_half(a: dict) -> None:
    actions = a["keyframe_actions"].copy()
    actions[1, 7] = 0.5
    a["keyframe_actions"] = actions


def _sheared(a: dict) -> None:
    extrinsics = a["extrinsics/front"].copy()
    extrinsics[0, 0, 1] += 0.5
    a["extrinsics/front"] = extrinsics


ARRAYS, EPISODE, DATASET = "arrays.safetensors", "episode.json", "dataset.json"
CORRUPTIONS: dict[str, tuple[str, Callable[[Path], None], str]] = {
    "missing arrays file": (ARRAYS, lambda p: p.unlink(), "missing file"),
    "truncated arrays": (
        ARRAYS,
        lambda p: p.write_bytes(p.read_bytes()[:-100]),
        "not a valid safetensors file",
    ),
    "garbage arrays": (ARRAYS, lambda p: p.write_bytes(b"garbage" * 10), "not a valid safetensors"),
    "missing array": (
        ARRAYS,
        lambda p: _edit_arrays(p, lambda a: a.pop("gripper_pose")),
        r"missing arrays \['gripper_pose'\]",
    ),
    "wrong dtype": (
        ARRAYS,
        lambda p: _edit_arrays(p, lambda a: a.update({"rgb/wrist": a["rgb/wrist"].astype(float)})),
        "array 'rgb/wrist' must be uint8 .* got float64",
    ),
    "wrong shape": (
        ARRAYS,
        lambda p: _edit_arrays(p, lambda a: a.update({"gripper_pose": a["gripper_pose"][:, :6]})),
        r"array 'gripper_pose' axis 1 must be 7",
    ),
    "frame counts differ": (
        ARRAYS,
        lambda p: _edit_arrays(p, lambda a: a.update({"depth/front": a["depth/front"][:-1]})),
        "array 'depth/front' has F = 6 .* but timestamps has F = 7",
    ),
    "nan depth": (
        ARRAYS,
        lambda p: _edit_arrays(p, _nan_depth),
        "frame 2 camera 'left_shoulder': .* 1 depth pixels are NaN",
    ),
    "keyframe out of range": (
        ARRAYS,
        lambda p: _edit_arrays(
            p, lambda a: a.update({"keyframe_indices": np.array([2, 4, 7], np.int64)})
        ),
        r"keyframe index out of range \[0, 7\)",
    ),
    "unknown camera array": (
        ARRAYS,
        lambda p: _edit_arrays(p, lambda a: a.update({"rgb/ghost": a["rgb/front"]})),
        "array 'rgb/ghost' is for unknown camera 'ghost'",
    ),
    "action flag": (
        ARRAYS,
        lambda p: _edit_arrays(p, _flag_half),
        r"keyframe_actions row 1: .* must be 0 or 1, got 0.5",
    ),
    "non-rigid extrinsics": (
        ARRAYS,
        lambda p: _edit_arrays(p, _sheared),
        "frame 0 camera 'front': .* extrinsics must be a rigid",
    ),
    "invalid episode json": (EPISODE, lambda p: p.write_text("{not json"), "invalid JSON"),
    "missing episode field": (
        EPISODE,
        lambda p: _edit_json(p, lambda d: d.pop("seed")),
        "missing field 'seed'",
    ),
    "unknown camera in episode": (
        EPISODE,
        lambda p: _edit_json(p, lambda d: d["cameras"].append("ghost")),
        r"unknown: \['ghost'\]",
    ),
    "num_frames disagrees": (
        EPISODE,
        lambda p: _edit_json(p, lambda d: d.update({"num_frames": 9})),
        "holds 7 frames but episode.json says num_frames = 9",
    ),
}


@pytest.mark.parametrize("case", list(CORRUPTIONS))
def test_a_corrupt_episode_is_named(tmp_path: Path, case: str) -> None:
    _writer(tmp_path).write_episode(TASK, 0, **_episode(FOUR))
    file_name, corrupt, match = CORRUPTIONS[case]
    episode_dir = tmp_path / "episodes" / TASK / "000000"
    corrupt(episode_dir / file_name)
    if (episode_dir / file_name).exists():
        # Digests recorded again for the corrupted file, so that the reader's own checks are
        # what is tested here, not the digest check, which would catch every case first.
        (episode_dir / MANIFEST_FILE).unlink()
        write_manifest(episode_dir, [ARRAYS, EPISODE])
    with pytest.raises(DatasetError, match=match) as error:
        Dataset(tmp_path).load_episode(TASK, 0)
    assert str(episode_dir) in str(error.value)


@pytest.mark.parametrize(
    ("corrupt", "match"),
    [
        (lambda p: p.unlink(), "dataset.json: missing file"),
        (lambda p: p.write_text("[1, 2"), "dataset.json: invalid JSON"),
        (
            lambda p: _edit_json(p, lambda d: d.update({"format_version": 99})),
            r"format version 99 is not supported; this reader reads versions \[1, 2\]",
        ),
        (
            lambda p: _edit_json(p, lambda d: d.update({"image_size": [6]})),
            r"image_size must be \(H, W\)",
        ),
        (lambda p: _edit_json(p, lambda d: d.pop("cameras")), r"missing fields \['cameras'\]"),
    ],
)
def test_a_corrupt_dataset_json_is_named(
    tmp_path: Path, corrupt: Callable[[Path], None], match: str
) -> None:
    _writer(tmp_path)
    corrupt(tmp_path / DATASET)
    with pytest.raises(DatasetError, match=match):
        Dataset(tmp_path)


def test_an_unknown_version_is_refused_on_reopen_too(tmp_path: Path) -> None:
    _writer(tmp_path)
    _edit_json(tmp_path / DATASET, lambda d: d.update({"format_version": 99}))
    with pytest.raises(DatasetError, match=r"format version 99 .* versions \[1, 2\]"):
        _writer(tmp_path)


def test_a_version_1_dataset_is_read_with_a_warning_and_not_appended_to(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Version 1 (before the manifests): readable, unverified and said so; not resumable."""
    written = _episode(["front"], seed=4)
    _writer(tmp_path, ["front"]).write_episode(TASK, 0, **written)
    episode_dir = tmp_path / "episodes" / TASK / "000000"
    (episode_dir / MANIFEST_FILE).unlink()
    _edit_json(episode_dir / EPISODE, lambda d: d.update({"format_version": 1}))
    _edit_json(tmp_path / DATASET, lambda d: d.update({"format_version": 1}))
    assert FORMAT_VERSION == 2
    dataset = Dataset(tmp_path)
    assert "format version 1 records no file digests" in caplog.text
    assert dataset.format_version == 1
    assert dataset.load_episode(TASK, 0).seed == 4
    with pytest.raises(DatasetError, match="format version 1, this writer writes version 2"):
        _writer(tmp_path, ["front"])


def test_an_episode_without_its_json_is_listed_and_named(tmp_path: Path) -> None:
    writer = _writer(tmp_path)
    writer.write_episode(TASK, 0, **_episode(FOUR))
    writer.write_episode(TASK, 1, **_episode(FOUR, seed=1))
    os.remove(tmp_path / "episodes" / TASK / "000001" / EPISODE)
    assert Dataset(tmp_path).episodes(TASK) == [(TASK, 0), (TASK, 1)]
    assert writer.has_episode(TASK, 1)  # never re-recorded behind the user's back
    with pytest.raises(DatasetError, match=r"000001/episode\.json: missing file"):
        Dataset(tmp_path).load_episode(TASK, 1)
    with pytest.raises(DatasetError, match="unknown task 'nope'"):
        Dataset(tmp_path).episodes("nope")


@pytest.mark.parametrize("failing", [1, 2, 3], ids=["commit", "old aside", "new in"])
def test_a_failed_overwrite_keeps_the_old_episode(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, failing: int
) -> None:
    writer = _writer(tmp_path)
    writer.write_episode(TASK, 0, **_episode(FOUR, seed=1))
    real_rename = os.rename
    calls = []

    def rename_then_fail(src: os.PathLike[str], dst: os.PathLike[str]) -> None:
        calls.append(dst)
        if len(calls) == failing:  # an error, not a crash: the replace is rolled back
            raise OSError("disk full")
        real_rename(src, dst)

    monkeypatch.setattr(os, "rename", rename_then_fail)
    with pytest.raises(OSError, match="disk full"):
        writer.write_episode(TASK, 0, **_episode(FOUR, seed=2), overwrite=True)
    monkeypatch.undo()
    assert Dataset(tmp_path).load_episode(TASK, 0).seed == 1
    assert sorted(p.name for p in (tmp_path / "episodes" / TASK).iterdir()) == ["000000"]


def test_scene_bounds_must_be_ordered(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="each min < max"):
        _writer(tmp_path, scene_bounds=(1.0, 0.0, 0.0, 0.0, 1.0, 1.0))
