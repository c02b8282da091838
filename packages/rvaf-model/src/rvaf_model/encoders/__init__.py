"""The pretrained encoders RVAF reads from disk and never downloads.

``text_encoder``: the frozen instruction encoders (all-MiniLM-L6-v2 from its wheel, BERT, CLIP's
text tower) that turn an instruction into token embeddings. ``sam2_weights``: SAM2 image-encoder
weights found and loaded offline, and their fingerprint. ``sam2_encoder``: RVAF++'s image
encoder, SAM2's Hiera and FPN with LoRA (paper §III-F), whose features the network fuses.

Builds on ``rvaf_model.config`` only.
"""
