//! NAC-LSTD-Q(λ) (`docs/nac.md` §3; Peters, Vijayakumar & Schaal 2003, 2005; Peters & Schaal
//! 2008, Table 1) and plain LSTD(λ) for the state value (§6; Boyan 2002).
//!
//! With `φ̂_t = [φ(x_t); ψ(x_t,u_t)]` (length `d = m + n`) and `φ̃_t = [φ(x_{t+1}); 0_n]`, Peters'
//! recursion (§3.2, trace decay `λ_P` **without** a γ factor; set `λ_P = γλ` for Sutton's λ) is
//!
//! ```text
//! z ← λ_P z + φ̂_t,   A ← A + z (φ̂_t − γ φ̃_t)ᵀ,   b ← b + z r_t,   [v; w] = A⁻¹ b
//! ```
//!
//! Episode bookkeeping (§3.4): the trace is reset at every episode start; `φ̃_t = 0` when
//! `x_{t+1}` is a true terminal state (a fall, [`StepEnd::Terminal`]); on a time-limit cut
//! ([`StepEnd::Truncated`]) `φ̃_t = [φ(x_T); 0]` is kept, i.e. the value of the last observation
//! is bootstrapped. Treating truncation as termination biases `w` (§8 T6 negative control).
//!
//! Accumulation is batched (§3.5): rows are processed in chunks, the chunk's traces `Z` and
//! differences `D = Φ̂ − γΦ̃` are stacked as `d × rows` matrices, and `A += Z Dᵀ`, `b += Z r` are
//! done with one faer matmul each (`Par::Seq`; run one accumulator per thread and
//! [`LstdQ::merge`] them in a fixed order). The solve uses faer's partial-pivot LU on the
//! non-symmetric `A + ε_A I`, `ε_A = ridge_rel · Σ_i |A_ii| / d` (§3.5).
//!
//! [`AngleTest`] is the §3.3 convergence test, written the right way round (`cos ≥ cos ε`; RLPy
//! has it inverted, §3.9). [`LstdV`] is LSTD(λ) for `V(x) = φ(x)ᵀ v` (`critic = "lstd"`), the
//! same recursion without the ψ block and with decay `γλ`.

use std::collections::VecDeque;

use faer::linalg::matmul::matmul;
use faer::prelude::Solve;
use faer::{Accum, Mat, MatMut, MatRef, Par};

use super::{check_len, dot, NacError};

/// How the transition `x_t → x_{t+1}` of one row ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum StepEnd {
    /// The episode continues; `next_phi` row `t` is `φ(x_{t+1})` (which the next row starts from).
    Continue,
    /// `x_{t+1}` is a true terminal state (the walker fell): `φ̃_t = 0`, then the trace resets.
    Terminal,
    /// The episode was cut by the time limit after this step: `φ̃_t = [φ(x_T); 0]` is
    /// bootstrapped (`next_phi` row `t` must hold `φ(x_T)`), then the trace resets.
    Truncated,
}

impl StepEnd {
    /// Builds the flag from the separate `terminated` / `truncated` outputs of an environment
    /// step. `terminated` wins if both are set (a fall on the last allowed step is a fall).
    pub(crate) fn from_flags(terminated: bool, truncated: bool) -> Self {
        if terminated {
            StepEnd::Terminal
        } else if truncated {
            StepEnd::Truncated
        } else {
            StepEnd::Continue
        }
    }
}

/// One contiguous run of steps of one environment, rows in time order. `T` = number of rows.
///
/// A segment may span several episodes (rows after a `Terminal`/`Truncated` row start a new
/// episode with a fresh trace) and may end mid-episode (last row `Continue`): the open trace
/// then carries over to the next segment of the same environment. A batch boundary in the middle
/// of an episode should be passed as `Continue` with `next_phi = φ(x_{t+1})`, which is the same as
/// bootstrapping.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Segment<'a> {
    /// `T × m`: row `t` is `φ(x_t)`.
    pub phi: MatRef<'a, f64>,
    /// `T × n`: row `t` is `ψ(x_t, u_t) = ∇_θ log π(u_t | x_t)`, with the unclipped `u_t`.
    pub psi: MatRef<'a, f64>,
    /// `T`: `r_t`.
    pub rewards: &'a [f64],
    /// `T × m`: row `t` is `φ(x_{t+1})` (for a `Truncated` row: `φ(x_T)`; ignored for `Terminal`).
    pub next_phi: MatRef<'a, f64>,
    /// `T`: how each step ended.
    pub ends: &'a [StepEnd],
    /// `true` if row 0 is the first step of an episode: the trace is reset before it.
    pub episode_start: bool,
}

/// Default rows per batched matmul (bounded further by memory: `2 · rows · d` f64 of buffers).
const DEFAULT_CHUNK_ROWS: usize = 2048;
/// Upper bound on the f64 entries of one chunk buffer (`d × rows`), 16 MiB.
const MAX_CHUNK_ENTRIES: usize = 1 << 21;

/// Sufficient statistics of LSTD-Q(λ): `A` (`d × d`), `b` (`d`), the open trace `z` (`d`), with
/// `d = m + n` ordered as `[v (m, state basis); w (n, compatible features)]`.
#[derive(Clone, Debug)]
pub(crate) struct LstdQ {
    m: usize,
    n: usize,
    a: Mat<f64>,
    b: Vec<f64>,
    z: Vec<f64>,
    rows: u64,
    chunk_rows: usize,
}

impl LstdQ {
    /// Empty statistics for `m` basis functions and `n` policy parameters.
    pub(crate) fn new(m: usize, n: usize) -> Self {
        let d = m + n;
        LstdQ {
            m,
            n,
            a: Mat::zeros(d, d),
            b: vec![0.0; d],
            z: vec![0.0; d],
            rows: 0,
            chunk_rows: DEFAULT_CHUNK_ROWS,
        }
    }

    /// Rebuilds statistics from a checkpoint: `a` is `A` flattened column-major (`d·d`), `b` and
    /// `z` have length `d`, `rows` is the transition count ([`LstdQ::rows`]).
    pub(crate) fn from_flat(
        m: usize,
        n: usize,
        a: &[f64],
        b: &[f64],
        z: &[f64],
        rows: u64,
    ) -> Result<Self, NacError> {
        let d = m + n;
        check_len("LSTD-Q checkpoint A (d·d)", d * d, a.len())?;
        check_len("LSTD-Q checkpoint b", d, b.len())?;
        check_len("LSTD-Q checkpoint z", d, z.len())?;
        let mut s = LstdQ::new(m, n);
        s.a = MatRef::from_column_major_slice(a, d, d).to_owned();
        s.b.copy_from_slice(b);
        s.z.copy_from_slice(z);
        s.rows = rows;
        Ok(s)
    }

    /// `(m, n)`: basis size and number of policy parameters.
    pub(crate) fn dims(&self) -> (usize, usize) {
        (self.m, self.n)
    }

    /// `d = m + n`.
    pub(crate) fn dim(&self) -> usize {
        self.m + self.n
    }

    /// Transitions accumulated since creation or the last `forget(0.0)` (merges add up).
    pub(crate) fn rows(&self) -> u64 {
        self.rows
    }

    /// `A`, `d × d`.
    #[cfg(test)]
    pub(crate) fn a(&self) -> MatRef<'_, f64> {
        self.a.as_ref()
    }

    /// `A` flattened column-major (`d·d`), for checkpoints.
    pub(crate) fn a_flat(&self) -> Vec<f64> {
        let d = self.dim();
        let mut out = Vec::with_capacity(d * d);
        for j in 0..d {
            out.extend_from_slice(self.a.col_as_slice(j));
        }
        out
    }

    /// `b`, length `d`.
    pub(crate) fn b(&self) -> &[f64] {
        &self.b
    }

    /// The internal open trace `z` used by [`LstdQ::accumulate_segment`], length `d`.
    #[cfg(test)]
    pub(crate) fn z(&self) -> &[f64] {
        &self.z
    }

    /// Rows per batched matmul (default 2048, capped so a buffer holds at most 2²¹ entries).
    /// Results do not depend on it beyond rounding.
    #[cfg(test)]
    pub(crate) fn set_chunk_rows(&mut self, rows: usize) {
        self.chunk_rows = rows.max(1);
    }

    /// Adds one segment, using and updating the internal trace [`LstdQ::z`]. Use this when one
    /// accumulator sees one environment's steps in order.
    ///
    /// `gamma ∈ [0, 1]`, `lambda_p ∈ [0, 1]` is Peters' trace decay (no γ factor; `λ_P = γλ`).
    #[cfg(test)]
    pub(crate) fn accumulate_segment(
        &mut self,
        seg: &Segment<'_>,
        gamma: f64,
        lambda_p: f64,
    ) -> Result<(), NacError> {
        let mut z = std::mem::take(&mut self.z);
        let out = self.accumulate_segment_with_trace(seg, &mut z, gamma, lambda_p);
        self.z = z;
        out
    }

    /// Adds one segment with a caller-owned trace `trace` (length `d`), e.g. one trace per
    /// environment when a thread interleaves several environments. On return `trace` holds the
    /// open trace (zero if the last row ended an episode).
    pub(crate) fn accumulate_segment_with_trace(
        &mut self,
        seg: &Segment<'_>,
        trace: &mut [f64],
        gamma: f64,
        lambda_p: f64,
    ) -> Result<(), NacError> {
        let (m, n, d) = (self.m, self.n, self.dim());
        check_unit("gamma", gamma)?;
        check_unit("trace_decay", lambda_p)?;
        let t_len = seg.rewards.len();
        check_len("phi rows", t_len, seg.phi.nrows())?;
        check_len("psi rows", t_len, seg.psi.nrows())?;
        check_len("next_phi rows", t_len, seg.next_phi.nrows())?;
        check_len("ends", t_len, seg.ends.len())?;
        check_len("phi columns (m)", m, seg.phi.ncols())?;
        check_len("next_phi columns (m)", m, seg.next_phi.ncols())?;
        check_len("psi columns (n)", n, seg.psi.ncols())?;
        check_len("trace", d, trace.len())?;
        if seg.episode_start {
            trace.fill(0.0);
        }
        if t_len == 0 {
            return Ok(());
        }
        let cap = (MAX_CHUNK_ENTRIES / d.max(1)).max(1);
        let chunk = self.chunk_rows.min(cap).min(t_len);
        // Column i of zt / dt is the trace z_{t+1} / the difference φ̂_t − γφ̃_t of row t.
        let mut zt = Mat::<f64>::zeros(d, chunk);
        let mut dt = Mat::<f64>::zeros(d, chunk);
        let mut start = 0;
        while start < t_len {
            let len = chunk.min(t_len - start);
            for i in 0..len {
                let t = start + i;
                // z ← λ_P z + φ̂_t
                let (z_v, z_w) = trace.split_at_mut(m);
                for (j, z) in z_v.iter_mut().enumerate() {
                    *z = lambda_p * *z + seg.phi[(t, j)];
                }
                for (j, z) in z_w.iter_mut().enumerate() {
                    *z = lambda_p * *z + seg.psi[(t, j)];
                }
                zt.col_as_slice_mut(i).copy_from_slice(trace);
                // φ̂_t − γ φ̃_t, with φ̃_t = 0 after a true terminal state.
                let (d_v, d_w) = dt.col_as_slice_mut(i).split_at_mut(m);
                let terminal = seg.ends[t] == StepEnd::Terminal;
                for (j, x) in d_v.iter_mut().enumerate() {
                    let next = if terminal { 0.0 } else { seg.next_phi[(t, j)] };
                    *x = seg.phi[(t, j)] - gamma * next;
                }
                for (j, x) in d_w.iter_mut().enumerate() {
                    *x = seg.psi[(t, j)];
                }
                if seg.ends[t] != StepEnd::Continue {
                    trace.fill(0.0);
                }
            }
            let zr = zt.as_ref().subcols(0, len);
            matmul(
                self.a.as_mut(),
                Accum::Add,
                zr,
                dt.as_ref().subcols(0, len).transpose(),
                1.0,
                Par::Seq,
            );
            matmul(
                MatMut::from_column_major_slice_mut(&mut self.b, d, 1),
                Accum::Add,
                zr,
                MatRef::from_column_major_slice(&seg.rewards[start..start + len], len, 1),
                1.0,
                Par::Seq,
            );
            start += len;
        }
        self.rows += t_len as u64;
        Ok(())
    }

    /// `A += other.A`, `b += other.b`, `rows += other.rows` (§3.5). The trace of `self` is kept
    /// (traces belong to environments, not to the reduction). Merge per-thread accumulators in a
    /// fixed order (thread 0, 1, …) so the result does not depend on scheduling.
    pub(crate) fn merge(&mut self, other: &LstdQ) -> Result<(), NacError> {
        check_len("merged LSTD-Q basis size m", self.m, other.m)?;
        check_len("merged LSTD-Q parameter count n", self.n, other.n)?;
        let d = self.dim();
        for j in 0..d {
            for (x, y) in self
                .a
                .col_as_slice_mut(j)
                .iter_mut()
                .zip(other.a.col_as_slice(j))
            {
                *x += y;
            }
        }
        for (x, y) in self.b.iter_mut().zip(&other.b) {
            *x += y;
        }
        self.rows += other.rows;
        Ok(())
    }

    /// Forgetting after an actor update (§3.3): `A ← βA`, `b ← βb`, `z ← βz`, `β ∈ [0, 1]`.
    /// `β = 0` clears everything (the batch on-policy default) and resets [`LstdQ::rows`].
    pub(crate) fn forget(&mut self, beta: f64) -> Result<(), NacError> {
        check_unit("forget", beta)?;
        if beta == 0.0 {
            self.a.as_mut().fill(0.0);
            self.b.fill(0.0);
            self.z.fill(0.0);
            self.rows = 0;
        } else {
            let d = self.dim();
            for j in 0..d {
                for x in self.a.col_as_slice_mut(j) {
                    *x *= beta;
                }
            }
            self.b
                .iter_mut()
                .chain(self.z.iter_mut())
                .for_each(|x| *x *= beta);
        }
        Ok(())
    }

    /// Solves `(A + ε_A I) [v; w] = b` by partial-pivot LU, `ε_A = ridge_rel · Σ_i |A_ii| / d`
    /// (§3.5; `ridge = 1e-6` by default, `0` for an unregularised solve).
    ///
    /// Returns `(v, w)`: `v` (length `m`) are the state-value weights, `V(x) ≈ φ(x)ᵀv`; `w`
    /// (length `n`) is the natural-gradient estimate. Errors: [`NacError::NoData`] before any
    /// row; [`NacError::NonFinite`] if `A` or `b` holds NaN/∞; [`NacError::Singular`] on a zero
    /// pivot or a non-finite solution.
    pub(crate) fn solve(&self, ridge_rel: f64) -> Result<(Vec<f64>, Vec<f64>), NacError> {
        let x = solve_regularised(
            self.a.as_ref(),
            &self.b,
            ridge_rel,
            "LSTD-Q matrix A",
            self.rows,
        )?;
        let w = x[self.m..].to_vec();
        let mut v = x;
        v.truncate(self.m);
        Ok((v, w))
    }
}

/// `Err` unless `x ∈ [0, 1]`.
fn check_unit(name: &'static str, x: f64) -> Result<(), NacError> {
    if (0.0..=1.0).contains(&x) {
        Ok(())
    } else {
        Err(NacError::InvalidParameter {
            name,
            value: x,
            expected: "a number in [0, 1]",
        })
    }
}

/// `(A + ridge_rel · Σ|A_ii|/d · I)⁻¹ b` by partial-pivot LU, with the checks of [`LstdQ::solve`].
fn solve_regularised(
    a: MatRef<'_, f64>,
    b: &[f64],
    ridge_rel: f64,
    what: &'static str,
    rows: u64,
) -> Result<Vec<f64>, NacError> {
    let d = a.nrows();
    if !(ridge_rel >= 0.0 && ridge_rel.is_finite()) {
        return Err(NacError::InvalidParameter {
            name: "ridge",
            value: ridge_rel,
            expected: "a finite number >= 0",
        });
    }
    if rows == 0 {
        return Err(NacError::NoData { what });
    }
    let finite =
        (0..d).all(|j| (0..d).all(|i| a[(i, j)].is_finite())) && b.iter().all(|x| x.is_finite());
    if !finite {
        return Err(NacError::NonFinite { what });
    }
    let eps = if d == 0 {
        0.0
    } else {
        ridge_rel * (0..d).map(|i| a[(i, i)].abs()).sum::<f64>() / d as f64
    };
    let mut reg = a.to_owned();
    for i in 0..d {
        reg[(i, i)] += eps;
    }
    let lu = reg.partial_piv_lu();
    let u = lu.U();
    if (0..d).any(|i| u[(i, i)] == 0.0) {
        return Err(NacError::Singular { what });
    }
    let sol = lu.solve(MatRef::from_column_major_slice(b, d, 1));
    let x: Vec<f64> = (0..d).map(|i| sol[(i, 0)]).collect();
    if x.iter().all(|v| v.is_finite()) {
        Ok(x)
    } else {
        Err(NacError::Singular { what })
    }
}

/// `cos∠(a, b) = ⟨a, b⟩ / (‖a‖‖b‖)`, or `None` if either vector is zero or the result is not
/// finite (the angle is then undefined).
pub(crate) fn cos_angle(a: &[f64], b: &[f64]) -> Option<f64> {
    if a.len() != b.len() {
        return None;
    }
    let c = dot(a, b) / (dot(a, a).sqrt() * dot(b, b).sqrt());
    c.is_finite().then_some(c)
}

/// The §3.3 convergence test: the new estimate `w_{t+1}` has converged when
/// `∠(w_{t+1}, w_{t−τ}) ≤ ε` for all `τ ∈ {0, …, h}`, i.e. `cos∠ ≥ cos ε` against each of the
/// `h + 1` most recent previous estimates (§10: `angle_deg = 5`, `angle_window = h = 2`).
///
/// The comparison is `cos ≥ cos ε`: agreement fires the update. (RLPy writes `cos < cos ε`,
/// which fires on disagreement; §3.9.) Until `h + 1` previous estimates exist it reports
/// "not converged"; keep the hard cap on steps between updates (§3.3) in the caller.
#[derive(Clone, Debug)]
pub(crate) struct AngleTest {
    cos_eps: f64,
    window: usize,
    history: VecDeque<Vec<f64>>,
}

impl AngleTest {
    /// `angle_deg = ε` in degrees (`[0, 180]`), `window = h`.
    pub(crate) fn new(angle_deg: f64, window: usize) -> Result<Self, NacError> {
        if !(0.0..=180.0).contains(&angle_deg) {
            return Err(NacError::InvalidParameter {
                name: "angle_deg",
                value: angle_deg,
                expected: "an angle in [0, 180] degrees",
            });
        }
        Ok(AngleTest {
            cos_eps: angle_deg.to_radians().cos(),
            window,
            history: VecDeque::with_capacity(window + 1),
        })
    }

    /// Tests `w` against the stored estimates, then stores it (keeping the `h + 1` most
    /// recent). Returns `true` if `w` has converged. A zero or non-finite `w` never converges.
    pub(crate) fn push(&mut self, w: &[f64]) -> bool {
        let converged = self.history.len() == self.window + 1
            && self
                .history
                .iter()
                .all(|prev| cos_angle(w, prev).is_some_and(|c| c >= self.cos_eps));
        if self.history.len() == self.window + 1 {
            self.history.pop_front();
        }
        self.history.push_back(w.to_vec());
        converged
    }

    /// Forgets the stored estimates (after an actor update with `β = 0`, the old estimates
    /// belong to another policy).
    pub(crate) fn reset(&mut self) {
        self.history.clear();
    }

    /// The stored estimates, oldest first (for checkpoints; re-[`push`](AngleTest::push) them
    /// into a fresh test to restore).
    pub(crate) fn history(&self) -> impl Iterator<Item = &[f64]> {
        self.history.iter().map(|w| w.as_slice())
    }
}

/// One contiguous run of steps for [`LstdV`]; same conventions as [`Segment`] without `psi`.
#[derive(Clone, Copy, Debug)]
#[cfg(test)]
pub(crate) struct ValueSegment<'a> {
    /// `T × m`: row `t` is `φ(x_t)`.
    pub phi: MatRef<'a, f64>,
    /// `T`: `r_t`.
    pub rewards: &'a [f64],
    /// `T × m`: row `t` is `φ(x_{t+1})` (`φ(x_T)` on truncation; ignored on termination).
    pub next_phi: MatRef<'a, f64>,
    /// `T`: how each step ended.
    pub ends: &'a [StepEnd],
    /// `true` if row 0 starts an episode.
    pub episode_start: bool,
}

#[cfg(test)]
impl<'a> ValueSegment<'a> {
    #[cfg(test)]
    fn with_empty_psi(&self) -> Segment<'a> {
        Segment {
            phi: self.phi,
            psi: MatRef::from_column_major_slice(&[], self.rewards.len(), 0),
            rewards: self.rewards,
            next_phi: self.next_phi,
            ends: self.ends,
            episode_start: self.episode_start,
        }
    }
}

/// LSTD(λ) for the state value `V(x) = φ(x)ᵀ v` (§6, `critic = "lstd"`; Boyan 2002):
/// `z ← γλ z + φ_t`, `A += z (φ_t − γ φ_{t+1})ᵀ`, `b += z r_t`, with **Sutton's** λ (the decay is
/// `γλ`), and the same episode rules as [`LstdQ`]. It is exactly [`LstdQ`] with `n = 0` and
/// `λ_P = γλ`.
#[derive(Clone, Debug)]
#[cfg(test)]
pub(crate) struct LstdV {
    inner: LstdQ,
}

#[cfg(test)]
impl LstdV {
    /// Empty statistics for `m` basis functions.
    #[cfg(test)]
    pub(crate) fn new(m: usize) -> Self {
        LstdV {
            inner: LstdQ::new(m, 0),
        }
    }

    /// Rebuilds from a checkpoint (`a`: `m·m` column-major, `b`, `z`: `m`).
    #[cfg(test)]
    pub(crate) fn from_flat(
        m: usize,
        a: &[f64],
        b: &[f64],
        z: &[f64],
        rows: u64,
    ) -> Result<Self, NacError> {
        Ok(LstdV {
            inner: LstdQ::from_flat(m, 0, a, b, z, rows)?,
        })
    }

    /// Adds a segment using the internal trace; `lambda` is Sutton's λ ∈ [0, 1].
    #[cfg(test)]
    pub(crate) fn accumulate_segment(
        &mut self,
        seg: &ValueSegment<'_>,
        gamma: f64,
        lambda: f64,
    ) -> Result<(), NacError> {
        check_unit("gae_lambda", lambda)?;
        self.inner
            .accumulate_segment(&seg.with_empty_psi(), gamma, gamma * lambda)
    }

    /// Solves `(A + ε I) v = b` (see [`LstdQ::solve`]); returns `v`, length `m`.
    #[cfg(test)]
    pub(crate) fn solve(&self, ridge_rel: f64) -> Result<Vec<f64>, NacError> {
        Ok(self.inner.solve(ridge_rel)?.0)
    }

    /// `A` (`m × m`).
    #[cfg(test)]
    pub(crate) fn a(&self) -> MatRef<'_, f64> {
        self.inner.a()
    }

    /// `A` flattened column-major.
    #[cfg(test)]
    pub(crate) fn a_flat(&self) -> Vec<f64> {
        self.inner.a_flat()
    }

    /// `b` (length `m`).
    #[cfg(test)]
    pub(crate) fn b(&self) -> &[f64] {
        self.inner.b()
    }

    /// The internal open trace (length `m`).
    #[cfg(test)]
    pub(crate) fn z(&self) -> &[f64] {
        self.inner.z()
    }

    /// Transitions accumulated.
    #[cfg(test)]
    pub(crate) fn rows(&self) -> u64 {
        self.inner.rows()
    }
}

/// TD errors `δ_t = r_t + γ φ(x_{t+1})ᵀv − φ(x_t)ᵀv` of a linear critic `v` (length `m`), with
/// `φ(x_{t+1})ᵀv := 0` on `Terminal` rows and the bootstrapped `φ(x_T)` on `Truncated` rows
/// (§5.1 step 2). Returns length `T`; GAE is the caller's (`Â_t = Σ_l (γλ)^l δ_{t+l}`).
#[cfg(test)]
pub(crate) fn td_errors(
    v: &[f64],
    seg: &ValueSegment<'_>,
    gamma: f64,
) -> Result<Vec<f64>, NacError> {
    let t_len = seg.rewards.len();
    let m = v.len();
    check_len("phi rows", t_len, seg.phi.nrows())?;
    check_len("next_phi rows", t_len, seg.next_phi.nrows())?;
    check_len("ends", t_len, seg.ends.len())?;
    check_len("phi columns (m)", m, seg.phi.ncols())?;
    check_len("next_phi columns (m)", m, seg.next_phi.ncols())?;
    Ok((0..t_len)
        .map(|t| {
            let vt: f64 = (0..m).map(|j| seg.phi[(t, j)] * v[j]).sum();
            let vn: f64 = if seg.ends[t] == StepEnd::Terminal {
                0.0
            } else {
                (0..m).map(|j| seg.next_phi[(t, j)] * v[j]).sum()
            };
            seg.rewards[t] + gamma * vn - vt
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::super::lqr::ScalarLqr;
    use super::*;
    use crate::rng::{Rng, Stream};

    const GAMMA: f64 = 0.9;

    use crate::test_util::{max_abs_diff, random_mat};

    /// The T5 values `v = (−P, −C)`, `w` at k = −0.5, σ = 0.5.
    fn t5_truth(l: &ScalarLqr) -> ([f64; 2], [f64; 2]) {
        let (k, sigma) = (-0.5, 0.5);
        ([-l.p(k), -l.c(k, sigma)], l.natural_gradient(k, sigma))
    }

    /// Peters' recursion one step at a time (§3.2), the reference for the batched code.
    fn naive_lstdq(
        phi: MatRef<'_, f64>,
        psi: MatRef<'_, f64>,
        rewards: &[f64],
        next_phi: MatRef<'_, f64>,
        ends: &[StepEnd],
        gamma: f64,
        lambda_p: f64,
    ) -> (Vec<Vec<f64>>, Vec<f64>) {
        let (m, n) = (phi.ncols(), psi.ncols());
        let d = m + n;
        let mut a = vec![vec![0.0; d]; d];
        let mut b = vec![0.0; d];
        let mut z = vec![0.0; d];
        for t in 0..rewards.len() {
            let hat: Vec<f64> = (0..m)
                .map(|j| phi[(t, j)])
                .chain((0..n).map(|j| psi[(t, j)]))
                .collect();
            let tilde: Vec<f64> = (0..d)
                .map(|j| {
                    if j < m && ends[t] != StepEnd::Terminal {
                        next_phi[(t, j)]
                    } else {
                        0.0
                    }
                })
                .collect();
            for j in 0..d {
                z[j] = lambda_p * z[j] + hat[j];
            }
            for i in 0..d {
                for j in 0..d {
                    a[i][j] += z[i] * (hat[j] - gamma * tilde[j]);
                }
                b[i] += z[i] * rewards[t];
            }
            if ends[t] != StepEnd::Continue {
                z.fill(0.0);
            }
        }
        (a, b)
    }

    fn assert_mat_close(got: MatRef<'_, f64>, want: &[Vec<f64>], tol: f64) {
        assert_eq!((got.nrows(), got.ncols()), (want.len(), want.len()));
        for (i, row) in want.iter().enumerate() {
            for (j, w) in row.iter().enumerate() {
                assert!(
                    (got[(i, j)] - w).abs() <= tol * (1.0 + w.abs()),
                    "A[{i},{j}]"
                );
            }
        }
    }

    fn assert_stats_close(acc: &LstdQ, a: &[Vec<f64>], b: &[f64], tol: f64) {
        assert_mat_close(acc.a(), a, tol);
        assert!(
            max_abs_diff(acc.b(), b)
                <= tol * (1.0 + b.iter().fold(0.0, |m: f64, x| m.max(x.abs())))
        );
    }

    /// T6: on the deterministic LQR with `φ = [x², 1]`, every transition satisfies
    /// `r + γV(x') − V(x) = ψᵀw` exactly, so LSTD-Q returns `v = (−P, −C)` and
    /// `w = (−0.11290323, −0.61290323)` to rounding (tolerance 1e-10) for every λ_P — from a
    /// single 6-step episode and from 200 × 60 steps, with bootstrapping at the cut.
    #[test]
    fn t6_lstdq_is_exact_on_deterministic_lqr_for_any_trace_decay() {
        let l = ScalarLqr::t5();
        let (v_true, w_true) = t5_truth(&l);
        assert!(max_abs_diff(&w_true, &[-0.11290323, -0.61290323]) < 5e-9);
        let s = 0.5f64.ln();
        for &lambda_p in &[0.0, 0.5, 0.855, 0.9, 1.0] {
            // Single 6-step episode.
            let mut rng = Rng::new(6, Stream::Env, 0);
            let ep = l.rollout(-0.5, s, 1.0, 6, &mut rng);
            let mut acc = LstdQ::new(2, 2);
            acc.accumulate_segment(&ep.rows(StepEnd::Truncated).segment(), GAMMA, lambda_p)
                .unwrap();
            let (v, w) = acc.solve(0.0).unwrap();
            assert!(
                max_abs_diff(&w, &w_true) < 1e-10,
                "λ_P = {lambda_p}: w = {w:?}"
            );
            assert!(
                max_abs_diff(&v, &v_true) < 1e-10,
                "λ_P = {lambda_p}: v = {v:?}"
            );
            // Larger batch, episodes starting at x₀ ~ N(0, 1).
            let mut acc = LstdQ::new(2, 2);
            for _ in 0..200 {
                let x0 = rng.normal();
                let ep = l.rollout(-0.5, s, x0, 60, &mut rng);
                acc.accumulate_segment(&ep.rows(StepEnd::Truncated).segment(), GAMMA, lambda_p)
                    .unwrap();
            }
            let (v, w) = acc.solve(0.0).unwrap();
            assert!(
                max_abs_diff(&w, &w_true) < 1e-10,
                "λ_P = {lambda_p}: w = {w:?}"
            );
            assert!(
                max_abs_diff(&v, &v_true) < 1e-10,
                "λ_P = {lambda_p}: v = {v:?}"
            );
            // The default relative ridge moves w only at the 1e-6 level.
            let (_, w_ridge) = acc.solve(1e-6).unwrap();
            assert!(max_abs_diff(&w_ridge, &w_true) < 1e-4);
        }
    }

    /// T6 negative control (§3.4): treating the H = 60 cut as a fall (`φ̃ = 0`) biases `w` to
    /// ≈ (−0.1072, −0.6058). The biased value is itself a sample statistic (seed-to-seed spread
    /// ≈ 1e-3 at this size), so it is checked to 2e-3, and it must be ≥ 4e-3 away from the truth
    /// in both components, while bootstrapping on the same episodes is exact.
    #[test]
    fn t6_truncation_as_termination_biases_w() {
        let l = ScalarLqr::t5();
        let (_, w_true) = t5_truth(&l);
        let s = 0.5f64.ln();
        let mut rng = Rng::new(1, Stream::Env, 0);
        let mut wrong = LstdQ::new(2, 2);
        let mut right = LstdQ::new(2, 2);
        for _ in 0..2000 {
            let ep = l.rollout(-0.5, s, 1.0, 60, &mut rng);
            wrong
                .accumulate_segment(&ep.rows(StepEnd::Terminal).segment(), GAMMA, 0.0)
                .unwrap();
            right
                .accumulate_segment(&ep.rows(StepEnd::Truncated).segment(), GAMMA, 0.0)
                .unwrap();
        }
        let (_, w_wrong) = wrong.solve(0.0).unwrap();
        let (_, w_right) = right.solve(0.0).unwrap();
        assert!(max_abs_diff(&w_right, &w_true) < 1e-10);
        assert!(
            max_abs_diff(&w_wrong, &[-0.1072, -0.6058]) < 2e-3,
            "{w_wrong:?}"
        );
        assert!((w_wrong[0] - w_true[0]).abs() > 4e-3 && (w_wrong[1] - w_true[1]).abs() > 4e-3);
    }

    /// T6 noisy version: σ_w = 0.3, 20 000 × 60 steps, λ_P = 0.855. `w` does not depend on σ_w,
    /// `C = 7.435`. Statistical tolerance: 4 seed-to-seed standard deviations measured at this
    /// size (sd ≈ 1.0e-3 for w_k, 0.7e-3 for w_s, 6.5e-3 for C, 1.8e-3 for P).
    #[test]
    fn t6_lstdq_noisy_lqr_is_statistically_close() {
        let l = ScalarLqr {
            sigma_w: 0.3,
            ..ScalarLqr::t5()
        };
        let (k, sigma) = (-0.5, 0.5);
        let w_true = l.natural_gradient(k, sigma);
        assert!((l.c(k, sigma) - 7.435).abs() < 1e-3);
        let mut rng = Rng::new(3, Stream::Env, 0);
        let mut acc = LstdQ::new(2, 2);
        for _ in 0..20_000 {
            let ep = l.rollout(k, sigma.ln(), rng.normal(), 60, &mut rng);
            acc.accumulate_segment(&ep.rows(StepEnd::Truncated).segment(), GAMMA, 0.855)
                .unwrap();
        }
        let (v, w) = acc.solve(1e-6).unwrap();
        assert!((w[0] - w_true[0]).abs() < 4e-3, "{w:?}");
        assert!((w[1] - w_true[1]).abs() < 3e-3, "{w:?}");
        assert!((-v[1] - l.c(k, sigma)).abs() < 0.03, "C = {}", -v[1]);
        assert!((-v[0] - l.p(k)).abs() < 8e-3, "P = {}", -v[0]);
    }

    /// T4 for LSTD-Q: under `θ = Tθ'` the scores become `ψ' = Tᵀψ`; on the same transitions
    /// the critic part `v` is unchanged and `T w' = w` (1e-12 relative). Uses the noisy LQR so
    /// that `w` is an estimate, not the exact answer.
    #[test]
    fn t4_lstdq_is_invariant_to_linear_reparameterisation() {
        let l = ScalarLqr {
            sigma_w: 0.3,
            ..ScalarLqr::t5()
        };
        let t = faer::mat![[1.7, -0.4], [0.9, 0.6]];
        let mut rng = Rng::new(4, Stream::Env, 0);
        let mut acc = LstdQ::new(2, 2);
        let mut acc_t = LstdQ::new(2, 2);
        for _ in 0..50 {
            let ep = l.rollout(-0.5, 0.5f64.ln(), rng.normal(), 60, &mut rng);
            let rows = ep.rows(StepEnd::Truncated);
            acc.accumulate_segment(&rows.segment(), GAMMA, 0.855)
                .unwrap();
            let psi_t = &rows.psi * &t; // row ψᵀ T = (Tᵀψ)ᵀ
            let seg = Segment {
                psi: psi_t.as_ref(),
                ..rows.segment()
            };
            acc_t.accumulate_segment(&seg, GAMMA, 0.855).unwrap();
        }
        let (v, w) = acc.solve(0.0).unwrap();
        let (v_t, w_t) = acc_t.solve(0.0).unwrap();
        let tw = [
            t[(0, 0)] * w_t[0] + t[(0, 1)] * w_t[1],
            t[(1, 0)] * w_t[0] + t[(1, 1)] * w_t[1],
        ];
        assert!(max_abs_diff(&tw, &w) < 1e-12 * 10.0, "{tw:?} vs {w:?}");
        assert!(max_abs_diff(&v, &v_t) < 1e-12 * 10.0, "{v:?} vs {v_t:?}");
        assert!(
            max_abs_diff(&w, &w_t) > 1e-2,
            "T must actually change the coordinates"
        );
    }

    /// T9: for one terminating episode with λ_P = γ, the accumulated statistics equal the
    /// returns-to-go form `A = Σ_k φ̂_k [φ_k; Σ_{t≥k} γ^{t−k} ψ_t]ᵀ`, `b = Σ_k φ̂_k G_k`
    /// (tolerance 1e-13 relative to the entries' scale).
    #[test]
    fn t9_trace_identity_matches_returns_to_go() {
        let (m, n, t_len) = (3, 2, 40);
        let mut rng = Rng::new(9, Stream::Env, 0);
        let phi = random_mat(&mut rng, t_len, m);
        let psi = random_mat(&mut rng, t_len, n);
        let rewards: Vec<f64> = (0..t_len).map(|_| rng.normal()).collect();
        let next_phi = Mat::from_fn(
            t_len,
            m,
            |t, j| if t + 1 < t_len { phi[(t + 1, j)] } else { 99.0 },
        );
        let mut ends = vec![StepEnd::Continue; t_len];
        ends[t_len - 1] = StepEnd::Terminal;
        let mut acc = LstdQ::new(m, n);
        let seg = Segment {
            phi: phi.as_ref(),
            psi: psi.as_ref(),
            rewards: &rewards,
            next_phi: next_phi.as_ref(),
            ends: &ends,
            episode_start: true,
        };
        acc.accumulate_segment(&seg, GAMMA, GAMMA).unwrap();
        let d = m + n;
        let hat = |k: usize, j: usize| if j < m { phi[(k, j)] } else { psi[(k, j - m)] };
        let mut a_ref = vec![vec![0.0; d]; d];
        let mut b_ref = vec![0.0; d];
        for k in 0..t_len {
            let mut psi_tail = vec![0.0; n];
            let mut g = 0.0;
            let mut disc = 1.0;
            for t in k..t_len {
                for (j, p) in psi_tail.iter_mut().enumerate() {
                    *p += disc * psi[(t, j)];
                }
                g += disc * rewards[t];
                disc *= GAMMA;
            }
            for i in 0..d {
                for j in 0..d {
                    let col = if j < m { phi[(k, j)] } else { psi_tail[j - m] };
                    a_ref[i][j] += hat(k, i) * col;
                }
                b_ref[i] += hat(k, i) * g;
            }
        }
        assert_stats_close(&acc, &a_ref, &b_ref, 1e-13);
        assert!(
            acc.z().iter().all(|&z| z == 0.0),
            "trace reset after the terminal row"
        );
    }

    /// Random multi-episode stream with all three kinds of endings, split into three segments
    /// that continue each other's traces, with a 5-row chunk: equals Peters' per-step rank-1
    /// recursion (1e-12 relative).
    #[test]
    fn batched_chunked_accumulation_matches_per_step_recursion() {
        let (m, n, t_len) = (4, 3, 37);
        let mut rng = Rng::new(10, Stream::Env, 0);
        let phi = random_mat(&mut rng, t_len, m);
        let psi = random_mat(&mut rng, t_len, n);
        let next_phi = random_mat(&mut rng, t_len, m);
        let rewards: Vec<f64> = (0..t_len).map(|_| rng.normal()).collect();
        let ends: Vec<StepEnd> = (0..t_len)
            .map(|t| match t {
                8 | 30 => StepEnd::Terminal,
                17 => StepEnd::Truncated,
                _ => StepEnd::Continue,
            })
            .collect();
        let (a_ref, b_ref) = naive_lstdq(
            phi.as_ref(),
            psi.as_ref(),
            &rewards,
            next_phi.as_ref(),
            &ends,
            GAMMA,
            0.7,
        );
        let mut acc = LstdQ::new(m, n);
        acc.set_chunk_rows(5);
        for (start, end) in [(0, 12), (12, 17), (17, 37)] {
            let len = end - start;
            let seg = Segment {
                phi: phi.as_ref().subrows(start, len),
                psi: psi.as_ref().subrows(start, len),
                rewards: &rewards[start..end],
                next_phi: next_phi.as_ref().subrows(start, len),
                ends: &ends[start..end],
                episode_start: start == 0,
            };
            acc.accumulate_segment(&seg, GAMMA, 0.7).unwrap();
        }
        assert_stats_close(&acc, &a_ref, &b_ref, 1e-12);
        assert_eq!(acc.rows(), t_len as u64);

        // One accumulator per "thread", merged in order, equals the single accumulator; the
        // caller-owned trace carries the open episode across the split at row 12.
        let mut parts = [LstdQ::new(m, n), LstdQ::new(m, n)];
        let mut trace = vec![0.0; m + n];
        for (i, (start, end)) in [(0, 12), (12, 37)].into_iter().enumerate() {
            let len = end - start;
            let seg = Segment {
                phi: phi.as_ref().subrows(start, len),
                psi: psi.as_ref().subrows(start, len),
                rewards: &rewards[start..end],
                next_phi: next_phi.as_ref().subrows(start, len),
                ends: &ends[start..end],
                episode_start: start == 0,
            };
            parts[i]
                .accumulate_segment_with_trace(&seg, &mut trace, GAMMA, 0.7)
                .unwrap();
        }
        let mut merged = LstdQ::new(m, n);
        for p in &parts {
            merged.merge(p).unwrap();
        }
        assert_stats_close(&merged, &a_ref, &b_ref, 1e-12);
        assert_eq!(merged.rows(), t_len as u64);
    }

    /// Checkpoint round trip is exact; forgetting scales A, b, z by β; β = 0 clears.
    #[test]
    fn checkpoint_round_trip_and_forgetting() {
        let l = ScalarLqr::t5();
        let mut rng = Rng::new(12, Stream::Env, 0);
        let ep = l.rollout(-0.5, 0.5f64.ln(), 1.0, 20, &mut rng);
        let rows = ep.rows(StepEnd::Continue);
        let mut acc = LstdQ::new(2, 2);
        acc.accumulate_segment(&rows.segment(), GAMMA, 0.855)
            .unwrap();
        assert!(
            acc.z().iter().any(|&z| z != 0.0),
            "open trace after a Continue row"
        );
        let restored = LstdQ::from_flat(2, 2, &acc.a_flat(), acc.b(), acc.z(), acc.rows()).unwrap();
        assert_eq!(restored.solve(1e-6).unwrap(), acc.solve(1e-6).unwrap());
        assert_eq!(restored.z(), acc.z());
        let (a0, b0, z0) = (acc.a_flat(), acc.b().to_vec(), acc.z().to_vec());
        acc.forget(0.5).unwrap();
        assert!(acc.a_flat().iter().zip(&a0).all(|(x, y)| *x == 0.5 * y));
        assert!(acc.b().iter().zip(&b0).all(|(x, y)| *x == 0.5 * y));
        assert!(acc.z().iter().zip(&z0).all(|(x, y)| *x == 0.5 * y));
        acc.forget(0.0).unwrap();
        assert_eq!(acc.rows(), 0);
        assert!(matches!(acc.solve(1e-6), Err(NacError::NoData { .. })));
        assert!(matches!(
            acc.forget(1.5),
            Err(NacError::InvalidParameter { .. })
        ));
        assert!(LstdQ::from_flat(2, 2, &[0.0; 15], &[0.0; 4], &[0.0; 4], 0).is_err());
    }

    /// Wrong shapes and parameters are reported, not panicked on; singular A is an error.
    #[test]
    fn bad_inputs_are_errors() {
        let phi = Mat::<f64>::zeros(3, 2);
        let psi = Mat::<f64>::zeros(3, 1);
        let r = [0.0; 3];
        let ends = [StepEnd::Continue; 3];
        let seg = Segment {
            phi: phi.as_ref(),
            psi: psi.as_ref(),
            rewards: &r,
            next_phi: phi.as_ref(),
            ends: &ends,
            episode_start: true,
        };
        let mut acc = LstdQ::new(2, 2);
        assert!(matches!(
            acc.accumulate_segment(&seg, GAMMA, 0.5),
            Err(NacError::Shape {
                what: "psi columns (n)",
                expected: 2,
                got: 1
            })
        ));
        let mut acc = LstdQ::new(2, 1);
        assert!(matches!(
            acc.accumulate_segment(&seg, GAMMA, 1.5),
            Err(NacError::InvalidParameter {
                name: "trace_decay",
                ..
            })
        ));
        acc.accumulate_segment(&seg, GAMMA, 0.5).unwrap();
        assert!(matches!(acc.solve(0.0), Err(NacError::Singular { .. })));
        // With the relative ridge an all-zero A stays singular (ε = 0), which is reported too.
        assert!(matches!(acc.solve(1e-6), Err(NacError::Singular { .. })));
    }

    /// §3.3/§3.9: the angle test fires when successive estimates *agree* (cos ≥ cos ε against
    /// each of the h + 1 previous ones), not when they disagree as in RLPy's inverted test.
    #[test]
    fn angle_test_fires_on_agreement_rlpy_regression() {
        let mut t = AngleTest::new(5.0, 2).unwrap();
        // Needs h + 1 = 3 previous estimates first.
        assert!(!t.push(&[1.0, 0.0]));
        assert!(!t.push(&[1.0, 0.01]));
        assert!(!t.push(&[1.0, -0.01]));
        assert!(
            t.push(&[2.0, 0.0]),
            "agreeing estimates converge (scale does not matter)"
        );
        // 10° away from the last three: not converged.
        let a = 10f64.to_radians();
        assert!(!t.push(&[a.cos(), a.sin()]));
        // Right after a disagreement the window still holds it.
        assert!(!t.push(&[1.0, 0.0]));
        // Orthogonal and zero vectors never converge.
        let mut t = AngleTest::new(5.0, 0).unwrap();
        t.push(&[1.0, 0.0]);
        assert!(!t.push(&[0.0, 1.0]));
        assert!(!t.push(&[0.0, 0.0]));
        assert_eq!(t.history().count(), 1);
        t.reset();
        assert!(!t.push(&[0.0, 1.0]));
        assert!(cos_angle(&[1.0, 1.0], &[-1.0, -1.0]).unwrap() < -0.999);
        assert!(AngleTest::new(-1.0, 2).is_err());
    }

    /// LSTD(λ) for V: equals the per-step recursion with decay γλ; with λ = 1 on terminating
    /// episodes it is the Monte-Carlo regression of returns-to-go on φ (1e-10).
    #[test]
    fn lstd_v_matches_recursion_and_monte_carlo_regression() {
        let (m, t_len) = (3, 30);
        let mut rng = Rng::new(13, Stream::Env, 0);
        let phi = random_mat(&mut rng, t_len, m);
        let next_phi = Mat::from_fn(
            t_len,
            m,
            |t, j| if t + 1 < t_len { phi[(t + 1, j)] } else { 0.0 },
        );
        let rewards: Vec<f64> = (0..t_len).map(|_| rng.normal()).collect();
        let mut ends = vec![StepEnd::Continue; t_len];
        ends[11] = StepEnd::Terminal;
        ends[t_len - 1] = StepEnd::Terminal;
        let seg = ValueSegment {
            phi: phi.as_ref(),
            rewards: &rewards,
            next_phi: next_phi.as_ref(),
            ends: &ends,
            episode_start: true,
        };
        let empty = Mat::<f64>::zeros(t_len, 0);
        let (a_ref, b_ref) = naive_lstdq(
            phi.as_ref(),
            empty.as_ref(),
            &rewards,
            next_phi.as_ref(),
            &ends,
            GAMMA,
            GAMMA * 0.6,
        );
        let mut v = LstdV::new(m);
        v.accumulate_segment(&seg, GAMMA, 0.6).unwrap();
        assert_mat_close(v.a(), &a_ref, 1e-12);
        assert!(max_abs_diff(v.b(), &b_ref) < 1e-12 * 10.0);

        let mut mc = LstdV::new(m);
        mc.accumulate_segment(&seg, GAMMA, 1.0).unwrap();
        let v_mc = mc.solve(0.0).unwrap();
        let mut g = vec![0.0; t_len];
        for t in (0..t_len).rev() {
            let next = if ends[t] == StepEnd::Continue {
                g[t + 1]
            } else {
                0.0
            };
            g[t] = rewards[t] + GAMMA * next;
        }
        let v_ls = super::super::lstsq_qr(phi.as_ref(), &g, "test").unwrap();
        assert!(max_abs_diff(&v_mc, &v_ls) < 1e-10, "{v_mc:?} vs {v_ls:?}");
        let restored = LstdV::from_flat(m, &mc.a_flat(), mc.b(), mc.z(), mc.rows()).unwrap();
        assert_eq!(restored.solve(0.0).unwrap(), v_mc);
    }

    /// The TD errors of the true V on the deterministic LQR are exactly `ψᵀw` (1e-12).
    #[test]
    fn td_errors_of_true_value_are_compatible_advantages() {
        let l = ScalarLqr::t5();
        let (v_true, w_true) = t5_truth(&l);
        let mut rng = Rng::new(14, Stream::Env, 0);
        let ep = l.rollout(-0.5, 0.5f64.ln(), 1.0, 30, &mut rng);
        let rows = ep.rows(StepEnd::Truncated);
        let delta = td_errors(&v_true, &rows.value_segment(), GAMMA).unwrap();
        for (t, d) in delta.iter().enumerate() {
            let a = rows.psi[(t, 0)] * w_true[0] + rows.psi[(t, 1)] * w_true[1];
            assert!(
                (d - a).abs() < 1e-12 * (1.0 + a.abs()),
                "row {t}: {d} vs {a}"
            );
        }
    }
}
