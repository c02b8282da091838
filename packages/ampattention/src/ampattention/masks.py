"""Turning the masks users pass into one additive mask for the attention kernels.

Conventions (those of ``torch.nn.MultiheadAttention``, which this package mirrors):

* ``key_padding_mask`` (b, m): boolean, True marks a key to ignore; or float, added to the
  scores.
* ``attn_mask`` (n, m), (b, n, m) or (b·maps, n, m): boolean, True marks a pair that may NOT
  attend; or float, added to the scores. "maps" is the number of softmax maps the layer
  computes (2·pairs for AmpAttention, the head count for standard attention).
* ``is_causal``: query i attends to keys 0..i (top-left aligned, as in
  ``scaled_dot_product_attention``).

Note that ``scaled_dot_product_attention`` itself uses the opposite boolean convention (True =
may attend); converting everything to an additive float mask here removes that trap.

Axes: b batch, g maps, n queries, m keys.
"""

from __future__ import annotations

import torch


def _as_additive(mask: torch.Tensor, dtype: torch.dtype, name: str) -> torch.Tensor:
    if mask.dtype == torch.bool:
        return torch.zeros(mask.shape, dtype=dtype, device=mask.device).masked_fill(
            mask, float("-inf")
        )
    if not torch.is_floating_point(mask):
        raise TypeError(f"{name} must be a bool or floating-point tensor, got dtype {mask.dtype}")
    return mask.to(dtype)


def combine_masks(
    *,
    batch: int,
    maps: int,
    queries: int,
    keys: int,
    dtype: torch.dtype,
    device: torch.device,
    key_padding_mask: torch.Tensor | None = None,
    attn_mask: torch.Tensor | None = None,
    is_causal: bool = False,
) -> torch.Tensor | None:
    """One additive mask broadcastable to (b, g, n, m), or None when nothing is masked."""
    total: torch.Tensor | None = None

    def add(term: torch.Tensor) -> None:
        nonlocal total
        total = term if total is None else total + term

    if key_padding_mask is not None:
        if key_padding_mask.shape != (batch, keys):
            raise ValueError(
                f"key_padding_mask must have shape (batch, keys) = {(batch, keys)}, "
                f"got {tuple(key_padding_mask.shape)}"
            )
        add(_as_additive(key_padding_mask, dtype, "key_padding_mask")[:, None, None, :])
    if attn_mask is not None:
        additive = _as_additive(attn_mask, dtype, "attn_mask")
        if additive.dim() == 2 and additive.shape == (queries, keys):
            add(additive[None, None])  # (1, 1, n, m)
        elif additive.dim() == 3 and additive.shape == (batch, queries, keys):
            add(additive[:, None])  # (b, 1, n, m)
        elif additive.dim() == 3 and additive.shape == (batch * maps, queries, keys):
            add(additive.view(batch, maps, queries, keys))
        elif additive.dim() == 4 and additive.shape[-2:] == (queries, keys):
            add(additive)
        else:
            raise ValueError(
                f"attn_mask must have shape (n, m) = {(queries, keys)}, (b, n, m) = "
                f"{(batch, queries, keys)} or (b·maps, n, m) = {(batch * maps, queries, keys)}, "
                f"got {tuple(attn_mask.shape)}"
            )
    if is_causal:
        future = torch.ones(queries, keys, dtype=torch.bool, device=device).triu(1)
        add(_as_additive(future, dtype, "causal mask")[None, None])
    return total


def query_validity(
    key_padding_mask: torch.Tensor | None, self_attention: bool
) -> torch.Tensor | None:
    """(b, n) float weights of the query positions that are real tokens, or None for all.

    Only in self-attention are the padded keys also padded queries; the CMRR loss averages over
    real positions only, so padding does not dilute it.
    """
    if key_padding_mask is None or not self_attention:
        return None
    if key_padding_mask.dtype == torch.bool:
        return (~key_padding_mask).float()
    return torch.isfinite(key_padding_mask).float()
