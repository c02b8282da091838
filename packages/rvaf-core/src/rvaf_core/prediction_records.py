"""What a policy saw and predicted at each step of one evaluation episode, as one safetensors
file: ``predictions/<task>/seed<seed>.safetensors`` in an evaluation directory, written by
``rvaf eval --save-predictions`` (``rvaf_sim.evaluation``) and read by ``rvaf view``.

Keys are ``step{k}/<name>``, k the 0-based keyframe step (the position in the episode's
``keyframes`` in ``results.json``) and ``<name>`` whatever the policy's ``diagnostics()``
returned for that step (``rvaf_core.policy.DiagnosticPolicy``). For ``RVAFPolicy``:
``stage{s}/heatmaps`` (v, S, S) float16 probabilities summing to 1 per view,
``stage{s}/views_rgb`` (v, S, S, 3) uint8, ``stage{s}/point`` (3,) float32 cube coordinates,
``stage{s}/attention`` (v, h, w) float32 attention mass per image token.

The file's safetensors metadata (strings only) holds ``format`` (:data:`FORMAT`), ``task``,
``seed``, ``run``, ``steps`` (how many steps have entries) and ``keys``: a JSON object, key →
{"dtype", "shape"}, so that a reader can list the contents without loading the tensors. No
pickle anywhere: numpy arrays and strings only.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from safetensors import SafetensorError, safe_open
from safetensors.numpy import load, save

from rvaf_core.atomic_files import write_bytes_atomic

FORMAT = "rvaf-eval-predictions/1"
PREDICTIONS_DIR = "predictions"  # inside the evaluation directory
_STEP_KEY = re.compile(r"^step(\d+)/(.+)$")


class PredictionFileError(ValueError):
    """A predictions file that is not what the evaluation writes: names the file and field."""


def predictions_path(evaluation_dir: Path, task: str, seed: int) -> Path:
    """Where the evaluation in ``evaluation_dir`` keeps the predictions of one episode."""
    return Path(evaluation_dir) / PREDICTIONS_DIR / task / f"seed{seed}.safetensors"


@dataclass(frozen=True)
class PredictionIndex:
    """A predictions file's metadata, checked, without its tensors."""

    path: Path
    task: str
    seed: int
    run: int
    steps: int  # steps with entries: keys step0/… to step{steps - 1}/…
    keys: tuple[str, ...]  # every key, step{k}/<name>


@dataclass(frozen=True)
class EpisodePredictions:
    """One episode's per-step diagnostics, read back."""

    index: PredictionIndex
    steps: tuple[dict[str, np.ndarray], ...]  # per keyframe step: name → array


def write_predictions(
    path: Path,
    steps: Sequence[Mapping[str, np.ndarray]],
    *,
    task: str,
    seed: int,
    run: int,
) -> Path:
    """Write ``steps`` (per step, name → array) to ``path`` atomically; returns ``path``.

    ``ValueError`` for a value that is not a numpy array."""
    tensors: dict[str, np.ndarray] = {}
    for k, step in enumerate(steps):
        for name, value in step.items():
            if not isinstance(value, np.ndarray):
                raise ValueError(
                    f"step {k}: diagnostic {name!r} must be a numpy array, got "
                    f"{type(value).__name__}"
                )
            tensors[f"step{k}/{name}"] = np.ascontiguousarray(value)
    keys = {key: {"dtype": str(a.dtype), "shape": list(a.shape)} for key, a in tensors.items()}
    metadata = {
        "format": FORMAT,
        "task": task,
        "seed": str(seed),
        "run": str(run),
        "steps": str(len(steps)),
        "keys": json.dumps(keys),
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, save(tensors, metadata=metadata))
    return path


def index_predictions(path: Path) -> PredictionIndex:
    """Read and check one predictions file's header only (cheap: no tensor is loaded);
    ``PredictionFileError`` says what is wrong."""
    path = Path(path)
    try:
        with safe_open(path, framework="numpy") as handle:
            metadata = handle.metadata() or {}
            keys = tuple(handle.keys())
    except (OSError, SafetensorError) as error:
        raise PredictionFileError(f"{path}: not a readable safetensors file ({error})") from error
    if metadata.get("format") != FORMAT:
        raise PredictionFileError(f"{path}: format {metadata.get('format')!r}, expected {FORMAT!r}")
    try:
        seed, run, steps = int(metadata["seed"]), int(metadata["run"]), int(metadata["steps"])
        task = metadata["task"]
    except (KeyError, ValueError) as error:
        raise PredictionFileError(f"{path}: metadata lacks or garbles {error}") from error
    for key in keys:
        match = _STEP_KEY.match(key)
        if match is None or int(match.group(1)) >= steps:
            raise PredictionFileError(
                f"{path}: key {key!r} is not step<k>/<name> with k < {steps} steps"
            )
    return PredictionIndex(path, task, seed, run, steps, keys)


def read_predictions(path: Path) -> EpisodePredictions:
    """Read one episode's predictions, tensors included; ``PredictionFileError`` says what is
    wrong."""
    index = index_predictions(path)
    try:
        tensors = load(Path(path).read_bytes())
    except (OSError, SafetensorError) as error:
        raise PredictionFileError(f"{path}: not a readable safetensors file ({error})") from error
    steps: list[dict[str, np.ndarray]] = [{} for _ in range(index.steps)]
    for key, value in tensors.items():
        match = _STEP_KEY.match(key)
        if match is None:  # the file changed since it was indexed
            raise PredictionFileError(f"{path}: key {key!r} is not step<k>/<name>")
        steps[int(match.group(1))][match.group(2)] = value
    return EpisodePredictions(index, tuple(steps))
