"""Where AmpAttention's forward+backward time goes on the CPU, against standard attention.

``bench_ampattention.py`` gives the layers' ratios; this script explains them. In one process,
interleaved (median of ``--reps`` passes each), at the paper size, it times:

* ``standard layer`` and ``amp layer``: the two layers, forward + backward (``amp`` with the
  CMRR loss), as in ``bench_ampattention.py``;
* ``sdpa core``: the standard layer's attention core alone, SDPA forward + backward on its
  (b, 2h, n, e) inputs;
* ``amp kernel``: the amp layer's attention core alone, ``differential_pairs_shared_softmax``
  forward + backward with the CMRR term and the head norm, as the layer runs it (its maps in
  the compiled core where that is available, ``native_core.py``);
* ``amp kernel, eager``: the same with the maps in PyTorch calls, block by block (the
  fallback without a C++ compiler);
* ``amp products``: only the matrix products the eager kernel makes, the same shapes and
  count, on operands prepared beforehand (cache-warm, nothing else in between): a floor that
  no rearrangement of the kernel's other work can go below.

It then prints the time the amp kernel may take for the layer to stay within ``--target``
(1.4×) of the standard layer, given what the rest of the amp layer (projections, loss) costs
here: ``target · standard layer − (amp layer − amp kernel)``.

Usage: ``uv run benchmarks/bench_ampattention_breakdown.py [--reps 25] [--target 1.4]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
import torch.nn.functional as F

import ampattention
from ampattention import native_core
from ampattention.shared_softmax import differential_pairs_shared_softmax
from ampattention.shared_softmax_blocks import Blocks

# The paper size of bench_ampattention.py: width 512 = 4 pairs (8 standard heads) of 64,
# 3 views × 256 + 77 text tokens, batch 2.
BATCH, TOKENS, DIM, PAIRS = 2, 3 * 256 + 77, 512, 4


def layer_pass(layer: torch.nn.Module, x: torch.Tensor, with_cmrr: bool) -> Callable[[], None]:
    def run() -> None:
        loss = layer(x).square().mean()
        if with_cmrr:
            loss = loss + 0.01 * ampattention.cmrr_loss(layer)
        loss.backward()
        layer.zero_grad(set_to_none=True)
        x.grad = None

    return run


def sdpa_core_pass(e: int) -> Callable[[], None]:
    maps = 2 * PAIRS
    q, k, v = (
        torch.randn(BATCH, maps, TOKENS, e, requires_grad=True) for _ in range(3)
    )  # (b, 2h, n, e)

    def run() -> None:
        F.scaled_dot_product_attention(q, k, v).square().mean().backward()
        for t in (q, k, v):
            t.grad = None

    return run


def amp_kernel_pass(e: int, core: str = "auto") -> Callable[[], None]:
    q = torch.randn(BATCH, TOKENS, 2 * PAIRS, e, requires_grad=True)  # (b, n, 2h, e)
    k = torch.randn(BATCH, TOKENS, 2 * PAIRS, e, requires_grad=True)
    v = torch.randn(BATCH, TOKENS, PAIRS, 2 * e, requires_grad=True)  # (b, m, h, 2e)
    lam = torch.tensor(0.47, requires_grad=True)
    weight = torch.ones(2 * e, requires_grad=True)

    def run() -> None:
        heads, term = differential_pairs_shared_softmax(
            q, k, v, lam, cmrr=True, norm_weight=weight, output_scale=0.5, core=core
        )
        (heads.square().mean() + term).backward()
        for t in (q, k, v, lam, weight):
            t.grad = None

    return run


def amp_products_pass(e: int) -> Callable[[], None]:
    """The kernel's products per block of (pairs p, query rows r): forward q·kᵀ and maps·v,
    backward q·kᵀ − lse, dA·vᵀ − rowsum(P ∘ dP) (both with the row term added by the
    product), dS·k, dSᵀ·q and Pᵀ·dA."""
    plan = Blocks.plan(BATCH * PAIRS, TOKENS, TOKENS)
    p, r, m, f = plan.pairs, plan.rows, TOKENS, 2 * e
    blocks = len(plan.pair_ranges(BATCH * PAIRS)) * len(range(0, TOKENS, r))
    q_rows = torch.randn(2 * p, r, e)
    k_t = torch.randn(2 * p, m, e).transpose(1, 2)
    row_terms = torch.randn(2 * p, r, 1)
    weights = torch.rand(p, 2 * r, m)
    values = torch.randn(p, m, f)
    grad_maps = torch.randn(p, 2 * r, f)
    map_row_terms = torch.randn(p, 2 * r, 1)
    values_t = torch.randn(p, m, f).transpose(1, 2)
    grad_scores = torch.rand(2 * p, r, m)
    keys = torch.randn(2 * p, m, e)
    grad_k = torch.zeros(2 * p, m, e)
    grad_v = torch.zeros(p, m, f)

    def run() -> None:
        for _ in range(blocks):
            torch.bmm(q_rows, k_t)
            torch.bmm(weights, values)
            torch.baddbmm(row_terms, q_rows, k_t)
            torch.baddbmm(map_row_terms, grad_maps, values_t)
            torch.bmm(grad_scores, keys)
            grad_k.baddbmm_(grad_scores.transpose(1, 2), q_rows)
            grad_v.baddbmm_(weights.transpose(1, 2), grad_maps)

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=25)
    parser.add_argument("--target", type=float, default=1.4)
    args = parser.parse_args()
    torch.manual_seed(0)
    e = DIM // PAIRS // 2
    x = torch.randn(BATCH, TOKENS, DIM, requires_grad=True)
    standard = ampattention.AmpAttention(DIM, PAIRS, depth=2, variant="standard")
    amp = ampattention.AmpAttention(DIM, PAIRS, depth=2, variant="amp")
    passes = {
        "standard layer": layer_pass(standard, x, with_cmrr=False),
        "amp layer": layer_pass(amp, x, with_cmrr=True),
        "sdpa core": sdpa_core_pass(e),
        "amp kernel": amp_kernel_pass(e),
        "amp kernel, eager": amp_kernel_pass(e, core="eager"),
        "amp products": amp_products_pass(e),
    }
    for run in passes.values():  # warm-up
        run()
        run()
    samples: dict[str, list[float]] = {name: [] for name in passes}
    for _ in range(args.reps):
        for name, run in passes.items():
            start = time.perf_counter()
            run()
            samples[name].append(time.perf_counter() - start)
    ms = {name: statistics.median(values) * 1e3 for name, values in samples.items()}
    print(f"compiled core: {native_core.status().reason}")
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} CPU threads, paper size "
        f"(batch {BATCH}, {TOKENS} tokens, width {DIM}, {PAIRS} pairs of {e}), "
        f"median of {args.reps} forward+backward passes"
    )
    print("| pass | ms | × standard layer | × sdpa core |")
    print("|---|---:|---:|---:|")
    for name, value in ms.items():
        print(
            f"| {name} | {value:.1f} | {value / ms['standard layer']:.2f} | "
            f"{value / ms['sdpa core']:.2f} |"
        )
    rest = ms["amp layer"] - ms["amp kernel"]
    budget = args.target * ms["standard layer"] - rest
    print(
        f"\nThe amp layer is {ms['amp layer'] / ms['standard layer']:.3f}× the standard layer. "
        f"Outside its kernel it spends {rest:.1f} ms, so for ≤ {args.target}× the kernel may take "
        f"{budget:.1f} ms; it takes {ms['amp kernel']:.1f} ms (eager: "
        f"{ms['amp kernel, eager']:.1f} ms, whose matrix products alone take "
        f"{ms['amp products']:.1f} ms)."
    )


if __name__ == "__main__":
    main()
