"""Reader benchmark: frames/s through logloc's reader+decoder vs bare cv2.imdecode on the
same JPEG bytes, and peak memory (RSS) reading a 1,000- and a 10,000-frame log.

    python scripts/bench_read.py [--frames 1000 10000] [--width 640 --height 480]

Prints a table. Logs are written to a temporary folder with mcap_ros2's writer.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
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
import cv2, numpy as np
from logloc.io.log import open_log, NO_POSES
from logloc.io._cdr import parse_compressed_image
from mcap.reader import make_reader

path, mode = sys.argv[1], sys.argv[2]
if mode == "memory":
    with open_log(path) as lg:
        n = sum(1 for _ in lg.frames(poses=NO_POSES))
    print(n, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    raise SystemExit
# speed: bare cv2.imdecode on the log's first 1000 JPEGs and logloc reading+decoding the same
# frames, alternating, best of 3 each, in this one process
datas = []
with open(path, "rb") as f:
    for _s, _c, m in make_reader(f).iter_messages():
        datas.append(np.frombuffer(bytes(parse_compressed_image(m.data).data), np.uint8))
        if len(datas) >= 1000:
            break
bare, ours = [], []
for _ in range(3):
    t = time.perf_counter()
    for d in datas:
        cv2.imdecode(d, cv2.IMREAD_COLOR_RGB)
    bare.append(len(datas) / (time.perf_counter() - t))
    t = time.perf_counter()
    n = 0
    with open_log(path) as lg:
        for _f in lg.frames(poses=NO_POSES):
            n += 1
            if n >= len(datas):
                break
    ours.append(n / (time.perf_counter() - t))
print(max(bare), max(ours))
"""


def run_child(path: Path, mode: str) -> list[float]:
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(path), mode], check=True, capture_output=True, text=True
    )
    return [float(x) for x in out.stdout.split()]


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
            base, rate = run_child(p, "speed")
            got, rss_kb = run_child(p, "memory")
            assert int(got) == n, (got, n)
            rows.append((n, p.stat().st_size / 2**20, base, rate, rate / base, rss_kb / 1024.0))
            p.unlink()
    print(f"{args.width}x{args.height} JPEG frames in ROS 2 MCAP (zstd chunks), this machine. Speed: first")
    print("1000 frames, best of 3, bare imdecode and logloc alternating in one process")
    print(f"{'frames':>8} {'log MiB':>8} {'imdecode/s':>11} {'logloc/s':>9} {'ratio':>6} {'peak RSS MiB':>13}")
    for n, mib, base, rate, ratio, rss in rows:
        print(f"{n:>8} {mib:>8.1f} {base:>11.1f} {rate:>9.1f} {ratio:>6.2f} {rss:>13.1f}")


if __name__ == "__main__":
    main()
