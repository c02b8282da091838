"""SAM2 image-encoder weights from disk: where they are, loading them offline, what they are.

RVAF++ (paper §III-F) starts from the official SAM2 weights. They are never downloaded at run
time: ``load_vision_model`` reads a local directory or the local Hugging Face cache with
``local_files_only=True`` and, when nothing is there, raises ``Sam2WeightsError`` saying how to
put the weights there once. Accepted locations:

- a directory written by ``Sam2VisionModel.save_pretrained`` (``model_type`` ``sam2_vision_model``);
- a directory of the full SAM2 model (``model_type`` ``sam2``), e.g. what
  ``hf download facebook/sam2.1-hiera-tiny --local-dir DIR`` writes: its vision
  encoder is taken and the prompt encoder and mask decoder are dropped;
- a Hugging Face cache repo directory (``…/hub/models--facebook--sam2.1-hiera-tiny``): the
  snapshot its ``refs/main`` names (or its only snapshot);
- a repo id (``facebook/sam2.1-hiera-tiny``) already in the local cache (``HF_HUB_CACHE``).

``fingerprint`` hashes the base weights, so a LoRA adapter can check that it is applied onto
the encoder it was trained on. ``save_random_encoder`` writes randomly initialised encoders of
the real classes for tests and benchmarks (``test``: a few hundred thousand parameters;
``hiera-tiny`` and ``hiera-base-plus``: the shapes of SAM2.1 Hiera-T and Hiera-B+).
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from rvaf_model.encoders.text_encoder import _load_frozen_weights

if TYPE_CHECKING:
    from transformers import Sam2VisionConfig, Sam2VisionModel

logger = logging.getLogger(__name__)

HOW_TO_GET_WEIGHTS = (
    "RVAF++ reads SAM2's weights from disk only; nothing is downloaded. Put them there once, "
    "on a machine with network: `hf download facebook/sam2.1-hiera-base-plus --local-dir DIR` "
    "(-tiny for quickstart_plus; older huggingface_hub: `huggingface-cli download`), or in "
    "Python `Sam2Model.from_pretrained('facebook/sam2.1-hiera-base-plus').vision_encoder"
    ".save_pretrained(DIR)`; then pass `--encoder-weights DIR` (rvaf train / rvaf eval) or set "
    "Sam2Settings.weights"
)


class Sam2WeightsError(FileNotFoundError):
    """SAM2 weights that are not where they were said to be, or are not SAM2's."""


def _is_repo_id(location: str) -> bool:
    parts = location.split("/")
    return len(parts) == 2 and all(parts) and not location.startswith((".", "~"))


def _cache_snapshot(repo_dir: Path) -> Path:
    """The snapshot directory of a Hugging Face cache repo directory (``models--org--name``)."""
    snapshots = repo_dir / "snapshots"
    ref = repo_dir / "refs" / "main"
    if ref.is_file() and (snapshots / ref.read_text().strip()).is_dir():
        return snapshots / ref.read_text().strip()
    found = sorted(p for p in snapshots.iterdir() if p.is_dir()) if snapshots.is_dir() else []
    if len(found) != 1:
        raise Sam2WeightsError(
            f"{repo_dir} looks like a Hugging Face cache repo directory but has "
            f"{len(found)} snapshots and no usable refs/main; pass the snapshot directory"
        )
    return found[0]


def resolve_location(location: str | Path) -> str:
    """A directory to load from, or a repo id to look up in the local cache."""
    text = str(location)
    path = Path(text).expanduser()
    if path.is_dir():
        if (path / "config.json").is_file():
            return str(path.resolve())
        if path.name.startswith("models--"):
            return str(_cache_snapshot(path).resolve())
        raise Sam2WeightsError(
            f"{path} holds no config.json: expected a SAM2 checkpoint directory (config.json "
            f"and model.safetensors). {HOW_TO_GET_WEIGHTS}"
        )
    if path.exists():
        raise Sam2WeightsError(f"{path} is a file; SAM2 weights are a directory")
    if _is_repo_id(text):
        return text  # looked up in the local cache by transformers, local_files_only
    raise Sam2WeightsError(
        f"no SAM2 weights at {path}: the directory does not exist. {HOW_TO_GET_WEIGHTS}"
    )


def load_vision_model(location: str | Path) -> Sam2VisionModel:
    """SAM2's image encoder (Hiera + FPN neck) from ``location``, in eval mode, float32."""
    import transformers

    source = resolve_location(location)
    try:
        config = transformers.AutoConfig.from_pretrained(source, local_files_only=True)
    except (OSError, ValueError) as error:
        where = (
            f"the local Hugging Face cache has no {source!r}"
            if _is_repo_id(source)
            else (f"{source} cannot be read as a SAM2 checkpoint")
        )
        raise Sam2WeightsError(f"{where} ({error}). {HOW_TO_GET_WEIGHTS}") from None
    try:
        if config.model_type == "sam2_vision_model":
            model = _load_frozen_weights(transformers.Sam2VisionModel, source)
        elif config.model_type == "sam2":
            model = _load_frozen_weights(transformers.Sam2Model, source).vision_encoder
        else:
            raise Sam2WeightsError(
                f"{source} holds a {config.model_type!r} model; expected 'sam2' (the full "
                f"SAM2 model) or 'sam2_vision_model' (its image encoder)"
            )
    except (OSError, ValueError) as error:  # a broken or incomplete weights file
        raise Sam2WeightsError(f"{source}: {error}. {HOW_TO_GET_WEIGHTS}") from None
    logger.info("SAM2 image encoder from %s", source)
    return model.float().eval()


def fingerprint(model: torch.nn.Module) -> str:
    """A BLAKE2b hash of a module's state (names, dtypes, shapes and bytes), in hex."""
    hasher = hashlib.blake2b(digest_size=16)
    for name, tensor in sorted(model.state_dict().items()):
        tensor = tensor.detach().cpu().contiguous()
        hasher.update(f"{name}:{tensor.dtype}:{tuple(tensor.shape)};".encode())
        hasher.update(tensor.view(torch.uint8).numpy().tobytes())
    return hasher.hexdigest()


# ----------------------------------------------------------------- random encoders

# SAM2.1 Hiera-B+ (facebookresearch/sam2, sam2.1_hiera_b+.yaml); Hiera-T is transformers'
# default Sam2VisionConfig. ``test`` is made up: 4 stages of one or two blocks, 16–128 wide.
_BACKBONES: dict[str, dict[str, Any]] = {
    "test": {
        "hidden_size": 16,
        "embed_dim_per_stage": [16, 32, 64, 128],
        "num_attention_heads_per_stage": [1, 1, 2, 2],
        "blocks_per_stage": [1, 1, 2, 1],
        "window_size_per_stage": [4, 4, 4, 2],
        "global_attention_blocks": [3],
        "window_positional_embedding_background_size": [4, 4],
    },
    "hiera-tiny": {},
    "hiera-base-plus": {
        "hidden_size": 112,
        "num_attention_heads": 2,
        "embed_dim_per_stage": [112, 224, 448, 896],
        "num_attention_heads_per_stage": [2, 4, 8, 16],
        "blocks_per_stage": [2, 3, 16, 3],
        "window_size_per_stage": [8, 4, 14, 7],
        "global_attention_blocks": [12, 16, 20],
        "window_positional_embedding_background_size": [14, 14],
    },
}
RANDOM_ARCHITECTURES = tuple(_BACKBONES)


def random_vision_config(
    architecture: str = "test", fpn_dim: int | None = None
) -> Sam2VisionConfig:
    import transformers

    if architecture not in _BACKBONES:
        raise ValueError(f"unknown architecture {architecture!r}; one of {RANDOM_ARCHITECTURES}")
    backbone = transformers.Sam2HieraDetConfig(**_BACKBONES[architecture])
    channels = list(reversed(backbone.embed_dim_per_stage))
    fpn = fpn_dim or (32 if architecture == "test" else 256)
    return transformers.Sam2VisionConfig(
        backbone_config=backbone, backbone_channel_list=channels, fpn_hidden_size=fpn
    )


def save_random_encoder(directory: Path, architecture: str = "test", seed: int = 0) -> Path:
    """Write a randomly initialised ``Sam2VisionModel`` with ``save_pretrained``."""
    import transformers

    with torch.random.fork_rng():  # the caller's RNG stream is left as it was
        torch.manual_seed(seed)
        model = transformers.Sam2VisionModel(random_vision_config(architecture))
    model.save_pretrained(directory)
    return Path(directory)
