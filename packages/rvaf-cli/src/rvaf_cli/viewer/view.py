"""``rvaf view``'s one function: identify the path, choose what to show, log it to a sink.

Everything that can be refused (not a dataset nor an evaluation, a task or episode it lacks,
a damaged episode) is refused before the sink opens, so a refused ``--save`` writes nothing.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from rvaf_cli.viewer.dataset_layout import dataset_blueprint
from rvaf_cli.viewer.dataset_logging import LoggedEpisode, log_dataset_episode, select_episode
from rvaf_cli.viewer.evaluation_logging import LoggedEvaluation, log_evaluation, select_episodes
from rvaf_cli.viewer.evaluation_predictions import episode_predictions
from rvaf_cli.viewer.evaluation_records import read_evaluation
from rvaf_cli.viewer.sinks import OpenRecording, SinkChoice, open_recording
from rvaf_cli.viewer.sources import ViewSource, identify_source
from rvaf_core.dataset import Dataset


@dataclass(frozen=True)
class ViewResult:
    """What was shown and where it went."""

    source: ViewSource
    sink: SinkChoice
    dataset: LoggedEpisode | None = None  # for a dataset
    evaluation: LoggedEvaluation | None = None  # for an evaluation directory


def view(
    path: Path,
    sink: SinkChoice,
    *,
    task: str | None = None,
    episode: int | None = None,
    while_open: Callable[[OpenRecording], None] | None = None,
) -> ViewResult:
    """Log the dataset episode or the evaluation episodes at ``path`` to ``sink``.

    ``task``/``episode``: a dataset's task and episode index (default its first), or an
    evaluation's task filter and episode position in ``results.json`` (default all).
    ``while_open`` runs with the recording still open once everything is logged (``rvaf
    view --serve`` waits there, since closing the recording stops its server)."""
    source = identify_source(path)
    if source.kind == "dataset":
        dataset = Dataset(source.path)
        chosen_task, index = select_episode(dataset, task, episode)
        loaded = dataset.load_episode(chosen_task, index)  # checked before anything is written
        with open_recording(sink, name=f"{source.path.name}: {chosen_task} {index}") as recording:
            recording.stream.send_blueprint(dataset_blueprint(loaded.cameras, dataset.scene_bounds))
            logged = log_dataset_episode(recording.stream, loaded, dataset.scene_bounds)
            if while_open is not None:
                while_open(recording)
        return ViewResult(source, sink, dataset=logged)
    records = read_evaluation(source.path)
    chosen = select_episodes(records, task, episode)
    predictions = {}  # headers checked here, tensors read while logging
    for position in chosen:
        stored = records.episodes[position]
        found = episode_predictions(source.path, stored.task, stored.seed)
        if found is not None:
            predictions[position] = found
    with open_recording(sink, name=f"{source.path.name}: evaluation") as recording:
        summary = log_evaluation(recording.stream, records, chosen, predictions)
        if while_open is not None:
            while_open(recording)
    return ViewResult(source, sink, evaluation=summary)
