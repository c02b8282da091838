"""Adversarial datasets (issue 16, points 6, 7 and 9): what the probe did to a collected
dataset, and what must happen instead of silence.

The reader must not follow a symlink out of the dataset, must refuse a device or FIFO without
reading it, must name an episode with a missing file instead of skipping it, and must notice a
bit flip in images, actions or metadata (the per-episode manifest of SHA-256 digests).
Training must refuse other scene bounds and targets outside them, and leave failed
demonstrations out, saying so. The episode writer must survive a crash at every step of its
directory replace. Everything starts from a copy of a real `rvaf collect` dataset
(``collected_dataset`` in conftest.py).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from rvaf_core.dataset import Dataset, DatasetError, DatasetWriter
from rvaf_model.config import tiny
from rvaf_model.geometry.point_cloud import cube_to_base
from rvaf_model.training.data import load_samples

TASK = "reach_target"


@pytest.fixture
def data(collected_dataset: Path, tmp_path: Path) -> Path:
    """A fresh copy of the collected dataset (symlinks kept as links)."""
    copy = tmp_path / "data"
    shutil.copytree(collected_dataset, copy, symlinks=True)
    return copy


def _episode_dir(data: Path, index: int = 0) -> Path:
    return data / "episodes" / TASK / f"{index:06d}"


def _tensor_span(path: Path, key: str) -> tuple[int, int]:
    """Byte range of tensor ``key`` inside a safetensors file (its own header format)."""
    raw = path.read_bytes()
    (length,) = struct.unpack("<Q", raw[:8])
    begin, end = json.loads(raw[8 : 8 + length])[key]["data_offsets"]
    return 8 + length + begin, 8 + length + end


def _flip_bit(path: Path, offset: int, bit: int = 0) -> None:
    raw = bytearray(path.read_bytes())
    raw[offset] ^= 1 << bit
    path.write_bytes(bytes(raw))


# ---------------------------------------------------------------- the reader speaks up


@pytest.mark.parametrize("what", ["a file", "an episode directory"])
def test_a_symlink_out_of_the_dataset_is_refused(data: Path, tmp_path: Path, what: str) -> None:
    outside = tmp_path / "elsewhere"
    if what == "a file":
        arrays = _episode_dir(data) / "arrays.safetensors"
        outside.mkdir()
        shutil.move(arrays, outside / arrays.name)
        arrays.symlink_to(outside / arrays.name)
    else:
        shutil.move(_episode_dir(data), outside)
        _episode_dir(data).symlink_to(outside, target_is_directory=True)
    assert (TASK, 0) in Dataset(data).episodes()
    with pytest.raises(DatasetError, match="outside") as error:
        Dataset(data).load_episode(TASK, 0)
    assert str(_episode_dir(data)) in str(error.value)


@pytest.mark.timeout(60)  # a reader that opens the FIFO would wait for a writer forever
@pytest.mark.parametrize("name", ["episode.json", "arrays.safetensors"])
def test_a_fifo_in_an_episode_is_refused_without_reading_it(data: Path, name: str) -> None:
    path = _episode_dir(data) / name
    path.unlink()
    os.mkfifo(path)
    assert Dataset(data).episodes() == [(TASK, 0), (TASK, 1)]  # listed, not skipped
    with pytest.raises(DatasetError, match=f"{name}: not a regular file"):
        Dataset(data).load_episode(TASK, 0)


def test_arrays_pointing_at_dev_zero_are_refused_without_reading_them(data: Path) -> None:
    arrays = _episode_dir(data) / "arrays.safetensors"
    arrays.unlink()
    arrays.symlink_to("/dev/zero")
    assert Dataset(data).episodes() == [(TASK, 0), (TASK, 1)]
    with pytest.raises(DatasetError, match="/dev/zero") as error:
        Dataset(data).load_episode(TASK, 0)
    assert str(arrays) in str(error.value)


@pytest.mark.parametrize("name", ["episode.json", "arrays.safetensors"])
def test_an_episode_with_a_missing_file_is_named_not_skipped(data: Path, name: str) -> None:
    (_episode_dir(data) / name).unlink()
    assert Dataset(data).episodes() == [(TASK, 0), (TASK, 1)]
    with pytest.raises(DatasetError, match=f"000000/{name}: missing file"):
        Dataset(data).load_episode(TASK, 0)
    # Training does not quietly go on with the episodes that are left.
    with pytest.raises(DatasetError, match=f"000000/{name}: missing file"):
        load_samples(data, tiny(), progress=False)


def _flip_rgb(episode_dir: Path) -> None:
    path = episode_dir / "arrays.safetensors"
    begin, end = _tensor_span(path, "rgb/front")
    _flip_bit(path, (begin + end) // 2, bit=3)  # one pixel's colour, one step of 8


def _flip_action(episode_dir: Path) -> None:
    path = episode_dir / "arrays.safetensors"
    begin, _ = _tensor_span(path, "keyframe_actions")
    _flip_bit(path, begin + 8, bit=0)  # the lowest mantissa bit of the target's y


def _flip_instruction(episode_dir: Path) -> None:
    path = episode_dir / "episode.json"
    text = path.read_bytes()
    offset = text.index(b'"instruction": "') + len(b'"instruction": "')
    _flip_bit(path, offset, bit=5)  # still valid JSON: an upper-case first letter


@pytest.mark.parametrize(
    "flip",
    [_flip_rgb, _flip_action, _flip_instruction],
    ids=["an image", "an action", "the instruction"],
)
def test_a_bit_flip_is_noticed(data: Path, flip) -> None:
    flip(_episode_dir(data))
    with pytest.raises(DatasetError, match=r"SHA-256 .* differs .* manifest\.json") as error:
        Dataset(data).load_episode(TASK, 0)
    assert str(_episode_dir(data)) in str(error.value)
    Dataset(data).load_episode(TASK, 1)  # the other episode is fine


@pytest.mark.parametrize(
    ("damage", "match"),
    [
        (lambda p: p.unlink(), "manifest.json: missing file"),
        (lambda p: p.write_text("{not json"), "manifest.json: not valid JSON"),
        (lambda p: p.write_text("[]"), "manifest.json: expected a JSON object"),
        (
            lambda p: p.write_text(p.read_text().replace('"size": ', '"size": 1')),
            "bytes, but manifest.json records",
        ),
    ],
    ids=["missing", "garbage", "a list", "wrong size"],
)
def test_a_damaged_manifest_is_named(data: Path, damage, match: str) -> None:
    damage(_episode_dir(data) / "manifest.json")
    with pytest.raises(DatasetError, match=match):
        Dataset(data).load_episode(TASK, 0)


# ------------------------------------------------------------- training data is checked


def test_a_model_cube_reaching_outside_the_recorded_one_is_refused(data: Path) -> None:
    info = json.loads((data / "dataset.json").read_text())
    info["scene_bounds"] = [-0.3, -0.5, 0.6, 0.7, 0.5, 1.6]
    (data / "dataset.json").write_text(json.dumps(info))
    with pytest.raises(DatasetError, match=r"reach outside the dataset's \[-0.3, -0.5, 0.6"):
        load_samples(data, tiny(), progress=False)


def test_a_model_cube_inside_the_recorded_one_crops_the_same_samples(data: Path) -> None:
    wide = load_samples(data, tiny(), progress=False)
    targets = np.array([s.target_position for s in wide])  # cube units of the recorded cube
    bounds = np.asarray(tiny().scene_bounds)
    metres = cube_to_base(targets.astype(np.float64), bounds)
    low, high = metres.min(0) - 0.05, metres.max(0) + 0.05
    side = float((high - low).max())
    centre = (low + high) / 2
    tight_bounds = (*(centre - side / 2), *(centre + side / 2))
    assert side < float(bounds[3] - bounds[0])  # a real crop
    tight = load_samples(
        data, dataclasses.replace(tiny(), scene_bounds=tight_bounds), progress=False
    )
    assert len(tight) == len(wide)
    again = cube_to_base(
        np.array([s.target_position for s in tight], dtype=np.float64), tight_bounds
    )
    np.testing.assert_allclose(again, metres, atol=1e-5)  # the same targets in the new cube
    assert all(np.abs(s.points).max() <= 1.0 for s in tight)  # the cloud cropped to it


def test_a_target_outside_the_scene_bounds_is_named(data: Path, rerecord_digests) -> None:
    from safetensors.numpy import load_file, save_file

    arrays_path = _episode_dir(data, 1) / "arrays.safetensors"
    arrays = load_file(arrays_path)
    actions = arrays["keyframe_actions"].copy()
    actions[0, 2] = 1.5  # z above the 0.95 m ceiling: an all-zero heatmap
    arrays["keyframe_actions"] = actions
    save_file(arrays, arrays_path)
    rerecord_digests(_episode_dir(data, 1))
    with pytest.raises(DatasetError, match="outside the scene bounds") as error:
        load_samples(data, tiny(), progress=False)
    assert f"{_episode_dir(data, 1)}: keyframe 0: target position" in str(error.value)


def test_failed_demonstrations_are_left_out_and_counted(
    data: Path, caplog: pytest.LogCaptureFixture, rerecord_digests
) -> None:
    meta_path = _episode_dir(data, 1) / "episode.json"
    meta = json.loads(meta_path.read_text())
    meta["success"] = False
    meta_path.write_text(json.dumps(meta))
    rerecord_digests(_episode_dir(data, 1))
    kept = Dataset(data).load_episode(TASK, 0)
    with caplog.at_level(logging.WARNING):
        samples = load_samples(data, tiny(), progress=False)
    assert len(samples) == len(kept.keyframe_actions)  # episode 1's are not there
    assert "left out 1 failed demonstrations" in caplog.text
    assert f"{TASK}/000001" in caplog.text
    everything = load_samples(data, tiny(), progress=False, include_failed=True)
    assert len(everything) == len(samples) + len(Dataset(data).load_episode(TASK, 1).samples())


# ------------------------------------------------------- the writer survives every crash


class Crash(BaseException):
    """A kill -9 at this point: no handler of the code under test runs."""


def _episode_arguments(data: Path, index: int, seed: int) -> dict:
    episode = Dataset(data).load_episode(TASK, index)
    return {
        "instruction": episode.instruction,
        "variation": episode.variation,
        "seed": seed,
        "source": episode.source,
        "success": episode.success,
        "frames": episode.frames,
        "keyframe_indices": list(episode.keyframe_indices),
        "keyframe_actions": episode.keyframe_actions,
    }


def _writer(root: Path, like: Path) -> DatasetWriter:
    info = Dataset(like).info
    return DatasetWriter(
        root,
        creator=info.creator,
        cameras=info.cameras,
        image_size=info.image_size,
        scene_bounds=info.scene_bounds,
        tasks=info.tasks,
        config=info.config,
    )


def _crash_on_rename(monkeypatch: pytest.MonkeyPatch, into: Path, aside: bool) -> None:
    """Crash at the rename that moves ``into`` aside (``aside``) or the one that moves a new
    directory into place at ``into``, whatever the writer calls its other entries."""
    real = os.rename

    def rename(src: os.PathLike[str], dst: os.PathLike[str]) -> None:
        if Path(src if aside else dst) == into:
            monkeypatch.setattr(os, "rename", real)  # once: recovery renames for real
            raise Crash(f"rename {src} -> {dst}")
        real(src, dst)

    monkeypatch.setattr(os, "rename", rename)


@pytest.mark.parametrize("aside", [True, False], ids=["old moved aside", "new moved in"])
def test_a_crash_while_replacing_an_episode_is_recovered(
    data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, aside: bool
) -> None:
    root = tmp_path / "written"
    writer = _writer(root, data)
    for index in range(2):
        writer.write_episode(TASK, index, **_episode_arguments(data, index, seed=index))
    final = root / "episodes" / TASK / "000000"
    _crash_on_rename(monkeypatch, final, aside)
    with pytest.raises(Crash):
        writer.write_episode(TASK, 0, **_episode_arguments(data, 0, seed=99), overwrite=True)
    monkeypatch.undo()

    _writer(root, data)  # the next writer (a resumed collect) completes the replace
    task_dir = root / "episodes" / TASK
    assert sorted(p.name for p in task_dir.iterdir()) == ["000000", "000001"]  # no litter
    assert Dataset(root).load_episode(TASK, 0).seed == 99  # committed before the crash
    assert Dataset(root).load_episode(TASK, 1).seed == 1


def test_a_crash_before_an_episode_is_in_place_is_completed_by_the_next_writer(
    data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = tmp_path / "written"
    writer = _writer(root, data)
    writer.write_episode(TASK, 0, **_episode_arguments(data, 0, seed=0))
    _crash_on_rename(monkeypatch, root / "episodes" / TASK / "000001", aside=False)
    with pytest.raises(Crash):
        writer.write_episode(TASK, 1, **_episode_arguments(data, 1, seed=1))
    monkeypatch.undo()
    assert Dataset(root).episodes() == [(TASK, 0)]  # not there yet for a reader

    resumed = _writer(root, data)
    assert resumed.episode_indices(TASK) == [0, 1]  # not recorded a second time
    assert sorted(p.name for p in (root / "episodes" / TASK).iterdir()) == ["000000", "000001"]
    episode = Dataset(root).load_episode(TASK, 1)
    written = _episode_arguments(data, 1, seed=1)
    np.testing.assert_array_equal(
        episode.frames[0].cameras["front"].rgb, written["frames"][0].cameras["front"].rgb
    )
