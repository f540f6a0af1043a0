#!/usr/bin/env python3
"""Thin a run's metrics.jsonl for committing (docs/experiment/runs/): every WINDOW consecutive
logged lines become one line holding the mean of each numeric key (5 significant digits), the
window's last iteration, epoch and elapsed_s, how many codes were reinitialised in it
(`reinit_count`) and `window` (how many lines it averages). The first iteration keeps its own
line. `lcsd report curves` reads the output like any run folder's log (beside its config.toml).

    python3 tools/thin_metrics.py RUN/metrics.jsonl OUT/metrics.jsonl [WINDOW=20]

Not needed by the project; a maintainer's tool for keeping the experiment's curves in git.
"""
import json
import sys

LAST = ("iteration", "epoch", "elapsed_s")


def flush(buf, out):
    if not buf:
        return
    row = {}
    for k in buf[-1]:
        if k in LAST:
            row[k] = buf[-1][k]
        elif k == "reinit":
            # How many codes were reinitialised in the window (the full records stay in the run).
            row["reinit_count"] = sum(len(b.get("reinit") or []) for b in buf)
        else:
            vals = [b[k] for b in buf if isinstance(b.get(k), (int, float))]
            if vals:
                row[k] = float("%.5g" % (sum(vals) / len(vals)))
    row["window"] = len(buf)
    out.write(json.dumps(row, sort_keys=True) + "\n")


def main():
    src, dst = sys.argv[1], sys.argv[2]
    window = int(sys.argv[3]) if len(sys.argv) > 3 else 20
    buf = []
    with open(src) as f, open(dst + ".tmp", "w") as out:
        for line in f:
            line = line.strip()
            if not line:
                continue
            try:
                m = json.loads(line)
            except ValueError:
                continue  # a torn last line
            buf.append(m)
            if len(buf) == window or m.get("iteration") == 1:
                flush(buf, out)
                buf = []
        flush(buf, out)
    import os

    os.replace(dst + ".tmp", dst)


if __name__ == "__main__":
    main()
