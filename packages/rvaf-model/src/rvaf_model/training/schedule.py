"""Learning-rate schedule of RVT-2 and the paper: linear warm-up, then cosine decay to lr/100."""

from __future__ import annotations

import math


def learning_rate_factor(step: int, warmup_steps: int, total_steps: int) -> float:
    """Multiplier of the peak learning rate at ``step`` (0-based)."""
    if warmup_steps > 0 and step < warmup_steps:
        return (step + 1) / warmup_steps
    span = max(total_steps - warmup_steps, 1)
    progress = min(max(step - warmup_steps, 0) / span, 1.0)
    floor = 0.01
    return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * progress))
