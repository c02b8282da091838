"""Convex upsampling (RAFT; used by RVT-2's heads): each full-resolution pixel is a softmax-
weighted combination of the 3×3 low-resolution neighbours of its patch.

Axes: b batch, c channels, h/w low-resolution size, r upsampling ratio (the patch size).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn


def convex_upsample(values: torch.Tensor, mask_logits: torch.Tensor, ratio: int) -> torch.Tensor:
    """(b, c, h, w) values and (b, 9·r², h, w) weights → (b, c, h·r, w·r)."""
    _, c, h, w = values.shape
    weights = rearrange(mask_logits, "b (k r1 r2) h w -> b 1 k r1 r2 h w", k=9, r1=ratio, r2=ratio)
    weights = torch.softmax(weights, dim=2)  # over the 9 neighbours
    neighbours = F.unfold(values, kernel_size=3, padding=1)  # (b, c·9, h·w)
    neighbours = rearrange(neighbours, "b (c k) (h w) -> b c k 1 1 h w", c=c, k=9, h=h, w=w)
    up = (weights * neighbours).sum(dim=2)  # (b, c, r1, r2, h, w)
    return rearrange(up, "b c r1 r2 h w -> b c (h r1) (w r2)")


class ConvexUpsampleHead(nn.Module):
    """Token features (b, d, h, w) → full-resolution maps (b, out, h·r, w·r)."""

    def __init__(self, in_dim: int, out_dim: int, ratio: int, hidden: int | None = None) -> None:
        super().__init__()
        hidden = hidden or in_dim
        self.ratio = ratio
        self.trunk = nn.Sequential(
            nn.Conv2d(in_dim, hidden, 3, padding=1), nn.GELU(), nn.Conv2d(hidden, hidden, 1)
        )
        self.values = nn.Conv2d(hidden, out_dim, 1)
        self.mask = nn.Conv2d(hidden, 9 * ratio * ratio, 1)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        trunk = self.trunk(features)
        # RAFT scales the mask logits by 0.25; RVT-2 by 0.1: a smoother start.
        return convex_upsample(self.values(trunk), 0.1 * self.mask(trunk), self.ratio)
