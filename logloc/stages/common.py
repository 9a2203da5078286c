"""What every stage shares: output checks, frame totals, batched description, the fit."""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from logloc.descriptors import DescriptorMethod
from logloc.errors import KIND_EMPTY, LogReadError, UsageError
from logloc.io.atomic import check_output
from logloc.io.files import content_sha256
from logloc.io.log import FrameFilter, Log, PoseSpec
from logloc.types import ImageFrame

log = logging.getLogger(__name__)

ProgressFn = Callable[[int, int | None], None]
DEFAULT_BATCH = 16
DEFAULT_FIT_IMAGES = 200


def no_progress(done: int, total: int | None = None) -> None:
    return None


def describe_frames(method: DescriptorMethod, frames: Sequence[ImageFrame]) -> NDArray[np.float32]:
    """Descriptors of a batch of frames; a method that declares ``needs_labels`` also gets
    each frame's label image (None where the log has none: the method then predicts them)."""
    return method.describe([f.image for f in frames],
                           labels=[f.labels for f in frames] if method.needs_labels else None)


def batches(frames: Iterable[ImageFrame], size: int) -> Iterator[list[ImageFrame]]:
    """Frames in lists of ``size`` (the last one shorter)."""
    batch: list[ImageFrame] = []
    for f in frames:
        batch.append(f)
        if len(batch) >= size:
            yield batch
            batch = []
    if batch:
        yield batch


def described(frames: Iterable[ImageFrame], method: DescriptorMethod,
              batch_size: int) -> Iterator[tuple[ImageFrame, NDArray[np.float32]]]:
    """(frame, descriptor) pairs, computing descriptors a batch at a time."""
    for batch in batches(frames, batch_size):
        yield from zip(batch, describe_frames(method, batch), strict=True)


def fit_method(method: DescriptorMethod, lg: Log, cameras: Sequence[str] | None, n_images: int,
               poses: PoseSpec) -> int:
    """Fit the method on about ``n_images`` frames spread evenly over the log."""
    total = sum(c.count for c in lg.select_cameras(cameras))
    every = max(1, total // max(1, n_images))
    frames = list(lg.frames(cameras, FrameFilter(every_n=every), poses=poses, with_labels=method.needs_labels))
    if not frames:
        raise LogReadError(f"{lg.name}: no images to fit descriptor method '{method.name}' on", path=lg.path,
                           kind=KIND_EMPTY)
    log.info("fitting %s on %d images", method.name, len(frames))
    method.fit([f.image for f in frames])
    return len(frames)


# sha256 of a file, or of every file of a folder (a rosbag2 log): logloc.io.files owns it.
file_sha256 = content_sha256


def check_outputs(inputs: Sequence[str | Path], *outputs: str | Path | None) -> None:
    """Refuse, before any work, a log given twice, an output that would overwrite an input
    (inputs are never modified) or another output, and an output path that cannot be
    written (logloc.io.atomic.check_output)."""
    if not inputs:
        raise UsageError("no log files given")
    ins: dict[Path, str | Path] = {}
    for p in inputs:
        r = Path(p).resolve()
        if r in ins:
            raise UsageError(f"{p}: given twice as input ({ins[r]} and {p}); its frames would count twice")
        ins[r] = p
    outs: dict[Path, str | Path] = {}
    for o in outputs:
        if o is None:
            continue
        r = Path(o).resolve()
        if r in ins:
            raise UsageError(f"{o}: output would overwrite an input log; choose another name")
        if r in outs:
            raise UsageError(f"{o}: given as two outputs ({outs[r]} and {o}); choose different names")
        outs[r] = o
        check_output(o)


def frame_total(lg: Log, cameras: Sequence[str] | None, every_n: int = 1, start_ns: int | None = None,
                end_ns: int | None = None) -> int:
    """Frames to expect; within a time window, the camera's count times the window's share."""
    windowed = start_ns is not None or end_ns is not None
    ranges = {t.topic: (t.start_ns, t.end_ns) for t in lg.topics()} if windowed else {}
    total = 0
    for c in lg.select_cameras(cameras):
        n = c.count
        t0, t1 = ranges.get(c.topic, (None, None))
        if t0 is not None and t1 is not None:
            lo = t0 if start_ns is None else max(t0, start_ns)
            hi = t1 + 1 if end_ns is None else min(t1 + 1, end_ns)
            n = round(n * max(0, hi - lo) / (t1 + 1 - t0))
        total += (n + every_n - 1) // every_n
    return total


def add_damaged(into: dict[str, dict[str, int]], more: dict[str, dict[str, int]]) -> None:
    """Sum {camera: {reason: images}} counts (a fleet merge adds its parts')."""
    for cam, reasons in more.items():
        slot = into.setdefault(cam, {})
        for reason, n in reasons.items():
            slot[reason] = slot.get(reason, 0) + int(n)
