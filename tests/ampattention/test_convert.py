"""``convert`` turns a model's nn.MultiheadAttention modules into AmpAttention, and it trains."""

from __future__ import annotations

import pytest
import torch
from torch import nn

import ampattention
from ampattention import MultiheadAmpAttention


def _encoder(batch_first: bool = True) -> nn.TransformerEncoder:
    layer = nn.TransformerEncoderLayer(
        32, 4, dim_feedforward=64, dropout=0.0, batch_first=batch_first
    )
    return nn.TransformerEncoder(layer, num_layers=2, enable_nested_tensor=False)


def test_convert_replaces_every_attention_with_increasing_depth() -> None:
    model = ampattention.convert(_encoder())
    converted = [m for m in model.modules() if isinstance(m, MultiheadAmpAttention)]
    assert len(converted) == 2
    assert not any(isinstance(m, nn.MultiheadAttention) for m in model.modules())
    assert [m.attn.depth for m in converted] == [0, 1]
    assert converted[0].attn.lambda_init < converted[1].attn.lambda_init


def test_convert_keeps_the_projection_weights() -> None:
    model = _encoder()
    in_proj = model.layers[0].self_attn.in_proj_weight.detach().clone()
    ampattention.convert(model)
    attn = model.layers[0].self_attn.attn
    torch.testing.assert_close(attn.q_proj.weight, in_proj[:32])
    torch.testing.assert_close(attn.v_proj.weight, in_proj[64:])


@pytest.mark.parametrize("batch_first", [True, False])
def test_converted_encoder_runs_forward_backward_and_inference(batch_first: bool) -> None:
    model = ampattention.convert(_encoder(batch_first))
    x = torch.randn(3, 6, 32) if batch_first else torch.randn(6, 3, 32)
    pad = torch.zeros(3, 6, dtype=torch.bool)
    pad[1, -2:] = True
    out = model(x, src_key_padding_mask=pad)
    (out.square().mean() + 0.01 * ampattention.cmrr_loss(model)).backward()
    assert all(p.grad is not None for p in model.parameters())
    model.eval()  # PyTorch's fused inference path must not bypass the converted modules
    with torch.no_grad():
        assert torch.isfinite(model(x, src_key_padding_mask=pad)).all()


def test_converted_encoder_learns_a_toy_task() -> None:
    """Copy the token at a position named by a marker: needs attention to solve."""
    torch.manual_seed(0)
    dim, n = 32, 8
    embed = nn.Linear(4, dim)
    encoder = ampattention.convert(_encoder())
    head = nn.Linear(dim, 1)
    params = [*embed.parameters(), *encoder.parameters(), *head.parameters()]
    optimiser = torch.optim.Adam(params, lr=3e-3)

    def batch() -> tuple[torch.Tensor, torch.Tensor]:
        values = torch.randn(64, n, 1)
        target_pos = torch.randint(0, n, (64,))
        marker = nn.functional.one_hot(target_pos, n).float()[..., None]
        positions = torch.linspace(-1, 1, n).expand(64, n)[..., None]
        query_flag = torch.zeros(64, n, 1)
        query_flag[:, 0] = 1.0
        features = torch.cat([values, marker, positions, query_flag], dim=-1)
        return features, values[torch.arange(64), target_pos, 0]

    losses = []
    for _ in range(150):
        features, target = batch()
        pred = head(encoder(embed(features))[:, 0, 0:dim])[:, 0]
        loss = nn.functional.mse_loss(pred, target) + 0.01 * ampattention.cmrr_loss(encoder)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
    first, last = sum(losses[:10]) / 10, sum(losses[-10:]) / 10
    assert last < 0.5 * first, (first, last)


def test_convert_refuses_odd_head_counts_with_the_module_name() -> None:
    model = nn.Sequential(nn.MultiheadAttention(30, 3))
    with pytest.raises(ValueError, match=r"'0'.*even num_heads"):
        ampattention.convert(model)
