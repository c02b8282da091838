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

Row terms ride inside the matrix products instead of costing a pass over the maps: q and k
carry one spare channel (q's holds a term per query row, k's is 1), so q·kᵀ comes out with the
term subtracted, and the value carries a channel of ones that does the same for dP. Without
masks the forward needs no pass for the row maxima either: it shifts each row by the bound
‖q_i‖·max_j ‖k_j‖, which no score exceeds, and recomputes a block with the exact maxima only in
the rare case where the bound is so loose that a row's weights underflow.

It returns the pairs' outputs D = A2 − λ·A1 (b, n, h, 2e), or the layer's head outputs
RMSNorm(D)·w·scale, and, when asked, the CMRR term of the layer (``cmrr.py``), all computed
inside: the common mode C = (A1 + A2)/2, D itself and the norm's intermediates never become
tensors of the caller's graph. Backward keeps the two maps' outputs A1, A2 and rebuilds D and
C from them. What this saves is memory (the layer's peak at the paper size is 1.24× standard
attention's, against 2× through SDPA); its speed is bounded by the eager PyTorch calls it is
made of (see the package README).

Arithmetic is in float32 at least. No dropout on the maps (the layer uses SDPA when it has
dropout) and no returned weights (the reference path gives those).

Axes: b batch, h pairs, p flattened (batch, pair) and P = b·h, t the two maps of a pair (A2
first, then A1, as in the reference layout), n queries, r query rows of a block, m keys, e
half-head width, f value width (2e).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ampattention.cmrr import cmrr_hinge_from_norms
from ampattention.precision import at_least_float32
from ampattention.shared_softmax_blocks import (
    Blocks,
    TokenMajorPairs,
    block_scores,
    mask_per_pair,
    pairs_first_with_column,
    values_with_ones,
)

# A row whose unnormalised weights sum to less than this had its bound far above its largest
# score (by over 69 in the exponent); its block is recomputed with the exact row maxima.
_TINY_ROW_SUM = 1e-30


def _exact_shift_weights(
    q_rows: torch.Tensor, k_t: torch.Tensor, mask_rows: torch.Tensor | None, causal_from: int | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Unnormalised maps exp(s − max s) of one block and their row sums; sets q's spare
    channel to −max. q_rows (p', 2, r, e+1), k_t (p', 2, e+1, m) with their spare channels."""
    e = q_rows.shape[-1] - 1
    scores = block_scores(q_rows[..., :e], k_t[..., :e, :], mask_rows, causal_from)
    row_max = scores.amax(dim=-1, keepdim=True)  # (p', 2, r, 1)
    torch.neg(row_max.squeeze(-1), out=q_rows[..., e])
    weights = scores.sub_(row_max).exp_()
    return weights, weights.sum(dim=-1, keepdim=True)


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


def _row_blocks(blocks: Blocks, x: torch.Tensor | None, count: int, dim: int = 2) -> list:
    """Row-block views of a pair block's tensor; a tensor broadcast along rows (or None) is
    repeated."""
    if x is None or x.shape[dim] == 1:
        return [x] * count
    return list(blocks.row_splits(x, dim))


def _map_output_gradients(
    outputs: torch.Tensor,
    grad_out: torch.Tensor,
    lam: float,
    inv_rms: torch.Tensor,
    scaled_weight: torch.Tensor | None,
    grad_weight: torch.Tensor | None,
    alpha: torch.Tensor | None,
    beta: torch.Tensor | None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One pair block's map-output gradients from the head outputs' gradient, and ∂/∂λ.

    outputs (p', 2, n, f): A2, A1; grad_out (p', n, f); inv_rms (p', n, 1): 1/rms(D) of the
    forward; alpha, beta (p', n, 1) or None: the CMRR term's ∂/∂D = α·D and ∂/∂C = β·C.
    Adds the norm weight's gradient (before the output scale) into ``grad_weight``.

    Every term is a row scalar times a row of u = s·w ∘ dY, D, A1 or A2, so each is one pass:
    dD = r·u + c·D with c = α − r³·mean(u ∘ D) (the RMSNorm's backward plus the CMRR term's),
    dA2 = dD + (β/4)·(A1 + A2), dA1 = −λ·dD + (β/4)·(A1 + A2), ∂/∂λ = −Σ dD ∘ A1. Returns
    dA2, dA1 with −⟨dA, A⟩ of each row in a spare last channel, (p', 2, n, f+1)."""
    a2, a1 = outputs.unbind(dim=1)  # (p', n, f)
    differential = torch.sub(a2, a1, alpha=lam)  # D
    f = differential.shape[-1]
    if scaled_weight is None:
        grad_d = grad_out if alpha is None else torch.addcmul(grad_out, differential, alpha)
    else:
        grad_weight += torch.bmm(inv_rms.transpose(1, 2), grad_out * differential).sum(dim=(0, 1))
        u = grad_out * scaled_weight
        coefficient = inv_rms.pow(3).mul_(torch.linalg.vecdot(u, differential).unsqueeze(-1))
        coefficient = coefficient.mul_(-1.0 / f)
        if alpha is not None:
            coefficient += alpha
        grad_d = u.mul_(inv_rms).addcmul_(differential, coefficient)
    lam_part = torch.linalg.vecdot(grad_d, a1).sum()
    grad_outputs = torch.empty(
        *outputs.shape[:3], f + 1, dtype=outputs.dtype, device=outputs.device
    )
    grad_maps = grad_outputs[..., :f]
    if beta is None:
        grad_maps[:, 0].copy_(grad_d)
        torch.mul(grad_d, -lam, out=grad_maps[:, 1])
    else:
        common = torch.add(a1, a2).mul_(0.25 * beta)  # (β/4)·(A1 + A2) = dC/2
        torch.add(common, grad_d, out=grad_maps[:, 0])
        torch.add(common, grad_d, alpha=-lam, out=grad_maps[:, 1])
    torch.linalg.vecdot(grad_maps, outputs, out=grad_outputs[..., f]).neg_()
    return grad_outputs, lam_part


class _SharedSoftmaxPairs(torch.autograd.Function):
    """Inputs are token-major, as projections make them: q (b, n, h, 2, e), k (b, m, h, 2, e),
    v (b, m, h, f). Inside, they are copied once to pair-major layout, q (P, 2, n, e) pre-scaled
    by 1/√e, k (P, 2, m, e), v (P, m, f), so that every block is a view."""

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
        m, f = v.shape[1], v.shape[3]
        pairs = b * h
        # Pair-major copies with a spare channel: q's carries −(the row's shift), k's is 1, so
        # that q·kᵀ comes out of the product with the shift already subtracted.
        q = pairs_first_with_column(q.to(precision), e**-0.5)  # (P, 2, n, e+1), scaled
        k = pairs_first_with_column(k.to(precision))  # (P, 2, m, e+1)
        k[..., e] = 1.0
        v = values_with_ones(v.to(precision))  # (P, m, f+1)
        values = v[..., :f]
        mask = mask_per_pair(mask, b, h, precision)  # (P, 2|1, n|1, m)
        lam, blocks = settings.lam, settings.blocks
        bounded = mask is None and not settings.is_causal
        if bounded:  # shift = ‖q_i‖·max_j ‖k_j‖ ≥ every score of row i (Cauchy–Schwarz)
            key_norm = torch.linalg.vector_norm(k[..., :e], dim=-1).amax(dim=-1, keepdim=True)
            torch.mul(torch.linalg.vector_norm(q[..., :e], dim=-1), key_norm, out=q[..., e])
            q[..., e].neg_()
        scaled_weight = None
        if settings.with_norm:
            scaled_weight = norm_weight.detach().to(precision) * settings.output_scale

        per_map = torch.empty(pairs, 2, n, f, dtype=precision, device=q.device)  # A2, A1
        heads = torch.empty(b, n, h, f, dtype=precision, device=q.device)
        token_major = TokenMajorPairs(h)
        diff_norm = torch.empty(pairs, n, dtype=precision, device=q.device)
        cm_norm = torch.empty_like(diff_norm)
        inv_rms = torch.empty(pairs, n, 1, dtype=precision, device=q.device)
        pair_blocks = zip(
            *(blocks.pair_splits(x) for x in (q, k, values, per_map, diff_norm, cm_norm, inv_rms)),
            blocks.pair_splits(mask) if mask is not None else [None] * pairs,
            blocks.pair_ranges(pairs),
            strict=False,
        )
        for q_p, k_p, v_p, out_p, dn_p, cn_p, rms_p, mask_p, (p0, p1) in pair_blocks:
            k_t = k_p.transpose(-1, -2)  # (p', 2, e+1, m)
            q_rows = blocks.row_splits(q_p)
            count = len(q_rows)
            start = 0
            for q_r, out_r, mask_r in zip(
                q_rows, blocks.row_splits(out_p), _row_blocks(blocks, mask_p, count), strict=True
            ):
                r = q_r.shape[2]
                causal_from = start if settings.is_causal else None
                weights = row_sum = None
                if bounded:  # unnormalised maps exp(s − shift), no pass for the row maxima
                    weights = torch.matmul(q_r, k_t).exp_()  # (p', 2, r, m)
                    row_sum = weights.sum(dim=-1, keepdim=True)
                    if bool(row_sum.amin() < _TINY_ROW_SUM):  # the bound is too loose here
                        weights = row_sum = None
                if weights is None:
                    weights, row_sum = _exact_shift_weights(q_r, k_t, mask_r, causal_from)
                # The spare channel becomes −(log-sum-exp) of the row, for the backward.
                q_r[..., e].sub_(torch.log(row_sum).squeeze(-1))
                # Both maps times the pair's value, (p', 2r, m) @ (p', m, f), normalised after
                # the product (r×f divisions, not r×m).
                products = torch.bmm(weights.view(-1, 2 * r, m), v_p).view(-1, 2, r, f)
                torch.div(products, row_sum, out=out_r)
                start += r
                del weights, products
            a2, a1 = out_p.unbind(dim=1)  # (p', n, f)
            differential = torch.sub(a2, a1, alpha=lam)  # D
            if settings.with_cmrr or scaled_weight is not None:
                torch.linalg.vector_norm(differential, dim=-1, out=dn_p)
            if settings.with_cmrr:
                torch.linalg.vector_norm(a1 + a2, dim=-1, out=cn_p).mul_(0.5)
            heads_p = token_major.view(heads, p0, p1)  # (p', n, f), or None across batches
            if scaled_weight is None:
                heads_block = differential
            else:  # the head's RMSNorm: D / rms(D) · w, times the output scale, rms² = ‖D‖²/f
                mean_square = dn_p.square().mul_(1.0 / f).add_(settings.norm_eps)
                torch.rsqrt(mean_square.unsqueeze(-1), out=rms_p)
                if heads_p is not None:  # written straight into the token-major output
                    torch.mul(differential, rms_p, out=heads_p).mul_(scaled_weight)
                    continue
                heads_block = differential.mul_(rms_p).mul_(scaled_weight)
            if heads_p is not None:
                heads_p.copy_(heads_block)
            else:
                token_major.write(heads, p0, p1, heads_block)

        if settings.with_cmrr:
            term = cmrr_hinge_from_norms(
                diff_norm.view(b, h, n), cm_norm.view(b, h, n), query_weights
            )
        else:
            term = torch.zeros((), dtype=precision, device=q.device)
            ctx.mark_non_differentiable(term)
        ctx.save_for_backward(q, k, v, norm_weight, mask, per_map, diff_norm, cm_norm, inv_rms)
        ctx.query_weights, ctx.settings = query_weights, settings
        return heads.to(settings.out_dtype), term

    @staticmethod
    def backward(ctx, grad_heads, grad_term):
        q, k, v, norm_weight, mask, per_map, diff_norm, cm_norm, inv_rms = ctx.saved_tensors
        settings: _Settings = ctx.settings
        lam, blocks = settings.lam, settings.blocks
        precision = q.dtype
        pairs, _, n = q.shape[:3]
        e = q.shape[3] - 1  # q and k carry the spare channel, v a channel of ones
        m, f = v.shape[1], v.shape[2] - 1
        b = settings.batch
        h = pairs // b
        grad_heads = grad_heads.to(precision)  # (b, n, h, f)
        token_major = TokenMajorPairs(h)
        alpha = beta = None
        if settings.with_cmrr and grad_term is not None:
            alpha, beta = _cmrr_row_coefficients(
                grad_term.to(precision),
                diff_norm.view(b, h, n),
                cm_norm.view(b, h, n),
                ctx.query_weights,
            )
            alpha, beta = alpha.view(pairs, n, 1), beta.view(pairs, n, 1)
        scaled_weight = grad_weight = None
        if settings.with_norm:
            scaled_weight = norm_weight.detach().to(precision) * settings.output_scale
            grad_weight = torch.zeros(f, dtype=precision, device=q.device)

        # Gradients in the inputs' token-major layout, written block by block.
        grad_q = torch.empty(b, n, h, 2, e, dtype=precision, device=q.device)
        grad_k = torch.empty(b, m, h, 2, e, dtype=precision, device=q.device)
        grad_v = torch.empty(b, m, h, f, dtype=precision, device=q.device)
        grad_lam = torch.zeros((), dtype=precision, device=q.device)
        per_pair = [blocks.pair_splits(x) for x in (q, k, v, per_map, inv_rms)]
        per_pair += [
            blocks.pair_splits(x) if x is not None else [None] * pairs for x in (alpha, beta, mask)
        ]
        per_pair.append(blocks.pair_ranges(pairs))
        for q_p, k_p, v_p, outputs, rms_p, alpha_p, beta_p, mask_p, (p0, p1) in zip(
            *per_pair, strict=False
        ):
            grad_out = token_major.read(grad_heads, p0, p1)  # (p', n, f)
            gq_p = token_major.view(grad_q, p0, p1)  # (p', 2, n, e), or None across batches
            if gq_p is None:
                gq_p = torch.empty_like(q_p[..., :e])
            gk_p = torch.zeros_like(k_p[..., :e])  # (p', 2, m, e)
            gv_p = torch.zeros_like(v_p[..., :f])  # (p', m, f)
            grad_outputs, lam_part = _map_output_gradients(
                outputs, grad_out, lam, rms_p, scaled_weight, grad_weight, alpha_p, beta_p
            )  # (p', 2, n, f+1)
            grad_lam -= lam_part

            k_t = k_p.transpose(-1, -2)  # (p', 2, e+1, m)
            v_t = v_p.transpose(-1, -2)  # (p', f+1, m)
            q_rows = blocks.row_splits(q_p)
            count = len(q_rows)
            start = 0
            for q_r, gout_r, gq_r, mask_r in zip(
                q_rows,
                blocks.row_splits(grad_outputs),
                blocks.row_splits(gq_p),
                _row_blocks(blocks, mask_p, count),
                strict=True,
            ):
                r = q_r.shape[2]
                # The spare channels subtract the log-sum-exp inside the product: P directly.
                scores = block_scores(q_r, k_t, mask_r, start if settings.is_causal else None)
                probs = scores.exp_()  # (p', 2, r, m)
                grad_out_rows = gout_r.reshape(-1, 2 * r, f + 1)  # (p', 2r, f+1), a small copy
                # dP − rowsum(P ∘ dP) in one product (v's ones), then dS = P ∘ that.
                grad_scores = torch.bmm(grad_out_rows, v_t).view_as(probs).mul_(probs)
                torch.mul(torch.matmul(grad_scores, k_p[..., :e]), e**-0.5, out=gq_r)
                gk_p.view(-1, m, e).baddbmm_(
                    grad_scores.view(-1, r, m).transpose(1, 2), q_r[..., :e].reshape(-1, r, e)
                )
                # v is shared by both maps of a pair: dv = Σ over both maps and rows of Pᵀ·dA.
                gv_p.baddbmm_(probs.view(-1, 2 * r, m).transpose(1, 2), grad_out_rows[..., :f])
                start += r
                del scores, probs, grad_scores
            for target, block in ((grad_q, gq_p), (grad_k, gk_p), (grad_v, gv_p)):
                view = token_major.view(target, p0, p1)
                if view is None:
                    token_major.write(target, p0, p1, block)
                elif view.data_ptr() != block.data_ptr():
                    view.copy_(block)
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
        blocks=Blocks.plan(b * h, n, k.shape[1], block_rows),
        batch=b,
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
