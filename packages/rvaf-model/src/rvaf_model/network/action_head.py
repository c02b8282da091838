"""Rotation, gripper and collision heads (RVT-2): features sampled at the target point in every
view, plus each view's global max-pooled features, plus a summary of the instruction (the
masked mean of its projected tokens), feed an MLP; the rotation is predicted per Euler axis in
bins, x → y|x → z|x,y, each conditioned on the bins before it.

With ``stages`` = 2 (``RVAFConfig.head_sees_stage1``) the head reads stage 1's local and
pooled features beside the last stage's: the zoomed crop of stage 2 can leave out the object
whose pose decides the orientation.

The instruction summary is this project's addition to RVT-2's head: at the quickstart's scale
the zoomed stage-2 crops of different tasks can look alike (a sphere in free space, a handle),
and without it the head gave one task's orientation to another's target.

Axes: b batch, v views, d width, h/w tokens per side, k bins.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn


@dataclass
class ActionLogits:
    rotation: torch.Tensor  # (b, 3, k): x, y, z
    gripper: torch.Tensor  # (b, 2): closed, open
    collision: torch.Tensor  # (b, 2): avoid, ignore


def sample_at_pixels(features: torch.Tensor, pixels: torch.Tensor, image_size: int) -> torch.Tensor:
    """Bilinear features (b, v, d) of token maps (b, v, d, h, w) at full-resolution pixel
    coordinates (b, v, 2) = (col, row), pixel centres at integers 0 … S−1."""
    b, v = features.shape[:2]
    grid = (pixels + 0.5) / image_size * 2.0 - 1.0  # to grid_sample's [−1, 1] (corners)
    sampled = F.grid_sample(
        rearrange(features, "b v d h w -> (b v) d h w"),
        rearrange(grid, "b v xy -> (b v) 1 1 xy"),
        mode="bilinear",
        padding_mode="border",
        align_corners=False,
    )  # (b·v, d, 1, 1)
    return rearrange(sampled, "(b v) d 1 1 -> b v d", b=b, v=v)


class ActionHead(nn.Module):
    def __init__(self, width: int, views: int, bins: int, stages: int = 1) -> None:
        """``stages``: how many stages' features the head reads (1: the last; 2: stage 1's
        too)."""
        super().__init__()
        self.bins = bins
        self.stages = stages
        hidden = 2 * width
        self.trunk = nn.Sequential(
            nn.Linear((2 * views * stages + 1) * width, hidden),
            nn.GELU(),
            nn.Linear(hidden, hidden),
            nn.GELU(),
        )
        self.rot_x = nn.Linear(hidden, bins)
        self.rot_y = nn.Linear(hidden + bins, bins)
        self.rot_z = nn.Linear(hidden + 2 * bins, bins)
        self.gripper = nn.Linear(hidden, 2)
        self.collision = nn.Linear(hidden, 2)

    def forward(
        self,
        features: list[torch.Tensor],  # per stage read, (b, v, d, h, w); the last stage last
        pixels: list[torch.Tensor],  # per stage read, (b, v, 2) where the target projects
        instruction: torch.Tensor,  # (b, d) summary of the instruction
        image_size: int,
        condition_bins: torch.Tensor | None = None,  # (b, 3) teacher forcing; None = own argmax
    ) -> ActionLogits:
        if len(features) != self.stages or len(pixels) != self.stages:
            raise ValueError(
                f"this head reads {self.stages} stage(s); got {len(features)} feature maps "
                f"and {len(pixels)} pixel sets"
            )
        parts = []
        for stage_features, stage_pixels in zip(features, pixels, strict=True):
            local = sample_at_pixels(stage_features, stage_pixels, image_size)  # (b, v, d)
            pooled = stage_features.amax(dim=(-2, -1))  # (b, v, d)
            parts += [local.flatten(1), pooled.flatten(1)]
        hidden = self.trunk(torch.cat([*parts, instruction], dim=1))
        x = self.rot_x(hidden)
        x_bin = condition_bins[:, 0] if condition_bins is not None else x.argmax(-1)
        x_hot = F.one_hot(x_bin, self.bins).to(hidden.dtype)
        y = self.rot_y(torch.cat([hidden, x_hot], dim=1))
        y_bin = condition_bins[:, 1] if condition_bins is not None else y.argmax(-1)
        y_hot = F.one_hot(y_bin, self.bins).to(hidden.dtype)
        z = self.rot_z(torch.cat([hidden, x_hot, y_hot], dim=1))
        return ActionLogits(
            torch.stack([x, y, z], dim=1), self.gripper(hidden), self.collision(hidden)
        )
