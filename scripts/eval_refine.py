"""Accuracy of 6-DoF refinement on synthetic seasons logs: a mono map (the map traversal with
its depth stream removed) and an RGB-D map, queries under several conditions, refined vs
retrieval-only (one localize run: --retrieval-poses), at the default --top-k. Prints one table.

    python scripts/eval_refine.py --frames 150 --width 512 --height 384 --seed 7
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import Writer


def strip_depth(src: Path, dst: Path) -> None:
    """Copy an MCAP log without its depth topics (a mono camera with poses)."""
    with src.open("rb") as f, dst.open("wb") as g:
        reader = make_reader(f)
        w = Writer(g)
        w.start(reader.get_header().profile, "logloc eval_refine")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if "/depth" in channel.topic:
                continue
            if channel.id not in channels:
                if schema is not None and schema.id not in schemas:
                    schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                channels[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding, schemas.get(schema.id, 0) if schema else 0,
                    dict(channel.metadata))
            w.add_message(channels[channel.id], message.log_time, message.data, message.publish_time)
        for m in reader.iter_metadata():
            w.add_metadata(m.name, dict(m.metadata))
        w.finish()


def run(*args: str) -> str:
    out = subprocess.run([sys.executable, "-m", "logloc", "-q", *args], check=True, capture_output=True, text=True)
    return out.stdout


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--width", type=int, default=512)
    ap.add_argument("--height", type=int, default=384)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--format", default="ros2")
    ap.add_argument("--conditions", default="sunny,rain,mixed_foliage,night,fog,snow")
    ap.add_argument("--work", default=None, help="folder for logs and outputs (default: a temporary one)")
    ap.add_argument("--maps", default="mono,rgbd")
    a = ap.parse_args()
    work = Path(a.work or tempfile.mkdtemp(prefix="eval_refine_"))
    logs = work / "logs"
    if not (logs / "map_overcast.mcap").exists() and not list(logs.glob("map_overcast.*")):
        run("synth", str(logs), "--frames", str(a.frames), "--width", str(a.width), "--height", str(a.height),
            "--seed", str(a.seed), "--conditions", a.conditions, "--format", a.format)
    map_log = next(logs.glob("map_overcast.*"))
    conds = a.conditions.split(",")
    queries = [next(logs.glob(f"query_{c}.*")) for c in conds]
    rows = []
    for kind in a.maps.split(","):
        src = map_log
        if kind == "mono":
            if map_log.suffix != ".mcap":
                raise SystemExit("mono maps are made by stripping an MCAP map log; use --format ros2")
            src = work / "log_mono.mcap"
            if not src.exists():
                strip_depth(map_log, src)
        mp = work / f"{kind}.map.mcap"
        if not mp.exists():
            run("build-map", str(src), "-o", str(mp))
        for c, q in zip(conds, queries, strict=True):
            stem = f"{kind}_{c}"
            run("localize", str(q), "--map", str(mp), "-o", str(work / f"{stem}.mcap"),
                "--poses", str(work / f"{stem}.txt"), "--retrieval-poses", str(work / f"{stem}.retrieval.txt"))
            for mode, poses in (("refined", f"{stem}.txt"), ("retrieval", f"{stem}.retrieval.txt")):
                overall = json.loads(run("evaluate", str(work / poses), "--gt", str(q), "--json"))["groups"][-1]
                rows.append((kind, mode, c, *(f"{100 * overall[k]:.1f}" for k in ("0.25m_2deg", "0.5m_5deg", "5m_10deg"))))
    print(f"seed {a.seed}, {a.frames} frames at {a.width}x{a.height}, format {a.format}, default --top-k")
    print(f"{'map':6} {'poses':10} {'condition':14} {'0.25m,2°':>9} {'0.5m,5°':>8} {'5m,10°':>7}")
    for kind, mode, c, f1, f2, f3 in rows:
        print(f"{kind:6} {mode:10} {c:14} {f1:>9} {f2:>8} {f3:>7}")


if __name__ == "__main__":
    main()
