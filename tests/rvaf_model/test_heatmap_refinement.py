"""The lattice search after the grid's best point (``grid_refinement``): it finds heatmap peaks
between grid points, never scores worse than the grid point, and is off by default."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

from rvaf_model.checkpoint.directory import save_checkpoint
from rvaf_model.config import RVAFConfig, quickstart, suite, tiny
from rvaf_model.geometry.renderer import VirtualViewRenderer
from rvaf_model.network.heatmap_point import (
    cube_grid,
    heatmap_scores,
    local_lattice,
    refine_on_lattice,
)
from rvaf_model.network.model import RVAFModel
from rvaf_model.network.targets import gaussian_heatmaps

TEXT_DIM = 24  # the random_batch fixture's text width
MINILM_DIM = 384  # the shipped text encoder's width, for a checkpoint that loads as a policy
VIEWS = ("top", "front", "right")


def _peaked_logits(renderer: VirtualViewRenderer, point: torch.Tensor, size: int) -> torch.Tensor:
    """Every view's log-probability of a Gaussian around ``point``'s (1, 3) pixels."""
    pixels = renderer.project(point[:, None])[:, :, 0]  # (1, v, 2)
    return torch.log(gaussian_heatmaps(pixels, size, 1.5) + 1e-9)


def test_the_lattice_spans_one_cell_each_way_and_holds_the_grid_point() -> None:
    offsets = local_lattice(0.25, 4)
    assert offsets.shape == (9**3, 3)
    assert torch.isclose(offsets.abs().max(), torch.tensor(0.25))
    assert (offsets.abs().sum(dim=1) == 0).sum() == 1
    steps = torch.unique(offsets[:, 0])
    assert torch.allclose(steps[1:] - steps[:-1], torch.full((8,), 0.0625))


@pytest.mark.parametrize("point", [(0.31, -0.42, 0.1), (-0.07, 0.55, -0.6), (0.2, 0.2, 0.2)])
def test_refining_finds_a_peak_between_grid_points(point: tuple[float, float, float]) -> None:
    size, resolution, subdivisions = 64, 8, 4
    renderer = VirtualViewRenderer(size, VIEWS)
    target = torch.tensor([point])
    logits = _peaked_logits(renderer, target, size)
    grid = cube_grid(resolution)
    scores = heatmap_scores(logits, renderer.project(grid[None]), size)
    coarse = grid[scores.argmax(dim=1)]
    refined = refine_on_lattice(
        logits, coarse, renderer.project, size, 2.0 / resolution, subdivisions
    )
    lattice_step = 2.0 / resolution / subdivisions
    assert torch.all((refined - target).abs() <= lattice_step)  # to the lattice's step
    assert torch.linalg.norm(refined - target) < torch.linalg.norm(coarse - target)
    # The exhaustive answer over the same candidates, computed one by one: the same point.
    candidates = coarse + local_lattice(2.0 / resolution, subdivisions)
    each = torch.stack(
        [heatmap_scores(logits, renderer.project(c[None, None]), size)[0, 0] for c in candidates]
    )
    assert torch.equal(refined[0], candidates[each.argmax()])


def test_the_refined_point_never_scores_below_the_grid_point() -> None:
    torch.manual_seed(0)
    size = 32
    renderer = VirtualViewRenderer(size, VIEWS)
    logits = torch.randn(4, len(VIEWS), size, size) * 3  # no single peak
    grid = cube_grid(12)
    scores = heatmap_scores(logits, renderer.project(grid[None]).expand(4, -1, -1, -1), size)
    coarse = grid[scores.argmax(dim=1)]
    refined = refine_on_lattice(logits, coarse, renderer.project, size, 2.0 / 12, 3)
    before = scores.max(dim=1).values
    after = heatmap_scores(logits, renderer.project(refined[:, None]), size)[:, 0]
    assert torch.all(after >= before - 1e-7)


def test_refinement_is_off_by_default_on_in_the_suite_preset_and_validated() -> None:
    assert RVAFConfig().grid_refinement == 1
    assert quickstart().grid_refinement == 1  # Meta-World's validation: no gain (results.md)
    assert suite().grid_refinement == 4  # the suite's validation: 63.8 -> 69.3 % (results.md)
    with pytest.raises(ValueError, match="grid_refinement"):
        dataclasses.replace(tiny(), grid_refinement=0)


def _predictions_with(random_batch, **decoding: int):
    """The tiny model's predictions with its default decoding and with ``decoding``, from the
    same weights on the same batch."""
    config = tiny()
    torch.manual_seed(0)
    plain = RVAFModel(config, TEXT_DIM).eval()
    changed = RVAFModel(dataclasses.replace(config, **decoding), TEXT_DIM).eval()
    changed.load_state_dict(plain.state_dict())
    batch = random_batch(config)
    return config, plain.predict(batch), changed.predict(batch)


def test_the_model_moves_its_point_by_at_most_one_cell_per_stage(random_batch) -> None:
    config, a, b = _predictions_with(random_batch, grid_refinement=4)
    cell = 2.0 / config.grid_resolution
    # Stage 1 moves by ≤ 1 grid cell; stage 2 stays in its zoomed cube around stage 1's point
    # (its refinement may reach one cell of the zoomed grid beyond the outermost grid point).
    assert torch.all((a.stage_points[0] - b.stage_points[0]).abs() <= cell + 1e-6)
    reach = (1.0 - cell / 2 + cell) / config.zoom
    assert torch.all((b.position - b.stage_points[0]).abs() <= reach + 1e-6)
    assert not torch.equal(a.position, b.position)  # the lattice did move the answer


def test_a_second_stage_two_pass_runs_around_the_first_passs_point(random_batch) -> None:
    config, a, b = _predictions_with(random_batch, stage2_passes=2)
    assert len(a.stage_points) == 2
    assert len(b.stage_points) == 3
    # The first two stages are the same computation; the extra pass stays within its zoomed
    # cube around the point it started from.
    assert torch.equal(a.stage_points[1], b.stage_points[1])
    assert torch.equal(b.position, b.stage_points[2])
    assert torch.all((b.stage_points[2] - b.stage_points[1]).abs() <= 1.0 / config.zoom + 1e-6)
    with pytest.raises(ValueError, match="stage2_passes"):
        dataclasses.replace(config, stage2_passes=0)


def test_a_checkpoint_loads_with_other_decoding_and_the_same_weights(tmp_path: Path) -> None:
    from rvaf_model.policy import RVAFPolicy

    config = tiny()
    save_checkpoint(tmp_path / "ckpt", config, RVAFModel(config, MINILM_DIM))
    plain = RVAFPolicy.from_checkpoint(tmp_path / "ckpt")
    tuned = RVAFPolicy.from_checkpoint(tmp_path / "ckpt", grid_refinement=3, stage2_passes=2)
    assert (plain.config.grid_refinement, plain.config.stage2_passes) == (1, 1)
    assert (tuned.config.grid_refinement, tuned.config.stage2_passes) == (3, 2)
    assert dataclasses.replace(tuned.config, grid_refinement=1, stage2_passes=1) == plain.config
    for name, tensor in plain.model.state_dict().items():
        assert torch.equal(tensor, tuned.model.state_dict()[name])
    with pytest.raises(ValueError, match="grid_refinement"):
        RVAFPolicy.from_checkpoint(tmp_path / "ckpt", grid_refinement=0)
