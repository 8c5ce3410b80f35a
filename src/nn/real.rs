//! The two floating-point types the network kernels run in, and the [`Precision`] that picks
//! one.
//!
//! Parameters, gradients, optimiser state and checkpoints are always `f64`. With
//! [`Precision::F32`] an [`Mlp`](super::Mlp) converts its weights and inputs to `f32` at the
//! start of a pass, computes in `f32` (twice the SIMD width, and a cheaper `tanh`), and hands
//! `f64` back. That is what PyTorch, and so Stable-Baselines3 and CleanRL, train in.
//! [`Precision::F64`] computes in `f64` throughout; the gradient checks and the natural-gradient
//! solvers use it.

use std::fmt::Debug;
use std::ops::{Add, AddAssign, Mul, MulAssign, Sub};

use faer::traits::{ComplexField, Conjugate, RealField};

/// The floating-point type of one network's forward and backward passes. In a config:
/// `precision = "f32" | "f64"`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum Precision {
    /// Weights, activations and gradients in `f32`; results returned as `f64`.
    F32,
    /// `f64` throughout.
    #[default]
    F64,
}

/// What the kernels need of `f32` and `f64`.
pub(crate) trait Real:
    RealField
    + ComplexField
    + Conjugate<Canonical = Self>
    + Copy
    + Debug
    + Default
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + AddAssign
    + MulAssign
    + Send
    + Sync
    + 'static
{
    const ZERO: Self;
    const ONE: Self;
    /// `self * a + b`, rounded once.
    fn fma(self, a: Self, b: Self) -> Self;
    /// `f64` to `Self`, rounded to nearest.
    fn of(x: f64) -> Self;
    /// `Self` to `f64` (exact).
    fn wide(self) -> f64;
    /// [`tanh`] or [`tanh_f32`].
    fn tanh(self) -> Self;
    /// The slice as `f32`s, if `Self` is `f32` (for the `f32` vector kernels).
    fn f32s(s: &[Self]) -> Option<&[f32]>;
    /// The slice as `f32`s, if `Self` is `f32`.
    fn f32s_mut(s: &mut [Self]) -> Option<&mut [f32]>;
}

impl Real for f64 {
    const ZERO: f64 = 0.0;
    const ONE: f64 = 1.0;
    #[inline(always)]
    fn fma(self, a: f64, b: f64) -> f64 {
        self.mul_add(a, b)
    }
    #[inline(always)]
    fn of(x: f64) -> f64 {
        x
    }
    #[inline(always)]
    fn wide(self) -> f64 {
        self
    }
    #[inline(always)]
    fn tanh(self) -> f64 {
        tanh(self)
    }
    #[inline(always)]
    fn f32s(_: &[f64]) -> Option<&[f32]> {
        None
    }
    #[inline(always)]
    fn f32s_mut(_: &mut [f64]) -> Option<&mut [f32]> {
        None
    }
}

impl Real for f32 {
    const ZERO: f32 = 0.0;
    const ONE: f32 = 1.0;
    #[inline(always)]
    fn fma(self, a: f32, b: f32) -> f32 {
        self.mul_add(a, b)
    }
    #[inline(always)]
    fn of(x: f64) -> f32 {
        x as f32
    }
    #[inline(always)]
    fn wide(self) -> f64 {
        self as f64
    }
    #[inline(always)]
    fn tanh(self) -> f32 {
        tanh_f32(self)
    }
    #[inline(always)]
    fn f32s(s: &[f32]) -> Option<&[f32]> {
        Some(s)
    }
    #[inline(always)]
    fn f32s_mut(s: &mut [f32]) -> Option<&mut [f32]> {
        Some(s)
    }
}

/// `tanh(x)` to within 3 ulp of libm's, from `+ − × ÷` only, so that it gives the same bits on
/// every machine and libm version, and vectorises (libm's `tanh` costs about 15 ns a call and
/// dominated the forward pass).
///
/// `tanh|x| = e / (e + 2)` with `e = expm1(2|x|) ≥ 0` (no cancellation), the sign copied back;
/// `|x|` is clamped at 22, where the ratio already rounds to 1.
#[inline(always)]
pub(crate) fn tanh(x: f64) -> f64 {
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

/// The `f32` version of [`tanh`]: the same method, `|x|` clamped at 9.5 (where `tanh` rounds to
/// 1 in `f32`) and `expm1(r)` to degree 8 (truncation below 1e-9 relative); within 2 ulp of the
/// correctly rounded value.
#[inline(always)]
pub(crate) fn tanh_f32(x: f32) -> f32 {
    let a = x.abs();
    let a = if a > 9.5 { 9.5 } else { a };
    let e = expm1_nonneg_f32(2.0 * a);
    (e / (e + 2.0)).copysign(x)
}

/// [`expm1_nonneg`] in `f32` for `0 ≤ t ≤ 19`.
#[inline(always)]
fn expm1_nonneg_f32(t: f32) -> f32 {
    // fdlibm's expm1f split: ln2_hi has its low 7 bits zero, so k * LN2_HI is exact for k < 128.
    const LN2_HI: f32 = f32::from_bits(0x3f31_7180);
    const LN2_LO: f32 = f32::from_bits(0x3717_f7d1);
    const INV_LN2: f32 = std::f32::consts::LOG2_E;
    let k = (t * INV_LN2 + 0.5).floor();
    let r = (t - k * LN2_HI) - k * LN2_LO;
    // 1/n! for n = 2..=8.
    const C: [f32; 7] = [
        1.0 / 2.0,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5040.0,
        1.0 / 40320.0,
    ];
    let mut q = C[6];
    for &c in C[..6].iter().rev() {
        q = c + r * q;
    }
    let p = r + r * r * q;
    // 2^k from the bits of 2^23 + 127 + k (k ≤ 28 here), shifted into the exponent field.
    let scale = f32::from_bits((k + 8_388_735.0).to_bits() << 23);
    scale * p + (scale - 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Rng, Stream};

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
        assert!(tanh(f64::NAN).is_nan());
        println!("tanh: worst {worst} ulp from libm");
    }

    /// The f32 tanh against libm's f64 tanh rounded to f32 (the correctly rounded f32 value but
    /// for double rounding, which is rarer than once in 2^29): at most 2 ulp apart over a sweep
    /// of [-12, 12], tiny arguments and special values; odd.
    #[test]
    fn tanh_f32_is_within_2_ulp() {
        let ulps = |a: f32, b: f32| (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs();
        let mut worst = 0;
        let mut rng = Rng::new(2, Stream::Init, 7);
        let sweep = (0..240_001).map(|i| -12.0 + 1e-4 * i as f32);
        let tiny = (0..2000).map(|_| (rng.normal() * 10f64.powi(-(rng.below(38) as i32))) as f32);
        for x in sweep.chain(tiny) {
            let (ours, exact) = (tanh_f32(x), (x as f64).tanh() as f32);
            worst = worst.max(ulps(ours, exact));
            assert_eq!(tanh_f32(-x).to_bits(), (-ours).to_bits(), "odd at {x}");
        }
        assert!(worst <= 2, "worst {worst} ulp");
        assert_eq!(tanh_f32(0.0).to_bits(), 0f32.to_bits());
        assert_eq!(tanh_f32(-0.0).to_bits(), (-0f32).to_bits());
        assert_eq!(
            (tanh_f32(f32::INFINITY), tanh_f32(f32::NEG_INFINITY)),
            (1.0, -1.0)
        );
        assert!(tanh_f32(f32::NAN).is_nan());
        println!("tanh_f32: worst {worst} ulp");
    }
}
