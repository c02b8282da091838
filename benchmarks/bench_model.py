"""RVAF training throughput and inference latency, AmpAttention vs standard attention.

For each preset and attention variant, in one run: training samples per second (forward,
backward and a LAMB step on a synthetic batch, median of ``--reps``), inference latency at
batch 1 (``RVAFModel.predict``, both stages), and the peak resident memory of a fresh process
doing both. The paper measured +14% training time for AmpAttention over standard attention.

Usage: ``uv run benchmarks/bench_model.py [--presets quickstart paper] [--paper-batch 2]
[--attentions amp amp_no_cmrr standard]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys

import torch
from model_timing import TEXT_DIM, peak_mib, time_model

from rvaf_model.config import preset
from rvaf_model.network.model import RVAFModel


def measure(preset_name: str, attention: str, batch_size: int, reps: int, device: str) -> dict:
    config = dataclasses.replace(preset(preset_name), attention=attention, batch_size=batch_size)
    torch.manual_seed(0)
    model = RVAFModel(config, TEXT_DIM).to(device)
    step, latency = time_model(model, batch_size, reps, device)
    peak = peak_mib(device)
    return {
        "preset": preset_name,
        "attention": attention,
        "batch": batch_size,
        "samples_per_s": batch_size / step,
        "step_s": step,
        "latency_ms": latency * 1e3,
        "peak_mib": peak,
        "parameters": sum(p.numel() for p in model.parameters()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["quickstart", "paper"])
    parser.add_argument("--paper-batch", type=int, default=2, help="batch of the paper preset")
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument(
        "--attentions",
        nargs="+",
        default=["amp", "standard"],
        choices=["amp", "amp_no_cmrr", "standard"],
        help="attention variants to time (the ratios are against standard when it is listed)",
    )
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        name, attention, batch, reps = args.child
        print(json.dumps(measure(name, attention, int(batch), int(reps), args.device)))
        return
    print(
        f"torch {torch.__version__}, {args.device}, {torch.get_num_threads()} threads, "
        f"median of {args.reps}; each row in a fresh process (peak memory)"
    )
    print(
        "| preset | attention | batch | train samples/s | step s | batch-1 latency ms | "
        "peak MiB | parameters |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for name in args.presets:
        batch = args.paper_batch if name == "paper" else preset(name).batch_size
        rows = {}
        for attention in args.attentions:
            out = subprocess.run(
                [
                    sys.executable,
                    __file__,
                    "--device",
                    args.device,
                    "--child",
                    name,
                    attention,
                    str(batch),
                    str(args.reps),
                ],
                capture_output=True,
                text=True,
                check=True,
            )
            row = json.loads(out.stdout.strip().splitlines()[-1])
            rows[attention] = row
            print(
                f"| {name} | {attention} | {batch} | {row['samples_per_s']:.2f} | "
                f"{row['step_s']:.3f} | {row['latency_ms']:.0f} | {row['peak_mib']:.0f} | "
                f"{row['parameters'] / 1e6:.2f} M |",
                flush=True,
            )
        if "standard" not in rows:
            continue
        baseline = rows["standard"]
        for attention, row in rows.items():
            if attention == "standard":
                continue
            print(
                f"| {name} | {attention} / standard | | | "
                f"{row['step_s'] / baseline['step_s']:.2f}× | "
                f"{row['latency_ms'] / baseline['latency_ms']:.2f}× | | |"
            )


if __name__ == "__main__":
    main()
