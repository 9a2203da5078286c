#!/usr/bin/env python3
"""Why logloc's sequence search lost to SeqSLAM, and where it stands now: Nordland held-out.

Data: nordland-train's held-out split (images-14310 .. images-17880, never tuned on):
summer images are the map, winter images the query; recall@1 within 25 m (the route's
frames are about 10 m apart). Two queries: the plain winter drive, and the same drive
*backwards, with stops and double-speed stretches* (seeded: a stop holds a frame for
several stamps, a stretch skips every other place), written as MCAP logs with poses.

Rows of the side-by-side table:
- SeqSLAM reference (written here from the published method: 64x32 grey thumbnails,
  8x8 patch normalisation, mean absolute difference matrix, local contrast enhancement
  over 10 map images, straight lines at velocities 0.8..1.2 map images per query frame,
  the window ending at the frame), in two variants: "frame" (one velocity step per query
  frame) and "time" (per 0.1 s of query log time, the map's rate);
- logloc's search with each fix of issue 14 switched off in turn (the diagnosis), on the
  map built by ``build_map`` with the method named, fed through ``CameraSequencer`` as
  ``localize`` feeds it (full distance rows, the map's poses and stamps);
- logloc single frame, ``--sequence 10`` (default: the variable-speed search) and 20, the
  straight-line search, two-sided, frame clock.

The table is printed and written to OUT_DIR/table.md; descriptors and maps are cached in
OUT_DIR, so a second run only matches.

Tune nothing here: the defaults were chosen on images-00010..14300 only.

    python experiments/eval_sequence.py OUT_DIR [--methods densevlad,thumbnail] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))  # scripts/_nordland.py
import _nordland as N

from logloc.descriptors import DEFAULT_METHOD, pairwise_distances
from logloc.localize.sequence import CLOCK_FRAME, SEARCH_LINES, SequenceConfig, local_contrast
from logloc.localize.sequence.camera import CameraSequencer
from logloc.mapdb import load_map
from logloc.pipeline import build_map

RADIUS_M = 25.0
STEP_NS = 100_000_000


def low_rate(n: int, seed: int) -> tuple[list[int], np.ndarray]:
    """(place per frame, stamps): the winter drive at 4 Hz instead of the map's 10 Hz, with
    gaps of 1-3 s (dropped frames); places are those at each frame's time."""
    rng = np.random.default_rng(seed + 1)
    t = np.arange(0.0, (n - 1) * 0.1, 0.25)
    keep = np.ones(t.shape[0], bool)
    for at in rng.integers(0, max(1, t.shape[0] - 12), max(1, t.shape[0] // 40)):
        keep[at:at + int(rng.integers(4, 12))] = False
    t = t[keep]
    return [int(round(x / 0.1)) for x in t], np.round(t * 1e9).astype(np.int64)


def adversarial_order(n: int, seed: int) -> tuple[list[int], list[int]]:
    """(place index per query frame, stamp step per frame): backwards, with stops (a place
    held for 5..15 stamps) and stretches at double speed (every other place)."""
    rng = np.random.default_rng(seed)
    order: list[int] = []
    i = n - 1
    while i >= 0:
        seg = int(rng.integers(15, 40))
        double = rng.random() < 0.35
        for _ in range(seg):
            if i < 0:
                break
            order.append(i)
            i -= 2 if double else 1
        if rng.random() < 0.5 and order:
            order += [order[-1]] * int(rng.integers(5, 16))
    return order, [1] * len(order)


def seqslam_features(paths: list[Path]) -> np.ndarray:
    out = []
    for p in paths:
        g = cv2.cvtColor(N.read_rgb(p), cv2.COLOR_RGB2GRAY).astype(np.float32)
        g = cv2.resize(g, (64, 32), interpolation=cv2.INTER_AREA)
        for y in range(0, 32, 8):
            for x in range(0, 64, 8):
                patch = g[y:y + 8, x:x + 8]
                sd = patch.std()
                g[y:y + 8, x:x + 8] = (patch - patch.mean()) / sd if sd > 0 else 0.0
        out.append(g.ravel())
    return np.asarray(out, np.float32)


def seqslam(d: np.ndarray, clock: np.ndarray, length: int = 10, window: int = 10,
            velocities: tuple[float, ...] = (0.8, 0.9, 1.0, 1.1, 1.2)) -> np.ndarray:
    """SeqSLAM's search: enhanced matrix, straight lines ending at each query frame; ``clock``
    is each frame's position in query steps (frame index, or log time / map period)."""
    q, n = d.shape
    valid = np.ones(n, bool)
    enh = np.stack([local_contrast(d[t].astype(np.float64), valid, window) for t in range(q)])
    picks = np.zeros(q, np.int64)
    cols = np.arange(n)
    for t in range(q):
        us = np.arange(max(0, t - length + 1), t + 1)
        back = clock[t] - clock[us]
        best = np.full(n, np.inf)
        for v in velocities:
            j = cols[None, :] - np.rint(v * back)[:, None].astype(np.int64)
            ok = (j >= 0) & (j < n)
            s = np.where(ok, enh[us[:, None], np.clip(j, 0, n - 1)], 0.0).sum(0) / len(us)
            s[~ok.all(0)] = np.inf
            best = np.minimum(best, s)
        picks[t] = int(np.argmin(best))
    return picks


def run_logloc(mp_path: Path, qvec: np.ndarray, stamps: np.ndarray, config: SequenceConfig) -> np.ndarray:
    """Top-1 map index per query frame, as ``localize --sequence`` picks it."""
    mp = load_map(mp_path)
    cam = next(iter(mp.cameras.values()))
    full = pairwise_distances(qvec, cam.descriptors, mp.metric)
    if config.length == 1 and not config.two_sided:
        return full.argmin(1)
    sq: CameraSequencer[int] = CameraSequencer(config, cam.descriptors, mp.metric, cam.positions,
                                               cam.stamps_ns, cam.traversal)
    picks = np.zeros(len(qvec), np.int64)
    for t in range(len(qvec)):
        for r in sq.push(t, qvec[t], full[t], int(stamps[t]), 1):
            picks[r.token] = r.indices[0]
    for r in sq.finish(1):
        picks[r.token] = r.indices[0]
    return picks


def prepare_out(out_dir: str) -> Path | None:
    """OUT_DIR, made; None (said on stderr) where nordland-train is missing."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if not N.ROOT.is_dir():
        print(f"no data at {N.ROOT}", file=sys.stderr)
        return None
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out_dir")
    ap.add_argument("--methods", default=f"{DEFAULT_METHOD},thumbnail")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    out = prepare_out(args.out_dir)
    if out is None:
        return 2
    _, held = N.split()
    pos = np.array([N.position_m(n) for n in held])
    order, _ = adversarial_order(len(held), args.seed)
    low, low_stamps = low_rate(len(held), args.seed)
    queries = {"winter": list(range(len(held))), "winter-back-stops-2x": order, "winter-4Hz-gaps": low}
    stamps_of = {"winter": np.arange(len(held), dtype=np.int64) * STEP_NS,
                 "winter-back-stops-2x": np.arange(len(order), dtype=np.int64) * STEP_NS, "winter-4Hz-gaps": low_stamps}
    print(f"# held-out: {len(held)} places ({held[0]} .. {held[-1]}); adversarial query: {len(order)} frames "
          f"(seed {args.seed}); recall@1 within {RADIUS_M:.0f} m", flush=True)
    table: dict[str, dict[str, float]] = {}

    def rec(name: str, qname: str, picks: np.ndarray) -> None:
        truth = pos[np.asarray(queries[qname])]
        table.setdefault(name, {})[qname] = float(np.mean(np.abs(pos[picks] - truth) <= RADIUS_M))

    # SeqSLAM reference on raw pixels
    s_feat = seqslam_features([N.ROOT / "summer" / n for n in held])
    w_feat = seqslam_features([N.ROOT / "winter" / n for n in held])
    for qname, q in queries.items():
        d = np.abs(w_feat[q][:, None, :] - s_feat[None, :, :]).mean(2)
        for length in (10, 20):
            frame_clock = np.arange(len(q), dtype=np.float64)
            rec(f"SeqSLAM pixels L{length} frame", qname, seqslam(d, frame_clock, length))
            # log time: one velocity step per 0.1 s of query time (the map's rate)
            rec(f"SeqSLAM pixels L{length} time", qname, seqslam(d, stamps_of[qname] / 1e8, length))
    for method in args.methods.split(","):
        map_log = out / "held_summer.mcap"
        if not map_log.exists():
            N.write_log(map_log, "summer", held)
        mp_path = out / f"held_summer_{method}_map.mcap"
        if not mp_path.exists():
            t0 = time.perf_counter()
            build_map([map_log], mp_path, method=method)
            print(f"# {method}: map built in {time.perf_counter() - t0:.0f} s", flush=True)
        method_obj = load_map(mp_path).method
        wvec_path = out / f"held_winter_{method}.npy"
        if not wvec_path.exists():
            np.save(wvec_path, method_obj.describe([N.read_rgb(N.ROOT / "winter" / n) for n in held]))
        wvec = np.load(wvec_path)
        base = SequenceConfig(length=10)
        variants = [
            ("single frame", SequenceConfig(length=1)),
            ("seq10 (default)", base),
            ("seq20", replace(base, length=20)),
            ("seq10 lines", replace(base, search=SEARCH_LINES)),
            ("seq10 lines, no column prior", replace(base, search=SEARCH_LINES, column_prior=0.0)),
            ("seq20 lines", replace(base, search=SEARCH_LINES, length=20)),
            ("seq10 two-sided", replace(base, two_sided=True)),
            ("seq10 two-sided lines", replace(base, two_sided=True, search=SEARCH_LINES)),
            ("seq10 frame clock", replace(base, clock=CLOCK_FRAME)),
            ("seq10 - no per-place norm", replace(base, column_window=0)),
            ("seq10 - contrast 10 only (old)", replace(base, column_window=0, contrast_window=10)),
            ("seq10 - v 0.8..1.2 fwd only", replace(base, velocities=(0.8, 0.9, 1.0, 1.1, 1.2), reverse=False)),
            ("seq10 - no stop detection", replace(base, stop_ratio=0.0)),
            ("seq10 + cell interpolation", replace(base, interpolate=True)),
            ("seq10 - per-cell stats over frames", replace(base, column_by_distance=False)),
        ]
        for qname, q in queries.items():
            qv = wvec[np.asarray(q)]
            stamps = stamps_of[qname]
            for label, cfg in variants:
                rec(f"logloc {method} {label}", qname, run_logloc(mp_path, qv, stamps, cfg))
        print(f"# {method} done", flush=True)
    qnames = list(queries)
    print(f"\n{'matcher':<52} " + " ".join(f"{q:>22}" for q in qnames))
    for name, cells in table.items():
        print(f"{name:<52} " + " ".join(f"{cells.get(q, float('nan')):>22.3f}" for q in qnames))
    md = ["| matcher | " + " | ".join(qnames) + " |", "|---|" + "---|" * len(qnames)]
    md += [f"| {name} | " + " | ".join(f"{cells.get(q, float('nan')):.3f}" for q in qnames) + " |"
           for name, cells in table.items()]
    (out / "table.md").write_text("\n".join(md) + "\n")
    print(f"# table: {out / 'table.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
