"""Where one training step of a preset spends its time, on a real dataset (issue 17).

Runs the training loop's own step (``rvaf_model.training.loop``: the augmented global batch, the
collate, the model's loss, backward, gradient clipping, LAMB) on the samples of ``--data`` and
times each part: data (augmentation, padding and text features), every forward stage (virtual
views, patches, intra-view and inter-view attention, upsampling, per stage; the action head;
the targets and losses; CMRR), backward, clipping and the optimizer. Forward parts are timed
with module hooks and function wrappers around the model's own calls, so the step computed is
the training step, unchanged; the table gives medians over ``--steps`` steps after
``--warmup``, and each part's share of the median step.

Usage: ``uv run benchmarks/profile_training_step.py --data DATA [--preset quickstart]
[--steps 30] [--threads N] [--json out.json]``. Make DATA with e.g. ``uv run rvaf collect
--tasks reach_target,pick_and_lift,open_drawer --episodes 4 --out DATA``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import partial
from pathlib import Path

import torch

import ampattention
from rvaf_model.config import preset
from rvaf_model.encoders.text_encoder import make_text_encoder
from rvaf_model.network import model as model_module
from rvaf_model.network.model import RVAFModel
from rvaf_model.network.targets import quaternion_to_bins
from rvaf_model.training import loop as training
from rvaf_model.training.data import load_samples


class Timers:
    """Seconds per label within the current step; ``steps`` keeps every finished step."""

    def __init__(self) -> None:
        self.current: dict[str, float] = defaultdict(float)
        self.steps: list[dict[str, float]] = []

    @contextmanager
    def time(self, label: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.current[label] += time.perf_counter() - start

    def wrap(self, label: str, function: Callable) -> Callable:
        def timed(*args: object, **kwargs: object) -> object:
            with self.time(label):
                return function(*args, **kwargs)

        return timed

    def hook(self, module: torch.nn.Module, label: str) -> None:
        starts: list[float] = []
        module.register_forward_pre_hook(lambda *_: starts.append(time.perf_counter()))

        def done(*_: object) -> None:
            self.current[label] += time.perf_counter() - starts.pop()

        module.register_forward_hook(done)

    def end_step(self) -> None:
        self.steps.append(dict(self.current))
        self.current = defaultdict(float)


def instrument(model: RVAFModel, timers: Timers) -> None:
    """Hooks on the stages' parts, wrappers on the renders, the action head, targets, losses."""
    for index, stage in enumerate(model.stages, start=1):
        timers.hook(stage.patchify, f"stage {index}: patches")
        timers.hook(stage.intra, f"stage {index}: intra-view attention")
        timers.hook(stage.inter, f"stage {index}: inter-view attention")
        timers.hook(stage.translation_head, f"stage {index}: upsampling")
        timers.hook(stage, f"stage {index}: network (all)")
    timers.hook(model.action_head, "action head")
    render = model._render
    calls = {"n": 0}

    def counted_render(batch, center):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        label = "stage 1: virtual views" if center is None else "stage 2: virtual views"
        with timers.time(label):
            return render(batch, center)

    model._render = counted_render  # type: ignore[method-assign]
    for name in ("gaussian_heatmaps", "translation_loss", "rotation_loss"):
        setattr(model_module, name, timers.wrap("targets and losses", getattr(model_module, name)))
    model_module.ampattention = _CmrrTimed(timers)  # type: ignore[attr-defined]


class _CmrrTimed:
    """``ampattention`` as model.py sees it, with ``cmrr_loss`` timed."""

    def __init__(self, timers: Timers) -> None:
        self.cmrr_loss = timers.wrap("CMRR loss", ampattention.cmrr_loss)


def profile(args: argparse.Namespace) -> dict:
    if args.threads:
        torch.set_num_threads(args.threads)
    config = preset(args.preset)
    torch.manual_seed(0)
    samples = load_samples(args.data, config, progress=False)
    text_encoder = make_text_encoder(
        config.text_encoder, clip_weights=config.clip_weights, max_tokens=config.text_tokens
    )
    model = RVAFModel(config, text_encoder.dim)
    optimizer = training._make_optimizer(model, config, 1)
    to_bins = partial(quaternion_to_bins, bins=config.rotation_bins)
    timers = Timers()
    instrument(model, timers)
    model.train()
    totals: list[float] = []
    for step in range(args.warmup + args.steps):
        began = time.perf_counter()
        with timers.time("data: augmentation"):
            local = training.step_batch(samples, config, 0, step, 0, 1)
        with timers.time("data: collate and text features"):
            batch = training.collate(local, text_encoder, to_bins)
        with timers.time("forward (all)"):
            loss, _ = model(batch)
        optimizer.zero_grad(set_to_none=True)
        with timers.time("backward"):
            loss.backward()
        with timers.time("gradient clipping"):
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        with timers.time("optimizer (LAMB)"):
            optimizer.step()
        totals.append(time.perf_counter() - began)
        timers.end_step()
    measured = timers.steps[args.warmup :]
    step_median = statistics.median(totals[args.warmup :])
    labels = sorted({k for s in measured for k in s}, key=_order)
    rows = {label: statistics.median(s.get(label, 0.0) for s in measured) for label in labels}
    return {
        "preset": args.preset,
        "threads": torch.get_num_threads(),
        "steps": args.steps,
        "step_ms": step_median * 1e3,
        "steps_per_s": 1.0 / step_median,
        "parts_ms": {k: v * 1e3 for k, v in rows.items()},
    }


ORDER = (
    "data: augmentation",
    "data: collate and text features",
    "forward (all)",
    "stage 1: virtual views",
    "stage 1: network (all)",
    "stage 1: patches",
    "stage 1: intra-view attention",
    "stage 1: inter-view attention",
    "stage 1: upsampling",
    "stage 2: virtual views",
    "stage 2: network (all)",
    "stage 2: patches",
    "stage 2: intra-view attention",
    "stage 2: inter-view attention",
    "stage 2: upsampling",
    "action head",
    "targets and losses",
    "CMRR loss",
    "backward",
    "gradient clipping",
    "optimizer (LAMB)",
)


def _order(label: str) -> int:
    return ORDER.index(label) if label in ORDER else len(ORDER)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="a dataset (rvaf collect)")
    parser.add_argument("--preset", default="quickstart")
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's)")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    result = profile(args)
    step = result["step_ms"]
    print(
        f"{result['preset']} preset, {result['threads']} threads: median step {step:.1f} ms "
        f"({result['steps_per_s']:.2f} steps/s) over {result['steps']} steps"
    )
    print("| part | ms | share of the step |\n|---|---:|---:|")
    for label, ms in result["parts_ms"].items():
        indent = "  " if label.startswith(("stage", "action", "targets", "CMRR")) else ""
        print(f"| {indent}{label} | {ms:.1f} | {ms / step:.0%} |")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
