"""The procedural world: built from one seed, its route (``route.py``) through urban,
suburban and park regions and the objects along it (``objects.py``); its metadata."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from logloc.errors import UsageError
from logloc.io.regions import region_along
from logloc.io.regions import region_at as read_region_at
from logloc.synth._mesh import (
    MeshBuilder,
    PolySet,
)

from .objects import (
    ParkingSlot,
    Tree,
    _ground,
    _park_side,
    _Placer,
    _street_furniture,
    _suburban_side,
    _urban_side,
)
from .route import (
    _ROUTE_DS,
    LANE_OFFSET_M,
    REGION_NAMES,
    Region,
    Route,
    _build_route,
    _profile,
    _regions,
)

__all__ = ["LANE_OFFSET_M", "REGION_NAMES", "ParkingSlot", "Region", "Route", "Tree", "World",
           "build_world", "region_at"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class World:
    """Everything static: route, regions, static polygons, trees, lamps, parking slots.

    Trees are kept as parameters because their look depends on the season; parked cars
    are slots because which are taken differs per traversal.
    """

    seed: int
    route: Route
    regions: tuple[Region, ...]
    static: PolySet
    trees: tuple[Tree, ...]
    lamps: NDArray[np.float64]  # (M, 3) lamp head positions
    parking: tuple[ParkingSlot, ...]
    road_half_m: NDArray[np.float64]  # per route sample
    casters: tuple[NDArray[np.float64], ...] = ()  # convex solids that cast sun shadows
    meta: dict[str, Any] = field(default_factory=dict)

    def to_meta(self) -> dict[str, Any]:
        """JSON-able description enough for region_at() without rebuilding the world."""
        step = max(1, int(round(2.0 / _ROUTE_DS)))
        idx = np.unique(np.r_[np.arange(0, len(self.route.s_m), step), len(self.route.s_m) - 1])
        return {
            "world_seed": self.seed,
            "route_length_m": round(self.route.length_m, 3),
            "route_s_m": [round(float(v), 3) for v in self.route.s_m[idx]],
            "route_xy": [[round(float(x), 3), round(float(y), 3)] for x, y in self.route.xy[idx]],
            "regions": [
                {"name": r.name, "s_start_m": round(r.s_start_m, 3), "s_end_m": round(r.s_end_m, 3)}
                for r in self.regions
            ],
        }


def region_at(meta_or_world: World | Mapping[str, Any] | str, xyz: ArrayLike) -> str:
    """Region name ('urban', 'suburban', 'park') of the route stretch nearest to a position.

    ``meta_or_world`` is a World, the ``logloc.synth`` metadata (dict or its JSON text, as
    written into every synthetic log) or the ``route`` JSON inside it (read by
    ``logloc.io.regions``, which ground truth uses without this world).
    """
    if isinstance(meta_or_world, World):
        regions = [(r.name, r.s_start_m, r.s_end_m) for r in meta_or_world.regions]
        return region_along(meta_or_world.route.s_m, meta_or_world.route.xy, regions, xyz)
    return read_region_at(meta_or_world, xyz)


# --------------------------------------------------------------------------- route


# --------------------------------------------------------------------------- placement


# --------------------------------------------------------------------------- palettes


# --------------------------------------------------------------------------- build


def build_world(seed: int = 0, route_length_m: float = 420.0) -> World:
    """Build the world for a seed: same seed, same world, polygon for polygon."""
    if route_length_m < 100.0:
        raise UsageError(f"synthetic route length must be at least 100 m, got {route_length_m}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7001]))
    route = _build_route(route_length_m, rng)
    regions = _regions(route.length_m)
    road_half = _profile(route.s_m, regions, {"urban": 5.6, "suburban": 5.0, "park": 3.6})
    walk = _profile(route.s_m, regions, {"urban": 3.2, "suburban": 2.2, "park": 0.0})
    mb = MeshBuilder(rng)
    _ground(mb, route, regions, road_half, walk, rng)
    placer = _Placer(route, road_half + walk + 0.3)
    trees: list[Tree] = []
    lamps: list[NDArray[np.float64]] = []
    parking: list[ParkingSlot] = []
    for reg in regions:
        for side in (-1, 1):
            if reg.name == "urban":
                _urban_side(mb, placer, route, reg, side, road_half, walk, rng, trees)
            elif reg.name == "suburban":
                _suburban_side(mb, placer, route, reg, side, road_half, walk, rng, trees)
            else:
                _park_side(mb, placer, route, reg, side, road_half, rng, trees)
            _street_furniture(mb, route, reg, side, road_half, rng, lamps, parking)
    world = World(
        seed=seed,
        route=route,
        regions=regions,
        static=mb.build(),
        trees=tuple(trees),
        lamps=np.asarray(lamps, dtype=np.float64).reshape(-1, 3),
        parking=tuple(parking),
        road_half_m=road_half,
        casters=tuple(mb.casters),
    )
    logger.debug("synthetic world seed=%d: %d polygons, %d trees, %d lamps, %d slots",
                 seed, len(world.static), len(trees), len(lamps), len(parking))
    return world


