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
(``adapter.py``). The optimizer's state and ``training.json`` are read by
``optimizer_state.py`` and ``training_state.py``; all of them read files through ``files.py``.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import save_file

from rvaf_core.atomic_files import (
    RecoveryError,
    json_text,
    process_alive,
    publish_directory,
    recover_directory,
    remove_tree,
    staged_directory,
)
from rvaf_core.file_digests import write_manifest
from rvaf_model.checkpoint.adapter import (
    ADAPTER_FILE,
    BASE_ENCODER_FILE,
    read_adapter,
    write_adapter,
)
from rvaf_model.checkpoint.files import (
    CHECKPOINT_VERSION,
    CONFIG_FILE,
    MODEL_FILE,
    OPTIMIZER_JSON,
    OPTIMIZER_TENSORS,
    TRAINING_JSON,
    CheckpointError,
    CheckpointFiles,
    apply_weights,
)
from rvaf_model.checkpoint.optimizer_state import flatten_optimizer
from rvaf_model.config import RVAFConfig

logger = logging.getLogger(__name__)

# Names an interrupted save of the version-1 code left: .tmp-<pid>-<name>, .old-<pid>-<name>.
_LEGACY_LEFTOVER = re.compile(r"\.(tmp|old)-(\d+)-(.+)")


def verify_checkpoint(directory: Path, *, resumable: bool = False) -> None:
    """Check the files of a checkpoint before any of them is used: present, a regular file,
    of the size and SHA-256 its manifest records, JSON files parsing. The files a policy
    needs (config, weights, training.json if there), or with ``resumable`` every file, the
    optimizer's and training.json included. (Whether the contents fit a model is checked when
    they are loaded into it.) Lets a command refuse a damaged checkpoint before it spends
    time on a text encoder and a dataset."""
    files = CheckpointFiles(directory)
    names = {ADAPTER_FILE, BASE_ENCODER_FILE} if files.has(ADAPTER_FILE) else {MODEL_FILE}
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


def load_config(directory: Path) -> RVAFConfig:
    """The RVAFConfig a checkpoint was saved with."""
    files = CheckpointFiles(directory)
    if "config" not in files.config_record:
        raise CheckpointError(f"{files.path(CONFIG_FILE)}: missing field 'config'")
    try:
        return RVAFConfig.from_json(files.config_record["config"])
    except (ValueError, TypeError) as err:
        raise CheckpointError(f"{files.path(CONFIG_FILE)}: {err}") from None


def load_weights(directory: Path, model: torch.nn.Module) -> None:
    """The checkpoint's weights into ``model``; for RVAF++ its adapter onto the loaded base."""
    if getattr(model, "image_encoder", None) is not None:
        read_adapter(Path(directory), model)
        return
    files = CheckpointFiles(directory)
    if files.has(ADAPTER_FILE):
        raise CheckpointError(
            f"{directory} is an RVAF++ checkpoint (an adapter onto SAM2); build the model from "
            "its config (RVAFPolicy.from_checkpoint does)"
        )
    weights = files.tensors(MODEL_FILE)
    apply_weights(files.path(MODEL_FILE), model, weights)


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
            write_adapter(staged, model)
        if optimizer is not None:
            tensors, plain = flatten_optimizer(optimizer.state_dict())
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
