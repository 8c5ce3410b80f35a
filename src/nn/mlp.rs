//! A multilayer perceptron whose parameters live in a flat vector.
//!
//! An [`Mlp`] is only an architecture (layer sizes, hidden activation, identity output, the
//! [`Precision`] it computes in) plus the ranges of its segments in a [`ParamLayout`]. A trunk
//! ([`Mlp::activated_output`]) applies the activation to its last layer as well: its output is
//! the features that heads read (the shared actor-critic of `[policy] shared`);
//! parameters and gradients are always passed as the whole flat `f64` slice. Layer `l` maps
//! `h_{l-1}` (`[n_{l-1}, B]`) to `h_l = act(W_l h_{l-1} + b_l)` with `W_l` an
//! `[n_l, n_{l-1}]` column-major matrix.
//!
//! # Precision
//!
//! With [`Precision::F64`] every pass computes on the parameters as given. With
//! [`Precision::F32`] a forward pass first rounds the network's parameters and the input to
//! `f32` into its workspace; the pass, the saved activations, [`Mlp::backward`] and
//! [`Mlp::jvp`] then run in `f32`, and outputs and gradients come back as `f64`.
//!
//! # Determinism and speed
//!
//! The forward pass, batched ([`Mlp::forward`]) and single-sample ([`Mlp::forward_one`]), uses
//! one hand-written kernel (`kernel::gemm`): every pre-activation is `b_i`, then `+ W_ik * x_k`
//! for `k = 0, 1, ...` in order, fused when the CPU has FMA ([`kernels_use_fma`]). Register
//! tiling over samples and outputs does not change that sequence of operations, so column `j`
//! of the batched forward is bit-identical to `forward_one` on sample `j`. faer's matmul does
//! not promise such a loop (it orders its sums differently), so it is not used there.
//!
//! [`Mlp::backward`] and [`Mlp::jvp`] use faer's matmul (`Par::Seq`): faster than the kernel
//! there, deterministic run to run, but its rounding depends on the CPU's SIMD level.
//!
//! `tanh` is [`tanh`](super::real::tanh) (or its `f32` twin), written out in `+ − × ÷` (libm's
//! took 15 ns a call and dominated).

use std::ops::Range;

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatMut, MatRef, Par};

use super::kernel::{clear_upper_simd_state, gemm, simd, Init};
use super::params::ParamLayout;
use super::real::{Precision, Real};
use crate::rng::Rng;

/// Hidden-layer nonlinearity (the output layer is always the identity). In a config:
/// `activation = "tanh" | "relu"`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum Activation {
    /// `tanh(x)`.
    Tanh,
    /// `max(x, 0)`, with derivative 0 at 0 (as PyTorch).
    Relu,
}

impl Activation {
    /// The activation of `x` (NaN stays NaN). `tanh` is walker's own, not libm's.
    #[inline(always)]
    pub(crate) fn apply<T: Real>(self, x: T) -> T {
        match self {
            Activation::Tanh => x.tanh(),
            Activation::Relu => {
                if x < T::ZERO {
                    T::ZERO
                } else {
                    x
                }
            }
        }
    }

    /// The derivative at the pre-activation, written through the output `y = apply(x)`.
    #[inline(always)]
    pub(crate) fn deriv_from_output<T: Real>(self, y: T) -> T {
        match self {
            Activation::Tanh => T::ONE - y * y,
            Activation::Relu => {
                if y > T::ZERO {
                    T::ONE
                } else {
                    T::ZERO
                }
            }
        }
    }

    /// `y = act(y)` element-wise. The `match` sits outside the loops: inside, LLVM turns it into
    /// a select and computes `tanh` for ReLU networks too.
    fn apply_in_place<T: Real>(self, y: &mut [T]) {
        match self {
            Activation::Tanh => simd(|| y.iter_mut().for_each(|v| *v = v.tanh())),
            Activation::Relu => simd(|| y.iter_mut().for_each(|v| *v = Activation::Relu.apply(*v))),
        }
    }

    /// `g ⊙= act'` with the derivative taken from the layer's outputs `h` (same length).
    fn mul_deriv<T: Real>(self, g: &mut [T], h: &[T]) {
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
pub(crate) struct Mlp {
    sizes: Vec<usize>,
    act: Activation,
    /// Whether the last layer is activated too (a trunk), not the identity.
    act_out: bool,
    precision: Precision,
    layers: Vec<Layer>,
    range: Range<usize>,
}

/// One precision's buffers for a batch: `h[0]` is a copy of the input `[n_0, B]`, `h[l]` the
/// output of layer `l` `[n_l, B]`, and two scratch buffers.
#[derive(Clone, Debug, Default)]
struct Passes<T> {
    h: Vec<Vec<T>>,
    buf_a: Vec<T>,
    buf_b: Vec<T>,
}

impl<T: Real> Passes<T> {
    fn prepare(&mut self, sizes: &[usize], batch: usize) {
        self.h.resize_with(sizes.len(), Vec::new);
        for (h, &n) in self.h.iter_mut().zip(sizes) {
            h.resize(n * batch, T::ZERO);
        }
        let widest = sizes.iter().copied().max().unwrap_or(0) * batch;
        self.buf_a.resize(widest, T::ZERO);
        self.buf_b.resize(widest, T::ZERO);
    }
}

/// Per-layer buffers for one batch: activations saved by [`Mlp::forward`] for
/// [`Mlp::backward`] and [`Mlp::jvp`], scratch, and for `f32` networks the rounded
/// parameters. Buffers are resized on demand and keep their capacity, so reuse at a fixed
/// batch size does not allocate.
#[derive(Clone, Debug, Default)]
pub(crate) struct MlpWorkspace {
    batch: usize,
    /// Layer sizes and precision of the network of the last forward pass.
    sizes: Vec<usize>,
    precision: Precision,
    wide: Passes<f64>,
    narrow: Passes<f32>,
    /// `f32` networks: the parameters (from the network's first) rounded by the last forward.
    w32: Vec<f32>,
    /// `f32` networks: a direction or gradient in `f32`.
    g32: Vec<f32>,
    /// `f32` networks: the output of the last pass, widened.
    out: Vec<f64>,
}

impl MlpWorkspace {
    /// An empty workspace; the first forward sizes it.
    pub(crate) fn new() -> Self {
        Self::default()
    }
}

/// Scratch for [`Mlp::forward_one`]: vectors of the widest layer, resized on demand, and for
/// `f32` networks the rounded parameters.
#[derive(Clone, Debug, Default)]
#[cfg(test)]
pub(crate) struct MlpScratch {
    a: Vec<f64>,
    b: Vec<f64>,
    a32: Vec<f32>,
    b32: Vec<f32>,
    x32: Vec<f32>,
    out32: Vec<f32>,
    w32: Vec<f32>,
}

#[cfg(test)]
impl MlpScratch {
    /// Empty scratch; the first call sizes it.
    #[cfg(test)]
    pub(crate) fn new() -> Self {
        Self::default()
    }
}

/// `dst[i] = src[i]` rounded to `f32`, vectorised.
fn narrow_into(src: &[f64], dst: &mut Vec<f32>) {
    dst.resize(src.len(), 0.0);
    simd(|| dst.iter_mut().zip(src).for_each(|(d, &s)| *d = s as f32));
}

/// `dst[i] = src[i]` widened to `f64`.
fn widen_into(src: &[f32], dst: &mut Vec<f64>) {
    dst.resize(src.len(), 0.0);
    simd(|| dst.iter_mut().zip(src).for_each(|(d, &s)| *d = s as f64));
}

/// Writes the column-major `src` into `dst` (any strides), widened.
fn write_mat<T: Real>(src: &[T], mut dst: MatMut<'_, f64>) {
    let rows = dst.nrows();
    for j in 0..dst.ncols() {
        for i in 0..rows {
            dst[(i, j)] = src[j * rows + i].wide();
        }
    }
}

/// `dst[i] += src[i]` widened to `f64`, vectorised.
fn add_wide(src: &[f32], dst: &mut [f64]) {
    assert_eq!(src.len(), dst.len());
    simd(|| dst.iter_mut().zip(src).for_each(|(d, &s)| *d += s as f64));
}

/// Copies the `[rows, cols]` matrix `x` (any strides) into the column-major `dst`, converted.
fn copy_mat<S: Real, D: Real>(x: MatRef<'_, S>, dst: &mut [D]) {
    let rows = x.nrows();
    for (j, col) in dst
        .chunks_exact_mut(rows.max(1))
        .enumerate()
        .take(x.ncols())
    {
        for (i, d) in col.iter_mut().enumerate() {
            *d = D::of(x[(i, j)].wide());
        }
    }
}

impl Mlp {
    /// Registers segments `{prefix}.l{i}.weight` (`[out, in]`) and `{prefix}.l{i}.bias`
    /// (`[out]`) for each layer in `layout`, e.g. `sizes = [17, 64, 64, 6]` gives three layers.
    /// The network computes in `f64`; see [`with_precision`](Self::with_precision).
    pub(crate) fn new(
        prefix: &str,
        sizes: &[usize],
        act: Activation,
        layout: &mut ParamLayout,
    ) -> Mlp {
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
            act_out: false,
            precision: Precision::F64,
            layers,
            range: start..layout.len(),
        }
    }

    /// The same network computing in `precision`.
    pub(crate) fn with_precision(mut self, precision: Precision) -> Mlp {
        self.precision = precision;
        self
    }

    /// The same network with its last layer activated as well: a trunk, whose every layer is
    /// hidden and whose output is the features heads read.
    pub(crate) fn activated_output(mut self) -> Mlp {
        self.act_out = true;
        self
    }

    /// Each layer's `(n_in, n_out, weight range, bias range)` in the flat vector, input layer
    /// first; weights are `[n_out, n_in]` column-major.
    pub(crate) fn layer_ranges(
        &self,
    ) -> impl Iterator<Item = (usize, usize, Range<usize>, Range<usize>)> + '_ {
        self.layers
            .iter()
            .map(|l| (l.n_in, l.n_out, l.w.clone(), l.b.clone()))
    }

    /// Floating-point operations of the matrix products per sample: `2·n_in·n_out` per layer
    /// for the forward pass, as much again for the weight gradient, and as much again for the
    /// gradient of the layer's input (every layer but the first, whose input is data).
    /// Activations, biases and the loss are left out (a few percent).
    pub(crate) fn matmul_flops(&self) -> (f64, f64) {
        let fwd: usize = self.layers.iter().map(|l| 2 * l.n_in * l.n_out).sum();
        let input: usize = self.layers[1..].iter().map(|l| 2 * l.n_in * l.n_out).sum();
        (fwd as f64, (fwd + input) as f64)
    }

    /// Whether layer `l` applies the activation: every hidden layer, and the last in a trunk.
    fn activates(&self, l: usize) -> bool {
        self.act_out || l + 1 < self.layers.len()
    }

    /// The same network (sizes, activation, precision) with its parameters starting at index 0:
    /// for working on the network's own slice of the flat vector.
    pub(crate) fn standalone(&self) -> Mlp {
        let base = self.range.start;
        Mlp {
            layers: self
                .layers
                .iter()
                .map(|l| Layer {
                    w: shift(&l.w, base),
                    b: shift(&l.b, base),
                    ..l.clone()
                })
                .collect(),
            range: shift(&self.range, base),
            ..self.clone()
        }
    }

    /// Input width `n_0`.
    pub(crate) fn n_in(&self) -> usize {
        self.sizes[0]
    }

    /// Output width `n_L`.
    pub(crate) fn n_out(&self) -> usize {
        *self.sizes.last().unwrap()
    }

    /// Hidden activation.
    pub(crate) fn activation(&self) -> Activation {
        self.act
    }

    /// The floating-point type the passes compute in.
    #[cfg(test)]
    pub(crate) fn precision(&self) -> Precision {
        self.precision
    }

    /// The contiguous range of the flat vector holding all of this network's parameters.
    pub(crate) fn param_range(&self) -> Range<usize> {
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
    pub(crate) fn init_orthogonal(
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
    pub(crate) fn forward<'w>(
        &self,
        params: &[f64],
        x: MatRef<'_, f64>,
        ws: &'w mut MlpWorkspace,
    ) -> MatRef<'w, f64> {
        self.check_params(params);
        assert_eq!(x.nrows(), self.n_in(), "Mlp::forward: input rows");
        let batch = x.ncols();
        ws.batch = batch;
        ws.sizes.clone_from(&self.sizes);
        ws.precision = self.precision;
        let n_out = self.n_out();
        match self.precision {
            Precision::F64 => {
                ws.wide.prepare(&self.sizes, batch);
                MatMut::from_column_major_slice_mut(&mut ws.wide.h[0], self.n_in(), batch)
                    .copy_from(x);
                self.forward_in(params, 0, &mut ws.wide);
                MatRef::from_column_major_slice(ws.wide.h.last().unwrap(), n_out, batch)
            }
            Precision::F32 => {
                narrow_into(&params[self.range.clone()], &mut ws.w32);
                ws.narrow.prepare(&self.sizes, batch);
                copy_mat(x, &mut ws.narrow.h[0]);
                self.forward_in(&ws.w32, self.range.start, &mut ws.narrow);
                widen_into(ws.narrow.h.last().unwrap(), &mut ws.out);
                MatRef::from_column_major_slice(&ws.out, n_out, batch)
            }
        }
    }

    /// The forward pass on `p.h[0]`, with the parameters in `w` starting at index `base` of the
    /// flat vector.
    fn forward_in<T: Real>(&self, w: &[T], base: usize, p: &mut Passes<T>) {
        for (l, layer) in self.layers.iter().enumerate() {
            let (prev, rest) = p.h.split_at_mut(l + 1);
            let act = self.activates(l).then_some(self.act);
            dense(
                &w[shift(&layer.w, base)],
                &w[shift(&layer.b, base)],
                &prev[l],
                &mut rest[0],
                act,
            );
        }
    }

    /// Single-sample forward: `x` is `[n_in]`, `out` is `[n_out]`. Bit-identical to the
    /// corresponding column of [`forward`](Self::forward) (same rounding of the inputs, same
    /// kernel, same summation order).
    #[cfg(test)]
    pub(crate) fn forward_one(
        &self,
        params: &[f64],
        x: &[f64],
        out: &mut [f64],
        scratch: &mut MlpScratch,
    ) {
        self.check_params(params);
        assert_eq!(x.len(), self.n_in(), "Mlp::forward_one: input length");
        assert_eq!(out.len(), self.n_out(), "Mlp::forward_one: output length");
        match self.precision {
            Precision::F64 => {
                self.forward_one_in(params, 0, x, out, &mut scratch.a, &mut scratch.b);
            }
            Precision::F32 => {
                let s = scratch;
                narrow_into(&params[self.range.clone()], &mut s.w32);
                narrow_into(x, &mut s.x32);
                s.out32.resize(out.len(), 0.0);
                let base = self.range.start;
                self.forward_one_in(&s.w32, base, &s.x32, &mut s.out32, &mut s.a32, &mut s.b32);
                for (o, &v) in out.iter_mut().zip(&s.out32) {
                    *o = v as f64;
                }
            }
        }
    }

    #[cfg(test)]
    fn forward_one_in<T: Real>(
        &self,
        w: &[T],
        base: usize,
        x: &[T],
        out: &mut [T],
        a: &mut Vec<T>,
        b: &mut Vec<T>,
    ) {
        let widest = self.sizes.iter().copied().max().unwrap();
        a.resize(widest, T::ZERO);
        b.resize(widest, T::ZERO);
        let last = self.layers.len() - 1;
        for (l, layer) in self.layers.iter().enumerate() {
            let (lw, lb) = (&w[shift(&layer.w, base)], &w[shift(&layer.b, base)]);
            let (n_in, n_out) = (layer.n_in, layer.n_out);
            let act = self.activates(l).then_some(self.act);
            match (l == 0, l == last) {
                (true, true) => dense(lw, lb, x, out, act),
                (true, false) => dense(lw, lb, x, &mut a[..n_out], act),
                (false, true) => dense(lw, lb, &a[..n_in], out, act),
                (false, false) => {
                    dense(lw, lb, &a[..n_in], &mut b[..n_out], act);
                    std::mem::swap(a, b);
                }
            }
        }
    }

    fn check_ws(&self, ws: &MlpWorkspace) {
        assert!(
            ws.sizes == self.sizes && ws.precision == self.precision,
            "Mlp: workspace does not hold a forward pass of this network"
        );
    }

    /// Reverse mode: ADDS `dL/dparams` into `grads` (same length as `params`) given
    /// `d_out = dL/d(output)` `[n_out, B]`, for the batch of the last [`forward`](Self::forward)
    /// on `ws` (which must have used the same `params`).
    pub(crate) fn backward(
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
    pub(crate) fn backward_with_input(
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
        d_x: Option<MatMut<'_, f64>>,
    ) {
        self.check_params(params);
        self.check_ws(ws);
        assert_eq!(grads.len(), params.len(), "Mlp::backward: grads length");
        let batch = ws.batch;
        assert_eq!(d_out.nrows(), self.n_out(), "Mlp::backward: d_out rows");
        assert_eq!(d_out.ncols(), batch, "Mlp::backward: d_out columns");
        let n_last = self.n_out() * batch;
        match self.precision {
            Precision::F64 => {
                let p = &mut ws.wide;
                copy_mat(d_out, &mut p.buf_a[..n_last]);
                let top = self.backward_in(params, 0, p, grads, d_x.is_some());
                if let Some(d_x) = d_x {
                    write_mat(top, d_x);
                }
            }
            Precision::F32 => {
                let p = &mut ws.narrow;
                copy_mat(d_out, &mut p.buf_a[..n_last]);
                ws.g32.clear();
                ws.g32.resize(self.range.len(), 0.0);
                let base = self.range.start;
                let top = self.backward_in(&ws.w32, base, p, &mut ws.g32, d_x.is_some());
                add_wide(&ws.g32, &mut grads[self.range.clone()]);
                if let Some(d_x) = d_x {
                    write_mat(top, d_x);
                }
            }
        }
    }

    /// Reverse mode on the deltas of the output layer in `p.buf_a`, adding into `grads`
    /// (parameters and gradients start at index `base` of the flat vector). With `input`, also
    /// returns `dL/d(input)` `[n_in, B]` (a view into `p`).
    fn backward_in<'p, T: Real>(
        &self,
        w: &[T],
        base: usize,
        p: &'p mut Passes<T>,
        grads: &mut [T],
        input: bool,
    ) -> &'p [T] {
        let batch = p.h[0].len() / self.n_in();
        if self.act_out {
            // A trunk's output is activated: delta_L = dL/dh_L ⊙ act'(a_L).
            let top = self.layers.len();
            let n = self.n_out() * batch;
            self.act.mul_deriv(&mut p.buf_a[..n], &p.h[top]);
        }
        // buf_a holds delta_l = dL/da_l `[n_l, B]` for the layer being processed.
        for (l, layer) in self.layers.iter().enumerate().rev() {
            let (n_in, n_out) = (layer.n_in, layer.n_out);
            let delta = &p.buf_a[..n_out * batch];
            let delta_m = MatRef::from_column_major_slice(delta, n_out, batch);
            let h_prev = MatRef::from_column_major_slice(&p.h[l], n_in, batch);
            // dW += delta h_{l-1}^T
            let dw =
                MatMut::from_column_major_slice_mut(&mut grads[shift(&layer.w, base)], n_out, n_in);
            matmul(
                dw,
                Accum::Add,
                delta_m,
                h_prev.transpose(),
                T::ONE,
                Par::Seq,
            );
            clear_upper_simd_state();
            // db += sum over samples of delta
            let db = &mut grads[shift(&layer.b, base)];
            simd(|| {
                for col in delta.chunks_exact(n_out) {
                    for (g, &d) in db.iter_mut().zip(col) {
                        *g += d;
                    }
                }
            });
            if l == 0 && !input {
                break;
            }
            // g = W^T delta, then delta_{l-1} = g ⊙ act'(a_{l-1})
            let wm = MatRef::from_column_major_slice(&w[shift(&layer.w, base)], n_out, n_in);
            let g = &mut p.buf_b[..n_in * batch];
            let g_m = MatMut::from_column_major_slice_mut(g, n_in, batch);
            matmul(
                g_m,
                Accum::Replace,
                wm.transpose(),
                delta_m,
                T::ONE,
                Par::Seq,
            );
            clear_upper_simd_state();
            if l > 0 {
                self.act.mul_deriv(g, &p.h[l]);
            }
            std::mem::swap(&mut p.buf_a, &mut p.buf_b);
        }
        &p.buf_a[..if input { self.n_in() * batch } else { 0 }]
    }

    /// Forward-mode derivative: writes into `out` (`[n_out, B]`) the directional derivative of
    /// the output with respect to the parameters along `dparams` (same length as `params`), for
    /// the batch of the last [`forward`](Self::forward) on `ws`:
    /// `ȧ_l = dW_l h_{l-1} + W_l ḣ_{l-1} + db_l`, `ḣ_l = act'(a_l) ⊙ ȧ_l`, `ḣ_0 = 0`.
    pub(crate) fn jvp(
        &self,
        params: &[f64],
        dparams: &[f64],
        ws: &mut MlpWorkspace,
        out: MatMut<'_, f64>,
    ) {
        self.check_params(params);
        self.check_ws(ws);
        assert_eq!(dparams.len(), params.len(), "Mlp::jvp: dparams length");
        let batch = ws.batch;
        assert_eq!(out.nrows(), self.n_out(), "Mlp::jvp: out rows");
        assert_eq!(out.ncols(), batch, "Mlp::jvp: out columns");
        match self.precision {
            Precision::F64 => write_mat(self.jvp_in(params, dparams, 0, &mut ws.wide), out),
            Precision::F32 => {
                narrow_into(&dparams[self.range.clone()], &mut ws.g32);
                write_mat(
                    self.jvp_in(&ws.w32, &ws.g32, self.range.start, &mut ws.narrow),
                    out,
                );
            }
        }
    }

    /// [`jvp`](Self::jvp) with parameters `w` and direction `dw` starting at index `base` of
    /// the flat vector; returns the output derivative (a view into `p`).
    fn jvp_in<'p, T: Real>(&self, w: &[T], dw: &[T], base: usize, p: &'p mut Passes<T>) -> &'p [T] {
        let batch = p.h[0].len() / self.n_in();
        // buf_a holds ḣ_{l-1}, buf_b receives ȧ_l.
        for (l, layer) in self.layers.iter().enumerate() {
            let (n_in, n_out) = (layer.n_in, layer.n_out);
            let h_prev = MatRef::from_column_major_slice(&p.h[l], n_in, batch);
            let dwm = MatRef::from_column_major_slice(&dw[shift(&layer.w, base)], n_out, n_in);
            let a_dot = &mut p.buf_b[..n_out * batch];
            let mut a_m = MatMut::from_column_major_slice_mut(a_dot, n_out, batch);
            matmul(a_m.as_mut(), Accum::Replace, dwm, h_prev, T::ONE, Par::Seq);
            if l > 0 {
                let wm = MatRef::from_column_major_slice(&w[shift(&layer.w, base)], n_out, n_in);
                let h_dot = MatRef::from_column_major_slice(&p.buf_a[..n_in * batch], n_in, batch);
                matmul(a_m, Accum::Add, wm, h_dot, T::ONE, Par::Seq);
            }
            clear_upper_simd_state();
            let db = &dw[shift(&layer.b, base)];
            simd(|| {
                for col in a_dot.chunks_exact_mut(n_out) {
                    for (a, &d) in col.iter_mut().zip(db) {
                        *a += d;
                    }
                }
            });
            if self.activates(l) {
                self.act.mul_deriv(a_dot, &p.h[l + 1]);
            }
            std::mem::swap(&mut p.buf_a, &mut p.buf_b);
        }
        &p.buf_a[..self.n_out() * batch]
    }
}

/// `r` moved down by `base`.
fn shift(r: &Range<usize>, base: usize) -> Range<usize> {
    r.start - base..r.end - base
}

/// One dense layer on a batch: `y[:, j] = act(b + W x[:, j])` with `W` `[n_out, n_in]`, `x`
/// `[n_in, B]`, `y` `[n_out, B]` and `n_out = b.len()`; see `kernel::gemm` for the summation
/// order.
fn dense<T: Real>(w: &[T], b: &[T], x: &[T], y: &mut [T], act: Option<Activation>) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::kernel::kernels_use_fma;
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

    /// Central-difference check of `backward` (and the input gradient) for every parameter,
    /// for the plain network and the same network as a trunk (last layer activated).
    /// Step h = 1e-6; tolerance: |fd - analytic| / max(|fd|, |analytic|, 1e-2) < 1e-6 (the
    /// floor keeps near-zero components, where the ~1e-10 rounding error of the difference
    /// quotient dominates, from failing spuriously).
    fn gradcheck(act: Activation) {
        for trunk in [false, true] {
            gradcheck_net(act, trunk);
        }
    }

    fn gradcheck_net(act: Activation, trunk: bool) {
        let sizes = [3, 5, 4, 2];
        let batch = 7;
        let (mlp, params, x) = setup(&sizes, act, batch);
        let mlp = if trunk { mlp.activated_output() } else { mlp };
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
                "trunk {trunk} param {p}: fd {fd} vs {}",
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
        for (act, trunk) in [
            (Activation::Tanh, false),
            (Activation::Relu, false),
            (Activation::Tanh, true),
        ] {
            let batch = 6;
            let (mlp, params, x) = setup(&[3, 5, 4, 2], act, batch);
            let mlp = if trunk { mlp.activated_output() } else { mlp };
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
                if mlp.activates(l) {
                    *v = mlp.act.apply(*v);
                }
            }
            h = next;
        }
        h
    }

    /// Exact equality (bit patterns) between forward_one, every column of the batched forward
    /// and the plain loop, with a batch size that exercises both the 4-column tiles and the tail.
    #[test]
    fn forward_one_is_bit_identical_to_batched_column() {
        for (act, trunk) in [
            (Activation::Tanh, false),
            (Activation::Relu, false),
            (Activation::Tanh, true),
        ] {
            let batch = 39;
            let (mlp, params, x) = setup(&[17, 64, 64, 6], act, batch);
            let mlp = if trunk { mlp.activated_output() } else { mlp };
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

    /// An f32 network against the same network in f64, on the 17-64-64-6 shape PPO uses: the
    /// forward output, the parameter and input gradients and the JVP each within 1e-5 of the
    /// f64 result relative to that result's largest entry (f32 rounding is 6e-8; the sums are at
    /// most 64 terms deep), and forward_one bit-identical to each batched column.
    #[test]
    fn f32_network_agrees_with_f64() {
        for act in [Activation::Tanh, Activation::Relu] {
            let batch = 21;
            let (mlp, params, x) = setup(&[17, 64, 64, 6], act, batch);
            let params: Vec<f64> = params.iter().map(|p| p * 0.3).collect();
            let narrow = mlp.clone().with_precision(Precision::F32);
            let mut rng = Rng::new(6, Stream::Init, 4);
            let c = Mat::from_fn(6, batch, |_, _| rng.normal());
            let dir = random_vec(&mut rng, params.len(), 1.0);
            let run = |net: &Mlp| {
                let mut ws = MlpWorkspace::new();
                let y = net.forward(&params, x.as_ref(), &mut ws).to_owned();
                let mut g = vec![0.0; params.len()];
                let mut d_x = Mat::<f64>::zeros(17, batch);
                net.backward_with_input(&params, &mut ws, c.as_ref(), &mut g, d_x.as_mut());
                let mut jv = Mat::<f64>::zeros(6, batch);
                net.jvp(&params, &dir, &mut ws, jv.as_mut());
                let flat = |m: &Mat<f64>| {
                    (0..m.ncols())
                        .flat_map(|j| (0..m.nrows()).map(move |i| (i, j)))
                        .map(|(i, j)| m[(i, j)])
                        .collect::<Vec<_>>()
                };
                [flat(&y), g, flat(&d_x), flat(&jv)]
            };
            let (wide, thin) = (run(&mlp), run(&narrow));
            for (what, (w, t)) in ["output", "grads", "d_x", "jvp"]
                .iter()
                .zip(wide.iter().zip(&thin))
            {
                let scale = w.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                let worst = w
                    .iter()
                    .zip(t)
                    .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
                assert!(
                    worst <= 1e-5 * scale,
                    "{act:?} {what}: {worst} vs scale {scale}"
                );
                assert!(
                    worst > 0.0,
                    "{act:?} {what}: f32 gave exactly the f64 result"
                );
            }
            let mut ws = MlpWorkspace::new();
            let out = narrow.forward(&params, x.as_ref(), &mut ws).to_owned();
            let (mut scratch, mut one) = (MlpScratch::new(), vec![0.0; 6]);
            for j in 0..batch {
                let xj: Vec<f64> = (0..17).map(|i| x[(i, j)]).collect();
                narrow.forward_one(&params, &xj, &mut one, &mut scratch);
                for (i, v) in one.iter().enumerate() {
                    assert_eq!(v.to_bits(), out[(i, j)].to_bits(), "{act:?} [{i},{j}]");
                }
            }
        }
    }

    /// A forward pass leaves the workspace tied to the network's precision: backward with the
    /// same architecture in the other precision is refused.
    #[test]
    #[should_panic(expected = "workspace does not hold a forward pass of this network")]
    fn backward_refuses_a_workspace_of_the_other_precision() {
        let (mlp, params, x) = setup(&[3, 4, 2], Activation::Tanh, 2);
        let mut ws = MlpWorkspace::new();
        mlp.forward(&params, x.as_ref(), &mut ws);
        let d = Mat::<f64>::zeros(2, 2);
        let mut g = vec![0.0; params.len()];
        mlp.with_precision(Precision::F32)
            .backward(&params, &mut ws, d.as_ref(), &mut g);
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

    /// `standalone` on its own slice computes what the original computes on the whole vector.
    #[test]
    fn standalone_network_reads_its_own_slice() {
        let mut layout = ParamLayout::new();
        layout.push("other", &[5]);
        let net = Mlp::new("value", &[3, 4, 1], Activation::Tanh, &mut layout)
            .with_precision(Precision::F32);
        let mut rng = Rng::new(2, Stream::Init, 5);
        let params = random_vec(&mut rng, layout.len(), 0.5);
        let x = Mat::from_fn(3, 4, |_, _| rng.normal());
        let alone = net.standalone();
        assert_eq!(alone.param_range(), 0..net.param_range().len());
        assert_eq!(alone.precision(), Precision::F32);
        let (mut wa, mut wb) = (MlpWorkspace::new(), MlpWorkspace::new());
        let whole = net.forward(&params, x.as_ref(), &mut wa).to_owned();
        let own = alone
            .forward(&params[net.param_range()], x.as_ref(), &mut wb)
            .to_owned();
        assert_eq!(whole, own);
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
        let (wide, params, _) = setup(&[17, 64, 64, 6], Activation::Tanh, 1);
        let narrow = wide.clone().with_precision(Precision::F32);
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
        for (mlp, batch) in [
            (&wide, 64usize),
            (&wide, 2048),
            (&narrow, 64),
            (&narrow, 2048),
        ] {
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
                    std::hint::black_box(faer_forward(mlp, &params, x.as_ref(), &mut ws));
                }
            });
            println!(
                "{:?} B={batch:5}: forward {fwd:9.0}/s  fwd+bwd {fwd_bwd:9.0}/s  \
                 fwd+jvp {fwd_jvp:9.0}/s | faer-matmul forward {faer_fwd:9.0}/s",
                mlp.precision()
            );
        }
        let mlp = &wide;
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
                std::hint::black_box(faer_forward(mlp, &params, xm, &mut ws));
            }
        });
        println!("forward_one {one:9.0}/s | faer-matmul forward of one column {faer_one:9.0}/s");

        let x = Mat::from_fn(17, 4096, |_, _| rng.normal());
        let (mut wa, mut wb) = (MlpWorkspace::new(), MlpWorkspace::new());
        let mut mismatched = Vec::new();
        for b in (1..=80).chain([127, 128, 129, 255, 256, 257, 511, 512, 1000, 2048, 4096]) {
            let xb = x.as_ref().subcols(0, b);
            let full = faer_forward(mlp, &params, xb, &mut wa).to_owned();
            let differs = (0..b).any(|j| {
                let one = faer_forward(mlp, &params, xb.subcols(j, 1), &mut wb);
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
        let ws = &mut ws.wide;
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
