"""Localization: nearest-neighbour search, sequence matching, pose from the retrieved neighbours."""

from logloc.localize.pose_from_neighbours import (
    POSE_METHODS,
    neighbour_weights,
    pose_from_neighbours,
)
from logloc.localize.search import BACKENDS, DEFAULT_TOP_K, STORAGES, NNIndex, faiss_available
from logloc.localize.sequence import (
    MapRoute,
    RouteSearch,
    SequenceConfig,
    SequenceMatch,
    match_sequences,
)

__all__ = [
    "BACKENDS",
    "DEFAULT_TOP_K",
    "POSE_METHODS",
    "STORAGES",
    "MapRoute",
    "NNIndex",
    "RouteSearch",
    "SequenceConfig",
    "SequenceMatch",
    "faiss_available",
    "match_sequences",
    "neighbour_weights",
    "pose_from_neighbours",
]
