//! A fused, in-place AdamW with per-group learning rates.
//!
//! `candle_nn::AdamW` issues about fifteen tensor ops per parameter, each allocating a new tensor
//! (PERF_NOTES.md: 33-40 ms of a 65 ms step). [`FusedAdamW`] updates each parameter in ONE pass
//! over its f32 buffer, in place (a candle in-place custom op on the variable's storage), with the
//! moments kept as plain vectors. The update is PyTorch's `AdamW` (decoupled weight decay):
//!
//! ```text
//! p ← p (1 − lr·wd);  m ← β₁ m + (1 − β₁) g;  v ← β₂ v + (1 − β₂) g²
//! p ← p − (lr / (1 − β₁ᵗ)) · m / (√v / √(1 − β₂ᵗ) + ε)
//! ```
//!
//! Groups: SPEC.md §3 trains the policy (denoiser, time embedding) at 2e-4 and the skill modules
//! (encoder, codebook, decoder) at 1e-4 in one optimizer step. The state (step count and moments,
//! by parameter name) round-trips through safetensors for `--resume`.

use super::error::{ModelError, Result};
#[cfg(target_arch = "x86_64")]
use super::ops::has_avx2_fma;
use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, Device, InplaceOp1, Layout, Storage, Tensor, Var};

type CResult<T> = candle_core::Result<T>;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::sync::Mutex;

/// Optimizer hyper-parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OptimConfig {
    /// Learning rate of the policy (denoiser and time embedding); paper: 2e-4.
    pub lr_policy: f64,
    /// Learning rate of the skill modules (encoder, codebook, decoder); paper: 1e-4.
    pub lr_skill: f64,
    /// Adam β₁.
    pub beta1: f64,
    /// Adam β₂.
    pub beta2: f64,
    /// Adam ε.
    pub eps: f64,
    /// Decoupled weight decay. **\[decision\]** diffusion_policy's 1e-6.
    pub weight_decay: f64,
}

impl Default for OptimConfig {
    fn default() -> Self {
        OptimConfig {
            lr_policy: 2e-4,
            lr_skill: 1e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-6,
        }
    }
}

/// A learning rate and weight decay shared by some parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamGroup {
    pub name: String,
    pub lr: f64,
    pub weight_decay: f64,
}

/// One parameter and its moments.
#[derive(Debug)]
struct Slot {
    name: String,
    var: Var,
    group: usize,
    m: Vec<f32>,
    v: Vec<f32>,
}

/// Per-step scalars of the update.
#[derive(Clone, Copy, Debug)]
struct Coefs {
    decay: f32,
    beta1: f32,
    beta2: f32,
    step_size: f32,
    inv_sqrt_bc2: f32,
    eps: f32,
}

/// The update of one buffer: `p`, `g`, `m`, `v` of equal length.
#[inline(always)]
fn adamw_generic(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: Coefs) {
    for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        *m = c.beta1 * *m + (1.0 - c.beta1) * g;
        *v = c.beta2 * *v + (1.0 - c.beta2) * g * g;
        let denom = v.sqrt() * c.inv_sqrt_bc2 + c.eps;
        *p = *p * c.decay - c.step_size * *m / denom;
    }
}

/// As [`adamw_generic`] with the gradient given as the sum of two buffers (two threads' halves
/// of a batch), summed on the fly.
#[inline(always)]
fn adamw2_generic(p: &mut [f32], g0: &[f32], g1: &[f32], m: &mut [f32], v: &mut [f32], c: Coefs) {
    for ((((p, &a), &b), m), v) in p
        .iter_mut()
        .zip(g0)
        .zip(g1)
        .zip(m.iter_mut())
        .zip(v.iter_mut())
    {
        let g = a + b;
        *m = c.beta1 * *m + (1.0 - c.beta1) * g;
        *v = c.beta2 * *v + (1.0 - c.beta2) * g * g;
        let denom = v.sqrt() * c.inv_sqrt_bc2 + c.eps;
        *p = *p * c.decay - c.step_size * *m / denom;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn adamw_avx2(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: Coefs) {
    adamw_generic(p, g, m, v, c)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn adamw2_avx2(
    p: &mut [f32],
    g0: &[f32],
    g1: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    c: Coefs,
) {
    adamw2_generic(p, g0, g1, m, v, c)
}

/// The update with the gradient `Σ parts`.
fn adamw_slice(p: &mut [f32], parts: &[&[f32]], m: &mut [f32], v: &mut [f32], c: Coefs) {
    match parts {
        [g] => {
            #[cfg(target_arch = "x86_64")]
            if has_avx2_fma() {
                // SAFETY: the CPU has the features the function is compiled for.
                unsafe { adamw_avx2(p, g, m, v, c) };
                return;
            }
            adamw_generic(p, g, m, v, c)
        }
        [g0, g1] => {
            #[cfg(target_arch = "x86_64")]
            if has_avx2_fma() {
                // SAFETY: as above.
                unsafe { adamw2_avx2(p, g0, g1, m, v, c) };
                return;
            }
            adamw2_generic(p, g0, g1, m, v, c)
        }
        _ => {
            // Any number of parts: sum a block at a time on the stack, then update it.
            const BLOCK: usize = 256;
            let mut g = [0f32; BLOCK];
            let mut start = 0;
            while start < p.len() {
                let end = (start + BLOCK).min(p.len());
                let gb = &mut g[..end - start];
                gb.copy_from_slice(&parts[0][start..end]);
                for q in &parts[1..] {
                    for (a, &b) in gb.iter_mut().zip(&q[start..end]) {
                        *a += b;
                    }
                }
                adamw_slice(
                    &mut p[start..end],
                    &[gb],
                    &mut m[start..end],
                    &mut v[start..end],
                    c,
                );
                start = end;
            }
        }
    }
}

/// The in-place op applied to a variable's storage.
struct AdamKernel<'a> {
    /// The gradient as a sum of parts (usually one).
    grad: Vec<&'a [f32]>,
    moments: Mutex<(&'a mut [f32], &'a mut [f32])>,
    coefs: Coefs,
}

impl InplaceOp1 for AdamKernel<'_> {
    fn name(&self) -> &'static str {
        "lcsd-fused-adamw"
    }

    fn cpu_fwd(&self, storage: &mut CpuStorage, layout: &Layout) -> CResult<()> {
        let data = match storage {
            CpuStorage::F32(v) => v,
            _ => candle_core::bail!("fused AdamW: f32 parameters only"),
        };
        let (a, b) = match layout.contiguous_offsets() {
            Some(o) => o,
            None => candle_core::bail!("fused AdamW: non-contiguous parameter"),
        };
        let p = &mut data[a..b];
        if self.grad.iter().any(|g| g.len() != p.len()) {
            candle_core::bail!(
                "fused AdamW: gradient length {} for {} values",
                self.grad[0].len(),
                p.len()
            );
        }
        let mut guard = self.moments.lock().unwrap();
        let (m, v) = &mut *guard;
        adamw_slice(p, &self.grad, m, v, self.coefs);
        Ok(())
    }
}

/// Calls `f` with the contiguous f32 data of `t` (CPU tensors only).
pub fn with_f32<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> CResult<R> {
    let (guard, layout) = t.storage_and_layout();
    let data = match &*guard {
        Storage::Cpu(CpuStorage::F32(v)) => v.as_slice(),
        _ => candle_core::bail!("expected an f32 CPU tensor"),
    };
    match layout.contiguous_offsets() {
        Some((a, b)) => Ok(f(&data[a..b])),
        None => {
            drop(guard);
            let c = t.contiguous()?.flatten_all()?.to_vec1::<f32>()?;
            Ok(f(&c))
        }
    }
}

/// Serialisable optimizer state.
#[derive(Clone, Debug, PartialEq)]
pub struct AdamState {
    pub step: u64,
    /// name -> (m, v)
    pub moments: HashMap<String, (Vec<f32>, Vec<f32>)>,
}

/// AdamW over named variables in groups, updating them in place.
#[derive(Debug)]
pub struct FusedAdamW {
    slots: Vec<Slot>,
    groups: Vec<ParamGroup>,
    beta1: f64,
    beta2: f64,
    eps: f64,
    step: u64,
}

impl FusedAdamW {
    /// `params`: (name, variable, index into `groups`).
    pub fn new(
        params: Vec<(String, Var, usize)>,
        groups: Vec<ParamGroup>,
        beta1: f64,
        beta2: f64,
        eps: f64,
    ) -> Result<Self> {
        let mut slots = Vec::with_capacity(params.len());
        for (name, var, group) in params {
            if group >= groups.len() {
                return Err(ModelError::config(
                    "optim",
                    format!("parameter {name}: group {group} does not exist"),
                ));
            }
            let n = var.elem_count();
            slots.push(Slot {
                name,
                var,
                group,
                m: vec![0.0; n],
                v: vec![0.0; n],
            });
        }
        Ok(FusedAdamW {
            slots,
            groups,
            beta1,
            beta2,
            eps,
            step: 0,
        })
    }

    /// Steps taken.
    pub fn step_count(&self) -> u64 {
        self.step
    }

    pub fn groups(&self) -> &[ParamGroup] {
        &self.groups
    }

    /// Changes a group's learning rate (schedules).
    pub fn set_lr(&mut self, group: usize, lr: f64) {
        if let Some(g) = self.groups.get_mut(group) {
            g.lr = lr;
        }
    }

    /// Names of the parameters, in update order.
    pub fn names(&self) -> Vec<&str> {
        self.slots.iter().map(|s| s.name.as_str()).collect()
    }

    /// The variables, in update order.
    pub fn vars(&self) -> Vec<&Var> {
        self.slots.iter().map(|s| &s.var).collect()
    }

    fn coefs(&self, group: usize) -> Coefs {
        let t = self.step as i32;
        let g = &self.groups[group];
        let bc1 = 1.0 - self.beta1.powi(t);
        let bc2 = 1.0 - self.beta2.powi(t);
        Coefs {
            decay: (1.0 - g.lr * g.weight_decay) as f32,
            beta1: self.beta1 as f32,
            beta2: self.beta2 as f32,
            step_size: (g.lr / bc1) as f32,
            inv_sqrt_bc2: (1.0 / bc2.sqrt()) as f32,
            eps: self.eps as f32,
        }
    }

    fn update_slot(slot: &mut Slot, grad: Vec<&[f32]>, coefs: Coefs) -> CResult<()> {
        let kernel = AdamKernel {
            grad,
            moments: Mutex::new((&mut slot.m, &mut slot.v)),
            coefs,
        };
        slot.var.inplace_op1(&kernel)
    }

    /// One step from candle gradients; parameters without a gradient are left alone (their
    /// moments too).
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step += 1;
        for i in 0..self.slots.len() {
            let coefs = self.coefs(self.slots[i].group);
            let slot = &mut self.slots[i];
            if let Some(g) = grads.get(slot.var.as_tensor()) {
                let g = g.contiguous()?;
                with_f32(&g, |gs| Self::update_slot(slot, vec![gs], coefs))??;
            }
        }
        Ok(())
    }

    /// One step from raw gradient buffers, one per parameter in [`FusedAdamW::names`] order.
    /// With `threads > 1` the parameters are shared out between threads.
    pub fn step_raw(&mut self, grads: &[&[f32]], threads: usize) -> Result<()> {
        let parts: Vec<Vec<&[f32]>> = grads.iter().map(|g| vec![*g]).collect();
        self.step_parts(parts, threads, None)
    }

    /// One step where parameter i's gradient is `Σ_p parts[p][spans[i]]`: whole flat gradient
    /// buffers (one per thread of a split batch) summed inside the update, without a separate
    /// reduction pass. Runs on `pool` when given (its threads share out the parameters).
    pub fn step_flat(
        &mut self,
        parts: &[&[f32]],
        spans: &[(usize, usize)],
        pool: Option<&rayon::ThreadPool>,
    ) -> Result<()> {
        if spans.len() != self.slots.len() {
            return Err(ModelError::config(
                "optim",
                format!(
                    "fused AdamW: {} gradients for {} parameters",
                    spans.len(),
                    self.slots.len()
                ),
            ));
        }
        let per: Vec<Vec<&[f32]>> = spans
            .iter()
            .map(|&(o, n)| parts.iter().map(|b| &b[o..o + n]).collect())
            .collect();
        let threads = pool.map(|p| p.current_num_threads()).unwrap_or(1);
        self.step_parts(per, threads, pool)
    }

    fn step_parts(
        &mut self,
        grads: Vec<Vec<&[f32]>>,
        threads: usize,
        pool: Option<&rayon::ThreadPool>,
    ) -> Result<()> {
        if grads.len() != self.slots.len() {
            return Err(ModelError::config(
                "optim",
                format!(
                    "fused AdamW: {} gradients for {} parameters",
                    grads.len(),
                    self.slots.len()
                ),
            ));
        }
        self.step += 1;
        let coefs: Vec<Coefs> = self.slots.iter().map(|s| self.coefs(s.group)).collect();
        if threads <= 1 {
            for ((slot, g), c) in self.slots.iter_mut().zip(grads).zip(&coefs) {
                Self::update_slot(slot, g, *c)?;
            }
            return Ok(());
        }
        // Balance by size: greedy assignment of the largest parameters first.
        let mut order: Vec<usize> = (0..self.slots.len()).collect();
        order.sort_by_key(|&i| std::cmp::Reverse(self.slots[i].m.len()));
        let mut load = vec![0usize; threads];
        let mut owner = vec![0usize; self.slots.len()];
        for i in order {
            let t = (0..threads).min_by_key(|&t| load[t]).unwrap();
            owner[i] = t;
            load[t] += self.slots[i].m.len();
        }
        type Work<'s, 'g> = Vec<(&'s mut Slot, Vec<&'g [f32]>, Coefs)>;
        let mut per_thread: Vec<Work> = (0..threads).map(|_| Vec::new()).collect();
        for ((i, slot), g) in self.slots.iter_mut().enumerate().zip(grads) {
            per_thread[owner[i]].push((slot, g, coefs[i]));
        }
        let run = |work: Work| -> CResult<()> {
            for (slot, g, c) in work {
                Self::update_slot(slot, g, c)?;
            }
            Ok(())
        };
        let results: Vec<CResult<()>> = match pool {
            Some(pool) => {
                let mut results: Vec<CResult<()>> = (0..threads).map(|_| Ok(())).collect();
                pool.scope(|s| {
                    for (work, r) in per_thread.into_iter().zip(results.iter_mut()) {
                        let run = &run;
                        s.spawn(move |_| *r = run(work));
                    }
                });
                results
            }
            None => std::thread::scope(|s| {
                let handles: Vec<_> = per_thread
                    .into_iter()
                    .map(|work| s.spawn(|| run(work)))
                    .collect();
                handles
                    .into_iter()
                    .map(|h| h.join().expect("AdamW worker panicked"))
                    .collect()
            }),
        };
        for r in results {
            r?;
        }
        Ok(())
    }

    /// The state, for checkpoints.
    pub fn state(&self) -> AdamState {
        AdamState {
            step: self.step,
            moments: self
                .slots
                .iter()
                .map(|s| (s.name.clone(), (s.m.clone(), s.v.clone())))
                .collect(),
        }
    }

    /// Restores [`FusedAdamW::state`]; every parameter must be present with the right length.
    pub fn load_state(&mut self, st: &AdamState) -> Result<()> {
        for s in &self.slots {
            match st.moments.get(&s.name) {
                Some((m, v)) if m.len() == s.m.len() && v.len() == s.v.len() => {}
                Some(_) => {
                    return Err(ModelError::config(
                        "optimizer state",
                        format!("{}: wrong length", s.name),
                    ))
                }
                None => {
                    return Err(ModelError::config(
                        "optimizer state",
                        format!("no entry for parameter {}", s.name),
                    ))
                }
            }
        }
        for s in &mut self.slots {
            let (m, v) = &st.moments[&s.name];
            s.m.copy_from_slice(m);
            s.v.copy_from_slice(v);
        }
        self.step = st.step;
        Ok(())
    }

    /// The state as named tensors (`{name}.m`, `{name}.v`, `step`), for a safetensors file.
    pub fn state_tensors(&self) -> Result<HashMap<String, Tensor>> {
        let dev = Device::Cpu;
        let mut out = HashMap::new();
        for s in &self.slots {
            out.insert(
                format!("{}.m", s.name),
                Tensor::from_slice(&s.m, s.m.len(), &dev)?,
            );
            out.insert(
                format!("{}.v", s.name),
                Tensor::from_slice(&s.v, s.v.len(), &dev)?,
            );
        }
        // u64 as two u32 halves: exact for any step count.
        let step = [(self.step & 0xffff_ffff) as u32, (self.step >> 32) as u32];
        out.insert("step".into(), Tensor::from_slice(&step, 2, &dev)?);
        Ok(out)
    }

    /// Restores [`FusedAdamW::state_tensors`].
    pub fn load_state_tensors(&mut self, t: &HashMap<String, Tensor>) -> Result<()> {
        let step = match t.get("step") {
            Some(s) => {
                let v = s.to_vec1::<u32>()?;
                if v.len() != 2 {
                    return Err(ModelError::config("optimizer state", "bad step entry"));
                }
                v[0] as u64 | ((v[1] as u64) << 32)
            }
            None => return Err(ModelError::config("optimizer state", "no step entry")),
        };
        let mut moments = HashMap::new();
        for s in &self.slots {
            let get = |suffix: &str| -> CResult<Vec<f32>> {
                match t.get(&format!("{}.{suffix}", s.name)) {
                    Some(x) => x.flatten_all()?.to_vec1::<f32>(),
                    None => candle_core::bail!("optimizer state has no {}.{suffix}", s.name),
                }
            };
            moments.insert(s.name.clone(), (get("m")?, get("v")?));
        }
        self.load_state(&AdamState { step, moments })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against a straightforward f64 transcription of PyTorch's AdamW.
    #[test]
    fn matches_reference_adamw() -> Result<()> {
        let dev = Device::Cpu;
        let init: Vec<f32> = (0..10).map(|i| i as f32 * 0.1 - 0.4).collect();
        let var = Var::from_vec(init.clone(), 10, &dev)?;
        let groups = vec![ParamGroup {
            name: "g".into(),
            lr: 0.01,
            weight_decay: 0.1,
        }];
        let mut opt =
            FusedAdamW::new(vec![("w".into(), var.clone(), 0)], groups, 0.9, 0.999, 1e-8)?;
        let (mut p, mut m, mut v) = (
            init.iter().map(|&x| x as f64).collect::<Vec<_>>(),
            vec![0f64; 10],
            vec![0f64; 10],
        );
        for t in 1..=5 {
            // loss = sum(w^3) so the gradient 3 w^2 changes every step
            let loss = var.as_tensor().powf(3.0)?.sum_all()?;
            let grads = loss.backward()?;
            opt.step(&grads)?;
            for i in 0..10 {
                let g = 3.0 * p[i] * p[i];
                p[i] *= 1.0 - 0.01 * 0.1;
                m[i] = 0.9 * m[i] + 0.1 * g;
                v[i] = 0.999 * v[i] + 0.001 * g * g;
                let bc1 = 1.0 - 0.9f64.powi(t);
                let bc2 = 1.0 - 0.999f64.powi(t);
                p[i] -= 0.01 / bc1 * m[i] / (v[i].sqrt() / bc2.sqrt() + 1e-8);
            }
        }
        let got = var.as_tensor().to_vec1::<f32>()?;
        for i in 0..10 {
            assert!(
                (got[i] as f64 - p[i]).abs() < 1e-5,
                "{i}: {} vs {}",
                got[i],
                p[i]
            );
        }
        // state round trip
        let st = opt.state_tensors()?;
        let var2 = Var::from_vec(init, 10, &dev)?;
        let groups = vec![ParamGroup {
            name: "g".into(),
            lr: 0.01,
            weight_decay: 0.1,
        }];
        let mut opt2 = FusedAdamW::new(vec![("w".into(), var2, 0)], groups, 0.9, 0.999, 1e-8)?;
        opt2.load_state_tensors(&st)?;
        assert_eq!(opt2.state(), opt.state());
        Ok(())
    }

    #[test]
    fn raw_step_threads_agree() -> Result<()> {
        let dev = Device::Cpu;
        let mk = || -> Result<FusedAdamW> {
            let params = (0..5)
                .map(|i| {
                    let v =
                        Var::from_vec(vec![0.5f32; 100 * (i + 1)], 100 * (i + 1), &dev).unwrap();
                    (format!("p{i}"), v, i % 2)
                })
                .collect();
            let groups = vec![
                ParamGroup {
                    name: "a".into(),
                    lr: 1e-3,
                    weight_decay: 0.0,
                },
                ParamGroup {
                    name: "b".into(),
                    lr: 2e-3,
                    weight_decay: 0.01,
                },
            ];
            FusedAdamW::new(params, groups, 0.9, 0.999, 1e-8)
        };
        let grads: Vec<Vec<f32>> = (0..5)
            .map(|i| vec![0.1 * i as f32 - 0.2; 100 * (i + 1)])
            .collect();
        let refs: Vec<&[f32]> = grads.iter().map(|g| g.as_slice()).collect();
        let mut a = mk()?;
        let mut b = mk()?;
        a.step_raw(&refs, 1)?;
        b.step_raw(&refs, 2)?;
        for (va, vb) in a.vars().iter().zip(b.vars()) {
            assert_eq!(
                va.as_tensor().to_vec1::<f32>()?,
                vb.as_tensor().to_vec1::<f32>()?
            );
        }
        Ok(())
    }
}
