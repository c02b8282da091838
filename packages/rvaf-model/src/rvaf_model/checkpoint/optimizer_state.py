"""A checkpoint's optimizer state as safetensors (its tensors) and JSON (everything else),
and loading it back checked against the optimizer it goes into."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from rvaf_model.checkpoint.files import (
    OPTIMIZER_JSON,
    OPTIMIZER_TENSORS,
    CheckpointError,
    CheckpointFiles,
    is_number,
)


def load_optimizer(directory: Path, optimizer: torch.optim.Optimizer) -> None:
    """The checkpoint's optimizer state into ``optimizer``, checked against it first."""
    files = CheckpointFiles(directory)
    for name in (OPTIMIZER_JSON, OPTIMIZER_TENSORS):
        if not files.has(name):
            raise CheckpointError(
                f"{files.path(name)}: missing file (saved without its optimizer, the checkpoint "
                "cannot be resumed)"
            )
    plain = files.json(OPTIMIZER_JSON)
    tensors = files.tensors(OPTIMIZER_TENSORS)
    state = unflatten_optimizer(tensors, plain, optimizer, files.path(OPTIMIZER_JSON))
    try:
        optimizer.load_state_dict(state)
    except (ValueError, KeyError, TypeError, RuntimeError) as err:
        raise CheckpointError(
            f"{files.path(OPTIMIZER_JSON)}: does not fit the optimizer: {err}"
        ) from None


def flatten_optimizer(state: dict[str, Any]) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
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


def unflatten_optimizer(
    tensors: dict[str, torch.Tensor], plain: Any, optimizer: torch.optim.Optimizer, path: Path
) -> dict:
    """The optimizer state dict of ``plain`` + ``tensors``, checked against ``optimizer``:
    the same groups, hyper-parameters of the same kinds, state tensors of the parameters'
    shapes. ``load_state_dict`` itself checks only the group sizes, and a state of another
    shape would fail (or worse, broadcast) at the first step."""
    if not isinstance(plain, dict) or set(plain) != {"param_groups", "state"}:
        raise CheckpointError(f"{path}: expected an object with 'param_groups' and 'state'")
    groups, state = plain["param_groups"], plain["state"]
    current = optimizer.state_dict()["param_groups"]
    if not isinstance(groups, list) or len(groups) != len(current):
        raise CheckpointError(
            f"{path}: {len(groups) if isinstance(groups, list) else groups!r} parameter groups, "
            f"the optimizer has {len(current)}"
        )
    for index, (saved, now) in enumerate(zip(groups, current, strict=True)):
        # The saved group may have more keys: optimizers add some at their first step (LAMB:
        # its group "step"), and those are plain numbers.
        if not isinstance(saved, dict) or not set(now) <= set(saved):
            keys = sorted(saved) if isinstance(saved, dict) else saved
            raise CheckpointError(
                f"{path}: parameter group {index} has keys {keys}, the optimizer's {sorted(now)}"
            )
        for key, value in saved.items():
            if not _same_kind(value, now.get(key)):
                raise CheckpointError(
                    f"{path}: parameter group {index}: {key!r} is {value!r}, the optimizer "
                    f"expects something like {now.get(key)!r}"
                )
    parameters = [p for group in optimizer.param_groups for p in group["params"]]
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: 'state' must be an object, got {type(state).__name__}")
    restored: dict[int, dict[str, Any]] = {}
    for key, entries in state.items():
        if not key.isdigit() or int(key) >= len(parameters) or not isinstance(entries, dict):
            raise CheckpointError(f"{path}: state entry {key!r} is not one of the parameters'")
        parameter = parameters[int(key)]
        restored[int(key)] = {}
        for name, value in entries.items():
            if isinstance(value, dict):
                reference = value.get("tensor")
                if set(value) != {"tensor"} or reference not in tensors:
                    raise CheckpointError(
                        f"{path}: state {key}.{name} refers to tensor {reference!r}, which "
                        f"{OPTIMIZER_TENSORS} does not hold"
                    )
                value = tensors[reference]
                if value.ndim and value.shape != parameter.shape:
                    raise CheckpointError(
                        f"{path}: state {key}.{name} has shape {tuple(value.shape)}, its "
                        f"parameter {tuple(parameter.shape)}"
                    )
                if value.is_floating_point() and not bool(torch.isfinite(value).all()):
                    raise CheckpointError(f"{path}: state {key}.{name} holds NaN or inf values")
            elif not is_number(value):
                raise CheckpointError(f"{path}: state {key}.{name} must be a number or tensor")
            restored[int(key)][name] = value
    return {"state": restored, "param_groups": groups}


def _same_kind(saved: Any, now: Any) -> bool:
    """Whether a JSON value can stand for an optimizer hyper-parameter like ``now``."""
    if now is None:  # an option left unset (e.g. foreach): None or a value of it
        return saved is None or isinstance(saved, bool) or is_number(saved)
    if isinstance(now, bool):
        return isinstance(saved, bool)
    if isinstance(now, int | float):
        return is_number(saved) and bool(np.isfinite(saved))
    if isinstance(now, list | tuple):
        return (
            isinstance(saved, list)
            and len(saved) == len(now)
            and all(_same_kind(s, n) for s, n in zip(saved, now, strict=True))
        )
    return isinstance(saved, type(now))
