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


def chosen_tasks(values: list[str] | None, default: tuple[str, ...]) -> tuple[str, ...]:
    """Task names from ``--tasks`` (repeated or comma-separated), ``all`` for every registered
    task, ``default`` when none is given."""
    names = split_names(values)
    if names == ["all"]:
        from rvaf_sim.tasks.registry import task_names

        return tuple(task_names())
    return tuple(names) or default


SUITES = ("rvaf", "metaworld")


def tasks_command(
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
    suite: Annotated[
        str,
        typer.Option(
            "--suite", help="'rvaf' (this project's tasks) or 'metaworld' (its 50, by difficulty)."
        ),
    ] = "rvaf",
) -> None:
    """List the tasks of a suite: the registered simulation tasks, or Meta-World's."""
    if suite not in SUITES:
        from rvaf_cli.errors import fail

        fail(f"--suite must be one of {', '.join(SUITES)}, got {suite!r}")
    if suite == "metaworld":
        _list_metaworld_tasks(as_json)
        return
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


def _list_metaworld_tasks(as_json: bool) -> None:
    from rvaf_sim.metaworld.suite import DIFFICULTIES, MT10, TASKS

    rows = [
        {
            "name": task.name,
            "difficulty": task.difficulty,
            "mt10": task.name in MT10,
            "instruction": task.instruction,
        }
        for group in DIFFICULTIES
        for task in TASKS.values()
        if task.difficulty == group
    ]
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    width = max(len(r["name"]) for r in rows)
    typer.echo(f"{'task':<{width}}  difficulty  MT10  instruction")
    for r in rows:
        mark = "yes" if r["mt10"] else ""
        typer.echo(f"{r['name']:<{width}}  {r['difficulty']:<10}  {mark:<4}  {r['instruction']}")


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
    cameras: Annotated[
        list[str] | None,
        typer.Option("--cameras", help="Cameras to record (default: the rig's four)."),
    ] = None,
    robot: Annotated[
        str | None,
        typer.Option(
            "--robot",
            help="Record from the bridge: 'sim' (the expert teaches a simulated robot) or a "
            "robot JSON file (a person teaches the real arm).",
        ),
    ] = None,
    instruction: Annotated[
        str | None, typer.Option("--instruction", "-i", help="Real robot: the task's instruction.")
    ] = None,
    suite: Annotated[
        str,
        typer.Option(
            "--suite",
            help="'rvaf' (this project's tasks) or 'metaworld' (Meta-World's scripted experts, "
            "in suites/metaworld's environment; --tasks takes names, mt10, a group or all).",
        ),
    ] = "rvaf",
    merge_tolerance: Annotated[
        float | None,
        typer.Option(
            "--merge-tolerance",
            min=0.0,
            help="Meta-World: consecutive keyframes with one gripper state closer than this "
            "(metres) are merged to the last (default 0.005).",
        ),
    ] = None,
    path_tolerance: Annotated[
        float | None,
        typer.Option(
            "--path-tolerance",
            min=0.0,
            help="Meta-World: drop keyframes closer than this (metres) to the straight path "
            "between their neighbours (default: keep them).",
        ),
    ] = None,
    path_replay_check: Annotated[
        bool,
        typer.Option(
            "--path-replay-check",
            help="Meta-World, with --path-tolerance: replay each demonstration's simplified "
            "keyframes and, where they no longer solve the instance, keep the merged ones.",
        ),
    ] = False,
    between_frames: Annotated[
        int | None,
        typer.Option(
            "--between-frames",
            min=0,
            max=8,
            help="Meta-World: also store this many frames of each motion between keyframes, "
            "for `rvaf train --set between_keyframe_samples=true` (default 0).",
        ),
    ] = None,
) -> None:
    """Record demonstrations into a dataset (resumable): scripted in simulation, or from the
    bridge with --robot."""
    if suite not in SUITES:
        from rvaf_cli.errors import fail

        fail(f"--suite must be one of {', '.join(SUITES)}, got {suite!r}")
    if suite == "metaworld":
        _collect_metaworld(
            tasks,
            episodes,
            out,
            seed,
            robot,
            cameras,
            video,
            workers,
            merge_tolerance,
            path_tolerance,
            path_replay_check,
            between_frames,
        )
        return
    from rvaf_cli.errors import fail, refused

    if merge_tolerance is not None:
        fail("--merge-tolerance is for --suite metaworld; the rvaf suite's recorder merges at 5 mm")
    if path_tolerance is not None:
        fail("--path-tolerance is for --suite metaworld; the rvaf suite keeps every keyframe")
    if path_replay_check:
        fail("--path-replay-check is for --suite metaworld with --path-tolerance")
    if between_frames is not None:
        fail("--between-frames is for --suite metaworld; the rvaf suite stores keyframes only")
    from rvaf_cli.output_checks import OutputPathError, check_dataset_output
    from rvaf_core.dataset import DatasetError
    from rvaf_sim.camera_rig import CAMERA_NAMES, CameraRigConfig
    from rvaf_sim.collect import CollectConfig, collect
    from rvaf_sim.simulation import SimConfig
    from rvaf_sim.tasks.registry import UnknownTaskError, get_task, task_names

    names = split_names(tasks)
    if names == ["all"]:
        names = task_names()
    chosen = tuple(split_names(cameras)) or CAMERA_NAMES
    if robot is not None:
        _collect_from_bridge(robot, names, episodes, out, chosen, seed, instruction)
        return
    try:
        config = CollectConfig(
            tasks=tuple(names),
            episodes=episodes,
            out=out,
            workers=workers,
            video=video,
            seed_offset=seed,
            sim=SimConfig(rig=CameraRigConfig(cameras=chosen)),
        )
        for name in names:
            get_task(name)
    except (UnknownTaskError, ValueError) as error:
        fail(str(error))
    rig = config.sim.rig
    # Everything about --out is checked before the first episode is recorded (and before the
    # writer makes a directory), so that a refusal leaves the file system as it was.
    with refused(DatasetError, OutputPathError):
        check_dataset_output(out, cameras=rig.cameras, image_size=(rig.height, rig.width))
        report = collect(config)
    typer.echo(
        f"{len(report.written)} episodes written, {report.skipped_existing} already there, "
        f"{len(report.failed)} failed, in {report.out}"
    )
    for outcome in report.failed:
        typer.echo(f"  failed: {outcome.task} episode {outcome.index}: {outcome.failure}")
    if report.failed:
        raise typer.Exit(code=1)


def _collect_from_bridge(
    robot: str,
    tasks: list[str],
    episodes: int,
    out: Path,
    cameras: tuple[str, ...],
    seed: int,
    instruction: str | None,
) -> None:
    from rvaf_cli.errors import fail, refused
    from rvaf_cli.output_checks import OutputPathError, check_dataset_output
    from rvaf_core.dataset import DatasetError
    from rvaf_robot.robot_config import RobotConfig, RobotConfigError
    from rvaf_sim.camera_rig import CameraRigConfig
    from rvaf_sim.tasks.registry import UnknownTaskError, get_task

    if robot == "sim":
        try:
            rig = CameraRigConfig(cameras=cameras)
            for name in tasks:
                get_task(name)
        except (UnknownTaskError, ValueError) as error:
            fail(str(error))
        with refused(DatasetError, OutputPathError):
            check_dataset_output(out, cameras=rig.cameras, image_size=(rig.height, rig.width))
        from rvaf_cli.workflows.bridge_collect import collect_sim_over_bridge

        with refused(DatasetError):
            try:
                report = collect_sim_over_bridge(
                    tuple(tasks), episodes, out, cameras=cameras, seed_offset=seed, echo=typer.echo
                )
            except (TimeoutError, RuntimeError) as error:  # the simulated robot did not start
                typer.echo(f"collect failed: {' '.join(str(error).split())}", err=True)
                raise typer.Exit(1) from None
    else:
        if len(tasks) != 1 or instruction is None:
            fail("a real robot records one --tasks NAME with an --instruction")
        # The robot file and --out are checked before the robot is connected; the image size
        # is known only from the first frame, so the writer checks that one itself.
        with refused(RobotConfigError, DatasetError, OutputPathError):
            config = RobotConfig.load(Path(robot))
            if not config.cameras:
                raise RobotConfigError(f"robot file {robot}: name the 'cameras' to record")
            check_dataset_output(out, cameras=config.cameras)
        from rvaf_cli.workflows.bridge_collect import collect_real_over_bridge
        from rvaf_robot.arm.interface import ArmError
        from rvaf_sim.scene import SCENE_BOUNDS

        # Inside refused(), which would take a TimeoutError (an OSError) for bad input.
        with refused(DatasetError):
            try:
                report = collect_real_over_bridge(
                    config,
                    tasks[0],
                    instruction,
                    episodes,
                    out,
                    scene_bounds=SCENE_BOUNDS,
                    echo=typer.echo,
                )
            except (ArmError, TimeoutError) as error:  # no robot there, or it stopped
                typer.echo(f"collect failed: {' '.join(str(error).split())}", err=True)
                raise typer.Exit(1) from None
    typer.echo(
        f"{len(report.written)} episodes written, {report.skipped_existing} already there, "
        f"{len(report.failed)} failed, in {out}; {report.dropped_frames} frames dropped "
        f"(no state within the bound), largest frame-state gap {report.max_gap * 1000:.1f} ms"
    )
    for task, index, failure in report.failed:
        typer.echo(f"  failed: {task} episode {index}: {failure}")
    if report.failed:
        raise typer.Exit(code=1)


def _collect_metaworld(
    tasks: list[str],
    episodes: int,
    out: Path,
    seed: int,
    robot: str | None,
    cameras: list[str] | None,
    video: bool,
    workers: int,
    merge_tolerance: float | None,
    path_tolerance: float | None,
    path_replay_check: bool,
    between_frames: int | None,
) -> None:
    from rvaf_cli.errors import fail
    from rvaf_cli.workflows.metaworld_suite import MetaWorldSuiteError, collect_metaworld_demos
    from rvaf_sim.metaworld.suite import UnknownMetaWorldTaskError, chosen_metaworld_tasks

    unsupported = [
        flag
        for flag, given in (
            ("--robot", robot is not None),
            ("--cameras", bool(cameras)),
            ("--video", video),
            ("--workers", workers != 1),
        )
        if given
    ]
    if unsupported:
        fail(f"--suite metaworld records its own four cameras in one process; drop {unsupported}")
    if path_replay_check and path_tolerance is None:
        fail("--path-replay-check checks the path rule's keyframes: give --path-tolerance too")
    try:
        names = chosen_metaworld_tasks(split_names(tasks))
        status = collect_metaworld_demos(
            names,
            episodes,
            out,
            seed=seed,
            merge_tolerance=merge_tolerance,
            path_tolerance=path_tolerance,
            path_replay_check=path_replay_check,
            between_frames=between_frames,
        )
    except (UnknownMetaWorldTaskError, MetaWorldSuiteError) as error:
        fail(str(error))
    if status != 0:
        raise typer.Exit(code=status)
    typer.echo(f"Meta-World demonstrations of {len(names)} tasks in {out}")
