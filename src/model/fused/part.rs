//! Forward and backward of one part of a batch (the trajectories one thread handles) into that
//! thread's gradient buffer: skill encoder and quantisation, decoder, timestep embedding,
//! denoiser, then the backward pass layer by layer, computing only the gradients that are needed.
//! The weights come from a [`ParamSnapshot`] as slices ([`Params`]).

use super::kernels::{add_bias, add_into, gemm_into, mlp_backward, mlp_forward, Lin, Mat, Pool};
use super::snapshot::ParamSnapshot;
use crate::model::batch::{Batch, NoiseDraw};
use crate::model::codebook::nearest_codes;
use crate::model::config::ModelConfig;
use crate::model::diffusion::{sinusoidal_embedding, Denoiser, NoiseSchedule};
use crate::model::error::{ModelError, Result};
use crate::model::ops::{bias_mish_deriv, mul_inplace};
use crate::model::skill_decoder::DecoderSlots;
use candle_core::{CpuStorage, Storage, Tensor};
use std::collections::HashMap;
use std::ops::Range;

/// The slices of every weight of a model, borrowed from read guards, and the layout of the
/// gradient buffer (the optimizer's parameter order).
pub(super) struct Params<'a> {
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

pub(super) fn tensor_slice<'a>(guard: &'a Storage, t: &Tensor) -> Result<&'a [f32]> {
    let layout = t.layout();
    match (guard, layout.contiguous_offsets()) {
        (Storage::Cpu(CpuStorage::F32(v)), Some((a, b))) => Ok(&v[a..b]),
        _ => Err(ModelError::config(
            "weights",
            "fused path: weights must be contiguous f32 CPU tensors",
        )),
    }
}

pub(super) struct Table<'a> {
    pub(super) slices: HashMap<&'a str, &'a [f32]>,
    pub(super) dims: HashMap<&'a str, Vec<usize>>,
    pub(super) grads: HashMap<String, usize>,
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

pub(super) fn build_params<'a>(snap: &ParamSnapshot, table: &Table<'a>) -> Result<Params<'a>> {
    let mlp = |prefix: &str| -> Result<Vec<Lin<'a>>> {
        (0..snap.layers(prefix))
            .map(|i| table.lin(&format!("{prefix}.{i}")))
            .collect()
    };
    let enc = mlp("skill.encoder")?;
    let dec = mlp("skill.decoder.mlp")?;
    let (codes, g_codes) = if snap.tensor("skill.codebook.embeddings").is_some() {
        (
            table.get("skill.codebook.embeddings")?,
            table.goff("skill.codebook.embeddings"),
        )
    } else {
        (&[][..], None)
    };
    let no_skill = match table.slices.get("skill.decoder.no_skill") {
        Some(v) if !dec.is_empty() => Some((*v, table.goff("skill.decoder.no_skill"))),
        _ => None,
    };
    let time = mlp("policy.time")?;
    let blocks = snap.blocks()?;
    let mut hidden = Vec::with_capacity(blocks.len());
    let mut context = Vec::with_capacity(blocks.len());
    for (j, &has_context) in blocks.iter().enumerate() {
        hidden.push(table.lin(&format!("policy.denoiser.blocks.{j}.hidden"))?);
        context.push(match has_context {
            true => Some(table.lin(&format!("policy.denoiser.blocks.{j}.context"))?),
            false => None,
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
// Forward and backward.

/// Loss weights divided by their global normalisers (times 2, from the square).
#[derive(Clone, Copy)]
pub(super) struct Coefs {
    /// γ · 2 / (B · A)
    pub(super) ddpm: f32,
    /// α · w_commit · 2 / (R · d)
    pub(super) commit: f32,
    /// α · w_codebook · 2 / (R · d), 0 with EMA
    pub(super) codebook: f32,
    /// α · w_rec · 2 / N (`sum` reduction) or α · w_rec · 2 / (N · L) (`mean`)
    pub(super) recon: f32,
    /// Factor of the text embedding where it is a network input.
    pub(super) text_scale: f32,
}

/// One thread's share: trajectories `trajs` = steps `rows`, encoder rows `enc_rows`.
pub(super) struct Job<'a> {
    pub(super) batch: &'a Batch,
    pub(super) cfg: &'a ModelConfig,
    pub(super) schedule: &'a NoiseSchedule,
    pub(super) trajs: Range<usize>,
    pub(super) rows: Range<usize>,
    /// Global step index of each encoder row of this part.
    pub(super) enc_rows: &'a [u32],
    /// For each step of this part, the index into `enc_rows` of its encoder row.
    pub(super) of_step: Vec<usize>,
    pub(super) draw: &'a NoiseDraw,
    pub(super) coefs: Coefs,
}

#[derive(Default)]
pub(super) struct PartOut {
    pub(super) ddpm_sum: f64,
    pub(super) commit_sum: f64,
    pub(super) recon_sum: f64,
    pub(super) z: Vec<f32>,
    pub(super) indices: Vec<u32>,
    pub(super) step_indices: Vec<u32>,
}

/// Forward and backward of one part into `grads` (zeroed here).
pub(super) fn part_step(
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
