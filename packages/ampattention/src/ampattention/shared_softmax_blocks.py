"""Blocks of the shared-softmax kernel (``shared_softmax.py``): how the pairs of a batch and the
query rows are cut, the pair-major layout the kernel works in, and the masked scores of a block.

The kernel flattens (batch, pair) into one axis p of P = b·h pairs, each with its two maps t.
A block is a range of pairs times a range of query rows. Every block's tensors are views made
once per call by ``split`` (one call for all blocks), which keeps the Python work per block
small: at these sizes the kernel's time is otherwise spent as much in the interpreter as in
the matrix products.

Axes: b batch, h pairs, p flattened (batch, pair), t the two maps of a pair, n queries,
r query rows of a block, m keys, e half-head width.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

# Elements of one block of maps, (p', 2, r, m) in float32: large enough for efficient matrix
# products and few blocks, small enough to keep a long sequence's memory low.
BLOCK_ELEMENTS = 1 << 19


@dataclass(frozen=True)
class Blocks:
    """Block sizes along the flattened pairs and the query rows."""

    pairs: int
    rows: int

    @staticmethod
    def plan(pairs: int, queries: int, keys: int, rows: int | None = None) -> Blocks:
        """As many query rows as fit first (the gradients of k and v sum over rows, and long
        sums make efficient products), then pairs; rows balanced so no block is a sliver."""
        per_row = 2 * keys  # elements of one query row of both maps of one pair
        if rows is None:
            most = max(16, BLOCK_ELEMENTS // per_row)
            rows = -(-queries // -(-queries // most))
        rows = max(1, min(queries, rows))
        return Blocks(max(1, min(pairs, BLOCK_ELEMENTS // (per_row * rows))), rows)

    def pair_splits(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Views of ``x`` (P, ...) for every block of pairs."""
        return torch.split(x, self.pairs, dim=0)

    def pair_ranges(self, pairs: int) -> list[tuple[int, int]]:
        """[p0, p1) of every block of pairs, in the order of ``pair_splits``."""
        return [(p0, min(p0 + self.pairs, pairs)) for p0 in range(0, pairs, self.pairs)]

    def row_splits(self, x: torch.Tensor, dim: int = 2) -> tuple[torch.Tensor, ...]:
        """Views of ``x`` for every block of rows along ``dim``."""
        return torch.split(x, self.rows, dim=dim)


def pairs_first(x: torch.Tensor, scale: float | None = None) -> torch.Tensor:
    """Token-major (b, n, h, 2, e) → a pair-major contiguous copy (b·h, 2, n, e), scaled."""
    b, n, h, t, e = x.shape
    out = torch.empty(b, h, t, n, e, dtype=x.dtype, device=x.device)
    source = x.permute(0, 2, 3, 1, 4)
    if scale is None:
        out.copy_(source)
    else:
        torch.mul(source, scale, out=out)
    return out.view(b * h, t, n, e)


def mask_per_pair(
    mask: torch.Tensor | None, batch: int, pairs: int, dtype: torch.dtype
) -> torch.Tensor | None:
    """An additive mask broadcastable to (b, 2h, n, m) as (b·h, 2|1, n|1, m).

    A mask shared by every batch element and map stays a view; one of a batch dimension but
    not a map dimension ((b, n, m) ``attn_mask``) is copied for every pair."""
    if mask is None:
        return None
    mask = mask.detach().to(dtype)
    while mask.dim() < 4:
        mask = mask.unsqueeze(0)
    mb, mg, mn, mm = mask.shape
    per_map = mask.view(mb, 1, 1, mn, mm) if mg == 1 else mask.view(mb, pairs, 2, mn, mm)
    expanded = per_map.expand(batch, pairs, per_map.shape[2], mn, mm)
    return expanded.reshape(batch * pairs, per_map.shape[2], mn, mm)


def block_scores(
    q_block: torch.Tensor,
    k_t: torch.Tensor,
    mask_block: torch.Tensor | None,
    causal_from: int | None,
) -> torch.Tensor:
    """Scores of one block of (already scaled) queries (p', 2, r, e) against the block's keys
    (p', 2, e, m), masks added: (p', 2, r, m). ``causal_from``: the block's first query row,
    when the attention is causal."""
    scores = torch.matmul(q_block, k_t)
    if mask_block is not None:
        scores += mask_block
    if causal_from is not None:
        r, m = scores.shape[-2:]
        query_index = torch.arange(causal_from, causal_from + r, device=scores.device)[:, None]
        future = torch.arange(m, device=scores.device)[None, :] > query_index  # (r, m)
        scores.masked_fill_(future, float("-inf"))
    return scores


class TokenMajorPairs:
    """Pair-major views of token-major tensors (b, X, h, c) or (b, X, h, 2, c) for a block of
    flattened pairs [p0, p1): (p', X, c) or (p', 2, X, c).

    Within one batch element the view shares the tensor's memory; a block across batch
    elements (only short sequences make those) is gathered and scattered instead."""

    def __init__(self, pairs_per_batch: int) -> None:
        self.h = pairs_per_batch

    def _within(self, p0: int, p1: int) -> tuple[int, int, int] | None:
        batch, first = divmod(p0, self.h)
        if (p1 - 1) // self.h != batch:
            return None
        return batch, first, first + (p1 - p0)

    @staticmethod
    def _to_pairs(x: torch.Tensor) -> torch.Tensor:
        # (X, p', c) → (p', X, c); (X, p', 2, c) → (p', 2, X, c)
        return x.transpose(0, 1) if x.dim() == 3 else x.permute(1, 2, 0, 3)

    def _index(self, p0: int, p1: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        flat = torch.arange(p0, p1, device=device)
        return flat // self.h, flat % self.h

    def view(self, x: torch.Tensor, p0: int, p1: int) -> torch.Tensor | None:
        """The block's view of ``x``, or None when the block crosses batch elements."""
        within = self._within(p0, p1)
        if within is None:
            return None
        batch, h0, h1 = within
        return self._to_pairs(x[batch, :, h0:h1])

    def read(self, x: torch.Tensor, p0: int, p1: int) -> torch.Tensor:
        view = self.view(x, p0, p1)
        if view is not None:
            return view
        batch, pair = self._index(p0, p1, x.device)
        gathered = x.transpose(1, 2)[batch, pair]  # (p', X, c) or (p', X, 2, c), a copy
        return gathered if gathered.dim() == 3 else gathered.transpose(1, 2)

    def write(self, x: torch.Tensor, p0: int, p1: int, block: torch.Tensor) -> None:
        """Store ``block`` (pair-major) into ``x``; for blocks that ``view`` could not give."""
        batch, pair = self._index(p0, p1, x.device)
        x.transpose(1, 2)[batch, pair] = block if block.dim() == 3 else block.transpose(1, 2)
