"""The `logloc map` subcommands: what a map holds (info) and growing it (add)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from logloc.cli_common import (
    add_fleet_options,
    check_inputs,
    damaged_note,
    drive,
    fleet_exit,
    progress_for,
)
from logloc.cli_options import config_from_args, defer_config_options
from logloc.errors import EXIT_OK, LoglocError, MapError

# The BuildMapConfig fields `map add` has flags for (the method and local features are the map's).
ADD_FIELDS = ("pose_topic", "world_frame", "cameras", "every_n", "min_distance_m", "strict", "index_kind")


def map_info(path: str | Path) -> dict[str, Any]:
    """What a map holds, from its records (no descriptor is read): method, logs with their
    conditions (from the logs where they still exist), cameras with their images, frames,
    the stored index and the size on disk (map and index file).

    Raises:
        MapError: not a logloc map."""
    # deferred: the map and log readers, as every command's work (logloc.cli_common)
    from logloc.io.log import open_log
    from logloc.mapdb.append import BaseMap
    from logloc.mapdb.index import map_index_meta, read_footer

    path = Path(path)
    base = BaseMap.open(path)
    meta = base.meta
    cams = json.loads(meta.get("cameras", "[]"))
    logs = []
    for src in base.sources:
        cond = None
        if Path(src["path"]).is_file():
            try:
                from logloc.evaluation.ground_truth import log_condition  # deferred: polars

                with open_log([Path(src["path"])]) as lg:
                    cond = log_condition(lg)
            except (LoglocError, OSError):  # a log that broke since: its condition is unknown
                cond = None
        logs.append({"path": src["path"], "condition": cond, "sha256": src.get("sha256", "")[:12]})
    index = map_index_meta(meta)
    index_out: dict[str, Any] = {"kind": "none"}
    size = path.stat().st_size
    if index is not None:
        file = path.parent / str(index["file"])
        index_out = {"kind": index.get("kind", "?"), "file": str(file), "cameras": index.get("cameras", {})}
        if file.is_file():
            footer = read_footer(file)
            index_out["bytes"] = file.stat().st_size
            index_out["matches_map"] = footer.get("build_id") == index.get("build_id")
            index_out["params"] = {ns: {k: c[k] for k in ("nlist", "m", "nprobe", "shortlist") if k in c}
                                   for ns, c in footer.get("cameras", {}).items()}
            size += file.stat().st_size
        else:
            index_out["missing"] = True
    conditions = sorted({c for c in (lg["condition"] for lg in logs) if c})
    return {
        "map": str(path), "method": meta.get("method", ""), "method_id": meta.get("method_id", ""),
        "metric": meta.get("metric", ""), "dim": int(meta.get("dim", "0") or 0),
        "frames": int(meta.get("frames", "0") or 0), "local_features": meta.get("local_features", "none"),
        "logs": logs, "conditions": conditions,
        "cameras": [{"name": c.get("name"), "namespace": c.get("namespace"), "frames": c.get("frames", 0)}
                    for c in cams],
        "index": index_out, "bytes_on_disk": size,
    }


def format_map_info(info: dict[str, Any]) -> str:
    idx = info["index"]
    if idx["kind"] == "none":
        index = "none (searched in memory)"
    elif idx.get("missing"):
        index = f"{idx['kind']}, file {idx['file']} MISSING (the map loads without it, slower)"
    else:
        state = "" if idx.get("matches_map", True) else ", of another build (not used)"
        index = f"{idx['kind']} in {Path(idx['file']).name} ({idx.get('bytes', 0) / 1e6:.1f} MB{state})"
    lines = [
        f"{info['map']}: {info['frames']} images, {info['method_id']} ({info['metric']}, {info['dim']}-D), "
        f"local features: {info['local_features']}",
        f"  size on disk: {info['bytes_on_disk'] / 1e6:.1f} MB; search index: {index}",
        "  cameras: " + ", ".join(f"{c['name']} ({c['frames']} images)" for c in info["cameras"]),
        f"  conditions: {', '.join(info['conditions']) or 'unknown'}",
        f"  logs ({len(info['logs'])}):",
    ]
    lines += [f"    {lg['path']}" + (f"  [{lg['condition']}]" if lg["condition"] else "") for lg in info["logs"]]
    return "\n".join(lines)


def _cmd_info(args: argparse.Namespace) -> int:
    info = map_info(args.map)
    print(json.dumps(info, indent=2) if args.json else format_map_info(info))
    return EXIT_OK


def _cmd_add(args: argparse.Namespace) -> int:
    return add_to_map(args, args.map, "map add")


def add_to_map(args: argparse.Namespace, map_path: str, command: str) -> int:
    """`map add MAP LOGS` (and `build-map LOGS --append MAP`, its alias): ``args.logs`` added
    to ``map_path``, in place or into ``args.output``, with the map's method and local features
    (any of build-map's other options not in :data:`ADD_FIELDS` is not used)."""
    # deferred: the map reader and the stages (logloc.cli_common)
    from logloc.mapdb.append import BaseMap
    from logloc.stages import BuildMapConfig, BuildMapStage, Files

    with progress_for(args, command) as progress:
        check_inputs(args.logs, "a log")
        base = BaseMap.open(map_path, with_index=False)
        if not base.meta.get("method"):
            raise MapError(f"{map_path}: the map names no descriptor method", path=Path(map_path))
        config = config_from_args(BuildMapConfig, args, args.logs, only=ADD_FIELDS, method=base.meta["method"],
                                  local_features=base.meta.get("local_features", "none"), append_to=map_path)
        out = Path(args.output or map_path)
        summary, fleet = drive(args, BuildMapStage(config), args.logs, Files(out), progress)
    frames = ", ".join(f"{k}: {v}" for k, v in sorted(summary.frames.items()))
    extra = f"; {summary.without_pose} frames without a pose skipped" if summary.without_pose else ""
    print(f"{summary.path}: map of {frames} images ({summary.method_id}){extra}{damaged_note(summary.damaged)}")
    return fleet_exit(args, fleet)


def _global_options(p: argparse.ArgumentParser) -> None:
    """-v/-q/--progress after `map info` / `map add` too (logloc.cli adds them one level up)."""
    p.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS, help="more log output")
    p.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS, help="no progress")
    p.add_argument("--progress", action="store_true", default=argparse.SUPPRESS, help="progress lines always")


def add_commands(sub: Any) -> None:
    """Add `logloc map ...` to the `logloc` subparsers ``sub``."""

    p = sub.add_parser("map", help="what a map holds (info); add traversals to it (add)")
    p.add_argument("--json", action="store_true", default=argparse.SUPPRESS, help="as JSON (map info)")
    msub = p.add_subparsers(dest="map_command", metavar="{info,add}", required=True, parser_class=type(p))
    q = msub.add_parser("info", help="logs, cameras, conditions, frames, search index and size of a map")
    _global_options(q)
    q.add_argument("map", help="map file (MCAP) written by build-map")
    q.add_argument("--json", action="store_true", default=argparse.SUPPRESS, help="as JSON")
    q.set_defaults(func=_cmd_info)
    q = msub.add_parser("add", help="add traversals to a map: the new logs are described with the map's "
                        "method (its fitted state kept), the old images are not described again")
    _global_options(q)
    q.set_defaults(_no_json="map add")
    q.add_argument("map", help="map file (MCAP) to grow; replaced atomically unless -o is given")
    q.add_argument("logs", nargs="+", help="new traversals (logs whose images have poses)")
    q.add_argument("-o", "--output", default=None, help="write the grown map here instead (the map is kept)")
    defer_config_options(q, "BuildMapConfig", only=ADD_FIELDS)
    q.set_defaults(func=_cmd_add)
    q.defer(add_fleet_options)
