"""RVAF++ (paper §III-F): SAM2's image encoder with LoRA, on a tiny randomly initialised encoder
of the real transformers classes, written with ``save_pretrained`` and read back through the
same loading code as the official weights.

What a user relies on: the model trains (forward, backward) with only LoRA and RVAF's own layers
learning; a fresh adapter is exactly the base encoder and a trained one is not; the checkpoint
holds the adapter, not SAM2, and comes back onto the right base weights only; missing weights
say where to put them; RVAF's own checkpoints do not change.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest
import torch

from rvaf_model.checkpoint.adapter import ADAPTER_FILE, BASE_ENCODER_FILE, frozen_base_names
from rvaf_model.checkpoint.directory import load_config, load_weights, save_checkpoint
from rvaf_model.checkpoint.files import MODEL_FILE, CheckpointError
from rvaf_model.config import RVAFConfig, Sam2Settings, paper_plus, quickstart_plus, tiny, tiny_plus
from rvaf_model.encoders.sam2_weights import (
    Sam2WeightsError,
    fingerprint,
    load_vision_model,
    random_vision_config,
    save_random_encoder,
)
from rvaf_model.network.batch import Batch
from rvaf_model.network.model import RVAFModel
from rvaf_model.network.multires_upsampling import MultiResolutionUpsampleHead
from rvaf_model.network.upsampling import ConvexUpsampleHead

TEXT_DIM = 24
MINILM_DIM = 384  # the default text encoder's width, for checkpoints loaded by RVAFPolicy


@pytest.fixture(scope="module")
def encoder_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_random_encoder(tmp_path_factory.mktemp("sam2") / "encoder", seed=0)


def _config(weights: Path | str | None, **sam2_changes) -> RVAFConfig:
    base = tiny_plus()
    sam2 = dataclasses.replace(
        base.sam2, weights=None if weights is None else str(weights), **sam2_changes
    )
    return dataclasses.replace(base, sam2=sam2)


def _model(config: RVAFConfig, seed: int = 0, text_dim: int = TEXT_DIM) -> RVAFModel:
    torch.manual_seed(seed)
    return RVAFModel(config, text_dim)


def _train(model: RVAFModel, batch: Batch, steps: int = 3) -> None:
    """A few Adam steps on the trainable parameters, enough to move LoRA's B off zero."""
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-2)
    model.train()
    for _ in range(steps):
        loss, _ = model(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    model.eval()


def _encoder_tokens(model: RVAFModel, batch: Batch) -> torch.Tensor:
    images = model.renderer.render(batch.points, batch.colours, batch.valid)
    with torch.no_grad():
        return model.image_encoder(images[:, :, :3].flatten(0, 1)).tokens


@pytest.mark.parametrize("multires", [True, False], ids=["multires", "single_convex"])
def test_forward_backward_and_predict(encoder_dir: Path, multires: bool, random_batch) -> None:
    config = _config(encoder_dir, multires_upsampling=multires)
    model = _model(config)
    head = model.stages[0].translation_head
    assert isinstance(head, MultiResolutionUpsampleHead if multires else ConvexUpsampleHead)
    batch = random_batch(config, n=600)
    loss, metrics = model(batch)
    assert torch.isfinite(loss)
    assert {"translation_1", "translation_2", "rotation", "cmrr"} <= set(metrics)
    loss.backward()
    model.eval()
    prediction = model.predict(batch)
    views, size = len(config.views), config.image_size
    assert prediction.position.shape == (2, 3)
    assert [h.shape for h in prediction.heatmaps] == [(2, views, size, size)] * 2


def test_only_lora_and_the_new_layers_receive_gradients(encoder_dir: Path, random_batch) -> None:
    from rvaf_model.training.loop import _make_optimizer

    model = _model(_config(encoder_dir))
    loss, _ = model(random_batch(model.config, n=600))
    loss.backward()
    named = dict(model.named_parameters())
    base = {n for n in named if n.startswith("image_encoder.") and "lora_" not in n}
    lora = {n for n in named if "lora_" in n}
    rvaf = set(named) - base - lora
    assert base
    assert lora
    assert rvaf
    assert base == frozen_base_names(model)  # the names the checkpoint leaves out
    assert [n for n in base if named[n].requires_grad or named[n].grad is not None] == []
    assert [n for n in lora | rvaf if not named[n].requires_grad or named[n].grad is None] == []
    # B starts at zero, so A's gradient is zero at the first step; B's is not.
    assert all(named[n].grad.abs().sum() > 0 for n in lora if "lora_B" in n)
    fused = [n for n in rvaf if ".visual." in n or ".skip8." in n or ".skip4." in n]
    assert fused
    assert all(named[n].grad.abs().sum() > 0 for n in fused)
    optimizer = _make_optimizer(model, model.config, world=1)
    optimised = {id(p) for group in optimizer.param_groups for p in group["params"]}
    assert optimised == {id(named[n]) for n in lora | rvaf}


def test_a_fresh_adapter_is_the_base_encoder_and_a_trained_one_is_not(
    encoder_dir: Path, random_batch
) -> None:
    model = _model(_config(encoder_dir)).eval()
    batch = random_batch(model.config, n=600)
    with_lora = _encoder_tokens(model, batch)
    heatmaps = model.predict(batch).heatmaps[-1]
    with model.image_encoder.base_only():
        base = _encoder_tokens(model, batch)
        base_heatmaps = model.predict(batch).heatmaps[-1]
    assert torch.equal(with_lora, base)  # B = 0: LoRA adds exactly nothing
    assert torch.equal(heatmaps, base_heatmaps)

    frozen = {n: p.detach().clone() for n, p in model.named_parameters() if not p.requires_grad}
    _train(model, batch)
    assert not torch.allclose(_encoder_tokens(model, batch), base, atol=1e-5)
    with model.image_encoder.base_only():
        assert torch.equal(_encoder_tokens(model, batch), base)  # the base itself never moved
    assert all(torch.equal(p, frozen[n]) for n, p in model.named_parameters() if n in frozen)


def test_adapter_checkpoint_round_trip(encoder_dir: Path, tmp_path: Path, random_batch) -> None:
    config = _config(encoder_dir)
    model = _model(config)
    batch = random_batch(config, n=600)
    _train(model, batch)
    expected = model.predict(batch)
    save_checkpoint(tmp_path / "ckpt", config, model)

    files = {p.name for p in (tmp_path / "ckpt").iterdir()}
    assert files == {"config.json", ADAPTER_FILE, BASE_ENCODER_FILE, "manifest.json"}  # no model
    from safetensors.torch import load_file

    stored = set(load_file(tmp_path / "ckpt" / ADAPTER_FILE))
    assert stored == set(model.state_dict()) - frozen_base_names(model)
    assert any("lora_B" in n for n in stored)
    record = json.loads((tmp_path / "ckpt" / BASE_ENCODER_FILE).read_text())
    assert record["weights"] == str(encoder_dir)
    assert record["fingerprint"] == fingerprint(load_vision_model(encoder_dir))
    assert record["model_type"] == "sam2_vision_model"

    loaded_config = load_config(tmp_path / "ckpt")
    assert loaded_config == config
    restored = _model(loaded_config, seed=1).eval()  # other random init, LoRA A included
    assert not torch.equal(restored.predict(batch).heatmaps[-1], expected.heatmaps[-1])
    load_weights(tmp_path / "ckpt", restored)
    got = restored.predict(batch)
    assert torch.equal(got.heatmaps[-1], expected.heatmaps[-1])
    assert torch.equal(got.position, expected.position)
    with restored.image_encoder.base_only():  # the trained adapter is what changes the output
        assert not torch.equal(restored.predict(batch).heatmaps[-1], expected.heatmaps[-1])


def test_an_adapter_refuses_other_base_weights(encoder_dir: Path, tmp_path: Path) -> None:
    config = _config(encoder_dir)
    save_checkpoint(tmp_path / "ckpt", config, _model(config))
    other = save_random_encoder(tmp_path / "other", seed=1)  # same shapes, other weights
    model = _model(_config(other))
    with pytest.raises(CheckpointError, match="fingerprint"):
        load_weights(tmp_path / "ckpt", model)


def test_missing_base_weights_say_where_to_put_them(encoder_dir: Path, tmp_path: Path) -> None:
    nowhere = tmp_path / "no-such-dir"
    with pytest.raises(Sam2WeightsError, match="does not exist") as error:
        _model(_config(nowhere))
    assert str(nowhere) in str(error.value)
    assert "hf download facebook/sam2.1-hiera" in str(error.value)
    assert "--encoder-weights" in str(error.value)
    with pytest.raises(Sam2WeightsError, match="no SAM2 weights given"):
        _model(_config(None))
    with pytest.raises(Sam2WeightsError, match="local Hugging Face cache has no"):
        _model(_config("rvaf-tests/no-such-sam2"))  # a repo id: looked up locally, never fetched
    (tmp_path / "empty").mkdir()
    with pytest.raises(Sam2WeightsError, match=r"no config\.json"):
        _model(_config(tmp_path / "empty"))

    # A checkpoint whose encoder directory moved: the same message; --encoder-weights fixes it.
    from rvaf_model.policy import RVAFPolicy

    moved = tmp_path / "encoder"
    shutil.copytree(encoder_dir, moved)
    save_checkpoint(tmp_path / "ckpt", _config(moved), _model(_config(moved), text_dim=MINILM_DIM))
    moved.rename(tmp_path / "elsewhere")
    with pytest.raises(Sam2WeightsError, match="hf download") as error:
        RVAFPolicy.from_checkpoint(tmp_path / "ckpt")
    assert str(moved) in str(error.value)
    policy = RVAFPolicy.from_checkpoint(tmp_path / "ckpt", encoder_weights=tmp_path / "elsewhere")
    assert policy.model.image_encoder is not None


def test_hugging_face_layouts_give_the_same_encoder(tmp_path: Path) -> None:
    """The full SAM2 model (what `hf download --local-dir` writes), its cache
    repo directory, and the README's `vision_encoder.save_pretrained` give one encoder."""
    import transformers

    vision = random_vision_config("test").to_dict()
    small = {"hidden_size": 32, "num_hidden_layers": 1, "num_attention_heads": 1}
    config = transformers.Sam2Config(
        vision_config=vision,
        prompt_encoder_config={"hidden_size": 32},
        mask_decoder_config={**small, "iou_head_hidden_dim": 16, "mlp_dim": 32},
    )
    torch.manual_seed(0)
    full = transformers.Sam2Model(config)
    full.save_pretrained(tmp_path / "full")
    expected = fingerprint(full.vision_encoder)

    snapshot = tmp_path / "hub" / "models--facebook--sam2.1-hiera-test" / "snapshots" / "abc123"
    shutil.copytree(tmp_path / "full", snapshot)
    (snapshot.parents[1] / "refs").mkdir()
    (snapshot.parents[1] / "refs" / "main").write_text("abc123")
    full.vision_encoder.save_pretrained(tmp_path / "vision")

    for location in (tmp_path / "full", snapshot.parents[1], tmp_path / "vision"):
        assert fingerprint(load_vision_model(location)) == expected, location


def test_rvaf_checkpoints_keep_their_format(tmp_path: Path) -> None:
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "ckpt", tiny(), RVAFModel(tiny(), TEXT_DIM))
    assert {p.name for p in (tmp_path / "ckpt").iterdir()} == {
        "config.json",
        MODEL_FILE,
        "manifest.json",
    }
    assert "sam2" not in json.loads((tmp_path / "ckpt" / "config.json").read_text())["config"]
    assert load_config(tmp_path / "ckpt") == tiny()


def test_plus_presets_and_validation() -> None:
    config = paper_plus()  # paper §IV-A: batch 64 = 8 × 8 GPUs, 110K steps, lr 3.2e-3
    assert (config.image_size, config.sam2.lora_rank, config.steps) == (224, 16, 110_000)
    assert config.batch_size * 8 == 64
    assert config.learning_rate * config.batch_size * 8 == pytest.approx(3.2e-3)
    assert config.encoder_image_size == 256  # SAM2's stride 16 on the 16×16 tokens
    assert quickstart_plus().encoder_image_size == 128
    assert RVAFConfig.from_json(config.to_json()) == config
    with pytest.raises(ValueError, match="lora_rank"):
        Sam2Settings(lora_rank=0)
    with pytest.raises(ValueError, match="image_size"):  # 3×3 tokens: SAM2 would need 48 px
        dataclasses.replace(tiny_plus(), image_size=24)
    with pytest.raises(ValueError, match="unknown Sam2Settings fields"):
        Sam2Settings.from_json({"lora_rnak": 4})


def test_multires_head_reaches_paper_sized_views() -> None:
    """224-px views of 14-px patches: ×2, ×2 to 64, resized to 112, ×2 to 224."""
    head = MultiResolutionUpsampleHead(16, 8, (8, 4), image_size=224)
    features = torch.randn(1, 16, 16, 16)
    out = head(features, torch.randn(1, 8, 32, 32), torch.randn(1, 8, 64, 64))
    assert out.shape == (1, 1, 224, 224)
