# PyTorch version of the issue-3 reference workload (ModelConfig::reference_workload in Rust), for
# timing against `lcsd bench train --workload ref` on the same machine. Not used by the project or its
# tests (which need no Python); it is the other half of the speed comparison in the README.
#
#   python tools/torch_reference.py THREADS [all|train|act]
#
# Needs torch (tested with 2.15 CPU). Prints one line per figure and a final JSON line with the
# medians (ms). Same model as the Rust workload: state 147, text 384, encoder 531-256-256-16 (Mish),
# codebook 20x16, decoder 4 codes (64)-256-256-384, sinusoidal time embedding 32-128-128, denoiser
# 298-512x5-7 with skips h4 += h2, h5 += h1, eps-MSE + recon-MSE + codebook + 0.25 commitment,
# fused AdamW, T = 50, batch 256 in trajectories of 16.
import json, math, sys, time, statistics
import torch, torch.nn as nn, torch.nn.functional as F

torch.set_num_threads(int(sys.argv[1]))
torch.manual_seed(0)
B, TL, S, L, A, M, D, K, T = 256, 16, 147, 384, 7, 20, 16, 4, 50
N = B // TL
mish = nn.Mish()

def mlp(*w):
    layers = []
    for i in range(len(w) - 1):
        layers.append(nn.Linear(w[i], w[i + 1]))
        if i + 2 < len(w):
            layers.append(nn.Mish())
    return nn.Sequential(*layers)

class Ref(nn.Module):
    def __init__(self):
        super().__init__()
        self.enc = mlp(S + L, 256, 256, D)
        self.codebook = nn.Parameter(torch.empty(M, D).uniform_(-1 / M, 1 / M))
        self.dec = mlp(K * D, 256, 256, L)
        self.no_skill = nn.Parameter(torch.zeros(D))
        self.time = mlp(32, 128, 128)
        self.l = nn.ModuleList([nn.Linear(A + 128 + S + D, 512)] + [nn.Linear(512, 512) for _ in range(4)])
        self.out = nn.Linear(512, A)

    def denoise(self, xt, temb, obs, cond):
        h1 = mish(self.l[0](torch.cat([xt, temb, obs, cond], 1)))
        h2 = mish(self.l[1](h1)); h3 = mish(self.l[2](h2))
        h4 = mish(self.l[3](h3)) + h2; h5 = mish(self.l[4](h4)) + h1
        return self.out(h5)

def sinus(t, dim=32):
    half = dim // 2
    f = torch.exp(torch.arange(half) * -(math.log(10000) / (half - 1)))
    x = t[:, None].float() * f[None]
    return torch.cat([x.sin(), x.cos()], 1)

betas = torch.tensor([min(1 - math.cos(((i + 1) / T + 0.008) / 1.008 * math.pi / 2) ** 2 / math.cos((i / T + 0.008) / 1.008 * math.pi / 2) ** 2, 0.999) for i in range(T)])
ab = torch.cumprod(1 - betas, 0)
model = Ref()
skill = list(model.enc.parameters()) + [model.codebook] + list(model.dec.parameters()) + [model.no_skill]
policy = list(model.time.parameters()) + list(model.l.parameters()) + list(model.out.parameters())
opt = torch.optim.AdamW([{"params": policy, "lr": 2e-4}, {"params": skill, "lr": 1e-4}], weight_decay=1e-6, fused=True)
obs = torch.randint(0, 11, (B, S)).float()
text = torch.randn(N, L) * 0.05
traj = torch.arange(B) // TL
acts = -torch.ones(B, A); acts[torch.arange(B), torch.randint(0, A, (B,))] = 1

def train_step():
    z = model.enc(torch.cat([obs, text[traj]], 1))
    idx = ((z[:, None] - model.codebook[None]) ** 2).sum(-1).argmin(1)
    q = model.codebook[idx]
    zq = z + (q - z).detach()
    commit = F.mse_loss(z, q.detach()); cb = F.mse_loss(q, z.detach())
    rows = []
    for n in range(N):
        seg = idx[n * TL:(n + 1) * TL]
        ch = torch.ones(TL, dtype=torch.bool); ch[1:] = seg[1:] != seg[:-1]
        st = (ch.nonzero().flatten()[:K] + n * TL).tolist()
        rows += st + [B] * (K - len(st))
    table = torch.cat([zq, model.no_skill[None]], 0)
    recon = F.mse_loss(model.dec(table[torch.tensor(rows)].reshape(N, K * D)), text)
    t = torch.randint(0, T, (B,)); eps = torch.randn(B, A)
    xt = ab[t].sqrt()[:, None] * acts + (1 - ab[t]).sqrt()[:, None] * eps
    loss = F.mse_loss(model.denoise(xt, model.time(sinus(t)), obs, zq), eps) + recon + cb + 0.25 * commit
    opt.zero_grad(set_to_none=True); loss.backward(); opt.step()

@torch.inference_mode()
def act(b, steps):
    o = obs[:b]; tx = text[traj[:b]]
    z = model.enc(torch.cat([o, tx], 1))
    cond = model.codebook[((z[:, None] - model.codebook[None]) ** 2).sum(-1).argmin(1)]
    x = torch.randn(b, A)
    ratio = T // steps
    for k in reversed(range(steps)):
        t = k * ratio
        e = model.denoise(x, model.time(sinus(torch.full((b,), t))), o, cond)
        a_t = ab[t]; a_p = ab[t - ratio] if t >= ratio else torch.tensor(1.0)
        x0 = ((x - (1 - a_t).sqrt() * e) / a_t.sqrt()).clamp(-1, 1)
        if steps == T:  # DDPM
            beta = 1 - a_t / a_p
            mean = a_p.sqrt() * beta / (1 - a_t) * x0 + (a_t / a_p).sqrt() * (1 - a_p) / (1 - a_t) * x
            x = mean + (((1 - a_p) / (1 - a_t) * beta).sqrt() * torch.randn_like(x) if t > 0 else 0)
        else:  # DDIM, eta = 0
            x = a_p.sqrt() * x0 + (1 - a_p).sqrt() * e
    return x.argmax(1)

def med(f, reps, inner):
    for _ in range(3): f()
    r = []
    for _ in range(reps):
        t0 = time.perf_counter()
        for _ in range(inner): f()
        r.append((time.perf_counter() - t0) * 1e3 / inner)
    return statistics.median(r)

what = sys.argv[2] if len(sys.argv) > 2 else "all"
out = {"torch": torch.__version__, "threads": int(sys.argv[1])}
if what in ("all", "train"):
    out["train_step_ms"] = med(train_step, 9, 5)
    print(f"torch threads={sys.argv[1]}: train step {out['train_step_ms']:.2f} ms")
if what in ("all", "act"):
    for b in (1, 64):
        for name, steps, inner in (("ddim10", 10, 20 if b == 1 else 3), ("ddpm50", 50, 5 if b == 1 else 2)):
            key = f"{name}_b{b}_ms"
            out[key] = med(lambda: act(b, steps), 9, inner)
            print(f"torch threads={sys.argv[1]}: {name} batch {b}: {out[key]:.2f} ms")
print(json.dumps(out))
