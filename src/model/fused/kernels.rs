//! The fused path's building blocks: GEMM on strided matrix views (the `gemm` crate candle's own
//! CPU matmul uses), a free list of buffers kept across steps ([`Pool`]), a linear layer over
//! borrowed slices with its gradient offsets ([`Lin`]), and an MLP's forward (bias + Mish fused,
//! Mish's derivative stored) and backward.

use crate::model::ops::{bias_mish_deriv, mul_inplace};

// ------------------------------------------------------------------------------------------
// GEMM on strided views.

/// A read-only matrix view: element (i, j) at `data[i * rs + j * cs]`.
#[derive(Clone, Copy)]
pub(super) struct Mat<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    rs: usize,
    cs: usize,
}

impl<'a> Mat<'a> {
    /// Row-major (rows, cols).
    pub(super) fn new(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Mat {
            data,
            rows,
            cols,
            rs: cols,
            cs: 1,
        }
    }
    pub(super) fn t(self) -> Self {
        Mat {
            data: self.data,
            rows: self.cols,
            cols: self.rows,
            rs: self.cs,
            cs: self.rs,
        }
    }
    /// Columns `c0..c1`.
    pub(super) fn cols(self, c0: usize, c1: usize) -> Self {
        Mat {
            data: &self.data[c0 * self.cs..],
            rows: self.rows,
            cols: c1 - c0,
            rs: self.rs,
            cs: self.cs,
        }
    }
    /// Values from the first element to the last one the view reaches (non-empty views).
    fn extent(&self) -> usize {
        (self.rows - 1) * self.rs + (self.cols - 1) * self.cs + 1
    }
    fn check(&self) {
        if self.rows > 0 && self.cols > 0 {
            assert!(
                self.extent() <= self.data.len(),
                "matrix view out of bounds"
            );
        }
    }
}

/// One GEMM as the fused path called it: `a (m × k) · b (k × n)`, whether each operand was read
/// transposed (its columns strided rather than contiguous) and whether the product was added to
/// the destination. [`super::flops`] records these to count a step's FLOPs and replay them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GemmCall {
    pub m: usize,
    pub n: usize,
    pub k: usize,
    pub a_transposed: bool,
    pub b_transposed: bool,
    pub accumulate: bool,
}

/// Where a recorded operand lived (its address is only an identity: the same weights, or the same
/// pooled buffer, used again), how far it reached and its strides.
#[derive(Clone, Copy, Debug)]
pub(super) struct OperandAt {
    pub(super) addr: usize,
    pub(super) extent: usize,
    pub(super) rs: usize,
    pub(super) cs: usize,
}

/// A recorded call: its sizes and its operands' places, so that a replay reuses memory as the
/// call did (the transpositions of [`GemmCall`] follow from the operands' strides).
#[derive(Clone, Copy, Debug)]
pub(super) struct Recorded {
    pub(super) m: usize,
    pub(super) n: usize,
    pub(super) k: usize,
    pub(super) accumulate: bool,
    pub(super) a: OperandAt,
    pub(super) b: OperandAt,
    pub(super) dst: OperandAt,
}

impl Recorded {
    pub(super) fn call(&self) -> GemmCall {
        GemmCall {
            m: self.m,
            n: self.n,
            k: self.k,
            a_transposed: self.a.cs != 1,
            b_transposed: self.b.cs != 1,
            accumulate: self.accumulate,
        }
    }
}

impl<'a> Mat<'a> {
    fn at(&self) -> OperandAt {
        OperandAt {
            addr: self.data.as_ptr() as usize,
            extent: self.extent(),
            rs: self.rs,
            cs: self.cs,
        }
    }
    /// A view of `data` with the recorded strides.
    pub(super) fn strided(data: &'a [f32], rows: usize, cols: usize, at: OperandAt) -> Self {
        Mat {
            data,
            rows,
            cols,
            rs: at.rs,
            cs: at.cs,
        }
    }
}

thread_local! {
    /// The calls [`gemm_into`] made on this thread while a [`super::flops::record_gemms`] runs.
    pub(super) static RECORDED: std::cell::RefCell<Option<Vec<Recorded>>> =
        const { std::cell::RefCell::new(None) };
}

/// `dst (m × n, row-major) [+]= a (m × k) · b (k × n)`.
pub(super) fn gemm_into(dst: &mut [f32], a: Mat, b: Mat, accumulate: bool) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert_eq!(b.rows, k, "gemm: inner dimensions");
    assert!(dst.len() >= m * n, "gemm: destination too small");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            dst[..m * n].iter_mut().for_each(|v| *v = 0.0);
        }
        return;
    }
    a.check();
    b.check();
    RECORDED.with(|r| {
        if let Some(calls) = r.borrow_mut().as_mut() {
            calls.push(Recorded {
                m,
                n,
                k,
                accumulate,
                a: a.at(),
                b: b.at(),
                dst: OperandAt {
                    addr: dst.as_ptr() as usize,
                    extent: m * n,
                    rs: n,
                    cs: 1,
                },
            });
        }
    });
    // SAFETY: the views were bounds-checked above and dst holds m·n values; gemm reads `a` and
    // `b` through the given strides only and writes dst's m × n block.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.data.as_ptr(),
            a.cs as isize,
            a.rs as isize,
            b.data.as_ptr(),
            b.cs as isize,
            b.rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        )
    }
}

pub(super) fn add_bias(y: &mut [f32], b: &[f32]) {
    for row in y.chunks_exact_mut(b.len()) {
        for (v, &bb) in row.iter_mut().zip(b) {
            *v += bb;
        }
    }
}

pub(super) fn col_sums_into(dst: &mut [f32], x: &[f32], cols: usize) {
    for row in x.chunks_exact(cols) {
        for (d, &v) in dst.iter_mut().zip(row) {
            *d += v;
        }
    }
}

pub(super) fn add_into(dst: &mut [f32], src: &[f32]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d += s;
    }
}

// ------------------------------------------------------------------------------------------
// Reusable buffers.

/// A free list of f32 buffers, kept across steps so that steady-state steps allocate nothing.
#[derive(Default, Debug)]
pub(super) struct Pool {
    free: Vec<Vec<f32>>,
}

impl Pool {
    /// A buffer of length `n` with unspecified contents (for outputs that are fully written).
    pub(super) fn get(&mut self, n: usize) -> Vec<f32> {
        let best = self
            .free
            .iter()
            .enumerate()
            .filter(|(_, v)| v.capacity() >= n)
            .min_by_key(|(_, v)| v.capacity())
            .map(|(i, _)| i);
        let mut v = match best {
            Some(i) => self.free.swap_remove(i),
            None => Vec::with_capacity(n),
        };
        if v.len() < n {
            v.resize(n, 0.0);
        } else {
            v.truncate(n);
        }
        v
    }
    /// A zero-filled buffer of length `n`.
    pub(super) fn zeroed(&mut self, n: usize) -> Vec<f32> {
        let mut v = self.get(n);
        v.fill(0.0);
        v
    }
    pub(super) fn put(&mut self, v: Vec<f32>) {
        if v.capacity() > 0 {
            self.free.push(v);
        }
    }
}

// ------------------------------------------------------------------------------------------
// Parameters as slices, with their offsets in the gradient buffer.

/// A linear layer's weights (W: (out, in) row-major) and gradient offsets (None: frozen).
#[derive(Clone, Copy)]
pub(super) struct Lin<'a> {
    pub(super) w: &'a [f32],
    pub(super) b: Option<&'a [f32]>,
    pub(super) inp: usize,
    pub(super) out: usize,
    pub(super) gw: Option<usize>,
    pub(super) gb: Option<usize>,
}

impl<'a> Lin<'a> {
    pub(super) fn wmat(&self) -> Mat<'a> {
        Mat::new(self.w, self.out, self.inp)
    }
    /// `y [+]= x Wᵀ` (no bias).
    pub(super) fn fwd(&self, x: Mat, y: &mut [f32], accumulate: bool) {
        gemm_into(y, x, self.wmat().t(), accumulate);
    }
    /// `dW += dyᵀ x`, `db += Σ dy`.
    pub(super) fn bwd_params(&self, dy: &[f32], x: Mat, grads: &mut [f32]) {
        let m = x.rows;
        if let Some(gw) = self.gw {
            gemm_into(
                &mut grads[gw..gw + self.out * self.inp],
                Mat::new(dy, m, self.out).t(),
                x,
                true,
            );
        }
        if let (Some(gb), Some(_)) = (self.gb, self.b) {
            col_sums_into(&mut grads[gb..gb + self.out], dy, self.out);
        }
    }
    /// `dx [+]= dy W`.
    pub(super) fn bwd_input(&self, dy: &[f32], m: usize, dx: &mut [f32], accumulate: bool) {
        gemm_into(dx, Mat::new(dy, m, self.out), self.wmat(), accumulate);
    }
}

/// Forward activations of an MLP (Mish between layers): for hidden layers Mish's derivative at
/// the pre-activation (`deriv`) and the output (`post`); the last layer's output is `out`.
pub(super) struct MlpAct {
    pub(super) deriv: Vec<Vec<f32>>,
    pub(super) post: Vec<Vec<f32>>,
    pub(super) out: Vec<f32>,
}

impl MlpAct {
    pub(super) fn release(self, ws: &mut Pool) {
        for v in self.deriv.into_iter().chain(self.post) {
            ws.put(v);
        }
        ws.put(self.out);
    }
}

pub(super) fn mlp_forward(layers: &[Lin], x: &[f32], m: usize, ws: &mut Pool) -> MlpAct {
    let n = layers.len();
    let mut deriv = Vec::with_capacity(n);
    let mut post: Vec<Vec<f32>> = Vec::with_capacity(n);
    for (i, l) in layers.iter().enumerate() {
        let input = if i == 0 { x } else { &post[i - 1] };
        let mut p = ws.get(m * l.out);
        l.fwd(Mat::new(input, m, l.inp), &mut p, false);
        if i + 1 < n {
            let mut o = ws.get(m * l.out);
            bias_mish_deriv(&mut p, &mut o, l.b.unwrap());
            deriv.push(p);
            post.push(o);
        } else {
            if let Some(b) = l.b {
                add_bias(&mut p, b);
            }
            return MlpAct {
                deriv,
                post,
                out: p,
            };
        }
    }
    unreachable!("an MLP has at least one layer")
}

/// Backward of [`mlp_forward`] from `d_out` (m × out, consumed); returns dx when asked.
#[allow(clippy::too_many_arguments)]
pub(super) fn mlp_backward(
    layers: &[Lin],
    x: &[f32],
    m: usize,
    act: &MlpAct,
    d_out: Vec<f32>,
    grads: &mut [f32],
    need_dx: bool,
    ws: &mut Pool,
) -> Option<Vec<f32>> {
    let n = layers.len();
    let mut d = d_out;
    for i in (0..n).rev() {
        let l = &layers[i];
        if i + 1 < n {
            mul_inplace(&mut d, &act.deriv[i]);
        }
        let input = if i == 0 { x } else { &act.post[i - 1] };
        l.bwd_params(&d, Mat::new(input, m, l.inp), grads);
        if i > 0 || need_dx {
            let mut dx = ws.get(m * l.inp);
            l.bwd_input(&d, m, &mut dx, false);
            ws.put(std::mem::replace(&mut d, dx));
            if i == 0 {
                return Some(d);
            }
        }
    }
    ws.put(d);
    None
}

#[cfg(test)]
mod gemm_bench {
    use super::*;

    /// GFLOP/s of the three GEMM shapes of a linear layer (forward, input grad, weight grad).
    #[test]
    #[ignore = "timing"]
    fn gemm_shapes() {
        for (m, k, n) in [
            (128usize, 512usize, 512usize),
            (256, 512, 512),
            (128, 531, 256),
            (128, 298, 512),
        ] {
            let x: Vec<f32> = (0..m * k).map(|i| (i % 7) as f32 * 0.1).collect();
            let w: Vec<f32> = (0..n * k).map(|i| (i % 5) as f32 * 0.1).collect();
            let dy: Vec<f32> = (0..m * n).map(|i| (i % 3) as f32 * 0.1).collect();
            let mut y = vec![0f32; m * n];
            let mut dx = vec![0f32; m * k];
            let mut dw = vec![0f32; n * k];
            let l = Lin {
                w: &w,
                b: None,
                inp: k,
                out: n,
                gw: Some(0),
                gb: None,
            };
            let flops = 2.0 * (m * n * k) as f64;
            let reps = 200;
            let t = std::time::Instant::now();
            for _ in 0..reps {
                l.fwd(Mat::new(&x, m, k), &mut y, false);
            }
            let f = flops * reps as f64 / t.elapsed().as_secs_f64() / 1e9;
            let t = std::time::Instant::now();
            for _ in 0..reps {
                l.bwd_input(&dy, m, &mut dx, false);
            }
            let bi = flops * reps as f64 / t.elapsed().as_secs_f64() / 1e9;
            let t = std::time::Instant::now();
            for _ in 0..reps {
                l.bwd_params(&dy, Mat::new(&x, m, k), &mut dw);
            }
            let bw = flops * reps as f64 / t.elapsed().as_secs_f64() / 1e9;
            // alternative weight-grad layout: dWᵀ (k × n) = xᵀ dy, then the transposed view
            let mut dwt = vec![0f32; k * n];
            let t = std::time::Instant::now();
            for _ in 0..reps {
                gemm_into(&mut dwt, Mat::new(&x, m, k).t(), Mat::new(&dy, m, n), true);
            }
            let bwt = flops * reps as f64 / t.elapsed().as_secs_f64() / 1e9;
            println!("m={m} k={k} n={n}: fwd {f:.1}  dx {bi:.1}  dW {bw:.1}  dWt {bwt:.1} GFLOP/s");
        }
    }
}

#[cfg(test)]
mod gemv_bench {
    use super::*;

    #[test]
    #[ignore = "timing"]
    fn matvec_512() {
        let (k, n) = (512usize, 512usize);
        let ws: Vec<Vec<f32>> = (0..4)
            .map(|j| (0..n * k).map(|i| ((i + j) % 7) as f32 * 0.01).collect())
            .collect();
        let x: Vec<f32> = (0..k).map(|i| (i % 3) as f32).collect();
        let mut y = vec![0f32; n];
        let reps = 2000;
        let t = std::time::Instant::now();
        for r in 0..reps {
            let l = Lin {
                w: &ws[r % 4],
                b: None,
                inp: k,
                out: n,
                gw: None,
                gb: None,
            };
            l.fwd(Mat::new(&x, 1, k), &mut y, false);
        }
        println!(
            "gemm 1x512x512 (4 matrices round robin): {:.1} us",
            t.elapsed().as_secs_f64() * 1e6 / reps as f64
        );
        let t = std::time::Instant::now();
        for r in 0..reps {
            let w = &ws[r % 4];
            for (o, row) in y.iter_mut().zip(w.chunks_exact(k)) {
                *o = row.iter().zip(&x).map(|(a, b)| a * b).sum();
            }
        }
        println!(
            "naive dot 512x512: {:.1} us",
            t.elapsed().as_secs_f64() * 1e6 / reps as f64
        );
    }
}
