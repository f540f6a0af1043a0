# Summary of tools/flops_sitting.sh: per figure, ours and PyTorch (medians over the rounds of each
# round's median, with the range), the ratio, and GFLOP/s of both against the GEMM ceiling that
# `lcsd bench train` measured in the same rounds (the same GEMMs replayed alone; a square 512 GEMM).
# PyTorch runs the same model, so its GFLOP/s is our FLOP count over its time.
import glob, json, os, statistics, sys

out = sys.argv[1]
ours = [json.load(open(p)) for p in sorted(glob.glob(os.path.join(out, "lcsd-r*.json")))]
torch = {t: [json.load(open(p)) for p in sorted(glob.glob(os.path.join(out, f"torch-t{t}-r*.json")))] for t in (1, 2)}
med = statistics.median

def span(xs):
    return f"{med(xs):.2f} ({min(xs):.2f}-{max(xs):.2f})"

flops = ours[0]["flops"]
print(f"rounds: {len(ours)}; GEMM work: training step {flops['train_step_gflop']:.3f} GFLOP ({flops['train_step_gemm_calls']} calls)")
for a in flops["act"]:
    print(f"  {a['sampler']} action, batch {a['batch']}: {a['gflop']:.4f} GFLOP ({a['gemm_calls']} calls)")
for t in (1, 2):
    sq = [next(s["gflop_per_s"] for s in r["flops"]["square_gemm"] if s["threads"] == t) for r in ours]
    print(f"square {flops['square_gemm'][0]['n']} GEMM, {t} thread(s): {span(sq)} GFLOP/s")
print()
print("| figure | threads | lcsd ms | PyTorch ms | PyTorch / lcsd | lcsd GFLOP/s | PyTorch GFLOP/s | same-GEMM ceiling GFLOP/s | lcsd of ceiling |")
print("|---|---|---|---|---|---|---|---|---|")
rows = [("training step, batch 256", None, None, "train_step_ms")]
for b in (1, 64):
    rows.append((f"DDIM-10 action, batch {b}", "DDIM-10", b, f"ddim10_b{b}_ms"))
    rows.append((f"DDPM-50 action, batch {b}", "DDPM-50", b, f"ddpm50_b{b}_ms"))
for label, sampler, b, key in rows:
    for t in (1, 2):
        if sampler is None:
            figs = [next(f for f in r["train"] if f["threads"] == t) for r in ours]
            ms = [f["ms_per_step"]["median_ms"] for f in figs]
            gflop = flops["train_step_gflop"]
        else:
            figs = [next(f for f in r["act"] if f["threads"] == t and f["batch"] == b and f["sampler"] == sampler) for r in ours]
            ms = [f["ms_per_action"]["median_ms"] for f in figs]
            gflop = next(a["gflop"] for a in flops["act"] if a["batch"] == b and a["sampler"] == sampler)
        ceil = [f["speed"]["gemm_peak_gflop_per_s"] for f in figs]
        theirs = [r[key] for r in torch[t]] if torch[t] else []
        ratio = f"{med(theirs) / med(ms):.2f}x" if theirs else "-"
        tg = f"{gflop / (med(theirs) / 1e3):.1f}" if theirs else "-"
        print(f"| {label} | {t} | {span(ms)} | {span(theirs) if theirs else '-'} | {ratio} | "
              f"{gflop / (med(ms) / 1e3):.1f} | {tg} | {med(ceil):.1f} | {gflop / (med(ms) / 1e3) / med(ceil):.0%} |")
