"""The synthetic world's route: a planar centre line through its urban, suburban and park
regions, sampled every half metre."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

REGION_NAMES = ("urban", "suburban", "park")


# Share of the route each region takes, in route order.
_REGION_SHARES = (0.36, 0.32, 0.32)


_ROUTE_DS = 0.5


LANE_OFFSET_M = 1.75  # ego drives on the right: lateral -1.75 m from the centre line


@dataclass(frozen=True)
class Region:
    name: str
    s_start_m: float
    s_end_m: float


@dataclass(frozen=True, eq=False)
class Route:
    """A planar centre line sampled every ``_ROUTE_DS`` m: arc length, xy, heading (rad)."""

    s_m: NDArray[np.float64]
    xy: NDArray[np.float64]
    heading: NDArray[np.float64]

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])

    def at(self, s_m: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """xy (..., 2) and heading (...) at arc length(s), clamped to the route."""
        s = np.clip(np.asarray(s_m, dtype=np.float64), 0.0, self.length_m)
        x = np.interp(s, self.s_m, self.xy[:, 0])
        y = np.interp(s, self.s_m, self.xy[:, 1])
        h = np.interp(s, self.s_m, np.unwrap(self.heading))
        return np.stack([x, y], axis=-1), h

    def frame(
        self, s_m: float, lateral_m: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Point at (s, lateral) with the tangent and left normal there."""
        xy, h = self.at(s_m)
        t = np.array([math.cos(float(h)), math.sin(float(h))])
        n = np.array([-t[1], t[0]])
        return xy + n * lateral_m, t, n

    def project(self, xy: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Nearest arc length and signed lateral offset (left +) of (M, 2) points."""
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        s_out = np.empty(len(p))
        lat = np.empty(len(p))
        for i0 in range(0, len(p), 256):
            q = p[i0 : i0 + 256]
            d2 = ((q[:, None, :] - self.xy[None, :, :]) ** 2).sum(-1)
            k = np.argmin(d2, axis=1)
            t = np.stack([np.cos(self.heading[k]), np.sin(self.heading[k])], axis=-1)
            rel = q - self.xy[k]
            along = (rel * t).sum(-1)
            s_out[i0 : i0 + 256] = np.clip(self.s_m[k] + along, 0.0, self.length_m)
            lat[i0 : i0 + 256] = rel[:, 0] * -t[:, 1] + rel[:, 1] * t[:, 0]
        return s_out, lat


def _build_route(length_m: float, rng: np.random.Generator) -> Route:
    # (share of route, turn angle in degrees over that piece); straights have angle 0.
    def j(x: float, f: float = 0.2) -> float:
        return x * (1.0 + f * (2.0 * rng.random() - 1.0))

    pieces = [
        (0.16, 0.0), (0.06, -j(90.0, 0.05)), (0.14, 0.0),  # urban: a street corner
        (0.10, j(35.0)), (0.12, 0.0), (0.10, -j(30.0)),  # suburban: gentle curves
        (0.10, j(50.0)), (0.08, 0.0), (0.14, -j(60.0)),  # park: winding
    ]
    total = sum(p[0] for p in pieces)
    n = int(round(length_m / _ROUTE_DS)) + 1
    s = np.arange(n, dtype=np.float64) * _ROUTE_DS
    curv = np.zeros(n)
    acc = 0.0
    for share, angle in pieces:
        s0, s1 = acc * length_m / total, (acc + share) * length_m / total
        acc += share
        if angle:
            curv[(s >= s0) & (s < s1)] = math.radians(angle) / (s1 - s0)
    heading = np.concatenate([[0.0], np.cumsum(curv[:-1] * _ROUTE_DS)]).astype(np.float64)
    mid = heading[:-1] + 0.5 * np.diff(heading)
    xy = np.zeros((n, 2))
    xy[1:, 0] = np.cumsum(np.cos(mid) * _ROUTE_DS)
    xy[1:, 1] = np.cumsum(np.sin(mid) * _ROUTE_DS)
    return Route(s, xy, heading)


def _regions(length_m: float) -> tuple[Region, ...]:
    out = []
    acc = 0.0
    for name, share in zip(REGION_NAMES, _REGION_SHARES, strict=True):
        out.append(Region(name, acc * length_m, (acc + share) * length_m))
        acc += share
    return tuple(out)


def _profile(s: NDArray[np.float64], regions: tuple[Region, ...], values: dict[str, float]
             ) -> NDArray[np.float64]:
    """A per-region value along s, blended linearly over 8 m at region borders."""
    out = np.full_like(s, values[regions[0].name])
    for cur in regions[1:]:
        w = np.clip((s - cur.s_start_m + 4.0) / 8.0, 0.0, 1.0)
        out = out * (1 - w) + values[cur.name] * w
    return out
