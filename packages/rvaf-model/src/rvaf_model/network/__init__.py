"""The RVAF network (paper §III): ``model.RVAFModel`` and its parts.

``model``: the coarse-to-fine stages over virtual views, the losses of a batch with targets
(``forward``) and the prediction (``predict``). ``stage_network``: one stage's multi-view
transformer; ``blocks``: its task-guided intra-view and inter-view AmpAttention blocks;
``upsampling``, ``multires_upsampling``: the heatmap heads; ``visual_fusion``: RVAF++'s fusion
of SAM2 features into the tokens; ``action_head``: rotation, gripper and collision;
``heatmap_point``: heatmaps to a point; ``batch``: the model's input; ``targets`` and
``losses``: what the heads are trained towards and how; ``reference_paths``: the switch to the
plain modules behind the fast paths.

Builds on ``rvaf_model.config``, ``rvaf_model.encoders`` and ``rvaf_model.geometry``.
"""
