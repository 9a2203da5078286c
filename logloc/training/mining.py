"""Tuple mining from posed traversals: positives across traversals, hard negatives by embedding."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from logloc.errors import UsageError

from .data import Traversal


@dataclass(frozen=True)
class Tuple:
    """Indices into the pooled frames: one anchor, one positive, the negatives."""

    anchor: int
    positive: int
    negatives: tuple[int, ...]


class FramePool:
    """All frames of all routes, flattened, with what mining needs per frame.

    ``routes`` is a list of routes, each a list of traversals of that route (positions of
    different routes are unrelated, so frames of two routes are always negatives).
    """

    def __init__(self, routes: Sequence[Sequence[Traversal]], val_fraction: float = 0.0) -> None:
        if not routes or not any(routes):
            raise UsageError("training needs at least one traversal")
        self.traversals: list[Traversal] = []
        route_ids: list[NDArray[np.int64]] = []
        trav_ids: list[NDArray[np.int64]] = []
        val: list[NDArray[np.bool_]] = []
        for r, route in enumerate(routes):
            for trav in route:
                n = len(trav)
                t = len(self.traversals)
                self.traversals.append(trav)
                route_ids.append(np.full(n, r, dtype=np.int64))
                trav_ids.append(np.full(n, t, dtype=np.int64))
                held = np.zeros(n, dtype=bool)
                n_val = int(round(n * val_fraction))
                if n_val:
                    held[n - n_val:] = True
                val.append(held)
        self.route = np.concatenate(route_ids)
        self.trav = np.concatenate(trav_ids)
        self.val = np.concatenate(val)
        self.centres = np.concatenate([t.centres for t in self.traversals])
        self.forwards = np.concatenate([t.forwards for t in self.traversals])
        self.images = np.concatenate([t.images for t in self.traversals])
        self.labels = np.concatenate([t.labels for t in self.traversals])

    def __len__(self) -> int:
        return int(self.route.shape[0])

    def distances_from(self, index: int) -> NDArray[np.float64]:
        """Metres from frame ``index`` to every frame (inf on other routes)."""
        d = np.linalg.norm(self.centres - self.centres[index], axis=1)
        d[self.route != self.route[index]] = np.inf
        return d

    def positive_candidates(self, index: int, radius_m: float, max_heading_deg: float,
                            include_val: bool = False) -> NDArray[np.int64]:
        """Frames of other traversals of the same route, close in position and heading."""
        d = self.distances_from(index)
        cos = self.forwards @ self.forwards[index]
        ok = (d <= radius_m) & (cos >= np.cos(np.radians(max_heading_deg)))
        ok &= self.trav != self.trav[index]
        if not include_val:
            ok &= ~self.val
        return np.flatnonzero(ok)

    def negative_candidates(self, index: int, radius_m: float) -> NDArray[np.int64]:
        """Training frames farther than ``radius_m`` (any frame of another route)."""
        return np.flatnonzero((self.distances_from(index) > radius_m) & ~self.val)


class TupleMiner:
    """Anchors with at least one positive, and tuples built against cached embeddings."""

    def __init__(self, pool: FramePool, pos_radius_m: float, max_heading_deg: float,
                 neg_radius_m: float, num_negatives: int, neg_pool: int) -> None:
        self.pool = pool
        self.neg_radius_m = neg_radius_m
        self.num_negatives = num_negatives
        self.neg_pool = neg_pool
        self.positives: dict[int, NDArray[np.int64]] = {}
        for i in np.flatnonzero(~pool.val):
            cand = pool.positive_candidates(int(i), pos_radius_m, max_heading_deg)
            if cand.size:
                self.positives[int(i)] = cand
        self.anchors = np.array(sorted(self.positives), dtype=np.int64)
        if self.anchors.size == 0:
            raise UsageError(
                f"no training tuple: no frame has a frame of another traversal within "
                f"{pos_radius_m} m and {max_heading_deg} deg (give two or more traversals "
                "of the same route)")

    def mine(self, anchor: int, embeddings: NDArray[np.float32] | None,
             rng: np.random.Generator) -> Tuple:
        """The best positive (nearest in embedding) and the hardest sampled negatives.

        With no embeddings yet, the positive is the nearest in metres and negatives random.
        """
        pos = self.positives[anchor]
        neg = self.pool.negative_candidates(anchor, self.neg_radius_m)
        if neg.size == 0:
            raise UsageError(f"no negative farther than {self.neg_radius_m} m for frame {anchor}")
        if neg.size > self.neg_pool:
            neg = rng.choice(neg, self.neg_pool, replace=False)
        if embeddings is None:
            d_metres = np.linalg.norm(self.pool.centres[pos] - self.pool.centres[anchor], axis=1)
            positive = int(pos[np.argmin(d_metres)])
            take = rng.choice(neg, min(self.num_negatives, neg.size), replace=False)
        else:
            a = embeddings[anchor]
            positive = int(pos[np.argmin(np.linalg.norm(embeddings[pos] - a, axis=1))])
            d_neg = np.linalg.norm(embeddings[neg] - a, axis=1)
            take = neg[np.argsort(d_neg, kind="stable")[: self.num_negatives]]
        negatives = [int(n) for n in take]
        while len(negatives) < self.num_negatives:  # fewer candidates than asked: repeat
            negatives.append(negatives[len(negatives) % len(take)])
        return Tuple(int(anchor), positive, tuple(negatives))
