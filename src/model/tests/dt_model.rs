//! The Decision-Transformer presets as models: training (loss down, determinism, k-means
//! start of LISA's codebook), acting on a rolling context, checkpoints (old `lisa` names,
//! DT vs diffusion weights) and bad input.

use super::super::act::SkillTracker;
use super::super::batch::Batch;
use super::super::dt::DtInput;
use super::super::rng::ModelRng;
use super::super::{Method, Model, ModelConfig, NoiseDraw, PolicyHead, SamplerSpec};
use super::{tiny_batch, tiny_config};
use candle_core::{Device, Tensor};

type R<T = ()> = std::result::Result<T, Box<dyn std::error::Error>>;

fn action_ce(model: &Model, batch: &Batch) -> R<f32> {
    // The same dropout masks every time: a fixed generator.
    let l = model.loss(batch, &mut ModelRng::new(100))?;
    Ok(l.action_ce.ok_or("a DT loss without action_ce")?)
}

#[test]
fn dt_training_reduces_the_action_loss_for_every_dt_preset_item4() -> R {
    for m in Method::DT {
        let mut cfg = tiny_config(m);
        cfg.optim.lr_policy = 3e-3;
        cfg.optim.lr_skill = 3e-3;
        let mut model = Model::init(&cfg, 3)?;
        assert!(matches!(model.head, PolicyHead::Dt(_)), "{m}");
        let mut opt = model.optimizer()?;
        let batch = tiny_batch(&cfg, 8);
        let before = action_ce(&model, &batch)?;
        let mut rng = ModelRng::new(4);
        let mut reports = Vec::new();
        for it in 1..=80 {
            let r = model.train_step(&batch, &mut opt, &mut rng, it, 0)?;
            assert!(r.total.is_finite() && r.ddpm == 0.0, "{m}");
            reports.push(r);
        }
        let after = action_ce(&model, &batch)?;
        assert!(after < 0.7 * before, "{m}: action loss {before} -> {after}");
        if m.uses_decoder() {
            assert!(reports[79].recon < reports[0].recon, "{m}: reconstruction");
        }
        // Same seeds, same steps.
        let mut twin = Model::init(&cfg, 3)?;
        let mut opt2 = twin.optimizer()?;
        let mut rng2 = ModelRng::new(4);
        for (it, want) in reports.iter().take(5).enumerate() {
            let got = twin.train_step(&batch, &mut opt2, &mut rng2, it as u64 + 1, 0)?;
            assert_eq!(&got, want, "{m}: step {it}");
        }
    }
    Ok(())
}

#[test]
fn lisa_codebook_starts_from_kmeans_and_lisa_init_also_reinitialises_item2() -> R {
    let batch = tiny_batch(&tiny_config(Method::Lisa), 8);
    for (m, reinit) in [(Method::Lisa, false), (Method::LisaInit, true)] {
        let cfg = tiny_config(m);
        assert!(m.kmeans_init() && m.holds_skills() && !m.uses_decoder());
        assert_eq!(m.uses_reinit(), reinit);
        let mut model = Model::init(&cfg, 1)?;
        assert!(
            model.maybe_kmeans_init(&batch, &mut ModelRng::new(0))?,
            "{m}"
        );
        assert!(
            !model.maybe_kmeans_init(&batch, &mut ModelRng::new(0))?,
            "{m}: once"
        );
    }
    // LISA's published VQ for BabyAI: EMA codebook, commitment weight 20, no decoder.
    let c = ModelConfig::babyai(Method::Lisa);
    assert_eq!(c.w_commit, 20.0);
    assert!(matches!(
        c.codebook_update,
        super::super::CodebookUpdate::Ema { decay, .. } if decay == 0.99
    ));
    assert_eq!(
        (c.dt.context, c.dt.hidden, c.dt.layers, c.dt.heads),
        (10, 128, 1, 4)
    );
    assert!(!Method::LcsdDt.kmeans_init());
    Ok(())
}

#[test]
fn dt_policy_acts_on_a_rolling_context_of_k_steps_item4() -> R {
    for m in [Method::LangDt, Method::Lisa, Method::LcsdDt] {
        let cfg = tiny_config(m);
        let model = Model::init(&cfg, 2)?;
        let policy = model.policy()?;
        assert!(policy.is_dt() && policy.fused().is_none() && !policy.tracks_gradients());
        let batch = tiny_batch(&cfg, 1);
        let (obs, text, _) = batch.host();
        let (s, l) = (cfg.state_dim, cfg.text_dim);
        let k = cfg.dt.context;
        // Two environments stepping through the first trajectory's 5 states and then repeats.
        let mut trackers = vec![SkillTracker::new(); 2];
        let (mut seen_obs, mut seen_cond, mut chosen) = (Vec::new(), Vec::new(), Vec::new());
        let mut skills = Vec::new();
        for step in 0..9 {
            let row = step % 5;
            let o: Vec<f32> = [&obs[row * s..(row + 1) * s]; 2].concat();
            let t: Vec<f32> = [&text[..l]; 2].concat();
            let act = policy.act_slices(
                &o,
                &t,
                &mut trackers,
                &SamplerSpec::Ddpm,
                &mut ModelRng::new(0),
            )?;
            let d = act.discrete.clone().ok_or("no discrete actions")?;
            assert_eq!(d[0], d[1], "{m}: the same inputs, the same action");
            assert!(trackers[0].context.len() < k);
            assert_eq!(trackers[0].step, step + 1);
            let last = trackers[0].context.last().ok_or("no context")?;
            seen_obs.push(last.obs.clone());
            seen_cond.push(last.cond.clone());
            chosen.push(d[0]);
            skills.push(act.skills[0]);
        }
        assert_eq!(skills.iter().all(|k| k.is_some()), m.uses_skills(), "{m}");
        if m.holds_skills() {
            let h = cfg.horizon;
            assert!((0..9).all(|i| skills[i] == skills[i - i % h]), "{m}: held");
        }
        // The last action is the one the transformer gives for the last K steps as a window.
        let first = 9 - k;
        let a = cfg.action.dim();
        let mut onehot = vec![0f32; k * a];
        for (j, &c) in chosen[first..].iter().enumerate() {
            onehot[j * a + c] = 1.0;
        }
        let c = seen_cond[0].len();
        let dt = match &model.head {
            PolicyHead::Dt(dt) => dt,
            _ => return Err("not a DT".into()),
        };
        let x = DtInput {
            states: Tensor::from_vec(seen_obs[first..].concat(), (1, k, s), &Device::Cpu)?,
            cond: Tensor::from_vec(seen_cond[first..].concat(), (1, k, c), &Device::Cpu)?,
            actions: Tensor::from_vec(onehot, (1, k, a), &Device::Cpu)?,
            timesteps: (first as u32..9).collect(),
        };
        let logits = dt.forward(&x, None)?.to_vec3::<f32>()?;
        let row = &logits[0][k - 1];
        let best = (0..a)
            .max_by(|&x, &y| row[x].total_cmp(&row[y]).then(y.cmp(&x)))
            .unwrap();
        assert_eq!(best, chosen[8], "{m}");
    }
    Ok(())
}

#[test]
fn old_lisa_configurations_load_as_diffusion_lisa_item3() -> R {
    for (dt_m, diffusion_m) in [
        (Method::Lisa, Method::DiffusionLisa),
        (Method::LisaInit, Method::DiffusionLisaInit),
    ] {
        let mut v = serde_json::to_value(ModelConfig::babyai(diffusion_m))?;
        let o = v.as_object_mut().ok_or("not an object")?;
        o.insert("method".into(), dt_m.name().into());
        o.remove("dt");
        // Written before the DT presets: `lisa` without a `dt` section is the diffusion model.
        let old = ModelConfig::from_stored_json(&v.to_string())?;
        assert_eq!(old.method, diffusion_m);
        // Written since: it is the DT LISA.
        let new = serde_json::to_string(&ModelConfig::babyai(dt_m))?;
        assert_eq!(ModelConfig::from_stored_json(&new)?.method, dt_m);
    }
    // The old names are not aliases any more.
    assert_eq!("lisa".parse::<Method>()?, Method::Lisa);
    assert!(serde_json::from_str::<Method>("\"diffusion-lisa\"")? == Method::DiffusionLisa);
    let e = "lisa-dt".parse::<Method>().unwrap_err();
    assert!(e.contains("lang-dt") && e.contains("lcsd-dt"), "{e}");
    Ok(())
}

#[test]
fn dt_and_diffusion_weights_never_mix_item6() -> R {
    let dir = tempfile::tempdir()?;
    let dt_path = dir.path().join("dt.safetensors");
    let diff_path = dir.path().join("diff.safetensors");
    Model::init(&tiny_config(Method::Lisa), 0)?.save(&dt_path)?;
    Model::init(&tiny_config(Method::DiffusionLisa), 0)?.save(&diff_path)?;
    assert_eq!(Model::load(&dt_path)?.cfg.method, Method::Lisa);
    assert_eq!(Model::load(&diff_path)?.cfg.method, Method::DiffusionLisa);
    // A DT checkpoint into a diffusion model and the reverse: the method is named.
    for (into, from) in [
        (Method::DiffusionLisa, &dt_path),
        (Method::Lisa, &diff_path),
    ] {
        let e = Model::init(&tiny_config(into), 0)?
            .load_weights(from)
            .unwrap_err()
            .to_string();
        assert!(e.contains("`method`") && e.contains("not loadable"), "{e}");
    }
    // The diffusion-only entry points refuse a DT model with a message, never a panic.
    let dt = Model::init(&tiny_config(Method::LangDt), 0)?;
    let batch = tiny_batch(&dt.cfg, 1);
    let draw = NoiseDraw::draw(&mut ModelRng::new(0), batch.len(), 3, 10);
    let e = dt.loss_with(&batch, &draw).unwrap_err().to_string();
    assert!(e.contains("lang-dt is a Decision-Transformer model"), "{e}");
    assert!(super::super::fused::FusedPolicy::new(&dt.param_snapshot()).is_err());
    // A preset without codes asked for them.
    let p = dt.policy()?;
    let (o, t) = (
        &batch.obs,
        &batch.text.narrow(0, 0, 1)?.repeat((batch.len(), 1))?,
    );
    let e = p.skills(o, t).unwrap_err().to_string();
    assert!(e.contains("lang-dt has no skills"), "{e}");
    let lisa = Model::init(&tiny_config(Method::Lisa), 0)?.policy()?;
    let e = lisa.reconstruct(&[vec![]]).unwrap_err().to_string();
    assert!(e.contains("lisa has no skill decoder"), "{e}");
    // Continuous actions, and bad sizes, name the key.
    let mut c = tiny_config(Method::LcsdDt);
    c.action = super::super::ActionSpec::Continuous {
        min: vec![-1.0; 2],
        max: vec![1.0; 2],
    };
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("`action`") && e.contains("discrete"), "{e}");
    let mut c = tiny_config(Method::LcsdDt);
    c.dt.heads = 3;
    assert!(c.validate().unwrap_err().to_string().contains("`dt.heads`"));
    Ok(())
}

#[test]
fn dt_windows_cover_every_step_once_and_check_the_timestep_table_item6() -> R {
    let mut cfg = tiny_config(Method::LcsdDt);
    let batch = tiny_batch(&cfg, 2); // trajectories of 5, 7, 3, 6 steps
    let w = batch.dt_windows(4);
    assert_eq!((w.windows, w.width), (2 + 2 + 1 + 2, 4));
    let mut real: Vec<u32> = (0..w.index.len())
        .filter(|&i| w.weight[i] > 0.0)
        .map(|i| w.index[i])
        .collect();
    real.sort();
    assert_eq!(real, (0..batch.len() as u32).collect::<Vec<_>>());
    // A context longer than every episode: windows as wide as the longest one.
    cfg.dt.context = 50;
    let w = batch.dt_windows(cfg.dt.context);
    assert_eq!((w.windows, w.width), (4, 7));
    let mut model = Model::init(&cfg, 0)?;
    let mut opt = model.optimizer()?;
    let r = model.train_step(&batch, &mut opt, &mut ModelRng::new(1), 1, 0)?;
    assert!(r.action_ce.is_some_and(f32::is_finite));
    // Episode positions past the timestep table are refused by name.
    let late = batch
        .clone()
        .with_episode_steps((0..batch.len()).map(|i| i + 30).collect())?;
    let e = model
        .loss(&late, &mut ModelRng::new(0))
        .unwrap_err()
        .to_string();
    assert!(e.contains("dt.max_timestep = 32"), "{e}");
    Ok(())
}
