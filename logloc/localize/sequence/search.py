"""Streaming sequence search of one camera over one map route (RouteSearch): normalised
query x map distances, straight "lines" paths, and "flex" paths through flex.py.

The map is searched along its traversals in travelled distance (from the map images'
poses), on a grid of cells one median map spacing long, so uneven map spacing does not
bend paths; traversals (source logs) lie apart on the grid and a path never runs from one
into another. Each query frame's distances to the map (one row, a whole row only for the
frames of the window) are normalised twice before they are summed, so that every frame and
every map place weighs alike whatever the descriptor's distance scale:

1. along the map: (d - local mean) / local std over ``contrast_window`` cells (SeqSLAM's
   local contrast enhancement);
2. per map cell: against a running mean and std of that cell over the query's last
   ``column_window`` cells of travel (a place that is near to every query — a hub — no
   longer wins every sum); measured in travel, not frames, so that a query at a lower frame
   rate does not keep statistics from further back along the route.

The per-cell statistics start from the row normalisation's own mean 0 and variance 1,
worth ``column_prior`` frames: from its first few frames a cell's statistics would be
mostly the query's own match there (the true place would lose its dip) with a variance
near 0.

Two searches (``search``):

- ``flex`` (the default, sequence/flex.py): paths that may change speed, stop
  and start again at any frame, a Viterbi search with forgetting over the map's cells. It
  keeps no window of rows and costs a few sliding minima per frame; two-sided, a frame's
  causal paths are continued through the next half window by a backward pass over it.
- ``lines``: SeqSLAM's straight paths through the window; a path reads each frame's row at
  the cell its offset rounds to (optionally interpolated between the two around it,
  ``interpolate``).

A frame's match is the end of the best path. Paths run in the query's own clock: log time
by default (so a query recorded at another frame rate or with gaps is searched at the
right speeds), or frame index; speeds span ``velocities`` times the map's median speed, in
both directions unless ``reverse`` is off (a log driven the other way matches). A query
frame that looks the same as the one before (descriptor distance under ``stop_ratio`` times
the map's median step) counts as taken at a stop: a flexible path may stand still there, a
straight one is searched both with the clock standing still and running on (a stopped robot, or a scene that only looks alike:
a tunnel, fog, a station stop the map's poses record as travel). With odometry (the query's
travelled distance per frame), paths follow it within ``odometry_drift``, either direction.

Causal mode (the default) ends the window at the frame, so its match is given as the log
plays; two-sided mode centres the window, each result half a window late. Memory is the
window's rows plus two numbers per map cell, whatever the log's length.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Generic

import numpy as np
from numpy.typing import NDArray

from logloc.errors import UsageError
from logloc.localize.sequence.flex import FlexPaths, FlexTwoSided

from .config import (
    CLOCK_TIME,
    MAX_VELOCITIES,
    SEARCH_FLEX,
    MapRoute,
    SequenceConfig,
    SequenceMatch,
    Token,
)


@dataclass
class _Row(Generic[Token]):
    token: Token
    z: NDArray[np.float32]  # (M,) normalised cell distances, 0 in the gaps
    clock: float  # the query's clock (s, frames, or m of odometry), still through stops
    odometry: bool
    plain: float  # the same clock running through stops too


def local_contrast(row: NDArray[np.float64], valid: NDArray[np.bool_], window: int) -> NDArray[np.float64]:
    """(d - mean) / std over cells j-window .. j+window of one row; invalid cells are 0
    and do not count."""
    if window <= 0:
        return np.where(valid, row, 0.0)
    x = np.where(valid, row, 0.0)
    w = valid.astype(np.float64)
    pad = lambda a: np.concatenate([[0.0], np.cumsum(a)])  # noqa: E731
    c0, c1, c2 = pad(w), pad(x), pad(x * x)
    j = np.arange(row.shape[0])
    lo, hi = np.maximum(0, j - window), np.minimum(row.shape[0], j + window + 1)
    cnt = np.maximum(c0[hi] - c0[lo], 1.0)
    mean = (c1[hi] - c1[lo]) / cnt
    var = np.maximum((c2[hi] - c2[lo]) / cnt - mean * mean, 0.0)
    std = np.sqrt(var)
    ok = valid & (std > 1e-12 * (np.abs(mean) + 1.0))
    return np.where(ok, (x - mean) / np.where(ok, std, 1.0), 0.0)


class _ContrastWindows:
    """:func:`local_contrast` for one validity mask, with its windows worked out once."""

    def __init__(self, valid: NDArray[np.bool_], window: int) -> None:
        self.valid = valid
        self.window = window
        m = valid.shape[0]
        j = np.arange(m)
        self.lo, self.hi = np.maximum(0, j - window), np.minimum(m, j + window + 1)
        c0 = np.concatenate([[0.0], np.cumsum(valid)])
        self.cnt = np.maximum(c0[self.hi] - c0[self.lo], 1.0)

    def __call__(self, row: NDArray[np.float64]) -> NDArray[np.float64]:
        if self.window <= 0:
            return np.where(self.valid, row, 0.0)
        x = np.where(self.valid, row, 0.0)
        c1 = np.concatenate([[0.0], np.cumsum(x)])
        c2 = np.concatenate([[0.0], np.cumsum(x * x)])
        mean = (c1[self.hi] - c1[self.lo]) / self.cnt
        var = (c2[self.hi] - c2[self.lo]) / self.cnt - mean * mean
        std = np.sqrt(np.maximum(var, 0.0))
        ok = self.valid & (std > 1e-12 * (np.abs(mean) + 1.0))
        return np.where(ok, (x - mean) / np.where(ok, std, 1.0), 0.0)


class RouteSearch(Generic[Token]):
    """Streaming sequence matching of one camera's query frames against one map route.

    ``push`` each frame's distances to every map image in log order; it returns the matches
    now ready (causal: this frame's; two-sided: the frame ``lag`` frames back); ``finish``
    returns the rest.
    """

    def __init__(self, config: SequenceConfig, route: MapRoute) -> None:
        config.validate()
        self.config = config
        self.route = route
        self._valid = route.cell_image >= 0
        self._gather = np.where(self._valid, route.cell_image, 0)
        self._rows: deque[_Row[Token]] = deque()
        self._clock = 0.0
        self._last_stamp: int | None = None
        self._last_clocks: tuple[float, float] | None = None  # the frame before's clock and plain clock
        self._frames = 0
        m = route.cells
        self._col_mean = np.zeros(m, np.float64)
        self._col_var = np.zeros(m, np.float64)
        self._col_n = 0
        self._col_weight = 0.0
        # the previous frame's best paths: end cells, slopes, clock of each, clocks then
        self._carry: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_], float, float] | None = None
        self._plain = 0.0
        v = np.asarray(config.velocities, dtype=np.float64)
        self._velocities = np.concatenate([v, -v]) if config.reverse else v
        self._dense: dict[int, NDArray[np.float64]] = {}
        self._speeds = np.unique(np.abs(v))  # sorted, for _velocities_for
        drift = config.odometry_drift
        scales = np.linspace(1.0 - drift, 1.0 + drift, 5) if drift > 0 else np.ones(1)
        self._odo_scales = np.concatenate([scales, -scales])
        # traversals are separated by gap cells: number the runs of valid cells
        starts = self._valid & ~np.concatenate([[False], self._valid[:-1]])
        self._trav_cell = np.cumsum(starts).astype(np.int64)
        self._contrast = _ContrastWindows(self._valid, config.contrast_window)
        self._flex: FlexPaths | None = None
        self._flex2: FlexTwoSided[Token] | None = None
        self._every_cell = np.arange(m)
        if config.search == SEARCH_FLEX:
            # no advance may jump the closed cells between two traversals
            edges = np.flatnonzero(np.diff(np.r_[0, (~self._valid).astype(np.int8), 0]))
            inner = [int(b - a) for a, b in zip(edges[::2], edges[1::2], strict=True) if a > 0 and b < m]
            jump = min(inner) - 1 if inner else m
            self._flex = FlexPaths(self._valid, config.length, (float(v.min()), float(v.max())),
                                   config.flex_penalty, config.reverse, jump)
            if config.two_sided:
                self._flex2 = FlexTwoSided(self._flex, config.lag)

    def _velocities_for(self, span: float) -> NDArray[np.float64]:
        """The velocity set for a window spanning ``span`` map cells at velocity 1: the
        configured one, made denser where its steps would put a path's far end more than one
        cell from the nearest searched path (a query at a lower frame rate than the map
        spans more of the route in its window, so the same steps in speed are coarser steps
        in cells there). Cached per density."""
        v = self._speeds
        if v.shape[0] < 2 or span <= 0:
            return self._velocities
        n = int(math.ceil((v[-1] - v[0]) * span)) + 1
        if n <= v.shape[0] or float(np.diff(v).max()) * span <= 1.0:
            return self._velocities
        n = min(n, MAX_VELOCITIES)
        if n not in self._dense:
            d = np.linspace(v[0], v[-1], n)
            self._dense[n] = np.concatenate([d, -d]) if self.config.reverse else d
        return self._dense[n]

    def _normalise(self, d: NDArray[np.float32], cells: float) -> NDArray[np.float32]:
        """The frame's row normalised along the map, then per cell; ``cells``: map cells the
        query has travelled since the frame before (as its clock measures it)."""
        row = np.asarray(d, dtype=np.float64)[self._gather]
        z = self._contrast(row)
        w = self.config.column_window
        if w > 0:
            n = self._col_n
            if self.config.column_prior > 0:
                # shrunk towards the row normalisation's own mean 0 and variance 1 by
                # ``column_prior`` frames' worth of weight: from a few frames a cell's
                # statistics are mostly the query's own match there (a true place loses its
                # dip) and their variance can be near 0 (a sum of huge values)
                seen = n if not self.config.column_by_distance else self._col_weight
                b = seen / (seen + self.config.column_prior)
                out = (z - b * self._col_mean) / np.sqrt(b * self._col_var + (1 - b))
            else:
                out = (z - self._col_mean) / np.sqrt(np.maximum(self._col_var, 1e-12)) if n >= 5 else z
            if self.config.column_by_distance:
                # running statistics over the last ``w`` cells travelled, not frames (at a
                # lower frame rate as many frames span more of the route and would go
                # stale): each frame's weight decays with the distance travelled since
                self._col_weight = self._col_weight * math.exp(-max(cells, 0.0) / w) + 1.0
                a = 1.0 / self._col_weight
            else:  # exact means over the first w frames, exponential after
                a = 1.0 / min(n + 1, w)
            delta = z - self._col_mean
            self._col_mean += a * delta
            self._col_var = (1 - a) * (self._col_var + a * delta * delta)
            self._col_n = n + 1
            z = np.where(self._valid, out, 0.0)
        return z.astype(np.float32)

    def _scores(self, pos: int) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
        """(E,) best mean normalised distance of straight paths through the window ending
        (or, two-sided, centred) at each of E end cells of the frame at ``pos``, and the cells."""
        rows = list(self._rows)
        me = rows[pos]
        m = self.route.cells
        e = self.config.ends
        if 0 < e < m:
            cells = np.argpartition(me.z, e - 1)[:e]
            if self._carry is not None:
                # the paths that were best for the previous frame, carried on at their speed
                prev_cells, prev_slopes, prev_plain, prev_clock, prev_plain_clock = self._carry
                moved = np.where(prev_plain, me.plain - prev_plain_clock, me.clock - prev_clock)
                ahead = np.rint(prev_cells + prev_slopes * moved).astype(np.int64)
                cells = np.unique(np.concatenate([cells, ahead[(ahead >= 0) & (ahead < m)]]))
        else:
            cells = np.arange(m)
        cells = cells[self._valid[cells]]
        dt = np.array([r.clock - me.clock for r in rows])  # (L,) clock offsets from this frame
        # Two motion hypotheses where the window holds a frame taken for a stop: the clock
        # stood still there (the camera stopped), or it ran on (the scene only looked alike:
        # a tunnel, fog, a featureless stretch, or a stop the map's poses also record as
        # travel); each path takes the better. Without a stop in the window they are one.
        dts = [dt]
        plain_dt = np.array([r.plain - me.plain for r in rows])
        if not np.array_equal(plain_dt, dt):
            dts.append(plain_dt)
        velocities = self._velocities
        odometry = me.odometry and all(r.odometry for r in rows)
        if odometry:
            slopes = self._odo_scales / self.route.cell_m
        else:
            per_unit = self.route.speed_mps / self.route.cell_m if self.config.clock == CLOCK_TIME else 1.0
            velocities = self._velocities_for(float(np.abs(dts[-1]).max(initial=0.0)) * per_unit)
            slopes = velocities * per_unit
        means = [self._path_means(rows, cells, slopes, d) for d in dts]
        mean = np.concatenate(means) if len(means) > 1 else means[0]  # (H * V, E)
        if self.config.speed_prior > 0 and not odometry:
            prior = self.config.speed_prior * np.abs(np.log(np.abs(velocities)))
            mean = mean + np.tile(prior, len(dts))[:, None]
        best = mean.argmin(axis=0)
        score = mean[best, np.arange(cells.shape[0])].astype(np.float32)
        if 0 < e < m:
            keep = np.argpartition(score, min(e, score.shape[0]) - 1)[:e]
            v = slopes.shape[0]
            self._carry = (cells[keep].astype(np.float64), slopes[best[keep] % v], best[keep] >= v,
                           me.clock, me.plain)
        return score, cells.astype(np.int64)

    def _path_means(self, rows: list[_Row[Token]], cells: NDArray[np.int64], slopes: NDArray[np.float64],
                    dt: NDArray[np.float64]) -> NDArray[np.float32]:
        """(V, E) mean normalised distance of the straight paths at ``slopes`` (cells per
        clock unit) ending at ``cells``, the window's frames ``dt`` from the end."""
        m = self.route.cells
        exact = slopes[:, None] * dt[None, :]  # (V, L) cells from the end, fractional
        if self.config.interpolate:
            # a frame between two cells (a query rate or speed that is not the map's) reads
            # both, weighted by nearness, rather than the one its offset rounds to
            off = np.floor(exact).astype(np.int64)
            frac = (exact - off).astype(np.float32)
        else:
            off = np.rint(exact).astype(np.int64)
            frac = np.zeros_like(exact, dtype=np.float32)
        own_trav = self._trav_cell[cells][None, :]
        total = np.zeros((slopes.shape[0], cells.shape[0]), np.float32)

        def read(z: NDArray[np.float32], j: NDArray[np.int64]) -> NDArray[np.float32]:
            # outside the grid, in a gap or on another traversal counts as neutral (0 after
            # normalisation): a path never runs from one traversal into another
            jc = np.clip(j, 0, m - 1)
            own = (j == jc) & (self._trav_cell[jc] == own_trav) & self._valid[jc]
            return np.where(own, z[jc], np.float32(0.0))

        for u, r in enumerate(rows):
            j = cells[None, :] + off[:, u : u + 1]  # (V, E)
            f = frac[:, u : u + 1]
            if f.any():
                total += (1 - f) * read(r.z, j) + f * read(r.z, j + 1)
            else:
                total += read(r.z, j)
        return (total / self.config.length).astype(np.float32)

    def _match(self, pos: int, k: int) -> SequenceMatch[Token]:
        sc, cells = self._scores(pos)
        return self._ranked(self._rows[pos].token, sc, cells, k)

    def _ranked(self, token: Token, sc: NDArray[np.float32], cells: NDArray[np.int64], k: int) -> SequenceMatch[Token]:
        """The ``k`` best distinct map images of cells scored ``sc`` (lower is better)."""
        if cells.shape[0] > 4 * k + 64:  # only the best few cells can hold the k best images
            ok = self._valid[cells]
            cells, sc = cells[ok], sc[ok]
            part = np.argpartition(sc, min(4 * k + 63, sc.shape[0] - 1))[: 4 * k + 64]
            cells, sc = cells[part], sc[part]
        order = np.lexsort((cells, sc))
        images: list[int] = []
        scores: list[float] = []
        for o in order:
            img = int(self.route.cell_image[cells[o]])
            if img not in images:
                images.append(img)
                scores.append(float(sc[o]))
                if len(images) >= k:
                    break
        return SequenceMatch(token, np.asarray(images, np.int64), scores[0], np.asarray(scores, np.float32))

    def push(self, token: Token, distances: NDArray[np.float32], stamp_ns: int, *, k: int = 1,
             still: bool = False, odometry_m: float | None = None) -> list[SequenceMatch[Token]]:
        """Add one query frame: its (N,) distances to the map images, its stamp, whether it
        looks the same as the frame before (``still``), and its odometry distance if any.
        Returns the matches now ready, each with up to ``k`` map images."""
        d = np.asarray(distances, dtype=np.float32).reshape(-1)
        if d.shape[0] != len(self.route):
            raise UsageError(f"distance row of {d.shape[0]} map images for a route of {len(self.route)}")
        if odometry_m is not None:
            clock = plain = float(odometry_m)
            per_cell = self.route.cell_m
        else:
            if self._last_stamp is not None:
                tick = (stamp_ns - self._last_stamp) / 1e9 if self.config.clock == CLOCK_TIME else 1.0
                self._plain += tick
                if not still:
                    self._clock += tick
            clock, plain = self._clock, self._plain
            per_cell = self.route.cell_m / self.route.speed_mps if self.config.clock == CLOCK_TIME else 1.0
        cells = advance = 0.0
        if self._last_clocks is not None and per_cell > 0:
            cells = abs(clock - self._last_clocks[0]) / per_cell
            advance = abs(plain - self._last_clocks[1]) / per_cell
        self._last_clocks = (clock, plain)
        self._last_stamp = stamp_ns
        self._frames += 1
        z = self._normalise(d, cells)
        if self._flex is not None:  # no rows kept: the paths hold the past
            drift = self.config.odometry_drift if odometry_m is not None else None
            every = self._every_cell
            if self._flex2 is not None:
                return [self._ranked(t, sc, every, k) for t, sc in self._flex2.push(token, z, advance, still, drift)]
            return [self._ranked(token, self._flex.push(z, advance, still, drift), every, k)]
        self._rows.append(_Row(token, z, clock, odometry_m is not None, plain))
        lag = self.config.lag
        while len(self._rows) > self.config.length:
            self._rows.popleft()
        pos = len(self._rows) - 1 - lag
        if pos < 0:
            return []
        return [self._match(pos, k)]

    def finish(self, k: int = 1) -> list[SequenceMatch[Token]]:
        """Matches of the frames still waiting for later ones (two-sided mode)."""
        if self._flex2 is not None:
            return [self._ranked(t, sc, self._every_cell, k) for t, sc in self._flex2.finish()]
        if self._flex is not None:
            return []
        n = len(self._rows)
        first = max(0, n - self.config.lag) if self._frames > self.config.lag else 0
        return [self._match(pos, k) for pos in range(first, n)]


def match_sequences(d: NDArray[np.float32], config: SequenceConfig, k: int = 1, route: MapRoute | None = None,
                    stamps_ns: Sequence[int] | None = None, still: Sequence[bool] | None = None,
                    odometry_m: Sequence[float] | None = None) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
    """Sequence matches of a whole (T, N) distance matrix of consecutive query frames: map
    indices best first (T, k; -1 where fewer) and (T,) sequence scores.

    A convenience over :class:`RouteSearch`. ``route`` defaults to one traversal by row
    index; ``stamps_ns`` to one frame a second.
    """
    d = np.atleast_2d(np.asarray(d, dtype=np.float32))
    t_count, n = d.shape
    route = route if route is not None else MapRoute.by_index(n)
    matcher: RouteSearch[int] = RouteSearch(config, route)
    out_i = np.full((t_count, k), -1, np.int64)
    out_s = np.empty(t_count, np.float32)
    results: list[SequenceMatch[int]] = []
    for t in range(t_count):
        st = int(stamps_ns[t]) if stamps_ns is not None else t * 1_000_000_000
        results += matcher.push(t, d[t], st, k=k, still=bool(still[t]) if still is not None else False,
                                odometry_m=float(odometry_m[t]) if odometry_m is not None else None)
    results += matcher.finish(k=k)
    for r in results:
        out_i[r.token, : len(r.indices)] = r.indices
        out_s[r.token] = r.score
    return out_i, out_s
