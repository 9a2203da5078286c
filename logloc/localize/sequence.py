"""Sequence matching (SeqSLAM-style): constant-velocity paths through query x map distances.

Each query frame's row of distances to the map is contrast-normalised over a window of
neighbouring map images (so a row's local minima stand out whatever its overall level);
a frame's match is then the map image j at which a straight path of ``length`` frames, at
one of several velocities (map images per query frame), has the lowest mean normalised
distance. Map images are assumed ordered along the route (a map camera's rows are sorted
by stamp, so one traversal is one route).

Causal mode (the default) uses frames t-length+1 .. t, so the match of frame t never
depends on later frames and can be given as the log plays (:class:`CausalSequenceMatcher`).
Two-sided mode (offline) centres the window on t.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from logloc.errors import UsageError

DEFAULT_VELOCITIES = (0.5, 0.63, 0.8, 1.0, 1.25, 1.6, 2.0)


@dataclass(frozen=True)
class SequenceConfig:
    """How sequences are matched.

    Args:
        length: query frames per path (1 = single-frame matching on normalised distances).
        velocities: map images advanced per query frame; negative values match a log
            driven the other way along the map's route.
        contrast_window: half-width (map images) of the local contrast normalisation;
            0 turns it off.
        two_sided: centre the window on each frame (offline) instead of ending it there.
    """

    length: int
    velocities: tuple[float, ...] = DEFAULT_VELOCITIES
    contrast_window: int = 10
    two_sided: bool = False

    def validate(self) -> None:
        if self.length < 1:
            raise UsageError(f"--sequence must be >= 1 frames, got {self.length}")
        if not self.velocities:
            raise UsageError("sequence matching needs at least one velocity")
        if self.contrast_window < 0:
            raise UsageError(f"contrast window must be >= 0, got {self.contrast_window}")

    def offsets(self) -> NDArray[np.int64]:
        """Frame offsets u (relative to the frame being matched) that a window covers."""
        if self.two_sided:
            back = (self.length - 1) // 2
            return np.arange(-back, self.length - back, dtype=np.int64)
        return np.arange(-(self.length - 1), 1, dtype=np.int64)


def contrast_normalise(d: NDArray[np.float32], window: int) -> NDArray[np.float32]:
    """Each row to (d - local mean) / local std over map images j-window .. j+window.

    Rows are (T, N); windows are clipped at the map's ends. A flat window gives 0.
    """
    d = np.asarray(d, dtype=np.float64)
    if d.ndim == 1:
        d = d[None, :]
    if window <= 0:
        return d.astype(np.float32)
    n = d.shape[1]
    c1 = np.concatenate([np.zeros((d.shape[0], 1)), np.cumsum(d, axis=1)], axis=1)
    c2 = np.concatenate([np.zeros((d.shape[0], 1)), np.cumsum(d * d, axis=1)], axis=1)
    j = np.arange(n)
    lo, hi = np.maximum(0, j - window), np.minimum(n, j + window + 1)
    cnt = (hi - lo).astype(np.float64)
    mean = (c1[:, hi] - c1[:, lo]) / cnt
    var = np.maximum((c2[:, hi] - c2[:, lo]) / cnt - mean * mean, 0.0)
    std = np.sqrt(var)
    scale = np.where(std > 1e-9 * (np.abs(mean) + 1.0), std, np.inf)
    return ((d - mean) / scale).astype(np.float32)


def _path_scores(rows: list[NDArray[np.float32] | None], offsets: NDArray[np.int64],
                 velocities: tuple[float, ...], n: int) -> NDArray[np.float32]:
    """(N,) best mean normalised distance over velocities of paths through each map image.

    ``rows[i]`` is the normalised row of the frame at offset ``offsets[i]``, None when that
    frame lies outside the log. A path's map images off the map count as the row's mean,
    a neutral penalty (a zero would make leaving the map the best path when rows are not
    normalised); the mean is over the frames inside the log.
    """
    frames = sum(r is not None for r in rows)
    best = np.full(n, np.inf, dtype=np.float32)
    acc = np.empty(n, dtype=np.float32)
    for v in velocities:
        acc.fill(0.0)
        for u, row in zip(offsets, rows, strict=True):
            if row is None:
                continue
            # path through (t, j) is at map image j + round(v*u) at frame t + u
            s = int(round(v * int(u)))
            if s >= n or -s >= n:
                acc += float(row.mean())
                continue
            neutral = float(row.mean())
            if s >= 0:
                acc[: n - s] += row[s:]
                acc[n - s :] += neutral
            else:
                acc[-s:] += row[: n + s]
                acc[:-s] += neutral
        np.minimum(best, acc / max(1, frames), out=best)
    return best


def _topk_scores(scores: NDArray[np.float32], k: int) -> NDArray[np.int64]:
    k = min(k, scores.shape[0])
    part = np.argpartition(scores, k - 1)[:k] if k < scores.shape[0] else np.arange(scores.shape[0])
    return part[np.lexsort((part, scores[part]))].astype(np.int64)


def match_sequences(d: NDArray[np.float32], config: SequenceConfig, k: int = 1) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
    """Sequence-matched (scores, map indices), best first, (T, min(k, N)) each, for a whole
    (T, N) distance matrix of consecutive query frames.

    Scores are mean contrast-normalised distances (lower is better). In causal mode row t
    of the result depends only on rows 0..t of ``d``.
    """
    config.validate()
    d = np.asarray(d, dtype=np.float32)
    t_count, n = d.shape
    dn = contrast_normalise(d, config.contrast_window)
    offsets = config.offsets()
    kk = min(k, n)
    out_s = np.empty((t_count, kk), dtype=np.float32)
    out_i = np.empty((t_count, kk), dtype=np.int64)
    for t in range(t_count):
        rows: list[NDArray[np.float32] | None] = [dn[t + u] if 0 <= t + u < t_count else None for u in offsets]
        sc = _path_scores(rows, offsets, config.velocities, n)
        idx = _topk_scores(sc, kk)
        out_s[t], out_i[t] = sc[idx], idx
    return out_s, out_i


class CausalSequenceMatcher:
    """Streaming causal sequence matching: push frames' distance rows as the log plays.

    Keeps only the last ``length`` normalised rows, so memory does not grow with the log.
    Its results equal :func:`match_sequences` with the same (causal) config.
    """

    def __init__(self, config: SequenceConfig) -> None:
        config.validate()
        if config.two_sided:
            raise UsageError("a causal sequence matcher cannot be two-sided; use match_sequences")
        self.config = config
        self._offsets = config.offsets()
        self._rows: deque[NDArray[np.float32]] = deque(maxlen=config.length)

    def push(self, d: NDArray[np.float32], k: int = 1) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
        """Results (scores, map indices), (B, min(k, N)) each, for B new consecutive rows."""
        d = np.atleast_2d(np.asarray(d, dtype=np.float32))
        dn = contrast_normalise(d, self.config.contrast_window)
        n = d.shape[1]
        kk = min(k, n)
        out_s = np.empty((d.shape[0], kk), dtype=np.float32)
        out_i = np.empty((d.shape[0], kk), dtype=np.int64)
        for b in range(d.shape[0]):
            self._rows.append(dn[b])
            have = len(self._rows)
            # offsets run -(length-1) .. 0; the oldest kept row sits at -(have-1)
            rows: list[NDArray[np.float32] | None] = [None] * (self.config.length - have) + list(self._rows)
            sc = _path_scores(rows, self._offsets, self.config.velocities, n)
            idx = _topk_scores(sc, kk)
            out_s[b], out_i[b] = sc[idx], idx
        return out_s, out_i
