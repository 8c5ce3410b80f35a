//! Episodic Natural Actor-Critic, eNAC (`docs/nac.md` §4; Peters & Schaal 2008, Neural
//! Networks 21, and Neurocomputing 71).
//!
//! For rollout `e` of length `H_e`, with `Ψ_e = Σ_{t<H_e} γ^t ψ(x_t, u_t)` and
//! `R_e = Σ_{t<H_e} γ^t r_t`, summing the Bellman identity along the episode gives
//! `R_e ≈ Ψ_eᵀ w + J` (the `γ^H V(x_H)` term is 0 after a fall and negligible after a long cut).
//! `[w; J]` is the least-squares solution of `X β = y` with rows `X_e = [Ψ_eᵀ, 1, ξ_eᵀ]`,
//! `y_e = R_e`, where the optional extra regressors `ξ_e` (e.g. `φ(x_0)` without its constant)
//! make the baseline state-dependent (§4 "Extensions"). It is solved with faer Householder QR,
//! not with the closed-form baseline of Peters & Schaal: that formula equals the regression only
//! with *summed* statistics (tested, together with the mips/ReLe averaged-statistics mistake).
//!
//! Needs `M ≥ n + 1 + k` rollouts (one per regressor), 2–5× that in practice.

use faer::{Mat, MatRef};

use super::{check_len, lstsq_qr, NacError};

/// Solution of the eNAC regression.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct EnacSolution {
    /// Natural-gradient estimate `w`, length `n`.
    pub w: Vec<f64>,
    /// Coefficient of the constant regressor: the estimate of `J` (with extra regressors, the
    /// constant part of the baseline `V(x_0) ≈ J + ξᵀc`).
    pub j: f64,
    /// Coefficients `c` of the extra regressors, length `k` (empty without extras).
    pub extra: Vec<f64>,
    /// Root-mean-square residual `sqrt(mean_e (X_e β − R_e)²)` (0 on the exact bandit, §8 T3).
    pub rms_residual: f64,
}

/// `(Ψ_e, R_e) = (Σ_t γ^t ψ_t, Σ_t γ^t r_t)` for one episode. `psi`: `H × n` (row `t` = `ψ_tᵀ`),
/// `rewards`: length `H`. Returns `Ψ_e` (length `n`) and `R_e`.
#[cfg(test)]
pub(crate) fn episode_sums(
    psi: MatRef<'_, f64>,
    rewards: &[f64],
    gamma: f64,
) -> Result<(Vec<f64>, f64), NacError> {
    let (h, n) = (psi.nrows(), psi.ncols());
    check_len("episode psi rows", rewards.len(), h)?;
    let mut sum = vec![0.0; n];
    let mut ret = 0.0;
    let mut disc = 1.0;
    for (t, r) in rewards.iter().enumerate() {
        for (j, s) in sum.iter_mut().enumerate() {
            *s += disc * psi[(t, j)];
        }
        ret += disc * r;
        disc *= gamma;
    }
    Ok((sum, ret))
}

/// The eNAC regression `[Ψ, 1, Ξ] [w; J; c] ≈ R` by QR.
///
/// `psi_sums`: `M × n` (row `e` = `Ψ_eᵀ`); `returns`: length `M`; `extra`: optional `M × k`
/// extra regressors (must not contain a constant column: the constant is always included).
/// Errors: [`NacError::TooFewEpisodes`] if `M < n + 1 + k`; [`NacError::Singular`] if the
/// regressors are numerically collinear (e.g. too few distinct rollouts, or a constant column in
/// `extra`).
pub(crate) fn enac_solve(
    psi_sums: MatRef<'_, f64>,
    returns: &[f64],
    extra: Option<MatRef<'_, f64>>,
) -> Result<EnacSolution, NacError> {
    let (m, n) = (psi_sums.nrows(), psi_sums.ncols());
    check_len("episode returns", m, returns.len())?;
    let k = extra.map_or(0, |e| e.ncols());
    if let Some(e) = extra {
        check_len("extra regressor rows", m, e.nrows())?;
    }
    let p = n + 1 + k;
    if m < p {
        return Err(NacError::TooFewEpisodes {
            episodes: m,
            needed: p,
        });
    }
    let x = Mat::from_fn(m, p, |i, j| {
        if j < n {
            psi_sums[(i, j)]
        } else if j == n {
            1.0
        } else {
            extra.map_or(0.0, |e| e[(i, j - n - 1)])
        }
    });
    let beta = lstsq_qr(x.as_ref(), returns, "eNAC regressors [Ψ, 1, extra]")?;
    let sq: f64 = (0..m)
        .map(|i| {
            let pred: f64 = (0..p).map(|j| x[(i, j)] * beta[j]).sum();
            (pred - returns[i]).powi(2)
        })
        .sum();
    Ok(EnacSolution {
        w: beta[..n].to_vec(),
        j: beta[n],
        extra: beta[n + 1..].to_vec(),
        rms_residual: (sq / m as f64).sqrt(),
    })
}

/// Collects per-episode statistics for [`enac_solve`]: push episodes in a fixed order (per
/// thread, then [`EnacBatch::merge`] in thread order) and solve once per update.
#[derive(Clone, Debug, PartialEq)]
#[cfg(test)]
pub(crate) struct EnacBatch {
    n: usize,
    k: usize,
    /// Row-major `M × n`.
    psi_sums: Vec<f64>,
    returns: Vec<f64>,
    /// Row-major `M × k`.
    extra: Vec<f64>,
}

#[cfg(test)]
impl EnacBatch {
    /// Empty batch for `n` policy parameters and `k` extra regressors per episode.
    #[cfg(test)]
    pub(crate) fn new(n: usize, k: usize) -> Self {
        EnacBatch {
            n,
            k,
            psi_sums: Vec::new(),
            returns: Vec::new(),
            extra: Vec::new(),
        }
    }

    /// Number of episodes `M`.
    #[cfg(test)]
    pub(crate) fn episodes(&self) -> usize {
        self.returns.len()
    }

    /// Adds one finished episode: `psi` (`H × n`), `rewards` (`H`), `extra` (`k`, e.g. `φ(x_0)`
    /// without its constant), discount `gamma`.
    #[cfg(test)]
    pub(crate) fn push_episode(
        &mut self,
        psi: MatRef<'_, f64>,
        rewards: &[f64],
        gamma: f64,
        extra: &[f64],
    ) -> Result<(), NacError> {
        check_len("episode psi columns (n)", self.n, psi.ncols())?;
        let (sum, ret) = episode_sums(psi, rewards, gamma)?;
        self.push_sums(&sum, ret, extra)
    }

    /// Adds precomputed sums `Ψ_e` (length `n`), `R_e`, and the extra regressors (length `k`).
    #[cfg(test)]
    pub(crate) fn push_sums(
        &mut self,
        psi_sum: &[f64],
        ret: f64,
        extra: &[f64],
    ) -> Result<(), NacError> {
        check_len("episode psi sum (n)", self.n, psi_sum.len())?;
        check_len("episode extra regressors (k)", self.k, extra.len())?;
        self.psi_sums.extend_from_slice(psi_sum);
        self.returns.push(ret);
        self.extra.extend_from_slice(extra);
        Ok(())
    }

    /// Appends `other`'s episodes after `self`'s.
    #[cfg(test)]
    pub(crate) fn merge(&mut self, other: &EnacBatch) -> Result<(), NacError> {
        check_len("merged eNAC n", self.n, other.n)?;
        check_len("merged eNAC k", self.k, other.k)?;
        self.psi_sums.extend_from_slice(&other.psi_sums);
        self.returns.extend_from_slice(&other.returns);
        self.extra.extend_from_slice(&other.extra);
        Ok(())
    }

    /// [`enac_solve`] on the collected episodes.
    #[cfg(test)]
    pub(crate) fn solve(&self) -> Result<EnacSolution, NacError> {
        let m = self.episodes();
        let psi = MatRef::from_row_major_slice(&self.psi_sums, m, self.n);
        let extra = (self.k > 0).then(|| MatRef::from_row_major_slice(&self.extra, m, self.k));
        enac_solve(psi, &self.returns, extra)
    }
}

#[cfg(test)]
mod tests {
    use super::super::lqr::{gaussian_score, linear_gaussian_score, ScalarLqr};
    use super::super::solve_spd;
    use super::super::step::kl_step_size;
    use super::*;
    use crate::rng::{Rng, Stream};
    use crate::test_util::max_abs_diff;

    /// The §8 T3 bandit: one-step episodes, `u ~ N(μ, diag σ²)`, `r = −Σ c_i (u_i − u*_i)²`.
    /// Returns `M × 2D` scores `[ψ_μ, ψ_s]` and the rewards (plus `noise` · N(0,1)).
    fn bandit(
        mu: &[f64],
        target: &[f64],
        sigma: &[f64],
        c: &[f64],
        episodes: usize,
        noise: f64,
        rng: &mut Rng,
    ) -> (Mat<f64>, Vec<f64>) {
        let dim = mu.len();
        let mut psi = Mat::zeros(episodes, 2 * dim);
        let mut r = vec![0.0; episodes];
        for e in 0..episodes {
            for i in 0..dim {
                let u = mu[i] + sigma[i] * rng.normal();
                let [dmu, ds] = gaussian_score(u, mu[i], sigma[i].ln());
                psi[(e, i)] = dmu;
                psi[(e, dim + i)] = ds;
                r[e] -= c[i] * (u - target[i]).powi(2);
            }
            r[e] += noise * rng.normal();
        }
        (psi, r)
    }

    /// T3, 1-D: μ = 0.3, u* = 1, σ = 0.5, c = 1 gives w = (0.35, −0.25), J = −0.74 exactly from
    /// 3 samples (zero residual; tolerance 1e-10). `F⁻¹∇J = w`, and the natural step with
    /// α = 1/(2σ²) lands on u*.
    #[test]
    fn t3_enac_bandit_1d_is_exact() {
        let mut rng = Rng::new(31, Stream::Env, 0);
        let (mu, target, sigma) = (0.3, 1.0, 0.5);
        let (psi, r) = bandit(&[mu], &[target], &[sigma], &[1.0], 3, 0.0, &mut rng);
        let sol = enac_solve(psi.as_ref(), &r, None).unwrap();
        assert!(max_abs_diff(&sol.w, &[0.35, -0.25]) < 1e-10, "{:?}", sol.w);
        assert!((sol.j - -0.74).abs() < 1e-10);
        assert!(sol.rms_residual < 1e-10);
        // Vanilla gradient (−2c d, −2cσ²) with d = μ − u*, Fisher diag(1/σ², 2).
        let d = mu - target;
        let grad = [-2.0 * d, -2.0 * sigma * sigma];
        let nat = [grad[0] * sigma * sigma, grad[1] / 2.0];
        assert!(max_abs_diff(&nat, &sol.w) < 1e-10);
        let alpha = 1.0 / (2.0 * sigma * sigma);
        assert!((mu + alpha * sol.w[0] - target).abs() < 1e-10);
    }

    /// T3, 3-D: w_μ = (0.35, 5.76, −1.6), w_s = (−0.25, −2.88, −0.32), J = −9.065 from exactly
    /// 7 samples (tolerance 1e-9).
    #[test]
    fn t3_enac_bandit_3d_is_exact_from_seven_samples() {
        let mut rng = Rng::new(32, Stream::Env, 0);
        let (mu, target) = ([0.3, -1.0, 2.0], [1.0, 0.0, -0.5]);
        let (sigma, c) = ([0.5, 1.2, 0.8], [1.0, 2.0, 0.5]);
        let (psi, r) = bandit(&mu, &target, &sigma, &c, 7, 0.0, &mut rng);
        let sol = enac_solve(psi.as_ref(), &r, None).unwrap();
        let expected = [0.35, 5.76, -1.6, -0.25, -2.88, -0.32];
        assert!(max_abs_diff(&sol.w, &expected) < 1e-9, "{:?}", sol.w);
        assert!((sol.j - -9.065).abs() < 1e-9);
        // The closed form of docs/nac.md §8 T3, w_μ,i = −2c_iσ_i²d_i, w_s,i = −c_iσ_i².
        for i in 0..3 {
            let d = mu[i] - target[i];
            assert!((expected[i] - -2.0 * c[i] * sigma[i] * sigma[i] * d).abs() < 1e-12);
            assert!((expected[3 + i] - -c[i] * sigma[i] * sigma[i]).abs() < 1e-12);
        }
        // Six samples are too few.
        let short = psi.as_ref().subrows(0, 6);
        assert_eq!(
            enac_solve(short, &r[..6], None),
            Err(NacError::TooFewEpisodes {
                episodes: 6,
                needed: 7
            })
        );
    }

    /// T4: with μ = Tθ' (random invertible T), on the same samples (noisy rewards, so the fit
    /// is not exact) `T w'_θ' = w_μ`, `w_s` and `J` unchanged (1e-10). The vanilla step
    /// becomes `T Tᵀ g` and differs (negative control). Scalar case: scaling a parameter by c
    /// gives `w' = w/c` and the KL-normalised α is unchanged.
    #[test]
    fn t4_enac_is_invariant_to_linear_reparameterisation() {
        let mut rng = Rng::new(41, Stream::Env, 0);
        let (mu, target) = ([0.3, -1.0, 2.0], [1.0, 0.0, -0.5]);
        let (sigma, c) = ([0.5, 1.2, 0.8], [1.0, 2.0, 0.5]);
        let (psi, r) = bandit(&mu, &target, &sigma, &c, 40, 0.5, &mut rng);
        let t = Mat::from_fn(
            3,
            3,
            |i, j| if i == j { 2.0 } else { 0.0 } + 0.7 * rng.normal(),
        );
        // ψ' rows: [ψ_μᵀ T, ψ_sᵀ].
        let psi_t = Mat::from_fn(40, 6, |e, j| {
            if j < 3 {
                (0..3).map(|i| psi[(e, i)] * t[(i, j)]).sum()
            } else {
                psi[(e, j)]
            }
        });
        let sol = enac_solve(psi.as_ref(), &r, None).unwrap();
        let sol_t = enac_solve(psi_t.as_ref(), &r, None).unwrap();
        assert!(
            sol.rms_residual > 0.1,
            "rewards are noisy: the fit is not exact"
        );
        let t_w: Vec<f64> = (0..3)
            .map(|i| (0..3).map(|j| t[(i, j)] * sol_t.w[j]).sum())
            .collect();
        assert!(
            max_abs_diff(&t_w, &sol.w[..3]) < 1e-10,
            "{t_w:?} vs {:?}",
            &sol.w[..3]
        );
        assert!(max_abs_diff(&sol_t.w[3..], &sol.w[3..]) < 1e-10);
        assert!((sol_t.j - sol.j).abs() < 1e-10);
        // Vanilla gradient ĝ = (1/M) Σ ψ (R − R̄); in θ' it is Tᵀĝ and the μ-step is T Tᵀ ĝ.
        let rbar = r.iter().sum::<f64>() / 40.0;
        let g: Vec<f64> = (0..3)
            .map(|i| (0..40).map(|e| psi[(e, i)] * (r[e] - rbar)).sum::<f64>() / 40.0)
            .collect();
        let g_t: Vec<f64> = (0..3)
            .map(|j| (0..3).map(|i| t[(i, j)] * g[i]).sum())
            .collect();
        let step_t: Vec<f64> = (0..3)
            .map(|i| (0..3).map(|j| t[(i, j)] * g_t[j]).sum())
            .collect();
        let gnorm = g.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!(
            max_abs_diff(&step_t, &g) > 0.1 * gnorm,
            "vanilla step is not invariant"
        );

        // Scalar case: θ'_0 = μ_0 / c0, i.e. T = diag(c0, 1, 1): ψ'_0 = c0 ψ_0, w'_0 = w_0 / c0.
        let c0 = 3.5;
        let psi_c = Mat::from_fn(40, 6, |e, j| {
            if j == 0 {
                c0 * psi[(e, j)]
            } else {
                psi[(e, j)]
            }
        });
        let sol_c = enac_solve(psi_c.as_ref(), &r, None).unwrap();
        assert!((sol_c.w[0] - sol.w[0] / c0).abs() < 1e-10);
        let wfw = |p: &Mat<f64>, w: &[f64]| {
            (0..40)
                .map(|e| (0..6).map(|j| p[(e, j)] * w[j]).sum::<f64>().powi(2))
                .sum::<f64>()
                / 40.0
        };
        let alpha = kl_step_size(wfw(&psi, &sol.w), 0.01).unwrap();
        let alpha_c = kl_step_size(wfw(&psi_c, &sol_c.w), 0.01).unwrap();
        assert!((alpha - alpha_c).abs() < 1e-12 * alpha);
    }

    /// T7: deterministic LQR, x₀ = 1, H = 200 (γ^H ≈ 7e-10): three rollouts give
    /// `[w; J] = (−0.11290323, −0.61290323, −7.7419355)` (tolerance 1e-7: the neglected
    /// `γ^H V(x_H)` is ~5e-9). With random x₀, `[Ψ, 1, x₀²]` gives `(w, −C, −P)`, while the
    /// constant baseline alone is badly off (negative control).
    #[test]
    fn t7_enac_on_deterministic_lqr() {
        let l = ScalarLqr::t5();
        let (k, s) = (-0.5, 0.5f64.ln());
        let w_true = l.natural_gradient(k, 0.5);
        let mut rng = Rng::new(71, Stream::Env, 0);
        let mut batch = EnacBatch::new(2, 0);
        for _ in 0..3 {
            let ep = l.rollout(k, s, 1.0, 200, &mut rng);
            let psi = Mat::from_fn(200, 2, |t, j| {
                linear_gaussian_score(ep.x[t], ep.u[t], k, s)[j]
            });
            batch
                .push_episode(psi.as_ref(), &ep.r, l.gamma, &[])
                .unwrap();
        }
        let sol = batch.solve().unwrap();
        assert!(max_abs_diff(&sol.w, &w_true) < 1e-7, "{:?}", sol.w);
        assert!(max_abs_diff(&sol.w, &[-0.11290323, -0.61290323]) < 1e-7);
        assert!((sol.j - -7.7419355).abs() < 1e-6);

        let mut with_x0 = EnacBatch::new(2, 1);
        let mut const_only = EnacBatch::new(2, 0);
        for _ in 0..10 {
            let x0 = 1.5 * rng.normal();
            let ep = l.rollout(k, s, x0, 200, &mut rng);
            let psi = Mat::from_fn(200, 2, |t, j| {
                linear_gaussian_score(ep.x[t], ep.u[t], k, s)[j]
            });
            with_x0
                .push_episode(psi.as_ref(), &ep.r, l.gamma, &[x0 * x0])
                .unwrap();
            const_only
                .push_episode(psi.as_ref(), &ep.r, l.gamma, &[])
                .unwrap();
        }
        let sol = with_x0.solve().unwrap();
        assert!(max_abs_diff(&sol.w, &w_true) < 1e-7, "{:?}", sol.w);
        assert!((sol.j - -l.c(k, 0.5)).abs() < 1e-6);
        assert!((sol.extra[0] - -l.p(k)).abs() < 1e-6);
        let bad = const_only.solve().unwrap();
        assert!(max_abs_diff(&bad.w, &w_true) > 0.05, "{:?}", bad.w);
    }

    /// Peters & Schaal's closed-form baseline with **summed** statistics (§4), for the test
    /// only: `Q = M⁻¹(1 + φ̄ᵀ(MF − φ̄φ̄ᵀ)⁻¹φ̄)`, `b = Q(r̄ − φ̄ᵀF⁻¹g)`, `w = F⁻¹(g − φ̄b)`.
    /// With `averaged = true` the statistics are means and `Q` is the *consistent* averaged form
    /// `1 + φ̄ᵀ(F − φ̄φ̄ᵀ)⁻¹φ̄`; with `mixed = true` the means are combined with the sum-form `Q`
    /// (the mips/ReLe `eNACbase.m` mistake).
    fn closed_form(psi: &Mat<f64>, r: &[f64], averaged: bool, mixed: bool) -> (Vec<f64>, f64) {
        let (m, n) = (psi.nrows(), psi.ncols());
        let scale = if averaged || mixed {
            1.0 / m as f64
        } else {
            1.0
        };
        let f = Mat::from_fn(n, n, |i, j| {
            scale * (0..m).map(|e| psi[(e, i)] * psi[(e, j)]).sum::<f64>()
        });
        let g: Vec<f64> = (0..n)
            .map(|i| scale * (0..m).map(|e| psi[(e, i)] * r[e]).sum::<f64>())
            .collect();
        let phibar: Vec<f64> = (0..n)
            .map(|i| scale * (0..m).map(|e| psi[(e, i)]).sum::<f64>())
            .collect();
        let rbar = scale * r.iter().sum::<f64>();
        let mf = m as f64;
        let inner_scale = if averaged { 1.0 } else { mf };
        let schur = Mat::from_fn(n, n, |i, j| inner_scale * f[(i, j)] - phibar[i] * phibar[j]);
        let y = solve_spd(schur.as_ref(), &phibar, "test").unwrap();
        let quad: f64 = phibar.iter().zip(&y).map(|(a, b)| a * b).sum();
        let q = if averaged {
            1.0 + quad
        } else {
            (1.0 + quad) / mf
        };
        let finv_g = solve_spd(f.as_ref(), &g, "test").unwrap();
        let b = q * (rbar - phibar.iter().zip(&finv_g).map(|(a, b)| a * b).sum::<f64>());
        let rhs: Vec<f64> = g.iter().zip(&phibar).map(|(gi, pi)| gi - pi * b).collect();
        let w = solve_spd(f.as_ref(), &rhs, "test").unwrap();
        (w, b)
    }

    /// T10 (eNAC part): the sum-form closed-form baseline equals the augmented least squares
    /// (1e-10), so does the consistent averaged form; averages with the sum-form `Q`
    /// (mips/ReLe `eNACbase.m`) give a different baseline and `w` (regression test).
    #[test]
    fn t10_closed_form_baseline_sum_form_equals_regression_mixed_form_does_not() {
        let mut rng = Rng::new(101, Stream::Env, 0);
        let (m, n) = (30, 4);
        let psi = Mat::from_fn(m, n, |_, _| 0.5 + rng.normal());
        let r: Vec<f64> = (0..m)
            .map(|e| 2.0 + psi[(e, 0)] - 0.5 * psi[(e, 2)] + rng.normal())
            .collect();
        let sol = enac_solve(psi.as_ref(), &r, None).unwrap();
        let (w_sum, b_sum) = closed_form(&psi, &r, false, false);
        assert!(max_abs_diff(&w_sum, &sol.w) < 1e-10 && (b_sum - sol.j).abs() < 1e-10);
        let (w_avg, b_avg) = closed_form(&psi, &r, true, false);
        assert!(max_abs_diff(&w_avg, &sol.w) < 1e-10 && (b_avg - sol.j).abs() < 1e-10);
        let (w_mixed, b_mixed) = closed_form(&psi, &r, false, true);
        assert!(
            (b_mixed - sol.j).abs() > 0.1 * sol.j.abs(),
            "{b_mixed} vs {}",
            sol.j
        );
        assert!(max_abs_diff(&w_mixed, &sol.w) > 1e-3);
    }

    /// Episode sums are discounted; batches merge in order; a constant extra regressor is
    /// reported as collinear.
    #[test]
    fn batch_bookkeeping_and_collinearity() {
        let psi = faer::mat![[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]];
        let (sum, ret) = episode_sums(psi.as_ref(), &[1.0, 1.0, 1.0], 0.5).unwrap();
        assert_eq!(sum, vec![1.0 + 1.5 + 1.25, 2.0 + 2.0 + 1.5]);
        assert_eq!(ret, 1.75);
        let mut rng = Rng::new(7, Stream::Env, 0);
        let mut a = EnacBatch::new(2, 1);
        let mut b = EnacBatch::new(2, 1);
        let mut all = EnacBatch::new(2, 1);
        for e in 0..8 {
            let row = [rng.normal(), rng.normal()];
            let (ret, x) = (rng.normal(), rng.normal());
            (if e < 3 { &mut a } else { &mut b })
                .push_sums(&row, ret, &[x])
                .unwrap();
            all.push_sums(&row, ret, &[x]).unwrap();
        }
        a.merge(&b).unwrap();
        assert_eq!(a, all);
        assert_eq!(a.solve().unwrap(), all.solve().unwrap());
        let mut constant = EnacBatch::new(2, 1);
        for _ in 0..8 {
            constant
                .push_sums(&[rng.normal(), rng.normal()], rng.normal(), &[1.0])
                .unwrap();
        }
        assert!(matches!(constant.solve(), Err(NacError::Singular { .. })));
        assert!(a.push_sums(&[0.0], 0.0, &[0.0]).is_err());
    }
}
