"""The TF tree: transforms from /tf and /tf_static as interpolated tracks per edge, looked up
as world_from_frame chains (static edges at any time, dynamic ones within a bounded gap)."""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from logloc.geometry import quat_multiply, quat_to_matrix
from logloc.io.pose_samples import F64, PoseSample, normalize_frame
from logloc.io.pose_track import PoseTrack
from logloc.types import Pose

log = logging.getLogger(__name__)



class _Edge:
    __slots__ = ("parent", "static", "track")

    def __init__(self, parent: str) -> None:
        self.parent = parent
        self.static: Pose | None = None
        self.track: PoseTrack | None = None


def _compose(
    a: tuple[F64, F64], b: tuple[F64, F64]
) -> tuple[F64, F64]:
    """Row-wise a @ b for (q (N, 4), t (N, 3)) batches."""
    qa, ta = a
    qb, tb = b
    r_a = quat_to_matrix(qa)
    return quat_multiply(qa, qb), np.einsum("nij,nj->ni", r_a, tb) + ta


def _invert(a: tuple[F64, F64]) -> tuple[F64, F64]:
    q, t = a
    q_inv = q * np.array([1.0, -1.0, -1.0, -1.0])
    return q_inv, -np.einsum("nij,nj->ni", quat_to_matrix(q_inv), t)


class TfBuffer:
    """A TF tree: frames form a forest, each child has one parent edge.

    Static edges hold one transform (a later static sample replaces it); dynamic edges a
    :class:`PoseTrack`. An edge that has dynamic samples uses them and ignores a static
    value. A second, different parent for a child, or an edge that would close a cycle,
    is dropped with a warning (once per pair).
    """

    def __init__(self) -> None:
        self._edges: dict[str, _Edge] = {}
        self._frames: set[str] = set()
        self._warned: set[tuple[str, str]] = set()
        self.rejected = 0

    def add(self, sample: PoseSample, static: bool = False) -> bool:
        """Add one transform; False when it was dropped (conflicting parent, cycle, no id)."""
        parent = normalize_frame(sample.parent_frame)
        child = normalize_frame(sample.child_frame)
        if not parent or not child or parent == child:
            return self._reject(parent, child, "empty or identical frame ids")
        edge = self._edges.get(child)
        if edge is None:
            if self._is_ancestor(child, parent):
                return self._reject(parent, child, f"it would close a cycle through {child!r}")
            edge = _Edge(parent)
            self._edges[child] = edge
            self._frames.update((parent, child))
        elif edge.parent != parent:
            return self._reject(
                parent, child, f"{child!r} already has parent {edge.parent!r}"
            )
        if static:
            edge.static = sample.parent_from_child
        else:
            if edge.track is None:
                edge.track = PoseTrack()
            edge.track.add(sample.stamp_ns, sample.parent_from_child)
        return True

    def add_all(self, samples: Iterable[PoseSample], static: bool = False) -> None:
        for s in samples:
            self.add(s, static)

    def _reject(self, parent: str, child: str, why: str) -> bool:
        self.rejected += 1
        if (parent, child) not in self._warned:
            self._warned.add((parent, child))
            log.warning("ignoring transform %r -> %r: %s", parent, child, why)
        return False

    def _is_ancestor(self, ancestor: str, frame: str) -> bool:
        return ancestor in self._chain(frame)

    def _chain(self, frame: str) -> list[str]:
        """``frame`` and its ancestors up to its root."""
        chain = [frame]
        edge = self._edges.get(frame)
        while edge is not None:
            chain.append(edge.parent)
            edge = self._edges.get(edge.parent)
        return chain

    def has_frame(self, frame: str) -> bool:
        return normalize_frame(frame) in self._frames

    def frames(self) -> list[str]:
        return sorted(self._frames)

    def roots(self) -> list[str]:
        """Frames with no parent, sorted."""
        return sorted(f for f in self._frames if f not in self._edges)

    def parent(self, frame: str) -> str | None:
        edge = self._edges.get(normalize_frame(frame))
        return None if edge is None else edge.parent

    def is_static(self, frame: str) -> bool:
        """True when the edge above ``frame`` has only a static transform."""
        edge = self._edges.get(normalize_frame(frame))
        return edge is not None and edge.track is None

    def _edge_batch(
        self, child: str, stamps_ns: NDArray[np.int64], max_gap_ns: int | None
    ) -> tuple[NDArray[np.bool_], F64, F64]:
        edge = self._edges[child]
        if edge.track is not None and len(edge.track):
            return edge.track.interpolate_arrays(stamps_ns, max_gap_ns)
        assert edge.static is not None
        n = len(stamps_ns)
        return (
            np.ones(n, dtype=bool),
            np.tile(edge.static.q_wxyz, (n, 1)),
            np.tile(edge.static.t_xyz, (n, 1)),
        )

    def _up(
        self, chain: Sequence[str], stamps_ns: NDArray[np.int64], max_gap_ns: int | None
    ) -> tuple[NDArray[np.bool_], F64, F64]:
        """ancestor_from_frame for chain = [frame, ..., ancestor]."""
        n = len(stamps_ns)
        valid = np.ones(n, dtype=bool)
        acc: tuple[F64, F64] | None = None
        for child in chain[:-1]:
            ok, q, t = self._edge_batch(child, stamps_ns, max_gap_ns)
            valid &= ok
            acc = (q, t) if acc is None else _compose((q, t), acc)  # parent_from_child @ acc
        if acc is None:
            acc = (np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (n, 1)), np.zeros((n, 3)))
        return valid, acc[0], acc[1]

    def lookup_arrays(
        self, target_frame: str, source_frame: str, stamps_ns: ArrayLike, max_gap_ns: int | None
    ) -> tuple[NDArray[np.bool_], F64, F64]:
        """Vectorised :meth:`lookup_many`: (valid (N,), q_wxyz (N, 4), t_xyz (N, 3)).

        Rows that are not valid hold no meaningful value.
        """
        target = normalize_frame(target_frame)
        source = normalize_frame(source_frame)
        stamps = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
        n = len(stamps)
        identity = (np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (n, 1)), np.zeros((n, 3)))
        if target not in self._frames or source not in self._frames:
            return np.zeros(n, dtype=bool), *identity
        if target == source:
            return np.ones(n, dtype=bool), *identity
        up_source = self._chain(source)
        up_target = self._chain(target)
        in_target = set(up_target)
        common = next((f for f in up_source if f in in_target), None)
        if common is None:
            return np.zeros(n, dtype=bool), *identity
        ok_s, q_s, t_s = self._up(up_source[: up_source.index(common) + 1], stamps, max_gap_ns)
        if common == target:
            return ok_s, q_s, t_s
        ok_t, q_t, t_t = self._up(up_target[: up_target.index(common) + 1], stamps, max_gap_ns)
        q, t = _compose(_invert((q_t, t_t)), (q_s, t_s))
        return ok_s & ok_t, q, t

    def lookup_many(
        self, target_frame: str, source_frame: str, stamps_ns: ArrayLike, max_gap_ns: int | None
    ) -> list[Pose | None]:
        """``target_from_source`` at each stamp; None where no path or an edge has no value.

        Each dynamic edge on the path from both frames to their common ancestor is
        interpolated at the stamp (never extrapolated, gaps bounded by ``max_gap_ns``).
        """
        valid, q, t = self.lookup_arrays(target_frame, source_frame, stamps_ns, max_gap_ns)
        return [Pose(q[i], t[i]) if valid[i] else None for i in range(len(valid))]

    def lookup(
        self, target_frame: str, source_frame: str, stamp_ns: int, max_gap_ns: int | None
    ) -> Pose | None:
        """``target_from_source`` at ``stamp_ns``, or None (see :meth:`lookup_many`)."""
        return self.lookup_many(target_frame, source_frame, [stamp_ns], max_gap_ns)[0]
