"""The Refinement channel of a localized log (``<ns>/logloc/refinement``): per query image
whose 6-DoF refinement estimated a pose, whether the pose was believed and why not."""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from logloc.io import _msg
from logloc.io._cdr import CdrWriter
from logloc.io.mcap_logloc import _names_by_log, read_logloc_messages
from logloc.io.topics import camera_name
from logloc.types import QueryKey

REFINEMENT = "logloc_msgs/msg/Refinement"
REFINEMENT_LEAF = "refinement"


@dataclass(frozen=True)
class Refinement:
    """One Refinement message: ``refined`` False means the estimated pose was not believed
    (``reason``) and the retrieval pose was written instead."""

    refined: bool
    reason: str
    inliers: int
    correspondences: int
    reprojection_error: float
    verified: int
    best_verified_stamp_ns: int
    distance_to_map: float


def encode_refinement(stamp_ns: int, frame_id: str, rec: Refinement) -> bytes:
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.u8(1 if rec.refined else 0)
    w.string(rec.reason)
    w.u32(int(rec.inliers))
    w.u32(int(rec.correspondences))
    w.f32(float(rec.reprojection_error))
    w.u32(int(rec.verified))
    w.time(int(rec.best_verified_stamp_ns))
    w.f32(float(rec.distance_to_map))
    return w.bytes()


def read_refinements(paths: Iterable[str | os.PathLike[str]]) -> dict[str, Refinement]:
    """The Refinement messages of localized logs, keyed by pose-file name (as
    ``read_localizations``); empty for logs written before the channel existed."""
    out: dict[str, Refinement] = {}
    for p in paths:
        by_log = _names_by_log(p)
        for ns, _t, msg in read_logloc_messages(Path(p), REFINEMENT_LEAF):
            log_id = ""
            if by_log:
                log_id, _, rest = ns.lstrip("/").partition("/")
                ns = "/" + rest
            stamp = _msg.header_stamp_ns(msg) or 0
            out[QueryKey.of(camera_name(ns), stamp, log_id).name] = Refinement(
                bool(_msg.get(msg, "refined")), str(_msg.get(msg, "reason") or ""),
                int(_msg.get(msg, "inliers") or 0), int(_msg.get(msg, "correspondences") or 0),
                float(_msg.get(msg, "reprojection_error") or 0.0), int(_msg.get(msg, "verified") or 0),
                _msg.stamp_to_ns(_msg.get(msg, "best_verified_stamp")) or 0,
                float(_msg.get(msg, "distance_to_map") or 0.0))
    return out
