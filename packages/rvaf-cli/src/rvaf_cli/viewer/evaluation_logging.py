"""An evaluation's episodes in rerun: per episode, the policy's predicted keyframes against
the scripted expert's, with success and failure class, on the timeline ``episode`` (the
episode's position in ``results.json``).

Entity paths (docs/ARCHITECTURE.md, "Viewing data"):

    world                            base frame, z up, metres (static)
    evaluation/summary               success per task and failures by class, markdown (static)
    evaluation/episode               the episode: task, seed, success, failure, every step
    world/predicted/keyframes        predicted positions, green = gripper open, red = closed
    world/predicted/orientation      each predicted pose's tool z axis, 5 cm arrows
    world/predicted/path             the predicted positions in step order
    world/expert/keyframes           the expert's positions for the same steps (no orientation:
                                     results.json does not store it)
    world/expert/path                the expert's positions in step order
    world/errors                     a segment from each prediction to the expert's position
    plots/success                    1 for a success, 0 for a failure
    plots/position_error             mean over the episode's steps, metres
    evaluation/views/...             per step (timeline ``step``), each stage's heatmap over
                                     each virtual view, where the evaluation stored them
                                     (``rvaf eval --save-predictions``; evaluation_predictions)

Everything but the two static entities is logged again at each episode (empty where an
episode has nothing), so scrubbing the timeline shows one episode at a time.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import rerun as rr

from rvaf_cli.viewer.dataset_logging import AXIS_LENGTH, keyframe_colour
from rvaf_cli.viewer.evaluation_predictions import log_predictions
from rvaf_cli.viewer.evaluation_records import EpisodeRecord, EvaluationRecords
from rvaf_cli.viewer.sources import ViewSelectionError
from rvaf_core.geometry import quat_to_matrix
from rvaf_core.prediction_records import PredictionIndex

EXPERT_COLOUR = (120, 160, 255)
ERROR_COLOUR = (255, 200, 0)


@dataclass(frozen=True)
class LoggedEvaluation:
    """What :func:`log_evaluation` logged, for the command to report."""

    episodes: tuple[int, ...]  # positions in results.json
    successes: int
    steps: int  # keyframe steps over those episodes
    heatmaps: int = 0  # heatmap images logged from stored predictions


def select_episodes(
    records: EvaluationRecords, task: str | None, episode: int | None
) -> tuple[int, ...]:
    """Positions (in ``results.json``) of the episodes to show: all, those of ``task``, or the
    one ``episode``; ``ViewSelectionError`` for a task or position the file lacks."""
    count = len(records.episodes)
    if episode is not None and not 0 <= episode < count:
        raise ViewSelectionError(
            f"{records.path}: no episode {episode}; it holds episodes 0–{count - 1}"
            if count
            else f"{records.path}: holds no episodes"
        )
    tasks = sorted({e.task for e in records.episodes})
    if task is not None and task not in tasks:
        raise ViewSelectionError(f"{records.path}: no episode of task {task!r}; tasks: {tasks}")
    chosen = [
        i
        for i, e in enumerate(records.episodes)
        if (task is None or e.task == task) and (episode is None or i == episode)
    ]
    if not chosen:
        raise ViewSelectionError(
            f"{records.path}: episode {episode} is of task {records.episodes[episode].task!r}, "
            f"not {task!r}"
            if episode is not None
            else f"{records.path}: holds no episodes"
        )
    return tuple(chosen)


def log_evaluation(
    stream: rr.RecordingStream,
    records: EvaluationRecords,
    chosen: Sequence[int],
    predictions: Mapping[int, PredictionIndex] | None = None,
) -> LoggedEvaluation:
    """Log the summary and the episodes at positions ``chosen`` to ``stream``, with the stored
    predictions of those in ``predictions`` (position → its checked file)."""
    predictions = predictions or {}
    stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    stream.log(
        "evaluation/summary",
        rr.TextDocument(summary_markdown(records), media_type="text/markdown"),
        static=True,
    )
    steps = heatmaps = 0
    for position in chosen:
        episode = records.episodes[position]
        stream.set_time("episode", sequence=position)
        log_episode(stream, episode, position, predictions.get(position))
        steps += len(episode.keyframes)
        if position in predictions:
            heatmaps += log_predictions(stream, predictions[position])
    successes = sum(records.episodes[i].success for i in chosen)
    return LoggedEvaluation(tuple(chosen), successes, steps, heatmaps)


def log_episode(
    stream: rr.RecordingStream,
    episode: EpisodeRecord,
    position: int,
    predictions: PredictionIndex | None = None,
) -> None:
    """One episode's entities at the stream's current time (its stored predictions aside:
    ``evaluation_predictions.log_predictions``)."""
    stream.log(
        "evaluation/episode",
        rr.TextDocument(
            episode_markdown(episode, position, predictions), media_type="text/markdown"
        ),
    )
    predicted = np.array([s.position for s in episode.keyframes]).reshape(-1, 3)  # (S, 3)
    colours = [keyframe_colour(s.gripper_open) for s in episode.keyframes]
    stream.log(
        "world/predicted/keyframes",
        rr.Points3D(
            predicted,
            colors=colours,
            radii=0.01,
            labels=[f"step {k}" for k in range(len(predicted))],
        ),
    )
    tool_z = np.array(
        [quat_to_matrix(s.quaternion)[:, 2] * AXIS_LENGTH for s in episode.keyframes]
    ).reshape(-1, 3)
    stream.log(
        "world/predicted/orientation",
        rr.Arrows3D(vectors=tool_z, origins=predicted, colors=colours),
    )
    stream.log("world/predicted/path", rr.LineStrips3D([predicted] if len(predicted) > 1 else []))
    # (predicted, expert) positions of the steps inside the expert's plan: its first steps
    compared = [
        (s.position, s.expert_position) for s in episode.keyframes if s.expert_position is not None
    ]
    expert = np.array([e for _, e in compared]).reshape(-1, 3)  # (E, 3)
    stream.log(
        "world/expert/keyframes",
        rr.Points3D(
            expert,
            colors=[EXPERT_COLOUR] * len(expert),
            radii=0.008,
            labels=[f"expert {k}" for k in range(len(expert))],
        ),
    )
    stream.log(
        "world/expert/path",
        rr.LineStrips3D([expert] if len(expert) > 1 else [], colors=[EXPERT_COLOUR]),
    )
    stream.log(
        "world/errors",
        rr.LineStrips3D(
            [np.stack(pair) for pair in compared],  # (2, 3) each
            colors=[ERROR_COLOUR] * len(compared),
        ),
    )
    stream.log("plots/success", rr.Scalars(float(episode.success)))
    errors = [s.position_error for s in episode.keyframes if s.position_error is not None]
    if errors:
        stream.log("plots/position_error", rr.Scalars(float(np.mean(errors))))


def summary_markdown(records: EvaluationRecords) -> str:
    """Success per task and failures per class, as markdown."""
    lines = [
        f"# Evaluation ({records.split} split, {len(records.episodes)} episodes)",
        "",
        "| task | success % (mean ± std over runs) |",
        "|---|---:|",
    ]
    for task, row in records.summary.items():
        lines.append(f"| {task} | {row['mean'] * 100:.1f} ± {row['std'] * 100:.1f} |")
    classes = sorted({c for row in records.failures.values() for c, n in row.items() if n})
    if classes:
        lines += ["", "| task | " + " | ".join(classes) + " |", "|---|" + "---:|" * len(classes)]
        for task, row in records.failures.items():
            lines.append(f"| {task} | " + " | ".join(str(row.get(c, 0)) for c in classes) + " |")
    return "\n".join(lines) + "\n"


def episode_markdown(
    episode: EpisodeRecord, position: int, predictions: PredictionIndex | None = None
) -> str:
    """One episode's outcome, its steps against the expert's and whether its heatmaps and
    virtual views were stored, as markdown."""
    outcome = "success" if episode.success else f"failure: {episode.failure or 'unclassified'}"
    lines = [
        f"# Episode {position}: {episode.task}, seed {episode.seed}, run {episode.run}",
        "",
        f"*{episode.instruction}*",
        "",
        f"**{outcome}** after {episode.steps} steps"
        + (f" ({episode.reason})" if episode.reason else ""),
        "",
        "| step | predicted x y z (m) | gripper | expert x y z (m) | error (cm) | rotation (°) "
        "| gripper ok | nearest / expert's object | reached |",
        "|---:|---|---|---|---:|---:|---|---|---|",
    ]
    for k, s in enumerate(episode.keyframes):
        expert = "—" if s.expert_position is None else _xyz(s.expert_position)
        error = "—" if s.position_error is None else f"{s.position_error * 100:.1f}"
        rotation = "—" if s.rotation_error is None else f"{np.degrees(s.rotation_error):.0f}"
        matches = {None: "—", True: "yes", False: "no"}[s.gripper_matches]
        lines.append(
            f"| {k} | {_xyz(s.position)} | {'open' if s.gripper_open else 'closed'} | {expert} "
            f"| {error} | {rotation} | {matches} | {s.nearest_object} / {s.expert_object or '—'} "
            f"| {'yes' if s.reached else 'no'} |"
        )
    if episode.video:
        lines += ["", f"video: `{episode.video}`"]
    if predictions is None:
        lines += [
            "",
            "No stored predictions for this episode: heatmaps and virtual views are saved only "
            "by `rvaf eval --save-predictions`.",
        ]
    else:
        lines += [
            "",
            f"Predictions: {predictions.steps} steps in `{predictions.path.name}` (heatmaps "
            "and virtual views under `evaluation/views`, timeline `step`).",
        ]
    return "\n".join(lines) + "\n"


def _xyz(values: np.ndarray) -> str:
    return " ".join(f"{v:.3f}" for v in values)
