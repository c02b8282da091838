"""Attention pictures for ``rvaf eval --save-predictions``: a policy wrapper whose
``diagnostics()`` add, to the policy's own heatmaps and virtual views, where each stage's
attention went.

``stage{s}/attention`` is (v, h, w) float16: the attention mass each image token receives in
the stage's last inter-view block (``rvaf_model.analysis.attention.token_attention``, absolute
values for differential heads, summing to 1 over the v·h·w tokens), the same picture the
paper's Fig. 1c and ``rvaf ablate``'s TRR/TIR are made from. It lives here, not in
``RVAFPolicy``, because capturing attention (``rvaf_model.analysis``) sits above the policy in
the model's layers, and because it runs the model once more per step: only an evaluation that
asks for predictions pays for it.

Axes: v views, h × w image tokens of a view (``config.tokens_per_side``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from rvaf_core.types import KeyframeAction, Observation


class AttentionDiagnostics:
    """Wraps an ``RVAFPolicy``: predicts exactly as it does; ``diagnostics()`` adds the
    attention maps of the latest step."""

    def __init__(self, policy: Any) -> None:
        self.policy = policy

    def reset(self) -> None:
        self.policy.reset()

    def predict(self, observation: Observation, instruction: str) -> KeyframeAction:
        return self.policy.predict(observation, instruction)

    def diagnostics(self) -> dict[str, np.ndarray]:
        from rvaf_model.analysis.attention import capture_attention

        result = dict(self.policy.diagnostics())  # RuntimeError before the first predict
        batch = self.policy.last_batch
        with torch.no_grad(), capture_attention(self.policy.model) as capture:
            self.policy.model.predict(batch)  # the same input: the same views and stage points
        for stage, blocks in enumerate(capture.stages()):
            inter = [block for block in blocks if block.kind == "inter"]
            if inter:
                mass = inter[-1].token_attention()[0]  # (v, h, w)
                result[f"stage{stage}/attention"] = mass.float().cpu().numpy().astype(np.float16)
        return result

    def __getattr__(self, name: str) -> Any:  # config, model, cameras … of the policy
        return getattr(self.policy, name)
