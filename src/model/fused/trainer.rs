//! The fused training step's driver ([`FusedTrainer`]): splits a batch at trajectory boundaries
//! into one part per thread, runs [`part_step`] on each in a persistent rayon pool, sums the
//! losses ([`FusedGrads`]) and applies AdamW to the per-thread gradient buffers. The model's
//! bookkeeping around it (k-means start, noise draw, codebook update, report) is
//! [`Model::train_step`](crate::model::Model::train_step)'s.

use super::dt::{dt_part, DtLayout, DtMasks, DtWindowsIn};
use super::kernels::{add_into, Pool};
use super::part::{build_params, part_step, tensor_slice, Coefs, Job, PartOut, Table};
use super::snapshot::ParamSnapshot;
use super::threads::{default_threads, make_pool};
use crate::model::batch::{Batch, NoiseDraw};
use crate::model::codebook::CodebookUpdate;
use crate::model::config::ReconReduction;
use crate::model::error::{ModelError, Result};
use crate::model::optim::FusedAdamW;
use crate::model::skill_decoder::mean_run_length;
use crate::model::step::SkillStats;
use std::collections::HashMap;
use std::ops::Range;
use std::sync::{Arc, Mutex};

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
    /// ([`Model::trainable`](crate::model::Model::trainable)) at `spans`.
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

/// Splits trajectories into `parts` groups of about equal step counts (never an empty one).
pub(super) fn split_trajectories(offsets: &[usize], parts: usize) -> Vec<Range<usize>> {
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
    ///
    /// `snap` must list the trainable weights ([`Model::train_snapshot`](crate::model::Model::train_snapshot)).
    pub fn grads(
        &self,
        snap: &ParamSnapshot,
        batch: &Batch,
        draw: &NoiseDraw,
    ) -> Result<FusedGrads> {
        let cfg = snap.cfg;
        batch.check_fits(cfg)?;
        if draw.t.len() != batch.len() || draw.eps.len() != batch.len() * batch.dims().2 {
            return Err(ModelError::Batch(
                "noise draw does not match the batch".into(),
            ));
        }
        if snap.trainable.is_empty() {
            return Err(ModelError::config(
                "weights",
                "fused step: the parameter snapshot lists no trainable weights (made for inference?)",
            ));
        }
        let trainable = &snap.trainable;
        let tensors = &snap.tensors;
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
        for (name, size) in trainable {
            table.grads.insert(name.clone(), total_len);
            spans.push((total_len, *size));
            total_len += size;
            names.push(name.clone());
        }
        let p = build_params(snap, &table)?;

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
                    schedule: snap.schedule,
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
        let recon = if cfg.method.uses_decoder() {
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

    /// The optimizer step on the gradients of [`FusedTrainer::grads`] (the per-thread buffers
    /// summed inside AdamW's update, the parameters shared out between the same threads), then
    /// the buffers go back to the threads for the next step.
    pub fn apply(&self, opt: &mut FusedAdamW, g: &mut FusedGrads) -> Result<()> {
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
        Ok(())
    }

    /// The Decision Transformer's loss and gradients over the windows of `x` with the weights
    /// `w` (flat, in `lay`'s layout) and the dropout `masks`: the windows are shared out
    /// between the trainer's threads ([`dt_part`] on each), their gradient buffers summed.
    /// Returns the gradient (`lay`'s layout, scaled by `scale`), `Σ weight · (−log p)` and, with
    /// `need_dcond`, the gradient with respect to each window step's condition (`W · T · C`).
    pub(crate) fn dt_grads(
        &self,
        lay: &DtLayout,
        w: &[f32],
        x: &DtWindowsIn,
        masks: &DtMasks,
        scale: f32,
        need_dcond: bool,
    ) -> (Vec<f32>, f64, Option<Vec<f32>>) {
        // below a few windows per thread the split costs more than it saves
        let parts = self.threads.min(x.windows / 4).max(1);
        let ranges: Vec<Range<usize>> = (0..parts)
            .map(|i| x.windows * i / parts..x.windows * (i + 1) / parts)
            .collect();
        let run = |i: usize, range: Range<usize>| {
            let mut wk = self.workers[i].lock().unwrap();
            let wk = &mut *wk;
            let mut g = std::mem::take(&mut wk.grads);
            g.clear();
            g.resize(lay.len, 0.0);
            let out = dt_part(
                lay,
                w,
                x,
                masks,
                range,
                scale,
                need_dcond,
                &mut wk.pool,
                &mut g,
            );
            (out, g)
        };
        let results: Vec<_> = match &self.pool {
            Some(pool) if parts > 1 => {
                let mut slots: Vec<Option<_>> = (0..parts).map(|_| None).collect();
                pool.scope(|sc| {
                    for (i, (range, slot)) in ranges.iter().zip(slots.iter_mut()).enumerate() {
                        let run = &run;
                        let range = range.clone();
                        sc.spawn(move |_| *slot = Some(run(i, range)));
                    }
                });
                slots
                    .into_iter()
                    .map(|s| s.expect("fused DT part"))
                    .collect()
            }
            _ => ranges
                .into_iter()
                .enumerate()
                .map(|(i, r)| run(i, r))
                .collect(),
        };
        let mut nll = 0f64;
        let mut dcond: Option<Vec<f32>> = need_dcond.then(Vec::new);
        let mut total: Option<Vec<f32>> = None;
        for (i, (o, g)) in results.into_iter().enumerate() {
            nll += o.nll;
            if let (Some(all), Some(part)) = (dcond.as_mut(), o.dcond) {
                all.extend(part);
            }
            match total.as_mut() {
                None => total = Some(g),
                Some(t) => {
                    add_into(t, &g);
                    self.workers[i].lock().unwrap().grads = g;
                }
            }
        }
        (total.unwrap_or_default(), nll, dcond)
    }

    /// Hands the gradient buffers back for reuse.
    fn recycle(&self, parts: Vec<Vec<f32>>) {
        for (w, g) in self.workers.iter().zip(parts) {
            w.lock().unwrap().grads = g;
        }
    }
}
