//! Criterion benchmarks of the model: one full LCSD training step (encoder, VQ, decoder, denoiser,
//! backward, AdamW) at batch 256, and one action (a whole DDIM-10 or DDPM-50 sampler run) at batch 1
//! and 64, for the default BabyAI model and the issue-3 reference workload; and the
//! Decision-Transformer policy (lang-dt, LISA's sizes): its training step on 256 transitions in
//! trajectories of 64 steps and its action on a full K-step context at batch 1 and 64.
//! `lcsd bench train --json` (`--workload dt`) measures the same on 1 and all threads and prints
//! medians as JSON.
//!
//!     cargo bench --bench model

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use lcsd::model::{Batch, Method, Model, ModelConfig, ModelRng, SamplerSpec, SkillTracker};

fn workloads() -> [(&'static str, ModelConfig); 2] {
    [
        ("babyai-default", ModelConfig::babyai(Method::Lcsd)),
        ("reference", ModelConfig::reference_workload()),
    ]
}

fn train_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("train_step_b256");
    g.sample_size(20);
    for (name, cfg) in workloads() {
        let batch = Batch::synthetic(&cfg, 256, 16, 0).expect("synthetic batch");
        let mut model = Model::init(&cfg, 0).expect("model");
        let mut opt = model.optimizer().expect("optimizer");
        let mut rng = ModelRng::new(1);
        let mut it = 0u64;
        g.bench_function(name, |b| {
            b.iter(|| {
                it += 1;
                black_box(
                    model
                        .train_step(&batch, &mut opt, &mut rng, it, 0)
                        .expect("step"),
                )
            })
        });
    }
    g.finish();
}

fn act(c: &mut Criterion) {
    let mut g = c.benchmark_group("act");
    g.sample_size(20);
    for (name, cfg) in workloads() {
        let policy = Model::init(&cfg, 0)
            .expect("model")
            .policy()
            .expect("policy");
        let mut rng = ModelRng::new(2);
        for batch in [1usize, 64] {
            let obs: Vec<f32> = (0..batch * cfg.state_dim)
                .map(|_| rng.below(11) as f32)
                .collect();
            let text: Vec<f32> = (0..batch * cfg.text_dim)
                .map(|_| rng.normal() as f32 * 0.05)
                .collect();
            let samplers = [
                (
                    "ddim10",
                    SamplerSpec::Ddim {
                        steps: 10,
                        eta: 0.0,
                    },
                ),
                ("ddpm50", SamplerSpec::Ddpm),
            ];
            for (sname, sampler) in samplers {
                g.bench_function(format!("{name}/{sname}/b{batch}"), |b| {
                    b.iter(|| {
                        let mut trackers = vec![SkillTracker::new(); batch];
                        black_box(
                            policy
                                .act_slices(&obs, &text, &mut trackers, &sampler, &mut rng)
                                .expect("act"),
                        )
                    })
                });
            }
        }
    }
    g.finish();
}

fn dt(c: &mut Criterion) {
    let mut g = c.benchmark_group("dt");
    g.sample_size(20);
    let cfg = lcsd::bench::dt::workload();
    let batch = Batch::synthetic(&cfg, 256, 64, 0).expect("synthetic batch");
    let mut model = Model::init(&cfg, 0).expect("model");
    let mut opt = model.optimizer().expect("optimizer");
    let mut rng = ModelRng::new(1);
    let mut it = 0u64;
    g.bench_function("train_step_256", |b| {
        b.iter(|| {
            it += 1;
            black_box(
                model
                    .train_step(&batch, &mut opt, &mut rng, it, 0)
                    .expect("step"),
            )
        })
    });
    let policy = model.policy().expect("policy");
    for batch in [1usize, 64] {
        let obs = vec![0.5f32; batch * cfg.state_dim];
        let text = vec![0.05f32; batch * cfg.text_dim];
        let sampler = SamplerSpec::default();
        let mut trackers = vec![SkillTracker::new(); batch];
        // A full context: K − 1 steps in every tracker before the timed actions.
        for _ in 1..cfg.dt.context {
            policy
                .act_slices(&obs, &text, &mut trackers, &sampler, &mut rng)
                .expect("act");
        }
        g.bench_function(format!("act/b{batch}"), |b| {
            b.iter(|| {
                black_box(
                    policy
                        .act_slices(&obs, &text, &mut trackers, &sampler, &mut rng)
                        .expect("act"),
                )
            })
        });
    }
    g.finish();
}

criterion_group!(benches, train_step, act, dt);
criterion_main!(benches);
