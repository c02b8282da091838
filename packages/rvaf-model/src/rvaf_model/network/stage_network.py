"""One stage of RVAF: virtual views → patches → task-guided intra-view and inter-view
AmpAttention → per-view translation heatmaps (paper Fig. 2, §III-B/D/E; RVT-2's MVT).

RVAF++ (``config.sam2`` set, §III-F): the patch embedding sees only the 7 geometry channels
(xyz, depth, pixel location); SAM2's features of the view's RGB, computed once for both stages
by ``RVAFModel``, are fused with those patch tokens (``VisualTokenFusion``) and, with
``multires_upsampling``, into the heatmap's upsampling (``MultiResolutionUpsampleHead``). The
attention stack, the text path and the feature map handed to the action head are unchanged.

Axes: b batch, v views, c channels, S view size, h/w tokens per side, n = h·w tokens per view,
t text tokens, d width.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn

from rvaf_model.config import RVAFConfig
from rvaf_model.encoders.sam2_encoder import Sam2Features
from rvaf_model.network.batch import step_indices
from rvaf_model.network.blocks import BlockStack
from rvaf_model.network.multires_upsampling import MultiResolutionUpsampleHead
from rvaf_model.network.reference_paths import use_reference
from rvaf_model.network.upsampling import ConvexUpsampleHead
from rvaf_model.network.visual_fusion import VisualTokenFusion

RENDER_CHANNELS = 10  # RGB 3, xyz 3, depth 1, pixel location 3 (RVT-2)
GEOMETRY = slice(3, 10)  # RVAF++: the channels after RGB, which SAM2 does not see
PROPRIO_DIM = 2  # gripper opening (normalised), episode step (normalised)


class PatchConv2d(nn.Conv2d):
    """A convolution whose stride is its kernel (non-overlapping patches), run as one matrix
    product over the flattened patches: the same function as ``nn.Conv2d``, with its
    parameters (so its state dict is a convolution's), at a third of its time on a CPU."""

    def __init__(self, in_channels: int, out_channels: int, patch: int) -> None:
        super().__init__(in_channels, out_channels, patch, stride=patch)
        self.patch = patch

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if use_reference():
            return self.reference(x)
        p = self.patch
        patches = rearrange(x, "b c (h p1) (w p2) -> b h w (c p1 p2)", p1=p, p2=p)
        out = F.linear(patches, self.weight.flatten(1), self.bias)  # (b, h, w, d)
        return out.permute(0, 3, 1, 2)  # (b, d, h, w), channel-last in memory

    def reference(self, x: torch.Tensor) -> torch.Tensor:
        """The convolution itself (for tests)."""
        return super().forward(x)


class StageNetwork(nn.Module):
    """The multi-view transformer of one coarse-to-fine stage."""

    def __init__(self, config: RVAFConfig, text_dim: int, visual_dim: int | None = None) -> None:
        """``visual_dim``: RVAF++'s SAM2 FPN width (required when ``config.sam2`` is set)."""
        super().__init__()
        self.config = config
        d, views, side = config.width, len(config.views), config.tokens_per_side
        plus = config.sam2 is not None
        if plus and visual_dim is None:
            raise ValueError("an RVAF++ stage (config.sam2 set) needs visual_dim, SAM2's width")
        channels = GEOMETRY.stop - GEOMETRY.start if plus else RENDER_CHANNELS
        # RVT-2 runs a 1×1 convolution at full resolution before patchifying; patchifying the
        # 10 rendered channels directly is several times cheaper on a CPU and loses little.
        # (A recipe choice of this project, judged in issue 19; not a speed-up of one function.)
        self.patchify = nn.Sequential(
            PatchConv2d(channels, d, config.patch_size),
            nn.GroupNorm(8 if d >= 64 else 1, d),
            nn.LeakyReLU(0.02),
        )
        self.position = nn.Parameter(torch.randn(1, views, side * side, d) * 0.02)
        self.proprio = nn.Linear(PROPRIO_DIM, d)
        self.text_proj = nn.Linear(text_dim, d)
        if config.step_embeddings:
            self.step_embedding = nn.Embedding(config.step_embeddings, d)
            nn.init.normal_(self.step_embedding.weight, std=0.02)
        if config.text_positions:
            self.text_position = nn.Parameter(torch.randn(1, config.text_tokens, d) * 0.02)
        # The paper's Linear map after concatenating text and view tokens (modality gap).
        self.fuse = nn.Linear(d, d)
        self.intra = BlockStack(
            d,
            config.heads,
            config.intra_depth,
            0,
            config.attention,
            config.dropout,
            config.ff_multiplier,
        )
        self.inter = BlockStack(
            d,
            config.heads,
            config.inter_depth,
            config.intra_depth,
            config.attention,
            config.dropout,
            config.ff_multiplier,
        )
        if plus:
            self.visual = VisualTokenFusion(visual_dim, d)
        if plus and config.sam2.multires_upsampling:
            self.translation_head = MultiResolutionUpsampleHead(
                d, visual_dim, config.sam2.upsample_channels, config.image_size
            )
        else:
            self.translation_head = ConvexUpsampleHead(d, 1, config.patch_size)

    def forward(
        self,
        images: torch.Tensor,  # (b, v, 10, S, S)
        text: torch.Tensor,  # (b, t, text_dim)
        text_mask: torch.Tensor,  # (b, t) True = real token
        proprio: torch.Tensor,  # (b, 2)
        visual: Sam2Features | None = None,  # RVAF++: SAM2 on these views' RGB, (b·v, f, …)
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Heatmap logits (b, v, S, S) and token features (b, v, d, h, w)."""
        b, v = images.shape[:2]
        side = self.config.tokens_per_side
        if (visual is None) != (self.config.sam2 is None):
            raise ValueError("SAM2 features are given exactly when config.sam2 is set")
        if visual is not None:
            images = images[:, :, GEOMETRY]  # (b, v, 7, S, S): SAM2 has the RGB
        x = rearrange(images, "b v c H W -> (b v) c H W")
        x = self.patchify(x)  # (b·v, d, h, w)
        tokens = rearrange(x, "(b v) d h w -> b v (h w) d", b=b)
        if visual is not None:
            tokens = self.visual(tokens, visual.tokens)  # (b, v, n, d)
        tokens = tokens + self.position + self.proprio(proprio)[:, None, None, :]
        words = self.text_proj(text)  # (b, t, d)
        t = words.shape[1]
        if self.config.text_positions:
            if t > self.config.text_tokens:
                raise ValueError(f"{t} text tokens; this model has {self.config.text_tokens}")
            words = words + self.text_position[:, :t]
        if self.config.step_embeddings:
            rows = step_indices(proprio).clamp(0, self.config.step_embeddings - 1)
            step = self.step_embedding(rows)  # (b, d)
            tokens = tokens + step[:, None, None, :]
            words = words + step[:, None, :]
        ignore_words = ~text_mask  # key padding: True = ignore
        no_pad = torch.zeros(b, v * side * side, dtype=torch.bool, device=images.device)

        if self.config.intra_then_inter:
            # Task-guided intra-view: every view attends over [text; its own patches].
            per_view_words = words[:, None].expand(b, v, t, words.shape[-1])
            sequence = self.fuse(torch.cat([per_view_words, tokens], dim=2))  # (b, v, t+n, d)
            sequence = rearrange(sequence, "b v m d -> (b v) m d")
            mask = torch.cat(
                [ignore_words[:, None].expand(b, v, t), no_pad.view(b, v, -1)], dim=2
            ).flatten(0, 1)  # (b·v, t+n)
            sequence = self.intra(sequence, key_padding_mask=mask)
            tokens = rearrange(sequence[:, t:], "(b v) n d -> b (v n) d", b=b)
            tokens = self.inter(tokens)  # (b, v·n, d): inter-view over all views
        else:
            # RVT-2's order (ablation): views alone first, then text joins all views.
            sequence = self.intra(rearrange(tokens, "b v n d -> (b v) n d"))
            sequence = rearrange(sequence, "(b v) n d -> b (v n) d", b=b)
            sequence = self.fuse(torch.cat([words, sequence], dim=1))  # (b, t + v·n, d)
            mask = torch.cat([ignore_words, no_pad], dim=1)
            tokens = self.inter(sequence, key_padding_mask=mask)[:, t:]

        features = rearrange(tokens, "b (v h w) d -> (b v) d h w", v=v, h=side, w=side)
        if visual is not None and self.config.sam2.multires_upsampling:
            heatmaps = self.translation_head(features, visual.stride8, visual.stride4)
        else:
            heatmaps = self.translation_head(features)  # (b·v, 1, S, S)
        return (
            rearrange(heatmaps, "(b v) 1 H W -> b v H W", b=b),
            rearrange(features, "(b v) d h w -> b v d h w", b=b),
        )
