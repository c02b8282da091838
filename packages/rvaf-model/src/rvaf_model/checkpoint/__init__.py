"""Checkpoints without pickle: a directory of safetensors and JSON files, each checked against
its manifest when read.

``files``: the file names, ``CheckpointError`` and the checked reading every other module uses;
``directory``: saving, recovering, verifying, and loading a checkpoint's config and weights;
``adapter``: RVAF++'s LoRA adapter, stored without SAM2's frozen base; ``optimizer_state``:
the optimizer's state; ``training_state``: ``training.json``.

Within the subpackage ``files`` comes first and ``directory`` last (it uses all the others).
Builds on ``rvaf_model.config``; the model is only duck-typed (``state_dict``,
``image_encoder``), so nothing here imports ``rvaf_model.network``.
"""
