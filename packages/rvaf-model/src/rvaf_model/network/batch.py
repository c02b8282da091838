"""The tensors one training or inference step consumes.

Axes: b batch, n points, t text tokens.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch

STEP_SCALE = 10.0  # keyframe steps: the proprioception holds step / STEP_SCALE


def step_indices(proprio: torch.Tensor) -> torch.Tensor:
    """(b,) int64 keyframe step of each sample, read back from its proprioception (b, 2)."""
    return torch.round(proprio[:, 1].float() * STEP_SCALE).long()


@dataclass(frozen=True)
class Batch:
    points: torch.Tensor  # (b, n, 3) cube coordinates [−1, 1]³
    colours: torch.Tensor  # (b, n, 3) RGB in [0, 1]
    valid: torch.Tensor  # (b, n) bool: False = padding
    text: torch.Tensor  # (b, t, text_dim) per-token instruction embeddings
    text_mask: torch.Tensor  # (b, t) bool: True = real token
    proprio: torch.Tensor  # (b, 2) gripper opening / 0.085 m, step / 10
    # Targets (training only).
    target_position: torch.Tensor | None = None  # (b, 3) cube coordinates
    rotation_bins: torch.Tensor | None = None  # (b, 3) int64
    gripper_open: torch.Tensor | None = None  # (b,) int64: 1 = open
    ignore_collisions: torch.Tensor | None = None  # (b,) int64: 1 = may touch

    @property
    def size(self) -> int:
        return int(self.points.shape[0])

    def to(self, device: torch.device | str) -> Batch:
        moved = {
            f.name: (
                getattr(self, f.name).to(device) if getattr(self, f.name) is not None else None
            )
            for f in fields(self)
        }
        return replace(self, **moved)

    def has_targets(self) -> bool:
        return self.target_position is not None
