"""Training RVAF: ``loop.train`` (one CPU process, or DDP under ``torchrun``) with its options
``loop.TrainOptions``; ``data``: a dataset's samples and their collation into a batch, and the
observation-to-input conversion the policy shares; ``augmentation``: the per-sample SE(3)
perturbation; ``schedule``: the learning-rate schedule.

Builds on ``rvaf_model.config``, ``encoders``, ``geometry``, ``network`` and ``checkpoint``.
"""
