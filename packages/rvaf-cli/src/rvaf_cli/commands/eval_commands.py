"""``rvaf eval`` and ``rvaf quickstart``."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated

import typer

from rvaf_cli.commands.sim_commands import chosen_tasks, split_names
from rvaf_cli.errors import fail
from rvaf_cli.workflows.quickstart import DEFAULT_DEMOS
from rvaf_core.seeds import EvalSplit, check_eval_split

TASKS_HELP = "Task names (repeat or comma-separate), or 'all'."

SplitOption = Annotated[
    str,
    typer.Option(
        "--split",
        help="Evaluation episodes: 'test' (reported figures) or 'val' (choosing recipes).",
    ),
]


def evaluation_split(name: str) -> EvalSplit:
    """``--split``'s value, or a one-line refusal naming the evaluation splits."""
    try:
        return check_eval_split(name)
    except ValueError as error:
        fail(str(error))


def eval_command(
    checkpoint: Annotated[Path, typer.Option("--checkpoint", "-c", help="Checkpoint directory.")],
    tasks: Annotated[list[str], typer.Option("--tasks", "-t", help="Task names or 'all'.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Where results go.")] = Path("eval"),
    episodes: Annotated[int, typer.Option("--episodes", "-n", min=1)] = 25,
    runs: Annotated[
        int | None, typer.Option("--runs", min=1, help="Runs per episode (rvaf suite; 4).")
    ] = None,
    max_steps: Annotated[
        int, typer.Option("--max-steps", min=1, help="Keyframes per episode at most.")
    ] = 25,
    split: SplitOption = "test",
    video: Annotated[bool, typer.Option("--video", help="An mp4 per episode.")] = False,
    save_predictions: Annotated[
        bool,
        typer.Option(
            "--save-predictions",
            help="Store each step's heatmaps and virtual views under predictions/ (for rvaf view).",
        ),
    ] = False,
    device: Annotated[str, typer.Option("--device")] = "cpu",
    encoder_weights: Annotated[
        Path | None,
        typer.Option(
            "--encoder-weights",
            help="RVAF++: SAM2 weights here instead of where the checkpoint remembers them.",
        ),
    ] = None,
    suite: Annotated[
        str,
        typer.Option(
            "--suite",
            help="'rvaf' or 'metaworld' (its instances in suites/metaworld's environment, the "
            "policy served to it on loopback; one run per instance).",
        ),
    ] = "rvaf",
    grid_refinement: Annotated[
        int | None,
        typer.Option(
            "--grid-refinement",
            min=1,
            help="Decode each stage's point on a lattice this many times finer than the "
            "checkpoint's grid, around its best grid point (1: the grid point; default: the "
            "checkpoint's setting).",
        ),
    ] = None,
    stage2_passes: Annotated[
        int | None,
        typer.Option(
            "--stage2-passes",
            min=1,
            help="Run stage 2 this many times, each around the previous pass's point (1: once, "
            "as in training; default: the checkpoint's setting).",
        ),
    ] = None,
) -> None:
    """Evaluate a checkpoint on unseen episodes: success mean ± std per task over runs."""
    if suite == "metaworld":
        _eval_metaworld(
            checkpoint,
            tasks,
            out,
            episodes,
            runs,
            max_steps,
            split,
            video,
            save_predictions,
            device,
            encoder_weights,
            grid_refinement,
            stage2_passes,
        )
        return
    if suite != "rvaf":
        fail(f"--suite must be rvaf or metaworld, got {suite!r}")
    runs = 4 if runs is None else runs
    from rvaf_cli.errors import refused
    from rvaf_model.checkpoint.files import CheckpointError
    from rvaf_model.encoders.sam2_weights import Sam2WeightsError
    from rvaf_model.policy import RVAFPolicy
    from rvaf_sim.camera_rig import CAMERA_NAMES, CameraRigConfig
    from rvaf_sim.evaluation import EvalConfig, evaluate
    from rvaf_sim.tasks.registry import UnknownTaskError, get_task

    names = list(chosen_tasks(tasks, ()))
    try:
        for name in names:
            get_task(name)
        config = EvalConfig(
            tasks=tuple(names),
            episodes=episodes,
            runs=runs,
            max_steps=max_steps,
            video=video,
            save_predictions=save_predictions,
            split=evaluation_split(split),
        )
    except (UnknownTaskError, ValueError) as error:
        fail(str(error))
    device, cameras = _device_and_cameras(device, out, checkpoint)
    if cameras is not None:  # render exactly the cameras the model was trained on
        try:
            rig = CameraRigConfig(cameras=cameras)
        except ValueError:
            fail(
                f"{checkpoint / 'training.json'}: the checkpoint was trained on cameras "
                f"{list(cameras)}; the simulator renders {list(CAMERA_NAMES)}"
            )
        config = dataclasses.replace(config, sim=dataclasses.replace(config.sim, rig=rig))
    with refused(CheckpointError, Sam2WeightsError):
        policy = RVAFPolicy.from_checkpoint(
            checkpoint,
            device=device,
            encoder_weights=encoder_weights,
            grid_refinement=grid_refinement,
            stage2_passes=stage2_passes,
        )
    evaluated: object = policy
    if save_predictions:  # the heatmaps and views come from the policy, attention from here
        from rvaf_cli.workflows.attention_diagnostics import AttentionDiagnostics

        evaluated = AttentionDiagnostics(policy)
    report = evaluate(evaluated, config, out=out)
    typer.echo(report.markdown())
    typer.echo(f"results: {out / 'results.md'}, {out / 'results.json'}")
    if save_predictions:
        typer.echo(f"predictions: {out / 'predictions'} (rvaf view {out})")


def _device_and_cameras(
    device: str, out: Path, checkpoint: Path
) -> tuple[str, tuple[str, ...] | None]:
    """The device to run on and the cameras the checkpoint was trained on (None: not recorded);
    refuses a bad device, an output directory that cannot be written, a broken checkpoint."""
    from rvaf_cli.errors import refused
    from rvaf_model.checkpoint.files import CheckpointError
    from rvaf_model.checkpoint.training_state import training_cameras
    from rvaf_model.training.loop import (
        TrainingError,
        check_device,
        check_output_directory,
        resolve_device,
    )

    with refused(TrainingError):
        resolved = resolve_device(check_device(device))
        check_output_directory(out)
    with refused(CheckpointError):
        return resolved, training_cameras(checkpoint)


def _eval_metaworld(
    checkpoint: Path,
    tasks: list[str],
    out: Path,
    episodes: int,
    runs: int | None,
    max_steps: int,
    split: str,
    video: bool,
    save_predictions: bool,
    device: str,
    encoder_weights: Path | None,
    grid_refinement: int | None,
    stage2_passes: int | None,
) -> None:
    from rvaf_cli.errors import refused
    from rvaf_cli.workflows.metaworld_suite import MetaWorldSuiteError, evaluate_metaworld_policy
    from rvaf_model.checkpoint.files import CheckpointError
    from rvaf_model.encoders.sam2_weights import Sam2WeightsError
    from rvaf_model.policy import RVAFPolicy
    from rvaf_sim.metaworld.suite import UnknownMetaWorldTaskError, chosen_metaworld_tasks

    unsupported = [
        flag
        for flag, given in (
            ("--runs", runs is not None),
            ("--video", video),
            ("--save-predictions", save_predictions),
        )
        if given
    ]
    if unsupported:
        fail(
            f"--suite metaworld runs each instance once, without videos or predictions: drop "
            f"{unsupported}"
        )
    try:
        names = chosen_metaworld_tasks(split_names(tasks))
        chosen_split = evaluation_split(split)
    except UnknownMetaWorldTaskError as error:
        fail(str(error))
    device, cameras = _device_and_cameras(device, out, checkpoint)
    with refused(CheckpointError, Sam2WeightsError):
        policy = RVAFPolicy.from_checkpoint(
            checkpoint,
            device=device,
            encoder_weights=encoder_weights,
            grid_refinement=grid_refinement,
            stage2_passes=stage2_passes,
        )
    with refused(MetaWorldSuiteError, ConnectionError):
        status = evaluate_metaworld_policy(
            policy,
            f"rvaf checkpoint {checkpoint}",
            names,
            out,
            episodes=episodes,
            split=chosen_split,
            max_keyframes=max_steps,
            cameras=cameras,
            image_size=None,
        )
    if status != 0:
        raise typer.Exit(code=status)
    typer.echo(f"results: {out / 'results.md'}, {out / 'results.json'}")


def quickstart_command(
    out: Annotated[Path, typer.Option("--out", "-o")] = Path("runs/quickstart"),
    tasks: Annotated[list[str] | None, typer.Option("--tasks", "-t", help=TASKS_HELP)] = None,
    episodes: Annotated[
        int, typer.Option("--episodes", min=1, help="Demos per task.")
    ] = DEFAULT_DEMOS,
    preset: Annotated[str, typer.Option("--preset")] = "quickstart",
    steps: Annotated[int | None, typer.Option("--steps", min=1)] = None,
    eval_episodes: Annotated[int, typer.Option("--eval-episodes", min=1)] = 10,
    split: SplitOption = "test",
    max_steps: Annotated[int, typer.Option("--max-steps", min=1)] = 10,
    workers: Annotated[int, typer.Option("--workers", min=1)] = 2,
    video: Annotated[bool, typer.Option("--video/--no-video")] = True,
) -> None:
    """Collect demonstrations, train the quickstart preset, evaluate on unseen episodes."""
    from rvaf_cli.workflows.quickstart import DEFAULT_TASKS, QuickstartConfig, run_quickstart

    config = QuickstartConfig(
        out=out,
        tasks=chosen_tasks(tasks, DEFAULT_TASKS),
        episodes=episodes,
        preset=preset,
        steps=steps,
        eval_episodes=eval_episodes,
        eval_split=evaluation_split(split),
        max_steps=max_steps,
        workers=workers,
        video=video,
    )
    result = run_quickstart(config)
    typer.echo("")
    typer.echo(result.markdown)
    total = sum(result.seconds.values())
    typer.echo(
        "time: "
        + ", ".join(f"{k} {v:.0f} s" for k, v in result.seconds.items())
        + f", total {total / 60:.1f} min"
    )
    typer.echo(f"checkpoint: {result.checkpoint}")
    typer.echo(f"loss curve: {result.loss_curve}")
    typer.echo(f"results:    {result.results_md}, {result.results_json}")
    typer.echo(f"videos:     {result.videos}")


def ablate_command(
    out: Annotated[Path, typer.Option("--out", "-o")] = Path("runs/ablation"),
    tasks: Annotated[list[str] | None, typer.Option("--tasks", "-t", help=TASKS_HELP)] = None,
    episodes: Annotated[
        int, typer.Option("--episodes", min=1, help="Demos per task.")
    ] = DEFAULT_DEMOS,
    seeds: Annotated[int, typer.Option("--seeds", min=1, help="Training seeds per row.")] = 3,
    variants: Annotated[
        list[str] | None,
        typer.Option("--variants", help="Rows to run: amp, amp_no_cmrr, standard (default all)."),
    ] = None,
    preset: Annotated[str, typer.Option("--preset")] = "quickstart",
    steps: Annotated[int | None, typer.Option("--steps", min=1)] = None,
    eval_episodes: Annotated[int, typer.Option("--eval-episodes", min=1)] = 10,
    split: SplitOption = "test",
    max_steps: Annotated[
        int,
        typer.Option(
            "--max-steps",
            min=1,
            help="Keyframe steps per episode: at least the longest demonstration's keyframes "
            "(10 covers the quickstart tasks; the whole suite needs 25, stack_blocks up to 24).",
        ),
    ] = 10,
    attention_episodes: Annotated[int, typer.Option("--attention-episodes", min=1)] = 3,
) -> None:
    """Table II rows 1–3 (amp, amp_no_cmrr, standard) at the same budget, with a per-task
    table in Table I's layout (--tasks all --variants amp,standard: the whole suite); writes
    ablation.md/.json/.png under --out. Run it again to finish an interrupted ablation:
    finished runs are reused and an interrupted training resumes."""
    from rvaf_cli.workflows.ablation import (
        VARIANTS,
        AblationConfig,
        AblationSettingsError,
        ablation_markdown,
        run_ablation,
    )
    from rvaf_cli.workflows.quickstart import DEFAULT_TASKS

    try:
        config = AblationConfig(
            out=out,
            tasks=chosen_tasks(tasks, DEFAULT_TASKS),
            episodes=episodes,
            variants=tuple(split_names(variants)) or VARIANTS,
            seeds=tuple(range(seeds)),
            preset=preset,
            steps=steps,
            eval_episodes=eval_episodes,
            eval_split=evaluation_split(split),
            max_steps=max_steps,
            attention_episodes=attention_episodes,
        )
        rows = run_ablation(config)
    except AblationSettingsError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(code=2) from None
    typer.echo(ablation_markdown(config, rows))
    typer.echo(f"written: {out / 'ablation.md'}, {out / 'ablation.json'}, {out / 'ablation.png'}")
