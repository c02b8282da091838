"""``convert``: replace every ``nn.MultiheadAttention`` of a model by ``MultiheadAmpAttention``."""

from __future__ import annotations

import torch
from torch import nn

from ampattention.amp_attention import Kernel, Variant
from ampattention.multihead import MultiheadAmpAttention


def _copy_projections(source: nn.MultiheadAttention, target: MultiheadAmpAttention) -> None:
    """Carry the query/key/value/output projections over, so a pretrained model keeps them."""
    attn = target.attn
    with torch.no_grad():
        if source._qkv_same_embed_dim:
            q_w, k_w, v_w = source.in_proj_weight.chunk(3, dim=0)
        else:
            q_w, k_w, v_w = source.q_proj_weight, source.k_proj_weight, source.v_proj_weight
        attn.q_proj.weight.copy_(q_w)
        attn.k_proj.weight.copy_(k_w)
        attn.v_proj.weight.copy_(v_w)
        attn.out_proj.weight.copy_(source.out_proj.weight)
        if source.in_proj_bias is not None:
            q_b, k_b, v_b = source.in_proj_bias.chunk(3, dim=0)
            attn.q_proj.bias.copy_(q_b)
            attn.k_proj.bias.copy_(k_b)
            attn.v_proj.bias.copy_(v_b)
            attn.out_proj.bias.copy_(source.out_proj.bias)


def convert(
    model: nn.Module,
    *,
    variant: Variant = "amp",
    kernel: Kernel = "auto",
    copy_weights: bool = True,
) -> nn.Module:
    """Replace, in place, every ``nn.MultiheadAttention`` inside ``model``; returns ``model``.

    Each replacement keeps the width, head count, dropout, bias, ``kdim``/``vdim``,
    ``batch_first``, device and dtype of the module it replaces, takes its projection weights
    (``copy_weights``), and gets ``depth`` = its 0-based position among the attention modules
    in ``model.named_modules()`` order (which sets λ_init). ``nn.TransformerEncoder``'s
    nested-tensor inference shortcut, which bypasses the attention module, is switched off.

    Raises ``ValueError`` naming the module when one cannot be converted (odd head count,
    ``add_bias_kv``/``add_zero_attn``). ``model`` itself must not be an attention module.
    """
    if isinstance(model, nn.MultiheadAttention):
        raise ValueError("convert() replaces attention modules inside a model; wrap it first")
    found = [
        (name, module)
        for name, module in model.named_modules()
        if isinstance(module, nn.MultiheadAttention)
    ]
    for depth, (name, source) in enumerate(found):
        if source.num_heads % 2 != 0 or source.bias_k is not None or source.add_zero_attn:
            raise ValueError(
                f"cannot convert {name!r}: needs an even num_heads (got {source.num_heads}) and "
                "no add_bias_kv/add_zero_attn"
            )
        weight = source.out_proj.weight
        target = MultiheadAmpAttention(
            source.embed_dim,
            source.num_heads,
            dropout=source.dropout,
            bias=source.in_proj_bias is not None,
            kdim=source.kdim,
            vdim=source.vdim,
            batch_first=source.batch_first,
            device=weight.device,
            dtype=weight.dtype,
            depth=depth,
            variant=variant,
            kernel=kernel,
        )
        if copy_weights:
            _copy_projections(source, target)
        target.train(source.training)
        parent_name, _, child_name = name.rpartition(".")
        parent = model.get_submodule(parent_name) if parent_name else model
        setattr(parent, child_name, target)
    for module in model.modules():
        if isinstance(module, nn.TransformerEncoder):
            module.use_nested_tensor = False
    return model
