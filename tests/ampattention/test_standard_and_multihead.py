"""``variant="standard"`` is plain attention; ``MultiheadAmpAttention`` mirrors nn.MHA."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from ampattention import AmpAttention, MultiheadAmpAttention


def _copy_mha_into(mha: nn.MultiheadAttention, layer: AmpAttention) -> None:
    q_w, k_w, v_w = mha.in_proj_weight.chunk(3)
    q_b, k_b, v_b = mha.in_proj_bias.chunk(3)
    with torch.no_grad():
        for proj, w, bias in (
            (layer.q_proj, q_w, q_b),
            (layer.k_proj, k_w, k_b),
            (layer.v_proj, v_w, v_b),
        ):
            proj.weight.copy_(w)
            proj.bias.copy_(bias)
        layer.out_proj.weight.copy_(mha.out_proj.weight)
        layer.out_proj.bias.copy_(mha.out_proj.bias)


@pytest.mark.parametrize("kernel", ["auto", "reference"])
@pytest.mark.parametrize("masked", [False, True])
def test_standard_variant_matches_nn_multihead_attention(kernel: str, masked: bool) -> None:
    torch.manual_seed(0)
    dim, heads = 32, 4
    mha = nn.MultiheadAttention(dim, heads, bias=True, batch_first=True)
    layer = AmpAttention(dim, heads // 2, variant="standard", bias=True, kernel=kernel)
    _copy_mha_into(mha, layer)
    x, ctx = torch.randn(3, 5, dim), torch.randn(3, 8, dim)
    pad = torch.zeros(3, 8, dtype=torch.bool)
    pad[0, -3:] = True
    mask = torch.rand(5, 8) < 0.25
    mask[:, 0] = False
    kwargs = {"key_padding_mask": pad, "attn_mask": mask} if masked else {}
    expected, _ = mha(x, ctx, ctx, need_weights=False, **kwargs)
    torch.testing.assert_close(layer(x, ctx, **kwargs), expected, atol=1e-5, rtol=1e-5)


def test_multihead_returns_standard_weights_like_nn_mha() -> None:
    torch.manual_seed(0)
    mha = nn.MultiheadAttention(16, 4)
    ours = MultiheadAmpAttention(16, 4, variant="standard")
    _copy_mha_into(mha, ours.attn)
    x = torch.randn(6, 2, 16)  # sequence first, as nn.MHA's default
    out_ref, w_ref = mha(x, x, x, average_attn_weights=False)
    out, w = ours(x, x, x, average_attn_weights=False)
    torch.testing.assert_close(out, out_ref, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(w, w_ref, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("batch_first", [False, True])
def test_multihead_shapes_and_differential_weights(batch_first: bool) -> None:
    layer = MultiheadAmpAttention(24, 6, batch_first=batch_first)
    q = torch.randn(2, 5, 24) if batch_first else torch.randn(5, 2, 24)
    kv = torch.randn(2, 7, 24) if batch_first else torch.randn(7, 2, 24)
    out, weights = layer(q, kv, kv)
    assert out.shape == q.shape
    assert weights.shape == (2, 5, 7)
    _, per_pair = layer(q, kv, kv, average_attn_weights=False)
    assert per_pair.shape == (2, 3, 5, 7)
    # Each softmax row sums to 1, so each differential row sums to 1 − λ.
    lam = layer.attn.current_lambda().item()
    torch.testing.assert_close(
        per_pair.sum(-1), torch.full((2, 3, 5), 1 - lam), atol=1e-5, rtol=1e-5
    )
    _, none = layer(q, kv, kv, need_weights=False)
    assert none is None


def test_multihead_unbatched_matches_batched() -> None:
    layer = MultiheadAmpAttention(16, 4)
    x = torch.randn(5, 16)
    out, weights = layer(x, x, x)
    out_b, weights_b = layer(x[:, None], x[:, None], x[:, None])
    torch.testing.assert_close(out, out_b[:, 0])
    torch.testing.assert_close(weights, weights_b[0])


def test_multihead_per_map_attn_mask_matches_the_reference_path() -> None:
    torch.manual_seed(0)
    fast = MultiheadAmpAttention(16, 4, batch_first=True)
    ref = MultiheadAmpAttention(16, 4, batch_first=True, kernel="reference")
    ref.load_state_dict(fast.state_dict())
    x = torch.randn(2, 5, 16)
    mask = torch.randn(2 * 4, 5, 5)  # (b·num_heads, n, m): one float mask per softmax map
    out_fast, _ = fast(x, x, x, attn_mask=mask, need_weights=False)
    out_ref, _ = ref(x, x, x, attn_mask=mask, need_weights=False)
    torch.testing.assert_close(out_fast, out_ref, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"num_heads": 3}, "even"), ({"num_heads": 4, "add_bias_kv": True}, "add_bias_kv")],
)
def test_multihead_rejects_what_it_cannot_do(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        MultiheadAmpAttention(24, **kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"dim": 30, "heads": 4}, "multiple of 2"),
        ({"variant": "diff"}, "variant"),
        ({"dropout": 1.0}, "dropout"),
        ({"kernel": "flash"}, "kernel"),
    ],
)
def test_amp_attention_validates_its_arguments(kwargs: dict, match: str) -> None:
    args = {"dim": 32, "heads": 4} | kwargs
    with pytest.raises(ValueError, match=match):
        AmpAttention(args.pop("dim"), args.pop("heads"), **args)


def test_mask_of_wrong_shape_is_a_clear_error() -> None:
    layer = AmpAttention(16, 2)
    with pytest.raises(ValueError, match="key_padding_mask must have shape"):
        layer(torch.randn(2, 5, 16), key_padding_mask=torch.zeros(2, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match="attn_mask must have shape"):
        layer(torch.randn(2, 5, 16), attn_mask=torch.zeros(3, 3, dtype=torch.bool))
