"""The loss of eq. 10: α1 (L_trans + L_rot + L_grip + L_coll) + α2 L_CMRR, with α1 = 1.

Axes: b batch, v views, S view size, k bins.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def translation_loss(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of each view's pixel distribution (b, v, S, S) against its target."""
    log_probs = F.log_softmax(logits.flatten(2).float(), dim=-1)  # (b, v, S·S)
    return -(targets.flatten(2) * log_probs).sum(-1).mean()


def rotation_loss(logits: torch.Tensor, bins: torch.Tensor) -> torch.Tensor:
    """Cross-entropy per Euler axis; logits (b, 3, k), bins (b, 3)."""
    return F.cross_entropy(logits.flatten(0, 1).float(), bins.flatten())
