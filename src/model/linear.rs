//! Linear layers and the Mish MLPs built from them.
//!
//! [`Linear`] computes `y = x Wᵀ + b` with `W` of shape (out, in) (PyTorch's layout and names,
//! `weight` / `bias`), initialised as PyTorch's `nn.Linear`: both drawn from
//! `U(−1/√in, 1/√in)`. [`Mlp`] chains linear layers with [`mish`](super::ops::mish()) between
//! them (none after the last), named `{path}.0`, `{path}.1`, ...
//!
//! ```
//! use candle_core::{DType, Device, Tensor};
//! use lcsd::model::{linear::Mlp, params::ParamStore};
//! let store = ParamStore::new(0);
//! let mlp = Mlp::new(&[4, 8, 2], store.var_builder().pp("mlp")).unwrap();
//! let y = mlp.forward(&Tensor::zeros((3, 4), DType::F32, &Device::Cpu).unwrap()).unwrap();
//! assert_eq!(y.dims(), &[3, 2]);
//! ```

use super::ops::mish;
use candle_core::{Result, Tensor};
use candle_nn::{Init, VarBuilder};

/// `y = x Wᵀ + b`.
#[derive(Clone, Debug)]
pub struct Linear {
    /// (out, in)
    pub weight: Tensor,
    /// (out)
    pub bias: Option<Tensor>,
}

impl Linear {
    /// A linear layer with PyTorch's default initialisation, weights at `{vb}.weight`, `{vb}.bias`.
    pub fn new(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Self> {
        Self::with_bias(in_dim, out_dim, true, vb)
    }

    /// As [`Linear::new`], optionally without bias.
    pub fn with_bias(in_dim: usize, out_dim: usize, bias: bool, vb: VarBuilder) -> Result<Self> {
        let bound = 1.0 / (in_dim.max(1) as f64).sqrt();
        let init = Init::Uniform {
            lo: -bound,
            up: bound,
        };
        let weight = vb.get_with_hints((out_dim, in_dim), "weight", init)?;
        let bias = if bias {
            Some(vb.get_with_hints(out_dim, "bias", init)?)
        } else {
            None
        };
        Ok(Linear { weight, bias })
    }

    pub fn in_dim(&self) -> usize {
        self.weight.dims()[1]
    }

    pub fn out_dim(&self) -> usize {
        self.weight.dims()[0]
    }

    /// `x`: (B, in) -> (B, out).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = x.matmul(&self.weight.t()?)?; // (B, out)
        match &self.bias {
            Some(b) => y.broadcast_add(b),
            None => Ok(y),
        }
    }

    /// A copy of the layer on detached tensors: no autograd graph, and later updates of the
    /// variables do not show through.
    pub fn snapshot(&self) -> Result<Self> {
        Ok(Linear {
            weight: self.weight.copy()?.detach(),
            bias: match &self.bias {
                Some(b) => Some(b.copy()?.detach()),
                None => None,
            },
        })
    }
}

/// Linear layers with Mish between them: `widths = [in, h1, ..., out]`.
#[derive(Clone, Debug)]
pub struct Mlp {
    pub layers: Vec<Linear>,
}

impl Mlp {
    pub fn new(widths: &[usize], vb: VarBuilder) -> Result<Self> {
        if widths.len() < 2 {
            candle_core::bail!(
                "an MLP needs at least an input and an output width, got {widths:?}"
            );
        }
        let layers = widths
            .windows(2)
            .enumerate()
            .map(|(i, w)| Linear::new(w[0], w[1], vb.pp(i.to_string())))
            .collect::<Result<Vec<_>>>()?;
        Ok(Mlp { layers })
    }

    /// `x`: (B, in) -> (B, out).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            h = layer.forward(&h)?;
            if i < last {
                h = mish(&h)?;
            }
        }
        Ok(h)
    }

    pub fn in_dim(&self) -> usize {
        self.layers[0].in_dim()
    }

    pub fn out_dim(&self) -> usize {
        self.layers[self.layers.len() - 1].out_dim()
    }

    /// See [`Linear::snapshot`].
    pub fn snapshot(&self) -> Result<Self> {
        Ok(Mlp {
            layers: self
                .layers
                .iter()
                .map(Linear::snapshot)
                .collect::<Result<_>>()?,
        })
    }
}
