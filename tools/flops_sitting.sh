#!/bin/bash
# The reference-workload speed sitting with FLOP counts (issue 14 items 1 and 4; README "Training
# and inference against PyTorch"). Run it on a quiet machine, from anywhere:
#   bash tools/flops_sitting.sh [OUT_DIR]
# Needs the release binary (cargo build --release --bin lcsd) and a torch venv outside the repo
# (python3 -m venv /tmp/torchvenv && /tmp/torchvenv/bin/pip install torch numpy). Ours and
# PyTorch alternate, ROUNDS rounds (3); tools/flops_sitting_summary.py prints the table.
set -euo pipefail
cd "$(dirname "$0")/.."
LCSD=${LCSD:-${CARGO_TARGET_DIR:-target}/release/lcsd}
PY=${PY:-/tmp/torchvenv/bin/python}
OUT=${1:-target/flops-sitting}
ROUNDS=${ROUNDS:-3}
mkdir -p "$OUT"
echo "start $(date -u +%FT%TZ) load $(cat /proc/loadavg)" | tee "$OUT/load.txt"
for r in $(seq 1 "$ROUNDS"); do
  "$LCSD" bench train --workload ref --threads 1,2 --repeats 7 > "$OUT/lcsd-r$r.json"
  "$PY" tools/torch_reference.py 1 all | tail -n 1 > "$OUT/torch-t1-r$r.json"
  "$PY" tools/torch_reference.py 2 all | tail -n 1 > "$OUT/torch-t2-r$r.json"
  echo "round $r $(date -u +%T) load $(cat /proc/loadavg)" | tee -a "$OUT/load.txt"
done
python3 tools/flops_sitting_summary.py "$OUT"
