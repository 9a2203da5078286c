"""Synthetic seasons world: a procedural route, conditions, a renderer and log writers."""

from logloc.synth.classes import CLASSES, PALETTE, colorize_labels
from logloc.synth.conditions import (
    ILLUMINATIONS,
    PRESETS,
    REFERENCE_CONDITION,
    SEASONS,
    WEATHERS,
    Condition,
    parse_condition,
)
from logloc.synth.generate import (
    DEFAULT_QUERY_CONDITIONS,
    RenderedFrame,
    SynthConfig,
    generate,
    render_traversal,
    traversals,
)
from logloc.synth.render import render_frame
from logloc.synth.scene import Scene, build_scene, camera_info
from logloc.synth.traversal import (
    BASE_FROM_CAMERA,
    FramePlan,
    TraversalSpec,
    make_traversal,
    plan_frames,
)
from logloc.synth.world import REGION_NAMES, Region, Route, World, build_world, region_at
from logloc.synth.writers import METADATA_NAME

__all__ = [
    "BASE_FROM_CAMERA",
    "CLASSES",
    "DEFAULT_QUERY_CONDITIONS",
    "ILLUMINATIONS",
    "METADATA_NAME",
    "PALETTE",
    "PRESETS",
    "REFERENCE_CONDITION",
    "REGION_NAMES",
    "SEASONS",
    "WEATHERS",
    "Condition",
    "FramePlan",
    "Region",
    "RenderedFrame",
    "Route",
    "Scene",
    "SynthConfig",
    "TraversalSpec",
    "World",
    "build_scene",
    "build_world",
    "camera_info",
    "colorize_labels",
    "generate",
    "make_traversal",
    "parse_condition",
    "plan_frames",
    "region_at",
    "render_frame",
    "render_traversal",
    "traversals",
]
