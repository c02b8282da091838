"""Checkpoints without pickle: a directory of safetensors and JSON files, each checked against
its manifest when read.

``directory``: saving, recovering, verifying and loading a checkpoint; ``adapter``: RVAF++'s
LoRA adapter, stored without SAM2's frozen base.
"""
