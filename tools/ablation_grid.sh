#!/usr/bin/env bash
# Issue 9's ablation of the model's input and loss choices (the README's "How these choices shape
# the skills" table): short GoToSeq runs on 2,000 demonstrations, each followed by `lcsd stats` on
# 200 held-out demonstrations; one summary line per configuration.
#
#   tools/ablation_grid.sh OUT        (environment: LCSD = the binary, MINILM = a MiniLM folder)
set -euo pipefail
out=${1:?usage: tools/ablation_grid.sh OUT}
LCSD=${LCSD:-target/release/lcsd}
ITERS=${ITERS:-1500}
mkdir -p "$out/runs"
[ -f "$out/data/gotoseq-2000/manifest.json" ] ||
  "$LCSD" gen --level GoToSeq --episodes 2000 --seed 0 --out "$out/data/gotoseq-2000"
[ -f "$out/data/gotoseq-heldout-200/manifest.json" ] ||
  "$LCSD" gen --level GoToSeq --episodes 200 --seed 500000000 --out "$out/data/gotoseq-heldout-200"
cell() {
  local name=$1 method=$2
  shift 2
  local run="$out/runs/$name"
  if [ ! -f "$run.stats.json" ]; then
    rm -rf "$run"
    "$LCSD" train --data "$out/data/gotoseq-2000" --method "$method" --iterations "$ITERS" \
      --seed 0 --out "$run" "$@" > "$run.train.log" 2>&1
    "$LCSD" stats --checkpoint "$run" --data "$out/data/gotoseq-heldout-200" --json > "$run.stats.json"
  fi
  python3 - "$run" <<'PY'
import json, sys
o = sys.argv[1]
s = json.load(open(o + '.stats.json'))
m = [json.loads(l) for l in open(o + '/metrics.jsonl')][-10:]
avg = lambda k: sum(x.get(k, 0) for x in m) / len(m)
r = s.get('retrieval') or {}
cb = s.get('codebook') or {}
n = s.get('instructions') or 1
print(f"{o.split('/')[-1]:16s} run {avg('mean_run_length'):6.2f}  cos {r.get('cosine', float('nan')):.3f}  "
      f"top1 {100 * r.get('top1', 0):4.1f}%  top5 {100 * r.get('top5', 0):4.1f}% (chance {500 / n:.1f}%)  "
      f"MI {s.get('skill_word_mi_bits') or 0:.3f} bits  codes {cb.get('used', '-')}")
PY
}
legacy=(--set 'model.obs={kind="minigrid151"}' --set model.text_input=raw)
cell first-version lcsd "${legacy[@]}" --set model.recon_reduction=mean --set model.reinit.until_fraction=1.0
cell raw-sum lcsd "${legacy[@]}"
cell unit-mean lcsd --set model.recon_reduction=mean
cell defaults lcsd
cell even-runs lcsd --set model.decoder_input=even-runs
cell most-used lcsd --set model.decoder_input=most-used
cell wrec0.1 lcsd --set model.w_rec=0.1
cell wrec1 lcsd --set model.w_rec=1.0
cell wrec10 lcsd --set model.w_rec=10.0
cell wrec1-k8 lcsd --set model.w_rec=1.0 --set model.recon_options=8
cell no-decoder lcsd-no-decoder
cell diffusion-lisa diffusion-lisa
if [ -n "${MINILM:-}" ]; then
  cell minilm lcsd --encoder "bert:$MINILM"
  cell minilm-wrec1 lcsd --encoder "bert:$MINILM" --set model.w_rec=1.0
  cell minilm-no-dec lcsd-no-decoder --encoder "bert:$MINILM"
fi
