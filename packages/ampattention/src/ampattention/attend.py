"""The attention math of AmpAttention, separate from the layer that owns the projections.

Two implementations of each operation, checked against each other by the tests (on the CPU the
layer's default fast path is instead the kernel of ``shared_softmax.py``):

* ``*_reference``: explicit scores, softmax in float32 and a matrix product. Easy to read,
  returns the probability maps, but holds (b, maps, n, m) scores in memory.
* ``*_sdpa``: ``torch.nn.functional.scaled_dot_product_attention``, which dispatches to a fused
  (flash / memory-efficient) kernel that never materialises the maps and accumulates the softmax
  in float32 under bf16/fp16.

Differential attention needs, for every pair h, two softmax maps P(2h), P(2h+1) of half-head
width applied to one shared value of full width 2e. Fused kernels differ in what they accept:

* ``"pad_qk"`` (the layer's ``kernel="sdpa_pad_qk"``, its fast path off the CPU): q and k are
  zero-padded from width e to 2e so that query, key and value share one head width, which
  every fused kernel (the CPU flash kernel included) accepts.
  Zero channels add nothing to q·k, the scale is passed explicitly as 1/√e, and each softmax is
  computed once for the full-width value: one kernel call for all 2H maps.
* ``"full_value"``: q and k stay at width e and the value at 2e. Only kernels that allow a
  different value width take this (CUDA's memory-efficient kernel); elsewhere SDPA falls back to
  its unfused math path. It skips the padded half of q·kᵀ.

Axes: b batch, h pairs, g maps (2h for differential attention, heads for standard), n queries,
m keys, e half-head width (the head width of the standard attention being replaced).
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F

from ampattention.precision import at_least_float32

SdpaStrategy = Literal["pad_qk", "full_value", "split_value"]


def _scores_reference(
    q: torch.Tensor, k: torch.Tensor, mask: torch.Tensor | None, is_causal: bool
) -> torch.Tensor:
    """Scaled scores q·kᵀ/√e plus masks, in float32 at least: (b, g, n, m)."""
    scale = q.shape[-1] ** -0.5
    precision = at_least_float32(q.dtype)
    scores: torch.Tensor = torch.matmul(q.to(precision), k.to(precision).transpose(-1, -2))
    scores = scores * scale
    if mask is not None:
        scores = scores + mask.to(precision)
    if is_causal:
        n, m = scores.shape[-2:]
        future = torch.ones(n, m, dtype=torch.bool, device=scores.device).triu(1)
        scores = scores.masked_fill(future, float("-inf"))
    return scores


def _probabilities_reference(
    q: torch.Tensor,
    k: torch.Tensor,
    mask: torch.Tensor | None,
    is_causal: bool,
    dropout_p: float,
) -> torch.Tensor:
    probs = torch.softmax(_scores_reference(q, k, mask, is_causal), dim=-1).to(q.dtype)
    if dropout_p > 0.0:
        probs = F.dropout(probs, p=dropout_p, training=True)
    return probs  # (b, g, n, m)


def differential_maps_reference(
    q: torch.Tensor,
    k: torch.Tensor,
    v: torch.Tensor,
    *,
    mask: torch.Tensor | None = None,
    is_causal: bool = False,
    dropout_p: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Both softmax maps of every pair applied to the pair's full-width value.

    q, k: (b, 2h, n|m, e); v: (b, h, m, 2e); mask: additive, broadcastable to (b, 2h, n, m).
    Returns ``outputs`` (b, h, 2, n, 2e) and ``probabilities`` (b, h, 2, n, m); index 0 of the
    third axis is map 2h (the paper's A2), index 1 is map 2h+1 (A1).
    """
    b, _, n, _ = q.shape
    pairs = v.shape[1]
    probs = _probabilities_reference(q, k, mask, is_causal, dropout_p)  # (b, 2h, n, m)
    probs = probs.view(b, pairs, 2, n, probs.shape[-1])  # (b, h, 2, n, m)
    outputs = torch.matmul(probs, v.unsqueeze(2))  # (b, h, 2, n, 2e)
    return outputs, probs


def differential_maps_sdpa(
    q: torch.Tensor,
    k: torch.Tensor,
    v: torch.Tensor,
    *,
    mask: torch.Tensor | None = None,
    is_causal: bool = False,
    dropout_p: float = 0.0,
    strategy: SdpaStrategy = "pad_qk",
) -> torch.Tensor:
    """Fused version of :func:`differential_maps_reference`; returns outputs (b, h, 2, n, 2e)."""
    b, g, n, e = q.shape
    pairs, m, full = v.shape[1], v.shape[2], v.shape[3]
    # Every map of a pair reads the pair's value: (b, h, m, 2e) -> (b, 2h, m, 2e).
    v_per_map = v.unsqueeze(2).expand(b, pairs, 2, m, full).reshape(b, g, m, full)
    if strategy == "split_value":
        halves = [
            F.scaled_dot_product_attention(
                q, k, half, attn_mask=mask, dropout_p=dropout_p, is_causal=is_causal
            )
            for half in v_per_map.chunk(2, dim=-1)
        ]  # 2 × (b, 2h, n, e)
        return torch.cat(halves, dim=-1).view(b, pairs, 2, n, full)
    if strategy == "pad_qk":
        q = F.pad(q, (0, full - e))  # (b, 2h, n, 2e)
        k = F.pad(k, (0, full - e))  # (b, 2h, m, 2e)
    elif strategy != "full_value":
        raise ValueError(
            f"strategy must be 'pad_qk', 'full_value' or 'split_value', got {strategy!r}"
        )
    outputs = F.scaled_dot_product_attention(
        q,
        k,
        v_per_map,
        attn_mask=mask,
        dropout_p=dropout_p,
        is_causal=is_causal,
        scale=e**-0.5,  # the half-head width, not the padded width
    )  # (b, 2h, n, 2e)
    return outputs.view(b, pairs, 2, n, full)


def standard_attention_reference(
    q: torch.Tensor,
    k: torch.Tensor,
    v: torch.Tensor,
    *,
    mask: torch.Tensor | None = None,
    is_causal: bool = False,
    dropout_p: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Plain multi-head attention. q, k, v: (b, g, n|m, e). Returns (b, g, n, e), (b, g, n, m)."""
    probs = _probabilities_reference(q, k, mask, is_causal, dropout_p)
    return torch.matmul(probs, v), probs


def standard_attention_sdpa(
    q: torch.Tensor,
    k: torch.Tensor,
    v: torch.Tensor,
    *,
    mask: torch.Tensor | None = None,
    is_causal: bool = False,
    dropout_p: float = 0.0,
) -> torch.Tensor:
    """Fused version of :func:`standard_attention_reference`; returns (b, g, n, e)."""
    return F.scaled_dot_product_attention(
        q, k, v, attn_mask=mask, dropout_p=dropout_p, is_causal=is_causal
    )
