"""Simulator throughput: rendering time, demonstrations per minute per core, memory.

Usage: ``uv run benchmarks/bench_sim.py [--task pick_and_lift] [--demos 10] [--dataset 100]``.
``--dataset N`` also times a full ``collect`` of N demonstrations of the task with
``--workers`` processes into a temporary directory (the issue's goal: 100 demos in < 5 min).
Prints medians; the machine is shared, so compare figures from one run.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import tempfile
import time
from pathlib import Path

from rvaf_sim.collect import CollectConfig, collect
from rvaf_sim.recording import record_demonstration
from rvaf_sim.simulation import Simulation


def render_ms(task: str, repeats: int) -> tuple[float, float]:
    """Median ms of one 4-camera observation (RGB + depth + segmentation), and of RGB alone."""
    with Simulation(task, seed=0) as sim:
        sim.observe()  # GL context and first-frame costs
        full = []
        for _ in range(repeats):
            start = time.perf_counter()
            sim.observe()
            full.append(time.perf_counter() - start)
        renderer = sim._renderer
        assert renderer is not None
        rgb = []
        for _ in range(repeats):
            start = time.perf_counter()
            for camera in renderer.cameras:
                renderer._render(sim.data, camera)
            rgb.append(time.perf_counter() - start)
    return statistics.median(full) * 1e3, statistics.median(rgb) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="pick_and_lift")
    parser.add_argument("--demos", type=int, default=10, help="demos for the per-core rate")
    parser.add_argument("--dataset", type=int, default=0, help="also time collecting N demos")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()

    full, rgb = render_ms(args.task, 30)
    print(
        f"render, 4 cameras 128×128: {full:.1f} ms with depth + segmentation, "
        f"{rgb:.1f} ms RGB only (median of 30)"
    )

    start = time.perf_counter()
    keyframes = []
    for seed in range(args.demos):
        demo = record_demonstration(args.task, seed)
        keyframes.append(len(demo.keyframe_actions))
    elapsed = time.perf_counter() - start
    print(
        f"demonstrations, one process: {args.demos / elapsed * 60:.1f} per minute "
        f"({elapsed / args.demos:.2f} s each, {statistics.mean(keyframes):.1f} keyframes)"
    )

    if args.dataset:
        with tempfile.TemporaryDirectory() as tmp:
            config = CollectConfig(
                tasks=(args.task,),
                episodes=args.dataset,
                out=Path(tmp) / "ds",
                workers=args.workers,
            )
            start = time.perf_counter()
            report = collect(config)
            elapsed = time.perf_counter() - start
            size = sum(p.stat().st_size for p in (Path(tmp) / "ds").rglob("*") if p.is_file())
        print(
            f"collect {args.dataset} demos of {args.task} with {args.workers} workers: "
            f"{elapsed:.0f} s ({len(report.failed)} failed), {size / 2**20:.0f} MiB on disk"
        )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory of this process: {peak:.0f} MiB")


if __name__ == "__main__":
    main()
