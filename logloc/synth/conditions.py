"""Named appearance conditions (illumination, weather, season) and how they compose."""

from __future__ import annotations

import math
from dataclasses import dataclass

from logloc.errors import UsageError

ILLUMINATIONS = ("overcast", "sunny", "low_sun", "dusk", "night")
WEATHERS = ("rain", "snow", "fog")
SEASONS = ("foliage", "mixed_foliage", "no_foliage")
GROUND_COVERS = ("snow_cover",)
REFERENCE_CONDITION = "overcast"

# Shorthands for common combinations, expanded before parsing.
PRESETS: dict[str, str] = {
    "winter": "overcast+no_foliage+snow_cover",
    "autumn": "overcast+mixed_foliage",
    "snowy_night": "night+snow+no_foliage+snow_cover",
}


@dataclass(frozen=True)
class Lighting:
    """What an illumination preset means for the renderer (colours are linear-ish RGB)."""

    ambient: tuple[float, float, float]
    sun: tuple[float, float, float]
    sun_azimuth_deg: float
    sun_elevation_deg: float
    sky_zenith: tuple[float, float, float]
    sky_horizon: tuple[float, float, float]
    window_lit_share: float
    lamps_on: bool
    headlights_on: bool
    noise_sigma: float
    hour: float  # local time of day the traversal is recorded at

    @property
    def has_sun(self) -> bool:
        return self.sun_elevation_deg > 0.0 and max(self.sun) > 0.0

    @property
    def sun_dir(self) -> tuple[float, float, float]:
        """Unit vector from the ground towards the sun (world: x east, y north, z up)."""
        az, el = math.radians(self.sun_azimuth_deg), math.radians(self.sun_elevation_deg)
        return (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el))


LIGHTING: dict[str, Lighting] = {
    "overcast": Lighting((0.80, 0.80, 0.82), (0.0, 0.0, 0.0), 0.0, 0.0,
                         (0.70, 0.72, 0.76), (0.86, 0.87, 0.88), 0.0, False, False, 0.0, 11.0),
    "sunny": Lighting((0.45, 0.47, 0.55), (0.75, 0.70, 0.60), 300.0, 42.0,
                      (0.28, 0.48, 0.85), (0.68, 0.80, 0.95), 0.0, False, False, 0.0, 13.0),
    "low_sun": Lighting((0.38, 0.34, 0.36), (1.00, 0.72, 0.45), 330.0, 11.0,
                        (0.40, 0.55, 0.85), (1.00, 0.80, 0.55), 0.0, False, False, 0.005, 8.0),
    "dusk": Lighting((0.26, 0.22, 0.28), (0.0, 0.0, 0.0), 0.0, -4.0,
                     (0.16, 0.18, 0.38), (0.85, 0.50, 0.35), 0.3, True, True, 0.012, 19.5),
    "night": Lighting((0.035, 0.037, 0.05), (0.0, 0.0, 0.0), 0.0, -30.0,
                      (0.01, 0.012, 0.03), (0.05, 0.05, 0.07), 0.45, True, True, 0.02, 23.0),
}


@dataclass(frozen=True)
class Condition:
    """One appearance condition: an illumination, at most one weather, a season, snow cover."""

    illumination: str = REFERENCE_CONDITION
    weather: str | None = None
    season: str = "foliage"
    snow_cover: bool = False

    @property
    def name(self) -> str:
        """Canonical name: 'overcast', or the atoms that differ from it joined by '+'."""
        parts = [] if self.illumination == REFERENCE_CONDITION else [self.illumination]
        if self.weather:
            parts.append(self.weather)
        if self.season != "foliage":
            parts.append(self.season)
        if self.snow_cover:
            parts.append("snow_cover")
        return "+".join(parts) if parts else REFERENCE_CONDITION

    @property
    def lighting(self) -> Lighting:
        return LIGHTING[self.illumination]

    def __str__(self) -> str:
        return self.name


def parse_condition(spec: str | Condition) -> Condition:
    """'night', 'overcast+snow_cover', 'rain+no_foliage', 'winter' -> Condition.

    Atoms combine with '+' (',' also works); at most one atom per family. Atoms not given
    keep the reference: overcast, no weather, full foliage, bare ground.
    """
    if isinstance(spec, Condition):
        return spec
    text = spec.strip().lower()
    if not text:
        raise UsageError("empty synthetic condition name")
    atoms: list[str] = []
    for raw in text.replace(",", "+").split("+"):
        atom = raw.strip().replace("-", "_")
        if not atom:
            continue
        atoms.extend(PRESETS[atom].split("+") if atom in PRESETS else [atom])
    illum: str | None = None
    weather: str | None = None
    season: str | None = None
    snow_cover = False
    for atom in atoms:
        if atom in ILLUMINATIONS:
            if illum is not None and illum != atom:
                raise UsageError(f"condition {spec!r} names two illuminations: {illum}, {atom}")
            illum = atom
        elif atom in WEATHERS:
            if weather is not None and weather != atom:
                raise UsageError(f"condition {spec!r} names two weathers: {weather}, {atom}")
            weather = atom
        elif atom in SEASONS:
            if season is not None and season != atom:
                raise UsageError(f"condition {spec!r} names two seasons: {season}, {atom}")
            season = atom
        elif atom in GROUND_COVERS:
            snow_cover = True
        else:
            known = ", ".join(ILLUMINATIONS + WEATHERS + SEASONS + GROUND_COVERS + tuple(PRESETS))
            raise UsageError(f"unknown synthetic condition {atom!r} in {spec!r}; known: {known}")
    return Condition(illum or REFERENCE_CONDITION, weather, season or "foliage", snow_cover)
