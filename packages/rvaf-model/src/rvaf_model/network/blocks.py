"""Transformer blocks of RVAF: AmpAttention + GEGLU feed-forward, pre-norm, residual.

Paper §III-D/E: each module holds AmpAttention and a FeedForward of two Linear layers with a
GEGLU between them, with residual connections. Widths follow RVT-2's feed-forward
(d → 2·4d → GEGLU → 4d → d).

Axes: b batch, n tokens, d width.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ampattention import AmpAttention
from rvaf_model.config import AttentionVariant
from rvaf_model.network.reference_paths import use_reference


class _GatedGelu(torch.autograd.Function):
    """a ⊙ GELU(g) of h = [a; g] (…, 2H) → (…, H), with a backward that writes the two halves
    of dh in place: the same gradient as chunk → gelu → multiply, without concatenating the
    halves' gradients (a copy of h's size per call)."""

    @staticmethod
    def forward(ctx, hidden: torch.Tensor) -> torch.Tensor:
        value, gate = hidden.chunk(2, dim=-1)
        activated = F.gelu(gate)
        ctx.save_for_backward(hidden, activated)
        return value * activated

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        hidden, activated = ctx.saved_tensors
        value, gate = hidden.chunk(2, dim=-1)
        grad_hidden = torch.empty_like(hidden)
        grad_value, grad_gate = grad_hidden.chunk(2, dim=-1)
        torch.mul(grad, activated, out=grad_value)
        torch.ops.aten.gelu_backward.grad_input(grad * value, gate, grad_input=grad_gate)
        return grad_hidden


class GEGLUFeedForward(nn.Module):
    """x → W2 (a ⊙ GELU(g)) with [a; g] = W1 x (Shazeer, 2020)."""

    def __init__(self, dim: int, multiplier: int = 4, dropout: float = 0.0) -> None:
        super().__init__()
        hidden = dim * multiplier
        self.proj_in = nn.Linear(dim, 2 * hidden)
        self.proj_out = nn.Linear(hidden, dim)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        hidden = self.proj_in(x)  # (b, n, 2·4d): value and gate
        if use_reference():
            value, gate = hidden.chunk(2, dim=-1)  # (b, n, 4d) each
            return self.proj_out(self.dropout(value * F.gelu(gate)))
        return self.proj_out(self.dropout(_GatedGelu.apply(hidden)))


class AttentionBlock(nn.Module):
    """Pre-norm residual block: x + Attn(LN x), then x + FF(LN x)."""

    def __init__(
        self,
        dim: int,
        heads: int,
        depth: int,
        variant: AttentionVariant,
        dropout: float,
        ff_multiplier: int = 4,
    ) -> None:
        super().__init__()
        self.norm_attn = nn.LayerNorm(dim)
        self.attn = AmpAttention(dim, heads, depth=depth, variant=variant, dropout=dropout)
        self.norm_ff = nn.LayerNorm(dim)
        self.ff = GEGLUFeedForward(dim, ff_multiplier, dropout)

    def forward(
        self, x: torch.Tensor, key_padding_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        x = x + self.attn(self.norm_attn(x), key_padding_mask=key_padding_mask)
        return x + self.ff(self.norm_ff(x))


class BlockStack(nn.Module):
    """``count`` blocks whose AmpAttention depths run from ``first_depth`` (λ_init schedule)."""

    def __init__(
        self,
        dim: int,
        heads: int,
        count: int,
        first_depth: int,
        variant: AttentionVariant,
        dropout: float = 0.0,
        ff_multiplier: int = 4,
    ) -> None:
        super().__init__()
        self.blocks = nn.ModuleList(
            AttentionBlock(dim, heads, first_depth + i, variant, dropout, ff_multiplier)
            for i in range(count)
        )

    def forward(
        self, x: torch.Tensor, key_padding_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        for block in self.blocks:
            x = block(x, key_padding_mask)
        return x
