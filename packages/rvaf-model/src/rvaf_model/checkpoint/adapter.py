"""RVAF++ checkpoints: what was trained, without SAM2's frozen base weights.

In place of ``model.safetensors`` an RVAF++ checkpoint directory (``directory.py``) holds

- ``adapter.safetensors``: every tensor of the model's state except the encoder's frozen base:
  the LoRA A/B matrices and all of RVAF's own layers (patch embedding, SAM2 fusion,
  attention, heads);
- ``base_encoder.json``: the base encoder the adapter goes onto: where it was loaded from
  (``weights``), a fingerprint of its weights (``rvaf_model.encoders.sam2_weights.fingerprint``),
  its parameter count, its ``model_type`` and its transformers config.

Loading builds the model on base weights read from disk (``config.sam2.weights``, which
``rvaf eval --encoder-weights`` may override), refuses them when their fingerprint is not the
recorded one, and applies the adapter. The base (69 M parameters for Hiera-B+, 280 MB) is
stored once, where SAM2 is, not in every checkpoint.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import save_file

from rvaf_model.checkpoint.files import (
    CheckpointError,
    apply_weights,
    read_checkpoint_json,
    read_checkpoint_tensors,
)

ADAPTER_FILE = "adapter.safetensors"
BASE_ENCODER_FILE = "base_encoder.json"
ENCODER_PREFIX = "image_encoder."  # RVAFModel.image_encoder


def _encoder(model: torch.nn.Module):
    encoder = getattr(model, "image_encoder", None)
    if encoder is None:
        raise CheckpointError("an adapter checkpoint needs an RVAF++ model (config.sam2 set)")
    return encoder


def frozen_base_names(model: torch.nn.Module) -> set[str]:
    """State-dict names of the frozen SAM2 base weights inside ``model``."""
    return {ENCODER_PREFIX + name for name in _encoder(model).frozen_state_names()}


def write_adapter(directory: Path, model: torch.nn.Module) -> None:
    encoder = _encoder(model)
    frozen = frozen_base_names(model)
    weights = {
        name: value.detach().contiguous().cpu()
        for name, value in model.state_dict().items()
        if name not in frozen
    }
    save_file(weights, Path(directory) / ADAPTER_FILE)
    record = {
        "weights": model.config.sam2.weights,
        "fingerprint": encoder.base_fingerprint,
        "parameters": encoder.base_parameters,
        "model_type": encoder.vision_config.model_type,
        "vision_config": encoder.vision_config.to_dict(),
    }
    (Path(directory) / BASE_ENCODER_FILE).write_text(json.dumps(record, indent=2, default=str))


def base_encoder_record(directory: Path) -> dict[str, Any]:
    """The ``base_encoder.json`` of an RVAF++ checkpoint."""
    path = Path(directory) / BASE_ENCODER_FILE
    if not path.exists():
        raise CheckpointError(f"{directory}: {BASE_ENCODER_FILE} is missing (not RVAF++?)")
    record = read_checkpoint_json(Path(directory), BASE_ENCODER_FILE)
    if not isinstance(record, dict) or not isinstance(record.get("fingerprint"), str):
        raise CheckpointError(f"{path}: expected an object with a 'fingerprint', got {record!r}")
    return record


def read_adapter(directory: Path, model: torch.nn.Module) -> None:
    """Apply the adapter of ``directory`` onto ``model``'s base encoder, checked first."""
    directory = Path(directory)
    encoder = _encoder(model)
    record = base_encoder_record(directory)
    if record["fingerprint"] != encoder.base_fingerprint:
        raise CheckpointError(
            f"{directory} was trained on the SAM2 encoder {record.get('weights')!r} (weights "
            f"fingerprint {record['fingerprint']}), but the encoder loaded from "
            f"{model.config.sam2.weights!r} has fingerprint {encoder.base_fingerprint}: not the "
            "same weights. Pass --encoder-weights with the weights it was trained on"
        )
    path = directory / ADAPTER_FILE
    weights = read_checkpoint_tensors(directory, ADAPTER_FILE)
    frozen = frozen_base_names(model)
    stray = sorted(set(weights) & frozen)
    if stray:
        raise CheckpointError(
            f"{path} does not fit the model: it holds base weights that belong to SAM2 {stray[:5]}"
        )
    apply_weights(path, model, weights, ignore=frozen)
