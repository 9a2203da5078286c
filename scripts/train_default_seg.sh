#!/usr/bin/env bash
# Reproduces the shipped segmentation checkpoint logloc/data/seg_cpu.pt (CPU, ~5 min).
#
#   scripts/train_default_seg.sh [OUT.pt [extra train-seg options]]
#
# Synthetic world seed 0: the overcast reference traversal is the only one whose labels
# are used (L_ce); sunny, night, rain and winter traversals take part only through exact
# depth correspondences to it (L_corr, omega = 1). The conditions experiments/eval_segmentation.py
# scores as held out (low_sun, dusk, fog, snow, autumn) never appear in training.
# `scripts/train_default_seg.sh /tmp/seg_nocorr.pt --omega 0` trains the ablation.
set -euo pipefail
cd "$(dirname "$0")/.."
[ -d .venv ] || { python3 -m venv .venv && .venv/bin/pip install -q -c constraints.txt -e '.[dev]'; }
. .venv/bin/activate
OUT=${1:-logloc/data/seg_cpu.pt}
shift || true
DATA=${SEG_TRAIN_DATA:-${TMPDIR:-/tmp}/logloc_seg_train_seed0}
if [ ! -f "$DATA/query_no_foliage+snow_cover.mcap" ]; then
    python -m logloc -q synth "$DATA" --seed 0 --frames 100 --conditions sunny,night,rain,winter
fi
python -m logloc train-seg "$DATA"/*.mcap -o "$OUT" \
    --label-log "$DATA/map_overcast.mcap" --reference "$DATA/map_overcast.mcap" \
    --steps 400 --batch 6 --pairs 3 --size 160x120 --seed 0 --threads 1 "$@"
