//! NAC-LSTD-Q(λ) across rollouts (`docs/nac.md` §3.3–3.5): the statistics `A`, `b`, one open
//! trace per env, the angle test, and the steps since the actor last moved.
//!
//! Rows are accumulated per env in fixed groups of envs (two, or `[run] shards` when that is
//! more; one accumulator each, run on two threads when allowed and shared among MPI ranks),
//! then added to the running statistics in group order.

use std::ops::Range;

use faer::MatRef;

use crate::parallel::join;
use crate::sum::{parts, Split};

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

/// A block of rows of every env of a rollout, which [`LstdqState::accumulate`] adds in one go.
pub(crate) struct RowBlock<'a> {
    /// `rows[e]`: env `e`'s features for the whole rollout (`T` rows).
    pub(crate) rows: &'a [EnvRows],
    /// The scores of the whole rollout in env-major order (`(envs·T) × n_θ`).
    pub(crate) psi: MatRef<'a, f64>,
    /// `T`, the rollout's steps.
    pub(crate) steps: usize,
    /// The block's rows `t0..t1`.
    pub(crate) t: Range<usize>,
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

    /// Adds the rows of `block` of every env, with discount `gamma` and the trace's decay
    /// `trace_decay`; `parallel` and `split` say who adds which group of envs.
    pub(crate) fn accumulate(
        &mut self,
        block: &RowBlock<'_>,
        gamma: f64,
        trace_decay: f64,
        parallel: bool,
        split: Split<'_>,
    ) -> Result<(), NacError> {
        let (rows, psi, steps) = (block.rows, block.psi, block.steps);
        let (t0, t1) = (block.t.start, block.t.end);
        let (m, n) = self.acc.dims();
        let d = m + n;
        let envs = rows.len();
        // Never more groups than envs (but the two it always had).
        let groups = parts(envs, split.shards().max(2).min(envs.max(2)));
        let split = split.with_shards(groups.len());
        let traces = &self.traces;
        // A group's leaf: its statistics `A` (column-major), `b`, rows, then its envs' traces;
        // or one NaN when its accumulation failed.
        let group = |g: usize| -> Result<Vec<f64>, NacError> {
            let es = groups[g].clone();
            let mut tr = traces[es.start * d..es.end * d].to_vec();
            let mut acc = LstdQ::new(m, n);
            for (e, trace) in es.zip(tr.chunks_exact_mut(d)) {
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
            let mut leaf = acc.a_flat();
            leaf.extend_from_slice(acc.b());
            leaf.push(acc.rows() as f64);
            leaf.extend(tr);
            Ok(leaf)
        };
        let first_error = std::sync::Mutex::new(None);
        let leaves = split.leaves_on(parallel, |g| {
            group(g).unwrap_or_else(|e| {
                first_error.lock().expect("no panics").get_or_insert(e);
                vec![f64::NAN]
            })
        });
        if let Some(e) = first_error.into_inner().expect("no panics") {
            return Err(e);
        }
        for (g, leaf) in leaves.iter().enumerate() {
            if leaf.len() == 1 {
                return Err(NacError::Singular {
                    what: "the LSTD-Q statistics of another rank",
                });
            }
            let (a, rest) = leaf.split_at(d * d);
            let (b, rest) = rest.split_at(d);
            let acc = LstdQ::from_flat(m, n, a, b, &vec![0.0; d], rest[0] as u64)?;
            self.acc.merge(&acc)?;
            let es = groups[g].clone();
            self.traces[es.start * d..es.end * d].copy_from_slice(&rest[1..]);
        }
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
/// a whole rollout, in the fixed env groups of [`LstdqState::accumulate`], fresh traces at the
/// rollout start.
pub(crate) fn lstd_v(
    rows: &[EnvRows],
    m: usize,
    gamma: f64,
    lambda: f64,
    parallel: bool,
    split: Split<'_>,
) -> Result<LstdQ, NacError> {
    let groups = parts(rows.len(), split.shards().max(2).min(rows.len().max(2)));
    let split = split.with_shards(groups.len());
    let group = |g: usize| -> Result<LstdQ, NacError> {
        let mut acc = LstdQ::new(m, 0);
        for r in &rows[groups[g].clone()] {
            let t = r.rewards.len();
            let empty = MatRef::from_column_major_slice(&[], t, 0);
            let mut seg = r.segment(empty);
            seg.episode_start = true;
            let mut trace = vec![0.0; m];
            acc.accumulate_segment_with_trace(&seg, &mut trace, gamma, gamma * lambda)?;
        }
        Ok(acc)
    };
    let first_error = std::sync::Mutex::new(None);
    let leaves = split.leaves_on(parallel, |g| match group(g) {
        Ok(acc) => {
            let mut leaf = acc.a_flat();
            leaf.extend_from_slice(acc.b());
            leaf.push(acc.rows() as f64);
            leaf
        }
        Err(e) => {
            first_error.lock().expect("no panics").get_or_insert(e);
            vec![f64::NAN]
        }
    });
    if let Some(e) = first_error.into_inner().expect("no panics") {
        return Err(e);
    }
    let mut groups = leaves.iter().map(|leaf| {
        if leaf.len() == 1 {
            return Err(NacError::Singular {
                what: "the LSTD(λ) statistics of another rank",
            });
        }
        let (a, rest) = leaf.split_at(m * m);
        let (b, rest) = rest.split_at(m);
        LstdQ::from_flat(m, 0, a, b, &vec![0.0; m], rest[0] as u64)
    });
    // The first group's statistics are the start (adding them to zeros could turn a −0 to +0).
    let mut acc = groups.next().expect("at least two groups")?;
    for g in groups {
        acc.merge(&g?)?;
    }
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
