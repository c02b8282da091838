"""Forward+backward time and peak memory of AmpAttention against standard attention.

Compares, at the same width and head width and in one run:

* ``amp``:       ``AmpAttention(variant="amp")``, the paper's layer with its CMRR term, on its
  default fast path (on the CPU the shared-softmax kernel, ``shared_softmax.py``);
* ``amp+pad``:   the same through SDPA with q and k zero-padded (``kernel="sdpa_pad_qk"``);
* ``amp+split``: the same through SDPA with the value split (``kernel="sdpa_split_value"``);
* ``amp_no_cmrr``: the differential layer without the CMRR term;
* ``standard``:  ``AmpAttention(variant="standard")``, plain attention through the same code;
* ``nn.MHA``:    ``torch.nn.MultiheadAttention`` (batch first, bias-free).

Time: the median of ``--reps`` forward+backward passes per layer (the training step, with the
CMRR loss), or for the ``-infer`` sizes forward passes under ``torch.no_grad`` at batch 1 (the
policy at deploy time), the layers interleaved so that the machine's noise falls on all of them
alike. Memory: each layer runs once in a fresh
subprocess and the peak resident memory above the memory held before the pass is read from
``/proc/self/status`` (VmHWM after resetting it), with glibc's mmap threshold lowered so that
freed tensors go back to the system. On CUDA it uses ``torch.cuda.max_memory_allocated``.

Usage: ``uv run benchmarks/bench_ampattention.py [--sizes quickstart-intra quickstart-inter
quickstart-intra-infer quickstart-inter-infer paper] [--device cpu] [--reps 15] [--runs 3]``;
``--runs`` repeats the whole measurement and prints each run's ratio and their spread.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import statistics
import subprocess
import sys
import time
from dataclasses import asdict, dataclass

import torch
from torch import nn

import ampattention


@dataclass(frozen=True)
class BenchSize:
    """One attention workload: a batch of sequences of ``tokens`` tokens of width ``dim``."""

    name: str
    dim: int  # model width
    standard_heads: int  # heads of the standard attention; AmpAttention uses half as pairs
    tokens: int  # sequence length (views × patches + text tokens)
    batch: int
    note: str
    train: bool = True  # forward + backward; False: forward only, no autograd (inference)


SIZES = {
    # The rvaf-model quickstart preset (batch 8, width 128, 2 pairs): its intra-view blocks see
    # each of the 3 views' 8×8 patches with the 16 text tokens, its inter-view blocks all views.
    "quickstart-intra": BenchSize(
        "quickstart-intra", 128, 4, 64 + 16, 8 * 3, "64 + 16 tokens × 3 views × batch 8"
    ),
    "quickstart-inter": BenchSize("quickstart-inter", 128, 4, 3 * 64, 8, "3×64 tokens, batch 8"),
    # The same at batch 1, forward only: one prediction of the policy.
    "quickstart-intra-infer": BenchSize(
        "quickstart-intra-infer", 128, 4, 64 + 16, 3, "64 + 16 tokens × 3 views", train=False
    ),
    "quickstart-inter-infer": BenchSize(
        "quickstart-inter-infer", 128, 4, 3 * 64, 1, "3×64 tokens", train=False
    ),
    # The paper's size: width 512, 8 heads of 64, 3 views × 16×16 patches + 77 CLIP tokens.
    "paper": BenchSize("paper", 512, 8, 3 * 256 + 77, 2, "3×256 + 77 tokens, width 512"),
}
# "amp+pad" and "amp+split" are the "amp" layer through SDPA (kernel "sdpa_pad_qk" and
# "sdpa_split_value") instead of the default kernel.
LAYERS = ("amp", "amp+pad", "amp+split", "amp_no_cmrr", "standard", "nn.MHA")
KERNELS = {"": "auto", "pad": "sdpa_pad_qk", "split": "sdpa_split_value"}


def build_layer(kind: str, size: BenchSize, device: str) -> nn.Module:
    pairs = size.standard_heads // 2
    if kind == "nn.MHA":
        return nn.MultiheadAttention(
            size.dim, size.standard_heads, bias=False, batch_first=True
        ).to(device)
    variant, _, kernel = kind.partition("+")
    return ampattention.AmpAttention(
        size.dim,
        pairs,
        depth=2,
        variant=variant,
        kernel=KERNELS[kernel],
    ).to(device)


def step(kind: str, layer: nn.Module, x: torch.Tensor) -> None:
    """One forward + backward, with the CMRR loss added for the variant that has it."""
    out = layer(x, x, x, need_weights=False)[0] if kind == "nn.MHA" else layer(x)
    loss = out.square().mean()
    if kind.startswith("amp") and kind != "amp_no_cmrr":
        loss = loss + 0.01 * ampattention.cmrr_loss(layer)
    loss.backward()
    layer.zero_grad(set_to_none=True)
    x.grad = None


def infer(kind: str, layer: nn.Module, x: torch.Tensor) -> None:
    """One forward pass without autograd, as the policy runs at deploy time."""
    with torch.no_grad():
        layer(x, x, x, need_weights=False) if kind == "nn.MHA" else layer(x)


def time_layers(size: BenchSize, device: str, reps: int, dtype: torch.dtype) -> dict[str, float]:
    torch.manual_seed(0)
    layers = {kind: build_layer(kind, size, device).to(dtype) for kind in LAYERS}
    if not size.train:
        for layer in layers.values():
            layer.eval()
    x = torch.randn(
        size.batch, size.tokens, size.dim, device=device, dtype=dtype, requires_grad=size.train
    )
    run = step if size.train else infer
    for kind, layer in layers.items():  # warm-up: kernel selection, allocator, thread pools
        run(kind, layer, x)
    samples: dict[str, list[float]] = {kind: [] for kind in LAYERS}
    for _ in range(reps):
        for kind, layer in layers.items():
            if device == "cuda":
                torch.cuda.synchronize()
            start = time.perf_counter()
            run(kind, layer, x)
            if device == "cuda":
                torch.cuda.synchronize()
            samples[kind].append(time.perf_counter() - start)
    return {kind: statistics.median(values) * 1e3 for kind, values in samples.items()}


def _resident_kib(field: str) -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith(field):
                return int(line.split()[1])
    raise RuntimeError(f"{field} not found in /proc/self/status")


def peak_memory_child(kind: str, size_name: str, device: str, dtype_name: str) -> None:
    """Subprocess body: print the peak extra memory (MiB) of one forward+backward pass."""
    size = SIZES[size_name]
    dtype = getattr(torch, dtype_name)
    torch.manual_seed(0)
    layer = build_layer(kind, size, device).to(dtype)
    x = torch.randn(
        size.batch, size.tokens, size.dim, device=device, dtype=dtype, requires_grad=True
    )
    if device == "cuda":
        step(kind, layer, x)
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        before = torch.cuda.memory_allocated()
        step(kind, layer, x)
        torch.cuda.synchronize()
        print(json.dumps({"peak_mib": (torch.cuda.max_memory_allocated() - before) / 2**20}))
        return
    step(kind, layer, x)  # first pass allocates the gradients' lasting buffers, thread pools
    ctypes.CDLL("libc.so.6").malloc_trim(0)
    before = _resident_kib("VmRSS:")
    with open("/proc/self/clear_refs", "w") as clear:
        clear.write("5")  # reset VmHWM to the current resident size
    step(kind, layer, x)
    print(json.dumps({"peak_mib": (_resident_kib("VmHWM:") - before) / 1024}))


def peak_memory(kind: str, size: BenchSize, device: str, dtype_name: str) -> float:
    env = dict(os.environ, MALLOC_MMAP_THRESHOLD_="65536", MALLOC_TRIM_THRESHOLD_="0")
    result = subprocess.run(
        [sys.executable, __file__, "--child", kind, size.name, device, dtype_name],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    return json.loads(result.stdout.strip().splitlines()[-1])["peak_mib"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", choices=sorted(SIZES), default=list(SIZES))
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--dtype", default="float32", choices=["float32", "bfloat16", "float16"])
    parser.add_argument("--reps", type=int, default=15)
    parser.add_argument("--runs", type=int, default=1, help="repeat the timing, show the spread")
    parser.add_argument("--json", help="also write the results to this JSON file")
    parser.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        peak_memory_child(*args.child)
        return

    dtype = getattr(torch, args.dtype)
    print(
        f"torch {torch.__version__}, device {args.device}, {args.dtype}, "
        f"{torch.get_num_threads()} CPU threads, median of {args.reps} passes per run, "
        f"{args.runs} run(s)"
    )
    results = []
    for size_name in args.sizes:
        size = SIZES[size_name]
        runs = [time_layers(size, args.device, args.reps, dtype) for _ in range(args.runs)]
        times = {kind: statistics.median(run[kind] for run in runs) for kind in LAYERS}
        memory = {}
        if size.train:
            memory = {kind: peak_memory(kind, size, args.device, args.dtype) for kind in LAYERS}
        what = "fwd+bwd" if size.train else "forward, no grad"
        print(
            f"\n{size.name}: {size.note}, {size.standard_heads} standard heads of "
            f"{size.dim // size.standard_heads}, {what}"
        )
        print(f"| layer | {what} ms | × standard | runs' × standard | peak MiB | × standard |")
        print("|---|---:|---:|---|---:|---:|")
        for kind in LAYERS:
            ratios = ", ".join(f"{run[kind] / run['standard']:.2f}" for run in runs)
            peak = (
                f"{memory[kind]:.1f} | {memory[kind] / memory['standard']:.2f}"
                if memory
                else "– | –"
            )
            print(
                f"| {kind} | {times[kind]:.2f} | {times[kind] / times['standard']:.2f} | "
                f"{ratios} | {peak} |"
            )
        results.append(
            {"size": asdict(size), "time_ms": times, "runs_ms": runs, "peak_mib": memory}
        )
    if args.json:
        with open(args.json, "w") as out:
            json.dump(
                {"device": args.device, "dtype": args.dtype, "results": results}, out, indent=2
            )


if __name__ == "__main__":
    main()
