"""LeRobot's own reader loads what ``rvaf export lerobot`` writes (runs in interop/lerobot's
environment: ``uv run --project interop/lerobot pytest tests/lerobot_env``; skipped elsewhere).

``lerobot-dataset`` 0.4.4 (module ``ledataset``) is LeRobot's reader. Its video decoders cannot
run here: torchcodec needs FFmpeg's shared libraries (4–9) on the system, and its "pyav"
backend calls ``torchvision.io.VideoReader``, which torchvision 0.24 removed (torch 2.15 pairs
with torchvision 0.29). So ``LeRobotDataset.__getitem__`` runs whole with one function swapped:
``decode_video_frames`` is replaced by a PyAV decoder (PyAV is LeRobot's video library) that
does what LeRobot's does (frames nearest the query timestamps, within ``tolerance_s``, float
(N, 3, H, W) in [0, 1]). LeRobot still computes the query timestamps, shifts them by the
episode's ``from_timestamp`` and picks the file from its metadata.
"""

from __future__ import annotations

import importlib
import importlib.util
from pathlib import Path

import numpy as np
import pytest

if importlib.util.find_spec("ledataset") is None:
    pytest.skip(
        "LeRobot's reader runs in its own environment (interop/lerobot)", allow_module_level=True
    )

from recorded_datasets import write_recording

from rvaf_core.dataset import Dataset
from rvaf_robot.lerobot_format import export_lerobot

REPO_ID = "rvaf/recording"
FPS = 20


@pytest.fixture(scope="module")
def lerobot(tmp_path_factory: pytest.TempPathFactory):
    """LeRobot's dataset module, imported with Hugging Face's caches in a temporary directory
    and the hub offline (``datasets`` reads these variables when it is imported)."""
    home = tmp_path_factory.mktemp("hf")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("HF_HOME", str(home))
        patch.setenv("HF_DATASETS_CACHE", str(home / "datasets"))
        patch.setenv("HF_LEROBOT_HOME", str(home / "lerobot"))
        patch.setenv("HF_HUB_OFFLINE", "1")
        yield importlib.import_module("ledataset.datasets.lerobot_dataset")


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("export")
    dataset = write_recording(root / "dataset", episodes=2, frames=24)
    export_lerobot(dataset, root / "lerobot", fps=FPS)
    return dataset, root / "lerobot"


def _decode_with_pyav(video_path, timestamps, tolerance_s, backend=None):
    """LeRobot's ``decode_video_frames`` contract, with PyAV."""
    import av
    import torch

    with av.open(str(video_path)) as container:
        stream = container.streams.video[0]
        decoded = [
            (float(frame.pts * stream.time_base), frame.to_ndarray(format="rgb24"))
            for frame in container.decode(stream)
        ]
    times = np.array([t for t, _ in decoded])
    chosen = []
    for query in timestamps:
        nearest = int(np.argmin(np.abs(times - query)))
        assert abs(times[nearest] - query) < tolerance_s, (query, times[nearest], video_path)
        chosen.append(decoded[nearest][1])
    frames = torch.from_numpy(np.stack(chosen)).permute(0, 3, 1, 2)  # (N, 3, H, W)
    return frames.float() / 255


def _episodes(dataset: Path) -> list:
    """Our episodes in the export's order (LeRobot's episode_index)."""
    source = Dataset(dataset)
    return [source.load_episode(t, i) for t, i in source.episodes()]


def _ours(dataset: Path) -> list:
    """Our frames in the export's order: (episode, frame) per LeRobot index."""
    return [(e, f) for e in _episodes(dataset) for f in range(len(e.frames))]


def test_lerobot_reads_the_metadata(lerobot, exported) -> None:
    dataset, root = exported
    meta = lerobot.LeRobotDatasetMetadata(REPO_ID, root=root)
    frames = _ours(dataset)
    assert (meta.total_episodes, meta.total_frames, meta.fps) == (2, len(frames), FPS)
    assert meta.video_keys == ["observation.images.front", "observation.images.wrist"]
    assert list(meta.tasks.index) == ["stack the cups", "wipe the table"]
    assert meta.get_task_index("wipe the table") == 1
    assert [int(e["length"]) for e in meta.episodes] == [24, 24]
    assert meta.episodes[1]["dataset_from_index"] == 24
    assert str(meta.get_video_file_path(1, "observation.images.front")) == (
        "videos/observation.images.front/chunk-000/file-000.mp4"
    )
    assert meta.stats["observation.state"]["mean"].shape == (7,)
    assert meta.stats["observation.images.front"]["mean"].shape == (3, 1, 1)


def test_lerobot_items_hold_our_values(lerobot, exported, monkeypatch) -> None:
    dataset, root = exported
    monkeypatch.setattr(lerobot, "decode_video_frames", _decode_with_pyav)
    data = lerobot.LeRobotDataset(REPO_ID, root=root, video_backend="pyav")
    frames = _ours(dataset)
    assert len(data) == len(frames)
    assert data.num_episodes == 2
    for index, (episode, f) in enumerate(frames):
        item = data[index]  # LeRobot's __getitem__: its parquet rows, its video queries
        observation = episode.frames[f]
        assert item["task"] == episode.instruction
        assert int(item["frame_index"]) == f
        assert float(item["timestamp"]) == pytest.approx(f / FPS)
        assert bool(item["keyframe.flag"]) == (f in episode.keyframe_indices)
        state = [*observation.joint_positions, observation.gripper_opening]
        # LeRobot's transform (hf_transform_to_torch) turns float64 values into float32.
        np.testing.assert_allclose(item["observation.state"].numpy(), state, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(
            item["observation.ee_pose"].numpy(), observation.gripper_pose, rtol=1e-6, atol=1e-7
        )
        later = [k for k, i in enumerate(episode.keyframe_indices) if i > f]
        target = episode.keyframe_actions[later[0] if later else -1].to_vector()
        np.testing.assert_allclose(item["action"].numpy(), target, rtol=1e-6, atol=1e-7)
        for camera, view in observation.cameras.items():
            np.testing.assert_array_equal(item[f"observation.depth.{camera}"].numpy(), view.depth)
            np.testing.assert_allclose(
                item[f"observation.intrinsics.{camera}"].numpy(), view.camera.intrinsics, rtol=1e-6
            )
            np.testing.assert_allclose(
                item[f"observation.extrinsics.{camera}"].numpy(),
                view.camera.extrinsics,
                rtol=1e-6,
                atol=1e-7,
            )
            rgb = item[f"observation.images.{camera}"]  # (3, H, W) float in [0, 1]
            np.testing.assert_array_equal(
                (rgb.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8), view.rgb
            )


def test_the_video_lerobots_metadata_names_holds_our_frames_at_its_timestamps(
    lerobot, exported
) -> None:
    """The brief's check, without LeRobot's __getitem__: the file LeRobot's metadata names,
    decoded with PyAV at from_timestamp + timestamp."""
    import av

    dataset, root = exported
    meta = lerobot.LeRobotDatasetMetadata(REPO_ID, root=root)
    episodes = _episodes(dataset)
    for key in meta.video_keys:
        camera = key.removeprefix("observation.images.")
        for e, episode in enumerate(episodes):
            start = float(meta.episodes[e][f"videos/{key}/from_timestamp"])
            path = root / meta.get_video_file_path(e, key)
            with av.open(str(path)) as container:
                stream = container.streams.video[0]
                decoded = {
                    round(float(frame.pts * stream.time_base) * FPS): frame.to_ndarray(
                        format="rgb24"
                    )
                    for frame in container.decode(stream)
                }
            for f, observation in enumerate(episode.frames):
                query = start + f / FPS
                np.testing.assert_array_equal(
                    decoded[round(query * FPS)], observation.cameras[camera].rgb
                )
