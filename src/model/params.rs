//! The parameter store: named candle variables, created with seeded initial values.
//!
//! candle's `VarMap` initialises new variables from an unseeded thread-local generator, so two runs
//! with the same seed would start from different weights. [`ParamStore`] is a `VarMap` behind a
//! [`VarBuilder`] backend that draws every new variable from a [`ModelRng`] in creation order:
//! building the same model from the same seed gives bit-identical weights.
//!
//! Names are module paths (`skill.encoder.0.weight`); [`ParamStore::named_vars`] lists them sorted
//! by name, the order the optimizer and checkpoints use.

use super::rng::ModelRng;
use candle_core::{DType, Device, Result, Shape, Tensor, Var};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder, VarMap};
use std::sync::{Arc, Mutex};

/// Named variables plus the generator that initialises new ones.
#[derive(Clone)]
pub struct ParamStore {
    varmap: VarMap,
    rng: Arc<Mutex<ModelRng>>,
}

impl std::fmt::Debug for ParamStore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ParamStore")
            .field("vars", &self.names())
            .finish()
    }
}

struct SeededBackend(ParamStore);

fn draw(init: Init, n: usize, rng: &mut ModelRng) -> Result<Vec<f32>> {
    Ok(match init {
        Init::Const(c) => vec![c as f32; n],
        Init::Uniform { lo, up } => (0..n).map(|_| rng.uniform_range(lo, up) as f32).collect(),
        Init::Randn { mean, stdev } => (0..n)
            .map(|_| (mean + stdev * rng.normal()) as f32)
            .collect(),
        Init::Kaiming { .. } => {
            candle_core::bail!("ParamStore: Kaiming initialisation is not supported; pass Uniform")
        }
    })
}

impl SimpleBackend for SeededBackend {
    fn get(&self, s: Shape, name: &str, h: Init, dtype: DType, dev: &Device) -> Result<Tensor> {
        if dtype != DType::F32 {
            candle_core::bail!("ParamStore: only f32 parameters are supported ({name}: {dtype:?})");
        }
        let mut data = self.0.varmap.data().lock().unwrap();
        if let Some(v) = data.get(name) {
            if v.shape() != &s {
                candle_core::bail!(
                    "parameter {name}: shape {:?} in the store, {:?} requested",
                    v.shape(),
                    s
                );
            }
            return Ok(v.as_tensor().clone());
        }
        let values = draw(h, s.elem_count(), &mut self.0.rng.lock().unwrap())?;
        let var = Var::from_vec(values, s, dev)?;
        let t = var.as_tensor().clone();
        data.insert(name.to_string(), var);
        Ok(t)
    }

    fn get_unchecked(&self, name: &str, _dtype: DType, _dev: &Device) -> Result<Tensor> {
        match self.0.varmap.data().lock().unwrap().get(name) {
            Some(v) => Ok(v.as_tensor().clone()),
            None => candle_core::bail!("parameter {name} is not in the store"),
        }
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.0.varmap.data().lock().unwrap().contains_key(name)
    }
}

impl ParamStore {
    /// An empty store whose new variables are drawn from `ModelRng::new(seed)`.
    pub fn new(seed: u64) -> Self {
        ParamStore {
            varmap: VarMap::new(),
            rng: Arc::new(Mutex::new(ModelRng::new(seed))),
        }
    }

    /// A builder that creates (or returns) variables in this store, on the CPU, in f32.
    pub fn var_builder(&self) -> VarBuilder<'static> {
        VarBuilder::from_backend(
            Box::new(SeededBackend(self.clone())),
            DType::F32,
            Device::Cpu,
        )
    }

    /// The underlying candle `VarMap`.
    pub fn varmap(&self) -> &VarMap {
        &self.varmap
    }

    /// Every variable with its name, sorted by name.
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        let data = self.varmap.data().lock().unwrap();
        let mut v: Vec<(String, Var)> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    /// Variable names, sorted.
    pub fn names(&self) -> Vec<String> {
        self.named_vars().into_iter().map(|(n, _)| n).collect()
    }

    /// The variable called `name`.
    pub fn get(&self, name: &str) -> Option<Var> {
        self.varmap.data().lock().unwrap().get(name).cloned()
    }

    /// Total number of scalar parameters.
    pub fn num_params(&self) -> usize {
        self.named_vars().iter().map(|(_, v)| v.elem_count()).sum()
    }
}
