"""Traversals of the route: per-frame stamps and ground-truth vehicle and camera poses."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from logloc.synth.conditions import Condition
from logloc.synth.world import LANE_OFFSET_M, World
from logloc.types import Pose

# 2024-03-04 00:00:00 UTC: traversal k is recorded on day ``day`` after this.
EPOCH_NS = 1_709_510_400 * 1_000_000_000
CAMERA_TICK_NS = 100_000_000  # the camera runs at 10 Hz; kept frames fall on its ticks
NOMINAL_SPEED_MPS = 8.5
CAMERA_HEIGHT_M = 1.6
WORLD_FRAME = "world"
BASE_FRAME = "base_link"

# base_link (x forward, y left, z up) -> optical (x right, y down, z forward), camera
# 1.2 m ahead of base_link and 1.6 m above the ground.
BASE_FROM_CAMERA = Pose.from_rt(
    np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]),
    np.array([1.2, 0.0, CAMERA_HEIGHT_M]),
)


@dataclass(frozen=True)
class TraversalSpec:
    """How one drive along the route differs from the others."""

    name: str  # "reference" or "query_<i>"
    index: int | None  # query index; None for the reference
    condition: Condition
    seed: int
    lateral_offset_m: float
    heading_offset_deg: float
    speed_factor: float
    start_s_m: float
    day: int
    start_ns: int
    motion: tuple[str, ...] = ()  # of MOTIONS: how a query drives besides its constant speed


# Query motions (SynthConfig.query_motion): "stops" stands still a few times (frames keep
# coming at the camera's rate), "speed" alternates stretches at half and double speed,
# "reverse" drives the route backwards (in reverse gear: the camera still looks the way
# the map's does, so the views are the map's in reverse order).
MOTION_STOPS = "stops"
MOTION_SPEED = "speed"
MOTION_REVERSE = "reverse"
MOTIONS = (MOTION_STOPS, MOTION_SPEED, MOTION_REVERSE)


def motion_progress(n_frames: int, motion: tuple[str, ...], seed: int) -> np.ndarray:
    """(n,) progress along the route in nominal frame steps (0 at the first frame): 1 per
    frame at constant speed, 0 during a stop, 0.5 / 2 in slow / fast stretches."""
    step = np.ones(max(0, n_frames - 1))
    if not step.size:
        return np.zeros(n_frames)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 5]))
    if MOTION_SPEED in motion:
        i, fast = 0, bool(rng.random() < 0.5)
        while i < step.size:
            run = int(rng.integers(8, 20))
            step[i:i + run] = 2.0 if fast else 0.5
            fast = not fast
            i += run + int(rng.integers(5, 15))  # some constant speed between
    if MOTION_STOPS in motion:
        for _ in range(max(1, n_frames // 40)):
            at = int(rng.integers(0, step.size))
            step[at:at + int(rng.integers(5, 12))] = 0.0
    return np.concatenate([[0.0], np.cumsum(step)])


@dataclass(frozen=True)
class FramePlan:
    index: int
    stamp_ns: int
    time_s: float
    s_m: float
    world_from_base: Pose
    world_from_camera: Pose


def make_traversal(
    world: World, condition: Condition, *, seed: int, index: int | None, motion: tuple[str, ...] = ()
) -> TraversalSpec:
    """Reference (index None): lane centre, no offsets. Queries: offsets drawn from seed."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0 if index is None else index + 1,
                                                        world.seed, 77]))
    hour = condition.lighting.hour
    if index is None:
        day = 0
        lateral, heading, speed, start = 0.0, 0.0, 1.0, 0.0
    else:
        day = 7 * (index + 1) + int(rng.integers(0, 5))
        # Toward the centre line up to 2 m, toward the parked cars at most 1.2 m.
        mag = float(rng.uniform(0.5, 2.0))
        lateral = mag if rng.random() < 0.6 else -min(mag, 1.2)
        heading = float(rng.uniform(2.0, 4.0)) * (1.0 if rng.random() < 0.5 else -1.0)
        speed = float(rng.uniform(0.92, 1.06))
        start = float(rng.uniform(0.0, 1.5))
    minutes = float(rng.uniform(0.0, 20.0))
    start_ns = EPOCH_NS + day * 86_400 * 1_000_000_000 + int(round((hour * 60 + minutes) * 60e9))
    start_ns -= start_ns % CAMERA_TICK_NS
    name = "reference" if index is None else f"query_{index}"
    return TraversalSpec(name, index, condition, int(rng.integers(1 << 31)), lateral, heading,
                         speed, start, day, start_ns, motion if index is not None else ())


def plan_frames(world: World, spec: TraversalSpec, n_frames: int) -> list[FramePlan]:
    """Frames spaced evenly in time along the route, with the spec's offsets and a wobble."""
    margin = 6.0
    usable = world.route.length_m - 2 * margin - 2.0
    spacing = usable / max(1, n_frames - 1) / 1.08  # room for the fastest query
    ticks = max(1, int(round(spacing / NOMINAL_SPEED_MPS / (CAMERA_TICK_NS * 1e-9))))
    dt_s = ticks * CAMERA_TICK_NS * 1e-9
    speed = spacing * spec.speed_factor / dt_s
    rng = np.random.default_rng(np.random.SeedSequence([spec.seed, 3]))
    ph = rng.uniform(0, 2 * np.pi, 6)
    wobble = 0.0 if spec.index is None else 1.0
    progress = motion_progress(n_frames, spec.motion, spec.seed)
    # the whole drive stays on the route: a motion that covers more ground is scaled down
    span = usable / (spacing * spec.speed_factor)
    if progress[-1] > span:
        progress = progress * (span / progress[-1])
    end_s = margin + spec.start_s_m + speed * dt_s * progress[-1]
    out = []
    for i in range(n_frames):
        t = i * dt_s
        along = speed * dt_s * progress[i]
        moving = 1.0 if i == 0 or progress[i] != progress[i - 1] else 0.0
        s = margin + spec.start_s_m + along
        if MOTION_REVERSE in spec.motion:
            s = end_s - along
        s += 0.2 * spacing * math.sin(0.9 * t + ph[0]) * wobble * (moving if spec.motion else 1.0)
        s = min(s, world.route.length_m - margin)
        lat = -LANE_OFFSET_M + spec.lateral_offset_m + 0.25 * wobble * math.sin(s / 23.0 + ph[1])
        p, tang, _ = world.route.frame(s, lat)
        yaw = math.atan2(tang[1], tang[0]) + math.radians(
            spec.heading_offset_deg + 1.5 * wobble * math.sin(s / 17.0 + ph[2]))
        pitch = math.radians(0.8 * wobble * math.sin(s / 5.0 + ph[3]))
        roll = math.radians(0.6 * wobble * math.sin(s / 7.0 + ph[4]))
        z = 0.02 * wobble * math.sin(s / 3.0 + ph[5])
        world_from_base = Pose.from_rt(_rpy(roll, pitch, yaw), np.array([p[0], p[1], z]))
        stamp_ns = spec.start_ns + i * ticks * CAMERA_TICK_NS
        out.append(FramePlan(i, stamp_ns, t, s, world_from_base, world_from_base @ BASE_FROM_CAMERA))
    return out


def _rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def camera_pose_at(
    world: World, s_m: float, lateral_m: float = -LANE_OFFSET_M, yaw_deg: float = 0.0
) -> Pose:
    """world_from_camera of a level vehicle at arc length s, lateral offset, extra yaw."""
    p, tang, _ = world.route.frame(s_m, lateral_m)
    yaw = math.atan2(tang[1], tang[0]) + math.radians(yaw_deg)
    world_from_base = Pose.from_rt(_rpy(0.0, 0.0, yaw), np.array([p[0], p[1], 0.0]))
    return world_from_base @ BASE_FROM_CAMERA
