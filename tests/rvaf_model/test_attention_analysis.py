"""Attention analysis: capture leaves the model's outputs alone and records maps of the right
shapes and values; token mass, TRR/TIR on synthetic maps with known answers; relevance masks
land on the right pixels; the figure is written."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

from rvaf_model.analysis.attention import (
    capture_attention,
    occupied_pixels,
    relevance_masks,
    save_attention_figure,
    token_attention,
    trr_tir,
)
from rvaf_model.config import RVAFConfig, tiny
from rvaf_model.geometry.renderer import VirtualViewRenderer
from rvaf_model.network.model import RVAFModel

TEXT_DIM = 24
TEXT_TOKENS = 5


def _model(**changes: object) -> tuple[RVAFConfig, RVAFModel]:
    config = dataclasses.replace(tiny(), **changes)
    torch.manual_seed(0)
    return config, RVAFModel(config, TEXT_DIM)


@pytest.mark.parametrize("attention", ["amp", "standard"])
def test_capture_does_not_change_predictions_or_the_training_loss(
    attention: str, random_batch
) -> None:
    config, model = _model(attention=attention, intra_depth=2)
    batch = random_batch(config)
    model.eval()
    expected = model.predict(batch)
    with capture_attention(model) as capture:
        got = model.predict(batch)
    assert capture.records, "nothing was captured"
    for a, b in zip(expected.heatmaps, got.heatmaps, strict=True):
        assert torch.equal(a, b)
    assert torch.equal(expected.position, got.position)

    model.train()
    torch.manual_seed(1)
    _, expected_metrics = model(batch)
    with capture_attention(model) as capture:
        torch.manual_seed(1)
        _, got_metrics = model(batch)
    assert capture.records
    # The CMRR term survives the hook's second, no-grad attention pass.
    assert got_metrics == expected_metrics
    if attention == "amp":
        assert got_metrics["cmrr"] > 0


def test_hooks_are_removed_on_exit(random_batch) -> None:
    config, model = _model()
    batch = random_batch(config)
    with capture_attention(model) as capture:
        model.predict(batch)
    recorded = len(capture.records)
    model.predict(batch)
    assert len(capture.records) == recorded
    assert all(not m._forward_hooks for m in model.modules())


@pytest.mark.parametrize(
    ("coarse_to_fine", "intra_then_inter"), [(True, True), (False, True), (True, False)]
)
def test_captured_maps_have_the_documented_shapes(
    coarse_to_fine: bool, intra_then_inter: bool, random_batch
) -> None:
    config, model = _model(
        coarse_to_fine=coarse_to_fine, intra_then_inter=intra_then_inter, inter_depth=2
    )
    b, v, n, t = 2, len(config.views), config.tokens_per_side**2, TEXT_TOKENS
    with capture_attention(model) as capture:
        model.predict(random_batch(config, b=b))
    stages = capture.stages()
    assert len(stages) == (2 if coarse_to_fine else 1)
    for index, stage in enumerate(stages):
        assert [(r.stage, r.kind, r.block) for r in stage] == [
            (index, "intra", 0),
            (index, "inter", 0),
            (index, "inter", 1),
        ]
        intra_text = t if intra_then_inter else 0
        inter_text = 0 if intra_then_inter else t
        assert stage[0].maps.shape == (b * v, intra_text + n, intra_text + n)
        assert stage[0].text_tokens == intra_text
        for inter in stage[1:]:
            assert inter.maps.shape == (b, inter_text + v * n, inter_text + v * n)
            assert inter.text_tokens == inter_text
        for record in stage:
            assert record.mass.shape == record.maps.shape
            assert record.token_attention().shape == (b, v, 4, 4)


def test_differential_rows_sum_to_one_minus_lambda_and_softmax_rows_to_one(random_batch) -> None:
    config, model = _model()
    batch = random_batch(config)
    with capture_attention(model) as capture:
        model.predict(batch)
    modules = [
        blk.attn for stage in model.stages for s in (stage.intra, stage.inter) for blk in s.blocks
    ]
    for record, module in zip(capture.records, modules, strict=True):
        lam = float(module.current_lambda().detach())
        rows = record.maps.sum(-1)  # every row holds two softmax maps: 1 − λ·1
        torch.testing.assert_close(rows, torch.full_like(rows, 1.0 - lam), atol=1e-5, rtol=0)
        assert torch.all(record.mass >= record.maps.abs() - 1e-7)

    # λ > 1 makes the differential maps mostly negative: the mass is their absolute value.
    for module in modules:
        module.lambda_init = 1.5
    with capture_attention(model) as capture:
        model.predict(batch)
    for record in capture.records:
        assert (record.maps < 0).any()
        torch.testing.assert_close(record.mass, record.maps.abs())  # one head: no averaging

    config, model = _model(attention="standard")
    with capture_attention(model) as capture:
        model.predict(batch)
    for record in capture.records:
        rows = record.maps.sum(-1)
        torch.testing.assert_close(rows, torch.ones_like(rows), atol=1e-5, rtol=0)
        assert torch.equal(record.mass, record.maps)


def test_token_attention_sums_to_one_per_sample(random_batch) -> None:
    config, model = _model()
    with capture_attention(model) as capture:
        model.predict(random_batch(config))
    for record in capture.records:
        mass = record.token_attention()
        assert torch.all(mass >= 0)
        torch.testing.assert_close(mass.sum(dim=(1, 2, 3)), torch.ones(2))


def test_token_attention_drops_text_and_averages_image_queries() -> None:
    t, side, views = 2, 2, 2
    m = t + side * side
    maps = torch.zeros(views, m, m)  # b = 1: rows (b v) = the two views
    maps[0, t:, 0] = 0.5  # view 0: half of every image query's mass on a text key ...
    maps[0, t:, t + 3] = -0.5  # ... and half (negative, differential) on its token 3
    maps[1, t:, t + 0] = 1.0  # view 1: everything on token 0
    maps[0, :t, t + 1] = 1.0  # text queries are not image attention: ignored
    mass = token_attention(maps, views=views, kind="intra", text_tokens=t)
    expected = torch.zeros(1, views, side, side)
    expected[0, 0, 1, 1] = 1 / 3
    expected[0, 1, 0, 0] = 2 / 3
    torch.testing.assert_close(mass, expected)

    inter = torch.zeros(1, views * 4, views * 4)
    inter[0, :, 5] = 1.0  # every query on view 1's token (0, 1)
    expected = torch.zeros(1, views, side, side)
    expected[0, 1, 0, 1] = 1.0
    torch.testing.assert_close(token_attention(inter, views=views, kind="inter"), expected)


def _half_relevant(b: int = 1, v: int = 2, s: int = 8) -> torch.Tensor:
    relevance = torch.zeros(b, v, s, s)
    relevance[..., : s // 2] = 1.0  # left half of every view
    return relevance


def test_trr_tir_all_mass_on_relevant_tokens() -> None:
    mass = torch.zeros(1, 2, 2, 2)
    mass[:, :, :, 0] = 0.25  # the left token column: relevant
    trr, tir, ratio = trr_tir(mass, _half_relevant(), patch=4)
    torch.testing.assert_close(trr, torch.ones(1))
    torch.testing.assert_close(tir, torch.zeros(1))
    assert torch.isfinite(ratio).all()
    assert ratio.item() > 1e5


def test_trr_tir_uniform_mass_over_a_half_relevant_image() -> None:
    mass = torch.full((1, 2, 2, 2), 1 / 8)
    trr, tir, ratio = trr_tir(mass, _half_relevant(), patch=4)
    torch.testing.assert_close(trr, torch.tensor([0.5]))
    torch.testing.assert_close(tir, torch.tensor([0.5]))
    torch.testing.assert_close(ratio, torch.tensor([1.0]))


def test_empty_tokens_count_as_neither_and_partial_tokens_count_softly() -> None:
    mass = torch.full((1, 2, 2, 2), 1 / 8)
    occupied = torch.ones(1, 2, 8, 8, dtype=torch.bool)
    occupied[:, :, 4:, 4:] = False  # bottom-right token of each view: background only
    trr, tir, ratio = trr_tir(mass, _half_relevant(), patch=4, occupied=occupied)
    torch.testing.assert_close(trr, torch.tensor([0.5]))
    torch.testing.assert_close(tir, torch.tensor([0.25]))
    torch.testing.assert_close(ratio, torch.tensor([2.0]))

    # A token with 8 occupied pixels of which 2 are relevant: a quarter of its mass is TRR.
    one = torch.zeros(1, 1, 1, 1)
    one[...] = 1.0
    relevance = torch.zeros(1, 1, 4, 4)
    relevance[0, 0, 0, :2] = 1.0
    occupied = torch.zeros(1, 1, 4, 4, dtype=torch.bool)
    occupied[0, 0, :2] = True
    trr, tir, _ = trr_tir(one, relevance, patch=4, occupied=occupied)
    torch.testing.assert_close(trr, torch.tensor([0.25]))
    torch.testing.assert_close(tir, torch.tensor([0.75]))


def _grid_cloud(count: int = 24) -> torch.Tensor:
    line = torch.linspace(-0.9, 0.9, count)  # even count: no point at exactly y = 0
    return torch.cartesian_prod(line, line, line)[None]  # (1, count³, 3)


def test_relevance_masks_land_on_the_relevant_pixels() -> None:
    s = 32
    renderer = VirtualViewRenderer(s, ("top", "front", "right"))
    points = _grid_cloud()
    relevant = points[..., 1] > 0  # the +y half of the cube
    masks = relevance_masks(points, relevant, renderer)
    colours = torch.full_like(points, 0.5)
    occupied = occupied_pixels(
        renderer.render(points, colours, torch.ones(relevant.shape, dtype=torch.bool))
    )
    assert masks.shape == (1, 3, s, s)
    assert torch.all(masks[~occupied] == 0), "empty pixels are background"
    # top and front: image columns grow along +y (col = (y + 1)·S/2), so the right half.
    for view in (0, 1):
        mask, filled = masks[0, view], occupied[0, view]
        assert torch.all(mask[:, 18:][filled[:, 18:]] == 1)
        assert torch.all(mask[:, :14][filled[:, :14]] == 0)
        assert filled[:, 18:].any()
        assert filled[:, :14].any()
    # right: the viewer sits at −y, so the nearest point of every pixel is irrelevant.
    assert occupied[0, 2].any()
    assert torch.all(masks[0, 2] == 0)

    # Zoomed around y = 0.5 by 2: only y ∈ [0, 1] stays in the cube, all of it relevant.
    zoomed = relevance_masks(
        points, relevant, renderer, center=torch.tensor([[0.0, 0.5, 0.0]]), zoom=2.0
    )
    assert torch.all(zoomed[0, 2][zoomed[0, 2] > 0] == 1)
    assert zoomed[0, 2].sum() > 0, "the right view now sees the relevant half"


def test_attention_figure_is_written(tmp_path: Path, random_batch) -> None:
    config, model = _model()
    batch = random_batch(config, b=1)
    model.eval()
    with capture_attention(model) as capture:
        prediction = model.predict(batch)
    mass = capture.stages()[0][-1].token_attention()  # last inter-view block of stage 1
    views = model.renderer.render(batch.points, batch.colours, batch.valid)
    path = save_attention_figure(
        tmp_path / "figures" / "attention.png",
        views[0],
        prediction.heatmaps[0][0],
        mass[0],
        "tiny model, random weights",
        view_names=config.views,
    )
    data = path.read_bytes()
    assert data.startswith(b"\x89PNG")
    assert len(data) > 1000
    assert sorted(p.name for p in path.parent.iterdir()) == ["attention.png"]
