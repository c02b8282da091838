"""Differential attention that computes each softmax map once for the pair's full-width value.

The fused kernels behind ``scaled_dot_product_attention`` on the CPU need query, key and value
of one head width, while a differential pair has two maps of half-head width e over a value of
width 2e. Feeding them the pair means either padding q and k to 2e (twice the q·kᵀ work) or
splitting the value in halves (twice the q·kᵀ and softmax work). This module does what a fused
kernel would, block by block (``shared_softmax_blocks.py``), with an autograd function of its
own:

* forward: for each block of (pairs, query rows), the scores of both maps, their softmax and
  the products with the shared value; of the maps it keeps only each row's log-sum-exp;
* backward: recomputes each block's maps from the log-sum-exp and forms the gradients of q, k,
  v and λ (FlashAttention's scheme: rowsum(P ∘ dP) = ⟨dA, A⟩ row by row, no map-sized sum).

It returns the pairs' outputs D = A2 − λ·A1 (b, n, h, 2e), or the layer's head outputs
RMSNorm(D)·w·scale, and, when asked, the CMRR term of the layer (``cmrr.py``), all computed
inside: the common mode C = (A1 + A2)/2, D itself and the norm's intermediates never become
tensors of the caller's graph. Backward keeps the two maps' outputs A1, A2 and rebuilds D and
C from them. At the paper size the layer's peak memory is 1.16× standard attention's (2×
through SDPA).

It runs in one of two cores that compute the same function:

* the compiled C++ core (``native_core.py``, ``csrc/shared_softmax_core.cpp``), where a
  compiler is available: everything (the maps, the norm, the CMRR norms, every gradient) for
  all pairs in one call, reading the token-major inputs and writing the outputs and gradients
  in place (``_compiled_forward``, ``_compiled_backward``); without autograd, an inference
  operator that multiplies each value once by P2 − λ·P1 (``_compiled_inference``);
* eager PyTorch calls block by block (``_eager_forward``, ``_eager_backward``), on pair-major
  copies of the inputs.

Arithmetic is in float32 at least. No dropout on the maps (the layer uses SDPA when it has
dropout) and no returned weights (the reference path gives those).

Axes: b batch, h pairs, p flattened (batch, pair) and P = b·h, t the two maps of a pair (A2
first, then A1, as in the reference layout), n queries, r query rows of a block, m keys, e
half-head width, f value width (2e).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, TypeVar, cast

import torch
from torch import Tensor

from ampattention import native_core
from ampattention.cmrr import cmrr_hinge_from_norms
from ampattention.precision import at_least_float32
from ampattention.shared_softmax_blocks import (
    Blocks,
    TokenMajorPairs,
    block_scores,
    mask_per_pair,
    pairs_first,
)

# autograd's context object, which carries this module's own attributes (settings,
# query_weights) beside the saved tensors; FunctionCtx declares none of them.
Context = Any
# One gradient per input of _SharedSoftmaxPairs.forward (q, k, v, λ, norm weight; then None for
# the mask, the query weights and the settings, which are not differentiated).
InputGradients = tuple[Tensor, Tensor, Tensor, Tensor, Tensor | None, None, None, None]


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
    batch: int
    out_dtype: torch.dtype
    with_cmrr: bool
    with_norm: bool
    norm_eps: float
    output_scale: float
    compiled_core: bool  # True: the compiled C++ core (native_core.py); False: the eager blocks
    tile_rows: int  # query rows of one of the compiled core's tiles (unused by the eager blocks)

    def __post_init__(self) -> None:
        if self.tile_rows < 1:
            raise ValueError(f"tile_rows must be a positive row count, got {self.tile_rows}")


def _row_blocks(blocks: Blocks, x: Tensor | None, count: int, dim: int = 2) -> list[Tensor | None]:
    """Row-block views of a pair block's tensor; a tensor broadcast along rows (or None) is
    repeated."""
    if x is None or x.shape[dim] == 1:
        return [x] * count
    return list(blocks.row_splits(x, dim))


def _eager_maps(
    q_p: Tensor,
    k_p: Tensor,
    v_p: Tensor,
    out_p: Tensor,
    nlse_p: Tensor,
    mask_p: Tensor | None,
    blocks: Blocks,
    is_causal: bool,
) -> None:
    """One pair block's normalised map outputs and −log-sum-exp, in PyTorch calls, block by
    block of query rows: q_p (p', 2, n, e) scaled, k_p (p', 2, m, e), v_p (p', m, f) →
    out_p (p', 2, n, f), nlse_p (p', 2, n, 1)."""
    m, f = v_p.shape[1], v_p.shape[2]
    k_t = k_p.transpose(-1, -2)  # (p', 2, e, m)
    q_rows = blocks.row_splits(q_p)
    count = len(q_rows)
    start = 0
    for q_r, out_r, nlse_r, mask_r in zip(
        q_rows,
        blocks.row_splits(out_p),
        blocks.row_splits(nlse_p),
        _row_blocks(blocks, mask_p, count),
        strict=True,
    ):
        r = q_r.shape[2]
        scores = block_scores(q_r, k_t, mask_r, start if is_causal else None)
        row_max = scores.amax(dim=-1, keepdim=True)  # (p', 2, r, 1)
        weights = scores.sub_(row_max).exp_()  # unnormalised maps, in place
        row_sum = weights.sum(dim=-1, keepdim=True)
        torch.neg(row_max, out=nlse_r).sub_(torch.log(row_sum))
        # Both maps times the pair's value, (p', 2r, m) @ (p', m, f), normalised after
        # the product (r×f divisions, not r×m).
        products = torch.bmm(weights.view(-1, 2 * r, m), v_p).view(-1, 2, r, f)
        torch.div(products, row_sum, out=out_r)
        start += r
        del scores, weights, products


def _heads_of_pairs(
    outputs: Tensor,
    lam: float,
    settings: _Settings,
    scaled_weight: Tensor | None,
    dn_p: Tensor,
    cn_p: Tensor,
    rms_p: Tensor,
) -> Tensor:
    """Pairs' head outputs from their maps' outputs (p', 2, n, f): D = A2 − λ·A1, or
    RMSNorm(D)·w·scale (its 1/rms into rms_p (p', n, 1)); with CMRR the norms ‖D‖ and
    ‖(A1 + A2)/2‖ into dn_p, cn_p (p', n). Returns (p', n, f)."""
    a2, a1 = outputs.unbind(dim=1)  # (p', n, f)
    differential = torch.sub(a2, a1, alpha=lam)  # D
    if settings.with_cmrr:
        torch.linalg.vector_norm(differential, dim=-1, out=dn_p)
        torch.linalg.vector_norm(a1 + a2, dim=-1, out=cn_p).mul_(0.5)
    if scaled_weight is None:
        return differential
    # The head's RMSNorm: D / rms(D) · w, times the output scale.
    mean_square = differential.square().mean(dim=-1, keepdim=True)
    torch.rsqrt(mean_square.add_(settings.norm_eps), out=rms_p)
    return differential.mul_(rms_p).mul_(scaled_weight)


def _map_output_gradients(
    outputs: Tensor,
    grad_out: Tensor,
    rms_p: Tensor,
    alpha_p: Tensor | None,
    beta_p: Tensor | None,
    lam: float,
    scaled_weight: Tensor | None,
    grad_weight: Tensor | None,
) -> tuple[Tensor, Tensor, Tensor]:
    """One pair block's map-output gradients from the head outputs' gradient.

    outputs (p', 2, n, f): A2, A1; grad_out (p', n, f); rms_p (p', n, 1): 1/rms(D) of the
    forward; alpha_p, beta_p (p', n, 1) or None: the CMRR term's ∂/∂D = α·D and ∂/∂C = β·C.
    Adds the norm weight's gradient (before the output scale) into ``grad_weight``. Returns
    (dA (p', 2, n, f), −⟨dA, A⟩ per row (p', 2, n, 1), ∂/∂λ of the block)."""
    a2, a1 = outputs.unbind(dim=1)  # (p', n, f)
    differential = torch.sub(a2, a1, alpha=lam)  # D
    if scaled_weight is None:
        grad_d = grad_out
    else:  # through the RMSNorm: dD = r·u − D·r³·mean(u ∘ D), u = s·w ∘ dY
        normed = differential * rms_p
        assert grad_weight is not None  # allocated exactly when the head has its norm
        grad_weight += (grad_out * normed).sum(dim=(0, 1))
        u = grad_out * scaled_weight
        grad_d = (u - normed * (u * normed).mean(dim=-1, keepdim=True)).mul_(rms_p)
        del normed, u
    # dD and dC of this pair block: the CMRR term's parts, ∂/∂D = α·D, ∂/∂C = β·C.
    grad_c = None
    if alpha_p is not None and beta_p is not None:  # both or neither (with the CMRR term)
        grad_d = grad_d + alpha_p * differential
        grad_c = (0.5 * beta_p) * (a1 + a2)
    del differential
    grad_lam = -torch.sum(grad_d * a1)  # D = A2 − λ·A1
    # Each map's output gradient: dA2 = dD + dC/2, dA1 = −λ·dD + dC/2, (p', 2, n, f).
    grad_outputs = torch.stack((grad_d, grad_d * -lam), dim=1)
    if grad_c is not None:
        grad_outputs += 0.5 * grad_c.unsqueeze(1)
    # −rowsum(P ∘ dP) = −⟨dA, A⟩ per row and map, (p', 2, n, 1).
    neg_row_dot = (grad_outputs * outputs).sum(dim=-1, keepdim=True).neg_()
    return grad_outputs, neg_row_dot, grad_lam


def _eager_input_gradients(
    q_p: Tensor,
    k_p: Tensor,
    v_p: Tensor,
    nlse_p: Tensor,
    grad_outputs: Tensor,
    neg_row_dot: Tensor,
    mask_p: Tensor | None,
    gq_p: Tensor,
    gk_p: Tensor,
    gv_p: Tensor,
    blocks: Blocks,
    is_causal: bool,
) -> None:
    """One pair block's gradients of q (into gq_p), k and v (added into the zeroed gk_p, gv_p),
    in PyTorch calls, block by block of query rows (shapes as in ``_eager_maps``)."""
    e, m, f = q_p.shape[3], v_p.shape[1], v_p.shape[2]
    k_t = k_p.transpose(-1, -2)  # (p', 2, e, m)
    v_t = v_p.transpose(-1, -2)  # (p', f, m)
    q_rows = blocks.row_splits(q_p)
    count = len(q_rows)
    start = 0
    for q_r, nlse_r, gout_r, nrd_r, gq_r, mask_r in zip(
        q_rows,
        blocks.row_splits(nlse_p),
        blocks.row_splits(grad_outputs),
        blocks.row_splits(neg_row_dot),
        blocks.row_splits(gq_p),
        _row_blocks(blocks, mask_p, count),
        strict=True,
    ):
        r = q_r.shape[2]
        if mask_r is None and not is_causal:  # −lse added inside the product
            scores = torch.baddbmm(
                nlse_r.reshape(-1, r, 1), q_r.reshape(-1, r, e), k_t.reshape(-1, e, m)
            ).view(-1, 2, r, m)
        else:
            scores = block_scores(q_r, k_t, mask_r, start if is_causal else None)
            scores += nlse_r
        probs = scores.exp_()  # (p', 2, r, m)
        grad_out_rows = gout_r.reshape(-1, 2 * r, f)  # (p', 2r, f), a small copy
        # dP − rowsum(P ∘ dP) in one product, then dS = P ∘ (dP − rowsum(P ∘ dP)).
        grad_scores = torch.baddbmm(nrd_r.reshape(-1, 2 * r, 1), grad_out_rows, v_t)
        grad_scores = grad_scores.view_as(probs).mul_(probs)
        torch.mul(torch.matmul(grad_scores, k_p), e**-0.5, out=gq_r)
        gk_p.view(-1, m, e).baddbmm_(
            grad_scores.view(-1, r, m).transpose(1, 2), q_r.reshape(-1, r, e)
        )
        # v is shared by both maps of a pair: dv = Σ over both maps and rows of Pᵀ·dA.
        gv_p.baddbmm_(probs.view(-1, 2 * r, m).transpose(1, 2), grad_out_rows)
        start += r
        del scores, probs, grad_scores


class _SharedSoftmaxPairs(torch.autograd.Function):
    """Inputs are token-major, as projections make them: q (b, n, h, 2, e), k (b, m, h, 2, e),
    v (b, m, h, f). The compiled core reads and writes them in that layout; the eager blocks
    copy them once to pair-major layout, q (P, 2, n, e) pre-scaled by 1/√e, k (P, 2, m, e),
    v (P, m, f), so that every block is a view."""

    @staticmethod
    def forward(
        ctx: Context,
        q: Tensor,
        k: Tensor,
        v: Tensor,
        lam: Tensor,
        norm_weight: Tensor,
        mask: Tensor | None,
        query_weights: Tensor | None,
        settings: _Settings,
    ) -> tuple[Tensor, Tensor]:
        # Under autocast the products would drop to bf16/fp16; the kernel is float32 inside.
        with torch.autocast(q.device.type, enabled=False):
            if settings.compiled_core:
                return _compiled_forward(ctx, q, k, v, norm_weight, mask, query_weights, settings)
            return _eager_forward(ctx, q, k, v, norm_weight, mask, query_weights, settings)

    @staticmethod
    def backward(ctx: Context, grad_heads: Tensor, grad_term: Tensor | None) -> InputGradients:
        if ctx.settings.compiled_core:
            return _compiled_backward(ctx, grad_heads, grad_term)
        return _eager_backward(ctx, grad_heads, grad_term)


def _scaled_norm_weight(
    norm_weight: Tensor, settings: _Settings, precision: torch.dtype
) -> Tensor | None:
    """The head norm's weight times the output scale, detached, or None without the norm."""
    if not settings.with_norm:
        return None
    scaled: Tensor = norm_weight.detach().to(precision) * settings.output_scale
    return scaled


def _core_norm_weight(norm_weight: Tensor, settings: _Settings) -> Tensor | None:
    """The head norm's weight as the compiled core takes it (it applies the output scale)."""
    if not settings.with_norm:
        return None
    weight: Tensor = norm_weight.detach()
    return weight if weight.dtype == torch.float32 else weight.float()


def _cmrr_term(
    diff_norm: Tensor,
    cm_norm: Tensor,
    query_weights: Tensor | None,
    settings: _Settings,
    ctx: Context,
    b: int,
    h: int,
    n: int,
) -> Tensor:
    if settings.with_cmrr:
        return cmrr_hinge_from_norms(diff_norm.view(b, h, n), cm_norm.view(b, h, n), query_weights)
    term = torch.zeros((), dtype=diff_norm.dtype, device=diff_norm.device)
    ctx.mark_non_differentiable(term)
    return term


def _cmrr_coefficients(
    ctx: Context,
    grad_term: Tensor | None,
    diff_norm: Tensor,
    cm_norm: Tensor,
    b: int,
    h: int,
    n: int,
) -> tuple[Tensor, Tensor] | tuple[None, None]:
    """The CMRR term's row coefficients α, β (b·h, n, 1), or (None, None) without it."""
    settings: _Settings = ctx.settings
    if not settings.with_cmrr or grad_term is None:
        return None, None
    alpha, beta = _cmrr_row_coefficients(
        grad_term.to(diff_norm.dtype),
        diff_norm.view(b, h, n),
        cm_norm.view(b, h, n),
        ctx.query_weights,
    )
    return alpha.view(b * h, n, 1), beta.view(b * h, n, 1)


def _core_inputs(
    q: Tensor, k: Tensor, v: Tensor, mask: Tensor | None, batch: int, pairs_per_batch: int
) -> tuple[Tensor, Tensor, Tensor, Tensor | None]:
    """q, k, v in float32 (token-major, as given) and the mask as the compiled core reads it:
    (P, 2|1, n|1, m) with a dense keys' axis."""
    q, k, v = (x if x.dtype == torch.float32 else x.to(torch.float32) for x in (q, k, v))
    mask = mask_per_pair(mask, batch, pairs_per_batch, torch.float32)
    if mask is not None and mask.stride(-1) != 1:
        mask = mask.contiguous()
    return q, k, v, mask


def _compiled_forward(
    ctx: Context,
    q: Tensor,
    k: Tensor,
    v: Tensor,
    norm_weight: Tensor,
    mask: Tensor | None,
    query_weights: Tensor | None,
    settings: _Settings,
) -> tuple[Tensor, Tensor]:
    """Every pair in one call of the compiled core, on the token-major inputs themselves."""
    precision = torch.float32
    b, n, h, _, e = q.shape
    f = v.shape[3]
    pairs = b * h
    q, k, v, mask = _core_inputs(q, k, v, mask, b, h)
    q_maps, k_maps = q.flatten(2, 3), k.flatten(2, 3)  # (b, n|m, 2h, e) views
    per_map = torch.empty(pairs, 2, n, f, dtype=precision, device=q.device)  # A2, A1
    neg_log_sum_exp = torch.empty(pairs, 2, n, dtype=precision, device=q.device)
    heads = torch.empty(b, n, h, f, dtype=precision, device=q.device)
    diff_norm, cm_norm, inv_rms = (
        torch.empty(pairs, n, dtype=precision, device=q.device) for _ in range(3)
    )
    native_core.core().forward(
        q_maps,
        k_maps,
        v,
        mask,
        settings.is_causal,
        settings.tile_rows,
        e**-0.5,
        settings.lam,
        _core_norm_weight(norm_weight, settings),
        settings.output_scale,
        settings.norm_eps,
        per_map,
        neg_log_sum_exp,
        heads,
        diff_norm,
        cm_norm,
        inv_rms,
    )
    term = _cmrr_term(diff_norm, cm_norm, query_weights, settings, ctx, b, h, n)
    ctx.save_for_backward(
        q, k, v, norm_weight, mask, neg_log_sum_exp, per_map, diff_norm, cm_norm, inv_rms
    )
    ctx.query_weights, ctx.settings = query_weights, settings
    return heads.to(settings.out_dtype), term


def _compiled_inference(
    q: Tensor, k: Tensor, v: Tensor, norm_weight: Tensor, mask: Tensor | None, settings: _Settings
) -> Tensor:
    """Forward only, no autograd: the core's inference op, which multiplies each pair's value
    once by the combined map P2 − λ·P1 (the same heads as the training forward)."""
    b, n, _, e = q.shape
    h, f = v.shape[2], v.shape[3]
    q, k, v, mask = _core_inputs(q, k, v, mask, b, h)
    heads = torch.empty(b, n, h, f, dtype=torch.float32, device=q.device)
    native_core.core().forward_inference(
        q,
        k,
        v,
        mask,
        settings.is_causal,
        settings.tile_rows,
        e**-0.5,
        settings.lam,
        _core_norm_weight(norm_weight, settings),
        settings.output_scale,
        settings.norm_eps,
        heads,
    )
    return heads.to(settings.out_dtype)


def _compiled_backward(
    ctx: Context, grad_heads: Tensor, grad_term: Tensor | None
) -> InputGradients:
    q, k, v, norm_weight, mask, neg_log_sum_exp, per_map, diff_norm, cm_norm, inv_rms = (
        ctx.saved_tensors
    )
    settings: _Settings = ctx.settings
    precision = q.dtype
    b, n, h, _, e = q.shape
    pairs = b * h
    alpha, beta = _cmrr_coefficients(ctx, grad_term, diff_norm, cm_norm, b, h, n)
    grad_q, grad_k, grad_v = (torch.empty_like(x) for x in (q, k, v))
    grad_lam = torch.empty(pairs, dtype=precision, device=q.device)  # per pair: summed below
    grad_weight = torch.empty(pairs, v.shape[3], dtype=precision, device=q.device)
    native_core.core().backward(
        q.flatten(2, 3),
        k.flatten(2, 3),
        v,
        mask,
        settings.is_causal,
        settings.tile_rows,
        e**-0.5,
        settings.lam,
        _core_norm_weight(norm_weight, settings),
        settings.output_scale,
        per_map,
        neg_log_sum_exp,
        inv_rms,
        grad_heads.to(precision),
        None if alpha is None else alpha.view(pairs, n),
        None if beta is None else beta.view(pairs, n),
        grad_q.flatten(2, 3),
        grad_k.flatten(2, 3),
        grad_v,
        grad_lam,
        grad_weight,
    )
    weight_total = grad_weight.sum(dim=0) if settings.with_norm else None
    return _backward_result(
        grad_q, grad_k, grad_v, grad_lam.sum(), weight_total, settings, norm_weight
    )


def _eager_forward(
    ctx: Context,
    q: Tensor,
    k: Tensor,
    v: Tensor,
    norm_weight: Tensor,
    mask: Tensor | None,
    query_weights: Tensor | None,
    settings: _Settings,
) -> tuple[Tensor, Tensor]:
    """Block by block of pairs and query rows, in PyTorch calls (``shared_softmax_blocks``)."""
    precision = at_least_float32(q.dtype)
    b, n, h, _, e = q.shape
    m, f = v.shape[1], v.shape[3]
    pairs = b * h
    q = pairs_first(q.to(precision), e**-0.5)  # (P, 2, n, e), scaled
    k = pairs_first(k.to(precision))  # (P, 2, m, e)
    v = v.to(precision).transpose(1, 2).reshape(pairs, m, f)  # (P, m, f), a copy
    mask = mask_per_pair(mask, b, h, precision)  # (P, 2|1, n|1, m)
    lam, blocks = settings.lam, settings.blocks
    scaled_weight = _scaled_norm_weight(norm_weight, settings, precision)
    per_map = torch.empty(pairs, 2, n, f, dtype=precision, device=q.device)  # A2, A1
    neg_log_sum_exp = torch.empty(pairs, 2, n, 1, dtype=precision, device=q.device)
    heads = torch.empty(b, n, h, f, dtype=precision, device=q.device)
    token_major = TokenMajorPairs(h)
    diff_norm = torch.empty(pairs, n, dtype=precision, device=q.device)
    cm_norm = torch.empty_like(diff_norm)
    inv_rms = torch.empty(pairs, n, 1, dtype=precision, device=q.device)
    pair_blocks = zip(
        *(
            blocks.pair_splits(x)
            for x in (q, k, v, per_map, neg_log_sum_exp, diff_norm, cm_norm, inv_rms)
        ),
        blocks.pair_splits(mask) if mask is not None else [None] * pairs,
        blocks.pair_ranges(pairs),
        strict=False,
    )
    for q_p, k_p, v_p, out_p, nlse_p, dn_p, cn_p, rms_p, mask_p, (p0, p1) in pair_blocks:
        _eager_maps(q_p, k_p, v_p, out_p, nlse_p, mask_p, blocks, settings.is_causal)
        heads_block = _heads_of_pairs(out_p, lam, settings, scaled_weight, dn_p, cn_p, rms_p)
        heads_p = token_major.view(heads, p0, p1)  # (p', n, f), or None across batches
        if heads_p is not None:
            heads_p.copy_(heads_block)
        else:
            token_major.write(heads, p0, p1, heads_block)
    term = _cmrr_term(diff_norm, cm_norm, query_weights, settings, ctx, b, h, n)
    ctx.save_for_backward(
        q, k, v, norm_weight, mask, neg_log_sum_exp, per_map, diff_norm, cm_norm, inv_rms
    )
    ctx.query_weights, ctx.settings = query_weights, settings
    return heads.to(settings.out_dtype), term


def _eager_backward(ctx: Context, grad_heads: Tensor, grad_term: Tensor | None) -> InputGradients:
    q, k, v, norm_weight, mask, neg_log_sum_exp, per_map, diff_norm, cm_norm, inv_rms = (
        ctx.saved_tensors
    )
    settings: _Settings = ctx.settings
    lam, blocks = settings.lam, settings.blocks
    precision = q.dtype
    pairs, _, n, e = q.shape
    m, f = v.shape[1], v.shape[2]
    b = settings.batch
    h = pairs // b
    grad_heads = grad_heads.to(precision)  # (b, n, h, f)
    token_major = TokenMajorPairs(h)
    alpha, beta = _cmrr_coefficients(ctx, grad_term, diff_norm, cm_norm, b, h, n)
    scaled_weight = _scaled_norm_weight(norm_weight, settings, precision)
    grad_weight = None
    if settings.with_norm:
        grad_weight = torch.zeros(f, dtype=precision, device=q.device)

    # Gradients in the inputs' token-major layout, written block by block.
    grad_q = torch.empty(b, n, h, 2, e, dtype=precision, device=q.device)
    grad_k = torch.empty(b, m, h, 2, e, dtype=precision, device=q.device)
    grad_v = torch.empty(b, m, h, f, dtype=precision, device=q.device)
    grad_lam = torch.zeros((), dtype=precision, device=q.device)
    # Per block of pairs, side by side: tensors, optional tensors and the block's pair range.
    per_pair: list[Sequence[Any]] = [
        blocks.pair_splits(x) for x in (q, k, v, per_map, neg_log_sum_exp, inv_rms)
    ]
    per_pair += [
        blocks.pair_splits(x) if x is not None else [None] * pairs for x in (alpha, beta, mask)
    ]
    per_pair.append(blocks.pair_ranges(pairs))
    for q_p, k_p, v_p, outputs, nlse_p, rms_p, alpha_p, beta_p, mask_p, (p0, p1) in zip(
        *per_pair, strict=False
    ):
        grad_out = token_major.read(grad_heads, p0, p1)  # (p', n, f)
        grad_outputs, neg_row_dot, lam_part = _map_output_gradients(
            outputs, grad_out, rms_p, alpha_p, beta_p, lam, scaled_weight, grad_weight
        )
        grad_lam += lam_part
        del grad_out
        gq_view = token_major.view(grad_q, p0, p1)  # (p', 2, n, e), or None across batches
        gq_p = torch.empty_like(q_p) if gq_view is None else gq_view
        gk_p = torch.zeros_like(k_p)  # (p', 2, m, e)
        gv_p = torch.zeros_like(v_p)  # (p', m, f)
        _eager_input_gradients(
            q_p,
            k_p,
            v_p,
            nlse_p,
            grad_outputs,
            neg_row_dot,
            mask_p,
            gq_p,
            gk_p,
            gv_p,
            blocks,
            settings.is_causal,
        )
        for target, block in ((grad_q, gq_p), (grad_k, gk_p), (grad_v, gv_p)):
            view = token_major.view(target, p0, p1)
            if view is None:
                token_major.write(target, p0, p1, block)
            elif view.data_ptr() != block.data_ptr():
                view.copy_(block)
    return _backward_result(grad_q, grad_k, grad_v, grad_lam, grad_weight, settings, norm_weight)


def _backward_result(
    grad_q: Tensor,
    grad_k: Tensor,
    grad_v: Tensor,
    grad_lam: Tensor,
    grad_weight: Tensor | None,
    settings: _Settings,
    norm_weight: Tensor,
) -> InputGradients:
    """``_SharedSoftmaxPairs.backward``'s return value: one gradient per forward input."""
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


_Function = TypeVar("_Function", bound=Callable[..., Any])


def _run_eagerly_under_compile(function: _Function) -> _Function:
    """``torch.compiler.disable`` with the decorated function's type kept (torch's decorator
    carries no annotations)."""
    return cast(_Function, torch.compiler.disable(function))


CoreChoice = Literal["auto", "compiled", "eager"]
# Elements of one tile of one map in the compiled core, (r, m) in float32: 512 KiB, so that a
# thread's tiles stay in its core's cache from one product to the next.
NATIVE_TILE_ELEMENTS = 1 << 17


def _runs_compiled_core(core: CoreChoice, q: torch.Tensor) -> bool:
    """Whether the compiled core runs (True) or the eager blocks (False)."""
    if core not in ("auto", "compiled", "eager"):
        raise ValueError(f"core must be 'auto', 'compiled' or 'eager', got {core!r}")
    applies = q.device.type == "cpu" and at_least_float32(q.dtype) == torch.float32
    if core == "eager" or (core == "auto" and not applies):
        return False
    if core == "compiled" and not applies:
        raise ValueError(f"the compiled core runs float32 on the CPU, not {q.dtype} on {q.device}")
    if native_core.core() is None:
        native_core.warn_unavailable()
        if core == "compiled":
            raise RuntimeError(f"the compiled core is unavailable: {native_core.status().reason}")
        return False
    return True


def _tile_rows(queries: int, keys: int) -> int:
    """Query rows of one of the compiled core's tiles: a tile of ``NATIVE_TILE_ELEMENTS``, at
    least 16 rows, at most all of them (and one where there are none)."""
    return max(1, min(queries, max(16, NATIVE_TILE_ELEMENTS // max(keys, 1))))


# torch.compile runs this eagerly (a graph break): its blocks are a Python loop of calls to
# already-optimised kernels, which tracing would only unroll.
@_run_eagerly_under_compile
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
    core: CoreChoice = "auto",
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

    ``core``: ``"compiled"`` runs the maps and their gradients in the compiled CPU core
    (``native_core.py``; float32 CPU only, an error where it is unavailable), ``"eager"`` in
    PyTorch calls block by block, ``"auto"`` (default) the compiled core where it applies and
    the eager blocks elsewhere. Both compute the same function.
    """
    b, n, g, _ = q.shape
    h = v.shape[2]
    if g != 2 * h:
        raise ValueError(f"q has {g} maps but v has {h} pairs; expected 2 maps a pair")
    settings = _Settings(
        compiled_core=_runs_compiled_core(core, q),
        tile_rows=_tile_rows(n, k.shape[1]),
        lam=float(lam.detach()),
        is_causal=is_causal,
        blocks=Blocks.plan(b * h, n, k.shape[1], block_rows),
        batch=b,
        out_dtype=q.dtype,
        with_cmrr=cmrr,
        with_norm=norm_weight is not None,
        norm_eps=norm_eps,
        output_scale=output_scale,
    )
    weight = norm_weight if norm_weight is not None else torch.ones(0, device=q.device)
    inputs = (q, k, v, lam, weight)
    if (
        settings.compiled_core
        and not cmrr
        and not (torch.is_grad_enabled() and any(x.requires_grad for x in inputs))
    ):
        return _compiled_inference(q, k, v, weight, mask, settings), None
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
