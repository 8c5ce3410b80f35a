//! eNAC across rollouts (`docs/nac.md` §4): complete episodes are collected until there are
//! enough for one regression `R_e ≈ Ψ_eᵀ w + J (+ φ(x₀)ᵀc)`.
//!
//! Only episodes that start under the current policy count: each env's open episode is summed as
//! it goes (across rollouts while the policy stays the same) and dropped when the actor moves.
//! Episodes are recorded in env order within a rollout, so the regression does not depend on
//! thread timing.

use faer::MatRef;

use super::enac::{enac_solve, EnacSolution};
use super::NacError;
use crate::algo::rollout::Rollout;

/// Finished episodes waiting for the next update, and each env's open one.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct EnacState {
    pub n: usize,
    pub k: usize,
    /// Row-major `M × n`: `Ψ_e = Σ_t γ^t ψ_t`.
    pub psi_sums: Vec<f64>,
    /// `M`: `R_e = Σ_t γ^t r_t`.
    pub returns: Vec<f64>,
    /// Row-major `M × k`: the start features of each episode.
    pub extra: Vec<f64>,
    /// `[envs]`: whether the env's open episode started under the current policy.
    pub open_valid: Vec<bool>,
    /// `[envs, n]`, `[envs]`, `[envs]`, `[envs, k]`: the open episodes' partial sums, their
    /// `γ^t`, and their start features.
    pub open_psi: Vec<f64>,
    pub open_return: Vec<f64>,
    pub open_discount: Vec<f64>,
    pub open_extra: Vec<f64>,
}

impl EnacState {
    pub(crate) fn new(n: usize, k: usize, envs: usize) -> EnacState {
        EnacState {
            n,
            k,
            psi_sums: Vec::new(),
            returns: Vec::new(),
            extra: Vec::new(),
            open_valid: vec![false; envs],
            open_psi: vec![0.0; envs * n],
            open_return: vec![0.0; envs],
            open_discount: vec![1.0; envs],
            open_extra: vec![0.0; envs * k],
        }
    }

    /// Finished episodes collected.
    pub(crate) fn episodes(&self) -> usize {
        self.returns.len()
    }

    /// Adds a rollout: `psi` holds its scores in env-major order (`(envs·T) × n`), `rewards`
    /// `[T·N]`; `start(k, out)` writes the start features (length `k`) of sample `k`.
    pub(crate) fn push_rollout(
        &mut self,
        r: &Rollout,
        rewards: &[f64],
        psi: MatRef<'_, f64>,
        gamma: f64,
        mut start: impl FnMut(usize, &mut [f64]),
    ) {
        let (n, k, steps) = (self.n, self.k, r.steps);
        for e in 0..r.envs {
            for t in 0..steps {
                let s = t * r.envs + e;
                if r.time[s] == 0 {
                    self.open_valid[e] = true;
                    self.open_psi[e * n..(e + 1) * n].fill(0.0);
                    self.open_return[e] = 0.0;
                    self.open_discount[e] = 1.0;
                    start(s, &mut self.open_extra[e * k..(e + 1) * k]);
                }
                if self.open_valid[e] {
                    let disc = self.open_discount[e];
                    for (j, p) in self.open_psi[e * n..(e + 1) * n].iter_mut().enumerate() {
                        *p += disc * psi[(e * steps + t, j)];
                    }
                    self.open_return[e] += disc * rewards[s];
                    self.open_discount[e] = disc * gamma;
                }
                if r.terminated[s] || r.truncated[s] {
                    if self.open_valid[e] {
                        self.psi_sums
                            .extend_from_slice(&self.open_psi[e * n..(e + 1) * n]);
                        self.returns.push(self.open_return[e]);
                        self.extra
                            .extend_from_slice(&self.open_extra[e * k..(e + 1) * k]);
                    }
                    self.open_valid[e] = false;
                }
            }
        }
    }

    /// The regression on the collected episodes.
    pub(crate) fn solve(&self) -> Result<EnacSolution, NacError> {
        let m = self.episodes();
        let psi = MatRef::from_row_major_slice(&self.psi_sums, m, self.n);
        let extra = (self.k > 0).then(|| MatRef::from_row_major_slice(&self.extra, m, self.k));
        enac_solve(psi, &self.returns, extra)
    }

    /// After an actor update: the collected episodes are used up and the open ones belong to the
    /// old policy.
    pub(crate) fn clear(&mut self) {
        self.psi_sums.clear();
        self.returns.clear();
        self.extra.clear();
        self.open_valid.fill(false);
    }
}
