"""Differential attention that computes each softmax map once for the pair's full-width value.

The fused kernels behind ``scaled_dot_product_attention`` on the CPU need query, key and value
of one head width, while a differential pair has two maps of half-head width e over a value of
width 2e. Feeding them the pair means either padding q and k to 2e (twice the q·kᵀ work) or
splitting the value in halves (twice the q·kᵀ and softmax work). This module does what a fused
kernel would, block by block (``shared_softmax_blocks.py``), with an autograd function of its
own:

* forward: for each block of (batch, pairs, query rows), the scores of both maps, their softmax
  and the products with the shared value; of the maps it keeps only each row's log-sum-exp;
* backward: recomputes each block's maps from the log-sum-exp and forms the gradients of q, k,
  v and λ (FlashAttention's scheme: rowsum(P ∘ dP) = ⟨dA, A⟩ row by row, no map-sized sum).

It returns the differential output D = A2 − λ·A1 (b, n, h, 2e) and, when asked, the CMRR term
of the layer (``cmrr.py``) computed inside: the common mode C = (A1 + A2)/2 never leaves the
kernel, so neither C nor its gradient is ever a tensor of the caller's graph. Backward keeps
the two maps' outputs A1, A2 and rebuilds D and C from them.

Arithmetic is in float32 at least. No dropout on the maps (the layer uses SDPA when it has
dropout) and no returned weights (the reference path gives those).

Axes: b batch, h pairs, t the two maps of a pair (A2 first, then A1, as in the reference
layout), n queries, r query rows of a block, m keys, e half-head width, f value width (2e).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ampattention.cmrr import cmrr_hinge_from_norms
from ampattention.precision import at_least_float32
from ampattention.shared_softmax_blocks import Blocks, block_scores, mask_as_pairs, pair_major


def _flat_rows(x: torch.Tensor) -> torch.Tensor:
    """(b', h', 2, r, c) → (b'·h', 2r, c): both maps' rows of a pair as one matrix."""
    return x.reshape(-1, 2 * x.shape[-2], x.shape[-1])


def _cmrr_row_coefficients(
    grad_term: torch.Tensor,
    diff_norm: torch.Tensor,
    cm_norm: torch.Tensor,
    query_weights: torch.Tensor | None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """∂(CMRR term)/∂D = α·D and ∂/∂C = β·C per row, α and β (b, h, n, 1) times its gradient.

    The term is the (weighted) mean of relu(log1p‖C‖ − log1p‖D‖) over rows; where the hinge is
    inactive, or a norm is 0, the row contributes nothing (torch's subgradients).
    """
    active = torch.log1p(cm_norm) > torch.log1p(diff_norm)  # (b, h, n)
    if query_weights is None:
        share = torch.full_like(diff_norm, 1.0 / diff_norm.numel())
    else:
        weights = query_weights.to(diff_norm.dtype)[:, None, :].expand_as(diff_norm)
        share = weights / weights.sum().clamp_min(1.0)
    share = share * active * grad_term
    alpha = -share / ((1.0 + diff_norm) * diff_norm)
    beta = share / ((1.0 + cm_norm) * cm_norm)
    alpha = torch.where(diff_norm > 0, alpha, 0.0)
    beta = torch.where(cm_norm > 0, beta, 0.0)
    return alpha.unsqueeze(-1), beta.unsqueeze(-1)


@dataclass(frozen=True)
class _Settings:
    """The non-tensor arguments of one call."""

    lam: float
    is_causal: bool
    blocks: Blocks
    out_dtype: torch.dtype
    with_cmrr: bool
    with_norm: bool
    norm_eps: float
    output_scale: float


class _SharedSoftmaxPairs(torch.autograd.Function):
    """Inputs are token-major, as projections make them: q (b, n, h, 2, e), k (b, m, h, 2, e),
    v (b, m, h, f). Inside, q, k and v are copied once to pair-major layout (q pre-scaled by
    1/√e), so that every block is a view of them."""

    @staticmethod
    def forward(ctx, q, k, v, lam, norm_weight, mask, query_weights, settings):
        # Under autocast the products would drop to bf16/fp16; the kernel is float32 inside.
        with torch.autocast(q.device.type, enabled=False):
            return _SharedSoftmaxPairs._forward(
                ctx, q, k, v, lam, norm_weight, mask, query_weights, settings
            )

    @staticmethod
    def _forward(ctx, q, k, v, lam, norm_weight, mask, query_weights, settings: _Settings):
        precision = at_least_float32(q.dtype)
        b, n, h, _, e = q.shape
        f = v.shape[3]
        q = pair_major(q.to(precision), e**-0.5)  # (b, h, 2, n, e), scaled
        k = pair_major(k.to(precision))  # (b, h, 2, m, e)
        v = v.to(precision).transpose(1, 2).contiguous()  # (b, h, m, f)
        mask = mask_as_pairs(mask, precision)
        lam = settings.lam
        scaled_weight = None
        if settings.with_norm:
            scaled_weight = norm_weight.detach().to(precision) * settings.output_scale

        per_map = torch.empty(b, h, 2, n, f, dtype=precision, device=q.device)  # A2, A1
        neg_log_sum_exp = torch.empty(b, h, 2, n, 1, dtype=precision, device=q.device)
        heads = torch.empty(b, n, h, f, dtype=precision, device=q.device)
        diff_norm = torch.empty(b, h, n, dtype=precision, device=q.device)
        cm_norm = torch.empty_like(diff_norm)
        inv_rms = torch.empty(b, h, n, 1, dtype=precision, device=q.device)
        for bs, hs, row_slices in settings.blocks.slices(b, h, n):
            k_t = k[bs, hs].transpose(-1, -2)  # (b', h', 2, e, m), a view
            v_block = v[bs, hs]  # (b', h', m, f)
            for rows in row_slices:
                r = rows.stop - rows.start
                scores = block_scores(
                    q[bs, hs, :, rows], k_t, mask, settings.is_causal, (bs, hs, rows)
                )
                row_max = scores.amax(dim=-1, keepdim=True)  # (b', h', 2, r, 1)
                weights = scores.sub_(row_max).exp_()  # unnormalised maps, in place
                row_sum = weights.sum(dim=-1, keepdim=True)
                torch.neg(row_max, out=neg_log_sum_exp[bs, hs, :, rows]).sub_(torch.log(row_sum))
                # Both maps times the pair's value, (b'·h', 2r, m) @ (b'·h', m, f), normalised
                # after the product (r×f divisions, not r×m).
                products = torch.matmul(weights.flatten(2, 3), v_block).unflatten(2, (2, r))
                torch.div(products, row_sum, out=per_map[bs, hs, :, rows])
                del scores, weights, products
            a2, a1 = per_map[bs, hs].unbind(dim=2)  # (b', h', n, f)
            differential = torch.sub(a2, a1, alpha=lam)  # D
            if settings.with_cmrr:
                diff_norm[bs, hs] = torch.linalg.vector_norm(differential, dim=-1)
                cm_norm[bs, hs] = torch.linalg.vector_norm(a1 + a2, dim=-1).mul_(0.5)
            out_block = heads[bs, :, hs].transpose(1, 2)  # (b', h', n, f), a view
            if scaled_weight is None:
                out_block.copy_(differential)
            else:  # the head's RMSNorm: D / rms(D) · w, times the output scale
                inv_rms[bs, hs] = torch.rsqrt(
                    differential.square().mean(dim=-1, keepdim=True).add_(settings.norm_eps)
                )
                torch.mul(differential.mul_(inv_rms[bs, hs]), scaled_weight, out=out_block)

        if settings.with_cmrr:
            term = cmrr_hinge_from_norms(diff_norm, cm_norm, query_weights)
        else:
            term = torch.zeros((), dtype=precision, device=q.device)
            ctx.mark_non_differentiable(term)
        ctx.save_for_backward(
            q, k, v, norm_weight, mask, neg_log_sum_exp, per_map, diff_norm, cm_norm, inv_rms
        )
        ctx.query_weights, ctx.settings = query_weights, settings
        return heads.to(settings.out_dtype), term

    @staticmethod
    def backward(ctx, grad_heads, grad_term):
        q, k, v, norm_weight, mask, neg_log_sum_exp, per_map, diff_norm, cm_norm, inv_rms = (
            ctx.saved_tensors
        )
        settings: _Settings = ctx.settings
        lam = settings.lam
        precision = q.dtype
        b, h, _, n, e = q.shape
        m, f = v.shape[2], v.shape[3]
        grad_heads = grad_heads.to(precision)  # (b, n, h, f)
        alpha = beta = None
        if settings.with_cmrr and grad_term is not None:
            alpha, beta = _cmrr_row_coefficients(
                grad_term.to(precision), diff_norm, cm_norm, ctx.query_weights
            )  # (b, h, n, 1)
        scaled_weight = grad_weight = None
        if settings.with_norm:
            scaled_weight = norm_weight.detach().to(precision) * settings.output_scale
            grad_weight = torch.zeros(f, dtype=precision, device=q.device)

        grad_q = torch.empty(b, n, h, 2, e, dtype=precision, device=q.device)
        grad_k = torch.empty(b, m, h, 2, e, dtype=precision, device=q.device)
        grad_v = torch.empty(b, m, h, f, dtype=precision, device=q.device)
        grad_lam = torch.zeros((), dtype=precision, device=q.device)
        for bs, hs, row_slices in settings.blocks.slices(b, h, n):
            outputs = per_map[bs, hs]  # (b', h', 2, n, f)
            a2, a1 = outputs.unbind(dim=2)
            differential = torch.sub(a2, a1, alpha=lam)  # D, (b', h', n, f)
            grad_out = grad_heads[bs, :, hs].transpose(1, 2)  # (b', h', n, f)
            if scaled_weight is None:
                grad_d = grad_out
            else:  # through the RMSNorm: dD = r·u − D·r³·mean(u ∘ D), u = s·w ∘ dY
                r = inv_rms[bs, hs]  # (b', h', n, 1)
                normed = differential * r
                grad_weight += torch.einsum("bhnf,bhnf->f", grad_out, normed)
                u = grad_out * scaled_weight
                grad_d = (u - normed * (u * normed).mean(dim=-1, keepdim=True)).mul_(r)
                del normed, u
            # dD and dC of this pair block: the CMRR term's parts, ∂/∂D = α·D, ∂/∂C = β·C.
            grad_c = None
            if alpha is not None:
                grad_d = grad_d + alpha[bs, hs] * differential
                grad_c = (0.5 * beta[bs, hs]) * (a1 + a2)
            del differential
            grad_lam -= torch.sum(grad_d * a1)  # D = A2 − λ·A1
            # Each map's output gradient: dA2 = dD + dC/2, dA1 = −λ·dD + dC/2.
            grad_outputs = torch.stack((grad_d, grad_d * -lam), dim=2)
            if grad_c is not None:
                grad_outputs += 0.5 * grad_c.unsqueeze(2)
            # −rowsum(P ∘ dP) = −⟨dA, A⟩ per row and map, (b', h', 2, n, 1).
            neg_row_dot = (grad_outputs * outputs).sum(dim=-1, keepdim=True).neg_()
            del grad_d, grad_c

            k_block = k[bs, hs]  # (b', h', 2, m, e)
            k_t = k_block.transpose(-1, -2)
            v_t = v[bs, hs].transpose(-1, -2).reshape(-1, f, m)  # (b'·h', f, m)
            grad_k_block = torch.zeros_like(k_block)
            grad_v_block = torch.zeros_like(v[bs, hs])  # (b', h', m, f)
            for rows in row_slices:
                q_block = q[bs, hs, :, rows]  # (b', h', 2, r, e), scaled
                scores = block_scores(q_block, k_t, mask, settings.is_causal, (bs, hs, rows))
                probs = scores.add_(neg_log_sum_exp[bs, hs, :, rows]).exp_()  # (b', h', 2, r, m)
                grad_out_rows = _flat_rows(grad_outputs[:, :, :, rows])  # (b'·h', 2r, f)
                # dP − rowsum(P ∘ dP) in one product, then dS = P ∘ (dP − rowsum(P ∘ dP)).
                grad_scores = torch.baddbmm(
                    _flat_rows(neg_row_dot[:, :, :, rows]), grad_out_rows, v_t
                ).view_as(probs)
                grad_scores.mul_(probs)
                grad_q_block = torch.matmul(grad_scores, k_block).mul_(e**-0.5)
                grad_q[bs, rows, hs] = grad_q_block.permute(0, 3, 1, 2, 4)
                grad_k_block.view(-1, m, e).baddbmm_(
                    grad_scores.flatten(0, 2).transpose(1, 2),
                    q_block.reshape(-1, *q_block.shape[-2:]),
                )
                # v is shared by both maps of a pair: dv = Σ over both maps and rows of Pᵀ·dA.
                grad_v_block.view(-1, m, f).baddbmm_(
                    _flat_rows(probs).transpose(1, 2), grad_out_rows
                )
                del scores, probs, grad_scores, grad_q_block
            grad_k[bs, :, hs] = grad_k_block.permute(0, 3, 1, 2, 4)
            grad_v[bs, :, hs] = grad_v_block.transpose(1, 2)
        if grad_weight is not None:
            grad_weight = (grad_weight * settings.output_scale).to(norm_weight.dtype)
        out_dtype = settings.out_dtype
        return (
            grad_q.to(out_dtype),
            grad_k.to(out_dtype),
            grad_v.to(out_dtype),
            grad_lam,
            grad_weight,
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
    cmrr: bool = False,
    query_weights: torch.Tensor | None = None,
    norm_weight: torch.Tensor | None = None,
    norm_eps: float = 1e-5,
    output_scale: float = 1.0,
    block_rows: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """The differential pairs' outputs and, with ``cmrr``, the CMRR term.

    Token-major, as projections produce them: q (b, n, 2h, e), k (b, m, 2h, e) with maps 2h
    and 2h+1 forming pair h, v (b, m, h, 2e); ``lam``: 0-dim λ (differentiable); ``mask``:
    additive, broadcastable to (b, 2h, n, m) (masks are not differentiated).

    Returns ``(heads, term)``. ``heads`` (b, n, h, 2e) is D = A2 − λ·A1, or with ``norm_weight``
    the layer's head output RMSNorm(D)·w·``output_scale`` (RMSNorm over 2e with ``norm_eps``;
    differentiable in w). ``term`` is what ``cmrr.cmrr_hinge(D, C, query_weights)`` gives
    (differentiable), or None without ``cmrr``. ``block_rows`` fixes the query rows of a block
    (default: from the block size).
    """
    b, n, g, _ = q.shape
    h = v.shape[2]
    if g != 2 * h:
        raise ValueError(f"q has {g} maps but v has {h} pairs; expected 2 maps a pair")
    settings = _Settings(
        lam=float(lam.detach()),
        is_causal=is_causal,
        blocks=Blocks.plan(b, h, n, k.shape[1], block_rows),
        out_dtype=q.dtype,
        with_cmrr=cmrr,
        with_norm=norm_weight is not None,
        norm_eps=norm_eps,
        output_scale=output_scale,
    )
    weight = norm_weight if norm_weight is not None else torch.ones(0, device=q.device)
    heads, term = _SharedSoftmaxPairs.apply(
        q.unflatten(2, (h, 2)),
        k.unflatten(2, (h, 2)),
        v,
        lam,
        weight,
        mask,
        query_weights,
        settings,
    )
    return heads, term if cmrr else None
