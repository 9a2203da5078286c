#!/usr/bin/env python3
"""The method table: recall@1 of every descriptor method, single frame, on every set at hand,
and the default method chosen by measurement on the validation mix.

Validation mix (chooses the default; the same sets pick the shipped hybrid checkpoint,
``logloc.training.generic_mix``): nordland-train's validation block (images-12880 ..
14300 of its training part; summer database, winter queries, within 2 frames); synthetic
seasons worlds 2001 and 2002, never trained on (overcast map, five other conditions,
within 25 m; world 2002's queries fleet-augmented: roll, lenses, night, blur, JPEG);
CamVid val frames against fleet-augmented copies (the frame or a neighbour). Optionally
fresh synthetic worlds that neither training nor checkpoint choice saw (``--fresh-worlds``).

Reported beside it, never used to choose: corridor (../shared/data/corridor, 111 + 111,
within two frames) and Nordland held-out (nordland-train images-14310 .. 17880, summer
database, winter queries, within 25 m).

The default is the method with the best mean recall over the validation mix among those
never more than ``--max-gap`` behind the best on any one validation set. Then the default
with ``--sequence N`` frame sequences (``match_sequences``) on corridor and Nordland
held-out. DenseVLAD fits its vocabulary on each set's database images. Describe rate:
corridor queries (160x120), batches of 16, one BLAS thread. Not a test; re-run it when a
new checkpoint ships (``--weights`` scores another file as ``hybrid``; ``--model
NAME=PATH`` adds further checkpoints as rows).

    python scripts/method_table.py [--methods thumbnail,densevlad,hybrid] [--sequence 10]
        [--weights FILE] [--model NAME=PATH ...] [--fresh-worlds 3001,3002]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _nordland

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
BATCH = 16


@dataclass
class Task:
    """A retrieval task: ``correct[q]`` holds the database indices right for query ``q``."""

    name: str
    database: list[NDArray[np.uint8]]
    queries: list[NDArray[np.uint8]]
    correct: list[NDArray[np.int64]]


def _folder(path: Path) -> list[NDArray[np.uint8]]:
    return [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in sorted(path.iterdir())]


def _within(n: int, tolerance: int) -> list[NDArray[np.int64]]:
    return [np.arange(max(0, i - tolerance), min(n, i + tolerance + 1)) for i in range(n)]


def _describe(method: object, images: list[NDArray[np.uint8]]) -> NDArray[np.float32]:
    parts = [method.describe(images[i : i + BATCH]) for i in range(0, len(images), BATCH)]  # type: ignore[attr-defined]
    return np.concatenate(parts)


def distances(method: object, task: Task) -> NDArray[np.float32]:
    """(queries, database) distances of a freshly fitted ``method`` on ``task``."""
    from logloc.descriptors import pairwise_distances
    from logloc.descriptors.blas import blas_threads

    with blas_threads(1):
        if method.needs_fit:  # type: ignore[attr-defined]
            method.fit(task.database)  # type: ignore[attr-defined]
        db = _describe(method, task.database)
        q = _describe(method, task.queries)
    return pairwise_distances(q, db, method.metric)  # type: ignore[attr-defined]


def recall(best: NDArray[np.int64], task: Task) -> float:
    """Share of queries whose retrieved database index (``best``) is a right one."""
    return float(np.mean([int(b) in ok for b, ok in zip(best, task.correct, strict=True)]))


def single_recall(method: object, task: Task) -> float:
    return recall(distances(method, task).argmin(axis=1), task)


def validation_tasks(work: Path, fresh: list[int]) -> list[Task]:
    from logloc.training.generic_mix import build_mix
    from logloc.training.sources import posed_valset, read_route, synth_world

    tasks = [Task(v.name, v.database, v.queries, v.correct)
             for v in build_mix(DATA, work, train=False).valsets]
    for seed in fresh:
        v = posed_valset(f"synth-fresh-{seed}", read_route(synth_world(work, seed, 80)), every=2)
        tasks.append(Task(v.name, v.database, v.queries, v.correct))
    return tasks


def reported_tasks() -> list[Task]:
    refs, queries = _folder(DATA / "corridor" / "ref"), _folder(DATA / "corridor" / "query")
    _, held = _nordland.split()
    summer = [_nordland.read_rgb(_nordland.ROOT / "summer" / n) for n in held]
    winter = [_nordland.read_rgb(_nordland.ROOT / "winter" / n) for n in held]
    # names are ~10 m apart: within 25 m is within two frames
    return [Task("corridor", refs, queries, _within(len(queries), 2)),
            Task("nordland-held-out", summer, winter, _within(len(winter), 2))]


def build(name: str, weights: str | None) -> object:
    from logloc.descriptors import create_method

    base, _, path = name.partition("=")
    if path:  # NAME=PATH: a further hybrid checkpoint
        return create_method("hybrid", weights=path)
    return create_method(base, **({"weights": weights} if base == "hybrid" and weights else {}))


def describe_rate(method: object, images: list[NDArray[np.uint8]]) -> float:
    from logloc.descriptors.blas import blas_threads

    with blas_threads(1):
        method.describe(images[:1])  # type: ignore[attr-defined]
        t = time.perf_counter()
        _describe(method, images)
    return len(images) / (time.perf_counter() - t)


def choose(rows: dict[str, list[float]], max_gap: float) -> tuple[str, str]:
    """(default, why): best mean over the validation sets among methods never more than
    ``max_gap`` behind the best on any one of them (all methods if none is)."""
    names = list(rows)
    scores = np.array([rows[n] for n in names])
    best_per_set = scores.max(axis=0)
    steady = [n for n, s in zip(names, scores, strict=True) if np.all(best_per_set - s <= max_gap)]
    pool = steady or names
    winner = max(pool, key=lambda n: float(np.mean(rows[n])))
    why = (f"best mean over the validation mix ({np.mean(rows[winner]):.3f}) among "
           f"{'the methods never more than ' + format(max_gap, '.2f') + ' behind the best on any validation set: ' + ', '.join(steady) if steady else 'all methods (none is within ' + format(max_gap, '.2f') + ' of the best everywhere)'}")
    return winner, why


def sequence_recall(method: object, task: Task, length: int) -> tuple[float, float]:
    """(single-frame, ``length``-frame sequence) recall@1 of ``method`` on an ordered task."""
    from logloc.localize.sequence import SequenceConfig, match_sequences

    d = distances(method, task)
    idx, _ = match_sequences(d.astype(np.float32), SequenceConfig(length=length))
    return recall(d.argmin(axis=1), task), recall(idx[:, 0], task)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--methods", default="thumbnail,densevlad,hybrid")
    ap.add_argument("--model", action="append", default=[], metavar="NAME=PATH",
                    help="a further hybrid checkpoint as a row (repeatable)")
    ap.add_argument("--weights", default=None, help="hybrid checkpoint to score (default: the shipped one)")
    ap.add_argument("--work", default="/tmp/logloc-method-table", help="synthetic worlds are generated here once")
    ap.add_argument("--fresh-worlds", default="", help="extra synthetic world seeds for the mix, e.g. 3001,3002")
    ap.add_argument("--max-gap", type=float, default=0.15,
                    help="a default may trail the best method on one validation set by at most this")
    ap.add_argument("--sequence", type=int, default=10, help="sequence length for the default's row; 0 skips")
    ap.add_argument("--sequence-for", default="chosen,current",
                    help="whose sequence rows: the measured default (chosen), logloc's DEFAULT_METHOD (current)")
    ap.add_argument("--corridor-floor", type=float, default=0.85,
                    help="issue 27's floor for the default on corridor: checked and printed, never used to choose")
    ap.add_argument("--threads", type=int, default=2, help="torch threads (the hybrid)")
    ap.add_argument("--reuse", default="", help="methods whose rows are read from the last run's "
                    "WORK/rows.json instead of measured again (e.g. thumbnail,densevlad)")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    from logloc.descriptors import DEFAULT_METHOD

    fresh = [int(s) for s in args.fresh_worlds.split(",") if s.strip()]
    val = validation_tasks(Path(args.work), fresh)
    rep = reported_tasks()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; recall@1, single frame")
    print("validation mix: " + "; ".join(f"{t.name} {len(t.database)} db + {len(t.queries)} q" for t in val))
    print("reported beside: " + "; ".join(f"{t.name} {len(t.database)} db + {len(t.queries)} q" for t in rep))
    cols = [t.name for t in val] + ["val mean"] + [t.name for t in rep] + ["img/s", "id"]
    print("| method | " + " | ".join(cols) + " |")
    print("|---" * (len(cols) + 1) + "|")
    names = [n for n in args.methods.split(",") if n] + list(args.model)
    val_scores: dict[str, list[float]] = {}
    cache = Path(args.work) / "rows.json"
    rows = json.loads(cache.read_text()) if cache.exists() else {}
    reuse = {n for n in args.reuse.split(",") if n}
    sets = [t.name for t in val + rep]
    for name in names:
        label = name.partition("=")[0]
        if label in reuse and rows.get(label, {}).get("sets") == sets:
            v, r, rate, ident = rows[label]["val"], rows[label]["rep"], rows[label]["rate"], rows[label]["id"]
        else:
            v = [single_recall(build(name, args.weights), t) for t in val]
            on_corridor = build(name, args.weights)  # fitted on the corridor database by its row
            r = [single_recall(on_corridor if t is rep[0] else build(name, args.weights), t) for t in rep]
            rate = describe_rate(on_corridor, rep[0].queries)
            ident = on_corridor.method_id  # type: ignore[attr-defined]
            rows[label] = {"sets": sets, "val": v, "rep": r, "rate": rate, "id": ident}
            cache.write_text(json.dumps(rows, indent=1))
        val_scores[label] = v
        print(f"| {label} | " + " | ".join(f"{x:.3f}" for x in v) + f" | **{np.mean(v):.3f}** | "
              + " | ".join(f"{x:.3f}" for x in r) + f" | {rate:.0f} | {ident} |", flush=True)
    winner, why = choose(val_scores, args.max_gap)
    print(f"\ndefault by measurement: {winner} ({why}); logloc's DEFAULT_METHOD is {DEFAULT_METHOD}")
    corridor = rows[winner]["rep"][0]
    print(f"floor check (not a choice): {winner} on corridor {corridor:.3f} "
          f"{'>=' if corridor >= args.corridor_floor else '<'} {args.corridor_floor:.2f}; "
          f"beats thumbnail on every set: "
          f"{all(a > b for a, b in zip(rows[winner]['val'] + rows[winner]['rep'], rows['thumbnail']['val'] + rows['thumbnail']['rep'], strict=True)) if 'thumbnail' in rows else 'n/a'}")
    if args.sequence > 1:
        wanted = {"chosen": winner, "current": DEFAULT_METHOD}
        for label in dict.fromkeys(wanted[w] for w in args.sequence_for.split(",") if w in wanted):
            spec = next((n for n in names if n.partition("=")[0] == label), label)
            for task in rep:
                single, seq = sequence_recall(build(spec, args.weights), task, args.sequence)
                print(f"{label} on {task.name}: single frame {single:.3f}, --sequence {args.sequence} "
                      f"{seq:.3f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
