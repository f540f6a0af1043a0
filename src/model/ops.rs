//! Fused element-wise kernels: Mish as ONE candle op (forward and backward), and the vectorised
//! `exp` they rest on.
//!
//! `candle_nn::ops::mish` is five element-wise ops, each a scalar loop that allocates its output
//! (PERF_NOTES.md: 30% of a training step). [`mish`] computes
//! `mish(x) = x · tanh(softplus(x))` in one pass with the identity
//! `tanh(ln(1 + e^x)) = n / (n + 2)`, `n = e^x (e^x + 2)`: one `exp` and one division per
//! element. Its backward is a second single pass:
//! `mish'(x) = t + x (1 − t²) σ(x)` with `t = tanh(softplus(x))`, `σ(x) = e^x / (1 + e^x)`.
//! The fused training step uses [`bias_mish_deriv`], a linear layer's epilogue that adds the
//! bias, applies Mish and keeps `mish'` in place of the pre-activation, so that its backward
//! pass is a multiplication ([`mul_inplace`]).
//!
//! The slice kernels are written so that LLVM vectorises them, and are compiled a second time
//! with AVX2 + FMA enabled and picked at run time when the CPU has them.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Result, Shape, Tensor};

const LOG2E: f32 = std::f32::consts::LOG2_E;
/// Cody-Waite split of ln 2 (Cephes `expf`).
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;

/// `e^x` for f32 with Cephes' degree-6 polynomial; relative error below 2e-7 on [-87, 88]
/// (arguments outside are clamped). Branch-free so that loops over it vectorise.
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    let x = x.clamp(-87.0, 88.0);
    // Round to nearest with the 1.5 * 2^23 trick (vectorises without SSE4.1's roundps).
    let n = (x * LOG2E + 12_582_912.0) - 12_582_912.0;
    let r = x - n * LN2_HI - n * LN2_LO;
    let mut p = 1.987_569_1e-4_f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 5e-1;
    let e = p * r * r + r + 1.0;
    let bits = ((n as i32 + 127) as u32) << 23;
    e * f32::from_bits(bits)
}

/// `t = tanh(softplus(x))` and `s = σ(x)` for one value, with one division: with
/// `w = 1 + e^x`, `n = e^x (e^x + 2) = w² − 1` and `r = 1 / (w (n + 2))`,
/// `t = n w r` and `s = e^x (n + 2) r` (no cancellation for x ≪ 0, where n ≈ 2 e^x).
#[inline(always)]
fn mish_parts(x: f32) -> (f32, f32) {
    // Above 20, t == 1 in f32; clamping keeps w³ (≤ 1.2e26) finite.
    let e = exp_f32(x.min(20.0));
    let w = 1.0 + e;
    let n = e * (e + 2.0);
    let r = 1.0 / (w * (n + 2.0));
    (n * w * r, e * (n + 2.0) * r)
}

/// `mish'(x) = t + x (1 − t²) s`, with `1 − t² = (1 − t)(1 + t)` and `1 − t = 2 w r` computed
/// without cancellation.
#[inline(always)]
fn mish_value_and_derivative(x: f32) -> (f32, f32) {
    let e = exp_f32(x.min(20.0));
    let w = 1.0 + e;
    let n = e * (e + 2.0);
    let r = 1.0 / (w * (n + 2.0));
    let t = n * w * r;
    let s = e * (n + 2.0) * r;
    let one_minus_t = 2.0 * w * r;
    (x * t, t + x * one_minus_t * (1.0 + t) * s)
}

#[inline(always)]
fn mish_fwd_generic(x: &[f32], y: &mut [f32]) {
    for (y, &x) in y.iter_mut().zip(x) {
        let (t, _) = mish_parts(x);
        *y = x * t;
    }
}

#[inline(always)]
fn mish_bwd_generic(x: &[f32], g: &[f32], out: &mut [f32]) {
    for ((o, &x), &g) in out.iter_mut().zip(x).zip(g) {
        let (_, dy) = mish_value_and_derivative(x);
        *o = g * dy;
    }
}

#[inline(always)]
fn bias_mish_deriv_generic(pre: &mut [f32], out: &mut [f32], bias: &[f32]) {
    let n = bias.len();
    for (pre_row, out_row) in pre.chunks_exact_mut(n).zip(out.chunks_exact_mut(n)) {
        for ((p, o), &b) in pre_row.iter_mut().zip(out_row.iter_mut()).zip(bias) {
            let (y, dy) = mish_value_and_derivative(*p + b);
            *o = y;
            *p = dy;
        }
    }
}

#[inline(always)]
fn mul_inplace_generic(g: &mut [f32], d: &[f32]) {
    for (g, &d) in g.iter_mut().zip(d) {
        *g *= d;
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn bias_mish_deriv(pre: &mut [f32], out: &mut [f32], bias: &[f32]) {
        super::bias_mish_deriv_generic(pre, out, bias)
    }
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn mul_inplace(g: &mut [f32], d: &[f32]) {
        super::mul_inplace_generic(g, d)
    }
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn mish_fwd(x: &[f32], y: &mut [f32]) {
        super::mish_fwd_generic(x, y)
    }
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn mish_bwd(x: &[f32], g: &[f32], out: &mut [f32]) {
        super::mish_bwd_generic(x, g, out)
    }
}

/// Whether the CPU runs the AVX2+FMA kernels (of this file and of `optim`): the one CPU-feature
/// check of the float kernels.
#[inline]
// Only called on x86_64 (the web build is wasm32).
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(crate) fn has_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `y = mish(x)` element-wise (`x.len() == y.len()`).
pub fn mish_forward(x: &[f32], y: &mut [f32]) {
    assert_eq!(x.len(), y.len());
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the CPU supports the features the function was compiled for.
        unsafe { x86::mish_fwd(x, y) };
        return;
    }
    mish_fwd_generic(x, y)
}

/// `out = g · mish'(x)` element-wise.
pub fn mish_backward(x: &[f32], g: &[f32], out: &mut [f32]) {
    assert!(x.len() == g.len() && g.len() == out.len());
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: as above.
        unsafe { x86::mish_bwd(x, g, out) };
        return;
    }
    mish_bwd_generic(x, g, out)
}

/// Row-wise `x = pre + bias; out = mish(x); pre = mish'(x)`: a linear layer's epilogue that
/// keeps, instead of the pre-activation, the derivative the backward pass multiplies by (so the
/// backward pass needs no second `exp`).
pub fn bias_mish_deriv(pre: &mut [f32], out: &mut [f32], bias: &[f32]) {
    assert_eq!(pre.len(), out.len());
    assert_eq!(pre.len() % bias.len().max(1), 0);
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the CPU supports the features the function was compiled for.
        unsafe { x86::bias_mish_deriv(pre, out, bias) };
        return;
    }
    bias_mish_deriv_generic(pre, out, bias)
}

/// `g *= d` element-wise.
pub fn mul_inplace(g: &mut [f32], d: &[f32]) {
    assert_eq!(g.len(), d.len());
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: as above.
        unsafe { x86::mul_inplace(g, d) };
        return;
    }
    mul_inplace_generic(g, d)
}

fn f32_slice<'a>(storage: &'a CpuStorage, layout: &Layout, op: &str) -> Result<&'a [f32]> {
    let data = match storage {
        CpuStorage::F32(v) => v.as_slice(),
        _ => candle_core::bail!("{op}: expected an f32 tensor"),
    };
    match layout.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle_core::bail!("{op}: expected a contiguous tensor"),
    }
}

/// Mish as one candle op with its own backward (see the module doc).
#[derive(Clone, Copy, Debug, Default)]
pub struct Mish;

impl CustomOp1 for Mish {
    fn name(&self) -> &'static str {
        "lcsd-mish"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice(storage, layout, self.name())?;
        let mut y = vec![0f32; x.len()];
        mish_forward(x, &mut y);
        Ok((CpuStorage::F32(y), layout.shape().clone()))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let g = grad_res.contiguous()?;
        Ok(Some(arg.apply_op2_no_bwd(&g, &MishGrad)?))
    }
}

/// `(x, g) -> g · mish'(x)`: the backward of [`Mish`], also one pass.
#[derive(Clone, Copy, Debug, Default)]
pub struct MishGrad;

impl CustomOp2 for MishGrad {
    fn name(&self) -> &'static str {
        "lcsd-mish-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice(s1, l1, self.name())?;
        let g = f32_slice(s2, l2, self.name())?;
        if x.len() != g.len() {
            candle_core::bail!(
                "{}: shape mismatch {:?} vs {:?}",
                self.name(),
                l1.shape(),
                l2.shape()
            );
        }
        let mut out = vec![0f32; x.len()];
        mish_backward(x, g, &mut out);
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// `mish(x) = x · tanh(softplus(x))` as a single candle op (f32).
pub fn mish(x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1(Mish)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn mish_ref(x: f64) -> f64 {
        x * ((1.0 + x.exp()).ln()).tanh()
    }

    #[test]
    fn exp_matches_std() {
        let mut worst = 0f64;
        let mut x = -87.0f32;
        while x < 88.0 {
            let a = exp_f32(x) as f64;
            let b = (x as f64).exp();
            worst = worst.max(((a - b) / b).abs());
            x += 0.0137;
        }
        assert!(worst < 5e-7, "worst relative error {worst}");
        assert_eq!(exp_f32(0.0), 1.0);
    }

    #[test]
    fn mish_values_and_gradient() {
        let xs: Vec<f32> = (-400..400).map(|i| i as f32 * 0.1).collect();
        let mut y = vec![0f32; xs.len()];
        mish_forward(&xs, &mut y);
        let mut g = vec![0f32; xs.len()];
        mish_backward(&xs, &vec![1.0; xs.len()], &mut g);
        for (i, &x) in xs.iter().enumerate() {
            let r = mish_ref(x as f64);
            assert!(
                (y[i] as f64 - r).abs() < 1e-5 * (1.0 + r.abs()),
                "mish({x})"
            );
            let h = 1e-4;
            let d = (mish_ref(x as f64 + h) - mish_ref(x as f64 - h)) / (2.0 * h);
            assert!(
                (g[i] as f64 - d).abs() < 1e-4,
                "mish'({x}) = {} vs {d}",
                g[i]
            );
        }
    }

    #[test]
    fn fused_epilogue_matches() {
        let xs: Vec<f32> = (-50..50).map(|i| i as f32 * 0.3).collect();
        let bias = [0.5f32, -0.25];
        let mut pre = xs.clone();
        let mut out = vec![0f32; xs.len()];
        bias_mish_deriv(&mut pre, &mut out, &bias);
        for i in 0..xs.len() {
            let x = xs[i] + bias[i % 2];
            let mut y = [0f32];
            mish_forward(&[x], &mut y);
            let mut g = [0f32];
            mish_backward(&[x], &[1.0], &mut g);
            assert_eq!(out[i], y[0]);
            assert!((pre[i] - g[0]).abs() < 1e-6);
        }
    }

    #[test]
    fn candle_op_matches_candle_nn() -> Result<()> {
        let dev = Device::Cpu;
        let data: Vec<f32> = (0..60).map(|i| (i as f32 - 30.0) * 0.27).collect();
        let v = Var::from_vec(data, (6, 10), &dev)?;
        let ours = mish(v.as_tensor())?;
        let theirs = candle_nn::ops::mish(v.as_tensor())?;
        let diff = (&ours - &theirs)?.abs()?.max_all()?.to_scalar::<f32>()?;
        assert!(diff < 1e-5, "{diff}");
        let w = Tensor::arange(0f32, 60., &dev)?.reshape((6, 10))?;
        let g1 = ours.mul(&w)?.sum_all()?.backward()?;
        let g2 = theirs.mul(&w)?.sum_all()?.backward()?;
        let d = (g1.get(&v).unwrap() - g2.get(&v).unwrap())?
            .abs()?
            .max_all()?
            .to_scalar::<f32>()?;
        assert!(d < 1e-3, "{d}");
        Ok(())
    }
}
