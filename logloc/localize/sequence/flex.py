"""The "flex" sequence search: paths that may change speed, stop and restart at any frame.

A Viterbi search over the map's cells with forgetting (in the manner of Hansen & Browning's
HMM sequence matching, with SeqSLAM's normalised distances as the emission costs). For each
direction of travel, each cell keeps the cost of the best path ending there:

    S_t(j) = z_t(j) + gamma * min( min over the cells i a frame's advance behind j of S_{t-1}(i),
                                   0 )

where the advance from one frame to the next is what the query's clock says it travelled at
any speed between ``vmin`` and ``vmax`` times the map's speed (a penalty outside ``core``
times it), 0 also allowed for a frame taken at a stop, or the odometry's distance within its
drift; 0 is a fresh start (an average past). ``gamma = 1 - 1/length``: the path's evidence
reaches about ``length`` frames back. A path never runs from one traversal into another (the
cells between traversals are closed). Each frame costs a few sliding minima over the map's
cells, whatever the window: O(cells log advance).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

T = TypeVar("T")

# advances within this factor of the clock's (either way) cost nothing; beyond it, up to the
# velocity range, ``penalty`` per frame
CORE_FACTOR = 1.25


def window_min(a: NDArray[np.float32], width: int) -> NDArray[np.float32]:
    """out[j] = min(a[j : j + width]) with +inf beyond the end (van Herk by doubling)."""
    n = a.shape[0]
    if width <= 1:
        return a.copy()
    m = np.concatenate([a, np.full(width, np.inf, a.dtype)])
    span = 1
    while 2 * span <= width:
        np.minimum(m[:-span], m[span:], out=m[:-span])
        span *= 2
    return np.minimum(m[:n], m[width - span : width - span + n])


def predecessors_min(s: NDArray[np.float32], lo: int, hi: int, forward: bool) -> NDArray[np.float32]:
    """out[j] = min of s over the cells ``lo .. hi`` behind j in the direction of travel
    (j - hi .. j - lo forward, j + lo .. j + hi backward); +inf where none lie on the grid."""
    n = s.shape[0]
    w = hi - lo + 1
    if forward:  # s padded by hi cells of +inf in front: out[j] = min s_pad[j .. j + w - 1]
        return window_min(np.concatenate([np.full(hi, np.inf, s.dtype), s]), w)[:n]
    out = np.full(n, np.inf, s.dtype)
    if lo < n:
        out[: n - lo] = window_min(s, w)[lo:]
    return out


class FlexPaths:
    """The variable-speed search of one query camera against one map route's cells.

    Args:
        valid: (M,) cells that hold a map image (False in the gaps between traversals).
        length: the window the evidence spans (frames).
        velocities: (vmin, vmax), multiples of the clock's advance.
        penalty: cost per frame of an advance outside the core band.
        reverse: also search paths against the map's direction.
        max_jump: the largest advance a frame may make (cells; less than the gap between
            traversals, so that no path jumps from one into the next).
    """

    def __init__(self, valid: NDArray[np.bool_], length: int, velocities: tuple[float, float],
                 penalty: float, reverse: bool, max_jump: int) -> None:
        self.valid = valid
        self.gamma = 1.0 - 1.0 / max(length, 1)
        self.vmin, self.vmax = velocities
        self.penalty = float(penalty)
        self.reverse = reverse
        self.max_jump = max(1, int(max_jump))
        self.weight = 0.0  # sum of gamma^k over the frames so far: the score's normaliser
        self._paths: list[NDArray[np.float32]] | None = None  # per direction: S_t
        self._pending = 0.0  # the clock's advance (cells) not yet moved by the paths

    def _bands(self, advance: float, still: bool, drift: float | None) -> list[tuple[int, int, float]]:
        """(lo, hi, cost) bands of advances in cells; none beyond ``max_jump`` (a gap in the
        query too long to bridge: every path starts afresh)."""
        if drift is not None:  # odometry: its distance within its drift
            bands = [(int(math.floor(advance * (1 - drift))), int(math.ceil(advance * (1 + drift))), 0.0)]
        else:
            lo = int(math.floor(self.vmin * advance))
            hi = max(int(math.ceil(self.vmax * advance)), lo)
            c_lo = int(math.floor(advance / CORE_FACTOR + 0.5))
            c_hi = max(int(math.floor(advance * CORE_FACTOR + 0.5)), c_lo)
            if lo >= c_lo and hi <= c_hi:
                bands = [(c_lo, c_hi, 0.0)]
            elif self.penalty > 0:
                bands = [(c_lo, c_hi, 0.0), (lo, hi, self.penalty)]
            else:
                bands = [(lo, hi, 0.0)]
            if still and not any(lo == 0 and cost == 0 for lo, _, cost in bands):
                bands.append((0, 0, 0.0))  # standing still costs nothing at a stop
        cap = self.max_jump
        return [(lo, min(hi, cap), cost) for lo, hi, cost in bands if lo <= cap]

    def transition(self, advance: float, still: bool, drift: float | None,
                   pending: float) -> tuple[list[tuple[int, int, float]], float]:
        """The bands of one frame's step and the clock left pending after it. Paths live on
        whole cells: a query faster than the map's images (its clock advances less than a
        cell a frame) stays where it is until a cell's worth of travel has added up, then
        moves by that at the speeds allowed."""
        pending += max(advance, 0.0)
        if pending < 1.0 - 1e-6:  # (a clock summed in floats is a hair short of a cell)
            return [(0, 0, 0.0)], pending
        return self._bands(pending, still, drift), 0.0

    def step(self, paths: list[NDArray[np.float32]], bands: list[tuple[int, int, float]],
             backward_in_time: bool = False) -> list[NDArray[np.float32]]:
        """Per direction, the best continuation of each cell's path over one frame's step:
        from the cells behind it (or, backward in time, ahead of it), or a fresh start (0)."""
        out = []
        for forward, s in zip(self.directions, paths, strict=True):
            best = np.zeros_like(s)  # a fresh start: an average past
            for lo, hi, cost in bands:
                nb = predecessors_min(s, lo, hi, forward != backward_in_time)
                np.minimum(best, nb + np.float32(cost), out=best)
            out.append(best)
        return out

    @property
    def directions(self) -> tuple[bool, ...]:
        return (True, False) if self.reverse else (True,)

    def push_paths(self, z: NDArray[np.float32], advance: float, still: bool,
                   drift: float | None = None) -> tuple[list[NDArray[np.float32]], float]:
        """Add a frame (see :meth:`push`); returns each direction's path costs and their weight."""
        if self._paths is None:
            self._paths = [z.copy() for _ in self.directions]
            self.weight = 1.0
        else:
            bands, self._pending = self.transition(advance, still, drift, self._pending)
            g = np.float32(self.gamma)
            self._paths = [z + g * b for b in self.step(self._paths, bands)]
            self.weight = 1.0 + self.gamma * self.weight
        return self._paths, self.weight

    def closed(self, z: NDArray[np.float32]) -> NDArray[np.float32]:
        """A frame's row with the cells between traversals closed (+inf)."""
        return np.where(self.valid, z, np.inf).astype(np.float32)

    def push(self, z: NDArray[np.float32], advance: float, still: bool,
             drift: float | None = None) -> NDArray[np.float32]:
        """Add a frame's (M,) normalised distances, the cells its clock advanced since the
        frame before, and whether it was taken at a stop; returns every cell's score (the
        best path's weighted mean normalised distance; +inf in the gaps), lower is better."""
        paths, weight = self.push_paths(self.closed(z), advance, still, drift)
        out = paths[0] if len(paths) == 1 else np.minimum(paths[0], paths[1])
        return (out / np.float32(weight)).astype(np.float32)


@dataclass
class _Held(Generic[T]):
    token: T
    z: NDArray[np.float32]
    advance: float
    still: bool
    drift: float | None
    past: list[NDArray[np.float32]]  # the causal path costs per direction
    weight: float


class FlexTwoSided(Generic[T]):
    """The variable-speed search with the window centred: a frame's score adds to its
    causal paths the best continuation through the next ``lag`` frames (a backward pass
    over them, with the same steps and forgetting). Memory: ``lag + 1`` frames' rows."""

    def __init__(self, paths: FlexPaths, lag: int) -> None:
        self.paths = paths
        self.lag = lag
        self._held: deque[_Held[T]] = deque()

    def push(self, token: T, z: NDArray[np.float32], advance: float, still: bool,
             drift: float | None = None) -> list[tuple[T, NDArray[np.float32]]]:
        """Add a frame; returns the frames now ready (the one ``lag`` frames back) with scores."""
        zc = self.paths.closed(z)
        past, weight = self.paths.push_paths(zc, advance, still, drift)
        # (the path arrays are replaced, never changed in place, at each frame: no copies)
        self._held.append(_Held(token, zc, advance, still, drift, past, weight))
        if len(self._held) <= self.lag:
            return []
        ready = self._score(0)
        self._held.popleft()
        return [ready]

    def finish(self) -> list[tuple[T, NDArray[np.float32]]]:
        out = [self._score(i) for i in range(len(self._held))]
        self._held.clear()
        return out

    def _score(self, i: int) -> tuple[T, NDArray[np.float32]]:
        me = self._held[i]
        future = list(self._held)[i + 1 :]
        g = self.paths.gamma
        total = me.past
        weight = me.weight
        if future:
            steps = []  # the steps into each future frame, the clock pending from this frame
            pending = 0.0
            for f in future:
                bands, pending = self.paths.transition(f.advance, f.still, f.drift, pending)
                steps.append(bands)
            ahead = [future[-1].z for _ in self.paths.directions]
            for k in range(len(future) - 1, 0, -1):
                ahead = [future[k - 1].z + np.float32(g) * b for b in self.paths.step(ahead, steps[k], True)]
            nxt = self.paths.step(ahead, steps[0], True)
            total = [p + np.float32(g) * b for p, b in zip(total, nxt, strict=True)]
            weight += sum(g ** (k + 1) for k in range(len(future)))
        out = total[0] if len(total) == 1 else np.minimum(total[0], total[1])
        return me.token, (out / np.float32(weight)).astype(np.float32)
