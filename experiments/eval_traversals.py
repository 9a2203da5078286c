#!/usr/bin/env python3
"""Do maps of many traversals pay off? recall@1 of queries in unseen conditions against a map of
one condition and a map of three (logloc synth seasons; docs/big-maps.md has the table).

Per world seed: the synthetic overcast map traversal plus query traversals in sunny, rain,
night, fog, snow and mixed foliage. Map "1 condition": overcast. Map "3 conditions": overcast,
then sunny and rain added with ``build_map(..., append_to=...)`` (the DenseVLAD vocabulary of
the first log is kept). Queries: night, fog, snow, mixed foliage (in neither map). Retrieval
only (no refinement), single frame, the default method.

    python experiments/eval_traversals.py [--seeds 1,2] [--frames 60] [--work DIR]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import polars as pl

from logloc.pipeline import build_map, evaluate, localize
from logloc.synth import SynthConfig, generate

MAP_EXTRA = ("sunny", "rain")
QUERIES = ("night", "fog", "snow+no_foliage+snow_cover", "mixed_foliage")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="1,2")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--method", default="densevlad")
    ap.add_argument("--work", default=None)
    args = ap.parse_args()
    work = Path(args.work or tempfile.mkdtemp(prefix="eval_traversals."))
    rows = []
    for seed in [int(s) for s in args.seeds.split(",")]:
        d = work / f"seed{seed}"
        paths = generate(d / "logs", SynthConfig(frames=args.frames, width=320, height=240, seed=seed,
                                                 query_conditions=(*MAP_EXTRA, *QUERIES)))
        ref, extra, queries = paths[0], paths[1 : 1 + len(MAP_EXTRA)], paths[1 + len(MAP_EXTRA) :]
        one, three = d / "map1.mcap", d / "map3.mcap"
        build_map([ref], one, method=args.method, local_features="none")
        build_map(extra, three, append_to=one, local_features="none")
        for label, mp in (("1 condition", one), ("3 conditions", three)):
            loc, poses = d / f"loc_{mp.stem}.mcap", d / f"poses_{mp.stem}.txt"
            localize(queries, mp, loc, poses, refine="none")
            table = evaluate(poses, queries, localized=[loc])
            for r in table.iter_rows(named=True):
                rows.append({"seed": seed, "map": label, "condition": r["condition"], "recall@1": r["recall@1"],
                             "5m_10deg": r.get("5m_10deg")})
    df = pl.DataFrame(rows)
    print(df)
    summary = df.group_by(["map", "condition"]).agg(pl.col("recall@1").mean(), pl.col("5m_10deg").mean()).sort(
        ["condition", "map"])
    print(f"# method {args.method}, {args.frames} frames a traversal, seeds {args.seeds}; mean over seeds")
    for r in summary.iter_rows(named=True):
        print(f"| {r['condition']} | {r['map']} | {r['recall@1']:.3f} | {r['5m_10deg']:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
