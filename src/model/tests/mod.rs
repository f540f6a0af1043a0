//! Model-level tests: quantisation and straight-through, reinitialisation statistics, the
//! decoder path, checkpoints, training, presets, inference.

use super::codebook::{nearest_codes, Codebook, CodebookUpdate, ReinitConfig, ReinitMode};
use super::diffusion::{ActionSpec, SamplerSpec};
use super::obs::ObsSpec;
use super::params::ParamStore;
use super::rng::ModelRng;
use super::ModelError;
use super::{Batch, Method, Model, ModelConfig, NoiseDraw, SkillTracker};
use candle_core::{Device, Tensor, Var};

mod dt;
mod dt_model;
mod layout;
mod option_selector;

type R<T = ()> = std::result::Result<T, Box<dyn std::error::Error>>;

/// A small model for fast tests.
pub(crate) fn tiny_config(method: Method) -> ModelConfig {
    let mut cfg = ModelConfig::babyai(method);
    cfg.obs = ObsSpec::State { dim: 6 };
    cfg.state_dim = 6;
    cfg.text_dim = 8;
    cfg.action = ActionSpec::Discrete { n: 3 };
    cfg.skill_dim = 4;
    cfg.num_codes = 5;
    cfg.encoder_hidden = vec![16];
    cfg.decoder_hidden = vec![16, 16];
    cfg.recon_options = 2;
    cfg.horizon = 3;
    cfg.time_dim = 8;
    cfg.time_hidden = 16;
    cfg.denoiser_widths = vec![32, 16, 32];
    cfg.diffusion_steps = 10;
    cfg.sampler = SamplerSpec::Ddim { steps: 5, eta: 0.0 };
    cfg.optim.lr_policy = 3e-3;
    cfg.optim.lr_skill = 3e-3;
    cfg.reinit.every = 5;
    cfg.dt = super::dt::DtConfig {
        context: 4,
        hidden: 16,
        layers: 1,
        heads: 2,
        dropout: 0.1,
        max_timestep: 32,
    };
    cfg
}

/// A synthetic batch: 4 trajectories whose action is a function of the state, instructions
/// differing per trajectory.
pub(crate) fn tiny_batch(cfg: &ModelConfig, seed: u64) -> Batch {
    let mut rng = ModelRng::new(seed);
    let lens = [5usize, 7, 3, 6];
    let (s, l) = (cfg.state_dim, cfg.text_dim);
    let a = cfg.action.dim();
    let mut obs = Vec::new();
    let mut acts = Vec::new();
    let mut text = Vec::new();
    let mut offsets = vec![0];
    for (n, &len) in lens.iter().enumerate() {
        for j in 0..l {
            text.push(((n * 7 + j * 3) % 5) as f32 * 0.4 - 0.8);
        }
        for _ in 0..len {
            let row: Vec<f32> = (0..s)
                .map(|_| rng.uniform_range(-1.0, 1.0) as f32)
                .collect();
            let act = if row[0] > 0.3 {
                0
            } else if row[1] > 0.0 {
                1
            } else {
                2
            };
            obs.extend(&row);
            let mut onehot = vec![-1.0f32; a];
            onehot[act % a] = 1.0;
            acts.extend(onehot);
        }
        offsets.push(offsets.last().unwrap() + len);
    }
    Batch::new(s, obs, l, text, a, acts, offsets).unwrap()
}

#[test]
fn quantisation_picks_nearest_and_passes_gradient_straight_through() -> R {
    let store = ParamStore::new(1);
    let cb = Codebook::new(6, 3, CodebookUpdate::Loss, store.var_builder().pp("cb"))?;
    let codes = vec![
        0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, -1.0, -1.0, 0.0, 0.5, 0.5,
        0.5,
    ];
    let mut cb = cb;
    cb.set_codes(&codes)?;
    let zv = vec![
        0.9f32, 0.1, 0.0, -0.6, -0.7, 0.1, 0.4, 0.6, 0.5, 0.01, 0.0, -0.02,
    ];
    let z = Var::from_vec(zv.clone(), (4, 3), &Device::Cpu)?;
    let out = cb.quantize(z.as_tensor())?;
    // brute force nearest
    for (i, zi) in zv.chunks(3).enumerate() {
        let d: Vec<f32> = codes
            .chunks(3)
            .map(|c| zi.iter().zip(c).map(|(a, b)| (a - b) * (a - b)).sum())
            .collect();
        let best = (0..6)
            .min_by(|&a, &b| d[a].partial_cmp(&d[b]).unwrap())
            .unwrap();
        assert_eq!(out.indices[i] as usize, best, "row {i}");
    }
    assert_eq!(out.indices, vec![1, 4, 5, 0]);
    // z_q's value is the code
    let zq = out.z_q.to_vec2::<f32>()?;
    for (i, &k) in out.indices.iter().enumerate() {
        for j in 0..3 {
            assert!((zq[i][j] - codes[k as usize * 3 + j]).abs() < 1e-6);
        }
    }
    // gradient of any loss of z_q w.r.t. z equals its gradient w.r.t. z_q
    let w = Tensor::new(
        &[
            [1.0f32, -2.0, 3.0],
            [0.5, 0.0, -1.0],
            [2.0, 2.0, 2.0],
            [-3.0, 1.0, 0.25],
        ],
        &Device::Cpu,
    )?;
    let zq_var = Var::from_tensor(&out.z_q.detach())?;
    let loss_of = |x: &Tensor| -> candle_core::Result<Tensor> { (x.sqr()? * &w)?.sum_all() };
    let g_z = loss_of(&out.z_q)?.backward()?;
    let g_zq = loss_of(zq_var.as_tensor())?.backward()?;
    let a = g_z.get(z.as_tensor()).unwrap().to_vec2::<f32>()?;
    let b = g_zq.get(zq_var.as_tensor()).unwrap().to_vec2::<f32>()?;
    assert_eq!(a, b);
    // ... and no gradient reaches the codebook through z_q
    assert!(g_z.get(&cb.embeddings).is_none());
    // the commitment loss trains z only, the codebook loss the codes only
    let gc = out.commit.backward()?;
    assert!(gc.get(z.as_tensor()).is_some() && gc.get(&cb.embeddings).is_none());
    let gb = out.codebook.backward()?;
    assert!(gb.get(z.as_tensor()).is_none() && gb.get(&cb.embeddings).is_some());
    Ok(())
}

#[test]
fn nearest_ties_go_to_lowest_index() {
    let codes = [1.0f32, 0.0, -1.0, 0.0];
    assert_eq!(nearest_codes(&[0.0, 0.0, 0.0, 5.0], &codes, 2), vec![0, 0]);
}

fn reinit_setup(usage: &[u64], codes: &[f32], dim: usize) -> Codebook {
    let store = ParamStore::new(2);
    let mut cb =
        Codebook::new(usage.len(), dim, CodebookUpdate::Loss, store.var_builder()).unwrap();
    cb.set_codes(codes).unwrap();
    for (k, &u) in usage.iter().enumerate() {
        cb.record_usage(&vec![k as u32; u as usize]);
    }
    cb
}

/// SPEC.md §2: code k resets with probability max(0, 1 − M_k·M/ΣM), to an output drawn with
/// probability ∝ 1/‖p − z^k‖².
#[test]
fn lcsd_reinit_probabilities() -> R {
    // M = 5 codes, usage 0, 2, 4, 6, 8: mean 4, ratios 0, 0.5, 1, 1.5, 2.
    let usage = [0u64, 2, 4, 6, 8];
    let dim = 2;
    let codes = vec![0.0f32, 0.0, 10.0, 0.0, 20.0, 0.0, 30.0, 0.0, 40.0, 0.0];
    // batch outputs at distances 1, 2 and 4 from code 0 (and far from the others)
    let z = vec![1.0f32, 0.0, 0.0, 2.0, -4.0, 0.0];
    let cfg = ReinitConfig {
        mode: ReinitMode::Lcsd,
        ..Default::default()
    };
    let mut rng = ModelRng::new(12345);
    let trials = 20_000;
    let mut resets = [0usize; 5];
    let mut samples = [0usize; 3];
    for _ in 0..trials {
        let mut cb = reinit_setup(&usage, &codes, dim);
        let ev = cb.reinit(&cfg, &z, &mut rng)?;
        for e in &ev {
            resets[e.code] += 1;
            if e.code == 0 {
                samples[e.sample] += 1;
                // the code takes exactly that output
                let c = cb.codes()?;
                assert_eq!(&c[0..2], &z[e.sample * 2..e.sample * 2 + 2]);
            }
        }
        // the usage window is cleared
        assert!(cb.usage().iter().all(|&u| u == 0));
    }
    let p = |k: usize| resets[k] as f64 / trials as f64;
    assert_eq!(p(0), 1.0, "an unused code is always reset");
    assert!(
        (p(1) - 0.5).abs() < 0.015,
        "ratio 0.5 -> reset with probability 0.5, got {}",
        p(1)
    );
    assert_eq!(
        resets[2] + resets[3] + resets[4],
        0,
        "codes at or above the average are never reset"
    );
    // inverse squared distances 1, 1/4, 1/16: probabilities 16/21, 4/21, 1/21
    let expect = [16.0 / 21.0, 4.0 / 21.0, 1.0 / 21.0];
    for i in 0..3 {
        let f = samples[i] as f64 / trials as f64;
        assert!(
            (f - expect[i]).abs() < 0.015,
            "sample {i}: {f} vs {}",
            expect[i]
        );
    }
    assert!(
        samples[0] > samples[1] && samples[1] > samples[2],
        "closer outputs are drawn more often"
    );
    Ok(())
}

#[test]
fn reinit_edge_cases_and_modes() -> R {
    let dim = 2;
    let codes = vec![0.0f32, 0.0, 5.0, 5.0, 9.0, 9.0];
    let mut rng = ModelRng::new(3);
    // no selections in the window: nothing happens
    let mut cb = reinit_setup(&[0, 0, 0], &codes, dim);
    let cfg = ReinitConfig {
        mode: ReinitMode::Lcsd,
        ..Default::default()
    };
    assert!(cb.reinit(&cfg, &[1.0, 1.0], &mut rng)?.is_empty());
    // an output exactly at the old code (distance 0) is chosen, never a division by zero
    let mut cb = reinit_setup(&[0, 3, 3], &codes, dim);
    let ev = cb.reinit(&cfg, &[7.0, 7.0, 0.0, 0.0, 3.0, 3.0], &mut rng)?;
    assert_eq!(ev.len(), 1);
    assert_eq!((ev[0].code, ev[0].sample), (0, 1));
    // uniform: only codes below the dead threshold, any output
    let ucfg = ReinitConfig {
        mode: ReinitMode::Uniform,
        dead_threshold: 2,
        ..Default::default()
    };
    let mut seen = [0usize; 3];
    for _ in 0..3000 {
        let mut cb = reinit_setup(&[1, 2, 5], &codes, dim);
        let ev = cb.reinit(&ucfg, &[1.0, 0.0, 0.0, 3.0, 8.0, 8.0], &mut rng)?;
        assert_eq!(ev.iter().map(|e| e.code).collect::<Vec<_>>(), vec![0]);
        seen[ev[0].sample] += 1;
    }
    for s in seen {
        assert!((s as f64 / 3000.0 - 1.0 / 3.0).abs() < 0.04, "{seen:?}");
    }
    // none: nothing
    let ncfg = ReinitConfig {
        mode: ReinitMode::None,
        ..Default::default()
    };
    let mut cb = reinit_setup(&[0, 0, 5], &codes, dim);
    assert!(cb.reinit(&ncfg, &[1.0, 1.0], &mut rng)?.is_empty());
    // schedule
    assert!(Codebook::reinit_due(&cfg, 50, 0, None));
    assert!(!Codebook::reinit_due(&cfg, 49, 0, None));
    assert!(!Codebook::reinit_due(&cfg, 50, 200, None));
    assert!(!Codebook::reinit_due(&cfg, 0, 0, None));
    assert!(!Codebook::reinit_due(&ncfg, 50, 0, None));
    // The paper's end: the first 200 of 1500 iterations (fraction 0.1333 of the plan).
    assert_eq!(cfg.last_iteration(Some(1500)), Some(200));
    assert!(Codebook::reinit_due(&cfg, 200, 0, Some(1500)));
    assert!(!Codebook::reinit_due(&cfg, 250, 0, Some(1500)));
    let icfg = ReinitConfig {
        until_iteration: Some(100),
        ..cfg.clone()
    };
    assert_eq!(icfg.last_iteration(Some(1500)), Some(100));
    assert_eq!(icfg.last_iteration(None), Some(100));
    assert!(!Codebook::reinit_due(&icfg, 150, 0, None));
    assert!(ReinitConfig {
        until_fraction: Some(1.5),
        ..cfg.clone()
    }
    .validate()
    .is_err());
    Ok(())
}

#[test]
fn kmeans_and_ema() -> R {
    let dim = 2;
    let mut rng = ModelRng::new(9);
    let store = ParamStore::new(4);
    let mut cb = Codebook::new(
        2,
        dim,
        CodebookUpdate::Ema {
            decay: 0.5,
            epsilon: 1e-5,
        },
        store.var_builder(),
    )?;
    // two clusters around (0,0) and (10,10)
    let z: Vec<f32> = (0..40)
        .flat_map(|i| {
            let c = if i % 2 == 0 { 0.0 } else { 10.0 };
            let j = (i / 2) as f32 * 0.01;
            [c + j, c - j]
        })
        .collect();
    cb.kmeans_init(&z, 10, &mut rng)?;
    assert!(cb.kmeans_done);
    let mut c = cb.codes()?;
    if c[0] > c[2] {
        c.swap(0, 2);
        c.swap(1, 3);
    }
    assert!(
        (c[0] - 0.095).abs() < 1e-3 && (c[2] - 10.095).abs() < 1e-3,
        "{c:?}"
    );
    // EMA pulls code 0 towards the mean of its assignments
    cb.set_codes(&[0.0, 0.0, 10.0, 10.0])?;
    let idx = nearest_codes(&[1.0, 1.0, 1.0, 1.0], &cb.codes()?, dim);
    for _ in 0..30 {
        cb.ema_update(&[1.0, 1.0, 1.0, 1.0], &idx)?;
    }
    let c = cb.codes()?;
    assert!(
        (c[0] - 1.0).abs() < 1e-3 && (c[1] - 1.0).abs() < 1e-3,
        "{c:?}"
    );
    Ok(())
}

#[test]
fn named_tensors_match_the_store_and_reference_size() -> R {
    for m in Method::ALL {
        let model = Model::init(&tiny_config(m), 0)?;
        let names: Vec<String> = model.named_tensors().into_iter().map(|(n, _)| n).collect();
        assert_eq!(names, model.params().unwrap().names(), "{m}");
        assert_eq!(model.decoder.is_some(), m.uses_decoder());
        assert_eq!(
            model.encoder.is_some(),
            m.uses_skills() && !m.uses_option_selector()
        );
        assert_eq!(model.selector.is_some(), m.uses_option_selector());
    }
    let model = Model::init(&ModelConfig::reference_workload(), 0)?;
    // 206096 encoder + 320 codebook + 181120 decoder (+16 no-skill) + 20736 time + 1207303 denoiser
    assert_eq!(
        model.num_params(),
        206_096 + 320 + 181_120 + 16 + 20_736 + 1_207_303
    );
    let names: Vec<String> = model.named_tensors().into_iter().map(|(n, _)| n).collect();
    assert!(names.contains(&"skill.encoder.0.weight".to_string()));
    assert!(names.contains(&"policy.denoiser.blocks.4.hidden.weight".to_string()));
    assert!(!names.contains(&"policy.denoiser.blocks.1.context.weight".to_string()));
    Ok(())
}

#[test]
fn same_seed_same_weights_and_losses() -> R {
    let cfg = tiny_config(Method::Lcsd);
    let run = |seed: u64| -> R<Vec<f32>> {
        let mut model = Model::init(&cfg, seed)?;
        let mut opt = model.optimizer()?;
        let batch = tiny_batch(&cfg, 5);
        let mut rng = ModelRng::new(77);
        let mut out = Vec::new();
        for it in 1..=6 {
            out.push(model.train_step(&batch, &mut opt, &mut rng, it, 0)?.total);
        }
        Ok(out)
    };
    assert_eq!(run(1)?, run(1)?);
    assert_ne!(run(1)?, run(2)?);
    Ok(())
}

#[test]
fn training_reduces_the_loss_for_every_preset() -> R {
    // The DT presets: `dt::dt_training_reduces_the_action_loss_for_every_dt_preset_item4`.
    for m in Method::DIFFUSION {
        let cfg = tiny_config(m);
        let mut model = Model::init(&cfg, 3)?;
        let mut opt = model.optimizer()?;
        let batch = tiny_batch(&cfg, 8);
        let mut eval_rng = ModelRng::new(100);
        let draw = NoiseDraw::draw(&mut eval_rng, batch.len(), 3, cfg.diffusion_steps);
        let before = model.loss_with(&batch, &draw)?;
        let mut rng = ModelRng::new(4);
        for it in 1..=150 {
            let r = model.train_step(&batch, &mut opt, &mut rng, it, 0)?;
            assert!(r.total.is_finite());
        }
        let after = model.loss_with(&batch, &draw)?;
        let (b, a) = (
            before.total.to_scalar::<f32>()?,
            after.total.to_scalar::<f32>()?,
        );
        assert!(a < 0.7 * b, "{m}: loss {b} -> {a}");
        assert!(
            after.ddpm < before.ddpm,
            "{m}: ddpm {} -> {}",
            before.ddpm,
            after.ddpm
        );
        if m.uses_decoder() {
            assert!(
                after.recon < before.recon,
                "{m}: recon {} -> {}",
                before.recon,
                after.recon
            );
        }
    }
    Ok(())
}

#[test]
fn decoder_gradient_reaches_the_encoder() -> R {
    // with only the reconstruction term, the encoder still gets a gradient (straight-through)
    let mut cfg = tiny_config(Method::Lcsd);
    cfg.gamma = 0.0;
    cfg.w_commit = 0.0;
    cfg.w_codebook = 0.0;
    let model = Model::init(&cfg, 0)?;
    let batch = tiny_batch(&cfg, 1);
    let l = model.loss(&batch, &mut ModelRng::new(0))?;
    let g = l.total.backward()?;
    let w = &model.encoder.as_ref().unwrap().mlp.layers[0].weight;
    let gw = g.get(w).expect("encoder gradient");
    assert!(gw.abs()?.sum_all()?.to_scalar::<f32>()? > 0.0);
    // and the codebook gets none from reconstruction alone
    assert!(g
        .get(&model.codebook.as_ref().unwrap().embeddings)
        .is_none());
    Ok(())
}

#[test]
fn lisa_holds_skills_for_horizon_steps() -> R {
    let cfg = tiny_config(Method::DiffusionLisa);
    let model = Model::init(&cfg, 0)?;
    let batch = tiny_batch(&cfg, 2);
    let l = model.loss(&batch, &mut ModelRng::new(0))?;
    let (anchors, of_step) = batch.hold_anchors(3);
    // trajectories of 5, 7, 3, 6 steps, horizon 3: anchors at 0,3 | 5,8,11 | 12 | 15,18
    assert_eq!(anchors, vec![0, 3, 5, 8, 11, 12, 15, 18]);
    assert_eq!(l.stats.indices.len(), anchors.len());
    for (i, &a) in of_step.iter().enumerate() {
        assert_eq!(l.stats.step_indices[i], l.stats.indices[a as usize]);
    }
    // inference: the trackers hold a skill for `horizon` steps
    let policy = model.policy()?;
    let mut trackers = vec![SkillTracker::new(); 2];
    let obs = Tensor::zeros((2, 6), candle_core::DType::F32, &Device::Cpu)?;
    let text = Tensor::ones((2, 8), candle_core::DType::F32, &Device::Cpu)?;
    let mut rng = ModelRng::new(1);
    let first = policy.act(&obs, &text, &mut trackers, &cfg.sampler, &mut rng)?;
    assert!(first.skills.iter().all(|s| s.is_some()));
    assert_eq!(trackers[0].step, 1);
    Ok(())
}

#[test]
fn inference_api() -> R {
    let cfg = tiny_config(Method::Lcsd);
    let model = Model::init(&cfg, 0)?;
    let policy = model.policy()?;
    let b = 4;
    let obs = Tensor::from_vec(
        (0..b * 6)
            .map(|i| (i as f32 * 0.37).sin())
            .collect::<Vec<_>>(),
        (b, 6),
        &Device::Cpu,
    )?;
    let text = Tensor::from_vec(
        (0..b * 8)
            .map(|i| (i as f32 * 0.11).cos())
            .collect::<Vec<_>>(),
        (b, 8),
        &Device::Cpu,
    )?;
    for sampler in [SamplerSpec::Ddpm, SamplerSpec::Ddim { steps: 5, eta: 0.0 }] {
        let mut trackers = vec![SkillTracker::new(); b];
        let a1 = policy.act(&obs, &text, &mut trackers, &sampler, &mut ModelRng::new(5))?;
        let mut trackers = vec![SkillTracker::new(); b];
        let a2 = policy.act(&obs, &text, &mut trackers, &sampler, &mut ModelRng::new(5))?;
        assert_eq!(a1, a2, "deterministic given the seed");
        let d = a1.discrete.as_ref().unwrap();
        assert!(d.iter().all(|&x| x < 3));
        assert!(a1.raw.iter().all(|v| v.abs() <= 1.0 + 1e-6));
        let skills = policy.skills(&obs, &text)?;
        assert_eq!(
            a1.skills,
            skills.iter().map(|&s| Some(s)).collect::<Vec<_>>()
        );
    }
    let rec = policy.reconstruct(&[
        vec![super::SkillId(1), super::SkillId(1), super::SkillId(3)],
        vec![],
    ])?;
    assert_eq!(rec.dims(), &[2, 8]);
    assert!(policy.reconstruct(&[vec![super::SkillId(9)]]).is_err());
    // the policy's weights are detached: no variable, no graph
    assert!(!model.policy()?.cfg.method.holds_skills());
    Ok(())
}

#[test]
fn checkpoint_round_trips_bit_for_bit() -> R {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("model.safetensors");
    let mut cfg = tiny_config(Method::Lcsd);
    cfg.codebook_update = CodebookUpdate::Ema {
        decay: 0.9,
        epsilon: 1e-5,
    };
    let mut model = Model::init(&cfg, 11)?;
    let mut opt = model.optimizer()?;
    let batch = tiny_batch(&cfg, 3);
    let mut rng = ModelRng::new(1);
    for it in 1..=3 {
        model.train_step(&batch, &mut opt, &mut rng, it, 0)?;
    }
    model.save(&path)?;
    let loaded = Model::load(&path)?;
    assert_eq!(loaded.cfg, model.cfg);
    let a = model.checkpoint_tensors()?;
    let b = loaded.checkpoint_tensors()?;
    assert_eq!(a.len(), b.len());
    for ((na, ta), (nb, tb)) in a.iter().zip(&b) {
        assert_eq!(na, nb);
        let (va, vb) = (ta.flatten_all()?, tb.flatten_all()?);
        match ta.dtype() {
            candle_core::DType::F32 => {
                let x: Vec<u32> = va.to_vec1::<f32>()?.iter().map(|v| v.to_bits()).collect();
                let y: Vec<u32> = vb.to_vec1::<f32>()?.iter().map(|v| v.to_bits()).collect();
                assert_eq!(x, y, "{na}");
            }
            _ => {
                let x: Vec<u64> = va.to_vec1::<f64>()?.iter().map(|v| v.to_bits()).collect();
                let y: Vec<u64> = vb.to_vec1::<f64>()?.iter().map(|v| v.to_bits()).collect();
                assert_eq!(x, y, "{na}");
            }
        }
    }
    // load_weights into a differently seeded model of the same config
    let mut other = Model::init(&cfg, 99)?;
    other.load_weights(&path)?;
    let w1 = model.named_tensors()[0].1.flatten_all()?.to_vec1::<f32>()?;
    let w2 = other.named_tensors()[0].1.flatten_all()?.to_vec1::<f32>()?;
    assert_eq!(w1, w2);
    // another architecture is refused, naming the field; another learning rate is not
    let mut wrong = Model::init(&tiny_config(Method::LcsdNoDecoder), 0)?;
    let e = wrong.load_weights(&path).unwrap_err();
    assert!(
        matches!(e, ModelError::Checkpoint { .. }) && e.to_string().contains("`method`"),
        "{e}"
    );
    let mut lr = cfg.clone();
    lr.optim.lr_policy = 1e-3;
    Model::init(&lr, 0)?.load_weights(&path)?;
    // a truncated file
    let bytes = std::fs::read(&path)?;
    let trunc = dir.path().join("trunc.safetensors");
    std::fs::write(&trunc, &bytes[..bytes.len() / 2])?;
    let e = Model::load(&trunc).unwrap_err();
    assert!(e.to_string().contains("trunc.safetensors"), "{e}");
    // a foreign safetensors file (no lcsd metadata)
    let foreign = dir.path().join("foreign.safetensors");
    let t = Tensor::zeros(3, candle_core::DType::F32, &Device::Cpu)?;
    candle_core::safetensors::save(
        &std::collections::HashMap::from([("x".to_string(), t)]),
        &foreign,
    )?;
    let e = Model::load(&foreign).unwrap_err();
    assert!(
        e.to_string().contains("not an lcsd model checkpoint"),
        "{e}"
    );
    // not a file at all
    assert!(matches!(
        Model::load(dir.path().join("missing")).unwrap_err(),
        ModelError::Io { .. }
    ));
    Ok(())
}

#[test]
fn bad_configs_and_batches_are_errors() -> R {
    let mut cfg = tiny_config(Method::Lcsd);
    cfg.recon_options = 6;
    let e = cfg.validate().unwrap_err();
    assert!(e.to_string().contains("recon_options"), "{e}");
    let mut cfg = tiny_config(Method::Lcsd);
    cfg.state_dim = 7;
    assert!(cfg.validate().is_err());
    let mut cfg = tiny_config(Method::Lcsd);
    cfg.denoiser_widths = vec![32, 16, 8];
    assert!(cfg.validate().is_err());
    assert!(ModelConfig::from_toml("methd = \"lcsd\"").is_err());
    let c = ModelConfig::from_toml(
        "method = \"diffusion-lisa\"\nnum_codes = 30\n[reinit]\nevery = 7\n",
    )?;
    assert_eq!(
        (c.method, c.num_codes, c.reinit.every),
        (Method::DiffusionLisa, 30, 7)
    );
    // `lisa` is no alias of `diffusion-lisa` any more: it is the Decision-Transformer LISA.
    assert_eq!(
        ModelConfig::from_toml("method = \"lisa\"")?.method,
        Method::Lisa
    );
    let s = toml::to_string(&ModelConfig::reference_workload())?;
    assert_eq!(
        ModelConfig::from_toml(&s)?,
        ModelConfig::reference_workload()
    );
    // batches
    assert!(Batch::new(2, vec![], 1, vec![], 1, vec![], vec![0]).is_err());
    assert!(Batch::new(2, vec![0.0; 4], 1, vec![0.0], 1, vec![0.0; 2], vec![0, 2]).is_ok());
    assert!(Batch::new(2, vec![0.0; 4], 1, vec![0.0], 1, vec![0.0; 2], vec![0, 1]).is_err());
    assert!(Batch::new(
        2,
        vec![0.0; 4],
        1,
        vec![0.0, 0.0],
        1,
        vec![0.0; 2],
        vec![0, 0, 2]
    )
    .is_err());
    assert!(Batch::new(
        2,
        vec![f32::NAN, 0.0, 0.0, 0.0],
        1,
        vec![0.0],
        1,
        vec![0.0; 2],
        vec![0, 2]
    )
    .is_err());
    let model = Model::init(&tiny_config(Method::Lcsd), 0)?;
    let wrong = Batch::new(2, vec![0.0; 4], 1, vec![0.0], 1, vec![0.0; 2], vec![0, 2])?;
    assert!(matches!(
        model.loss(&wrong, &mut ModelRng::new(0)),
        Err(ModelError::Batch(_))
    ));
    Ok(())
}

/// Issue 9: the reconstruction loss is the paper's squared L2 norm (sum over the embedding,
/// mean over trajectories) by default; `mean` divides it by L. Checked against a hand
/// computation from the decoder's own output, on the candle path and the fused path.
#[test]
fn reconstruction_reduction_matches_a_hand_computation() -> R {
    use super::fused::FusedTrainer;
    use super::skill_decoder::DecoderSlots;
    use super::ReconReduction;
    for reduction in [ReconReduction::Sum, ReconReduction::Mean] {
        let mut cfg = tiny_config(Method::Lcsd);
        cfg.recon_reduction = reduction;
        let model = Model::init(&cfg, 4)?;
        let batch = tiny_batch(&cfg, 8);
        let mut rng = ModelRng::new(3);
        let draw = NoiseDraw::draw(&mut rng, batch.len(), 3, cfg.diffusion_steps);
        let losses = model.loss_with(&batch, &draw)?;
        // By hand: the decoder's prediction for each trajectory from the chosen codes.
        let idx = &losses.stats.step_indices;
        let slots = DecoderSlots::new(idx, &batch.offsets, cfg.recon_options, cfg.decoder_input);
        let codes = model.codebook.as_ref().unwrap().codes()?;
        let d = cfg.skill_dim;
        let mut z_q = Vec::new();
        for &k in idx {
            z_q.extend_from_slice(&codes[k as usize * d..(k as usize + 1) * d]);
        }
        let z_q = Tensor::from_vec(z_q, (batch.len(), d), &Device::Cpu)?;
        let pred = model
            .decoder
            .as_ref()
            .unwrap()
            .forward(&z_q, &slots)?
            .to_vec2::<f32>()?;
        let (_, text, _) = batch.host();
        let l = cfg.text_dim;
        let n = batch.num_trajectories();
        let mut sq = 0f64;
        for (i, row) in pred.iter().enumerate() {
            for (j, &p) in row.iter().enumerate() {
                let e = p as f64 - text[i * l + j] as f64;
                sq += e * e;
            }
        }
        let want = match reduction {
            ReconReduction::Sum => sq / n as f64,
            ReconReduction::Mean => sq / (n * l) as f64,
        };
        assert!(
            (losses.recon as f64 - want).abs() < 1e-5 * want.max(1.0),
            "{reduction:?}: {} vs {want}",
            losses.recon
        );
        let fused = FusedTrainer::new(1).grads(&model.train_snapshot()?, &batch, &draw)?;
        assert!(
            (fused.recon as f64 - want).abs() < 1e-5 * want.max(1.0),
            "fused {reduction:?}: {} vs {want}",
            fused.recon
        );
    }
    Ok(())
}

/// Options added for issue 9 keep old checkpoints' behaviour when a stored configuration does
/// not name them, while new configurations get the paper's defaults.
#[test]
fn configurations_without_the_new_keys_keep_the_old_behaviour() -> R {
    use super::{ReconReduction, TextInput};
    // A configuration as the first version stored it: none of the new keys.
    let mut v = serde_json::to_value(ModelConfig::default())?;
    let o = v.as_object_mut().unwrap();
    for k in ["recon_reduction", "text_input", "obs", "decoder_input"] {
        o.remove(k);
    }
    o["reinit"]
        .as_object_mut()
        .unwrap()
        .remove("until_fraction");
    o["reinit"]
        .as_object_mut()
        .unwrap()
        .remove("until_iteration");
    let old = ModelConfig::from_stored_json(&v.to_string())?;
    assert_eq!(old.recon_reduction, ReconReduction::Mean);
    assert_eq!(old.text_input, TextInput::Raw);
    assert_eq!(old.obs, ObsSpec::Minigrid151);
    assert_eq!(old.reinit.until_fraction, None);
    // A user's TOML that leaves them out gets the new defaults.
    let user = ModelConfig::from_toml("method = \"lcsd\"\n")?;
    assert_eq!(user.recon_reduction, ReconReduction::Sum);
    assert_eq!(user.obs, ObsSpec::Minigrid151Unit);
    let new = ModelConfig::default();
    assert_eq!(new.recon_reduction, ReconReduction::Sum);
    assert_eq!(new.text_input, TextInput::Standardised);
    assert_eq!(new.obs, ObsSpec::Minigrid151Unit);
    assert_eq!(new.text_input_scale(), (384f32).sqrt());
    // A new configuration printed and read back keeps every new value.
    let back = ModelConfig::from_toml(&toml::to_string(&new)?)?;
    assert_eq!(back, new);
    Ok(())
}

#[test]
fn param_counts_from_the_config_match_the_built_model_item8() -> R {
    use super::skill_decoder::PadMode;
    // Every preset, with and without the options that change the shapes.
    for method in Method::ALL {
        for (every, pad) in [(true, PadMode::Learned), (false, PadMode::Zero)] {
            let mut cfg = tiny_config(method);
            cfg.condition_every_block = every;
            cfg.pad = pad;
            let counted: u64 = cfg.param_counts().iter().map(|p| p.params).sum();
            let model = Model::init(&cfg, 0)?;
            assert_eq!(counted, model.num_params() as u64, "{method} every={every}");
        }
        let cfg = ModelConfig::babyai(method);
        let counted: u64 = cfg.param_counts().iter().map(|p| p.params).sum();
        assert_eq!(
            counted,
            Model::init(&cfg, 0)?.num_params() as u64,
            "{method}"
        );
    }
    // The default needs little memory: well inside the training budget.
    let est = ModelConfig::default().memory_estimate(256, 16);
    assert!(est.total_bytes() < 1 << 30, "{}", est.describe());
    Ok(())
}

#[test]
fn oversized_configs_are_refused_before_allocation_item8() {
    // The cases, each refused by validate (which runs before anything is built) naming
    // the key and the limit.
    type Edit = fn(&mut ModelConfig);
    let cases: [(&str, Edit, &str); 7] = [
        ("num_codes", |c| c.num_codes = 100_000_000, "MAX_NUM_CODES"),
        (
            "encoder_hidden[0]",
            |c| c.encoder_hidden = vec![100_000_000, 100_000_000],
            "MAX_WIDTH",
        ),
        (
            "denoiser_widths[0]",
            |c| c.denoiser_widths = vec![1_000_000],
            "MAX_WIDTH",
        ),
        (
            "diffusion_steps",
            |c| c.diffusion_steps = 1_000_000_000,
            "MAX_DIFFUSION_STEPS",
        ),
        ("skill_dim", |c| c.skill_dim = 50_000_000, "MAX_WIDTH"),
        // Widths within the limit whose product is not: the part that weighs most is named.
        (
            "encoder_hidden",
            |c| c.encoder_hidden = vec![60_000; 40],
            "MAX_PARAMS",
        ),
        (
            "denoiser_widths (layers)",
            |c| {
                c.denoiser_widths = vec![8; 65];
                c.skips = false
            },
            "MAX_LAYERS",
        ),
    ];
    for (key, edit, constant) in cases {
        let mut cfg = ModelConfig::default();
        edit(&mut cfg);
        let t0 = std::time::Instant::now();
        let e = cfg.validate().unwrap_err().to_string();
        assert!(
            e.contains(&format!("`{key}`")) && e.contains(constant) && e.contains("limit"),
            "{key}: {e}"
        );
        assert!(t0.elapsed().as_secs() < 1, "{key}: validation allocated?");
        assert!(matches!(
            Model::init(&cfg, 0),
            Err(ModelError::Config { .. })
        ));
    }
    let e = ModelConfig {
        num_codes: 100_000_000,
        ..Default::default()
    }
    .validate()
    .unwrap_err();
    assert_eq!(
        e.to_string(),
        "model config: `num_codes`: 100000000 exceeds the limit 65536 (MAX_NUM_CODES in lcsd::limits)"
    );
    // At the limits themselves: accepted.
    let cfg = ModelConfig {
        num_codes: crate::limits::MAX_NUM_CODES,
        diffusion_steps: crate::limits::MAX_DIFFUSION_STEPS,
        ..Default::default()
    };
    cfg.validate().unwrap();
}

/// Saving the same model gives the same bytes every time (the header's keys sorted; before,
/// the metadata's order followed a `HashMap` and varied between saves), and the file loads.
#[test]
fn a_saved_checkpoint_is_byte_identical_every_time() -> R {
    let dir = tempfile::tempdir().unwrap();
    let model = Model::init(&tiny_config(Method::Lcsd), 5)?;
    let mut first: Option<Vec<u8>> = None;
    for i in 0..8 {
        let path = dir.path().join(format!("m{i}.safetensors"));
        model.save(&path)?;
        let bytes = std::fs::read(&path).unwrap();
        match &first {
            None => first = Some(bytes),
            Some(f) => assert!(f == &bytes, "save {i} differs from save 0"),
        }
        Model::load(&path)?;
    }
    let bytes = first.unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = std::str::from_utf8(&bytes[8..8 + n]).unwrap();
    let (f, v, c) = (
        header.find("\"format\"").unwrap(),
        header.find("\"version\"").unwrap(),
        header.find("\"config\"").unwrap(),
    );
    assert!(c < f && f < v, "metadata keys sorted: {header:.200}");
    assert_eq!(n % 8, 0, "header padded to 8 bytes");
    // No temporary file is left beside the checkpoints.
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    Ok(())
}
