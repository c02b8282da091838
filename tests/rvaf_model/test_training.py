"""Training: the loss falls and the model fits a tiny dataset; resume is exact; DDP on two CPU
processes matches one process on the same global batch."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from rvaf_core.dataset import Dataset, DatasetError
from rvaf_model.config import RVAFConfig, tiny
from rvaf_model.policy import RVAFPolicy
from rvaf_model.training.loop import TrainOptions, train

NO_AUGMENTATION = {"translation_noise": 0.0, "yaw_noise_degrees": 0.0}


def _fit_config() -> RVAFConfig:
    return dataclasses.replace(
        tiny(),
        grid_resolution=32,
        learning_rate=2e-3,
        warmup_steps=10,
        batch_size=4,
        **NO_AUGMENTATION,
    )


@pytest.mark.slow
def test_overfits_a_tiny_dataset(tmp_path: Path, synthetic_dataset: Path) -> None:
    config = _fit_config()
    result = train(
        config,
        TrainOptions(
            data=synthetic_dataset, out=tmp_path, steps=250, save_every=250, progress=False
        ),
    )
    rows = (tmp_path / "metrics.csv").read_text().splitlines()[1:]
    losses = [float(r.split(",")[1 + sorted(result.final_metrics).index("loss")]) for r in rows]
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:10])
    assert (tmp_path / "loss_curve.png").stat().st_size > 1000

    policy = RVAFPolicy.from_checkpoint(tmp_path / "checkpoint")
    dataset = Dataset(synthetic_dataset)
    errors = []
    for task, index in dataset.episodes():
        episode = dataset.load_episode(task, index)
        for observation, action in episode.samples():
            policy.reset()
            predicted = policy.predict(observation, episode.instruction)
            errors.append(np.linalg.norm(predicted.position - action.position))
            assert predicted.gripper_open == action.gripper_open
    assert max(errors) < 0.02, f"position errors (m): {np.round(errors, 4)}"


def test_an_empty_dataset_is_refused_before_training(tmp_path: Path) -> None:
    from rvaf_core.dataset import DatasetWriter

    DatasetWriter(
        tmp_path / "empty",
        creator="t",
        cameras=["a"],
        image_size=(8, 8),
        scene_bounds=tiny().scene_bounds,
        tasks={"x": 1},
        config={},
    )
    with pytest.raises(DatasetError, match="no complete episode"):
        train(
            tiny(),
            TrainOptions(data=tmp_path / "empty", out=tmp_path / "run", steps=1, progress=False),
        )


def _weights(run: Path) -> dict[str, torch.Tensor]:
    return load_file(run / "checkpoint" / "model.safetensors")


def test_resume_gives_the_same_weights_as_an_uninterrupted_run(
    tmp_path: Path, synthetic_dataset: Path
) -> None:
    config = dataclasses.replace(tiny(), batch_size=2)
    train(
        config,
        TrainOptions(
            data=synthetic_dataset, out=tmp_path / "straight", steps=6, save_every=6, progress=False
        ),
    )
    train(
        config,
        TrainOptions(
            data=synthetic_dataset,
            out=tmp_path / "resumed",
            steps=6,
            save_every=100,
            stop_at=3,
            progress=False,
        ),
    )
    state = json.loads((tmp_path / "resumed" / "checkpoint" / "training.json").read_text())
    assert state["step"] == 3
    train(
        config,
        TrainOptions(
            data=synthetic_dataset, out=tmp_path / "resumed", steps=6, save_every=6, progress=False
        ),
    )
    straight, resumed = _weights(tmp_path / "straight"), _weights(tmp_path / "resumed")
    # Equal to float32 rounding: CPU kernels may sum in a different order from run to run.
    for name in straight:
        torch.testing.assert_close(resumed[name], straight[name], atol=1e-6, rtol=0, msg=name)


DDP_SCRIPT = """
import dataclasses, sys
from pathlib import Path
from rvaf_model.config import tiny
from rvaf_model.training.loop import TrainOptions, train
config = dataclasses.replace(tiny(), batch_size=int(sys.argv[3]), stage2_location_noise=0.0,
                             rotation_jitter_bins=0)
train(config, TrainOptions(data=Path(sys.argv[1]), out=Path(sys.argv[2]), steps=2,
                           save_every=2, progress=False))
"""


@pytest.mark.slow
def test_two_ddp_processes_match_one_process(tmp_path: Path, synthetic_dataset: Path) -> None:
    script = tmp_path / "run.py"
    script.write_text(DDP_SCRIPT)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    subprocess.run(
        [sys.executable, str(script), str(synthetic_dataset), str(tmp_path / "one"), "4"],
        check=True,
        env=env,
        capture_output=True,
    )
    torchrun = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc-per-node",
        "2",
    ]
    result = subprocess.run(
        [*torchrun, str(script), str(synthetic_dataset), str(tmp_path / "two"), "2"],
        env=env,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    one, two = _weights(tmp_path / "one"), _weights(tmp_path / "two")
    for name in one:
        torch.testing.assert_close(two[name], one[name], atol=1e-5, rtol=1e-4, msg=name)


def test_global_batches_balance_tasks_and_depend_on_seed_and_step_only() -> None:
    from rvaf_model.training.loop import global_batch_indices

    tasks = ["many"] * 90 + ["few"] * 10
    first = global_batch_indices(0, 5, tasks, 400)
    np.testing.assert_array_equal(first, global_batch_indices(0, 5, tasks, 400))
    assert not np.array_equal(first, global_batch_indices(0, 6, tasks, 400))
    share_few = np.mean([tasks[i] == "few" for i in first])
    assert 0.4 < share_few < 0.6  # tasks drawn uniformly, not samples


def test_first_keyframe_weight_draws_first_keyframes_that_much_more_often() -> None:
    from rvaf_model.training.loop import global_batch_indices

    # Two tasks; in each, one sample of five is toward a first keyframe.
    tasks = ["a"] * 50 + ["b"] * 50
    first = np.array([i % 5 == 0 for i in range(100)])
    weights = np.where(first, 4.0, 1.0)
    drawn = global_batch_indices(0, 3, tasks, 20_000, weights)
    share_first = first[drawn].mean()
    assert abs(share_first - 4 / (4 + 4)) < 0.02  # 10 first × 4 against 40 others × 1
    share_a = np.mean([tasks[i] == "a" for i in drawn])
    assert abs(share_a - 0.5) < 0.02  # the task stays uniform
    uniform = global_batch_indices(0, 3, tasks, 20_000, np.ones(100))
    assert abs(first[uniform].mean() - 0.2) < 0.02
    # A weighted batch depends on (seed, step) only, as the uniform one: a resumed run draws
    # the batches the uninterrupted run would have.
    np.testing.assert_array_equal(drawn, global_batch_indices(0, 3, tasks, 20_000, weights))
    assert not np.array_equal(drawn[:50], global_batch_indices(0, 4, tasks, 50, weights))


def test_first_keyframe_weight_is_validated() -> None:
    with pytest.raises(ValueError, match="first_keyframe_weight"):
        dataclasses.replace(tiny(), first_keyframe_weight=0.5)
    with pytest.raises(ValueError, match="first_keyframe_weight"):
        dataclasses.replace(tiny(), first_keyframe_weight=float("nan"))


def test_between_keyframe_samples_add_the_stored_frames_toward_the_next_keyframe(
    tmp_path: Path,
) -> None:
    from rvaf_core.types import KeyframeAction
    from rvaf_model.training.data import STEP_SCALE, load_samples

    from .conftest import BOUNDS, synthetic_observation, synthetic_writer

    writer = synthetic_writer(tmp_path / "data", variations=1)
    boxes = [np.array([0.3 + 0.05 * i, 0.0]) for i in range(5)]
    frames = [synthetic_observation(xy, (220, 30, 30)) for xy in boxes]
    up = np.array([0.0, 0.0, 0.0, 1.0])
    actions = [
        KeyframeAction(np.array([0.4, 0.1, 0.2]), up, gripper_open=True, ignore_collisions=False),
        KeyframeAction(np.array([0.6, -0.1, 0.3]), up, gripper_open=False, ignore_collisions=False),
    ]
    # frames: 0, 1 (between, toward keyframe 0), 2 = keyframe 0, 3 (between), 4 = keyframe 1
    writer.write_episode(
        "reach_box",
        0,
        instruction="reach the red box",
        variation=0,
        seed=0,
        source="sim",
        success=True,
        frames=frames,
        keyframe_indices=[2, 4],
        keyframe_actions=actions,
    )
    plain_config = dataclasses.replace(tiny(), scene_bounds=BOUNDS)
    plain = load_samples(tmp_path / "data", plain_config, progress=False)
    config = dataclasses.replace(plain_config, between_keyframe_samples=True)
    both = load_samples(tmp_path / "data", config, progress=False)
    assert len(plain) == 2
    assert len(both) == 4
    for kept, again in zip(plain, both[:2], strict=True):  # the keyframe pairs come first
        np.testing.assert_array_equal(kept.target_position, again.target_position)
    extra = both[2:]
    # each between frame targets the next keyframe, with that keyframe's sample's step
    np.testing.assert_array_equal(extra[0].target_position, plain[0].target_position)
    np.testing.assert_array_equal(extra[1].target_position, plain[1].target_position)
    assert [s.gripper_open for s in extra] == [1, 0]
    assert [float(s.proprio[1]) * STEP_SCALE for s in extra] == pytest.approx([0.0, 1.0])
    # the between frames' own clouds: the box was elsewhere there than at the keyframe frames
    assert not np.array_equal(extra[0].points, plain[0].points)
    # toward the first keyframe: keyframe 0's pair and the between frame before it
    assert [s.toward_first_keyframe for s in both] == [True, False, True, False]
    from rvaf_model.training.loop import sample_weights

    assert sample_weights(both, config) is None  # weight 1: the uniform draw
    weighted = dataclasses.replace(config, first_keyframe_weight=3.0)
    np.testing.assert_array_equal(sample_weights(both, weighted), [3.0, 1.0, 3.0, 1.0])


def test_samples_keep_uint8_colours_and_batch_them_as_the_policy_sees_a_cloud(
    synthetic_dataset: Path,
) -> None:
    """Training samples hold the cameras' uint8 colours (a quarter of float32's memory); the
    batch turns them into the [0, 1] floats that ``observation_cloud``, the policy's path,
    gives for the same observation and draw, bit for bit."""
    from rvaf_model.geometry.point_cloud import pad_point_clouds
    from rvaf_model.training.data import collate, load_samples, observation_cloud

    from .conftest import BOUNDS

    config = dataclasses.replace(tiny(), scene_bounds=BOUNDS, max_points=1500)
    samples = load_samples(synthetic_dataset, config, progress=False)
    assert all(s.colours.dtype == np.uint8 for s in samples)
    dataset = Dataset(synthetic_dataset)
    task, index = dataset.episodes()[0]
    first_observation = next(iter(dataset.load_episode(task, index).samples()))[0]
    points, colours = observation_cloud(first_observation, config, np.random.default_rng(0))
    np.testing.assert_array_equal(samples[0].points, points)
    expected = pad_point_clouds([(points, colours)])[1]
    from rvaf_model.encoders.text_encoder import make_text_encoder

    encoder = make_text_encoder(config.text_encoder, max_tokens=config.text_tokens)
    batch = collate(samples[:1], encoder, lambda q: np.zeros(3, np.int64))
    assert batch.colours.dtype == torch.float32
    torch.testing.assert_close(batch.colours, expected, rtol=0, atol=0)
    assert float(batch.colours.max()) <= 1.0
