"""The shared-softmax kernel against the explicit reference, block by block, and its gradients."""

from __future__ import annotations

import pytest
import torch

from ampattention.attend import differential_maps_reference
from ampattention.cmrr import cmrr_hinge
from ampattention.shared_softmax import _Settings, _tile_rows, differential_pairs_shared_softmax
from ampattention.shared_softmax_blocks import Blocks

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


def _check(q, k, v, lam, mask=None, is_causal=False, block_rows=None, weights=None, atol=1e-10):
    """Outputs, CMRR term and every gradient against the reference (through both outputs)."""
    d_ref, c_ref = _reference(q, k, v, lam, mask, is_causal)
    term_ref = cmrr_hinge(d_ref.transpose(1, 2), c_ref.transpose(1, 2), weights)
    d, term = differential_pairs_shared_softmax(
        q,
        k,
        v,
        lam,
        mask=mask,
        is_causal=is_causal,
        cmrr=True,
        query_weights=weights,
        block_rows=block_rows,
    )
    torch.testing.assert_close(d, d_ref, atol=atol, rtol=atol)
    torch.testing.assert_close(term, term_ref, atol=atol, rtol=atol)
    if lam > -0.5:  # (with λ near −1, D = A2 + A1 ≈ 2C outweighs C and the hinge is 0)
        assert term_ref > 0  # the hinge is active somewhere: its gradient is tested
    w_d = torch.randn_like(d)
    inputs = (q, k, v, lam)
    expected = torch.autograd.grad((d_ref * w_d).sum() + 3.0 * term_ref, inputs)
    got = torch.autograd.grad((d * w_d).sum() + 3.0 * term, inputs)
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


@pytest.mark.parametrize("lam", [-1.0, 0.0, 0.8, 1.7])
def test_any_lambda(lam: float) -> None:
    q, k, v, lam_tensor = _inputs(lam=lam)
    _check(q, k, v, lam_tensor, block_rows=7)


def test_query_weights_leave_padded_rows_out_of_the_cmrr_term() -> None:
    q, k, v, lam = _inputs()
    weights = torch.ones(B, N, dtype=torch.float64)
    weights[0, -5:] = 0.0
    _check(q, k, v, lam, weights=weights)


def test_gradcheck_on_a_tiny_case() -> None:
    g = torch.Generator().manual_seed(2)
    q = torch.randn(1, 9, 2, 4, generator=g, dtype=torch.float64, requires_grad=True)
    k = torch.randn(1, 7, 2, 4, generator=g, dtype=torch.float64, requires_grad=True)
    v = torch.randn(1, 7, 1, 8, generator=g, dtype=torch.float64, requires_grad=True)
    lam = torch.tensor(0.3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda *x: differential_pairs_shared_softmax(*x, cmrr=True, block_rows=4), (q, k, v, lam)
    )


def test_without_cmrr_the_term_is_none_and_the_differential_the_same() -> None:
    q, k, v, lam = _inputs()
    d_ref, _ = _reference(q, k, v, lam)
    d, term = differential_pairs_shared_softmax(q, k, v, lam)
    assert term is None
    torch.testing.assert_close(d, d_ref)
    w = torch.randn_like(d)
    expected = torch.autograd.grad((d_ref * w).sum(), (q, k, v, lam))
    got = torch.autograd.grad((d * w).sum(), (q, k, v, lam))
    for g_got, g_expected in zip(got, expected, strict=True):
        torch.testing.assert_close(g_got, g_expected)


def test_bfloat16_runs_in_float32_and_returns_bfloat16() -> None:
    q, k, v, lam = _inputs(dtype=torch.float32)
    d_ref, _ = _reference(q, k, v, lam)
    d, term = differential_pairs_shared_softmax(
        q.bfloat16(), k.bfloat16(), v.bfloat16(), lam, cmrr=True, block_rows=8
    )
    assert d.dtype == torch.bfloat16
    assert term.dtype == torch.float32
    torch.testing.assert_close(d.float(), d_ref, atol=0.05, rtol=0.05)
    (d.float().sum() + term).backward()
    assert q.grad is not None
    assert q.grad.dtype == torch.float32


def test_mismatched_pairs_are_refused() -> None:
    q, k, v, lam = _inputs()
    with pytest.raises(ValueError, match="2 maps a pair"):
        differential_pairs_shared_softmax(q, k, v[:, :, :2], lam)


def test_blocks_take_rows_first_then_pairs_and_cover_everything_once() -> None:
    long = Blocks.plan(pairs=8, queries=845, keys=845)
    assert long.pairs == 1
    assert 16 <= long.rows < 845
    rows = [len(block) for block in torch.arange(845).split(long.rows)]
    assert max(rows) - min(rows) <= long.rows // 2  # balanced: no sliver of a last block
    short = Blocks.plan(pairs=16, queries=208, keys=208)
    assert short.rows == 208
    assert short.pairs > 1
    cells = torch.zeros(16, 208, dtype=torch.int64)
    for pair_block in short.pair_splits(cells):
        for row_block in short.row_splits(pair_block, dim=1):
            row_block += 1
    assert bool((cells == 1).all())


@pytest.mark.parametrize("block_rows", [None, 6])
def test_the_head_norm_inside_matches_rms_norm_after(block_rows: int | None) -> None:
    """With ``norm_weight`` the kernel returns RMSNorm(D)·w·s; its gradients, the norm weight's
    included, match those of torch's RMSNorm applied to the reference."""
    q, k, v, lam = _inputs()
    g = torch.Generator().manual_seed(3)
    weight = (1.0 + 0.1 * torch.randn(2 * E, generator=g, dtype=torch.float64)).requires_grad_()
    scale = 0.37
    d_ref, c_ref = _reference(q, k, v, lam)
    heads_ref = torch.nn.functional.rms_norm(d_ref, (2 * E,), weight, eps=1e-5) * scale
    term_ref = cmrr_hinge(d_ref.transpose(1, 2), c_ref.transpose(1, 2))
    heads, term = differential_pairs_shared_softmax(
        q,
        k,
        v,
        lam,
        cmrr=True,
        norm_weight=weight,
        norm_eps=1e-5,
        output_scale=scale,
        block_rows=block_rows,
    )
    torch.testing.assert_close(heads, heads_ref)
    w = torch.randn_like(heads)
    inputs = (q, k, v, lam, weight)
    expected = torch.autograd.grad((heads_ref * w).sum() + 2.0 * term_ref, inputs)
    got = torch.autograd.grad((heads * w).sum() + 2.0 * term, inputs)
    for name, g_got, g_expected in zip(["q", "k", "v", "λ", "w"], got, expected, strict=True):
        torch.testing.assert_close(g_got, g_expected, msg=name)


@pytest.mark.parametrize("pairs_per_block", [1, 2])
def test_blocks_of_few_pairs_within_and_across_batch_elements(
    pairs_per_block: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Blocks of one pair use views of the token-major tensors; blocks of two pairs (3 pairs a
    batch element) sometimes straddle two batch elements and are gathered and scattered."""
    import ampattention.shared_softmax_blocks as blocks_module

    monkeypatch.setattr(blocks_module, "BLOCK_ELEMENTS", pairs_per_block * 2 * M * 16)
    plan = Blocks.plan(pairs=B * H, queries=N, keys=M, rows=16)
    assert plan.pairs == pairs_per_block
    q, k, v, lam = _inputs()
    _check(q, k, v, lam, mask=_masks(N, M)["per_map"], block_rows=16)


def test_the_kernels_settings_refuse_tiles_without_rows() -> None:
    """``compiled_core`` chooses the core; ``tile_rows`` sizes its tiles, never zero."""
    fields = {
        "lam": 0.4,
        "is_causal": False,
        "blocks": Blocks.plan(pairs=2, queries=4, keys=4),
        "batch": 1,
        "out_dtype": torch.float32,
        "with_cmrr": False,
        "with_norm": False,
        "norm_eps": 1e-5,
        "output_scale": 1.0,
        "compiled_core": True,
    }
    assert _Settings(**fields, tile_rows=16).tile_rows == 16
    with pytest.raises(ValueError, match="tile_rows must be a positive row count, got 0"):
        _Settings(**fields, tile_rows=0)
    assert _tile_rows(queries=0, keys=5) == 1  # an empty query still plans a valid tile
    assert _tile_rows(queries=1000, keys=1 << 20) == 16
    assert _tile_rows(queries=10, keys=100) == 10
