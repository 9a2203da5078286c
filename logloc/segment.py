"""segment(): semantic class-id and colourised channels for every camera image of logs."""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from logloc.errors import UsageError
from logloc.io.log import NO_POSES, FrameFilter, open_log
from logloc.io.mcap_out import SEMANTIC_LEAF, McapOut
from logloc.io.topics import logloc_topic
from logloc.types import ImageFrame

log = logging.getLogger(__name__)

SEMANTIC_COLOUR_LEAF = "semantic_colour"
METADATA_NAME = "logloc.segment"
DEFAULT_BATCH = 16


@dataclass
class SegmentSummary:
    path: Path
    checkpoint_id: str
    frames: dict[str, int] = field(default_factory=dict)  # camera name -> images segmented
    seconds: float = 0.0

    @property
    def images_per_s(self) -> float:
        n = sum(self.frames.values())
        return n / self.seconds if self.seconds > 0 else 0.0


def _batches(frames: Iterable[ImageFrame], size: int) -> Iterator[list[ImageFrame]]:
    batch: list[ImageFrame] = []
    for f in frames:
        batch.append(f)
        if len(batch) >= size:
            yield batch
            batch = []
    if batch:
        yield batch


def segment(
    logs: Sequence[str | os.PathLike[str]],
    output: str | os.PathLike[str],
    *,
    checkpoint: str | os.PathLike[str] | None = None,
    cameras: Sequence[str] | None = None,
    every_n: int = 1,
    colour: bool = True,
    batch_size: int = DEFAULT_BATCH,
    threads: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SegmentSummary:
    """Write ``/<ns>/logloc/semantic`` (mono8 class ids at the image size) and, with
    ``colour``, ``/<ns>/logloc/semantic_colour`` (rgb8, the class palette) per image.

    Every message has its image's log time and header stamp. ``checkpoint`` defaults to the
    shipped segmenter. The metadata record ``logloc.segment`` names the checkpoint and the
    class ids. ``threads`` sets torch's intra-op threads for the run (default: torch's own
    choice); on a machine shared with other jobs, 1 can be many times faster than 2.
    """
    if threads is None:
        return _segment(logs, output, checkpoint, cameras, every_n, colour, batch_size, progress)
    import torch

    prev = torch.get_num_threads()
    torch.set_num_threads(max(1, threads))
    try:
        return _segment(logs, output, checkpoint, cameras, every_n, colour, batch_size, progress)
    finally:
        torch.set_num_threads(prev)


def _segment(
    logs: Sequence[str | os.PathLike[str]],
    output: str | os.PathLike[str],
    checkpoint: str | os.PathLike[str] | None,
    cameras: Sequence[str] | None,
    every_n: int,
    colour: bool,
    batch_size: int,
    progress: Callable[[int, int], None] | None,
) -> SegmentSummary:
    from logloc.models.segmentation import default_segmenter, load_segmenter

    select = FrameFilter(every_n=every_n)
    paths = [Path(p) for p in logs]
    ins = {p.resolve() for p in paths}
    if Path(output).resolve() in ins:
        raise UsageError(f"{output}: output would overwrite an input log; choose another name")
    seg = load_segmenter(checkpoint) if checkpoint is not None else default_segmenter()
    summary = SegmentSummary(Path(output), seg.checkpoint_id)
    with open_log(paths) as lg, McapOut(output, metadata_name="logloc") as out:
        cams = lg.select_cameras(cameras)
        total = sum((c.count + every_n - 1) // every_n for c in cams)
        out.add_metadata(METADATA_NAME, {
            "checkpoint": str(checkpoint) if checkpoint is not None else "default",
            "checkpoint_id": seg.checkpoint_id,
            "classes": json.dumps(list(seg.classes)),
            "palette": json.dumps([list(c) for c in seg.palette]),
            "sources": json.dumps([str(p) for p in logs]),
        })
        done = 0
        start = time.perf_counter()
        frames = lg.frames([c.name for c in cams], select, poses=NO_POSES)
        for batch in _batches(frames, batch_size):
            labels = seg([f.image for f in batch])
            for f, lab in zip(batch, labels, strict=True):
                out.write_mono8(logloc_topic(f.namespace, SEMANTIC_LEAF), log_time_ns=f.log_time_ns,
                                stamp_ns=f.stamp_ns, frame_id=f.frame_id, image=lab)
                if colour:
                    out.write_rgb8(logloc_topic(f.namespace, SEMANTIC_COLOUR_LEAF),
                                   log_time_ns=f.log_time_ns, stamp_ns=f.stamp_ns,
                                   frame_id=f.frame_id, image=seg.colorize(lab))
                summary.frames[f.camera] = summary.frames.get(f.camera, 0) + 1
            done += len(batch)
            if progress is not None:
                progress(done, total)
        summary.seconds = time.perf_counter() - start
    log.info("segmented %d images at %.1f images/s", done, summary.images_per_s)
    return summary
