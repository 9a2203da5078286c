"""Tuple mining: positives across traversals, negatives beyond 25 m, routes, hard negatives."""

from __future__ import annotations

import numpy as np
import pytest

from logloc.errors import UsageError
from logloc.training.data import Traversal
from logloc.training.mining import FramePool, TupleMiner


def line_traversal(name: str, n: int, step_m: float = 2.0, offset_m: float = 0.0,
                   backwards: bool = False) -> Traversal:
    x = offset_m + step_m * np.arange(n, dtype=np.float64)
    centres = np.stack([x, np.zeros(n), np.zeros(n)], axis=1)
    forward = np.array([-1.0 if backwards else 1.0, 0.0, 0.0])
    return Traversal(name, np.zeros((n, 8, 8, 3), np.uint8), np.zeros((n, 8, 8), np.uint8),
                     centres, np.tile(forward, (n, 1)), np.ones(n, dtype=bool))


def test_positives_are_near_and_from_another_traversal() -> None:
    pool = FramePool([[line_traversal("a", 30), line_traversal("b", 30, offset_m=1.0)]])
    cand = pool.positive_candidates(10, radius_m=5.0, max_heading_deg=30.0)
    assert cand.size > 0
    assert np.all(pool.trav[cand] == 1)
    assert np.all(np.abs(pool.centres[cand, 0] - pool.centres[10, 0]) <= 5.0)
    neg = pool.negative_candidates(10, 25.0)
    assert np.all(np.abs(pool.centres[neg, 0] - pool.centres[10, 0]) > 25.0)


def test_heading_routes_and_held_out_frames() -> None:
    reverse = line_traversal("rev", 30, backwards=True)
    pool = FramePool([[line_traversal("a", 30), reverse], [line_traversal("other", 30)]],
                     val_fraction=0.2)
    # The reverse traversal faces the other way: never a positive; the other route is
    # at the same coordinates but another place: never a positive, always a negative.
    assert pool.positive_candidates(5, 5.0, 30.0).size == 0
    other = np.flatnonzero(pool.route == 1)
    assert set(other[~pool.val[other]]) <= set(pool.negative_candidates(5, 25.0))
    # The last 20% of each traversal are held out: neither anchors, positives nor negatives.
    assert pool.val.sum() == 18
    assert not set(np.flatnonzero(pool.val)) & set(pool.negative_candidates(5, 25.0))
    with pytest.raises(UsageError, match="no training tuple"):
        TupleMiner(pool, 5.0, 30.0, 25.0, 3, 100)


def test_mine_takes_hardest_negatives_and_best_positive() -> None:
    pool = FramePool([[line_traversal("a", 40), line_traversal("b", 40)]])
    miner = TupleMiner(pool, pos_radius_m=5.0, max_heading_deg=30.0, neg_radius_m=25.0,
                       num_negatives=3, neg_pool=1000)
    rng = np.random.default_rng(0)
    emb = rng.normal(size=(len(pool), 16)).astype(np.float32)
    anchor = 5
    far = pool.negative_candidates(anchor, 25.0)
    hard = far[[3, 7, 11]]
    emb[hard] = emb[anchor] + 0.01 * np.arange(1, 4)[:, None]
    positives = miner.positives[anchor]
    emb[positives[-1]] = emb[anchor]
    t = miner.mine(anchor, emb, rng)
    assert t.anchor == anchor
    assert t.positive == positives[-1]
    assert list(t.negatives) == list(hard)
    # No embeddings yet: the positive nearest in metres, random far negatives.
    t0 = miner.mine(anchor, None, rng)
    assert t0.positive == anchor + 40  # same place in traversal b
    assert all(n in set(far) for n in t0.negatives)
