"""SAM2Act's multi-resolution upsampling for RVAF++'s translation heatmaps.

RVT-2 (and RVAF) upsample the token features (h × w) to the view (S × S) in one convex step of
ratio S/h. SAM2Act (Fang et al., 2025) climbs in ×2 convex steps instead and adds SAM2's
higher-resolution features at each one, so the heatmap sees image detail finer than a patch:

    tokens h → ×2 → 2h (+ SAM2 stride 8) → ×2 → 4h (+ SAM2 stride 4) → resize to S/2 → ×2 → S

The resize covers views whose patch is not 8 px (224-px views, patch 14: 64 → 112), as
SAM2Act's bilinear ``Upsample`` by (S/2)/(E/4) does; with 8-px patches it is skipped. SAM2
projects its high-resolution levels to 64 and 32 channels inside its mask decoder (conv_s1,
conv_s0), which RVAF++ does not load: new 1×1 convolutions do it here, trained with the head.

Axes: b images (batch · views), c channels, f SAM2's FPN width, h/w token grid, S view size.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn

from rvaf_model.network.upsampling import ConvexUpsampleHead


class ChannelLayerNorm(nn.Module):
    """LayerNorm over the channels of (b, c, h, w), at every pixel (SAM2's LayerNorm2d)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.norm(rearrange(x, "b c h w -> b h w c"))
        return rearrange(x, "b h w c -> b c h w")


class MultiResolutionUpsampleHead(nn.Module):
    """Token features (b, d, h, w) and SAM2's stride-8 (b, f, 2h, 2w) and stride-4
    (b, f, 4h, 4w) levels → full-resolution maps (b, out, S, S)."""

    def __init__(
        self,
        in_dim: int,
        feature_dim: int,
        channels: tuple[int, int],
        image_size: int,
        out_dim: int = 1,
    ) -> None:
        super().__init__()
        wide, narrow = channels
        self.half = image_size // 2
        self.up8 = ConvexUpsampleHead(in_dim, wide, 2)
        self.skip8 = nn.Conv2d(feature_dim, wide, 1)
        self.norm8 = ChannelLayerNorm(wide)
        self.up4 = ConvexUpsampleHead(wide, narrow, 2)
        self.skip4 = nn.Conv2d(feature_dim, narrow, 1)
        self.norm4 = ChannelLayerNorm(narrow)
        self.final = ConvexUpsampleHead(narrow, out_dim, 2)
        self.act = nn.LeakyReLU(0.02)

    def forward(
        self, features: torch.Tensor, stride8: torch.Tensor, stride4: torch.Tensor
    ) -> torch.Tensor:
        x = self.act(self.norm8(self.up8(features) + self.skip8(stride8)))  # (b, c1, 2h, 2w)
        x = self.act(self.norm4(self.up4(x) + self.skip4(stride4)))  # (b, c2, 4h, 4w)
        if x.shape[-1] != self.half:
            x = F.interpolate(x, size=(self.half, self.half), mode="bilinear")  # (b, c2, S/2, S/2)
        return self.final(x)  # (b, out, S, S)
