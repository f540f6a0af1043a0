//! The LCSD training step and inference as hand-fused CPU code over raw f32 buffers.
//!
//! Same mathematics as the candle path in [`policy`](super::policy) (the tests below compare
//! losses and every gradient against candle's autograd), without a tape: each layer's forward
//! is one GEMM (the `gemm` crate that candle itself uses) plus one fused pass for bias + Mish
//! that also stores Mish's derivative, so the backward pass is a multiply; the backward is
//! written out layer by layer and computes only the gradients that are needed (none for the data
//! inputs, none for the state columns of the denoiser's context); the time embedding runs once
//! per distinct timestep of the batch, not once per row. Buffers come from a per-thread pool
//! that lives as long as the [`FusedTrainer`], so a step allocates (and page-faults) nothing
//! after the first.
//!
//! Two cores: the batch is split at a trajectory boundary into halves (the decoder needs whole
//! trajectories); each half runs forward and backward on its own thread (a persistent rayon
//! pool) into its own gradient buffer with the global loss normalisation; AdamW then sums the
//! two buffers inside its update (exactly the gradient of the whole batch) with the parameters
//! shared out between the same threads.
//!
//! Inference ([`FusedPolicy`]) works on a snapshot of the weights (owned copies), projects the
//! state and condition into the denoiser once per action and the timestep embedding once per
//! policy, so each denoising step is only the hidden-to-hidden products.

use super::codebook::{nearest_codes, CodebookUpdate};
use super::diffusion::{
    sinusoidal_embedding, ActionSpec, DdimSampler, DdpmSampler, Denoiser, NoiseSchedule,
    SamplerSpec,
};
use super::ops::{bias_mish_deriv, mish_forward, mul_inplace};
use super::optim::FusedAdamW;
use super::policy::ReconReduction;
use super::policy::{
    Act, Batch, Losses, Model, ModelConfig, NoiseDraw, SkillId, SkillStats, SkillTracker,
    StepReport,
};
use super::rng::ModelRng;
use super::skill_decoder::{mean_run_length, DecoderSlots};
use super::{ModelError, Result};
use candle_core::{CpuStorage, Storage, Tensor};
use std::collections::HashMap;
use std::ops::Range;
use std::sync::{Arc, Mutex};

// ------------------------------------------------------------------------------------------
// GEMM on strided views.

/// A read-only matrix view: element (i, j) at `data[i * rs + j * cs]`.
#[derive(Clone, Copy)]
struct Mat<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    rs: usize,
    cs: usize,
}

impl<'a> Mat<'a> {
    /// Row-major (rows, cols).
    fn new(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Mat {
            data,
            rows,
            cols,
            rs: cols,
            cs: 1,
        }
    }
    fn t(self) -> Self {
        Mat {
            data: self.data,
            rows: self.cols,
            cols: self.rows,
            rs: self.cs,
            cs: self.rs,
        }
    }
    /// Columns `c0..c1`.
    fn cols(self, c0: usize, c1: usize) -> Self {
        Mat {
            data: &self.data[c0 * self.cs..],
            rows: self.rows,
            cols: c1 - c0,
            rs: self.rs,
            cs: self.cs,
        }
    }
    fn check(&self) {
        if self.rows > 0 && self.cols > 0 {
            let last = (self.rows - 1) * self.rs + (self.cols - 1) * self.cs;
            assert!(last < self.data.len(), "matrix view out of bounds");
        }
    }
}

/// `dst (m × n, row-major) [+]= a (m × k) · b (k × n)`.
fn gemm_into(dst: &mut [f32], a: Mat, b: Mat, accumulate: bool) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert_eq!(b.rows, k, "gemm: inner dimensions");
    assert!(dst.len() >= m * n, "gemm: destination too small");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            dst[..m * n].iter_mut().for_each(|v| *v = 0.0);
        }
        return;
    }
    a.check();
    b.check();
    // SAFETY: the views were bounds-checked above and dst holds m·n values; gemm reads `a` and
    // `b` through the given strides only and writes dst's m × n block.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.data.as_ptr(),
            a.cs as isize,
            a.rs as isize,
            b.data.as_ptr(),
            b.cs as isize,
            b.rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        )
    }
}

fn add_bias(y: &mut [f32], b: &[f32]) {
    for row in y.chunks_exact_mut(b.len()) {
        for (v, &bb) in row.iter_mut().zip(b) {
            *v += bb;
        }
    }
}

fn col_sums_into(dst: &mut [f32], x: &[f32], cols: usize) {
    for row in x.chunks_exact(cols) {
        for (d, &v) in dst.iter_mut().zip(row) {
            *d += v;
        }
    }
}

fn add_into(dst: &mut [f32], src: &[f32]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d += s;
    }
}

// ------------------------------------------------------------------------------------------
// Reusable buffers.

/// A free list of f32 buffers, kept across steps so that steady-state steps allocate nothing.
#[derive(Default, Debug)]
struct Pool {
    free: Vec<Vec<f32>>,
}

impl Pool {
    /// A buffer of length `n` with unspecified contents (for outputs that are fully written).
    fn get(&mut self, n: usize) -> Vec<f32> {
        let best = self
            .free
            .iter()
            .enumerate()
            .filter(|(_, v)| v.capacity() >= n)
            .min_by_key(|(_, v)| v.capacity())
            .map(|(i, _)| i);
        let mut v = match best {
            Some(i) => self.free.swap_remove(i),
            None => Vec::with_capacity(n),
        };
        if v.len() < n {
            v.resize(n, 0.0);
        } else {
            v.truncate(n);
        }
        v
    }
    /// A zero-filled buffer of length `n`.
    fn zeroed(&mut self, n: usize) -> Vec<f32> {
        let mut v = self.get(n);
        v.fill(0.0);
        v
    }
    fn put(&mut self, v: Vec<f32>) {
        if v.capacity() > 0 {
            self.free.push(v);
        }
    }
}

// ------------------------------------------------------------------------------------------
// Parameters as slices, with their offsets in the gradient buffer.

/// A linear layer's weights (W: (out, in) row-major) and gradient offsets (None: frozen).
#[derive(Clone, Copy)]
struct Lin<'a> {
    w: &'a [f32],
    b: Option<&'a [f32]>,
    inp: usize,
    out: usize,
    gw: Option<usize>,
    gb: Option<usize>,
}

impl<'a> Lin<'a> {
    fn wmat(&self) -> Mat<'a> {
        Mat::new(self.w, self.out, self.inp)
    }
    /// `y [+]= x Wᵀ` (no bias).
    fn fwd(&self, x: Mat, y: &mut [f32], accumulate: bool) {
        gemm_into(y, x, self.wmat().t(), accumulate);
    }
    /// `dW += dyᵀ x`, `db += Σ dy`.
    fn bwd_params(&self, dy: &[f32], x: Mat, grads: &mut [f32]) {
        let m = x.rows;
        if let Some(gw) = self.gw {
            gemm_into(
                &mut grads[gw..gw + self.out * self.inp],
                Mat::new(dy, m, self.out).t(),
                x,
                true,
            );
        }
        if let (Some(gb), Some(_)) = (self.gb, self.b) {
            col_sums_into(&mut grads[gb..gb + self.out], dy, self.out);
        }
    }
    /// `dx [+]= dy W`.
    fn bwd_input(&self, dy: &[f32], m: usize, dx: &mut [f32], accumulate: bool) {
        gemm_into(dx, Mat::new(dy, m, self.out), self.wmat(), accumulate);
    }
}

/// Forward activations of an MLP (Mish between layers): for hidden layers Mish's derivative at
/// the pre-activation (`deriv`) and the output (`post`); the last layer's output is `out`.
struct MlpAct {
    deriv: Vec<Vec<f32>>,
    post: Vec<Vec<f32>>,
    out: Vec<f32>,
}

impl MlpAct {
    fn release(self, ws: &mut Pool) {
        for v in self.deriv.into_iter().chain(self.post) {
            ws.put(v);
        }
        ws.put(self.out);
    }
}

fn mlp_forward(layers: &[Lin], x: &[f32], m: usize, ws: &mut Pool) -> MlpAct {
    let n = layers.len();
    let mut deriv = Vec::with_capacity(n);
    let mut post: Vec<Vec<f32>> = Vec::with_capacity(n);
    for (i, l) in layers.iter().enumerate() {
        let input = if i == 0 { x } else { &post[i - 1] };
        let mut p = ws.get(m * l.out);
        l.fwd(Mat::new(input, m, l.inp), &mut p, false);
        if i + 1 < n {
            let mut o = ws.get(m * l.out);
            bias_mish_deriv(&mut p, &mut o, l.b.unwrap());
            deriv.push(p);
            post.push(o);
        } else {
            if let Some(b) = l.b {
                add_bias(&mut p, b);
            }
            return MlpAct {
                deriv,
                post,
                out: p,
            };
        }
    }
    unreachable!("an MLP has at least one layer")
}

/// Backward of [`mlp_forward`] from `d_out` (m × out, consumed); returns dx when asked.
#[allow(clippy::too_many_arguments)]
fn mlp_backward(
    layers: &[Lin],
    x: &[f32],
    m: usize,
    act: &MlpAct,
    d_out: Vec<f32>,
    grads: &mut [f32],
    need_dx: bool,
    ws: &mut Pool,
) -> Option<Vec<f32>> {
    let n = layers.len();
    let mut d = d_out;
    for i in (0..n).rev() {
        let l = &layers[i];
        if i + 1 < n {
            mul_inplace(&mut d, &act.deriv[i]);
        }
        let input = if i == 0 { x } else { &act.post[i - 1] };
        l.bwd_params(&d, Mat::new(input, m, l.inp), grads);
        if i > 0 || need_dx {
            let mut dx = ws.get(m * l.inp);
            l.bwd_input(&d, m, &mut dx, false);
            ws.put(std::mem::replace(&mut d, dx));
            if i == 0 {
                return Some(d);
            }
        }
    }
    ws.put(d);
    None
}

/// The slices of every weight of a model, borrowed from read guards, and the layout of the
/// gradient buffer (the optimizer's parameter order).
struct Params<'a> {
    enc: Vec<Lin<'a>>,
    codes: &'a [f32],
    g_codes: Option<usize>,
    dec: Vec<Lin<'a>>,
    no_skill: Option<(&'a [f32], Option<usize>)>,
    time: Vec<Lin<'a>>,
    hidden: Vec<Lin<'a>>,
    context: Vec<Option<Lin<'a>>>,
    out: Lin<'a>,
}

fn tensor_slice<'a>(guard: &'a Storage, t: &Tensor) -> Result<&'a [f32]> {
    let layout = t.layout();
    match (guard, layout.contiguous_offsets()) {
        (Storage::Cpu(CpuStorage::F32(v)), Some((a, b))) => Ok(&v[a..b]),
        _ => Err(ModelError::config(
            "weights",
            "fused path: weights must be contiguous f32 CPU tensors",
        )),
    }
}

struct Table<'a> {
    slices: HashMap<&'a str, &'a [f32]>,
    dims: HashMap<&'a str, Vec<usize>>,
    grads: HashMap<String, usize>,
}

impl<'a> Table<'a> {
    fn get(&self, name: &str) -> Result<&'a [f32]> {
        self.slices
            .get(name)
            .copied()
            .ok_or_else(|| ModelError::config("weights", format!("fused path: no tensor {name}")))
    }
    fn goff(&self, name: &str) -> Option<usize> {
        self.grads.get(name).copied()
    }
    fn lin(&self, prefix: &str) -> Result<Lin<'a>> {
        let wn = format!("{prefix}.weight");
        let bn = format!("{prefix}.bias");
        let w = self.get(&wn)?;
        let d = &self.dims[wn.as_str()];
        let b = self.slices.get(bn.as_str()).copied();
        Ok(Lin {
            w,
            b,
            out: d[0],
            inp: d[1],
            gw: self.goff(&wn),
            gb: self.goff(&bn),
        })
    }
}

fn build_params<'a>(model: &Model, table: &Table<'a>) -> Result<Params<'a>> {
    let mlp = |prefix: &str, n: usize| -> Result<Vec<Lin<'a>>> {
        (0..n)
            .map(|i| table.lin(&format!("{prefix}.{i}")))
            .collect()
    };
    let enc = match &model.encoder {
        Some(e) => mlp("skill.encoder", e.mlp.layers.len())?,
        None => Vec::new(),
    };
    let dec = match &model.decoder {
        Some(d) => mlp("skill.decoder.mlp", d.mlp.layers.len())?,
        None => Vec::new(),
    };
    let (codes, g_codes) = if model.codebook.is_some() {
        (
            table.get("skill.codebook.embeddings")?,
            table.goff("skill.codebook.embeddings"),
        )
    } else {
        (&[][..], None)
    };
    let no_skill = match table.slices.get("skill.decoder.no_skill") {
        Some(v) if model.decoder.is_some() => Some((*v, table.goff("skill.decoder.no_skill"))),
        _ => None,
    };
    let time = mlp("policy.time", model.time.mlp.layers.len())?;
    let n = model.denoiser.blocks.len();
    let mut hidden = Vec::with_capacity(n);
    let mut context = Vec::with_capacity(n);
    for (j, b) in model.denoiser.blocks.iter().enumerate() {
        hidden.push(table.lin(&format!("policy.denoiser.blocks.{j}.hidden"))?);
        context.push(match &b.context {
            Some(_) => Some(table.lin(&format!("policy.denoiser.blocks.{j}.context"))?),
            None => None,
        });
    }
    let out = table.lin("policy.denoiser.out")?;
    Ok(Params {
        enc,
        codes,
        g_codes,
        dec,
        no_skill,
        time,
        hidden,
        context,
        out,
    })
}

// ------------------------------------------------------------------------------------------
// One part of a batch: forward and backward.

/// Loss weights divided by their global normalisers (times 2, from the square).
#[derive(Clone, Copy)]
struct Coefs {
    /// γ · 2 / (B · A)
    ddpm: f32,
    /// α · w_commit · 2 / (R · d)
    commit: f32,
    /// α · w_codebook · 2 / (R · d), 0 with EMA
    codebook: f32,
    /// α · w_rec · 2 / N (`sum` reduction) or α · w_rec · 2 / (N · L) (`mean`)
    recon: f32,
    /// Factor of the text embedding where it is a network input.
    text_scale: f32,
}

/// One thread's share: trajectories `trajs` = steps `rows`, encoder rows `enc_rows`.
struct Job<'a> {
    batch: &'a Batch,
    cfg: &'a ModelConfig,
    schedule: &'a NoiseSchedule,
    trajs: Range<usize>,
    rows: Range<usize>,
    /// Global step index of each encoder row of this part.
    enc_rows: &'a [u32],
    /// For each step of this part, the index into `enc_rows` of its encoder row.
    of_step: Vec<usize>,
    draw: &'a NoiseDraw,
    coefs: Coefs,
}

#[derive(Default)]
struct PartOut {
    ddpm_sum: f64,
    commit_sum: f64,
    recon_sum: f64,
    z: Vec<f32>,
    indices: Vec<u32>,
    step_indices: Vec<u32>,
}

/// Forward and backward of one part into `grads` (zeroed here).
fn part_step(
    p: &Params,
    job: &Job,
    grads: &mut Vec<f32>,
    total_len: usize,
    ws: &mut Pool,
) -> PartOut {
    grads.clear();
    grads.resize(total_len, 0.0);
    let cfg = job.cfg;
    let batch = job.batch;
    let (s, l, a) = batch.dims();
    let (obs, text, actions) = batch.host();
    let b = job.rows.len();
    let r0 = job.rows.start;
    let mut traj_of = Vec::with_capacity(b);
    for n in job.trajs.clone() {
        traj_of.extend(std::iter::repeat_n(
            n,
            batch.offsets[n + 1] - batch.offsets[n],
        ));
    }
    let mut out = PartOut::default();
    let skills = cfg.method.uses_skills();
    let d = cfg.skill_dim;
    let cdim = cfg.cond_dim();

    // ---- skill encoder and quantisation
    let r = job.enc_rows.len();
    let mut enc_in = Vec::new();
    let mut enc_act = None;
    let mut cond = ws.get(b * cdim); // (b, C)
    let mut q = Vec::new();
    if skills {
        enc_in = ws.get(r * (s + l)); // (r, S + L)
        for (i, &g) in job.enc_rows.iter().enumerate() {
            let g = g as usize;
            let n = traj_of[g - r0];
            let row = &mut enc_in[i * (s + l)..(i + 1) * (s + l)];
            row[..s].copy_from_slice(&obs[g * s..(g + 1) * s]);
            for (o, &v) in row[s..].iter_mut().zip(&text[n * l..(n + 1) * l]) {
                *o = v * job.coefs.text_scale;
            }
        }
        let act = mlp_forward(&p.enc, &enc_in, r, ws);
        let z = act.out.clone(); // (r, d)
        let idx = nearest_codes(&z, p.codes, d);
        q = Vec::with_capacity(r * d);
        for &k in &idx {
            q.extend_from_slice(&p.codes[k as usize * d..(k as usize + 1) * d]);
        }
        out.commit_sum = z
            .iter()
            .zip(&q)
            .map(|(x, y)| ((x - y) * (x - y)) as f64)
            .sum();
        for (i, &e) in job.of_step.iter().enumerate() {
            cond[i * d..(i + 1) * d].copy_from_slice(&q[e * d..(e + 1) * d]);
        }
        out.step_indices = job.of_step.iter().map(|&e| idx[e]).collect();
        out.indices = idx;
        out.z = z;
        enc_act = Some(act);
    } else {
        for i in 0..b {
            let n = traj_of[i];
            for (o, &v) in cond[i * l..(i + 1) * l]
                .iter_mut()
                .zip(&text[n * l..(n + 1) * l])
            {
                *o = v * job.coefs.text_scale;
            }
        }
    }
    let mut d_cond = ws.zeroed(if skills { b * d } else { 0 });

    // ---- skill decoder
    if !p.dec.is_empty() {
        let k = cfg.recon_options;
        let local_offsets: Vec<usize> = job
            .trajs
            .clone()
            .chain(std::iter::once(job.trajs.end))
            .map(|n| batch.offsets[n] - r0)
            .collect();
        let slots = DecoderSlots::new(&out.step_indices, &local_offsets, k, cfg.decoder_input);
        let nh = job.trajs.len();
        let zero = vec![0f32; d];
        let pad: &[f32] = p.no_skill.map(|(v, _)| v).unwrap_or(&zero);
        let mut x = ws.get(nh * k * d);
        for (j, &row) in slots.rows.iter().enumerate() {
            let row = row as usize;
            let src = if row == b {
                pad
            } else {
                &cond[row * d..(row + 1) * d]
            };
            x[j * d..(j + 1) * d].copy_from_slice(src);
        }
        let act = mlp_forward(&p.dec, &x, nh, ws);
        let target = &text[job.trajs.start * l..job.trajs.end * l];
        let mut dpred = ws.get(nh * l);
        let mut sum = 0f64;
        for ((dp, &y), &t) in dpred.iter_mut().zip(&act.out).zip(target) {
            let e = y - t;
            sum += (e * e) as f64;
            *dp = job.coefs.recon * e;
        }
        out.recon_sum = sum;
        let dx = mlp_backward(&p.dec, &x, nh, &act, dpred, grads, true, ws).unwrap();
        let g_pad = p.no_skill.and_then(|(_, g)| g);
        for (j, &row) in slots.rows.iter().enumerate() {
            let row = row as usize;
            let src = &dx[j * d..(j + 1) * d];
            if row == b {
                if let Some(off) = g_pad {
                    add_into(&mut grads[off..off + d], src);
                }
            } else {
                add_into(&mut d_cond[row * d..(row + 1) * d], src);
            }
        }
        ws.put(dx);
        ws.put(x);
        act.release(ws);
    }

    // ---- timestep embedding, once per distinct timestep of this part
    let ts = &job.draw.t[job.rows.clone()];
    let mut uniq: Vec<usize> = ts.to_vec();
    uniq.sort_unstable();
    uniq.dedup();
    let mut slot_of = vec![0usize; job.schedule.steps()];
    for (i, &t) in uniq.iter().enumerate() {
        slot_of[t] = i;
    }
    let u = uniq.len();
    let th = cfg.time_hidden;
    let sin = sinusoidal_embedding(&uniq, cfg.time_dim);
    let tact = mlp_forward(&p.time, &sin, u, ws);

    // ---- denoiser input: x_t and ctx = [obs, temb, cond]
    let eps = &job.draw.eps[r0 * a..(r0 + b) * a];
    let x_t = job
        .schedule
        .add_noise(&actions[r0 * a..(r0 + b) * a], eps, ts, a); // (b, A)
    let cw = s + th + cdim;
    let mut ctx = ws.get(b * cw); // (b, S + Th + C)
    for i in 0..b {
        let g = r0 + i;
        let row = &mut ctx[i * cw..(i + 1) * cw];
        row[..s].copy_from_slice(&obs[g * s..(g + 1) * s]);
        let su = slot_of[ts[i]];
        row[s..s + th].copy_from_slice(&tact.out[su * th..(su + 1) * th]);
        row[s + th..].copy_from_slice(&cond[i * cdim..(i + 1) * cdim]);
    }
    ws.put(cond);

    // ---- denoiser forward
    let nb = p.hidden.len();
    let mut derivs: Vec<Vec<f32>> = Vec::with_capacity(nb);
    let mut ys: Vec<Vec<f32>> = Vec::with_capacity(nb);
    for j in 0..nb {
        let h = &p.hidden[j];
        let input: &[f32] = if j == 0 { &x_t } else { &ys[j - 1] };
        let mut pre = ws.get(b * h.out);
        h.fwd(Mat::new(input, b, h.inp), &mut pre, false);
        if let Some(c) = &p.context[j] {
            c.fwd(Mat::new(&ctx, b, cw), &mut pre, true);
        }
        let mut y = ws.get(b * h.out);
        bias_mish_deriv(&mut pre, &mut y, h.b.unwrap());
        if cfg.skips {
            if let Some(src) = Denoiser::skip_source(nb, j) {
                add_into(&mut y, &ys[src]);
            }
        }
        derivs.push(pre);
        ys.push(y);
    }
    let mut eps_hat = ws.get(b * a);
    p.out
        .fwd(Mat::new(&ys[nb - 1], b, p.out.inp), &mut eps_hat, false);
    add_bias(&mut eps_hat, p.out.b.unwrap());
    let mut sum = 0f64;
    for (de, &e) in eps_hat.iter_mut().zip(eps) {
        let diff = *de - e;
        sum += (diff * diff) as f64;
        *de = job.coefs.ddpm * diff; // now dL/dε̂
    }
    out.ddpm_sum = sum;
    let d_eps = eps_hat;

    // ---- denoiser backward
    p.out
        .bwd_params(&d_eps, Mat::new(&ys[nb - 1], b, p.out.inp), grads);
    let mut dys: Vec<Option<Vec<f32>>> = (0..nb).map(|_| None).collect();
    let mut last = ws.get(b * p.out.inp);
    p.out.bwd_input(&d_eps, b, &mut last, false);
    dys[nb - 1] = Some(last);
    ws.put(d_eps);
    let need = th + if skills { cdim } else { 0 };
    let mut d_ctx = ws.zeroed(b * need); // (b, Th [+ C]): columns s.. of ctx
    for j in (0..nb).rev() {
        let mut dpre = dys[j].take().expect("gradient of a block output");
        if cfg.skips {
            if let Some(src) = Denoiser::skip_source(nb, j) {
                match &mut dys[src] {
                    Some(acc) => add_into(acc, &dpre),
                    slot => {
                        let mut v = ws.get(dpre.len());
                        v.copy_from_slice(&dpre);
                        *slot = Some(v);
                    }
                }
            }
        }
        mul_inplace(&mut dpre, &derivs[j]);
        let h = &p.hidden[j];
        let input: &[f32] = if j == 0 { &x_t } else { &ys[j - 1] };
        h.bwd_params(&dpre, Mat::new(input, b, h.inp), grads);
        if let Some(c) = &p.context[j] {
            c.bwd_params(&dpre, Mat::new(&ctx, b, cw), grads);
            gemm_into(
                &mut d_ctx,
                Mat::new(&dpre, b, c.out),
                c.wmat().cols(s, s + need),
                true,
            );
        }
        if j > 0 {
            match &mut dys[j - 1] {
                Some(acc) => h.bwd_input(&dpre, b, acc, true),
                slot => {
                    let mut v = ws.get(b * h.inp);
                    h.bwd_input(&dpre, b, &mut v, false);
                    *slot = Some(v);
                }
            }
        }
        ws.put(dpre);
    }
    for v in derivs.into_iter().chain(ys) {
        ws.put(v);
    }
    ws.put(ctx);

    // ---- timestep embedding backward (rows summed per distinct timestep)
    let mut d_temb = ws.zeroed(u * th);
    for i in 0..b {
        let su = slot_of[ts[i]];
        add_into(
            &mut d_temb[su * th..(su + 1) * th],
            &d_ctx[i * need..i * need + th],
        );
    }
    mlp_backward(&p.time, &sin, u, &tact, d_temb, grads, false, ws);
    tact.release(ws);

    // ---- skill backward: straight-through to z, commitment, codebook
    if skills {
        for i in 0..b {
            add_into(
                &mut d_cond[i * d..(i + 1) * d],
                &d_ctx[i * need + th..(i + 1) * need],
            );
        }
        let mut dz = ws.zeroed(r * d);
        for (i, &e) in job.of_step.iter().enumerate() {
            add_into(&mut dz[e * d..(e + 1) * d], &d_cond[i * d..(i + 1) * d]);
        }
        for ((g, &zv), &qv) in dz.iter_mut().zip(&out.z).zip(&q) {
            *g += job.coefs.commit * (zv - qv);
        }
        if let (Some(off), true) = (p.g_codes, job.coefs.codebook != 0.0) {
            let gc = &mut grads[off..off + p.codes.len()];
            for (row, &k) in out.indices.iter().enumerate() {
                let k = k as usize;
                for j in 0..d {
                    gc[k * d + j] += job.coefs.codebook * (q[row * d + j] - out.z[row * d + j]);
                }
            }
        }
        let act = enc_act.take().unwrap();
        mlp_backward(&p.enc, &enc_in, r, &act, dz, grads, false, ws);
        act.release(ws);
        ws.put(enc_in);
    }
    ws.put(d_cond);
    ws.put(d_ctx);
    out
}

// ------------------------------------------------------------------------------------------
// The step.

/// Losses and gradients of one batch from the fused path. The gradient is the sum of the
/// per-thread buffers in `parts` (one per part of the split batch).
#[derive(Clone, Debug)]
pub struct FusedGrads {
    pub ddpm: f32,
    pub recon: f32,
    pub commit: f32,
    pub codebook: f32,
    pub total: f32,
    /// One flat gradient buffer per part; parameters in the optimizer's order
    /// ([`Model::trainable`]) at `spans`.
    pub parts: Vec<Vec<f32>>,
    /// (offset, length) of each parameter in a part buffer.
    pub spans: Vec<(usize, usize)>,
    pub names: Vec<String>,
    pub stats: SkillStats,
}

impl FusedGrads {
    /// The gradient of parameter `i` (summed over parts).
    pub fn grad(&self, i: usize) -> Vec<f32> {
        let (o, n) = self.spans[i];
        let mut g = self.parts[0][o..o + n].to_vec();
        for p in &self.parts[1..] {
            add_into(&mut g, &p[o..o + n]);
        }
        g
    }
}

/// Per-thread state kept between steps.
#[derive(Debug, Default)]
struct Worker {
    pool: Pool,
    grads: Vec<f32>,
}

/// The fused training step: a thread count, a persistent thread pool and per-thread buffers.
pub struct FusedTrainer {
    threads: usize,
    pool: Option<Arc<rayon::ThreadPool>>,
    workers: Vec<Mutex<Worker>>,
}

impl std::fmt::Debug for FusedTrainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FusedTrainer")
            .field("threads", &self.threads)
            .finish()
    }
}

impl Default for FusedTrainer {
    fn default() -> Self {
        FusedTrainer::new(default_threads())
    }
}

/// `RAYON_NUM_THREADS` when set (as candle), else the available parallelism; at most
/// [`crate::limits::max_threads`] (each thread holds a gradient buffer of every weight).
pub fn default_threads() -> usize {
    std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|s| s.parse::<usize>().ok())
        .filter(|&n| n > 0)
        .unwrap_or_else(|| {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        })
        .min(crate::limits::max_threads())
}

/// Splits trajectories into `parts` groups of about equal step counts (never an empty one).
fn split_trajectories(offsets: &[usize], parts: usize) -> Vec<Range<usize>> {
    let n = offsets.len() - 1;
    let parts = parts.clamp(1, n.max(1));
    let total = offsets[n];
    let mut out = Vec::with_capacity(parts);
    let mut start = 0;
    for p in 1..parts {
        let target = total * p / parts;
        // the first trajectory boundary at or after the target, leaving one per later part
        let mut end = start + 1;
        while end < n - (parts - p) && offsets[end] < target {
            end += 1;
        }
        out.push(start..end);
        start = end;
    }
    out.push(start..n);
    out
}

impl FusedTrainer {
    /// A trainer using `threads` threads (1: everything on the calling thread).
    pub fn new(threads: usize) -> Self {
        let threads = threads.max(1);
        let pool = make_pool(threads);
        let threads = if pool.is_some() { threads } else { 1 };
        FusedTrainer {
            threads,
            pool,
            workers: (0..threads)
                .map(|_| Mutex::new(Worker::default()))
                .collect(),
        }
    }

    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Losses and gradients of `batch` with the given noise (no parameter is changed).
    pub fn grads(&self, model: &Model, batch: &Batch, draw: &NoiseDraw) -> Result<FusedGrads> {
        model.check_batch(batch)?;
        let cfg = &model.cfg;
        if draw.t.len() != batch.len() || draw.eps.len() != batch.len() * batch.dims().2 {
            return Err(ModelError::Batch(
                "noise draw does not match the batch".into(),
            ));
        }
        let trainable = model.trainable()?;
        let tensors = model.named_tensors();
        let guards: Vec<_> = tensors
            .iter()
            .map(|(_, t)| t.storage_and_layout())
            .collect();
        let mut table = Table {
            slices: HashMap::new(),
            dims: HashMap::new(),
            grads: HashMap::new(),
        };
        for ((name, t), (g, _)) in tensors.iter().zip(&guards) {
            table.slices.insert(name.as_str(), tensor_slice(g, t)?);
            table.dims.insert(name.as_str(), t.dims().to_vec());
        }
        let mut total_len = 0;
        let mut names = Vec::with_capacity(trainable.len());
        let mut spans = Vec::with_capacity(trainable.len());
        for (name, v, _) in &trainable {
            table.grads.insert(name.clone(), total_len);
            spans.push((total_len, v.elem_count()));
            total_len += v.elem_count();
            names.push(name.clone());
        }
        let p = build_params(model, &table)?;

        let bsz = batch.len();
        let (_, l, a) = batch.dims();
        let (anchors, of_step_global): (Vec<u32>, Vec<u32>) = if cfg.method.holds_skills() {
            batch.hold_anchors(cfg.horizon)
        } else {
            ((0..bsz as u32).collect(), (0..bsz as u32).collect())
        };
        let r = anchors.len();
        let nt = batch.num_trajectories();
        let d = cfg.skill_dim;
        let ema = matches!(cfg.codebook_update, CodebookUpdate::Ema { .. });
        let recon_norm = match cfg.recon_reduction {
            ReconReduction::Sum => nt as f64,
            ReconReduction::Mean => (nt * l) as f64,
        };
        let coefs = Coefs {
            ddpm: (cfg.gamma * 2.0 / (bsz * a) as f64) as f32,
            commit: (cfg.alpha * cfg.w_commit * 2.0 / (r * d) as f64) as f32,
            codebook: if ema {
                0.0
            } else {
                (cfg.alpha * cfg.w_codebook * 2.0 / (r * d) as f64) as f32
            },
            recon: (cfg.alpha * cfg.w_rec * 2.0 / recon_norm) as f32,
            text_scale: cfg.text_input_scale(),
        };
        let parts = if self.threads > 1 && bsz >= 16 {
            split_trajectories(&batch.offsets, self.threads)
        } else {
            std::iter::once(0..nt).collect()
        };
        let jobs: Vec<Job> = parts
            .iter()
            .map(|tr| {
                let rows = batch.offsets[tr.start]..batch.offsets[tr.end];
                let a0 = of_step_global[rows.start] as usize;
                let a1 = if rows.end < bsz {
                    of_step_global[rows.end] as usize
                } else {
                    r
                };
                Job {
                    batch,
                    cfg,
                    schedule: &model.schedule,
                    trajs: tr.clone(),
                    rows: rows.clone(),
                    enc_rows: &anchors[a0..a1],
                    of_step: of_step_global[rows]
                        .iter()
                        .map(|&e| e as usize - a0)
                        .collect(),
                    draw,
                    coefs,
                }
            })
            .collect();
        let run = |i: usize, job: &Job| -> (PartOut, Vec<f32>) {
            let mut w = self.workers[i].lock().unwrap();
            let w = &mut *w;
            let mut g = std::mem::take(&mut w.grads);
            let out = part_step(&p, job, &mut g, total_len, &mut w.pool);
            (out, g)
        };
        let results: Vec<(PartOut, Vec<f32>)> = match (&self.pool, jobs.len()) {
            (Some(pool), n) if n > 1 => {
                let mut slots: Vec<Option<(PartOut, Vec<f32>)>> = (0..n).map(|_| None).collect();
                pool.scope(|sc| {
                    for (i, (job, slot)) in jobs.iter().zip(slots.iter_mut()).enumerate() {
                        let run = &run;
                        sc.spawn(move |_| *slot = Some(run(i, job)));
                    }
                });
                slots
                    .into_iter()
                    .map(|s| s.expect("fused step part"))
                    .collect()
            }
            _ => jobs.iter().enumerate().map(|(i, j)| run(i, j)).collect(),
        };
        drop(p);
        drop(table);
        drop(guards);
        let mut stats = SkillStats::default();
        let (mut dsum, mut csum, mut rsum) = (0f64, 0f64, 0f64);
        let mut bufs = Vec::with_capacity(results.len());
        for (o, g) in results {
            dsum += o.ddpm_sum;
            csum += o.commit_sum;
            rsum += o.recon_sum;
            stats.z.extend(o.z);
            stats.indices.extend(o.indices);
            stats.step_indices.extend(o.step_indices);
            bufs.push(g);
        }
        if cfg.method.uses_skills() {
            stats.mean_run_length = mean_run_length(&stats.step_indices, &batch.offsets);
        }
        let skills = cfg.method.uses_skills();
        let ddpm = (dsum / (bsz * a) as f64) as f32;
        let commit = if skills {
            (csum / (r * d) as f64) as f32
        } else {
            0.0
        };
        let recon = if model.decoder.is_some() {
            (rsum / recon_norm) as f32
        } else {
            0.0
        };
        let codebook = commit;
        let mut total = cfg.gamma * ddpm as f64;
        if skills {
            let mut sk = cfg.w_commit * commit as f64 + cfg.w_rec * recon as f64;
            if !ema {
                sk += cfg.w_codebook * codebook as f64;
            }
            total += cfg.alpha * sk;
        }
        Ok(FusedGrads {
            ddpm,
            recon,
            commit,
            codebook,
            total: total as f32,
            parts: bufs,
            spans,
            names,
            stats,
        })
    }

    /// Hands the gradient buffers back for reuse.
    fn recycle(&self, parts: Vec<Vec<f32>>) {
        for (w, g) in self.workers.iter().zip(parts) {
            w.lock().unwrap().grads = g;
        }
    }

    /// One training step: fused forward/backward, AdamW, codebook bookkeeping. Same semantics
    /// and random stream as [`Model::train_step_candle`].
    pub fn step(
        &self,
        model: &mut Model,
        opt: &mut FusedAdamW,
        batch: &Batch,
        rng: &mut ModelRng,
        iteration: u64,
        epoch: u64,
    ) -> Result<StepReport> {
        model.maybe_kmeans_init(batch, rng)?;
        let draw = NoiseDraw::draw(rng, batch.len(), batch.dims().2, model.cfg.diffusion_steps);
        let mut g = self.grads(model, batch, &draw)?;
        if opt.names() != g.names.iter().map(String::as_str).collect::<Vec<_>>() {
            return Err(ModelError::config(
                "optim",
                "the optimizer was not made by this model's `optimizer()`",
            ));
        }
        {
            let refs: Vec<&[f32]> = g.parts.iter().map(Vec::as_slice).collect();
            opt.step_flat(&refs, &g.spans, self.pool.as_deref())?;
        }
        self.recycle(std::mem::take(&mut g.parts));
        let losses = Losses {
            total: Tensor::new(g.total, &candle_core::Device::Cpu)?,
            ddpm: g.ddpm,
            recon: g.recon,
            commit: g.commit,
            codebook: g.codebook,
            stats: g.stats,
        };
        model.report(g.total, &losses, iteration, epoch, rng)
    }
}

// ------------------------------------------------------------------------------------------
// Inference on a weight snapshot.

/// An owned linear layer.
#[derive(Clone, Debug)]
struct OwnedLin {
    w: Vec<f32>,
    b: Option<Vec<f32>>,
    inp: usize,
    out: usize,
}

impl OwnedLin {
    fn view(&self) -> Lin<'_> {
        Lin {
            w: &self.w,
            b: self.b.as_deref(),
            inp: self.inp,
            out: self.out,
            gw: None,
            gb: None,
        }
    }
}

fn owned_mlp(layers: &[super::linear::Linear]) -> Result<Vec<OwnedLin>> {
    layers.iter().map(owned_lin).collect()
}

fn owned_lin(l: &super::linear::Linear) -> Result<OwnedLin> {
    Ok(OwnedLin {
        w: l.weight.flatten_all()?.to_vec1::<f32>()?,
        b: match &l.bias {
            Some(b) => Some(b.to_vec1::<f32>()?),
            None => None,
        },
        inp: l.in_dim(),
        out: l.out_dim(),
    })
}

fn mlp_infer(layers: &[OwnedLin], x: &[f32], m: usize) -> Vec<f32> {
    let views: Vec<Lin> = layers.iter().map(OwnedLin::view).collect();
    mlp_forward(&views, x, m, &mut Pool::default()).out
}

/// The inference side of a model on its own copy of the weights: skills, actions by DDPM or
/// DDIM, without candle tensors in the loop.
#[derive(Clone)]
pub struct FusedPolicy {
    pub cfg: ModelConfig,
    enc: Vec<OwnedLin>,
    codes: Vec<f32>,
    hidden: Vec<OwnedLin>,
    context: Vec<Option<OwnedLin>>,
    out: OwnedLin,
    /// Per block with context: the timestep embedding's projection for every timestep (T, w_j).
    time_proj: Vec<Option<Vec<f32>>>,
    schedule: NoiseSchedule,
    pool: Option<Arc<rayon::ThreadPool>>,
}

impl std::fmt::Debug for FusedPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FusedPolicy")
            .field("method", &self.cfg.method)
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

impl FusedPolicy {
    /// Snapshot of `model`'s weights.
    pub fn new(model: &Model) -> Result<Self> {
        let cfg = model.cfg.clone();
        let enc = match &model.encoder {
            Some(e) => owned_mlp(&e.mlp.layers)?,
            None => Vec::new(),
        };
        let codes = match &model.codebook {
            Some(c) => c.codes()?,
            None => Vec::new(),
        };
        let time = owned_mlp(&model.time.mlp.layers)?;
        let hidden: Vec<OwnedLin> = model
            .denoiser
            .blocks
            .iter()
            .map(|b| owned_lin(&b.hidden))
            .collect::<Result<_>>()?;
        let context: Vec<Option<OwnedLin>> = model
            .denoiser
            .blocks
            .iter()
            .map(|b| b.context.as_ref().map(owned_lin).transpose())
            .collect::<Result<_>>()?;
        let out = owned_lin(&model.denoiser.out)?;
        let t_all: Vec<usize> = (0..cfg.diffusion_steps).collect();
        let temb = mlp_infer(
            &time,
            &sinusoidal_embedding(&t_all, cfg.time_dim),
            t_all.len(),
        ); // (T, Th)
        let (s, th) = (cfg.state_dim, cfg.time_hidden);
        let time_proj = context
            .iter()
            .map(|c| {
                c.as_ref().map(|c| {
                    let mut y = vec![0f32; t_all.len() * c.out];
                    gemm_into(
                        &mut y,
                        Mat::new(&temb, t_all.len(), th),
                        c.view().wmat().cols(s, s + th).t(),
                        false,
                    );
                    y
                })
            })
            .collect();
        Ok(FusedPolicy {
            cfg,
            enc,
            codes,
            hidden,
            context,
            out,
            time_proj,
            schedule: model.schedule.clone(),
            pool: make_pool(default_threads()),
        })
    }

    /// Nearest code per row for `obs` (B · S) and per-row `text` (B · L).
    pub fn skills(&self, obs: &[f32], text: &[f32]) -> Result<Vec<SkillId>> {
        let (s, l) = (self.cfg.state_dim, self.cfg.text_dim);
        if self.enc.is_empty() {
            return Err(ModelError::config(
                "method",
                format!("{} has no skills", self.cfg.method),
            ));
        }
        let b = obs.len() / s;
        if obs.len() != b * s || text.len() != b * l {
            return Err(ModelError::Batch(format!(
                "{} observation values and {} text values for rows of {s} and {l}",
                obs.len(),
                text.len()
            )));
        }
        let scale = self.cfg.text_input_scale();
        let mut x = Vec::with_capacity(b * (s + l));
        for i in 0..b {
            x.extend_from_slice(&obs[i * s..(i + 1) * s]);
            x.extend(text[i * l..(i + 1) * l].iter().map(|v| v * scale));
        }
        let z = mlp_infer(&self.enc, &x, b);
        Ok(nearest_codes(&z, &self.codes, self.cfg.skill_dim)
            .into_iter()
            .map(SkillId)
            .collect())
    }

    /// Per-block constant part of the pre-activations for these rows: `b_h + W_ctx[state] s +
    /// W_ctx[cond] c` (rows · w_j each).
    fn base(&self, obs: &[f32], cond: &[f32], rows: usize, cdim: usize) -> Vec<Vec<f32>> {
        let (s, th) = (self.cfg.state_dim, self.cfg.time_hidden);
        self.hidden
            .iter()
            .zip(&self.context)
            .map(|(h, c)| {
                let mut y = vec![0f32; rows * h.out];
                if let Some(c) = c {
                    let w = c.view().wmat();
                    gemm_into(&mut y, Mat::new(obs, rows, s), w.cols(0, s).t(), false);
                    gemm_into(
                        &mut y,
                        Mat::new(cond, rows, cdim),
                        w.cols(s + th, s + th + cdim).t(),
                        true,
                    );
                }
                add_bias(&mut y, h.b.as_ref().unwrap());
                y
            })
            .collect()
    }

    /// ε̂ for `rows` rows at timestep t: `x` (rows · A) -> `e` (rows · A). `split` shares each
    /// layer's output features between two threads (batch 1, where a step is a chain of
    /// matrix-vector products bound by memory bandwidth).
    fn denoise(&self, st: &mut RowState, x: &[f32], t: usize, e: &mut [f32], split: bool) {
        let nb = self.hidden.len();
        let rows = st.rows;
        for j in 0..nb {
            let h = self.hidden[j].view();
            let (done, rest) = st.ys.split_at_mut(j);
            let input: &[f32] = if j == 0 { x } else { &done[j - 1] };
            let p = &mut st.pre[j];
            let y = &mut rest[0];
            let tp = self.time_proj[j]
                .as_ref()
                .map(|tp| &tp[t * h.out..(t + 1) * h.out]);
            let skip = if self.cfg.skips {
                Denoiser::skip_source(nb, j).map(|s| &done[s][..])
            } else {
                None
            };
            let base = &st.base[j];
            let half = |lo: usize, hi: usize, p: &mut [f32], y: &mut [f32]| {
                // output features lo..hi of the single row
                let hl = Lin {
                    w: &h.w[lo * h.inp..hi * h.inp],
                    b: None,
                    inp: h.inp,
                    out: hi - lo,
                    gw: None,
                    gb: None,
                };
                p.copy_from_slice(&base[lo..hi]);
                hl.fwd(Mat::new(input, 1, h.inp), p, true);
                if let Some(tp) = tp {
                    add_into(p, &tp[lo..hi]);
                }
                mish_forward(p, y);
                if let Some(sk) = skip {
                    add_into(y, &sk[lo..hi]);
                }
            };
            if split && rows == 1 && h.out >= 64 {
                let mid = h.out / 2;
                let (p0, p1) = p.split_at_mut(mid);
                let (y0, y1) = y.split_at_mut(mid);
                rayon::join(|| half(0, mid, p0, y0), || half(mid, h.out, p1, y1));
            } else if rows == 1 {
                half(0, h.out, p, y);
            } else {
                p.copy_from_slice(base);
                h.fwd(Mat::new(input, rows, h.inp), p, true);
                if let Some(tp) = tp {
                    add_bias(p, tp);
                }
                mish_forward(p, y);
                if let Some(sk) = skip {
                    add_into(y, sk);
                }
            }
        }
        self.out
            .view()
            .fwd(Mat::new(&st.ys[nb - 1], rows, self.out.inp), e, false);
        add_bias(e, self.out.b.as_ref().unwrap());
    }

    /// One action per row (see [`super::Policy::act`]); `obs` (B · S), `text` (B · L). With a
    /// thread pool, the rows are split between two threads (batch ≥ 2) or each layer's outputs
    /// are (batch 1); the result does not depend on it beyond float rounding.
    pub fn act(
        &self,
        obs: &[f32],
        text: &[f32],
        trackers: &mut [SkillTracker],
        sampler: &SamplerSpec,
        rng: &mut ModelRng,
    ) -> Result<Act> {
        let cfg = &self.cfg;
        let (s, l, a) = (cfg.state_dim, cfg.text_dim, cfg.action.dim());
        let b = trackers.len();
        if obs.len() != b * s || text.len() != b * l {
            return Err(ModelError::Batch(format!(
                "{b} trackers but {} observation and {} text values",
                obs.len(),
                text.len()
            )));
        }
        // the condition
        let (cond, cdim, skills) = if cfg.method.uses_skills() {
            let hold = cfg.method.holds_skills();
            let need: Vec<usize> = (0..b)
                .filter(|&i| {
                    !hold
                        || trackers[i].skill.is_none()
                        || trackers[i].step.is_multiple_of(cfg.horizon)
                })
                .collect();
            if !need.is_empty() {
                let mut o = Vec::with_capacity(need.len() * s);
                let mut t = Vec::with_capacity(need.len() * l);
                for &i in &need {
                    o.extend_from_slice(&obs[i * s..(i + 1) * s]);
                    t.extend_from_slice(&text[i * l..(i + 1) * l]);
                }
                for (&i, k) in need.iter().zip(self.skills(&o, &t)?) {
                    trackers[i].skill = Some(k);
                }
            }
            let d = cfg.skill_dim;
            let mut c = Vec::with_capacity(b * d);
            for tr in trackers.iter() {
                let k = tr.skill.map(|k| k.0 as usize).unwrap_or(0);
                c.extend_from_slice(&self.codes[k * d..(k + 1) * d]);
            }
            (c, d, trackers.iter().map(|t| t.skill).collect())
        } else {
            let scale = cfg.text_input_scale();
            (text.iter().map(|v| v * scale).collect(), l, vec![None; b])
        };
        let parallel = self.pool.is_some();
        let parts: Vec<Range<usize>> = if parallel && b >= 2 {
            vec![0..b / 2, b / 2..b]
        } else {
            std::iter::once(0..b).collect()
        };
        let mut states: Vec<RowState> = parts
            .iter()
            .map(|r| {
                let rows = r.len();
                RowState {
                    rows,
                    base: self.base(
                        &obs[r.start * s..r.end * s],
                        &cond[r.start * cdim..r.end * cdim],
                        rows,
                        cdim,
                    ),
                    pre: self
                        .hidden
                        .iter()
                        .map(|h| vec![0f32; rows * h.out])
                        .collect(),
                    ys: self
                        .hidden
                        .iter()
                        .map(|h| vec![0f32; rows * h.out])
                        .collect(),
                }
            })
            .collect();
        let split = parallel && b == 1;
        let eps = |x: &[f32], t: usize| -> candle_core::Result<Vec<f32>> {
            let mut e = vec![0f32; b * a];
            if states.len() == 2 {
                let h = parts[0].len() * a;
                let (x0, x1) = x.split_at(h);
                let (e0, e1) = e.split_at_mut(h);
                let (s0, s1) = states.split_at_mut(1);
                rayon::join(
                    || self.denoise(&mut s0[0], x0, t, e0, false),
                    || self.denoise(&mut s1[0], x1, t, e1, false),
                );
            } else {
                self.denoise(&mut states[0], x, t, &mut e, split);
            }
            Ok(e)
        };
        let sample = || -> candle_core::Result<Vec<f32>> {
            match *sampler {
                SamplerSpec::Ddpm => DdpmSampler {
                    clip_sample: cfg.clip_sample,
                }
                .sample(&self.schedule, b, a, rng, eps),
                SamplerSpec::Ddim { steps, eta } => DdimSampler {
                    steps,
                    eta,
                    clip_sample: cfg.clip_sample,
                }
                .sample(&self.schedule, b, a, rng, eps),
            }
        };
        let raw = match &self.pool {
            Some(pool) => pool.install(sample)?,
            None => sample()?,
        };
        for t in trackers.iter_mut() {
            t.step += 1;
        }
        let actions: Vec<Vec<f32>> = raw.chunks_exact(a).map(|r| cfg.action.decode(r)).collect();
        let discrete = matches!(cfg.action, ActionSpec::Discrete { .. })
            .then(|| actions.iter().map(|v| v[0] as usize).collect());
        Ok(Act {
            actions,
            discrete,
            skills,
            raw,
        })
    }

    /// Uses `threads` threads for [`FusedPolicy::act`] (1: the calling thread only).
    pub fn with_threads(mut self, threads: usize) -> Self {
        self.pool = make_pool(threads);
        self
    }
}

/// One thread's rows during sampling: the constant pre-activation parts and work buffers.
struct RowState {
    rows: usize,
    base: Vec<Vec<f32>>,
    pre: Vec<Vec<f32>>,
    ys: Vec<Vec<f32>>,
}

/// A rayon pool of `threads` threads (none for 1), shared by every trainer and policy that asks
/// for that many, so that making many policies does not make many threads.
fn make_pool(threads: usize) -> Option<Arc<rayon::ThreadPool>> {
    static POOLS: std::sync::OnceLock<Mutex<HashMap<usize, Arc<rayon::ThreadPool>>>> =
        std::sync::OnceLock::new();
    if threads <= 1 {
        return None;
    }
    let mut pools = POOLS
        .get_or_init(|| Mutex::new(HashMap::new()))
        .lock()
        .unwrap();
    if let Some(p) = pools.get(&threads) {
        return Some(p.clone());
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("lcsd-model-{i}"))
        .build()
        .ok()
        .map(Arc::new)?;
    pools.insert(threads, pool.clone());
    Some(pool)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::codebook::ReinitMode;
    use crate::model::policy::Method;
    use crate::model::tests::{tiny_batch, tiny_config};

    fn max_abs(v: &[f32]) -> f32 {
        v.iter().fold(0f32, |m, x| m.max(x.abs()))
    }

    /// Fused losses and gradients equal candle autograd's for `cfg`.
    fn check(cfg: &ModelConfig, batch: &Batch, threads: usize, label: &str) {
        let model = Model::init(cfg, 21).unwrap();
        let draw = NoiseDraw::draw(
            &mut ModelRng::new(8),
            batch.len(),
            batch.dims().2,
            cfg.diffusion_steps,
        );
        let reference = model.loss_with(batch, &draw).unwrap();
        let grads = reference.total.backward().unwrap();
        let fused = FusedTrainer::new(threads)
            .grads(&model, batch, &draw)
            .unwrap();
        let close = |a: f32, b: f32, what: &str| {
            assert!(
                (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                "{label}: {what}: fused {a} vs candle {b}"
            );
        };
        close(
            fused.total,
            reference.total.to_scalar::<f32>().unwrap(),
            "total",
        );
        close(fused.ddpm, reference.ddpm, "ddpm");
        close(fused.recon, reference.recon, "recon");
        close(fused.commit, reference.commit, "commit");
        close(fused.codebook, reference.codebook, "codebook");
        assert_eq!(
            fused.stats.indices, reference.stats.indices,
            "{label}: codes"
        );
        assert_eq!(
            fused.stats.step_indices, reference.stats.step_indices,
            "{label}: step codes"
        );
        let trainable = model.trainable().unwrap();
        assert_eq!(
            fused.names,
            trainable.iter().map(|t| t.0.clone()).collect::<Vec<_>>()
        );
        for (i, (name, var, _)) in trainable.iter().enumerate() {
            let ours = fused.grad(i);
            let theirs = match grads.get(var.as_tensor()) {
                Some(g) => g.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                None => vec![0.0; ours.len()],
            };
            let scale = max_abs(&theirs).max(1e-6);
            let diff = ours
                .iter()
                .zip(&theirs)
                .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
            assert!(
                diff <= 2e-4 * scale + 1e-8,
                "{label}: gradient of {name}: max diff {diff}, scale {scale}"
            );
        }
    }

    #[test]
    fn fused_gradients_match_candle_autograd() {
        for m in Method::ALL {
            for threads in [1, 2] {
                let cfg = tiny_config(m);
                let batch = tiny_batch(&cfg, 4);
                check(&cfg, &batch, threads, &format!("{m} x{threads}"));
            }
        }
        // variants: EMA codebook, zero padding, conditioning only the first block, no skips
        let mut cfg = tiny_config(Method::Lcsd);
        cfg.codebook_update = CodebookUpdate::Ema {
            decay: 0.9,
            epsilon: 1e-5,
        };
        cfg.pad = crate::model::skill_decoder::PadMode::Zero;
        cfg.condition_every_block = false;
        check(&cfg, &tiny_batch(&cfg, 5), 2, "ema/zero-pad/first-block");
        let mut cfg = tiny_config(Method::LcsdNoDecoder);
        cfg.skips = false;
        cfg.denoiser_widths = vec![8, 24];
        check(&cfg, &tiny_batch(&cfg, 6), 2, "no skips");
    }

    #[test]
    fn fused_gradients_match_on_the_reference_workload() {
        let cfg = ModelConfig::reference_workload();
        let batch = crate::model::bench::synthetic_batch(&cfg, 48, 12, 3).unwrap();
        check(&cfg, &batch, 2, "reference workload");
    }

    #[test]
    fn fused_step_tracks_the_candle_step() {
        let mut cfg = tiny_config(Method::Lcsd);
        cfg.reinit.mode = ReinitMode::Lcsd;
        let batch = tiny_batch(&cfg, 9);
        let mut a = Model::init(&cfg, 2).unwrap();
        let mut b = Model::init(&cfg, 2).unwrap();
        let mut oa = a.optimizer().unwrap();
        let mut ob = b.optimizer().unwrap();
        let (mut ra, mut rb) = (ModelRng::new(5), ModelRng::new(5));
        // reinit.every = 5: a reinitialisation check runs at iteration 5
        for it in 1..=6 {
            let x = a
                .train_step_candle(&batch, &mut oa, &mut ra, it, 0)
                .unwrap();
            let y = FusedTrainer::new(2)
                .step(&mut b, &mut ob, &batch, &mut rb, it, 0)
                .unwrap();
            assert!(
                (x.total - y.total).abs() < 1e-4 * (1.0 + x.total.abs()),
                "{it}: {} vs {}",
                x.total,
                y.total
            );
            assert_eq!(x.codes_used, y.codes_used);
            assert_eq!(x.reinit.len(), y.reinit.len(), "{it}");
        }
        for ((n, ta), (_, tb)) in a.named_tensors().iter().zip(b.named_tensors()) {
            let va = ta.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let vb = tb.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let d = va
                .iter()
                .zip(&vb)
                .fold(0f32, |m, (x, y)| m.max((x - y).abs()));
            assert!(d < 1e-4, "{n}: {d}");
        }
    }

    #[test]
    fn fused_policy_matches_candle_policy() {
        for m in [Method::Lcsd, Method::LangDiffusion, Method::DiffusionLisa] {
            for every in [true, false] {
                let mut cfg = tiny_config(m);
                cfg.condition_every_block = every;
                let model = Model::init(&cfg, 1).unwrap();
                let policy = model.policy().unwrap();
                assert!(!policy.tracks_gradients());
                for (b, threads) in [(1, 1), (1, 2), (3, 1), (3, 2)] {
                    let policy = policy.clone().with_fused_threads(threads);
                    let mut r = ModelRng::new(4);
                    let obs: Vec<f32> = (0..b * cfg.state_dim).map(|_| r.normal() as f32).collect();
                    let text: Vec<f32> = (0..b * cfg.text_dim).map(|_| r.normal() as f32).collect();
                    let ot =
                        Tensor::from_slice(&obs, (b, cfg.state_dim), &candle_core::Device::Cpu)
                            .unwrap();
                    let tt =
                        Tensor::from_slice(&text, (b, cfg.text_dim), &candle_core::Device::Cpu)
                            .unwrap();
                    for sampler in [SamplerSpec::Ddpm, SamplerSpec::Ddim { steps: 5, eta: 0.0 }] {
                        let mut t1 = vec![SkillTracker::new(); b];
                        let mut t2 = vec![SkillTracker::new(); b];
                        for _ in 0..4 {
                            let x = policy
                                .act(&ot, &tt, &mut t1, &sampler, &mut ModelRng::new(3))
                                .unwrap();
                            let y = policy
                                .act_candle(&ot, &tt, &mut t2, &sampler, &mut ModelRng::new(3))
                                .unwrap();
                            assert_eq!(x.skills, y.skills);
                            assert_eq!(t1, t2);
                            for (p, q) in x.raw.iter().zip(&y.raw) {
                                assert!((p - q).abs() < 1e-4, "{m} b={b} x{threads}: {p} vs {q}");
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn trajectory_split() {
        assert_eq!(split_trajectories(&[0, 5, 10, 15, 20], 2), vec![0..2, 2..4]);
        assert_eq!(split_trajectories(&[0, 18, 19, 20], 2), vec![0..1, 1..3]);
        assert_eq!(split_trajectories(&[0, 20], 2), vec![0..1]);
        assert_eq!(split_trajectories(&[0, 1, 2, 3], 3), vec![0..1, 1..2, 2..3]);
    }
}

#[cfg(test)]
mod gemm_bench {
    use super::*;

    /// GFLOP/s of the three GEMM shapes of a linear layer (forward, input grad, weight grad).
    #[test]
    #[ignore = "timing"]
    fn gemm_shapes() {
        for (m, k, n) in [
            (128usize, 512usize, 512usize),
            (256, 512, 512),
            (128, 531, 256),
            (128, 298, 512),
        ] {
            let x: Vec<f32> = (0..m * k).map(|i| (i % 7) as f32 * 0.1).collect();
            let w: Vec<f32> = (0..n * k).map(|i| (i % 5) as f32 * 0.1).collect();
            let dy: Vec<f32> = (0..m * n).map(|i| (i % 3) as f32 * 0.1).collect();
            let mut y = vec![0f32; m * n];
            let mut dx = vec![0f32; m * k];
            let mut dw = vec![0f32; n * k];
            let l = Lin {
                w: &w,
                b: None,
                inp: k,
                out: n,
                gw: Some(0),
                gb: None,
            };
            let flops = 2.0 * (m * n * k) as f64;
            let reps = 200;
            let t = std::time::Instant::now();
            for _ in 0..reps {
                l.fwd(Mat::new(&x, m, k), &mut y, false);
            }
            let f = flops * reps as f64 / t.elapsed().as_secs_f64() / 1e9;
            let t = std::time::Instant::now();
            for _ in 0..reps {
                l.bwd_input(&dy, m, &mut dx, false);
            }
            let bi = flops * reps as f64 / t.elapsed().as_secs_f64() / 1e9;
            let t = std::time::Instant::now();
            for _ in 0..reps {
                l.bwd_params(&dy, Mat::new(&x, m, k), &mut dw);
            }
            let bw = flops * reps as f64 / t.elapsed().as_secs_f64() / 1e9;
            // alternative weight-grad layout: dWᵀ (k × n) = xᵀ dy, then the transposed view
            let mut dwt = vec![0f32; k * n];
            let t = std::time::Instant::now();
            for _ in 0..reps {
                gemm_into(&mut dwt, Mat::new(&x, m, k).t(), Mat::new(&dy, m, n), true);
            }
            let bwt = flops * reps as f64 / t.elapsed().as_secs_f64() / 1e9;
            println!("m={m} k={k} n={n}: fwd {f:.1}  dx {bi:.1}  dW {bw:.1}  dWt {bwt:.1} GFLOP/s");
        }
    }
}

#[cfg(test)]
mod gemv_bench {
    use super::*;

    #[test]
    #[ignore = "timing"]
    fn matvec_512() {
        let (k, n) = (512usize, 512usize);
        let ws: Vec<Vec<f32>> = (0..4)
            .map(|j| (0..n * k).map(|i| ((i + j) % 7) as f32 * 0.01).collect())
            .collect();
        let x: Vec<f32> = (0..k).map(|i| (i % 3) as f32).collect();
        let mut y = vec![0f32; n];
        let reps = 2000;
        let t = std::time::Instant::now();
        for r in 0..reps {
            let l = Lin {
                w: &ws[r % 4],
                b: None,
                inp: k,
                out: n,
                gw: None,
                gb: None,
            };
            l.fwd(Mat::new(&x, 1, k), &mut y, false);
        }
        println!(
            "gemm 1x512x512 (4 matrices round robin): {:.1} us",
            t.elapsed().as_secs_f64() * 1e6 / reps as f64
        );
        let t = std::time::Instant::now();
        for r in 0..reps {
            let w = &ws[r % 4];
            for (o, row) in y.iter_mut().zip(w.chunks_exact(k)) {
                *o = row.iter().zip(&x).map(|(a, b)| a * b).sum();
            }
        }
        println!(
            "naive dot 512x512: {:.1} us",
            t.elapsed().as_secs_f64() * 1e6 / reps as f64
        );
    }
}
