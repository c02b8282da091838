"""Differential attention that computes each softmax map once for the pair's full-width value.

The fused kernels behind ``scaled_dot_product_attention`` on the CPU need query, key and value
of one head width, while a differential pair has two maps of half-head width e over a value of
width 2e. Feeding them the pair means either padding q and k to 2e (twice the q·kᵀ work) or
splitting the value in halves (twice the q·kᵀ and softmax work). This module does what a fused
kernel would, block by block, with an autograd function of its own:

* forward: for each block of (batch, pairs, query rows), the scores of both maps, their softmax
  and the products with the shared value; it keeps only each row's log-sum-exp, never a map;
* backward: recomputes each block's maps from the log-sum-exp and forms the gradients of q, k,
  v and λ (FlashAttention's scheme: rowsum(P ∘ dP) = rowsum(dA ∘ A), so no map-sized sum).

It returns what the layer needs: the differential output D = A2 − λ·A1 and the common mode
C = (A1 + A2)/2 (for the CMRR loss), each (b, h, n, 2e). Backward rebuilds A1 and A2 from D
and C instead of keeping them. Memory beyond inputs and outputs is one block of maps of about
:data:`BLOCK_ELEMENTS` floats, whatever the sequence length. Blocks take as many query rows as
fit first (the gradients of k and v sum over rows, and long sums make efficient matrix
products), then pairs, then batch elements.

Arithmetic is in float32 at least. No dropout on the maps (the layer uses SDPA when it has
dropout) and no returned weights (the reference path gives those).

Axes: b batch, h pairs, g maps (2h), t the two maps of a pair, n queries, r query rows of a
block, m keys, e half-head width, f value width (2e).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ampattention.precision import at_least_float32

# Elements of one block of maps, (b', h', 2, r, m) in float32: large enough for efficient
# matrix products, small enough to stay in cache and keep a long sequence's memory low.
BLOCK_ELEMENTS = 1 << 19
# Backward rebuilds A1 = (2·C − D)/(1 + λ) and A2 = D + λ·A1; where |1 + λ| is below this,
# forward keeps A1 instead (one more output-sized tensor) rather than divide by a small number.
SMALLEST_ONE_PLUS_LAMBDA = 0.25


@dataclass(frozen=True)
class Blocks:
    """How (b, h, n) is cut into blocks: sizes along batch, pairs and query rows."""

    batch: int
    pairs: int
    rows: int

    @staticmethod
    def plan(batch: int, pairs: int, queries: int, keys: int, rows: int | None = None) -> Blocks:
        per_row = 2 * keys  # elements of one query row of both maps of one pair
        if rows is None:
            rows = max(16, BLOCK_ELEMENTS // per_row)
        rows = max(1, min(queries, rows))
        pair_count = max(1, min(pairs, BLOCK_ELEMENTS // (per_row * rows)))
        batch_count = 1
        if pair_count == pairs:
            batch_count = max(1, min(batch, BLOCK_ELEMENTS // (per_row * rows * pairs)))
        return Blocks(batch_count, pair_count, rows)

    def slices(self, batch: int, pairs: int, queries: int):
        """(batch slice, pair slice, row slices) of every block, rows innermost."""
        for b0 in range(0, batch, self.batch):
            for h0 in range(0, pairs, self.pairs):
                row_slices = [
                    slice(r0, min(r0 + self.rows, queries))
                    for r0 in range(0, queries, self.rows)
                ]
                yield (
                    slice(b0, min(b0 + self.batch, batch)),
                    slice(h0, min(h0 + self.pairs, pairs)),
                    row_slices,
                )


def _mask_as_pairs(mask: torch.Tensor | None, dtype: torch.dtype) -> torch.Tensor | None:
    """An additive mask broadcastable to (b, g, n, m) as (b|1, h|1, 2|1, n|1, m)."""
    if mask is None:
        return None
    mask = mask.detach().to(dtype)
    while mask.dim() < 4:
        mask = mask.unsqueeze(0)
    if mask.shape[1] == 1:
        return mask.unsqueeze(1)  # (b|1, 1, 1, n|1, m)
    return mask.unflatten(1, (mask.shape[1] // 2, 2))  # (b|1, h, 2, n|1, m)


def _mask_block(mask: torch.Tensor, batch: slice, pairs: slice, rows: slice) -> torch.Tensor:
    return mask[
        batch if mask.shape[0] > 1 else slice(None),
        pairs if mask.shape[1] > 1 else slice(None),
        :,
        rows if mask.shape[3] > 1 else slice(None),
    ]


def _scores(
    q_block: torch.Tensor,
    k_t: torch.Tensor,
    mask: torch.Tensor | None,
    is_causal: bool,
    index: tuple[slice, slice, slice],
) -> torch.Tensor:
    """Scores of one block of (already scaled) queries with masks added: (b', h', 2, r, m)."""
    scores = torch.matmul(q_block, k_t)
    if mask is not None:
        scores += _mask_block(mask, *index)
    if is_causal:
        rows = index[2]
        r, m = scores.shape[-2:]
        query_index = torch.arange(rows.start, rows.start + r, device=scores.device)[:, None]
        future = torch.arange(m, device=scores.device)[None, :] > query_index  # (r, m)
        scores.masked_fill_(future, float("-inf"))
    return scores


def _pair_major(x: torch.Tensor) -> torch.Tensor:
    """(b', n, h', 2, e) token-major block → (b', h', 2, n, e): a contiguous copy, always (so
    that in-place changes to it never reach the saved input)."""
    return x.permute(0, 2, 3, 1, 4).clone(memory_format=torch.contiguous_format)


class _SharedSoftmaxPairs(torch.autograd.Function):
    """Inputs and outputs are token-major, as the projections make them: q (b, n, h, 2, e),
    k (b, m, h, 2, e), v (b, m, h, f); outputs (b, n, h, f). Blocks are pair-major inside."""

    @staticmethod
    def forward(ctx, q, k, v, lam, mask, is_causal: bool, blocks: Blocks):
        out_dtype = q.dtype
        precision = at_least_float32(q.dtype)
        q, k, v = q.to(precision), k.to(precision), v.to(precision)
        b, n, h, _, e = q.shape
        m, f = v.shape[1], v.shape[3]
        mask = _mask_as_pairs(mask, precision)
        lam_value = float(lam)
        scale = e**-0.5

        differential = torch.empty(b, n, h, f, dtype=precision, device=q.device)
        common = torch.empty_like(differential)
        keep_a1 = abs(1.0 + lam_value) < SMALLEST_ONE_PLUS_LAMBDA
        a1_kept = torch.empty_like(differential) if keep_a1 else None
        log_sum_exp = torch.empty(b, h, 2, n, 1, dtype=precision, device=q.device)
        for bs, hs, row_slices in blocks.slices(b, h, n):
            k_t = k[bs, :, hs].permute(0, 2, 3, 4, 1).contiguous()  # (b', h', 2, e, m)
            v_block = v[bs, :, hs].transpose(1, 2).contiguous()  # (b', h', m, f)
            for rows in row_slices:
                r = rows.stop - rows.start
                q_block = _pair_major(q[bs, rows, hs]).mul_(scale)  # (b', h', 2, r, e)
                scores = _scores(q_block, k_t, mask, is_causal, (bs, hs, rows))
                row_max = scores.amax(dim=-1, keepdim=True)  # (b', h', 2, r, 1)
                weights = scores.sub_(row_max).exp_()  # unnormalised maps, in place
                row_sum = weights.sum(dim=-1, keepdim=True)
                log_sum_exp[bs, hs, :, rows] = row_sum.log().add_(row_max)
                # Both maps times the pair's value, (b', h', 2r, m) @ (b', h', m, f); normalised
                # after the product (r×f divisions, not r×m).
                per_map = torch.matmul(weights.flatten(2, 3), v_block).unflatten(2, (2, r))
                per_map /= row_sum
                a2, a1 = per_map.permute(0, 3, 1, 2, 4).unbind(dim=3)  # (b', r, h', f) each
                differential[bs, rows, hs] = a2 - lam_value * a1
                common[bs, rows, hs] = 0.5 * (a1 + a2)
                if a1_kept is not None:
                    a1_kept[bs, rows, hs] = a1

        ctx.save_for_backward(q, k, v, mask, log_sum_exp, differential, common, a1_kept)
        ctx.settings = (lam_value, is_causal, blocks, out_dtype)
        return differential.to(out_dtype), common.to(out_dtype)

    @staticmethod
    def backward(ctx, grad_differential, grad_common):
        q, k, v, mask, log_sum_exp, differential, common, a1_kept = ctx.saved_tensors
        lam, is_causal, blocks, out_dtype = ctx.settings
        precision = q.dtype
        b, n, h, _, e = q.shape
        m, f = v.shape[1], v.shape[3]
        scale = e**-0.5
        grad_differential = grad_differential.to(precision)
        grad_common = None if grad_common is None else grad_common.to(precision)

        # Each map's output and its gradient, (b, n, h, 2, f): A1 and A2 from D and C, and
        # dA2 = dD + dC/2, dA1 = −λ·dD + dC/2.
        a1 = a1_kept if a1_kept is not None else (2.0 * common - differential) / (1.0 + lam)
        grad_lam = -torch.sum(grad_differential * a1)  # D = A2 − λ·A1
        grad_outputs = torch.stack((grad_differential, grad_differential * -lam), dim=3)
        if grad_common is not None:
            grad_outputs += 0.5 * grad_common.unsqueeze(3)
        # Softmax backward: rowsum(P ∘ dP) = rowsum(dA ∘ A) per map, as (b, h, 2, n, 1).
        row_dot = torch.stack(
            (
                (grad_outputs[:, :, :, 0] * (differential + lam * a1)).sum(dim=-1),
                (grad_outputs[:, :, :, 1] * a1).sum(dim=-1),
            ),
            dim=-1,
        )  # (b, n, h, 2)
        row_dot = row_dot.permute(0, 2, 3, 1).unsqueeze(-1)
        del a1

        grad_q = torch.empty_like(q)
        grad_k = torch.empty_like(k)
        grad_v = torch.empty_like(v)
        for bs, hs, row_slices in blocks.slices(b, h, n):
            k_block = _pair_major(k[bs, :, hs])  # (b', h', 2, m, e)
            k_t = k_block.transpose(-1, -2).contiguous()
            v_t = v[bs, :, hs].permute(0, 2, 3, 1).contiguous()  # (b', h', f, m)
            grad_k_block = torch.zeros_like(k_block)
            grad_v_block = torch.zeros(v_t.shape[:2] + (m, f), dtype=precision, device=q.device)
            for rows in row_slices:
                r = rows.stop - rows.start
                q_block = _pair_major(q[bs, rows, hs]).mul_(scale)  # (b', h', 2, r, e)
                scores = _scores(q_block, k_t, mask, is_causal, (bs, hs, rows))
                probs = scores.sub_(log_sum_exp[bs, hs, :, rows]).exp_()  # (b', h', 2, r, m)
                grad_out_block = _pair_major(grad_outputs[bs, rows, hs])  # (b', h', 2, r, f)
                grad_probs = torch.matmul(grad_out_block, v_t.unsqueeze(2))
                # dS = P ∘ (dP − rowsum(P ∘ dP))
                grad_scores = grad_probs.sub_(row_dot[bs, hs, :, rows]).mul_(probs)
                grad_q[bs, rows, hs] = torch.matmul(grad_scores, k_block).mul_(scale).permute(
                    0, 3, 1, 2, 4
                )
                grad_k_block.view(-1, m, e).baddbmm_(
                    grad_scores.view(-1, r, m).transpose(1, 2), q_block.view(-1, r, e)
                )
                # v is shared by both maps of a pair: dv = Σ over both maps and rows of Pᵀ·dA.
                grad_v_block.view(-1, m, f).baddbmm_(
                    probs.view(-1, 2 * r, m).transpose(1, 2), grad_out_block.view(-1, 2 * r, f)
                )
            grad_k[bs, :, hs] = grad_k_block.permute(0, 3, 1, 2, 4)
            grad_v[bs, :, hs] = grad_v_block.transpose(1, 2)
        return (
            grad_q.to(out_dtype),
            grad_k.to(out_dtype),
            grad_v.to(out_dtype),
            grad_lam,
            None,
            None,
            None,
        )


# torch.compile runs this eagerly (a graph break): its blocks are a Python loop of calls to
# already-optimised kernels, which tracing would only unroll.
@torch.compiler.disable
def differential_pairs_shared_softmax(
    q: torch.Tensor,
    k: torch.Tensor,
    v: torch.Tensor,
    lam: torch.Tensor,
    *,
    mask: torch.Tensor | None = None,
    is_causal: bool = False,
    common_mode: bool = True,
    block_rows: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Differential output A2 − λ·A1 and common mode (A1 + A2)/2 of every pair.

    Token-major, as projections produce them: q (b, n, 2h, e), k (b, m, 2h, e) with maps 2h
    and 2h+1 forming pair h, v (b, m, h, 2e); ``lam``: 0-dim λ (differentiable); ``mask``:
    additive, broadcastable to (b, 2h, n, m) (masks are not differentiated). Returns
    ``(differential, common)``, each (b, n, h, 2e); ``common`` is None unless ``common_mode``.
    ``block_rows`` fixes the query rows of a block (default: from :data:`BLOCK_ELEMENTS`).
    """
    b, n, g, e = q.shape
    h = v.shape[2]
    if g != 2 * h:
        raise ValueError(f"q has {g} maps but v has {h} pairs; expected 2 maps a pair")
    blocks = Blocks.plan(b, h, n, k.shape[1], block_rows)
    differential, common = _SharedSoftmaxPairs.apply(
        q.unflatten(2, (h, 2)), k.unflatten(2, (h, 2)), v, lam, mask, is_causal, blocks
    )
    return differential, common if common_mode else None
