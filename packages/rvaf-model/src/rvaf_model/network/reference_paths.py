"""A switch between the model's fast paths and the plain PyTorch modules they stand for.

Some layers compute the same function in a faster way than the obvious module call: the
patch embedding as one matrix product over flattened patches instead of a strided
convolution (``stage_network.PatchConv2d``), the upsampling head's 1×1 convolutions as one
product over the pixels (``upsampling.ConvexUpsampleHead``), the feed-forward's gated GELU with
a backward that writes its input gradient's halves in place (``blocks.GEGLUFeedForward``).
Inside ``with reference_paths():`` they run their reference path instead, so that tests can
hold the whole model's loss and gradients on the fast paths to those on the reference paths.
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Iterator

_reference = contextvars.ContextVar("rvaf_model_reference_paths", default=False)


@contextlib.contextmanager
def reference_paths() -> Iterator[None]:
    """Run the reference path of every layer that has a fast one, within the block."""
    token = _reference.set(True)
    try:
        yield
    finally:
        _reference.reset(token)


def use_reference() -> bool:
    """Whether the current code runs inside ``reference_paths()``."""
    return _reference.get()
