//! Helpers the unit tests share: comparisons with a stated tolerance, random matrices, and the
//! built-in walker model.

use faer::Mat;

use crate::mujoco::Model;
use crate::rng::Rng;

/// `max_i |a_i − b_i|` over equal-length slices.
pub(crate) fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// `max_i |a_i − b_i| / max_i |b_i|`: the error relative to `b`'s scale.
pub(crate) fn max_rel_diff(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    max_abs_diff(a, b) / scale
}

/// An `r × c` matrix of standard normal draws.
pub(crate) fn random_mat(rng: &mut Rng, r: usize, c: usize) -> Mat<f64> {
    Mat::from_fn(r, c, |_, _| rng.normal())
}

/// The walker model built into the binary.
pub(crate) fn builtin_model() -> Model {
    crate::env::load_model(&crate::env::EnvSpec::default()).expect("the built-in model loads")
}
