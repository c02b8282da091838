"""RVAF++: SAM2's stride-16 features of every view, fused with the patch tokens of the other
rendered channels (xyz, depth, pixel location); together they replace the patch embedding of
RVAF, whose RGB SAM2 now sees instead (paper §III-F: SAM2 "to extract view image embeddings").

SAM2Act (``sam2act/mvt/mvt_sam2_single.py``) concatenates a projection of SAM2's features with
the patch embedding of the 7 non-RGB channels and maps the concatenation to the attention
width. This does the same, with a LayerNorm on SAM2's features first: pretrained activations
come at a scale of their own (and a random test encoder's at another), which the norm removes
before the tokens meet RVAF's learned positional embedding and proprioception.

Axes: b batch, v views, h/w token grid, n = h·w tokens per view, f SAM2's FPN width, d width.
"""

from __future__ import annotations

import torch
from einops import rearrange
from torch import nn


class VisualTokenFusion(nn.Module):
    """Geometry tokens (b, v, n, d) + SAM2 tokens (b·v, f, h, w) → fused tokens (b, v, n, d)."""

    def __init__(self, feature_dim: int, width: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(feature_dim)
        self.project = nn.Linear(feature_dim, width)
        self.fuse = nn.Linear(2 * width, width)

    def forward(self, geometry: torch.Tensor, sam_tokens: torch.Tensor) -> torch.Tensor:
        b, v, n, _ = geometry.shape
        visual = rearrange(sam_tokens, "(b v) f h w -> b v (h w) f", b=b, v=v)
        if visual.shape[2] != n:
            raise ValueError(f"SAM2 gives {visual.shape[2]} tokens per view, the patches {n}")
        visual = self.project(self.norm(visual))  # (b, v, n, d)
        return self.fuse(torch.cat([visual, geometry], dim=-1))  # (b, v, n, 2d) → (b, v, n, d)
