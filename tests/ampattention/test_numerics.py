"""Gradients, serialisation, reduced precision and compilation of the layer."""

from __future__ import annotations

import io

import pytest
import torch
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors

from ampattention import VARIANTS, AmpAttention, cmrr_loss


@pytest.mark.parametrize("kernel", ["auto", "reference"])
@pytest.mark.parametrize("variant", VARIANTS)
def test_gradcheck_through_layer_and_cmrr_loss(kernel: str, variant: str) -> None:
    torch.manual_seed(0)
    layer = AmpAttention(8, 1, variant=variant, kernel=kernel).double()
    x = torch.randn(1, 3, 8, dtype=torch.float64, requires_grad=True)
    ctx = torch.randn(1, 4, 8, dtype=torch.float64, requires_grad=True)

    def f(x: torch.Tensor, ctx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return layer(x, ctx), cmrr_loss(layer) + 0.0 * x.sum()

    assert torch.autograd.gradcheck(f, (x, ctx), eps=1e-6, atol=1e-5)


def test_cmrr_loss_gradcheck_is_nonzero() -> None:
    """The CMRR term itself carries gradient to the inputs (its hinge is active here)."""
    torch.manual_seed(3)
    layer = AmpAttention(8, 1, kernel="reference").double()
    with torch.no_grad():
        # λ = exp(4·0.3833²) − exp(0) + 0.2 ≈ 1: A_diff = A2 − A1 is small next to the common
        # mode of two similar maps, so the hinge is active.
        layer.lambda_q1.fill_(0.3833)
        layer.lambda_k1.fill_(0.3833)
        layer.lambda_q2.zero_()
        layer.lambda_k2.zero_()
    x = torch.randn(1, 4, 8, dtype=torch.float64, requires_grad=True)
    layer(x)
    loss = cmrr_loss(layer)
    assert loss.item() > 0
    (grad,) = torch.autograd.grad(loss, x)
    assert grad.abs().sum() > 0

    def f(x: torch.Tensor) -> torch.Tensor:
        layer(x)
        return cmrr_loss(layer)

    assert torch.autograd.gradcheck(f, (x,), eps=1e-6, atol=1e-5)


@pytest.mark.parametrize("variant", VARIANTS)
def test_state_dict_round_trip_through_safetensors(variant: str) -> None:
    layer = AmpAttention(32, 2, depth=5, variant=variant)
    blob = save_safetensors(layer.state_dict())
    restored = AmpAttention(32, 2, depth=5, variant=variant)
    restored.load_state_dict(load_safetensors(blob))
    x = torch.randn(2, 6, 32)
    torch.testing.assert_close(restored(x), layer(x))
    buffer = io.BytesIO()
    torch.save(layer.state_dict(), buffer)  # plain tensors only: loadable with weights_only
    buffer.seek(0)
    restored.load_state_dict(torch.load(buffer, weights_only=True))


@pytest.mark.parametrize("kernel", ["auto", "reference"])
def test_bfloat16_on_cpu_runs_close_to_float32(kernel: str) -> None:
    torch.manual_seed(0)
    layer = AmpAttention(64, 2, kernel=kernel)
    x = torch.randn(2, 20, 64)
    expected = layer(x)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = layer(x, key_padding_mask=torch.zeros(2, 20, dtype=torch.bool))
        loss = out.float().square().mean() + cmrr_loss(layer)
    loss.backward()
    assert out.dtype == torch.bfloat16
    assert torch.isfinite(layer.q_proj.weight.grad).all()
    torch.testing.assert_close(out.float(), expected, atol=0.1, rtol=0.05)
    bf16_layer = AmpAttention(64, 2, kernel=kernel).to(torch.bfloat16)
    assert bf16_layer(x.to(torch.bfloat16)).dtype == torch.bfloat16


@pytest.mark.slow
# The CPU kernel runs eagerly inside compiled code (a graph break); when Dynamo resumes after
# it, it inspects the returned tensors' .grad, which torch warns about for non-leaf tensors.
@pytest.mark.filterwarnings("ignore:The .grad attribute of a Tensor that is not a leaf")
@pytest.mark.parametrize("kernel", ["auto", "sdpa_pad_qk"])
def test_torch_compile_runs_and_agrees(kernel: str) -> None:
    torch.manual_seed(0)
    layer = AmpAttention(32, 2, kernel=kernel)
    compiled = torch.compile(layer)
    x = torch.randn(2, 9, 32)
    out = compiled(x)
    torch.testing.assert_close(out, layer(x), atol=1e-5, rtol=1e-5)
    (out.sum() + cmrr_loss(compiled)).backward()
    assert layer.q_proj.weight.grad is not None
    assert layer.lambda_q1.grad is not None


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
@pytest.mark.parametrize("kernel", ["sdpa_pad_qk", "sdpa_full_value", "sdpa_split_value"])
def test_cuda_half_precision_matches_float32_reference(dtype: torch.dtype, kernel: str) -> None:
    torch.manual_seed(0)
    fast = AmpAttention(128, 2, kernel=kernel).cuda()
    ref = AmpAttention(128, 2, kernel="reference").cuda()
    ref.load_state_dict(fast.state_dict())
    x = torch.randn(4, 100, 128, device="cuda")
    with torch.autocast("cuda", dtype=dtype):
        out = fast(x)
    torch.testing.assert_close(out.float(), ref(x), atol=2e-2, rtol=2e-2)
