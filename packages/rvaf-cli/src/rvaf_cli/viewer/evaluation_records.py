"""An evaluation's ``results.json`` read back into typed records.

The file is what ``rvaf_sim.evaluation.EvalReport.write`` writes: ``config`` (the
``EvalConfig``), ``summary`` (success mean and std per task and overall), ``failures``
(failed episodes per task and failure class) and ``episodes``, one ``EpisodeResult`` each
with its ``keyframes``: one ``rvaf_sim.failure_analysis.KeyframeStep`` per step, the policy's
predicted pose against the scripted expert's position for the same step. The expert's
orientation and gripper state are not stored, only whether the policy's matched them. Read
here field by field, without importing the simulator, so that viewing results needs neither
MuJoCo nor Placo; ``tests/rvaf_cli/test_view.py`` writes the file with the evaluation's own
dataclasses, so a renamed field fails that test rather than this reader in silence.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rvaf_cli.viewer.sources import RESULTS_JSON


class EvaluationFileError(ValueError):
    """A ``results.json`` that is not what the evaluation writes: names the file and field."""


@dataclass(frozen=True, eq=False)
class StepRecord:
    """One keyframe step: the policy's prediction and how it compares with the expert's."""

    position: np.ndarray  # (3,) predicted, base frame, metres
    quaternion: np.ndarray  # (4,) predicted, x y z w
    gripper_open: bool  # predicted
    ignore_collisions: bool  # predicted
    nearest_object: str  # the object nearest the predicted position
    reached: bool  # the tool got to the predicted pose
    unreachable: bool  # no joint configuration reaches it
    expert_position: np.ndarray | None  # (3,) metres; None once the expert's plan is over
    expert_object: str
    position_error: float | None  # metres
    rotation_error: float | None  # radians
    gripper_matches: bool | None
    collision_flag_matches: bool | None


@dataclass(frozen=True)
class EpisodeRecord:
    """One evaluation episode."""

    task: str
    seed: int
    instruction: str
    success: bool
    steps: int
    reason: str  # why it failed, "" when it succeeded
    run: int
    video: str | None  # the mp4's path as the evaluation wrote it
    failure: str  # failure class, "" when it succeeded
    keyframes: tuple[StepRecord, ...]


@dataclass(frozen=True)
class EvaluationRecords:
    """The whole ``results.json``."""

    path: Path
    split: str  # "test" or "val"
    max_steps: int
    summary: dict[str, dict[str, float]]  # task (and "overall") → {"mean", "std"}
    failures: dict[str, dict[str, int]]  # task (and "all") → failure class → count
    episodes: tuple[EpisodeRecord, ...]


def read_evaluation(directory: Path) -> EvaluationRecords:
    """Read ``directory/results.json``; ``EvaluationFileError`` names what is wrong."""
    path = Path(directory) / RESULTS_JSON
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise EvaluationFileError(f"{path}: invalid JSON: {error}") from error
    where = str(path)
    data = _dict(data, where)
    config = _dict(_get(data, "config", where), f"{where}: config")
    episodes = _get(data, "episodes", where)
    if not isinstance(episodes, list):
        raise EvaluationFileError(
            f"{where}: 'episodes' must be a list, got {type(episodes).__name__}"
        )
    return EvaluationRecords(
        path=path,
        split=_typed(config, "split", str, f"{where}: config"),
        max_steps=_typed(config, "max_steps", int, f"{where}: config"),
        summary={
            str(k): {s: float(v) for s, v in _dict(row, f"{where}: summary {k}").items()}
            for k, row in _dict(_get(data, "summary", where), f"{where}: summary").items()
        },
        failures={
            str(k): {c: int(n) for c, n in _dict(row, f"{where}: failures {k}").items()}
            for k, row in _dict(_get(data, "failures", where), f"{where}: failures").items()
        },
        episodes=tuple(
            _episode(_dict(e, f"{where}: episode {i}"), f"{where}: episode {i}")
            for i, e in enumerate(episodes)
        ),
    )


def _episode(data: dict[str, Any], where: str) -> EpisodeRecord:
    steps = _get(data, "keyframes", where)
    if not isinstance(steps, list):
        raise EvaluationFileError(f"{where}: 'keyframes' must be a list")
    video = _get(data, "video", where)
    if video is not None and not isinstance(video, str):
        raise EvaluationFileError(f"{where}: 'video' must be a path or null, got {video!r}")
    return EpisodeRecord(
        task=_typed(data, "task", str, where),
        seed=_typed(data, "seed", int, where),
        instruction=_typed(data, "instruction", str, where),
        success=_typed(data, "success", bool, where),
        steps=_typed(data, "steps", int, where),
        reason=_typed(data, "reason", str, where),
        run=_typed(data, "run", int, where),
        video=video,
        failure=_typed(data, "failure", str, where),
        keyframes=tuple(
            _step(_dict(s, f"{where} step {k}"), f"{where} step {k}") for k, s in enumerate(steps)
        ),
    )


def _step(data: dict[str, Any], where: str) -> StepRecord:
    expert = _get(data, "expert_position", where)
    return StepRecord(
        position=_vector(_get(data, "position", where), 3, f"{where}: position"),
        quaternion=_vector(_get(data, "quaternion", where), 4, f"{where}: quaternion"),
        gripper_open=_typed(data, "gripper_open", bool, where),
        ignore_collisions=_typed(data, "ignore_collisions", bool, where),
        nearest_object=_typed(data, "nearest_object", str, where),
        reached=_typed(data, "reached", bool, where),
        unreachable=_typed(data, "unreachable", bool, where),
        expert_position=None if expert is None else _vector(expert, 3, f"{where}: expert_position"),
        expert_object=_typed(data, "expert_object", str, where),
        position_error=_optional_float(data, "position_error", where),
        rotation_error=_optional_float(data, "rotation_error", where),
        gripper_matches=_optional(data, "gripper_matches", bool, where),
        collision_flag_matches=_optional(data, "collision_flag_matches", bool, where),
    )


def _get(data: dict[str, Any], key: str, where: str) -> Any:
    if key not in data:
        raise EvaluationFileError(f"{where}: missing field {key!r}")
    return data[key]


def _dict(value: object, where: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise EvaluationFileError(f"{where}: expected an object, got {type(value).__name__}")
    return value


def _typed(data: dict[str, Any], key: str, kind: type, where: str) -> Any:
    value = _get(data, key, where)
    # JSON's true/false are Python bools, which are ints too: keep the two apart.
    if not isinstance(value, kind) or (kind is not bool and isinstance(value, bool)):
        raise EvaluationFileError(f"{where}: {key!r} must be {kind.__name__}, got {value!r}")
    return value


def _optional(data: dict[str, Any], key: str, kind: type, where: str) -> Any:
    return None if _get(data, key, where) is None else _typed(data, key, kind, where)


def _optional_float(data: dict[str, Any], key: str, where: str) -> float | None:
    value = _get(data, key, where)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise EvaluationFileError(f"{where}: {key!r} must be a number or null, got {value!r}")
    return float(value)


def _vector(value: object, size: int, where: str) -> np.ndarray:
    try:
        vector = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise EvaluationFileError(f"{where}: expected {size} numbers, got {value!r}") from None
    if vector.shape != (size,) or not np.all(np.isfinite(vector)):
        raise EvaluationFileError(f"{where}: expected {size} finite numbers, got {value!r}")
    return vector
