"""``rvaf import``: other formats into this project's dataset (``rvaf import rosbag``)."""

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
