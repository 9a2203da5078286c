"""One query camera's sequence matching as ``localize`` runs it (over a RouteSearch).

Fed each frame's descriptor and distance row, a :class:`CameraSequencer` detects stops,
keeps the query's odometry distance and returns results with exact distances.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Generic

import numpy as np
from numpy.typing import NDArray

from logloc.descriptors import pairwise_distances
from logloc.localize.sequence.config import MapRoute, SequenceConfig, SequenceMatch, Token
from logloc.localize.sequence.search import RouteSearch


@dataclass
class SequencedFrame(Generic[Token]):
    """A query frame's sequence result with its map images' exact single-frame distances."""

    token: Token
    vec: NDArray[np.float32]
    indices: NDArray[np.int64]
    distances: NDArray[np.float32]
    score: float


class CameraSequencer(Generic[Token]):
    """Sequence matching of one query camera against one map camera, as ``localize`` uses it:
    fed each frame's descriptor and distance row, it yields results with exact distances.

    Holds the matcher, the previous descriptor (stop detection) and the query's travelled
    odometry distance; nothing per frame beyond the matcher's window.
    """

    def __init__(self, config: SequenceConfig, descriptors: NDArray[np.float32], metric: str,
                 positions: NDArray[np.float64], stamps_ns: NDArray[np.int64],
                 traversal: NDArray[np.int64] | None = None) -> None:

        self._pairwise = pairwise_distances
        self.metric = metric
        self.descriptors = descriptors
        step = _median_step_distance(descriptors, metric, traversal, stamps_ns)
        self.route = MapRoute.from_poses(positions, stamps_ns, traversal, step_distance=step)
        self.matcher: RouteSearch[tuple[Token, NDArray[np.float32]]] = RouteSearch(config, self.route)
        self._prev: NDArray[np.float32] | None = None
        self._odo_pos: NDArray[np.float64] | None = None
        self._odo_m = 0.0

    def _ready(self, matches: list[SequenceMatch[tuple[Token, NDArray[np.float32]]]]) -> list[SequencedFrame[Token]]:
        out: list[SequencedFrame[Token]] = []
        for r in matches:
            token, vec = r.token
            d = self._pairwise(vec[None, :], self.descriptors[r.indices], self.metric)[0].astype(np.float32)
            out.append(SequencedFrame(token, vec, r.indices, d, r.score))
        return out

    def push(self, token: Token, vec: NDArray[np.float32], row: NDArray[np.float32], stamp_ns: int, k: int,
             odometry_xyz: NDArray[np.float64] | None = None) -> list[SequencedFrame[Token]]:
        """One query frame: its descriptor, its (N,) distances to the map camera's images,
        stamp and odometry position (if any). Returns the frames now matched."""
        still = self._still(vec)
        self._prev = np.asarray(vec, np.float32)
        odo: float | None = None
        if odometry_xyz is not None:
            p = np.asarray(odometry_xyz, np.float64)
            if self._odo_pos is not None:
                self._odo_m += float(np.linalg.norm(p - self._odo_pos))
            self._odo_pos = p
            odo = self._odo_m
        return self._ready(self.matcher.push((token, self._prev), row, stamp_ns, k=k, still=still, odometry_m=odo))

    def _still(self, vec: NDArray[np.float32]) -> bool:
        """Whether the camera stood still since the frame before: its descriptor moved less
        than ``stop_ratio`` of the map's median step between neighbouring images."""
        ratio = self.matcher.config.stop_ratio
        if self._prev is None or ratio <= 0 or self.route.step_distance <= 0:
            return False
        dist = float(self._pairwise(np.asarray(vec, np.float32)[None, :], self._prev[None, :], self.metric)[0, 0])
        return dist < ratio * self.route.step_distance

    def finish(self, k: int) -> list[SequencedFrame[Token]]:
        return self._ready(self.matcher.finish(k=k))


def _median_step_distance(descriptors: NDArray[np.float32], metric: str, traversal: NDArray[np.int64] | None,
                          stamps_ns: NDArray[np.int64], sample: int = 2000) -> float:
    """Median descriptor distance between consecutive map images of a traversal."""
    n = descriptors.shape[0]
    if n < 2:
        return 0.0
    trav = np.zeros(n, np.int64) if traversal is None else np.asarray(traversal, np.int64)
    order = np.lexsort((np.asarray(stamps_ns), trav))
    pairs = np.flatnonzero(trav[order][1:] == trav[order][:-1])
    if pairs.size == 0:
        return 0.0
    pairs = pairs[:: max(1, pairs.size // sample)]
    a = descriptors[order[pairs]].astype(np.float64)
    b = descriptors[order[pairs + 1]].astype(np.float64)
    d = np.abs(a - b).sum(1) if metric == "l1" else np.sqrt(((a - b) ** 2).sum(1))
    d = d[d > 0]
    return float(np.median(d)) if d.size else 0.0
