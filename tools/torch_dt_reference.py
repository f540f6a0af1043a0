# PyTorch version of the Decision-Transformer workload (lcsd::bench::dt::workload in Rust: lang-dt
# with LISA's sizes), for timing against `lcsd bench train --workload dt` on the same machine. Not
# used by the project or its tests (which need no Python); it is the other half of the DT speed
# comparison in the README.
#
#   python tools/torch_dt_reference.py THREADS [all|train|act] [eager|sdpa]
#
# Needs torch (tested with 2.15). Prints one line per figure (median and the spread of the timed
# runs) and a final JSON line with the medians and runs (ms). Same model as the Rust workload
# (src/model/dt.rs): states 151, condition 384 (the instruction embedding scaled by sqrt(384)),
# 7 actions; two tokens per step, s_t = W_s s + W_c c + E[t] and a_t = W_a a + E[t] (E a learned
# table of 1024 timesteps), LayerNorm, dropout 0.1, one pre-LN block (causal 4-head attention with
# dropout on the weights, MLP 128-512-128 with ReLU, dropout on both residual branches), final
# LayerNorm, action head at the state tokens; loss 5 x the cross-entropy of the taken actions
# (gamma 5), AdamW lr 1e-4, weight decay 1e-4, betas 0.9/0.999, eps 1e-8 (fused). Attention is
# `eager` (matmul, mask, softmax, dropout: as GPT-2 in the Decision-Transformer code) or `sdpa`
# (F.scaled_dot_product_attention). Training batches are the trainer's: whole trajectories, each
# cut into K = 10-step windows from its start, right-padded to a common width (Batch::dt_windows):
# 256 transitions in trajectories of 64 steps, 640 and 5120 transitions in trajectories of 40
# (64 and 512 windows; LISA trains on 512 windows). An action is one forward pass at batch 1 or 64
# over a full context (the last 9 steps and the current state), taking the most likely action and
# rolling the context, as the evaluator does.
import json, math, sys, time, statistics
import torch, torch.nn as nn, torch.nn.functional as F

THREADS = int(sys.argv[1])
WHAT = sys.argv[2] if len(sys.argv) > 2 else "all"
ATTN = sys.argv[3] if len(sys.argv) > 3 else "eager"
assert WHAT in ("all", "train", "act") and ATTN in ("eager", "sdpa"), "usage: THREADS [all|train|act] [eager|sdpa]"
torch.set_num_threads(THREADS)
torch.manual_seed(0)
S, C, A, H, K, NH, P, MAXT, GAMMA = 151, 384, 7, 128, 10, 4, 0.1, 1024, 5.0


class Block(nn.Module):
    def __init__(self):
        super().__init__()
        self.ln1, self.ln2 = nn.LayerNorm(H), nn.LayerNorm(H)
        self.qkv, self.proj = nn.Linear(H, 3 * H), nn.Linear(H, H)
        self.fc, self.out = nn.Linear(H, 4 * H), nn.Linear(4 * H, H)

    def attn(self, x, mask):
        w, n, _ = x.shape
        q, k, v = self.qkv(x).view(w, n, 3, NH, H // NH).permute(2, 0, 3, 1, 4)
        p = P if self.training else 0.0
        if ATTN == "sdpa":
            y = F.scaled_dot_product_attention(q, k, v, dropout_p=p, is_causal=True)
        else:
            s = (q @ k.transpose(-1, -2)) / math.sqrt(H // NH) + mask
            y = F.dropout(s.softmax(-1), p, self.training) @ v
        return self.proj(y.transpose(1, 2).reshape(w, n, H))

    def forward(self, x, mask):
        x = x + F.dropout(self.attn(self.ln1(x), mask), P, self.training)
        return x + F.dropout(self.out(F.relu(self.fc(self.ln2(x)))), P, self.training)


class DT(nn.Module):
    def __init__(self):
        super().__init__()
        self.embed_state, self.embed_cond, self.embed_action = nn.Linear(S, H), nn.Linear(C, H), nn.Linear(A, H)
        self.embed_time = nn.Embedding(MAXT, H)
        nn.init.normal_(self.embed_time.weight, 0.0, 0.02)
        self.embed_ln, self.ln_f = nn.LayerNorm(H), nn.LayerNorm(H)
        self.blocks = nn.ModuleList([Block()])
        self.head = nn.Linear(H, A)

    def forward(self, states, cond, actions, ts):
        w, t, _ = states.shape
        e = self.embed_time(ts.clamp(max=MAXT - 1))
        s_tok = self.embed_state(states) + self.embed_cond(cond) + e
        a_tok = self.embed_action(actions) + e
        x = torch.stack([s_tok, a_tok], 2).reshape(w, 2 * t, H)
        x = F.dropout(self.embed_ln(x), P, self.training)
        mask = torch.full((2 * t, 2 * t), -1e9).triu(1)
        for b in self.blocks:
            x = b(x, mask)
        return self.head(self.ln_f(x).view(w, t, 2, H)[:, :, 0])


def rust_param_count():  # DtConfig::param_count(151, 384, 7), as src/model/dt.rs counts it
    lin = lambda i, o: i * o + o
    embed = lin(S, H) + lin(C, H) + lin(A, H) + MAXT * H + 2 * H
    block = 2 * H + lin(H, 3 * H) + lin(H, H) + 2 * H + lin(H, 4 * H) + lin(4 * H, H)
    return embed + block + 2 * H + lin(H, A)


model = DT()
params = sum(p.numel() for p in model.parameters())
opt = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=1e-4, betas=(0.9, 0.999), eps=1e-8, fused=True)
scale = math.sqrt(C)


def make_batch(transitions, traj_len):
    """A synthetic batch (Batch::synthetic) and its K-step windows (Batch::dt_windows)."""
    offsets = list(range(0, transitions, traj_len)) + [transitions]
    obs = torch.randint(0, 11, (transitions, S)).float()
    text = torch.randn(len(offsets) - 1, C) * 0.05
    act = torch.randint(0, A, (transitions,))
    width = min(K, max(b - a for a, b in zip(offsets, offsets[1:])))
    index, weight, steps, traj = [], [], [], []
    for n, (a, b) in enumerate(zip(offsets, offsets[1:])):
        for start in range(a, b, width):
            for i in range(start, start + width):
                index.append(i if i < b else transitions)
                weight.append(1.0 if i < b else 0.0)
                steps.append(i - a if i < b else 0)
    for n, (a, b) in enumerate(zip(offsets, offsets[1:])):
        traj += [n] * (b - a)
    return dict(obs=obs, text=text, act=act, traj=torch.tensor(traj), index=torch.tensor(index),
                weight=torch.tensor(weight), ts=torch.tensor(steps), width=width, windows=len(index) // width)


def train_step(bt):
    model.train()
    w, t = bt["windows"], bt["width"]
    cond = bt["text"][bt["traj"]] * scale  # (B, C): each step's condition
    pad = lambda x: torch.cat([x, x.new_zeros(1, x.shape[1])])[bt["index"]].view(w, t, -1)
    onehot = F.one_hot(bt["act"], A).float()
    logits = model(pad(bt["obs"]), pad(cond), pad(onehot), bt["ts"].view(w, t))
    target = torch.cat([bt["act"], bt["act"].new_zeros(1)])[bt["index"]]
    ce = (F.cross_entropy(logits.reshape(w * t, A), target, reduction="none") * bt["weight"]).sum() / bt["weight"].sum()
    loss = GAMMA * ce
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()


class Context:
    """The evaluator's rolling window: the last K - 1 steps of each of b episodes."""

    def __init__(self, b):
        self.obs = torch.randint(0, 11, (b, S)).float() / 10
        self.cond = torch.randn(b, C) * 0.05 * scale
        self.s = torch.zeros(b, 0, S); self.c = torch.zeros(b, 0, C); self.a = torch.zeros(b, 0, A)
        self.t = torch.zeros(b, 0, dtype=torch.long); self.step = 0

    @torch.inference_mode()
    def act(self):
        model.eval()
        b = self.obs.shape[0]
        s = torch.cat([self.s, self.obs[:, None]], 1); c = torch.cat([self.c, self.cond[:, None]], 1)
        a = torch.cat([self.a, torch.zeros(b, 1, A)], 1)
        t = torch.cat([self.t, torch.full((b, 1), self.step)], 1)
        best = model(s, c, a, t)[:, -1].argmax(-1)
        a[:, -1] = F.one_hot(best, A).float()
        self.s, self.c, self.a, self.t = s[:, -(K - 1):], c[:, -(K - 1):], a[:, -(K - 1):], t[:, -(K - 1):]
        self.step += 1
        return best


def timed(f, reps, inner):
    for _ in range(2): f()
    r = []
    for _ in range(reps):
        t0 = time.perf_counter()
        for _ in range(inner): f()
        r.append((time.perf_counter() - t0) * 1e3 / inner)
    return r


def show(key, runs):
    out[key + "_ms"] = statistics.median(runs)
    out[key + "_runs_ms"] = [round(x, 4) for x in runs]
    print(f"torch threads={THREADS} {ATTN}: {key} {statistics.median(runs):.3f} ms (runs {min(runs):.3f}-{max(runs):.3f})")


out = {"torch": torch.__version__, "threads": THREADS, "attention": ATTN, "params": params, "rust_param_count": rust_param_count()}
print(f"parameters: torch {params}, DtConfig::param_count {rust_param_count()}")
assert params == rust_param_count(), "the PyTorch model is not the Rust model"
if WHAT in ("all", "train"):
    for transitions, traj_len in ((256, 64), (640, 40), (5120, 40)):
        bt = make_batch(transitions, traj_len)
        out[f"train_{transitions}x{traj_len}_windows"] = bt["windows"]
        show(f"train_{transitions}x{traj_len}", timed(lambda: train_step(bt), 5, 3 if transitions <= 1024 else 1))
if WHAT in ("all", "act"):
    for b in (1, 64):
        ctx = Context(b)
        for _ in range(K - 1): ctx.act()
        show(f"act_b{b}", timed(ctx.act, 5, 20 if b == 1 else 3))
print(json.dumps(out))
