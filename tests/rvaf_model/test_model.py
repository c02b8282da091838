"""Shapes and a backward pass for every ablation switch; targets; checkpoint round trip."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from rvaf_core.geometry import euler_xyz_to_matrix, matrix_to_quat, quat_to_matrix
from rvaf_model.checkpoint.directory import load_config, load_weights, save_checkpoint
from rvaf_model.checkpoint.files import CheckpointError
from rvaf_model.config import paper, preset, quickstart, tiny, with_overrides
from rvaf_model.geometry.renderer import VirtualViewRenderer
from rvaf_model.network.batch import STEP_SCALE
from rvaf_model.network.heatmap_point import cube_grid, heatmap_scores
from rvaf_model.network.model import RVAFModel
from rvaf_model.network.targets import bins_to_quaternion, gaussian_heatmaps, quaternion_to_bins

TEXT_DIM = 24


ABLATIONS = {
    "full": {},
    "amp_no_cmrr": {"attention": "amp_no_cmrr"},
    "standard": {"attention": "standard"},
    "no_intra_inter": {"intra_then_inter": False},
    "no_coarse_to_fine": {"coarse_to_fine": False},
    "zoom_2": {"zoom": 2.0},
    "two_views": {"views": ("top", "front")},
    "five_views": {"views": ("top", "front", "right", "left", "back")},
    "deeper_wider": {"intra_depth": 2, "inter_depth": 2, "width": 64, "heads": 2},
    "head_sees_stage1": {"head_sees_stage1": True},
    "text_positions": {"text_positions": True},
    "step_embeddings": {"step_embeddings": 8},
    "head_sees_stage1_two_passes": {"head_sees_stage1": True, "stage2_passes": 2},
}


@pytest.mark.parametrize("name", sorted(ABLATIONS))
def test_every_ablation_runs_forward_backward_and_predict(name: str, random_batch) -> None:
    config = dataclasses.replace(tiny(), **ABLATIONS[name])
    torch.manual_seed(0)
    model = RVAFModel(config, TEXT_DIM)
    batch = random_batch(config)
    loss, metrics = model(batch)
    assert loss.ndim == 0
    assert torch.isfinite(loss)
    loss.backward()
    trainable = [p for p in model.parameters() if p.requires_grad]
    assert all(p.grad is not None for p in trainable), "a parameter got no gradient"
    assert ("translation_2" in metrics) == config.coarse_to_fine
    assert (metrics["cmrr"] > 0) == (config.attention == "amp")
    model.eval()
    prediction = model.predict(batch)
    assert prediction.position.shape == (2, 3)
    assert prediction.rotation_bins.shape == (2, 3)
    assert len(prediction.heatmaps) == (1 + config.stage2_passes if config.coarse_to_fine else 1)
    v, s = len(config.views), config.image_size
    assert prediction.heatmaps[0].shape == (2, v, s, s)


def test_rotation_weight_scales_only_the_rotation_term(random_batch) -> None:
    config = tiny()
    torch.manual_seed(0)
    model = RVAFModel(config, TEXT_DIM)
    batch = random_batch(config)
    torch.manual_seed(1)  # the same stage-2 noise and bin jitter in both passes
    _, plain = model(batch)
    model.config = dataclasses.replace(config, rotation_weight=3.0)  # the same weights
    torch.manual_seed(1)
    _, weighted = model(batch)
    assert weighted["rotation"] == pytest.approx(plain["rotation"])  # logged unweighted
    assert weighted["loss"] - plain["loss"] == pytest.approx(2.0 * plain["rotation"], rel=1e-5)
    with pytest.raises(ValueError, match="rotation_weight"):
        dataclasses.replace(config, rotation_weight=0.0)


@pytest.mark.parametrize("sees_stage1", [False, True])
def test_the_action_heads_read_stage_1_only_when_asked(sees_stage1: bool, random_batch) -> None:
    config = dataclasses.replace(tiny(), head_sees_stage1=sees_stage1)
    torch.manual_seed(0)
    model = RVAFModel(config, TEXT_DIM)
    batch = random_batch(config)
    model.zero_grad()
    features, pixels = [], []
    for index, stage in enumerate(model.stages):
        center = batch.target_position if index == 1 else None
        features.append(model._run_stage(stage, batch, center)[1])
        pixels.append(model._project(batch.target_position[:, None], center)[:, :, 0])
    logits = model.action_head(
        *model._head_inputs(features, pixels), model._instruction(batch), config.image_size
    )
    logits.rotation.sum().backward()
    stage1_grads = [p.grad for p in model.stages[0].parameters() if p.grad is not None]
    reached = any(float(g.abs().sum()) > 0 for g in stage1_grads)
    assert reached == sees_stage1


@pytest.mark.parametrize("positions", [False, True])
def test_word_order_matters_only_with_text_positions(positions: bool, random_batch) -> None:
    """Without text positions attention sees the instruction's tokens as a set (the encoder's
    context is all that orders them); with them, reordering the tokens changes the answer."""
    config = dataclasses.replace(tiny(), text_positions=positions)
    torch.manual_seed(0)
    model = RVAFModel(config, TEXT_DIM).eval()
    batch = random_batch(config, b=1)
    reordered = dataclasses.replace(batch, text=batch.text.flip(1))  # all 5 tokens are real
    a, b = (model._run_stage(model.stages[0], x, None)[0] for x in (batch, reordered))
    assert torch.allclose(a, b, rtol=0, atol=1e-5) != positions  # heatmap logits


def test_step_indices_read_back_the_step_the_proprioception_was_made_from() -> None:
    from types import SimpleNamespace

    from rvaf_model.network.batch import step_indices
    from rvaf_model.training.data import proprioception

    observation = SimpleNamespace(gripper_opening=0.04)  # all that proprioception reads
    proprio = torch.as_tensor(np.stack([proprioception(observation, s) for s in range(300)]))
    assert step_indices(proprio).tolist() == list(range(300))


@pytest.mark.parametrize("rows", [0, 4])
def test_the_step_embedding_tells_apart_steps_that_share_a_row_only_past_the_table(
    rows: int, random_batch
) -> None:
    """With a table of 4 rows, steps 1 and 2 get different rows and steps 5 and 6 share the
    last; the scalar step still moves both. Compared on the stage's heatmap logits with the
    scalar step's weights zeroed, so that only the table can make the difference."""
    config = dataclasses.replace(tiny(), step_embeddings=rows)
    torch.manual_seed(0)
    model = RVAFModel(config, TEXT_DIM).eval()
    stage = model.stages[0]
    with torch.no_grad():
        stage.proprio.weight[:, 1] = 0.0  # the scalar step's column
        if rows:
            stage.step_embedding.weight.normal_(std=0.5)
    batch = random_batch(config, b=1)

    def logits(step: int) -> torch.Tensor:
        proprio = batch.proprio.clone()
        proprio[:, 1] = step / STEP_SCALE
        return model._run_stage(stage, dataclasses.replace(batch, proprio=proprio), None)[0]

    assert torch.allclose(logits(1), logits(2), rtol=0, atol=1e-6) == (rows == 0)
    assert torch.allclose(logits(5), logits(6), rtol=0, atol=1e-6)


def test_overrides_change_one_field_and_name_a_wrong_one() -> None:
    config = with_overrides(
        quickstart(), ["coarse_to_fine=false", "zoom=3", 'views=["top", "front"]']
    )
    assert not config.coarse_to_fine
    assert config.zoom == 3.0
    assert config.views == ("top", "front")
    assert dataclasses.replace(config, coarse_to_fine=True, zoom=4.0, views=quickstart().views) == (
        quickstart()
    )
    with pytest.raises(ValueError, match="zoom_scale: not a field"):
        with_overrides(quickstart(), ["zoom_scale=3"])
    with pytest.raises(ValueError, match="FIELD=VALUE"):
        with_overrides(quickstart(), ["zoom"])
    with pytest.raises(ValueError, match="sam2: not a field"):
        with_overrides(quickstart(), ['sam2={"lora_rank": 4}'])
    with pytest.raises(ValueError, match=r"RVAFConfig\.width must be"):
        with_overrides(quickstart(), ["width=wide"])
    with pytest.raises(ValueError, match="zoom must be in"):
        with_overrides(quickstart(), ["zoom=40"])


def test_presets_validate_and_bad_values_are_named() -> None:
    assert paper().image_size == 224
    assert quickstart().image_size == 64
    assert preset("tiny") == tiny()
    with pytest.raises(ValueError, match="image_size"):
        dataclasses.replace(tiny(), image_size=30)
    with pytest.raises(ValueError, match="views"):
        dataclasses.replace(tiny(), views=("top",))
    with pytest.raises(ValueError, match="unknown preset"):
        preset("huge")
    with pytest.raises(ValueError, match="head_sees_stage1 must be False without coarse_to_fine"):
        dataclasses.replace(tiny(), coarse_to_fine=False, head_sees_stage1=True)


@pytest.mark.parametrize("angles", [(np.pi, 0.0, 0.3), (0.2, -0.4, 1.0), (-np.pi + 1e-4, 0, 0)])
def test_rotation_bins_round_trip_to_within_half_a_bin(angles) -> None:
    q = matrix_to_quat(euler_xyz_to_matrix(np.array(angles)))
    back = bins_to_quaternion(quaternion_to_bins(q, 72), 72)
    relative = quat_to_matrix(q).T @ quat_to_matrix(back)
    angle = np.degrees(np.arccos(np.clip((np.trace(relative) - 1) / 2, -1, 1)))
    assert angle <= 2.5 * np.sqrt(3) + 1e-6


def test_both_sides_of_the_wrap_get_one_bin() -> None:
    just_below = matrix_to_quat(euler_xyz_to_matrix([np.pi - 0.01, 0, 0]))
    just_above = matrix_to_quat(euler_xyz_to_matrix([-np.pi + 0.01, 0, 0]))
    assert quaternion_to_bins(just_below, 72)[0] == quaternion_to_bins(just_above, 72)[0] == 0


def test_heatmap_to_point_recovers_a_point_within_one_grid_cell() -> None:
    renderer = VirtualViewRenderer(32, ("top", "front", "right"))
    resolution = 16
    grid = cube_grid(resolution)
    point = torch.tensor([[0.31, -0.42, 0.1]])
    pixels = renderer.project(point[:, None])[:, :, 0]  # (1, v, 2)
    logits = torch.log(gaussian_heatmaps(pixels, 32, 1.5) + 1e-9)
    scores = heatmap_scores(logits, renderer.project(grid[None]), 32)
    best = grid[scores.argmax(dim=1)]
    assert torch.all(torch.abs(best - point) <= 2.0 / resolution)


def test_gaussian_targets_are_normalised_and_centred() -> None:
    target = gaussian_heatmaps(torch.tensor([[[10.0, 5.0]]]), 32, 1.5)
    assert target.sum().item() == pytest.approx(1.0, rel=1e-6)
    row, col = divmod(int(target.flatten().argmax()), 32)
    assert (col, row) == (10, 5)


def test_checkpoint_round_trip_gives_identical_outputs(tmp_path: Path, random_batch) -> None:
    config = tiny()
    torch.manual_seed(0)
    model = RVAFModel(config, TEXT_DIM).eval()
    batch = random_batch(config)
    save_checkpoint(tmp_path / "ckpt", config, model)
    assert load_config(tmp_path / "ckpt") == config
    restored = RVAFModel(config, TEXT_DIM).eval()
    load_weights(tmp_path / "ckpt", restored)
    a, b = model.predict(batch), restored.predict(batch)
    torch.testing.assert_close(a.heatmaps[-1], b.heatmaps[-1])
    torch.testing.assert_close(a.position, b.position)


def test_a_broken_checkpoint_is_a_clear_error(tmp_path: Path) -> None:
    config = tiny()
    model = RVAFModel(config, TEXT_DIM)
    save_checkpoint(tmp_path / "ckpt", config, model)
    (tmp_path / "ckpt" / "model.safetensors").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match=r"model\.safetensors: 7 bytes, but manifest"):
        load_weights(tmp_path / "ckpt", model)
    with pytest.raises(CheckpointError, match="nothing: no checkpoint: the path does not exist"):
        load_config(tmp_path / "nothing")


def test_a_training_run_directory_names_its_checkpoint(tmp_path: Path) -> None:
    config = tiny()
    save_checkpoint(tmp_path / "run" / "checkpoint", config, RVAFModel(config, TEXT_DIM))
    with pytest.raises(CheckpointError, match=r"run: a training run's directory.*run/checkpoint"):
        load_config(tmp_path / "run")
    assert load_config(tmp_path / "run" / "checkpoint") == config
