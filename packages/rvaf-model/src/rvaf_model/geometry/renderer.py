"""Orthographic virtual views of a point cloud in the cube [-1, 1]³, in plain PyTorch.

RVT-2 (NVlabs/RVT, ``rvt/mvt/renderer.py``; reference notes §3) re-renders the fused cloud from
three axis-aligned orthographic cameras (top, front, right) with PyTorch3D's point rasteriser.
This module does the same job with a z-buffer built from one ``scatter_reduce(amin)``: batched,
on CPU and CUDA, not differentiable (RVT-2 does not back-propagate through it either).

A view is three signed cube axes (``ViewSpec``): ``right`` (image columns grow along it),
``down`` (rows grow along it) and ``forward`` (the viewing direction: the point nearest the
viewer has the smallest p·forward), right-handed like OpenCV's camera (right × down = forward).
The named views, seen from the robot at −x looking along +x with z up:

| name  | viewer at | forward | right | down |
|-------|-----------|---------|-------|------|
| top   | +z        | −z      | +y    | +x   |
| front | +x        | −x      | +y    | −z   |
| right | −y        | +y      | +x    | −z   |
| left  | +y        | −y      | −x    | −z   |
| back  | −x        | +x      | −y    | −z   |

``top`` and ``front`` share their columns (+y to the right): a point's column is the same in
both. "right" is the robot's right-hand side (−y) when it faces +x.

Pixels: the cube's face [-1, 1]² covers the S×S image exactly; pixel centres sit at integer
coordinates, so a coordinate c ∈ [-1, 1] maps to (c + 1)·S/2 − 0.5 and a point renders at
``round(project(point))``, clamped to [0, S − 1]; a point exactly on a border between two
pixels may go to either.

Channels of ``render`` (RVT-2's 10): 0-2 RGB in [0, 1]; 3-5 xyz; 6 depth (p·forward + 1)/2 in
[0, 1], 0 nearest the viewer; 7-9 pixel location: view index, row, column, each spread
linearly over [-1, 1]. Empty pixels: depth −1, RGB and xyz 0; the location channels are
always set.

Stage 2 (coarse-to-fine): the points are moved to p' = (p − center)·zoom before projection and
those outside [-1, 1]³ are dropped. The xyz channels hold p', the coordinates of the cloud that
was rendered, as RVT-2 does: at every stage they lie in [-1, 1] and agree with the image's own
frame (pixel ↔ xyz without knowing center and zoom). The original is p = p'/zoom + center.

Splatting: with ``point_radius_px = r`` every point also covers the (2r + 1)² pixels around
its own, competing in the z-buffer with its depth (RVT-2 renders points with a radius too).
Done exactly as a min-filter of the per-pixel z-buffer keys, so it costs image-sized work, not
(2r + 1)² times the points. r = 1 is the default: on a sparse cloud (e.g. a 128×128 camera
seen at 224 px) r = 0 leaves a grid of holes through which the background shows.

Axis legend: b batch, v views, n points, c channels, h/w pixel rows/columns (h = w = S).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from einops import rearrange, repeat
from torch import nn

NUM_CHANNELS = 10  # RGB (3) + xyz (3) + depth (1) + pixel location (3), RVT-2's layout
RGB, XYZ, DEPTH, PIXEL_LOC = slice(0, 3), slice(3, 6), 6, slice(7, 10)
EMPTY_DEPTH = -1.0  # RVT-2's value for pixels that no point reaches

# A z-buffer key is (quantised depth << _INDEX_BITS) | flat point index: < 2^57, fits int64.
_SENTINEL = torch.iinfo(torch.int64).max  # z-buffer key of an empty pixel
_INDEX_BITS = 32  # low bits: the point's index into the flattened (b n) batch
_INDEX_MASK = (1 << _INDEX_BITS) - 1
_DEPTH_BITS = 24  # depth resolution 2⁻²⁴ of the cube: finer than float32 at depth near 1


@dataclass(frozen=True)
class ViewSpec:
    """One orthographic view: axis-aligned, right-handed axes in cube coordinates.

    Each axis must be ± a cube axis (a signed permutation): then the cube's face fills the image
    exactly and the renderer projects by picking coordinates. A tilted view would need a larger
    image extent and a general projection, which RVT-2's views never use.
    """

    name: str
    right: tuple[float, float, float]  # image columns grow along this axis
    down: tuple[float, float, float]  # image rows grow along this axis
    forward: tuple[float, float, float]  # viewing direction; nearest point: smallest p·forward

    def __post_init__(self) -> None:
        axes = self.matrix()
        signed_permutation = (
            axes.shape == (3, 3)
            and np.all(np.isin(axes, (-1.0, 0.0, 1.0)))
            and np.all(np.abs(axes).sum(0) == 1)
            and np.all(np.abs(axes).sum(1) == 1)
        )
        if not signed_permutation:
            raise ValueError(
                f"view {self.name!r}: each axis must be ± a cube axis, got {axes.tolist()}"
            )
        if not np.array_equal(np.cross(axes[0], axes[1]), axes[2]):
            raise ValueError(
                f"view {self.name!r}: axes must be right-handed (right × down = forward), "
                f"got {axes.tolist()}"
            )

    def matrix(self) -> np.ndarray:
        """(3, 3) float64 with rows right, down, forward: cube point → (col, row, depth) axes."""
        return np.array([self.right, self.down, self.forward], dtype=np.float64)

    def axis_signs(self) -> tuple[tuple[int, int], ...]:
        """(cube axis, ±1) of right, down and forward."""
        rows = self.matrix()
        return tuple(
            (int(np.argmax(np.abs(r))), int(np.sign(r[np.argmax(np.abs(r))]))) for r in rows
        )


VIEWS: dict[str, ViewSpec] = {
    view.name: view
    for view in (
        ViewSpec("top", right=(0, 1, 0), down=(1, 0, 0), forward=(0, 0, -1)),
        ViewSpec("front", right=(0, 1, 0), down=(0, 0, -1), forward=(-1, 0, 0)),
        ViewSpec("right", right=(1, 0, 0), down=(0, 0, -1), forward=(0, 1, 0)),
        ViewSpec("left", right=(-1, 0, 0), down=(0, 0, -1), forward=(0, -1, 0)),
        ViewSpec("back", right=(0, -1, 0), down=(0, 0, -1), forward=(1, 0, 0)),
    )
}
DEFAULT_VIEWS = ("top", "front", "right")  # RVT-2's three


class VirtualViewRenderer(nn.Module):
    """Render (B, N) point clouds in cube coordinates into (B, V, 10, S, S) virtual images.

    A module only so that its constant tensors follow ``.to(device)`` with the network; it has
    no parameters and nothing in its state dict.
    """

    def __init__(
        self,
        image_size: int,
        views: tuple[str | ViewSpec, ...] = DEFAULT_VIEWS,
        point_radius_px: int = 1,
    ) -> None:
        super().__init__()
        if isinstance(image_size, bool) or not isinstance(image_size, int) or image_size < 1:
            raise ValueError(f"image_size must be a positive int, got {image_size!r}")
        if point_radius_px not in (0, 1, 2):
            raise ValueError(f"point_radius_px must be 0, 1 or 2, got {point_radius_px!r}")
        specs = tuple(_view(v) for v in views)
        names = [s.name for s in specs]
        if not specs or len(set(names)) != len(names):
            raise ValueError(f"views must be one or more distinct views, got {names}")
        self.image_size = image_size
        self.point_radius_px = point_radius_px
        self.views = specs
        self._axis_signs = tuple(spec.axis_signs() for spec in specs)
        axes = torch.tensor(np.stack([s.matrix() for s in specs]), dtype=torch.float32)
        self.register_buffer("axes", axes, persistent=False)  # (v, 3, 3) rows right/down/fwd
        self.register_buffer("pixel_loc", _pixel_locations(len(specs), image_size), False)

    @property
    def num_views(self) -> int:
        return len(self.views)

    def forward(self, *args: torch.Tensor, **kwargs: object) -> torch.Tensor:
        return self.render(*args, **kwargs)  # type: ignore[arg-type]

    def project(
        self, points: torch.Tensor, *, center: torch.Tensor | None = None, zoom: float = 1.0
    ) -> torch.Tensor:
        """(B, P, 3) cube points → (B, V, P, 2) float pixel coordinates (col, row) of the stage
        given by ``center`` and ``zoom``; ``render`` draws a point at floor(· + 0.5)."""
        moved = _to_stage(points.float(), center, zoom)  # (b, p, 3)
        uvd = torch.einsum("bpk,vjk->bvpj", moved, self.axes.to(points.device))  # (b v p 3)
        return (uvd[..., :2] + 1.0) * (self.image_size / 2.0) - 0.5  # (b, v, p, 2)

    @torch.no_grad()
    def render(
        self,
        points: torch.Tensor,
        colours: torch.Tensor,
        valid: torch.Tensor,
        *,
        center: torch.Tensor | None = None,
        zoom: float = 1.0,
    ) -> torch.Tensor:
        """Points (B, N, 3) in cube coordinates, colours (B, N, 3) in [0, 1], valid (B, N) bool
        (False = padding, never drawn) → images (B, V, 10, S, S) float32 (channels above)."""
        _check_inputs(points, colours, valid, center, zoom)
        b, n, _ = points.shape
        v, s, device = self.num_views, self.image_size, points.device
        images = torch.zeros(b, v, NUM_CHANNELS, s, s, device=device)
        images[:, :, DEPTH] = EMPTY_DEPTH
        images[:, :, PIXEL_LOC] = self.pixel_loc.to(device)
        if n == 0:
            return images

        moved = _to_stage(points.float(), center, zoom).reshape(b * n, 3)  # (b n, 3)
        keep = valid.reshape(b * n) & (moved.abs() <= 1.0).all(-1)  # (b n,)
        chosen = keep.nonzero().squeeze(1)  # (k,) flat index into (b n): padding leaves here
        # index_select, not moved[chosen]: the same rows, several times faster on a CPU.
        zbuffer = self._zbuffer(moved.index_select(0, chosen), chosen, n, b)  # (v b, h, w)
        zbuffer = _min_filter(zbuffer, self.point_radius_px)

        filled = zbuffer != _SENTINEL  # (v b, h, w)
        winner = torch.where(filled, zbuffer & _INDEX_MASK, 0).flatten()  # (v b h w,)
        # RGB and xyz of every pixel's winner in one gather, zero where no point landed.
        source = torch.cat([colours.reshape(b * n, 3).float(), moved], dim=1)  # (b n, 6)
        gathered = source.index_select(0, winner).mul_(filled.reshape(-1, 1))  # (v b h w, 6)
        images[:, :, : XYZ.stop] = rearrange(
            gathered, "(v b h w) c -> b v c h w", b=b, v=v, h=s
        )  # channels 0-2 RGB, 3-5 xyz
        # Depth (p·forward + 1)/2 from the winner's own coordinate: the views are axis-aligned,
        # so p·forward is one signed coordinate of p.
        xyz = images[:, :, XYZ]  # (b, v, 3, h, w)
        for index, (_, _, (axis, sign)) in enumerate(self._axis_signs):
            depth = (xyz[:, index, axis] * float(sign) + 1.0) * 0.5  # (b, h, w)
            empty = ~filled[index * b : (index + 1) * b]
            images[:, index, DEPTH] = depth.masked_fill_(empty, EMPTY_DEPTH)
        return images

    def _zbuffer(
        self, points: torch.Tensor, flat_index: torch.Tensor, n: int, b: int
    ) -> torch.Tensor:
        """Per-pixel key of the nearest point: (v b, h, w) int64, ``_SENTINEL`` where empty.

        A key is the point's quantised depth above its flat index into (b n): the nearest
        point wins, and on equal depth (to 2⁻²⁴ of the cube) the lowest index, so the result
        does not depend on the order in which the scatter visits the points.

        Every step is a pass over the k points, so the code shares what it can between views:
        the views are axis-aligned, so projecting is picking a coordinate (mirrored for a
        negative axis), and each (axis, sign) is quantised once. In the buffer a view's B images
        are stacked, so a sample's offset folds into its row term.
        """
        v, s = self.num_views, self.image_size
        shifted = (points.T + 1.0).contiguous()  # (3, k) in [0, 2]
        grid = (shifted * (s / 2.0)).to(torch.int64).clamp_max_(s - 1)  # (3, k) floor: p+1 ≥ 0
        sample_offset = flat_index // n * (s * s)  # (k,)
        cols: dict[tuple[int, int], torch.Tensor] = {}
        rows: dict[tuple[int, int], torch.Tensor] = {}
        keys: dict[tuple[int, int], torch.Tensor] = {}
        zbuffer = torch.full((v * b * s * s,), _SENTINEL, dtype=torch.int64, device=points.device)
        for i, (right, down, forward) in enumerate(self._axis_signs):
            if right not in cols:
                cols[right] = _along(grid, right, s - 1)  # (k,)
            if down not in rows:
                rows[down] = _along(grid, down, s - 1).mul_(s).add_(sample_offset)  # (k,)
            if forward not in keys:
                axis, sign = forward
                near = (shifted[axis] * float(2 ** (_DEPTH_BITS - 1))).to(torch.int64)
                if sign < 0:
                    near = torch.sub(2**_DEPTH_BITS, near)  # small = near the viewer
                keys[forward] = near.bitwise_left_shift_(_INDEX_BITS).bitwise_or_(flat_index)
            pixel = torch.add(rows[down], cols[right]).add_(i * b * s * s)  # (k,) into (v b h w)
            zbuffer.scatter_reduce_(0, pixel, keys[forward], reduce="amin")
        return zbuffer.view(v * b, s, s)


def _along(values: torch.Tensor, axis_sign: tuple[int, int], top: int) -> torch.Tensor:
    """Row ``axis`` of ``values`` (3, k) as a new tensor, mirrored (top − value) for a negative
    axis."""
    axis, sign = axis_sign
    return values[axis].clone() if sign > 0 else torch.sub(top, values[axis])


def _view(view: str | ViewSpec) -> ViewSpec:
    if isinstance(view, ViewSpec):
        return view
    if view not in VIEWS:
        raise ValueError(f"unknown view {view!r}; known views: {sorted(VIEWS)}")
    return VIEWS[view]


def _pixel_locations(num_views: int, size: int) -> torch.Tensor:
    """(v, 3, h, w): view index, row and column, each spread linearly over [-1, 1]."""
    view = torch.linspace(-1.0, 1.0, num_views) if num_views > 1 else torch.zeros(1)
    line = torch.linspace(-1.0, 1.0, size) if size > 1 else torch.zeros(1)
    return torch.stack(
        [
            repeat(view, "v -> v h w", h=size, w=size),
            repeat(line, "h -> v h w", v=num_views, w=size),
            repeat(line, "w -> v h w", v=num_views, h=size),
        ],
        dim=1,
    )


def _to_stage(points: torch.Tensor, center: torch.Tensor | None, zoom: float) -> torch.Tensor:
    """p' = (p − center)·zoom, RVT-2's stage-2 transform (identity at stage 1)."""
    if center is not None:
        points = points - center.to(points)[:, None, :]  # (b, n, 3)
    return points * zoom if zoom != 1.0 else points


def _min_filter(zbuffer: torch.Tensor, radius: int) -> torch.Tensor:
    """Min of the keys over each pixel's (2r + 1)² neighbourhood: splatting every point to a
    square of radius r, exactly, since a pixel's key is already the min over its points."""
    if radius == 0:
        return zbuffer
    n, h, w = zbuffer.shape
    padded = torch.full(
        (n, h + 2 * radius, w + 2 * radius), _SENTINEL, dtype=zbuffer.dtype, device=zbuffer.device
    )
    padded[:, radius : radius + h, radius : radius + w] = zbuffer
    out = zbuffer.clone()
    for dy in range(2 * radius + 1):
        for dx in range(2 * radius + 1):
            torch.minimum(out, padded[:, dy : dy + h, dx : dx + w], out=out)
    return out


def _check_inputs(
    points: torch.Tensor,
    colours: torch.Tensor,
    valid: torch.Tensor,
    center: torch.Tensor | None,
    zoom: float,
) -> None:
    if points.ndim != 3 or points.shape[-1] != 3:
        raise ValueError(f"points must be (B, N, 3), got {tuple(points.shape)}")
    if colours.shape != points.shape:
        raise ValueError(f"colours must be {tuple(points.shape)}, got {tuple(colours.shape)}")
    if valid.shape != points.shape[:2] or valid.dtype != torch.bool:
        raise ValueError(
            f"valid must be {tuple(points.shape[:2])} bool, got {tuple(valid.shape)} {valid.dtype}"
        )
    if points.shape[0] * points.shape[1] > _INDEX_MASK:
        raise ValueError(
            f"at most 2**{_INDEX_BITS} points per batch, got {points.shape[0] * points.shape[1]}"
        )
    if center is not None and tuple(center.shape) != (points.shape[0], 3):
        raise ValueError(f"center must be ({points.shape[0]}, 3), got {tuple(center.shape)}")
    if not (np.isfinite(zoom) and zoom > 0):
        raise ValueError(f"zoom must be a finite positive number, got {zoom!r}")
