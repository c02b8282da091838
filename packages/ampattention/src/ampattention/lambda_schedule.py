"""The re-weighting coefficient λ of differential attention.

Follows the Differential Transformer (Ye et al., 2024, microsoft/unilm ``Diff-Transformer``),
which the RVAF paper adopts unchanged (§III-C): λ is re-parameterised by four learnable vectors
of the half-head width and offset by a depth-dependent initial value.
"""

from __future__ import annotations

import math

import torch

from ampattention.precision import at_least_float32


def lambda_init_for_depth(depth: int) -> float:
    """λ_init = 0.8 − 0.6·exp(−0.3·depth), with ``depth`` the 0-based index of the layer.

    Shallow layers start close to plain attention's scale (0.2 at depth 0); deep layers
    subtract more of the second map (→ 0.8).
    """
    if depth < 0:
        raise ValueError(f"depth must be a 0-based layer index >= 0, got {depth}")
    return 0.8 - 0.6 * math.exp(-0.3 * depth)


def differential_lambda(
    lambda_q1: torch.Tensor,
    lambda_k1: torch.Tensor,
    lambda_q2: torch.Tensor,
    lambda_k2: torch.Tensor,
    lambda_init: float,
) -> torch.Tensor:
    """λ = exp(λq1·λk1) − exp(λq2·λk2) + λ_init, as a 0-dim tensor of float32 at least.

    Never computed in half precision, where the exponentials overflow quickly.
    """
    precision = at_least_float32(lambda_q1.dtype)
    lambda_1 = torch.exp(torch.sum(lambda_q1.to(precision) * lambda_k1.to(precision)))
    lambda_2 = torch.exp(torch.sum(lambda_q2.to(precision) * lambda_k2.to(precision)))
    return lambda_1 - lambda_2 + lambda_init
