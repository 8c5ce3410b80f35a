//! NAC-CG (`docs/nac.md` §5): the compatible least-squares problem solved matrix-free.
//!
//! The natural gradient is the compatible critic weight vector `w` that minimises
//! `Σ_t (ψ_tᵀ w − Â_t)² + ρ‖w‖²`, i.e. the solution of `(F + ρI) w = ĝ` (§2; Kakade 2001, Thm. 1;
//! Peters & Schaal 2008). [`conjugate_gradient`] solves it with Fisher-vector products supplied
//! by the caller (the MLP's JVP/VJP pair, §5.2), following §5.3 line by line: `x₀ = 0`, damping
//! added as `ρp`, and a stopping test relative to `ĝᵀĝ`, so that `w` stays exactly linear in `ĝ`
//! (reward-scale invariance, §8 T11).
//!
//! The dense helpers below ([`compatible_gradient`], [`sampled_fisher_product`],
//! [`solve_normal_equations`], [`solve_least_squares`]) take the scores as an explicit `N × n`
//! matrix. They serve the linear policy and act as the reference solvers CG is tested against
//! (§8 T10).

#[cfg(test)]
use faer::linalg::matmul::matmul;
#[cfg(test)]
use faer::{Accum, Mat, MatMut, MatRef, Par};

use super::dot;
#[cfg(test)]
use super::{check_len, lstsq_qr, solve_spd, NacError};

/// Outcome of [`conjugate_gradient`].
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct CgResult {
    /// The approximate solution `x ≈ (F + ρI)⁻¹ ĝ`, length `n`.
    pub x: Vec<f64>,
    /// Number of Fisher-vector products evaluated (completed CG iterations).
    pub iterations: usize,
    /// Final relative squared residual `rᵀr / ĝᵀĝ` of the CG recursion (the quantity compared with
    /// `tol`). `0` when `ĝ = 0`.
    pub residual: f64,
}

/// Conjugate gradient on `(F + ρI) x = g` from `x₀ = 0` (§5.3).
///
/// - `fvp(v, out)` must **overwrite** `out` (length `n`) with `F v` for `v` of length `n`; it is
///   called once per iteration. `F` must be symmetric positive semi-definite.
/// - `g`: right-hand side `ĝ`, length `n`.
/// - `damping`: `ρ ≥ 0`, added as `ρ p` to every product (default 1e-3 absolute in §5.3).
/// - `iters`: maximum number of iterations `k_max` (default 10).
/// - `tol`: stop as soon as `rᵀr < tol · ĝᵀĝ` (default 1e-10). Relative, so scaling `g` by any
///   `c > 0` scales `x` by `c` (exactly, when `c` is a power of two).
///
/// If `ĝ = 0` the result is `x = 0` after zero iterations. If the curvature `pᵀ(F + ρI)p` is not
/// positive and finite (a broken FVP, or `F` singular with `ρ = 0` and `g` outside its range)
/// the iteration stops and returns the current iterate; `residual` then shows how far it is from
/// converged.
pub(crate) fn conjugate_gradient(
    mut fvp: impl FnMut(&[f64], &mut [f64]),
    g: &[f64],
    damping: f64,
    iters: usize,
    tol: f64,
) -> CgResult {
    let n = g.len();
    let mut x = vec![0.0; n];
    let gg = dot(g, g);
    if gg == 0.0 {
        return CgResult {
            x,
            iterations: 0,
            residual: 0.0,
        };
    }
    let mut r = g.to_vec();
    let mut p = r.clone();
    let mut ap = vec![0.0; n];
    let mut rr = gg;
    let mut iterations = 0;
    for _ in 0..iters {
        fvp(&p, &mut ap);
        for (api, pi) in ap.iter_mut().zip(&p) {
            *api += damping * pi;
        }
        let pap = dot(&p, &ap);
        if !(pap > 0.0 && pap.is_finite()) {
            break;
        }
        let a = rr / pap;
        for i in 0..n {
            x[i] += a * p[i];
            r[i] -= a * ap[i];
        }
        iterations += 1;
        let rr_new = dot(&r, &r);
        if rr_new < tol * gg {
            rr = rr_new;
            break;
        }
        let beta = rr_new / rr;
        for (pi, ri) in p.iter_mut().zip(&r) {
            *pi = ri + beta * *pi;
        }
        rr = rr_new;
    }
    CgResult {
        x,
        iterations,
        residual: rr / gg,
    }
}

/// The vanilla gradient estimate `ĝ = (1/N) Ψᵀ Â` (§5.1 step 3).
///
/// `psi`: scores `N × n` (row `t` = `ψ_tᵀ`); `adv`: advantages, length `N`. Returns length `n`.
#[cfg(test)]
pub(crate) fn compatible_gradient(psi: MatRef<'_, f64>, adv: &[f64]) -> Result<Vec<f64>, NacError> {
    let (big_n, n) = (psi.nrows(), psi.ncols());
    check_len("advantages", big_n, adv.len())?;
    if big_n == 0 {
        return Err(NacError::NoData {
            what: "compatible gradient",
        });
    }
    let mut g = vec![0.0; n];
    matmul(
        MatMut::from_column_major_slice_mut(&mut g, n, 1),
        Accum::Replace,
        psi.transpose(),
        MatRef::from_column_major_slice(adv, big_n, 1),
        1.0 / big_n as f64,
        Par::Seq,
    );
    Ok(g)
}

/// The sampled Fisher-vector product `out = F̂ v = (1/N) Ψᵀ (Ψ v)` (§2, §5.2 "sampled").
///
/// `psi`: `N × n` with `N > 0`; `v` and `out`: length `n`. Panics on mismatched lengths (it is
/// meant to be wrapped in the closure handed to [`conjugate_gradient`]).
#[cfg(test)]
pub(crate) fn sampled_fisher_product(psi: MatRef<'_, f64>, v: &[f64], out: &mut [f64]) {
    let (big_n, n) = (psi.nrows(), psi.ncols());
    assert_eq!(v.len(), n, "sampled_fisher_product: v has the wrong length");
    assert_eq!(
        out.len(),
        n,
        "sampled_fisher_product: out has the wrong length"
    );
    let mut psi_v = vec![0.0; big_n];
    matmul(
        MatMut::from_column_major_slice_mut(&mut psi_v, big_n, 1),
        Accum::Replace,
        psi,
        MatRef::from_column_major_slice(v, n, 1),
        1.0,
        Par::Seq,
    );
    matmul(
        MatMut::from_column_major_slice_mut(out, n, 1),
        Accum::Replace,
        psi.transpose(),
        MatRef::from_column_major_slice(&psi_v, big_n, 1),
        1.0 / big_n as f64,
        Par::Seq,
    );
}

/// The sampled Fisher `F̂ = (1/N) ΨᵀΨ` as a dense `n × n` matrix (`psi`: `N × n`, `N > 0`).
#[cfg(test)]
pub(crate) fn sampled_fisher(psi: MatRef<'_, f64>) -> Mat<f64> {
    let (big_n, n) = (psi.nrows(), psi.ncols());
    let mut f = Mat::zeros(n, n);
    matmul(
        f.as_mut(),
        Accum::Replace,
        psi.transpose(),
        psi,
        1.0 / big_n.max(1) as f64,
        Par::Seq,
    );
    f
}

/// Dense compatible solve `(F̂ + ρI) w = ĝ` with `F̂ = ΨᵀΨ/N`, `ĝ = ΨᵀÂ/N`, by faer Cholesky
/// (§5.4 option (a')). `psi`: `N × n`; `adv`: length `N`; `damping`: `ρ ≥ 0`. Returns `w`
/// (length `n`), or [`NacError::Singular`] if `F̂ + ρI` is not numerically positive definite.
#[cfg(test)]
pub(crate) fn solve_normal_equations(
    psi: MatRef<'_, f64>,
    adv: &[f64],
    damping: f64,
) -> Result<Vec<f64>, NacError> {
    let g = compatible_gradient(psi, adv)?;
    let mut f = sampled_fisher(psi);
    for i in 0..f.nrows() {
        f[(i, i)] += damping;
    }
    solve_spd(f.as_ref(), &g, "compatible normal equations F̂ + ρI")
}

/// Undamped compatible least squares `w = argmin ‖Ψ w − Â‖²` by faer QR (§2: `w = (ΨᵀΨ)⁻¹ΨᵀÂ`).
/// `psi`: `N × n` with `N ≥ n` and full column rank; `adv`: length `N`. Returns `w` (length `n`).
#[cfg(test)]
pub(crate) fn solve_least_squares(psi: MatRef<'_, f64>, adv: &[f64]) -> Result<Vec<f64>, NacError> {
    lstsq_qr(psi, adv, "compatible least squares Ψ")
}

#[cfg(test)]
mod tests {
    use super::super::lqr::ScalarLqr;
    use super::super::lstdq::{td_errors, StepEnd};
    use super::*;
    use crate::rng::{Rng, Stream};

    use crate::test_util::max_rel_diff;

    /// A fixed synthetic batch: `N × n` scores with unequal column scales, advantages.
    fn batch(big_n: usize, n: usize, seed: u64) -> (Mat<f64>, Vec<f64>) {
        let mut rng = Rng::new(seed, Stream::Env, 0);
        let psi = Mat::from_fn(big_n, n, |_, j| (1.0 + j as f64) * rng.normal());
        let adv = (0..big_n).map(|_| rng.normal()).collect();
        (psi, adv)
    }

    /// T10: dense Cholesky normal equations, QR least squares and CG with the sampled FVP agree
    /// (1e-9 relative), undamped and damped (ρ = 0.01; QR on the augmented `[Ψ/√N; √ρ I]`).
    #[test]
    fn t10_cholesky_qr_and_cg_agree() {
        let (big_n, n) = (200, 6);
        let (psi, adv) = batch(big_n, n, 100);
        let g = compatible_gradient(psi.as_ref(), &adv).unwrap();
        let chol = solve_normal_equations(psi.as_ref(), &adv, 0.0).unwrap();
        let qr = solve_least_squares(psi.as_ref(), &adv).unwrap();
        let cg = conjugate_gradient(
            |v, out| sampled_fisher_product(psi.as_ref(), v, out),
            &g,
            0.0,
            50,
            1e-28,
        );
        assert!(max_rel_diff(&chol, &qr) < 1e-9, "{chol:?} vs {qr:?}");
        assert!(max_rel_diff(&cg.x, &qr) < 1e-9, "{:?} vs {qr:?}", cg.x);
        assert!(
            cg.iterations <= n + 2,
            "CG took {} iterations for n = {n}",
            cg.iterations
        );

        let rho = 0.01;
        let chol = solve_normal_equations(psi.as_ref(), &adv, rho).unwrap();
        let cg = conjugate_gradient(
            |v, out| sampled_fisher_product(psi.as_ref(), v, out),
            &g,
            rho,
            50,
            1e-28,
        );
        let scale = 1.0 / (big_n as f64).sqrt();
        let aug = Mat::from_fn(big_n + n, n, |i, j| {
            if i < big_n {
                scale * psi[(i, j)]
            } else if i - big_n == j {
                rho.sqrt()
            } else {
                0.0
            }
        });
        let y: Vec<f64> = (0..big_n + n)
            .map(|i| if i < big_n { scale * adv[i] } else { 0.0 })
            .collect();
        let qr = super::super::lstsq_qr(aug.as_ref(), &y, "test").unwrap();
        assert!(max_rel_diff(&chol, &qr) < 1e-9);
        assert!(max_rel_diff(&cg.x, &qr) < 1e-9);
    }

    /// CG is exactly linear in ĝ (x₀ = 0, relative stopping test): ×8 gives bit-identical
    /// `x/8`, ×3.7 agrees to 1e-13; the iteration count does not change.
    #[test]
    fn cg_is_linear_in_the_right_hand_side() {
        let (psi, adv) = batch(100, 5, 101);
        let g = compatible_gradient(psi.as_ref(), &adv).unwrap();
        let fvp = |v: &[f64], out: &mut [f64]| sampled_fisher_product(psi.as_ref(), v, out);
        let base = conjugate_gradient(fvp, &g, 1e-3, 3, 1e-10);
        for c in [8.0, 3.7] {
            let gc: Vec<f64> = g.iter().map(|x| c * x).collect();
            let scaled = conjugate_gradient(fvp, &gc, 1e-3, 3, 1e-10);
            assert_eq!(scaled.iterations, base.iterations);
            let back: Vec<f64> = scaled.x.iter().map(|x| x / c).collect();
            if c == 8.0 {
                assert_eq!(back, base.x);
            } else {
                assert!(max_rel_diff(&back, &base.x) < 1e-13);
            }
        }
        assert_eq!(base.iterations, 3, "the iteration cap is respected");
        assert!(base.residual > 0.0);
    }

    /// Edge cases: ĝ = 0 needs no product; a zero FVP with ρ = 0 stops before dividing by 0.
    #[test]
    fn cg_edge_cases() {
        let mut calls = 0;
        let r = conjugate_gradient(|_, _| calls += 1, &[0.0, 0.0], 0.0, 10, 1e-10);
        assert_eq!(
            (r.x, r.iterations, r.residual, calls),
            (vec![0.0, 0.0], 0, 0.0, 0)
        );
        let r = conjugate_gradient(|_, out| out.fill(0.0), &[1.0, 2.0], 0.0, 10, 1e-10);
        assert_eq!((r.x, r.iterations, r.residual), (vec![0.0, 0.0], 0, 1.0));
        // Damping alone: (0 + ρI) x = g in one step.
        let r = conjugate_gradient(|_, out| out.fill(0.0), &[1.0, 2.0], 0.5, 10, 1e-10);
        assert_eq!((r.x, r.iterations), (vec![2.0, 4.0], 1));
    }

    /// LQR batch for T8: `episodes × horizon` steps from x₀ ~ N(0, 1) on the T5 system at
    /// k = −0.5, σ = 0.5; returns scores (`N × 2`), states, and GAE(λ) advantages of the true V.
    fn lqr_batch(
        episodes: usize,
        horizon: usize,
        gae_lambda: f64,
        seed: u64,
    ) -> (Mat<f64>, Vec<f64>, Vec<f64>) {
        let l = ScalarLqr::t5();
        let (k, sigma) = (-0.5, 0.5);
        let v_true = [-l.p(k), -l.c(k, sigma)];
        let mut rng = Rng::new(seed, Stream::Env, 0);
        let big_n = episodes * horizon;
        let mut psi = Mat::zeros(big_n, 2);
        let mut xs = Vec::with_capacity(big_n);
        let mut adv = Vec::with_capacity(big_n);
        for e in 0..episodes {
            let ep = l.rollout(k, sigma.ln(), rng.normal(), horizon, &mut rng);
            let rows = ep.rows(StepEnd::Truncated);
            let delta = td_errors(&v_true, &rows.value_segment(), l.gamma).unwrap();
            let mut gae = vec![0.0; horizon];
            let mut acc = 0.0;
            for t in (0..horizon).rev() {
                acc = delta[t] + l.gamma * gae_lambda * acc;
                gae[t] = acc;
            }
            for t in 0..horizon {
                psi[(e * horizon + t, 0)] = rows.psi[(t, 0)];
                psi[(e * horizon + t, 1)] = rows.psi[(t, 1)];
            }
            xs.extend_from_slice(&ep.x[..horizon]);
            adv.extend(gae);
        }
        (psi, xs, adv)
    }

    /// T8: with the true V and GAE λ = 0, `Â_t = δ_t = ψ_tᵀw` exactly, so the sampled-Fisher CG
    /// solve (ρ = 0; n = 2 needs two iterations) returns w = (−0.11290323, −0.61290323) to
    /// 1e-10. With GAE λ = 0.95, or with the analytic Fisher `F̄ = mean diag(x²/σ², 2)`, it is
    /// exact only in expectation. Statistical tolerance on 2000 × 60 steps: 4 × the RMS relative
    /// error measured over 20 seeds (analytic: 4.8% on w_k, 1.0% on w_s; sampled with λ = 0.95:
    /// 2.1%, 0.5%).
    #[test]
    fn t8_cg_with_sampled_fisher_recovers_lqr_natural_gradient() {
        let w_true = ScalarLqr::t5().natural_gradient(-0.5, 0.5);
        let (psi, _, adv) = lqr_batch(20, 30, 0.0, 80);
        let g = compatible_gradient(psi.as_ref(), &adv).unwrap();
        let cg = conjugate_gradient(
            |v, out| sampled_fisher_product(psi.as_ref(), v, out),
            &g,
            0.0,
            10,
            1e-24,
        );
        assert!(max_rel_diff(&cg.x, &w_true) < 1e-10, "{:?}", cg.x);
        assert!(cg.iterations <= 3);

        let rel = |w: &[f64], i: usize| ((w[i] - w_true[i]) / w_true[i]).abs();
        let (psi, xs, adv) = lqr_batch(2000, 60, 0.0, 81);
        let g = compatible_gradient(psi.as_ref(), &adv).unwrap();
        let fkk = xs.iter().map(|x| x * x / 0.25).sum::<f64>() / xs.len() as f64;
        let analytic = |v: &[f64], out: &mut [f64]| {
            out[0] = fkk * v[0];
            out[1] = 2.0 * v[1];
        };
        let w_analytic = conjugate_gradient(analytic, &g, 0.0, 10, 1e-24).x;
        assert!(
            rel(&w_analytic, 0) < 0.2 && rel(&w_analytic, 1) < 0.04,
            "{w_analytic:?}"
        );
        let (psi, _, adv) = lqr_batch(2000, 60, 0.95, 82);
        let g = compatible_gradient(psi.as_ref(), &adv).unwrap();
        let w_gae = conjugate_gradient(
            |v, out| sampled_fisher_product(psi.as_ref(), v, out),
            &g,
            0.0,
            10,
            1e-24,
        )
        .x;
        assert!(rel(&w_gae, 0) < 0.09 && rel(&w_gae, 1) < 0.02, "{w_gae:?}");
    }

    /// Shapes are checked; a rank-deficient Ψ is reported by both dense solvers.
    #[test]
    fn dense_solvers_report_bad_input() {
        let psi = faer::mat![[1.0, 2.0], [2.0, 4.0], [3.0, 6.0]];
        assert!(matches!(
            solve_least_squares(psi.as_ref(), &[1.0, 0.0, 1.0]),
            Err(NacError::Singular { .. })
        ));
        assert!(solve_normal_equations(psi.as_ref(), &[1.0, 0.0, 1.0], 0.0).is_err());
        assert!(solve_normal_equations(psi.as_ref(), &[1.0, 0.0, 1.0], 1e-3).is_ok());
        assert!(matches!(
            compatible_gradient(psi.as_ref(), &[1.0]),
            Err(NacError::Shape { .. })
        ));
    }
}
