"""Hostile-input sweep: damage real logs (bad images, truncations, byte flips) at many
offsets, read each back and print the summary table.

    python experiments/hostile_sweep.py [--offsets N] [--only TEXT ...]

Columns: cases tried, clean exits (read, or one of logloc's errors), tracebacks (goal 0),
frames lost beyond the damaged piece (goal 0; see tests/hostile/sweep.py for the rule).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.hostile.sweep import run


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--offsets", type=int, default=60, help="offsets per truncation / flip sweep (default 60)")
    ap.add_argument("--only", action="append", help="run the sweeps whose name contains this")
    args = ap.parse_args()
    logging.disable(logging.WARNING)  # the damaged logs warn by design; the table says what happened
    t0 = time.perf_counter()
    rows = run(args.offsets, args.only)
    w = max(len(r.name) for r in rows)
    print(f"{'sweep':<{w}}  {'cases':>6}  {'clean':>6}  {'tracebacks':>10}  {'frames lost beyond':>18}")
    for r in rows:
        print(f"{r.name:<{w}}  {r.cases:>6}  {r.clean:>6}  {r.tracebacks:>10}  {r.lost_beyond:>18}")
    total = [sum(getattr(r, k) for r in rows) for k in ("cases", "clean", "tracebacks", "lost_beyond")]
    print(f"{'total':<{w}}  {total[0]:>6}  {total[1]:>6}  {total[2]:>10}  {total[3]:>18}")
    for r in rows:
        for e in r.examples:
            print(f"  {r.name}: {e}")
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0 if total[2] == 0 and total[3] == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
