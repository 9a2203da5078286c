#!/usr/bin/env python3
"""The split the sequence search was chosen on: blocks of nordland-train's training part.

The training part (images-00010 .. images-14300) is cut into blocks as long as the
held-out split (358 places; three whole blocks); each block's summer images are a map,
its winter images the queries, as ``experiments/eval_sequence.py`` does on the held-out split:
the winter drive at the map's rate (10 Hz), at 4 Hz with gaps, and backwards with stops and
double-speed stretches (the same seeded plans). Prints recall@1 within 25 m per block and
the mean, for each configuration given (``SequenceConfig`` keyword arguments, Python
syntax). This is where the defaults of logloc.localize.sequence (the variable-speed search,
its penalty, the per-cell prior, stop handling) were chosen; the held-out split is only
scored, by eval_sequence.py.

    python experiments/tune_sequence.py OUT_DIR [--methods densevlad,thumbnail]
        [--config "search='lines'" --config "flex_penalty=1.0" ...]
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))  # scripts/_nordland.py
import _nordland as N
from eval_sequence import RADIUS_M, STEP_NS, adversarial_order, low_rate, prepare_out, run_logloc

from logloc.descriptors import DEFAULT_METHOD
from logloc.localize.sequence import SequenceConfig
from logloc.mapdb import load_map
from logloc.pipeline import build_map


def parse_config(text: str) -> dict[str, object]:
    """``a=1, b='x'`` -> {"a": 1, "b": "x"} (literals only)."""
    call = ast.parse(f"f({text})", mode="eval").body
    assert isinstance(call, ast.Call)
    return {kw.arg: ast.literal_eval(kw.value) for kw in call.keywords if kw.arg}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out_dir")
    ap.add_argument("--methods", default=f"{DEFAULT_METHOD},thumbnail")
    ap.add_argument("--config", action="append", default=[],
                    help="SequenceConfig keywords beside length=10 (repeatable; default: the defaults)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    out = prepare_out(args.out_dir)
    if out is None:
        return 2
    train, held = N.split()
    size = len(held)
    blocks = [train[a:a + size] for a in range(0, len(train) - size + 1, size)]
    configs = args.config or [""]
    order, _ = adversarial_order(size, args.seed)
    low, low_stamps = low_rate(size, args.seed)
    queries = {"winter": (list(range(size)), np.arange(size, dtype=np.int64) * STEP_NS),
               "winter-4Hz-gaps": (low, low_stamps),
               "winter-back-stops-2x": (order, np.arange(len(order), dtype=np.int64) * STEP_NS)}
    print(f"# {len(blocks)} blocks of {size} places of the training part; recall@1 within {RADIUS_M:.0f} m")
    print(f"{'method':<10} {'config':<40} " + " ".join(f"{q:>21}" for q in queries))
    for method in args.methods.split(","):
        per_block = []
        for b, names in enumerate(blocks):
            log = out / f"block{b}_summer.mcap"
            if not log.exists():
                N.write_log(log, "summer", names)
            mp_path = out / f"block{b}_summer_{method}_map.mcap"
            if not mp_path.exists():
                build_map([log], mp_path, method=method)
            vec_path = out / f"block{b}_winter_{method}.npy"
            if not vec_path.exists():
                np.save(vec_path, load_map(mp_path).method.describe([N.read_rgb(N.ROOT / "winter" / n) for n in names]))
            per_block.append((mp_path, np.load(vec_path), np.array([N.position_m(n) for n in names])))
        for text in configs:
            cfg = SequenceConfig(length=10, **parse_config(text))  # type: ignore[arg-type]
            cells = []
            for q, stamps in queries.values():
                q = np.asarray(q)
                rec = [float(np.mean(np.abs(pos[run_logloc(mp_path, vec[q], stamps, cfg)] - pos[q]) <= RADIUS_M))
                       for mp_path, vec, pos in per_block]
                cells.append(f"{np.mean(rec):.3f} ({' '.join(f'{r:.2f}' for r in rec)})")
            print(f"{method:<10} {text or '(defaults)':<40} " + " ".join(f"{c:>21}" for c in cells), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
