"""Shared by bench_model.py and bench_rvaf_plus.py: a synthetic RVAF batch and the timing of one
training step and one ``predict`` (medians, CUDA-synchronised), plus the process's peak memory."""

from __future__ import annotations

import resource
import statistics
import time
from collections.abc import Callable

import torch

from rvaf_model.network.batch import Batch
from rvaf_model.network.model import RVAFModel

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


def median_seconds(fn: Callable[[], object], reps: int, device: str) -> float:
    """Median wall time of ``fn`` over ``reps`` calls after one warm-up call."""

    def sync() -> None:
        if device == "cuda":
            torch.cuda.synchronize()

    fn()
    samples = []
    for _ in range(reps):
        sync()
        start = time.perf_counter()
        fn()
        sync()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples)


def time_model(model: RVAFModel, batch_size: int, reps: int, device: str) -> tuple[float, float]:
    """(training step seconds, batch-1 predict seconds): forward, backward and a LAMB step over
    the trainable parameters on a synthetic batch; then ``predict`` (both stages)."""
    from pytorch_optimizer import Lamb

    config = model.config
    optimizer = Lamb([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    batch = synthetic_batch(
        batch_size, config.max_points, config.text_tokens, config.rotation_bins
    ).to(device)
    single = synthetic_batch(1, config.max_points, config.text_tokens, config.rotation_bins)
    single = single.to(device)

    def train_step() -> None:
        model.train()
        loss, _ = model(batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    step = median_seconds(train_step, reps, device)
    model.eval()
    latency = median_seconds(lambda: model.predict(single), reps, device)
    return step, latency


def peak_mib(device: str) -> float:
    """Peak CUDA memory allocated, or this process's peak resident memory, in MiB."""
    if device == "cuda":
        return torch.cuda.max_memory_allocated() / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
