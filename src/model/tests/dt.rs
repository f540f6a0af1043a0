//! The Decision Transformer on its own: its loss gradient against central finite differences
//! (f64), causality (a later token never changes an earlier logit), padding, seeded dropout and
//! determinism.

use super::super::dt::{cross_entropy, DecisionTransformer, DtConfig, DtInput};
use super::super::params::ParamStore;
use super::super::rng::ModelRng;
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{Optimizer, VarBuilder, VarMap, SGD};

type R<T = ()> = std::result::Result<T, Box<dyn std::error::Error>>;

const S: usize = 3;
const C: usize = 2;
const A: usize = 3;

fn tiny_dt(dropout: f64) -> DtConfig {
    DtConfig {
        context: 4,
        hidden: 8,
        layers: 2,
        heads: 2,
        dropout,
        max_timestep: 12,
    }
}

/// W windows of T steps, values from `seed`, in `dtype`; one-hot actions with their indices.
fn input(w: usize, t: usize, seed: u64, dtype: DType) -> R<(DtInput, Vec<u32>)> {
    let mut rng = ModelRng::new(seed);
    let mut vals =
        |n: usize| -> R<Vec<f64>> { Ok((0..n).map(|_| rng.uniform_range(-1.0, 1.0)).collect()) };
    let dev = Device::Cpu;
    let states = Tensor::from_vec(vals(w * t * S)?, (w, t, S), &dev)?.to_dtype(dtype)?;
    let cond = Tensor::from_vec(vals(w * t * C)?, (w, t, C), &dev)?.to_dtype(dtype)?;
    let targets: Vec<u32> = (0..w * t)
        .map(|i| ((i * 7 + seed as usize) % A) as u32)
        .collect();
    let mut onehot = vec![0f64; w * t * A];
    for (i, &k) in targets.iter().enumerate() {
        onehot[i * A + k as usize] = 1.0;
    }
    let actions = Tensor::from_vec(onehot, (w, t, A), &dev)?.to_dtype(dtype)?;
    let timesteps = (0..w * t).map(|i| (i % t + 2 * (i / t)) as u32).collect();
    Ok((
        DtInput {
            states,
            cond,
            actions,
            timesteps,
        },
        targets,
    ))
}

fn loss(dt: &DecisionTransformer, x: &DtInput, targets: &[u32], weight: &[f32]) -> R<Tensor> {
    let logits = dt.forward(x, None)?;
    let (w, t, a) = logits.dims3()?;
    Ok(cross_entropy(
        &logits.reshape((w * t, a))?,
        targets,
        weight,
    )?)
}

fn scalar64(t: &Tensor) -> R<f64> {
    Ok(t.to_dtype(DType::F64)?.to_scalar::<f64>()?)
}

#[test]
fn dt_gradient_matches_central_differences_item3() -> R {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F64, &Device::Cpu);
    let dt = DecisionTransformer::new(&tiny_dt(0.0), S, C, A, vb)?;
    let (mut x, targets) = input(2, 4, 3, DType::F64)?;
    // The condition is an input with a gradient (z_q's straight-through path needs it).
    let cond = Var::from_tensor(&x.cond)?;
    x.cond = cond.as_tensor().clone();
    // The second window has two real steps and two of padding.
    let weight = [1.0f32, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0];
    let grads = loss(&dt, &x, &targets, &weight)?.backward()?;
    let mut vars: Vec<(String, Var)> = varmap.data().lock().unwrap().clone().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars.push(("cond".into(), cond));
    let h = 1e-5;
    let mut checked = 0;
    for (name, var) in &vars {
        let g = grads
            .get(var.as_tensor())
            .ok_or_else(|| format!("no gradient for {name}"))?
            .flatten_all()?
            .to_vec1::<f64>()?;
        let base = var.as_tensor().flatten_all()?.to_vec1::<f64>()?;
        // A spread of entries of every tensor (all of the small ones).
        let step = (base.len() / 5).max(1);
        for i in (0..base.len()).step_by(step) {
            let at = |delta: f64| -> R<f64> {
                let mut v = base.clone();
                v[i] += delta;
                var.set(&Tensor::from_vec(v, var.shape(), &Device::Cpu)?)?;
                let x = DtInput {
                    cond: vars.last().unwrap().1.as_tensor().clone(),
                    ..x.clone()
                };
                scalar64(&loss(&dt, &x, &targets, &weight)?)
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
fn dt_later_tokens_never_change_earlier_logits_item3() -> R {
    let store = ParamStore::new(4);
    let dt = DecisionTransformer::new(&tiny_dt(0.0), S, C, A, store.var_builder())?;
    let (x, _) = input(1, 4, 5, DType::F32)?;
    let base = dt.forward(&x, None)?.to_vec3::<f32>()?;
    // Change step 2's state and condition and step 1's action: the logits of steps 0 and 1
    // (read at their state tokens, before a_1) must not move; step 2's must.
    let bump = |t: &Tensor, step: usize| -> R<Tensor> {
        let mut v = t.flatten_all()?.to_vec1::<f32>()?;
        let d = t.dims()[2];
        for x in &mut v[step * d..(step + 1) * d] {
            *x += 0.7;
        }
        Ok(Tensor::from_vec(v, t.shape(), &Device::Cpu)?)
    };
    let y = DtInput {
        states: bump(&x.states, 2)?,
        cond: bump(&x.cond, 2)?,
        actions: bump(&x.actions, 1)?,
        ..x.clone()
    };
    let after = dt.forward(&y, None)?.to_vec3::<f32>()?;
    for step in 0..2 {
        assert_eq!(after[0][step], base[0][step], "step {step} saw the future");
    }
    let moved: f32 = (0..A).map(|k| (after[0][2][k] - base[0][2][k]).abs()).sum();
    assert!(moved > 1e-4, "step 2's logits ignore its own state");
    // Step 3 sees a_1 and s_2: it moves too; and a_3 alone changes nothing at all.
    let z = DtInput {
        actions: bump(&x.actions, 3)?,
        ..x.clone()
    };
    assert_eq!(dt.forward(&z, None)?.to_vec3::<f32>()?, base);
    Ok(())
}

#[test]
fn dt_padded_window_gives_the_logits_of_the_window_alone_item3() -> R {
    let store = ParamStore::new(6);
    let dt = DecisionTransformer::new(&tiny_dt(0.0), S, C, A, store.var_builder())?;
    let (x, _) = input(1, 4, 7, DType::F32)?;
    let full = dt.forward(&x, None)?.to_vec3::<f32>()?;
    let short = DtInput {
        states: x.states.narrow(1, 0, 2)?,
        cond: x.cond.narrow(1, 0, 2)?,
        actions: x.actions.narrow(1, 0, 2)?,
        timesteps: x.timesteps[..2].to_vec(),
    };
    let alone = dt.forward(&short, None)?.to_vec3::<f32>()?;
    for step in 0..2 {
        for k in 0..A {
            assert!((alone[0][step][k] - full[0][step][k]).abs() < 1e-5);
        }
    }
    Ok(())
}

/// Losses of `steps` SGD steps from weights of `seed` with dropout drawn from `drop_seed`.
fn sgd_losses(seed: u64, drop_seed: u64, steps: usize) -> R<Vec<f32>> {
    let store = ParamStore::new(seed);
    let dt = DecisionTransformer::new(&tiny_dt(0.1), S, C, A, store.var_builder())?;
    let (x, targets) = input(3, 4, 11, DType::F32)?;
    let weight = vec![1.0f32; targets.len()];
    let vars: Vec<Var> = store.named_vars().into_iter().map(|(_, v)| v).collect();
    let mut opt = SGD::new(vars, 0.05)?;
    let mut rng = ModelRng::new(drop_seed);
    let mut out = Vec::new();
    for _ in 0..steps {
        let logits = dt.forward(&x, Some(&mut rng))?;
        let (w, t, a) = logits.dims3()?;
        let l = cross_entropy(&logits.reshape((w * t, a))?, &targets, &weight)?;
        out.push(l.to_scalar::<f32>()?);
        opt.backward_step(&l)?;
    }
    Ok(out)
}

#[test]
fn dt_training_is_deterministic_in_its_seeds_and_learns_item3() -> R {
    let a = sgd_losses(1, 2, 6)?;
    assert_eq!(a, sgd_losses(1, 2, 6)?);
    // Dropout is live in training: another dropout seed gives other losses.
    assert_ne!(a, sgd_losses(1, 3, 6)?);
    // And another weight seed other weights.
    assert_ne!(a[0], sgd_losses(9, 2, 1)?[0]);
    let long = sgd_losses(1, 2, 60)?;
    assert!(long[59] < long[0] * 0.8, "loss {} -> {}", long[0], long[59]);
    // Inference has no dropout: two calls agree.
    let store = ParamStore::new(1);
    let dt = DecisionTransformer::new(&tiny_dt(0.5), S, C, A, store.var_builder())?;
    let (x, _) = input(2, 3, 1, DType::F32)?;
    assert_eq!(
        dt.forward(&x, None)?.to_vec3::<f32>()?,
        dt.forward(&x, None)?.to_vec3::<f32>()?
    );
    Ok(())
}

#[test]
fn dt_parameter_count_and_names_item1() -> R {
    let cfg = tiny_dt(0.1);
    let store = ParamStore::new(0);
    let dt = DecisionTransformer::new(&cfg, S, C, A, store.var_builder().pp("policy.dt"))?;
    assert_eq!(dt.num_params() as u64, cfg.param_count(S, C, A));
    assert_eq!(store.num_params(), dt.num_params());
    let mut names: Vec<String> = dt
        .named_tensors("policy.dt")
        .into_iter()
        .map(|(n, _)| n)
        .collect();
    names.sort();
    assert_eq!(names, store.names());
    assert!(names.contains(&"policy.dt.blocks.1.attn.qkv.weight".to_string()));
    assert!(names.contains(&"policy.dt.embed_time.weight".to_string()));
    for (bad, field) in [
        (
            DtConfig {
                heads: 3,
                ..cfg.clone()
            },
            "heads",
        ),
        (
            DtConfig {
                context: 0,
                ..cfg.clone()
            },
            "context",
        ),
        (
            DtConfig {
                dropout: 1.0,
                ..cfg.clone()
            },
            "dropout",
        ),
    ] {
        assert_eq!(bad.invalid().map(|(f, _)| f), Some(field));
    }
    Ok(())
}
