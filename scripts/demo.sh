#!/usr/bin/env bash
# The main job end to end on the embedded default: synthetic map + query logs -> build-map
# -> localize -> evaluate. Installs into .venv on first use. Usage: scripts/demo.sh [OUT_DIR] [METHOD]
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-demo}
method=${2:-densevlad}
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
. .venv/bin/activate
if ! python -c "import logloc" 2>/dev/null; then
  python -m pip install -q --upgrade pip
  python -m pip install -q -c constraints.txt -e .
fi
mkdir -p "$out"
logloc synth "$out/logs"
logloc build-map "$out/logs"/map_*.mcap -o "$out/map.mcap" --method "$method"
logloc localize "$out/logs"/query_*.mcap --map "$out/map.mcap" -o "$out/localized.mcap" --poses "$out/poses.txt"
gts=()
for q in "$out/logs"/query_*.mcap; do gts+=(--gt "$q"); done
logloc evaluate "$out/poses.txt" "${gts[@]}" --localized "$out/localized.mcap" | tee "$out/evaluation.txt"
logloc evaluate "$out/poses.txt" "${gts[@]}" --localized "$out/localized.mcap" --json > "$out/evaluation.json"
echo "pose file: $out/poses.txt; table: $out/evaluation.txt"
