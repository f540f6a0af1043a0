#!/bin/bash
# The Decision Transformer speed sitting (issue 13 item 5; README "The Decision Transformer
# against PyTorch"). Run it on a quiet machine, from anywhere:
#   bash tools/dt_sitting.sh [OUT_DIR]
# Needs the release binary (cargo build --release --bin lcsd) and a torch venv outside the repo
# (python3 -m venv /tmp/torchvenv && /tmp/torchvenv/bin/pip install torch numpy: PyPI's CUDA
# build, ~5 GB, runs on the CPU). Ours and PyTorch alternate, ROUNDS rounds (default 3);
# EVAL=0 skips the inference-per-episode part.
set -euo pipefail
cd "$(dirname "$0")/.."
LCSD=${LCSD:-${CARGO_TARGET_DIR:-target}/release/lcsd}
PY=${PY:-/tmp/torchvenv/bin/python}
OUT=${1:-target/dt-sitting}
EPISODES=${EPISODES:-64}
ROUNDS=${ROUNDS:-3}
EVAL=${EVAL:-1}
mkdir -p "$OUT"
echo "start $(date -u +%FT%TZ) load $(cat /proc/loadavg)" | tee "$OUT/load.txt"
for r in $(seq 1 "$ROUNDS"); do
  "$LCSD" bench train --workload dt --threads 1,2 --repeats 5 > "$OUT/lcsd-dt-r$r.json"
  "$PY" tools/torch_dt_reference.py 1 all > "$OUT/torch-t1-r$r.txt"
  "$PY" tools/torch_dt_reference.py 2 all > "$OUT/torch-t2-r$r.txt"
  echo "round $r $(date -u +%T) load $(cat /proc/loadavg)" | tee -a "$OUT/load.txt"
done
if [ "$EVAL" = 0 ]; then
  echo "end $(date -u +%FT%TZ) load $(cat /proc/loadavg)" | tee -a "$OUT/load.txt"
  python3 tools/dt_sitting_summary.py "$OUT"
  exit 0
fi
# Inference time per episode on GoToSeq: a DT checkpoint trained briefly on the sample data
# (success does not matter for timing) and the sample diffusion checkpoint, DDPM-50 and DDIM-10,
# at batch 1 and at the evaluator's chunk of 32, on 1 and 2 threads.
[ -f "$OUT/lang-dt/ckpt/checkpoint.json" ] || "$LCSD" train --data sample_data/gotoseq-100 \
  --method lang-dt --iterations 300 --seed 0 --out "$OUT/lang-dt" > "$OUT/train-lang-dt.log"
"$LCSD" bench eval --checkpoint "$OUT/lang-dt" --episodes "$EPISODES" --batch 1,32 --threads 1,2 \
  > "$OUT/eval-lang-dt.json" 2> "$OUT/eval-lang-dt.txt"
# The same with candle's matmuls single-threaded inside each chunk (RAYON_NUM_THREADS=1): the
# evaluator leaves it unset, and the DT's candle matmuls then split over 2 tasks in every chunk.
RAYON_NUM_THREADS=1 "$LCSD" bench eval --checkpoint "$OUT/lang-dt" --episodes "$EPISODES" --batch 1,32 \
  --threads 1,2 > "$OUT/eval-lang-dt-rayon1.json" 2> "$OUT/eval-lang-dt-rayon1.txt"
"$LCSD" bench eval --checkpoint sample_data/ckpt-gotoseq --sampler ddpm,ddim:10 \
  --episodes "$EPISODES" --batch 1,32 --threads 1,2 > "$OUT/eval-diffusion.json" 2> "$OUT/eval-diffusion.txt"
echo "end $(date -u +%FT%TZ) load $(cat /proc/loadavg)" | tee -a "$OUT/load.txt"
cat "$OUT/eval-lang-dt.txt" "$OUT/eval-lang-dt-rayon1.txt" "$OUT/eval-diffusion.txt"
python3 tools/dt_sitting_summary.py "$OUT"
