"""Configuration of the RVAF policy: every ablation switch of the paper's Table II is a field.

Presets are plain functions (``quickstart``, ``paper``, ``tiny``); ``PRESETS`` maps names to
them. A config is saved as JSON beside every checkpoint and validated when it is built.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

from ampattention import VARIANTS

AttentionVariant = Literal["amp", "amp_no_cmrr", "standard"]
KNOWN_VIEWS = ("top", "front", "right", "left", "back")


@dataclass(frozen=True)
class RVAFConfig:
    """Sizes, switches and training settings of one RVAF model."""

    # --- input --------------------------------------------------------------------------
    image_size: int = 224  # pixels of each virtual view (RVT-2: 224)
    views: tuple[str, ...] = ("top", "front", "right")  # 2–5 orthographic views (paper: 3)
    scene_bounds: tuple[float, ...] = (-0.05, -0.5, -0.05, 0.95, 0.5, 0.95)  # metres, base frame
    max_points: int = 60_000  # points kept per cloud (random subset), bounds memory and time
    text_encoder: str = "minilm"  # "minilm" (shipped, offline) or "clip" (local weights)
    clip_weights: str | None = None  # directory of local CLIP weights for text_encoder="clip"
    text_tokens: int = 32  # instruction tokens kept (CLIP: 77)
    # --- network (paper §III) -----------------------------------------------------------
    patch_size: int = 14  # RVT-2: 14 → 16×16 tokens per 224-px view
    width: int = 512  # token width d (RVT-2: 512)
    heads: int = 4  # AmpAttention pairs; = 8 standard heads of 64 (RVT-2)
    intra_depth: int = 4  # task-guided intra-view blocks L (paper: 4)
    inter_depth: int = 4  # inter-view blocks L (paper: 4)
    attention: AttentionVariant = "amp"  # Table II rows 1–3
    intra_then_inter: bool = True  # text joins each view's stage (RVAF); False: RVT-2 order
    coarse_to_fine: bool = True  # second stage re-rendered around the first stage's point
    zoom: float = 4.0  # stage-2 zoom scale (paper: 4 is best of 2–5)
    ff_multiplier: int = 4  # feed-forward hidden width / d (RVT-2: 4, after a GEGLU of 2·4d)
    dropout: float = 0.0
    rotation_bins: int = 72  # per Euler axis: 5° bins
    heatmap_sigma: float = 1.5  # pixels, Gaussian translation target
    grid_resolution: int = 32  # cube grid per axis for heatmap → 3D point
    # --- loss (eq. 10) ------------------------------------------------------------------
    cmrr_weight: float = 0.01  # α2
    # --- training -----------------------------------------------------------------------
    batch_size: int = 8  # per process
    learning_rate: float = 1.25e-5  # per sample of the global batch (RVT-2), scaled at use
    weight_decay: float = 1e-4
    warmup_steps: int = 2000
    steps: int = 50_000
    grad_clip: float = 1.0
    translation_noise: float = 0.125  # SE(3) augmentation: ± this fraction of the bounds
    yaw_noise_degrees: float = 45.0  # SE(3) augmentation: ± this yaw
    stage2_location_noise: float = 0.1  # cube units added to the zoom centre in training
    rotation_jitter_bins: int = 2  # teacher-forcing jitter of the conditioning bins
    extra: dict[str, Any] = field(default_factory=dict)  # free-form notes kept with the config

    def __post_init__(self) -> None:
        def fail(name: str, expected: str) -> None:
            raise ValueError(f"RVAFConfig.{name} must be {expected}, got {getattr(self, name)!r}")

        if not 2 <= len(self.views) <= 5 or len(set(self.views)) != len(self.views):
            fail("views", f"2–5 distinct names from {KNOWN_VIEWS}")
        if set(self.views) - set(KNOWN_VIEWS):
            fail("views", f"names from {KNOWN_VIEWS}")
        if len(self.scene_bounds) != 6 or any(
            self.scene_bounds[i] >= self.scene_bounds[i + 3] for i in range(3)
        ):
            fail("scene_bounds", "(x_min, y_min, z_min, x_max, y_max, z_max) with min < max")
        if self.patch_size < 1 or self.image_size % self.patch_size:
            fail("image_size", f"a multiple of patch_size={self.patch_size}")
        if self.heads < 1 or self.width % (2 * self.heads):
            fail("width", f"a multiple of 2·heads={2 * self.heads}")
        if self.attention not in VARIANTS:
            fail("attention", f"one of {VARIANTS}")
        if self.intra_depth < 1 or self.inter_depth < 1:
            fail("intra_depth", "≥ 1 (and so must inter_depth)")
        if not 1.0 < self.zoom <= 16.0:
            fail("zoom", "in (1, 16]")
        if self.rotation_bins < 4 or 360 % self.rotation_bins:
            fail("rotation_bins", "a divisor of 360 of at least 4")
        if self.text_encoder not in ("minilm", "clip"):
            fail("text_encoder", "'minilm' or 'clip'")
        if self.text_encoder == "clip" and not self.clip_weights:
            fail("clip_weights", "a directory of CLIP weights when text_encoder='clip'")
        for name in ("max_points", "text_tokens", "batch_size", "steps", "grid_resolution"):
            if getattr(self, name) < 1:
                fail(name, "≥ 1")
        for name in ("learning_rate", "heatmap_sigma"):
            if getattr(self, name) <= 0:
                fail(name, "> 0")
        if self.ff_multiplier < 1:
            fail("ff_multiplier", "≥ 1")
        if not 0.0 <= self.dropout < 1.0:
            fail("dropout", "in [0, 1)")

    @property
    def tokens_per_side(self) -> int:
        return self.image_size // self.patch_size

    def to_json(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["views"] = list(self.views)
        data["scene_bounds"] = list(self.scene_bounds)
        return data

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> RVAFConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown RVAFConfig fields {sorted(unknown)}")
        values = dict(data)
        for name in ("views", "scene_bounds"):
            if name in values:
                values[name] = tuple(values[name])
        return cls(**values)


def paper() -> RVAFConfig:
    """The paper's RVAF: 224-px views, 3 views, 4 + 4 blocks of width 512, batch 160 over 8 GPUs
    (20 per GPU), 50K steps, lr 2e-3 for the global batch."""
    return RVAFConfig(batch_size=20, steps=50_000, learning_rate=2e-3 / 160, warmup_steps=2000)


def quickstart() -> RVAFConfig:
    """Small enough to learn easy tasks on a 2-core CPU in about 17 minutes."""
    return RVAFConfig(
        image_size=64,
        patch_size=8,
        width=128,
        heads=2,
        intra_depth=2,
        inter_depth=2,
        ff_multiplier=2,
        max_points=20_000,
        text_tokens=16,
        grid_resolution=24,
        batch_size=8,
        steps=2500,
        learning_rate=3e-3 / 8,
        warmup_steps=200,
    )


def tiny() -> RVAFConfig:
    """For tests: seconds per step on a CPU."""
    return RVAFConfig(
        image_size=32,
        patch_size=8,
        width=32,
        heads=1,
        intra_depth=1,
        inter_depth=1,
        max_points=4000,
        text_tokens=8,
        grid_resolution=12,
        batch_size=2,
        steps=20,
        learning_rate=1e-3,
        warmup_steps=2,
    )


PRESETS = {"paper": paper, "quickstart": quickstart, "tiny": tiny}


def preset(name: str) -> RVAFConfig:
    try:
        return PRESETS[name]()
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; presets: {', '.join(PRESETS)}") from None
