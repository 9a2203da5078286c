"""The procedural world, its regions and condition names."""

from __future__ import annotations

import json

import numpy as np
import pytest

from logloc.errors import UsageError
from logloc.synth import (
    CLASSES,
    PALETTE,
    REGION_NAMES,
    World,
    build_world,
    parse_condition,
    region_at,
)
from logloc.synth.classes import BUILDING, CAR, ROAD, SKY, VEGETATION


def test_same_seed_builds_the_same_world_and_other_seeds_differ(world: World) -> None:
    again = build_world(0)
    assert np.array_equal(again.static.verts, world.static.verts)
    assert np.array_equal(again.static.albedo, world.static.albedo)
    assert again.trees == world.trees
    other = build_world(1)
    assert len(other.static) != len(world.static) or not np.allclose(
        other.static.verts, world.static.verts)


def test_classes_have_fixed_ids_and_a_colour_each() -> None:
    assert len(CLASSES) == len(PALETTE)
    assert CLASSES[0] == "unlabeled"
    assert (CLASSES[ROAD], CLASSES[BUILDING], CLASSES[VEGETATION], CLASSES[SKY], CLASSES[CAR]) == (
        "road", "building", "vegetation", "sky", "car")


def test_regions_tile_the_route_in_order(world: World) -> None:
    assert tuple(r.name for r in world.regions) == REGION_NAMES
    assert world.regions[0].s_start_m == 0.0
    for a, b in zip(world.regions[:-1], world.regions[1:], strict=True):
        assert a.s_end_m == pytest.approx(b.s_start_m)
    assert world.regions[-1].s_end_m == pytest.approx(world.route.length_m)
    assert 300.0 < world.route.length_m < 600.0


def test_each_region_has_its_own_character(world: World) -> None:
    s_of_trees, _ = world.route.project(np.array([t.xy for t in world.trees]))
    region_of = [region_at(world, world.route.at(s)[0]) for s in s_of_trees]
    assert region_of.count("park") > region_of.count("urban")
    # Tall buildings stand in the city, not in the park.
    tall = world.static.verts[world.static.labels == BUILDING][..., 2].max(axis=1) > 12.0
    tall_xy = world.static.anchor[world.static.labels == BUILDING][tall, :2]
    regions = {region_at(world, p) for p in tall_xy[:: max(1, len(tall_xy) // 50)]}
    assert "urban" in regions and "park" not in regions


def test_region_at_reads_the_world_or_its_metadata_alike(world: World) -> None:
    meta = world.to_meta()
    record = {"condition": "overcast", "route": json.dumps(meta)}  # as in the MCAP metadata
    for s in np.linspace(1.0, world.route.length_m - 1.0, 25):
        p, _, n = world.route.frame(float(s), 0.0)
        xyz = np.r_[p + 3.0 * n, 1.6]
        expected = next(r.name for r in world.regions if r.s_start_m <= s <= r.s_end_m)
        assert region_at(world, xyz) == expected
        assert region_at(meta, xyz) == expected
        assert region_at(json.dumps(meta), xyz) == expected
        assert region_at(record, xyz) == expected


def test_region_at_rejects_metadata_without_a_route() -> None:
    with pytest.raises(UsageError, match="route"):
        region_at({"condition": "overcast"}, (0.0, 0.0, 0.0))


def test_conditions_compose_and_have_canonical_names() -> None:
    assert parse_condition("overcast").name == "overcast"
    c = parse_condition("overcast+snow_cover")
    assert (c.illumination, c.snow_cover, c.name) == ("overcast", True, "snow_cover")
    c = parse_condition("no_foliage+night+rain")
    assert (c.illumination, c.weather, c.season) == ("night", "rain", "no_foliage")
    assert c.name == "night+rain+no_foliage"
    assert parse_condition(c.name) == c
    assert parse_condition("winter") == parse_condition("no_foliage+snow_cover")


@pytest.mark.parametrize(("bad", "why"), [
    ("night+sunny", "two illuminations"),
    ("rain+fog", "two weathers"),
    ("sunny+blizzard", "unknown synthetic condition 'blizzard'"),
    ("", "empty"),
])
def test_bad_condition_names_are_refused(bad: str, why: str) -> None:
    with pytest.raises(UsageError, match=why):
        parse_condition(bad)


def test_too_short_route_is_refused() -> None:
    with pytest.raises(UsageError, match="at least 100 m"):
        build_world(0, route_length_m=50.0)
