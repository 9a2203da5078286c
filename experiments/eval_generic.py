#!/usr/bin/env python3
"""Recall@1 of descriptor methods on the generic descriptor's validation mix and on the
real sets kept out of all training (corridor; nordland-train's held-out part).

    python experiments/eval_generic.py [--methods hybrid,thumbnail,densevlad]
        [--hybrid NAME=CHECKPOINT ...] [--sets val,corridor,nordland-heldout]
        [--work DIR] [--json OUT]

``val``: the sets of ``logloc.training.generic_mix`` that choose the shipped checkpoint
(a held-apart Nordland block of the training part, two unseen synthetic worlds, CamVid
val against augmented copies), and their mean. ``corridor`` (111 fisheye queries,
sideways shift; right: ref i-2 .. i+2) and ``nordland-heldout`` (images-14310 ..
images-17880, summer database, winter queries, right within 2 frames, ~25 m) are
reported only: nothing is chosen on them. Retrieval in memory, each method's own metric;
a method that needs fitting (densevlad) is fitted on each set's database images, as
``build-map`` fits it on the map. ``--hybrid NAME=CKPT`` adds a hybrid row with those
weights (e.g. the previous shipped model).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"


def corridor_set():  # type: ignore[no-untyped-def]
    from logloc.training.sources import ValSet, read_rgb

    root = DATA / "corridor"
    refs = [read_rgb(p) for p in sorted((root / "ref").glob("*.jpg"))]
    queries = [read_rgb(p) for p in sorted((root / "query").glob("*.jpg"))]
    gt = np.load(root / "ground_truth_new.npy", allow_pickle=True)
    correct = [np.asarray(row[1], dtype=np.int64).ravel() for row in gt]
    order = [int(row[0]) for row in gt]
    return ValSet("corridor", refs, [queries[i] for i in order], correct)


def nordland_heldout_set():  # type: ignore[no-untyped-def]
    from logloc.training.generic_mix import NORDLAND_TRAIN_LAST
    from logloc.training.sources import (
        aligned_valset,
        nordland_images,
        nordland_names,
        nordland_number,
    )

    root = DATA / "nordland-train"
    names = [n for n in nordland_names(root) if nordland_number(n) > NORDLAND_TRAIN_LAST]
    summer, winter = nordland_images(root, names)
    return aligned_valset("nordland-heldout", summer, winter, tolerance=2)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--methods", default="hybrid,thumbnail,densevlad")
    ap.add_argument("--hybrid", action="append", default=[], metavar="NAME=CKPT")
    ap.add_argument("--sets", default="val,corridor,nordland-heldout")
    ap.add_argument("--work", default="/tmp/logloc-generic-train/synth")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    from logloc.descriptors import create_method
    from logloc.training.generic_mix import build_mix

    wanted = args.sets.split(",")
    sets = []
    if "val" in wanted:
        sets += build_mix(DATA, Path(args.work), train=False).valsets
    if "corridor" in wanted:
        sets.append(corridor_set())
    if "nordland-heldout" in wanted:
        sets.append(nordland_heldout_set())
    rows: list[tuple[str, object]] = [(m, (m, {})) for m in args.methods.split(",") if m]
    for spec in args.hybrid:
        name, _, path = spec.partition("=")
        rows.append((name, ("hybrid", {"weights": path})))
    n_val = sum(1 for s in sets if s.name.startswith(("nordland-val", "synth-val", "camvid-val")))
    results: dict[str, dict[str, float]] = {}
    for label, (method_name, opts) in rows:  # type: ignore[misc]
        res: dict[str, float] = {}
        ident = ""
        t0 = time.perf_counter()
        for s in sets:
            method = create_method(method_name, **opts)
            if method.needs_fit:
                method.fit(s.database)
            db = method.describe(s.database)
            q = method.describe(s.queries)
            res[s.name] = s.recall_at_1(db, q, method.metric)
            ident = method.method_id
        if n_val:
            res["val-mean"] = float(np.mean([v for k, v in res.items()
                                             if k.startswith(("nordland-val", "synth-val", "camvid-val"))]))
        results[f"{label} ({ident})"] = res
        print(f"{label}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    cols = [s.name for s in sets] + (["val-mean"] if n_val else [])
    print("| method | " + " | ".join(cols) + " |")
    print("|---|" + "---|" * len(cols))
    for label, res in results.items():
        print(f"| {label} | " + " | ".join(f"{res[c]:.3f}" for c in cols) + " |")
    print("queries: " + ", ".join(f"{s.name} {len(s.queries)}" for s in sets))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
