"""Where RVAF's attention goes: captured maps, attention mass per image token, TRR/TIR, figures.

The paper's Fig. 1(c) and Fig. 7 compare how much attention lands on task-relevant regions
(TRR) and on task-irrelevant regions (TIR), and their ratio (reference notes §1: AmpAttention
+93.4 % TRR, −40.6 % TIR, ratio +226 % over standard attention). The paper does not define the
measurement; this module fixes one and documents every choice:

* ``capture_attention(model)`` records, for every AmpAttention layer of every stage, the maps
  of its forward calls, averaged over heads.
* ``token_attention`` turns one block's maps into the attention mass each image token receives
  (b, v, h, w), summing to 1 per sample.
* ``relevance_masks`` renders a per-pixel relevance mask from per-point labels with the model's
  own renderer; ``trr_tir`` pools it to tokens and splits the attention mass.
* ``save_attention_figure`` draws views, predicted heatmaps and attention side by side.

Differential maps P(2h) − λ·P(2h+1) can be negative: wherever maps are aggregated into an
"attention mass" this module uses their absolute values (a strongly negative weight is still
attention paid to that key), and says so at each function.

Axes: b batch, v views, H heads (pairs), n queries, m keys, t text tokens, h/w tokens per side,
S view size in pixels, p points.
"""

from __future__ import annotations

import inspect
import io
import logging
import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from einops import rearrange, reduce

from ampattention import AmpAttention
from rvaf_core.atomic_files import write_bytes_atomic
from rvaf_model.geometry.renderer import DEPTH, EMPTY_DEPTH, RGB, VirtualViewRenderer
from rvaf_model.network.model import RVAFModel

logger = logging.getLogger(__name__)

StackKind = Literal["intra", "inter"]


@dataclass(frozen=True)
class BlockAttention:
    """The head-averaged attention maps of one forward call of one block.

    Layout of the sequence (``StageNetwork``): intra-view blocks see each view on its own, so
    the batch axis is (b v); inter-view blocks see all views at once, batch b and the image
    tokens of all views in order (v h w). ``text_tokens`` leading tokens are text: t for the
    intra-view blocks of the paper's order, 0 for its inter-view blocks (RVT-2's order, the
    ablation, puts the text in the inter-view blocks instead).
    """

    stage: int  # 0-based coarse-to-fine stage
    kind: StackKind  # which stack of the stage the block belongs to
    block: int  # 0-based index of the block inside its stack
    maps: torch.Tensor  # (b·v or b, n, m) float32: head mean of the signed maps
    mass: torch.Tensor  # same shape: head mean of |maps| (= maps for standard attention)
    text_tokens: int  # leading text tokens among the n queries and m keys
    views: int  # v

    def token_attention(self) -> torch.Tensor:
        """(b, v, h, w) attention mass per image token; see :func:`token_attention`."""
        return token_attention(
            self.mass, views=self.views, kind=self.kind, text_tokens=self.text_tokens
        )


@dataclass
class AttentionCapture:
    """What :func:`capture_attention` recorded: every call, in call order."""

    records: list[BlockAttention] = field(default_factory=list)

    def stages(self) -> list[list[BlockAttention]]:
        """Per stage, the latest call of each block: intra-view blocks, then inter-view."""
        latest: dict[tuple[int, int, int], BlockAttention] = {}
        for record in self.records:
            order = 0 if record.kind == "intra" else 1
            latest[(record.stage, order, record.block)] = record
        result: list[list[BlockAttention]] = []
        for key in sorted(latest):
            while len(result) <= key[0]:
                result.append([])
            result[key[0]].append(latest[key])
        return result

    def clear(self) -> None:
        self.records.clear()


@contextmanager
def capture_attention(model: RVAFModel) -> Iterator[AttentionCapture]:
    """Record the attention maps of every AmpAttention layer in ``model.stages`` while active.

    A forward hook on each layer runs ``AmpAttention.attend(..., need_weights=True)`` a second
    time on the same inputs, under ``no_grad`` and without dropout, and keeps its maps. The
    layer's own output is the one its normal (fused) path computed, so the model's outputs are
    unchanged bit for bit; the second pass would otherwise overwrite the layer's CMRR term,
    which the hook restores. The price is one extra attention computation per layer.

    Maps are averaged over heads: ``maps`` keeps the sign of the differential maps,
    ``mass`` averages their absolute values (for ``variant="standard"`` the softmax maps are
    non-negative and both are the same). Shapes: intra-view blocks (b·v, t+n, t+n) with the
    first t tokens text; inter-view blocks (b, v·n, v·n) over image tokens.
    """
    config = model.config
    views, side = len(config.views), config.tokens_per_side
    capture = AttentionCapture()
    handles = []
    for stage_index, stage in enumerate(model.stages):
        for kind, stack in (("intra", stage.intra), ("inter", stage.inter)):
            image_tokens = side * side if kind == "intra" else views * side * side
            for block_index, block in enumerate(stack.blocks):
                hook = _recording_hook(capture, stage_index, kind, block_index, image_tokens, views)
                handles.append(block.attn.register_forward_hook(hook, with_kwargs=True))
    try:
        yield capture
    finally:
        for handle in handles:
            handle.remove()


def _recording_hook(
    capture: AttentionCapture,
    stage: int,
    kind: StackKind,
    block: int,
    image_tokens: int,
    views: int,
):
    def hook(module: AmpAttention, args: tuple, kwargs: dict, output: torch.Tensor) -> None:
        bound = inspect.signature(module.forward).bind(*args, **kwargs)
        bound.apply_defaults()
        x, context = bound.arguments["x"], bound.arguments["context"]
        source = x if context is None else context
        saved_cmrr, was_training = module.last_cmrr, module.training
        module.training = False  # no dropout on the maps, and no random numbers drawn
        try:
            with torch.no_grad():
                _, weights = module.attend(
                    x,
                    source,
                    source,
                    key_padding_mask=bound.arguments["key_padding_mask"],
                    attn_mask=bound.arguments["attn_mask"],
                    is_causal=bound.arguments["is_causal"],
                    need_weights=True,
                    self_attention=context is None,
                )
        finally:
            module.training = was_training
            module.last_cmrr = saved_cmrr
        weights = weights.float()  # (b', H or 2H, n, m)
        maps = weights.mean(dim=1)  # (b', n, m)
        mass = maps if module.variant == "standard" else weights.abs().mean(dim=1)
        capture.records.append(
            BlockAttention(
                stage=stage,
                kind=kind,
                block=block,
                maps=maps,
                mass=mass,
                text_tokens=weights.shape[-1] - image_tokens,
                views=views,
            )
        )

    return hook


def token_attention(
    maps: torch.Tensor, *, views: int, kind: StackKind, text_tokens: int = 0
) -> torch.Tensor:
    """Attention mass each image token receives, (b, v, h, w), summing to 1 per sample.

    ``maps``: one block's head-averaged maps, (b·v, t+n, t+n) for ``kind="intra"`` or
    (b, t+v·n, t+v·n) for ``kind="inter"``. Absolute values are taken (differential maps can be
    negative; pass ``BlockAttention.mass``, the head mean of absolute values, to avoid heads of
    opposite sign cancelling). Text keys are dropped and the mass is averaged over the image
    queries only (text queries are not image attention); then normalised over all v·h·w tokens
    of a sample, so that intra-view maps, computed per view, still compare views.
    """
    if maps.ndim != 3 or maps.shape[1] != maps.shape[2]:
        raise ValueError(f"maps must be (batch, tokens, tokens), got {tuple(maps.shape)}")
    image = maps.abs()[:, text_tokens:, text_tokens:]  # (b', n', n') image queries and keys
    received = image.mean(dim=1)  # (b', n') averaged over queries
    if kind == "intra":
        if received.shape[0] % views:
            raise ValueError(f"intra-view maps need b·v rows; {received.shape[0]} % {views}")
        per_view = rearrange(received, "(b v) n -> b v n", v=views)
    elif kind == "inter":
        if received.shape[1] % views:
            raise ValueError(f"inter-view maps need v·n image keys; {received.shape[1]} % {views}")
        per_view = rearrange(received, "b (v n) -> b v n", v=views)
    else:
        raise ValueError(f"kind must be 'intra' or 'inter', got {kind!r}")
    side = math.isqrt(per_view.shape[-1])
    if side * side != per_view.shape[-1]:
        raise ValueError(f"{per_view.shape[-1]} tokens per view is not a square grid")
    total = per_view.sum(dim=(1, 2), keepdim=True).clamp_min(torch.finfo(per_view.dtype).tiny)
    return rearrange(per_view / total, "b v (h w) -> b v h w", h=side)


def relevance_masks(
    points: torch.Tensor,
    point_is_relevant: torch.Tensor,
    renderer: VirtualViewRenderer,
    *,
    valid: torch.Tensor | None = None,
    center: torch.Tensor | None = None,
    zoom: float = 1.0,
) -> torch.Tensor:
    """Per-pixel relevance (b, v, S, S) float: 1 where the visible point is relevant, else 0.

    ``points`` (b, p, 3) cube coordinates, ``point_is_relevant`` (b, p) bool. The cloud is drawn
    by ``renderer.render`` with the relevance as its colour, so the z-buffer picks the same
    winning point per pixel as the model's own rendering of that cloud (same ``valid``,
    ``center``, ``zoom``). Empty pixels are 0, irrelevant background; to tell them from
    irrelevant points pass :func:`occupied_pixels` of the model's rendering to :func:`trr_tir`.
    """
    if point_is_relevant.shape != points.shape[:2]:
        raise ValueError(
            f"point_is_relevant must be {tuple(points.shape[:2])}, "
            f"got {tuple(point_is_relevant.shape)}"
        )
    if valid is None:
        valid = torch.ones(points.shape[:2], dtype=torch.bool, device=points.device)
    colours = point_is_relevant.float()[..., None].expand(*points.shape)  # (b, p, 3)
    images = renderer.render(points, colours, valid, center=center, zoom=zoom)
    return images[:, :, RGB.start]  # (b, v, S, S): red channel = the winner's relevance


def occupied_pixels(images: torch.Tensor) -> torch.Tensor:
    """(..., 10, S, S) renderings → (..., S, S) bool: True where some point was drawn."""
    return images[..., DEPTH, :, :] != EMPTY_DEPTH


def trr_tir(
    token_mass: torch.Tensor,
    relevance: torch.Tensor,
    patch: int,
    *,
    occupied: torch.Tensor | None = None,
    eps: float = 1e-6,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Shares of attention on task-relevant (TRR) and task-irrelevant (TIR) regions, (b,) each.

    ``token_mass`` (b, v, h, w) from :func:`token_attention` (absolute values of differential
    maps); ``relevance`` (b, v, S, S) in [0, 1] with S = h·patch; ``occupied`` (b, v, S, S) bool
    from :func:`occupied_pixels`, or None to count every pixel as occupied.

    Soft weights, not a threshold: a token's relevance is the fraction of its occupied pixels
    that are relevant, and that fraction of its mass counts as TRR, the rest as TIR. A > 0.5
    threshold would give a small target (a handle a few pixels wide inside a patch) no relevant
    token at all. Tokens with no occupied pixel show only empty background and count as
    neither, so TRR + TIR ≤ 1 and the remainder is the share on empty tokens. Shares are of
    the sample's whole attention mass. ``ratio`` = TRR / max(TIR, eps): finite (≤ 1/eps) when
    no attention lands on irrelevant regions.
    """
    b, v, h, w = token_mass.shape
    if relevance.shape != (b, v, h * patch, w * patch):
        raise ValueError(
            f"relevance must be {(b, v, h * patch, w * patch)} for tokens {(h, w)} of "
            f"{patch} px, got {tuple(relevance.shape)}"
        )
    if occupied is None:
        occupied_px = torch.ones_like(relevance, dtype=torch.float32)
    else:
        if occupied.shape != relevance.shape:
            raise ValueError(f"occupied must be {tuple(relevance.shape)}, got {occupied.shape}")
        occupied_px = occupied.float()
    relevant_px = relevance.float() * occupied_px
    pool = "b v (h p) (w q) -> b v h w"
    relevant_frac = reduce(relevant_px, pool, "mean", p=patch, q=patch)  # (b, v, h, w)
    occupied_frac = reduce(occupied_px, pool, "mean", p=patch, q=patch)  # (b, v, h, w)
    non_empty = occupied_frac > 0
    weight = torch.where(non_empty, relevant_frac / occupied_frac.clamp_min(1e-12), 0.0)
    mass = token_mass.float().abs()
    total = mass.sum(dim=(1, 2, 3)).clamp_min(torch.finfo(mass.dtype).tiny)  # (b,)
    trr = (mass * weight).sum(dim=(1, 2, 3)) / total
    tir = (mass * (1.0 - weight) * non_empty).sum(dim=(1, 2, 3)) / total
    return trr, tir, trr / tir.clamp_min(eps)


def save_attention_figure(
    path: Path | str,
    rendered_views: torch.Tensor | np.ndarray,
    heatmaps: torch.Tensor | np.ndarray,
    token_mass: torch.Tensor | np.ndarray,
    title: str,
    *,
    view_names: Sequence[str] | None = None,
) -> Path:
    """Write a PNG: one column per view; rows RGB rendering, predicted heatmap over it,
    attention mass over it.

    ``rendered_views`` (v, 10, S, S) from the renderer, ``heatmaps`` (v, S, S) (probabilities
    or logits: each view is scaled to its own maximum), ``token_mass`` (v, h, w) of one sample.
    The attention row shares one colour scale across views so that views compare, and each
    column's title gives the view's share of the mass. The file is written beside ``path``
    and renamed into place, so no half-written PNG is left behind.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    views = _numpy(rendered_views)
    heat = _numpy(heatmaps)
    mass = _numpy(token_mass)
    v, _, s, _ = views.shape
    if heat.shape != (v, s, s) or mass.ndim != 3 or mass.shape[0] != v or s % mass.shape[1]:
        raise ValueError(
            f"expected heatmaps {(v, s, s)} and token_mass (v, h, w) with S divisible by h, "
            f"got {heat.shape} and {mass.shape}"
        )
    names = list(view_names) if view_names is not None else [f"view {i}" for i in range(v)]
    patch = s // mass.shape[1]
    # Nearest-neighbour upsampling: it shows the token grid the attention actually lives on.
    mass_px = mass.repeat(patch, axis=1).repeat(patch, axis=2)  # (v, S, S)
    mass_max = max(float(mass_px.max()), 1e-12)
    shares = mass.sum(axis=(1, 2)) / max(float(mass.sum()), 1e-12)

    figure = Figure(figsize=(3.0 * v + 0.8, 9.4), dpi=100, layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(3, v, squeeze=False)
    for i in range(v):
        rgb = np.clip(views[i, RGB].transpose(1, 2, 0), 0.0, 1.0)  # (S, S, 3)
        axes[0, i].imshow(rgb, interpolation="nearest")
        axes[0, i].set_title(f"{names[i]}: rendering")
        axes[1, i].imshow(rgb * 0.6, interpolation="nearest")
        scaled = heat[i] - heat[i].min()
        axes[1, i].imshow(
            scaled / max(float(scaled.max()), 1e-12), cmap="jet", alpha=0.55, vmin=0, vmax=1
        )
        row, col = np.unravel_index(int(heat[i].argmax()), heat[i].shape)
        axes[1, i].plot(col, row, marker="+", color="white", markersize=12, mew=2)
        axes[1, i].set_title("predicted heatmap")
        axes[2, i].imshow(rgb * 0.6, interpolation="nearest")
        overlay = axes[2, i].imshow(
            mass_px[i], cmap="inferno", alpha=0.6, vmin=0, vmax=mass_max, interpolation="nearest"
        )
        axes[2, i].set_title(f"attention ({100 * shares[i]:.0f}% of mass)")
    for axis in axes.flat:
        axis.set_xticks([])
        axis.set_yticks([])
    figure.colorbar(overlay, ax=list(axes[2]), shrink=0.9, label="attention mass")
    figure.suptitle(title)

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    encoded = io.BytesIO()
    figure.savefig(encoded, format="png")
    write_bytes_atomic(path, encoded.getvalue())
    logger.debug("wrote attention figure %s", path)
    return path


def _numpy(array: torch.Tensor | np.ndarray) -> np.ndarray:
    if isinstance(array, torch.Tensor):
        array = array.detach().cpu().float().numpy()
    return np.asarray(array, dtype=np.float32)
