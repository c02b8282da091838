"""Which floating-point type the numerically delicate steps (softmax, norms, λ) run in."""

from __future__ import annotations

import torch


def at_least_float32(dtype: torch.dtype) -> torch.dtype:
    """float32 for half-precision inputs, the input's own type for float32 and float64."""
    return torch.promote_types(dtype, torch.float32)
