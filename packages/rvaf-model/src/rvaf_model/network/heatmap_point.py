"""Heatmap → 3D point (RVT-2): a grid of cube points is projected into every view, each view's
pixel distribution is read there, the views are averaged, and the best grid point wins.

Axes: b batch, v views, S view size, g grid points.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from einops import rearrange


def cube_grid(resolution: int, device: torch.device | str = "cpu") -> torch.Tensor:
    """(resolution³, 3) cell centres of a regular grid over the cube [−1, 1]³."""
    axis = (torch.arange(resolution, device=device, dtype=torch.float32) + 0.5) / resolution
    axis = axis * 2.0 - 1.0
    x, y, z = torch.meshgrid(axis, axis, axis, indexing="ij")
    return torch.stack([x, y, z], dim=-1).reshape(-1, 3)


def heatmap_scores(
    heatmap_logits: torch.Tensor, grid_pixels: torch.Tensor, image_size: int
) -> torch.Tensor:
    """Mean over views of each view's probability at the grid's pixels: (b, g).

    ``heatmap_logits`` (b, v, S, S); ``grid_pixels`` (b, v, g, 2) = (col, row).
    """
    b, v = heatmap_logits.shape[:2]
    probs = torch.softmax(heatmap_logits.flatten(2).float(), dim=-1).view_as(heatmap_logits)
    grid = (grid_pixels + 0.5) / image_size * 2.0 - 1.0  # pixel centres → [−1, 1]
    sampled = F.grid_sample(
        rearrange(probs, "b v H W -> (b v) 1 H W"),
        rearrange(grid, "b v g xy -> (b v) 1 g xy").float(),
        mode="bilinear",
        padding_mode="zeros",
        align_corners=False,
    )  # (b·v, 1, 1, g)
    return rearrange(sampled, "(b v) 1 1 g -> b v g", b=b, v=v).mean(dim=1)
