//! The fused path against the candle one: losses and every gradient against candle's autograd
//! for every preset, the whole training step, and inference.

use super::flops::record_gemms;
use super::infer::FusedPolicy;
use super::trainer::split_trajectories;
use super::trainer::FusedTrainer;
use crate::model::codebook::{CodebookUpdate, ReinitMode};
use crate::model::tests::{tiny_batch, tiny_config};
use crate::model::{
    Batch, Method, Model, ModelConfig, ModelError, ModelRng, NoiseDraw, SamplerSpec, SkillTracker,
};
use candle_core::Tensor;

fn max_abs(v: &[f32]) -> f32 {
    v.iter().fold(0f32, |m, x| m.max(x.abs()))
}

/// `ours` equals `theirs` to 2e-4 of the latter's largest magnitude.
fn assert_grad_close(ours: &[f32], theirs: &[f32], what: &str) {
    assert_eq!(ours.len(), theirs.len(), "{what}: lengths");
    let scale = max_abs(theirs).max(1e-6);
    let diff = ours
        .iter()
        .zip(theirs)
        .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
    assert!(
        diff <= 2e-4 * scale + 1e-8,
        "{what}: max diff {diff}, scale {scale}"
    );
}

/// Fused losses and gradients equal candle autograd's for `cfg`.
fn check(cfg: &ModelConfig, batch: &Batch, threads: usize, label: &str) {
    let model = Model::init(cfg, 21).unwrap();
    let draw = NoiseDraw::draw(
        &mut ModelRng::new(8),
        batch.len(),
        batch.dims().2,
        cfg.diffusion_steps,
    );
    let reference = model.loss_with(batch, &draw).unwrap();
    let grads = reference.total.backward().unwrap();
    let fused = FusedTrainer::new(threads)
        .grads(&model.train_snapshot().unwrap(), batch, &draw)
        .unwrap();
    let close = |a: f32, b: f32, what: &str| {
        assert!(
            (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
            "{label}: {what}: fused {a} vs candle {b}"
        );
    };
    close(
        fused.total,
        reference.total.to_scalar::<f32>().unwrap(),
        "total",
    );
    close(fused.ddpm, reference.ddpm, "ddpm");
    close(fused.recon, reference.recon, "recon");
    close(fused.commit, reference.commit, "commit");
    close(fused.codebook, reference.codebook, "codebook");
    assert_eq!(
        fused.stats.indices, reference.stats.indices,
        "{label}: codes"
    );
    assert_eq!(
        fused.stats.step_indices, reference.stats.step_indices,
        "{label}: step codes"
    );
    let trainable = model.trainable().unwrap();
    assert_eq!(
        fused.names,
        trainable.iter().map(|t| t.0.clone()).collect::<Vec<_>>()
    );
    for (i, (name, var, _)) in trainable.iter().enumerate() {
        let ours = fused.grad(i);
        let theirs = match grads.get(var.as_tensor()) {
            Some(g) => g.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            None => vec![0.0; ours.len()],
        };
        assert_grad_close(&ours, &theirs, &format!("{label}: gradient of {name}"));
    }
}

#[test]
fn fused_gradients_match_candle_autograd() {
    for m in Method::DIFFUSION {
        for threads in [1, 2] {
            let cfg = tiny_config(m);
            let batch = tiny_batch(&cfg, 4);
            check(&cfg, &batch, threads, &format!("{m} x{threads}"));
        }
    }
    // variants: EMA codebook, zero padding, conditioning only the first block, no skips
    let mut cfg = tiny_config(Method::Lcsd);
    cfg.codebook_update = CodebookUpdate::Ema {
        decay: 0.9,
        epsilon: 1e-5,
    };
    cfg.pad = crate::model::skill_decoder::PadMode::Zero;
    cfg.condition_every_block = false;
    check(&cfg, &tiny_batch(&cfg, 5), 2, "ema/zero-pad/first-block");
    let mut cfg = tiny_config(Method::LcsdNoDecoder);
    cfg.skips = false;
    cfg.denoiser_widths = vec![8, 24];
    check(&cfg, &tiny_batch(&cfg, 6), 2, "no skips");
}

#[test]
fn fused_gradients_match_on_the_reference_workload() {
    let cfg = ModelConfig::reference_workload();
    let batch = Batch::synthetic(&cfg, 48, 12, 3).unwrap();
    check(&cfg, &batch, 2, "reference workload");
}

#[test]
fn fused_step_tracks_the_candle_step() {
    let mut cfg = tiny_config(Method::Lcsd);
    cfg.reinit.mode = ReinitMode::Lcsd;
    let batch = tiny_batch(&cfg, 9);
    let mut a = Model::init(&cfg, 2).unwrap();
    let mut b = Model::init(&cfg, 2).unwrap();
    let mut oa = a.optimizer().unwrap();
    let mut ob = b.optimizer().unwrap();
    let (mut ra, mut rb) = (ModelRng::new(5), ModelRng::new(5));
    b.set_threads(2);
    // reinit.every = 5: a reinitialisation check runs at iteration 5
    for it in 1..=6 {
        let x = a
            .train_step_candle(&batch, &mut oa, &mut ra, it, 0)
            .unwrap();
        let y = b.train_step(&batch, &mut ob, &mut rb, it, 0).unwrap();
        assert!(
            (x.total - y.total).abs() < 1e-4 * (1.0 + x.total.abs()),
            "{it}: {} vs {}",
            x.total,
            y.total
        );
        assert_eq!(x.codes_used, y.codes_used);
        assert_eq!(x.reinit.len(), y.reinit.len(), "{it}");
    }
    for ((n, ta), (_, tb)) in a.named_tensors().iter().zip(b.named_tensors()) {
        let va = ta.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let vb = tb.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let d = va
            .iter()
            .zip(&vb)
            .fold(0f32, |m, (x, y)| m.max((x - y).abs()));
        assert!(d < 1e-4, "{n}: {d}");
    }
}

/// Every preset's fused actions equal candle's, on one and two threads. The second widths are
/// wide enough (at least 64) for two threads to split each layer's output features between
/// them (uneven blocks: 32 + 32, 48 + 48, with skips across them); the first are not.
#[test]
fn fused_policy_matches_candle_policy() {
    for (m, widths) in [Method::Lcsd, Method::LangDiffusion, Method::DiffusionLisa]
        .into_iter()
        .flat_map(|m| [(m, vec![32, 16, 32]), (m, vec![64, 96, 64])])
    {
        for every in [true, false] {
            let mut cfg = tiny_config(m);
            cfg.denoiser_widths = widths.clone();
            cfg.condition_every_block = every;
            let model = Model::init(&cfg, 1).unwrap();
            let policy = model.policy().unwrap();
            assert!(!policy.tracks_gradients());
            for (b, threads) in [(1, 1), (1, 2), (3, 1), (3, 2)] {
                let policy = policy.clone().with_fused_threads(threads);
                let mut r = ModelRng::new(4);
                let obs: Vec<f32> = (0..b * cfg.state_dim).map(|_| r.normal() as f32).collect();
                let text: Vec<f32> = (0..b * cfg.text_dim).map(|_| r.normal() as f32).collect();
                let ot = Tensor::from_slice(&obs, (b, cfg.state_dim), &candle_core::Device::Cpu)
                    .unwrap();
                let tt = Tensor::from_slice(&text, (b, cfg.text_dim), &candle_core::Device::Cpu)
                    .unwrap();
                for sampler in [SamplerSpec::Ddpm, SamplerSpec::Ddim { steps: 5, eta: 0.0 }] {
                    let mut t1 = vec![SkillTracker::new(); b];
                    let mut t2 = vec![SkillTracker::new(); b];
                    for _ in 0..4 {
                        let x = policy
                            .act(&ot, &tt, &mut t1, &sampler, &mut ModelRng::new(3))
                            .unwrap();
                        let y = policy
                            .act_candle(&ot, &tt, &mut t2, &sampler, &mut ModelRng::new(3))
                            .unwrap();
                        assert_eq!(x.skills, y.skills);
                        assert_eq!(t1, t2);
                        for (p, q) in x.raw.iter().zip(&y.raw) {
                            assert!(
                                (p - q).abs() < 1e-4,
                                "{m} {widths:?} b={b} x{threads}: {p} vs {q}"
                            );
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn trajectory_split() {
    assert_eq!(split_trajectories(&[0, 5, 10, 15, 20], 2), vec![0..2, 2..4]);
    assert_eq!(split_trajectories(&[0, 18, 19, 20], 2), vec![0..1, 1..3]);
    assert_eq!(split_trajectories(&[0, 20], 2), vec![0..1]);
    assert_eq!(split_trajectories(&[0, 1, 2, 3], 3), vec![0..1, 1..2, 2..3]);
}

/// Issue 11 item 5: the kernels find every layer of every preset in the model's snapshot, by
/// checkpoint name alone; a snapshot for inference lists nothing to train and the fused step
/// refuses it.
#[test]
fn the_snapshot_names_every_layer_the_kernels_read_item5() {
    for m in Method::DIFFUSION {
        for every in [true, false] {
            let mut cfg = tiny_config(m);
            cfg.condition_every_block = every;
            let model = Model::init(&cfg, 3).unwrap();
            let snap = model.param_snapshot();
            let enc = if m.uses_skills() {
                cfg.encoder_hidden.len() + 1
            } else {
                0
            };
            assert_eq!(snap.layers("skill.encoder"), enc, "{m}");
            let dec = if m.uses_decoder() { 3 } else { 0 };
            assert_eq!(snap.layers("skill.decoder.mlp"), dec, "{m}");
            assert_eq!(snap.layers("policy.time"), 2, "{m}");
            let blocks: Vec<bool> = (0..cfg.denoiser_widths.len())
                .map(|j| j == 0 || every)
                .collect();
            assert_eq!(snap.blocks().unwrap(), blocks, "{m} every={every}");
            assert_eq!(
                snap.tensor("skill.codebook.embeddings").is_some(),
                m.uses_skills()
            );
            assert!(snap.trainable.is_empty());
            let train = model.train_snapshot().unwrap();
            let names: Vec<String> = model
                .trainable()
                .unwrap()
                .into_iter()
                .map(|t| t.0)
                .collect();
            assert_eq!(
                train
                    .trainable
                    .iter()
                    .map(|t| t.0.clone())
                    .collect::<Vec<_>>(),
                names
            );
            let batch = tiny_batch(&cfg, 4);
            let draw = NoiseDraw::draw(
                &mut ModelRng::new(1),
                batch.len(),
                batch.dims().2,
                cfg.diffusion_steps,
            );
            let err = FusedTrainer::new(1)
                .grads(&snap, &batch, &draw)
                .unwrap_err();
            assert!(
                matches!(&err, ModelError::Config { field, .. } if field == "weights"),
                "{err}"
            );
            assert!(FusedTrainer::new(1).grads(&train, &batch, &draw).is_ok());
        }
    }
}

/// A snapshot without the denoiser is refused with the missing tensor's name, not a panic.
#[test]
fn a_snapshot_without_the_denoiser_is_an_error_item5() {
    let cfg = tiny_config(Method::Lcsd);
    let model = Model::init(&cfg, 3).unwrap();
    let mut snap = model.param_snapshot();
    snap.tensors
        .retain(|(n, _)| !n.starts_with("policy.denoiser.blocks."));
    let err = FusedPolicy::new(&snap).unwrap_err();
    assert!(
        err.to_string()
            .contains("policy.denoiser.blocks.0.hidden.weight"),
        "{err}"
    );
}

/// Issue 14 item 1: the recorded GEMMs of a training step are the model's layers: the
/// forward of every linear layer at the batch's rows, and its input and weight gradients, so
/// the count holds the layers' own arithmetic.
#[test]
fn a_training_step_is_counted_from_its_layers_item1() -> crate::model::Result<()> {
    let cfg = ModelConfig::babyai(Method::LangDiffusion);
    let rows = 8 * 4;
    let batch = Batch::synthetic(&cfg, rows, 4, 0)?;
    let mut model = Model::init(&cfg, 0)?;
    model.set_threads(1);
    let mut opt = model.optimizer()?;
    let mut rng = ModelRng::new(1);
    let (step, trace) = record_gemms(|| model.train_step(&batch, &mut opt, &mut rng, 1, 0));
    step?;
    let calls = trace.calls();
    assert!(!calls.is_empty());
    // Each hidden-to-hidden layer of the denoiser (p → w) makes its forward at the batch's
    // rows (rows × p · p × w), its input gradient (rows × w · w × p) and its weight gradient
    // (w × rows · rows × p).
    let has = |m: usize, k: usize, n: usize| calls.iter().any(|c| (c.m, c.k, c.n) == (m, k, n));
    let mut layers = 0.0;
    for p in cfg.denoiser_widths.windows(2) {
        let (i, o) = (p[0], p[1]);
        assert!(has(rows, i, o), "forward {i}→{o} missing from {calls:?}");
        assert!(has(rows, o, i), "input gradient {i}→{o} missing");
        assert!(has(o, rows, i), "weight gradient {i}→{o} missing");
        layers += 3.0 * 2.0 * (rows * i * o) as f64;
    }
    let flops = trace.flops();
    assert!(
        flops > layers,
        "{flops} FLOPs, the hidden layers alone {layers}"
    );
    Ok(())
}

/// The fused Decision Transformer's losses and gradients equal candle autograd's for `cfg`
/// (the same dropout masks from the same stream: both leave the generator in the same state).
fn check_dt(cfg: &ModelConfig, batch: &Batch, threads: usize, label: &str) {
    let mut model = Model::init(cfg, 23).unwrap();
    model
        .maybe_kmeans_init(batch, &mut ModelRng::new(4))
        .unwrap();
    let (mut r1, mut r2) = (ModelRng::new(9), ModelRng::new(9));
    let reference = model.loss(batch, &mut r1).unwrap();
    let grads = reference.total.backward().unwrap();
    let (fused, fgrads) = model
        .dt_fused_grads(&FusedTrainer::new(threads), batch, &mut r2)
        .unwrap();
    assert_eq!(r1.next_u64(), r2.next_u64(), "{label}: random streams");
    let close = |a: f32, b: f32, what: &str| {
        assert!(
            (a - b).abs() <= 2e-5 * (1.0 + b.abs()),
            "{label}: {what}: fused {a} vs candle {b}"
        );
    };
    close(
        fused.total.to_scalar::<f32>().unwrap(),
        reference.total.to_scalar::<f32>().unwrap(),
        "total",
    );
    close(
        fused.action_ce.unwrap(),
        reference.action_ce.unwrap(),
        "action_ce",
    );
    close(fused.commit, reference.commit, "commit");
    close(fused.recon, reference.recon, "recon");
    let mut compared = 0;
    for (name, var, _) in model.trainable().unwrap() {
        let theirs = grads.get(var.as_tensor());
        let ours = fgrads.get(var.as_tensor());
        let (theirs, ours) = match (theirs, ours) {
            (Some(t), Some(o)) => (
                t.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                o.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            ),
            (None, None) => continue,
            (t, o) => panic!(
                "{label}: gradient of {name}: candle {}, fused {}",
                t.is_some(),
                o.is_some()
            ),
        };
        assert_grad_close(&ours, &theirs, &format!("{label}: gradient of {name}"));
        compared += 1;
    }
    assert!(compared > 16, "{label}: only {compared} gradients compared");
}

#[test]
fn fused_dt_gradients_match_candle_autograd() {
    for method in [
        Method::LangDt,
        Method::LcsdDt,
        Method::Lisa,
        Method::LisaInit,
    ] {
        for (layers, dropout) in [(1, 0.1), (2, 0.0), (2, 0.25)] {
            let mut cfg = tiny_config(method);
            cfg.dt.layers = layers;
            cfg.dt.dropout = dropout;
            let small = tiny_batch(&cfg, 3);
            let large = Batch::synthetic(&cfg, 96, 9, 5).unwrap();
            for threads in [1, 2] {
                let label = format!("{method} layers {layers} dropout {dropout} threads {threads}");
                check_dt(&cfg, &small, threads, &format!("{label} tiny batch"));
                check_dt(&cfg, &large, threads, &format!("{label} 96 steps"));
            }
        }
    }
}

/// The fused DT inference's logits equal the candle forward's at the read steps, for windows
/// of different lengths (each read at its own last step), on 1 and 2 threads; and a rollout's
/// actions through `Policy::act` (fused) equal `Policy::act_candle`'s.
#[test]
fn fused_dt_inference_matches_candle_forward() {
    use crate::model::dt::DtInput;
    use crate::model::fused::FusedDt;
    use crate::model::lcsd::PolicyHead;
    for (method, layers) in [(Method::LangDt, 1), (Method::LcsdDt, 2), (Method::Lisa, 1)] {
        let mut cfg = tiny_config(method);
        cfg.dt.layers = layers;
        let model = Model::init(&cfg, 31).unwrap();
        let dt = match &model.head {
            PolicyHead::Dt(dt) => dt,
            _ => unreachable!("a DT preset"),
        };
        let (w, t) = (21, cfg.dt.context);
        let (s, c, a) = (
            dt.embed_state.in_dim(),
            dt.embed_cond.in_dim(),
            dt.embed_action.in_dim(),
        );
        let mut rng = ModelRng::new(5);
        let mut vals = |n: usize| -> Vec<f32> {
            (0..n)
                .map(|_| rng.uniform_range(-1.0, 1.0) as f32)
                .collect()
        };
        let (st, co) = (vals(w * t * s), vals(w * t * c));
        let mut ac = vec![0f32; w * t * a];
        for i in 0..w * t {
            ac[i * a + (i * 5) % a] = 1.0;
        }
        let ts: Vec<u32> = (0..w * t).map(|i| (i % 40) as u32).collect(); // some beyond the table
        let read: Vec<usize> = (0..w).map(|i| (i * 3) % t).collect();
        let x = DtInput {
            states: Tensor::from_slice(&st, (w, t, s), &candle_core::Device::Cpu).unwrap(),
            cond: Tensor::from_slice(&co, (w, t, c), &candle_core::Device::Cpu).unwrap(),
            actions: Tensor::from_slice(&ac, (w, t, a), &candle_core::Device::Cpu).unwrap(),
            timesteps: ts.clone(),
        };
        let reference = dt.forward(&x, None).unwrap().to_vec3::<f32>().unwrap();
        for threads in [1, 2] {
            let fused = FusedDt::new(dt).unwrap().with_threads(threads);
            let ours = fused.logits(t, &st, &co, &ac, &ts, &read);
            assert_eq!(ours.len(), w * a);
            for (i, &k) in read.iter().enumerate() {
                for j in 0..a {
                    let (o, r) = (ours[i * a + j], reference[i][k][j]);
                    assert!(
                        (o - r).abs() <= 1e-4 * (1.0 + r.abs()),
                        "{method} threads {threads}: window {i} logit {j}: fused {o} vs candle {r}"
                    );
                }
            }
        }
        // a rollout of 17 rows: act (fused) against act_candle, contexts filling up
        let policy = model.policy().unwrap().with_fused_threads(2);
        let b = 17;
        let sampler = SamplerSpec::default();
        let (mut t1, mut t2) = (vec![SkillTracker::new(); b], vec![SkillTracker::new(); b]);
        for step in 0..cfg.dt.context + 3 {
            let o = vals(b * cfg.state_dim);
            let l = vals(b * cfg.text_dim);
            let ot = Tensor::from_slice(&o, (b, cfg.state_dim), &candle_core::Device::Cpu).unwrap();
            let lt = Tensor::from_slice(&l, (b, cfg.text_dim), &candle_core::Device::Cpu).unwrap();
            let ours = policy
                .act(&ot, &lt, &mut t1, &sampler, &mut ModelRng::new(1))
                .unwrap();
            let theirs = policy
                .act_candle(&ot, &lt, &mut t2, &sampler, &mut ModelRng::new(1))
                .unwrap();
            assert_eq!(ours.discrete, theirs.discrete, "{method} step {step}");
        }
    }
}
