"""``rvaf export``: this project's dataset in other formats (``rvaf export lerobot``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

export_app = typer.Typer(help="Write a dataset in another format.", no_args_is_help=True)

DEFAULT_FPS = 20  # rvaf_robot.lerobot_format.layout.DEFAULT_FPS (not imported: --help stays fast)


@export_app.command("lerobot")
def export_lerobot_command(
    dataset: Annotated[Path, typer.Argument(help="The dataset directory to export.")],
    out: Annotated[
        Path,
        typer.Option("--out", "-o", help="New (or empty) directory for the LeRobot dataset."),
    ],
    fps: Annotated[
        int,
        typer.Option(
            "--fps",
            min=1,
            help="Frame rate of the videos and of LeRobot's timestamp (frame_index / fps); "
            "the recorded times are kept in source_timestamp.",
        ),
    ] = DEFAULT_FPS,
) -> None:
    """Write DATASET as a LeRobotDataset v3.0 (parquet tables, lossless H.264 videos)."""
    from rvaf_cli.errors import refused
    from rvaf_core.dataset_format import DatasetError
    from rvaf_robot.extras import MissingExtraError
    from rvaf_robot.lerobot_format import LeRobotFormatError, export_lerobot

    with refused(LeRobotFormatError, DatasetError, MissingExtraError):
        summary = export_lerobot(dataset, out, fps=fps)
    typer.echo(
        f"wrote {summary.out}: {summary.episodes} episodes, {summary.frames} frames, "
        f"{summary.tasks} tasks, cameras {', '.join(summary.cameras)} ({summary.codec}, "
        f"{fps} fps)"
    )
