"""The common-mode rejection (CMRR) loss of AmpAttention (paper eqs. 7 and 9).

Per query position n and head h, with the head's outputs taken before the RMSNorm:

    S = max(0, log(1 + ‖A_cm‖₂) − log(1 + ‖A_diff‖₂)),   A_cm = (A1 + A2)/2,   A_diff = A2 − λ·A1

The loss is S averaged over positions (eq. 7), heads (the multi-head form) and the batch, and
then over every AmpAttention module that ran in the model's last forward pass (eq. 9). The hinge
makes it zero wherever the differential signal already dominates the common mode.

Axes: b batch, h pairs, n queries, f value width (2e).
"""

from __future__ import annotations

import torch
from torch import nn

from ampattention.precision import at_least_float32


def cmrr_hinge(
    differential: torch.Tensor,
    common_mode: torch.Tensor,
    query_weights: torch.Tensor | None = None,
) -> torch.Tensor:
    """Mean CMRR hinge over (b, h, n); inputs (b, h, n, f); ``query_weights`` (b, n) or None.

    ``query_weights`` zero out padded query positions so that they do not dilute the mean.
    Computed in float32 at least.
    """
    precision = at_least_float32(differential.dtype)
    diff_norm = torch.linalg.vector_norm(differential.to(precision), dim=-1)  # (b, h, n)
    cm_norm = torch.linalg.vector_norm(common_mode.to(precision), dim=-1)  # (b, h, n)
    return cmrr_hinge_from_norms(diff_norm, cm_norm, query_weights)


def cmrr_hinge_from_norms(
    diff_norm: torch.Tensor, cm_norm: torch.Tensor, query_weights: torch.Tensor | None
) -> torch.Tensor:
    """The hinge of :func:`cmrr_hinge` from the norms ‖A_diff‖, ‖A_cm‖ (b, h, n)."""
    hinge = torch.relu(torch.log1p(cm_norm) - torch.log1p(diff_norm))  # (b, h, n)
    if query_weights is None:
        return hinge.mean()
    weights = query_weights.to(hinge.dtype)[:, None, :].expand_as(hinge)  # (b, h, n)
    return (hinge * weights).sum() / weights.sum().clamp_min(1.0)


_HOOK_FLAG = "_ampattention_cmrr_hook"


class CmrrRecorder:
    """Mixin state of a module that records its CMRR term during forward.

    ``last_cmrr`` holds the term of the module's latest forward pass (a differentiable 0-dim
    tensor), or None when the module did not compute one (no-grad, variant without CMRR).
    """

    last_cmrr: torch.Tensor | None = None


def _clear_recorded(model: nn.Module, _args: object) -> None:
    for module in model.modules():
        if isinstance(module, CmrrRecorder):
            module.last_cmrr = None


def cmrr_loss(model: nn.Module) -> torch.Tensor:
    """Mean CMRR loss over the AmpAttention modules that ran in ``model``'s last forward pass.

    Differentiable; a 0-dim tensor. Modules of variant ``"amp_no_cmrr"`` or ``"standard"``,
    modules that did not run, and forward passes under ``torch.no_grad`` contribute nothing; a
    model with no contributing module returns 0.

    The first call attaches a forward pre-hook to ``model`` that forgets the recorded terms at
    the start of each forward pass, so that a module skipped by a later pass (a conditional
    branch) is not counted with a stale value. Terms recorded before that first call are all
    counted.
    """
    if not getattr(model, _HOOK_FLAG, False):
        model.register_forward_pre_hook(_clear_recorded)
        setattr(model, _HOOK_FLAG, True)
    terms = [
        module.last_cmrr
        for module in model.modules()
        if isinstance(module, CmrrRecorder) and module.last_cmrr is not None
    ]
    if terms:
        return torch.stack(terms).mean()
    reference = next(model.parameters(), None)
    device = reference.device if reference is not None else None
    return torch.zeros((), device=device)
