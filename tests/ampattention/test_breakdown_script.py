"""The breakdown benchmark's "products alone" pass makes the eager kernel's products."""

from __future__ import annotations

import importlib.util
from collections import Counter
from pathlib import Path

import pytest
from torch.profiler import ProfilerActivity, profile

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_ampattention_breakdown.py"
PRODUCTS = ("aten::bmm", "aten::baddbmm", "aten::baddbmm_")


def _script():
    spec = importlib.util.spec_from_file_location("bench_ampattention_breakdown", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _product_calls(run) -> Counter:
    """(op name, input shapes) of every batched matrix product one call of ``run`` makes."""
    run()  # warm-up outside the profile
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        run()
    return Counter(
        (event.name, tuple(tuple(s) for s in event.input_shapes))
        for event in prof.events()
        if event.name in PRODUCTS
    )


def _per_name(calls: Counter) -> Counter:
    names: Counter = Counter()
    for (name, _), count in calls.items():
        names[name] += count
    return names


def _multiply_adds(calls: Counter) -> int:
    """Σ b·i·k·j over the calls: each product's two factors are its last two 3-d inputs."""
    total = 0
    for (_, shapes), count in calls.items():
        (b, i, k), (_, _, j) = [shape for shape in shapes if len(shape) == 3][-2:]
        total += count * b * i * k * j
    return total


def test_the_products_pass_makes_the_same_products_as_the_kernel() -> None:
    bench = _script()
    e = bench.DIM // bench.PAIRS // 2
    kernel = _product_calls(bench.amp_kernel_pass(e, core="eager"))
    products = _product_calls(bench.amp_products_pass(e))
    assert sum(kernel.values()) > 0
    # As many calls of each product, and as much work in them (the kernel's row blocks differ
    # by a row, the products pass repeats one block).
    assert _per_name(products) == _per_name(kernel)
    assert _multiply_adds(products) == pytest.approx(_multiply_adds(kernel), rel=0.01)
