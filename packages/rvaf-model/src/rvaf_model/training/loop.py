"""Training RVAF: one CPU process, or many GPUs with PyTorch DDP launched by ``torchrun``.

The global batch of step s is drawn from a generator seeded by (seed, s), and every sample's
augmentation from (seed, s, position in the global batch): the data a step sees depends on
nothing but the seed and the step, so a resumed run continues exactly where it stopped, and
N processes see together exactly the batch one process would (each takes its slice). DDP
averages the gradients of the slices, which equals the gradient of the global batch.

Resuming (``out/checkpoint`` there): the checkpoint is first recovered from whatever an
interrupted save left, then checked before anything is trained or written: its ``config.json``
must be this run's config, ``training.json`` a valid step and generator state, the weights and
the optimizer's state must fit (``rvaf_model.checkpoint``; every fault is a ``CheckpointError``
naming the file). Run output without a checkpoint (``metrics.csv`` of a run whose checkpoint is
gone) is refused rather than overwritten by a run from step 0. ``metrics.csv`` keeps one row per
step: the rows a crash logged after the last checkpoint are dropped when the run resumes.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import os
import re
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from rvaf_core.atomic_files import write_bytes_atomic
from rvaf_core.dataset import Dataset
from rvaf_core.output_paths import UnwritablePathError, check_creatable_directory
from rvaf_model.checkpoint.directory import (
    load_config,
    load_weights,
    recover_checkpoint,
    save_checkpoint,
    verify_checkpoint,
)
from rvaf_model.checkpoint.files import CONFIG_FILE, CheckpointError
from rvaf_model.checkpoint.optimizer_state import load_optimizer
from rvaf_model.checkpoint.training_state import TrainingState, load_training_state, restore_rng
from rvaf_model.config import RVAFConfig
from rvaf_model.encoders.text_encoder import TextEncoder, make_text_encoder
from rvaf_model.network.model import RVAFModel
from rvaf_model.network.targets import quaternion_to_bins
from rvaf_model.training.augmentation import augment
from rvaf_model.training.data import Sample, collate, load_samples
from rvaf_model.training.schedule import learning_rate_factor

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
    include_failed: bool = False  # train on failed demonstrations too (success = false)


@dataclass(frozen=True)
class TrainResult:
    out: Path
    steps: int  # the step the checkpoint is at when this run ends
    final_metrics: dict[str, float]  # of the last step trained (or the checkpoint's, if none)
    seconds: float
    samples_per_second: float  # 0 when nothing was trained
    start_step: int = 0  # the step this run began at (> 0 when it resumed)

    @property
    def trained_steps(self) -> int:
        """Steps trained by this run (0 when the checkpoint was already at the end)."""
        return self.steps - self.start_step


class TrainingError(ValueError):
    """A training run refused before it starts: a device that is not there, an output
    directory that cannot be written."""


def _distributed() -> tuple[int, int]:
    """(rank, world size); starts the process group when launched by torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend)
    rank = dist.get_rank() if dist.is_initialized() else 0
    return rank, world


def check_device(choice: str) -> str:
    """``choice`` if it names a device this machine has, else ``TrainingError``."""
    if choice not in ("auto", "cpu", "cuda") and not re.fullmatch(r"cuda:\d+", choice):
        raise TrainingError(f"--device must be auto, cpu, cuda or cuda:N, got {choice!r}")
    if choice.startswith("cuda"):
        if not torch.cuda.is_available():
            raise TrainingError(
                f"--device {choice}: CUDA is not available on this machine (torch "
                f"{torch.__version__}); use --device cpu or auto"
            )
        count = torch.cuda.device_count()
        if ":" in choice and int(choice.split(":")[1]) >= count:
            raise TrainingError(f"--device {choice}: this machine has {count} CUDA device(s)")
    return choice


def resolve_device(choice: str) -> str:
    """The device ``choice`` (checked by :func:`check_device`) stands for: "auto" is CUDA
    when there is one, else the CPU."""
    if choice == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return choice


def check_output_directory(out: Path) -> None:
    """``TrainingError`` unless ``out`` is, or can be made as, a directory this process can
    write in (``rvaf_core.output_paths``)."""
    try:
        check_creatable_directory(Path(out))
    except UnwritablePathError as error:
        raise TrainingError(f"--out {out}: {error}") from None


def _device(choice: str, rank: int) -> torch.device:
    if choice == "auto":
        choice = "cuda" if torch.cuda.is_available() else "cpu"
    if choice == "cuda":
        local = int(os.environ.get("LOCAL_RANK", rank))
        torch.cuda.set_device(local)
        return torch.device("cuda", local)
    return torch.device(choice)


def global_batch_indices(
    seed: int,
    step: int,
    tasks: list[str],
    size: int,
    weights: np.ndarray | None = None,
) -> np.ndarray:
    """The sample indices of the global batch of ``step``: a task drawn uniformly for every
    slot, then one of that task's samples, so a task with one keyframe per demonstration
    (reach_target) is not drowned by tasks with many. ``weights`` (one per sample, > 0): within
    its task a sample is drawn in proportion to its weight; None draws them uniformly."""
    rng = np.random.default_rng([seed, step])
    by_task: dict[str, list[int]] = {}
    for index, task in enumerate(tasks):
        by_task.setdefault(task, []).append(index)
    names = sorted(by_task)
    chosen = rng.integers(len(names), size=size)
    if weights is None:
        return np.array([by_task[names[t]][rng.integers(len(by_task[names[t]]))] for t in chosen])
    cumulative = {
        name: np.cumsum(np.asarray(weights, dtype=np.float64)[members])
        for name, members in by_task.items()
    }
    picks = []
    for t in chosen:
        totals = cumulative[names[t]]
        within = int(np.searchsorted(totals, rng.random() * totals[-1], side="right"))
        picks.append(by_task[names[t]][min(within, len(totals) - 1)])
    return np.array(picks)


def sample_weights(samples: list[Sample], config: RVAFConfig) -> np.ndarray | None:
    """Per-sample draw weights for ``global_batch_indices`` (None: uniform within a task)."""
    if config.first_keyframe_weight == 1.0:
        return None
    return np.array(
        [config.first_keyframe_weight if s.toward_first_keyframe else 1.0 for s in samples]
    )


def step_batch(
    samples: list[Sample], config: RVAFConfig, seed: int, step: int, rank: int, world: int
) -> list[Sample]:
    """This process's slice of the (augmented) global batch of ``step``."""
    size = config.batch_size
    indices = global_batch_indices(
        seed, step, [s.task for s in samples], size * world, sample_weights(samples, config)
    )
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


def check_instruction_lengths(instructions: list[str], text_encoder: TextEncoder) -> None:
    """Refuse to train on an instruction longer than the model's text tokens: truncating it
    would drop words the policy needs (the last colour of a three-button order, say)."""
    distinct = sorted(set(instructions))
    counts = text_encoder.token_counts(distinct)
    too_long = [
        (n, text) for n, text in zip(counts, distinct, strict=True) if n > text_encoder.max_tokens
    ]
    if too_long:
        longest, example = max(too_long)
        raise TrainingError(
            f"{len(too_long)} of the dataset's {len(distinct)} instructions have more tokens "
            f"than the config's text_tokens={text_encoder.max_tokens} (the longest, {longest}: "
            f"{example!r}); train with a config that keeps them whole, e.g. --set "
            f"text_tokens={-(-longest // 8) * 8}, or the `suite` preset"
        )


def train(config: RVAFConfig, options: TrainOptions) -> TrainResult:
    """Train (or resume) the run in ``options.out``.

    Refused before anything is loaded or written: ``TrainingError`` (device, output
    directory), ``CheckpointError`` (a damaged checkpoint, another config, run output without
    a checkpoint), ``DatasetError`` (the data)."""
    device_choice = check_device(options.device)
    out = Path(options.out)
    checkpoint = out / CHECKPOINT_DIR
    total_steps = options.steps or config.steps
    check_output_directory(out)
    rank, world = _distributed()
    if rank == 0:
        recover_checkpoint(checkpoint)
        _refuse_output_without_checkpoint(out, checkpoint)
    if dist.is_initialized():
        dist.barrier()  # the other processes read the checkpoint rank 0 recovered
    state = _resume_state(checkpoint, config)
    start = state.step if state is not None else 0
    end = min(total_steps, options.stop_at) if options.stop_at is not None else total_steps
    if start >= end:
        logger.info(
            "nothing to train: the checkpoint is at step %d, the run ends at %d", start, end
        )
        return TrainResult(out, start, dict(state.metrics) if state else {}, 0.0, 0.0, start)
    device = _device(device_choice, rank)
    torch.manual_seed(options.seed)
    text_encoder = make_text_encoder(
        config.text_encoder,
        clip_weights=config.clip_weights,
        max_tokens=config.text_tokens,
        device=device,
    )
    model = RVAFModel(config, text_encoder.dim)
    optimizer = _make_optimizer(model, config, world)
    if state is not None:
        # Before the data is loaded (seconds to minutes), and on the CPU: a checkpoint that
        # does not fit is refused early and the same way on every device; the optimizer's
        # state follows its parameters to the device below.
        load_weights(checkpoint, model)
        load_optimizer(checkpoint, optimizer)
        restore_rng(state)
        logger.info("resuming from step %d", start)
    # The samples draw from numpy generators only, so loading them here leaves torch's
    # generator (the weights' initialisation above, the dropout below) as it was.
    samples = load_samples(
        options.data,
        config,
        tasks=list(options.tasks) if options.tasks else None,
        progress=options.progress and rank == 0,
        include_failed=options.include_failed,
    )
    check_instruction_lengths([s.instruction for s in samples], text_encoder)
    # Stored with the checkpoint: the policy then uses exactly these cameras at test time.
    cameras = list(Dataset(options.data).cameras)
    model.to(device)
    _optimizer_state_to(optimizer, device)
    network = DistributedDataParallel(model) if world > 1 else model
    to_bins = partial(quaternion_to_bins, bins=config.rotation_bins)
    autocast = device.type == "cuda"

    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        _drop_metrics_after(out / METRICS_FILE, start)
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
        if step >= end:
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
            if (step + 1) % options.save_every == 0 or step + 1 == end:
                _save(checkpoint, config, model, optimizer, step + 1, total_steps, metrics, cameras)
    seconds = time.perf_counter() - began
    done = end - start
    if rank == 0:
        plot_loss_curve(out / METRICS_FILE, out / CURVE_FILE)
    if dist.is_initialized():
        dist.barrier()
    return TrainResult(
        out, end, metrics, seconds, done * config.batch_size * world / max(seconds, 1e-9), start
    )


def _refuse_output_without_checkpoint(out: Path, checkpoint: Path) -> None:
    """A run directory with output but no checkpoint lost its checkpoint (or stopped before
    the first save): starting again from step 0 would overwrite its metrics in silence."""
    if checkpoint.exists():
        return
    found = [name for name in (METRICS_FILE, CURVE_FILE) if (out / name).exists()]
    if found:
        raise CheckpointError(
            f"{out}: holds {', '.join(found)} but no {CHECKPOINT_DIR}/ to resume from (lost, or "
            f"the run stopped before its first save); delete {', '.join(found)} to train "
            "again from step 0, or use another --out"
        )


def _resume_state(checkpoint: Path, config: RVAFConfig) -> TrainingState | None:
    """The checked training state of the checkpoint to resume, None for a new run."""
    if not checkpoint.exists():
        return None
    saved = load_config(checkpoint)
    differences = _config_differences(saved, config)
    if differences:
        raise CheckpointError(
            f"{checkpoint / CONFIG_FILE}: the checkpoint was trained with another config ("
            + "; ".join(differences)
            + "); resume with the same preset and options, or use another --out"
        )
    state = load_training_state(checkpoint)
    verify_checkpoint(checkpoint, resumable=True)
    return state


def _config_differences(saved: RVAFConfig, config: RVAFConfig) -> list[str]:
    old, new = saved.to_json(), config.to_json()
    # Where SAM2's base weights are may change between runs (--encoder-weights): the adapter
    # checks their fingerprint when it is loaded, which is what matters.
    for record in (old, new):
        if isinstance(record.get("sam2"), dict):
            record["sam2"] = {k: v for k, v in record["sam2"].items() if k != "weights"}
    return [
        f"{key}: checkpoint {old.get(key)!r}, this run {new.get(key)!r}"
        for key in sorted(set(old) | set(new))
        if old.get(key) != new.get(key)
    ]


def _optimizer_state_to(optimizer: torch.optim.Optimizer, device: torch.device) -> None:
    for entries in optimizer.state.values():
        for name, value in entries.items():
            if isinstance(value, torch.Tensor):
                entries[name] = value.to(device)


def _drop_metrics_after(path: Path, start: int) -> None:
    """Keep the rows of ``metrics.csv`` before step ``start``: the rows of later steps were
    logged by a run that crashed before it saved them, and are about to be trained again."""
    if not path.exists():
        return
    with path.open(newline="") as handle:
        reader = csv.DictReader(handle)
        fields = reader.fieldnames
        rows = list(reader)
    if not fields or "step" not in fields:
        raise CheckpointError(f"{path}: not a metrics file (no 'step' column); move it away")
    kept = [r for r in rows if (r.get("step") or "").isdigit() and int(r["step"]) < start]
    if len(kept) == len(rows):
        return
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    writer.writerows(kept)
    write_bytes_atomic(path, text.getvalue().encode())
    logger.info(
        "%s: dropped %d rows from step %d on (trained again)", path, len(rows) - len(kept), start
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
    total_steps: int,
    metrics: dict[str, float],
    cameras: list[str],
) -> None:
    # The metrics rows up to this step become durable with the checkpoint that covers them.
    metrics_file = checkpoint.parent / METRICS_FILE
    if metrics_file.exists():
        with metrics_file.open("rb") as handle:
            os.fsync(handle.fileno())
    save_checkpoint(
        checkpoint,
        config,
        model,
        optimizer,
        {
            "step": step,
            "total_steps": total_steps,
            # Strict JSON has no NaN: a diverged loss is recorded as null.
            "metrics": {k: (v if math.isfinite(v) else None) for k, v in metrics.items()},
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
