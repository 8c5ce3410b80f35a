//! Diagonal Gaussian policy head with a state-independent log standard deviation.
//!
//! The policy network outputs the mean `[A, B]` (one column per sample); `log_std` is a
//! separate segment of `A` parameters (initialised to 0) shared by all states. Every batched
//! function treats column `j` exactly as the single-sample function would, so per-sample values
//! computed during rollouts and recomputed in the learner agree bit for bit.

use faer::{MatMut, MatRef};

use crate::rng::Rng;

/// `½ ln(2π)`.
const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

/// `log N(action; mean, diag(exp(log_std))²)` for one sample (all slices `[A]`).
pub(crate) fn log_prob_one(mean: &[f64], log_std: &[f64], action: &[f64]) -> f64 {
    assert!(mean.len() == log_std.len() && action.len() == log_std.len());
    let mut s = 0.0;
    for ((&m, &ls), &a) in mean.iter().zip(log_std).zip(action) {
        let z = (a - m) * (-ls).exp();
        s += -0.5 * z * z - ls - HALF_LN_2PI;
    }
    s
}

fn column(m: MatRef<'_, f64>, j: usize, buf: &mut [f64]) {
    for (i, b) in buf.iter_mut().enumerate() {
        *b = m[(i, j)];
    }
}

fn check_shapes(mean: MatRef<'_, f64>, log_std: &[f64], actions: MatRef<'_, f64>) {
    assert_eq!(
        mean.nrows(),
        log_std.len(),
        "gaussian: mean rows vs log_std"
    );
    assert_eq!(actions.nrows(), mean.nrows(), "gaussian: actions rows");
    assert_eq!(actions.ncols(), mean.ncols(), "gaussian: actions columns");
}

/// Per-sample log-probabilities `[B]` of `actions` `[A, B]` under `mean` `[A, B]` and `log_std`
/// `[A]`; element `j` equals [`log_prob_one`] on column `j`.
#[cfg(test)]
pub(crate) fn log_prob(
    mean: MatRef<'_, f64>,
    log_std: &[f64],
    actions: MatRef<'_, f64>,
) -> Vec<f64> {
    let mut out = vec![0.0; mean.ncols()];
    log_prob_into(mean, log_std, actions, &mut out);
    out
}

/// [`log_prob`] into a caller's buffer `out` `[B]`.
pub(crate) fn log_prob_into(
    mean: MatRef<'_, f64>,
    log_std: &[f64],
    actions: MatRef<'_, f64>,
    out: &mut [f64],
) {
    check_shapes(mean, log_std, actions);
    assert_eq!(out.len(), mean.ncols(), "gaussian::log_prob: out length");
    let n = log_std.len();
    let (mut m, mut a) = (vec![0.0; n], vec![0.0; n]);
    for (j, o) in out.iter_mut().enumerate() {
        column(mean, j, &mut m);
        column(actions, j, &mut a);
        *o = log_prob_one(&m, log_std, &a);
    }
}

/// Chains per-sample upstream weights `d_logp[j] = dL/dlogp_j` `[B]` through [`log_prob`]:
/// ADDS `dL/dmean` into `d_mean` `[A, B]` and `dL/dlog_std` into `d_log_std` `[A]`, using
/// `dlogp/dmean = (a - μ)/σ²` and `dlogp/dlog_std = ((a - μ)/σ)² - 1`.
pub(crate) fn log_prob_grad(
    mean: MatRef<'_, f64>,
    log_std: &[f64],
    actions: MatRef<'_, f64>,
    d_logp: &[f64],
    mut d_mean: MatMut<'_, f64>,
    d_log_std: &mut [f64],
) {
    check_shapes(mean, log_std, actions);
    assert_eq!(
        d_logp.len(),
        mean.ncols(),
        "gaussian::log_prob_grad: d_logp length"
    );
    assert_eq!(
        d_mean.nrows(),
        mean.nrows(),
        "gaussian::log_prob_grad: d_mean rows"
    );
    assert_eq!(
        d_mean.ncols(),
        mean.ncols(),
        "gaussian::log_prob_grad: d_mean columns"
    );
    assert_eq!(
        d_log_std.len(),
        log_std.len(),
        "gaussian::log_prob_grad: d_log_std"
    );
    let inv_std: Vec<f64> = log_std.iter().map(|ls| (-ls).exp()).collect();
    for (j, &w) in d_logp.iter().enumerate() {
        for (i, &is) in inv_std.iter().enumerate() {
            let z = (actions[(i, j)] - mean[(i, j)]) * is;
            d_mean[(i, j)] += w * z * is;
            d_log_std[i] += w * (z * z - 1.0);
        }
    }
}

/// Entropy of the Gaussian (the same for every state): `Σ_i (log_std_i + ½ ln(2πe))`.
pub(crate) fn entropy(log_std: &[f64]) -> f64 {
    log_std.iter().map(|ls| ls + HALF_LN_2PI + 0.5).sum()
}

/// ADDS `d_entropy * d(entropy)/d(log_std)` (which is `d_entropy` for every element) into
/// `d_log_std` `[A]`.
pub(crate) fn entropy_grad(log_std: &[f64], d_entropy: f64, d_log_std: &mut [f64]) {
    assert_eq!(
        d_log_std.len(),
        log_std.len(),
        "gaussian::entropy_grad: length"
    );
    d_log_std.iter_mut().for_each(|g| *g += d_entropy);
}

/// Exact `KL(N(μ, σ²) ‖ N(μ', σ'²))` for one sample:
/// `Σ_i ln(σ'_i/σ_i) + (σ_i² + (μ_i − μ'_i)²) / (2σ'_i²) − ½`.
pub(crate) fn kl_one(
    mean_old: &[f64],
    log_std_old: &[f64],
    mean_new: &[f64],
    log_std_new: &[f64],
) -> f64 {
    let n = log_std_old.len();
    assert!(mean_old.len() == n && mean_new.len() == n && log_std_new.len() == n);
    let mut s = 0.0;
    for i in 0..n {
        let (lo, ln) = (log_std_old[i], log_std_new[i]);
        let d = mean_old[i] - mean_new[i];
        // σ²/σ'² − 1 via expm1, so that small divergences keep their relative accuracy and
        // identical parameters give exactly 0.
        let x = 2.0 * (lo - ln);
        s += 0.5 * (x.exp_m1() - x) + 0.5 * d * d * (-2.0 * ln).exp();
    }
    s
}

/// Per-sample [`kl_one`] `[B]` from the old policy (`mean_old` `[A, B]`, `log_std_old` `[A]`) to
/// the new one.
#[cfg(test)]
pub(crate) fn kl(
    mean_old: MatRef<'_, f64>,
    log_std_old: &[f64],
    mean_new: MatRef<'_, f64>,
    log_std_new: &[f64],
) -> Vec<f64> {
    check_shapes(mean_old, log_std_old, mean_new);
    assert_eq!(
        log_std_new.len(),
        log_std_old.len(),
        "gaussian::kl: log_std lengths"
    );
    let n = log_std_old.len();
    let (mut mo, mut mn) = (vec![0.0; n], vec![0.0; n]);
    (0..mean_old.ncols())
        .map(|j| {
            column(mean_old, j, &mut mo);
            column(mean_new, j, &mut mn);
            kl_one(&mo, log_std_old, &mn, log_std_new)
        })
        .collect()
}

/// Draws one unclipped action `out = mean + exp(log_std) ⊙ z`, `z ~ N(0, I)` drawn from `rng` in
/// order of the action index (all slices `[A]`).
pub(crate) fn sample(mean: &[f64], log_std: &[f64], rng: &mut Rng, out: &mut [f64]) {
    assert!(mean.len() == log_std.len() && out.len() == log_std.len());
    for ((o, &m), &ls) in out.iter_mut().zip(mean).zip(log_std) {
        *o = m + ls.exp() * rng.normal();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;
    use faer::Mat;

    fn randn(rng: &mut Rng, rows: usize, cols: usize, scale: f64) -> Mat<f64> {
        Mat::from_fn(rows, cols, |_, _| scale * rng.normal())
    }

    /// μ = 1, σ = 2, a = 2: log p = −½(½)² − ln 2 − ½ ln 2π = −1.737085713764618; tol 1e-15.
    #[test]
    fn log_prob_one_dimensional_closed_form() {
        let lp = log_prob_one(&[1.0], &[2f64.ln()], &[2.0]);
        let want = -0.125 - 2f64.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln();
        assert!((lp - want).abs() < 1e-15 && (lp + 1.737085713764618).abs() < 1e-14);
    }

    /// Central differences (h = 1e-6) of L = Σ_j w_j logp_j w.r.t. mean and log_std;
    /// tolerance |fd − an| / max(|fd|, |an|, 1e-2) < 1e-6.
    #[test]
    fn log_prob_grad_matches_finite_differences() {
        let mut rng = Rng::new(1, Stream::Init, 0);
        let (a, b) = (3, 5);
        let mean = randn(&mut rng, a, b, 1.0);
        let actions = randn(&mut rng, a, b, 1.5);
        let log_std: Vec<f64> = (0..a).map(|_| 0.3 * rng.normal()).collect();
        let w: Vec<f64> = (0..b).map(|_| rng.normal()).collect();
        let loss = |m: &Mat<f64>, ls: &[f64]| -> f64 {
            let lp = log_prob(m.as_ref(), ls, actions.as_ref());
            lp.iter().zip(&w).map(|(l, w)| l * w).sum()
        };
        let mut d_mean = Mat::<f64>::zeros(a, b);
        let mut d_ls = vec![0.0; a];
        log_prob_grad(
            mean.as_ref(),
            &log_std,
            actions.as_ref(),
            &w,
            d_mean.as_mut(),
            &mut d_ls,
        );
        let h = 1e-6;
        let rel = |fd: f64, an: f64| (fd - an).abs() / fd.abs().max(an.abs()).max(1e-2);
        for j in 0..b {
            for i in 0..a {
                let (mut p, mut m) = (mean.clone(), mean.clone());
                p[(i, j)] += h;
                m[(i, j)] -= h;
                let fd = (loss(&p, &log_std) - loss(&m, &log_std)) / (2.0 * h);
                assert!(rel(fd, d_mean[(i, j)]) < 1e-6, "mean[{i},{j}]");
            }
        }
        for i in 0..a {
            let (mut p, mut m) = (log_std.clone(), log_std.clone());
            p[i] += h;
            m[i] -= h;
            let fd = (loss(&mean, &p) - loss(&mean, &m)) / (2.0 * h);
            assert!(rel(fd, d_ls[i]) < 1e-6, "log_std[{i}]");
        }
    }

    /// Entropy of N(0, e^{2s}) in 1-D is s + ½ ln(2πe); gradient by central differences
    /// (h = 1e-6, tolerance 1e-8 absolute: entropy is linear, only rounding remains).
    #[test]
    fn entropy_value_and_gradient() {
        let ls = [0.2, -0.5];
        let want = 0.2 - 0.5 + (2.0 * std::f64::consts::PI * std::f64::consts::E).ln();
        assert!((entropy(&ls) - want).abs() < 1e-14);
        let mut g = vec![0.0; 2];
        entropy_grad(&ls, 0.7, &mut g);
        let h = 1e-6;
        for i in 0..2 {
            let (mut p, mut m) = (ls, ls);
            p[i] += h;
            m[i] -= h;
            let fd = 0.7 * (entropy(&p) - entropy(&m)) / (2.0 * h);
            assert!((fd - g[i]).abs() < 1e-8);
        }
    }

    /// KL is exactly 0 at identical parameters; matches the 1-D closed form
    /// ln(σ'/σ) + (σ² + Δμ²)/(2σ'²) − ½ with σ = 1, σ' = 2, Δμ = 1: ln 2 + 2/8 − ½ (tol 1e-15);
    /// and for a small step Δ = 1e-4·(dμ, ds), KL ≈ ½ Σ(dμ²/σ² + 2 ds²) to relative 1e-3
    /// (the third-order remainder is O(|Δ|) relative).
    #[test]
    fn kl_zero_closed_form_and_fisher() {
        let mut rng = Rng::new(2, Stream::Init, 0);
        let (a, b) = (4, 6);
        let mean = randn(&mut rng, a, b, 1.0);
        let ls: Vec<f64> = (0..a).map(|_| 0.5 * rng.normal()).collect();
        assert!(kl(mean.as_ref(), &ls, mean.as_ref(), &ls)
            .iter()
            .all(|&k| k == 0.0));
        let k = kl_one(&[0.0], &[0.0], &[1.0], &[2f64.ln()]);
        assert!((k - (2f64.ln() + 0.25 - 0.5)).abs() < 1e-15);

        let eps = 1e-4;
        let dmean = randn(&mut rng, a, b, eps);
        let dls: Vec<f64> = (0..a).map(|_| eps * rng.normal()).collect();
        let mean_new = Mat::from_fn(a, b, |i, j| mean[(i, j)] + dmean[(i, j)]);
        let ls_new: Vec<f64> = ls.iter().zip(&dls).map(|(l, d)| l + d).collect();
        let kls = kl(mean.as_ref(), &ls, mean_new.as_ref(), &ls_new);
        for (j, &k) in kls.iter().enumerate() {
            let quad: f64 = (0..a)
                .map(|i| dmean[(i, j)].powi(2) * (-2.0 * ls[i]).exp() + 2.0 * dls[i] * dls[i])
                .sum::<f64>()
                * 0.5;
            assert!(
                (k - quad).abs() < 1e-3 * quad,
                "sample {j}: kl {k} vs {quad}"
            );
        }
    }

    /// Batched log_prob equals log_prob_one per column bit for bit; sampling is reproducible
    /// from the same stream and has the right scale (mean of z² over 20000 draws within 5%).
    #[test]
    fn batched_matches_single_and_sampling() {
        let mut rng = Rng::new(3, Stream::Env, 0);
        let (a, b) = (6, 9);
        let mean = randn(&mut rng, a, b, 1.0);
        let actions = randn(&mut rng, a, b, 1.0);
        let ls: Vec<f64> = (0..a).map(|_| 0.5 * rng.normal()).collect();
        let lp = log_prob(mean.as_ref(), &ls, actions.as_ref());
        for (j, &l) in lp.iter().enumerate() {
            let m: Vec<f64> = (0..a).map(|i| mean[(i, j)]).collect();
            let x: Vec<f64> = (0..a).map(|i| actions[(i, j)]).collect();
            assert_eq!(l.to_bits(), log_prob_one(&m, &ls, &x).to_bits());
        }
        let (mut x1, mut x2) = (vec![0.0; a], vec![0.0; a]);
        let m = vec![0.5; a];
        sample(&m, &ls, &mut Rng::new(9, Stream::Env, 4), &mut x1);
        sample(&m, &ls, &mut Rng::new(9, Stream::Env, 4), &mut x2);
        assert_eq!(x1, x2);
        let mut r = Rng::new(9, Stream::Env, 5);
        let n = 20_000;
        let mut z2 = vec![0.0; a];
        for _ in 0..n {
            sample(&m, &ls, &mut r, &mut x1);
            for i in 0..a {
                z2[i] += ((x1[i] - 0.5) * (-ls[i]).exp()).powi(2) / n as f64;
            }
        }
        assert!(z2.iter().all(|v| (v - 1.0).abs() < 0.05), "{z2:?}");
    }
}
