"""Training RVAF: one CPU process, or many GPUs with PyTorch DDP launched by ``torchrun``.

The global batch of step s is drawn from a generator seeded by (seed, s), and every sample's
augmentation from (seed, s, position in the global batch): the data a step sees depends on
nothing but the seed and the step, so a resumed run continues exactly where it stopped, and
N processes see together exactly the batch one process would (each takes its slice). DDP
averages the gradients of the slices, which equals the gradient of the global batch.
"""

from __future__ import annotations

import csv
import io
import logging
import os
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from rvaf_core.dataset import Dataset, DatasetError
from rvaf_core.dataset_files import write_bytes_atomic
from rvaf_model.augmentation import augment
from rvaf_model.checkpoint import (
    load_optimizer,
    load_training_state,
    load_weights,
    save_checkpoint,
    set_rng_state,
)
from rvaf_model.config import RVAFConfig
from rvaf_model.model import RVAFModel
from rvaf_model.schedule import learning_rate_factor
from rvaf_model.targets import quaternion_to_bins
from rvaf_model.text_encoder import make_text_encoder
from rvaf_model.training_data import Sample, collate, load_samples

logger = logging.getLogger(__name__)
CHECKPOINT_DIR = "checkpoint"
METRICS_FILE = "metrics.csv"
CURVE_FILE = "loss_curve.png"


@dataclass(frozen=True)
class TrainOptions:
    data: Path  # dataset directory (rvaf collect)
    out: Path  # run directory: checkpoint/, metrics.csv, loss_curve.png
    steps: int | None = None  # overrides config.steps
    seed: int = 0
    device: str = "auto"  # "auto", "cpu", "cuda"
    save_every: int = 500  # steps between checkpoints
    progress: bool = True
    tasks: tuple[str, ...] | None = None  # train on these tasks of the dataset only
    stop_at: int | None = None  # end this run (with a checkpoint) at this step, to resume later


@dataclass(frozen=True)
class TrainResult:
    out: Path
    steps: int
    final_metrics: dict[str, float]
    seconds: float
    samples_per_second: float


def _distributed() -> tuple[int, int]:
    """(rank, world size); starts the process group when launched by torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend)
    rank = dist.get_rank() if dist.is_initialized() else 0
    return rank, world


def _device(choice: str, rank: int) -> torch.device:
    if choice == "auto":
        choice = "cuda" if torch.cuda.is_available() else "cpu"
    if choice == "cuda":
        local = int(os.environ.get("LOCAL_RANK", rank))
        torch.cuda.set_device(local)
        return torch.device("cuda", local)
    return torch.device(choice)


def global_batch_indices(seed: int, step: int, tasks: list[str], size: int) -> np.ndarray:
    """The sample indices of the global batch of ``step``: a task drawn uniformly for every
    slot, then one of that task's samples, so a task with one keyframe per demonstration
    (reach_target) is not drowned by tasks with many."""
    rng = np.random.default_rng([seed, step])
    by_task: dict[str, list[int]] = {}
    for index, task in enumerate(tasks):
        by_task.setdefault(task, []).append(index)
    names = sorted(by_task)
    chosen = rng.integers(len(names), size=size)
    return np.array([by_task[names[t]][rng.integers(len(by_task[names[t]]))] for t in chosen])


def step_batch(
    samples: list[Sample], config: RVAFConfig, seed: int, step: int, rank: int, world: int
) -> list[Sample]:
    """This process's slice of the (augmented) global batch of ``step``."""
    size = config.batch_size
    indices = global_batch_indices(seed, step, [s.task for s in samples], size * world)
    local = []
    for position in range(rank * size, (rank + 1) * size):
        rng = np.random.default_rng([seed, step, position])
        local.append(
            augment(
                samples[indices[position]], rng, config.translation_noise, config.yaw_noise_degrees
            )
        )
    return local


def _make_optimizer(model: torch.nn.Module, config: RVAFConfig, world: int):
    from pytorch_optimizer import Lamb  # a maintained LAMB; imported here: it loads slowly

    # RVAF++: SAM2's frozen base stays out of the optimiser (for RVAF every parameter trains).
    trainable = [p for p in model.parameters() if p.requires_grad]
    return Lamb(trainable, lr=_peak_lr(config, world), weight_decay=config.weight_decay)


def train(config: RVAFConfig, options: TrainOptions) -> TrainResult:
    rank, world = _distributed()
    device = _device(options.device, rank)
    total_steps = options.steps or config.steps
    torch.manual_seed(options.seed)
    samples = load_samples(
        options.data,
        config,
        tasks=list(options.tasks) if options.tasks else None,
        progress=options.progress and rank == 0,
    )
    if not samples:
        raise DatasetError(f"{options.data}: no training samples")
    # Stored with the checkpoint: the policy then uses exactly these cameras at test time.
    cameras = list(Dataset(options.data).cameras)
    text_encoder = make_text_encoder(
        config.text_encoder,
        clip_weights=config.clip_weights,
        max_tokens=config.text_tokens,
        device=device,
    )
    model = RVAFModel(config, text_encoder.dim).to(device)
    out = Path(options.out)
    checkpoint = out / CHECKPOINT_DIR
    optimizer = _make_optimizer(model, config, world)
    start = 0
    if (checkpoint / "config.json").is_file():
        load_weights(checkpoint, model)
        load_optimizer(checkpoint, optimizer)
        state = load_training_state(checkpoint)
        start = int(state.get("step", 0))
        set_rng_state(state.get("rng", {}))
        logger.info("resuming from step %d", start)
    network = DistributedDataParallel(model) if world > 1 else model
    to_bins = partial(quaternion_to_bins, bins=config.rotation_bins)
    autocast = device.type == "cuda"

    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    metrics: dict[str, float] = {}
    bar = tqdm(
        range(start, total_steps),
        initial=start,
        total=total_steps,
        desc="train",
        disable=not options.progress or rank != 0,
    )
    began = time.perf_counter()
    for step in bar:
        if options.stop_at is not None and step >= options.stop_at:
            break
        for group in optimizer.param_groups:
            group["lr"] = _peak_lr(config, world) * learning_rate_factor(
                step, config.warmup_steps, total_steps
            )
        batch = collate(
            step_batch(samples, config, options.seed, step, rank, world), text_encoder, to_bins
        ).to(device)
        network.train()
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=autocast):
            loss, metrics = network(batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        optimizer.step()
        metrics["lr"] = optimizer.param_groups[0]["lr"]
        if rank == 0:
            _log_metrics(out, step, metrics)
            bar.set_postfix(loss=f"{metrics['loss']:.3f}")
            last = step + 1 == total_steps or step + 1 == options.stop_at
            if (step + 1) % options.save_every == 0 or last:
                _save(checkpoint, config, model, optimizer, step + 1, metrics, cameras)
    seconds = time.perf_counter() - began
    done = max(min(total_steps, options.stop_at or total_steps) - start, 0)
    if rank == 0:
        plot_loss_curve(out / METRICS_FILE, out / CURVE_FILE)
    if dist.is_initialized():
        dist.barrier()
    return TrainResult(
        out, total_steps, metrics, seconds, done * config.batch_size * world / max(seconds, 1e-9)
    )


def _peak_lr(config: RVAFConfig, world: int) -> float:
    """RVT-2 sets the learning rate per sample of the global batch."""
    return config.learning_rate * config.batch_size * world


def _save(
    checkpoint: Path,
    config: RVAFConfig,
    model: torch.nn.Module,
    optimizer,
    step: int,
    metrics: dict[str, float],
    cameras: list[str],
) -> None:
    save_checkpoint(
        checkpoint,
        config,
        model,
        optimizer,
        {
            "step": step,
            "metrics": metrics,
            "cameras": cameras,
            "rng": {"torch": torch.get_rng_state().tolist()},
        },
    )


def _log_metrics(out: Path, step: int, metrics: dict[str, float]) -> None:
    path = out / METRICS_FILE
    fields = ["step", *sorted(metrics)]
    new = not path.exists() or step == 0
    with path.open("w" if new else "a", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields, extrasaction="ignore")
        if new:
            writer.writeheader()
        writer.writerow({"step": step, **metrics})


def plot_loss_curve(metrics_csv: Path, png: Path) -> Path | None:
    """PNG of the total and per-part losses over the steps of ``metrics_csv``."""
    if not metrics_csv.is_file():
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with metrics_csv.open() as handle:
        rows = list(csv.DictReader(handle))
    if not rows:
        return None
    steps = [int(r["step"]) for r in rows]
    figure, axis = plt.subplots(figsize=(7, 4))
    for name in ("loss", "translation_1", "translation_2", "rotation", "gripper", "collision"):
        if name in rows[0]:
            axis.plot(
                steps,
                [float(r[name]) for r in rows],
                label=name,
                linewidth=2.0 if name == "loss" else 1.0,
            )
    axis.set_xlabel("step")
    axis.set_ylabel("loss")
    axis.set_yscale("log")
    axis.legend()
    axis.grid(alpha=0.3)
    figure.tight_layout()
    encoded = io.BytesIO()
    figure.savefig(encoded, format="png", dpi=100)
    plt.close(figure)
    write_bytes_atomic(png, encoded.getvalue())
    return png
