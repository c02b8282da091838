"""Convex upsampling (RAFT; used by RVT-2's heads): each full-resolution pixel is a softmax-
weighted combination of the 3×3 low-resolution neighbours of its patch.

The head's 1×1 convolutions run as matrix products over the pixels (``pointwise``): the same
function, about half the time of the convolution kernels at these sizes on a CPU. Their
parameters stay ``nn.Conv2d`` ones, so checkpoints and state dicts are unchanged.

Axes: b batch, c channels, h/w low-resolution size, r upsampling ratio (the patch size),
k the 9 neighbours.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn

from rvaf_model.network.reference_paths import use_reference


def convex_upsample(values: torch.Tensor, mask_logits: torch.Tensor, ratio: int) -> torch.Tensor:
    """(b, c, h, w) values and (b, 9·r², h, w) weights → (b, c, h·r, w·r)."""
    _, c, h, w = values.shape
    weights = rearrange(mask_logits, "b (k r1 r2) h w -> b 1 k r1 r2 h w", k=9, r1=ratio, r2=ratio)
    weights = torch.softmax(weights, dim=2)  # over the 9 neighbours
    neighbours = F.unfold(values, kernel_size=3, padding=1)  # (b, c·9, h·w)
    neighbours = rearrange(neighbours, "b (c k) (h w) -> b c k 1 1 h w", c=c, k=9, h=h, w=w)
    up = (weights * neighbours).sum(dim=2)  # (b, c, r1, r2, h, w)
    return rearrange(up, "b c r1 r2 h w -> b c (h r1) (w r2)")


def convex_upsample_pixels(
    values: torch.Tensor, mask_logits: torch.Tensor, ratio: int
) -> torch.Tensor:
    """:func:`convex_upsample` with channel-last inputs: values (b, h, w, c) and weights
    (b, h, w, 9·r²), in the channel order of the mask convolution (k, r1, r2)."""
    b, h, w, c = values.shape
    weights = torch.softmax(mask_logits.view(b, h, w, 9, ratio, ratio), dim=3)  # over the 9
    neighbours = F.unfold(values.permute(0, 3, 1, 2), kernel_size=3, padding=1)  # (b, c·9, h·w)
    neighbours = rearrange(neighbours, "b (c k) (h w) -> b h w c k 1 1", c=c, k=9, h=h, w=w)
    up = (weights.unsqueeze(3) * neighbours).sum(dim=4)  # (b, h, w, c, r1, r2)
    return rearrange(up, "b h w c r1 r2 -> b c (h r1) (w r2)")


def pointwise(pixels: torch.Tensor, *convolutions: nn.Conv2d) -> torch.Tensor:
    """1×1 convolutions of channel-last pixels (b, h, w, c) as one matrix product: their outputs
    concatenated along the channels, (b, h, w, Σ out)."""
    weight = torch.cat([conv.weight.flatten(1) for conv in convolutions])  # (Σ out, c)
    bias = torch.cat([conv.bias for conv in convolutions])
    return F.linear(pixels, weight, bias)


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
        if use_reference():
            return self.reference(features)
        conv3, activation, conv1 = self.trunk
        pixels = activation(conv3(features)).permute(0, 2, 3, 1)  # (b, h, w, d) channel-last
        outputs = pointwise(pointwise(pixels, conv1), self.values, self.mask)
        values, logits = outputs.split([self.values.out_channels, self.mask.out_channels], -1)
        # RAFT scales the mask logits by 0.25; RVT-2 by 0.1: a smoother start.
        return convex_upsample_pixels(values, 0.1 * logits, self.ratio)

    def reference(self, features: torch.Tensor) -> torch.Tensor:
        """The same head through the convolution modules (for tests)."""
        trunk = self.trunk(features)
        return convex_upsample(self.values(trunk), 0.1 * self.mask(trunk), self.ratio)
