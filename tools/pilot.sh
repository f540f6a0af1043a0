#!/usr/bin/env bash
# The training-length pilot of issue 9: for each (level, method[, batch unit]) one training run
# that keeps weight snapshots every SNAP optimizer steps, then an evaluation of chosen snapshots on
# EPISODES held-out level seeds, so that success can be plotted against optimizer steps and
# CPU-minutes (`lcsd report snapshots`).
#
#   tools/pilot.sh OUT            (environment: LCSD, ENCODER, ITERS, SNAP, EVAL_AT, EPISODES, SET)
#
# Resumable: finished runs and evaluations are kept. Needs a release build of lcsd ($LCSD).
set -euo pipefail
out=${1:?usage: tools/pilot.sh OUT}
LCSD=${LCSD:-target/release/lcsd}
ENCODER=${ENCODER:-builtin}
ITERS=${ITERS:-40000}
SNAP=${SNAP:-2500}
EVAL_AT=${EVAL_AT:-"2500 5000 10000 20000 30000 40000"}
EPISODES=${EPISODES:-200}
DEMOS=${DEMOS:-10000}
SET=${SET:-}
CELLS=${CELLS:-"SynthSeq:lcsd SynthSeq:lang-diffusion BossLevel:lcsd BossLevel:lang-diffusion"}
mkdir -p "$out"
sets=()
for s in $SET; do sets+=(--set "$s"); done
for cell in $CELLS; do
  IFS=: read -r level method unit <<< "$cell"
  data="$out/data/$level-$DEMOS"
  [ -f "$data/manifest.json" ] || "$LCSD" gen --level "$level" --episodes "$DEMOS" --seed 0 --out "$data"
  run="$out/runs/$level-$method${unit:+-$unit}"
  extra=()
  iters=$ITERS snap=$SNAP eval_at=$EVAL_AT
  if [ "${unit:-}" = traj256 ]; then
    # The paper's unit: 256 whole trajectories per step (~100x the transitions of a 256-step
    # batch), so the same CPU time buys ~1/100 of the steps.
    extra=(--batch-trajectories 256)
    iters=$((ITERS / 100)) snap=$((SNAP / 100))
    eval_at=$(for e in $EVAL_AT; do echo $((e / 100)); done)
  fi
  if [ ! -f "$run/done" ]; then
    resume=()
    [ -d "$run/ckpt" ] && resume=(--resume)
    "$LCSD" train --data "$data" --method "$method" --encoder "$ENCODER" --iterations "$iters" \
      --snapshot-every "$snap" --seed 0 --out "$run" "${resume[@]}" "${extra[@]}" "${sets[@]}"
    touch "$run/done"
  fi
  for it in $eval_at; do
    snapdir=$(printf '%s/snapshots/iter-%08d' "$run" "$it")
    [ -d "$snapdir" ] || continue
    [ -f "$snapdir/eval/summary.json" ] && continue
    "$LCSD" eval --checkpoint "$snapdir" --episodes "$EPISODES" --seed 0 --sampler ddim:10 \
      --out "$snapdir/eval" > "$snapdir/eval.log" 2>&1
    echo "$level $method ${unit:-} iter $it: $(grep -m1 -i 'success' "$snapdir/eval.log" || true)"
  done
done
