"""``rvaf train``: train the RVAF policy on a dataset."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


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
    device: Annotated[str, typer.Option("--device", help="auto, cpu or cuda.")] = "auto",
    save_every: Annotated[int, typer.Option("--save-every", min=1)] = 500,
    encoder_weights: Annotated[
        str | None,
        typer.Option(
            "--encoder-weights",
            help="RVAF++ presets: SAM2 weights on disk (a save_pretrained or --local-dir "
            "download directory, a Hugging Face cache repo directory, or a repo id already in "
            "the local cache); remembered by the checkpoint. Never downloaded.",
        ),
    ] = None,
) -> None:
    """Train RVAF (one process, or many under torchrun) and write checkpoint/ and curves."""
    import dataclasses

    from rvaf_core.dataset import DatasetError
    from rvaf_model.config import preset as make_preset
    from rvaf_model.sam2_weights import Sam2WeightsError
    from rvaf_model.training import TrainOptions, train

    try:
        config = make_preset(preset)
        if attention is not None:
            config = dataclasses.replace(config, attention=attention)
        if encoder_weights is not None:
            if config.sam2 is None:
                raise ValueError(f"--encoder-weights is for the RVAF++ presets, not {preset!r}")
            local = Path(encoder_weights).expanduser()
            location = str(local.resolve()) if local.exists() else encoder_weights
            config = dataclasses.replace(
                config, sam2=dataclasses.replace(config.sam2, weights=location)
            )
    except ValueError as error:
        raise typer.BadParameter(str(error)) from None
    try:
        result = train(
            config,
            TrainOptions(
                data=data, out=out, steps=steps, seed=seed, device=device, save_every=save_every
            ),
        )
    except (DatasetError, Sam2WeightsError) as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(code=2) from None
    typer.echo(
        f"trained {result.steps} steps in {result.seconds:.0f} s "
        f"({result.samples_per_second:.1f} samples/s); final loss "
        f"{result.final_metrics.get('loss', float('nan')):.4f}"
    )
    typer.echo(f"checkpoint: {out / 'checkpoint'}; curves: {out / 'loss_curve.png'}")
