"""`collect` writes a dataset that reads back, resumes after a kill, and is deterministic."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rvaf_core.dataset import Dataset, DatasetError
from rvaf_core.seeds import TRAIN_SEEDS
from rvaf_sim.collect import CollectConfig, collect

TASKS = ("reach_target", "pick_and_lift")


def _actions(dataset: Dataset, task: str, index: int) -> np.ndarray:
    episode = dataset.load_episode(task, index)
    return np.array([a.to_vector() for a in episode.keyframe_actions])


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("collect") / "dataset"
    report = collect(CollectConfig(tasks=TASKS, episodes=2, out=out, video=True), progress=False)
    assert len(report.written) == 4
    assert not report.failed
    return out


def test_dataset_reads_back_with_every_camera_and_target(small_dataset: Path) -> None:
    dataset = Dataset(small_dataset)
    assert sorted(dataset.episodes()) == sorted((t, i) for t in TASKS for i in range(2))
    assert dataset.cameras == ("front", "left_shoulder", "right_shoulder", "wrist")
    for task, index in dataset.episodes():
        episode = dataset.load_episode(task, index)
        assert episode.success
        assert episode.source == "sim"
        assert episode.seed in TRAIN_SEEDS
        assert len(episode.keyframe_actions) >= 1
        for observation, action in episode.samples():
            assert set(observation.cameras) == set(dataset.cameras)
            assert observation.cameras["front"].segmentation is not None
            assert np.isfinite(action.to_vector()).all()
        assert (small_dataset / "videos" / task / f"{index:06d}.mp4").stat().st_size > 1000


def test_pick_and_lift_keyframes_follow_the_expert(small_dataset: Path) -> None:
    """Above the block (open), down (open), close, lift: the heuristic finds the expert's moves."""
    episode = Dataset(small_dataset).load_episode("pick_and_lift", 0)
    grippers = [a.gripper_open for a in episode.keyframe_actions]
    assert grippers == [True, True, False, False]
    heights = [a.position[2] for a in episode.keyframe_actions]
    assert heights[1] < heights[0]
    assert heights[3] > heights[2] + 0.1


def test_rerun_adds_only_the_missing_episodes(small_dataset: Path) -> None:
    before = _actions(Dataset(small_dataset), "pick_and_lift", 1)
    report = collect(CollectConfig(tasks=TASKS, episodes=3, out=small_dataset), progress=False)
    assert report.skipped_existing == 4
    assert sorted((o.task, o.index) for o in report.written) == [
        ("pick_and_lift", 2),
        ("reach_target", 2),
    ]
    np.testing.assert_array_equal(_actions(Dataset(small_dataset), "pick_and_lift", 1), before)


@pytest.mark.slow
def test_a_killed_collect_loses_nothing_and_resumes(tmp_path: Path, small_dataset: Path) -> None:
    out = tmp_path / "killed"
    command = [
        sys.executable,
        "-m",
        "rvaf_cli",
        "collect",
        "--tasks",
        "pick_and_lift",
        "--episodes",
        "6",
        "--out",
        str(out),
    ]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    episodes = out / "episodes" / "pick_and_lift"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if episodes.exists() and len([p for p in episodes.iterdir() if p.name.isdigit()]) >= 2:
            break
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    finished = Dataset(out).episodes("pick_and_lift")
    assert 2 <= len(finished) < 6  # killed mid-run; whatever is listed is whole
    for task, index in finished:
        Dataset(out).load_episode(task, index)
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    dataset = Dataset(out)
    assert dataset.episodes("pick_and_lift") == [("pick_and_lift", i) for i in range(6)]
    assert not [p for p in episodes.iterdir() if not p.name.isdigit()]  # no leftovers listed
    # Deterministic: episode 0 here equals episode 0 of the other dataset (same seed).
    np.testing.assert_array_equal(
        _actions(dataset, "pick_and_lift", 0), _actions(Dataset(small_dataset), "pick_and_lift", 0)
    )


def test_a_corrupt_episode_is_a_clear_error(tmp_path: Path, small_dataset: Path) -> None:
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(small_dataset, copy)
    arrays = copy / "episodes" / "reach_target" / "000000" / "arrays.safetensors"
    arrays.write_bytes(arrays.read_bytes()[:100])
    with pytest.raises(DatasetError, match=r"arrays\.safetensors"):
        Dataset(copy).load_episode("reach_target", 0)
    meta = copy / "dataset.json"
    info = json.loads(meta.read_text())
    info["format_version"] = 99
    meta.write_text(json.dumps(info))
    with pytest.raises(DatasetError, match="99"):
        Dataset(copy)


def test_unknown_task_is_refused_before_anything_is_written(tmp_path: Path) -> None:
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "rvaf_cli",
            "collect",
            "--tasks",
            "no_such_task",
            "-n",
            "1",
            "--out",
            str(tmp_path / "x"),
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2
    assert "unknown task 'no_such_task'" in result.stderr
    assert not (tmp_path / "x").exists()
