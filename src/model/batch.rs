//! A training batch ([`Batch`]: whole trajectories or windows of them, steps flattened, with host
//! copies for the fused path) and the random part of a step ([`NoiseDraw`]).

use super::config::ModelConfig;
use super::diffusion::ActionSpec;
use super::error::{ModelError, Result};
use super::obs::ObsFeatures;
use super::rng::ModelRng;
use crate::data::EpisodeView;
use candle_core::{Device, Tensor};
use std::ops::Range;

/// A training batch of whole trajectories (or windows of them), steps flattened.
#[derive(Clone, Debug)]
pub struct Batch {
    /// Observation features: (B, S).
    pub obs: Tensor,
    /// Text embedding of each trajectory's instruction: (N, L).
    pub text: Tensor,
    /// Actions normalised to [−1, 1] (one-hot {−1, 1} for discrete): (B, A).
    pub actions: Tensor,
    /// Trajectory n holds steps `offsets[n]..offsets[n+1]` (N + 1 entries, from 0 to B).
    pub offsets: Vec<usize>,
    /// Position of each step in its episode (LISA's holding counts from the episode start).
    pub episode_steps: Vec<usize>,
    pub(crate) obs_host: Vec<f32>,
    pub(crate) text_host: Vec<f32>,
    pub(crate) actions_host: Vec<f32>,
    pub(crate) state_dim: usize,
    pub(crate) text_dim: usize,
    pub(crate) action_dim: usize,
}

fn check_finite(what: &str, v: &[f32]) -> Result<()> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(ModelError::Batch(format!(
            "non-finite value in {what} at position {i}"
        ))),
        None => Ok(()),
    }
}

impl Batch {
    /// A batch from row-major buffers: `obs` (B · state_dim), `text` (N · text_dim), `actions`
    /// (B · action_dim, already normalised), `offsets` (N + 1). Episode positions default to the
    /// step's position in its trajectory.
    pub fn new(
        state_dim: usize,
        obs: Vec<f32>,
        text_dim: usize,
        text: Vec<f32>,
        action_dim: usize,
        actions: Vec<f32>,
        offsets: Vec<usize>,
    ) -> Result<Batch> {
        if state_dim == 0 || text_dim == 0 || action_dim == 0 {
            return Err(ModelError::Batch("zero feature dimension".into()));
        }
        if !obs.len().is_multiple_of(state_dim) {
            return Err(ModelError::Batch(format!(
                "{} observation values are not rows of {state_dim}",
                obs.len()
            )));
        }
        let b = obs.len() / state_dim;
        if b == 0 {
            return Err(ModelError::Batch("empty batch (no steps)".into()));
        }
        if actions.len() != b * action_dim {
            return Err(ModelError::Batch(format!(
                "{} action values for {b} steps of dimension {action_dim}",
                actions.len()
            )));
        }
        if offsets.len() < 2 || offsets[0] != 0 || *offsets.last().unwrap() != b {
            return Err(ModelError::Batch(format!(
                "trajectory offsets must run from 0 to {b} (the step count), got {:?}",
                offsets
            )));
        }
        if offsets.windows(2).any(|w| w[1] <= w[0]) {
            return Err(ModelError::Batch(
                "every trajectory must hold at least one step (offsets strictly increasing)".into(),
            ));
        }
        let n = offsets.len() - 1;
        if text.len() != n * text_dim {
            return Err(ModelError::Batch(format!(
                "{} text values for {n} trajectories of dimension {text_dim}",
                text.len()
            )));
        }
        check_finite("observations", &obs)?;
        check_finite("text embeddings", &text)?;
        check_finite("actions", &actions)?;
        let mut episode_steps = vec![0; b];
        for w in offsets.windows(2) {
            for (i, s) in (w[0]..w[1]).enumerate() {
                episode_steps[s] = i;
            }
        }
        let dev = Device::Cpu;
        Ok(Batch {
            obs: Tensor::from_slice(&obs, (b, state_dim), &dev)?,
            text: Tensor::from_slice(&text, (n, text_dim), &dev)?,
            actions: Tensor::from_slice(&actions, (b, action_dim), &dev)?,
            offsets,
            episode_steps,
            obs_host: obs,
            text_host: text,
            actions_host: actions,
            state_dim,
            text_dim,
            action_dim,
        })
    }

    /// Sets each step's position in its episode (for windows that do not start at step 0).
    pub fn with_episode_steps(mut self, steps: Vec<usize>) -> Result<Batch> {
        if steps.len() != self.len() {
            return Err(ModelError::Batch(format!(
                "{} episode positions for {} steps",
                steps.len(),
                self.len()
            )));
        }
        self.episode_steps = steps;
        Ok(self)
    }

    /// A batch from dataset episodes: `parts[n] = (episode, step range, text embedding)`.
    pub fn from_episode_ranges(
        parts: &[(EpisodeView<'_>, Range<usize>, &[f32])],
        features: &dyn ObsFeatures,
        action: &ActionSpec,
    ) -> Result<Batch> {
        if parts.is_empty() {
            return Err(ModelError::Batch("empty batch (no trajectories)".into()));
        }
        let text_dim = parts[0].2.len();
        let (mut obs, mut text, mut acts, mut offsets, mut pos) =
            (Vec::new(), Vec::new(), Vec::new(), vec![0], Vec::new());
        for (n, (ep, range, emb)) in parts.iter().enumerate() {
            if range.end > ep.len() || range.is_empty() {
                return Err(ModelError::Batch(format!("trajectory {n} (episode {}): step range {range:?} is empty or beyond its {} steps", ep.index, ep.len())));
            }
            if emb.len() != text_dim {
                return Err(ModelError::Batch(format!(
                    "trajectory {n}: text embedding of length {}, expected {text_dim}",
                    emb.len()
                )));
            }
            obs.extend(
                features.minigrid_vec(&ep.images[range.clone()], &ep.directions[range.clone()])?,
            );
            let a = action
                .encode_discrete(&ep.actions[range.clone()])
                .map_err(|e| {
                    ModelError::Batch(format!("trajectory {n} (episode {}): {e}", ep.index))
                })?;
            acts.extend(a);
            text.extend_from_slice(emb);
            pos.extend(range.clone());
            offsets.push(offsets.last().unwrap() + range.len());
        }
        Batch::new(
            features.dim(),
            obs,
            text_dim,
            text,
            action.dim(),
            acts,
            offsets,
        )?
        .with_episode_steps(pos)
    }

    /// A batch of whole episodes, `texts[n]` the embedding of episode n's instruction.
    pub fn from_episodes(
        episodes: &[EpisodeView<'_>],
        texts: &[&[f32]],
        features: &dyn ObsFeatures,
        action: &ActionSpec,
    ) -> Result<Batch> {
        if episodes.len() != texts.len() {
            return Err(ModelError::Batch(format!(
                "{} episodes but {} text embeddings",
                episodes.len(),
                texts.len()
            )));
        }
        let parts: Vec<_> = episodes
            .iter()
            .zip(texts)
            .map(|(e, t)| (*e, 0..e.len(), *t))
            .collect();
        Self::from_episode_ranges(&parts, features, action)
    }

    /// Steps B.
    pub fn len(&self) -> usize {
        self.obs_host.len() / self.state_dim
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Trajectories N.
    pub fn num_trajectories(&self) -> usize {
        self.offsets.len() - 1
    }

    /// Trajectory index of each step.
    pub fn step_trajectory(&self) -> Vec<u32> {
        let mut out = Vec::with_capacity(self.len());
        for (n, w) in self.offsets.windows(2).enumerate() {
            out.extend(std::iter::repeat_n(n as u32, w[1] - w[0]));
        }
        out
    }

    /// Row-major `[obs; text_scale · text]` per step: (B · (S + L)), the skill encoder's input
    /// (`text_scale`: [`ModelConfig::text_input_scale`]).
    pub fn encoder_input(&self, text_scale: f32) -> Vec<f32> {
        let (s, l) = (self.state_dim, self.text_dim);
        let mut out = Vec::with_capacity(self.len() * (s + l));
        for (n, w) in self.offsets.windows(2).enumerate() {
            let t = &self.text_host[n * l..(n + 1) * l];
            for i in w[0]..w[1] {
                out.extend_from_slice(&self.obs_host[i * s..(i + 1) * s]);
                out.extend(t.iter().map(|v| v * text_scale));
            }
        }
        out
    }

    /// For LISA's holding: the steps whose encoder output picks a skill (the first step of each
    /// trajectory and every step at an episode position divisible by `horizon`), and for every
    /// step the index (into that list) of the anchor it takes its skill from.
    pub fn hold_anchors(&self, horizon: usize) -> (Vec<u32>, Vec<u32>) {
        let mut anchors = Vec::new();
        let mut of_step = Vec::with_capacity(self.len());
        for w in self.offsets.windows(2) {
            for i in w[0]..w[1] {
                if i == w[0] || self.episode_steps[i].is_multiple_of(horizon) {
                    anchors.push(i as u32);
                }
                of_step.push((anchors.len() - 1) as u32);
            }
        }
        (anchors, of_step)
    }

    /// The host copies: observations, text, actions (row-major).
    pub fn host(&self) -> (&[f32], &[f32], &[f32]) {
        (&self.obs_host, &self.text_host, &self.actions_host)
    }

    /// (state_dim, text_dim, action_dim).
    pub fn dims(&self) -> (usize, usize, usize) {
        (self.state_dim, self.text_dim, self.action_dim)
    }

    /// Checks that the batch's feature dimensions are the ones `cfg` describes.
    pub fn check_fits(&self, cfg: &ModelConfig) -> Result<()> {
        let (s, l, a) = self.dims();
        if s != cfg.state_dim {
            return Err(ModelError::Batch(format!(
                "observation features of dimension {s}, the model expects {} ({:?})",
                cfg.state_dim, cfg.obs
            )));
        }
        if l != cfg.text_dim {
            return Err(ModelError::Batch(format!(
                "text embeddings of dimension {l}, the model expects {}",
                cfg.text_dim
            )));
        }
        if a != cfg.action.dim() {
            return Err(ModelError::Batch(format!(
                "actions of dimension {a}, the model expects {}",
                cfg.action.dim()
            )));
        }
        Ok(())
    }

    /// A synthetic batch for `cfg` (benchmarks and tests): `steps` steps in trajectories of
    /// `traj_len`, observations drawn from {0, …, 10}, small random text embeddings and one-hot
    /// discrete actions, all from `seed`.
    pub fn synthetic(cfg: &ModelConfig, steps: usize, traj_len: usize, seed: u64) -> Result<Batch> {
        let mut rng = ModelRng::new(seed);
        let (s, l, a) = (cfg.state_dim, cfg.text_dim, cfg.action.dim());
        let obs: Vec<f32> = (0..steps * s).map(|_| rng.below(11) as f32).collect();
        let mut offsets = vec![0];
        while *offsets.last().unwrap() < steps {
            let next = (offsets.last().unwrap() + traj_len.max(1)).min(steps);
            offsets.push(next);
        }
        let n = offsets.len() - 1;
        let text: Vec<f32> = (0..n * l).map(|_| rng.normal() as f32 * 0.05).collect();
        let mut actions = vec![-1f32; steps * a];
        for i in 0..steps {
            actions[i * a + rng.below(a)] = 1.0;
        }
        Batch::new(s, obs, l, text, a, actions, offsets)
    }
}

/// The Decision Transformer's view of a batch ([`Batch::dt_windows`]): each trajectory cut
/// into windows of at most K steps from its start (LISA's K-step chunks), every window
/// right-padded to the same width. All vectors are window-major, `windows · width` entries.
#[derive(Clone, Debug, PartialEq)]
pub struct DtWindows {
    pub windows: usize,
    /// min(K, the longest trajectory): a context longer than every episode costs nothing.
    pub width: usize,
    /// The batch step at each slot; padding points one past the last step (`B`).
    pub index: Vec<u32>,
    /// 1 for a step, 0 for padding.
    pub weight: Vec<f32>,
    /// Episode positions (0 for padding).
    pub timesteps: Vec<u32>,
    /// The action taken (its index; 0 for padding).
    pub targets: Vec<u32>,
    /// One-hot actions in {0, 1}, `windows · width · A` (zeros for padding).
    pub actions: Vec<f32>,
}

impl Batch {
    /// The batch cut into windows of at most `k` steps (see [`DtWindows`]); discrete actions
    /// (one-hot rows, the taken action the largest entry).
    pub fn dt_windows(&self, k: usize) -> DtWindows {
        let k = k.max(1);
        let a = self.action_dim;
        let longest = self
            .offsets
            .windows(2)
            .map(|w| w[1] - w[0])
            .max()
            .unwrap_or(1);
        let width = k.min(longest);
        let mut out = DtWindows {
            windows: 0,
            width,
            index: Vec::new(),
            weight: Vec::new(),
            timesteps: Vec::new(),
            targets: Vec::new(),
            actions: Vec::new(),
        };
        for w in self.offsets.windows(2) {
            for start in (w[0]..w[1]).step_by(width) {
                out.windows += 1;
                for slot in 0..width {
                    let i = start + slot;
                    let mut onehot = vec![0f32; a];
                    if i < w[1] {
                        let row = &self.actions_host[i * a..(i + 1) * a];
                        let best = (0..a)
                            .max_by(|&x, &y| row[x].total_cmp(&row[y]).then(y.cmp(&x)))
                            .unwrap_or(0);
                        onehot[best] = 1.0;
                        out.index.push(i as u32);
                        out.weight.push(1.0);
                        out.timesteps.push(self.episode_steps[i] as u32);
                        out.targets.push(best as u32);
                    } else {
                        out.index.push(self.len() as u32);
                        out.weight.push(0.0);
                        out.timesteps.push(0);
                        out.targets.push(0);
                    }
                    out.actions.extend(onehot);
                }
            }
        }
        out
    }
}

/// The option selector's view of a batch ([`Batch::selector_episodes`]): every trajectory from
/// its start, right-padded to the longest. Vectors are trajectory-major, `trajectories · width`
/// slots.
#[derive(Clone, Debug, PartialEq)]
pub struct SelectorEpisodes {
    pub trajectories: usize,
    /// The longest trajectory's steps.
    pub width: usize,
    /// Observation features, `trajectories · width · S` (zeros for padding).
    pub states: Vec<f32>,
    /// Episode positions (0 for padding).
    pub timesteps: Vec<u32>,
    /// The slot of each batch step (B entries).
    pub slot_of_step: Vec<u32>,
}

impl Batch {
    /// The trajectories right-padded to a common width (see [`SelectorEpisodes`]).
    pub fn selector_episodes(&self) -> SelectorEpisodes {
        let s = self.state_dim;
        let n = self.num_trajectories();
        let width = self
            .offsets
            .windows(2)
            .map(|w| w[1] - w[0])
            .max()
            .unwrap_or(1);
        let mut out = SelectorEpisodes {
            trajectories: n,
            width,
            states: vec![0f32; n * width * s],
            timesteps: vec![0; n * width],
            slot_of_step: vec![0; self.len()],
        };
        for (k, w) in self.offsets.windows(2).enumerate() {
            for (j, i) in (w[0]..w[1]).enumerate() {
                let slot = k * width + j;
                out.states[slot * s..(slot + 1) * s]
                    .copy_from_slice(&self.obs_host[i * s..(i + 1) * s]);
                out.timesteps[slot] = self.episode_steps[i].min(u32::MAX as usize) as u32;
                out.slot_of_step[i] = slot as u32;
            }
        }
        out
    }
}

/// The random part of one training step: a timestep and a noise vector per step.
#[derive(Clone, Debug, PartialEq)]
pub struct NoiseDraw {
    /// t ~ U{0, …, T−1} per step.
    pub t: Vec<usize>,
    /// ε ~ N(0, I): (B · A).
    pub eps: Vec<f32>,
}

impl NoiseDraw {
    /// Timesteps first, then the noise, so the stream is fixed by (seed, B, A, T).
    pub fn draw(
        rng: &mut ModelRng,
        steps: usize,
        action_dim: usize,
        diffusion_steps: usize,
    ) -> Self {
        let t = (0..steps).map(|_| rng.below(diffusion_steps)).collect();
        let mut eps = vec![0f32; steps * action_dim];
        rng.fill_normal(&mut eps);
        NoiseDraw { t, eps }
    }
}
