"""Variable-speed sequence search: paths that may change speed, stop and restart at any frame.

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

import numpy as np
from numpy.typing import NDArray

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

    def push(self, z: NDArray[np.float32], advance: float, still: bool,
             drift: float | None = None) -> NDArray[np.float32]:
        """Add a frame's (M,) normalised distances, the cells its clock advanced since the
        frame before, and whether it was taken at a stop; returns every cell's score (the
        best path's weighted mean normalised distance; +inf in the gaps), lower is better."""
        z = np.where(self.valid, z, np.inf).astype(np.float32)
        directions = (True, False) if self.reverse else (True,)
        if self._paths is None:
            self._paths = [z.copy() for _ in directions]
            self.weight = 1.0
        else:
            # Paths live on whole cells: a query faster than the map's images (its clock
            # advances less than a cell a frame) stays where it is until a cell's worth of
            # travel has added up, then moves by that at the speeds allowed.
            self._pending += max(advance, 0.0)
            if self._pending < 1.0 - 1e-6:  # (a clock summed in floats is a hair short of a cell)
                bands = [(0, 0, 0.0)]
            else:
                bands = self._bands(self._pending, still, drift)
                self._pending = 0.0
            new = []
            for forward, s in zip(directions, self._paths, strict=True):
                best = np.zeros_like(s)  # a fresh start: an average past
                for lo, hi, cost in bands:
                    np.minimum(best, predecessors_min(s, lo, hi, forward) + np.float32(cost), out=best)
                new.append(z + np.float32(self.gamma) * best)
            self._paths = new
            self.weight = 1.0 + self.gamma * self.weight
        out = self._paths[0] if len(self._paths) == 1 else np.minimum(self._paths[0], self._paths[1])
        return (out / np.float32(self.weight)).astype(np.float32)
