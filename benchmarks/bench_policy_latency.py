"""Batch-1 latency of ``RVAFPolicy.predict`` on a real observation, and where it goes.

The observation is the simulator's: its four 128×128 RGB-D cameras (``rvaf_sim``), a task's
first frame. The policy is the preset's network with freshly initialised weights (latency does
not depend on training), on the CPU. For each attention variant, in one run with the variants
interleaved: the median and 90th percentile of ``predict`` (observation → keyframe action) over
``--reps`` calls, and the median of its parts: the fused and subsampled point cloud, the batch
(padding, text features), the network (both stages and the heads) and the action.

Usage: ``uv run benchmarks/bench_policy_latency.py [--preset quickstart] [--reps 50]
[--attentions amp standard] [--task reach_target]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import numpy as np
import torch

from rvaf_model.config import preset
from rvaf_model.encoders.text_encoder import make_text_encoder
from rvaf_model.network.model import RVAFModel
from rvaf_model.policy import RVAFPolicy
from rvaf_model.training.data import observation_cloud
from rvaf_sim.simulation import Simulation


def build_policy(preset_name: str, attention: str, encoder) -> RVAFPolicy:
    config = dataclasses.replace(preset(preset_name), attention=attention)
    torch.manual_seed(0)
    return RVAFPolicy(RVAFModel(config, encoder.dim), encoder)


def timed(fn) -> float:  # type: ignore[no-untyped-def]
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="quickstart")
    parser.add_argument("--reps", type=int, default=50)
    parser.add_argument("--attentions", nargs="+", default=["amp", "standard"])
    parser.add_argument("--task", default="reach_target")
    args = parser.parse_args()
    with Simulation(args.task, 1_000_000) as sim:
        observation, instruction = sim.observe(), sim.instruction()
    config = preset(args.preset)
    encoder = make_text_encoder(
        config.text_encoder, clip_weights=config.clip_weights, max_tokens=config.text_tokens
    )
    policies = {name: build_policy(args.preset, name, encoder) for name in args.attentions}
    samples: dict[str, dict[str, list[float]]] = {
        name: {k: [] for k in ("predict", "cloud", "batch", "network")} for name in policies
    }
    rng = np.random.default_rng(0)
    for policy in policies.values():  # warm-up: the compiled core, the text cache, allocators
        for _ in range(5):
            policy.predict(observation, instruction)
    for _ in range(args.reps):
        for name, policy in policies.items():
            parts = samples[name]
            parts["predict"].append(timed(lambda p=policy: p.predict(observation, instruction)))
            parts["cloud"].append(timed(lambda: observation_cloud(observation, config, rng)))
            batch = policy.batch_for(observation, instruction)
            parts["batch"].append(timed(lambda p=policy: p.batch_for(observation, instruction)))
            parts["network"].append(timed(lambda p=policy, b=batch: p.model.predict(b)))
    cameras = len(observation.cameras)
    frame = next(iter(observation.cameras.values()))
    print(
        f"{args.preset} preset, {cameras} cameras {frame.camera.width}×{frame.camera.height} "
        f"RGB-D, torch {torch.__version__}, {torch.get_num_threads()} CPU threads, "
        f"{args.reps} calls each, variants interleaved"
    )
    print("| attention | predict p50 ms | p90 ms | cloud | batch (incl. cloud) | network |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, parts in samples.items():
        med = {k: statistics.median(v) * 1e3 for k, v in parts.items()}
        p90 = float(np.percentile(parts["predict"], 90)) * 1e3
        print(
            f"| {name} | {med['predict']:.1f} | {p90:.1f} | {med['cloud']:.1f} | "
            f"{med['batch']:.1f} | {med['network']:.1f} |"
        )


if __name__ == "__main__":
    main()
