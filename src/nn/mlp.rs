//! A multilayer perceptron whose parameters live in a flat vector.
//!
//! An [`Mlp`] is only an architecture (layer sizes, hidden activation, identity output) plus the
//! ranges of its segments in a [`ParamLayout`]; parameters and gradients are always passed as the
//! whole flat slice. Layer `l` maps `h_{l-1}` (`[n_{l-1}, B]`) to
//! `h_l = act(W_l h_{l-1} + b_l)` with `W_l` an `[n_l, n_{l-1}]` column-major matrix.
//!
//! # Determinism and speed
//!
//! The forward pass, batched ([`Mlp::forward`]) and single-sample ([`Mlp::forward_one`]), uses
//! one hand-written kernel ([`gemm`]): every pre-activation is `b_i`, then `+ W_ik * x_k` for
//! `k = 0, 1, ...` in order, fused when the CPU has FMA ([`kernels_use_fma`]). Register tiling
//! over samples and outputs does not change that sequence of operations, so column `j` of the
//! batched forward is bit-identical to `forward_one` on sample `j`. faer's
//! matmul does not match such a loop (it orders its sums differently), so it is not used here;
//! it is about 30% faster on a 2048 batch and is, on the test machine, bit-identical between one
//! column and a batch, but that is not a documented property.
//!
//! [`Mlp::backward`] and [`Mlp::jvp`] use faer's matmul (`Par::Seq`): 1.6× faster than the
//! kernel there, deterministic run to run, but its rounding depends on the CPU's SIMD level.
//!
//! The kernels run through faer's re-export of `pulp`, compiled for AVX2+FMA when the CPU has it.
//! `tanh` is [`tanh`], written out in `+ − × ÷` (libm's took 15 ns a call and dominated).
//!
//! faer's large matmuls (the `private-gemm-x86` assembly) return with the upper halves of the
//! vector registers dirty, which makes every later legacy-SSE instruction (all baseline-compiled
//! Rust, libm, C code such as MuJoCo) several times slower until a `vzeroupper`. This module
//! issues one after each faer call and at the start of each kernel; others can call
//! [`clear_upper_simd_state`].

use std::ops::Range;

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatMut, MatRef, Par};

use super::params::ParamLayout;
use crate::rng::Rng;

/// Hidden-layer nonlinearity (the output layer is always the identity).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    /// `tanh(x)`.
    Tanh,
    /// `max(x, 0)`, with derivative 0 at 0 (as PyTorch).
    Relu,
}

impl Activation {
    /// The activation of `x` (NaN stays NaN). `tanh` is [`tanh`], not libm's.
    #[inline(always)]
    pub fn apply(self, x: f64) -> f64 {
        match self {
            Activation::Tanh => tanh(x),
            Activation::Relu => {
                if x < 0.0 {
                    0.0
                } else {
                    x
                }
            }
        }
    }

    /// The derivative at the pre-activation, written through the output `y = apply(x)`.
    #[inline(always)]
    pub fn deriv_from_output(self, y: f64) -> f64 {
        match self {
            Activation::Tanh => 1.0 - y * y,
            Activation::Relu => {
                if y > 0.0 {
                    1.0
                } else {
                    0.0
                }
            }
        }
    }
}

impl Activation {
    /// `y = act(y)` element-wise. The `match` sits outside the loops: inside, LLVM turns it into
    /// a select and computes `tanh` for ReLU networks too.
    fn apply_in_place(self, y: &mut [f64]) {
        match self {
            Activation::Tanh => simd(|| y.iter_mut().for_each(|v| *v = tanh(*v))),
            Activation::Relu => simd(|| y.iter_mut().for_each(|v| *v = Activation::Relu.apply(*v))),
        }
    }

    /// `g ⊙= act'` with the derivative taken from the layer's outputs `h` (same length).
    fn mul_deriv(self, g: &mut [f64], h: &[f64]) {
        assert_eq!(g.len(), h.len());
        match self {
            Activation::Tanh => simd(|| {
                for (g, &h) in g.iter_mut().zip(h) {
                    *g *= Activation::Tanh.deriv_from_output(h);
                }
            }),
            Activation::Relu => simd(|| {
                for (g, &h) in g.iter_mut().zip(h) {
                    *g *= Activation::Relu.deriv_from_output(h);
                }
            }),
        }
    }
}

/// `tanh(x)` to within 3 ulp of libm's, from `+ − × ÷` only, so that it gives the same bits on
/// every machine and libm version, and vectorises (libm's `tanh` costs about 15 ns a call and
/// dominated the forward pass).
///
/// `tanh|x| = e / (e + 2)` with `e = expm1(2|x|) ≥ 0` (no cancellation), the sign copied back;
/// `|x|` is clamped at 22, where the ratio already rounds to 1.
#[inline(always)]
pub fn tanh(x: f64) -> f64 {
    let a = x.abs();
    let a = if a > 22.0 { 22.0 } else { a };
    let e = expm1_nonneg(2.0 * a);
    (e / (e + 2.0)).copysign(x)
}

/// `exp(t) − 1` for `0 ≤ t ≤ 44` (NaN propagates): `t = k ln 2 + r` with `|r| ≤ ln 2 / 2`
/// (Cody–Waite split of ln 2, as fdlibm), `expm1(t) = 2^k expm1(r) + (2^k − 1)` with `expm1(r)`
/// from its Taylor series to degree 13 (truncation below 1e-17 relative).
#[inline(always)]
fn expm1_nonneg(t: f64) -> f64 {
    // fdlibm's ln2_hi (low 32 bits zero, so k * LN2_HI is exact) and ln2_lo = ln 2 − ln2_hi.
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    const INV_LN2: f64 = std::f64::consts::LOG2_E;
    let k = (t * INV_LN2 + 0.5).floor();
    let r = (t - k * LN2_HI) - k * LN2_LO;
    // 1/n! for n = 2..=13, Horner from the top.
    const C: [f64; 12] = [
        1.0 / 2.0,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5040.0,
        1.0 / 40320.0,
        1.0 / 362880.0,
        1.0 / 3628800.0,
        1.0 / 39916800.0,
        1.0 / 479001600.0,
        1.0 / 6227020800.0,
    ];
    let mut q = C[11];
    for &c in C[..11].iter().rev() {
        q = c + r * q;
    }
    let p = r + r * r * q;
    // 2^k from the bits of 2^52 + 1023 + k (k ≤ 64 here), shifted into the exponent field.
    let scale = f64::from_bits((k + 4_503_599_627_371_519.0).to_bits() << 52);
    scale * p + (scale - 1.0)
}

/// Where one dense layer's parameters live.
#[derive(Clone, Debug, PartialEq, Eq)]
struct Layer {
    n_in: usize,
    n_out: usize,
    /// `[n_out, n_in]` column-major.
    w: Range<usize>,
    /// `[n_out]`.
    b: Range<usize>,
}

/// A multilayer perceptron: architecture plus the location of its parameters.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mlp {
    sizes: Vec<usize>,
    act: Activation,
    layers: Vec<Layer>,
    range: Range<usize>,
}

/// Per-layer buffers for one batch: activations saved by [`Mlp::forward`] for
/// [`Mlp::backward`] and [`Mlp::jvp`], and two scratch buffers. Buffers are resized on demand
/// and keep their capacity, so reuse at a fixed batch size does not allocate.
#[derive(Clone, Debug, Default)]
pub struct MlpWorkspace {
    batch: usize,
    /// Layer sizes of the network of the last forward pass.
    sizes: Vec<usize>,
    /// `h[0]` is a copy of the input `[n_0, B]`, `h[l]` the output of layer `l` `[n_l, B]`.
    h: Vec<Vec<f64>>,
    buf_a: Vec<f64>,
    buf_b: Vec<f64>,
}

impl MlpWorkspace {
    /// An empty workspace; the first forward sizes it.
    pub fn new() -> Self {
        Self::default()
    }

    /// Batch size of the last forward pass.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Saved activation of layer `l` of the last forward pass (`l = 0` is the input, the last
    /// is the output) as `[n_l, B]`.
    pub fn activation(&self, l: usize) -> MatRef<'_, f64> {
        MatRef::from_column_major_slice(&self.h[l], self.sizes[l], self.batch)
    }

    fn prepare(&mut self, sizes: &[usize], batch: usize) {
        self.batch = batch;
        self.sizes.clear();
        self.sizes.extend_from_slice(sizes);
        self.h.resize_with(sizes.len(), Vec::new);
        for (h, &n) in self.h.iter_mut().zip(sizes) {
            h.resize(n * batch, 0.0);
        }
        let widest = sizes.iter().copied().max().unwrap_or(0) * batch;
        self.buf_a.resize(widest, 0.0);
        self.buf_b.resize(widest, 0.0);
    }
}

/// Scratch for [`Mlp::forward_one`]: two vectors of the widest layer, resized on demand.
#[derive(Clone, Debug, Default)]
pub struct MlpScratch {
    a: Vec<f64>,
    b: Vec<f64>,
}

impl MlpScratch {
    /// Empty scratch; the first call sizes it.
    pub fn new() -> Self {
        Self::default()
    }
}

impl Mlp {
    /// Registers segments `{prefix}.l{i}.weight` (`[out, in]`) and `{prefix}.l{i}.bias`
    /// (`[out]`) for each layer in `layout`, e.g. `sizes = [17, 64, 64, 6]` gives three layers.
    pub fn new(prefix: &str, sizes: &[usize], act: Activation, layout: &mut ParamLayout) -> Mlp {
        assert!(
            sizes.len() >= 2,
            "Mlp needs at least input and output sizes"
        );
        assert!(sizes.iter().all(|&n| n > 0), "Mlp layer sizes must be > 0");
        let start = layout.len();
        let layers = sizes
            .windows(2)
            .enumerate()
            .map(|(i, io)| Layer {
                n_in: io[0],
                n_out: io[1],
                w: layout.push(format!("{prefix}.l{i}.weight"), &[io[1], io[0]]),
                b: layout.push(format!("{prefix}.l{i}.bias"), &[io[1]]),
            })
            .collect();
        Mlp {
            sizes: sizes.to_vec(),
            act,
            layers,
            range: start..layout.len(),
        }
    }

    /// Layer widths, input first.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    /// Input width `n_0`.
    pub fn n_in(&self) -> usize {
        self.sizes[0]
    }

    /// Output width `n_L`.
    pub fn n_out(&self) -> usize {
        *self.sizes.last().unwrap()
    }

    /// Hidden activation.
    pub fn activation(&self) -> Activation {
        self.act
    }

    /// The contiguous range of the flat vector holding all of this network's parameters.
    pub fn param_range(&self) -> Range<usize> {
        self.range.clone()
    }

    fn check_params(&self, params: &[f64]) {
        assert!(
            params.len() >= self.range.end,
            "Mlp: parameter slice of length {} does not cover {:?}",
            params.len(),
            self.range
        );
    }

    /// Orthogonal initialisation as PyTorch's `orthogonal_`: each weight is `gain * Q` where
    /// `Q R` is the QR decomposition of a standard Gaussian matrix of shape
    /// `[max(out, in), min(out, in)]` (drawn column-major), with the columns of `Q` multiplied
    /// by `sign(diag(R))`, transposed when `out < in`. `hidden_gain` is used for every layer but
    /// the last, `out_gain` for the last. Biases are set to zero. Layers draw in order.
    pub fn init_orthogonal(
        &self,
        params: &mut [f64],
        rng: &mut Rng,
        hidden_gain: f64,
        out_gain: f64,
    ) {
        self.check_params(params);
        let last = self.layers.len() - 1;
        for (l, layer) in self.layers.iter().enumerate() {
            let gain = if l == last { out_gain } else { hidden_gain };
            orthogonal_into(
                &mut params[layer.w.clone()],
                layer.n_out,
                layer.n_in,
                gain,
                rng,
            );
            params[layer.b.clone()].fill(0.0);
        }
    }

    /// Batched forward pass; returns the output `[n_out, B]` (a view into `ws`) and saves
    /// every activation in `ws` for [`backward`](Self::backward) and [`jvp`](Self::jvp).
    /// `x` is `[n_in, B]` with any strides.
    pub fn forward<'w>(
        &self,
        params: &[f64],
        x: MatRef<'_, f64>,
        ws: &'w mut MlpWorkspace,
    ) -> MatRef<'w, f64> {
        self.check_params(params);
        assert_eq!(x.nrows(), self.n_in(), "Mlp::forward: input rows");
        let batch = x.ncols();
        ws.prepare(&self.sizes, batch);
        MatMut::from_column_major_slice_mut(&mut ws.h[0], self.n_in(), batch).copy_from(x);
        let last = self.layers.len() - 1;
        for (l, layer) in self.layers.iter().enumerate() {
            let (prev, rest) = ws.h.split_at_mut(l + 1);
            let act = (l != last).then_some(self.act);
            dense(
                &params[layer.w.clone()],
                &params[layer.b.clone()],
                &prev[l],
                &mut rest[0],
                act,
            );
        }
        MatRef::from_column_major_slice(&ws.h[last + 1], self.n_out(), batch)
    }

    /// Single-sample forward: `x` is `[n_in]`, `out` is `[n_out]`. Bit-identical to the
    /// corresponding column of [`forward`](Self::forward) (same kernel, same summation order).
    pub fn forward_one(
        &self,
        params: &[f64],
        x: &[f64],
        out: &mut [f64],
        scratch: &mut MlpScratch,
    ) {
        self.check_params(params);
        assert_eq!(x.len(), self.n_in(), "Mlp::forward_one: input length");
        assert_eq!(out.len(), self.n_out(), "Mlp::forward_one: output length");
        let widest = self.sizes.iter().copied().max().unwrap();
        scratch.a.resize(widest, 0.0);
        scratch.b.resize(widest, 0.0);
        let last = self.layers.len() - 1;
        for (l, layer) in self.layers.iter().enumerate() {
            let (w, b) = (&params[layer.w.clone()], &params[layer.b.clone()]);
            let (n_in, n_out) = (layer.n_in, layer.n_out);
            let act = (l != last).then_some(self.act);
            match (l == 0, l == last) {
                (true, true) => dense(w, b, x, out, act),
                (true, false) => dense(w, b, x, &mut scratch.a[..n_out], act),
                (false, true) => dense(w, b, &scratch.a[..n_in], out, act),
                (false, false) => {
                    dense(w, b, &scratch.a[..n_in], &mut scratch.b[..n_out], act);
                    std::mem::swap(&mut scratch.a, &mut scratch.b);
                }
            }
        }
    }

    fn check_ws(&self, ws: &MlpWorkspace) {
        assert!(
            ws.sizes == self.sizes,
            "Mlp: workspace does not hold a forward pass of this network"
        );
    }

    /// Reverse mode: ADDS `dL/dparams` into `grads` (same length as `params`) given
    /// `d_out = dL/d(output)` `[n_out, B]`, for the batch of the last [`forward`](Self::forward)
    /// on `ws` (which must have used the same `params`).
    pub fn backward(
        &self,
        params: &[f64],
        ws: &mut MlpWorkspace,
        d_out: MatRef<'_, f64>,
        grads: &mut [f64],
    ) {
        self.backward_impl(params, ws, d_out, grads, None);
    }

    /// As [`backward`](Self::backward), and also OVERWRITES `d_x` (`[n_in, B]`) with
    /// `dL/d(input)`.
    pub fn backward_with_input(
        &self,
        params: &[f64],
        ws: &mut MlpWorkspace,
        d_out: MatRef<'_, f64>,
        grads: &mut [f64],
        d_x: MatMut<'_, f64>,
    ) {
        self.backward_impl(params, ws, d_out, grads, Some(d_x));
    }

    fn backward_impl(
        &self,
        params: &[f64],
        ws: &mut MlpWorkspace,
        d_out: MatRef<'_, f64>,
        grads: &mut [f64],
        mut d_x: Option<MatMut<'_, f64>>,
    ) {
        self.check_params(params);
        self.check_ws(ws);
        assert_eq!(grads.len(), params.len(), "Mlp::backward: grads length");
        let batch = ws.batch;
        assert_eq!(d_out.nrows(), self.n_out(), "Mlp::backward: d_out rows");
        assert_eq!(d_out.ncols(), batch, "Mlp::backward: d_out columns");
        // buf_a holds delta_l = dL/da_l `[n_l, B]` for the layer being processed.
        let n_last = self.n_out();
        MatMut::from_column_major_slice_mut(&mut ws.buf_a[..n_last * batch], n_last, batch)
            .copy_from(d_out);
        for (l, layer) in self.layers.iter().enumerate().rev() {
            let (n_in, n_out) = (layer.n_in, layer.n_out);
            let delta = &ws.buf_a[..n_out * batch];
            let delta_m = MatRef::from_column_major_slice(delta, n_out, batch);
            let h_prev = MatRef::from_column_major_slice(&ws.h[l], n_in, batch);
            // dW += delta h_{l-1}^T
            let dw = MatMut::from_column_major_slice_mut(&mut grads[layer.w.clone()], n_out, n_in);
            matmul(dw, Accum::Add, delta_m, h_prev.transpose(), 1.0, Par::Seq);
            clear_upper_simd_state();
            // db += sum over samples of delta
            let db = &mut grads[layer.b.clone()];
            simd(|| {
                for col in delta.chunks_exact(n_out) {
                    for (g, d) in db.iter_mut().zip(col) {
                        *g += d;
                    }
                }
            });
            if l == 0 && d_x.is_none() {
                break;
            }
            // g = W^T delta, then delta_{l-1} = g ⊙ act'(a_{l-1})
            let w = MatRef::from_column_major_slice(&params[layer.w.clone()], n_out, n_in);
            let g = &mut ws.buf_b[..n_in * batch];
            let g_m = MatMut::from_column_major_slice_mut(g, n_in, batch);
            matmul(g_m, Accum::Replace, w.transpose(), delta_m, 1.0, Par::Seq);
            clear_upper_simd_state();
            if l == 0 {
                if let Some(d_x) = d_x.as_mut() {
                    d_x.copy_from(MatRef::from_column_major_slice(g, n_in, batch));
                }
            } else {
                self.act.mul_deriv(g, &ws.h[l]);
            }
            std::mem::swap(&mut ws.buf_a, &mut ws.buf_b);
        }
    }

    /// Forward-mode derivative: writes into `out` (`[n_out, B]`) the directional derivative of
    /// the output with respect to the parameters along `dparams` (same length as `params`), for
    /// the batch of the last [`forward`](Self::forward) on `ws`:
    /// `ȧ_l = dW_l h_{l-1} + W_l ḣ_{l-1} + db_l`, `ḣ_l = act'(a_l) ⊙ ȧ_l`, `ḣ_0 = 0`.
    pub fn jvp(
        &self,
        params: &[f64],
        dparams: &[f64],
        ws: &mut MlpWorkspace,
        mut out: MatMut<'_, f64>,
    ) {
        self.check_params(params);
        self.check_ws(ws);
        assert_eq!(dparams.len(), params.len(), "Mlp::jvp: dparams length");
        let batch = ws.batch;
        assert_eq!(out.nrows(), self.n_out(), "Mlp::jvp: out rows");
        assert_eq!(out.ncols(), batch, "Mlp::jvp: out columns");
        // buf_a holds ḣ_{l-1}, buf_b receives ȧ_l.
        for (l, layer) in self.layers.iter().enumerate() {
            let (n_in, n_out) = (layer.n_in, layer.n_out);
            let h_prev = MatRef::from_column_major_slice(&ws.h[l], n_in, batch);
            let dw = MatRef::from_column_major_slice(&dparams[layer.w.clone()], n_out, n_in);
            let a_dot = &mut ws.buf_b[..n_out * batch];
            let mut a_m = MatMut::from_column_major_slice_mut(a_dot, n_out, batch);
            matmul(a_m.as_mut(), Accum::Replace, dw, h_prev, 1.0, Par::Seq);
            if l > 0 {
                let w = MatRef::from_column_major_slice(&params[layer.w.clone()], n_out, n_in);
                let h_dot = MatRef::from_column_major_slice(&ws.buf_a[..n_in * batch], n_in, batch);
                matmul(a_m, Accum::Add, w, h_dot, 1.0, Par::Seq);
            }
            clear_upper_simd_state();
            let db = &dparams[layer.b.clone()];
            simd(|| {
                for col in a_dot.chunks_exact_mut(n_out) {
                    for (a, d) in col.iter_mut().zip(db) {
                        *a += d;
                    }
                }
            });
            if l + 1 < self.layers.len() {
                self.act.mul_deriv(a_dot, &ws.h[l + 1]);
            }
            std::mem::swap(&mut ws.buf_a, &mut ws.buf_b);
        }
        let n_last = self.n_out();
        out.copy_from(MatRef::from_column_major_slice(
            &ws.buf_a[..n_last * batch],
            n_last,
            batch,
        ));
    }
}

/// One dense layer on a batch: `y[:, j] = act(b + W x[:, j])` with `W` `[n_out, n_in]`, `x`
/// `[n_in, B]`, `y` `[n_out, B]` and `n_out = b.len()`; see [`gemm`] for the summation order.
fn dense(w: &[f64], b: &[f64], x: &[f64], y: &mut [f64], act: Option<Activation>) {
    let n_out = b.len();
    gemm(w, x, y, n_out, w.len() / n_out, Init::Bias(b));
    if let Some(act) = act {
        act.apply_in_place(y);
    }
}

/// Writes `gain * Q` (`[rows, cols]`, column-major) into `w`; see [`Mlp::init_orthogonal`].
fn orthogonal_into(w: &mut [f64], rows: usize, cols: usize, gain: f64, rng: &mut Rng) {
    let (m, n) = (rows.max(cols), rows.min(cols));
    let mut a = Mat::<f64>::zeros(m, n);
    for j in 0..n {
        for i in 0..m {
            a[(i, j)] = rng.normal();
        }
    }
    let qr = a.qr();
    let q = qr.compute_thin_Q();
    let r = qr.thin_R();
    let sign: Vec<f64> = (0..n)
        .map(|c| if r[(c, c)] < 0.0 { -gain } else { gain })
        .collect();
    for k in 0..cols {
        for i in 0..rows {
            w[k * rows + i] = if rows >= cols {
                q[(i, k)] * sign[k]
            } else {
                q[(k, i)] * sign[i]
            };
        }
    }
}

/// How [`gemm`] starts each output column before accumulating.
#[derive(Clone, Copy)]
enum Init<'a> {
    /// Every column starts at this vector (`[m]`).
    Bias(&'a [f64]),
    /// Columns start at their current contents (accumulate).
    Keep,
}

/// `y[:, c] = init_c + Σ_k a[:, k] * x[k, c]` with `a` `[m, kdim]`, `x` `[kdim, n]` and `y`
/// `[m, n]`, all column-major slices.
///
/// Every output element is its initial value, then `+ a_ik * x_kc` for `k` ascending: one
/// fused multiply-add per step when [`kernels_use_fma`] (x86-64-v3 CPUs, AVX2 code), else a
/// multiply and an add (baseline code). Tiling and blocking only group independent outputs or
/// store and reload a partial sum, so the result does not depend on them, in particular not on
/// `n`; it depends on the CPU only through [`kernels_use_fma`].
fn gemm(a: &[f64], x: &[f64], y: &mut [f64], m: usize, kdim: usize, init: Init<'_>) {
    let n = y.len().checked_div(m).unwrap_or(0);
    assert!(a.len() == m * kdim && x.len() == kdim * n && y.len() == m * n);
    if let Init::Bias(b) = init {
        assert_eq!(b.len(), m);
    }
    let ops = Operands { a, x, m, kdim, n };
    clear_upper_simd_state();
    #[cfg(target_arch = "x86_64")]
    if let Some(v3) = faer::traits::pulp::x86::V3::try_new() {
        return faer::traits::pulp::Simd::vectorize(v3, Gemm { ops, y, init });
    }
    // Without FMA hardware, `mul_add` would be a slow libm call: multiply and add instead.
    gemm_body::<false>(ops, y, init);
}

/// Whether [`Mlp::forward`] and [`Mlp::forward_one`] accumulate with fused multiply-adds: true
/// on CPUs with AVX2 and FMA (x86-64-v3). Results differ in the last bits between machines where
/// this differs, never between the batched and single-sample paths.
pub fn kernels_use_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    if faer::traits::pulp::x86::V3::try_new().is_some() {
        return true;
    }
    false
}

/// The inputs of one [`gemm`].
#[derive(Clone, Copy)]
struct Operands<'a> {
    a: &'a [f64],
    x: &'a [f64],
    m: usize,
    kdim: usize,
    n: usize,
}

/// [`gemm`]'s arguments, so that its body is inlined into (and compiled for) pulp's AVX2+FMA
/// function; a closure there is not inlined and stays baseline code.
struct Gemm<'a> {
    ops: Operands<'a>,
    y: &'a mut [f64],
    init: Init<'a>,
}

impl faer::traits::pulp::WithSimd for Gemm<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: faer::traits::pulp::Simd>(self, _: S) {
        gemm_body::<true>(self.ops, self.y, self.init);
    }
}

/// Columns per register tile in [`gemm`] (8 rows × 4 columns: 8 AVX2 accumulators; 8 × 6
/// measured 30% slower).
const NC: usize = 4;
/// Depth of a cache block of `k` in [`gemm`] (long only in the weight gradient, `k` = batch).
const KB: usize = 64;

/// [`gemm`] with (`FMA`) or without fused multiply-adds.
#[inline(always)]
fn gemm_body<const FMA: bool>(ops: Operands<'_>, y: &mut [f64], init: Init<'_>) {
    let Operands { m, kdim, n, .. } = ops;
    if m == 0 {
        return;
    }
    if kdim == 0 {
        for col in y.chunks_exact_mut(m) {
            match init {
                Init::Bias(b) => col.copy_from_slice(b),
                Init::Keep => {}
            }
        }
        return;
    }
    let mut k0 = 0;
    while k0 < kdim {
        let k1 = kdim.min(k0 + KB);
        let init = if k0 == 0 { init } else { Init::Keep };
        let mut c = 0;
        while c + NC <= n {
            gemm_cols::<NC, FMA>(ops, y, k0..k1, c, init);
            c += NC;
        }
        while c < n {
            gemm_cols::<1, FMA>(ops, y, k0..k1, c, init);
            c += 1;
        }
        k0 = k1;
    }
}

/// Columns `c0..c0 + C` of [`gemm`], for `k` in `ks`.
#[inline(always)]
fn gemm_cols<const C: usize, const FMA: bool>(
    ops: Operands<'_>,
    y: &mut [f64],
    ks: Range<usize>,
    c0: usize,
    init: Init,
) {
    let m = ops.m;
    let mut i = 0;
    while i + 8 <= m {
        gemm_tile::<8, C, FMA>(ops, y, ks.clone(), i, c0, init);
        i += 8;
    }
    if i + 4 <= m {
        gemm_tile::<4, C, FMA>(ops, y, ks.clone(), i, c0, init);
        i += 4;
    }
    if i + 2 <= m {
        gemm_tile::<2, C, FMA>(ops, y, ks.clone(), i, c0, init);
        i += 2;
    }
    if i < m {
        gemm_tile::<1, C, FMA>(ops, y, ks, i, c0, init);
    }
}

/// Rows `i0..i0 + R` of columns `c0..c0 + C`, for `k` in `ks`, accumulated in registers.
#[inline(always)]
fn gemm_tile<const R: usize, const C: usize, const FMA: bool>(
    ops: Operands<'_>,
    y: &mut [f64],
    ks: Range<usize>,
    i0: usize,
    c0: usize,
    init: Init,
) {
    let Operands { a, x, m, kdim, .. } = ops;
    let mut acc = [[0.0; R]; C];
    for (c, acc) in acc.iter_mut().enumerate() {
        match init {
            Init::Bias(b) => acc.copy_from_slice(&b[i0..i0 + R]),
            Init::Keep => acc.copy_from_slice(&y[(c0 + c) * m + i0..(c0 + c) * m + i0 + R]),
        }
    }
    let xs: [&[f64]; C] =
        std::array::from_fn(|c| &x[(c0 + c) * kdim + ks.start..(c0 + c) * kdim + ks.end]);
    for (kk, k) in ks.enumerate() {
        let ak: &[f64; R] = a[k * m + i0..k * m + i0 + R].try_into().unwrap();
        for (acc, xs) in acc.iter_mut().zip(&xs) {
            let xv = xs[kk];
            for (s, &w) in acc.iter_mut().zip(ak) {
                *s = if FMA { w.mul_add(xv, *s) } else { *s + w * xv };
            }
        }
    }
    for (c, acc) in acc.iter().enumerate() {
        y[(c0 + c) * m + i0..(c0 + c) * m + i0 + R].copy_from_slice(acc);
    }
}

/// Runs `op` compiled for x86-64-v3 (AVX2+FMA) when the CPU has it, through faer's re-export
/// of `pulp`; the kernels' results are the same either way. Starts with
/// [`clear_upper_simd_state`], in case a faer matmul ran last.
///
/// A closure is only compiled for AVX2 if it is small enough to be inlined into pulp's
/// feature-enabled function; larger bodies go through a
/// [`WithSimd`](faer::traits::pulp::WithSimd) type with `#[inline(always)]`.
#[inline(always)]
fn simd<Op: faer::traits::pulp::WithSimd>(op: Op) -> Op::Output {
    clear_upper_simd_state();
    faer::traits::pulp::Arch::new().dispatch(op)
}

/// Executes `vzeroupper` when the CPU has AVX2 (a few ns).
///
/// faer's large matmuls (the `private-gemm-x86` assembly kernels, AVX-512 on this machine)
/// return with the upper halves of the vector registers dirty. Until something clears them,
/// every legacy-SSE instruction pays a merge penalty: measured here, libm's `tanh` went from
/// 2.8 to 6.1 ns and a baseline-compiled dense layer became 6× slower; new threads inherit the
/// state. Call this after faer calls that are followed by baseline-compiled Rust or C code
/// (MuJoCo, libm); this module already does so around its own faer calls.
pub fn clear_upper_simd_state() {
    #[cfg(target_arch = "x86_64")]
    if let Some(v3) = faer::traits::pulp::x86::V3::try_new() {
        v3.avx._mm256_zeroupper();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;

    fn random_vec(rng: &mut Rng, n: usize, scale: f64) -> Vec<f64> {
        (0..n).map(|_| scale * rng.normal()).collect()
    }

    /// A network with random (not initialised) parameters and a random batch.
    fn setup(sizes: &[usize], act: Activation, batch: usize) -> (Mlp, Vec<f64>, Mat<f64>) {
        let mut layout = ParamLayout::new();
        let mlp = Mlp::new("net", sizes, act, &mut layout);
        let mut rng = Rng::new(11, Stream::Init, 0);
        let params = random_vec(&mut rng, layout.len(), 0.7);
        let x = Mat::from_fn(sizes[0], batch, |_, _| rng.normal());
        (mlp, params, x)
    }

    /// `sum(c ⊙ forward(params, x))`.
    fn loss(mlp: &Mlp, params: &[f64], x: MatRef<'_, f64>, c: MatRef<'_, f64>) -> f64 {
        let mut ws = MlpWorkspace::new();
        let out = mlp.forward(params, x, &mut ws);
        let mut s = 0.0;
        for j in 0..out.ncols() {
            for i in 0..out.nrows() {
                s += c[(i, j)] * out[(i, j)];
            }
        }
        s
    }

    /// Central-difference check of `backward` (and the input gradient) for every parameter.
    /// Step h = 1e-6; tolerance: |fd - analytic| / max(|fd|, |analytic|, 1e-2) < 1e-6 (the
    /// floor keeps near-zero components, where the ~1e-10 rounding error of the difference
    /// quotient dominates, from failing spuriously).
    fn gradcheck(act: Activation) {
        let sizes = [3, 5, 4, 2];
        let batch = 7;
        let (mlp, params, x) = setup(&sizes, act, batch);
        let mut rng = Rng::new(5, Stream::Init, 1);
        let c = Mat::from_fn(2, batch, |_, _| rng.normal());
        let mut ws = MlpWorkspace::new();
        mlp.forward(&params, x.as_ref(), &mut ws);
        let mut grads = vec![0.0; params.len()];
        let mut d_x = Mat::<f64>::zeros(3, batch);
        mlp.backward_with_input(&params, &mut ws, c.as_ref(), &mut grads, d_x.as_mut());
        let h = 1e-6;
        let rel = |fd: f64, an: f64| (fd - an).abs() / fd.abs().max(an.abs()).max(1e-2);
        for p in 0..params.len() {
            let (mut plus, mut minus) = (params.clone(), params.clone());
            plus[p] += h;
            minus[p] -= h;
            let fd = (loss(&mlp, &plus, x.as_ref(), c.as_ref())
                - loss(&mlp, &minus, x.as_ref(), c.as_ref()))
                / (2.0 * h);
            assert!(
                rel(fd, grads[p]) < 1e-6,
                "param {p}: fd {fd} vs {}",
                grads[p]
            );
        }
        for j in 0..batch {
            for i in 0..3 {
                let (mut plus, mut minus) = (x.clone(), x.clone());
                plus[(i, j)] += h;
                minus[(i, j)] -= h;
                let fd = (loss(&mlp, &params, plus.as_ref(), c.as_ref())
                    - loss(&mlp, &params, minus.as_ref(), c.as_ref()))
                    / (2.0 * h);
                assert!(rel(fd, d_x[(i, j)]) < 1e-6, "x[{i},{j}]");
            }
        }
        // Accumulation: a second backward adds the same gradient again. The sum over the batch
        // now starts from the old value, so it rounds differently: tolerance 1e-13 absolute
        // (every summand is O(1) here).
        let mut twice = grads.clone();
        mlp.backward(&params, &mut ws, c.as_ref(), &mut twice);
        for (t, g) in twice.iter().zip(&grads) {
            assert!((t - 2.0 * g).abs() <= 1e-13, "{t} vs 2 * {g}");
        }
    }

    #[test]
    fn backward_matches_finite_differences_tanh() {
        gradcheck(Activation::Tanh);
    }

    #[test]
    fn backward_matches_finite_differences_relu() {
        gradcheck(Activation::Relu);
    }

    /// JVP against central differences of forward along a random direction, h = 1e-6;
    /// tolerance |fd - jvp| / max(|fd|, |jvp|, 1e-2) < 1e-6 per output element.
    #[test]
    fn jvp_matches_finite_differences() {
        for act in [Activation::Tanh, Activation::Relu] {
            let batch = 6;
            let (mlp, params, x) = setup(&[3, 5, 4, 2], act, batch);
            let mut rng = Rng::new(8, Stream::Init, 2);
            let dir = random_vec(&mut rng, params.len(), 1.0);
            let mut ws = MlpWorkspace::new();
            mlp.forward(&params, x.as_ref(), &mut ws);
            let mut jv = Mat::<f64>::zeros(2, batch);
            mlp.jvp(&params, &dir, &mut ws, jv.as_mut());
            let h = 1e-6;
            let shifted = |s: f64| {
                let p: Vec<f64> = params.iter().zip(&dir).map(|(p, d)| p + s * d).collect();
                let mut ws = MlpWorkspace::new();
                mlp.forward(&p, x.as_ref(), &mut ws).to_owned()
            };
            let (plus, minus) = (shifted(h), shifted(-h));
            for j in 0..batch {
                for i in 0..2 {
                    let fd = (plus[(i, j)] - minus[(i, j)]) / (2.0 * h);
                    let an = jv[(i, j)];
                    let rel = (fd - an).abs() / fd.abs().max(an.abs()).max(1e-2);
                    assert!(rel < 1e-6, "{act:?} out[{i},{j}]: fd {fd} vs jvp {an}");
                }
            }
        }
    }

    /// Our tanh against libm's over a sweep of [-30, 30] plus special values: at most 3 ulp
    /// apart (libm's is itself within 1 ulp); odd; ±0, ±inf and NaN handled.
    #[test]
    fn tanh_matches_libm() {
        let ulps = |a: f64, b: f64| (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs();
        let mut worst = 0;
        let mut rng = Rng::new(1, Stream::Init, 7);
        let sweep = (0..200_001).map(|i| -30.0 + 3e-4 * i as f64);
        let tiny = (0..2000).map(|_| rng.normal() * 10f64.powi(-(rng.below(300) as i32)));
        for x in sweep.chain(tiny) {
            let (ours, libm) = (tanh(x), x.tanh());
            worst = worst.max(ulps(ours, libm));
            assert_eq!(tanh(-x).to_bits(), (-ours).to_bits(), "odd at {x}");
        }
        assert!(worst <= 3, "worst {worst} ulp");
        assert_eq!(tanh(0.0).to_bits(), 0f64.to_bits());
        assert_eq!(tanh(-0.0).to_bits(), (-0f64).to_bits());
        assert_eq!((tanh(f64::INFINITY), tanh(f64::NEG_INFINITY)), (1.0, -1.0));
        assert!(tanh(f64::NAN).is_nan() && Activation::Relu.apply(f64::NAN).is_nan());
        println!("tanh: worst {worst} ulp from libm");
    }

    /// The plain loop the kernel promises to equal: `b_i`, then `+ W_ik * x_k` (fused when
    /// [`kernels_use_fma`]) for `k` ascending, then the activation.
    fn naive_forward(mlp: &Mlp, params: &[f64], x: &[f64]) -> Vec<f64> {
        let mut h = x.to_vec();
        for (l, layer) in mlp.layers.iter().enumerate() {
            let w = &params[layer.w.clone()];
            let mut next = params[layer.b.clone()].to_vec();
            for (i, v) in next.iter_mut().enumerate() {
                for (k, &hk) in h.iter().enumerate() {
                    let w = w[k * layer.n_out + i];
                    *v = if kernels_use_fma() {
                        w.mul_add(hk, *v)
                    } else {
                        *v + w * hk
                    };
                }
                if l + 1 < mlp.layers.len() {
                    *v = mlp.act.apply(*v);
                }
            }
            h = next;
        }
        h
    }

    /// Both kernel variants (with and without FMA) against their plain loops, bit for bit, on
    /// a product whose depth (70) crosses a cache block and whose width (9) has a tile tail;
    /// each column computed alone must equal the batch.
    #[test]
    fn kernel_variants_match_plain_loops() {
        let (m, kdim, n) = (13, 70, 9);
        let mut rng = Rng::new(4, Stream::Init, 3);
        let a = random_vec(&mut rng, m * kdim, 1.0);
        let x = random_vec(&mut rng, kdim * n, 1.0);
        let b = random_vec(&mut rng, m, 1.0);
        for fma in [false, true] {
            let run = |x: &[f64], cols: usize| {
                let mut y = vec![0.0; m * cols];
                let ops = Operands {
                    a: &a,
                    x,
                    m,
                    kdim,
                    n: cols,
                };
                if fma {
                    gemm_body::<true>(ops, &mut y, Init::Bias(&b));
                } else {
                    gemm_body::<false>(ops, &mut y, Init::Bias(&b));
                }
                y
            };
            let batch = run(&x, n);
            for c in 0..n {
                let alone = run(&x[c * kdim..(c + 1) * kdim], 1);
                for i in 0..m {
                    let mut v = b[i];
                    for k in 0..kdim {
                        let (w, xv) = (a[k * m + i], x[c * kdim + k]);
                        v = if fma { w.mul_add(xv, v) } else { v + w * xv };
                    }
                    assert_eq!(
                        batch[c * m + i].to_bits(),
                        v.to_bits(),
                        "fma {fma} [{i},{c}]"
                    );
                    assert_eq!(alone[i].to_bits(), v.to_bits(), "fma {fma} alone [{i},{c}]");
                }
            }
        }
    }

    /// Exact equality (bit patterns) between forward_one, every column of the batched forward
    /// and the plain loop, with a batch size that exercises both the 4-column tiles and the tail.
    #[test]
    fn forward_one_is_bit_identical_to_batched_column() {
        for act in [Activation::Tanh, Activation::Relu] {
            let batch = 39;
            let (mlp, params, x) = setup(&[17, 64, 64, 6], act, batch);
            let mut ws = MlpWorkspace::new();
            let out = mlp.forward(&params, x.as_ref(), &mut ws).to_owned();
            let mut scratch = MlpScratch::new();
            let mut one = vec![0.0; 6];
            for j in 0..batch {
                let xj: Vec<f64> = (0..17).map(|i| x[(i, j)]).collect();
                mlp.forward_one(&params, &xj, &mut one, &mut scratch);
                let naive = naive_forward(&mlp, &params, &xj);
                for (i, v) in one.iter().enumerate() {
                    assert_eq!(v.to_bits(), out[(i, j)].to_bits(), "{act:?} [{i},{j}]");
                    assert_eq!(v.to_bits(), naive[i].to_bits(), "{act:?} naive [{i},{j}]");
                }
            }
        }
    }

    /// Orthogonal init: W Wᵀ = gain² I for wide or square W, WᵀW = gain² I for tall W, to
    /// 1e-10 absolute per entry; biases exactly zero; identical for the same seed.
    #[test]
    fn orthogonal_init_is_orthogonal_and_deterministic() {
        let mut layout = ParamLayout::new();
        let mlp = Mlp::new("policy", &[17, 64, 64, 6], Activation::Tanh, &mut layout);
        let init = |seed: u64| {
            let mut p = vec![f64::NAN; layout.len()];
            mlp.init_orthogonal(
                &mut p,
                &mut Rng::new(seed, Stream::Init, 0),
                2f64.sqrt(),
                0.01,
            );
            p
        };
        let p = init(3);
        assert_eq!(p, init(3));
        assert_ne!(p, init(4));
        for (l, gain) in [(0, 2f64.sqrt()), (1, 2f64.sqrt()), (2, 0.01)] {
            let w = layout.get(&format!("policy.l{l}.weight")).unwrap();
            let (rows, cols) = (w.shape[0], w.shape[1]);
            let wm = MatRef::from_column_major_slice(&p[w.range()], rows, cols);
            let gram = if rows >= cols {
                wm.transpose() * wm
            } else {
                wm * wm.transpose()
            };
            for i in 0..gram.nrows() {
                for j in 0..gram.ncols() {
                    let want = if i == j { gain * gain } else { 0.0 };
                    assert!((gram[(i, j)] - want).abs() < 1e-10, "layer {l} [{i},{j}]");
                }
            }
            let b = layout.get(&format!("policy.l{l}.bias")).unwrap();
            assert!(p[b.range()].iter().all(|&v| v == 0.0));
        }
    }

    #[test]
    fn layout_names_and_ranges() {
        let mut layout = ParamLayout::new();
        layout.push("other", &[3]);
        let mlp = Mlp::new("value", &[4, 8, 1], Activation::Relu, &mut layout);
        let names: Vec<&str> = layout.segments().map(|s| s.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "other",
                "value.l0.weight",
                "value.l0.bias",
                "value.l1.weight",
                "value.l1.bias"
            ]
        );
        assert_eq!(layout.get("value.l1.weight").unwrap().shape, vec![1, 8]);
        assert_eq!(mlp.param_range(), 3..3 + 32 + 8 + 8 + 1);
    }

    /// Timing, not a test: `cargo test --release -- --ignored --nocapture bench`. Prints
    /// samples/s of a 17-64-64-6 tanh MLP (best of 7 trials; the machine is shared), the same
    /// with a faer-matmul forward for comparison, and whether faer's forward of one column is
    /// bit-identical to its batched forward (it is on the machine these were written on, but
    /// nothing documents it).
    #[test]
    #[ignore]
    fn bench_mlp_throughput() {
        use std::time::Instant;
        let (mlp, params, _) = setup(&[17, 64, 64, 6], Activation::Tanh, 1);
        let mut rng = Rng::new(1, Stream::Init, 9);
        let best_of_7 = |samples: usize, f: &mut dyn FnMut()| {
            f();
            (0..7)
                .map(|_| {
                    let t = Instant::now();
                    f();
                    samples as f64 / t.elapsed().as_secs_f64()
                })
                .fold(0.0, f64::max)
        };
        for batch in [64usize, 2048] {
            let x = Mat::from_fn(17, batch, |_, _| rng.normal());
            let d = Mat::from_fn(6, batch, |_, _| rng.normal());
            let mut ws = MlpWorkspace::new();
            let mut grads = vec![0.0; params.len()];
            let mut jv = Mat::<f64>::zeros(6, batch);
            let reps = (100_000 / batch).max(20);
            let n = reps * batch;
            let fwd = best_of_7(n, &mut || {
                for _ in 0..reps {
                    std::hint::black_box(mlp.forward(&params, x.as_ref(), &mut ws));
                }
            });
            let fwd_bwd = best_of_7(n, &mut || {
                for _ in 0..reps {
                    mlp.forward(&params, x.as_ref(), &mut ws);
                    mlp.backward(&params, &mut ws, d.as_ref(), &mut grads);
                }
            });
            let fwd_jvp = best_of_7(n, &mut || {
                for _ in 0..reps {
                    mlp.forward(&params, x.as_ref(), &mut ws);
                    mlp.jvp(&params, &params, &mut ws, jv.as_mut());
                }
            });
            let faer_fwd = best_of_7(n, &mut || {
                for _ in 0..reps {
                    std::hint::black_box(faer_forward(&mlp, &params, x.as_ref(), &mut ws));
                }
            });
            println!(
                "B={batch:5}: forward {fwd:9.0}/s  fwd+bwd {fwd_bwd:9.0}/s  \
                 fwd+jvp {fwd_jvp:9.0}/s | faer-matmul forward {faer_fwd:9.0}/s"
            );
        }
        let x: Vec<f64> = (0..17).map(|_| rng.normal()).collect();
        let xm = MatRef::from_column_major_slice(&x, 17, 1);
        let (mut out, mut scratch, mut ws) = (vec![0.0; 6], MlpScratch::new(), MlpWorkspace::new());
        let n = 50_000;
        let one = best_of_7(n, &mut || {
            for _ in 0..n {
                mlp.forward_one(&params, std::hint::black_box(&x), &mut out, &mut scratch);
            }
        });
        let faer_one = best_of_7(n, &mut || {
            for _ in 0..n {
                std::hint::black_box(faer_forward(&mlp, &params, xm, &mut ws));
            }
        });
        println!("forward_one {one:9.0}/s | faer-matmul forward of one column {faer_one:9.0}/s");

        let x = Mat::from_fn(17, 4096, |_, _| rng.normal());
        let (mut wa, mut wb) = (MlpWorkspace::new(), MlpWorkspace::new());
        let mut mismatched = Vec::new();
        for b in (1..=80).chain([127, 128, 129, 255, 256, 257, 511, 512, 1000, 2048, 4096]) {
            let xb = x.as_ref().subcols(0, b);
            let full = faer_forward(&mlp, &params, xb, &mut wa).to_owned();
            let differs = (0..b).any(|j| {
                let one = faer_forward(&mlp, &params, xb.subcols(j, 1), &mut wb);
                (0..6).any(|i| one[(i, 0)].to_bits() != full[(i, j)].to_bits())
            });
            if differs {
                mismatched.push(b);
            }
        }
        println!("faer forward: one column differs from the batch at B = {mismatched:?}");
    }

    /// A faer-matmul forward, only to compare speed with the hand-written kernel.
    fn faer_forward<'w>(
        mlp: &Mlp,
        params: &[f64],
        x: MatRef<'_, f64>,
        ws: &'w mut MlpWorkspace,
    ) -> MatRef<'w, f64> {
        let batch = x.ncols();
        ws.prepare(&mlp.sizes, batch);
        MatMut::from_column_major_slice_mut(&mut ws.h[0], mlp.n_in(), batch).copy_from(x);
        let last = mlp.layers.len() - 1;
        for (l, layer) in mlp.layers.iter().enumerate() {
            let (prev, rest) = ws.h.split_at_mut(l + 1);
            let (n_in, n_out) = (layer.n_in, layer.n_out);
            let w = MatRef::from_column_major_slice(&params[layer.w.clone()], n_out, n_in);
            let h = MatRef::from_column_major_slice(&prev[l], n_in, batch);
            let y = &mut rest[0];
            let ym = MatMut::from_column_major_slice_mut(y, n_out, batch);
            matmul(ym, Accum::Replace, w, h, 1.0, Par::Seq);
            let b = &params[layer.b.clone()];
            simd(|| {
                for col in y.chunks_exact_mut(n_out) {
                    for (v, bi) in col.iter_mut().zip(b) {
                        *v += bi;
                    }
                }
            });
            if l != last {
                mlp.act.apply_in_place(y);
            }
        }
        MatRef::from_column_major_slice(&ws.h[last + 1], mlp.n_out(), batch)
    }
}
