//! From the `[T, N]` rollout to the per-env rows the dense NAC variants accumulate
//! (`docs/nac.md` §3.4, §3.5): state features `φ(x̄_t, τ_t)` with `τ = t / max_episode_steps`,
//! the next state's features, rewards, and how each step ended.
//!
//! Env `n` of the rollout is one contiguous stream of steps `k = t·N + n`, `t = 0..T`, that may
//! hold several episode ends. The last row of a stream is a batch boundary, passed as
//! [`StepEnd::Continue`] with the features of the observation the next rollout starts from, which
//! bootstraps it; a truncated row bootstraps on the final observation; a fall zeroes it.

use faer::Mat;

use super::basis::Basis;
use super::lstdq::{Segment, StepEnd};
use crate::algo::rollout::Rollout;

/// One env's rows of a rollout, with owned features.
pub(crate) struct EnvRows {
    /// `T × m`: `φ(x̄_t, τ_t)`.
    pub phi: Mat<f64>,
    /// `T × m`: `φ(x̄_{t+1}, τ_t + 1/H)`.
    pub next_phi: Mat<f64>,
    pub rewards: Vec<f64>,
    pub ends: Vec<StepEnd>,
}

impl EnvRows {
    /// The features of env `env`'s rows `t0..t1` of `r`, with `rewards` `[T·N]` (scaled as the
    /// learner sees them) and episodes of at most `horizon` steps.
    pub(crate) fn new(
        basis: &Basis,
        r: &Rollout,
        rewards: &[f64],
        env: usize,
        rows: std::ops::Range<usize>,
        horizon: usize,
    ) -> EnvRows {
        let (n, od, m) = (r.envs, basis.obs_dim(), basis.dim());
        let len = rows.len();
        let mut phi = Mat::<f64>::zeros(len, m);
        let mut next_phi = Mat::<f64>::zeros(len, m);
        let mut row = vec![0.0; m];
        let (mut rw, mut ends) = (Vec::with_capacity(len), Vec::with_capacity(len));
        let h = horizon.max(1) as f64;
        for (i, t) in rows.enumerate() {
            let k = t * n + env;
            let tau = r.time[k] as f64 / h;
            basis.eval(&r.obs[k * od..(k + 1) * od], tau, &mut row);
            for (j, v) in row.iter().enumerate() {
                phi[(i, j)] = *v;
            }
            basis.eval(&r.next_obs[k * od..(k + 1) * od], tau + 1.0 / h, &mut row);
            for (j, v) in row.iter().enumerate() {
                next_phi[(i, j)] = *v;
            }
            rw.push(rewards[k]);
            ends.push(StepEnd::from_flags(r.terminated[k], r.truncated[k]));
        }
        EnvRows {
            phi,
            next_phi,
            rewards: rw,
            ends,
        }
    }

    /// The segment with scores `psi` (`T × n`, same rows), continuing the env's open trace.
    pub(crate) fn segment<'a>(&'a self, psi: faer::MatRef<'a, f64>) -> Segment<'a> {
        Segment {
            phi: self.phi.as_ref(),
            psi,
            rewards: &self.rewards,
            next_phi: self.next_phi.as_ref(),
            ends: &self.ends,
            episode_start: false,
        }
    }
}

/// Sample indices in env-major order (env 0's steps in time order, then env 1's, ...): the
/// order in which the dense variants want scores, so that each env's rows are contiguous.
pub(crate) fn env_major(steps: usize, envs: usize) -> Vec<usize> {
    (0..envs)
        .flat_map(|e| (0..steps).map(move |t| t * envs + e))
        .collect()
}
