"""A synthetic traversal's scene: the camera model, the world's static polygons with the
season's trees, parked and moving cars, and the sun's shadow casters."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from logloc.errors import UsageError
from logloc.synth import classes as C
from logloc.synth._mesh import (
    CANOPY,
    GROUND,
    HEADLIGHT,
    ROOF,
    TAILLIGHT,
    WINDOW,
    MeshBuilder,
    PolySet,
)
from logloc.synth.conditions import Condition, parse_condition
from logloc.synth.world import LANE_OFFSET_M, Tree, World
from logloc.types import CameraInfo

CAMERA_FRAME = "cam0_optical"


_CAR_COLORS = [
    (0.70, 0.08, 0.08), (0.10, 0.20, 0.55), (0.85, 0.85, 0.85), (0.12, 0.12, 0.13),
    (0.50, 0.52, 0.55), (0.20, 0.40, 0.25), (0.85, 0.70, 0.15), (0.35, 0.20, 0.15),
]


def camera_info(width: int = 320, height: int = 240, hfov_deg: float = 80.0) -> CameraInfo:
    """Pinhole intrinsics (square pixels, centred principal point), plumb_bob with zero D."""
    if width < 8 or height < 8:
        raise UsageError(f"synthetic image size must be at least 8x8, got {width}x{height}")
    if not 10.0 <= hfov_deg <= 150.0:
        raise UsageError(f"synthetic horizontal field of view must be 10-150 deg, got {hfov_deg}")
    f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    k = (f, 0.0, (width - 1) / 2.0, 0.0, f, (height - 1) / 2.0, 0.0, 0.0, 1.0)
    return CameraInfo(width, height, k, (0.0,) * 5, "plumb_bob", CAMERA_FRAME)


@dataclass(frozen=True)
class MovingCar:
    """A car driving along the route: arc length at t=0, lateral offset, signed speed."""

    s0_m: float
    lateral_m: float
    speed_mps: float
    color: tuple[float, float, float]


@dataclass(frozen=True, eq=False)
class Scene:
    """A world dressed for one traversal: season, parked cars, shadows, moving cars."""

    world: World
    condition: Condition
    polys: PolySet
    shadows: NDArray[np.float64]  # (N, K, 3) ground polygons in shadow, last vertex repeated
    moving: tuple[MovingCar, ...]
    lit_windows: NDArray[np.bool_] = field(repr=False, default_factory=lambda: np.zeros(0, bool))
    reach: NDArray[np.float64] = field(repr=False, default_factory=lambda: np.zeros(0))


def _tree(mb: MeshBuilder, tree: Tree, season: str) -> None:
    rng = np.random.default_rng(tree.seed)
    x, y = tree.xy
    bark = (0.30, 0.24, 0.18)
    if tree.conifer:
        mb.beam((x, y, 0.0), (x, y, tree.trunk_h * 0.6), 0.14, C.VEGETATION, bark)
        green = np.array((0.10, 0.24, 0.12)) * rng.uniform(0.85, 1.15)
        z = tree.trunk_h * 0.4
        for lvl in range(3):
            r = tree.canopy_r * (1.0 - 0.25 * lvl)
            h = tree.canopy_r * 1.6
            apex = np.array([x, y, z + h])
            rot = rng.uniform(0, np.pi / 2)
            base = [np.array([x + r * math.cos(rot + k * np.pi / 2),
                              y + r * math.sin(rot + k * np.pi / 2), z]) for k in range(4)]
            for k in range(4):
                mb.poly([base[k], base[(k + 1) % 4], apex], C.VEGETATION,
                        green * (0.8 + 0.1 * k), flags=CANOPY)
            mb.caster(base + [apex])
            z += h * 0.45
        return
    top = tree.trunk_h + 0.5 * tree.canopy_r
    mb.beam((x, y, 0.0), (x, y, top), 0.12 + 0.03 * tree.canopy_r, C.VEGETATION, bark)
    u = rng.random()
    bare = season == "no_foliage" or (season == "mixed_foliage" and u < 0.35)
    if bare:
        for _ in range(int(rng.integers(4, 7))):
            az = rng.uniform(0, 2 * np.pi)
            el = rng.uniform(0.6, 1.1)
            ln = tree.canopy_r * rng.uniform(0.6, 0.95)
            z0 = top - rng.uniform(0.0, 0.6 * tree.canopy_r)
            p0 = np.array([x, y, z0])
            d = np.array([math.cos(az) * math.cos(el), math.sin(az) * math.cos(el), math.sin(el)])
            p1 = p0 + d * ln
            mb.beam(p0, p1, 0.05, C.VEGETATION, bark)
            for _ in range(2):
                az2 = az + rng.uniform(-0.8, 0.8)
                d2 = np.array([math.cos(az2) * 0.6, math.sin(az2) * 0.6, rng.uniform(0.4, 0.9)])
                mb.beam(p1, p1 + d2 * ln * 0.5, 0.025, C.VEGETATION, bark)
        return
    if season == "mixed_foliage":
        autumn = [(0.75, 0.42, 0.10), (0.82, 0.62, 0.14), (0.58, 0.22, 0.08), (0.45, 0.48, 0.14)]
        col = np.asarray(autumn[int(rng.integers(len(autumn)))])
        r = tree.canopy_r * 0.85
    else:
        col = np.array((0.20, 0.38, 0.12)) * rng.uniform(0.8, 1.2, 3)
        r = tree.canopy_r
    cz = tree.trunk_h + 0.6 * r
    mb.blob((x, y, cz), r, C.VEGETATION, col)
    if rng.random() < 0.6:
        off = rng.normal(0, 0.45 * r, 2)
        mb.blob((x + off[0], y + off[1], cz + 0.35 * r), 0.65 * r, C.VEGETATION, col * 1.05)


def _car(mb: MeshBuilder, xy: NDArray[np.float64], yaw: float, color: NDArray[np.float64],
         *, roof_flags: int) -> None:
    a = np.array([math.cos(yaw), math.sin(yaw)])
    mb.box(xy, 0.3, 4.3, 1.8, 0.72, yaw, C.CAR, color, tile=5.0, top_flags=roof_flags,
           jitter=0.0)
    mb.box(xy - a * 0.3, 1.02, 2.3, 1.6, 0.55, yaw, C.CAR, (0.10, 0.12, 0.15), tile=5.0,
           top_flags=roof_flags, top_albedo=color, jitter=0.0)
    b = np.array([-a[1], a[0]])
    for sa in (-1.3, 1.3):
        for sb in (-0.8, 0.8):
            mb.box(xy + a * sa + b * sb, 0.0, 0.65, 0.22, 0.62, yaw, C.CAR, (0.04, 0.04, 0.04),
                   tile=5.0, top=False, jitter=0.0)
    n3 = np.r_[a, 0.0]
    b3 = np.r_[b, 0.0]
    for sgn, flag, col in ((1.0, HEADLIGHT, (0.9, 0.9, 0.85)), (-1.0, TAILLIGHT, (0.6, 0.05, 0.05))):
        face_c = np.r_[xy + a * sgn * 2.15, 0.68] + n3 * sgn * 0.02
        anchor = np.r_[xy + a * sgn * 2.15, 0.66]
        for sb in (-0.62, 0.62):
            c = face_c + b3 * sb
            w, h = b3 * 0.18, np.array([0.0, 0.0, 0.08])
            mb.poly([c - w - h, c + w - h, c + w + h, c - w + h], C.CAR, col, normal=n3 * sgn,
                    flags=flag, level=1, anchor=anchor)


def _parked_cars(world: World, seed: int, snow: bool) -> tuple[PolySet, list[NDArray[np.float64]]]:
    rng = np.random.default_rng(np.random.SeedSequence([world.seed, seed, 31]))
    mb = MeshBuilder(rng)
    for slot in world.parking:
        if rng.random() > 0.4:
            continue
        col = np.asarray(_CAR_COLORS[int(rng.integers(len(_CAR_COLORS)))])
        flip = np.pi if rng.random() < 0.15 else 0.0
        _car(mb, np.asarray(slot.xy) + rng.normal(0, 0.1, 2), slot.yaw + flip + rng.normal(0, 0.02),
             col * rng.uniform(0.85, 1.1), roof_flags=ROOF if snow else 0)
    return mb.build(), mb.casters


def _moving_cars(world: World, seed: int, duration_s: float) -> tuple[MovingCar, ...]:
    rng = np.random.default_rng(np.random.SeedSequence([world.seed, seed, 47]))
    length = world.route.length_m
    out = []
    s = rng.uniform(10.0, 60.0)
    # Oncoming traffic spread over all the road it can reach during the traversal.
    while s < length + 12.0 * duration_s:
        col = _CAR_COLORS[int(rng.integers(len(_CAR_COLORS)))]
        out.append(MovingCar(float(s), LANE_OFFSET_M + float(rng.normal(0, 0.15)),
                             -float(rng.uniform(7.0, 12.0)), col))
        s += rng.uniform(40.0, 120.0)
    return tuple(out)


def _shadow_polygons(casters: list[NDArray[np.float64]], sun_dir: NDArray[np.float64]
                     ) -> NDArray[np.float64]:
    """Each caster's shadow on z = 0: the convex hull of its vertices projected along the sun."""
    hulls = []
    for pts in casters:
        g = pts[:, :2] - sun_dir[None, :2] * (pts[:, 2:3] / sun_dir[2])
        hull = cv2.convexHull(g.astype(np.float32)).reshape(-1, 2).astype(np.float64)
        if len(hull) >= 3:
            hulls.append(hull)
    if not hulls:
        return np.zeros((0, 3, 3))
    kmax = max(len(h) for h in hulls)
    out = np.zeros((len(hulls), kmax, 3))
    for i, h in enumerate(hulls):
        out[i, : len(h), :2] = h
        out[i, len(h) :, :2] = h[-1]  # repeat the last vertex: still the same convex polygon
    return out


def build_scene(
    world: World,
    condition: str | Condition = "overcast",
    *,
    traversal_seed: int = 0,
    dynamic: bool = True,
    duration_s: float = 120.0,
) -> Scene:
    """Dress the world for one traversal under a condition.

    ``traversal_seed`` picks which parking slots are taken and the oncoming traffic, so
    two traversals differ in their dynamic objects as real ones do; ``dynamic=False``
    leaves the street empty (tests that need only the static world).
    """
    cond = parse_condition(condition)
    rng = np.random.default_rng(np.random.SeedSequence([world.seed, 5]))
    mb = MeshBuilder(rng)
    for tree in world.trees:
        _tree(mb, tree, cond.season)
    parts = [world.static, mb.build()]
    casters = list(world.casters) + mb.casters
    moving: tuple[MovingCar, ...] = ()
    if dynamic:
        parked, parked_casters = _parked_cars(world, traversal_seed, cond.snow_cover)
        parts.append(parked)
        casters += parked_casters
        moving = _moving_cars(world, traversal_seed, duration_s)
    polys = PolySet.concat(parts)
    light = cond.lighting
    shadows = np.zeros((0, 3, 3))
    if light.has_sun:
        shadows = _shadow_polygons(casters, np.asarray(light.sun_dir))
    lit = ((polys.flags & WINDOW) != 0) & (polys.rnd < light.window_lit_share)
    reach = np.linalg.norm(polys.verts - polys.anchor[:, None, :], axis=-1).max(axis=1)
    reach[(polys.flags & GROUND) != 0] = np.inf
    return Scene(world, cond, polys, shadows, moving, lit, reach)


_PAINT = (0.123, 0.456, 0.789)  # sentinel albedo marking a car template's paint


@functools.lru_cache(maxsize=1)
def _car_template() -> tuple[PolySet, NDArray[np.bool_]]:
    mb = MeshBuilder(np.random.default_rng(0))
    _car(mb, np.zeros(2), 0.0, np.asarray(_PAINT), roof_flags=0)
    ps = mb.build()
    paint = np.all(np.abs(ps.albedo - np.asarray(_PAINT, np.float32)) < 1e-6, axis=1)
    return ps, paint
