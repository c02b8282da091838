"""RVAF training throughput and inference latency, AmpAttention vs standard attention.

For each preset and attention variant, in one run: training samples per second (forward,
backward and a LAMB step on a synthetic batch, median of ``--reps``), inference latency at
batch 1 (``RVAFModel.predict``, both stages), and the peak resident memory of a fresh process
doing both. The paper measured +14% training time for AmpAttention over standard attention.

Usage: ``uv run benchmarks/bench_model.py [--presets quickstart paper] [--paper-batch 2]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import statistics
import subprocess
import sys
import time

import torch

from rvaf_model.batch import Batch
from rvaf_model.config import preset
from rvaf_model.model import RVAFModel

TEXT_DIM = 384  # MiniLM's width


def synthetic_batch(b: int, points: int, tokens: int, bins: int) -> Batch:
    g = torch.Generator().manual_seed(0)
    return Batch(
        points=torch.rand(b, points, 3, generator=g) * 1.8 - 0.9,
        colours=torch.rand(b, points, 3, generator=g),
        valid=torch.ones(b, points, dtype=torch.bool),
        text=torch.randn(b, tokens, TEXT_DIM, generator=g),
        text_mask=torch.ones(b, tokens, dtype=torch.bool),
        proprio=torch.rand(b, 2, generator=g),
        target_position=torch.rand(b, 3, generator=g) * 1.2 - 0.6,
        rotation_bins=torch.randint(0, bins, (b, 3), generator=g),
        gripper_open=torch.randint(0, 2, (b,), generator=g),
        ignore_collisions=torch.randint(0, 2, (b,), generator=g),
    )


def measure(preset_name: str, attention: str, batch_size: int, reps: int, device: str) -> dict:
    from pytorch_optimizer import Lamb

    config = dataclasses.replace(preset(preset_name), attention=attention, batch_size=batch_size)
    torch.manual_seed(0)
    model = RVAFModel(config, TEXT_DIM).to(device)
    optimizer = Lamb(model.parameters(), lr=1e-4)
    batch = synthetic_batch(
        batch_size, config.max_points, config.text_tokens, config.rotation_bins
    ).to(device)
    single = synthetic_batch(1, config.max_points, config.text_tokens, config.rotation_bins).to(
        device
    )

    def sync() -> None:
        if device == "cuda":
            torch.cuda.synchronize()

    def train_step() -> None:
        model.train()
        loss, _ = model(batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    def timed(fn) -> float:
        fn()  # warm-up
        samples = []
        for _ in range(reps):
            sync()
            start = time.perf_counter()
            fn()
            sync()
            samples.append(time.perf_counter() - start)
        return statistics.median(samples)

    step = timed(train_step)
    model.eval()
    latency = timed(lambda: model.predict(single))
    peak = (
        torch.cuda.max_memory_allocated() / 2**20
        if device == "cuda"
        else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    )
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
        for attention in ("amp", "standard"):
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
        ratio = rows["amp"]["step_s"] / rows["standard"]["step_s"]
        print(
            f"| {name} | amp / standard training time | | {ratio:.2f}× | | "
            f"{rows['amp']['latency_ms'] / rows['standard']['latency_ms']:.2f}× | | |"
        )


if __name__ == "__main__":
    main()
