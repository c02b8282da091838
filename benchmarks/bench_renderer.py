"""Time of ``VirtualViewRenderer.render`` on random clouds (median over repeats).

The quickstart renders S = 64 from clouds of about 65k points in batches of 8 on a 2-core CPU
(target: under 50 ms a batch); the paper renders S = 224. Points are uniform in the cube with
10% padding (valid = False), three views (top, front, right), stage 1 (no zoom).

Usage: ``uv run benchmarks/bench_renderer.py [--sizes 64 224] [--batches 1 8] [--points 65536]
[--radius 0 1] [--threads N] [--device cpu]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from rvaf_model.geometry.renderer import VirtualViewRenderer


def time_render(
    size: int, batch: int, points: int, radius: int, device: str, repeats: int
) -> float:
    """Median seconds of one render call."""
    generator = torch.Generator().manual_seed(0)
    cloud = (torch.rand(batch, points, 3, generator=generator) * 2 - 1).to(device)
    colours = torch.rand(batch, points, 3, generator=generator).to(device)
    valid = (torch.rand(batch, points, generator=generator) > 0.1).to(device)
    renderer = VirtualViewRenderer(size, point_radius_px=radius).to(device)
    times = []
    for i in range(repeats + 2):  # two warm-up calls
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        start = time.perf_counter()
        renderer.render(cloud, colours, valid)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        if i >= 2:
            times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 224])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 8])
    parser.add_argument("--points", type=int, default=65536)
    parser.add_argument("--radius", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    print(f"device {args.device}, {torch.get_num_threads()} CPU threads, {args.points} points")
    print(f"{'S':>5} {'batch':>5} {'radius':>6} {'ms':>8}")
    for size in args.sizes:
        for batch in args.batches:
            for radius in args.radius:
                seconds = time_render(size, batch, args.points, radius, args.device, args.repeats)
                print(f"{size:>5} {batch:>5} {radius:>6} {seconds * 1e3:>8.1f}")


if __name__ == "__main__":
    main()
