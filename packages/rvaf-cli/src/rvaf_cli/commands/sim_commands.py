"""``rvaf tasks`` and ``rvaf collect``: the simulator's task suite and dataset collection."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer


def split_names(values: list[str] | None) -> list[str]:
    """Names given as repeated options and/or comma-separated lists."""
    names: list[str] = []
    for value in values or []:
        names += [name.strip() for name in value.split(",") if name.strip()]
    return names


def tasks_command(
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
) -> None:
    """List the registered simulation tasks."""
    from rvaf_sim.tasks.registry import get_task, task_names

    rows = []
    for name in task_names():
        task = get_task(name)
        rows.append(
            {
                "name": name,
                "variations": task.variation_count,
                "description": task.description,
                "success": task.success_rule,
            }
        )
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    width = max(len(r["name"]) for r in rows)
    typer.echo(f"{'task':<{width}}  variations  description")
    for r in rows:
        typer.echo(f"{r['name']:<{width}}  {r['variations']:>10}  {r['description']}")


def collect_command(
    tasks: Annotated[
        list[str],
        typer.Option("--tasks", "-t", help="Task names (repeat or comma-separate), or 'all'."),
    ],
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Dataset directory to create or resume.")
    ],
    episodes: Annotated[
        int, typer.Option("--episodes", "-n", min=1, help="Episodes per task.")
    ] = 10,
    workers: Annotated[int, typer.Option("--workers", "-j", min=1, help="Worker processes.")] = 1,
    video: Annotated[bool, typer.Option("--video", help="Also write an mp4 per episode.")] = False,
    seed: Annotated[
        int, typer.Option("--seed", min=0, help="Offset of the episodes' training-seed block.")
    ] = 0,
) -> None:
    """Record scripted demonstrations in simulation into a dataset (resumable)."""
    from rvaf_sim.collect import CollectConfig, collect
    from rvaf_sim.tasks.registry import UnknownTaskError, task_names

    names = split_names(tasks)
    if names == ["all"]:
        names = task_names()
    try:
        config = CollectConfig(
            tasks=tuple(names),
            episodes=episodes,
            out=out,
            workers=workers,
            video=video,
            seed_offset=seed,
        )
    except (UnknownTaskError, ValueError) as error:
        raise typer.BadParameter(str(error)) from None
    report = collect(config)
    typer.echo(
        f"{len(report.written)} episodes written, {report.skipped_existing} already there, "
        f"{len(report.failed)} failed, in {report.out}"
    )
    for outcome in report.failed:
        typer.echo(f"  failed: {outcome.task} episode {outcome.index}: {outcome.failure}")
    if report.failed:
        raise typer.Exit(code=1)
