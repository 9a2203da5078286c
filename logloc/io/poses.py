"""Pose sources: pose/TF messages to samples, pose tracks with interpolation, a TF buffer."""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from logloc.errors import PoseError
from logloc.geometry import quat_multiply, quat_to_matrix
from logloc.io import msg as _msg
from logloc.io.msg import POSE_TYPES, TF_TYPES, TRANSFORM_STAMPED, canonical_type, get, has
from logloc.types import Pose

log = logging.getLogger(__name__)

F64 = NDArray[np.float64]

# Stands in for the rotation of a message whose pose field is missing altogether.
_MISSING: Any = object()

# Every message type that pose_samples understands: per-topic poses and transforms.
POSE_TOPIC_TYPES: frozenset[str] = POSE_TYPES | TF_TYPES | frozenset({TRANSFORM_STAMPED})

__all__ = [
    "POSE_TOPIC_TYPES",
    "POSE_TYPES",
    "TF_TYPES",
    "PoseSample",
    "PoseSource",
    "PoseTrack",
    "TfBuffer",
    "is_static_tf_topic",
    "normalize_frame",
    "pose_samples",
]


def normalize_frame(frame: str) -> str:
    """Frame id without ROS 1's leading '/' (so '/world' and 'world' are one frame)."""
    return frame.strip().lstrip("/")


def is_static_tf_topic(topic: str) -> bool:
    """True for '/tf_static' (and namespaced '/robot/tf_static'): transforms that never change."""
    return topic.rstrip("/").rsplit("/", 1)[-1] == "tf_static"


@dataclass(frozen=True)
class PoseSample:
    """One transform at a time: ``parent_from_child`` maps child coordinates into the parent.

    ``child_frame`` is "" for pose messages that do not name the body they describe
    (PoseStamped, PoseInFrame): the body is the topic itself.
    """

    stamp_ns: int
    parent_frame: str
    child_frame: str
    parent_from_child: Pose


@dataclass(frozen=True)
class PoseSource:
    """A topic of a log that carries poses or transforms, as ``logloc info`` lists them."""

    topic: str
    type_name: str
    count: int

    @property
    def kind(self) -> str:
        """'tf' for transform topics (TF tree), 'pose' for per-topic pose streams."""
        name = canonical_type(self.type_name)
        return "tf" if name in TF_TYPES or name == TRANSFORM_STAMPED else "pose"


# --------------------------------------------------------------------------- messages


def _vec3(v: Any) -> tuple[float, float, float]:
    if v is None:
        return (0.0, 0.0, 0.0)
    return (float(get(v, "x", 0.0) or 0.0), float(get(v, "y", 0.0) or 0.0),
            float(get(v, "z", 0.0) or 0.0))


def _quat_wxyz(q: Any) -> tuple[float, float, float, float]:
    # An absent orientation means identity (Foxglove omits default fields); a present one
    # that is all zeros is a broken message and is rejected by the caller.
    if q is None:
        return (1.0, 0.0, 0.0, 0.0)
    return (float(get(q, "w", 0.0) or 0.0), float(get(q, "x", 0.0) or 0.0),
            float(get(q, "y", 0.0) or 0.0), float(get(q, "z", 0.0) or 0.0))


def _field(msg: Any, name: str) -> Any:
    """Sub-message ``name``, or None when it is absent (protobuf unset fields included)."""
    if not has(msg, name):
        return None
    return get(msg, name)


def _make_pose(translation: Any, rotation: Any) -> Pose | str:
    """The Pose, or a short reason why the numbers cannot make one."""
    t = _vec3(translation)
    q = _quat_wxyz(rotation)
    if not all(math.isfinite(v) for v in t):
        return f"non-finite translation {t}"
    if not all(math.isfinite(v) for v in q):
        return f"non-finite quaternion (w, x, y, z) = {q}"
    norm = math.sqrt(sum(v * v for v in q))
    if norm < 1e-12:
        return "zero quaternion"
    if not math.isfinite(norm):  # finite components whose squares overflow
        return f"quaternion too large to normalise (w, x, y, z) = {q}"
    return Pose(np.array(q), np.array(t))


def _stamp(msg: Any) -> int:
    stamp = _msg.header_stamp_ns(msg)
    return 0 if stamp is None else stamp


def _raw_samples(type_name: str, msg: Any) -> list[tuple[int, str, str, Any, Any]]:
    """(stamp_ns, parent, child, translation, rotation) per transform in the message."""
    if type_name in (_msg.POSE_STAMPED, _msg.POSE_COV_STAMPED, _msg.ODOMETRY):
        pose = get(msg, "pose")
        if type_name != _msg.POSE_STAMPED and pose is not None:
            pose = get(pose, "pose")  # the *WithCovariance wrapper
        child = str(get(msg, "child_frame_id", "") or "") if type_name == _msg.ODOMETRY else ""
        if pose is None:
            return [(_stamp(msg), _msg.frame_id(msg), child, None, _MISSING)]
        return [(_stamp(msg), _msg.frame_id(msg), child,
                 _field(pose, "position"), _field(pose, "orientation"))]
    if type_name in (_msg.FOXGLOVE_POSE_IN_FRAME, _msg.FOXGLOVE_POSES_IN_FRAME):
        if type_name == _msg.FOXGLOVE_POSES_IN_FRAME:
            # PosesInFrame is a path (all poses share one stamp); the first pose is the one
            # that describes "now", the rest would collide at the same stamp in a track.
            poses = list(get(msg, "poses", None) or [])
            pose = poses[0] if poses else None
            if pose is None:
                return []
        else:
            pose = _field(msg, "pose")
        stamp = _msg.stamp_to_ns(get(msg, "timestamp"))
        frame = str(get(msg, "frame_id", "") or "")
        if pose is None:  # an unset pose is the identity pose, as Foxglove draws it
            return [(stamp, frame, "", None, None)]
        return [(stamp, frame, "", _field(pose, "position"), _field(pose, "orientation"))]
    if type_name == _msg.TF_MESSAGE:
        out: list[tuple[int, str, str, Any, Any]] = []
        for ts in get(msg, "transforms", None) or []:
            out.extend(_raw_samples(TRANSFORM_STAMPED, ts))
        return out
    if type_name == TRANSFORM_STAMPED:
        tf = get(msg, "transform")
        if tf is None:
            return [(_stamp(msg), _msg.frame_id(msg), str(get(msg, "child_frame_id", "") or ""),
                     None, _MISSING)]
        return [(_stamp(msg), _msg.frame_id(msg), str(get(msg, "child_frame_id", "") or ""),
                 _field(tf, "translation"), _field(tf, "rotation"))]
    if type_name == _msg.FOXGLOVE_FRAME_TRANSFORM:
        return [(_msg.stamp_to_ns(get(msg, "timestamp")),
                 str(get(msg, "parent_frame_id", "") or ""),
                 str(get(msg, "child_frame_id", "") or ""),
                 _field(msg, "translation"), _field(msg, "rotation"))]
    if type_name == _msg.FOXGLOVE_FRAME_TRANSFORMS:
        out = []
        for ft in get(msg, "transforms", None) or []:
            out.extend(_raw_samples(_msg.FOXGLOVE_FRAME_TRANSFORM, ft))
        return out
    raise PoseError(
        f"message type {type_name!r} carries no pose; expected one of "
        f"{', '.join(sorted(POSE_TOPIC_TYPES))}"
    )


def pose_samples(
    type_name: str, msg: Any, skipped: Counter[str] | None = None
) -> list[PoseSample]:
    """The transforms carried by one decoded pose or TF message.

    Works on messages decoded by mcap_ros2, mcap_ros1, rosbags, protobuf or from JSON.
    Frame ids lose ROS 1's leading '/'. ``foxglove.PosesInFrame`` gives only its first
    pose (the message is a path at one stamp). A transform with a zero or non-finite
    quaternion or translation is dropped: it is counted in ``skipped`` (keyed
    "parent->child") when given, else logged as a warning.

    Raises:
        PoseError: ``type_name`` is not a pose or transform type.
    """
    name = canonical_type(type_name)
    out: list[PoseSample] = []
    for stamp_ns, parent, child, translation, rotation in _raw_samples(name, msg):
        parent, child = normalize_frame(parent), normalize_frame(child)
        pose = "missing pose field" if rotation is _MISSING else _make_pose(translation, rotation)
        if isinstance(pose, str):
            key = f"{parent}->{child}"
            if skipped is not None:
                skipped[key] += 1
                log.debug("dropped %s transform %s at %d ns: %s", name, key, stamp_ns, pose)
            else:
                log.warning("dropped %s transform %s at %d ns: %s", name, key, stamp_ns, pose)
            continue
        out.append(PoseSample(stamp_ns, parent, child, pose))
    return out


# --------------------------------------------------------------------------- tracks


def _slerp_many(q0: F64, q1: F64, frac: F64) -> F64:
    """Row-wise slerp of (N, 4) unit quaternions at fractions (N,), the short way round."""
    dot = np.einsum("ij,ij->i", q0, q1)
    q1 = np.where((dot < 0.0)[:, None], -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    # Nearly parallel: the slerp weights are 0/0, and lerp is exact to rounding there.
    near = sin_theta < 1e-6
    safe = np.where(near, 1.0, sin_theta)
    w0 = np.where(near, 1.0 - frac, np.sin((1.0 - frac) * theta) / safe)
    w1 = np.where(near, frac, np.sin(frac * theta) / safe)
    q = w0[:, None] * q0 + w1[:, None] * q1
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.asarray(q, dtype=np.float64)


class PoseTrack:
    """One trajectory ``parent_from_child`` over time, interpolated linearly + slerp.

    Samples may be added in any order; they are sorted once, on the first query after an
    addition. Two samples at the same stamp keep the later-added one.
    """

    def __init__(self) -> None:
        self._pending_stamps: list[int] = []
        self._pending_q: list[F64] = []
        self._pending_t: list[F64] = []
        self._stamps = np.zeros(0, dtype=np.int64)
        self._q = np.zeros((0, 4))
        self._t = np.zeros((0, 3))

    def add(self, stamp_ns: int, pose: Pose) -> None:
        self._pending_stamps.append(int(stamp_ns))
        self._pending_q.append(pose.q_wxyz)
        self._pending_t.append(pose.t_xyz)

    def _settle(self) -> None:
        if not self._pending_stamps:
            return
        stamps = np.concatenate([self._stamps, np.asarray(self._pending_stamps, dtype=np.int64)])
        q = np.concatenate([self._q, np.stack(self._pending_q)])
        t = np.concatenate([self._t, np.stack(self._pending_t)])
        self._pending_stamps, self._pending_q, self._pending_t = [], [], []
        order = np.argsort(stamps, kind="stable")
        stamps, q, t = stamps[order], q[order], t[order]
        # Keep the last of each run of equal stamps (stable sort kept insertion order).
        keep = np.ones(len(stamps), dtype=bool)
        keep[:-1] = stamps[1:] != stamps[:-1]
        self._stamps, self._q, self._t = stamps[keep], q[keep], t[keep]

    def __len__(self) -> int:
        self._settle()
        return len(self._stamps)

    @property
    def stamps_ns(self) -> NDArray[np.int64]:
        """Sorted sample stamps (read-only view)."""
        self._settle()
        v = self._stamps.view()
        v.setflags(write=False)
        return v

    def positions(self) -> F64:
        """(N, 3) translations in stamp order."""
        self._settle()
        return self._t.copy()

    def quaternions(self) -> F64:
        """(N, 4) quaternions (w, x, y, z) in stamp order."""
        self._settle()
        return self._q.copy()

    def poses(self) -> list[tuple[int, Pose]]:
        """(stamp_ns, pose) for every sample, in stamp order."""
        self._settle()
        return [
            (int(s), Pose(q, t)) for s, q, t in zip(self._stamps, self._q, self._t, strict=True)
        ]

    def interpolate_arrays(
        self, stamps_ns: ArrayLike, max_gap_ns: int | None
    ) -> tuple[NDArray[np.bool_], F64, F64]:
        """Vectorised interpolation: (valid (N,), q_wxyz (N, 4), t_xyz (N, 3)).

        A stamp is valid when it hits a sample exactly, or lies strictly between two
        samples at most ``max_gap_ns`` apart (None: no bound). Nothing is extrapolated.
        Rows that are not valid hold the identity.
        """
        self._settle()
        query = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
        n_q, n = len(query), len(self._stamps)
        valid = np.zeros(n_q, dtype=bool)
        q_out = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (n_q, 1))
        t_out = np.zeros((n_q, 3))
        if n == 0 or n_q == 0:
            return valid, q_out, t_out
        hi = np.searchsorted(self._stamps, query, side="left")
        hi_c = np.minimum(hi, n - 1)
        exact = (hi < n) & (self._stamps[hi_c] == query)
        q_out[exact] = self._q[hi_c[exact]]
        t_out[exact] = self._t[hi_c[exact]]
        valid |= exact
        inner = ~exact & (hi > 0) & (hi < n)
        if np.any(inner):
            i1 = hi[inner]
            i0 = i1 - 1
            gap = self._stamps[i1] - self._stamps[i0]
            ok = np.ones(len(i1), dtype=bool) if max_gap_ns is None else gap <= max_gap_ns
            idx = np.flatnonzero(inner)[ok]
            i0, i1, gap = i0[ok], i1[ok], gap[ok]
            # Differences in int64 first so ns stamps near 1.7e18 keep their precision.
            frac = (query[idx] - self._stamps[i0]).astype(np.float64) / gap.astype(np.float64)
            t_out[idx] = self._t[i0] + frac[:, None] * (self._t[i1] - self._t[i0])
            q_out[idx] = _slerp_many(self._q[i0], self._q[i1], frac)
            valid[idx] = True
        return valid, q_out, t_out

    def interpolate_many(self, stamps_ns: ArrayLike, max_gap_ns: int | None) -> list[Pose | None]:
        """:meth:`interpolate` at many stamps at once (one searchsorted for all)."""
        valid, q, t = self.interpolate_arrays(stamps_ns, max_gap_ns)
        return [Pose(q[i], t[i]) if valid[i] else None for i in range(len(valid))]

    def interpolate(self, stamp_ns: int, max_gap_ns: int | None) -> Pose | None:
        """The pose at ``stamp_ns``, or None outside [first, last] or across a longer gap."""
        return self.interpolate_many([stamp_ns], max_gap_ns)[0]


# --------------------------------------------------------------------------- TF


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
