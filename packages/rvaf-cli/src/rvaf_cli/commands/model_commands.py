"""``rvaf train``: train the RVAF policy on a dataset."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    from rvaf_model.config import RVAFConfig


def train_command(
    data: Annotated[Path, typer.Option("--data", "-d", help="Dataset directory (rvaf collect).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Run directory; resumed if it exists.")],
    preset: Annotated[
        str,
        typer.Option(
            "--preset",
            "-p",
            help="quickstart, paper, tiny, or RVAF++ (SAM2 + LoRA): paper_plus, "
            "quickstart_plus, tiny_plus.",
        ),
    ] = "quickstart",
    steps: Annotated[int | None, typer.Option("--steps", min=1, help="Override the steps.")] = None,
    attention: Annotated[
        str | None, typer.Option("--attention", help="amp, amp_no_cmrr or standard.")
    ] = None,
    seed: Annotated[int, typer.Option("--seed", min=0)] = 0,
    device: Annotated[str, typer.Option("--device", help="auto, cpu, cuda or cuda:N.")] = "auto",
    save_every: Annotated[int, typer.Option("--save-every", min=1)] = 500,
    include_failed: Annotated[
        bool,
        typer.Option(
            "--include-failed",
            help="Train on failed demonstrations (success = false) too; left out by default.",
        ),
    ] = False,
    encoder_weights: Annotated[
        str | None,
        typer.Option(
            "--encoder-weights",
            help="RVAF++ presets: SAM2 weights on disk (a save_pretrained or --local-dir "
            "download directory, a Hugging Face cache repo directory, or a repo id already in "
            "the local cache); remembered by the checkpoint. Never downloaded.",
        ),
    ] = None,
    overrides: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            help="FIELD=VALUE to change one field of the preset's config, e.g. "
            "--set zoom=3 --set coarse_to_fine=false (repeatable; values are JSON).",
        ),
    ] = None,
) -> None:
    """Train RVAF (one process, or many under torchrun) and write checkpoint/ and curves."""
    import dataclasses

    from rvaf_cli.errors import fail, refused
    from rvaf_core.dataset import DatasetError
    from rvaf_model.checkpoint.files import CheckpointError
    from rvaf_model.config import preset as make_preset
    from rvaf_model.config import with_overrides
    from rvaf_model.encoders.sam2_weights import Sam2WeightsError
    from rvaf_model.training.loop import (
        TrainingError,
        TrainOptions,
        check_device,
        check_output_directory,
        train,
    )

    # What costs nothing to check is checked before the data is loaded or a directory made.
    with refused(TrainingError):
        check_device(device)
        check_output_directory(out)
    try:
        config = make_preset(preset)
        if attention is not None:
            config = dataclasses.replace(config, attention=attention)
        config = with_overrides(config, overrides or [])
        if encoder_weights is not None:
            if config.sam2 is None:
                raise ValueError(f"--encoder-weights is for the RVAF++ presets, not {preset!r}")
            local = Path(encoder_weights).expanduser()
            location = str(local.resolve()) if local.exists() else encoder_weights
            config = dataclasses.replace(
                config, sam2=dataclasses.replace(config.sam2, weights=location)
            )
    except ValueError as error:
        fail(str(error))
    with refused(DatasetError):
        config = _scene_bounds_of_the_data(config, data, overrides or [])
    options = TrainOptions(
        data=data,
        out=out,
        steps=steps,
        seed=seed,
        device=device,
        save_every=save_every,
        include_failed=include_failed,
    )
    with refused(DatasetError, CheckpointError, TrainingError, Sam2WeightsError):
        result = train(config, options)
    loss = result.final_metrics.get("loss")
    loss_text = f"{loss:.4f}" if isinstance(loss, int | float) else "not recorded"
    if result.trained_steps == 0:
        typer.echo(
            f"nothing to train: the checkpoint is at step {result.steps}, the run ends at step "
            f"{steps or config.steps}; its last loss {loss_text}"
        )
    else:
        resumed = f", resumed at step {result.start_step}" if result.start_step else ""
        typer.echo(
            f"trained {result.trained_steps} steps (to step {result.steps}{resumed}) in "
            f"{result.seconds:.0f} s ({result.samples_per_second:.1f} samples/s); final loss "
            f"{loss_text}"
        )
    typer.echo(f"checkpoint: {out / 'checkpoint'}; curves: {out / 'loss_curve.png'}")


def _scene_bounds_of_the_data(config: RVAFConfig, data: Path, overrides: list[str]) -> RVAFConfig:
    """``config`` in the scene cube of the dataset (its ``dataset.json``), or in the config's
    own cube where that was chosen for this data: by ``--set scene_bounds=…``, or by a preset
    whose cube is a crop of the rvaf scene's (the ``suite`` preset's) when the data were
    recorded in the rvaf scene. A dataset from the bridge or from Meta-World has its own cube;
    training checks that the result lies inside the dataset's either way."""
    import dataclasses

    import numpy as np

    from rvaf_core.dataset import Dataset
    from rvaf_model.config import RVAFConfig as Config
    from rvaf_model.geometry.point_cloud import bounds_inside

    if any(o.partition("=")[0].strip() == "scene_bounds" for o in overrides):
        return config
    recorded = tuple(float(b) for b in Dataset(data).scene_bounds)
    if recorded == tuple(config.scene_bounds):
        return config
    rvaf_scene = Config.scene_bounds  # the field's default: the rvaf scene's cube
    in_the_rvaf_scene = np.allclose(recorded, rvaf_scene, rtol=0.0, atol=1e-9)
    if in_the_rvaf_scene and bounds_inside(config.scene_bounds, rvaf_scene):
        typer.echo(
            f"scene cube: the preset's {list(config.scene_bounds)}, a crop of the rvaf scene's"
        )
        return config
    typer.echo(
        f"scene cube from {data}: {list(recorded)} (the preset's: {list(config.scene_bounds)})"
    )
    return dataclasses.replace(config, scene_bounds=recorded)
