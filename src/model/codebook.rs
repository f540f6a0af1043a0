//! The skill codebook: vector quantisation of encoder outputs, its losses, its update rule and
//! code reinitialisation.
//!
//! * **Quantisation** (VQ-VAE): each encoder output `z` (one per step) is replaced by its nearest
//!   code `q = z^k`, `k = argmin_j ‖z − z^j‖²` (squared Euclidean, ties to the lowest index), with
//!   the straight-through estimator `z_q = z + sg(q − z)`: the forward value is `q`, the gradient
//!   w.r.t. `z_q` reaches `z` unchanged.
//! * **Losses**: commitment `‖z − sg(q)‖²` (trains the encoder) and codebook `‖sg(z) − q‖²`
//!   (trains the codes), both as means over all elements (PyTorch's `F.mse_loss`, as LISA).
//! * **EMA update** (alternative to the codebook loss, VQ-VAE-2): per code, `N_k ← γ N_k + (1−γ) n_k`,
//!   `m_k ← γ m_k + (1−γ) Σ_{i→k} z_i`, Laplace-smoothed counts, `z^k = m_k / N_k`.
//! * **Reinitialisation** (SPEC.md §2, the paper's Eq. `reinit`): see [`Codebook::reinit`].
//!
//! All randomness comes from the caller's [`ModelRng`].

use super::rng::ModelRng;
use candle_core::{Device, Result, Tensor, Var};
use candle_nn::{Init, VarBuilder};
use serde::{Deserialize, Serialize};

/// Index of a code in the skill codebook.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct SkillId(pub u32);

impl std::fmt::Display for SkillId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "skill {}", self.0)
    }
}

/// How the codes themselves are trained.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case", tag = "kind", deny_unknown_fields)]
pub enum CodebookUpdate {
    #[default]
    /// Gradient of the VQ-VAE codebook term `‖sg(z) − q‖²` (the paper's choice).
    Loss,
    /// Exponential moving averages; the codebook term is then not part of the loss.
    Ema {
        /// γ, the averages' decay (VQ-VAE-2 uses 0.99).
        decay: f64,
        /// Laplace smoothing of the counts.
        epsilon: f64,
    },
}

/// What to do about unused codes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ReinitMode {
    /// Never touch the codes.
    None,
    /// The paper's rule: usage-ratio reset probability, inverse-squared-distance sampling.
    Lcsd,
    /// Choreographer / lucidrains: codes used fewer than `dead_threshold` times in the window
    /// take a uniformly sampled encoder output of the last batch.
    Uniform,
    /// k-means initialisation of the codebook from the first batch's encoder outputs, no resets.
    Kmeans,
}

/// Reinitialisation settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReinitConfig {
    /// Which rule (the method preset may switch it off: `diffusion-lisa`, `lcsd-no-reinit`).
    pub mode: ReinitMode,
    /// Check every this many training iterations; usage is counted over this window.
    /// **\[decision\]** the paper gives no value; 50.
    pub every: u64,
    /// Only while the epoch is below this (paper: 200).
    pub until_epoch: u64,
    /// Only during the first this fraction of the run's planned optimizer steps (the paper: the
    /// first 200 of 1500 iterations, 0.1333). Needs the planned length, which the trainer sets
    /// ([`crate::model::Model::set_planned_iterations`]); ignored when unknown. Absent in
    /// configurations written before it existed (no fraction limit).
    pub until_fraction: Option<f64>,
    /// Only up to and including this optimizer step.
    pub until_iteration: Option<u64>,
    /// `uniform` mode: a code is dead when used fewer times than this in the window.
    pub dead_threshold: u64,
    /// `kmeans` mode: Lloyd iterations.
    pub kmeans_iters: usize,
}

impl Default for ReinitConfig {
    fn default() -> Self {
        ReinitConfig {
            mode: ReinitMode::Lcsd,
            every: 50,
            until_epoch: 200,
            until_fraction: Some(200.0 / 1500.0),
            until_iteration: None,
            dead_threshold: 1,
            kmeans_iters: 10,
        }
    }
}

impl ReinitConfig {
    /// The last optimizer step (1-based) at which codes may be reset in a run of `planned` steps:
    /// the smaller of `until_iteration` and `⌈until_fraction · planned⌉`; `None` when neither
    /// bounds it (the epoch limit still applies).
    pub fn last_iteration(&self, planned: Option<u64>) -> Option<u64> {
        let by_fraction = match (self.until_fraction, planned) {
            (Some(f), Some(p)) => Some((f * p as f64).ceil() as u64),
            _ => None,
        };
        match (self.until_iteration, by_fraction) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// Checks the schedule's values.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if let Some(f) = self.until_fraction {
            if !(f.is_finite() && f > 0.0 && f <= 1.0) {
                return Err(format!(
                    "`reinit.until_fraction` must be in (0, 1], got {f}"
                ));
            }
        }
        Ok(())
    }
}

/// One code reset, for the metrics log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReinitEvent {
    /// The code that was reset.
    pub code: usize,
    /// Row of the last batch whose encoder output it took.
    pub sample: usize,
    /// The code's selections in the window (`M_k`).
    pub usage: u64,
    /// `M_k · M / Σ_j M_j` (the reset threshold y had to exceed); 0 in `uniform` mode.
    pub usage_ratio: f64,
    /// Probability with which that sample was drawn.
    pub sample_probability: f64,
    /// `‖p(s_i, l) − z^k‖²` between the old code and the chosen output.
    pub distance_sq: f64,
}

/// The result of quantising a batch of encoder outputs.
#[derive(Clone, Debug)]
pub struct VqOutput {
    /// Nearest-code index per row.
    pub indices: Vec<u32>,
    /// `z + sg(q − z)`: (B, d), value `q`, gradient straight through to `z`.
    pub z_q: Tensor,
    /// `q` with its gradient to the codebook: (B, d).
    pub q: Tensor,
    /// `mean ‖z − sg(q)‖²` (scalar).
    pub commit: Tensor,
    /// `mean ‖sg(z) − q‖²` (scalar).
    pub codebook: Tensor,
}

/// Index of the nearest code (squared Euclidean, lowest index on ties) for each row of `z`.
pub fn nearest_codes(z: &[f32], codes: &[f32], dim: usize) -> Vec<u32> {
    z.chunks_exact(dim)
        .map(|zi| {
            let mut best = (f32::INFINITY, 0u32);
            for (k, c) in codes.chunks_exact(dim).enumerate() {
                let d: f32 = zi.iter().zip(c).map(|(a, b)| (a - b) * (a - b)).sum();
                if d < best.0 {
                    best = (d, k as u32);
                }
            }
            best.1
        })
        .collect()
}

fn dist_sq(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            let d = *x as f64 - *y as f64;
            d * d
        })
        .sum()
}

/// M codes of dimension d, with their usage window and EMA state.
#[derive(Clone, Debug)]
pub struct Codebook {
    var: Var,
    /// The codes as a tensor (the variable itself): (M, d).
    pub embeddings: Tensor,
    pub update: CodebookUpdate,
    num_codes: usize,
    dim: usize,
    /// Selections per code since the last reinitialisation check.
    usage: Vec<u64>,
    /// EMA cluster sizes N_k.
    ema_count: Vec<f64>,
    /// EMA sums m_k: (M, d).
    ema_sum: Vec<f64>,
    /// Whether k-means initialisation has run.
    pub kmeans_done: bool,
}

impl Codebook {
    /// Codes at `{vb}.embeddings`, initialised `U(−1/M, 1/M)` as in VQ-VAE.
    pub fn new(
        num_codes: usize,
        dim: usize,
        update: CodebookUpdate,
        vb: VarBuilder,
    ) -> Result<Self> {
        let b = 1.0 / num_codes.max(1) as f64;
        let embeddings = vb.get_with_hints(
            (num_codes, dim),
            "embeddings",
            Init::Uniform { lo: -b, up: b },
        )?;
        let var = Var::from_tensor(&embeddings)?;
        // `Var::from_tensor` on a variable returns the same variable (shared storage and id).
        let codes = embeddings.flatten_all()?.to_vec1::<f32>()?;
        Ok(Codebook {
            embeddings: var.as_tensor().clone(),
            var,
            update,
            num_codes,
            dim,
            usage: vec![0; num_codes],
            ema_count: vec![1.0; num_codes],
            ema_sum: codes.iter().map(|&v| v as f64).collect(),
            kmeans_done: false,
        })
    }

    pub fn num_codes(&self) -> usize {
        self.num_codes
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    /// The codes, row-major (M · d).
    pub fn codes(&self) -> Result<Vec<f32>> {
        self.embeddings.flatten_all()?.to_vec1::<f32>()
    }

    /// Overwrites the codes (shape (M, d), row-major).
    pub fn set_codes(&mut self, codes: &[f32]) -> Result<()> {
        let t = Tensor::from_slice(codes, (self.num_codes, self.dim), &Device::Cpu)?;
        self.var.set(&t)
    }

    /// Nearest-code quantisation with straight-through gradient and both VQ losses.
    /// `z`: (B, d) -> [`VqOutput`].
    pub fn quantize(&self, z: &Tensor) -> Result<VqOutput> {
        let zv = z.flatten_all()?.to_vec1::<f32>()?;
        let indices = nearest_codes(&zv, &self.codes()?, self.dim);
        self.quantize_with(z, indices)
    }

    /// As [`Codebook::quantize`] with the code indices already chosen.
    pub fn quantize_with(&self, z: &Tensor, indices: Vec<u32>) -> Result<VqOutput> {
        let idx = Tensor::from_slice(&indices, indices.len(), &Device::Cpu)?;
        let q = self.embeddings.index_select(&idx, 0)?; // (B, d)
        let z_q = (z + (&q - z)?.detach())?; // (B, d)
        let commit = (z - q.detach())?.sqr()?.mean_all()?;
        let codebook = (z.detach() - &q)?.sqr()?.mean_all()?;
        Ok(VqOutput {
            indices,
            z_q,
            q,
            commit,
            codebook,
        })
    }

    /// Adds a batch's selections to the usage window.
    pub fn record_usage(&mut self, indices: &[u32]) {
        for &k in indices {
            if let Some(c) = self.usage.get_mut(k as usize) {
                *c += 1;
            }
        }
    }

    /// Selections per code in the current window.
    pub fn usage(&self) -> &[u64] {
        &self.usage
    }

    /// Empties the usage window.
    pub fn clear_usage(&mut self) {
        self.usage.iter_mut().for_each(|c| *c = 0);
    }

    /// One EMA step from a batch of encoder outputs `z` (B · d) and their codes. No-op in `Loss`
    /// mode.
    pub fn ema_update(&mut self, z: &[f32], indices: &[u32]) -> Result<()> {
        let (decay, eps) = match self.update {
            CodebookUpdate::Ema { decay, epsilon } => (decay, epsilon),
            CodebookUpdate::Loss => return Ok(()),
        };
        let (m, d) = (self.num_codes, self.dim);
        let mut n = vec![0f64; m];
        let mut sum = vec![0f64; m * d];
        for (zi, &k) in z.chunks_exact(d).zip(indices) {
            let k = k as usize;
            n[k] += 1.0;
            for (s, &v) in sum[k * d..(k + 1) * d].iter_mut().zip(zi) {
                *s += v as f64;
            }
        }
        for (c, &nk) in self.ema_count.iter_mut().zip(&n) {
            *c = decay * *c + (1.0 - decay) * nk;
        }
        for (e, s) in self.ema_sum.iter_mut().zip(&sum) {
            *e = decay * *e + (1.0 - decay) * s;
        }
        let total: f64 = self.ema_count.iter().sum();
        let mut codes = vec![0f32; m * d];
        for k in 0..m {
            let smoothed = (self.ema_count[k] + eps) / (total + m as f64 * eps) * total;
            for j in 0..d {
                codes[k * d + j] = (self.ema_sum[k * d + j] / smoothed) as f32;
            }
        }
        self.set_codes(&codes)
    }

    fn reset_code(&mut self, codes: &mut [f32], k: usize, value: &[f32]) {
        let d = self.dim;
        codes[k * d..(k + 1) * d].copy_from_slice(value);
        // As lucidrains' `expire_codes_`: the EMA state restarts from one observation.
        self.ema_count[k] = 1.0;
        for (e, &v) in self.ema_sum[k * d..(k + 1) * d].iter_mut().zip(value) {
            *e = v as f64;
        }
    }

    /// Whether the schedule calls for a reinitialisation check now: `iteration` (1-based) a
    /// multiple of `every`, at most [`ReinitConfig::last_iteration`] of a run of `planned`
    /// steps, and `epoch` (0-based) below `until_epoch`.
    pub fn reinit_due(
        cfg: &ReinitConfig,
        iteration: u64,
        epoch: u64,
        planned: Option<u64>,
    ) -> bool {
        matches!(cfg.mode, ReinitMode::Lcsd | ReinitMode::Uniform)
            && cfg.every > 0
            && iteration > 0
            && iteration.is_multiple_of(cfg.every)
            && cfg
                .last_iteration(planned)
                .is_none_or(|last| iteration <= last)
            && epoch < cfg.until_epoch
    }

    /// Code reinitialisation from the last batch's encoder outputs `z` (B · d), using and then
    /// clearing the usage window. Returns the codes reset.
    ///
    /// **`lcsd`** (SPEC.md §2, the paper's Eq. `reinit`): with `M_k` the selections of code k in the
    /// window, draw `y_k ~ U(0, 1)` per code and reset code k when `y_k > M_k · N / Σ_j M_j`.
    /// The paper defines N as "the total number of skills in the codebook", so N = M and the
    /// threshold is the code's usage relative to the average usage: a code used r times the
    /// average is reset with probability `max(0, 1 − r)`; codes used at or above the average never
    /// are, an unused code always is. The reset code takes the value of one encoder output
    /// `p_θ(s_i, l)`, drawn with probability `(1/‖p_θ(s_i,l) − z^k‖²) / Σ_s (1/‖p_θ(s,l) − z^k‖²)`
    /// over the batch (distances to the OLD code; an output at distance 0 would have infinite
    /// weight, so when some exist one of them is drawn uniformly, the limit of the rule).
    /// A window with no selections resets nothing.
    ///
    /// **`uniform`**: codes with `M_k < dead_threshold` take a uniformly drawn output.
    /// **`none`**, **`kmeans`**: nothing.
    pub fn reinit(
        &mut self,
        cfg: &ReinitConfig,
        z: &[f32],
        rng: &mut ModelRng,
    ) -> Result<Vec<ReinitEvent>> {
        let d = self.dim;
        let b = z.len() / d;
        let mut events = Vec::new();
        let total: u64 = self.usage.iter().sum();
        if b == 0 || total == 0 {
            self.clear_usage();
            return Ok(events);
        }
        let old = self.codes()?;
        let mut codes = old.clone();
        let m = self.num_codes;
        match cfg.mode {
            ReinitMode::Lcsd => {
                for k in 0..m {
                    let ratio = self.usage[k] as f64 * m as f64 / total as f64;
                    let y = rng.uniform();
                    if y <= ratio {
                        continue;
                    }
                    let code = &old[k * d..(k + 1) * d];
                    let dists: Vec<f64> = z.chunks_exact(d).map(|zi| dist_sq(zi, code)).collect();
                    let zeros: Vec<usize> = (0..b).filter(|&i| dists[i] == 0.0).collect();
                    let (sample, prob) = if !zeros.is_empty() {
                        (zeros[rng.below(zeros.len())], 1.0 / zeros.len() as f64)
                    } else {
                        let w: Vec<f64> = dists.iter().map(|&x| 1.0 / x).collect();
                        let sum: f64 = w.iter().sum();
                        match rng.categorical(&w) {
                            Some(i) => (i, w[i] / sum),
                            None => (rng.below(b), 1.0 / b as f64),
                        }
                    };
                    let value = z[sample * d..(sample + 1) * d].to_vec();
                    self.reset_code(&mut codes, k, &value);
                    events.push(ReinitEvent {
                        code: k,
                        sample,
                        usage: self.usage[k],
                        usage_ratio: ratio,
                        sample_probability: prob,
                        distance_sq: dists[sample],
                    });
                }
            }
            ReinitMode::Uniform => {
                for k in 0..m {
                    if self.usage[k] >= cfg.dead_threshold {
                        continue;
                    }
                    let sample = rng.below(b);
                    let value = z[sample * d..(sample + 1) * d].to_vec();
                    let dist = dist_sq(&value, &old[k * d..(k + 1) * d]);
                    self.reset_code(&mut codes, k, &value);
                    events.push(ReinitEvent {
                        code: k,
                        sample,
                        usage: self.usage[k],
                        usage_ratio: 0.0,
                        sample_probability: 1.0 / b as f64,
                        distance_sq: dist,
                    });
                }
            }
            ReinitMode::None | ReinitMode::Kmeans => {}
        }
        if !events.is_empty() {
            self.set_codes(&codes)?;
        }
        self.clear_usage();
        Ok(events)
    }

    /// k-means (Lloyd, `iters` rounds) of the rows of `z` (B · d) into M centroids, initialised
    /// from M distinct random rows (with repetition when B < M); an empty cluster keeps its
    /// centroid. The codebook takes the centroids.
    pub fn kmeans_init(&mut self, z: &[f32], iters: usize, rng: &mut ModelRng) -> Result<()> {
        let (m, d) = (self.num_codes, self.dim);
        let b = z.len() / d;
        if b == 0 {
            return Ok(());
        }
        let mut order: Vec<usize> = (0..b).collect();
        for i in (1..b).rev() {
            order.swap(i, rng.below(i + 1));
        }
        let mut cent = vec![0f32; m * d];
        for k in 0..m {
            let i = order[k % b];
            cent[k * d..(k + 1) * d].copy_from_slice(&z[i * d..(i + 1) * d]);
        }
        for _ in 0..iters {
            let assign = nearest_codes(z, &cent, d);
            let mut sum = vec![0f64; m * d];
            let mut n = vec![0usize; m];
            for (zi, &k) in z.chunks_exact(d).zip(&assign) {
                n[k as usize] += 1;
                for j in 0..d {
                    sum[k as usize * d + j] += zi[j] as f64;
                }
            }
            for k in 0..m {
                if n[k] > 0 {
                    for j in 0..d {
                        cent[k * d + j] = (sum[k * d + j] / n[k] as f64) as f32;
                    }
                }
            }
        }
        self.ema_count = vec![1.0; m];
        self.ema_sum = cent.iter().map(|&v| v as f64).collect();
        self.set_codes(&cent)?;
        self.kmeans_done = true;
        Ok(())
    }

    /// State that is not a trainable weight, for checkpoints: EMA counts (M), EMA sums (M, d),
    /// the usage window (M, as f64) and the k-means flag (1).
    pub fn buffers(&self) -> Result<Vec<(&'static str, Tensor)>> {
        let dev = Device::Cpu;
        let (m, d) = (self.num_codes, self.dim);
        Ok(vec![
            ("ema_count", Tensor::from_slice(&self.ema_count, m, &dev)?),
            ("ema_sum", Tensor::from_slice(&self.ema_sum, (m, d), &dev)?),
            (
                "usage",
                Tensor::from_vec(
                    self.usage.iter().map(|&u| u as f64).collect::<Vec<_>>(),
                    m,
                    &dev,
                )?,
            ),
            (
                "kmeans_done",
                Tensor::from_vec(vec![self.kmeans_done as u8 as f64], 1, &dev)?,
            ),
        ])
    }

    /// Restores [`Codebook::buffers`].
    pub fn load_buffer(&mut self, name: &str, t: &Tensor) -> Result<()> {
        let v = t.flatten_all()?.to_vec1::<f64>()?;
        let (m, d) = (self.num_codes, self.dim);
        let expect = match name {
            "ema_count" | "usage" => m,
            "ema_sum" => m * d,
            "kmeans_done" => 1,
            _ => candle_core::bail!("unknown codebook buffer {name}"),
        };
        if v.len() != expect {
            candle_core::bail!(
                "codebook buffer {name}: {} values, expected {expect}",
                v.len()
            );
        }
        match name {
            "ema_count" => self.ema_count = v,
            "ema_sum" => self.ema_sum = v,
            "usage" => self.usage = v.iter().map(|&x| x as u64).collect(),
            _ => self.kmeans_done = v[0] != 0.0,
        }
        Ok(())
    }

    /// A detached copy of the codes.
    pub fn snapshot(&self) -> Result<Tensor> {
        Ok(self.embeddings.copy()?.detach())
    }

    /// The variable holding the codes.
    pub fn var(&self) -> &Var {
        &self.var
    }
}
