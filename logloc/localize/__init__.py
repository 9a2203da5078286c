"""Localization: nearest-neighbour search over map descriptors, pose from the best match."""

from logloc.localize.search import NNIndex

__all__ = ["NNIndex"]
