"""Independent checks of the paper's formulas, with plain tensor operations written here."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from ampattention import AmpAttention, cmrr_hinge, cmrr_loss, lambda_init_for_depth


@pytest.mark.parametrize(
    ("depth", "expected"),
    [(0, 0.2), (1, 0.8 - 0.6 * 0.7408182206817179), (10, 0.8 - 0.6 * 0.049787068367863944)],
)
def test_lambda_init_schedule(depth: int, expected: float) -> None:
    assert lambda_init_for_depth(depth) == pytest.approx(expected, abs=1e-12)
    assert AmpAttention(16, 2, depth=depth).lambda_init == pytest.approx(expected, abs=1e-12)


def test_lambda_init_rejects_negative_depth() -> None:
    with pytest.raises(ValueError, match="depth"):
        lambda_init_for_depth(-1)


def test_lambda_reparameterisation() -> None:
    layer = AmpAttention(16, 2, depth=2)
    with torch.no_grad():
        layer.lambda_q1.fill_(0.5)
        layer.lambda_k1.fill_(0.2)
        layer.lambda_q2.fill_(-0.1)
        layer.lambda_k2.fill_(0.3)
    e = layer.head_dim
    expected = math.exp(0.1 * e) - math.exp(-0.03 * e) + lambda_init_for_depth(2)
    assert layer.current_lambda().item() == pytest.approx(expected, rel=1e-6)


def _plain_attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """softmax(q kᵀ / √e) v for (n, e), (m, e), (m, f) tensors, written out."""
    scores = q @ k.T / math.sqrt(q.shape[-1])
    weights = torch.exp(scores - scores.max(dim=-1, keepdim=True).values)
    return (weights / weights.sum(dim=-1, keepdim=True)) @ v


@pytest.mark.parametrize("kernel", ["auto", "reference"])
def test_equal_maps_give_one_minus_lambda_times_a1(kernel: str) -> None:
    """With A1 == A2 the head output is (1 − λ)·A1 before the norm; checked through the layer."""
    torch.manual_seed(0)
    dim, pairs = 16, 2
    e = dim // pairs // 2
    layer = AmpAttention(dim, pairs, depth=1, kernel=kernel)
    with torch.no_grad():
        # Rows [2h·e, (2h+1)·e) produce map 2h; copy them onto map 2h+1 so the maps coincide.
        for proj in (layer.q_proj, layer.k_proj):
            w = proj.weight.view(pairs, 2, e, dim)
            w[:, 1] = w[:, 0]
        layer.subln.weight.uniform_(0.5, 1.5)
    x = torch.randn(1, 5, dim)
    lam = layer.current_lambda().item()

    q = layer.q_proj(x)[0]
    k = layer.k_proj(x)[0]
    v = layer.v_proj(x)[0]
    heads = []
    for h in range(pairs):
        qh = q[:, (2 * h) * e : (2 * h + 1) * e]
        kh = k[:, (2 * h) * e : (2 * h + 1) * e]
        vh = v[:, h * 2 * e : (h + 1) * 2 * e]
        a1 = _plain_attention(qh, kh, vh)
        diff = (1 - lam) * a1
        rms = torch.sqrt(diff.pow(2).mean(dim=-1, keepdim=True) + 1e-5)
        heads.append((1 - layer.lambda_init) * diff / rms * layer.subln.weight)
    expected = layer.out_proj(torch.cat(heads, dim=-1))[None]
    torch.testing.assert_close(layer(x), expected, atol=1e-5, rtol=1e-5)


def test_cmrr_hinge_zero_when_differential_dominates() -> None:
    diff = torch.tensor([[[[3.0, 4.0]]]])  # norm 5
    cm = torch.tensor([[[[0.0, 2.0]]]])  # norm 2
    assert cmrr_hinge(diff, cm).item() == 0.0
    assert cmrr_hinge(diff, diff).item() == 0.0  # equal norms: hinge at its kink


def test_cmrr_hinge_positive_when_common_mode_dominates() -> None:
    diff = torch.tensor([[[[0.0, 1.0], [3.0, 4.0]]]])  # norms 1 and 5
    cm = torch.tensor([[[[6.0, 8.0], [0.0, 0.0]]]])  # norms 10 and 0
    expected = (math.log(11.0) - math.log(2.0) + 0.0) / 2  # mean over the two positions
    assert cmrr_hinge(diff, cm).item() == pytest.approx(expected, rel=1e-6)


def test_cmrr_hinge_ignores_padded_queries() -> None:
    diff = torch.zeros(1, 1, 2, 2)
    cm = torch.tensor([[[[6.0, 8.0], [1.0, 0.0]]]])  # hinge log(11) and log(2)
    weights = torch.tensor([[1.0, 0.0]])
    assert cmrr_hinge(diff, cm, weights).item() == pytest.approx(math.log(11.0), rel=1e-6)


class _TwoBranches(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.a = AmpAttention(16, 2, depth=0)
        self.b = AmpAttention(16, 2, depth=1)
        self.no_cmrr = AmpAttention(16, 2, variant="amp_no_cmrr")
        self.standard = AmpAttention(16, 2, variant="standard")

    def forward(self, x: torch.Tensor, use_b: bool = True) -> torch.Tensor:
        x = self.a(x) + self.no_cmrr(x) + self.standard(x)
        return self.b(x) if use_b else x


def test_cmrr_loss_averages_over_the_modules_that_ran() -> None:
    torch.manual_seed(0)
    model = _TwoBranches()
    x = torch.randn(2, 6, 16)
    model(x)
    expected = (model.a.last_cmrr + model.b.last_cmrr) / 2
    torch.testing.assert_close(cmrr_loss(model), expected)
    torch.testing.assert_close(cmrr_loss(model), expected)  # reading twice changes nothing
    assert model.no_cmrr.last_cmrr is None
    assert model.standard.last_cmrr is None

    model(x, use_b=False)  # b is skipped: its earlier term must not be counted
    torch.testing.assert_close(cmrr_loss(model), model.a.last_cmrr)


def test_cmrr_loss_is_differentiable() -> None:
    model = _TwoBranches()
    model(torch.randn(2, 6, 16))
    loss = cmrr_loss(model)
    assert loss.requires_grad
    loss.backward()
    assert model.a.q_proj.weight.grad is not None


def test_cmrr_loss_is_zero_without_grad_or_without_amp_modules() -> None:
    model = _TwoBranches()
    with torch.no_grad():
        model(torch.randn(2, 6, 16))
    assert cmrr_loss(model).item() == 0.0
    assert cmrr_loss(nn.Linear(3, 3)).item() == 0.0
    assert cmrr_loss(nn.Sequential()).shape == ()
