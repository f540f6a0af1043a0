# Summarises the output folder of tools/dt_sitting.sh (argv[1], default target/dt-sitting): per figure, the median over rounds of each round's
# median, and the range of the round medians; ratio PyTorch / lcsd.
import json, glob, statistics, sys, re
d = sys.argv[1] if len(sys.argv) > 1 else "target/dt-sitting"
ours = {}
for f in sorted(glob.glob(f"{d}/lcsd-dt-r*.json")):
    r = json.load(open(f))
    for t in r["train"]:
        ours.setdefault((f"train_{t['transitions']}x{t['traj_len']}", t["threads"]), []).append(t["ms_per_step"]["median_ms"])
    for a in r["act"]:
        ours.setdefault((f"act_b{a['batch']}", a["threads"]), []).append(a["ms_per_action"]["median_ms"])
    params = r["params"]
torch = {}
for f in sorted(glob.glob(f"{d}/torch-t*-r*.txt")):
    try:
        j = json.loads(open(f).read().strip().splitlines()[-1])
    except (ValueError, IndexError):
        continue
    for k, v in j.items():
        if k.endswith("_ms") and not k.endswith("runs_ms"):
            torch.setdefault((k[:-3], j["threads"]), []).append(v)
    tparams = j["params"]
print(f"params: lcsd {params}, torch {tparams}")
print("| figure (ms) | threads | lcsd median [range of rounds] | PyTorch median [range] | PyTorch / lcsd |")
print("|---|---|---|---|---|")
for key in sorted(ours, key=lambda k: (k[0].startswith("act"), k[0], k[1])):
    o = ours[key]; t = torch.get(key, [])
    mo = statistics.median(o)
    row = f"| {key[0]} | {key[1]} | {mo:.2f} [{min(o):.2f}-{max(o):.2f}] ({len(o)})"
    if t:
        mt = statistics.median(t)
        row += f" | {mt:.2f} [{min(t):.2f}-{max(t):.2f}] ({len(t)}) | {mt/mo:.2f}x |"
    else:
        row += " | - | - |"
    print(row)
