"""The segment stage: semantic class-id and colourised channels for every camera image.

Writes ``/<ns>/logloc/semantic`` (mono8 class ids at the image size) and, with ``colour``,
``/<ns>/logloc/semantic_colour`` (rgb8, the class palette) per image, each with its image's
log time and header stamp; the metadata record ``logloc.segment`` names the checkpoint and
the class ids."""

from __future__ import annotations

import contextlib
import json
import logging
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from logloc.errors import UsageError
from logloc.io.log import NO_POSES, FrameFilter, open_log
from logloc.io.mcap_out import SEMANTIC_LEAF, McapOut
from logloc.io.topics import logloc_topic
from logloc.options import STRICT_HELP, cameras_option, internal, option, positive_int
from logloc.stages.base import Files, RunContext, Stage, Window
from logloc.stages.common import DEFAULT_BATCH, add_damaged, batches, check_outputs, frame_total
from logloc.stages.parts import merged_messages, move_into_place, part_metadata, write_raw

log = logging.getLogger(__name__)

SEMANTIC_COLOUR_LEAF = "semantic_colour"
METADATA_NAME = "logloc.segment"


@dataclass(frozen=True)
class SegmentConfig:
    """``checkpoint``: a checkpoint file or a shipped segmenter's name (``camvid``, ``synth``);
    by default ``camvid`` (real street scenes, CamVid's 11 classes), or ``synth`` when every
    input log was written by the synthetic generator. ``threads`` sets torch's intra-op
    threads for the run (default: torch's own choice); on a machine shared with other jobs,
    1 can be many times faster than 2."""

    checkpoint: str | Path | None = option(None, "--checkpoint", "segmentation checkpoint, or a shipped one: camvid, synth (default: camvid; synth when every log is synthetic)")
    cameras: tuple[str, ...] | None = cameras_option()
    every_n: int = option(1, "--every-n", "use every N-th frame", type=positive_int)
    colour: bool = option(True, "--no-colour", "write only the class-id channel")
    batch_size: int = internal(DEFAULT_BATCH, "images per forward pass: a memory/speed knob of the Python API")
    threads: int | None = option(None, "--threads", "torch threads (default: torch's choice)", type=positive_int)
    strict: bool = option(False, "--strict", STRICT_HELP)

    def validate(self) -> None:
        if self.every_n < 1:
            raise UsageError(f"--every-n must be >= 1, got {self.every_n}")
        if self.threads is not None and self.threads < 1:
            raise UsageError(f"--threads must be >= 1, got {self.threads}")


@dataclass
class SegmentSummary:
    path: Path
    checkpoint_id: str
    frames: dict[str, int] = field(default_factory=dict)  # camera name -> images segmented
    seconds: float = 0.0
    damaged: dict[str, dict[str, int]] = field(default_factory=dict)

    @property
    def images_per_s(self) -> float:
        n = sum(self.frames.values())
        return n / self.seconds if self.seconds > 0 else 0.0


@dataclass
class SegmenterPayload:
    """The checkpoint every worker loads once (its path or shipped name pickles), and in
    this process the segmenter already loaded. Without a checkpoint, ``synthetic`` picks
    the shipped default: ``synth`` for logs a synthetic generator wrote, else ``camvid``."""

    checkpoint: str | None
    loaded: Any = None
    synthetic: bool = False

    def get(self) -> Any:
        if self.loaded is None:
            # deferred: torch (~2 s); loaded once per worker, when the first image comes
            from logloc.models.segmentation import resolve_segmenter

            self.loaded = resolve_segmenter(self.checkpoint, synthetic=self.synthetic)
        return self.loaded

    def __getstate__(self) -> dict[str, Any]:
        return {"checkpoint": self.checkpoint, "loaded": None, "synthetic": self.synthetic}


def all_synthetic(inputs: Sequence[Path]) -> bool:
    """Whether every input log was written by logloc's synthetic generator (its metadata)."""
    if not inputs:
        return False
    for p in inputs:
        with open_log([p]) as lg:
            if "logloc.synth" not in lg.metadata():
                return False
    return True


@contextlib.contextmanager
def _torch_threads(n: int | None) -> Iterator[None]:
    if n is None:
        yield
        return
    import torch  # deferred: as SegmenterPayload.get

    prev = torch.get_num_threads()
    torch.set_num_threads(max(1, n))
    try:
        yield
    finally:
        torch.set_num_threads(prev)


class SegmentStage(Stage[SegmentConfig]):
    name = "segment"

    def check(self, inputs: Sequence[Path], outputs: Files) -> None:
        self.config.validate()
        check_outputs(inputs, outputs.mcap)

    def prepare(self, inputs: Sequence[Path], cache: Path | None = None, resume: bool = False) -> SegmenterPayload:
        ck = self.config.checkpoint
        synthetic = ck is None and all_synthetic(inputs)
        payload = SegmenterPayload(str(ck) if ck is not None else None, synthetic=synthetic)
        seg = payload.get()  # a bad checkpoint fails here, once
        if ck is None:
            log.info("segmenting with the shipped %s segmenter (%s)", "synth" if synthetic else "camvid",
                     seg.checkpoint_id)
        return payload

    def fleet_config(self, payload: Any) -> dict[str, Any]:
        c = self.config
        return {"checkpoint": str(c.checkpoint) if c.checkpoint else None,
                "checkpoint_id": payload.get().checkpoint_id,
                "cameras": list(c.cameras) if c.cameras else None, "every_n": c.every_n, "colour": c.colour,
                "strict": c.strict}

    def _metadata(self, seg: Any, sources: Sequence[str]) -> dict[str, str]:
        ck = self.config.checkpoint
        return {
            "checkpoint": str(ck) if ck is not None else "default",
            "checkpoint_id": seg.checkpoint_id,
            "classes": json.dumps(list(seg.classes)),
            "palette": json.dumps([list(c) for c in seg.palette]),
            "sources": json.dumps(list(sources)),
        }

    def run(self, ctx: RunContext, inputs: Sequence[Path], window: Window, part: Files) -> dict[str, Any]:
        c = self.config
        seg = ctx.payload.get()
        frames_by_cam: dict[str, int] = {}
        start = time.perf_counter()
        with _torch_threads(c.threads), open_log(inputs) as lg, \
                McapOut(part.mcap, metadata_name="logloc") as out:
            cams = lg.select_cameras(c.cameras)
            total = frame_total(lg, c.cameras, c.every_n, window.start_ns, window.end_ns)
            out.add_metadata(METADATA_NAME, self._metadata(seg, [str(p) for p in inputs]))
            done = 0
            frames = lg.frames([x.name for x in cams], FrameFilter(window.start_ns, window.end_ns, c.every_n),
                               poses=NO_POSES, strict=c.strict)
            for batch in batches(frames, c.batch_size):
                labels = seg([f.image for f in batch])
                for f, lab in zip(batch, labels, strict=True):
                    out.write_mono8(logloc_topic(f.namespace, SEMANTIC_LEAF), log_time_ns=f.log_time_ns,
                                    stamp_ns=f.stamp_ns, frame_id=f.frame_id, image=lab)
                    if c.colour:
                        out.write_rgb8(logloc_topic(f.namespace, SEMANTIC_COLOUR_LEAF), log_time_ns=f.log_time_ns,
                                       stamp_ns=f.stamp_ns, frame_id=f.frame_id, image=seg.colorize(lab))
                    frames_by_cam[f.camera] = frames_by_cam.get(f.camera, 0) + 1
                done += len(batch)
                ctx.progress(done, total)
        seconds = time.perf_counter() - start
        return {"frames": frames_by_cam, "count": done, "seconds": seconds, "checkpoint_id": seg.checkpoint_id,
                "damaged": frames.stats.damaged_by_camera()}

    def merge(self, payload: Any, parts: Sequence[tuple[Files, dict[str, Any]]], outputs: Files, *,
              scratch: Path, move: bool = False) -> SegmentSummary:
        if move and len(parts) == 1:
            move_into_place([(parts[0][0].mcap, outputs.mcap)])
        else:
            sources: list[str] = []
            for p, _ in parts:
                for s in json.loads(part_metadata(p.mcap, METADATA_NAME).get("sources", "[]")):
                    if s not in sources:
                        sources.append(s)
            with McapOut(outputs.mcap, metadata_name="logloc") as out:
                out.add_metadata(METADATA_NAME, self._metadata(payload.get(), sources))
                for msg in merged_messages([p.mcap for p, _ in parts], scratch):
                    write_raw(out, msg)
        frames: dict[str, int] = {}
        damaged: dict[str, dict[str, int]] = {}
        for _, info in parts:
            for cam, n in info["frames"].items():
                frames[cam] = frames.get(cam, 0) + int(n)
            add_damaged(damaged, info.get("damaged", {}))
        seconds = sum(float(i.get("seconds", 0.0)) for _, i in parts)
        summary = SegmentSummary(outputs.mcap, payload.get().checkpoint_id, frames, seconds, damaged)
        log.info("segmented %d images at %.1f images/s", sum(frames.values()), summary.images_per_s)
        return summary
