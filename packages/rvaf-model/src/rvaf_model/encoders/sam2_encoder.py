"""RVAF++'s image encoder: SAM2's Hiera + FPN neck on the RGB of every virtual view, with LoRA
on the attention projections of its blocks and everything else of it frozen (paper §III-F;
LoRA: Hu et al., 2022, through ``peft``; SAM2: Ravi et al., 2024, through ``transformers``).

The RGB channels of the rendered views (in [0, 1], black where no point landed) are normalised
with ImageNet's mean and std as SAM2's own preprocessing does and resized to E = 16 · (tokens
per side), so that SAM2's stride-16 level lies exactly on RVAF's token grid (SAM2Act resizes
224-px views to 256 for its 16×16 tokens in the same way). All three FPN levels come back:
stride 16 (fused with the patch tokens) and strides 8 and 4 (for multi-resolution upsampling).

One encoder, and one set of LoRA weights, serves both coarse-to-fine stages: the stage-2 views
are the same kind of image (an orthographic rendering, zoomed), and a second copy of the encoder
would double the memory for little. Each stage has its own fusion layers.

LoRA's B matrices start at zero (``peft``'s default), so a fresh adapter leaves the encoder's
output exactly that of the base weights.

Axes: n images (batch · views), c channels (3 RGB; f the FPN width), S view size, E encoder input
size, h/w token grid (h = E/16).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from torch import nn

from rvaf_model.config import Sam2Settings
from rvaf_model.encoders.sam2_weights import (
    HOW_TO_GET_WEIGHTS,
    Sam2WeightsError,
    fingerprint,
    load_vision_model,
)

if TYPE_CHECKING:
    from transformers import Sam2VisionConfig, Sam2VisionModel

# SAM2's preprocessing (Sam2ImageProcessor): ImageNet statistics on RGB in [0, 1].
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
LORA_MARK = "lora_"  # every parameter peft adds has it in its name


@dataclass
class Sam2Features:
    tokens: torch.Tensor  # (n, f, h, w): stride 16, on the token grid
    stride8: torch.Tensor  # (n, f, 2h, 2w)
    stride4: torch.Tensor  # (n, f, 4h, 4w)


def check_compatible(config: Sam2VisionConfig, image_size: int) -> None:
    """Refuse encoders whose FPN levels are not strides 4, 8, 16 of an ``image_size`` input."""
    backbone = config.backbone_config
    strides_ok = (
        list(backbone.patch_stride) == [4, 4]
        and list(backbone.query_stride) == [2, 2]
        and backbone.num_query_pool_stages == 3
        and config.num_feature_levels == 3
    )
    if not strides_ok:
        raise ValueError(
            "the SAM2 encoder must give FPN levels of strides 4, 8 and 16 (patch stride 4, "
            f"query stride 2, 3 pooling stages, 3 levels); got patch stride "
            f"{backbone.patch_stride}, query stride {backbone.query_stride}, "
            f"{backbone.num_query_pool_stages} pooling stages, {config.num_feature_levels} levels"
        )
    window = backbone.window_size_per_stage[0]
    if image_size % 32 or (image_size // 4) % window:
        raise ValueError(
            f"SAM2 input of {image_size} px: must be a multiple of 32 and of 4 × the first "
            f"stage's window ({window}) so that Hiera's windows tile it"
        )


class Sam2ImageEncoder(nn.Module):
    """RGB views (n, 3, S, S) in [0, 1] → ``Sam2Features``; only the LoRA weights train."""

    def __init__(self, vision_model: Sam2VisionModel, settings: Sam2Settings, image_size: int):
        super().__init__()
        from peft import LoraConfig, get_peft_model  # imported here: only RVAF++ needs it

        check_compatible(vision_model.config, image_size)
        self.image_size = image_size
        self.feature_dim: int = vision_model.config.fpn_hidden_size
        self.vision_config = vision_model.config
        # Of the base weights, before LoRA is added: the adapter checkpoint records it.
        self.base_fingerprint = fingerprint(vision_model)
        self.base_parameters = sum(p.numel() for p in vision_model.parameters())
        vision_model.requires_grad_(False)
        lora = LoraConfig(
            r=settings.lora_rank,
            lora_alpha=settings.lora_scale * settings.lora_rank,
            target_modules=list(settings.lora_targets),
            lora_dropout=0.0,  # so that a fresh adapter is exactly the identity in training too
            bias="none",
        )
        self.model = get_peft_model(vision_model, lora)  # base frozen, LoRA A/B trainable
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    @classmethod
    def load(cls, settings: Sam2Settings, image_size: int) -> Sam2ImageEncoder:
        """The encoder from ``settings.weights`` (never downloaded), with a fresh LoRA."""
        if settings.weights is None:
            raise Sam2WeightsError(
                f"no SAM2 weights given (Sam2Settings.weights is None). {HOW_TO_GET_WEIGHTS}"
            )
        return cls(load_vision_model(settings.weights), settings, image_size)

    def forward(self, rgb: torch.Tensor) -> Sam2Features:
        x = (rgb - self.mean) / self.std  # (n, 3, S, S)
        if x.shape[-1] != self.image_size:
            x = F.interpolate(x, size=(self.image_size, self.image_size), mode="bilinear")
        levels = self.model(pixel_values=x).fpn_hidden_states  # strides 4, 8, 16
        stride4, stride8, tokens = levels
        side = self.image_size // 16
        if tokens.shape[-2:] != (side, side):
            raise RuntimeError(f"SAM2 stride-16 level is {tuple(tokens.shape[-2:])}, not {side}²")
        return Sam2Features(tokens=tokens, stride8=stride8, stride4=stride4)

    @contextmanager
    def base_only(self) -> Iterator[None]:
        """Run the base weights alone, LoRA switched off, inside this block."""
        with self.model.disable_adapter():
            yield

    def frozen_state_names(self) -> set[str]:
        """Names (relative to this module) of the frozen base weights in its state dict."""
        return {name for name in self.state_dict() if LORA_MARK not in name}

    def lora_parameters(self) -> dict[str, nn.Parameter]:
        return {n: p for n, p in self.named_parameters() if LORA_MARK in n}
