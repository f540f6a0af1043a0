//! The Decision Transformer's inference on the fused path ([`FusedDt`]): the forward of
//! [`dt`](super::dt)'s kernels without dropout and without the saved activations, the last block
//! run at the read tokens only, the batch's rows shared out between threads. The same logits as
//! the candle forward (`fused/tests.rs`).

use super::dt::{
    add_rows, attend, embed_tokens, flat_weights, lin_fwd, ln_forward, mlp_branch, BlockAt,
    DtLayout, DtWindowsIn,
};
use super::kernels::Pool;
use super::threads::{default_threads, make_pool};
use std::ops::Range;

/// `x += out(relu(fc(LN2(x))))` for the `m` rows of `x`, without dropout.
fn mlp_residual(p: &[f32], b: &BlockAt, x: &mut [f32], m: usize, h: usize, ws: &mut Pool) {
    let mb = mlp_branch(p, b, x, m, h, ws);
    for (v, &a) in x.iter_mut().zip(&mb.out) {
        *v += a;
    }
    for v in [mb.u, mb.xh, mb.rs, mb.hid, mb.out] {
        ws.put(v);
    }
}

/// The action logits of each window of `x` at the state token of its step `read[w]`, at
/// inference (no dropout): the same values as the candle forward there. The last block runs
/// at the read tokens only (their keys and values come from every token before them).
fn dt_logits(
    lay: &DtLayout,
    p: &[f32],
    x: &DtWindowsIn,
    read: &[usize],
    ws: &mut Pool,
) -> Vec<f32> {
    let cfg = &lay.cfg;
    let (h, nh) = (cfg.hidden, cfg.heads);
    let a_dim = lay.action_dim;
    let (wn, t) = (x.windows, x.width);
    let n = 2 * t;
    let r = wn * n;
    let last = cfg.max_timestep - 1;
    let ts: Vec<usize> = x
        .timesteps
        .iter()
        .map(|&v| (v as usize).min(last))
        .collect();
    let mut x0 = embed_tokens(lay, p, x.states, x.cond, x.actions, &ts, ws);
    let (mut xs, mut xh, mut rs) = (ws.get(r * h), ws.get(r * h), ws.get(r));
    ln_forward(
        &x0,
        &p[lay.eln.w..lay.eln.w + h],
        &p[lay.eln.b..lay.eln.b + h],
        &mut xs,
        &mut xh,
        &mut rs,
    );
    let tokens: Vec<usize> = read.iter().map(|&s| 2 * s).collect();
    let gather = |src: &[f32], dst: &mut Vec<f32>| {
        dst.clear();
        for (w, &tk) in tokens.iter().enumerate() {
            let at = (w * n + tk) * h;
            dst.extend_from_slice(&src[at..at + h]);
        }
    };
    let mut xr = ws.get(wn * h); // the read tokens' residual stream
    let nb = lay.blocks.len();
    if nb == 0 {
        gather(&xs, &mut xr);
    }
    let mut qkv = ws.get(r * 3 * h);
    let mut y = ws.get(r * h);
    let mut tmp = ws.get(r * h);
    for (bi, b) in lay.blocks.iter().enumerate() {
        ln_forward(
            &xs,
            &p[b.ln1.w..b.ln1.w + h],
            &p[b.ln1.b..b.ln1.b + h],
            &mut x0,
            &mut xh,
            &mut rs,
        );
        lin_fwd(p, b.qkv, &x0, r, &mut qkv, false);
        add_rows(&mut qkv, &p[b.qkv.b..b.qkv.b + 3 * h]);
        let lastb = bi + 1 == nb;
        let (m, q) = if lastb {
            (wn, Some(tokens.as_slice()))
        } else {
            (r, None)
        };
        attend(&qkv, wn, n, h, nh, q, &mut y[..m * h], None);
        lin_fwd(p, b.proj, &y[..m * h], m, &mut tmp[..m * h], false);
        add_rows(&mut tmp[..m * h], &p[b.proj.b..b.proj.b + h]);
        if lastb {
            gather(&xs, &mut xr);
            for (v, &a) in xr.iter_mut().zip(&tmp[..m * h]) {
                *v += a;
            }
            mlp_residual(p, b, &mut xr, wn, h, ws);
        } else {
            for (v, &a) in xs.iter_mut().zip(&tmp) {
                *v += a;
            }
            mlp_residual(p, b, &mut xs, r, h, ws);
        }
    }
    let mut f = ws.get(wn * h);
    ln_forward(
        &xr,
        &p[lay.lnf.w..lay.lnf.w + h],
        &p[lay.lnf.b..lay.lnf.b + h],
        &mut f,
        &mut xh[..wn * h],
        &mut rs[..wn],
    );
    let mut logits = vec![0f32; wn * a_dim];
    lin_fwd(p, lay.head, &f, wn, &mut logits, false);
    add_rows(&mut logits, &p[lay.head.b..lay.head.b + a_dim]);
    for v in [x0, xs, xh, rs, xr, qkv, y, tmp, f] {
        ws.put(v);
    }
    logits
}

thread_local! {
    /// Scratch buffers of the inference kernels, one free list per thread, kept across calls.
    static INFER_POOL: std::cell::RefCell<Pool> = std::cell::RefCell::new(Pool::default());
}

/// The Decision Transformer's inference kernels ([`dt_logits`]) on an owned copy of its
/// weights; on a thread pool the windows (the batch's rows) are shared out between threads.
#[derive(Clone)]
pub struct FusedDt {
    lay: DtLayout,
    w: Vec<f32>,
    pool: Option<std::sync::Arc<rayon::ThreadPool>>,
}

impl std::fmt::Debug for FusedDt {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FusedDt")
            .field("params", &self.lay.len)
            .field(
                "threads",
                &self
                    .pool
                    .as_ref()
                    .map(|p| p.current_num_threads())
                    .unwrap_or(1),
            )
            .finish()
    }
}

impl FusedDt {
    /// The kernels for `dt` (weights copied), on [`default_threads`]
    /// threads.
    pub fn new(dt: &crate::model::dt::DecisionTransformer) -> crate::model::error::Result<Self> {
        let lay = DtLayout::new(
            &dt.cfg,
            dt.embed_state.in_dim(),
            dt.embed_cond.in_dim(),
            dt.embed_action.in_dim(),
            "dt",
        );
        let named = dt.named_tensors("dt").into_iter().collect();
        let w = flat_weights(&lay, &named)?;
        Ok(FusedDt {
            lay,
            w,
            pool: make_pool(default_threads()),
        })
    }

    /// Uses `threads` threads (1: the calling thread only).
    pub fn with_threads(mut self, threads: usize) -> Self {
        self.pool = make_pool(threads);
        self
    }

    /// The logits (W · A) of each window of `windows` steps of `width` at its step `read[w]`:
    /// `states` (W · T · S), `cond` (W · T · C), one-hot `actions` (W · T · A), `timesteps`
    /// (W · T).
    pub(crate) fn logits(
        &self,
        width: usize,
        states: &[f32],
        cond: &[f32],
        actions: &[f32],
        timesteps: &[u32],
        read: &[usize],
    ) -> Vec<f32> {
        let (s, c, a) = (self.lay.state_dim, self.lay.cond_dim, self.lay.action_dim);
        let windows = read.len();
        let part = |range: Range<usize>| -> Vec<f32> {
            let (w0, w1) = (range.start, range.end);
            let x = DtWindowsIn {
                windows: w1 - w0,
                width,
                states: &states[w0 * width * s..w1 * width * s],
                cond: &cond[w0 * width * c..w1 * width * c],
                actions: &actions[w0 * width * a..w1 * width * a],
                timesteps: &timesteps[w0 * width..w1 * width],
                targets: &[],
                weight: &[],
            };
            INFER_POOL
                .with(|ws| dt_logits(&self.lay, &self.w, &x, &read[w0..w1], &mut ws.borrow_mut()))
        };
        match &self.pool {
            Some(pool) if windows >= 16 => {
                let parts = pool.current_num_threads().min(windows / 8).max(1);
                let ranges: Vec<Range<usize>> = (0..parts)
                    .map(|i| windows * i / parts..windows * (i + 1) / parts)
                    .collect();
                let mut outs: Vec<Vec<f32>> = vec![Vec::new(); parts];
                pool.scope(|sc| {
                    for (range, out) in ranges.into_iter().zip(outs.iter_mut()) {
                        let part = &part;
                        sc.spawn(move |_| *out = part(range));
                    }
                });
                outs.concat()
            }
            _ => part(0..windows),
        }
    }
}
