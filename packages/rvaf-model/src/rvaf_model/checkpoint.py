"""Checkpoints without pickle: safetensors for tensors, JSON for everything else.

A checkpoint directory holds ``config.json`` (the RVAFConfig), ``model.safetensors`` (weights),
``optimizer.safetensors`` + ``optimizer.json`` (the optimizer's tensors and its other state),
and ``training.json`` (step, RNG states, metrics of the last step). Loading parses JSON and
safetensors only, so it never executes code. Directories are written to a temporary name and
renamed into place: a crash never leaves a half-written checkpoint under the final name.

RVAF++ (``config.sam2`` set) writes ``adapter.safetensors`` + ``base_encoder.json`` in place of
``model.safetensors``: the LoRA and RVAF weights without SAM2's frozen base
(``adapter_checkpoint.py``). RVAF's checkpoints are unchanged.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from rvaf_model.config import RVAFConfig

CONFIG_FILE = "config.json"
MODEL_FILE = "model.safetensors"
OPTIMIZER_TENSORS = "optimizer.safetensors"
OPTIMIZER_JSON = "optimizer.json"
TRAINING_JSON = "training.json"
CHECKPOINT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint directory that is missing files or holds what this version cannot read."""


def _flatten_optimizer(state: dict[str, Any]) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    tensors: dict[str, torch.Tensor] = {}
    plain: dict[str, Any] = {"param_groups": state["param_groups"], "state": {}}
    for param_id, entries in state["state"].items():
        plain_entries: dict[str, Any] = {}
        for name, value in entries.items():
            if isinstance(value, torch.Tensor):
                tensors[f"{param_id}.{name}"] = value.detach().contiguous().cpu()
                plain_entries[name] = {"tensor": f"{param_id}.{name}"}
            else:
                plain_entries[name] = value
        plain["state"][str(param_id)] = plain_entries
    return tensors, plain


def _unflatten_optimizer(tensors: dict[str, torch.Tensor], plain: dict[str, Any]) -> dict:
    state: dict[int, dict[str, Any]] = {}
    for param_id, entries in plain["state"].items():
        state[int(param_id)] = {
            name: tensors[value["tensor"]]
            if isinstance(value, dict) and "tensor" in value
            else value
            for name, value in entries.items()
        }
    return {"state": state, "param_groups": plain["param_groups"]}


def save_checkpoint(
    directory: Path,
    config: RVAFConfig,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer | None = None,
    training: dict[str, Any] | None = None,
) -> Path:
    """Write a checkpoint atomically; returns ``directory``."""
    directory = Path(directory)
    temporary = directory.with_name(f".tmp-{os.getpid()}-{directory.name}")
    shutil.rmtree(temporary, ignore_errors=True)
    temporary.mkdir(parents=True)
    (temporary / CONFIG_FILE).write_text(
        json.dumps({"checkpoint_version": CHECKPOINT_VERSION, "config": config.to_json()}, indent=2)
    )
    if config.sam2 is None:
        weights = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
        save_file(weights, temporary / MODEL_FILE)
    else:
        _adapter_checkpoint().write_adapter(temporary, model)
    if optimizer is not None:
        tensors, plain = _flatten_optimizer(optimizer.state_dict())
        save_file(tensors, temporary / OPTIMIZER_TENSORS)
        (temporary / OPTIMIZER_JSON).write_text(json.dumps(plain))
    if training is not None:
        (temporary / TRAINING_JSON).write_text(json.dumps(training, indent=2))
    if directory.exists():
        old = directory.with_name(f".old-{os.getpid()}-{directory.name}")
        directory.rename(old)
        temporary.rename(directory)
        shutil.rmtree(old)
    else:
        temporary.rename(directory)
    return directory


def load_config(directory: Path) -> RVAFConfig:
    path = Path(directory) / CONFIG_FILE
    if not path.is_file():
        raise CheckpointError(f"{directory} is not a checkpoint: {CONFIG_FILE} is missing")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise CheckpointError(f"{path} is not valid JSON: {error}") from None
    version = data.get("checkpoint_version")
    if version != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint version {version!r}, this code reads {CHECKPOINT_VERSION}"
        )
    return RVAFConfig.from_json(data["config"])


def _adapter_checkpoint():
    # Imported at use: adapter_checkpoint imports CheckpointError from this module.
    from rvaf_model import adapter_checkpoint

    return adapter_checkpoint


def load_weights(directory: Path, model: torch.nn.Module) -> None:
    """The checkpoint's weights into ``model``; for RVAF++ its adapter onto the loaded base."""
    adapters = _adapter_checkpoint()
    if getattr(model, "image_encoder", None) is not None:
        adapters.read_adapter(Path(directory), model)
        return
    if (Path(directory) / adapters.ADAPTER_FILE).is_file():
        raise CheckpointError(
            f"{directory} is an RVAF++ checkpoint (an adapter onto SAM2); build the model from "
            "its config (RVAFPolicy.from_checkpoint does)"
        )
    path = Path(directory) / MODEL_FILE
    if not path.is_file():
        raise CheckpointError(f"{directory}: {MODEL_FILE} is missing")
    try:
        weights = load_file(path)
    except Exception as error:  # safetensors raises its own error types
        raise CheckpointError(f"{path} cannot be read: {error}") from None
    missing, unexpected = model.load_state_dict(weights, strict=False)
    if missing or unexpected:
        raise CheckpointError(
            f"{path} does not fit the model: missing {missing[:5]}, unexpected {unexpected[:5]}"
        )


def load_optimizer(directory: Path, optimizer: torch.optim.Optimizer) -> None:
    directory = Path(directory)
    tensors = load_file(directory / OPTIMIZER_TENSORS)
    plain = json.loads((directory / OPTIMIZER_JSON).read_text())
    optimizer.load_state_dict(_unflatten_optimizer(tensors, plain))


def load_training_state(directory: Path) -> dict[str, Any]:
    path = Path(directory) / TRAINING_JSON
    return json.loads(path.read_text()) if path.is_file() else {}


def set_rng_state(state: dict[str, Any]) -> None:
    if "torch" in state:
        torch.set_rng_state(torch.tensor(state["torch"], dtype=torch.uint8))


def training_cameras(directory: Path) -> tuple[str, ...] | None:
    """The dataset cameras a checkpoint was trained on (None for checkpoints that predate it)."""
    path = Path(directory) / TRAINING_JSON
    if not path.is_file():
        return None
    cameras = load_training_state(directory).get("cameras")
    if cameras is None:
        return None
    if not isinstance(cameras, list) or not all(isinstance(c, str) and c for c in cameras):
        raise CheckpointError(f"{path}: 'cameras' must be a list of camera names, got {cameras!r}")
    return tuple(cameras)
