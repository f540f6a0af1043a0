#!/usr/bin/env bash
# Copies what the experiment's finished runs leave that is worth keeping in git into
# docs/experiment/runs/ (the same HASH/LEVEL/METHOD/seedN layout as `--out`'s runs/): the run's
# config.toml, its metrics.jsonl thinned to 200-iteration means (tools/thin_metrics.py), the
# evaluation summaries (eval/SAMPLER/summary.json) and heldout.json. Weights and per-episode
# logs stay out (too big). `lcsd report curves` and `lcsd report heatmap --summary` read these.
#
#   tools/harvest_runs.sh [OUT=out/experiment]
set -euo pipefail
out="${1:-out/experiment}"
here="$(cd "$(dirname "$0")/.." && pwd)"
dest="$here/docs/experiment/runs"
for done in "$out"/runs/*/*/*/seed*/train_done.json; do
  [ -f "$done" ] || continue
  run="$(dirname "$done")"
  rel="${run#"$out"/runs/}"
  [ -f "$run/heldout.json" ] || continue   # evaluation not finished yet
  d="$dest/$rel"
  mkdir -p "$d"
  cp "$run/config.toml" "$d/config.toml"
  python3 "$here/tools/thin_metrics.py" "$run/metrics.jsonl" "$d/metrics.jsonl" 20
  # Paths inside the summaries name this machine's --out: keep them relative to it (runs/..., data/...).
  for s in "$run"/eval/*/summary.json; do
    [ -f "$s" ] && sed "s|\"$out/|\"|g" "$s" > "$d/$(basename "$(dirname "$s")").summary.json"
  done
  sed "s|\"$out/|\"|g" "$run/heldout.json" > "$d/heldout.json"
  echo "$rel"
done
