"""``rvaf view``: a dataset episode or an evaluation's episodes in rerun (``rvaf-cli[view]``)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    from rvaf_cli.viewer.sinks import OpenRecording
    from rvaf_cli.viewer.view import ViewResult


def view_command(
    path: Annotated[
        Path,
        typer.Argument(help="A dataset directory, or an evaluation directory (results.json)."),
    ],
    episode: Annotated[
        int | None,
        typer.Option(
            "--episode",
            "-e",
            min=0,
            help="Dataset: the episode index (default the task's first). Evaluation: the "
            "episode's position in results.json (default all).",
        ),
    ] = None,
    task: Annotated[
        str | None,
        typer.Option(
            "--task", help="Dataset: the task (default the first). Evaluation: only its episodes."
        ),
    ] = None,
    save: Annotated[
        Path | None,
        typer.Option("--save", help="Write the recording to FILE.rrd (no display needed)."),
    ] = None,
    serve: Annotated[
        bool,
        typer.Option("--serve", help="Serve the web viewer from this process until Ctrl-C."),
    ] = False,
) -> None:
    """Show a dataset episode (cameras, depth, fused cloud, keyframes) or an evaluation
    (predicted vs expert keyframes, success, failure class) in rerun."""
    from rvaf_cli.errors import fail, refused
    from rvaf_cli.viewer import RerunMissingError, require_rerun

    try:
        require_rerun()
    except RerunMissingError as error:
        fail(str(error))
    from rvaf_cli.output_checks import OutputPathError, check_output_file
    from rvaf_cli.viewer.evaluation_records import EvaluationFileError
    from rvaf_cli.viewer.sinks import ViewSinkError, choose_sink
    from rvaf_cli.viewer.sources import ViewSelectionError, ViewSourceError
    from rvaf_cli.viewer.view import view
    from rvaf_core.dataset import DatasetError
    from rvaf_core.prediction_records import PredictionFileError

    with refused(ViewSinkError, OutputPathError):
        sink = choose_sink(save, serve)
        if save is not None:
            check_output_file(save, "--save")
    with refused(
        ViewSourceError, ViewSelectionError, DatasetError, EvaluationFileError, PredictionFileError
    ):
        result = view(
            path,
            sink,
            task=task,
            episode=episode,
            while_open=_wait_for_interrupt if serve else None,
        )
    typer.echo(_described(result))


def _wait_for_interrupt(recording: OpenRecording) -> None:
    typer.echo(f"web viewer: {recording.viewer_url} (Ctrl-C to stop)")
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass


def _described(result: ViewResult) -> str:
    if result.dataset is not None:
        shown = result.dataset
        what = (
            f"{shown.task} episode {shown.index}: {shown.frames} frames, {shown.keyframes} "
            f"keyframes, {len(shown.cameras)} cameras, {sum(shown.points)} points"
        )
    else:
        assert result.evaluation is not None
        shown_eval = result.evaluation
        what = (
            f"{len(shown_eval.episodes)} evaluation episodes ({shown_eval.successes} "
            f"succeeded), {shown_eval.steps} keyframe steps, "
            + (
                f"{shown_eval.heatmaps} heatmap images"
                if shown_eval.heatmaps
                else "no stored predictions (rvaf eval --save-predictions)"
            )
        )
    where = {
        "save": f"saved to {result.sink.path}",
        "spawn": "sent to the viewer",
        "serve": "served",
    }[result.sink.kind]
    return f"{result.source.path}: {what}; {where}"
