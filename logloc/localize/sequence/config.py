"""Sequence matching's options (SequenceConfig, the clocks and searches), the map route it
searches along in travelled distance (MapRoute) and a frame's result (SequenceMatch)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from logloc.errors import UsageError

CLOCK_TIME = "time"


CLOCK_FRAME = "frame"


CLOCKS = (CLOCK_TIME, CLOCK_FRAME)


SEARCH_LINES = "lines"


SEARCH_FLEX = "flex"


SEARCHES = (SEARCH_LINES, SEARCH_FLEX)


DEFAULT_VELOCITIES = tuple(round(0.5 + 0.1 * i, 2) for i in range(16))  # 0.5 .. 2.0 x map speed


DEFAULT_ODOMETRY_SCALES = (0.9, 0.95, 1.0, 1.05, 1.1)


# At most this many speeds per direction however long a window spans (the cost is linear in it).
MAX_VELOCITIES = 64


Token = TypeVar("Token")


@dataclass(frozen=True)
class SequenceConfig:
    """How sequences are matched.

    Args:
        length: query frames per window (1 = single-frame matching); ``flex`` has no window
            but forgets at 1 - 1/length per frame, so its evidence reaches as far back.
        two_sided: centre the window on each frame (offline) instead of ending it there.
        velocities: speeds searched, as multiples of the map's median speed (clock "time")
            or of one map spacing per frame (clock "frame"); positive, see ``reverse``
            (``flex`` takes their range: any speed between the least and the greatest).
        reverse: also search the negated velocities (a log driven the other way).
        clock: "time" (query log time) or "frame" (query frame index), without odometry.
        contrast_window: half-width (cells) of the along-map normalisation; 0 turns it off.
        column_window: map cells of travel (see ``column_by_distance``) that each map cell's
            running statistics cover; 0 turns it off.
        stop_ratio: a frame this close to the previous (relative to the map's median step
            distance) counts as standing still; 0 turns stop handling off.
        odometry_drift: relative odometry error allowed (paths at scales 1 ± drift).
        ends: ``lines``: map cells per frame whose paths are scored (the best by normalised
            distance); 0 scores every cell (``flex`` always scores every cell).
        speed_prior: ``lines``: penalty per unit of |ln v| added to a path's mean normalised
            distance (a weak preference for the map's own speed; not with odometry).
        interpolate: ``lines``: a path between two cells reads both, weighted by nearness, instead of
            the cell its offset rounds to. Off by default: +1 to +1.5 points on Nordland, but
            it cost the synthetic night query (stops, speed changes, reverse) 5 points.
        column_by_distance: ``column_window`` counts map cells the query travelled (its clock
            times the map's speed), so a query at another frame rate keeps statistics over
            the same stretch of route; False counts frames.
        column_prior: frames' worth of weight of the per-cell statistics' prior (mean 0,
            variance 1); 0: none (statistics from the fifth frame on, as they come).
        search: ``flex`` (variable-speed paths) or ``lines`` (straight ones).
        flex_penalty: ``flex``: cost per frame (in normalised distance) of an advance more
            than 1.25x off the clock's; between 0.5x and 2x (``velocities``) it is allowed.
    """

    length: int
    two_sided: bool = False
    velocities: tuple[float, ...] = DEFAULT_VELOCITIES
    reverse: bool = True
    clock: str = CLOCK_TIME
    contrast_window: int = 40
    column_window: int = 50
    stop_ratio: float = 0.2
    odometry_drift: float = 0.1
    ends: int = 64
    speed_prior: float = 0.2
    interpolate: bool = False
    column_by_distance: bool = True
    column_prior: float = 5.0
    search: str = SEARCH_FLEX
    flex_penalty: float = 0.6

    def validate(self) -> None:
        if self.length < 1:
            raise UsageError(f"--sequence must be >= 1 frames, got {self.length}")
        if not self.velocities or not all(math.isfinite(v) and v > 0 for v in self.velocities):
            raise UsageError(f"sequence velocities must be positive numbers, got {self.velocities}")
        if self.search not in SEARCHES:
            raise UsageError(f"unknown sequence search '{self.search}'; choose one of: {', '.join(SEARCHES)}")
        if self.clock not in CLOCKS:
            raise UsageError(f"unknown sequence clock '{self.clock}'; choose one of: {', '.join(CLOCKS)}")
        for name in ("contrast_window", "column_window", "ends"):
            if getattr(self, name) < 0:
                raise UsageError(f"sequence {name.replace('_', ' ')} must be >= 0, got {getattr(self, name)}")
        if not (math.isfinite(self.stop_ratio) and self.stop_ratio >= 0):
            raise UsageError(f"sequence stop ratio must be >= 0, got {self.stop_ratio}")
        if not (math.isfinite(self.odometry_drift) and 0 <= self.odometry_drift < 1):
            raise UsageError(f"odometry drift must be in [0, 1), got {self.odometry_drift}")

    @property
    def lag(self) -> int:
        """Frames after a frame that its window covers (0 when causal)."""
        return self.length // 2 if self.two_sided else 0


@dataclass(frozen=True)
class MapRoute:
    """The map's images on a grid of travelled distance, traversal after traversal.

    Attributes:
        cell_image: (M,) the map image nearest to each grid cell; -1 for the gaps that
            keep traversals apart.
        image_cell: (N,) each map image's cell.
        cell_m: grid spacing (the median distance between consecutive map images).
        speed_mps: median speed of the map traversals (metres per second of log time).
        step_distance: median descriptor distance between consecutive map images (the
            scale stop detection compares a query's frame-to-frame distance with); 0 if unknown.
    """

    cell_image: NDArray[np.int64]
    image_cell: NDArray[np.int64]
    cell_m: float
    speed_mps: float
    step_distance: float = 0.0

    @staticmethod
    def from_poses(positions: NDArray[np.float64], stamps_ns: NDArray[np.int64],
                   traversal: NDArray[np.int64] | None = None, *, step_distance: float = 0.0,
                   gap_cells: int = 64) -> MapRoute:
        """Route of map images given camera centres, stamps and traversal (source log) ids
        (one traversal when None); within a traversal images are taken in stamp order."""
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        st = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
        n = pos.shape[0]
        trav = np.zeros(n, np.int64) if traversal is None else np.asarray(traversal, dtype=np.int64).reshape(-1)
        orders: list[NDArray[np.int64]] = []
        travelled: list[NDArray[np.float64]] = []
        steps: list[NDArray[np.float64]] = []
        speeds: list[NDArray[np.float64]] = []
        for t in np.unique(trav):
            rows = np.flatnonzero(trav == t)
            rows = rows[np.argsort(st[rows], kind="stable")]
            step = np.linalg.norm(np.diff(pos[rows], axis=0), axis=1)
            dt = np.diff(st[rows]).astype(np.float64) / 1e9
            moving = step > 1e-6
            steps.append(step[moving])
            speeds.append(step[moving & (dt > 0)] / dt[moving & (dt > 0)])
            orders.append(rows)
            travelled.append(np.concatenate([[0.0], np.cumsum(step)]))
        all_steps = np.concatenate(steps) if steps else np.empty(0)
        all_speeds = np.concatenate(speeds) if speeds else np.empty(0)
        cell = float(np.median(all_steps)) if all_steps.size else 1.0
        speed = float(np.median(all_speeds)) if all_speeds.size else cell
        cell_image: list[NDArray[np.int64]] = []
        image_cell = np.zeros(n, np.int64)
        start = 0
        for rows, s in zip(orders, travelled, strict=True):
            cells = int(np.floor(s[-1] / cell + 0.5)) + 1
            centres = np.arange(cells) * cell
            # nearest image to each cell centre along the traversal (s is non-decreasing)
            right = np.clip(np.searchsorted(s, centres), 0, len(s) - 1)
            left = np.clip(right - 1, 0, len(s) - 1)
            pick = np.where(np.abs(s[left] - centres) <= np.abs(s[right] - centres), left, right)
            cell_image.append(rows[pick])
            image_cell[rows] = start + np.clip(np.floor(s / cell + 0.5).astype(np.int64), 0, cells - 1)
            cell_image.append(np.full(gap_cells, -1, np.int64))
            start += cells + gap_cells
        ci = np.concatenate(cell_image) if cell_image else np.empty(0, np.int64)
        return MapRoute(ci, image_cell, cell, speed, step_distance)

    @staticmethod
    def by_index(n: int, step_distance: float = 0.0) -> MapRoute:
        """A map of one traversal whose images lie one metre and one second apart."""
        return MapRoute.from_poses(np.c_[np.arange(n, dtype=np.float64), np.zeros((n, 2))],
                                   np.arange(n, dtype=np.int64) * 1_000_000_000, step_distance=step_distance)

    @property
    def cells(self) -> int:
        return int(self.cell_image.shape[0])

    def __len__(self) -> int:
        return int(self.image_cell.shape[0])


@dataclass
class SequenceMatch(Generic[Token]):
    """The sequence result of one query frame: its best map images, best first, and the
    best path's sequence score (mean normalised distance along it; lower is better)."""

    token: Token
    indices: NDArray[np.int64]
    score: float
    scores: NDArray[np.float32]
