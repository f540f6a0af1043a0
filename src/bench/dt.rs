//! Timing harness of the Decision-Transformer policy (`lcsd bench train --workload dt`): ms per
//! training step and per action of `lang-dt` with LISA's sizes (context K 10, width 128, 1
//! layer, 4 heads), on synthetic batches ([`Batch::synthetic`]).
//!
//! **Training step**: what `lcsd train` runs for a DT preset, on candle's autograd (the DT has no
//! fused step): every trajectory of the batch cut into K-step windows from its start
//! ([`Batch::dt_windows`]), the transformer over all the windows at once with dropout, the
//! cross-entropy of the taken actions, backward and AdamW. A batch is the trainer's: whole
//! trajectories up to a number of transitions ([`DtBatchShape`]); the default shapes are the
//! trainer's default (256 transitions, here in trajectories of 64 steps: GoToSeq's
//! demonstrations average 69) and 64 and 512 full windows (LISA's batch is 512 windows of K).
//!
//! **Action**: one [`Policy::act_slices`] call at batch 1 and 64 on the rolling context the
//! evaluator keeps: each tracker already holds K − 1 steps, so every timed action reads a full
//! window of K steps (the steady state of an episode); the most likely action is taken.
//!
//! **Threads**: candle splits each matmul over `RAYON_NUM_THREADS` tasks on the current rayon
//! pool and runs its other operations on the calling thread. [`with_candle_threads`] sets both
//! for a thread count, so that one process measures 1 and 2 threads.

use super::model::{time, ActFigure, Timing};
use crate::eval::sampler::action_choice_name;
use crate::model::{
    Batch, Method, Model, ModelConfig, ModelError, ModelRng, Result, SamplerSpec, SkillTracker,
};
use serde::Serialize;

/// A training batch of the trainer's kind: `transitions` steps in whole trajectories of
/// `traj_len` steps (the last one shorter when it does not divide).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct DtBatchShape {
    pub transitions: usize,
    pub traj_len: usize,
}

impl DtBatchShape {
    /// The K-step windows the trainer cuts this batch into ([`Batch::dt_windows`]).
    pub fn windows(&self, context: usize) -> usize {
        let k = context.max(1).min(self.traj_len.max(1));
        let full = self.transitions / self.traj_len.max(1);
        let rest = self.transitions % self.traj_len.max(1);
        full * self.traj_len.max(1).div_ceil(k) + rest.div_ceil(k)
    }
}

/// What [`run`] measures.
#[derive(Clone, Debug)]
pub struct DtBenchConfig {
    /// Training batches.
    pub batches: Vec<DtBatchShape>,
    /// Thread counts for the training step and the actions.
    pub threads: Vec<usize>,
    /// Inference batch sizes (the issue: 1 and 64).
    pub act_batches: Vec<usize>,
    /// Timed runs per figure (the median is reported).
    pub repeats: usize,
}

impl Default for DtBenchConfig {
    fn default() -> Self {
        DtBenchConfig {
            batches: vec![
                DtBatchShape {
                    transitions: 256,
                    traj_len: 64,
                },
                DtBatchShape {
                    transitions: 640,
                    traj_len: 40,
                },
                DtBatchShape {
                    transitions: 5120,
                    traj_len: 40,
                },
            ],
            threads: vec![1, 2],
            act_batches: vec![1, 64],
            repeats: 5,
        }
    }
}

/// A training-step figure of the DT.
#[derive(Clone, Debug, Serialize)]
pub struct DtTrainFigure {
    pub threads: usize,
    /// Steps in the batch.
    pub transitions: usize,
    /// Steps per trajectory.
    pub traj_len: usize,
    /// K-step windows the batch is cut into (each padded to the same width).
    pub windows: usize,
    pub ms_per_step: Timing,
    /// Transitions per second at the median.
    pub transitions_per_s: f64,
}

/// Everything [`run`] measured, ready for `--json`.
#[derive(Clone, Debug, Serialize)]
pub struct DtBenchReport {
    pub workload: String,
    pub method: String,
    pub params: usize,
    /// Context K, width, layers, heads.
    pub context: usize,
    pub hidden: usize,
    pub layers: usize,
    pub heads: usize,
    pub train: Vec<DtTrainFigure>,
    /// `sampler` names the DT's action choice (the most likely action).
    pub act: Vec<ActFigure>,
    /// `/proc/loadavg` (1, 5, 15 minutes) when the timings started and ended: above the
    /// number of cores, other processes shared them and the figures are slower than the
    /// machine's.
    pub load_average_before: Option<[f64; 3]>,
    pub load_average_after: Option<[f64; 3]>,
    pub cores: usize,
}

/// The DT workload: `lang-dt` on BabyAI with LISA's sizes ([`ModelConfig::babyai`]).
pub fn workload() -> ModelConfig {
    ModelConfig::babyai(Method::LangDt)
}

/// Runs `f` with candle's CPU operations on `threads` threads: a rayon pool of that size and
/// `RAYON_NUM_THREADS` (which candle reads at every matmul) set to it, restored afterwards.
pub fn with_candle_threads<T: Send>(
    threads: usize,
    f: impl FnOnce() -> Result<T> + Send,
) -> Result<T> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .map_err(|e| ModelError::Batch(format!("cannot start {threads} threads: {e}")))?;
    let _candle = crate::model::fused::CandleThreads::set(threads);
    pool.install(f)
}

fn require_dt(cfg: &ModelConfig) -> Result<()> {
    if cfg.method.uses_dt() {
        Ok(())
    } else {
        Err(ModelError::config(
            "method",
            format!("{} is not a Decision-Transformer preset", cfg.method),
        ))
    }
}

/// ms per DT training step (loss, backward, AdamW) on `batch`, in the calling thread's setting
/// (see [`with_candle_threads`]).
pub fn time_dt_train_step(
    cfg: &ModelConfig,
    batch: &Batch,
    repeats: usize,
    inner: usize,
) -> Result<Timing> {
    require_dt(cfg)?;
    let mut model = Model::init(cfg, 0)?;
    let mut opt = model.optimizer()?;
    let mut rng = ModelRng::new(1);
    let mut it = 0u64;
    time(2, repeats, inner, || {
        it += 1;
        model.train_step(batch, &mut opt, &mut rng, it, 0)?;
        Ok(())
    })
}

/// ms per DT action at batch `b` on a full context (each tracker holding K − 1 steps), the
/// evaluator's rolling path.
pub fn time_dt_act(cfg: &ModelConfig, b: usize, repeats: usize, inner: usize) -> Result<Timing> {
    require_dt(cfg)?;
    let policy = Model::init(cfg, 0)?.policy()?;
    let mut rng = ModelRng::new(2);
    let obs: Vec<f32> = (0..b * cfg.state_dim)
        .map(|_| rng.below(11) as f32 / 10.0)
        .collect();
    let text: Vec<f32> = (0..b * cfg.text_dim)
        .map(|_| rng.normal() as f32 * 0.05)
        .collect();
    let sampler = SamplerSpec::default();
    let mut trackers = vec![SkillTracker::new(); b];
    for _ in 1..cfg.dt.context {
        policy.act_slices(&obs, &text, &mut trackers, &sampler, &mut rng)?;
    }
    time(2, repeats, inner, || {
        policy.act_slices(&obs, &text, &mut trackers, &sampler, &mut rng)?;
        Ok(())
    })
}

/// Times the DT training step for each batch shape and the action for each batch size, on
/// each thread count.
pub fn run(workload: &str, cfg: &ModelConfig, opts: &DtBenchConfig) -> Result<DtBenchReport> {
    require_dt(cfg)?;
    let params = Model::init(cfg, 0)?.num_params();
    let load_average_before = super::load_average();
    let mut train = Vec::new();
    for &threads in &opts.threads {
        for shape in &opts.batches {
            let batch = Batch::synthetic(cfg, shape.transitions, shape.traj_len, 0)?;
            let inner = if shape.transitions <= 1024 { 3 } else { 1 };
            let t = with_candle_threads(threads, || {
                time_dt_train_step(cfg, &batch, opts.repeats, inner)
            })?;
            train.push(DtTrainFigure {
                threads,
                transitions: shape.transitions,
                traj_len: shape.traj_len,
                windows: shape.windows(cfg.dt.context),
                transitions_per_s: shape.transitions as f64 / (t.median_ms / 1e3),
                ms_per_step: t,
            });
        }
    }
    let mut act = Vec::new();
    for &threads in &opts.threads {
        for &b in &opts.act_batches {
            let inner = if b <= 4 { 20 } else { 3 };
            let t = with_candle_threads(threads, || time_dt_act(cfg, b, opts.repeats, inner))?;
            act.push(ActFigure {
                threads,
                batch: b,
                sampler: action_choice_name(cfg, &cfg.sampler),
                ms_per_action: t,
                speed: None,
            });
        }
    }
    Ok(DtBenchReport {
        workload: workload.to_string(),
        method: cfg.method.to_string(),
        params,
        context: cfg.dt.context,
        hidden: cfg.dt.hidden,
        layers: cfg.dt.layers,
        heads: cfg.dt.heads,
        train,
        act,
        load_average_before,
        load_average_after: super::load_average(),
        cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{ActionSpec, DtConfig, ObsSpec};

    fn tiny() -> ModelConfig {
        let mut cfg = ModelConfig::babyai(Method::LangDt);
        cfg.obs = ObsSpec::State { dim: 6 };
        cfg.state_dim = 6;
        cfg.text_dim = 8;
        cfg.action = ActionSpec::Discrete { n: 3 };
        cfg.dt = DtConfig {
            context: 3,
            hidden: 8,
            layers: 1,
            heads: 2,
            dropout: 0.1,
            max_timestep: 64,
        };
        cfg
    }

    /// Issue 13 item 5: the window count the report states is the trainer's
    /// ([`Batch::dt_windows`]) for every default shape and a few ragged ones.
    #[test]
    fn the_stated_window_count_is_the_trainers_item5() -> Result<()> {
        let cfg = workload();
        let mut shapes = DtBenchConfig::default().batches;
        shapes.extend([
            DtBatchShape {
                transitions: 25,
                traj_len: 7,
            },
            DtBatchShape {
                transitions: 9,
                traj_len: 20,
            },
        ]);
        for s in shapes {
            let b = Batch::synthetic(&cfg, s.transitions, s.traj_len, 0)?;
            assert_eq!(
                s.windows(cfg.dt.context),
                b.dt_windows(cfg.dt.context).windows,
                "{s:?}"
            );
        }
        let lisa = DtBatchShape {
            transitions: 5120,
            traj_len: 40,
        };
        assert_eq!(lisa.windows(10), 512);
        Ok(())
    }

    /// Issue 13 item 5: the DT report times a real training step and action (positive, one
    /// figure per shape, batch and thread count), names the DT's action choice and refuses a
    /// diffusion configuration.
    #[test]
    fn the_dt_bench_reports_every_figure_item5() -> Result<()> {
        let cfg = tiny();
        let opts = DtBenchConfig {
            batches: vec![DtBatchShape {
                transitions: 10,
                traj_len: 4,
            }],
            threads: vec![1, 2],
            act_batches: vec![1, 3],
            repeats: 1,
        };
        let r = run("tiny-dt", &cfg, &opts)?;
        assert_eq!(r.method, "lang-dt");
        assert_eq!(r.params, Model::init(&cfg, 0)?.num_params());
        assert_eq!(r.train.len(), 2);
        assert_eq!(r.train[0].windows, 5); // trajectories of 4, 4 and 2 steps: 2 + 2 + 1 windows of 3
        assert!(r.train.iter().all(|f| f.ms_per_step.median_ms > 0.0));
        assert_eq!(r.act.len(), 4);
        assert!(r.act.iter().all(|f| f.ms_per_action.median_ms > 0.0));
        assert_eq!(r.act[0].sampler, action_choice_name(&cfg, &cfg.sampler));
        assert!(r.act[0].sampler.contains("argmax"), "{}", r.act[0].sampler);
        let v = serde_json::to_value(&r).expect("serialisable");
        assert_eq!(v["train"][1]["threads"], 2);
        let e = run("x", &ModelConfig::babyai(Method::Lcsd), &opts)
            .expect_err("a diffusion preset is refused")
            .to_string();
        assert!(e.contains("Decision-Transformer"), "{e}");
        Ok(())
    }
}
