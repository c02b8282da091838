"""Weights laid out as the Differential Transformer's reference load unchanged and agree.

``_reference_forward`` re-derives that implementation's forward pass (microsoft/unilm,
``Diff-Transformer/multihead_diffattn.py``) from its published description with plain tensor
operations, without rotary embeddings (identity positions) and with its default causal mask.
"""

from __future__ import annotations

import math

import torch

from ampattention import AmpAttention


def _reference_params(dim: int, pairs: int, seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    e = dim // pairs // 2
    params = {
        f"{p}.weight": torch.randn(dim, dim, generator=g) / math.sqrt(dim)
        for p in ("q_proj", "k_proj", "v_proj", "out_proj")
    }
    for name in ("lambda_q1", "lambda_k1", "lambda_q2", "lambda_k2"):
        params[name] = torch.randn(e, generator=g) * 0.1
    params["subln.weight"] = 1.0 + 0.1 * torch.randn(2 * e, generator=g)
    return params


def _reference_forward(
    x: torch.Tensor, p: dict[str, torch.Tensor], pairs: int, depth: int
) -> torch.Tensor:
    b, n, dim = x.shape
    e = dim // pairs // 2
    lambda_init = 0.8 - 0.6 * math.exp(-0.3 * depth)
    q = (x @ p["q_proj.weight"].T).view(b, n, 2 * pairs, e).transpose(1, 2)
    k = (x @ p["k_proj.weight"].T).view(b, n, 2 * pairs, e).transpose(1, 2)
    v = (x @ p["v_proj.weight"].T).view(b, n, pairs, 2 * e).transpose(1, 2)
    q = q * e**-0.5
    scores = q @ k.transpose(-1, -2)
    causal = torch.triu(torch.full((n, n), float("-inf")), 1)
    weights = torch.softmax(scores + causal, dim=-1)
    lam = (
        torch.exp((p["lambda_q1"] * p["lambda_k1"]).sum())
        - torch.exp((p["lambda_q2"] * p["lambda_k2"]).sum())
        + lambda_init
    )
    weights = weights.view(b, pairs, 2, n, n)
    weights = weights[:, :, 0] - lam * weights[:, :, 1]
    attn = weights @ v  # (b, pairs, n, 2e)
    rms = torch.rsqrt(attn.pow(2).mean(-1, keepdim=True) + 1e-5)
    attn = attn * rms * p["subln.weight"]
    attn = attn * (1 - lambda_init)
    attn = attn.transpose(1, 2).reshape(b, n, dim)
    return attn @ p["out_proj.weight"].T


def test_reference_weights_load_and_give_the_same_output() -> None:
    dim, pairs, depth = 48, 3, 4
    params = _reference_params(dim, pairs, seed=7)
    x = torch.randn(2, 9, dim)
    for kernel in ("auto", "reference"):
        layer = AmpAttention(dim, pairs, depth=depth, kernel=kernel)
        missing, unexpected = layer.load_state_dict(params, strict=True)
        assert not missing
        assert not unexpected
        out = layer(x, is_causal=True)
        torch.testing.assert_close(
            out, _reference_forward(x, params, pairs, depth), atol=1e-5, rtol=1e-5
        )


def test_parameter_names_and_shapes_match_the_reference() -> None:
    layer = AmpAttention(48, 3)
    expected = {name: tuple(t.shape) for name, t in _reference_params(48, 3, 0).items()}
    assert {n: tuple(t.shape) for n, t in layer.state_dict().items()} == expected
