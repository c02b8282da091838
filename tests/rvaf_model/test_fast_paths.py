"""The model's fast paths compute the same function as the modules they stand for: each layer
against its reference path, and the whole model's loss and gradients on both (issue 17)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import ampattention
from rvaf_model.config import quickstart
from rvaf_model.geometry.point_cloud import pad_point_clouds
from rvaf_model.geometry.renderer import VirtualViewRenderer
from rvaf_model.network.blocks import GEGLUFeedForward
from rvaf_model.network.model import RVAFModel
from rvaf_model.network.reference_paths import reference_paths
from rvaf_model.network.stage_network import PatchConv2d
from rvaf_model.network.upsampling import ConvexUpsampleHead
from rvaf_model.training.augmentation import augment
from rvaf_model.training.data import Sample

TEXT_DIM = 24


def _assert_same_outputs_and_gradients(module: torch.nn.Module, x: torch.Tensor) -> None:
    """The fast path's output and every gradient (input, parameters) against the reference."""
    results = []
    for reference in (False, True):
        module.zero_grad(set_to_none=True)
        inputs = x.detach().clone().requires_grad_(x.requires_grad)
        if reference:
            with reference_paths():
                out = module(inputs)
        else:
            out = module(inputs)
        weights = torch.randn(out.shape, generator=torch.Generator().manual_seed(2))
        (out * weights).sum().backward()
        grads = [p.grad.clone() for p in module.parameters()]
        results.append((out.detach(), inputs.grad, grads))
    (fast, fast_dx, fast_grads), (ref, ref_dx, ref_grads) = results
    torch.testing.assert_close(fast, ref, atol=1e-5, rtol=1e-5)
    if x.requires_grad:
        torch.testing.assert_close(fast_dx, ref_dx, atol=1e-5, rtol=1e-5)
    for a, b in zip(fast_grads, ref_grads, strict=True):
        scale = max(1.0, b.abs().max().item())  # sums over many pixels: relative to the largest
        torch.testing.assert_close(a, b, atol=1e-5 * scale, rtol=1e-5)


def test_the_patch_embedding_is_its_convolution() -> None:
    torch.manual_seed(0)
    patch = PatchConv2d(10, 32, 8)
    _assert_same_outputs_and_gradients(patch, torch.randn(6, 10, 32, 32))


@pytest.mark.parametrize(("channels", "ratio", "side"), [(1, 8, 4), (5, 2, 6)])
def test_the_upsampling_head_is_its_convolutions(channels: int, ratio: int, side: int) -> None:
    torch.manual_seed(0)
    head = ConvexUpsampleHead(16, channels, ratio)
    _assert_same_outputs_and_gradients(head, torch.randn(3, 16, side, side, requires_grad=True))


def test_the_gated_gelu_is_chunk_gelu_multiply() -> None:
    torch.manual_seed(0)
    feed_forward = GEGLUFeedForward(16, 2)
    _assert_same_outputs_and_gradients(feed_forward, torch.randn(3, 7, 16, requires_grad=True))


def test_the_fused_self_attention_projection_is_the_three_projections() -> None:
    """layer(x) projects q, k, v in one product; layer(x, context=x) in three."""
    torch.manual_seed(0)
    layer = ampattention.AmpAttention(32, 2, depth=1)
    x = torch.randn(2, 9, 32, requires_grad=True)
    outputs = []
    for context in (None, x):
        layer.zero_grad(set_to_none=True)
        x.grad = None
        out = layer(x, context=context)
        (out.square().sum() + ampattention.cmrr_loss(layer)).backward()
        outputs.append((out.detach(), x.grad.clone(), [p.grad.clone() for p in layer.parameters()]))
    (a, a_dx, a_grads), (b, b_dx, b_grads) = outputs
    torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(a_dx, b_dx, atol=1e-5, rtol=1e-5)
    for ga, gb in zip(a_grads, b_grads, strict=True):
        torch.testing.assert_close(ga, gb, atol=1e-5, rtol=1e-5)


def _sample(rng: np.random.Generator, points: int) -> Sample:
    cloud = rng.uniform(-0.99, 0.99, (points, 3)).astype(np.float32)
    return Sample(
        points=cloud,
        colours=rng.uniform(0, 1, (points, 3)).astype(np.float32),
        instruction="reach the red target",
        proprio=np.zeros(2, np.float32),
        target_position=np.array([0.1, -0.2, 0.3], np.float32),
        target_quaternion=np.array([0.0, 0.0, 0.0, 1.0]),
        gripper_open=1,
        ignore_collisions=0,
        task="reach_target",
    )


def _dropped(sample: Sample) -> Sample:
    """The augmented sample as the augmentation made it before: the points outside the cube
    copied out of the arrays."""
    keep = np.ones(len(sample.points), bool) if sample.inside is None else sample.inside
    return dataclasses.replace(
        sample, points=sample.points[keep], colours=sample.colours[keep], inside=None
    )


def test_points_marked_outside_render_as_if_they_were_gone() -> None:
    rng = np.random.default_rng(0)
    samples = [_sample(rng, n) for n in (3000, 2500, 2800)]
    augmented = [
        augment(s, np.random.default_rng([7, i]), 0.3, 45.0) for i, s in enumerate(samples)
    ]
    assert any(a.inside is not None and not a.inside.all() for a in augmented)
    renderer = VirtualViewRenderer(32, ("top", "front", "right"))
    marked = pad_point_clouds(
        [(a.points, a.colours) for a in augmented], [a.inside for a in augmented]
    )
    dropped = [_dropped(a) for a in augmented]
    compact = pad_point_clouds([(d.points, d.colours) for d in dropped])
    for center in (None, torch.tensor([[0.1, -0.2, 0.3]] * 3)):
        zoom = 1.0 if center is None else 4.0
        torch.testing.assert_close(
            renderer.render(*marked, center=center, zoom=zoom),
            renderer.render(*compact, center=center, zoom=zoom),
            atol=0.0,
            rtol=0.0,
        )


def test_the_whole_model_has_the_same_loss_and_gradients_on_both_paths(random_batch) -> None:
    config = dataclasses.replace(
        quickstart(), image_size=32, width=32, heads=1, intra_depth=1, inter_depth=1
    )
    torch.manual_seed(0)
    model = RVAFModel(config, TEXT_DIM)
    batch = random_batch(config, b=2, n=600)
    results = []
    for reference in (False, True):
        model.zero_grad(set_to_none=True)
        torch.manual_seed(5)  # the stage-2 noise and the rotation jitter
        if reference:
            with reference_paths():
                loss, _ = model(batch)
        else:
            loss, _ = model(batch)
        loss.backward()
        results.append((loss.detach(), {n: p.grad.clone() for n, p in model.named_parameters()}))
    (fast_loss, fast_grads), (ref_loss, ref_grads) = results
    torch.testing.assert_close(fast_loss, ref_loss, atol=1e-5, rtol=1e-5)
    for name, grad in fast_grads.items():
        scale = max(1.0, ref_grads[name].abs().max().item())
        torch.testing.assert_close(
            grad, ref_grads[name], atol=1e-5 * scale, rtol=1e-4, msg=f"{name} differs"
        )
