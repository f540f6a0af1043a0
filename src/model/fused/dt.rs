//! The Decision Transformer's training step (forward, cross-entropy and backward) as hand-fused
//! CPU code over flat f32 buffers: the same mathematics and the same dropout masks as
//! [`DecisionTransformer::forward`](crate::model::dt::DecisionTransformer::forward) on candle's
//! autograd (`fused/tests.rs` compares the loss and every gradient), without a tape.
//!
//! Each linear layer is one GEMM forward and two backward (input and weight gradient) over all
//! the tokens of a thread's windows; LayerNorm, softmax, ReLU, dropout and the residual adds are
//! single passes that keep exactly what their backward needs (the normalised rows and their
//! inverse deviations, the attention probabilities, the ReLU outputs). The attention itself runs
//! per window and head over its 2K tokens, causal rows only.
//!
//! Weights and gradients share one flat layout ([`DtLayout`], parameters by their checkpoint
//! names); windows are independent, so a batch's windows are shared out between threads, each
//! with its own gradient buffer ([`dt_part`]), and the buffers are summed.

use super::kernels::{col_sums_into, gemm_into, Mat, Pool};
use crate::model::dt::DtConfig;
use std::ops::Range;

/// Offsets of a linear layer's weight (out, in) and bias (out) in the flat layout.
#[derive(Clone, Copy, Debug)]
pub(super) struct LinAt {
    pub(super) w: usize,
    pub(super) b: usize,
    pub(super) out: usize,
    pub(super) inp: usize,
}

/// Offsets of a LayerNorm's weight and bias.
#[derive(Clone, Copy, Debug)]
pub(super) struct LnAt {
    pub(super) w: usize,
    pub(super) b: usize,
}

#[derive(Clone, Copy, Debug)]
pub(super) struct BlockAt {
    pub(super) ln1: LnAt,
    pub(super) qkv: LinAt,
    pub(super) proj: LinAt,
    pub(super) ln2: LnAt,
    pub(super) fc: LinAt,
    pub(super) out: LinAt,
}

/// Where each weight of a Decision Transformer lies in one flat buffer (the same layout for
/// its gradient), with the checkpoint names (`{prefix}.embed_state.weight`, ...) and shapes.
#[derive(Clone, Debug)]
pub(crate) struct DtLayout {
    pub(crate) cfg: DtConfig,
    pub(crate) state_dim: usize,
    pub(crate) cond_dim: usize,
    pub(crate) action_dim: usize,
    pub(super) es: LinAt,
    pub(super) ec: LinAt,
    pub(super) ea: LinAt,
    pub(super) time: usize,
    pub(super) eln: LnAt,
    pub(super) blocks: Vec<BlockAt>,
    pub(super) lnf: LnAt,
    pub(super) head: LinAt,
    /// (name, offset, shape) of every weight, in layout order.
    pub(crate) entries: Vec<(String, usize, Vec<usize>)>,
    pub(crate) len: usize,
}

struct LayoutBuilder {
    prefix: String,
    entries: Vec<(String, usize, Vec<usize>)>,
    len: usize,
}

impl LayoutBuilder {
    fn put(&mut self, name: String, shape: Vec<usize>) -> usize {
        let at = self.len;
        self.len += shape.iter().product::<usize>();
        self.entries
            .push((format!("{}.{name}", self.prefix), at, shape));
        at
    }
    fn lin(&mut self, name: &str, inp: usize, out: usize) -> LinAt {
        LinAt {
            w: self.put(format!("{name}.weight"), vec![out, inp]),
            b: self.put(format!("{name}.bias"), vec![out]),
            out,
            inp,
        }
    }
    fn ln(&mut self, name: &str, h: usize) -> LnAt {
        LnAt {
            w: self.put(format!("{name}.weight"), vec![h]),
            b: self.put(format!("{name}.bias"), vec![h]),
        }
    }
}

impl DtLayout {
    /// The layout of a DT of `cfg` over states of `state_dim`, conditions of `cond_dim` and
    /// `action_dim` actions, names under `prefix` (the model's `policy.dt`).
    pub(crate) fn new(
        cfg: &DtConfig,
        state_dim: usize,
        cond_dim: usize,
        action_dim: usize,
        prefix: &str,
    ) -> DtLayout {
        let h = cfg.hidden;
        let mut b = LayoutBuilder {
            prefix: prefix.to_string(),
            entries: Vec::new(),
            len: 0,
        };
        let es = b.lin("embed_state", state_dim, h);
        let ec = b.lin("embed_cond", cond_dim, h);
        let ea = b.lin("embed_action", action_dim, h);
        let time = b.put("embed_time.weight".into(), vec![cfg.max_timestep, h]);
        let eln = b.ln("embed_ln", h);
        let blocks = (0..cfg.layers)
            .map(|i| {
                let p = format!("blocks.{i}");
                BlockAt {
                    ln1: b.ln(&format!("{p}.ln1"), h),
                    qkv: b.lin(&format!("{p}.attn.qkv"), h, 3 * h),
                    proj: b.lin(&format!("{p}.attn.proj"), h, h),
                    ln2: b.ln(&format!("{p}.ln2"), h),
                    fc: b.lin(&format!("{p}.mlp.0"), h, 4 * h),
                    out: b.lin(&format!("{p}.mlp.1"), 4 * h, h),
                }
            })
            .collect();
        let lnf = b.ln("ln_f", h);
        let head = b.lin("head", h, action_dim);
        DtLayout {
            cfg: cfg.clone(),
            state_dim,
            cond_dim,
            action_dim,
            es,
            ec,
            ea,
            time,
            eln,
            blocks,
            lnf,
            head,
            entries: b.entries,
            len: b.len,
        }
    }
}

/// The windows a training step reads, row-major: `windows · width` steps.
pub(crate) struct DtWindowsIn<'a> {
    pub(crate) windows: usize,
    pub(crate) width: usize,
    /// (W · T · S)
    pub(crate) states: &'a [f32],
    /// (W · T · C)
    pub(crate) cond: &'a [f32],
    /// (W · T · A) one-hot
    pub(crate) actions: &'a [f32],
    /// W · T episode positions (clamped to the table).
    pub(crate) timesteps: &'a [u32],
    pub(crate) targets: &'a [u32],
    /// 1 for a step, 0 for padding.
    pub(crate) weight: &'a [f32],
}

/// The dropout masks of one step, in the order and shapes the candle forward draws them: the
/// embedding (W, 2T, H), then per block the attention weights (W, heads, 2T, 2T) and the two
/// residual branches (W, 2T, H). Entries are 0 or 1/(1 − p); all ones without dropout.
pub(crate) struct DtMasks {
    pub(crate) embed: Vec<f32>,
    /// Per block: attention, attention branch, MLP branch.
    pub(crate) blocks: Vec<[Vec<f32>; 3]>,
}

impl DtMasks {
    /// Masks for `windows` windows of `width` steps, drawn by `draw(n)` (n entries at a time,
    /// in the candle forward's order), or all ones when `draw` is `None`.
    pub(crate) fn new(
        cfg: &DtConfig,
        windows: usize,
        width: usize,
        mut draw: Option<&mut dyn FnMut(usize) -> Vec<f32>>,
    ) -> DtMasks {
        let n = 2 * width;
        let tok = windows * n * cfg.hidden;
        let att = windows * cfg.heads * n * n;
        let mut get = |len: usize| match draw.as_mut() {
            Some(d) => d(len),
            None => vec![1.0; len],
        };
        let embed = get(tok);
        let blocks = (0..cfg.layers)
            .map(|_| {
                let a = get(att);
                let r1 = get(tok);
                let r2 = get(tok);
                [a, r1, r2]
            })
            .collect();
        DtMasks { embed, blocks }
    }
}

/// What one part of a step returns: `Σ weight · (−log p(target))` over its windows and, when
/// asked for, the gradient of the loss with respect to each of its steps' conditions
/// (its windows' `T · C` rows).
pub(crate) struct DtPartOut {
    pub(crate) nll: f64,
    pub(crate) dcond: Option<Vec<f32>>,
}

pub(super) fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s: f32 = acc.iter().sum();
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

pub(super) fn axpy(y: &mut [f32], a: f32, x: &[f32]) {
    for (v, &u) in y.iter_mut().zip(x) {
        *v += a * u;
    }
}

/// LayerNorm rows of width `h`: `y = x̂ · g + b` with `x̂ = (x − mean) / √(var + 1e-5)`; keeps
/// `x̂` and `1 / √(var + 1e-5)` for the backward.
pub(super) fn ln_forward(
    x: &[f32],
    g: &[f32],
    b: &[f32],
    y: &mut [f32],
    xhat: &mut [f32],
    rstd: &mut [f32],
) {
    let h = g.len();
    for (((xr, yr), xh), rs) in x
        .chunks_exact(h)
        .zip(y.chunks_exact_mut(h))
        .zip(xhat.chunks_exact_mut(h))
        .zip(rstd.iter_mut())
    {
        let mean = xr.iter().sum::<f32>() / h as f32;
        let var = xr.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / h as f32;
        let r = 1.0 / (var + 1e-5).sqrt();
        *rs = r;
        for i in 0..h {
            let v = (xr[i] - mean) * r;
            xh[i] = v;
            yr[i] = v * g[i] + b[i];
        }
    }
}

/// The LayerNorm's backward: `dx += ∂L/∂x` from `dy`, and its weight and bias gradients.
fn ln_backward(
    dy: &[f32],
    xhat: &[f32],
    rstd: &[f32],
    g: &[f32],
    dx: &mut [f32],
    dg: &mut [f32],
    db: &mut [f32],
) {
    let h = g.len();
    let inv = 1.0 / h as f32;
    for (((dyr, xh), dxr), &r) in dy
        .chunks_exact(h)
        .zip(xhat.chunks_exact(h))
        .zip(dx.chunks_exact_mut(h))
        .zip(rstd)
    {
        let (mut m1, mut m2) = (0f32, 0f32);
        for i in 0..h {
            let d = dyr[i] * g[i];
            m1 += d;
            m2 += d * xh[i];
            dg[i] += dyr[i] * xh[i];
            db[i] += dyr[i];
        }
        m1 *= inv;
        m2 *= inv;
        for i in 0..h {
            dxr[i] += r * (dyr[i] * g[i] - m1 - xh[i] * m2);
        }
    }
}

/// `y = x Wᵀ + b` for the layer at `l` of the flat weights `p`, `x` (m, in).
pub(super) fn lin_fwd(p: &[f32], l: LinAt, x: &[f32], m: usize, y: &mut [f32], accumulate: bool) {
    gemm_into(
        y,
        Mat::new(x, m, l.inp),
        Mat::new(&p[l.w..l.w + l.out * l.inp], l.out, l.inp).t(),
        accumulate,
    );
}

pub(super) fn add_rows(y: &mut [f32], b: &[f32]) {
    for row in y.chunks_exact_mut(b.len()) {
        for (v, &bb) in row.iter_mut().zip(b) {
            *v += bb;
        }
    }
}

/// `dW += dyᵀ x`, `db += Σ dy` into the flat gradient `g`.
fn lin_bwd_params(g: &mut [f32], l: LinAt, dy: &[f32], x: &[f32], m: usize) {
    gemm_into(
        &mut g[l.w..l.w + l.out * l.inp],
        Mat::new(dy, m, l.out).t(),
        Mat::new(x, m, l.inp),
        true,
    );
    col_sums_into(&mut g[l.b..l.b + l.out], dy, l.out);
}

/// `dx = dy W` (overwrites `dx`).
fn lin_bwd_input(p: &[f32], l: LinAt, dy: &[f32], m: usize, dx: &mut [f32]) {
    gemm_into(
        dx,
        Mat::new(dy, m, l.out),
        Mat::new(&p[l.w..l.w + l.out * l.inp], l.out, l.inp),
        false,
    );
}

/// Causal attention over each window's `n` tokens (`qkv` rows of 3H: queries, keys, values,
/// head-major), without dropout on the output unless `keep` is given: at the query tokens
/// `queries` (one per window) or, with `None`, at every token. Writes one row of `h` per query
/// into `y` (window-major). `keep` = (probabilities out, dropout mask), both (windows, heads, n,
/// n) and only with every token queried: the probabilities before dropout are stored (zeros
/// above the diagonal) and the output uses them times the mask.
#[allow(clippy::too_many_arguments)]
pub(super) fn attend(
    qkv: &[f32],
    windows: usize,
    n: usize,
    h: usize,
    heads: usize,
    queries: Option<&[usize]>,
    y: &mut [f32],
    mut keep: Option<(&mut [f32], &[f32])>,
) {
    let hd = h / heads;
    let scale = 1.0 / (hd as f32).sqrt();
    let mut row = vec![0f32; n];
    let per = if queries.is_some() { 1 } else { n };
    debug_assert!(keep.is_none() || queries.is_none());
    y.fill(0.0);
    for w in 0..windows {
        for qi in 0..per {
            let i = queries.map_or(qi, |q| q[w]);
            let out = (w * per + qi) * h;
            for hh in 0..heads {
                let qo = (w * n + i) * 3 * h + hh * hd;
                let q = &qkv[qo..qo + hd];
                let mut mx = f32::NEG_INFINITY;
                for (j, rv) in row.iter_mut().enumerate().take(i + 1) {
                    let kj = (w * n + j) * 3 * h + h + hh * hd;
                    *rv = dot(q, &qkv[kj..kj + hd]) * scale;
                    mx = mx.max(*rv);
                }
                let mut sum = 0f32;
                for rv in row.iter_mut().take(i + 1) {
                    *rv = (*rv - mx).exp();
                    sum += *rv;
                }
                let at = ((w * heads + hh) * n + i) * n;
                let yv = &mut y[out + hh * hd..out + (hh + 1) * hd];
                for (j, &e) in row.iter().enumerate().take(i + 1) {
                    let pij = e / sum;
                    let mult = match keep.as_mut() {
                        Some((probs, mask)) => {
                            probs[at + j] = pij;
                            pij * mask[at + j]
                        }
                        None => pij,
                    };
                    let vj = (w * n + j) * 3 * h + 2 * h + hh * hd;
                    axpy(yv, mult, &qkv[vj..vj + hd]);
                }
                if let Some((probs, _)) = keep.as_mut() {
                    probs[at + i + 1..at + n].fill(0.0);
                }
            }
        }
    }
}

/// The MLP branch of a block over `m` rows of `x`: LN2's output `u` with its normalised rows
/// `xh` and inverse deviations `rs`, the ReLU hidden layer `hid` (m, 4H) and the branch's output
/// `out` (before dropout and the residual add). Buffers from `ws`.
pub(super) struct MlpBranch {
    pub(super) u: Vec<f32>,
    pub(super) xh: Vec<f32>,
    pub(super) rs: Vec<f32>,
    pub(super) hid: Vec<f32>,
    pub(super) out: Vec<f32>,
}

pub(super) fn mlp_branch(
    p: &[f32],
    b: &BlockAt,
    x: &[f32],
    m: usize,
    h: usize,
    ws: &mut Pool,
) -> MlpBranch {
    let (mut u, mut xh, mut rs) = (ws.get(m * h), ws.get(m * h), ws.get(m));
    ln_forward(
        x,
        &p[b.ln2.w..b.ln2.w + h],
        &p[b.ln2.b..b.ln2.b + h],
        &mut u,
        &mut xh,
        &mut rs,
    );
    let mut hid = ws.get(m * 4 * h);
    lin_fwd(p, b.fc, &u, m, &mut hid, false);
    let bfc = &p[b.fc.b..b.fc.b + 4 * h];
    for row in hid.chunks_exact_mut(4 * h) {
        for (v, &bb) in row.iter_mut().zip(bfc) {
            *v = (*v + bb).max(0.0);
        }
    }
    let mut out = ws.get(m * h);
    lin_fwd(p, b.out, &hid, m, &mut out, false);
    add_rows(&mut out, &p[b.out.b..b.out.b + h]);
    MlpBranch {
        u,
        xh,
        rs,
        hid,
        out,
    }
}

/// The tokens of `steps` steps before the embedding LayerNorm, interleaved state, action
/// (`2 · steps` rows of H): `W_s s + b_s + W_c c + b_c + E[t]` and `W_a a + b_a + E[t]`, with
/// `ts` the steps' rows of the timestep table.
pub(super) fn embed_tokens(
    lay: &DtLayout,
    p: &[f32],
    states: &[f32],
    cond: &[f32],
    actions: &[f32],
    ts: &[usize],
    ws: &mut Pool,
) -> Vec<f32> {
    let h = lay.cfg.hidden;
    let steps = ts.len();
    let mut s_tok = ws.get(steps * h);
    lin_fwd(p, lay.es, states, steps, &mut s_tok, false);
    lin_fwd(p, lay.ec, cond, steps, &mut s_tok, true);
    let mut a_tok = ws.get(steps * h);
    lin_fwd(p, lay.ea, actions, steps, &mut a_tok, false);
    let mut x0 = ws.get(2 * steps * h);
    let (bs, bc, ba) = (
        &p[lay.es.b..lay.es.b + h],
        &p[lay.ec.b..lay.ec.b + h],
        &p[lay.ea.b..lay.ea.b + h],
    );
    for (i, &step) in ts.iter().enumerate() {
        let e = &p[lay.time + step * h..lay.time + (step + 1) * h];
        let (so, ao) = (2 * i * h, (2 * i + 1) * h);
        for j in 0..h {
            x0[so + j] = s_tok[i * h + j] + bs[j] + bc[j] + e[j];
            x0[ao + j] = a_tok[i * h + j] + ba[j] + e[j];
        }
    }
    ws.put(s_tok);
    ws.put(a_tok);
    x0
}

/// One block's activations kept for its backward.
struct BlockAct {
    xh1: Vec<f32>,
    rs1: Vec<f32>,
    u1: Vec<f32>,
    qkv: Vec<f32>,
    /// Attention probabilities before dropout (windows, heads, N, N).
    p: Vec<f32>,
    y: Vec<f32>,
    xh2: Vec<f32>,
    rs2: Vec<f32>,
    u2: Vec<f32>,
    /// ReLU outputs of the MLP's hidden layer (R, 4H).
    m: Vec<f32>,
}

/// Forward, cross-entropy and backward of the windows `range` of `x`: adds their gradient,
/// scaled by `scale` (the loss weight over the whole batch's step count), into `grads` (the
/// [`DtLayout`]'s flat layout) and returns their summed negative log-likelihood and, with
/// `need_dcond`, the condition gradient of their steps. `p` holds the weights.
#[allow(clippy::too_many_arguments)]
pub(super) fn dt_part(
    lay: &DtLayout,
    p: &[f32],
    x: &DtWindowsIn,
    masks: &DtMasks,
    range: Range<usize>,
    scale: f32,
    need_dcond: bool,
    ws: &mut Pool,
    grads: &mut [f32],
) -> DtPartOut {
    let cfg = &lay.cfg;
    let (h, nh) = (cfg.hidden, cfg.heads);
    let hd = h / nh;
    let (s_dim, c_dim, a_dim) = (lay.state_dim, lay.cond_dim, lay.action_dim);
    let t = x.width;
    let n = 2 * t;
    let wc = range.len();
    let (w0, w1) = (range.start, range.end);
    let rt = wc * t; // steps
    let r = wc * n; // tokens
    let last = cfg.max_timestep - 1;
    let ts: Vec<usize> = x.timesteps[w0 * t..w1 * t]
        .iter()
        .map(|&v| (v as usize).min(last))
        .collect();
    let states = &x.states[w0 * t * s_dim..w1 * t * s_dim];
    let cond = &x.cond[w0 * t * c_dim..w1 * t * c_dim];
    let actions = &x.actions[w0 * t * a_dim..w1 * t * a_dim];
    let tr = w0 * n * h..w1 * n * h;
    let ar = w0 * nh * n * n..w1 * nh * n * n;

    // ---- embeddings
    let x0 = embed_tokens(lay, p, states, cond, actions, &ts, ws);
    let mut xs = ws.get(r * h); // the residual stream
    let mut xh0 = ws.get(r * h);
    let mut rs0 = ws.get(r);
    ln_forward(
        &x0,
        &p[lay.eln.w..lay.eln.w + h],
        &p[lay.eln.b..lay.eln.b + h],
        &mut xs,
        &mut xh0,
        &mut rs0,
    );
    ws.put(x0);
    for (v, &m) in xs.iter_mut().zip(&masks.embed[tr.clone()]) {
        *v *= m;
    }

    // ---- blocks
    let att_scale = 1.0 / (hd as f32).sqrt();
    let mut acts: Vec<BlockAct> = Vec::with_capacity(lay.blocks.len());
    let mut tmp = ws.get(r * h);
    for (bi, b) in lay.blocks.iter().enumerate() {
        let [am, m1, m2] = &masks.blocks[bi];
        let (am, m1, m2) = (&am[ar.clone()], &m1[tr.clone()], &m2[tr.clone()]);
        let mut xh1 = ws.get(r * h);
        let mut rs1 = ws.get(r);
        let mut u1 = ws.get(r * h);
        ln_forward(
            &xs,
            &p[b.ln1.w..b.ln1.w + h],
            &p[b.ln1.b..b.ln1.b + h],
            &mut u1,
            &mut xh1,
            &mut rs1,
        );
        let mut qkv = ws.get(r * 3 * h);
        lin_fwd(p, b.qkv, &u1, r, &mut qkv, false);
        add_rows(&mut qkv, &p[b.qkv.b..b.qkv.b + 3 * h]);
        let mut pr = ws.get(wc * nh * n * n);
        let mut y = ws.get(r * h);
        attend(&qkv, wc, n, h, nh, None, &mut y, Some((&mut pr, am)));
        // x += proj(y) ⊙ mask
        lin_fwd(p, b.proj, &y, r, &mut tmp, false);
        add_rows(&mut tmp, &p[b.proj.b..b.proj.b + h]);
        for ((v, &a), &m) in xs.iter_mut().zip(&tmp).zip(m1) {
            *v += a * m;
        }
        let mb = mlp_branch(p, b, &xs, r, h, ws);
        for ((v, &a), &m) in xs.iter_mut().zip(&mb.out).zip(m2) {
            *v += a * m;
        }
        ws.put(mb.out);
        let (xh2, rs2, u2, mm) = (mb.xh, mb.rs, mb.u, mb.hid);
        acts.push(BlockAct {
            xh1,
            rs1,
            u1,
            qkv,
            p: pr,
            y,
            xh2,
            rs2,
            u2,
            m: mm,
        });
    }

    // ---- final LayerNorm, head at the state tokens, cross-entropy
    let mut f = ws.get(r * h);
    let mut xhf = ws.get(r * h);
    let mut rsf = ws.get(r);
    ln_forward(
        &xs,
        &p[lay.lnf.w..lay.lnf.w + h],
        &p[lay.lnf.b..lay.lnf.b + h],
        &mut f,
        &mut xhf,
        &mut rsf,
    );
    let mut fs = ws.get(rt * h);
    for i in 0..rt {
        fs[i * h..(i + 1) * h].copy_from_slice(&f[2 * i * h..(2 * i + 1) * h]);
    }
    ws.put(f);
    let mut logits = ws.get(rt * a_dim);
    lin_fwd(p, lay.head, &fs, rt, &mut logits, false);
    add_rows(&mut logits, &p[lay.head.b..lay.head.b + a_dim]);
    let mut nll = 0f64;
    let targets = &x.targets[w0 * t..w1 * t];
    let weight = &x.weight[w0 * t..w1 * t];
    for (i, lr) in logits.chunks_exact_mut(a_dim).enumerate() {
        let wt = weight[i];
        let mx = lr.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
        let mut sum = 0f32;
        for v in lr.iter() {
            sum += (v - mx).exp();
        }
        let lse = mx + sum.ln();
        let k = targets[i] as usize;
        if wt != 0.0 {
            nll += (wt * (lse - lr[k])) as f64;
        }
        // the gradient of scale · wt · (−log p_k) with respect to the logits
        let g = scale * wt;
        for (j, v) in lr.iter_mut().enumerate() {
            let pj = (*v - lse).exp();
            *v = g * (pj - if j == k { 1.0 } else { 0.0 });
        }
    }
    let dlogits = logits;

    // ---- backward: head and final LayerNorm
    lin_bwd_params(grads, lay.head, &dlogits, &fs, rt);
    let mut dfs = ws.get(rt * h);
    lin_bwd_input(p, lay.head, &dlogits, rt, &mut dfs);
    ws.put(dlogits);
    ws.put(fs);
    let mut df = ws.zeroed(r * h);
    for i in 0..rt {
        df[2 * i * h..(2 * i + 1) * h].copy_from_slice(&dfs[i * h..(i + 1) * h]);
    }
    ws.put(dfs);
    let mut dx = ws.zeroed(r * h);
    {
        let (gw, gb) = split_two(grads, lay.lnf.w, lay.lnf.b, h);
        ln_backward(
            &df,
            &xhf,
            &rsf,
            &p[lay.lnf.w..lay.lnf.w + h],
            &mut dx,
            gw,
            gb,
        );
    }
    ws.put(df);
    ws.put(xhf);
    ws.put(rsf);

    // ---- blocks, last first
    let mut dtmp = ws.get(r * h);
    let mut dm = ws.get(r * 4 * h);
    let mut dqkv = ws.get(r * 3 * h);
    let mut drow = vec![0f32; n];
    for (bi, b) in lay.blocks.iter().enumerate().rev() {
        let act = acts.pop().expect("one activation set per block");
        let [am, m1, m2] = &masks.blocks[bi];
        let (am, m1, m2) = (&am[ar.clone()], &m1[tr.clone()], &m2[tr.clone()]);
        // MLP branch: x2 = x1 + out(relu(fc(LN2(x1)))) ⊙ m2
        for ((d, &g), &m) in dtmp.iter_mut().zip(&dx).zip(m2) {
            *d = g * m;
        }
        lin_bwd_params(grads, b.out, &dtmp, &act.m, r);
        lin_bwd_input(p, b.out, &dtmp, r, &mut dm);
        for (d, &v) in dm.iter_mut().zip(&act.m) {
            if v <= 0.0 {
                *d = 0.0;
            }
        }
        lin_bwd_params(grads, b.fc, &dm, &act.u2, r);
        lin_bwd_input(p, b.fc, &dm, r, &mut dtmp);
        {
            let (gw, gb) = split_two(grads, b.ln2.w, b.ln2.b, h);
            ln_backward(
                &dtmp,
                &act.xh2,
                &act.rs2,
                &p[b.ln2.w..b.ln2.w + h],
                &mut dx,
                gw,
                gb,
            );
        }
        // attention branch: x1 = x + proj(attn(LN1(x))) ⊙ m1
        for ((d, &g), &m) in dtmp.iter_mut().zip(&dx).zip(m1) {
            *d = g * m;
        }
        lin_bwd_params(grads, b.proj, &dtmp, &act.y, r);
        let mut dy = ws.get(r * h);
        lin_bwd_input(p, b.proj, &dtmp, r, &mut dy);
        dqkv.fill(0.0);
        let qkv = &act.qkv;
        for w in 0..wc {
            for hh in 0..nh {
                let pb = (w * nh + hh) * n * n;
                for i in 0..n {
                    let yi = (w * n + i) * h + hh * hd;
                    let dyi = &dy[yi..yi + hd];
                    let prow = &act.p[pb + i * n..pb + (i + 1) * n];
                    let mrow = &am[pb + i * n..pb + (i + 1) * n];
                    let mut sum = 0f32;
                    for j in 0..=i {
                        let vj = (w * n + j) * 3 * h + 2 * h + hh * hd;
                        let dp = dot(dyi, &qkv[vj..vj + hd]) * mrow[j];
                        drow[j] = dp;
                        sum += prow[j] * dp;
                    }
                    let qi = (w * n + i) * 3 * h + hh * hd;
                    for j in 0..=i {
                        let ds = prow[j] * (drow[j] - sum) * att_scale;
                        let kj = (w * n + j) * 3 * h + h + hh * hd;
                        let vj = kj + h;
                        // dq_i += ds k_j; dk_j += ds q_i; dv_j += p_ij m_ij dy_i
                        for l in 0..hd {
                            dqkv[qi + l] += ds * qkv[kj + l];
                        }
                        for l in 0..hd {
                            dqkv[kj + l] += ds * qkv[qi + l];
                        }
                        axpy(&mut dqkv[vj..vj + hd], prow[j] * mrow[j], dyi);
                    }
                }
            }
        }
        ws.put(dy);
        lin_bwd_params(grads, b.qkv, &dqkv, &act.u1, r);
        lin_bwd_input(p, b.qkv, &dqkv, r, &mut dtmp);
        {
            let (gw, gb) = split_two(grads, b.ln1.w, b.ln1.b, h);
            ln_backward(
                &dtmp,
                &act.xh1,
                &act.rs1,
                &p[b.ln1.w..b.ln1.w + h],
                &mut dx,
                gw,
                gb,
            );
        }
        for v in [
            act.xh1, act.rs1, act.u1, act.qkv, act.p, act.y, act.xh2, act.rs2, act.u2, act.m,
        ] {
            ws.put(v);
        }
    }
    ws.put(dm);
    ws.put(dqkv);
    ws.put(tmp);

    // ---- embeddings
    for (d, &m) in dx.iter_mut().zip(&masks.embed[tr]) {
        *d *= m;
    }
    let mut dx0 = ws.zeroed(r * h);
    {
        let (gw, gb) = split_two(grads, lay.eln.w, lay.eln.b, h);
        ln_backward(
            &dx,
            &xh0,
            &rs0,
            &p[lay.eln.w..lay.eln.w + h],
            &mut dx0,
            gw,
            gb,
        );
    }
    ws.put(dx);
    ws.put(xh0);
    ws.put(rs0);
    ws.put(xs);
    let mut dsb = dtmp; // the (R, H) buffer reused for the state tokens' rows
    let mut da = ws.get(rt * h);
    for i in 0..rt {
        dsb[i * h..(i + 1) * h].copy_from_slice(&dx0[2 * i * h..(2 * i + 1) * h]);
        da[i * h..(i + 1) * h].copy_from_slice(&dx0[(2 * i + 1) * h..(2 * i + 2) * h]);
    }
    ws.put(dx0);
    let ds = &dsb[..rt * h];
    for (i, &step) in ts.iter().enumerate() {
        let g = &mut grads[lay.time + step * h..lay.time + (step + 1) * h];
        for j in 0..h {
            g[j] += ds[i * h + j] + da[i * h + j];
        }
    }
    lin_bwd_params(grads, lay.es, ds, states, rt);
    lin_bwd_params(grads, lay.ec, ds, cond, rt);
    lin_bwd_params(grads, lay.ea, &da, actions, rt);
    ws.put(da);
    let dcond = need_dcond.then(|| {
        let mut dc = vec![0f32; rt * c_dim];
        lin_bwd_input(p, lay.ec, ds, rt, &mut dc);
        dc
    });
    ws.put(dsb);
    DtPartOut { nll, dcond }
}

/// Two disjoint `h`-long gradient slices at offsets `a < b` (a LayerNorm's weight and bias).
fn split_two(g: &mut [f32], a: usize, b: usize, h: usize) -> (&mut [f32], &mut [f32]) {
    debug_assert!(a + h <= b);
    let (lo, hi) = g.split_at_mut(b);
    (&mut lo[a..a + h], &mut hi[..h])
}

/// The weights of `named` (checkpoint name → tensor) flattened in `lay`'s order, each checked
/// against the layout's shape.
pub(crate) fn flat_weights(
    lay: &DtLayout,
    named: &std::collections::HashMap<String, candle_core::Tensor>,
) -> crate::model::error::Result<Vec<f32>> {
    use crate::model::error::ModelError;
    let mut w = Vec::with_capacity(lay.len);
    for (name, _, shape) in &lay.entries {
        let t = named
            .get(name)
            .ok_or_else(|| ModelError::config("weights", format!("fused DT: no tensor {name}")))?;
        if t.dims() != shape.as_slice() {
            return Err(ModelError::config(
                "weights",
                format!(
                    "fused DT: tensor {name} has shape {:?}, expected {shape:?}",
                    t.dims()
                ),
            ));
        }
        w.extend(t.flatten_all()?.to_vec1::<f32>()?);
    }
    Ok(w)
}
