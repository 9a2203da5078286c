"""Reader benchmark: frames/s through logloc's reader+decoder vs bare cv2.imdecode on the
same JPEG bytes, and peak memory (RSS) reading a 1,000- and a 10,000-frame log.

    python scripts/bench_read.py [--frames 1000 10000] [--width 640 --height 480]

Prints a table. Logs are written to a temporary folder with mcap_ros2's writer.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

MSGDEF = """std_msgs/Header header
string format
uint8[] data
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""


def make_jpegs(n_distinct: int, w: int, h: int) -> list[bytes]:
    rng = np.random.default_rng(0)
    out = []
    for _ in range(n_distinct):
        small = rng.integers(0, 256, size=(h // 16, w // 16, 3), dtype=np.uint8)
        img = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
        img = cv2.GaussianBlur(img, (0, 0), 2) + rng.integers(0, 12, size=(h, w, 3), dtype=np.uint8)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        assert ok
        out.append(buf.tobytes())
    return out


def write_log(path: Path, n: int, jpegs: list[bytes]) -> None:
    from mcap_ros2.writer import Writer

    with path.open("wb") as f:
        w = Writer(f)
        schema = w.register_msgdef("sensor_msgs/msg/CompressedImage", MSGDEF)
        t0 = 1_700_000_000_000_000_000
        for i in range(n):
            t = t0 + i * 50_000_000
            msg = {"header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "cam0"},
                   "format": "jpeg", "data": jpegs[i % len(jpegs)]}
            w.write_message("/cam0/image_raw/compressed", schema, msg, log_time=t, publish_time=t)
        w.finish()


CHILD = """
import resource, sys, time
from logloc.io.log import open_log, NO_POSES
n = 0
t = time.perf_counter()
with open_log(sys.argv[1]) as lg:
    for f in lg.frames(poses=NO_POSES):
        n += 1
dt = time.perf_counter() - t
print(n, dt, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def run_child(path: Path) -> tuple[int, float, float]:
    out = subprocess.run([sys.executable, "-c", CHILD, str(path)], check=True, capture_output=True, text=True)
    n, dt, rss_kb = out.stdout.split()
    return int(n), float(dt), float(rss_kb) / 1024.0


def imdecode_rate(path: Path, limit: int = 1000) -> float:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    datas = []
    with path.open("rb") as f:
        for _s, _c, _m, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            datas.append(msg.data)
            if len(datas) >= limit:
                break
    t = time.perf_counter()
    for d in datas:
        cv2.imdecode(np.frombuffer(d, np.uint8), cv2.IMREAD_COLOR)
    return len(datas) / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, nargs="+", default=[1000, 10000])
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    args = ap.parse_args()
    jpegs = make_jpegs(40, args.width, args.height)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.frames:
            p = Path(tmp) / f"bench_{n}.mcap"
            write_log(p, n, jpegs)
            base = imdecode_rate(p)
            got, dt, rss = run_child(p)
            assert got == n, (got, n)
            rate = n / dt
            rows.append((n, p.stat().st_size / 2**20, base, rate, rate / base, rss))
            p.unlink()
    print(f"{args.width}x{args.height} JPEG frames in ROS 2 MCAP (zstd chunks), one process, this machine")
    print(f"{'frames':>8} {'log MiB':>8} {'imdecode/s':>11} {'logloc/s':>9} {'ratio':>6} {'peak RSS MiB':>13}")
    for n, mib, base, rate, ratio, rss in rows:
        print(f"{n:>8} {mib:>8.1f} {base:>11.1f} {rate:>9.1f} {ratio:>6.2f} {rss:>13.1f}")
    _ = resource


if __name__ == "__main__":
    main()
