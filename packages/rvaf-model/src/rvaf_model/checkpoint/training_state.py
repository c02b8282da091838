"""A checkpoint's ``training.json``: the step, the planned steps, the dataset's cameras, torch's
generator state and the last step's metrics, every field checked when read."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from rvaf_core.dataset_format import DatasetError, check_name
from rvaf_model.checkpoint.files import (
    TRAINING_JSON,
    CheckpointError,
    CheckpointFiles,
    is_int,
    is_number,
)


@dataclass(frozen=True)
class TrainingState:
    """The contents of ``training.json``, checked."""

    step: int  # steps done
    total_steps: int | None = None  # the run's planned steps (None: before it was recorded)
    cameras: tuple[str, ...] | None = None  # the dataset's cameras (None: before it was recorded)
    rng_torch: torch.Tensor | None = None  # torch's CPU generator state, uint8
    metrics: dict[str, float | None] = field(default_factory=dict)


def load_training_state(directory: Path) -> TrainingState:
    """``training.json`` of a checkpoint, every field checked; ``CheckpointError`` if it is
    missing or wrong."""
    files = CheckpointFiles(directory)
    if not files.has(TRAINING_JSON):
        raise CheckpointError(f"{files.path(TRAINING_JSON)}: missing file")
    return _training_state(files.json(TRAINING_JSON), files.path(TRAINING_JSON))


def _training_state(data: Any, path: Path) -> TrainingState:
    if not isinstance(data, dict):
        raise CheckpointError(f"{path}: expected a JSON object, got {type(data).__name__}")
    step = data.get("step")
    if not is_int(step) or step < 0:
        raise CheckpointError(f"{path}: 'step' must be an integer ≥ 0, got {step!r}")
    total = data.get("total_steps")
    if total is not None and (not is_int(total) or total < 1 or step > total):
        raise CheckpointError(
            f"{path}: 'total_steps' must be an integer ≥ 1 and ≥ 'step' ({step}), got {total!r}"
        )
    cameras = _cameras(data.get("cameras"), path)
    metrics = data.get("metrics", {})
    if not isinstance(metrics, dict) or not all(
        isinstance(k, str) and (v is None or is_number(v)) for k, v in metrics.items()
    ):
        raise CheckpointError(f"{path}: 'metrics' must map names to numbers, got {metrics!r}")
    rng = data.get("rng", {})
    if not isinstance(rng, dict):
        raise CheckpointError(f"{path}: 'rng' must be an object, got {rng!r}")
    rng_torch = None
    if "torch" in rng:
        rng_torch = _torch_rng_state(rng["torch"], path)
    return TrainingState(step, total, cameras, rng_torch, dict(metrics))


def _torch_rng_state(value: Any, path: Path) -> torch.Tensor:
    expected = torch.get_rng_state().numel()
    if (
        not isinstance(value, list)
        or len(value) != expected
        or not all(is_int(v) and 0 <= v <= 255 for v in value)
    ):
        got = f"{len(value)} items" if isinstance(value, list) else type(value).__name__
        raise CheckpointError(
            f"{path}: 'rng.torch' must be a list of {expected} bytes (integers 0–255), got {got}"
        )
    state = torch.tensor(value, dtype=torch.uint8)
    current = torch.get_rng_state()
    try:  # torch checks the generator's own invariants; the current state is put back after
        torch.set_rng_state(state)
    except (RuntimeError, ValueError) as err:
        raise CheckpointError(
            f"{path}: 'rng.torch' is not a valid generator state: {err}"
        ) from None
    finally:
        torch.set_rng_state(current)
    return state


def restore_rng(state: TrainingState) -> None:
    """Put torch's CPU generator back where the checkpoint left it (if it recorded it)."""
    if state.rng_torch is not None:
        torch.set_rng_state(state.rng_torch)


def training_cameras(directory: Path) -> tuple[str, ...] | None:
    """The dataset cameras a checkpoint was trained on (None for checkpoints that predate it,
    or that have no ``training.json``)."""
    files = CheckpointFiles(directory)
    if not files.has(TRAINING_JSON):
        return None
    data = files.json(TRAINING_JSON)
    if not isinstance(data, dict):
        raise CheckpointError(
            f"{files.path(TRAINING_JSON)}: expected a JSON object, got {type(data).__name__}"
        )
    return _cameras(data.get("cameras"), files.path(TRAINING_JSON))


def _cameras(value: Any, path: Path) -> tuple[str, ...] | None:
    if value is None:
        return None
    if not isinstance(value, list) or not value or len(set(map(str, value))) != len(value):
        raise CheckpointError(
            f"{path}: 'cameras' must be a list of distinct camera names, got {value!r}"
        )
    try:
        return tuple(check_name(c, "camera") for c in value)
    except DatasetError as err:
        raise CheckpointError(f"{path}: 'cameras': {err}") from None
