"""Checkpoints without pickle: safetensors for tensors, JSON for everything else.

A checkpoint directory (version 2) holds ``config.json`` (the checkpoint version and the
RVAFConfig), ``model.safetensors`` (weights), ``optimizer.safetensors`` + ``optimizer.json``
(the optimizer's tensors and its other state), ``training.json`` (step, total steps, cameras,
RNG state, metrics of the last step) and, written last, ``manifest.json``: the size and SHA-256
of every other file (``rvaf_core.file_digests``). Loading parses JSON and safetensors only, so
it never executes code, and checks each file it reads against the manifest: a bit flip in the
weights is a ``CheckpointError`` naming the file, not a silently different model. Version 1
checkpoints (before the manifest) still load, unverified, with a warning.

A checkpoint is built in a staged directory and published with
``rvaf_core.atomic_files.publish_directory`` (fsync of every file, renames under a lock), so a
crash never leaves a half-written checkpoint under the final name; ``recover_checkpoint``
brings it back from whatever a crash left and deletes the leftovers.

Every problem of a checkpoint (a missing, truncated, garbage or foreign file, a bad field) is
a ``CheckpointError`` whose message names the file and the problem.

RVAF++ (``config.sam2`` set) writes ``adapter.safetensors`` + ``base_encoder.json`` in place of
``model.safetensors``: the LoRA and RVAF weights without SAM2's frozen base
(``adapter.py``).
"""

from __future__ import annotations

import json
import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load, save_file

from rvaf_core.atomic_files import (
    RecoveryError,
    json_text,
    new_path,
    process_alive,
    publish_directory,
    recover_directory,
    remove_tree,
    staged_directory,
)
from rvaf_core.dataset_format import DatasetError, check_name
from rvaf_core.file_digests import (
    MANIFEST_FILE,
    IntegrityError,
    Manifest,
    read_manifest,
    read_regular_file,
    write_manifest,
)
from rvaf_model.config import RVAFConfig

logger = logging.getLogger(__name__)

CONFIG_FILE = "config.json"
MODEL_FILE = "model.safetensors"
OPTIMIZER_TENSORS = "optimizer.safetensors"
OPTIMIZER_JSON = "optimizer.json"
TRAINING_JSON = "training.json"
CHECKPOINT_VERSION = 2  # what is written; 2 added manifest.json
READABLE_VERSIONS = (1, 2)
# Names an interrupted save of the version-1 code left: .tmp-<pid>-<name>, .old-<pid>-<name>.
_LEGACY_LEFTOVER = re.compile(r"\.(tmp|old)-(\d+)-(.+)")


class CheckpointError(ValueError):
    """A checkpoint that is missing, damaged, or holds what this version cannot read; the
    message names the file and the problem."""


# --- reading -------------------------------------------------------------------------------

_warned_unverified: set[Path] = set()


class _Files:
    """The files of one checkpoint directory, read only as regular files and, where the
    checkpoint has a manifest, checked against it."""

    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)
        if not self.directory.is_dir():
            hint = ""
            if new_path(self.directory).is_dir():
                hint = (
                    f"; a save was interrupted and left {new_path(self.directory).name}: "
                    "`rvaf train` on this run completes it (recover_checkpoint)"
                )
            kind = "is not a directory" if self.directory.exists() else "does not exist"
            raise CheckpointError(f"{self.directory}: no checkpoint: the path {kind}{hint}")
        self.manifest: Manifest | None = None
        if os.path.lexists(self.directory / MANIFEST_FILE):
            try:
                self.manifest = read_manifest(self.directory)
            except IntegrityError as err:
                raise CheckpointError(str(err)) from None
        config = self.json(CONFIG_FILE)
        if not isinstance(config, dict):
            raise CheckpointError(
                f"{self.path(CONFIG_FILE)}: expected a JSON object, got {type(config).__name__}"
            )
        version = config.get("checkpoint_version")
        if isinstance(version, bool) or version not in READABLE_VERSIONS:
            raise CheckpointError(
                f"{self.path(CONFIG_FILE)}: checkpoint version {version!r}; this code reads "
                f"versions {list(READABLE_VERSIONS)}"
            )
        self.version: int = version
        self.config_record = config
        if self.manifest is None:
            if version >= 2:
                raise CheckpointError(
                    f"{self.path(MANIFEST_FILE)}: missing file (a version-{version} checkpoint "
                    "records the digests of its files there)"
                )
            if self.directory not in _warned_unverified:
                _warned_unverified.add(self.directory)
                logger.warning(
                    "%s: a version-1 checkpoint, without file digests: its files are read "
                    "unverified",
                    self.directory,
                )

    def path(self, name: str) -> Path:
        return self.directory / name

    def has(self, name: str) -> bool:
        if self.manifest is not None:
            return name in self.manifest.files
        return os.path.lexists(self.path(name))

    def bytes(self, name: str) -> bytes:
        try:
            if self.manifest is None:
                return read_regular_file(self.path(name))
            if name not in self.manifest.files and not os.path.lexists(self.path(name)):
                raise IntegrityError(f"{self.path(name)}: missing file")
            return self.manifest.read(name)
        except IntegrityError as err:
            raise CheckpointError(str(err)) from None

    def json(self, name: str) -> Any:
        try:
            return json.loads(self.bytes(name).decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            raise CheckpointError(f"{self.path(name)}: not valid JSON: {err}") from None

    def tensors(self, name: str) -> dict[str, torch.Tensor]:
        data = self.bytes(name)
        try:
            return load(data)
        except (SafetensorError, ValueError, TypeError, RuntimeError) as err:
            raise CheckpointError(
                f"{self.path(name)}: not a valid safetensors file ({err})"
            ) from None


def verify_checkpoint(directory: Path, *, resumable: bool = False) -> None:
    """Check the files of a checkpoint before any of them is used: present, a regular file,
    of the size and SHA-256 its manifest records, JSON files parsing. The files a policy
    needs (config, weights, training.json if there), or with ``resumable`` every file, the
    optimizer's and training.json included. (Whether the contents fit a model is checked when
    they are loaded into it.) Lets a command refuse a damaged checkpoint before it spends
    time on a text encoder and a dataset."""
    files = _Files(directory)
    adapters = _adapter_checkpoint()
    if files.has(adapters.ADAPTER_FILE):
        names = {adapters.ADAPTER_FILE, adapters.BASE_ENCODER_FILE}
    else:
        names = {MODEL_FILE}
    if resumable:
        names |= {OPTIMIZER_TENSORS, OPTIMIZER_JSON, TRAINING_JSON}
        names |= set(files.manifest.files) if files.manifest is not None else set()
    elif files.has(TRAINING_JSON):
        names.add(TRAINING_JSON)
    for name in sorted(names):
        if name.endswith(".json"):
            files.json(name)
        else:
            files.bytes(name)


def read_checkpoint_tensors(directory: Path, name: str) -> dict[str, torch.Tensor]:
    """The tensors of the safetensors file ``name`` of a checkpoint, checked first."""
    return _Files(directory).tensors(name)


def read_checkpoint_json(directory: Path, name: str) -> Any:
    """The JSON value of file ``name`` of a checkpoint, checked first."""
    return _Files(directory).json(name)


def load_config(directory: Path) -> RVAFConfig:
    """The RVAFConfig a checkpoint was saved with."""
    files = _Files(directory)
    if "config" not in files.config_record:
        raise CheckpointError(f"{files.path(CONFIG_FILE)}: missing field 'config'")
    try:
        return RVAFConfig.from_json(files.config_record["config"])
    except (ValueError, TypeError) as err:
        raise CheckpointError(f"{files.path(CONFIG_FILE)}: {err}") from None


def _adapter_checkpoint():
    # Imported at use: adapter_checkpoint imports CheckpointError from this module.
    from rvaf_model.checkpoint import adapter as adapter_checkpoint

    return adapter_checkpoint


def load_weights(directory: Path, model: torch.nn.Module) -> None:
    """The checkpoint's weights into ``model``; for RVAF++ its adapter onto the loaded base."""
    adapters = _adapter_checkpoint()
    if getattr(model, "image_encoder", None) is not None:
        adapters.read_adapter(Path(directory), model)
        return
    files = _Files(directory)
    if files.has(adapters.ADAPTER_FILE):
        raise CheckpointError(
            f"{directory} is an RVAF++ checkpoint (an adapter onto SAM2); build the model from "
            "its config (RVAFPolicy.from_checkpoint does)"
        )
    weights = files.tensors(MODEL_FILE)
    apply_weights(files.path(MODEL_FILE), model, weights)


def apply_weights(
    path: Path, model: torch.nn.Module, weights: dict[str, torch.Tensor], ignore=frozenset()
) -> None:
    """Load ``weights`` (read from ``path``) into ``model``, refusing what does not fit it
    exactly: missing or unexpected names (except ``ignore``, missing ones only), other shapes
    or dtypes, non-finite values."""
    expected = model.state_dict()
    missing = sorted(set(expected) - set(weights) - set(ignore))
    unexpected = sorted(set(weights) - set(expected))
    if missing or unexpected:
        raise CheckpointError(
            f"{path} does not fit the model: missing {missing[:5]}, unexpected {unexpected[:5]}"
        )
    for name, tensor in weights.items():
        want = expected[name]
        if tensor.shape != want.shape or tensor.dtype != want.dtype:
            raise CheckpointError(
                f"{path}: tensor {name!r} is {tensor.dtype} {tuple(tensor.shape)}, the model's is "
                f"{want.dtype} {tuple(want.shape)}"
            )
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise CheckpointError(f"{path}: tensor {name!r} holds NaN or infinite values")
    model.load_state_dict(weights, strict=False)


def load_optimizer(directory: Path, optimizer: torch.optim.Optimizer) -> None:
    """The checkpoint's optimizer state into ``optimizer``, checked against it first."""
    files = _Files(directory)
    for name in (OPTIMIZER_JSON, OPTIMIZER_TENSORS):
        if not files.has(name):
            raise CheckpointError(
                f"{files.path(name)}: missing file (saved without its optimizer, the checkpoint "
                "cannot be resumed)"
            )
    plain = files.json(OPTIMIZER_JSON)
    tensors = files.tensors(OPTIMIZER_TENSORS)
    state = _unflatten_optimizer(tensors, plain, optimizer, files.path(OPTIMIZER_JSON))
    try:
        optimizer.load_state_dict(state)
    except (ValueError, KeyError, TypeError, RuntimeError) as err:
        raise CheckpointError(
            f"{files.path(OPTIMIZER_JSON)}: does not fit the optimizer: {err}"
        ) from None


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
    files = _Files(directory)
    if not files.has(TRAINING_JSON):
        raise CheckpointError(f"{files.path(TRAINING_JSON)}: missing file")
    return _training_state(files.json(TRAINING_JSON), files.path(TRAINING_JSON))


def _training_state(data: Any, path: Path) -> TrainingState:
    if not isinstance(data, dict):
        raise CheckpointError(f"{path}: expected a JSON object, got {type(data).__name__}")
    step = data.get("step")
    if not _is_int(step) or step < 0:
        raise CheckpointError(f"{path}: 'step' must be an integer ≥ 0, got {step!r}")
    total = data.get("total_steps")
    if total is not None and (not _is_int(total) or total < 1 or step > total):
        raise CheckpointError(
            f"{path}: 'total_steps' must be an integer ≥ 1 and ≥ 'step' ({step}), got {total!r}"
        )
    cameras = _cameras(data.get("cameras"), path)
    metrics = data.get("metrics", {})
    if not isinstance(metrics, dict) or not all(
        isinstance(k, str) and (v is None or _is_number(v)) for k, v in metrics.items()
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
        or not all(_is_int(v) and 0 <= v <= 255 for v in value)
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
    files = _Files(directory)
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


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


# --- the optimizer's state as safetensors + JSON -------------------------------------------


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


def _unflatten_optimizer(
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
            elif not _is_number(value):
                raise CheckpointError(f"{path}: state {key}.{name} must be a number or tensor")
            restored[int(key)][name] = value
    return {"state": restored, "param_groups": groups}


def _same_kind(saved: Any, now: Any) -> bool:
    """Whether a JSON value can stand for an optimizer hyper-parameter like ``now``."""
    if now is None:  # an option left unset (e.g. foreach): None or a value of it
        return saved is None or isinstance(saved, bool) or _is_number(saved)
    if isinstance(now, bool):
        return isinstance(saved, bool)
    if isinstance(now, int | float):
        return _is_number(saved) and bool(np.isfinite(saved))
    if isinstance(now, list | tuple):
        return (
            isinstance(saved, list)
            and len(saved) == len(now)
            and all(_same_kind(s, n) for s, n in zip(saved, now, strict=True))
        )
    return isinstance(saved, type(now))


# --- writing and recovery ------------------------------------------------------------------


def save_checkpoint(
    directory: Path,
    config: RVAFConfig,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer | None = None,
    training: dict[str, Any] | None = None,
) -> Path:
    """Write a checkpoint atomically (replacing one that is there); returns ``directory``."""
    directory = Path(directory)
    directory.parent.mkdir(parents=True, exist_ok=True)
    try:
        recover_directory(directory)
    except RecoveryError as err:
        raise CheckpointError(str(err)) from None
    record = {"checkpoint_version": CHECKPOINT_VERSION, "config": config.to_json()}
    with staged_directory(directory) as staged:
        (staged / CONFIG_FILE).write_text(json_text(record, CONFIG_FILE))
        if config.sam2 is None:
            weights = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
            save_file(weights, staged / MODEL_FILE)
        else:
            _adapter_checkpoint().write_adapter(staged, model)
        if optimizer is not None:
            tensors, plain = _flatten_optimizer(optimizer.state_dict())
            save_file(tensors, staged / OPTIMIZER_TENSORS)
            (staged / OPTIMIZER_JSON).write_text(json_text(plain, OPTIMIZER_JSON))
        if training is not None:
            (staged / TRAINING_JSON).write_text(json_text(training, TRAINING_JSON))
        write_manifest(staged, [p.name for p in staged.iterdir()])  # last: it vouches for all
        publish_directory(staged, directory, replace=True)
    return directory


def recover_checkpoint(directory: Path) -> str | None:
    """Bring checkpoint ``directory`` back from an interrupted save and delete its leftovers.

    Handles what this version's saves leave (``rvaf_core.atomic_files``) and what the
    version-1 code left (``.tmp-<pid>-<name>``, ``.old-<pid>-<name>``): those are deleted when
    the checkpoint is there; when it is not, the old code's rename was cut off and the
    previous checkpoint sits under ``.old-<pid>-<name>``, which is refused with a message
    saying so (its replacement was never synced, so no choice between them is safe to make
    for the user). Returns what was done, None if nothing was pending.
    """
    directory = Path(directory)
    try:
        done = recover_directory(directory)
    except RecoveryError as err:
        raise CheckpointError(str(err)) from None
    parent = directory.parent
    legacy = []
    if parent.is_dir():
        for entry in parent.iterdir():
            match = _LEGACY_LEFTOVER.fullmatch(entry.name)
            alive = match and process_alive(int(match.group(2)))
            if match and match.group(3) == directory.name and not alive:
                legacy.append(entry)
    if not legacy:
        return done
    if not directory.exists():
        old = [e.name for e in legacy if e.name.startswith(".old-")]
        if old:
            raise CheckpointError(
                f"{directory}: missing; an interrupted save of an earlier version left the "
                f"previous checkpoint in {parent / old[0]}: rename it to {directory.name} to "
                "resume from it"
            )
    for entry in legacy:
        remove_tree(entry)
    logger.warning(
        "%s: deleted leftovers of interrupted saves: %s", parent, [e.name for e in legacy]
    )
    return f"{directory}: deleted {len(legacy)} leftovers of interrupted saves"
