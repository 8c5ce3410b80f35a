//! NAC-LSTD-Q(λ) across rollouts (`docs/nac.md` §3.3–3.5): the statistics `A`, `b`, one open
//! trace per env, the angle test, and the steps since the actor last moved.
//!
//! Rows are accumulated per env in two fixed groups of envs (one accumulator each, run on two
//! threads when allowed, [`join`]), then added to the running statistics group 0 first.

use faer::MatRef;

use crate::parallel::join;

use super::basis::Basis;
use super::lstdq::{AngleTest, LstdQ};
use super::segments::EnvRows;
use super::NacError;

/// What LSTD-Q(λ) carries between rollouts.
#[derive(Clone, Debug)]
pub(crate) struct LstdqState {
    /// `A`, `b` with `d = m + n_θ`, scaled by β after each actor update.
    pub acc: LstdQ,
    /// `[envs, d]`: each env's open eligibility trace.
    pub traces: Vec<f64>,
    pub angle: AngleTest,
    /// Env steps accumulated since the actor last moved.
    pub since_update: u64,
}

impl LstdqState {
    pub(crate) fn new(m: usize, n: usize, envs: usize, angle: AngleTest) -> LstdqState {
        LstdqState {
            acc: LstdQ::new(m, n),
            traces: vec![0.0; envs * (m + n)],
            angle,
            since_update: 0,
        }
    }

    /// Adds rows `t0..t1` of every env. `rows[e]` are env `e`'s features for the whole rollout
    /// (`T` rows), `psi` its scores in env-major order (`(envs·T) × n_θ`).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn accumulate(
        &mut self,
        rows: &[EnvRows],
        psi: MatRef<'_, f64>,
        steps: usize,
        t0: usize,
        t1: usize,
        gamma: f64,
        trace_decay: f64,
        parallel: bool,
    ) -> Result<(), NacError> {
        let (m, n) = self.acc.dims();
        let d = m + n;
        let envs = rows.len();
        let split = envs.div_ceil(2);
        let (tr0, tr1) = self.traces.split_at_mut(split * d);
        let group = |first: usize, traces: &mut [f64]| -> Result<LstdQ, NacError> {
            let mut acc = LstdQ::new(m, n);
            for (i, trace) in traces.chunks_exact_mut(d).enumerate() {
                let e = first + i;
                let r = &rows[e];
                let len = t1 - t0;
                let seg = super::lstdq::Segment {
                    phi: r.phi.as_ref().subrows(t0, len),
                    psi: psi.subrows(e * steps + t0, len),
                    rewards: &r.rewards[t0..t1],
                    next_phi: r.next_phi.as_ref().subrows(t0, len),
                    ends: &r.ends[t0..t1],
                    episode_start: false,
                };
                acc.accumulate_segment_with_trace(&seg, trace, gamma, trace_decay)?;
            }
            Ok(acc)
        };
        let two = parallel && !tr1.is_empty();
        let (a, b) = join(two, || group(0, tr0), || group(split, tr1));
        self.acc.merge(&a?)?;
        self.acc.merge(&b?)?;
        self.since_update += ((t1 - t0) * envs) as u64;
        Ok(())
    }

    /// After an actor update: statistics and traces times β, a fresh angle test.
    pub(crate) fn forget(&mut self, beta: f64) -> Result<(), NacError> {
        self.acc.forget(beta)?;
        self.traces.iter_mut().for_each(|z| *z *= beta);
        self.angle.reset();
        self.since_update = 0;
        Ok(())
    }

    /// Whether there is anything a checkpoint must keep (β = 0 after an update leaves nothing).
    pub(crate) fn holds_data(&self) -> bool {
        self.acc.rows() > 0 || self.traces.iter().any(|&z| z != 0.0) || self.since_update > 0
    }
}

/// Accumulates the state-value LSTD(λ) of §6 (`critic = "lstd"`: `LstdQ` with no ψ block) over
/// a whole rollout, in two fixed env groups, fresh traces at the rollout start.
pub(crate) fn lstd_v(
    rows: &[EnvRows],
    m: usize,
    gamma: f64,
    lambda: f64,
    parallel: bool,
) -> Result<LstdQ, NacError> {
    let envs = rows.len();
    let split = envs.div_ceil(2);
    let group = |es: std::ops::Range<usize>| -> Result<LstdQ, NacError> {
        let mut acc = LstdQ::new(m, 0);
        for e in es {
            let r = &rows[e];
            let t = r.rewards.len();
            let empty = MatRef::from_column_major_slice(&[], t, 0);
            let mut seg = r.segment(empty);
            seg.episode_start = true;
            let mut trace = vec![0.0; m];
            acc.accumulate_segment_with_trace(&seg, &mut trace, gamma, gamma * lambda)?;
        }
        Ok(acc)
    };
    let two = parallel && split < envs;
    let (a, b) = join(two, || group(0..split), || group(split..envs));
    let mut acc = a?;
    acc.merge(&b?)?;
    Ok(acc)
}

/// Features of every env of a rollout, built in two fixed env groups.
pub(crate) fn env_rows(
    basis: &Basis,
    r: &crate::algo::rollout::Rollout,
    rewards: &[f64],
    horizon: usize,
    parallel: bool,
) -> Vec<EnvRows> {
    let envs = r.envs;
    let split = envs.div_ceil(2);
    let group = |es: std::ops::Range<usize>| -> Vec<EnvRows> {
        es.map(|e| EnvRows::new(basis, r, rewards, e, 0..r.steps, horizon))
            .collect()
    };
    let two = parallel && split < envs;
    let (mut a, b) = join(two, || group(0..split), || group(split..envs));
    a.extend(b);
    a
}
