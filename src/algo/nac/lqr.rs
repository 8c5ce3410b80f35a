//! Test support: the scalar Gaussian and the scalar LQR with a linear-Gaussian policy, in closed
//! form (`docs/nac.md` §8 T1 and T5). These are the analytic oracles the NAC estimators are
//! checked against; they are public so integration tests can use them too.
//!
//! System: `x_{t+1} = a x_t + b u_t + σ_w ε_t`, reward `r = −(q x² + R u²)`, policy
//! `u ~ N(k x, σ²)` with parameters `θ = (k, s = log σ)`, discount γ, closed loop `c = a + b k`
//! with `γ c² < 1`. Then (T5)
//!
//! ```text
//! P(k) = (q + R k²) / (1 − γ c²),   V(x) = −P x² − C,   C = [σ²(R + γ b² P) + γ P σ_w²] / (1 − γ)
//! A(x, u) = α₁ (u − kx) x + α₂ ((u − kx)² − σ²),  α₁ = −2(R k + γ b c P),  α₂ = −(R + γ b² P)
//! w = (α₁ σ², α₂ σ²)     (A = ψᵀw exactly: the advantage is compatible)
//! ```

use faer::Mat;

use super::lstdq::{Segment, StepEnd, ValueSegment};
use crate::rng::Rng;

/// `log N(u; μ, σ²)` with `σ = exp(s)`.
pub(crate) fn gaussian_log_density(u: f64, mu: f64, s: f64) -> f64 {
    let z = (u - mu) * (-s).exp();
    -0.5 * z * z - s - 0.5 * (std::f64::consts::TAU).ln()
}

/// Score of `N(μ, σ²)` in `(μ, s = log σ)`: `[(u−μ)/σ², (u−μ)²/σ² − 1]` (§1, §8 T1).
pub(crate) fn gaussian_score(u: f64, mu: f64, s: f64) -> [f64; 2] {
    let inv_var = (-2.0 * s).exp();
    let e = u - mu;
    [e * inv_var, e * e * inv_var - 1.0]
}

/// Diagonal of the Fisher information of `N(μ, σ²)` in `(μ, s)`: `[1/σ², 2]`.
pub(crate) fn gaussian_fisher(s: f64) -> [f64; 2] {
    [(-2.0 * s).exp(), 2.0]
}

/// `KL(N(μ, σ²) ‖ N(μ', σ'²)) = log(σ'/σ) + (σ² + (μ−μ')²)/(2σ'²) − ½` with `σ = e^s`,
/// `σ' = e^{s'}` (§1).
pub(crate) fn gaussian_kl(mu: f64, s: f64, mu2: f64, s2: f64) -> f64 {
    let var = (2.0 * s).exp();
    let var2 = (2.0 * s2).exp();
    (s2 - s) + (var + (mu - mu2).powi(2)) / (2.0 * var2) - 0.5
}

/// Score of the linear-Gaussian policy `u ~ N(kx, σ²)` in `θ = (k, s)`:
/// `ψ = [(u − kx) x / σ², (u − kx)²/σ² − 1]`.
pub(crate) fn linear_gaussian_score(x: f64, u: f64, k: f64, s: f64) -> [f64; 2] {
    let [dmu, ds] = gaussian_score(u, k * x, s);
    [dmu * x, ds]
}

/// The scalar LQR of §8 T5 (fields as in the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct ScalarLqr {
    /// Open-loop gain `a`.
    pub a: f64,
    /// Control gain `b`.
    pub b: f64,
    /// State cost `q`.
    pub q: f64,
    /// Control cost `R`.
    pub r: f64,
    /// Discount γ.
    pub gamma: f64,
    /// Process noise standard deviation `σ_w`.
    pub sigma_w: f64,
}

impl ScalarLqr {
    /// The T5 system: `a = b = q = R = 1`, `γ = 0.9`, `σ_w = 0`.
    pub(crate) fn t5() -> Self {
        ScalarLqr {
            a: 1.0,
            b: 1.0,
            q: 1.0,
            r: 1.0,
            gamma: 0.9,
            sigma_w: 0.0,
        }
    }

    /// The T12 system: as [`ScalarLqr::t5`] with `a = 0.9` (open-loop stable).
    pub(crate) fn t12() -> Self {
        ScalarLqr {
            a: 0.9,
            ..Self::t5()
        }
    }

    /// Closed-loop gain `c = a + b k`.
    pub(crate) fn closed_loop(&self, k: f64) -> f64 {
        self.a + self.b * k
    }

    /// `γ c² < 1`: the discounted cost is finite.
    pub(crate) fn is_stable(&self, k: f64) -> bool {
        self.gamma * self.closed_loop(k).powi(2) < 1.0
    }

    /// `P(k) = (q + R k²) / (1 − γ c²)` (∞ if unstable).
    pub(crate) fn p(&self, k: f64) -> f64 {
        if !self.is_stable(k) {
            return f64::INFINITY;
        }
        (self.q + self.r * k * k) / (1.0 - self.gamma * self.closed_loop(k).powi(2))
    }

    /// `C(k, σ) = [σ²(R + γ b² P) + γ P σ_w²] / (1 − γ)`.
    pub(crate) fn c(&self, k: f64, sigma: f64) -> f64 {
        let p = self.p(k);
        (sigma * sigma * (self.r + self.gamma * self.b * self.b * p)
            + self.gamma * p * self.sigma_w * self.sigma_w)
            / (1.0 - self.gamma)
    }

    /// `V(x) = −P x² − C`.
    pub(crate) fn value(&self, x: f64, k: f64, sigma: f64) -> f64 {
        -self.p(k) * x * x - self.c(k, sigma)
    }

    /// `J = E[V(x_0)] = −P m₀ − C` with `m₀ = E[x₀²]`.
    pub(crate) fn j(&self, k: f64, sigma: f64, m0: f64) -> f64 {
        -self.p(k) * m0 - self.c(k, sigma)
    }

    /// `(α₁, α₂) = (−2(R k + γ b c P), −(R + γ b² P))`.
    pub(crate) fn advantage_coeffs(&self, k: f64) -> (f64, f64) {
        let p = self.p(k);
        (
            -2.0 * (self.r * k + self.gamma * self.b * self.closed_loop(k) * p),
            -(self.r + self.gamma * self.b * self.b * p),
        )
    }

    /// `A(x, u) = α₁ (u − kx) x + α₂ ((u − kx)² − σ²)`.
    pub(crate) fn advantage(&self, x: f64, u: f64, k: f64, sigma: f64) -> f64 {
        let (a1, a2) = self.advantage_coeffs(k);
        let e = u - k * x;
        a1 * e * x + a2 * (e * e - sigma * sigma)
    }

    /// The natural gradient `w = F⁻¹∇J = (α₁σ², α₂σ²)` in `θ = (k, s)`.
    pub(crate) fn natural_gradient(&self, k: f64, sigma: f64) -> [f64; 2] {
        let (a1, a2) = self.advantage_coeffs(k);
        [a1 * sigma * sigma, a2 * sigma * sigma]
    }

    /// Discounted state second moment `M = (m₀ + γ(b²σ² + σ_w²)/(1−γ)) / (1 − γc²)`.
    pub(crate) fn state_weight(&self, k: f64, sigma: f64, m0: f64) -> f64 {
        let g = self.gamma;
        (m0 + g * (self.b * self.b * sigma * sigma + self.sigma_w * self.sigma_w) / (1.0 - g))
            / (1.0 - g * self.closed_loop(k).powi(2))
    }

    /// Vanilla gradient `∇J = (−2M(Rk + γbcP), −2σ²(R + γb²P)/(1 − γ))` in `(k, s)`.
    pub(crate) fn vanilla_gradient(&self, k: f64, sigma: f64, m0: f64) -> [f64; 2] {
        let p = self.p(k);
        let m = self.state_weight(k, sigma, m0);
        [
            -2.0 * m * (self.r * k + self.gamma * self.b * self.closed_loop(k) * p),
            -2.0 * sigma * sigma * (self.r + self.gamma * self.b * self.b * p) / (1.0 - self.gamma),
        ]
    }

    /// Diagonal of the unnormalised discounted Fisher `F = diag(M/σ², 2/(1−γ))`.
    pub(crate) fn fisher(&self, k: f64, sigma: f64, m0: f64) -> [f64; 2] {
        [
            self.state_weight(k, sigma, m0) / (sigma * sigma),
            2.0 / (1.0 - self.gamma),
        ]
    }

    /// The optimal gain `k*` (σ-independent), by policy iteration from the dead-beat gain
    /// `k = −a/b`: `k ← −γ a b P(k) / (R + γ b² P(k))`.
    pub(crate) fn optimal_k(&self) -> f64 {
        let mut k = -self.a / self.b;
        for _ in 0..200 {
            let p = self.p(k);
            let next =
                -self.gamma * self.a * self.b * p / (self.r + self.gamma * self.b * self.b * p);
            if (next - k).abs() < 1e-16 {
                return next;
            }
            k = next;
        }
        k
    }

    /// `P* = P(k*)`.
    pub(crate) fn optimal_p(&self) -> f64 {
        self.p(self.optimal_k())
    }

    /// `r(x, u) = −(q x² + R u²)`.
    pub(crate) fn reward(&self, x: f64, u: f64) -> f64 {
        -(self.q * x * x + self.r * u * u)
    }

    /// Samples one episode of `horizon` steps from `x0` under `u ~ N(kx, σ²)`, `σ = e^s`,
    /// drawing the action noise then (if `σ_w > 0`) the process noise from `rng` at each step.
    pub(crate) fn rollout(
        &self,
        k: f64,
        s: f64,
        x0: f64,
        horizon: usize,
        rng: &mut Rng,
    ) -> LqrEpisode {
        let sigma = s.exp();
        let mut x = Vec::with_capacity(horizon + 1);
        let mut u = Vec::with_capacity(horizon);
        let mut r = Vec::with_capacity(horizon);
        x.push(x0);
        for t in 0..horizon {
            let ut = k * x[t] + sigma * rng.normal();
            let noise = if self.sigma_w > 0.0 {
                rng.normal()
            } else {
                0.0
            };
            r.push(self.reward(x[t], ut));
            x.push(self.a * x[t] + self.b * ut + self.sigma_w * noise);
            u.push(ut);
        }
        LqrEpisode { k, s, x, u, r }
    }
}

/// One sampled LQR episode: `x` has `H + 1` states, `u` and `r` have `H` entries.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct LqrEpisode {
    /// Policy gain used.
    pub k: f64,
    /// Policy log-std used.
    pub s: f64,
    /// States `x_0 … x_H`.
    pub x: Vec<f64>,
    /// Actions `u_0 … u_{H−1}` (unclipped).
    pub u: Vec<f64>,
    /// Rewards `r_0 … r_{H−1}`.
    pub r: Vec<f64>,
}

/// LSTD inputs built from an [`LqrEpisode`] with the exact basis `φ(x) = [x², 1]` and the scores
/// `ψ = linear_gaussian_score`; borrow them with [`LqrRows::segment`].
#[derive(Clone, Debug)]
pub(crate) struct LqrRows {
    /// `H × 2`: `[x_t², 1]`.
    pub phi: Mat<f64>,
    /// `H × 2`: `ψ(x_t, u_t)`.
    pub psi: Mat<f64>,
    /// `H × 2`: `[x_{t+1}², 1]`.
    pub next_phi: Mat<f64>,
    /// `H` rewards.
    pub rewards: Vec<f64>,
    /// `Continue` except the last row, which is `last`.
    pub ends: Vec<StepEnd>,
}

impl LqrEpisode {
    /// The episode as LSTD rows whose last row ends with `last` (`Truncated` = bootstrap at the
    /// cut, the correct choice for a horizon limit; `Terminal` = the §8 T6 negative control).
    pub(crate) fn rows(&self, last: StepEnd) -> LqrRows {
        let h = self.u.len();
        let mut ends = vec![StepEnd::Continue; h];
        if let Some(e) = ends.last_mut() {
            *e = last;
        }
        LqrRows {
            phi: Mat::from_fn(
                h,
                2,
                |t, j| if j == 0 { self.x[t] * self.x[t] } else { 1.0 },
            ),
            psi: Mat::from_fn(h, 2, |t, j| {
                linear_gaussian_score(self.x[t], self.u[t], self.k, self.s)[j]
            }),
            next_phi: Mat::from_fn(h, 2, |t, j| {
                if j == 0 {
                    self.x[t + 1] * self.x[t + 1]
                } else {
                    1.0
                }
            }),
            rewards: self.r.clone(),
            ends,
        }
    }
}

impl LqrRows {
    /// The rows as an LSTD-Q segment starting an episode.
    pub(crate) fn segment(&self) -> Segment<'_> {
        Segment {
            phi: self.phi.as_ref(),
            psi: self.psi.as_ref(),
            rewards: &self.rewards,
            next_phi: self.next_phi.as_ref(),
            ends: &self.ends,
            episode_start: true,
        }
    }

    /// The rows as an LSTD(λ) value segment starting an episode.
    pub(crate) fn value_segment(&self) -> ValueSegment<'_> {
        ValueSegment {
            phi: self.phi.as_ref(),
            rewards: &self.rewards,
            next_phi: self.next_phi.as_ref(),
            ends: &self.ends,
            episode_start: true,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;

    fn rel_close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * b.abs().max(1e-300)
    }

    /// T1: the score equals central differences of log π (step 1e-5: truncation error
    /// ~h²·|f'''|, rounding ~1e-16·|f|/h; tolerance 1e-8·(1 + |ψ|)).
    #[test]
    fn t1_gaussian_score_matches_finite_differences() {
        let h = 1e-5;
        for &(u, mu, s) in &[(0.7, 0.3, -0.69), (-1.2, 0.4, 0.3), (2.5, -1.0, -1.5)] {
            let [dmu, ds] = gaussian_score(u, mu, s);
            let fd_mu = (gaussian_log_density(u, mu + h, s) - gaussian_log_density(u, mu - h, s))
                / (2.0 * h);
            let fd_s = (gaussian_log_density(u, mu, s + h) - gaussian_log_density(u, mu, s - h))
                / (2.0 * h);
            assert!(
                (dmu - fd_mu).abs() < 1e-8 * (1.0 + dmu.abs()),
                "{dmu} vs {fd_mu}"
            );
            assert!(
                (ds - fd_s).abs() < 1e-8 * (1.0 + ds.abs()),
                "{ds} vs {fd_s}"
            );
        }
        // Linear-Gaussian policy: derivative in k through μ = kx.
        let (x, u, k, s) = (1.3, -0.2, -0.5, 0.5f64.ln());
        let [dk, ds] = linear_gaussian_score(x, u, k, s);
        let fd_k = (gaussian_log_density(u, (k + h) * x, s)
            - gaussian_log_density(u, (k - h) * x, s))
            / (2.0 * h);
        let fd_s = (gaussian_log_density(u, k * x, s + h) - gaussian_log_density(u, k * x, s - h))
            / (2.0 * h);
        assert!((dk - fd_k).abs() < 1e-8 && (ds - fd_s).abs() < 1e-8);
    }

    /// T1: `E[ψ] = 0` and `E[ψψᵀ] = F = diag(1/σ², 2)` by Monte Carlo, 1e5 seeded samples,
    /// each within 5 standard errors (estimated from the same samples).
    #[test]
    fn t1_score_mean_zero_and_covariance_is_fisher() {
        let (mu, s) = (0.3, 0.5f64.ln());
        let sigma = s.exp();
        let n = 100_000;
        let mut rng = Rng::new(11, Stream::Env, 0);
        // Columns: ψ_μ, ψ_s, ψ_μ², ψ_μψ_s, ψ_s².
        let mut sum = [0.0; 5];
        let mut sum2 = [0.0; 5];
        for _ in 0..n {
            let u = mu + sigma * rng.normal();
            let [a, b] = gaussian_score(u, mu, s);
            let v = [a, b, a * a, a * b, b * b];
            for i in 0..5 {
                sum[i] += v[i];
                sum2[i] += v[i] * v[i];
            }
        }
        let nf = n as f64;
        let [f_mu, f_s] = gaussian_fisher(s);
        let expected = [0.0, 0.0, f_mu, 0.0, f_s];
        for i in 0..5 {
            let mean = sum[i] / nf;
            let se = ((sum2[i] / nf - mean * mean) / nf).sqrt();
            assert!(
                (mean - expected[i]).abs() < 5.0 * se,
                "moment {i}: {mean} vs {} (se {se})",
                expected[i]
            );
        }
    }

    /// T1: `KL(θ‖θ+Δ) = ½ΔᵀFΔ + O(Δ³)`: the error shrinks ~8× when Δ halves.
    #[test]
    fn t1_kl_is_half_fisher_quadratic_to_second_order() {
        let (mu, s) = (0.3, 0.5f64.ln());
        let [f_mu, f_s] = gaussian_fisher(s);
        let err = |eps: f64| {
            let (dm, ds) = (0.7 * eps, -0.4 * eps);
            let kl = gaussian_kl(mu, s, mu + dm, s + ds);
            kl - 0.5 * (f_mu * dm * dm + f_s * ds * ds)
        };
        let (e1, e2) = (err(1e-2), err(5e-3));
        let ratio = e1 / e2;
        assert!((6.0..10.0).contains(&ratio), "third-order ratio {ratio}");
        assert!(e1.abs() < 10.0 * 1e-6);
        assert_eq!(gaussian_kl(mu, s, mu, s), 0.0);
    }

    /// T5: the closed-form numbers of docs/nac.md §8 T5 (a = b = q = R = 1, γ = 0.9, k = −0.5, σ = 0.5,
    /// m₀ = 1, σ_w = 0), to 1e-13 relative.
    #[test]
    fn t5_closed_form_numbers() {
        let l = ScalarLqr::t5();
        let (k, sigma, m0) = (-0.5, 0.5, 1.0);
        let tol = 1e-13;
        assert!(rel_close(l.p(k), 50.0 / 31.0, tol));
        assert!(rel_close(l.c(k, sigma), 190.0 / 31.0, tol));
        assert!(rel_close(l.j(k, sigma, m0), -240.0 / 31.0, tol));
        let w = l.natural_gradient(k, sigma);
        assert!(rel_close(w[0], -7.0 / 62.0, tol) && rel_close(w[1], -19.0 / 31.0, tol));
        assert!((w[0] - -0.11290323).abs() < 5e-9 && (w[1] - -0.61290323).abs() < 5e-9);
        let g = l.vanilla_gradient(k, sigma, m0);
        assert!(rel_close(g[0], -1820.0 / 961.0, tol) && rel_close(g[1], -380.0 / 31.0, tol));
        let f = l.fisher(k, sigma, m0);
        assert!(rel_close(f[0], 520.0 / 31.0, tol) && rel_close(f[1], 20.0, tol));
        // F⁻¹∇J = w.
        assert!(rel_close(g[0] / f[0], w[0], tol) && rel_close(g[1] / f[1], w[1], tol));
        // Optimum.
        let p_star = (4.0 + 106f64.sqrt()) / 9.0;
        assert!(rel_close(l.optimal_p(), p_star, 1e-12));
        assert!((l.optimal_k() - -0.5884033).abs() < 5e-8);
        assert!(rel_close(
            l.optimal_k(),
            -0.9 * p_star / (1.0 + 0.9 * p_star),
            1e-12
        ));
        assert!(l.natural_gradient(l.optimal_k(), sigma)[0].abs() < 1e-13);
        // T12 system.
        let l12 = ScalarLqr::t12();
        assert!((l12.optimal_k() - -0.5110555).abs() < 5e-8);
        assert!((l12.optimal_p() - 1.4599500).abs() < 5e-8);
    }

    /// T5, independently of the formulas' derivation: the Bellman identity
    /// `r + γ E[V(x')] − V(x) = A(x, u) = ψᵀw` holds pointwise (1e-12), and the vanilla gradient
    /// matches central differences of the closed-form `J` (1e-7 relative), for several
    /// `(k, σ, m₀, σ_w)`; `F⁻¹∇J = w` for all of them.
    #[test]
    fn t5_bellman_identity_and_gradient_by_finite_differences() {
        let mut rng = Rng::new(5, Stream::Env, 0);
        for &(k, sigma, m0, sigma_w, a) in &[
            (-0.5, 0.5, 1.0, 0.0, 1.0),
            (-0.3, 0.8, 2.0, 0.3, 1.0),
            (0.1, 0.2, 0.5, 0.1, 0.9),
        ] {
            let l = ScalarLqr {
                a,
                sigma_w,
                ..ScalarLqr::t5()
            };
            let s = f64::ln(sigma);
            let w = l.natural_gradient(k, sigma);
            for _ in 0..20 {
                let x = 2.0 * rng.normal();
                let u = k * x + sigma * rng.normal();
                let mean_next = l.a * x + l.b * u;
                let ev_next = -l.p(k) * (mean_next * mean_next + sigma_w * sigma_w) - l.c(k, sigma);
                let td = l.reward(x, u) + l.gamma * ev_next - l.value(x, k, sigma);
                let adv = l.advantage(x, u, k, sigma);
                let psi = linear_gaussian_score(x, u, k, s);
                let compat = psi[0] * w[0] + psi[1] * w[1];
                assert!(
                    (td - adv).abs() < 1e-12 * (1.0 + adv.abs()),
                    "{td} vs {adv}"
                );
                assert!(
                    (compat - adv).abs() < 1e-12 * (1.0 + adv.abs()),
                    "{compat} vs {adv}"
                );
            }
            let h = 1e-6;
            let g = l.vanilla_gradient(k, sigma, m0);
            let fd_k = (l.j(k + h, sigma, m0) - l.j(k - h, sigma, m0)) / (2.0 * h);
            let fd_s = (l.j(k, (s + h).exp(), m0) - l.j(k, (s - h).exp(), m0)) / (2.0 * h);
            assert!(rel_close(g[0], fd_k, 1e-7), "{} vs {fd_k}", g[0]);
            assert!(rel_close(g[1], fd_s, 1e-7), "{} vs {fd_s}", g[1]);
            let f = l.fisher(k, sigma, m0);
            assert!(rel_close(g[0] / f[0], w[0], 1e-12) && rel_close(g[1] / f[1], w[1], 1e-12));
        }
    }
}
