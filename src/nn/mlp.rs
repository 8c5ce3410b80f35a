//! A multilayer perceptron whose parameters live in a flat vector.
//!
//! An [`Mlp`] is only an architecture (layer sizes, hidden activation, identity output) plus the
//! ranges of its segments in a [`ParamLayout`]; parameters and gradients are always passed as the
//! whole flat slice. Layer `l` maps `h_{l-1}` (`[n_{l-1}, B]`) to
//! `h_l = act(W_l h_{l-1} + b_l)` with `W_l` an `[n_l, n_{l-1}]` column-major matrix.
//!
//! # Determinism
//!
//! The forward pass (batched [`Mlp::forward`] and single-sample [`Mlp::forward_one`]) uses one
//! hand-written kernel in which every output is `b_i`, then `+ W_ik * x_k` for `k = 0, 1, ...`
//! in order, with no fused multiply-add. The tiling over samples and outputs does not change that
//! sequence of IEEE operations, so column `j` of the batched forward is bit-identical to
//! `forward_one` on sample `j`, and, as Rust never contracts to FMA, the same on every x86-64
//! CPU whatever SIMD width the compiler picks. faer's matmul dispatches on the CPU at run time
//! (FMA, AVX2/AVX-512) and uses a different kernel for one column, so it cannot give that.
//!
//! [`Mlp::backward`] and [`Mlp::jvp`] use faer's matmul (`Par::Seq`), which is faster there and
//! deterministic run to run on one machine, but may differ in the last bits between CPUs.

use std::ops::Range;

use faer::{Mat, MatMut, MatRef};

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
    /// The activation of `x`.
    #[inline]
    pub fn apply(self, x: f64) -> f64 {
        match self {
            Activation::Tanh => x.tanh(),
            Activation::Relu => x.max(0.0),
        }
    }

    /// The derivative at the pre-activation, written through the output `y = apply(x)`.
    #[inline]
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
    /// `h[0]` is a copy of the input `[n_0, B]`, `h[l]` the output of layer `l` `[n_l, B]`.
    h: Vec<Vec<f64>>,
    buf_a: Vec<f64>,
    buf_b: Vec<f64>,
    /// A transposed activation `[B, n_{l-1}]` (backward).
    h_t: Vec<f64>,
    /// A transposed weight `[n_{l-1}, n_l]` (backward).
    w_t: Vec<f64>,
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

    /// Saved activation of layer `l` (`l = 0` is the input) as `[n_l, B]`.
    pub fn activation(&self, l: usize) -> MatRef<'_, f64> {
        let h = &self.h[l];
        MatRef::from_column_major_slice(h, h.len() / self.batch.max(1), self.batch)
    }

    fn prepare(&mut self, sizes: &[usize], batch: usize) {
        self.batch = batch;
        self.h.resize_with(sizes.len(), Vec::new);
        for (h, &n) in self.h.iter_mut().zip(sizes) {
            h.resize(n * batch, 0.0);
        }
        let widest = sizes.iter().copied().max().unwrap_or(0) * batch;
        self.buf_a.resize(widest, 0.0);
        self.buf_b.resize(widest, 0.0);
        self.h_t.resize(widest, 0.0);
        let biggest = sizes.windows(2).map(|w| w[0] * w[1]).max().unwrap_or(0);
        self.w_t.resize(biggest, 0.0);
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
        let n0 = self.n_in();
        for j in 0..batch {
            for (i, h) in ws.h[0][j * n0..(j + 1) * n0].iter_mut().enumerate() {
                *h = x[(i, j)];
            }
        }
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
            ws.h.len() == self.sizes.len()
                && ws
                    .h
                    .iter()
                    .zip(&self.sizes)
                    .all(|(h, &n)| h.len() == n * ws.batch),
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
            // dW += delta h_{l-1}^T: a product over the batch with h_{l-1} transposed.
            let h_t = &mut ws.h_t[..batch * n_in];
            transpose(&ws.h[l], n_in, h_t);
            gemm(
                delta,
                h_t,
                &mut grads[layer.w.clone()],
                n_out,
                batch,
                Init::Keep,
            );
            // db += sum over samples of delta.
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
            // g = W^T delta, then delta_{l-1} = g ⊙ act'(a_{l-1}).
            let w_t = &mut ws.w_t[..n_in * n_out];
            transpose(&params[layer.w.clone()], n_out, w_t);
            let g = &mut ws.buf_b[..n_in * batch];
            gemm(w_t, delta, g, n_in, n_out, Init::Zero);
            if l == 0 {
                if let Some(d_x) = d_x.as_mut() {
                    d_x.copy_from(MatRef::from_column_major_slice(g, n_in, batch));
                }
            } else {
                let act = self.act;
                let h = &ws.h[l];
                simd(|| {
                    for (g, &h) in g.iter_mut().zip(h) {
                        *g *= act.deriv_from_output(h);
                    }
                });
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
            let a_dot = &mut ws.buf_b[..n_out * batch];
            let (dw, db) = (&dparams[layer.w.clone()], &dparams[layer.b.clone()]);
            gemm(dw, &ws.h[l], a_dot, n_out, n_in, Init::Bias(db));
            if l > 0 {
                let w = &params[layer.w.clone()];
                gemm(w, &ws.buf_a[..n_in * batch], a_dot, n_out, n_in, Init::Keep);
            }
            if l + 1 < self.layers.len() {
                let act = self.act;
                let h = &ws.h[l + 1];
                simd(|| {
                    for (a, &h) in a_dot.iter_mut().zip(h) {
                        *a *= act.deriv_from_output(h);
                    }
                });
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
        simd(|| {
            for v in y.iter_mut() {
                *v = act.apply(*v);
            }
        });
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
    /// Every column starts at zero.
    Zero,
    /// Columns start at their current contents (accumulate).
    Keep,
}

/// `y[:, c] = init_c + Σ_k a[:, k] * x[k, c]` with `a` `[m, kdim]`, `x` `[kdim, n]` and `y`
/// `[m, n]`, all column-major slices.
///
/// Every output element is its initial value, then `+ a_ik * x_kc` for `k` ascending, as a
/// separate multiply and add. The register tiling only groups independent outputs, so the result
/// does not depend on the tiling (in particular on `n`), on the SIMD width, or on the CPU.
fn gemm(a: &[f64], x: &[f64], y: &mut [f64], m: usize, kdim: usize, init: Init<'_>) {
    let n = if kdim == 0 {
        y.len() / m
    } else {
        x.len() / kdim
    };
    assert!(a.len() == m * kdim && x.len() == kdim * n && y.len() == m * n);
    if let Init::Bias(b) = init {
        assert_eq!(b.len(), m);
    }
    simd(|| gemm_body(a, x, y, m, kdim, n, init));
}

/// Samples (columns) per register tile in [`gemm`].
const NC: usize = 4;

#[inline(always)]
fn gemm_body(a: &[f64], x: &[f64], y: &mut [f64], m: usize, kdim: usize, n: usize, init: Init) {
    let mut c = 0;
    while c + NC <= n {
        gemm_cols::<NC>(a, x, y, m, kdim, c, init);
        c += NC;
    }
    while c < n {
        gemm_cols::<1>(a, x, y, m, kdim, c, init);
        c += 1;
    }
}

/// Columns `c0..c0 + C` of [`gemm`].
#[inline(always)]
fn gemm_cols<const C: usize>(
    a: &[f64],
    x: &[f64],
    y: &mut [f64],
    m: usize,
    kdim: usize,
    c0: usize,
    init: Init,
) {
    let mut i = 0;
    while i + 8 <= m {
        gemm_tile::<8, C>(a, x, y, m, kdim, i, c0, init);
        i += 8;
    }
    if i + 4 <= m {
        gemm_tile::<4, C>(a, x, y, m, kdim, i, c0, init);
        i += 4;
    }
    if i + 2 <= m {
        gemm_tile::<2, C>(a, x, y, m, kdim, i, c0, init);
        i += 2;
    }
    if i < m {
        gemm_tile::<1, C>(a, x, y, m, kdim, i, c0, init);
    }
}

/// Rows `i0..i0 + R` of columns `c0..c0 + C`, accumulated in registers.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn gemm_tile<const R: usize, const C: usize>(
    a: &[f64],
    x: &[f64],
    y: &mut [f64],
    m: usize,
    kdim: usize,
    i0: usize,
    c0: usize,
    init: Init,
) {
    let mut acc = [[0.0; R]; C];
    for (c, acc) in acc.iter_mut().enumerate() {
        match init {
            Init::Bias(b) => acc.copy_from_slice(&b[i0..i0 + R]),
            Init::Zero => {}
            Init::Keep => acc.copy_from_slice(&y[(c0 + c) * m + i0..(c0 + c) * m + i0 + R]),
        }
    }
    let xs: [&[f64]; C] = std::array::from_fn(|c| &x[(c0 + c) * kdim..(c0 + c + 1) * kdim]);
    for k in 0..kdim {
        let ak: &[f64; R] = a[k * m + i0..k * m + i0 + R].try_into().unwrap();
        for (acc, xs) in acc.iter_mut().zip(&xs) {
            let xv = xs[k];
            for (s, &w) in acc.iter_mut().zip(ak) {
                *s += w * xv;
            }
        }
    }
    for (c, acc) in acc.iter().enumerate() {
        y[(c0 + c) * m + i0..(c0 + c) * m + i0 + R].copy_from_slice(acc);
    }
}

/// Writes the transpose of `src` (`[rows, cols]`) into `dst` (`[cols, rows]`), column-major.
fn transpose(src: &[f64], rows: usize, dst: &mut [f64]) {
    let cols = src.len() / rows;
    debug_assert_eq!(dst.len(), src.len());
    for (j, col) in src.chunks_exact(rows).enumerate() {
        for (i, &v) in col.iter().enumerate() {
            dst[i * cols + j] = v;
        }
    }
}

/// Runs `f` compiled for x86-64-v3 (AVX2) when the CPU has it, through faer's re-export of
/// `pulp`; the kernels' results are the same either way. First executes `vzeroupper`:
/// faer's large matmuls (the `private-gemm-x86` assembly kernels) return with the upper halves
/// of the vector registers dirty, after which every legacy-SSE instruction (baseline-compiled
/// Rust, libm's `tanh`) runs several times slower until something clears them.
#[inline(always)]
fn simd<R>(f: impl FnOnce() -> R) -> R {
    let arch = faer::traits::pulp::Arch::new();
    #[cfg(target_arch = "x86_64")]
    if let faer::traits::pulp::Arch::V3(v3) = arch {
        v3.avx._mm256_zeroupper();
    }
    arch.dispatch(f)
}

/// Clears the upper halves of the vector registers (`vzeroupper`) when the CPU has AVX, to end
/// the slow SSE/AVX transition state that faer's assembly matmul kernels leave behind. Cheap;
/// call after faer matmuls that precede baseline-compiled or C code (MuJoCo, libm).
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
    use faer::linalg::matmul::matmul;
    use faer::{Accum, Par};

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
        // Accumulation: a second backward adds the same gradient again (exact doubling up to
        // one rounding per element: tolerance 1e-15 relative).
        let mut twice = grads.clone();
        mlp.backward(&params, &mut ws, c.as_ref(), &mut twice);
        for (t, g) in twice.iter().zip(&grads) {
            assert!((t - 2.0 * g).abs() <= 1e-15 * g.abs().max(1e-300));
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

    /// Exact equality (bit patterns) between forward_one and every column of the batched
    /// forward, with a batch size that exercises both the 4-column tiles and the tail.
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
                for (i, v) in one.iter().enumerate() {
                    assert_eq!(v.to_bits(), out[(i, j)].to_bits(), "{act:?} [{i},{j}]");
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

    /// Timing, not a test: `cargo test --release -- --ignored --nocapture bench`.
    #[test]
    #[ignore]
    fn bench_mlp_throughput() {
        use std::time::Instant;
        let (mlp, params, _) = setup(&[17, 64, 64, 6], Activation::Tanh, 1);
        let mut rng = Rng::new(1, Stream::Init, 9);
        for batch in [64usize, 2048] {
            let x = Mat::from_fn(17, batch, |_, _| rng.normal());
            let d = Mat::from_fn(6, batch, |_, _| rng.normal());
            let mut ws = MlpWorkspace::new();
            let mut grads = vec![0.0; params.len()];
            let reps = (100_000 / batch).max(20);
            // Best of 7 trials: the machine is shared, so the minimum time is the signal.
            let time = |f: &mut dyn FnMut()| {
                f();
                (0..7)
                    .map(|_| {
                        let t = Instant::now();
                        for _ in 0..reps {
                            f();
                        }
                        (reps * batch) as f64 / t.elapsed().as_secs_f64()
                    })
                    .fold(0.0, f64::max)
            };
            let fwd = time(&mut || {
                std::hint::black_box(mlp.forward(&params, x.as_ref(), &mut ws));
            });
            let fwd_bwd = time(&mut || {
                mlp.forward(&params, x.as_ref(), &mut ws);
                mlp.backward(&params, &mut ws, d.as_ref(), &mut grads);
            });
            let mut jv = Mat::<f64>::zeros(6, batch);
            let fwd_jvp = time(&mut || {
                mlp.forward(&params, x.as_ref(), &mut ws);
                mlp.jvp(&params, &params, &mut ws, jv.as_mut());
            });
            let mut faer_ws = MlpWorkspace::new();
            let faer_fwd = time(&mut || {
                std::hint::black_box(faer_forward(&mlp, &params, x.as_ref(), &mut faer_ws));
                clear_upper_simd_state();
            });
            let faer_fwd_bwd = time(&mut || {
                mlp.forward(&params, x.as_ref(), &mut ws);
                faer_backward(&mlp, &params, &mut ws, d.as_ref(), &mut grads);
                clear_upper_simd_state();
            });
            println!(
                "B={batch:5}: forward {fwd:9.0}/s  fwd+bwd {fwd_bwd:9.0}/s  \
                 fwd+jvp {fwd_jvp:9.0}/s | faer: forward {faer_fwd:9.0}/s  \
                 fwd+bwd {faer_fwd_bwd:9.0}/s"
            );
        }
        // Is faer's matmul bit-identical between a 2048-column batch and one column?
        let x = Mat::from_fn(17, 2048, |_, _| rng.normal());
        let (mut wa, mut wb, mut wc) = (
            MlpWorkspace::new(),
            MlpWorkspace::new(),
            MlpWorkspace::new(),
        );
        let batched = faer_forward(&mlp, &params, x.as_ref(), &mut wa).to_owned();
        let hand = mlp.forward(&params, x.as_ref(), &mut wc).to_owned();
        let (mut same_one, mut same_hand) = (0, 0);
        for j in 0..2048 {
            let one = faer_forward(&mlp, &params, x.as_ref().subcols(j, 1), &mut wb);
            same_one += (0..6).all(|i| one[(i, 0)].to_bits() == batched[(i, j)].to_bits()) as usize;
            same_hand +=
                (0..6).all(|i| hand[(i, j)].to_bits() == batched[(i, j)].to_bits()) as usize;
        }
        println!("faer: {same_one}/2048 columns bit-identical to B=1 faer, {same_hand}/2048 to hand kernel");
        let x: Vec<f64> = (0..17).map(|_| rng.normal()).collect();
        let mut out = vec![0.0; 6];
        let mut scratch = MlpScratch::new();
        let n = 50_000;
        let best = (0..7)
            .map(|_| {
                let t = Instant::now();
                for _ in 0..n {
                    mlp.forward_one(&params, std::hint::black_box(&x), &mut out, &mut scratch);
                }
                n as f64 / t.elapsed().as_secs_f64()
            })
            .fold(0.0, f64::max);
        println!("forward_one {best:10.0}/s");
    }

    /// The faer-matmul forward, kept only to compare speed with the hand-written kernel.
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
            let w =
                MatRef::from_column_major_slice(&params[layer.w.clone()], layer.n_out, layer.n_in);
            let h = MatRef::from_column_major_slice(&prev[l], layer.n_in, batch);
            let y = MatMut::from_column_major_slice_mut(&mut rest[0], layer.n_out, batch);
            matmul(y, Accum::Replace, w, h, 1.0, Par::Seq);
            let b = &params[layer.b.clone()];
            for col in rest[0].chunks_exact_mut(layer.n_out) {
                for (v, bi) in col.iter_mut().zip(b) {
                    *v += bi;
                    if l != last {
                        *v = mlp.act.apply(*v);
                    }
                }
            }
        }
        MatRef::from_column_major_slice(&ws.h[last + 1], mlp.n_out(), batch)
    }

    /// The faer-matmul backward (parameter gradients only), kept only to compare speed.
    fn faer_backward(
        mlp: &Mlp,
        params: &[f64],
        ws: &mut MlpWorkspace,
        d_out: MatRef<'_, f64>,
        grads: &mut [f64],
    ) {
        let batch = ws.batch;
        let n_last = mlp.n_out();
        MatMut::from_column_major_slice_mut(&mut ws.buf_a[..n_last * batch], n_last, batch)
            .copy_from(d_out);
        for (l, layer) in mlp.layers.iter().enumerate().rev() {
            let (n_in, n_out) = (layer.n_in, layer.n_out);
            let delta = &ws.buf_a[..n_out * batch];
            let delta_m = MatRef::from_column_major_slice(delta, n_out, batch);
            let h_prev = MatRef::from_column_major_slice(&ws.h[l], n_in, batch);
            let dw = MatMut::from_column_major_slice_mut(&mut grads[layer.w.clone()], n_out, n_in);
            matmul(dw, Accum::Add, delta_m, h_prev.transpose(), 1.0, Par::Seq);
            let db = &mut grads[layer.b.clone()];
            for col in delta.chunks_exact(n_out) {
                for (g, d) in db.iter_mut().zip(col) {
                    *g += d;
                }
            }
            if l == 0 {
                break;
            }
            let w = MatRef::from_column_major_slice(&params[layer.w.clone()], n_out, n_in);
            let g = &mut ws.buf_b[..n_in * batch];
            let g_m = MatMut::from_column_major_slice_mut(g, n_in, batch);
            matmul(g_m, Accum::Replace, w.transpose(), delta_m, 1.0, Par::Seq);
            for (g, &h) in g.iter_mut().zip(&ws.h[l]) {
                *g *= mlp.act.deriv_from_output(h);
            }
            std::mem::swap(&mut ws.buf_a, &mut ws.buf_b);
        }
    }
}
