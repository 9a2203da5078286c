#!/usr/bin/env bash
# The main job end to end on the embedded default: synthetic map + query logs -> build-map
# -> localize -> evaluate -> HTML report. Installs into .venv on first use. Usage: scripts/demo.sh [OUT_DIR] [METHOD]
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-demo}
method=${2:-densevlad}
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
. .venv/bin/activate
# A no-op when nothing changed; catches dependencies added since the venv was made.
python -m pip install -q -c constraints.txt -e .
mkdir -p "$out"
logloc synth "$out/logs"
logloc build-map "$out/logs"/map_*.mcap -o "$out/map.mcap" --method "$method"
logloc localize "$out/logs"/query_*.mcap --map "$out/map.mcap" -o "$out/localized.mcap" --poses "$out/poses.txt"
gts=()
for q in "$out/logs"/query_*.mcap; do gts+=(--gt "$q"); done
logloc evaluate "$out/poses.txt" "${gts[@]}" --localized "$out/localized.mcap" | tee "$out/evaluation.txt"
logloc evaluate "$out/poses.txt" "${gts[@]}" --localized "$out/localized.mcap" --json > "$out/evaluation.json"
logloc layout -o "$out/logloc-layout.json" > /dev/null
report=$(logloc report "$out/poses.txt" "${gts[@]}" --map "$out/map.mcap" --localized "$out/localized.mcap" -o "$out/report")
echo "pose file: $out/poses.txt; table: $out/evaluation.txt; Foxglove layout: $out/logloc-layout.json"
echo "report: $report"
