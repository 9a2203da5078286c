"""Hierarchical localization's second step: local features, camera models, map structure
(depth lifting, triangulation from known poses) and absolute pose."""
