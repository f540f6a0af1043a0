//! Timing harness for the model (`lcsd bench train`): ms per training step and per action,
//! medians of repeated runs, on synthetic batches ([`Batch::synthetic`]).
//!
//! [`run`] gives the figures `lcsd bench train --json` reports; the ignored tests below print
//! them (`cargo test --release --lib bench::model -- --ignored --nocapture`). Thread counts:
//! candle's matmuls (the `*_candle_*` timings) read `RAYON_NUM_THREADS` on every call, so set it
//! before running; the fused path takes its thread count as an argument.
//!
//! Measured on the 2-core development machine (Xeon, AVX-512), reference workload, batch 256,
//! medians of 3 alternating rounds against PyTorch 2.15 CPU running the same model (fused AdamW):
//! training step 15.9 ms at 2 threads with the default `gemm` build (PyTorch 16.8 ms), 11.2 ms
//! with `gemm`'s `x86-v4` feature (1.5x); DDIM-10 action at batch 1: 0.8 ms (PyTorch 2.8 ms).

use crate::model::fused::flops::{record_gemms, replay_seconds, GemmTrace};
use crate::model::{Batch, Model, ModelConfig, ModelRng, Result, SamplerSpec, SkillTracker};
use candle_core::{Device, Tensor};
use serde::Serialize;
use std::time::Instant;

/// Median and all runs, in milliseconds.
#[derive(Clone, Debug, Serialize)]
pub struct Timing {
    pub median_ms: f64,
    pub runs_ms: Vec<f64>,
}

impl Timing {
    fn from_runs(mut runs: Vec<f64>) -> Self {
        let mut s = runs.clone();
        s.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let median = if s.is_empty() { 0.0 } else { s[s.len() / 2] };
        runs.shrink_to_fit();
        Timing {
            median_ms: median,
            runs_ms: runs,
        }
    }
}

/// Times `f` `repeats` times after `warmup` calls; each run is `inner` calls (ms per call).
pub fn time<F: FnMut() -> Result<()>>(
    warmup: usize,
    repeats: usize,
    inner: usize,
    mut f: F,
) -> Result<Timing> {
    for _ in 0..warmup {
        f()?;
    }
    let mut runs = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let t0 = Instant::now();
        for _ in 0..inner {
            f()?;
        }
        runs.push(t0.elapsed().as_secs_f64() * 1e3 / inner as f64);
    }
    Ok(Timing::from_runs(runs))
}

/// ms per training step on the candle autograd path (loss, backward, fused AdamW, codebook).
pub fn time_candle_train_step(
    cfg: &ModelConfig,
    batch: &Batch,
    repeats: usize,
    inner: usize,
) -> Result<Timing> {
    let mut model = Model::init(cfg, 0)?;
    let mut opt = model.optimizer()?;
    let mut rng = ModelRng::new(1);
    let mut it = 0u64;
    time(2, repeats, inner, || {
        it += 1;
        model.train_step_candle(batch, &mut opt, &mut rng, it, 0)?;
        Ok(())
    })
}

/// ms per training step on the fused path with `threads` threads.
pub fn time_fused_train_step(
    cfg: &ModelConfig,
    batch: &Batch,
    threads: usize,
    repeats: usize,
    inner: usize,
) -> Result<Timing> {
    let mut model = Model::init(cfg, 0)?;
    let mut opt = model.optimizer()?;
    let mut rng = ModelRng::new(1);
    model.set_threads(threads);
    let mut it = 0u64;
    time(2, repeats, inner, || {
        it += 1;
        model.train_step(batch, &mut opt, &mut rng, it, 0)?;
        Ok(())
    })
}

/// `b` observations (cell values 0-10) and instruction embeddings (small normal values).
fn synthetic_inputs(cfg: &ModelConfig, b: usize, rng: &mut ModelRng) -> (Vec<f32>, Vec<f32>) {
    let obs = (0..b * cfg.state_dim)
        .map(|_| rng.below(11) as f32)
        .collect();
    let text = (0..b * cfg.text_dim)
        .map(|_| rng.normal() as f32 * 0.05)
        .collect();
    (obs, text)
}

/// ms per action on the fused inference path at batch `b` with `threads` threads.
pub fn time_fused_act(
    cfg: &ModelConfig,
    b: usize,
    sampler: SamplerSpec,
    threads: usize,
    repeats: usize,
    inner: usize,
) -> Result<Timing> {
    let model = Model::init(cfg, 0)?;
    let policy = model.policy()?.with_fused_threads(threads);
    let mut rng = ModelRng::new(2);
    let (obs, text) = synthetic_inputs(cfg, b, &mut rng);
    time(2, repeats, inner, || {
        let mut tr = vec![SkillTracker::new(); b];
        policy.act_slices(&obs, &text, &mut tr, &sampler, &mut rng)?;
        Ok(())
    })
}

/// ms per action (one sampler run) on the candle inference path at batch `b`.
pub fn time_candle_act(
    cfg: &ModelConfig,
    b: usize,
    sampler: SamplerSpec,
    repeats: usize,
    inner: usize,
) -> Result<Timing> {
    let model = Model::init(cfg, 0)?;
    let policy = model.policy()?;
    let mut rng = ModelRng::new(2);
    let (obs, text) = synthetic_inputs(cfg, b, &mut rng);
    let obs = Tensor::from_vec(obs, (b, cfg.state_dim), &Device::Cpu)?;
    let text = Tensor::from_vec(text, (b, cfg.text_dim), &Device::Cpu)?;
    time(2, repeats, inner, || {
        let mut tr = vec![SkillTracker::new(); b];
        policy.act_candle(&obs, &text, &mut tr, &sampler, &mut rng)?;
        Ok(())
    })
}

/// The GEMMs of one fused training step on `batch` (one thread, after a first step).
pub fn train_step_gemms(cfg: &ModelConfig, batch: &Batch) -> Result<GemmTrace> {
    let mut model = Model::init(cfg, 0)?;
    let mut opt = model.optimizer()?;
    let mut rng = ModelRng::new(1);
    model.set_threads(1);
    model.train_step(batch, &mut opt, &mut rng, 1, 0)?;
    let (step, calls) = record_gemms(|| model.train_step(batch, &mut opt, &mut rng, 2, 0));
    step?;
    Ok(calls)
}

/// The GEMMs of one fused action (a whole sampler run) at batch `b` (one thread).
pub fn act_gemms(cfg: &ModelConfig, b: usize, sampler: SamplerSpec) -> Result<GemmTrace> {
    let model = Model::init(cfg, 0)?;
    let policy = model.policy()?.with_fused_threads(1);
    let mut rng = ModelRng::new(2);
    let (obs, text) = synthetic_inputs(cfg, b, &mut rng);
    let mut tr = vec![SkillTracker::new(); b];
    let (act, calls) = record_gemms(|| policy.act_slices(&obs, &text, &mut tr, &sampler, &mut rng));
    act?;
    Ok(calls)
}

/// GFLOP/s that `trace` reaches replayed alone on `threads` threads (each replaying all of it).
pub fn gemm_peak_gflop_per_s(trace: &GemmTrace, threads: usize) -> f64 {
    let s = replay_seconds(trace, threads, 3, 0.2);
    if s > 0.0 {
        threads as f64 * trace.flops() / s / 1e9
    } else {
        0.0
    }
}

/// The side of the square GEMM that gives the machine's peak.
pub const SQUARE_PEAK_N: usize = 512;

/// What [`run`] measures.
#[derive(Clone, Debug)]
pub struct ModelBenchConfig {
    /// Steps per training batch (the issue: 256).
    pub batch: usize,
    /// Steps per trajectory in the synthetic batch.
    pub traj_len: usize,
    /// Thread counts for the training step and inference.
    pub threads: Vec<usize>,
    /// Inference batch sizes (the issue: 1 and 64).
    pub act_batches: Vec<usize>,
    /// Samplers to time (the issue: DDIM-10 and DDPM with all T steps).
    pub samplers: Vec<SamplerSpec>,
    /// Timed runs per figure (the median is reported).
    pub repeats: usize,
}

impl Default for ModelBenchConfig {
    fn default() -> Self {
        ModelBenchConfig {
            batch: 256,
            traj_len: 16,
            threads: vec![1, 2],
            act_batches: vec![1, 64],
            samplers: vec![
                SamplerSpec::Ddim {
                    steps: 10,
                    eta: 0.0,
                },
                SamplerSpec::Ddpm,
            ],
            repeats: 7,
        }
    }
}

/// A training-step figure.
#[derive(Clone, Debug, Serialize)]
pub struct TrainFigure {
    pub threads: usize,
    pub batch: usize,
    pub ms_per_step: Timing,
    /// Transitions per second at the median.
    pub transitions_per_s: f64,
    /// The step's GEMM FLOPs per second at the median, against the same GEMMs replayed alone.
    pub speed: Throughput,
}

/// Achieved GEMM FLOP/s against the ceiling (issue 14 item 1): [`FlopReport`] counts the
/// GEMMs of one step or action ([`crate::model::fused::flops`]); `gemm_peak_gflop_per_s` is
/// what the same GEMMs reach replayed alone with as many threads, each replaying the whole
/// one-thread list (the split of the work between threads only makes the shapes smaller).
#[derive(Clone, Debug, Serialize)]
pub struct Throughput {
    pub gflop_per_s: f64,
    pub gemm_peak_gflop_per_s: f64,
    /// `gflop_per_s / gemm_peak_gflop_per_s`.
    pub of_gemm_peak: f64,
}

impl Throughput {
    fn new(flops: f64, ms: f64, peak_gflop_per_s: f64) -> Self {
        let gflop_per_s = flops / (ms / 1e3) / 1e9;
        Throughput {
            gflop_per_s,
            gemm_peak_gflop_per_s: peak_gflop_per_s,
            of_gemm_peak: if peak_gflop_per_s > 0.0 {
                gflop_per_s / peak_gflop_per_s
            } else {
                0.0
            },
        }
    }
}

/// The FLOP counts behind the [`Throughput`] figures and the machine's GEMM peak.
#[derive(Clone, Debug, Serialize)]
pub struct FlopReport {
    /// GEMM FLOPs of one training step (forward, backward; AdamW and the elementwise passes are
    /// not counted), in GFLOP.
    pub train_step_gflop: f64,
    pub train_step_gemm_calls: usize,
    pub act: Vec<ActFlops>,
    /// A square GEMM of side `n` on every thread at once: the kernel's best case here.
    pub square_gemm: Vec<SquarePeak>,
}

#[derive(Clone, Debug, Serialize)]
pub struct ActFlops {
    pub batch: usize,
    pub sampler: String,
    pub gflop: f64,
    pub gemm_calls: usize,
}

#[derive(Clone, Debug, Serialize)]
pub struct SquarePeak {
    pub threads: usize,
    pub n: usize,
    pub gflop_per_s: f64,
}

/// An inference figure: one action (a full sampler run) for a batch of observations.
#[derive(Clone, Debug, Serialize)]
pub struct ActFigure {
    pub threads: usize,
    pub batch: usize,
    /// `"DDIM-10"`, `"DDPM-50"`, ...
    pub sampler: String,
    pub ms_per_action: Timing,
    /// The fused path's GEMM throughput (none for the DT, whose actions run on candle).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub speed: Option<Throughput>,
}

/// Everything [`run`] measured, ready for `--json`.
#[derive(Clone, Debug, Serialize)]
pub struct ModelBenchReport {
    pub workload: String,
    pub method: String,
    pub params: usize,
    pub train: Vec<TrainFigure>,
    pub act: Vec<ActFigure>,
    pub flops: FlopReport,
    /// `/proc/loadavg` when the timings started and ended ([`super::load_average`]; see
    /// [`super::busy_note`]).
    pub load_average_before: Option<[f64; 3]>,
    pub load_average_after: Option<[f64; 3]>,
}

/// The sampler's name in reports.
pub fn sampler_name(s: &SamplerSpec, diffusion_steps: usize) -> String {
    match s {
        SamplerSpec::Ddpm => format!("DDPM-{diffusion_steps}"),
        SamplerSpec::Ddim { steps, .. } => format!("DDIM-{steps}"),
    }
}

/// Times the fused training step (forward, backward, AdamW, codebook bookkeeping) and fused
/// inference of `cfg` on synthetic data.
pub fn run(workload: &str, cfg: &ModelConfig, opts: &ModelBenchConfig) -> Result<ModelBenchReport> {
    let batch = Batch::synthetic(cfg, opts.batch, opts.traj_len, 0)?;
    let params = Model::init(cfg, 0)?.num_params();
    let load_average_before = super::load_average();
    let train_calls = train_step_gemms(cfg, &batch)?;
    let train_flops = train_calls.flops();
    let mut train = Vec::new();
    for &threads in &opts.threads {
        let t = time_fused_train_step(cfg, &batch, threads, opts.repeats, 5)?;
        let tps = opts.batch as f64 / (t.median_ms / 1e3);
        let peak = gemm_peak_gflop_per_s(&train_calls, threads);
        train.push(TrainFigure {
            threads,
            batch: opts.batch,
            speed: Throughput::new(train_flops, t.median_ms, peak),
            ms_per_step: t,
            transitions_per_s: tps,
        });
    }
    let mut act = Vec::new();
    let mut act_flops = Vec::new();
    for &b in &opts.act_batches {
        for s in &opts.samplers {
            let calls = act_gemms(cfg, b, *s)?;
            let flops = calls.flops();
            act_flops.push(ActFlops {
                batch: b,
                sampler: sampler_name(s, cfg.diffusion_steps),
                gflop: flops / 1e9,
                gemm_calls: calls.len(),
            });
            for &threads in &opts.threads {
                let inner = if b <= 4 { 20 } else { 2 };
                let t = time_fused_act(cfg, b, *s, threads, opts.repeats, inner)?;
                let peak = gemm_peak_gflop_per_s(&calls, threads);
                act.push(ActFigure {
                    threads,
                    batch: b,
                    sampler: sampler_name(s, cfg.diffusion_steps),
                    speed: Some(Throughput::new(flops, t.median_ms, peak)),
                    ms_per_action: t,
                });
            }
        }
    }
    act.sort_by_key(|f| f.threads);
    let square_gemm = opts
        .threads
        .iter()
        .map(|&threads| SquarePeak {
            threads,
            n: SQUARE_PEAK_N,
            gflop_per_s: gemm_peak_gflop_per_s(&GemmTrace::square(SQUARE_PEAK_N), threads),
        })
        .collect();
    Ok(ModelBenchReport {
        workload: workload.to_string(),
        method: cfg.method.to_string(),
        params,
        train,
        act,
        flops: FlopReport {
            train_step_gflop: train_flops / 1e9,
            train_step_gemm_calls: train_calls.len(),
            act: act_flops,
            square_gemm,
        },
        load_average_before,
        load_average_after: super::load_average(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{ActionSpec, Method, ObsSpec};

    /// Issue 11 item 6: `lcsd bench train` prints [`run`]'s report as JSON; moving the
    /// harness to `bench::model` keeps its fields (and the figures are positive).
    #[test]
    fn the_bench_report_keeps_its_json_fields_item6() -> Result<()> {
        let mut cfg = ModelConfig::babyai(Method::Lcsd);
        cfg.obs = ObsSpec::State { dim: 6 };
        cfg.state_dim = 6;
        cfg.text_dim = 8;
        cfg.action = ActionSpec::Discrete { n: 3 };
        cfg.encoder_hidden = vec![8];
        cfg.decoder_hidden = vec![8, 8];
        cfg.recon_options = 2;
        cfg.time_hidden = 8;
        cfg.denoiser_widths = vec![8, 8];
        cfg.diffusion_steps = 10;
        let opts = ModelBenchConfig {
            batch: 16,
            traj_len: 4,
            threads: vec![1],
            act_batches: vec![1],
            samplers: vec![SamplerSpec::Ddpm],
            repeats: 1,
        };
        let report = run("tiny", &cfg, &opts)?;
        let v = serde_json::to_value(&report).expect("serialisable");
        let keys = |v: &serde_json::Value| -> Vec<String> {
            let mut k: Vec<String> = v.as_object().expect("an object").keys().cloned().collect();
            k.sort();
            k
        };
        assert_eq!(
            keys(&v),
            [
                "act",
                "flops",
                "load_average_after",
                "load_average_before",
                "method",
                "params",
                "train",
                "workload"
            ]
        );
        assert_eq!(v["workload"], "tiny");
        assert_eq!(v["method"], "lcsd");
        assert_eq!(v["params"], Model::init(&cfg, 0)?.num_params());
        assert_eq!(
            keys(&v["train"][0]),
            [
                "batch",
                "ms_per_step",
                "speed",
                "threads",
                "transitions_per_s"
            ]
        );
        assert_eq!(
            keys(&v["train"][0]["ms_per_step"]),
            ["median_ms", "runs_ms"]
        );
        assert_eq!(
            keys(&v["act"][0]),
            ["batch", "ms_per_action", "sampler", "speed", "threads"]
        );
        assert_eq!(
            keys(&v["train"][0]["speed"]),
            ["gemm_peak_gflop_per_s", "gflop_per_s", "of_gemm_peak"]
        );
        assert_eq!(
            keys(&v["flops"]),
            [
                "act",
                "square_gemm",
                "train_step_gemm_calls",
                "train_step_gflop"
            ]
        );
        // The counts are the step's and the action's own GEMMs, and the speeds follow from them.
        let f = &report.flops;
        assert!(f.train_step_gemm_calls > 0 && f.train_step_gflop > 0.0);
        assert_eq!(f.act.len(), 1);
        assert!(f.act[0].gflop > 0.0 && f.act[0].gflop < f.train_step_gflop);
        let t = &report.train[0];
        let expect = f.train_step_gflop / (t.ms_per_step.median_ms / 1e3);
        assert!((t.speed.gflop_per_s - expect).abs() <= 1e-9 * expect.max(1.0));
        assert!(t.speed.gemm_peak_gflop_per_s > 0.0 && f.square_gemm[0].gflop_per_s > 0.0);
        assert_eq!(v["act"][0]["sampler"], "DDPM-10");
        assert!(report.train[0].ms_per_step.median_ms > 0.0);
        assert!(report.act[0].ms_per_action.median_ms > 0.0);
        Ok(())
    }

    #[test]
    #[ignore = "timing; run in release with --ignored --nocapture"]
    fn bench_reference_workload_candle() -> Result<()> {
        let cfg = ModelConfig::reference_workload();
        let batch = Batch::synthetic(&cfg, 256, 16, 0)?;
        let t = time_candle_train_step(&cfg, &batch, 7, 3)?;
        println!(
            "candle train step, batch 256, RAYON_NUM_THREADS={:?}: {:.1} ms (runs {:?})",
            std::env::var("RAYON_NUM_THREADS").ok(),
            t.median_ms,
            t.runs_ms
        );
        for b in [1, 64] {
            for (name, s) in [
                (
                    "DDIM-10",
                    SamplerSpec::Ddim {
                        steps: 10,
                        eta: 0.0,
                    },
                ),
                ("DDPM-50", SamplerSpec::Ddpm),
            ] {
                let t = time_candle_act(&cfg, b, s, 7, if b == 1 { 20 } else { 3 })?;
                println!("candle {name} action, batch {b}: {:.2} ms", t.median_ms);
            }
        }
        Ok(())
    }

    #[test]
    #[ignore = "timing; run in release with --ignored --nocapture"]
    fn bench_reference_workload_fused() -> Result<()> {
        for (label, cfg) in [
            ("reference", ModelConfig::reference_workload()),
            ("babyai-lcsd", ModelConfig::default()),
        ] {
            let batch = Batch::synthetic(&cfg, 256, 16, 0)?;
            for threads in [1, 2] {
                let t = time_fused_train_step(&cfg, &batch, threads, 9, 5)?;
                println!("{label}: fused train step, batch 256, {threads} thread(s): {:.2} ms (runs {:?})", t.median_ms, t.runs_ms.iter().map(|x| (x * 100.0).round() / 100.0).collect::<Vec<_>>());
            }
            for threads in [1, 2] {
                for b in [1, 64] {
                    for (name, s) in [
                        (
                            "DDIM-10",
                            SamplerSpec::Ddim {
                                steps: 10,
                                eta: 0.0,
                            },
                        ),
                        ("DDPM-50", SamplerSpec::Ddpm),
                    ] {
                        let t =
                            time_fused_act(&cfg, b, s, threads, 9, if b == 1 { 50 } else { 3 })?;
                        println!("{label}: fused {name} action, batch {b}, {threads} thread(s): {:.3} ms", t.median_ms);
                    }
                }
            }
        }
        Ok(())
    }

    /// For profiling: `LCSD_BENCH_THREADS` threads, `LCSD_BENCH_STEPS` fused steps.
    #[test]
    #[ignore = "timing; run in release with --ignored --nocapture"]
    fn profile_fused_train_step() -> Result<()> {
        let env = |k: &str, d: usize| {
            std::env::var(k)
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(d)
        };
        let cfg = ModelConfig::reference_workload();
        let batch = Batch::synthetic(&cfg, 256, 16, 0)?;
        let t = time_fused_train_step(
            &cfg,
            &batch,
            env("LCSD_BENCH_THREADS", 2),
            env("LCSD_BENCH_STEPS", 20),
            5,
        )?;
        println!(
            "fused train step: {:.2} ms (runs {:?})",
            t.median_ms, t.runs_ms
        );
        Ok(())
    }
}
