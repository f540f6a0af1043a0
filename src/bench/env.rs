//! Environment throughput behind `lcsd bench env` (the criterion benches in `benches/env.rs`
//! use the same workloads). Each figure is the median over repeated timed runs; with several threads every
//! thread runs the same workload on its own seeds and the rates are summed.

use crate::data::demo_episode;
use crate::env::babyai::bot::Bot;
use crate::env::babyai::{generate, BabyAiEnv, Level};
use crate::env::grid::Action;
use crate::env::rng::NpRng;
use serde::Serialize;
use std::time::{Duration, Instant};

/// How long and how often to measure.
#[derive(Clone, Debug)]
pub struct EnvBenchConfig {
    pub levels: Vec<Level>,
    /// Thread counts to measure (e.g. `[1, all cores]`).
    pub threads: Vec<usize>,
    /// Seconds per timed run.
    pub seconds: f64,
    /// Timed runs per figure (the median is reported).
    pub repeats: usize,
}

/// A measured rate: the median and every run.
#[derive(Clone, Debug, Serialize)]
pub struct Rate {
    pub median: f64,
    pub runs: Vec<f64>,
}

impl Rate {
    fn from_runs(mut runs: Vec<f64>) -> Rate {
        let mut s = runs.clone();
        s.sort_by(|a, b| a.total_cmp(b));
        let n = s.len();
        let median = if n == 0 {
            0.0
        } else if n % 2 == 1 {
            s[n / 2]
        } else {
            (s[n / 2 - 1] + s[n / 2]) / 2.0
        };
        runs.shrink_to_fit();
        Rate { median, runs }
    }
}

/// Figures for one level at one thread count.
#[derive(Clone, Debug, Serialize)]
pub struct EnvBench {
    pub level: String,
    pub threads: usize,
    /// `reset(seed)`: level generation including rejection sampling.
    pub resets_per_s: Rate,
    /// Uniformly random actions (each step computes the observation); resets not timed.
    pub random_steps_per_s: Rate,
    /// Whole bot demonstrations: reset, bot replanning, stepping and recording observations.
    pub bot_demos_per_s: Rate,
    /// Environment steps taken inside those demonstrations per second.
    pub bot_env_steps_per_s: Rate,
}

/// Runs `work(thread, deadline)` on `threads` threads, each returning two counts; returns both
/// totals per second of wall time.
fn timed<F>(threads: usize, seconds: f64, work: F) -> (f64, f64)
where
    F: Fn(usize, Instant) -> (u64, u64) + Sync,
{
    let start = Instant::now();
    let deadline = start + Duration::from_secs_f64(seconds);
    let (a, b) = std::thread::scope(|s| {
        let hs: Vec<_> = (0..threads)
            .map(|t| {
                let work = &work;
                s.spawn(move || work(t, deadline))
            })
            .collect();
        hs.into_iter()
            .map(|h| h.join().unwrap_or((0, 0)))
            .fold((0, 0), |acc, x| (acc.0 + x.0, acc.1 + x.1))
    });
    let el = start.elapsed().as_secs_f64();
    (a as f64 / el, b as f64 / el)
}

/// Seeds for thread `t`, run `r`: disjoint across threads and runs.
fn seed_base(t: usize, r: usize) -> u64 {
    ((r as u64) << 40) | ((t as u64) << 32)
}

fn random_steps(level: Level, base: u64, deadline: Instant) -> u64 {
    // A pool of start states generated before timing starts; episodes restart from clones.
    let pool: Vec<BabyAiEnv> = (0..16).map(|k| generate(level, base + k).env).collect();
    let mut rng = NpRng::from_seed(base);
    let mut steps = 0u64;
    let mut k = 0usize;
    let mut env = pool[0].clone();
    let mut sink = 0u8;
    while Instant::now() < deadline {
        for _ in 0..256 {
            let a = Action::from_index(rng.rand_int(0, 7) as u8).unwrap_or(Action::Done);
            let r = env.step(a);
            sink ^= env.obs()[0];
            steps += 1;
            if r.terminated || r.truncated {
                k = (k + 1) % pool.len();
                env = pool[k].clone();
            }
        }
    }
    std::hint::black_box(sink);
    steps
}

/// Measures one level at one thread count.
pub fn bench_level(level: Level, threads: usize, cfg: &EnvBenchConfig) -> EnvBench {
    let mut resets = Vec::new();
    let mut random = Vec::new();
    let mut demos = Vec::new();
    let mut demo_steps = Vec::new();
    for r in 0..cfg.repeats {
        let (n, _) = timed(threads, cfg.seconds, |t, deadline| {
            let mut n = 0;
            let base = seed_base(t, r);
            while Instant::now() < deadline {
                std::hint::black_box(generate(level, base + n));
                n += 1;
            }
            (n, 0)
        });
        resets.push(n);
        let (n, _) = timed(threads, cfg.seconds, |t, deadline| {
            (random_steps(level, seed_base(t, r), deadline), 0)
        });
        random.push(n);
        let (d, steps) = timed(threads, cfg.seconds, |t, deadline| {
            let base = seed_base(t, r);
            let mut bot = Bot::new(&generate(level, base).env);
            let (mut n, mut steps) = (0u64, 0u64);
            while Instant::now() < deadline {
                if let Ok(e) = demo_episode(level, base + n, &mut bot) {
                    steps += e.actions.len() as u64;
                }
                n += 1;
            }
            (n, steps)
        });
        demos.push(d);
        demo_steps.push(steps);
    }
    EnvBench {
        level: level.gym_id().to_string(),
        threads,
        resets_per_s: Rate::from_runs(resets),
        random_steps_per_s: Rate::from_runs(random),
        bot_demos_per_s: Rate::from_runs(demos),
        bot_env_steps_per_s: Rate::from_runs(demo_steps),
    }
}

/// MiniGrid 3.2.0's single-process figures on this 2-core machine (issue 2; per second of CPU):
/// (level, resets/s, random steps/s, bot demos/s).
pub const MINIGRID_REFERENCE: [(&str, f64, f64, f64); 4] = [
    ("BabyAI-GoToLocal-v0", 1114.0, 3899.0, 164.0),
    ("BabyAI-GoToSeq-v0", 178.0, 3330.0, 10.6),
    ("BabyAI-SynthSeq-v0", 231.0, 2896.0, 8.2),
    ("BabyAI-BossLevel-v0", 249.0, 3032.0, 8.0),
];
