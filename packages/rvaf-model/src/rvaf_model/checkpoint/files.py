"""The files of one checkpoint directory: their names, and reading them checked.

``CheckpointFiles`` reads a checkpoint's files as regular files only and, where the checkpoint
has a manifest (version 2), checks each one against the size and SHA-256 recorded there
(``rvaf_core.file_digests``); every problem is a ``CheckpointError`` naming the file.
``apply_weights`` puts tensors read from a checkpoint into a model, refusing what does not fit
it. The modules that read or write whole checkpoints (``directory``, ``adapter``,
``optimizer_state``, ``training_state``) build on this one; it imports none of them.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load

from rvaf_core.atomic_files import new_path
from rvaf_core.file_digests import (
    MANIFEST_FILE,
    IntegrityError,
    Manifest,
    read_manifest,
    read_regular_file,
)

logger = logging.getLogger(__name__)

CONFIG_FILE = "config.json"
MODEL_FILE = "model.safetensors"
OPTIMIZER_TENSORS = "optimizer.safetensors"
OPTIMIZER_JSON = "optimizer.json"
TRAINING_JSON = "training.json"
CHECKPOINT_VERSION = 2  # what is written; 2 added manifest.json
READABLE_VERSIONS = (1, 2)


class CheckpointError(ValueError):
    """A checkpoint that is missing, damaged, or holds what this version cannot read; the
    message names the file and the problem."""


_warned_unverified: set[Path] = set()


class CheckpointFiles:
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
        inner = self.directory / "checkpoint"
        if not os.path.lexists(self.directory / CONFIG_FILE) and (inner / CONFIG_FILE).is_file():
            raise CheckpointError(
                f"{self.directory}: a training run's directory, not a checkpoint: its checkpoint "
                f"is {inner}"
            )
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


def read_checkpoint_tensors(directory: Path, name: str) -> dict[str, torch.Tensor]:
    """The tensors of the safetensors file ``name`` of a checkpoint, checked first."""
    return CheckpointFiles(directory).tensors(name)


def read_checkpoint_json(directory: Path, name: str) -> Any:
    """The JSON value of file ``name`` of a checkpoint, checked first."""
    return CheckpointFiles(directory).json(name)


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


def is_int(value: Any) -> bool:
    """A JSON integer (``True`` is not one)."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_number(value: Any) -> bool:
    """A JSON number (``True`` is not one)."""
    return isinstance(value, int | float) and not isinstance(value, bool)
