#!/usr/bin/env python3
"""The paper's two-stage lambda table on the generic RGB model, with CamVid semantics (issue 28).

    python experiments/lambda_table_generic.py [--work DIR] [--branch-minutes 10]
        [--head-minutes 1.25] [--seeds 5] [--clusters-seg FILE] [--threads 1]

Branches (``logloc.training.head_generic``), all on one bank of view pairs drawn from the
generic mix (``training.generic_mix``: nordland-train's training part, synthetic worlds
1001-1016, CamVid train views; fleet augmentation), each view segmented by every
segmenter once:

- ``rgb``: the shipped generic model (logloc/data/hybrid_default.pt), as shipped;
- ``sem-camvid``: a semantic-only model (lambda1 0, the generic model's layout) on the
  CamVid segmenter's maps (``seg_camvid.pt``), ``--branch-minutes`` of steps from scratch;
- ``sem-clusters``: the same on the self-supervised cluster segmenter's maps
  (``experiments/train_seg_nordland.py``'s seg_nordland_corr.pt), the same minutes;
- ``control``: a second RGB-only model (seed 1), from scratch, the same minutes on the
  same bank: the second branch of the ensembling control.

Rows: each model with its own head (lambda1 1 or 0), then for each seed a fresh head
(``train_bank_head``, ``--head-minutes`` of steps, its checkpoint chosen on held-apart bank
batches) on the frozen fusion (``energy``: lambda1 is the RGB branch's share of the
squared distance) of rgb + sem-camvid at 0.5 / 0.8 / 0.9, rgb + sem-clusters at 0.8 and
rgb + control at 0.8. Every model scored (recall@1) on the validation mix ``val`` (its
sets and their mean), corridor and nordland-heldout (``eval_generic.py``'s sets; reported
only). Decision (issue 28, on the val mean only): a semantic mix ships only if its paired
gain over RGB-only and over the control (same head seed) both exceed two standard errors.

Resumable: the bank, the eval sets' label maps, every model, every vector set and every
score are cached under ``--work``; a rerun skips what is done (a branch training stopped
half-way starts again). Prints a markdown table. ``--rgb-head`` adds a fresh head on the
RGB branch alone per seed (what the head stage costs by itself).

docs/hybrid.md's table (issue 28): ``--work /tmp/ha/work --branch-minutes 13 --head-minutes
1.5 --seeds 5 --bank 120 --held 8 --rgb-head`` after ``experiments/train_seg_nordland.py
--out-dir /tmp/ha/work/seg --steps 100``; 97 minutes on the shared 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
MIXES = (("camvid", "sem-camvid", 0.5), ("camvid", "sem-camvid", 0.8), ("camvid", "sem-camvid", 0.9),
         ("clusters", "sem-clusters", 0.8), ("control", "control", 0.8))
VAL_PREFIX = ("nordland-val", "synth-val", "camvid-val")
FUSION = "energy"


def log(msg: str) -> None:
    print(time.strftime("%H:%M:%S ") + msg, file=sys.stderr, flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", default="/tmp/logloc-lambda-generic")
    ap.add_argument("--synth", default=None, help="synthetic worlds folder (default WORK/synth)")
    ap.add_argument("--clusters-seg", default=None, help="cluster segmenter (default WORK/seg/seg_nordland_corr.pt)")
    ap.add_argument("--branch-minutes", type=float, default=10.0)
    ap.add_argument("--head-minutes", type=float, default=1.25)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--bank", type=int, default=64, help="training batches of 24 pairs")
    ap.add_argument("--held", type=int, default=8, help="held-apart batches (head checkpoint choice)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--rgb-head", action="store_true",
                    help="also a fresh head on the RGB branch alone (lambda1 1), per seed, after the rest")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)

    import cv2
    import torch

    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    from eval_generic import corridor_set, nordland_heldout_set

    from logloc.models.checkpoint import load_checkpoint, named_segmenter
    from logloc.models.hybrid import HybridNet
    from logloc.training.checkpoint import make_checkpoint, save_checkpoint
    from logloc.training.generic import GenericConfig, generic_model
    from logloc.training.generic_mix import SOURCE_WEIGHTS, build_mix
    from logloc.training.head_generic import (
        bank_vectors,
        head_embed,
        image_branch_vectors,
        load_bank,
        make_bank,
        save_bank,
        train_bank_head,
        train_branch,
    )

    work = Path(args.work)
    for sub in ("eval", "models", "vec", "scores"):
        (work / sub).mkdir(parents=True, exist_ok=True)
    seg_paths = {"camvid": "seg_camvid.pt",
                 "clusters": args.clusters_seg or str(work / "seg" / "seg_nordland_corr.pt")}
    segs = {k: named_segmenter(v) for k, v in seg_paths.items()}
    cfg = GenericConfig(weights=SOURCE_WEIGHTS)
    t0 = time.time()
    mix = build_mix(DATA, Path(args.synth) if args.synth else work / "synth")
    log(f"mix read ({time.time() - t0:.0f} s)")

    # -- the bank of view pairs ------------------------------------------------------------
    bank_file = work / "bank.npz"
    if not bank_file.exists():
        t0 = time.time()
        save_bank(bank_file, make_bank(mix.sources, SOURCE_WEIGHTS, args.bank + args.held, cfg,
                                       segs, seed=2028))
        log(f"bank made ({time.time() - t0:.0f} s)")
    bank = load_bank(bank_file)
    train_idx, held_idx = list(range(args.bank)), list(range(args.bank, args.bank + args.held))
    train_bank = [bank[k] for k in train_idx]

    # -- evaluation sets and their label maps ------------------------------------------------
    sets = list(mix.valsets) + [corridor_set(), nordland_heldout_set()]
    labels: dict[tuple[str, str], tuple[list[np.ndarray], list[np.ndarray]]] = {}
    for s in sets:
        for seg_name, seg in segs.items():
            f = work / "eval" / f"{s.name}.{seg_name}.npz"
            if not f.exists():
                t0 = time.time()
                db, q = seg(s.database), seg(s.queries)
                tmp = f.with_suffix(".tmp.npz")
                np.savez(tmp, **{f"d{i}": a for i, a in enumerate(db)}, **{f"q{i}": a for i, a in enumerate(q)})
                tmp.rename(f)
                log(f"{s.name}: {seg_name} labels ({time.time() - t0:.0f} s)")
            with np.load(f) as z:
                labels[(s.name, seg_name)] = ([z[f"d{i}"] for i in range(len(s.database))],
                                              [z[f"q{i}"] for i in range(len(s.queries))])

    # -- branch models -----------------------------------------------------------------------
    shipped = load_checkpoint(REPO / "logloc" / "data" / "hybrid_default.pt")
    models: dict[str, tuple[HybridNet, str | None]] = {"rgb": (shipped.build(), None)}
    budget = 60.0 * args.branch_minutes
    base = replace(generic_model(), fusion=FUSION)
    plan = {"sem-camvid": (replace(base, lambda1=0.0, segmenter=seg_paths["camvid"]), "camvid", 0),
            "control": (base, None, 1),
            "sem-clusters": (replace(base, lambda1=0.0, segmenter=seg_paths["clusters"]), "clusters", 0)}
    for name, (mcfg, seg_name, seed) in plan.items():
        f = work / "models" / f"{name}.pt"
        if not f.exists():
            model = HybridNet(mcfg)
            run = train_branch(model, train_bank, labels=seg_name, budget_s=budget,
                               cfg=replace(cfg, seed=seed))
            info = {"branch": name, "steps": run.steps, "trained_s": run.trained_s,
                    "final_loss": float(np.mean(run.losses[-50:])), "bank_batches": args.bank}
            save_checkpoint(f, make_checkpoint(model, run.steps, [], info))
            (work / "models" / f"{name}.json").write_text(json.dumps(info) + "\n")
            log(f"{name}: {run.steps} steps in {run.trained_s:.0f} s, loss {info['final_loss']:.3f}")
        models[name] = (load_checkpoint(f).build(), seg_name)

    # -- branch vectors: bank and eval sets ----------------------------------------------------
    vec: dict[tuple[str, str], object] = {}
    for name, (model, seg_name) in models.items():
        f = work / "vec" / f"{name}.pt"
        if not f.exists():
            t0 = time.time()
            out: dict[str, object] = {"bank": bank_vectors(model, bank, seg_name)}
            for s in sets:
                lab = labels[(s.name, seg_name)] if seg_name else (None, None)
                out[s.name] = (image_branch_vectors(model, s.database, lab[0]),
                               image_branch_vectors(model, s.queries, lab[1]))
            torch.save(out, f)
            log(f"{name}: vectors ({time.time() - t0:.0f} s)")
        for key, value in torch.load(f).items():
            vec[(name, key)] = value

    def score(describe) -> dict[str, float]:  # type: ignore[no-untyped-def]
        res = {}
        for s in sets:
            db, q = describe(s.name)
            res[s.name] = s.recall_at_1(db, q, "l1")
        res["val"] = float(np.mean([v for k, v in res.items() if k.startswith(VAL_PREFIX)]))
        return res

    def cached(key: str, fn) -> dict[str, float]:  # type: ignore[no-untyped-def]
        f = work / "scores" / f"{key}.json"
        if not f.exists():
            f.write_text(json.dumps(fn()) + "\n")
        return json.loads(f.read_text())  # type: ignore[no-any-return]

    # -- rows: each model with its own head ---------------------------------------------------
    rows: dict[str, dict[int, dict[str, float]]] = {}
    for name, (model, seg_name) in models.items():
        lam = 1.0 if seg_name is None else 0.0

        def own(set_name: str, model=model, name=name, lam=lam):  # type: ignore[no-untyped-def]
            pair = vec[(name, set_name)]
            return tuple(head_embed(model.head, v, v, lam, "sum") for v in pair)  # type: ignore[attr-defined]

        rows[f"{name} (own head, lambda1 {lam:g})"] = {0: cached(f"own_{name}", lambda own=own: score(own))}

    # -- rows: fresh heads on frozen fusions, seed-major ---------------------------------------
    budget_h = 60.0 * args.head_minutes
    plan_heads = [(seed, m) for seed in range(args.seeds) for m in MIXES]
    if args.rgb_head:
        plan_heads += [(seed, ("rgb", "rgb", 1.0)) for seed in range(args.seeds)]
    for seed, (tag, second, lam) in plan_heads:
        key = f"mix_{tag}_{lam:g}_s{seed}"
        label = f"rgb + {second} at {lam:g}" if lam < 1 else "rgb, fresh head (lambda1 1)"

        def run_head(second=second, lam=lam, seed=seed, key=key):  # type: ignore[no-untyped-def]
            t0 = time.time()
            hr = train_bank_head(vec[("rgb", "bank")], vec[(second, "bank")], bank, train_idx,
                                 held_idx, lambda1=lam, fusion=FUSION, kind="local",
                                 out_dim=1024, budget_s=budget_h, lr=3e-4,
                                 temperature=cfg.temperature, seed=seed)
            torch.save({"head": hr.head.state_dict(), "history": hr.history,
                        "best_step": hr.best_step}, work / "scores" / f"{key}.head.pt")

            def desc(set_name: str):  # type: ignore[no-untyped-def]
                (ad, aq), (bd, bq) = vec[("rgb", set_name)], vec[(second, set_name)]
                return (head_embed(hr.head, ad, bd, lam, FUSION),  # type: ignore[arg-type]
                        head_embed(hr.head, aq, bq, lam, FUSION))  # type: ignore[arg-type]

            res = score(desc)
            res["head_steps"] = hr.history[-1]["step"]
            res["best_step"] = hr.best_step
            res["held_recall"] = max(h["held_recall"] for h in hr.history)
            log(f"{key}: val {res['val']:.3f} ({time.time() - t0:.0f} s)")
            return res

        rows.setdefault(label, {})[seed] = cached(key, run_head)
    print_table(rows, sets, args)
    return 0


def print_table(rows, sets, args) -> None:  # type: ignore[no-untyped-def]
    cols = ["val"] + [s.name for s in sets]
    print(f"\nrecall@1, mean +- standard error over head seeds (branches {args.branch_minutes:g} min, "
          f"heads {args.head_minutes:g} min each)\n")
    print("| row | seeds | " + " | ".join(cols) + " |")
    print("|---|---|" + "---|" * len(cols))

    def fmt(vals: list[float]) -> str:
        if len(vals) < 2:
            return f"{vals[0]:.3f}"
        return f"{np.mean(vals):.3f} +- {np.std(vals, ddof=1) / np.sqrt(len(vals)):.3f}"

    for label, per_seed in rows.items():
        print(f"| {label} | {len(per_seed)} | " + " | ".join(
            fmt([r[c] for r in per_seed.values()]) for c in cols) + " |")
    rgb = next(v for k, v in rows.items() if k.startswith("rgb (own"))[0]
    control = rows.get("rgb + control at 0.8", {})
    fresh = rows.get("rgb, fresh head (lambda1 1)", {})
    print("\npaired gain on val (mean +- standard error over seeds; > 2 SE over RGB-only and the "
          "control ships)\n")
    print("| mix | over RGB-only | over the control (same seed) | over rgb, fresh head (same seed) | ships |")
    print("|---|---|---|---|---|")
    for label, per_seed in rows.items():
        if not label.startswith("rgb + sem"):
            continue
        g_rgb = [r["val"] - rgb["val"] for r in per_seed.values()]
        g_ctl = [r["val"] - control[s]["val"] for s, r in per_seed.items() if s in control]
        g_fresh = [r["val"] - fresh[s]["val"] for s, r in per_seed.items() if s in fresh]

        def stat(g: list[float]) -> tuple[float, float]:
            return float(np.mean(g)), float(np.std(g, ddof=1) / np.sqrt(len(g))) if len(g) > 1 else float("nan")

        nan = (float("nan"), float("nan"))
        (m1, e1), (m2, e2) = stat(g_rgb), stat(g_ctl) if g_ctl else nan
        m3, e3 = stat(g_fresh) if g_fresh else nan
        ships = m1 > 2 * e1 and m2 > 2 * e2
        print(f"| {label} | {m1:+.3f} +- {e1:.3f} | {m2:+.3f} +- {e2:.3f} | {m3:+.3f} +- {e3:.3f} | "
              f"{'yes' if ships else 'no'} |")
    print("\nqueries: " + ", ".join(f"{s.name} {len(s.queries)}" for s in sets))


if __name__ == "__main__":
    sys.exit(main())
