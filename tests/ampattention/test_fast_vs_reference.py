"""The fast paths (the shared-softmax kernel, SDPA) and the explicit-softmax reference path
compute the same layer."""

from __future__ import annotations

import pytest
import torch

from ampattention import VARIANTS, AmpAttention

DIM, PAIRS = 32, 2


FAST_KERNELS = ["shared_softmax", "sdpa_pad_qk", "sdpa_full_value", "sdpa_split_value"]


def _pair(variant: str, kernel: str = "auto", kdim: int | None = None):
    torch.manual_seed(0)
    fast = AmpAttention(DIM, PAIRS, depth=3, variant=variant, kdim=kdim, vdim=kdim, kernel=kernel)
    ref = AmpAttention(
        DIM, PAIRS, depth=3, variant=variant, kdim=kdim, vdim=kdim, kernel="reference"
    )
    ref.load_state_dict(fast.state_dict())
    return fast, ref


def _cases(b: int = 2, n: int = 7, m: int = 11):
    g = torch.Generator().manual_seed(1)
    x = torch.randn(b, n, DIM, generator=g)
    ctx = torch.randn(b, m, DIM, generator=g)
    pad_self = torch.zeros(b, n, dtype=torch.bool)
    pad_self[0, -2:] = True
    pad_ctx = torch.zeros(b, m, dtype=torch.bool)
    pad_ctx[1, -4:] = True
    bool_mask = torch.rand(n, m, generator=g) < 0.3
    bool_mask[:, 0] = False  # every query keeps at least one key
    float_mask = torch.randn(b, n, n, generator=g)
    return {
        "self": {"x": x},
        "cross": {"x": x, "context": ctx},
        "self_key_padding": {"x": x, "key_padding_mask": pad_self},
        "cross_key_padding": {"x": x, "context": ctx, "key_padding_mask": pad_ctx},
        "cross_bool_attn_mask": {"x": x, "context": ctx, "attn_mask": bool_mask},
        "self_float_attn_mask": {"x": x, "attn_mask": float_mask},
        "causal": {"x": x, "is_causal": True},
        "causal_and_padding": {"x": x, "is_causal": True, "key_padding_mask": pad_self},
        "odd_lengths": {
            "x": torch.randn(3, 1, DIM, generator=g),
            "context": torch.randn(3, 13, DIM, generator=g),
        },
    }


CASES = _cases()


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("kernel", FAST_KERNELS)
def test_outputs_and_gradients_match(variant: str, case: str, kernel: str) -> None:
    fast, ref = _pair(variant, kernel)
    kwargs = CASES[case]
    out_fast = fast(**kwargs)
    out_ref = ref(**kwargs)
    torch.testing.assert_close(out_fast, out_ref, atol=1e-5, rtol=1e-5)

    grad = torch.randn_like(out_fast)
    params_fast = dict(fast.named_parameters())
    params_ref = dict(ref.named_parameters())
    grads_fast = torch.autograd.grad(out_fast, list(params_fast.values()), grad)
    grads_ref = torch.autograd.grad(out_ref, list(params_ref.values()), grad)
    for name, g_fast, g_ref in zip(params_fast, grads_fast, grads_ref, strict=True):
        torch.testing.assert_close(g_fast, g_ref, atol=1e-5, rtol=1e-4, msg=name)


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("kernel", FAST_KERNELS)
def test_cmrr_term_and_its_gradients_match(case: str, kernel: str) -> None:
    fast, ref = _pair("amp", kernel)
    out_fast, out_ref = fast(**CASES[case]), ref(**CASES[case])
    assert fast.last_cmrr is not None
    assert ref.last_cmrr is not None
    torch.testing.assert_close(fast.last_cmrr, ref.last_cmrr, atol=1e-6, rtol=1e-5)
    assert ref.last_cmrr > 0  # the hinge is active, so the common mode's gradient is tested
    weight = torch.randn_like(out_fast)
    loss_fast = (out_fast * weight).sum() + 10.0 * fast.last_cmrr
    loss_ref = (out_ref * weight).sum() + 10.0 * ref.last_cmrr
    params_fast = dict(fast.named_parameters())
    grads_fast = torch.autograd.grad(loss_fast, list(params_fast.values()))
    grads_ref = torch.autograd.grad(loss_ref, list(dict(ref.named_parameters()).values()))
    for name, g_fast, g_ref in zip(params_fast, grads_fast, grads_ref, strict=True):
        torch.testing.assert_close(g_fast, g_ref, atol=1e-5, rtol=1e-4, msg=name)


def test_context_of_another_width() -> None:
    fast, ref = _pair("amp", kdim=24)
    x, ctx = torch.randn(2, 5, DIM), torch.randn(2, 9, 24)
    torch.testing.assert_close(fast(x, ctx), ref(x, ctx), atol=1e-5, rtol=1e-5)


def test_dropout_is_applied_in_training_only() -> None:
    layer = AmpAttention(DIM, PAIRS, dropout=0.5)
    x = torch.randn(2, 9, DIM)
    layer.eval()
    torch.testing.assert_close(layer(x), layer(x))
    layer.train()
    assert not torch.allclose(layer(x), layer(x))
