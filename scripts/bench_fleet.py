#!/usr/bin/env python3
"""Fleet build-map: peak RSS and images/s for 1 and 10 logs, and for one long log whole and cut
into time segments, in-process, local and Ray executors.

Each measurement runs in a fresh subprocess, so its peak RSS (``ru_maxrss``) is its own. For
Ray the driver's peak and the largest actor's peak (``VmHWM`` sampled from /proc) are shown
apart. Logs are copies of one synthetic traversal; the method is ``thumbnail`` (fast), so the
numbers are reading + decoding + writing, the part that scales with the fleet.

A long log (``--long`` frames, default 10x ``--frames``) shows that peak memory does not grow
with log length, and, cut into ``--segments`` time segments (``segment_s``), that one long
log spreads over Ray workers as many logs do.

    scripts/bench_fleet.py [--frames 100] [--logs 1,10] [--long 1000] [--segments 4]
                           [--executors pipeline,local,ray]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path


def _actor_peak_kb(stop: threading.Event, out: dict[str, int]) -> None:
    """Largest VmHWM of any Ray actor process (cmdline 'ray::_Worker...') seen while running."""
    while not stop.is_set():
        for pid in os.listdir("/proc"):
            if not pid.isdigit():
                continue
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
                if not cmd.startswith(b"ray::_Worker"):
                    continue
                for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                    if line.startswith("VmHWM:"):
                        kb = int(line.split()[1])
                        out[pid] = max(out.get(pid, 0), kb)
            except OSError:
                continue
        stop.wait(0.05)


def run_one(executor: str, logs: list[Path], work: Path, segment_s: float | None = None) -> dict[str, object]:
    from logloc import fleet, pipeline

    tag = f"{executor}-{len(logs)}-{logs[0].stem}-{segment_s}"
    out = work / f"map-{tag}.mcap"
    peaks: dict[str, int] = {}
    stop = threading.Event()
    sampler = threading.Thread(target=_actor_peak_kb, args=(stop, peaks), daemon=True)
    if executor == "ray":
        import ray

        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        sampler.start()
    t0 = time.perf_counter()
    jobs = len(logs)
    if executor == "pipeline":
        images = sum(pipeline.build_map(logs, out, method="thumbnail").frames.values())
    else:
        s = fleet.build_map(logs, out, method="thumbnail", executor=executor, run_dir=work / f"rd-{tag}",
                            segment_s=segment_s)
        images = sum(s.result.frames.values())
        jobs = len(s.jobs)
    wall = time.perf_counter() - t0
    stop.set()
    if executor == "ray":
        import ray

        ray.shutdown()
    return {
        "executor": executor, "logs": len(logs), "jobs": jobs, "images": images, "wall_s": wall,
        "driver_peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "worker_peak_mb": max(peaks.values()) / 1024 if peaks else None,
        "workers": len(peaks),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100, help="frames per log (320x240 JPEG)")
    ap.add_argument("--logs", default="1,10", help="fleet sizes to time")
    ap.add_argument("--long", type=int, default=None, help="frames of the long log (default 10x --frames; 0: none)")
    ap.add_argument("--segments", type=int, default=4, help="time segments the long log is cut into")
    ap.add_argument("--executors", default="pipeline,local,ray")
    ap.add_argument("--one", nargs=4, metavar=("EXECUTOR", "N", "DIR", "SEGMENT_S"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        executor, n, d, seg = args.one
        pattern = "long.mcap" if n == "long" else "log_*.mcap"
        logs = sorted(Path(d).glob(pattern))[: None if n == "long" else int(n)]
        print(json.dumps(run_one(executor, logs, Path(d), float(seg) if seg != "-" else None)))
        return

    from logloc.synth import SynthConfig, generate

    sizes = [int(x) for x in args.logs.split(",")]
    with tempfile.TemporaryDirectory(prefix="bench-fleet-") as tmp:
        work = Path(tmp)
        src = generate(work / "synth", SynthConfig(frames=args.frames, queries=False))[0]
        for i in range(max(sizes)):
            shutil.copy(src, work / f"log_{i:02d}.mcap")
        n_long = args.frames * 10 if args.long is None else args.long
        runs: list[tuple[str, str, str]] = [(e, str(n), "-") for e in args.executors.split(",") for n in sizes]
        if n_long:
            from logloc.io.log import open_log

            long_src = generate(work / "synth-long", SynthConfig(frames=n_long, queries=False))[0]
            shutil.copy(long_src, work / "long.mcap")
            with open_log(work / "long.mcap") as lg:
                cams = {c.topic for c in lg.cameras()}
                spans = [(t.start_ns, t.end_ns) for t in lg.topics() if t.topic in cams]
            duration_s = (max(e for _, e in spans if e) - min(s for s, _ in spans if s)) / 1e9
            seg = f"{duration_s / args.segments * 1.0001:.6f}"  # just over 1/segments: that many jobs
            for e in args.executors.split(","):
                runs.append((e, "long", "-"))
                if e != "pipeline":
                    runs.append((e, "long", seg))
        rows = []
        for executor, n, seg_s in runs:
            res = subprocess.run([sys.executable, __file__, "--one", executor, n, tmp, seg_s],
                                 capture_output=True, text=True, check=False)
            if res.returncode != 0:
                print(f"{executor} x{n}: failed\n{res.stderr[-2000:]}", file=sys.stderr)
                continue
            row = json.loads(res.stdout.strip().splitlines()[-1])
            row["what"] = f"{row['logs']} log{'s' if row['logs'] > 1 else ''}" if n != "long" else \
                "1 long" + (" (segments)" if seg_s != "-" else "")
            rows.append(row)
    print(f"{'executor':<9} {'logs':<18} {'jobs':>4} {'images':>6} {'wall s':>7} {'img/s':>7} "
          f"{'driver MB':>9} {'worker MB':>9}")
    for r in rows:
        worker = f"{r['worker_peak_mb']:.0f}" if r["worker_peak_mb"] else "-"
        print(f"{r['executor']:<9} {r['what']:<18} {r['jobs']:>4} {r['images']:>6} {r['wall_s']:>7.2f} "
              f"{r['images'] / r['wall_s']:>7.1f} {r['driver_peak_mb']:>9.0f} {worker:>9}")
    print(f"({os.cpu_count()} CPUs; peak RSS per process; 'pipeline' is pipeline.build_map, no fleet)")


if __name__ == "__main__":
    main()
