"""RVAF++ cost: training throughput and inference latency with and without SAM2's encoder.

Each row pairs an RVAF preset with its RVAF++ twin (``tiny`` / ``tiny_plus``, ``quickstart`` /
``quickstart_plus``, optionally ``paper`` / ``paper_plus``). The encoder is randomly initialised
with the real classes and shapes (``test``, SAM2.1 Hiera-T, Hiera-B+: timing does not depend on
the weights' values), written with ``save_pretrained`` and loaded through the real loading code.
Per row, in a fresh process: training samples per second (forward, backward and a LAMB step on
the trainable parameters, synthetic batch, median of ``--reps``), batch-1 ``predict`` latency
(both stages), peak resident memory, and total / trainable parameter counts.

Usage: ``uv run benchmarks/bench_rvaf_plus.py [--presets tiny_plus quickstart_plus] [--reps 3]``
(add ``paper_plus --paper-batch 1`` where a GPU or much patience is at hand).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import torch
from model_timing import TEXT_DIM, median_seconds, peak_mib, time_model

from rvaf_model.config import preset
from rvaf_model.network.model import RVAFModel

ENCODER_OF = {"tiny_plus": "test", "quickstart_plus": "hiera-tiny", "paper_plus": "hiera-base-plus"}


def measure(name: str, batch_size: int, reps: int, device: str) -> dict:
    from rvaf_model.encoders.sam2_weights import save_random_encoder

    config = dataclasses.replace(preset(name), batch_size=batch_size)
    with tempfile.TemporaryDirectory() as scratch:
        if config.sam2 is not None:
            weights = save_random_encoder(Path(scratch) / "sam2", ENCODER_OF[name])
            sam2 = dataclasses.replace(config.sam2, weights=str(weights))
            config = dataclasses.replace(config, sam2=sam2)
        torch.manual_seed(0)
        model = RVAFModel(config, TEXT_DIM).to(device)
    trainable = [p for p in model.parameters() if p.requires_grad]
    step, latency = time_model(model, batch_size, reps, device)
    encoder_ms = 0.0
    if model.image_encoder is not None:  # the encoder alone, on one predict's 2 × v views
        rgb = torch.rand(2 * len(config.views), 3, config.image_size, config.image_size)
        with torch.no_grad():
            encoder = model.image_encoder
            encoder_ms = median_seconds(lambda: encoder(rgb.to(device)), reps, device) * 1e3
    peak = peak_mib(device)
    return {
        "preset": name,
        "batch": batch_size,
        "samples_per_s": batch_size / step,
        "step_s": step,
        "latency_ms": latency * 1e3,
        "encoder_ms": encoder_ms,
        "peak_mib": peak,
        "parameters": sum(p.numel() for p in model.parameters()),
        "trainable": sum(p.numel() for p in trainable),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["tiny_plus", "quickstart_plus"])
    parser.add_argument("--paper-batch", type=int, default=1, help="batch of paper/paper_plus")
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        name, batch, reps = args.child
        print(json.dumps(measure(name, int(batch), int(reps), args.device)))
        return
    print(
        f"torch {torch.__version__}, {args.device}, {torch.get_num_threads()} threads, "
        f"median of {args.reps}; each row in a fresh process (peak memory); random encoders"
    )
    print(
        "| preset | SAM2 encoder | batch | train samples/s | step s | batch-1 latency ms | "
        "of which SAM2 ms | peak MiB | parameters | trainable |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for plus in args.presets:
        if plus not in ENCODER_OF:
            parser.error(f"{plus!r} is not an RVAF++ preset; one of {sorted(ENCODER_OF)}")
        rows = {}
        for name in (plus.removesuffix("_plus"), plus):
            batch = args.paper_batch if name.startswith("paper") else preset(name).batch_size
            child = ["--device", args.device, "--child", name, str(batch), str(args.reps)]
            out = subprocess.run(
                [sys.executable, __file__, *child],
                capture_output=True,
                text=True,
                check=True,
            )
            row = rows[name] = json.loads(out.stdout.strip().splitlines()[-1])
            encoder = ENCODER_OF.get(name, "—")
            print(
                f"| {name} | {encoder} | {batch} | {row['samples_per_s']:.2f} | "
                f"{row['step_s']:.3f} | {row['latency_ms']:.0f} | {row['encoder_ms']:.0f} | "
                f"{row['peak_mib']:.0f} | {row['parameters'] / 1e6:.2f} M | "
                f"{row['trainable'] / 1e6:.2f} M |",
                flush=True,
            )
        base = rows[plus.removesuffix("_plus")]
        print(
            f"| {plus} / {plus.removesuffix('_plus')} | | | "
            f"{rows[plus]['step_s'] / base['step_s']:.2f}× step time | | "
            f"{rows[plus]['latency_ms'] / base['latency_ms']:.2f}× latency | | | | |"
        )


if __name__ == "__main__":
    main()
