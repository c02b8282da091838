"""The virtual-view renderer: points land on the pixels the view table says, the z-buffer
keeps the nearest point, render agrees with project and with a brute-force loop, batching and
padding change nothing."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rvaf_model.geometry.renderer import (
    DEPTH,
    PIXEL_LOC,
    RGB,
    VIEWS,
    XYZ,
    ViewSpec,
    VirtualViewRenderer,
)

ALL_VIEWS = ("top", "front", "right", "left", "back")
S = 16


def _render_one(point: list[float], **kwargs: object) -> torch.Tensor:
    renderer = VirtualViewRenderer(S, ALL_VIEWS, point_radius_px=0)
    points = torch.tensor([[point]])
    colours = torch.tensor([[[0.1, 0.2, 0.3]]])
    return renderer.render(points, colours, torch.ones(1, 1, dtype=torch.bool), **kwargs)[0]


def _only_filled_pixel(image: torch.Tensor) -> tuple[int, int]:
    filled = (image[DEPTH] >= 0).nonzero().tolist()
    assert len(filled) == 1, filled
    return filled[0][0], filled[0][1]


# p = (0.31, −0.47, 0.22) at S = 16: pixel = floor((±c + 1)·8); depth = (±c + 1)/2.
# (row, col, depth) per view, worked out by hand from the table in the renderer's docstring.
STAGE_1 = {
    "top": (10, 4, 0.39),  # down +x, right +y, forward −z
    "front": (6, 4, 0.345),  # down −z, right +y, forward −x
    "right": (6, 10, 0.265),  # down −z, right +x, forward +y
    "left": (6, 5, 0.735),  # down −z, right −x, forward −y
    "back": (6, 11, 0.655),  # down −z, right −y, forward +x
}


def test_a_point_lands_on_the_expected_pixel_in_every_view() -> None:
    point = [0.31, -0.47, 0.22]
    images = _render_one(point)
    for v, name in enumerate(ALL_VIEWS):
        row, col, depth = STAGE_1[name]
        assert _only_filled_pixel(images[v]) == (row, col), name
        assert images[v, DEPTH, row, col].item() == pytest.approx(depth, abs=1e-6), name
        torch.testing.assert_close(images[v, XYZ, row, col], torch.tensor(point))
        torch.testing.assert_close(images[v, RGB, row, col], torch.tensor([0.1, 0.2, 0.3]))


def test_stage_two_moves_and_scales_the_cloud_and_renders_the_moved_xyz() -> None:
    # p' = (p − center)·4 = (0.04, 0.12, 0.08): floor((c' + 1)·8) = 8 for +c', 7 for −c'.
    center = torch.tensor([[0.3, -0.5, 0.2]])
    images = _render_one([0.31, -0.47, 0.22], center=center, zoom=4.0)
    expected = {"top": (8, 8, 0.46), "front": (7, 8, 0.48), "right": (7, 8, 0.56)}
    for v, name in enumerate(ALL_VIEWS[:3]):
        row, col, depth = expected[name]
        assert _only_filled_pixel(images[v]) == (row, col), name
        assert images[v, DEPTH, row, col].item() == pytest.approx(depth, abs=1e-5), name
        torch.testing.assert_close(images[v, XYZ, row, col], torch.tensor([0.04, 0.12, 0.08]))


def test_stage_two_drops_points_that_leave_the_cube() -> None:
    images = _render_one([0.9, 0.0, 0.0], center=torch.tensor([[0.3, 0.0, 0.0]]), zoom=4.0)
    assert (images[:, DEPTH] == -1).all()


@pytest.mark.parametrize("radius", [0, 1])
@pytest.mark.parametrize("name", ALL_VIEWS)
def test_the_nearer_of_two_points_on_one_pixel_wins(name: str, radius: int) -> None:
    forward = torch.tensor(VIEWS[name].forward, dtype=torch.float32)
    far = torch.tensor([0.11, -0.23, 0.37])
    near = far - 0.5 * forward  # same pixel, nearer the viewer
    renderer = VirtualViewRenderer(S, (name,), point_radius_px=radius)
    colours = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]])  # far red, near green
    valid = torch.ones(1, 2, dtype=torch.bool)
    for order in ([far, near], [near, far]):
        points = torch.stack(order)[None]
        cols = colours if order[0] is far else colours.flip(1)
        image = renderer.render(points, cols, valid)[0, 0]
        filled = image[DEPTH] >= 0
        assert filled.sum() == (1 if radius == 0 else 9)
        green = torch.tensor([[0.0], [1.0], [0.0]]).expand(3, int(filled.sum()))
        assert torch.equal(image[RGB][:, filled], green)


def test_empty_pixels_have_depth_minus_one_and_zero_content() -> None:
    images = _render_one([0.31, -0.47, 0.22])
    empty = images[:, DEPTH] < 0  # (v, h, w)
    assert empty.sum() == len(ALL_VIEWS) * (S * S - 1)
    assert (images[:, DEPTH][empty] == -1).all()
    for channel in (*range(3), *range(3, 6)):
        assert (images[:, channel][empty] == 0).all()
    loc = images[:, PIXEL_LOC]  # view index, row, col, each over [-1, 1]
    torch.testing.assert_close(loc[:, 0, 0, 0], torch.linspace(-1, 1, len(ALL_VIEWS)))
    torch.testing.assert_close(loc[0, 1, :, 0], torch.linspace(-1, 1, S))
    torch.testing.assert_close(loc[0, 2, 0, :], torch.linspace(-1, 1, S))


def _brute_force_xyz(points: np.ndarray, renderer: VirtualViewRenderer, zoom: float) -> np.ndarray:
    """(v, 3, h, w) xyz of a z-buffer written as a plain loop over points and splat offsets."""
    s, r = renderer.image_size, renderer.point_radius_px
    out = np.zeros((renderer.num_views, 3, s, s))
    for v, view in enumerate(renderer.views):
        axes = view.matrix()
        best = np.full((s, s), np.inf)
        for p in points * zoom:
            if np.abs(p).max() > 1:
                continue
            col, row = np.floor((axes[:2] @ p + 1) * s / 2).astype(int).clip(0, s - 1)
            depth = (axes[2] @ p + 1) / 2
            for dy in range(-r, r + 1):
                for dx in range(-r, r + 1):
                    y, x = row + dy, col + dx
                    if 0 <= y < s and 0 <= x < s and depth < best[y, x]:
                        best[y, x] = depth
                        out[v, :, y, x] = p
    return out


@pytest.mark.parametrize("radius", [0, 1])
def test_render_matches_project_and_a_brute_force_z_buffer(radius: int) -> None:
    torch.manual_seed(0)
    renderer = VirtualViewRenderer(24, ALL_VIEWS, point_radius_px=radius)
    points = torch.rand(1, 300, 3) * 2.4 - 1.2  # some fall outside the cube
    valid = torch.ones(1, 300, dtype=torch.bool)
    images = renderer.render(points, torch.rand(1, 300, 3), valid, zoom=1.1)[0]
    expected = _brute_force_xyz(points[0].double().numpy(), renderer, 1.1)
    np.testing.assert_allclose(images[:, XYZ].numpy(), expected, atol=1e-6)


def test_render_and_project_agree_for_random_points() -> None:
    torch.manual_seed(3)
    renderer = VirtualViewRenderer(32, ALL_VIEWS, point_radius_px=0)
    center, zoom = torch.tensor([[0.2, -0.1, 0.0]]), 2.0
    points = torch.rand(1, 400, 3) * 2 - 1
    images = renderer.render(
        points,
        torch.rand(1, 400, 3),
        torch.ones(1, 400, dtype=torch.bool),
        center=center,
        zoom=zoom,
    )[0]
    moved = (points[0] - center) * zoom
    inside = (moved.abs() <= 1).all(-1)
    assert 50 < inside.sum() < 400
    pixels = torch.floor(renderer.project(points, center=center, zoom=zoom)[0] + 0.5).long()
    depth = (moved @ renderer.axes[:, 2].T + 1) / 2  # (p, v)
    for v in range(len(ALL_VIEWS)):
        col, row = pixels[v, inside].T
        # Each point's pixel is drawn, by it or by a point at least as near...
        assert (images[v, DEPTH, row, col] >= 0).all()
        assert (images[v, DEPTH, row, col] <= depth[inside, v] + 1e-6).all()
        # ...and each drawn pixel holds a point that projects onto it.
        rows, cols = (images[v, DEPTH] >= 0).nonzero().T
        winners = images[v, XYZ, rows, cols].T  # (k, 3) moved coordinates
        own = torch.floor(renderer.project(winners[None])[0, v] + 0.5).long()
        assert torch.equal(own, torch.stack([cols, rows], -1))


def test_project_follows_the_view_table_with_pixel_centres_at_integers() -> None:
    renderer = VirtualViewRenderer(S, ("top", "front", "right"))
    corners = torch.tensor([[[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]]])
    uv = renderer.project(corners)[0]  # (v, 2 points, (col, row))
    half = -0.5  # the cube's edge is the image's edge, half a pixel outside the first centre
    assert uv[0].tolist() == [[half, half], [S + half, S + half]]  # top: col +y, row +x
    assert uv[1].tolist() == [[half, S + half], [S + half, half]]  # front: col +y, row −z
    assert uv[2].tolist() == [[half, S + half], [S + half, half]]  # right: col +x, row −z


def test_a_batch_renders_like_its_samples_alone_and_padding_never_renders() -> None:
    torch.manual_seed(1)
    renderer = VirtualViewRenderer(20)
    sizes = (50, 200, 120)
    points = torch.rand(3, 200, 3) * 2 - 1
    colours = torch.rand(3, 200, 3)
    valid = torch.arange(200)[None] < torch.tensor(sizes)[:, None]
    # Padding sits nearest every viewer; it must still never show.
    points[~valid] = torch.tensor([-0.99, 0.0, 0.99])
    center = torch.tensor([[0.1, 0.0, 0.0], [0.0, -0.2, 0.1], [0.0, 0.0, 0.0]])
    batch = renderer.render(points, colours, valid, center=center, zoom=2.0)
    for i, n in enumerate(sizes):
        alone = renderer.render(
            points[i : i + 1, :n],
            colours[i : i + 1, :n],
            torch.ones(1, n, dtype=torch.bool),
            center=center[i : i + 1],
            zoom=2.0,
        )
        assert torch.equal(batch[i], alone[0]), i


@pytest.mark.parametrize("views", [("top", "front"), ALL_VIEWS[:4], ALL_VIEWS])
def test_two_to_five_views_give_ten_channels_each(views: tuple[str, ...]) -> None:
    renderer = VirtualViewRenderer(8, views)
    empty = torch.zeros(2, 0, 3)
    images = renderer.render(empty, empty, torch.zeros(2, 0, dtype=torch.bool))
    assert images.shape == (2, len(views), 10, 8, 8)
    assert images.dtype == torch.float32
    assert (images[:, :, DEPTH] == -1).all()


def test_bad_views_and_inputs_raise() -> None:
    with pytest.raises(ValueError, match="unknown view"):
        VirtualViewRenderer(8, ("top", "bottom"))
    with pytest.raises(ValueError, match="distinct"):
        VirtualViewRenderer(8, ("top", "top"))
    with pytest.raises(ValueError, match="cube axis"):
        ViewSpec("tilted", (0.6, 0.8, 0), (0.8, -0.6, 0), (0, 0, -1))
    with pytest.raises(ValueError, match="right-handed"):
        ViewSpec("mirror", (0, 1, 0), (1, 0, 0), (0, 0, 1))
    renderer = VirtualViewRenderer(8)
    points = torch.zeros(1, 4, 3)
    with pytest.raises(ValueError, match="valid"):
        renderer.render(points, points, torch.ones(1, 4))
    with pytest.raises(ValueError, match="zoom"):
        renderer.render(points, points, torch.ones(1, 4, dtype=torch.bool), zoom=0.0)


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_renders_what_the_cpu_renders() -> None:
    torch.manual_seed(2)
    renderer = VirtualViewRenderer(32)
    points, colours = torch.rand(2, 5000, 3) * 2 - 1, torch.rand(2, 5000, 3)
    valid = torch.rand(2, 5000) > 0.1
    center = torch.rand(2, 3) * 0.2
    cpu = renderer.render(points, colours, valid, center=center, zoom=4.0)
    gpu = renderer.to("cuda").render(
        points.cuda(), colours.cuda(), valid.cuda(), center=center.cuda(), zoom=4.0
    )
    assert torch.equal(cpu, gpu.cpu())
