"""Blocks of the shared-softmax kernel (``shared_softmax.py``): how (batch, pairs, query rows)
is cut, and the masked scores of one block.

Axes: b batch, h pairs, g maps (2h), t the two maps of a pair, n queries, r query rows of a
block, m keys, e half-head width.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

# Elements of one block of maps, (b', h', 2, r, m) in float32: large enough for efficient
# matrix products, small enough to stay in cache and keep a long sequence's memory low.
BLOCK_ELEMENTS = 1 << 19


@dataclass(frozen=True)
class Blocks:
    """How (b, h, n) is cut into blocks: sizes along batch, pairs and query rows."""

    batch: int
    pairs: int
    rows: int

    @staticmethod
    def plan(batch: int, pairs: int, queries: int, keys: int, rows: int | None = None) -> Blocks:
        per_row = 2 * keys  # elements of one query row of both maps of one pair
        if rows is None:
            most = max(16, BLOCK_ELEMENTS // per_row)
            rows = -(-queries // -(-queries // most))  # balanced: no short last block
        rows = max(1, min(queries, rows))
        pair_count = max(1, min(pairs, BLOCK_ELEMENTS // (per_row * rows)))
        batch_count = 1
        if pair_count == pairs:
            batch_count = max(1, min(batch, BLOCK_ELEMENTS // (per_row * rows * pairs)))
        return Blocks(batch_count, pair_count, rows)

    def slices(self, batch: int, pairs: int, queries: int):
        """(batch slice, pair slice, row slices) of every block, rows innermost."""
        for b0 in range(0, batch, self.batch):
            for h0 in range(0, pairs, self.pairs):
                row_slices = [
                    slice(r0, min(r0 + self.rows, queries)) for r0 in range(0, queries, self.rows)
                ]
                yield (
                    slice(b0, min(b0 + self.batch, batch)),
                    slice(h0, min(h0 + self.pairs, pairs)),
                    row_slices,
                )


def mask_as_pairs(mask: torch.Tensor | None, dtype: torch.dtype) -> torch.Tensor | None:
    """An additive mask broadcastable to (b, g, n, m) as (b|1, h|1, 2|1, n|1, m)."""
    if mask is None:
        return None
    mask = mask.detach().to(dtype)
    while mask.dim() < 4:
        mask = mask.unsqueeze(0)
    if mask.shape[1] == 1:
        return mask.unsqueeze(1)  # (b|1, 1, 1, n|1, m)
    return mask.unflatten(1, (mask.shape[1] // 2, 2))  # (b|1, h, 2, n|1, m)


def mask_block(mask: torch.Tensor, batch: slice, pairs: slice, rows: slice) -> torch.Tensor:
    return mask[
        batch if mask.shape[0] > 1 else slice(None),
        pairs if mask.shape[1] > 1 else slice(None),
        :,
        rows if mask.shape[3] > 1 else slice(None),
    ]


def block_scores(
    q_block: torch.Tensor,
    k_t: torch.Tensor,
    mask: torch.Tensor | None,
    is_causal: bool,
    index: tuple[slice, slice, slice],
) -> torch.Tensor:
    """Scores of one block of (already scaled) queries with masks added: (b', h', 2, r, m)."""
    scores = torch.matmul(q_block, k_t)
    if mask is not None:
        scores += mask_block(mask, *index)
    if is_causal:
        rows = index[2]
        r, m = scores.shape[-2:]
        query_index = torch.arange(rows.start, rows.start + r, device=scores.device)[:, None]
        future = torch.arange(m, device=scores.device)[None, :] > query_index  # (r, m)
        scores.masked_fill_(future, float("-inf"))
    return scores


def pair_major(x: torch.Tensor, scale: float | None = None) -> torch.Tensor:
    """Token-major (b, n, h, 2, e) → a pair-major contiguous copy (b, h, 2, n, e), scaled."""
    out = torch.empty(
        x.shape[0], x.shape[2], x.shape[3], x.shape[1], x.shape[4], dtype=x.dtype, device=x.device
    )
    source = x.permute(0, 2, 3, 1, 4)
    if scale is None:
        return out.copy_(source)
    return torch.mul(source, scale, out=out)
