#!/usr/bin/env python3
"""Recall@1 within 25 m, single frame against `localize --sequence 5/10/20`, per method.

Data sets:
- nordland-train (../shared/data): summer images as the map, winter as the query; packed
  into ROS 2 MCAP logs (PNG CompressedImage + PoseStamped) with poses along a line, 10 m
  per frame index (neighbouring frames of the set are about 10 m apart).
- synthetic seasons (`logloc synth`): the overcast map traversal, query traversals under
  several conditions.

Everything runs through the public API (build_map, localize, evaluate). Besides the recall
table it counts, per run, the frames a sequence fixed and the frames it broke, and where the
broken ones are (the first N-1 frames of a log, where a causal window is still short, or
elsewhere), to say where sequence matching hurts. Not a test.

    python scripts/eval_sequence.py OUT_DIR [--methods thumbnail,densevlad]
        [--nordland-frames N] [--densevlad-frames N] [--synth-frames N] [--sequences 5,10,20]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from logloc.io.posefile import read_poses
from logloc.pipeline import build_map, evaluate, localize
from logloc.types import Pose, QueryKey

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
T0 = 1_700_000_000_000_000_000
STEP_NS = 100_000_000
RADIUS_M = 25.0


def write_image_log(path: Path, images: list[Path], step_m: float, positions_idx: list[int] | None = None) -> None:
    """PNG frames on /cam0/image_raw/compressed with /cam0/pose along world +x."""
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    # optical z (forward) along world +x, y down
    r = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    q = Pose.from_rt(r, [0.0, 0.0, 0.0]).q_wxyz
    tmp = path.with_suffix(".tmp")
    with tmp.open("wb") as f:
        w = Writer(f)
        img_s = w.register_msgdef("sensor_msgs/msg/CompressedImage",
                                  store.generate_msgdef("sensor_msgs/msg/CompressedImage", ros_version=2)[0])
        pose_s = w.register_msgdef("geometry_msgs/msg/PoseStamped",
                                   store.generate_msgdef("geometry_msgs/msg/PoseStamped", ros_version=2)[0])
        for i, p in enumerate(images):
            st = T0 + i * STEP_NS
            stamp = {"sec": st // 1_000_000_000, "nanosec": st % 1_000_000_000}
            w.write_message("/cam0/image_raw/compressed", img_s, {
                "header": {"stamp": stamp, "frame_id": "cam0_optical"}, "format": "png",
                "data": p.read_bytes()}, log_time=st, publish_time=st)
            w.write_message("/cam0/pose", pose_s, {
                "header": {"stamp": stamp, "frame_id": "world"},
                "pose": {"position": {"x": (positions_idx[i] if positions_idx else i) * step_m, "y": 0.0, "z": 0.0},
                         "orientation": {"w": float(q[0]), "x": float(q[1]), "y": float(q[2]), "z": float(q[3])}}},
                log_time=st, publish_time=st)
        w.finish()
    tmp.rename(path)


def write_stops_log(path: Path, images: list[Path], step_m: float, every: int = 150, stop: int = 15) -> None:
    """The query with stops: every ``every`` frames the train stands still for ``stop`` frames
    (the image repeated, the pose unchanged) — a velocity the constant-velocity paths lack."""
    seq: list[int] = []
    for i in range(len(images)):
        seq.append(i)
        if i % every == every // 2:
            seq += [i] * stop
    from mcap_ros2.writer import Writer  # noqa: F401 - fail early if the writer is missing

    write_image_log(path, [images[i] for i in seq], step_m, positions_idx=seq)


def nordland_logs(out: Path, frames: int | None) -> tuple[Path, list[Path]]:
    root = SHARED / "nordland-train"
    names = sorted(p.name for p in (root / "summer").glob("images-*.png"))
    if frames:
        names = names[:frames]
    tag = f"nordland{len(names)}"
    m, q, qs = out / f"{tag}_summer.mcap", out / f"{tag}_winter.mcap", out / f"{tag}_winter_stops.mcap"
    if not m.exists():
        write_image_log(m, [root / "summer" / n for n in names], 10.0)
    if not q.exists():
        write_image_log(q, [root / "winter" / n for n in names], 10.0)
    if not qs.exists():
        write_stops_log(qs, [root / "winter" / n for n in names], 10.0)
    return m, [q, qs]


def synth_logs(out: Path, frames: int, only: list[str]) -> tuple[Path, list[Path]]:
    """The default synthetic set (all its conditions); ``only`` keeps some query logs."""
    from logloc.synth import SynthConfig, generate

    d = out / f"synth{frames}"
    if not (d / "map_overcast.mcap").exists():
        generate(d, SynthConfig(frames=frames))
    queries = sorted(d.glob("query_*.mcap"))
    if only:
        queries = [q for q in queries if any(o in q.stem for o in only)]
    return d / "map_overcast.mcap", queries


def positions(poses_path: Path) -> dict[str, np.ndarray]:
    return {e.name: e.world_from_camera.t_xyz for e in read_poses(poses_path)}


def run(tag: str, map_log: Path, queries: list[Path], method: str, sequences: list[int], out: Path) -> list[dict[str, Any]]:
    mp = out / f"{tag}_{method}_map.mcap"
    if not mp.exists():
        t = time.perf_counter()
        build_map([map_log], mp, method=method)
        print(f"# {tag} {method}: map built in {time.perf_counter() - t:.0f} s", flush=True)
    rows: list[dict[str, Any]] = []
    gt: dict[str, np.ndarray] = {}
    for q in queries:
        from logloc.io.log import FrameFilter, PoseSpec, open_log

        with open_log([q]) as lg:
            for f in lg.frames(None, FrameFilter(require_pose=True), poses=PoseSpec(), decode=False):
                assert f.world_from_camera is not None
                gt[f"{q.stem}|{QueryKey.of(f.camera, f.stamp_ns).name}"] = f.world_from_camera.t_xyz
    variants = [("single", 1, False)] + [(f"seq{n}", n, False) for n in sequences]
    variants.append((f"seq{max(sequences)}-2sided", max(sequences), True))
    correct: dict[str, dict[str, bool]] = {}
    for label, n, two in variants:
        per_cond: dict[str, float] = {}
        ok: dict[str, bool] = {}
        t = time.perf_counter()
        for q in queries:
            loc, poses = out / f"{tag}_{method}_{q.stem}_{label}.mcap", out / f"{tag}_{method}_{q.stem}_{label}.txt"
            if not (loc.exists() and poses.exists()):  # outputs appear only when complete
                localize([q], mp, loc, poses, sequence=n, two_sided=two, top_k=5)
            table = evaluate(poses, [q], localized=[loc])
            for r in table.to_dicts():
                if r["condition"] != "all":
                    per_cond[r["condition"]] = float(r["recall@1"])
            for name, xyz in positions(poses).items():
                key = f"{q.stem}|{name}"
                ok[key] = bool(np.linalg.norm(xyz - gt[key]) <= RADIUS_M)
        correct[label] = ok
        secs = time.perf_counter() - t
        for cond, rec in sorted(per_cond.items()):
            rows.append({"data": tag, "method": method, "condition": cond, "variant": label, "recall@1": rec, "s": secs})
        rows.append({"data": tag, "method": method, "condition": "all", "variant": label,
                     "recall@1": float(np.mean(list(ok.values()))), "s": secs})
        print(f"# {tag} {method} {label}: pose within {RADIUS_M:.0f} m for {np.mean(list(ok.values())):.3f} ({secs:.0f} s)", flush=True)
    # where a sequence hurts: frames right with a single frame, wrong with the sequence
    logs: dict[str, list[str]] = {}
    for k in sorted(gt, key=lambda k: int(k.split("/")[-1][:-4])):
        logs.setdefault(k.split("|")[0], []).append(k)
    for label, n, two in variants[1:]:
        fixed = broke = 0
        where = {"warm-up": 0, "stop": 0, "elsewhere": 0}
        for keys in logs.values():
            xs = np.array([gt[k][0] for k in keys])
            stopped = np.zeros(len(keys), bool)
            stopped[1:] |= xs[1:] == xs[:-1]
            stopped[:-1] |= xs[1:] == xs[:-1]
            # frames whose window holds a stopped frame (causal: the n-1 before; two-sided: around)
            near = np.convolve(stopped, np.ones(n), "full")[: len(keys)] > 0 if not two else \
                np.convolve(stopped, np.ones(n), "same") > 0
            for i, k in enumerate(keys):
                fixed += correct[label][k] and not correct["single"][k]
                if correct["single"][k] and not correct[label][k]:
                    broke += 1
                    where["warm-up" if (i < n - 1 and not two) else "stop" if near[i] else "elsewhere"] += 1
        print(f"#   {label}: fixed {fixed}, broke {broke} ({', '.join(f'{v} {k}' for k, v in where.items())})")
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out_dir")
    ap.add_argument("--methods", default="thumbnail,densevlad")
    ap.add_argument("--nordland-frames", type=int, default=0, help="first N frames (0: all 1788)")
    ap.add_argument("--densevlad-frames", type=int, default=600, help="nordland subset for densevlad (slow)")
    ap.add_argument("--synth-frames", type=int, default=120)
    ap.add_argument("--sequences", default="5,10,20")
    ap.add_argument("--data", default="nordland,synth")
    ap.add_argument("--densevlad-synth-conditions", default="",
                    help="comma-separated substrings of the synthetic query logs densevlad runs on (default: all)")
    args = ap.parse_args()
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sequences = [int(s) for s in args.sequences.split(",") if s]
    rows: list[dict[str, Any]] = []
    for data in args.data.split(","):
        for method in args.methods.split(","):
            if data == "nordland":
                if not SHARED.is_dir():
                    print(f"# no real data at {SHARED}; skipping nordland", file=sys.stderr)
                    continue
                frames = args.densevlad_frames if method == "densevlad" else args.nordland_frames
                m, qs = nordland_logs(out, frames or None)
                tag = f"nordland{frames or 1788}"
            else:
                only = args.densevlad_synth_conditions.split(",") if method == "densevlad" and args.densevlad_synth_conditions else []
                m, qs = synth_logs(out, args.synth_frames, only)
                tag = f"synth{args.synth_frames}"
            rows += run(tag, m, qs, method, sequences, out)
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    print(f"\n{'data':<14} {'method':<10} {'condition':<28} " + " ".join(f"{v:>16}" for v in variants))
    keys = list(dict.fromkeys((r["data"], r["method"], r["condition"]) for r in rows))
    for key in keys:
        cells = {r["variant"]: r["recall@1"] for r in rows if (r["data"], r["method"], r["condition"]) == key}
        print(f"{key[0]:<14} {key[1]:<10} {key[2]:<28} " + " ".join(f"{cells.get(v, float('nan')):>16.3f}" for v in variants))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
