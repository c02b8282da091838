"""``MultiheadAmpAttention``: AmpAttention behind the interface of ``nn.MultiheadAttention``.

The constructor and ``forward`` mirror ``torch.nn.MultiheadAttention`` (sequence-first by
default, ``batch_first``, unbatched inputs, the same mask conventions, ``need_weights`` and
``average_attn_weights``), so the module can replace it in existing code. ``num_heads`` counts
standard heads: the layer uses ``num_heads / 2`` differential pairs, which keeps the head width.

Axes: b batch, n queries, m keys, d embed width.
"""

from __future__ import annotations

import torch
from torch import nn

from ampattention.amp_attention import AmpAttention, Kernel, Variant


class MultiheadAmpAttention(nn.Module):
    """Drop-in replacement for ``nn.MultiheadAttention`` computing AmpAttention.

    ``add_bias_kv`` and ``add_zero_attn`` are not supported (they have no counterpart in the
    differential formulation) and raise ``ValueError``.
    """

    # Read by nn.TransformerEncoderLayer's fused inference path: None sends it down the normal
    # path, which calls this module's forward.
    in_proj_weight = None
    in_proj_bias = None

    def __init__(
        self,
        embed_dim: int,
        num_heads: int,
        dropout: float = 0.0,
        bias: bool = True,
        add_bias_kv: bool = False,
        add_zero_attn: bool = False,
        kdim: int | None = None,
        vdim: int | None = None,
        batch_first: bool = False,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
        *,
        depth: int = 0,
        variant: Variant = "amp",
        kernel: Kernel = "auto",
    ) -> None:
        super().__init__()
        if add_bias_kv or add_zero_attn:
            raise ValueError(
                "MultiheadAmpAttention does not support add_bias_kv or add_zero_attn, got "
                f"add_bias_kv={add_bias_kv}, add_zero_attn={add_zero_attn}"
            )
        if num_heads < 2 or num_heads % 2 != 0:
            raise ValueError(
                f"num_heads must be even: AmpAttention uses num_heads/2 differential pairs, "
                f"got num_heads={num_heads}"
            )
        self.embed_dim = embed_dim
        self.num_heads = num_heads
        self.batch_first = batch_first
        self.kdim = kdim if kdim is not None else embed_dim
        self.vdim = vdim if vdim is not None else embed_dim
        self._qkv_same_embed_dim = self.kdim == embed_dim and self.vdim == embed_dim
        self.attn = AmpAttention(
            embed_dim,
            num_heads // 2,
            depth=depth,
            variant=variant,
            dropout=dropout,
            bias=bias,
            kdim=self.kdim,
            vdim=self.vdim,
            kernel=kernel,
            device=device,
            dtype=dtype,
        )

    def forward(
        self,
        query: torch.Tensor,
        key: torch.Tensor,
        value: torch.Tensor,
        key_padding_mask: torch.Tensor | None = None,
        need_weights: bool = True,
        attn_mask: torch.Tensor | None = None,
        average_attn_weights: bool = True,
        is_causal: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Same arguments and return value as ``nn.MultiheadAttention.forward``.

        The returned weights are the differential maps P(2h) − λ·P(2h+1), one per pair
        (num_heads/2 of them), averaged over pairs when ``average_attn_weights``; with
        ``variant="standard"``, the softmax maps of the num_heads heads.
        """
        unbatched = query.dim() == 2
        if unbatched:
            query, key, value = query.unsqueeze(1), key.unsqueeze(1), value.unsqueeze(1)
            if key_padding_mask is not None:
                key_padding_mask = key_padding_mask.unsqueeze(0)
            if attn_mask is not None and attn_mask.dim() == 3:
                attn_mask = attn_mask.unsqueeze(0)  # (maps, n, m) -> (1, maps, n, m)
            batch_first = False
        else:
            batch_first = self.batch_first
        if not batch_first:  # (n, b, d) -> (b, n, d)
            query, key, value = (t.transpose(0, 1) for t in (query, key, value))
        # nn.MultiheadAttention treats is_causal as a hint that attn_mask is causal; the mask
        # itself is what it applies, and so do we. Without a mask the hint creates one.
        causal = is_causal and attn_mask is None
        output, weights = self.attn.attend(
            query,
            key,
            value,
            key_padding_mask=key_padding_mask,
            attn_mask=attn_mask,
            is_causal=causal,
            need_weights=need_weights,
            self_attention=query is key,
        )
        if not batch_first:
            output = output.transpose(0, 1)  # (b, n, d) -> (n, b, d)
        if unbatched:
            output = output.squeeze(1)
        if weights is not None:
            if average_attn_weights:
                weights = weights.mean(dim=1)  # (b, n, m)
            if unbatched:
                weights = weights.squeeze(0)
        return output, weights
