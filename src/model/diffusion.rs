//! The diffusion policy `ε_θ(a_i, s, c, i)` (SPEC.md §2; the paper's Eq. `L_ddpm-s`,
//! `E‖ε − ε_θ(√ᾱ_i a + √(1 − ᾱ_i) ε, s, c, i)‖²`): the noise schedule, the forward noising, the
//! MLP temporal U-Net denoiser, the DDPM and DDIM samplers, and the action codec.
//!
//! Conventions follow diffusers (as diffusion_policy and lerobot use it): timesteps are 0-based,
//! `t ∈ [0, T)`, `ᾱ_t = Π_{s ≤ t} (1 − β_s)` (the paper's `i = t + 1`).

use super::linear::{Linear, Mlp};
use super::ops::mish;
use super::rng::ModelRng;
use candle_core::{Device, Result, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

/// The β schedule.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum BetaSchedule {
    /// diffusers' `squaredcos_cap_v2` (Nichol & Dhariwal's cosine schedule):
    /// `ᾱ(τ) = cos²((τ + 0.008) / 1.008 · π/2)`, `β_t = min(1 − ᾱ((t+1)/T) / ᾱ(t/T), 0.999)`.
    #[default]
    SquaredcosCapV2,
    /// diffusers' `linear`: β from 1e-4 to 0.02 evenly.
    Linear,
}

/// The closed-form `ᾱ(τ)` of the squared-cosine schedule, `τ ∈ [0, 1]`.
pub fn squaredcos_alpha_bar(tau: f64) -> f64 {
    ((tau + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2)
        .cos()
        .powi(2)
}

/// β_t, α_t = 1 − β_t and ᾱ_t for T steps (f64).
#[derive(Clone, Debug, PartialEq)]
pub struct NoiseSchedule {
    pub betas: Vec<f64>,
    pub alphas: Vec<f64>,
    pub alphas_cumprod: Vec<f64>,
}

impl NoiseSchedule {
    pub fn new(kind: BetaSchedule, steps: usize) -> Self {
        let betas: Vec<f64> = match kind {
            BetaSchedule::SquaredcosCapV2 => (0..steps)
                .map(|i| {
                    let t1 = i as f64 / steps as f64;
                    let t2 = (i + 1) as f64 / steps as f64;
                    (1.0 - squaredcos_alpha_bar(t2) / squaredcos_alpha_bar(t1)).min(0.999)
                })
                .collect(),
            BetaSchedule::Linear => (0..steps)
                .map(|i| {
                    if steps == 1 {
                        1e-4
                    } else {
                        1e-4 + (0.02 - 1e-4) * i as f64 / (steps - 1) as f64
                    }
                })
                .collect(),
        };
        let alphas: Vec<f64> = betas.iter().map(|b| 1.0 - b).collect();
        let mut alphas_cumprod = Vec::with_capacity(steps);
        let mut p = 1.0;
        for a in &alphas {
            p *= a;
            alphas_cumprod.push(p);
        }
        NoiseSchedule {
            betas,
            alphas,
            alphas_cumprod,
        }
    }

    /// T.
    pub fn steps(&self) -> usize {
        self.betas.len()
    }

    /// `x_t = √ᾱ_t x_0 + √(1 − ᾱ_t) ε`, row-wise: row r of `x0` / `eps` (width `dim`) uses `t[r]`.
    pub fn add_noise(&self, x0: &[f32], eps: &[f32], t: &[usize], dim: usize) -> Vec<f32> {
        let mut out = vec![0f32; x0.len()];
        for (r, &tr) in t.iter().enumerate() {
            let ab = self.alphas_cumprod[tr];
            let (a, b) = (ab.sqrt() as f32, (1.0 - ab).sqrt() as f32);
            for j in r * dim..(r + 1) * dim {
                out[j] = a * x0[j] + b * eps[j];
            }
        }
        out
    }
}

/// `[sin(t ω_0..ω_{h−1}), cos(t ω_0..ω_{h−1})]`, `ω_j = exp(−ln(10⁴) j / (h − 1))`, `h = dim/2`
/// (diffusion_policy's `SinusoidalPosEmb`), for each timestep: (B · dim) row-major.
pub fn sinusoidal_embedding(t: &[usize], dim: usize) -> Vec<f32> {
    let half = dim / 2;
    let scale = if half > 1 {
        (10_000f64).ln() / (half - 1) as f64
    } else {
        0.0
    };
    let freqs: Vec<f64> = (0..half).map(|j| (-(j as f64) * scale).exp()).collect();
    let mut out = vec![0f32; t.len() * dim];
    for (r, &tr) in t.iter().enumerate() {
        let row = &mut out[r * dim..(r + 1) * dim];
        for j in 0..half {
            let x = tr as f64 * freqs[j];
            row[j] = x.sin() as f32;
            row[half + j] = x.cos() as f32;
        }
    }
    out
}

/// Timestep encoder: sinusoidal features (time_dim) -> Linear -> Mish -> Linear (time_hidden).
#[derive(Clone, Debug)]
pub struct TimeEmbedding {
    pub dim: usize,
    pub mlp: Mlp,
}

impl TimeEmbedding {
    /// Weights at `{vb}.0`, `{vb}.1`.
    pub fn new(dim: usize, hidden: usize, vb: VarBuilder) -> Result<Self> {
        Ok(TimeEmbedding {
            dim,
            mlp: Mlp::new(&[dim, hidden, hidden], vb)?,
        })
    }

    /// `t`: B timesteps -> (B, hidden).
    pub fn forward(&self, t: &[usize]) -> Result<Tensor> {
        let s = sinusoidal_embedding(t, self.dim);
        let s = Tensor::from_vec(s, (t.len(), self.dim), &Device::Cpu)?; // (B, time_dim)
        self.mlp.forward(&s)
    }

    pub fn out_dim(&self) -> usize {
        self.mlp.out_dim()
    }

    /// A detached copy (see [`Linear::snapshot`]).
    pub fn snapshot(&self) -> Result<Self> {
        Ok(TimeEmbedding {
            dim: self.dim,
            mlp: self.mlp.snapshot()?,
        })
    }
}

/// One block of the denoiser: `h_j = mish(W_h h_{j−1} + b + W_ctx [s; e_t; c])`.
#[derive(Clone, Debug)]
pub struct DenoiserBlock {
    /// Projects the running hidden (the noisy action for block 0), with the block's bias.
    pub hidden: Linear,
    /// Projects `[state; time embedding; condition]`, no bias. One matrix over the concatenation
    /// is exactly the sum of three separate linear layers (`W [s; e; c] = W_s s + W_e e + W_c c`),
    /// computed in one product. `None` when only the first block is conditioned.
    pub context: Option<Linear>,
}

/// The MLP temporal U-Net: blocks of widths going down then up (512-256-128-256-512), each the
/// sum of separate projections of the running hidden, the state, the timestep embedding and the
/// condition, through Mish; skip connections add block `n−1−j`'s output to block j's for the
/// second half (`h4 += h2`, `h5 += h1`); a last linear layer outputs ε (action dim).
#[derive(Clone, Debug)]
pub struct Denoiser {
    pub blocks: Vec<DenoiserBlock>,
    pub out: Linear,
    pub skips: bool,
}

impl Denoiser {
    /// `ctx_dim = state + time_hidden + cond`. Weights at `{vb}.blocks.{j}.hidden`,
    /// `{vb}.blocks.{j}.context`, `{vb}.out`.
    pub fn new(
        action_dim: usize,
        ctx_dim: usize,
        widths: &[usize],
        condition_every_block: bool,
        skips: bool,
        vb: VarBuilder,
    ) -> Result<Self> {
        if widths.is_empty() {
            candle_core::bail!("the denoiser needs at least one block width");
        }
        let mut blocks = Vec::with_capacity(widths.len());
        let mut prev = action_dim;
        for (j, &w) in widths.iter().enumerate() {
            let bvb = vb.pp("blocks").pp(j.to_string());
            let hidden = Linear::new(prev, w, bvb.pp("hidden"))?;
            let context = if j == 0 || condition_every_block {
                Some(Linear::with_bias(ctx_dim, w, false, bvb.pp("context"))?)
            } else {
                None
            };
            blocks.push(DenoiserBlock { hidden, context });
            prev = w;
        }
        let out = Linear::new(prev, action_dim, vb.pp("out"))?;
        Ok(Denoiser { blocks, out, skips })
    }

    /// The block whose output is added to block `j`'s, if any.
    pub fn skip_source(n: usize, j: usize) -> Option<usize> {
        let src = n - 1 - j;
        (src < j).then_some(src)
    }

    /// `x_t`: (B, A), `ctx`: (B, state + time + cond) -> ε̂: (B, A).
    pub fn forward(&self, x_t: &Tensor, ctx: &Tensor) -> Result<Tensor> {
        let n = self.blocks.len();
        let mut outs: Vec<Tensor> = Vec::with_capacity(n);
        let mut h = x_t.clone();
        for (j, b) in self.blocks.iter().enumerate() {
            let mut pre = b.hidden.forward(&h)?; // (B, w_j)
            if let Some(c) = &b.context {
                pre = (pre + c.forward(ctx)?)?;
            }
            let mut y = mish(&pre)?;
            if self.skips {
                if let Some(src) = Self::skip_source(n, j) {
                    y = (y + &outs[src])?;
                }
            }
            outs.push(y.clone());
            h = y;
        }
        self.out.forward(&h)
    }

    /// A detached copy (see [`Linear::snapshot`]).
    pub fn snapshot(&self) -> Result<Self> {
        let mut blocks = Vec::with_capacity(self.blocks.len());
        for b in &self.blocks {
            blocks.push(DenoiserBlock {
                hidden: b.hidden.snapshot()?,
                context: b.context.as_ref().map(Linear::snapshot).transpose()?,
            });
        }
        Ok(Denoiser {
            blocks,
            out: self.out.snapshot()?,
            skips: self.skips,
        })
    }
}

/// How actions are represented for diffusion.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind", deny_unknown_fields)]
pub enum ActionSpec {
    /// n discrete actions: the one-hot vector mapped to {−1, 1}; the policy acts by argmax.
    Discrete { n: usize },
    /// Continuous actions min-max normalised to [−1, 1] with the dataset's per-dimension range.
    Continuous { min: Vec<f32>, max: Vec<f32> },
}

impl Default for ActionSpec {
    fn default() -> Self {
        ActionSpec::Discrete { n: 7 }
    }
}

impl ActionSpec {
    /// Dimension of the diffused vector.
    pub fn dim(&self) -> usize {
        match self {
            ActionSpec::Discrete { n } => *n,
            ActionSpec::Continuous { min, .. } => min.len(),
        }
    }

    /// The per-dimension min and max of continuous actions (rows of width `dim`).
    pub fn fit_continuous(actions: &[f32], dim: usize) -> ActionSpec {
        let mut min = vec![f32::INFINITY; dim];
        let mut max = vec![f32::NEG_INFINITY; dim];
        for row in actions.chunks_exact(dim) {
            for j in 0..dim {
                min[j] = min[j].min(row[j]);
                max[j] = max[j].max(row[j]);
            }
        }
        ActionSpec::Continuous { min, max }
    }

    /// Discrete actions -> {−1, 1} one-hot rows (B · n). An index ≥ n is an error.
    pub fn encode_discrete(&self, actions: &[u8]) -> std::result::Result<Vec<f32>, String> {
        let n = match self {
            ActionSpec::Discrete { n } => *n,
            _ => return Err("discrete actions given to a continuous action space".into()),
        };
        let mut out = vec![-1f32; actions.len() * n];
        for (i, &a) in actions.iter().enumerate() {
            if a as usize >= n {
                return Err(format!(
                    "action {a} at step {i} is out of range (expected 0..{n})"
                ));
            }
            out[i * n + a as usize] = 1.0;
        }
        Ok(out)
    }

    /// Continuous actions (rows of width dim) -> [−1, 1] (a constant dimension maps to 0).
    pub fn encode_continuous(&self, actions: &[f32]) -> std::result::Result<Vec<f32>, String> {
        let (min, max) = match self {
            ActionSpec::Continuous { min, max } => (min, max),
            _ => return Err("continuous actions given to a discrete action space".into()),
        };
        let d = min.len();
        if d == 0 || !actions.len().is_multiple_of(d) {
            return Err(format!(
                "{} values are not rows of width {d}",
                actions.len()
            ));
        }
        let mut out = vec![0f32; actions.len()];
        for (i, (o, &a)) in out.iter_mut().zip(actions).enumerate() {
            if !a.is_finite() {
                return Err(format!("non-finite action value at position {i}"));
            }
            let (lo, hi) = (min[i % d], max[i % d]);
            *o = if hi > lo {
                2.0 * (a - lo) / (hi - lo) - 1.0
            } else {
                0.0
            };
        }
        Ok(out)
    }

    /// A denoised row -> the action: argmax for discrete spaces (returned as `[index]`), the
    /// denormalised vector for continuous ones.
    pub fn decode(&self, row: &[f32]) -> Vec<f32> {
        match self {
            ActionSpec::Discrete { .. } => vec![argmax(row) as f32],
            ActionSpec::Continuous { min, max } => row
                .iter()
                .zip(min.iter().zip(max))
                .map(|(&x, (&lo, &hi))| lo + (x.clamp(-1.0, 1.0) + 1.0) * 0.5 * (hi - lo))
                .collect(),
        }
    }
}

/// Index of the largest value (the first on ties; NaN never wins).
pub fn argmax(row: &[f32]) -> usize {
    let mut best = (f32::NEG_INFINITY, 0);
    for (i, &v) in row.iter().enumerate() {
        if v > best.0 {
            best = (v, i);
        }
    }
    best.1
}

/// The inference sampler.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind", deny_unknown_fields)]
pub enum SamplerSpec {
    /// DDPM ancestral sampling over all T steps.
    Ddpm,
    /// DDIM with `steps` steps (`eta` = 0: deterministic after the initial noise).
    Ddim { steps: usize, eta: f64 },
}

impl Default for SamplerSpec {
    fn default() -> Self {
        SamplerSpec::Ddim {
            steps: 10,
            eta: 0.0,
        }
    }
}

fn predict_x0(ab: f64, x: f32, eps: f32, clip: bool) -> f64 {
    let x0 = (x as f64 - (1.0 - ab).sqrt() * eps as f64) / ab.sqrt();
    if clip {
        x0.clamp(-1.0, 1.0)
    } else {
        x0
    }
}

/// DDPM (diffusers' `DDPMScheduler.step`, ε prediction, "fixed_small" variance): from
/// `x_T ~ N(0, I)`, for t = T−1..0: `x̂_0 = (x_t − √(1−ᾱ_t) ε̂) / √ᾱ_t` (clipped to [−1, 1]
/// when `clip_sample`), `x_{t−1} = c_0 x̂_0 + c_t x_t + σ_t z` with
/// `c_0 = √ᾱ_{t−1} β_t / (1−ᾱ_t)`, `c_t = √α_t (1−ᾱ_{t−1}) / (1−ᾱ_t)`,
/// `σ_t² = (1−ᾱ_{t−1}) / (1−ᾱ_t) β_t` (no noise at t = 0).
#[derive(Clone, Copy, Debug)]
pub struct DdpmSampler {
    pub clip_sample: bool,
}

impl DdpmSampler {
    /// Samples `rows` rows of width `dim`; `eps(x_t, t)` returns ε̂ for the whole batch.
    pub fn sample<F>(
        &self,
        sched: &NoiseSchedule,
        rows: usize,
        dim: usize,
        rng: &mut ModelRng,
        mut eps: F,
    ) -> Result<Vec<f32>>
    where
        F: FnMut(&[f32], usize) -> Result<Vec<f32>>,
    {
        let mut x = vec![0f32; rows * dim];
        rng.fill_normal(&mut x);
        for t in (0..sched.steps()).rev() {
            let e = eps(&x, t)?;
            self.step(sched, t, &mut x, &e, rng);
        }
        Ok(x)
    }

    /// One reverse step at `t`, in place.
    pub fn step(
        &self,
        sched: &NoiseSchedule,
        t: usize,
        x: &mut [f32],
        e: &[f32],
        rng: &mut ModelRng,
    ) {
        let ab = sched.alphas_cumprod[t];
        let ab_prev = if t > 0 {
            sched.alphas_cumprod[t - 1]
        } else {
            1.0
        };
        let alpha = ab / ab_prev;
        let beta = 1.0 - alpha;
        let c0 = ab_prev.sqrt() * beta / (1.0 - ab);
        let ct = alpha.sqrt() * (1.0 - ab_prev) / (1.0 - ab);
        let sigma = if t > 0 {
            ((1.0 - ab_prev) / (1.0 - ab) * beta).max(1e-20).sqrt()
        } else {
            0.0
        };
        for (xv, &ev) in x.iter_mut().zip(e) {
            let x0 = predict_x0(ab, *xv, ev, self.clip_sample);
            let mut v = c0 * x0 + ct * *xv as f64;
            if t > 0 {
                v += sigma * rng.normal();
            }
            *xv = v as f32;
        }
    }
}

/// DDIM (diffusers' `DDIMScheduler.step`, "leading" spacing, `set_alpha_to_one`): n timesteps
/// `t_k = k · ⌊T/n⌋` visited downwards; `x̂_0` as DDPM (clipped), then
/// `x_prev = √ᾱ_prev x̂_0 + √(1 − ᾱ_prev − σ²) ε̂ + σ z`,
/// `σ = η √((1−ᾱ_prev)/(1−ᾱ_t) (1 − ᾱ_t/ᾱ_prev))`; with η = 0 the path is deterministic.
#[derive(Clone, Copy, Debug)]
pub struct DdimSampler {
    pub steps: usize,
    pub eta: f64,
    pub clip_sample: bool,
}

impl DdimSampler {
    /// The timesteps visited, in order.
    pub fn timesteps(&self, train_steps: usize) -> Vec<usize> {
        let n = self.steps.clamp(1, train_steps);
        let ratio = train_steps / n;
        (0..n).rev().map(|k| k * ratio).collect()
    }

    /// Samples `rows` rows of width `dim`; `eps(x_t, t)` returns ε̂ for the whole batch.
    pub fn sample<F>(
        &self,
        sched: &NoiseSchedule,
        rows: usize,
        dim: usize,
        rng: &mut ModelRng,
        mut eps: F,
    ) -> Result<Vec<f32>>
    where
        F: FnMut(&[f32], usize) -> Result<Vec<f32>>,
    {
        let t_steps = sched.steps();
        let ratio = t_steps / self.steps.clamp(1, t_steps);
        let mut x = vec![0f32; rows * dim];
        rng.fill_normal(&mut x);
        for t in self.timesteps(t_steps) {
            let e = eps(&x, t)?;
            let ab = sched.alphas_cumprod[t];
            let ab_prev = if t >= ratio {
                sched.alphas_cumprod[t - ratio]
            } else {
                1.0
            };
            let var = (1.0 - ab_prev) / (1.0 - ab) * (1.0 - ab / ab_prev);
            let sigma = self.eta * var.max(0.0).sqrt();
            let dir = (1.0 - ab_prev - sigma * sigma).max(0.0).sqrt();
            for (xv, &ev) in x.iter_mut().zip(&e) {
                let x0 = predict_x0(ab, *xv, ev, self.clip_sample);
                let mut v = ab_prev.sqrt() * x0 + dir * ev as f64;
                if sigma > 0.0 {
                    v += sigma * rng.normal();
                }
                *xv = v as f32;
            }
        }
        Ok(x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_matches_closed_form() {
        for steps in [1usize, 10, 50, 100] {
            let s = NoiseSchedule::new(BetaSchedule::SquaredcosCapV2, steps);
            assert_eq!(s.steps(), steps);
            for t in 0..steps {
                let beta = 1.0
                    - squaredcos_alpha_bar((t + 1) as f64 / steps as f64)
                        / squaredcos_alpha_bar(t as f64 / steps as f64);
                assert!((s.betas[t] - beta.min(0.999)).abs() < 1e-15);
                // Without the cap, ᾱ_t telescopes to ᾱ((t+1)/T) / ᾱ(0).
                if s.betas[..=t].iter().all(|&b| b < 0.999) {
                    let closed = squaredcos_alpha_bar((t + 1) as f64 / steps as f64)
                        / squaredcos_alpha_bar(0.0);
                    assert!((s.alphas_cumprod[t] - closed).abs() < 1e-12, "t={t}");
                }
            }
            assert!(s.betas.iter().all(|&b| b > 0.0 && b <= 0.999));
        }
        // The last β of the cosine schedule hits the 0.999 cap.
        let s = NoiseSchedule::new(BetaSchedule::SquaredcosCapV2, 50);
        assert_eq!(s.betas[49], 0.999);
        // diffusers' betas[0] for T = 50 (computed with its formula in Python).
        assert!(
            (s.betas[0] - 0.001_747_513_5).abs() < 1e-9,
            "{}",
            s.betas[0]
        );
        assert!(s.alphas_cumprod.windows(2).all(|w| w[1] < w[0]));
    }

    #[test]
    fn add_noise_formula() {
        let s = NoiseSchedule::new(BetaSchedule::SquaredcosCapV2, 50);
        let x0 = [1.0f32, -1.0, 0.5, 0.25];
        let e = [0.3f32, -0.2, 1.0, 2.0];
        let xt = s.add_noise(&x0, &e, &[0, 49], 2);
        let (a0, a1) = (s.alphas_cumprod[0], s.alphas_cumprod[49]);
        assert!((xt[0] as f64 - (a0.sqrt() * 1.0 + (1.0 - a0).sqrt() * 0.3)).abs() < 1e-6);
        assert!((xt[3] as f64 - (a1.sqrt() * 0.25 + (1.0 - a1).sqrt() * 2.0)).abs() < 1e-6);
    }

    /// An oracle that knows x0 returns the true ε of x_t, so x̂_0 = x0 at every step: DDPM and
    /// DDIM must both land on x0.
    #[test]
    fn samplers_recover_x0_with_true_epsilon() {
        let sched = NoiseSchedule::new(BetaSchedule::SquaredcosCapV2, 50);
        let x0: Vec<f32> = vec![1.0, -1.0, -1.0, 0.3, -0.7, 0.0];
        let oracle = |x: &[f32], t: usize| -> Result<Vec<f32>> {
            let ab = sched.alphas_cumprod[t];
            Ok(x.iter()
                .zip(&x0)
                .map(|(&xt, &a)| ((xt as f64 - ab.sqrt() * a as f64) / (1.0 - ab).sqrt()) as f32)
                .collect())
        };
        for clip in [true, false] {
            let ddpm = DdpmSampler { clip_sample: clip }
                .sample(&sched, 2, 3, &mut ModelRng::new(3), oracle)
                .unwrap();
            for steps in [1, 10, 50] {
                let ddim = DdimSampler {
                    steps,
                    eta: 0.0,
                    clip_sample: clip,
                }
                .sample(&sched, 2, 3, &mut ModelRng::new(3), oracle)
                .unwrap();
                for i in 0..6 {
                    assert!(
                        (ddim[i] - x0[i]).abs() < 1e-3,
                        "ddim {steps} {i}: {}",
                        ddim[i]
                    );
                }
            }
            for i in 0..6 {
                assert!((ddpm[i] - x0[i]).abs() < 1e-3, "ddpm {i}: {}", ddpm[i]);
            }
        }
    }

    /// DDIM with n = T and η = 1 is DDPM (Song et al. 2021): same posterior mean and variance at
    /// every step, so with the same noise stream and any denoiser the paths coincide.
    #[test]
    fn ddim_full_steps_eta_one_equals_ddpm() {
        let sched = NoiseSchedule::new(BetaSchedule::SquaredcosCapV2, 50);
        let model = |x: &[f32], t: usize| -> Result<Vec<f32>> {
            Ok(x.iter()
                .enumerate()
                .map(|(i, &v)| 0.3 * v + 0.01 * (t as f32) - 0.05 * i as f32)
                .collect())
        };
        let a = DdpmSampler { clip_sample: false }
            .sample(&sched, 3, 2, &mut ModelRng::new(11), model)
            .unwrap();
        let b = DdimSampler {
            steps: 50,
            eta: 1.0,
            clip_sample: false,
        }
        .sample(&sched, 3, 2, &mut ModelRng::new(11), model)
        .unwrap();
        for i in 0..6 {
            assert!(
                (a[i] - b[i]).abs() < 1e-4 * (1.0 + a[i].abs()),
                "{i}: {} vs {}",
                a[i],
                b[i]
            );
        }
        // and η = 0 is deterministic given the initial noise
        let c = DdimSampler {
            steps: 10,
            eta: 0.0,
            clip_sample: true,
        }
        .sample(&sched, 3, 2, &mut ModelRng::new(11), model)
        .unwrap();
        let d = DdimSampler {
            steps: 10,
            eta: 0.0,
            clip_sample: true,
        }
        .sample(&sched, 3, 2, &mut ModelRng::new(11), model)
        .unwrap();
        assert_eq!(c, d);
        assert_eq!(
            DdimSampler {
                steps: 10,
                eta: 0.0,
                clip_sample: true
            }
            .timesteps(50),
            vec![45, 40, 35, 30, 25, 20, 15, 10, 5, 0]
        );
    }

    #[test]
    fn action_codec() {
        let spec = ActionSpec::Discrete { n: 3 };
        assert_eq!(
            spec.encode_discrete(&[2, 0]).unwrap(),
            vec![-1., -1., 1., 1., -1., -1.]
        );
        assert!(spec.encode_discrete(&[3]).is_err());
        assert_eq!(spec.decode(&[0.1, 0.7, -0.2]), vec![1.0]);
        let c = ActionSpec::fit_continuous(&[0.0, 10.0, 2.0, 30.0], 2);
        let e = c.encode_continuous(&[1.0, 20.0]).unwrap();
        assert_eq!(e, vec![0.0, 0.0]);
        assert_eq!(c.decode(&[1.0, -1.0]), vec![2.0, 10.0]);
        assert!(c.encode_continuous(&[f32::NAN, 1.0]).is_err());
    }

    #[test]
    fn sinusoid() {
        let e = sinusoidal_embedding(&[0, 3], 8);
        assert_eq!(&e[..8], &[0., 0., 0., 0., 1., 1., 1., 1.]);
        assert!((e[8] - (3f32).sin()).abs() < 1e-6);
        assert!((e[12] - (3f32).cos()).abs() < 1e-6);
    }
}
