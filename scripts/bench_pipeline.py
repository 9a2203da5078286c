"""Pipeline benchmark: describe and localize images/s per descriptor method on synthetic
logs, the time to load a 20,000-image map, and the default retrieval-only localize on
640x480 JPEG logs against bare JPEG decoding (issue 27's fleet speed).

    python scripts/bench_pipeline.py [--frames 120] [--map-size 20000] [--methods thumbnail densevlad]
        [--e2e-frames 300] [--rss-frames 10000] [--skip-table]

The end-to-end part writes a 640x480 synthetic world, builds a map of its reference
traversal with the default method and ``local_features="none"``, then times in one run:
bare single-thread ``cv2.imdecode`` of the query log's JPEG payloads (before and after the
rest; the mean is the reference), the default method's own describe rate on the decoded
frames (batches of 16), and ``localize(refine="none")``; it prints the ratio of localize to
decoding in wall-clock and in CPU time (what a busy machine's wall clock hides). With
``--rss-frames N`` the query frames are repeated (new stamps, written with mcap's ROS 2
writer) into an N-frame log and a fresh process localizes it; its peak RSS is printed.
Everything is written to a temporary folder.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from logloc.descriptors import DEFAULT_METHOD, available_methods, create_method, save_state
from logloc.io.mcap_out import McapOut
from logloc.mapdb import MAP_METADATA, METHOD_ATTACHMENT, load_map
from logloc.pipeline import build_map, describe, localize
from logloc.synth import SynthConfig, generate
from logloc.types import Pose


def timed(fn, *args, **kw):  # type: ignore[no-untyped-def]
    t = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t


def write_big_map(path: Path, n: int) -> None:
    """A thumbnail-method map file of n random descriptors (only its size matters here)."""
    method = create_method("thumbnail")
    rng = np.random.default_rng(0)
    vecs = rng.standard_normal((n, method.dim)).astype(np.float32)
    with McapOut(path) as mo:
        for i in range(n):
            t = 1_700_000_000_000_000_000 + i * 100_000_000
            mo.write_descriptor("/cam0", log_time_ns=t, stamp_ns=t, frame_id="cam0", source_topic="/cam0/image",
                                method=method.method_id, metric=method.metric, vector=vecs[i])
            mo.write_pose("/cam0/logloc/map_pose", log_time_ns=t, stamp_ns=t, frame_id="world",
                          world_from_camera=Pose(np.array([1.0, 0, 0, 0]), np.array([i * 1.0, 0, 0])))
        mo.add_metadata(MAP_METADATA, {"format_version": "1", "method": method.name, "method_id": method.method_id,
                                       "metric": method.metric, "dim": str(method.dim), "cameras": "[]", "sources": "[]"})
        mo.add_attachment(METHOD_ATTACHMENT, save_state(method))


def jpeg_messages(log: Path) -> list[tuple[int, object]]:
    """(log time, decoded CompressedImage) of the log's camera images, in log order."""
    from mcap_ros2.reader import read_ros2_messages

    return [(m.log_time_ns, m.ros_msg) for m in read_ros2_messages(str(log))
            if m.channel.topic.endswith("/compressed")]


def decode_rate(payloads: list[bytes]) -> tuple[float, float]:
    """(images/s, CPU ms per image) of bare cv2.imdecode on one thread."""
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        wall, cpu = time.perf_counter(), time.process_time()
        for data in payloads:
            cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    finally:
        cv2.setNumThreads(threads)
    return len(payloads) / wall, 1e3 * cpu / len(payloads)


def write_repeated(src: Path, out: Path, frames: int) -> Path:
    """The camera images of ``src`` repeated into a ``frames``-image ROS 2 MCAP log, each copy
    with its own stamps (10 Hz), written with mcap's ROS 2 writer."""
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    msgs = jpeg_messages(src)
    store = get_typestore(Stores.ROS2_HUMBLE)
    name = "sensor_msgs/msg/CompressedImage"
    with out.open("wb") as f:
        w = Writer(f)
        schema = w.register_msgdef(name, store.generate_msgdef(name, ros_version=2)[0])
        for i in range(frames):
            msg = msgs[i % len(msgs)][1]
            t = 1_700_000_000_000_000_000 + i * 100_000_000
            sec, nsec = divmod(t, 1_000_000_000)
            w.write_message("/cam0/image_raw/compressed", schema, {
                "header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": msg.header.frame_id},  # type: ignore[attr-defined]
                "format": msg.format, "data": bytes(msg.data)},  # type: ignore[attr-defined]
                log_time=t, publish_time=t)
        w.finish()
    return out


def end_to_end(work: Path, frames: int, rss_frames: int, method: str) -> None:
    logs = generate(work / "synth640", SynthConfig(frames=frames, width=640, height=480,
                                                   query_conditions=("sunny",)))
    ref = next(p for p in logs if p.name.startswith("map_"))
    query = next(p for p in logs if p != ref)
    mp = work / "map640.mcap"
    build_map([ref], mp, method=method, local_features="none")
    payloads = [bytes(m.data) for _, m in jpeg_messages(query)]  # type: ignore[attr-defined]
    before = decode_rate(payloads)
    images = [cv2.cvtColor(cv2.imdecode(np.frombuffer(p, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
              for p in payloads]
    m = load_map(mp).method
    m.describe(images[:1])
    wall, cpu = time.perf_counter(), time.process_time()
    for i in range(0, len(images), 16):
        m.describe(images[i : i + 16])
    desc_rate, desc_cpu = len(images) / (time.perf_counter() - wall), 1e3 * (time.process_time() - cpu) / len(images)
    wall, cpu = time.perf_counter(), time.process_time()
    summary = localize([query], mp, work / "loc640.mcap", work / "poses640.txt", refine="none")
    n = sum(summary.queries.values())
    loc_rate, loc_cpu = n / (time.perf_counter() - wall), 1e3 * (time.process_time() - cpu) / n
    after = decode_rate(payloads)
    dec_rate, dec_cpu = (before[0] + after[0]) / 2, (before[1] + after[1]) / 2
    print(f"\n640x480 JPEG, {n} query frames, default method {m.method_id}, retrieval only; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"{'':<34} {'images/s':>9} {'CPU ms/img':>11}")
    print(f"{'bare cv2.imdecode, one thread':<34} {dec_rate:9.1f} {dec_cpu:11.2f}   "
          f"(before {before[0]:.1f}, after {after[0]:.1f})")
    print(f"{m.name + ' describe (decoded frames)':<34} {desc_rate:9.1f} {desc_cpu:11.2f}")
    print(f"{'localize --refine none':<34} {loc_rate:9.1f} {loc_cpu:11.2f}")
    print(f"localize / imdecode: {loc_rate / dec_rate:.3f} wall-clock, {dec_cpu / loc_cpu:.3f} CPU time "
          "(target >= 0.08)")
    if rss_frames:
        big = write_repeated(query, work / f"query_{rss_frames}.mcap", rss_frames)
        code = ("import sys; from logloc.pipeline import localize; "
                "s = localize([sys.argv[1]], sys.argv[2], sys.argv[3], sys.argv[4], refine='none'); "
                "print(sum(s.queries.values()))")
        t = time.perf_counter()
        done = subprocess.run([sys.executable, "-c", code, str(big), str(mp), str(work / "loc_big.mcap"),
                               str(work / "poses_big.txt")], check=True, capture_output=True, text=True)
        secs = time.perf_counter() - t
        peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        print(f"localize of a {int(done.stdout.split()[-1])}-frame 640x480 log in a fresh process: "
              f"{secs:.0f} s ({rss_frames / secs:.1f} images/s with start-up), peak RSS {peak_mb:.0f} MB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=120, help="frames per synthetic traversal")
    ap.add_argument("--map-size", type=int, default=20000)
    ap.add_argument("--methods", nargs="+", default=available_methods())
    ap.add_argument("--skip-table", action="store_true", help="only the end-to-end part")
    ap.add_argument("--e2e-frames", type=int, default=300, help="640x480 frames per traversal; 0 skips")
    ap.add_argument("--rss-frames", type=int, default=0, help="frames of the peak-RSS run (e.g. 10000)")
    ap.add_argument("--method", default=DEFAULT_METHOD, help="method of the end-to-end part")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        if not args.skip_table:
            table(d, args.frames, args.methods, args.map_size)
        if args.e2e_frames:
            end_to_end(d, args.e2e_frames, args.rss_frames, args.method)


def table(d: Path, frames: int, methods: list[str], map_size: int) -> None:
    rows = []
    logs = generate(d / "logs", SynthConfig(frames=frames, query_conditions=("sunny",)))
    map_log, query_log = logs[0], logs[1]
    for m in methods:
        s, t_build = timed(build_map, [map_log], d / f"map_{m}.mcap", method=m)
        _, t_desc = timed(describe, [query_log], d / f"desc_{m}.mcap", method=m, map_path=d / f"map_{m}.mcap")
        _, t_loc = timed(localize, [query_log], d / f"map_{m}.mcap", d / f"loc_{m}.mcap", d / f"poses_{m}.txt")
        n = sum(s.frames.values())
        rows.append((m, n, n / t_build, frames / t_desc, frames / t_loc))
    big = d / "big_map.mcap"
    write_big_map(big, map_size)
    mp, t_load = timed(load_map, big)
    assert mp.size == map_size
    print(f"synthetic 320x240 JPEG logs, this machine ({os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f})")
    print(f"{'method':<11} {'map imgs':>8} {'build-map img/s':>16} {'describe img/s':>15} {'localize img/s':>15}")
    for m, n, b, de, lo in rows:
        print(f"{m:<11} {n:>8} {b:>16.1f} {de:>15.1f} {lo:>15.1f}")
    print(f"load {map_size}-image map ({mp.dim}-D): {t_load * 1000:.0f} ms")


if __name__ == "__main__":
    main()
