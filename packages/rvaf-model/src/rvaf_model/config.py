"""Configuration of the RVAF policy: every ablation switch of the paper's Table II is a field.

Presets are plain functions (``quickstart``, ``suite``, ``paper``, ``tiny`` and the RVAF++ ones
``paper_plus``, ``quickstart_plus``, ``tiny_plus``); ``PRESETS`` maps names to them. A config
is saved as JSON beside every checkpoint and validated when it is built.

RVAF++ (paper §III-F) is the same model with ``sam2`` set: SAM2's image encoder, fine-tuned
with LoRA, provides the visual features of every view (``Sam2Settings``). Without it (``None``)
nothing of RVAF++ is built and the config's JSON has no ``sam2`` key, exactly as before RVAF++.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Literal

from ampattention import VARIANTS

AttentionVariant = Literal["amp", "amp_no_cmrr", "standard"]
KNOWN_VIEWS = ("top", "front", "right", "left", "back")
# SAM2's FPN levels have strides 4, 8 and 16 (Hiera: a stride-4 patch embedding, then three
# 2× query-pooling stages, the stride-32 level folded into the stride-16 one by the neck).
SAM2_TOKEN_STRIDE = 16


@dataclass(frozen=True)
class Sam2Settings:
    """RVAF++: SAM2's image encoder on the RGB of every view, LoRA on its attention."""

    # Where the frozen base weights are: a directory (``save_pretrained`` output, or a
    # ``hf download --local-dir``), a Hugging Face cache repo directory
    # (``models--facebook--sam2.1-hiera-tiny``), or a repo id looked up in the local cache
    # only. Never downloaded. None: must be given before a model is built (``--encoder-weights``).
    weights: str | None = None
    lora_rank: int = 16  # paper §III-F: "a default rank of 16" (SAM2Act: lora_r = 16 too)
    # alpha = scale × rank; scale 1 as the SAM-LoRA layers SAM2Act uses (no alpha there).
    lora_scale: float = 1.0
    # Hiera's fused q/k/v projection and the attention output projection of every block:
    # "attn.proj" never matches a block's own "proj" (its residual projection between stages).
    lora_targets: tuple[str, ...] = ("attn.qkv", "attn.proj")
    # SAM2Act's multi-resolution upsampling: the encoder's stride-8 and stride-4 features are
    # fused into the translation head's upsampling path; False: RVT-2's single convex upsampling.
    multires_upsampling: bool = True
    # Channels after the ×2 and ×4 upsampling steps (SAM2Act: 64 and 32, the widths of SAM2's
    # own high-resolution projections conv_s1/conv_s0).
    upsample_channels: tuple[int, int] = (64, 32)

    def __post_init__(self) -> None:
        def fail(name: str, expected: str) -> None:
            raise ValueError(f"Sam2Settings.{name} must be {expected}, got {getattr(self, name)!r}")

        if self.weights is not None and (not isinstance(self.weights, str) or not self.weights):
            fail("weights", "None or a non-empty path / repo id")
        if self.lora_rank < 1:
            fail("lora_rank", "≥ 1")
        if not self.lora_scale > 0:
            fail("lora_scale", "> 0")
        if not self.lora_targets or not all(isinstance(t, str) and t for t in self.lora_targets):
            fail("lora_targets", "a non-empty tuple of module-name suffixes")
        if len(self.upsample_channels) != 2 or min(self.upsample_channels) < 1:
            fail("upsample_channels", "two channel counts ≥ 1")

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Sam2Settings:
        return cls(**_checked_fields(cls, data))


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
    # A learned position embedding on the instruction's tokens (as the image tokens have), so
    # that attention can tell the first named colour from the second by where it stands, not
    # only through the text encoder's context. False: the encoder's token features only.
    text_positions: bool = False
    # A learned embedding of the keyframe step (a table of this many rows; later steps share
    # the last), added to every view token and every instruction token beside the
    # proprioception's scalar step: attention can then pick the instruction's k-th named
    # colour at the k-th press (a per-step choice of token), which a term linear in the step
    # can barely express. 0: the scalar step only.
    step_embeddings: int = 0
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
    # The rotation, gripper and collision head reads stage 1's features (at its point, and
    # pooled) beside the last stage's: a zoomed crop can leave out what decides the
    # orientation (a grasp handle 10 cm below a pre-grasp pose). False: the last stage's only
    # (RVT-2). Needs coarse_to_fine.
    head_sees_stage1: bool = False
    ff_multiplier: int = 4  # feed-forward hidden width / d (RVT-2: 4, after a GEGLU of 2·4d)
    dropout: float = 0.0
    rotation_bins: int = 72  # per Euler axis: 5° bins
    heatmap_sigma: float = 1.5  # pixels, Gaussian translation target
    grid_resolution: int = 32  # cube grid per axis for heatmap → 3D point
    # Decoding only: after the best grid point, a finer lattice of this many steps per grid
    # cell, ±1 cell around it, is searched on the same heatmaps (1 = the grid point as is).
    grid_refinement: int = 1
    # Decoding only: stage 2 runs this many times, each around the previous pass's point (1 =
    # once, around stage 1's point, as in training).
    stage2_passes: int = 1
    # --- loss (eq. 10) ------------------------------------------------------------------
    cmrr_weight: float = 0.01  # α2
    # × L_rot, the mean of the three Euler axes' cross-entropies (1: as before; RVT-2 weighs
    # every axis as much as the translation, its sum: 3). Old checkpoints load with 1.
    rotation_weight: float = 1.0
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
    # Also train on the frames a dataset stores between keyframes, each toward the next
    # keyframe (rvaf_core's Episode.between_samples); a dataset without such frames is unchanged.
    between_keyframe_samples: bool = False
    # Within its task, a sample toward an episode's first keyframe is drawn this many times as
    # often as one toward a later keyframe (1: every sample of a task equally often). The first
    # keyframe is where the policy picks the object from the instruction and the scene alone.
    first_keyframe_weight: float = 1.0
    extra: dict[str, Any] = field(default_factory=dict)  # free-form notes kept with the config
    # --- RVAF++ (paper §III-F) ------------------------------------------------------------
    sam2: Sam2Settings | None = None  # None: RVAF (the patch embedding sees all 10 channels)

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
        for name in (
            "max_points",
            "text_tokens",
            "batch_size",
            "steps",
            "grid_resolution",
            "grid_refinement",
            "stage2_passes",
        ):
            if getattr(self, name) < 1:
                fail(name, "≥ 1")
        if not 0 <= self.step_embeddings <= 256:
            fail("step_embeddings", "0 (off) to 256 rows")
        if not 1.0 <= self.first_keyframe_weight <= 100.0:
            fail("first_keyframe_weight", "a number from 1 to 100")
        if not 0.0 < self.rotation_weight <= 100.0:
            fail("rotation_weight", "a number above 0, at most 100")
        for name in ("learning_rate", "heatmap_sigma"):
            if getattr(self, name) <= 0:
                fail(name, "> 0")
        if self.ff_multiplier < 1:
            fail("ff_multiplier", "≥ 1")
        if self.head_sees_stage1 and not self.coarse_to_fine:
            fail("head_sees_stage1", "False without coarse_to_fine (there is no stage 2)")
        if not 0.0 <= self.dropout < 1.0:
            fail("dropout", "in [0, 1)")
        if self.sam2 is not None:
            if not isinstance(self.sam2, Sam2Settings):
                fail("sam2", "None or a Sam2Settings")
            # SAM2's input is 16 × tokens_per_side pixels, which Hiera needs to be a multiple
            # of 32 (its stride-32 stage), so the token grid must have an even side.
            if self.tokens_per_side % 2:
                fail("image_size", "image_size / patch_size even for RVAF++ (SAM2's stride 32)")
            # Multi-resolution upsampling reaches 4 × tokens_per_side, then S/2 before its
            # last ×2 step: S/2 must not be below the ×4 grid.
            if self.sam2.multires_upsampling and (self.image_size % 2 or self.patch_size < 8):
                fail("patch_size", "≥ 8 with an even image_size for multi-resolution upsampling")

    @property
    def tokens_per_side(self) -> int:
        return self.image_size // self.patch_size

    @property
    def encoder_image_size(self) -> int:
        """RVAF++: pixels per side of the RGB given to SAM2, chosen so that its stride-16
        features lie exactly on the token grid (224-px views, 16×16 tokens → 256 px, as
        SAM2Act resizes the RGB to 256)."""
        return SAM2_TOKEN_STRIDE * self.tokens_per_side

    def to_json(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["views"] = list(self.views)
        data["scene_bounds"] = list(self.scene_bounds)
        if self.sam2 is None:
            del data["sam2"]  # RVAF's config.json stays exactly what it was before RVAF++
        else:
            data["sam2"]["lora_targets"] = list(self.sam2.lora_targets)
            data["sam2"]["upsample_channels"] = list(self.sam2.upsample_channels)
        return data

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> RVAFConfig:
        """The config of ``to_json``'s output; ``ValueError`` names a field that is unknown or
        of the wrong type (so that ``__post_init__`` only ever sees values of the right kind)."""
        values = _checked_fields(cls, data)
        if values.get("sam2") is not None:
            values["sam2"] = Sam2Settings.from_json(values["sam2"])
        return cls(**values)


def _checked_fields(cls: type, data: object) -> dict[str, Any]:
    """The fields of dataclass ``cls`` in the JSON object ``data``, each checked against its
    annotation (JSON lists become tuples where the field is a tuple)."""
    if not isinstance(data, dict):
        raise ValueError(f"{cls.__name__} must be a JSON object, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - known
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields {sorted(unknown)}")
    values = {}
    for name, value in data.items():
        converted = _json_value(value, hints[name])
        if converted is _WRONG:
            raise ValueError(
                f"{cls.__name__}.{name} must be {_describe(hints[name])}, got {value!r}"
            )
        values[name] = converted
    return values


_WRONG = object()


def _json_value(value: Any, hint: Any) -> Any:
    """``value`` as a value of type ``hint`` (a JSON list as a tuple), or ``_WRONG``."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        for option in args:
            converted = _json_value(value, option)
            if converted is not _WRONG:
                return converted
        return _WRONG
    if hint is type(None):
        return None if value is None else _WRONG
    if origin is Literal:
        return value if isinstance(value, str) and value in args else _WRONG
    if hint is bool:
        return value if isinstance(value, bool) else _WRONG
    if hint is int:
        return value if isinstance(value, int) and not isinstance(value, bool) else _WRONG
    if hint is float:
        number = isinstance(value, int | float) and not isinstance(value, bool)
        return float(value) if number else _WRONG
    if hint is str:
        return value if isinstance(value, str) else _WRONG
    if origin is tuple:
        if not isinstance(value, list | tuple):
            return _WRONG
        element_hints = [args[0]] * len(value) if args[-1:] == (Ellipsis,) else list(args)
        if len(element_hints) != len(value):
            return _WRONG
        items = [_json_value(v, h) for v, h in zip(value, element_hints, strict=True)]
        return _WRONG if any(i is _WRONG for i in items) else tuple(items)
    if origin is dict or hint is dict:
        return value if isinstance(value, dict) else _WRONG
    if dataclasses.is_dataclass(hint):  # a nested settings object, converted by its from_json
        return value if isinstance(value, dict) else _WRONG
    raise TypeError(f"no JSON rule for the annotation {hint!r}")


def _describe(hint: Any) -> str:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in args)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin is tuple:
        if args[-1:] == (Ellipsis,):
            plural = {bool: "booleans", int: "integers", float: "numbers", str: "strings"}
            return f"a list of {plural.get(args[0], _describe(args[0]))}"
        return f"a list of {len(args)} ({', '.join(_describe(a) for a in args)})"
    if hint is type(None):
        return "null"
    if dataclasses.is_dataclass(hint):
        return "an object"
    names = {bool: "a boolean", int: "an integer", float: "a number", str: "a string"}
    return names.get(hint, "an object" if origin is dict or hint is dict else str(hint))


def paper() -> RVAFConfig:
    """The paper's RVAF: 224-px views, 3 views, 4 + 4 blocks of width 512, batch 160 over 8 GPUs
    (20 per GPU), 50K steps, lr 2e-3 for the global batch."""
    return RVAFConfig(batch_size=20, steps=50_000, learning_rate=2e-3 / 160, warmup_steps=2000)


def quickstart() -> RVAFConfig:
    """Small enough to learn the quickstart tasks on a 2-core CPU: 2500 steps in 11–15 minutes;
    an episode's first keyframe drawn 4 times as often as each later one of its task."""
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
        # Chosen on the validation split (docs/results.md): 78.7 ± 4.8 % over 3 seeds against
        # 73.3 ± 4.0 with 1, open_drawer's misses of the handle fewest.
        first_keyframe_weight=4.0,
    )


# A 0.64 m crop of the rvaf scene's 1 m cube around the table: every keyframe of the suite's
# 800 demonstrations lies in x 0.30–0.70, y ±0.26, z 0.02–0.35 m (runs/suite/data), so this
# leaves 6–24 cm on every side and puts 1 cm in a pixel of a 64-px view instead of 1.56
# (tests/rvaf_sim/test_suite_workspace.py holds the experts' keyframes inside it).
SUITE_WORKSPACE = (0.18, -0.32, -0.05, 0.82, 0.32, 0.59)


def suite() -> RVAFConfig:
    """The whole 8-task suite (``--tasks all``): the quickstart network with room for the
    suite's longest instruction (push_buttons' three-colour orders: up to 19 tokens), 9000
    steps, the workspace crop ``SUITE_WORKSPACE``, a learned embedding of the keyframe step
    (32 rows: the suite's longest demonstration, stack_blocks, has 24 keyframes) and decoding
    on a lattice 4× finer than the heatmap grid (stage 2's grid is 6.7 mm a cell here, while
    push_buttons counts a press only in a 3 mm band), all chosen on the validation split
    (docs/results.md)."""
    return dataclasses.replace(
        quickstart(),
        text_tokens=24,
        steps=9000,
        scene_bounds=SUITE_WORKSPACE,
        step_embeddings=32,
        grid_refinement=4,
    )


def tiny() -> RVAFConfig:
    """For tests and trying things: seconds per step on a CPU. Its text tokens hold the rvaf
    suite's longest instruction (push_buttons: up to 19 tokens), as the suite preset's do:
    training refuses an instruction the encoder would cut."""
    return RVAFConfig(
        image_size=32,
        patch_size=8,
        width=32,
        heads=1,
        intra_depth=1,
        inter_depth=1,
        max_points=4000,
        text_tokens=24,
        grid_resolution=12,
        batch_size=2,
        steps=20,
        learning_rate=1e-3,
        warmup_steps=2,
    )


def paper_plus() -> RVAFConfig:
    """The paper's RVAF++ (§III-F, §IV-A): the paper's RVAF network on SAM2's image encoder
    with LoRA rank 16; batch 64 over 8 GPUs (8 per GPU), about 110K steps, lr 3.2e-3 for the
    global batch, LAMB, cosine decay after 2,000 warm-up steps, 224-px views (all from §IV-A).

    Assumptions (the paper does not say): the SAM2 size, SAM2.1 Hiera-B+ as SAM2Act
    (``sam2_config = sam2.1_hiera_b+``); SAM2Act's multi-resolution upsampling; everything
    else as the ``paper`` preset. The weights are looked up in the local Hugging Face cache only.
    """
    return dataclasses.replace(
        paper(),
        batch_size=8,
        steps=110_000,
        learning_rate=3.2e-3 / 64,
        warmup_steps=2000,
        sam2=Sam2Settings(weights="facebook/sam2.1-hiera-base-plus", lora_rank=16),
    )


def quickstart_plus() -> RVAFConfig:
    """The quickstart network on SAM2.1 Hiera-T (the smallest SAM2, an assumption: the
    paper has no CPU-sized RVAF++); 64-px views → 128 px into SAM2."""
    return dataclasses.replace(
        quickstart(), sam2=Sam2Settings(weights="facebook/sam2.1-hiera-tiny", lora_rank=16)
    )


def tiny_plus() -> RVAFConfig:
    """For tests: the tiny network on a tiny randomly initialised SAM2 given by path
    (``encoders.sam2_weights.save_random_encoder``); LoRA rank 4 instead of 16 for speed."""
    return dataclasses.replace(
        tiny(), sam2=Sam2Settings(weights=None, lora_rank=4, upsample_channels=(16, 8))
    )


PRESETS = {
    "paper": paper,
    "quickstart": quickstart,
    "suite": suite,
    "tiny": tiny,
    "paper_plus": paper_plus,
    "quickstart_plus": quickstart_plus,
    "tiny_plus": tiny_plus,
}


def preset(name: str) -> RVAFConfig:
    try:
        return PRESETS[name]()
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; presets: {', '.join(PRESETS)}") from None


def with_overrides(config: RVAFConfig, assignments: typing.Sequence[str]) -> RVAFConfig:
    """``config`` with ``FIELD=VALUE`` assignments applied (``rvaf train --set``), each value
    read as JSON (``true``, ``3.5``, ``[1, 2]``; anything else is a string) and checked as
    ``from_json`` checks a saved config, so a typo in a name or a type is a ``ValueError``."""
    data = config.to_json()
    settable = set(data) - {"sam2"}  # RVAF++'s settings come with its presets
    for assignment in assignments:
        name, equals, text = assignment.partition("=")
        name = name.strip()
        if not equals or not name:
            raise ValueError(f"an override is FIELD=VALUE, got {assignment!r}")
        if name not in settable:
            known = ", ".join(sorted(settable))
            raise ValueError(f"--set {name}: not a field that can be set; fields: {known}")
        try:
            data[name] = json.loads(text)
        except json.JSONDecodeError:
            data[name] = text
    return RVAFConfig.from_json(data)
