"""What a ``Log.frames()`` pass is asked for and what it gives back: cameras, the pose
source (PoseSpec), which frames (FrameFilter), and the pass's counts (FrameStats)."""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field

from logloc.errors import UsageError
from logloc.types import ImageFrame

DEFAULT_MAX_GAP_NS = 1_000_000_000


@dataclass(frozen=True)
class CameraStream:
    """A camera found in a log: an image topic and what belongs to it."""

    name: str
    namespace: str
    topic: str
    type: str  # canonical type of the image topic
    count: int
    camera_info_topic: str | None = None
    labels_topic: str | None = None
    depth_topic: str | None = None
    width: int | None = None
    height: int | None = None


@dataclass(frozen=True)
class PoseSpec:
    """Where frame poses come from.

    ``topic``: a pose topic (PoseStamped, PoseWithCovarianceStamped, Odometry, PoseInFrame,
    FrameTransform). ``world_frame``: chain /tf + /tf_static from this frame to each image's
    frame_id. Neither: pick automatically (a pose topic in the camera's namespace, else the
    TF tree from its root, else the log's only pose topic). ``max_gap_ns`` bounds the time
    between the two pose samples an image stamp is interpolated between.
    """

    topic: str | None = None
    world_frame: str | None = None
    max_gap_ns: int = DEFAULT_MAX_GAP_NS
    enabled: bool = True


NO_POSES = PoseSpec(enabled=False)
AUTO_POSES = PoseSpec()  # the pose source picked automatically


@dataclass(frozen=True)
class FrameFilter:
    """Which frames of the chosen cameras a ``frames()`` pass gives out.

    ``start_ns``/``end_ns``: images of log time in [start_ns, end_ns) (poses still come
    from the whole log). ``every_n``: every n-th image of each camera. ``min_interval_ns``
    and ``min_distance_m``: skip an image closer in time / position to the last one kept.
    ``require_pose``: drop images without a pose (they are still counted).
    """

    start_ns: int | None = None
    end_ns: int | None = None
    every_n: int = 1
    min_interval_ns: int = 0
    min_distance_m: float = 0.0
    require_pose: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.every_n, bool) or int(self.every_n) != self.every_n or self.every_n < 1:
            raise UsageError(f"--every-n must be a whole number >= 1, got {self.every_n}")
        if not math.isfinite(self.min_distance_m) or self.min_distance_m < 0:
            raise UsageError(f"--min-distance must be a finite distance >= 0 m, got {self.min_distance_m}")
        if self.min_interval_ns < 0:
            raise UsageError(f"minimum interval must be >= 0 ns, got {self.min_interval_ns}")
        if self.start_ns is not None and self.end_ns is not None and self.end_ns <= self.start_ns:
            raise UsageError(f"empty time window: end {self.end_ns} ns is not after start {self.start_ns} ns")


ALL_FRAMES = FrameFilter()


@dataclass
class CameraStats:
    messages: int = 0
    yielded: int = 0
    subsampled_out: int = 0
    without_pose: int = 0
    duplicates: int = 0  # exact copies of an image already given at its stamp, dropped
    pose_source: str = ""
    world_frame: str = ""  # the frame the poses are in (a pose topic's header frame, --world-frame)
    # damaged images skipped, by reason (logloc.io.images.DAMAGE_*, "message")
    damaged: dict[str, int] = field(default_factory=dict)

    @property
    def damaged_total(self) -> int:
        return sum(self.damaged.values())


@dataclass
class FrameStats:
    """Counts from one frames() pass, per camera name."""

    cameras: dict[str, CameraStats] = field(default_factory=lambda: defaultdict(CameraStats))

    @property
    def without_pose(self) -> int:
        return sum(c.without_pose for c in self.cameras.values())

    @property
    def yielded(self) -> int:
        return sum(c.yielded for c in self.cameras.values())

    @property
    def damaged(self) -> int:
        return sum(c.damaged_total for c in self.cameras.values())

    @property
    def duplicates(self) -> int:
        return sum(c.duplicates for c in self.cameras.values())

    def damaged_by_camera(self) -> dict[str, dict[str, int]]:
        """{camera: {reason: count}} of the cameras that had damaged images."""
        return {n: dict(sorted(c.damaged.items())) for n, c in sorted(self.cameras.items()) if c.damaged}

    def summary(self) -> str:
        parts = []
        for name, c in sorted(self.cameras.items()):
            s = f"{name}: {c.yielded} frames"
            if c.without_pose:
                s += f", {c.without_pose} without pose"
            if c.subsampled_out:
                s += f", {c.subsampled_out} skipped by subsampling"
            if c.damaged:
                s += f", {c.damaged_total} damaged skipped (" + ", ".join(
                    f"{k}: {v}" for k, v in sorted(c.damaged.items())) + ")"
            parts.append(s)
        return "; ".join(parts) if parts else "no frames"


class FrameStream:
    """The frames of one ``Log.frames()`` pass; ``stats`` fills in as they are read and is
    complete once the stream is exhausted."""

    def __init__(self, stats: FrameStats, frames: Iterator[ImageFrame]) -> None:
        self.stats = stats
        self._frames = frames

    def __iter__(self) -> Iterator[ImageFrame]:
        return self._frames

    def __next__(self) -> ImageFrame:
        return next(self._frames)
