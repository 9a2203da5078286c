"""What a log holds: topics, cameras and pose sources, as data and as text (`logloc info`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from logloc.errors import KIND_NOT_A_LOG, LogReadError
from logloc.io.kinds import log_format, logs_in
from logloc.io.log import NO_POSES, open_log


def _is_logloc_topic(topic: str) -> bool:
    return "/logloc/" in topic or topic.startswith("logloc/")


def log_info(paths: Sequence[str | Path], *, check: bool = False) -> dict[str, Any]:
    """The JSON-ready description `logloc info --json` prints (schema in README.md).

    A log with no camera fails (LogReadError), unless it is one of logloc's own outputs (a
    map, descriptors, a localized or segmented log: channels under ``<ns>/logloc/``), which
    is described without cameras. ``check`` decodes every image (a pass over the whole
    log) and adds, per camera, the images that decode and the damaged ones by reason, and
    the damaged chunks skipped.
    """
    with open_log(paths) as lg:
        topics = lg.topics()
        ours = [t for t in topics if _is_logloc_topic(t.topic)]
        cams = lg.cameras() if ours else lg.require_cameras()
        meta = lg.metadata()
        checked: dict[str, Any] = {}
        if check and cams:
            stream = lg.frames(poses=NO_POSES)
            for _ in stream:
                pass
            checked = {c.name: {"decodable": stream.stats.cameras[c.name].yielded,
                                "damaged": dict(stream.stats.cameras[c.name].damaged)} for c in cams}
        return {
            "damaged_chunks": lg.damaged_chunks(),
            "files": [str(p) for p in lg.paths],
            "truncated": lg.truncated,
            "topics": [
                {
                    "topic": t.topic,
                    "type": t.type,
                    "encoding": t.encoding,
                    "count": t.count,
                    "start_ns": t.start_ns,
                    "end_ns": t.end_ns,
                }
                for t in topics
            ],
            "cameras": [
                {
                    "name": c.name,
                    "namespace": c.namespace,
                    "topic": c.topic,
                    "type": c.type,
                    "count": c.count,
                    "width": c.width,
                    "height": c.height,
                    "camera_info": c.camera_info_topic is not None,
                    "camera_info_topic": c.camera_info_topic,
                    "labels_topic": c.labels_topic,
                    "depth_topic": c.depth_topic,
                    **checked.get(c.name, {}),
                }
                for c in cams
            ],
            "pose_sources": [
                {"topic": s.topic, "type": s.type_name, "count": s.count} for s in lg.pose_sources()
            ],
            "logloc_channels": [{"topic": t.topic, "type": t.type, "count": t.count} for t in ours],
            "metadata": meta,
        }


def _fmt_time(ns: int | None) -> str:
    return "-" if ns is None else f"{ns / 1e9:.3f}"


def format_info(info: dict[str, Any]) -> str:
    """Human-readable tables of log_info()'s result."""
    lines = [f"files: {', '.join(info['files'])}" + ("  (cut off: recovered up to the cut)" if info["truncated"] else "")]
    rows: list[tuple[str, ...]] = [("topic", "type", "encoding", "count", "start [s]", "end [s]")]
    rows += [(t["topic"], t["type"], t["encoding"], str(t["count"]), _fmt_time(t["start_ns"]), _fmt_time(t["end_ns"])) for t in info["topics"]]
    lines += ["", "topics:", *_table(rows)]
    rows = [("camera", "topic", "type", "count", "width", "height", "camera info", "labels")]
    rows += [
        (c["name"], c["topic"], c["type"], str(c["count"]), str(c["width"]), str(c["height"]),
         "yes" if c["camera_info"] else "no", "yes" if c["labels_topic"] else "no")
        for c in info["cameras"]
    ]
    if info["cameras"] or not info.get("logloc_channels"):
        lines += ["", "cameras:", *_table(rows)]
    if info.get("logloc_channels"):
        rows = [("logloc channel", "type", "count")]
        rows += [(c["topic"], c["type"], str(c["count"])) for c in info["logloc_channels"]]
        lines += ["", "logloc channels (an output of logloc):", *_table(rows)]
    if info["pose_sources"]:
        rows = [("pose source", "type", "count")]
        rows += [(s["topic"], s["type"], str(s["count"])) for s in info["pose_sources"]]
        lines += ["", "pose sources:", *_table(rows)]
    else:
        lines += ["", "pose sources: none"]
    for name, rec in info.get("metadata", {}).items():
        keys = ", ".join(f"{k}={v}" for k, v in rec.items() if len(v) < 60)
        lines.append(f"metadata {name}: {keys}")
    for c in info["cameras"]:
        if "decodable" in c:
            bad = ", ".join(f"{k} {v}" for k, v in sorted(c["damaged"].items())) or "none"
            lines.append(f"check {c['name']}: {c['decodable']} images decode; damaged: {bad}")
    for d in info.get("damaged_chunks", []):
        lost = "?" if d["messages_lost"] is None else d["messages_lost"]
        lines.append(f"damaged chunk {d['file']} @ {d['offset']} ({_fmt_time(d['start_ns'])}.."
                     f"{_fmt_time(d['end_ns'])} s): {d['why']}; {lost} messages skipped")
    return "\n".join(lines)


def _table(rows: Sequence[Sequence[str]]) -> list[str]:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return ["  " + "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]


def expand_logs(paths: Sequence[str | Path]) -> list[Path]:
    """Each log the paths name: a file or a rosbag2 folder is one log; a plain folder gives
    the logs it holds (logloc.io.kinds.logs_in), each on its own.

    Raises:
        LogReadError: a folder holds no log.
    """
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir() and log_format(p) is None:
            found = logs_in(p)
            if not found:
                raise LogReadError(f"{p}: folder holds no log files (.mcap, .bag, .db3, rosbag2 folders)",
                                   path=p, kind=KIND_NOT_A_LOG)
            out.extend(found)
        else:
            out.append(p)
    return out


def logs_info(paths: Sequence[str | Path], *, check: bool = False) -> dict[str, Any]:
    """``{"logs": [log_info of each log], "total": {...}}`` for several logs (a folder of
    bags): each described on its own, then their images per camera, messages and time span."""
    logs = [log_info([p], check=check) for p in expand_logs(paths)]
    cameras: dict[str, int] = {}
    for info in logs:
        for c in info["cameras"]:
            cameras[c["name"]] = cameras.get(c["name"], 0) + int(c["count"])
    starts = [t["start_ns"] for info in logs for t in info["topics"] if t["start_ns"] is not None]
    ends = [t["end_ns"] for info in logs for t in info["topics"] if t["end_ns"] is not None]
    total = {"logs": len(logs), "messages": sum(t["count"] for info in logs for t in info["topics"]),
             "images": cameras, "start_ns": min(starts, default=None), "end_ns": max(ends, default=None)}
    return {"logs": logs, "total": total}


def format_logs_info(info: dict[str, Any]) -> str:
    """Each log's tables under a line naming it, then one total line."""
    parts = [f"== {', '.join(i['files'])}\n{format_info(i)}" for i in info["logs"]]
    t = info["total"]
    images = ", ".join(f"{k}: {v}" for k, v in sorted(t["images"].items())) or "none"
    span = "" if t["start_ns"] is None else f", {_fmt_time(t['start_ns'])}..{_fmt_time(t['end_ns'])} s"
    parts.append(f"total: {t['logs']} logs, {t['messages']} messages{span}; images {images}")
    return "\n\n".join(parts)
