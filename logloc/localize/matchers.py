"""How query frames find their map images: one Matcher per localize run.

A matcher is fed batches of query frames (a token, the frame's descriptor, its stream:
one per query log and camera, so two robots' frames never share a sequence) and gives back
matches as they become ready: at once for single frames, up to half a window later for
two-sided sequences. ``finish`` gives the matches still waiting at the end of the log.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from logloc.localize.search import NNIndex
from logloc.localize.sequence.camera import CameraSequencer

Token = TypeVar("Token")
Stream = Hashable


@dataclass(frozen=True)
class Match(Generic[Token]):
    """A query frame's map images (``indices``, best first) with their exact distances;
    ``score`` is the sequence's own score (None for a single-frame match)."""

    token: Token
    vec: NDArray[np.float32]
    distances: NDArray[np.float32]
    indices: NDArray[np.int64]
    score: float | None = None


@dataclass(frozen=True)
class Query(Generic[Token]):
    token: Token
    stream: Stream  # (query camera, query log): frames of one stream form sequences
    camera: str  # the query camera, whose map camera's index answers it
    stamp_ns: int
    odometry_xyz: NDArray[np.float64] | None = None


class Matcher(Protocol[Token]):
    def push(self, queries: Sequence[Query[Token]], vecs: NDArray[np.float32]) -> list[Match[Token]]: ...

    def finish(self) -> list[Match[Token]]: ...


class SingleFrameMatcher(Generic[Token]):
    """Each frame's top-k map images by descriptor distance, in the order the frames came."""

    def __init__(self, index_of: Callable[[str], NNIndex], top_k: int) -> None:
        self.index_of = index_of
        self.top_k = top_k

    def push(self, queries: Sequence[Query[Token]], vecs: NDArray[np.float32]) -> list[Match[Token]]:
        by_cam: dict[str, list[int]] = defaultdict(list)
        for i, q in enumerate(queries):
            by_cam[q.camera].append(i)
        found: dict[int, tuple[NDArray[np.float32], NDArray[np.int64]]] = {}
        for cam, rows in by_cam.items():  # one search per map index, not per frame
            d, idx = self.index_of(cam).search(vecs[rows], self.top_k)
            for j, r in enumerate(rows):
                found[r] = (d[j], idx[j])
        return [Match(q.token, vecs[i], *found[i]) for i, q in enumerate(queries)]

    def finish(self) -> list[Match[Token]]:
        return []


class SequenceMatcher(Generic[Token]):
    """Sequence matching per stream (logloc.localize.sequence): each frame's distances to the
    whole map go to its stream's sequencer, which answers when the frame's window is full."""

    def __init__(self, index_of: Callable[[str], NNIndex], sequencer_for: Callable[[str], CameraSequencer[Token]],
                 top_k: int) -> None:
        self.index_of = index_of
        self.sequencer_for = sequencer_for
        self.top_k = top_k
        self.sequencers: dict[Stream, CameraSequencer[Token]] = {}

    def _sequencer(self, q: Query[Token]) -> CameraSequencer[Token]:
        if q.stream not in self.sequencers:
            self.sequencers[q.stream] = self.sequencer_for(q.camera)
        return self.sequencers[q.stream]

    def push(self, queries: Sequence[Query[Token]], vecs: NDArray[np.float32]) -> list[Match[Token]]:
        by_stream: dict[Stream, list[int]] = defaultdict(list)
        for i, q in enumerate(queries):
            by_stream[q.stream].append(i)
        ready: list[Match[Token]] = []
        for rows in by_stream.values():
            first = queries[rows[0]]
            # only each frame's window of rows is kept; two-sided results come half a window late
            _, _, full = self.index_of(first.camera).search_rows(vecs[rows], 1)
            seq = self._sequencer(first)
            for j, r in enumerate(rows):
                q = queries[r]
                for s in seq.push(q.token, vecs[r], full[j], q.stamp_ns, self.top_k, q.odometry_xyz):
                    ready.append(Match(s.token, s.vec, s.distances, s.indices, s.score))
        return ready

    def finish(self) -> list[Match[Token]]:
        out: list[Match[Token]] = []
        for seq in self.sequencers.values():
            out += [Match(s.token, s.vec, s.distances, s.indices, s.score) for s in seq.finish(self.top_k)]
        return out
