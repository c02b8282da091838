"""``rvaf import``: other formats into this project's dataset (``rvaf import rosbag``,
``rvaf import lerobot``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

import_app = typer.Typer(
    help="Bring recordings in another format into a dataset.", no_args_is_help=True
)


@import_app.command("rosbag")
def import_rosbag_command(
    bag: Annotated[
        Path, typer.Argument(help="A ROS 2 bag directory (sqlite3 or MCAP) or a ROS 1 .bag.")
    ],
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Dataset directory to create or add to.")
    ],
    task: Annotated[str, typer.Option("--task", help="Task name of the demonstration.")],
    instruction: Annotated[
        str, typer.Option("--instruction", "-i", help="What the robot was asked to do.")
    ],
    mapping: Annotated[
        Path,
        typer.Option(
            "--mapping",
            "-m",
            help="JSON file naming the bag's camera, joint-state and gripper topics and frames "
            "(format: rvaf_robot.rosbag_import.mapping).",
        ),
    ],
) -> None:
    """One bag = one demonstration: align by time, find keyframes, write the episode."""
    from rvaf_cli.errors import refused
    from rvaf_core.dataset_format import DatasetError
    from rvaf_robot.rosbag_import.errors import BagError
    from rvaf_robot.rosbag_import.importer import import_rosbag
    from rvaf_robot.rosbag_import.mapping import BagMapping, MappingError

    with refused(MappingError, BagError, DatasetError):
        episode = import_rosbag(
            bag, BagMapping.load(mapping), out, task=task, instruction=instruction
        )
    typer.echo(f"wrote {episode}")


def _scene_bounds(text: str | None) -> tuple[float, ...] | None:
    if text is None:
        return None
    from rvaf_cli.errors import fail

    try:
        bounds = tuple(float(v) for v in text.split(","))
    except ValueError:
        bounds = ()
    if len(bounds) != 6:
        fail(f"--scene-bounds must be six comma-separated numbers (metres), got {text!r}")
    return bounds


@import_app.command("lerobot")
def import_lerobot_command(
    source: Annotated[Path, typer.Argument(help="A LeRobotDataset v3.0 directory.")],
    out: Annotated[
        Path, typer.Option("--out", "-o", help="New (or empty) directory for the dataset.")
    ],
    task: Annotated[
        str | None,
        typer.Option(
            "--task",
            help="Task name for episodes that record none (an rvaf export records it; "
            "default: the directory's name).",
        ),
    ] = None,
    scene_bounds: Annotated[
        str | None,
        typer.Option(
            "--scene-bounds",
            help="x_min,y_min,z_min,x_max,y_max,z_max in metres (base frame), for a dataset "
            "that does not record them.",
        ),
    ] = None,
) -> None:
    """A LeRobot dataset with depth, camera parameters, tool pose and gripper → a dataset."""
    from rvaf_cli.errors import refused
    from rvaf_core.dataset_format import DatasetError
    from rvaf_robot.extras import MissingExtraError
    from rvaf_robot.lerobot_format import LeRobotFormatError, import_lerobot

    bounds = _scene_bounds(scene_bounds)
    with refused(LeRobotFormatError, DatasetError, MissingExtraError):
        summary = import_lerobot(source, out, task=task, scene_bounds=bounds)
    typer.echo(
        f"wrote {summary.out}: {summary.episodes} episodes, {summary.frames} stored frames, "
        f"{summary.keyframes} keyframes (from {summary.keyframes_from}), cameras "
        f"{', '.join(summary.cameras)}"
    )
