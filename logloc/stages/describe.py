"""The describe stage: a global-descriptor channel per camera, into a new MCAP file."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from logloc.descriptors import DEFAULT_METHOD, DescriptorMethod, save_state
from logloc.errors import KIND_MISMATCH, MapError, UsageError
from logloc.io.log import NO_POSES, FrameFilter, open_log
from logloc.io.mcap_out import McapOut
from logloc.mapdb import METHOD_ATTACHMENT, load_map
from logloc.options import (
    STRICT_HELP,
    cameras_option,
    internal,
    method_options_option,
    option,
    positive_int,
)
from logloc.stages.base import Files, RunContext, Stage, Window
from logloc.stages.common import (
    DEFAULT_BATCH,
    DEFAULT_FIT_IMAGES,
    add_damaged,
    check_outputs,
    described,
    frame_total,
)
from logloc.stages.method import MethodPayload, prepare_method
from logloc.stages.parts import merged_messages, move_into_place, write_raw


@dataclass(frozen=True)
class DescribeConfig:
    """What a describe run computes. With ``map_path`` the method and its fitted state are
    the map's (so descriptors compare with that map's): a ``method`` given too must be the
    map's; without a map, ``method`` (None: the default method) is fitted on the logs where
    it needs a fit."""

    method: str | DescriptorMethod | None = option(None, "--method", "descriptor method ({methods}); default " f"{DEFAULT_METHOD}, or the map's with --map (another one is refused)")
    method_options: Mapping[str, Any] = method_options_option()
    map_path: str | Path | None = option(None, "--map", "take the method and its fitted state from this map")
    cameras: tuple[str, ...] | None = cameras_option()
    every_n: int = option(1, "--every-n", "use every N-th frame", type=positive_int)
    fit_images: int = internal(DEFAULT_FIT_IMAGES, "images the method is fitted on: a knob of the Python API")
    batch_size: int = internal(DEFAULT_BATCH, "images per describe call: a memory/speed knob of the Python API")
    strict: bool = option(False, "--strict", STRICT_HELP)

    def validate(self) -> None:
        if self.every_n < 1:
            raise UsageError(f"--every-n must be >= 1, got {self.every_n}")


@dataclass
class DescribeSummary:
    path: Path
    method_id: str
    frames: int
    damaged: dict[str, dict[str, int]] = field(default_factory=dict)  # camera -> reason -> images


class DescribeStage(Stage[DescribeConfig]):
    name = "describe"

    def check(self, inputs: Sequence[Path], outputs: Files) -> None:
        self.config.validate()
        check_outputs([*inputs, *([self.config.map_path] if self.config.map_path else [])], outputs.mcap)

    def prepare(self, inputs: Sequence[Path], cache: Path | None = None, resume: bool = False) -> MethodPayload:
        c = self.config
        if c.map_path is not None:
            mp = load_map(c.map_path)
            given = c.method.name if isinstance(c.method, DescriptorMethod) else c.method
            if given is not None and given not in (mp.method.name, mp.method_id):
                raise MapError(f"{c.map_path}: map was built with descriptor method '{mp.method.name}', "
                               f"not '{given}' as --method asks; leave --method out to use the map's",
                               path=c.map_path, kind=KIND_MISMATCH)
            have = mp.method.options()
            for key, value in sorted(dict(c.method_options).items()):
                if key not in have or have[key] != value:  # the map's fitted state is for its options
                    raise MapError(f"{c.map_path}: map's '{mp.method.name}' has {key}={have.get(key, '(none)')!r}, "
                                   f"not {value!r} as --method-opt or --weights asks; leave it out to use the "
                                   "map's", path=c.map_path, kind=KIND_MISMATCH)
            return MethodPayload(save_state(mp.method), mp.method)
        return prepare_method(c.method if c.method is not None else DEFAULT_METHOD, c.method_options, inputs,
                              c.cameras, c.fit_images, NO_POSES, cache, resume)

    def for_workers(self) -> DescribeStage:
        if isinstance(self.config.method, DescriptorMethod):
            return DescribeStage(dataclasses.replace(self.config, method=self.config.method.name))
        return self

    def fleet_config(self, payload: Any) -> dict[str, Any]:
        c = self.config
        return {"method_id": payload.get().method_id, "cameras": list(c.cameras) if c.cameras else None, "every_n": c.every_n, "strict": c.strict,
                "map": str(c.map_path) if c.map_path else None}

    def run(self, ctx: RunContext, inputs: Sequence[Path], window: Window, part: Files) -> dict[str, Any]:
        c = self.config
        m = ctx.payload.get()
        n = 0
        with open_log(inputs) as lg:
            total = frame_total(lg, c.cameras, c.every_n, window.start_ns, window.end_ns)
            with McapOut(part.mcap) as mo:
                frames = lg.frames(c.cameras, FrameFilter(window.start_ns, window.end_ns, c.every_n),
                                   poses=NO_POSES, with_labels=m.needs_labels, strict=c.strict,
                                   distinct_stamps=False)  # a descriptor per message, whatever its stamp
                for frame, vec in described(frames, m, c.batch_size):
                    mo.write_descriptor(
                        frame.namespace, log_time_ns=frame.log_time_ns, stamp_ns=frame.stamp_ns,
                        frame_id=frame.frame_id, source_topic=frame.topic, method=m.method_id,
                        metric=m.metric, vector=vec,
                    )
                    n += 1
                    ctx.progress(n, total)
                mo.add_attachment(METHOD_ATTACHMENT, ctx.payload.state)
        return {"frames": n, "count": n, "method_id": m.method_id, "damaged": frames.stats.damaged_by_camera()}

    def merge(self, payload: Any, parts: Sequence[tuple[Files, dict[str, Any]]], outputs: Files, *,
              scratch: Path, move: bool = False) -> DescribeSummary:
        if move and len(parts) == 1:
            move_into_place([(parts[0][0].mcap, outputs.mcap)])
        else:
            with McapOut(outputs.mcap) as mo:
                for msg in merged_messages([p.mcap for p, _ in parts], scratch):
                    write_raw(mo, msg)
                mo.add_attachment(METHOD_ATTACHMENT, payload.state)
        damaged: dict[str, dict[str, int]] = {}
        for _, info in parts:
            add_damaged(damaged, info.get("damaged", {}))
        method_id = parts[0][1]["method_id"] if parts else payload.get().method_id
        return DescribeSummary(outputs.mcap, method_id, sum(int(i["frames"]) for _, i in parts), damaged)
