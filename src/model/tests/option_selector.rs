//! LISA's option selector (`lisa`, `lisa-init`): its gradient against central finite
//! differences (f64), causality, parameter names and count, seeded dropout; as a model: options
//! chosen at the option steps and held for `horizon` steps, acting that reads what training
//! reads, the action loss reaching the selector only through the option steps, determinism.

use super::super::act::SkillTracker;
use super::super::dt::DtConfig;
use super::super::option_selector::{OptionSelector, SelectorInput};
use super::super::params::ParamStore;
use super::super::rng::ModelRng;
use super::super::{Method, Model, SamplerSpec, SkillId};
use super::{tiny_batch, tiny_config};
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};

type R<T = ()> = std::result::Result<T, Box<dyn std::error::Error>>;

const S: usize = 3;
const L: usize = 4;
const D: usize = 2;

fn tiny(dropout: f64) -> DtConfig {
    DtConfig {
        context: 4,
        hidden: 8,
        layers: 2,
        heads: 2,
        dropout,
        max_timestep: 12,
    }
}

/// N episodes of T steps with values from `seed`, in `dtype`.
fn input(n: usize, t: usize, seed: u64, dtype: DType) -> R<SelectorInput> {
    let mut rng = ModelRng::new(seed);
    let mut vals =
        |k: usize| -> Vec<f64> { (0..k).map(|_| rng.uniform_range(-1.0, 1.0)).collect() };
    let dev = Device::Cpu;
    Ok(SelectorInput {
        text: Tensor::from_vec(vals(n * L), (n, L), &dev)?.to_dtype(dtype)?,
        states: Tensor::from_vec(vals(n * t * S), (n, t, S), &dev)?.to_dtype(dtype)?,
        timesteps: (0..n * t).map(|i| (i % t) as u32).collect(),
    })
}

/// A fixed weighting of every output: a scalar whose gradient reaches every weight.
fn objective(out: &Tensor) -> R<Tensor> {
    let n = out.elem_count();
    let w: Vec<f64> = (0..n).map(|i| ((i * 37 % 11) as f64 - 5.0) / 5.0).collect();
    let w = Tensor::from_vec(w, out.shape(), out.device())?.to_dtype(out.dtype())?;
    Ok((out * w)?.sqr()?.sum_all()?)
}

#[test]
fn selector_gradient_matches_central_differences_item2() -> R {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F64, &Device::Cpu);
    let sel = OptionSelector::new(&tiny(0.0), S, L, D, vb)?;
    let mut x = input(2, 5, 3, DType::F64)?;
    // The states are inputs with a gradient too (the instruction is a frozen embedding).
    let states = Var::from_tensor(&x.states)?;
    x.states = states.as_tensor().clone();
    let grads = objective(&sel.forward(&x, None)?)?.backward()?;
    let mut vars: Vec<(String, Var)> = varmap.data().lock().unwrap().clone().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars.push(("states".into(), states));
    let h = 1e-5;
    let mut checked = 0;
    for (name, var) in &vars {
        let g = grads
            .get(var.as_tensor())
            .ok_or_else(|| format!("no gradient for {name}"))?
            .flatten_all()?
            .to_vec1::<f64>()?;
        let base = var.as_tensor().flatten_all()?.to_vec1::<f64>()?;
        let step = (base.len() / 5).max(1);
        for i in (0..base.len()).step_by(step) {
            let at = |delta: f64| -> R<f64> {
                let mut v = base.clone();
                v[i] += delta;
                var.set(&Tensor::from_vec(v, var.shape(), &Device::Cpu)?)?;
                let y = SelectorInput {
                    states: vars.last().unwrap().1.as_tensor().clone(),
                    ..x.clone()
                };
                Ok(objective(&sel.forward(&y, None)?)?.to_scalar::<f64>()?)
            };
            let fd = (at(h)? - at(-h)?) / (2.0 * h);
            at(0.0)?;
            let err = (fd - g[i]).abs() / (fd.abs() + g[i].abs()).max(1e-6);
            assert!(
                err < 1e-4 || (fd - g[i]).abs() < 1e-8,
                "{name}[{i}]: autograd {} vs finite differences {fd}",
                g[i]
            );
            checked += 1;
        }
    }
    assert!(checked > 100, "only {checked} entries checked");
    Ok(())
}

#[test]
fn selector_never_reads_a_later_state_item2() -> R {
    let store = ParamStore::new(4);
    let sel = OptionSelector::new(&tiny(0.0), S, L, D, store.var_builder())?;
    let x = input(1, 6, 5, DType::F32)?;
    let base = sel.forward(&x, None)?.to_vec3::<f32>()?;
    let mut v = x.states.flatten_all()?.to_vec1::<f32>()?;
    for e in &mut v[3 * S..4 * S] {
        *e += 0.7;
    }
    let y = SelectorInput {
        states: Tensor::from_vec(v, x.states.shape(), &Device::Cpu)?,
        ..x.clone()
    };
    let after = sel.forward(&y, None)?.to_vec3::<f32>()?;
    for t in 0..3 {
        assert_eq!(after[0][t], base[0][t], "step {t} read state 3");
    }
    for t in 3..6 {
        let moved: f32 = (0..D).map(|k| (after[0][t][k] - base[0][t][k]).abs()).sum();
        assert!(moved > 1e-5, "step {t} ignores state 3");
    }
    // Every output reads the instruction.
    let z = SelectorInput {
        text: (&x.text + 0.5)?,
        ..x.clone()
    };
    let other = sel.forward(&z, None)?.to_vec3::<f32>()?;
    assert!((0..6).all(|t| other[0][t] != base[0][t]));
    // A padded episode gives the outputs of the episode alone.
    let short = SelectorInput {
        states: x.states.narrow(1, 0, 2)?,
        timesteps: x.timesteps[..2].to_vec(),
        ..x.clone()
    };
    let alone = sel.forward(&short, None)?.to_vec3::<f32>()?;
    for t in 0..2 {
        for k in 0..D {
            assert!((alone[0][t][k] - base[0][t][k]).abs() < 1e-5);
        }
    }
    Ok(())
}

/// Acting reads the selector at one step per episode ([`OptionSelector::forward_at`], the last
/// block at that position only): the same options as the full forward at those steps, for one
/// and two blocks, rows of different lengths (right-padded) and steps anywhere in the window.
#[test]
fn selector_read_at_one_step_equals_the_full_forward_there_item2() -> R {
    for layers in [1, 2] {
        let cfg = DtConfig {
            layers,
            ..tiny(0.3)
        };
        let store = ParamStore::new(9 + layers as u64);
        let sel = OptionSelector::new(&cfg, S, L, D, store.var_builder())?;
        let x = input(4, 7, 21, DType::F32)?;
        let full = sel.forward(&x, None)?.to_vec3::<f32>()?;
        let at = [6, 0, 3, 5];
        let one = sel.forward_at(&x, &at)?.to_vec2::<f32>()?;
        for (i, &a) in at.iter().enumerate() {
            for k in 0..D {
                let (f, o) = (full[i][a][k], one[i][k]);
                assert!(
                    (f - o).abs() <= 1e-5 * (1.0 + f.abs()),
                    "layers {layers}, episode {i}, step {a}: {o} against {f}"
                );
            }
        }
        // Out-of-window steps are an error, not a panic.
        assert!(sel.forward_at(&x, &[7, 0, 0, 0]).is_err());
        assert!(sel.forward_at(&x, &[0, 0]).is_err());
    }
    Ok(())
}

#[test]
fn selector_names_count_and_seeded_dropout_item2() -> R {
    let cfg = tiny(0.3);
    let store = ParamStore::new(0);
    let sel = OptionSelector::new(&cfg, S, L, D, store.var_builder().pp("skill.selector"))?;
    assert_eq!(
        sel.num_params() as u64,
        OptionSelector::param_count(&cfg, S, L, D)
    );
    assert_eq!(store.num_params(), sel.num_params());
    let mut names: Vec<String> = sel
        .named_tensors("skill.selector")
        .into_iter()
        .map(|(n, _)| n)
        .collect();
    names.sort();
    assert_eq!(names, store.names());
    for n in [
        "skill.selector.embed_lang.weight",
        "skill.selector.embed_state.bias",
        "skill.selector.embed_time.weight",
        "skill.selector.blocks.1.attn.qkv.weight",
        "skill.selector.blocks.0.mlp.1.bias",
        "skill.selector.ln_f.weight",
        "skill.selector.head.weight",
    ] {
        assert!(names.contains(&n.to_string()), "{n}");
    }
    let x = input(2, 4, 1, DType::F32)?;
    let run = |seed: u64| -> R<Vec<Vec<Vec<f32>>>> {
        Ok(sel
            .forward(&x, Some(&mut ModelRng::new(seed)))?
            .to_vec3::<f32>()?)
    };
    assert_eq!(run(7)?, run(7)?, "dropout is seeded");
    assert_ne!(run(7)?, run(8)?, "dropout is live in training");
    let inference = sel.forward(&x, None)?.to_vec3::<f32>()?;
    assert_eq!(inference, sel.forward(&x, None)?.to_vec3::<f32>()?);
    assert!(OptionSelector::new(
        &DtConfig {
            heads: 3,
            ..cfg.clone()
        },
        S,
        L,
        D,
        ParamStore::new(0).var_builder()
    )
    .is_err());
    Ok(())
}

/// `steps` actions of one environment over the first `steps` states of `obs` (rows of S), the
/// skill in force at each.
fn act_skills(
    policy: &super::super::Policy,
    obs: &[f32],
    text: &[f32],
    s: usize,
    steps: usize,
) -> R<(Vec<SkillId>, SkillTracker)> {
    let mut trackers = vec![SkillTracker::new()];
    let mut skills = Vec::new();
    for t in 0..steps {
        let act = policy.act_slices(
            &obs[t * s..(t + 1) * s],
            text,
            &mut trackers,
            &SamplerSpec::Ddpm,
            &mut ModelRng::new(0),
        )?;
        skills.push(act.skills[0].ok_or("no skill")?);
    }
    Ok((skills, trackers.remove(0)))
}

#[test]
fn lisa_options_are_chosen_every_horizon_steps_from_the_episode_so_far_item2() -> R {
    for m in [Method::Lisa, Method::LisaInit] {
        let mut cfg = tiny_config(m);
        cfg.horizon = 4;
        cfg.num_codes = 5;
        let model = Model::init(&cfg, 2)?;
        assert!(model.selector.is_some() && model.encoder.is_none(), "{m}");
        let policy = model.policy()?;
        assert!(!policy.tracks_gradients());
        let (s, l) = (cfg.state_dim, cfg.text_dim);
        let steps = 14;
        let mut rng = ModelRng::new(9);
        let obs: Vec<f32> = (0..steps * s)
            .map(|_| rng.uniform_range(-2.0, 2.0) as f32)
            .collect();
        let text: Vec<f32> = (0..l).map(|i| (i as f32 * 0.3).sin()).collect();
        let (skills, tracker) = act_skills(&policy, &obs, &text, s, steps)?;
        // Held for `horizon` steps, chosen at steps 0, 4, 8, 12.
        let h = cfg.horizon;
        assert!(
            (0..steps).all(|t| skills[t] == skills[t - t % h]),
            "{m}: held"
        );
        assert_eq!(tracker.history.len(), steps, "{m}: the episode so far");
        // Acting reads what training and the offline views read: the selector over the
        // episode from its start, at the option steps.
        let o = Tensor::from_slice(&obs, (steps, s), &Device::Cpu)?;
        let t = Tensor::from_vec(text.repeat(steps), (steps, l), &Device::Cpu)?;
        assert_eq!(policy.episode_skills(&o, &t)?, skills, "{m}");
        // A change between two option steps moves no option before it: the options of steps
        // 0..=4 stay; the steps after may move.
        let mut changed = obs.clone();
        for e in &mut changed[5 * s..6 * s] {
            *e += 3.0;
        }
        let (after, _) = act_skills(&policy, &changed, &text, s, steps)?;
        assert_eq!(after[..8], skills[..8], "{m}");
        let z0 = policy.encode(&o, &t)?;
        let c = Tensor::from_slice(&changed, (steps, s), &Device::Cpu)?;
        let z1 = policy.encode(&c, &t)?;
        let d = cfg.skill_dim;
        assert_eq!(z0[..5 * d], z1[..5 * d], "{m}: encode is causal");
        assert_ne!(
            z0[8 * d..9 * d],
            z1[8 * d..9 * d],
            "{m}: the option of step 8 reads step 5"
        );
    }
    Ok(())
}

#[test]
fn lisa_history_is_bounded_by_the_timestep_table_item2() -> R {
    let mut cfg = tiny_config(Method::Lisa);
    cfg.dt.max_timestep = 6;
    let policy = Model::init(&cfg, 5)?.policy()?;
    let s = cfg.state_dim;
    let steps = 20;
    let obs: Vec<f32> = (0..steps * s).map(|i| (i as f32 * 0.37).cos()).collect();
    let text = vec![0.1f32; cfg.text_dim];
    let (skills, tracker) = act_skills(&policy, &obs, &text, s, steps)?;
    assert_eq!(skills.len(), steps);
    assert_eq!(tracker.history.len(), cfg.dt.max_timestep - 1);
    assert_eq!(tracker.history.last().unwrap()[..], obs[(steps - 1) * s..]);
    Ok(())
}

#[test]
fn lisa_action_loss_reaches_the_selector_only_at_option_steps_item2() -> R {
    let mut cfg = tiny_config(Method::Lisa);
    cfg.dt.dropout = 0.0;
    let model = Model::init(&cfg, 3)?;
    let batch = tiny_batch(&cfg, 4);
    let sel = model.selector.as_ref().ok_or("no selector")?;
    let (anchors, _) = batch.hold_anchors(cfg.horizon);
    let sk = model.selector_forward(sel, &batch, &mut ModelRng::new(1))?;
    assert_eq!(sk.cond.dims(), &[batch.len(), cfg.skill_dim]);
    assert_eq!(sk.stats.indices.len(), anchors.len());
    assert_eq!(sk.stats.step_indices.len(), batch.len());
    // The condition rows of the option steps, then of the steps that hold an option.
    let rows = |pick: &dyn Fn(u32) -> bool| -> R<Tensor> {
        let idx: Vec<u32> = (0..batch.len() as u32).filter(|&i| pick(i)).collect();
        let n = idx.len();
        Ok(sk
            .cond
            .index_select(&Tensor::from_vec(idx, n, &Device::Cpu)?, 0)?)
    };
    let grad_norm = |t: Tensor| -> R<f32> {
        let grads = t.sqr()?.sum_all()?.backward()?;
        Ok(match grads.get(&sel.head.weight) {
            Some(g) => g.sqr()?.sum_all()?.to_scalar::<f32>()?,
            None => 0.0,
        })
    };
    assert!(grad_norm(rows(&|i| anchors.contains(&i))?)? > 0.0);
    assert_eq!(grad_norm(rows(&|i| !anchors.contains(&i))?)?, 0.0);
    // The held rows carry the option step's code all the same.
    let cond = sk.cond.to_vec2::<f32>()?;
    let (_, of_step) = batch.hold_anchors(cfg.horizon);
    for (i, &a) in of_step.iter().enumerate() {
        assert_eq!(cond[i], cond[anchors[a as usize] as usize]);
    }
    Ok(())
}

#[test]
fn lisa_training_is_deterministic_and_learns_item2() -> R {
    let cfg = tiny_config(Method::Lisa);
    let batch = tiny_batch(&cfg, 8);
    let run = |rng_seed: u64, steps: u64| -> R<Vec<f32>> {
        let mut model = Model::init(&cfg, 3)?;
        let mut opt = model.optimizer()?;
        let mut rng = ModelRng::new(rng_seed);
        let mut out = Vec::new();
        for it in 1..=steps {
            out.push(model.train_step(&batch, &mut opt, &mut rng, it, 0)?.total);
        }
        Ok(out)
    };
    let a = run(4, 6)?;
    assert_eq!(a, run(4, 6)?, "same seeds, same losses");
    assert_ne!(
        a,
        run(5, 6)?,
        "the selector's and the DT's dropout are drawn from the step's seed"
    );
    // The selector's weights are trained (skill group) and named in checkpoints.
    let model = Model::init(&cfg, 3)?;
    let trainable = model.trainable()?;
    assert!(trainable
        .iter()
        .any(|(n, _, g)| n == "skill.selector.head.weight" && *g == 1));
    assert!(!trainable
        .iter()
        .any(|(n, _, _)| n.starts_with("skill.encoder")));
    let counted: u64 = cfg.param_counts().iter().map(|p| p.params).sum();
    assert_eq!(counted, model.num_params() as u64);
    assert!(cfg
        .param_counts()
        .iter()
        .any(|p| p.part == "option selector"));
    Ok(())
}
