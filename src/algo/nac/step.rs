//! Actor step size (`docs/nac.md` §3.6, §5.1 step 5, §8 T11).
//!
//! The update is `θ ← θ + α w` with `w` the natural-gradient estimate. The default rule fixes the
//! second-order KL of the step, `½ (αw)ᵀ F (αw) = δ_KL`, which gives
//!
//! ```text
//! α = sqrt(2 δ_KL / (wᵀ F w))
//! ```
//!
//! (rllab TNPG; Rajeswaran et al. 2017 write `sqrt(δ / gᵀF⁻¹g)` with `δ = 2δ_KL`, the same rule
//! when `w = F⁻¹g`). It is invariant to reward scale and to linear reparameterisations of θ.
//! `F` may be the analytic `F̄`, the sampled `F̂`, or `F + ρI` as in §5.1 — the caller chooses by
//! the product it evaluates. Peters' fixed rule `α = lr` is kept as `step_rule = "fixed"`.

use super::{dot, NacError};

/// How the actor step length is chosen (`step_rule` in §10).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum StepRule {
    /// `α = sqrt(2 kl_target / wᵀFw)` (`step_rule = "kl"`, default `kl_target = 0.01`).
    Kl {
        /// Target mean KL per step `δ_KL > 0`.
        kl_target: f64,
    },
    /// `α = lr` (`step_rule = "fixed"`; default `lr = 0.05`).
    Fixed {
        /// The fixed step size, `> 0`.
        lr: f64,
    },
}

impl StepRule {
    /// Checks the rule's parameter (`kl_target` or `lr` must be finite and `> 0`).
    pub(crate) fn validate(&self) -> Result<(), NacError> {
        let (name, value) = match *self {
            StepRule::Kl { kl_target } => ("kl_target", kl_target),
            StepRule::Fixed { lr } => ("lr", lr),
        };
        if value > 0.0 && value.is_finite() {
            Ok(())
        } else {
            Err(NacError::InvalidParameter {
                name,
                value,
                expected: "a finite number > 0",
            })
        }
    }

    /// The step size `α` for a direction with Fisher norm `w_fisher_w = wᵀFw`.
    ///
    /// For [`StepRule::Fixed`] `w_fisher_w` is ignored (pass anything, e.g. `f64::NAN`, if it
    /// was not computed). For [`StepRule::Kl`] see [`kl_step_size`] for the guards.
    pub(crate) fn step_size(&self, w_fisher_w: f64) -> Result<f64, NacError> {
        self.validate()?;
        match *self {
            StepRule::Kl { kl_target } => kl_step_size(w_fisher_w, kl_target),
            StepRule::Fixed { lr } => Ok(lr),
        }
    }
}

/// `α = sqrt(2 kl_target / w_fisher_w)`, so that `½ α² wᵀFw = kl_target`.
///
/// Guards:
/// - `kl_target` not finite or `≤ 0` → [`NacError::InvalidParameter`];
/// - `w_fisher_w` negative, NaN or infinite → [`NacError::BadCurvature`] (a broken Fisher
///   product; the caller should skip the update and report it);
/// - `w_fisher_w == 0` → `Ok(0.0)`: the direction is zero or in the null space of `F`, where no
///   finite step reaches the KL target, so no step is taken.
pub(crate) fn kl_step_size(w_fisher_w: f64, kl_target: f64) -> Result<f64, NacError> {
    StepRule::Kl { kl_target }.validate()?;
    if !w_fisher_w.is_finite() || w_fisher_w < 0.0 {
        return Err(NacError::BadCurvature { value: w_fisher_w });
    }
    if w_fisher_w == 0.0 {
        return Ok(0.0);
    }
    Ok((2.0 * kl_target / w_fisher_w).sqrt())
}

/// `wᵀFw` from one Fisher-vector product: `fvp(v, out)` overwrites `out` with `F v`
/// (same contract as [`super::cg::conjugate_gradient`]). `w` has length `n`.
pub(crate) fn fisher_norm_sq(mut fvp: impl FnMut(&[f64], &mut [f64]), w: &[f64]) -> f64 {
    let mut fw = vec![0.0; w.len()];
    fvp(w, &mut fw);
    dot(w, &fw)
}

/// The second-order KL predicted for the step `αw`: `½ α² wᵀFw`.
#[cfg(test)]
pub(crate) fn predicted_kl(alpha: f64, w_fisher_w: f64) -> f64 {
    0.5 * alpha * alpha * w_fisher_w
}

#[cfg(test)]
mod tests {
    use super::super::cg::{compatible_gradient, conjugate_gradient, sampled_fisher_product};
    use super::super::lqr::{gaussian_kl, ScalarLqr};
    use super::super::lstdq::{td_errors, LstdV, StepEnd};
    use super::*;
    use crate::rng::{Rng, Stream};
    use faer::Mat;

    /// T11: for an exact `w = F⁻¹g`, `Δ = αw` with `α = sqrt(2δ/wᵀFw)` has `½ΔᵀFΔ = δ`
    /// (1e-14 relative), for a random SPD F.
    #[test]
    fn t11_step_hits_the_quadratic_kl_target() {
        let mut rng = Rng::new(110, Stream::Env, 0);
        let n = 5;
        let b = Mat::from_fn(n, n, |_, _| rng.normal());
        let f = Mat::from_fn(n, n, |i, j| {
            (0..n).map(|k| b[(i, k)] * b[(j, k)]).sum::<f64>() + if i == j { 0.1 } else { 0.0 }
        });
        let g: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
        let fvp = |v: &[f64], out: &mut [f64]| {
            for (i, o) in out.iter_mut().enumerate() {
                *o = (0..n).map(|j| f[(i, j)] * v[j]).sum();
            }
        };
        let w = conjugate_gradient(fvp, &g, 0.0, 50, 1e-30).x;
        for delta in [1e-3, 0.01, 0.5] {
            let wfw = fisher_norm_sq(fvp, &w);
            let alpha = StepRule::Kl { kl_target: delta }.step_size(wfw).unwrap();
            let step: Vec<f64> = w.iter().map(|x| alpha * x).collect();
            let quad = 0.5 * fisher_norm_sq(fvp, &step);
            assert!((quad - delta).abs() < 1e-14 * delta, "{quad} vs {delta}");
            assert!((predicted_kl(alpha, wfw) - delta).abs() < 1e-14 * delta);
        }
    }

    /// T11: on LQR batch states, the exact mean Gaussian KL after the KL-normalised natural
    /// step is within 10% of δ = 1e-3 (the analytic `F̄ = mean diag(x²/σ², 2)`).
    #[test]
    fn t11_measured_mean_kl_is_close_to_target() {
        let l = ScalarLqr::t5();
        let (k, s) = (-0.5, 0.5f64.ln());
        let mut rng = Rng::new(111, Stream::Env, 0);
        let mut xs = Vec::new();
        for _ in 0..50 {
            let ep = l.rollout(k, s, rng.normal(), 60, &mut rng);
            xs.extend_from_slice(&ep.x[..60]);
        }
        let nf = xs.len() as f64;
        let fkk = xs.iter().map(|x| x * x).sum::<f64>() / nf * (-2.0 * s).exp();
        let w = l.natural_gradient(k, s.exp());
        let wfw = fkk * w[0] * w[0] + 2.0 * w[1] * w[1];
        let delta = 1e-3;
        let alpha = kl_step_size(wfw, delta).unwrap();
        let (k2, s2) = (k + alpha * w[0], s + alpha * w[1]);
        let kl = xs
            .iter()
            .map(|&x| gaussian_kl(k * x, s, k2 * x, s2))
            .sum::<f64>()
            / nf;
        assert!(
            (kl - delta).abs() < 0.1 * delta,
            "mean KL {kl} vs δ = {delta}"
        );
    }

    /// T11: scaling every reward by c > 0 leaves Δ unchanged when the critic is linear in the
    /// rewards (LSTD(λ) V → TD errors → GAE → damped CG from 0 → KL step). c = 8 gives the same
    /// bits; c = 3.7 agrees to 1e-12.
    #[test]
    fn t11_step_is_invariant_to_reward_scale() {
        let l = ScalarLqr {
            sigma_w: 0.3,
            ..ScalarLqr::t5()
        };
        let (k, s, gamma, lam) = (-0.5, 0.5f64.ln(), 0.9, 0.95);
        let mut rng = Rng::new(112, Stream::Env, 0);
        let eps: Vec<_> = (0..30)
            .map(|_| {
                l.rollout(k, s, rng.normal(), 40, &mut rng)
                    .rows(StepEnd::Truncated)
            })
            .collect();
        let step_for = |c: f64| -> Vec<f64> {
            let scaled: Vec<_> = eps
                .iter()
                .map(|r| {
                    let mut r = r.clone();
                    r.rewards.iter_mut().for_each(|x| *x *= c);
                    r
                })
                .collect();
            let mut critic = LstdV::new(2);
            for r in &scaled {
                critic
                    .accumulate_segment(&r.value_segment(), gamma, lam)
                    .unwrap();
            }
            let v = critic.solve(1e-6).unwrap();
            let mut adv = Vec::new();
            let mut psi = Mat::zeros(30 * 40, 2);
            for (e, r) in scaled.iter().enumerate() {
                let delta = td_errors(&v, &r.value_segment(), gamma).unwrap();
                let mut gae = vec![0.0; 40];
                let mut acc = 0.0;
                for t in (0..40).rev() {
                    acc = delta[t] + gamma * lam * acc;
                    gae[t] = acc;
                }
                adv.extend(gae);
                for t in 0..40 {
                    psi[(e * 40 + t, 0)] = r.psi[(t, 0)];
                    psi[(e * 40 + t, 1)] = r.psi[(t, 1)];
                }
            }
            let g = compatible_gradient(psi.as_ref(), &adv).unwrap();
            let rho = 1e-3;
            let fvp = |v: &[f64], out: &mut [f64]| {
                sampled_fisher_product(psi.as_ref(), v, out);
                out.iter_mut().zip(v).for_each(|(o, x)| *o += rho * x);
            };
            let w = conjugate_gradient(fvp, &g, rho, 10, 1e-10).x;
            let alpha = kl_step_size(fisher_norm_sq(fvp, &w), 0.01).unwrap();
            w.iter().map(|x| alpha * x).collect()
        };
        let base = step_for(1.0);
        assert_eq!(step_for(8.0), base);
        let other = step_for(3.7);
        assert!(other
            .iter()
            .zip(&base)
            .all(|(a, b)| (a - b).abs() < 1e-12 * b.abs()));
    }

    /// Guards: broken curvature is an error, zero curvature gives a zero step, bad targets are
    /// rejected; the fixed rule ignores wᵀFw.
    #[test]
    fn step_guards() {
        assert!(matches!(
            kl_step_size(-1.0, 0.01),
            Err(NacError::BadCurvature { .. })
        ));
        assert!(matches!(
            kl_step_size(f64::NAN, 0.01),
            Err(NacError::BadCurvature { .. })
        ));
        assert!(matches!(
            kl_step_size(f64::INFINITY, 0.01),
            Err(NacError::BadCurvature { .. })
        ));
        assert_eq!(kl_step_size(0.0, 0.01), Ok(0.0));
        assert!(matches!(
            kl_step_size(1.0, 0.0),
            Err(NacError::InvalidParameter {
                name: "kl_target",
                ..
            })
        ));
        assert_eq!(kl_step_size(2.0, 0.01), Ok(0.1));
        assert_eq!(StepRule::Fixed { lr: 0.05 }.step_size(f64::NAN), Ok(0.05));
        assert!(StepRule::Fixed { lr: -1.0 }.step_size(1.0).is_err());
    }
}
