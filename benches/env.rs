//! Criterion benchmarks of the BabyAI port: level generation (`reset(seed)`), environment steps
//! with observations, and whole expert-bot demonstrations. `lcsd bench env --json` measures the
//! same workloads as rates on 1 and all threads.

use criterion::{black_box, criterion_group, criterion_main, BatchSize, Criterion};
use lcsd::data::demo_episode;
use lcsd::env::babyai::bot::Bot;
use lcsd::env::babyai::{generate, Level};
use lcsd::env::grid::Action;
use lcsd::env::rng::NpRng;

const LEVELS: [&str; 4] = ["GoToLocal", "GoToSeq", "SynthSeq", "BossLevel"];

fn resets(c: &mut Criterion) {
    let mut g = c.benchmark_group("reset");
    for name in LEVELS {
        let level = Level::from_name(name).unwrap();
        let mut seed = 0u64;
        g.bench_function(name, |b| {
            b.iter(|| {
                seed += 1;
                black_box(generate(level, seed))
            })
        });
    }
    g.finish();
}

fn random_steps(c: &mut Criterion) {
    let mut g = c.benchmark_group("100_random_steps");
    for name in LEVELS {
        let level = Level::from_name(name).unwrap();
        let start = generate(level, 1).env;
        let mut rng = NpRng::from_seed(7);
        g.bench_function(name, |b| {
            b.iter_batched(
                || start.clone(),
                |mut env| {
                    for _ in 0..100 {
                        let a = Action::from_index(rng.rand_int(0, 7) as u8).unwrap();
                        if env.step(a).terminated {
                            break;
                        }
                        black_box(env.obs());
                    }
                    env
                },
                BatchSize::SmallInput,
            )
        });
    }
    g.finish();
}

fn bot_demos(c: &mut Criterion) {
    let mut g = c.benchmark_group("bot_demo");
    for name in LEVELS {
        let level = Level::from_name(name).unwrap();
        let mut bot = Bot::new(&generate(level, 0).env);
        let mut seed = 0u64;
        g.bench_function(name, |b| {
            b.iter(|| {
                seed += 1;
                black_box(demo_episode(level, seed, &mut bot).ok())
            })
        });
    }
    g.finish();
}

criterion_group!(benches, resets, random_steps, bot_demos);
criterion_main!(benches);
