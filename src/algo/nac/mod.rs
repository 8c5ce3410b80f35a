//! Numerical core of the Natural Actor-Critic (`algo = "nac"`), independent of the policy network.
//!
//! Specification: `docs/nac.md`. The three estimators of the natural gradient `w = F⁻¹∇J`
//! (Kakade 2001, Thm. 1; Peters, Vijayakumar & Schaal 2003/2005; Peters & Schaal 2008):
//!
//! - [`cg`]: NAC-CG (§5) — the compatible least-squares problem `(F + ρI) w = ĝ` solved by
//!   conjugate gradient from Fisher-vector products supplied by the caller as a closure, plus
//!   dense reference solvers (Cholesky of the normal equations, QR least squares).
//! - [`lstdq`]: NAC-LSTD-Q(λ) (§3), Peters' critic on `[φ(x); ψ(x,u)]` with batched accumulation,
//!   fixed-order merging, forgetting, the angle test, and plain LSTD(λ) for `V` (§6).
//! - [`enac`]: episodic NAC (§4), the augmented regression of discounted returns on summed scores.
//! - [`step`]: the KL-normalised step `α = sqrt(2δ / wᵀFw)` and the fixed step (§3.6, §5.1).
//! - [`basis`]: the critic state basis `[1, x̄, τ, τ², τ³, RFF(k)]` (§6).
//! - [`lqr`]: scalar linear-quadratic closed forms and Gaussian scores (§8 T1, T5), the oracle
//!   for the tests here and for integration tests elsewhere.
//!
//! Nothing in those modules knows the network: scores arrive as rows of faer matrices (`T × n`,
//! one row per step) or through closures, and all arithmetic is `f64`. The learner side:
//!
//! - [`policy`]: the Gaussian policy's scores, vanilla gradient, Fisher-vector products and exact
//!   KL on a batch, through the MLP's JVP and backward passes (§1, §5.2).
//! - [`segments`], [`lstd_variant`], [`episodic`]: the rollout cut into per-env rows with state
//!   features, and what LSTD-Q(λ) and eNAC carry between rollouts.
//! - [`learner`]: [`Nac`], the update step of the training loop, and its checkpoint state.

pub(crate) mod basis;
pub(crate) mod cg;
pub(crate) mod config;
pub(crate) mod enac;
pub(crate) mod episodic;
pub(crate) mod learner;
#[cfg(test)]
pub(crate) mod lqr;
pub(crate) mod lstd_variant;
pub(crate) mod lstdq;
pub(crate) mod policy;
pub(crate) mod segments;
pub(crate) mod step;

pub(crate) use config::NacConfig;
pub(crate) use learner::Nac;

/// Everything that can go wrong in the NAC numerics. Each variant says what failed and why.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub(crate) enum NacError {
    /// An input had the wrong length or shape.
    #[error("{what}: expected {expected}, got {got}")]
    Shape {
        /// Which argument (e.g. `"psi rows"`).
        what: &'static str,
        /// The size implied by the other arguments.
        expected: usize,
        /// The size passed.
        got: usize,
    },
    /// eNAC needs at least one rollout per regressor (`n + 1 + extra`).
    #[error(
        "episodic NAC needs at least {needed} rollouts per update (one per regressor), got \
         {episodes}; collect more rollouts or use variant = \"cg\""
    )]
    TooFewEpisodes {
        /// Rollouts passed.
        episodes: usize,
        /// Regressors, the minimum number of rollouts.
        needed: usize,
    },
    /// A linear system could not be solved (zero pivot, non-finite solution, rank deficiency).
    #[error("{what} is singular or numerically rank-deficient; add ridge or collect more data")]
    Singular {
        /// Which system.
        what: &'static str,
    },
    /// `wᵀFw` was negative or not finite, so the KL-normalised step is undefined.
    #[error("wᵀFw = {value} is negative or not finite, so the KL-normalised step is undefined")]
    BadCurvature {
        /// The value of `wᵀFw`.
        value: f64,
    },
    /// A parameter was outside its valid range.
    #[error("{name} = {value} is invalid: expected {expected}")]
    InvalidParameter {
        /// Parameter name as in the TOML surface (§10).
        name: &'static str,
        /// The value passed.
        value: f64,
        /// The valid range, in words.
        expected: &'static str,
    },
    /// An input or accumulated statistic contains NaN or ±∞.
    #[error("{what} contains NaN or infinity")]
    NonFinite {
        /// Which quantity.
        what: &'static str,
    },
    /// A statistic was requested before any data was accumulated.
    #[error("{what}: no data accumulated yet")]
    NoData {
        /// Which statistic.
        what: &'static str,
    },
}

/// `aᵀb` over equal-length slices.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    debug_assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// `Err(Shape)` unless `got == expected`.
fn check_len(what: &'static str, expected: usize, got: usize) -> Result<(), NacError> {
    if expected == got {
        Ok(())
    } else {
        Err(NacError::Shape {
            what,
            expected,
            got,
        })
    }
}

/// Least squares `argmin_β ‖X β − y‖²` by Householder QR (faer, no pivoting), for `X` (`M × p`,
/// `M ≥ p`). Fails with [`NacError::Singular`] when a diagonal entry of `R` is below the usual
/// rank tolerance `max(M, p) · ε · max_j |R_jj|`, i.e. when the columns are numerically dependent.
fn lstsq_qr(x: faer::MatRef<'_, f64>, y: &[f64], what: &'static str) -> Result<Vec<f64>, NacError> {
    use faer::prelude::SolveLstsq;
    let (m, p) = (x.nrows(), x.ncols());
    check_len("least-squares targets", m, y.len())?;
    if m < p {
        return Err(NacError::Shape {
            what: "least-squares rows (need at least one per column)",
            expected: p,
            got: m,
        });
    }
    let qr = x.qr();
    let r = qr.thin_R();
    let rmax = (0..p).map(|j| r[(j, j)].abs()).fold(0.0, f64::max);
    let tol = (m.max(p) as f64) * f64::EPSILON * rmax;
    if p > 0 && (rmax == 0.0 || (0..p).any(|j| r[(j, j)].abs() <= tol)) {
        return Err(NacError::Singular { what });
    }
    let rhs = faer::MatRef::from_column_major_slice(y, m, 1);
    let sol = qr.solve_lstsq(rhs);
    let beta: Vec<f64> = (0..p).map(|j| sol[(j, 0)]).collect();
    if beta.iter().all(|v| v.is_finite()) {
        Ok(beta)
    } else {
        Err(NacError::Singular { what })
    }
}

/// Solves the symmetric positive definite system `S x = rhs` by faer's Cholesky (`llt`). Fails
/// with [`NacError::Singular`] if the factorisation breaks down or `S` is numerically singular
/// (`min_i L_ii² ≤ n · ε · max_i L_ii²`).
#[cfg(test)]
fn solve_spd(
    s: faer::MatRef<'_, f64>,
    rhs: &[f64],
    what: &'static str,
) -> Result<Vec<f64>, NacError> {
    use faer::prelude::Solve;
    let n = s.nrows();
    check_len("SPD system size", n, rhs.len())?;
    let llt = s
        .llt(faer::Side::Lower)
        .map_err(|_| NacError::Singular { what })?;
    let l = llt.L();
    let diag2 = (0..n).map(|i| l[(i, i)] * l[(i, i)]);
    let (lo, hi) = diag2.fold((f64::INFINITY, 0.0f64), |(lo, hi), x| {
        (lo.min(x), hi.max(x))
    });
    if n > 0 && lo <= n as f64 * f64::EPSILON * hi {
        return Err(NacError::Singular { what });
    }
    let sol = llt.solve(faer::MatRef::from_column_major_slice(rhs, n, 1));
    let x: Vec<f64> = (0..n).map(|i| sol[(i, 0)]).collect();
    if x.iter().all(|v| v.is_finite()) {
        Ok(x)
    } else {
        Err(NacError::Singular { what })
    }
}

#[cfg(test)]
mod tests {
    use super::cg::{compatible_gradient, conjugate_gradient, sampled_fisher_product};
    use super::lqr::ScalarLqr;
    use super::lstdq::{td_errors, LstdQ, StepEnd};
    use super::step::StepRule;
    use crate::rng::{Rng, Stream};

    /// The natural gradient at gain `k` (σ = 0.5 fixed) estimated from one deterministic
    /// 30-step episode from x₀ = 1: by LSTD-Q(λ_P = 0.855) on `φ = [x², 1]`, and by sampled-
    /// Fisher CG on the TD errors of the closed-form V (GAE λ = 0). Both are exact (T6, T8).
    fn estimated_w(l: &ScalarLqr, k: f64, iteration: u64) -> ([f64; 2], [f64; 2]) {
        let s = 0.5f64.ln();
        let mut rng = Rng::new(120, Stream::Env, iteration);
        let rows = l.rollout(k, s, 1.0, 30, &mut rng).rows(StepEnd::Truncated);
        let mut acc = LstdQ::new(2, 2);
        acc.accumulate_segment(&rows.segment(), l.gamma, 0.855)
            .unwrap();
        let (_, w_lstd) = acc.solve(0.0).unwrap();
        let v_true = [-l.p(k), -l.c(k, 0.5)];
        let adv = td_errors(&v_true, &rows.value_segment(), l.gamma).unwrap();
        let g = compatible_gradient(rows.psi.as_ref(), &adv).unwrap();
        let w_cg = conjugate_gradient(
            |v, out| sampled_fisher_product(rows.psi.as_ref(), v, out),
            &g,
            0.0,
            10,
            1e-24,
        )
        .x;
        ([w_lstd[0], w_lstd[1]], [w_cg[0], w_cg[1]])
    }

    /// T12: a = 0.9, b = q = R = 1, γ = 0.9, σ = 0.5 fixed. Iterating `k ← k + α w_k(k)` from
    /// k = 0 with the fixed rule α = 0.2 and w from NAC-LSTD-Q reaches |k − k*| < 1e-3
    /// (k* = −0.5110555) within 25 iterations with J increasing at every step; NAC-CG's w agrees
    /// with LSTD-Q's and with the closed form (1e-9) along the way. Negative control: α = 1
    /// overshoots (J drops on the first step) and the closed loop goes unstable (γc² ≥ 1).
    #[test]
    fn t12_seeded_lqr_learning_converges_and_alpha_one_diverges() {
        let l = ScalarLqr::t12();
        let k_star = l.optimal_k();
        assert!((k_star - -0.5110555).abs() < 5e-8);
        let rule = StepRule::Fixed { lr: 0.2 };
        let alpha = rule.step_size(f64::NAN).unwrap();
        let mut k = 0.0;
        let mut j = l.j(k, 0.5, 1.0);
        let mut converged_at = None;
        for it in 0..25 {
            let (w_lstd, w_cg) = estimated_w(&l, k, it);
            let w_exact = l.natural_gradient(k, 0.5);
            for w in [w_lstd, w_cg] {
                assert!(
                    (w[0] - w_exact[0]).abs() < 1e-9 && (w[1] - w_exact[1]).abs() < 1e-9,
                    "{w:?}"
                );
            }
            k += alpha * w_lstd[0];
            let j_new = l.j(k, 0.5, 1.0);
            assert!(
                j_new > j,
                "J must increase at every step: iteration {it}, {j} → {j_new}"
            );
            j = j_new;
            if (k - k_star).abs() < 1e-3 {
                converged_at = Some(it + 1);
                break;
            }
        }
        assert!(
            converged_at.is_some(),
            "k = {k} after 25 iterations, k* = {k_star}"
        );

        // α = 1 with the exact natural gradient.
        let mut k = 0.0;
        let j0 = l.j(k, 0.5, 1.0);
        k += l.natural_gradient(k, 0.5)[0];
        assert!(l.j(k, 0.5, 1.0) < j0, "α = 1 overshoots on the first step");
        let mut unstable = false;
        for _ in 0..25 {
            k += l.natural_gradient(k, 0.5)[0];
            if !l.is_stable(k) {
                unstable = true;
                break;
            }
        }
        assert!(
            unstable,
            "α = 1 should drive the closed loop unstable (k = {k})"
        );
    }
}
