//! The forward pass's matrix kernel and the SIMD plumbing shared by the network code.
//!
//! [`gemm`] promises one fixed sequence of operations per output element, so that a batch and a
//! single sample give the same bits; it runs through faer's re-export of `pulp`, compiled for
//! AVX2+FMA (x86-64-v3) when the CPU has it.
//!
//! AVX-512 would need pulp's `x86-v4` feature, which also moves faer's own vector code (the QR
//! of the weight initialisation, NAC's solves) to 512-bit lanes and so changes the rounding of
//! `f64` runs: recorded results would no longer reproduce bit for bit. Measured here, it made
//! `f32` PPO updates only 8% faster, so it is left off.

use std::ops::Range;

use super::real::Real;

/// How [`gemm`] starts each output column before accumulating.
#[derive(Clone, Copy)]
pub(super) enum Init<'a, T> {
    /// Every column starts at this vector (`[m]`).
    Bias(&'a [T]),
    /// Columns start at their current contents (accumulate).
    Keep,
}

/// `y[:, c] = init_c + Σ_k a[:, k] * x[k, c]` with `a` `[m, kdim]`, `x` `[kdim, n]` and `y`
/// `[m, n]`, all column-major slices.
///
/// Every output element is its initial value, then `+ a_ik * x_kc` for `k` ascending: one
/// fused multiply-add per step when [`kernels_use_fma`] (x86-64-v3 CPUs and up), else a
/// multiply and an add (baseline code). Tiling and blocking only group independent outputs or
/// store and reload a partial sum, so the result does not depend on them, in particular not on
/// `n` or on the vector width; it depends on the CPU only through [`kernels_use_fma`].
pub(super) fn gemm<T: Real>(a: &[T], x: &[T], y: &mut [T], m: usize, kdim: usize, init: Init<T>) {
    let n = y.len().checked_div(m).unwrap_or(0);
    assert!(a.len() == m * kdim && x.len() == kdim * n && y.len() == m * n);
    if let Init::Bias(b) = init {
        assert_eq!(b.len(), m);
    }
    let ops = Operands { a, x, m, kdim, n };
    clear_upper_simd_state();
    #[cfg(target_arch = "x86_64")]
    {
        use faer::traits::pulp::{x86, Simd};
        // Two AVX2 registers of rows per tile: 8 f64 or 16 f32.
        let f64 = std::mem::size_of::<T>() == 8;
        if let Some(v3) = x86::V3::try_new() {
            if let (Some(a), Some(x), Some(y)) = (T::f32s(a), T::f32s(x), T::f32s_mut(y)) {
                let init = match init {
                    Init::Bias(b) => Init::Bias(T::f32s(b).expect("f32 like the rest")),
                    Init::Keep => Init::Keep,
                };
                let ops = Operands { a, x, m, kdim, n };
                return Simd::vectorize(v3, GemmF32 { v3, ops, y, init });
            }
            return if f64 {
                Simd::vectorize(v3, Gemm::<T, 8> { ops, y, init })
            } else {
                Simd::vectorize(v3, Gemm::<T, 16> { ops, y, init })
            };
        }
    }
    // Without FMA hardware, `mul_add` would be a slow libm call: multiply and add instead.
    gemm_body::<T, false, 8>(ops, y, init);
}

/// Whether [`gemm`] accumulates with fused multiply-adds: true on CPUs with AVX2 and FMA
/// (x86-64-v3). Results differ in the last bits between machines where this differs, never
/// between the batched and single-sample paths.
#[cfg(test)]
pub(crate) fn kernels_use_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    if faer::traits::pulp::x86::V3::try_new().is_some() {
        return true;
    }
    false
}

/// The inputs of one [`gemm`].
#[derive(Clone, Copy)]
pub(super) struct Operands<'a, T> {
    pub a: &'a [T],
    pub x: &'a [T],
    pub m: usize,
    pub kdim: usize,
    pub n: usize,
}

/// [`gemm`]'s arguments with `TR` rows per register tile, so that its body is inlined into (and
/// compiled for) pulp's feature-enabled function; a closure there is not inlined and stays
/// baseline code.
struct Gemm<'a, T, const TR: usize> {
    ops: Operands<'a, T>,
    y: &'a mut [T],
    init: Init<'a, T>,
}

impl<T: Real, const TR: usize> faer::traits::pulp::WithSimd for Gemm<'_, T, TR> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: faer::traits::pulp::Simd>(self, _: S) {
        gemm_body::<T, true, TR>(self.ops, self.y, self.init);
    }
}

/// [`gemm`] in `f32` on AVX2: the same operations as [`gemm_body`] (each output its initial
/// value, then one fused multiply-add per `k` ascending), in register tiles of 16 rows × 6
/// columns held in explicit 8-lane vectors: twelve independent accumulators, enough to keep both
/// FMA units busy, where LLVM's auto-vectorised 16 × 4 tiles spent most of their instructions on
/// addressing. Rows past the last full 16 take [`gemm_tile`]'s smaller tiles.
#[cfg(target_arch = "x86_64")]
struct GemmF32<'a> {
    v3: faer::traits::pulp::x86::V3,
    ops: Operands<'a, f32>,
    y: &'a mut [f32],
    init: Init<'a, f32>,
}

#[cfg(target_arch = "x86_64")]
impl faer::traits::pulp::WithSimd for GemmF32<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: faer::traits::pulp::Simd>(self, _: S) {
        let GemmF32 { v3, ops, y, init } = self;
        let Operands { m, kdim, n, .. } = ops;
        if m < 16 || kdim == 0 {
            return gemm_body::<f32, true, 16>(ops, y, init);
        }
        let mut k0 = 0;
        while k0 < kdim {
            let k1 = kdim.min(k0 + KB);
            let init = if k0 == 0 { init } else { Init::Keep };
            let mut c = 0;
            while c + 6 <= n {
                cols_f32::<6>(v3, ops, y, k0..k1, c, init);
                c += 6;
            }
            if c + 4 <= n {
                cols_f32::<4>(v3, ops, y, k0..k1, c, init);
                c += 4;
            }
            while c < n {
                cols_f32::<1>(v3, ops, y, k0..k1, c, init);
                c += 1;
            }
            k0 = k1;
        }
    }
}

/// Columns `c0..c0 + C` of [`GemmF32`] for `k` in `ks`: tiles of 16 rows, then the smaller
/// tiles of [`gemm_tile`] for the rest.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn cols_f32<const C: usize>(
    v3: faer::traits::pulp::x86::V3,
    ops: Operands<'_, f32>,
    y: &mut [f32],
    ks: Range<usize>,
    c0: usize,
    init: Init<f32>,
) {
    let m = ops.m;
    let mut i = 0;
    while i + 16 <= m {
        tile_f32::<C>(v3, ops, y, ks.clone(), i, c0, init);
        i += 16;
    }
    if i + 8 <= m {
        gemm_tile::<f32, 8, C, true>(ops, y, ks.clone(), i, c0, init);
        i += 8;
    }
    if i + 4 <= m {
        gemm_tile::<f32, 4, C, true>(ops, y, ks.clone(), i, c0, init);
        i += 4;
    }
    if i + 2 <= m {
        gemm_tile::<f32, 2, C, true>(ops, y, ks.clone(), i, c0, init);
        i += 2;
    }
    if i < m {
        gemm_tile::<f32, 1, C, true>(ops, y, ks, i, c0, init);
    }
}

/// Rows `i0..i0 + 16` of columns `c0..c0 + C`, for `k` in `ks`, in `2C` vector accumulators.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn tile_f32<const C: usize>(
    v3: faer::traits::pulp::x86::V3,
    ops: Operands<'_, f32>,
    y: &mut [f32],
    ks: Range<usize>,
    i0: usize,
    c0: usize,
    init: Init<f32>,
) {
    use faer::traits::pulp::{bytemuck, f32x8, Simd};
    let Operands { a, x, m, kdim, .. } = ops;
    let load = |v: &[f32]| -> [f32x8; 2] {
        let v: &[f32; 16] = v[..16].try_into().unwrap();
        bytemuck::cast(*v)
    };
    let mut acc: [[f32x8; 2]; C] = std::array::from_fn(|c| match init {
        Init::Bias(b) => load(&b[i0..i0 + 16]),
        Init::Keep => load(&y[(c0 + c) * m + i0..(c0 + c) * m + i0 + 16]),
    });
    let len = ks.len();
    let xs: [&[f32]; C] =
        std::array::from_fn(|c| &x[(c0 + c) * kdim + ks.start..(c0 + c) * kdim + ks.end]);
    let cols = &a[ks.start * m..ks.end * m];
    for kk in 0..len {
        let [a0, a1] = load(&cols[kk * m + i0..kk * m + i0 + 16]);
        for (acc, xs) in acc.iter_mut().zip(&xs) {
            let xv = v3.splat_f32s(xs[kk]);
            acc[0] = v3.mul_add_f32s(a0, xv, acc[0]);
            acc[1] = v3.mul_add_f32s(a1, xv, acc[1]);
        }
    }
    for (c, acc) in acc.iter().enumerate() {
        let out: [f32; 16] = bytemuck::cast(*acc);
        y[(c0 + c) * m + i0..(c0 + c) * m + i0 + 16].copy_from_slice(&out);
    }
}

/// Columns per register tile in [`gemm`] (8 f64 rows × 6 columns measured 30% slower with
/// AVX2 than × 4).
const NC: usize = 4;
/// Depth of a cache block of `k` in [`gemm`].
const KB: usize = 64;

/// [`gemm`] with (`FMA`) or without fused multiply-adds, `TR` rows per full tile.
#[inline(always)]
pub(super) fn gemm_body<T: Real, const FMA: bool, const TR: usize>(
    ops: Operands<'_, T>,
    y: &mut [T],
    init: Init<'_, T>,
) {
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
            gemm_cols::<T, NC, FMA, TR>(ops, y, k0..k1, c, init);
            c += NC;
        }
        while c < n {
            gemm_cols::<T, 1, FMA, TR>(ops, y, k0..k1, c, init);
            c += 1;
        }
        k0 = k1;
    }
}

/// Columns `c0..c0 + C` of [`gemm`], for `k` in `ks`: full tiles of `TR` (8 or 16) rows,
/// then halving tiles for the remainder. (LLVM stops vectorising a tile of more than 64
/// elements: 32 rows × 4 columns of f32 ran at a tenth of the speed of 16 × 4.)
#[inline(always)]
fn gemm_cols<T: Real, const C: usize, const FMA: bool, const TR: usize>(
    ops: Operands<'_, T>,
    y: &mut [T],
    ks: Range<usize>,
    c0: usize,
    init: Init<T>,
) {
    let m = ops.m;
    let mut i = 0;
    while i + TR <= m {
        gemm_tile::<T, TR, C, FMA>(ops, y, ks.clone(), i, c0, init);
        i += TR;
    }
    if TR > 8 && i + 8 <= m {
        gemm_tile::<T, 8, C, FMA>(ops, y, ks.clone(), i, c0, init);
        i += 8;
    }
    if i + 4 <= m {
        gemm_tile::<T, 4, C, FMA>(ops, y, ks.clone(), i, c0, init);
        i += 4;
    }
    if i + 2 <= m {
        gemm_tile::<T, 2, C, FMA>(ops, y, ks.clone(), i, c0, init);
        i += 2;
    }
    if i < m {
        gemm_tile::<T, 1, C, FMA>(ops, y, ks, i, c0, init);
    }
}

/// Rows `i0..i0 + R` of columns `c0..c0 + C`, for `k` in `ks`, accumulated in registers.
#[inline(always)]
fn gemm_tile<T: Real, const R: usize, const C: usize, const FMA: bool>(
    ops: Operands<'_, T>,
    y: &mut [T],
    ks: Range<usize>,
    i0: usize,
    c0: usize,
    init: Init<T>,
) {
    let Operands { a, x, m, kdim, .. } = ops;
    let mut acc = [[T::ZERO; R]; C];
    for (c, acc) in acc.iter_mut().enumerate() {
        match init {
            Init::Bias(b) => acc.copy_from_slice(&b[i0..i0 + R]),
            Init::Keep => acc.copy_from_slice(&y[(c0 + c) * m + i0..(c0 + c) * m + i0 + R]),
        }
    }
    let xs: [&[T]; C] =
        std::array::from_fn(|c| &x[(c0 + c) * kdim + ks.start..(c0 + c) * kdim + ks.end]);
    for (kk, k) in ks.enumerate() {
        let ak: &[T; R] = a[k * m + i0..k * m + i0 + R].try_into().unwrap();
        for (acc, xs) in acc.iter_mut().zip(&xs) {
            let xv = xs[kk];
            for (s, &w) in acc.iter_mut().zip(ak) {
                *s = if FMA { w.fma(xv, *s) } else { *s + w * xv };
            }
        }
    }
    for (c, acc) in acc.iter().enumerate() {
        y[(c0 + c) * m + i0..(c0 + c) * m + i0 + R].copy_from_slice(acc);
    }
}

/// Runs `op` compiled for x86-64-v3 (AVX2+FMA) when the CPU has it, through faer's re-export
/// of `pulp`; the kernels' results are the same either way. Starts with [`clear_upper_simd_state`], in case a faer matmul ran last.
///
/// A closure is only compiled for that level if it is small enough to be inlined into pulp's
/// feature-enabled function; larger bodies go through a
/// [`WithSimd`](faer::traits::pulp::WithSimd) type with `#[inline(always)]`.
#[inline(always)]
pub(super) fn simd<Op: faer::traits::pulp::WithSimd>(op: Op) -> Op::Output {
    clear_upper_simd_state();
    faer::traits::pulp::Arch::new().dispatch(op)
}

/// The machine's f32 fused multiply-add peak on one thread, as the network kernels can reach it
/// (AVX2 lanes where the CPU has them, as [`gemm`]): `rounds` passes over 12 independent
/// accumulators, each `acc = acc * m + c` on every lane, enough chains to cover the latency of
/// two FMA units. Returns the flops done (2 per lane per FMA) and a sum of the accumulators,
/// which the caller should consume so that the loop is not optimised away.
pub(crate) fn fma_peak_loop(rounds: usize) -> (u64, f32) {
    simd(FmaPeak { rounds })
}

struct FmaPeak {
    rounds: usize,
}

impl faer::traits::pulp::WithSimd for FmaPeak {
    type Output = (u64, f32);
    #[inline(always)]
    fn with_simd<S: faer::traits::pulp::Simd>(self, s: S) -> (u64, f32) {
        const CHAINS: usize = 12;
        let mut acc: [S::f32s; CHAINS] = std::array::from_fn(|i| s.splat_f32s(1e-3 * i as f32));
        let (m, c) = (s.splat_f32s(0.999_999), s.splat_f32s(1e-7));
        for _ in 0..self.rounds {
            for a in acc.iter_mut() {
                *a = s.mul_add_f32s(*a, m, c);
            }
        }
        let total = acc.iter().fold(s.splat_f32s(0.0), |t, &a| s.add_f32s(t, a));
        let flops = self.rounds * CHAINS * S::F32_LANES * 2;
        (flops as u64, s.reduce_sum_f32s(total))
    }
}

/// Executes `vzeroupper` when the CPU has AVX2 (a few ns).
///
/// faer's large matmuls (the `private-gemm-x86` assembly kernels, AVX-512 on this machine)
/// return with the upper halves of the vector registers dirty. Until something clears them, every legacy-SSE instruction pays a merge penalty:
/// measured here, libm's `tanh` went from 2.8 to 6.1 ns and a baseline-compiled dense layer
/// became 6× slower; new threads inherit the state. Call this after faer calls that are
/// followed by baseline-compiled Rust or C code (MuJoCo, libm); the network code already does
/// so around its own kernels and faer calls.
pub(crate) fn clear_upper_simd_state() {
    #[cfg(target_arch = "x86_64")]
    if let Some(v3) = faer::traits::pulp::x86::V3::try_new() {
        v3.avx._mm256_zeroupper();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Rng, Stream};

    /// Every kernel variant (with and without FMA, each tile height, f64 and f32) against the
    /// plain loop, bit for bit, on a product whose depth (70) crosses a cache block and whose
    /// size (37 × 9) has row and column tails; each column computed alone must equal the batch.
    fn variants_match_plain_loop<T: Real>() {
        let (m, kdim, n) = (37, 70, 9);
        let mut rng = Rng::new(4, Stream::Init, 3);
        let mut random = |len: usize| (0..len).map(|_| T::of(rng.normal())).collect::<Vec<T>>();
        let (a, x, b) = (random(m * kdim), random(kdim * n), random(m));
        type Kernel<T> = fn(Operands<'_, T>, &mut [T], Init<'_, T>);
        let kernels: [(bool, Kernel<T>); 3] = [
            (false, gemm_body::<T, false, 8>),
            (true, gemm_body::<T, true, 8>),
            (true, gemm_body::<T, true, 16>),
        ];
        for (fma, kernel) in kernels {
            let run = |x: &[T], cols: usize| {
                let mut y = vec![T::ZERO; m * cols];
                let ops = Operands {
                    a: &a,
                    x,
                    m,
                    kdim,
                    n: cols,
                };
                kernel(ops, &mut y, Init::Bias(&b));
                y
            };
            let batch = run(&x, n);
            for c in 0..n {
                let alone = run(&x[c * kdim..(c + 1) * kdim], 1);
                for i in 0..m {
                    let mut v = b[i];
                    for k in 0..kdim {
                        let (w, xv) = (a[k * m + i], x[c * kdim + k]);
                        v = if fma { w.fma(xv, v) } else { v + w * xv };
                    }
                    assert_eq!(batch[c * m + i], v, "fma {fma} [{i},{c}]");
                    assert_eq!(alone[i], v, "fma {fma} alone [{i},{c}]");
                }
            }
        }
    }

    #[test]
    fn kernel_variants_match_plain_loops_f64() {
        variants_match_plain_loop::<f64>();
    }

    #[test]
    fn kernel_variants_match_plain_loops_f32() {
        variants_match_plain_loop::<f32>();
    }

    /// The f32 AVX2 kernel behind [`gemm`] against the plain loop, bit for bit, on shapes that
    /// use every tile (16-row vector tiles of 6, 4 and 1 columns and the smaller row tiles, a
    /// depth that crosses a cache block, and `Keep`): the shapes of PPO's layers and odd ones.
    #[test]
    fn f32_vector_kernel_matches_plain_loop() {
        if !kernels_use_fma() {
            return;
        }
        let mut rng = Rng::new(5, Stream::Init, 3);
        for (m, kdim, n) in [
            (64, 17, 64),
            (64, 64, 64),
            (6, 64, 64),
            (1, 64, 9),
            (37, 70, 13),
            (16, 3, 1),
        ] {
            let mut random =
                |len: usize| (0..len).map(|_| rng.normal() as f32).collect::<Vec<f32>>();
            let (a, x, b, start) = (random(m * kdim), random(kdim * n), random(m), random(m * n));
            for keep in [false, true] {
                let mut y = start.clone();
                let init = if keep { Init::Keep } else { Init::Bias(&b) };
                gemm(&a, &x, &mut y, m, kdim, init);
                for c in 0..n {
                    for i in 0..m {
                        let mut v = if keep { start[c * m + i] } else { b[i] };
                        for k in 0..kdim {
                            v = a[k * m + i].mul_add(x[c * kdim + k], v);
                        }
                        assert_eq!(
                            y[c * m + i].to_bits(),
                            v.to_bits(),
                            "{m}x{kdim}x{n} [{i},{c}]"
                        );
                    }
                }
            }
        }
    }
}
