"""Regions of a synthetic log's route, read from the ``logloc.synth`` metadata it carries:
what ground truth needs to name each query image's region without the synthetic world."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from logloc.errors import UsageError


def region_along(route_s_m: NDArray[np.float64], route_xy: NDArray[np.float64],
                 regions: Sequence[tuple[str, float, float]], xyz: ArrayLike) -> str:
    """Name of the region ``(name, s_start_m, s_end_m)`` holding the route sample nearest to
    a position (past either end: the first or last region)."""
    p = np.asarray(xyz, dtype=np.float64).reshape(-1)[:2]
    d2 = ((route_xy - p) ** 2).sum(-1)
    s = float(route_s_m[int(np.argmin(d2))])
    for name, s0, s1 in regions:
        if s0 <= s <= s1:
            return name
    return regions[-1][0] if s > regions[-1][2] else regions[0][0]


def region_at(meta: Mapping[str, Any] | str, xyz: ArrayLike) -> str:
    """Region name ('urban', 'suburban', 'park') of the route stretch nearest to a position.

    ``meta`` is the ``logloc.synth`` metadata (dict or its JSON text, as written into every
    synthetic log) or the ``route`` JSON inside it.

    Raises:
        UsageError: the metadata has no usable route and regions.
    """
    record: Any = json.loads(meta) if isinstance(meta, str) else meta
    if "route" in record and isinstance(record["route"], (str, Mapping)):
        route = record["route"]
        record = json.loads(route) if isinstance(route, str) else route
    try:
        route_s = np.asarray(record["route_s_m"], dtype=np.float64)
        route_xy = np.asarray(record["route_xy"], dtype=np.float64).reshape(-1, 2)
        regions = [(r["name"], float(r["s_start_m"]), float(r["s_end_m"]))
                   for r in record["regions"]]
    except (KeyError, TypeError, ValueError) as err:
        raise UsageError(f"synthetic world metadata has no usable route/regions: {err}") from err
    return region_along(route_s, route_xy, regions, xyz)
