"""Heatmap → 3D point (RVT-2): a grid of cube points is projected into every view, each view's
pixel distribution is read there, the views are averaged, and the best grid point wins.
``refine_on_lattice`` then searches a finer lattice around that point on the same heatmaps, so
that the answer is not bound to the grid's spacing (a 24-point grid over a 1.1 m cube is
4.6 cm per cell, 1.15 cm after stage 2's zoom of 4: coarser than the views' pixels).

Axes: b batch, v views, S view size, g grid points, m lattice points.
"""

from __future__ import annotations

from collections.abc import Callable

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


def local_lattice(
    cell: float, subdivisions: int, device: torch.device | str = "cpu"
) -> torch.Tensor:
    """(m, 3) offsets of a cubic lattice with ``subdivisions`` steps per ``cell``, spanning
    ±1 cell on each axis; m = (2 · subdivisions + 1)³ and the zero offset is among them."""
    steps = torch.arange(-subdivisions, subdivisions + 1, device=device, dtype=torch.float32)
    axis = steps * (cell / subdivisions)
    x, y, z = torch.meshgrid(axis, axis, axis, indexing="ij")
    return torch.stack([x, y, z], dim=-1).reshape(-1, 3)


def refine_on_lattice(
    heatmap_logits: torch.Tensor,
    coarse: torch.Tensor,
    project: Callable[[torch.Tensor], torch.Tensor],
    image_size: int,
    cell: float,
    subdivisions: int,
) -> torch.Tensor:
    """The best point of a finer lattice around each ``coarse`` point (b, 3), in the frame
    that ``project`` maps into the heatmaps' views ((b, m, 3) → (b, v, m, 2) pixels). The
    coarse point is one of the candidates, so its score never gets worse."""
    offsets = local_lattice(cell, subdivisions, coarse.device)
    candidates = coarse[:, None, :] + offsets[None]  # (b, m, 3)
    scores = heatmap_scores(heatmap_logits, project(candidates), image_size)  # (b, m)
    best = scores.argmax(dim=1)
    return candidates[torch.arange(coarse.shape[0], device=coarse.device), best]
