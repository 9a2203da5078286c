"""The objects along the synthetic route: placement without overlap, palettes, and the
buildings, trees, parking and street furniture of each region's sides."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from logloc.synth import classes as C
from logloc.synth._mesh import (
    GROUND,
    LAMP,
    PRIO_MARKING,
    PRIO_ROAD,
    PRIO_SIDEWALK,
    PRIO_TERRAIN,
    ROOF,
    SIGN_FACE,
    MeshBuilder,
    WindowStyle,
)

from .route import _ROUTE_DS, Region, Route, _profile


@dataclass(frozen=True)
class Tree:
    xy: tuple[float, float]
    trunk_h: float
    canopy_r: float
    conifer: bool
    seed: int
    region: str


@dataclass(frozen=True)
class ParkingSlot:
    xy: tuple[float, float]
    yaw: float


class _Placer:
    """Keeps footprints apart from each other and from the road corridor."""

    def __init__(self, route: Route, clear_m: NDArray[np.float64]) -> None:
        self.route = route
        self.clear_m = clear_m  # required clearance from the centre line per route sample
        self.rects: list[NDArray[np.float64]] = []

    def corners(self, c: NDArray[np.float64], yaw: float, length: float, width: float
                ) -> NDArray[np.float64]:
        a = np.array([math.cos(yaw), math.sin(yaw)]) * length / 2
        b = np.array([-math.sin(yaw), math.cos(yaw)]) * width / 2
        return np.array([c + a + b, c - a + b, c - a - b, c + a - b])

    def free(self, rect: NDArray[np.float64], margin: float = 0.0) -> bool:
        pts = np.vstack([rect, 0.5 * (rect + np.roll(rect, 1, axis=0)), rect.mean(0, keepdims=True)])
        d2 = ((pts[:, None, :] - self.route.xy[None]) ** 2).sum(-1)
        k = np.argmin(d2, axis=1)
        if np.any(np.sqrt(d2[np.arange(len(pts)), k]) < self.clear_m[k] + margin - 1e-6):
            return False
        return not any(_overlap(rect, r) for r in self.rects)

    def add(self, rect: NDArray[np.float64]) -> None:
        self.rects.append(rect)


def _overlap(a: NDArray[np.float64], b: NDArray[np.float64]) -> bool:
    """Separating-axis test for two convex quads (4, 2)."""
    for poly in (a, b):
        for i in range(4):
            e = poly[(i + 1) % 4] - poly[i]
            axis = np.array([-e[1], e[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True


_URBAN_WALLS = [
    (0.78, 0.72, 0.62), (0.62, 0.36, 0.30), (0.55, 0.55, 0.57), (0.85, 0.84, 0.80),
    (0.80, 0.62, 0.40), (0.45, 0.40, 0.38), (0.70, 0.66, 0.70), (0.60, 0.50, 0.42),
]


_HOUSE_WALLS = [
    (0.92, 0.90, 0.84), (0.88, 0.82, 0.66), (0.70, 0.78, 0.84), (0.66, 0.38, 0.30),
    (0.74, 0.74, 0.72), (0.84, 0.74, 0.62), (0.74, 0.82, 0.70),
]


_ROOFS = [(0.45, 0.20, 0.16), (0.28, 0.28, 0.30), (0.40, 0.30, 0.22), (0.55, 0.30, 0.20)]


_WINDOW_COLORS = [(0.14, 0.17, 0.22), (0.22, 0.26, 0.30), (0.10, 0.12, 0.14), (0.30, 0.34, 0.40)]


_SIGN_COLORS = [(0.10, 0.25, 0.65), (0.75, 0.10, 0.10), (0.90, 0.75, 0.10), (0.92, 0.92, 0.90)]


def _jit(rng: np.random.Generator, col: tuple[float, float, float], f: float = 0.06
         ) -> NDArray[np.float64]:
    return np.clip(np.asarray(col) * (1.0 + f * rng.standard_normal(3)), 0.0, 1.0)


def _window_style(rng: np.random.Generator, *, urban: bool) -> WindowStyle:
    return WindowStyle(
        w=float(rng.uniform(0.3, 0.7)),
        h=float(rng.uniform(0.4, 0.6)),
        sill=float(rng.uniform(0.2, 0.35)),
        floor_h=float(rng.uniform(2.9, 3.6)) if urban else float(rng.uniform(2.6, 3.0)),
        density=float(rng.uniform(0.75, 1.0)) if urban else float(rng.uniform(0.5, 0.8)),
        color=_WINDOW_COLORS[int(rng.integers(len(_WINDOW_COLORS)))],
        shop=urban and rng.random() < 0.6,
        shop_w=float(rng.uniform(0.7, 0.9)),
        shop_h=float(rng.uniform(0.6, 0.8)),
    )


def _ribbon(mb: MeshBuilder, route: Route, lat0: NDArray[np.float64], lat1: NDArray[np.float64],
            label: int, albedo: tuple[float, float, float], prio: int, step: int = 4,
            jitter: float = 0.03) -> None:
    n = np.stack([-np.sin(route.heading), np.cos(route.heading)], axis=-1)
    idx = list(range(0, len(route.s_m), step))
    if idx[-1] != len(route.s_m) - 1:
        idx.append(len(route.s_m) - 1)
    for i, k in itertools.pairwise(idx):
        if lat1[i] - lat0[i] < 0.05 and lat1[k] - lat0[k] < 0.05:
            continue
        p = [route.xy[i] + n[i] * lat0[i], route.xy[k] + n[k] * lat0[k],
             route.xy[k] + n[k] * lat1[k], route.xy[i] + n[i] * lat1[i]]
        pts = [[q[0], q[1], 0.0] for q in p]
        col = np.asarray(albedo) * (1.0 + jitter * float(mb.rng.standard_normal()))
        mb.poly(pts, label, col, normal=(0, 0, 1), flags=GROUND, level=prio)


def _ground(mb: MeshBuilder, route: Route, regions: tuple[Region, ...],
            road_half: NDArray[np.float64], walk: NDArray[np.float64],
            rng: np.random.Generator) -> None:
    lo, hi = route.xy.min(0) - 400.0, route.xy.max(0) + 400.0
    mb.poly([[lo[0], lo[1], 0], [hi[0], lo[1], 0], [hi[0], hi[1], 0], [lo[0], hi[1], 0]],
            C.TERRAIN, (0.30, 0.42, 0.18), normal=(0, 0, 1), flags=GROUND, level=PRIO_TERRAIN)
    urban = _profile(route.s_m, regions, {"urban": 1.0, "suburban": 0.0, "park": 0.0}) > 0.5
    # Paved plazas/courtyards behind the urban sidewalks, below the sidewalk proper.
    wide = np.where(urban, road_half + walk + 30.0, road_half)
    for side in (-1.0, 1.0):
        a, b = (road_half, wide) if side > 0 else (-wide, -road_half)
        _ribbon(mb, route, a, b, C.SIDEWALK, (0.50, 0.48, 0.45), PRIO_SIDEWALK - 1)
        a, b = (road_half, road_half + walk) if side > 0 else (-road_half - walk, -road_half)
        _ribbon(mb, route, a, b, C.SIDEWALK, (0.62, 0.60, 0.58), PRIO_SIDEWALK)
    _ribbon(mb, route, -road_half, road_half, C.ROAD, (0.27, 0.27, 0.29), PRIO_ROAD)
    # Dashed centre line and solid edge lines: road markings are still "road".
    s = route.s_m
    dash = (np.mod(s, 9.0) < 3.0).astype(np.float64)
    _ribbon(mb, route, -0.08 * dash, 0.08 * dash, C.ROAD, (0.85, 0.85, 0.80), PRIO_MARKING,
            step=2)
    for side in (-1.0, 1.0):
        edge = road_half - 0.35 if side > 0 else -(road_half - 0.35)
        _ribbon(mb, route, edge - 0.06, edge + 0.06, C.ROAD, (0.80, 0.80, 0.76), PRIO_MARKING)
    # Asphalt repairs: darker and lighter patches that make stretches of road recognisable.
    for s0 in np.arange(5.0, route.length_m - 5.0, 11.0):
        if rng.random() < 0.5:
            continue
        s1 = s0 + rng.uniform(1.5, 5.0)
        lat = rng.uniform(-3.0, 1.0)
        wdt = rng.uniform(0.8, 2.5)
        (p0, _, n0), (p1, _, n1) = route.frame(s0, lat), route.frame(s1, lat)
        pts = [p0, p1, p1 + n1 * wdt, p0 + n0 * wdt]
        col = (0.20, 0.20, 0.22) if rng.random() < 0.6 else (0.36, 0.35, 0.34)
        mb.poly([[q[0], q[1], 0.0] for q in pts], C.ROAD, col, normal=(0, 0, 1), flags=GROUND,
                level=PRIO_ROAD)


def _place_rect(placer: _Placer, route: Route, s: float, side: int, offset: float,
                length: float, depth: float, yaw_jitter: float = 0.0
                ) -> tuple[NDArray[np.float64], float] | None:
    p, t, _ = route.frame(s, side * (offset + depth / 2))
    yaw = math.atan2(t[1], t[0]) + yaw_jitter
    rect = placer.corners(p, yaw, length, depth)
    if not placer.free(rect):
        return None
    placer.add(rect)
    return p, yaw


def _urban_side(mb: MeshBuilder, placer: _Placer, route: Route, reg: Region, side: int,
                road_half: NDArray[np.float64], walk: NDArray[np.float64],
                rng: np.random.Generator, trees: list[Tree]) -> None:
    k = lambda s: min(int(s / _ROUTE_DS), len(route.s_m) - 1)  # noqa: E731
    s = reg.s_start_m + rng.uniform(0.0, 4.0)
    block_h = rng.uniform(12.0, 24.0)
    while s < reg.s_end_m - 4.0:
        length = rng.uniform(9.0, 22.0)
        depth = rng.uniform(10.0, 16.0)
        sc = s + length / 2
        if rng.random() < 0.2:
            block_h = rng.uniform(10.0, 28.0)
        height = float(np.clip(block_h * rng.uniform(0.7, 1.3), 8.0, 32.0))
        offset = road_half[k(sc)] + walk[k(sc)] + rng.uniform(0.3, 1.5)
        got = _place_rect(placer, route, sc, side, offset, length, depth)
        if got is not None:
            c, yaw = got
            wall = _jit(rng, _URBAN_WALLS[int(rng.integers(len(_URBAN_WALLS)))])
            style = _window_style(rng, urban=True)
            height = style.floor_h * max(3, round(height / style.floor_h))
            mb.box(c, 0.0, length, depth, height, yaw, C.BUILDING, wall, tile=3.0,
                   windows=style, top_albedo=(0.35, 0.33, 0.32))
            # A taller row behind shows above the first: the skyline differs by place.
            if rng.random() < 0.7:
                d2 = rng.uniform(12.0, 20.0)
                got2 = _place_rect(placer, route, sc + rng.uniform(-4, 4), side,
                                   offset + depth + rng.uniform(3.0, 12.0), length * 1.2, d2)
                if got2 is not None:
                    c2, yaw2 = got2
                    h2 = height + rng.uniform(4.0, 18.0)
                    style2 = _window_style(rng, urban=True)
                    mb.box(c2, 0.0, length * 1.2, d2, h2, yaw2, C.BUILDING,
                           _jit(rng, _URBAN_WALLS[int(rng.integers(len(_URBAN_WALLS)))]),
                           tile=4.0, windows=style2)
        gap = rng.uniform(0.3, 2.0) if rng.random() > 0.2 else rng.uniform(6.0, 11.0)
        if gap > 5.0 and rng.random() < 0.6:
            # An alley with a wall or a street tree in it.
            p, t, _ = route.frame(s + length + gap / 2, side * (road_half[k(sc)] + walk[k(sc)] + 2))
            if rng.random() < 0.5:
                mb.box(p, 0.0, gap * 0.9, 0.3, rng.uniform(1.8, 3.0), math.atan2(t[1], t[0]),
                       C.WALL, _jit(rng, (0.55, 0.50, 0.46)), tile=2.0)
            else:
                trees.append(Tree((float(p[0]), float(p[1])), rng.uniform(2.5, 3.5),
                                  rng.uniform(1.8, 2.6), False, int(rng.integers(1 << 30)),
                                  reg.name))
        s += length + gap
    # Street trees on some stretches of sidewalk.
    s = reg.s_start_m + rng.uniform(5.0, 20.0)
    while s < reg.s_end_m - 5.0:
        if rng.random() < 0.45:
            p, _, _ = route.frame(s, side * (road_half[k(s)] + walk[k(s)] - 0.8))
            trees.append(Tree((float(p[0]), float(p[1])), rng.uniform(2.2, 3.2),
                              rng.uniform(1.5, 2.3), False, int(rng.integers(1 << 30)), reg.name))
        s += rng.uniform(9.0, 14.0)


def _gable_house(mb: MeshBuilder, c: NDArray[np.float64], yaw: float, length: float,
                 depth: float, wall_h: float, roof_h: float, wall: NDArray[np.float64],
                 roof: NDArray[np.float64], style: WindowStyle) -> None:
    mb.box(c, 0.0, length, depth, wall_h, yaw, C.BUILDING, wall, tile=2.8, windows=style,
           top=False)
    a = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    b = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    base = np.array([c[0], c[1], wall_h])
    hl, hw = length / 2 + 0.3, depth / 2 + 0.4  # eaves overhang
    ridge = np.array([0.0, 0.0, roof_h])
    for sgn in (1.0, -1.0):
        e0 = base - a * hl + sgn * b * hw
        e1 = base + a * hl + sgn * b * hw
        r1 = base + a * hl + ridge
        r0 = base - a * hl + ridge
        # Ordered so that u x v points outward and up.
        pts = [e1, e0, r0, r1] if sgn > 0 else [e0, e1, r1, r0]
        mb.face(pts[0], pts[1] - pts[0], pts[3] - pts[0], C.BUILDING, roof, tile=4.0, flags=ROOF)
    mb.caster([base + sa * a * hl + sb * b * hw for sa in (-1, 1) for sb in (-1, 1)]
              + [base + sa * a * hl + ridge for sa in (-1, 1)])
    hl0 = length / 2
    for sgn in (1.0, -1.0):
        g0 = base + sgn * a * hl0 - sgn * b * (depth / 2)
        g1 = base + sgn * a * hl0 + sgn * b * (depth / 2)
        mb.poly([g0, g1, base + sgn * a * hl0 + ridge], C.BUILDING, wall * 0.95, normal=sgn * a)


def _suburban_side(mb: MeshBuilder, placer: _Placer, route: Route, reg: Region, side: int,
                   road_half: NDArray[np.float64], walk: NDArray[np.float64],
                   rng: np.random.Generator, trees: list[Tree]) -> None:
    k = lambda s: min(int(s / _ROUTE_DS), len(route.s_m) - 1)  # noqa: E731
    s = reg.s_start_m + rng.uniform(2.0, 8.0)
    while s < reg.s_end_m - 6.0:
        length = rng.uniform(8.0, 13.0)
        depth = rng.uniform(8.0, 11.0)
        lot = length + rng.uniform(5.0, 14.0)
        sc = s + length / 2
        front = road_half[k(sc)] + walk[k(sc)]
        offset = front + rng.uniform(4.0, 9.0)
        got = _place_rect(placer, route, sc, side, offset, length, depth,
                          yaw_jitter=rng.uniform(-0.05, 0.05))
        if got is not None:
            c, yaw = got
            style = _window_style(rng, urban=False)
            wall_h = style.floor_h * int(rng.integers(1, 3)) + 0.4
            _gable_house(mb, c, yaw, length, depth, wall_h, rng.uniform(1.8, 3.5),
                         _jit(rng, _HOUSE_WALLS[int(rng.integers(len(_HOUSE_WALLS)))]),
                         _jit(rng, _ROOFS[int(rng.integers(len(_ROOFS)))]), style)
        # The lot front: hedge, fence, low wall or open lawn, with a gap for the driveway.
        kind = rng.choice(["hedge", "fence", "wall", "none"], p=[0.4, 0.25, 0.15, 0.2])
        drive = rng.uniform(0.2, 0.7)
        for a0, a1 in ((0.0, drive - 0.12), (drive + 0.12, 1.0)):
            seg = (a1 - a0) * lot
            if seg < 1.0 or kind == "none":
                continue
            p, t, _ = route.frame(s + (a0 + a1) / 2 * lot, side * (front + 0.8))
            yaw = math.atan2(t[1], t[0])
            if kind == "hedge":
                mb.box(p, 0.0, seg, 0.8, rng.uniform(1.0, 1.7), yaw, C.VEGETATION,
                       _jit(rng, (0.16, 0.32, 0.10)), tile=2.0, jitter=0.1)
            elif kind == "fence":
                mb.box(p, 0.0, seg, 0.06, 1.1, yaw, C.FENCE,
                       _jit(rng, (0.85, 0.83, 0.78) if rng.random() < 0.5 else (0.42, 0.30, 0.20)),
                       tile=1.0, jitter=0.12)
            else:
                mb.box(p, 0.0, seg, 0.3, rng.uniform(0.6, 1.0), yaw, C.WALL,
                       _jit(rng, (0.58, 0.36, 0.28)), tile=2.0)
        for _ in range(int(rng.integers(0, 3))):
            ts = s + rng.uniform(0.0, lot)
            tp, _, _ = route.frame(ts, side * (front + rng.uniform(2.0, 14.0)))
            rect = placer.corners(tp, 0.0, 1.2, 1.2)
            if placer.free(rect):
                trees.append(Tree((float(tp[0]), float(tp[1])), rng.uniform(2.0, 3.5),
                                  rng.uniform(1.8, 3.3), bool(rng.random() < 0.2),
                                  int(rng.integers(1 << 30)), reg.name))
        s += lot


def _park_side(mb: MeshBuilder, placer: _Placer, route: Route, reg: Region, side: int,
               road_half: NDArray[np.float64], rng: np.random.Generator,
               trees: list[Tree]) -> None:
    k = lambda s: min(int(s / _ROUTE_DS), len(route.s_m) - 1)  # noqa: E731
    # A pavilion or kiosk somewhere on one side.
    if side > 0 or rng.random() < 0.5:
        # short routes give short regions: keep the range non-empty
        sc = rng.uniform(reg.s_start_m + 15, max(reg.s_start_m + 15, reg.s_end_m - 15))
        got = _place_rect(placer, route, sc, side, road_half[k(sc)] + rng.uniform(6.0, 12.0),
                          rng.uniform(5.0, 8.0), rng.uniform(5.0, 7.0))
        if got is not None:
            c, yaw = got
            _gable_house(mb, c, yaw, 6.0, 5.0, 3.2, 1.6, _jit(rng, (0.70, 0.55, 0.40)),
                         _jit(rng, (0.30, 0.22, 0.18)), WindowStyle(density=0.5, floor_h=3.2))
    # A fence along part of the park edge.
    f0 = rng.uniform(reg.s_start_m, max(reg.s_start_m, reg.s_end_m - 40.0))
    f1 = f0 + rng.uniform(15.0, 40.0)
    for fs in np.arange(f0, f1, 4.0):
        p, t, _ = route.frame(fs + 2.0, side * (road_half[k(fs)] + 1.2))
        mb.box(p, 0.0, 4.0, 0.05, 1.2, math.atan2(t[1], t[0]), C.FENCE, (0.25, 0.27, 0.25),
               tile=1.0, jitter=0.15)
    s = reg.s_start_m + rng.uniform(0.0, 4.0)
    while s < reg.s_end_m:
        for _ in range(int(rng.integers(0, 3))):
            lat = road_half[k(s)] + rng.uniform(3.0, 32.0)
            tp, _, _ = route.frame(s + rng.uniform(-2.0, 2.0), side * lat)
            rect = placer.corners(tp, 0.0, 1.2, 1.2)
            if placer.free(rect, margin=1.5):
                placer.add(rect)
                trees.append(Tree((float(tp[0]), float(tp[1])), rng.uniform(2.0, 4.5),
                                  rng.uniform(2.0, 4.2), bool(rng.random() < 0.3),
                                  int(rng.integers(1 << 30)), reg.name))
        if rng.random() < 0.25:
            bp, _, _ = route.frame(s, side * (road_half[k(s)] + rng.uniform(2.5, 8.0)))
            r = rng.uniform(0.6, 1.2)
            mb.blob((bp[0], bp[1], r * 0.6), r, C.VEGETATION, _jit(rng, (0.20, 0.36, 0.12)),
                    flags=0)
        s += rng.uniform(4.0, 8.0)


def _street_furniture(mb: MeshBuilder, route: Route, reg: Region, side: int,
                      road_half: NDArray[np.float64], rng: np.random.Generator,
                      lamps: list[NDArray[np.float64]], parking: list[ParkingSlot]) -> None:
    k = lambda s: min(int(s / _ROUTE_DS), len(route.s_m) - 1)  # noqa: E731
    spacing = {"urban": 24.0, "suburban": 32.0, "park": 36.0}[reg.name]
    if reg.name == "suburban" and side > 0:
        spacing = 1e9  # lamps on one side only
    s = reg.s_start_m + rng.uniform(2.0, min(spacing, 20.0))
    while s < reg.s_end_m:
        p, t, n = route.frame(s, side * (road_half[k(s)] + 0.45))
        h = rng.uniform(6.0, 7.5)
        mb.beam((p[0], p[1], 0.0), (p[0], p[1], h), 0.09, C.POLE, (0.35, 0.36, 0.38))
        arm = p - n * side * 1.6
        mb.beam((p[0], p[1], h - 0.1), (arm[0], arm[1], h), 0.05, C.POLE, (0.35, 0.36, 0.38))
        yaw = math.atan2(n[1], n[0])
        mb.box(arm, h - 0.2, 0.6, 0.3, 0.18, yaw, C.POLE, (0.85, 0.85, 0.75), tile=1.0,
               top_flags=0)
        # The lamp's glowing underside.
        lp = np.array([arm[0], arm[1], h - 0.21])
        a = np.array([n[0], n[1], 0.0]) * 0.28
        b = np.array([-n[1], n[0], 0.0]) * 0.13
        mb.poly([lp - a - b, lp - a + b, lp + a + b, lp + a - b], C.POLE, (0.9, 0.9, 0.8),
                normal=(0, 0, -1), flags=LAMP)
        lamps.append(lp - np.array([0.0, 0.0, 0.1]))
        s += spacing * rng.uniform(0.85, 1.15)
    # Traffic signs facing the traffic on their side.
    s = reg.s_start_m + rng.uniform(5.0, 30.0)
    while s < reg.s_end_m - 3.0:
        p, t, n = route.frame(s, side * (road_half[k(s)] + 0.3))
        top = rng.uniform(2.4, 3.0)
        mb.beam((p[0], p[1], 0.0), (p[0], p[1], top), 0.04, C.POLE, (0.55, 0.56, 0.58))
        yaw = math.atan2(t[1], t[0])
        size = rng.uniform(0.6, 0.9)
        col = np.asarray(_SIGN_COLORS[int(rng.integers(len(_SIGN_COLORS)))])
        facing = -t if side < 0 else t
        c = p + facing * 0.06  # plate in front of its post, seen from the traffic
        mb.box(c, top - 0.1, 0.05, size, size, yaw, C.TRAFFIC_SIGN, (0.5, 0.5, 0.5), tile=2.0,
               top_flags=0)
        # Face plate and symbol as decals on the side facing oncoming traffic.
        fc = np.array([c[0], c[1], top - 0.1 + size / 2]) + np.r_[facing, 0.0] * 0.035
        u = np.array([-facing[1], facing[0], 0.0]) * (size / 2)
        v = np.array([0.0, 0.0, size / 2])
        mb.poly([fc - u - v, fc + u - v, fc + u + v, fc - u + v], C.TRAFFIC_SIGN, col,
                normal=np.r_[facing, 0.0], flags=SIGN_FACE, level=1, anchor=fc)
        sym = (0.95, 0.95, 0.95) if col.mean() < 0.7 else (0.1, 0.1, 0.1)
        sc = 0.45 if rng.random() < 0.5 else 0.25
        fc2 = fc + np.r_[facing, 0.0] * 0.005
        mb.poly([fc2 - u * sc - v * 0.6, fc2 + u * sc - v * 0.6, fc2 + u * sc + v * 0.6,
                 fc2 - u * sc + v * 0.6], C.TRAFFIC_SIGN, sym, normal=np.r_[facing, 0.0],
                flags=SIGN_FACE, level=2, anchor=fc)
        s += rng.uniform(35.0, 70.0)
    if reg.name != "park":
        s = reg.s_start_m + rng.uniform(1.0, 6.0)
        while s < reg.s_end_m - 3.0:
            p, t, _ = route.frame(s, side * (road_half[k(s)] - 1.15))
            heading = math.atan2(t[1], t[0])
            parking.append(ParkingSlot((float(p[0]), float(p[1])), heading))
            s += rng.uniform(5.6, 6.6)
