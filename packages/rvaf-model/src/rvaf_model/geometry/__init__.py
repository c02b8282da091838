"""The scene as RVAF sees it: cameras fused into one point cloud in the unit cube
(``point_cloud``), and the orthographic virtual views rendered from that cloud
(``renderer``, RVT-2's re-rendering).

Builds on ``rvaf_core`` only (no other ``rvaf_model`` module).
"""
