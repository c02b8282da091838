"""AmpAttention: differential-amplifier-inspired attention with a CMRR loss.

From "Differential Amplifier-Inspired AmpAttention for Multi-View Robotic Manipulation" (RVAF),
§III-C, built on the Differential Transformer (Ye et al., 2024). Torch is the only dependency.

    >>> import torch, ampattention
    >>> layer = ampattention.AmpAttention(dim=256, heads=4)   # 4 pairs = 8 standard heads
    >>> y = layer(torch.randn(2, 100, 256))                    # (b, n, d) -> (b, n, d)
    >>> aux = ampattention.cmrr_loss(layer)                    # add α2·aux to the task loss
"""

import importlib.metadata

from ampattention.amp_attention import KERNELS, VARIANTS, AmpAttention, Kernel, Variant
from ampattention.attend import (
    differential_maps_reference,
    differential_maps_sdpa,
    standard_attention_reference,
    standard_attention_sdpa,
)
from ampattention.cmrr import cmrr_hinge, cmrr_loss
from ampattention.convert import convert
from ampattention.lambda_schedule import differential_lambda, lambda_init_for_depth
from ampattention.multihead import MultiheadAmpAttention

__version__ = importlib.metadata.version("ampattention")

__all__ = [
    "KERNELS",
    "VARIANTS",
    "AmpAttention",
    "Kernel",
    "MultiheadAmpAttention",
    "Variant",
    "cmrr_hinge",
    "cmrr_loss",
    "convert",
    "differential_lambda",
    "differential_maps_reference",
    "differential_maps_sdpa",
    "lambda_init_for_depth",
    "standard_attention_reference",
    "standard_attention_sdpa",
]
