"""The RVAF policy (paper §III), built on ``ampattention``: virtual views of the fused point
cloud, task-guided intra-view and inter-view AmpAttention, RVT-2-style heads with
coarse-to-fine stages, training, inference, and RVAF++ (SAM2 features with LoRA).

Public entry points, re-exported here:

- ``RVAFConfig``, ``Sam2Settings`` and ``preset(name)`` (``paper``, ``quickstart``, ``tiny`` and
  their ``_plus`` variants): the model's frozen configuration (``rvaf_model.config``);
- ``RVAFModel``: the network (``rvaf_model.network.model``);
- ``train(config, TrainOptions(...))`` → ``TrainResult`` (``rvaf_model.training.loop``);
- ``RVAFPolicy.from_checkpoint(path)``: a trained model behind ``rvaf_core``'s ``Policy``
  (``rvaf_model.policy``); ``load_config``, ``load_weights`` and ``save_checkpoint`` for
  checkpoints themselves, whose every fault is a ``CheckpointError``
  (``rvaf_model.checkpoint``).

Layout: subpackages in dependency order, lowest first; a module imports only from its own
subpackage or from one listed before it (``tests/rvaf_model/test_layout.py`` holds the tree to
it, function-local imports included):

1. ``rvaf_model.config``: the configuration (a module);
2. ``rvaf_model.encoders``: pretrained text and SAM2 image encoders, read from disk;
3. ``rvaf_model.geometry``: the fused point cloud and the virtual-view renderer;
4. ``rvaf_model.network``: the RVAF network, its heads, targets and losses;
5. ``rvaf_model.checkpoint``: checkpoint directories, RVAF++ adapters included;
6. ``rvaf_model.training``: the training loop and its data;
7. ``rvaf_model.policy``: the policy for inference (a module);
8. ``rvaf_model.analysis``: attention analysis of a trained model.

This file sits above them all and nothing inside ``rvaf_model`` imports it.
"""

import importlib.metadata

from rvaf_model.checkpoint.directory import load_config, load_weights, save_checkpoint
from rvaf_model.checkpoint.files import CheckpointError
from rvaf_model.config import RVAFConfig, Sam2Settings, preset
from rvaf_model.network.model import RVAFModel
from rvaf_model.policy import RVAFPolicy
from rvaf_model.training.loop import TrainOptions, TrainResult, train

__version__ = importlib.metadata.version("rvaf-model")

__all__ = [
    "CheckpointError",
    "RVAFConfig",
    "RVAFModel",
    "RVAFPolicy",
    "Sam2Settings",
    "TrainOptions",
    "TrainResult",
    "load_config",
    "load_weights",
    "preset",
    "save_checkpoint",
    "train",
]
