"""The shared-softmax kernel against the explicit reference, block by block, and its gradients."""

from __future__ import annotations

import pytest
import torch

from ampattention.attend import differential_maps_reference
from ampattention.shared_softmax import Blocks, differential_pairs_shared_softmax

B, H, N, M, E = 3, 3, 37, 29, 8


def _reference(q, k, v, lam, mask=None, is_causal=False):
    """Pair-major reference: D = A2 − λ·A1 and C = (A1 + A2)/2, token-major (b, n, h, 2e)."""
    maps_out, _ = differential_maps_reference(
        q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2), mask=mask, is_causal=is_causal
    )
    a2, a1 = maps_out.transpose(1, 3).unbind(dim=2)
    return a2 - lam * a1, 0.5 * (a1 + a2)


def _inputs(n: int = N, m: int = M, lam: float = 0.4, dtype=torch.float64):
    g = torch.Generator().manual_seed(0)
    q = torch.randn(B, n, 2 * H, E, generator=g, dtype=dtype, requires_grad=True)
    k = torch.randn(B, m, 2 * H, E, generator=g, dtype=dtype, requires_grad=True)
    v = torch.randn(B, m, H, 2 * E, generator=g, dtype=dtype, requires_grad=True)
    return q, k, v, torch.tensor(lam, dtype=dtype, requires_grad=True)


def _masks(n: int, m: int) -> dict[str, torch.Tensor | None]:
    g = torch.Generator().manual_seed(1)
    key_padding = torch.zeros(B, 1, 1, m, dtype=torch.float64)
    key_padding[0, ..., -3:] = float("-inf")
    return {
        "none": None,
        "key_padding": key_padding,  # (b, 1, 1, m)
        "per_map": torch.randn(B, 2 * H, n, m, generator=g, dtype=torch.float64),
        "shared": torch.randn(n, m, generator=g, dtype=torch.float64),
    }


def _check(q, k, v, lam, mask=None, is_causal=False, block_rows=None, atol=1e-10):
    d_ref, c_ref = _reference(q, k, v, lam, mask, is_causal)
    d, c = differential_pairs_shared_softmax(
        q, k, v, lam, mask=mask, is_causal=is_causal, block_rows=block_rows
    )
    torch.testing.assert_close(d, d_ref, atol=atol, rtol=atol)
    torch.testing.assert_close(c, c_ref, atol=atol, rtol=atol)
    w_d, w_c = torch.randn_like(d), torch.randn_like(c)
    inputs = (q, k, v, lam)
    expected = torch.autograd.grad((d_ref * w_d).sum() + (c_ref * w_c).sum(), inputs)
    got = torch.autograd.grad((d * w_d).sum() + (c * w_c).sum(), inputs)
    for name, g_got, g_expected in zip("qkvλ", got, expected, strict=True):
        torch.testing.assert_close(g_got, g_expected, atol=atol, rtol=atol, msg=name)


@pytest.mark.parametrize("mask_name", ["none", "key_padding", "per_map", "shared"])
@pytest.mark.parametrize("block_rows", [None, 5, 16])
def test_matches_the_reference_for_every_mask_and_block_size(
    mask_name: str, block_rows: int | None
) -> None:
    q, k, v, lam = _inputs()
    _check(q, k, v, lam, mask=_masks(N, M)[mask_name], block_rows=block_rows)


@pytest.mark.parametrize("block_rows", [None, 6])
def test_causal_matches_the_reference(block_rows: int | None) -> None:
    q, k, v, lam = _inputs(n=N, m=N)
    _check(q, k, v, lam, is_causal=True, block_rows=block_rows)


def test_lambda_near_minus_one_keeps_the_first_map() -> None:
    """Rebuilding A1 divides by 1 + λ; near λ = −1 the kernel keeps A1 instead (at λ = −1
    exactly, rebuilding would divide by zero)."""
    q, k, v, lam = _inputs(lam=-1.0)
    _check(q, k, v, lam, block_rows=7)


def test_gradcheck_on_a_tiny_case() -> None:
    g = torch.Generator().manual_seed(2)
    q = torch.randn(1, 9, 2, 4, generator=g, dtype=torch.float64, requires_grad=True)
    k = torch.randn(1, 7, 2, 4, generator=g, dtype=torch.float64, requires_grad=True)
    v = torch.randn(1, 7, 1, 8, generator=g, dtype=torch.float64, requires_grad=True)
    lam = torch.tensor(0.3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda *x: differential_pairs_shared_softmax(*x, block_rows=4), (q, k, v, lam)
    )


def test_without_common_mode_returns_none_and_the_same_differential() -> None:
    q, k, v, lam = _inputs()
    d_ref, _ = _reference(q, k, v, lam)
    d, c = differential_pairs_shared_softmax(q, k, v, lam, common_mode=False)
    assert c is None
    torch.testing.assert_close(d, d_ref)


def test_bfloat16_runs_in_float32_and_returns_bfloat16() -> None:
    q, k, v, lam = _inputs(dtype=torch.float32)
    d_ref, c_ref = _reference(q, k, v, lam)
    d, c = differential_pairs_shared_softmax(
        q.bfloat16(), k.bfloat16(), v.bfloat16(), lam, block_rows=8
    )
    assert d.dtype == c.dtype == torch.bfloat16
    torch.testing.assert_close(d.float(), d_ref, atol=0.05, rtol=0.05)
    (d.float().sum() + c.float().sum()).backward()
    assert q.grad is not None and q.grad.dtype == torch.float32


def test_mismatched_pairs_are_refused() -> None:
    q, k, v, lam = _inputs()
    with pytest.raises(ValueError, match="2 maps a pair"):
        differential_pairs_shared_softmax(q, k, v[:, :, :2], lam)


def test_blocks_take_rows_first_then_pairs_then_batch() -> None:
    long = Blocks.plan(batch=2, pairs=4, queries=845, keys=845)
    assert long.batch == 1 and long.pairs == 1 and 16 <= long.rows < 845
    short = Blocks.plan(batch=8, pairs=2, queries=208, keys=208)
    assert short.rows == 208 and short.pairs == 2 and short.batch > 1
    cells = [
        (b, h, r)
        for bs, hs, rows in short.slices(8, 2, 208)
        for b in range(bs.start, bs.stop)
        for h in range(hs.start, hs.stop)
        for row_slice in rows
        for r in range(row_slice.start, row_slice.stop)
    ]
    assert sorted(cells) == [(b, h, r) for b in range(8) for h in range(2) for r in range(208)]
