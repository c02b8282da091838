"""Looking inside a trained model: ``attention`` captures the AmpAttention maps, measures the
attention mass on task-relevant and irrelevant regions (TRR/TIR) and draws them.

Builds on ``rvaf_model.network`` and ``rvaf_model.geometry``; nothing in ``rvaf_model`` imports
it.
"""
