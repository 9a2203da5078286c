"""generate(): render a map traversal and query traversals of the world into log files."""

from __future__ import annotations

import functools
import json
import logging
import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from logloc.errors import UsageError
from logloc.io.atomic import atomic_path, output_group
from logloc.synth.conditions import REFERENCE_CONDITION, parse_condition
from logloc.synth.render import render_frame
from logloc.synth.scene import CAMERA_FRAME, build_scene, camera_info
from logloc.synth.traversal import (
    BASE_FRAME,
    MOTIONS,
    WORLD_FRAME,
    FramePlan,
    TraversalSpec,
    make_traversal,
    plan_frames,
)
from logloc.synth.world import World, build_world
from logloc.synth.writers import FORMATS, SUFFIX, FrameRecord, depth_to_mm, open_writer

logger = logging.getLogger(__name__)

# One condition per family, so the default set exercises illumination, weather and season.
DEFAULT_QUERY_CONDITIONS: tuple[str, ...] = (
    "sunny", "night", "rain", "fog", "snow+no_foliage+snow_cover", "mixed_foliage",
)


@dataclass(frozen=True)
class SynthConfig:
    """What generate() writes: one map traversal and one query traversal per condition."""

    frames: int = 120
    width: int = 320
    height: int = 240
    hfov_deg: float = 80.0
    seed: int = 0
    world_seed: int | None = None  # None: same as seed
    route_length_m: float = 420.0
    reference_condition: str = REFERENCE_CONDITION
    query_conditions: tuple[str, ...] = DEFAULT_QUERY_CONDITIONS
    fmt: str = "ros2"
    jpeg_quality: int = 90
    dynamic: bool = True  # parked and moving cars that differ per traversal
    queries: bool = True  # False: write only the map traversal
    query_motion: tuple[str, ...] = ()  # stops, speed, reverse (logloc.synth.traversal.MOTIONS)

    @property
    def resolved_world_seed(self) -> int:
        return self.seed if self.world_seed is None else self.world_seed

    def validate(self) -> None:
        if self.fmt not in FORMATS:
            raise UsageError(f"unknown synthetic log format {self.fmt!r}; "
                             f"choose one of {', '.join(FORMATS)}")
        if self.frames < 1:
            raise UsageError(f"synthetic traversal needs at least 1 frame, got {self.frames}")
        if not 1 <= self.jpeg_quality <= 100:
            raise UsageError(f"JPEG quality must be 1-100, got {self.jpeg_quality}")
        parse_condition(self.reference_condition)
        for c in self.query_conditions:
            parse_condition(c)
        bad = [m for m in self.query_motion if m not in MOTIONS]
        if bad:
            raise UsageError(f"unknown query motion {', '.join(bad)}; choose from {', '.join(MOTIONS)}")


def _file_stem(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_+.-]", "_", name)


@dataclass(frozen=True, eq=False)
class RenderedFrame:
    """One frame of a traversal as generate() writes it, before encoding."""

    plan: FramePlan
    rgb: NDArray[np.uint8]
    labels: NDArray[np.uint8]
    depth_m: NDArray[np.float32]


@functools.lru_cache(maxsize=2)
def _world(seed: int, route_length_m: float) -> World:
    # Worlds are never modified after building; repeated generate() calls share one.
    return build_world(seed, route_length_m)


def traversals(config: SynthConfig, world: World | None = None
               ) -> list[tuple[TraversalSpec, str]]:
    """The traversals generate() writes, map first, with their file names."""
    config.validate()
    world = _world(config.resolved_world_seed, config.route_length_m) if world is None else world
    suffix = SUFFIX[config.fmt]
    ref = parse_condition(config.reference_condition)
    out = [(make_traversal(world, ref, seed=config.seed, index=None),
            f"map_{_file_stem(ref.name)}{suffix}")]
    used = {out[0][1]}
    conds: Sequence[str] = config.query_conditions if config.queries else ()
    for i, text in enumerate(conds):
        cond = parse_condition(text)
        name = f"query_{_file_stem(cond.name)}{suffix}"
        if name in used:
            name = f"query_{_file_stem(cond.name)}_{i}{suffix}"
        used.add(name)
        out.append((make_traversal(world, cond, seed=config.seed, index=i, motion=config.query_motion), name))
    return out


def render_traversal(world: World, spec: TraversalSpec, config: SynthConfig
                     ) -> Iterator[RenderedFrame]:
    """Render a traversal frame by frame: the ground truth behind its log."""
    cam = camera_info(config.width, config.height, config.hfov_deg)
    plans = plan_frames(world, spec, config.frames)
    scene = build_scene(world, spec.condition, traversal_seed=spec.seed,
                        dynamic=config.dynamic, duration_s=plans[-1].time_s + 1.0)
    for plan in plans:
        rgb, labels, depth = render_frame(scene, plan.world_from_camera, cam, time_s=plan.time_s,
                                          frame_seed=spec.seed * 100_003 + plan.index)
        yield RenderedFrame(plan, rgb, labels, depth)


def _write_traversal(world: World, spec: TraversalSpec, config: SynthConfig, path: Path,
                     tick: Callable[[], None]) -> None:
    cam = camera_info(config.width, config.height, config.hfov_deg)
    info = {
        "generator": "logloc.synth",
        "condition": spec.condition.name,
        "traversal": "reference" if spec.index is None else str(spec.index),
        "seed": str(config.seed),
        "world_seed": str(world.seed),
        "traversal_seed": str(spec.seed),
        "frames": str(config.frames),
        "width": str(config.width),
        "height": str(config.height),
        "day": str(spec.day),
        "lateral_offset_m": f"{spec.lateral_offset_m:.4f}",
        "heading_offset_deg": f"{spec.heading_offset_deg:.4f}",
        "speed_factor": f"{spec.speed_factor:.4f}",
        **({"motion": ",".join(spec.motion)} if spec.motion else {}),
        "route": json.dumps(world.to_meta(), sort_keys=True),
    }
    with atomic_path(path) as tmp:
        writer = open_writer(config.fmt, tmp, cam, (WORLD_FRAME, BASE_FRAME, CAMERA_FRAME))
        try:
            started = False
            for fr in render_traversal(world, spec, config):
                if not started:
                    writer.write_start(info, fr.plan.stamp_ns)
                    started = True
                ok, jpeg = cv2.imencode(".jpg", np.ascontiguousarray(fr.rgb[..., ::-1]),
                                        [cv2.IMWRITE_JPEG_QUALITY, config.jpeg_quality])
                if not ok:
                    raise UsageError(f"JPEG encoding failed for frame {fr.plan.index} of {path}")
                writer.write_frame(FrameRecord(fr.plan.stamp_ns, jpeg.tobytes(), fr.labels,
                                               depth_to_mm(fr.depth_m), fr.plan.world_from_camera,
                                               fr.plan.world_from_base))
                tick()
        finally:
            writer.close()


def generate(
    out_dir: str | Path,
    config: SynthConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[Path]:
    """Write ``map_<reference>`` and ``query_<condition>`` logs into ``out_dir``.

    The same config gives byte-identical files. ``progress(done, total)`` is called after
    every rendered frame. Returns the written paths, map first. ``config`` defaults to
    ``SynthConfig()``.
    """
    config = SynthConfig() if config is None else config
    config.validate()
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise UsageError(f"synthetic output {out} exists and is not a directory")
    world = _world(config.resolved_world_seed, config.route_length_m)
    jobs = [(spec, out / name) for spec, name in traversals(config, world)]
    total = len(jobs) * config.frames
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, total)

    paths = []
    # The logs of one world appear together or not at all (a full disk leaves none).
    with output_group():
        for spec, path in jobs:
            logger.info("rendering %s traversal (%s) -> %s", spec.name, spec.condition.name, path)
            _write_traversal(world, spec, config, path, tick)
            paths.append(path)
    return paths
