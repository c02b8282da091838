"""Training steps of a preset on synthetic batches: steps per second and peak memory.

The step is the training loop's (``rvaf_model.training.loop``): forward with the CMRR loss,
backward, gradient clipping and LAMB over every trainable parameter, on a synthetic batch of
the preset's size (``model_timing.synthetic_batch``: random clouds, instruction embeddings and
targets), so that no dataset is needed on the machine that runs it. ``--autocast bf16`` runs
the forward under bfloat16 autocast, as ``rvaf train`` does on CUDA.

Usage: ``uv run benchmarks/bench_train_steps.py [--preset paper] [--steps 200] [--device cuda]
[--autocast bf16] [--batch 8]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import torch
from model_timing import TEXT_DIM, peak_mib, synthetic_batch

from rvaf_model.config import preset
from rvaf_model.network.model import RVAFModel


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--autocast", choices=["none", "bf16"], default="none")
    parser.add_argument("--batch", type=int, help="per-device batch (default: the preset's)")
    args = parser.parse_args()
    from pytorch_optimizer import Lamb

    config = preset(args.preset)
    if args.batch is not None:
        config = dataclasses.replace(config, batch_size=args.batch)
    torch.manual_seed(0)
    model = RVAFModel(config, TEXT_DIM).to(args.device)
    optimizer = Lamb([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    batch = synthetic_batch(
        config.batch_size, config.max_points, config.text_tokens, config.rotation_bins
    ).to(args.device)
    autocast = args.autocast == "bf16"

    def step() -> float:
        model.train()
        with torch.autocast(args.device, dtype=torch.bfloat16, enabled=autocast):
            loss, _ = model(batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        optimizer.step()
        return float(loss.detach())

    for _ in range(args.warmup):
        step()
    if args.device == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
    start = time.perf_counter()
    loss = float("nan")
    for _ in range(args.steps):
        loss = step()  # float(): one synchronisation per step, as the training loop's metrics
    seconds = time.perf_counter() - start
    name = torch.cuda.get_device_name() if args.device == "cuda" else "CPU"
    print(
        f"{args.preset} preset, batch {config.batch_size}, {args.device} ({name}), autocast "
        f"{args.autocast}: {args.steps / seconds:.2f} steps/s "
        f"({config.batch_size * args.steps / seconds:.1f} samples/s) over {args.steps} steps, "
        f"peak memory {peak_mib(args.device):.0f} MiB, last loss {loss:.3f}"
    )


if __name__ == "__main__":
    main()
