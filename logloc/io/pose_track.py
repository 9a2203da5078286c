"""A pose track: timed poses of one frame, interpolated at image stamps (linear + slerp),
never past a bounded gap."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from logloc.io.pose_samples import F64
from logloc.types import Pose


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
