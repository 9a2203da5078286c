"""Ground truth for scoring: the posed images of query logs, and which estimate goes with each.

One reader for ``logloc evaluate`` and ``logloc report``, so both score a pose file alike:

- every image of the query logs with a pose (from ``gt_topic`` / ``gt_world_frame``, else
  the log's own pose source) is a query, keyed by :class:`logloc.types.QueryKey`; an image
  seen twice (the same camera and microsecond in two logs) counts once, first log first;
- a pose-file line naming a camera (vl lines; TUM files named ``<stem>.<camera>.txt``)
  matches the query of that camera and microsecond;
- a line naming no camera (a TUM file of one camera) matches by stamp alone.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from logloc.errors import KIND_EMPTY, LogReadError
from logloc.io.log import FrameFilter, Log, PoseSpec, open_log
from logloc.io.posefile import PoseFileEntry, log_ids
from logloc.io.regions import region_at
from logloc.types import Pose, QueryKey

log = logging.getLogger(__name__)

SYNTH_METADATA = "logloc.synth"


@dataclass(frozen=True)
class GroundTruth:
    """Every posed image of the query logs: a query, with its condition and source log."""

    name: str  # '<camera>/<stamp_us>.jpg', as the pose file names it (QueryKey.name)
    camera: str
    stamp_ns: int
    condition: str
    log_path: Path
    world_from_camera: Pose
    region: str | None = None  # the synthetic world's region, when asked for
    log: str = ""  # the query log's id (logloc.io.posefile.log_ids): per-log tables, --name-by log
    named_by_log: bool = False  # name and key are <log>/<camera>/<stamp_us>.jpg

    @property
    def key(self) -> QueryKey:
        return QueryKey.of(self.camera, self.stamp_ns, self.log if self.named_by_log else "")


def log_condition(lg: Log) -> str:
    """The condition a log was recorded under, spelled alike whatever its format: the synth
    condition (its ``logloc.synth`` metadata, or the ``/logloc/synth_info`` message a ROS 1
    bag carries instead, having no metadata), else the file name's stem."""
    meta = lg.metadata().get(SYNTH_METADATA, {})
    if meta.get("condition"):
        return str(meta["condition"])
    if from_info := _synth_info_condition(lg):
        return from_info
    return Path(lg.paths[0]).stem


SYNTH_INFO_TOPIC = "/logloc/synth_info"  # logloc.synth.writers.INFO_TOPIC: the metadata as one message


def _synth_info_condition(lg: Log) -> str | None:
    if not any(t.topic == SYNTH_INFO_TOPIC for t in lg.topics()):
        return None
    for raw in lg.messages([SYNTH_INFO_TOPIC]):
        msg = raw.decoded
        data = msg.get("data", msg) if isinstance(msg, dict) else getattr(msg, "data", None)
        try:
            info = json.loads(data) if isinstance(data, str) else data
        except ValueError:
            return None
        cond = info.get("condition") if isinstance(info, dict) else None
        return str(cond) if cond else None
    return None


def _region_fn(meta: dict[str, str] | None) -> Callable[[NDArray[np.float64]], str | None]:
    if not meta:
        return lambda xyz: None
    return lambda xyz: region_at(meta, xyz)


def read_ground_truth(
    gt_logs: Sequence[str | Path], *, gt_topic: str | None = None, gt_world_frame: str | None = None,
    regions: bool = False, name_by: str = "camera", frames_seen: set[str] | None = None,
) -> list[GroundTruth]:
    """The posed images of the query logs, first log first; an image seen twice counts once.

    ``regions`` also names each image's region of the synthetic world (None for other logs).
    ``name_by="log"`` keys them ``<log id>/<camera>/<stamp_us>.jpg`` (localize --name-by log),
    so the same camera and microsecond in two logs are two queries. ``frames_seen`` gathers
    the frames the ground-truth poses are in (a pose topic's header frame, the TF root).

    Raises:
        LogReadError: a log cannot be read, or no image of any log has a pose.
    """
    out: list[GroundTruth] = []
    seen: set[QueryKey] = set()
    spec = PoseSpec(topic=gt_topic, world_frame=gt_world_frame)
    ids = log_ids(gt_logs)
    by_log = name_by == "log"
    for path in gt_logs:
        lid = ids[str(path)]
        with open_log([path]) as lg:
            condition = log_condition(lg)
            region_of = _region_fn(lg.metadata().get(SYNTH_METADATA)) if regions else None
            stream = lg.frames(None, FrameFilter(require_pose=True), poses=spec, decode=False)
            if frames_seen is not None:
                frames_seen.update(c.world_frame for c in stream.stats.cameras.values() if c.world_frame)
            for f in stream:
                key = QueryKey.of(f.camera, f.stamp_ns, lid if by_log else "")
                if key in seen or f.world_from_camera is None:
                    continue
                seen.add(key)
                region = region_of(f.world_from_camera.t_xyz) if region_of is not None else None
                out.append(GroundTruth(key.name, f.camera, f.stamp_ns, condition, Path(path),
                                       f.world_from_camera, region, lid, by_log))
    if not out:
        raise LogReadError(f"{', '.join(map(str, gt_logs))}: no ground-truth poses in the query logs",
                           path=gt_logs[0] if len(gt_logs) == 1 else None, kind=KIND_EMPTY)
    return out


def detect_name_by(entries: Iterable[PoseFileEntry], truth: Sequence[GroundTruth]) -> str:
    """'log' when a pose file names images ``<log id>/<camera>/<stamp_us>.jpg`` (localize
    --name-by log) rather than ``<camera>/<stamp_us>.jpg``: whichever names more of the
    ground truth (read by camera)."""
    keys = {e.key for e in entries if e.camera}
    by_camera = sum(QueryKey.of(g.camera, g.stamp_ns) in keys for g in truth)
    by_log = sum(QueryKey.of(g.camera, g.stamp_ns, g.log) in keys
                 or _flat(QueryKey.of(g.camera, g.stamp_ns, g.log)) in keys for g in truth)
    return "log" if by_log > by_camera else "camera"


def _flat(key: QueryKey) -> QueryKey:
    """The key a per-camera TUM file gives a ``<log>/<camera>`` image: file names hold '_' for '/'."""
    return QueryKey(key.camera.replace("/", "_"), key.stamp_us)


class Estimates:
    """A pose file's estimates, looked up by ground-truth image (the module's matching rules)."""

    def __init__(self, entries: Iterable[PoseFileEntry]) -> None:
        self.by_key: dict[QueryKey, Pose] = {}
        self.by_stamp_us: dict[int, Pose] = {}  # lines that name no camera
        for e in entries:
            if e.camera:
                self.by_key[e.key] = e.world_from_camera
            else:
                self.by_stamp_us[e.stamp_us] = e.world_from_camera

    def __len__(self) -> int:
        return len(self.by_key) + len(self.by_stamp_us)

    def get(self, gt: GroundTruth) -> Pose | None:
        """The estimate for a query: the line of its camera and microsecond, else a
        camera-less line of its microsecond, else None."""
        key = gt.key
        est = self.by_key.get(key)
        if est is None and "/" in key.camera:  # --name-by log in per-camera TUM files
            est = self.by_key.get(_flat(key))
        return est if est is not None else self.by_stamp_us.get(key.stamp_us)

    def unmatched(self, truth: Iterable[GroundTruth]) -> int:
        """How many estimates match no ground-truth image."""
        keys = {g.key for g in truth}
        keys |= {_flat(k) for k in keys if "/" in k.camera}
        stamps = {k.stamp_us for k in keys}
        return len(set(self.by_key) - keys) + len(set(self.by_stamp_us) - stamps)

    def warn_unmatched(self, truth: Iterable[GroundTruth], poses_path: str | Path) -> None:
        n = self.unmatched(truth)
        if n:
            log.warning("%s: %d poses match no ground-truth image", poses_path, n)


__all__ = ["SYNTH_METADATA", "Estimates", "GroundTruth", "detect_name_by", "log_condition", "read_ground_truth"]
