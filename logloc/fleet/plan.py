"""Planning a fleet run: one job per log, or per time segment of a long log."""

from __future__ import annotations

import hashlib
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from logloc.errors import LoglocError, UsageError
from logloc.io.log import open_log
from logloc.stages.base import Files, Stage, Window

# A log cut into more segments than this is a mistake (a --segment in ms, not s).
MAX_SEGMENTS = 10_000


@dataclass(frozen=True)
class Job:
    """One log's (or one segment's) work: what a worker needs, all plain data that pickles."""

    key: str
    stage: Stage[Any]
    log: str
    part: Files
    window: Window
    segment: int = 0
    segments: int = 1

    def where(self) -> str:
        """The log, and the segment when the log is cut into several."""
        return self.log if self.segments == 1 else f"{self.log} (segment {self.segment + 1}/{self.segments})"


def segment_ns(segment_s: float | None) -> int | None:
    if segment_s is None:
        return None
    if not (segment_s > 0 and math.isfinite(segment_s)):
        raise UsageError(f"--segment must be a positive number of seconds, got {segment_s}")
    return int(round(segment_s * 1e9))


def part_stem(path: Path, key: str) -> str:
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", path.name)[:60]
    return f"{stem}-{key}"


def job_key(path: Path) -> str:
    return hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:12]


def windows(path: Path, seg_ns: int | None, cameras: Sequence[str] | None) -> list[tuple[int | None, int | None]]:
    """The time segments of a log's jobs: [(None, None)] unless its cameras span more than
    ``seg_ns`` of log time. The first segment starts and the last ends unbounded, so every
    image falls in exactly one. A log that cannot be opened gets one job, which then fails
    with the reader's message."""
    whole: list[tuple[int | None, int | None]] = [(None, None)]
    if not seg_ns:
        return whole
    try:
        with open_log([path]) as lg:
            topics = {c.topic for c in lg.select_cameras(cameras)}
            spans = [(t.start_ns, t.end_ns) for t in lg.topics() if t.topic in topics]
    except LoglocError:
        return whole
    starts = [a for a, _ in spans if a is not None]
    ends = [b for _, b in spans if b is not None]
    if not starts or not ends:
        return whole  # no time range in the log's index (a recovered log): one job
    t0, t1 = min(starts), max(ends)
    n = (t1 - t0) // seg_ns + 1
    if n <= 1:
        return whole
    if n > MAX_SEGMENTS:
        raise UsageError(f"{path}: --segment {seg_ns / 1e9:g} s would cut its {(t1 - t0) / 1e9:.0f} s "
                         f"into {n} jobs (at most {MAX_SEGMENTS}); choose longer segments")
    cuts = [t0 + k * seg_ns for k in range(1, n)]
    return list(zip([None, *cuts], [*cuts, None], strict=True))


def plan_jobs(stage: Stage[Any], logs: Sequence[Path], parts: Path, seg_ns: int | None) -> list[Job]:
    """Every job of a run, in input order (a log's segments in time order)."""
    jobs: list[Job] = []
    cameras = getattr(stage.config, "cameras", None)
    for p in logs:
        spans = windows(p, seg_ns, cameras)
        for k, (start, end) in enumerate(spans):
            key = job_key(p) + (f"-{k:05d}" if len(spans) > 1 else "")
            jobs.append(Job(key, stage, str(p), stage.part(parts, part_stem(p, key)),
                            Window(start, end, several=len(spans) > 1), k, len(spans)))
    return jobs
