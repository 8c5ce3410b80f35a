//! Running observation normalisation and reward scaling, as gym's `NormalizeObservation` /
//! `NormalizeReward` and SB3's `VecNormalize`, but updated deterministically.
//!
//! The statistics are never touched from env threads. The caller gathers a rollout's raw
//! observations and rewards in a fixed order (time-major, env-minor: row `t * N + n`) and updates
//! once per rollout, so the numbers never depend on thread timing. All state is public plain
//! `Vec<f64>`/`f64` for checkpointing; [`RunningMeanStd::to_vec`] / [`RunningMeanStd::from_slice`]
//! flatten it.

use crate::sum::{parts, Split};

/// Per-dimension running mean and (population) variance of a stream of `dim`-vectors.
#[derive(Clone, Debug, PartialEq)]
pub struct RunningMeanStd {
    /// `[dim]` running mean.
    pub mean: Vec<f64>,
    /// `[dim]` running population variance.
    pub var: Vec<f64>,
    /// Number of rows seen, starting at the prior weight 1e-4 (gym/SB3 `epsilon`).
    pub count: f64,
}

impl RunningMeanStd {
    /// Mean 0, variance 1, count 1e-4, like gym's and SB3's `RunningMeanStd`.
    pub fn new(dim: usize) -> Self {
        RunningMeanStd {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: 1e-4,
        }
    }

    /// The vector length.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Merges a batch of rows, `batch` = `[rows, dim]` row-major (`rows` may be 0).
    /// The batch moments are computed two-pass, then merged by [`Self::update_from_moments`].
    pub fn update(&mut self, batch: &[f64]) {
        let dim = self.dim();
        assert!(dim > 0, "RunningMeanStd::update: dim is 0");
        assert_eq!(batch.len() % dim, 0, "RunningMeanStd::update: ragged batch");
        let rows = batch.len() / dim;
        if rows == 0 {
            return;
        }
        let mut mean = vec![0.0; dim];
        for row in batch.chunks_exact(dim) {
            mean.iter_mut().zip(row).for_each(|(m, x)| *m += x);
        }
        mean.iter_mut().for_each(|m| *m /= rows as f64);
        let mut var = vec![0.0; dim];
        for row in batch.chunks_exact(dim) {
            for ((s, x), m) in var.iter_mut().zip(row).zip(&mean) {
                *s += (x - m) * (x - m);
            }
        }
        var.iter_mut().for_each(|s| *s /= rows as f64);
        self.update_from_moments(&mean, &var, rows as f64);
    }

    /// [`update`](Self::update) from `split`'s parts of the batch's rows, merged one after
    /// another in part order (each part's moments two-pass, as `update`'s); the ranks share
    /// the parts when `split` says so. One part is `update` itself.
    pub(crate) fn update_in_parts(&mut self, batch: &[f64], split: Split<'_>) {
        if split.shards() == 1 && !split.shared() {
            return self.update(batch);
        }
        let dim = self.dim();
        assert!(dim > 0, "RunningMeanStd::update: dim is 0");
        assert_eq!(batch.len() % dim, 0, "RunningMeanStd::update: ragged batch");
        let ranges = parts(batch.len() / dim, split.shards());
        let moments = split.leaves(|g| {
            let mut part = RunningMeanStd {
                mean: vec![0.0; dim],
                var: vec![0.0; dim],
                count: 0.0,
            };
            let rows = &ranges[g];
            part.update(&batch[rows.start * dim..rows.end * dim]);
            part.to_vec()
        });
        for m in moments {
            let part = RunningMeanStd::from_slice(&m).expect("a part's moments");
            if part.count > 0.0 {
                self.update_from_moments(&part.mean, &part.var, part.count);
            }
        }
    }

    /// Chan et al.'s parallel merge with a batch of `count` rows of mean `mean` and population
    /// variance `var` (each `[dim]`): with `δ = mean_b − mean_a` and `n = n_a + n_b`,
    /// `mean ← mean_a + δ·n_b/n`, `var ← (var_a·n_a + var_b·n_b + δ²·n_a·n_b/n) / n`.
    pub fn update_from_moments(&mut self, mean: &[f64], var: &[f64], count: f64) {
        assert_eq!(mean.len(), self.dim(), "update_from_moments: mean length");
        assert_eq!(var.len(), self.dim(), "update_from_moments: var length");
        let tot = self.count + count;
        for k in 0..self.dim() {
            let delta = mean[k] - self.mean[k];
            let m2 = self.var[k] * self.count
                + var[k] * count
                + delta * delta * self.count * count / tot;
            self.mean[k] += delta * count / tot;
            self.var[k] = m2 / tot;
        }
        self.count = tot;
    }

    /// Flat state `[count, mean (dim), var (dim)]`, length `1 + 2·dim`.
    pub fn to_vec(&self) -> Vec<f64> {
        let mut v = Vec::with_capacity(1 + 2 * self.dim());
        v.push(self.count);
        v.extend_from_slice(&self.mean);
        v.extend_from_slice(&self.var);
        v
    }

    /// Inverse of [`Self::to_vec`]; `None` if the length is not `1 + 2·dim` for some `dim`.
    pub fn from_slice(s: &[f64]) -> Option<Self> {
        if s.is_empty() || !(s.len() - 1).is_multiple_of(2) {
            return None;
        }
        let dim = (s.len() - 1) / 2;
        Some(RunningMeanStd {
            count: s[0],
            mean: s[1..1 + dim].to_vec(),
            var: s[1 + dim..].to_vec(),
        })
    }
}

/// Observation normaliser: `clip((x − mean) / sqrt(var + eps), ±clip)` per dimension.
#[derive(Clone, Debug, PartialEq)]
pub struct ObsNormalizer {
    /// Running statistics of RAW observations.
    pub rms: RunningMeanStd,
    /// Clip bound after normalising (10, CleanRL/SB3).
    pub clip: f64,
    /// Added to the variance (1e-8).
    pub eps: f64,
    /// When true, [`Self::update`] is a no-op (evaluation, or a finished run).
    pub frozen: bool,
}

impl ObsNormalizer {
    /// Fresh statistics for `dim`-dimensional observations, clip 10, eps 1e-8, not frozen.
    pub fn new(dim: usize) -> Self {
        ObsNormalizer {
            rms: RunningMeanStd::new(dim),
            clip: 10.0,
            eps: 1e-8,
            frozen: false,
        }
    }

    /// Merges a rollout's raw observations `[rows, dim]` (rows in time-major, env-minor order)
    /// unless frozen. Call once per rollout: during the rollout, observations are normalised with
    /// the statistics as of the previous update (gym instead updates before every step).
    pub fn update(&mut self, raw_batch: &[f64]) {
        if !self.frozen {
            self.rms.update(raw_batch);
        }
    }

    /// [`update`](Self::update) from `split`'s parts of the rows
    /// ([`RunningMeanStd::update_in_parts`]).
    pub(crate) fn update_in_parts(&mut self, raw_batch: &[f64], split: Split<'_>) {
        if !self.frozen {
            self.rms.update_in_parts(raw_batch, split);
        }
    }

    /// Normalises `x` into `out`; both are `[rows, dim]` row-major (one or many observations).
    pub fn normalize(&self, x: &[f64], out: &mut [f64]) {
        let dim = self.rms.dim();
        assert_eq!(x.len(), out.len(), "ObsNormalizer::normalize: lengths");
        assert_eq!(x.len() % dim, 0, "ObsNormalizer::normalize: ragged batch");
        for (xr, or) in x.chunks_exact(dim).zip(out.chunks_exact_mut(dim)) {
            for k in 0..dim {
                let z = (xr[k] - self.rms.mean[k]) / (self.rms.var[k] + self.eps).sqrt();
                or[k] = z.clamp(-self.clip, self.clip);
            }
        }
    }
}

/// Reward scaling by the running std of the discounted return (no mean subtraction), per env.
///
/// For each env `n`: `ret_n ← ret_n·γ + r`, recorded, then `ret_n ← 0` if the step ended the episode
/// (terminated or truncated), as SB3's `VecNormalize`. The recorded returns of all envs feed one
/// shared [`RunningMeanStd`] of dim 1, and the scaled reward is `clip(r / sqrt(var + eps), ±clip)`.
#[derive(Clone, Debug, PartialEq)]
pub struct RewardScaler {
    /// `[N]` discounted-return accumulator of each env, carried across rollouts.
    pub returns: Vec<f64>,
    /// Running statistics (dim 1) of the recorded discounted returns.
    pub rms: RunningMeanStd,
    /// Discount of the accumulator (the agent's γ, 0.99).
    pub gamma: f64,
    /// Clip bound of the scaled reward (10).
    pub clip: f64,
    /// Added to the variance (1e-8).
    pub eps: f64,
    /// When true, [`Self::process`] still accumulates returns but does not update `rms`.
    pub frozen: bool,
}

impl RewardScaler {
    /// Zero accumulators for `n_envs` envs, fresh statistics, clip 10, eps 1e-8, not frozen.
    pub fn new(n_envs: usize, gamma: f64) -> Self {
        RewardScaler {
            returns: vec![0.0; n_envs],
            rms: RunningMeanStd::new(1),
            gamma,
            clip: 10.0,
            eps: 1e-8,
            frozen: false,
        }
    }

    /// Scales one raw reward with the current statistics.
    pub fn scale(&self, r: f64) -> f64 {
        (r / (self.rms.var[0] + self.eps).sqrt()).clamp(-self.clip, self.clip)
    }

    /// Processes one rollout after collection. `raw_rewards` and `dones` are `[T, N]` time-major
    /// (`dones` = terminated || truncated); `scaled_out` (`[T, N]`) receives the scaled rewards.
    ///
    /// Order: the accumulators run over the rows in order t = 0..T (env-minor), the `T·N` recorded
    /// returns update `rms` in ONE merge (unless frozen), then every reward of the rollout is scaled
    /// with the updated variance. (Gym scales step t with statistics up to step t; here a whole
    /// rollout shares one variance, which makes the result independent of thread timing.)
    pub fn process(&mut self, raw_rewards: &[f64], dones: &[bool], scaled_out: &mut [f64]) {
        self.process_in_parts(raw_rewards, dones, scaled_out, Split::here(1));
    }

    /// [`process`](Self::process), the recorded returns merged into the statistics from
    /// `split`'s parts ([`RunningMeanStd::update_in_parts`]).
    pub(crate) fn process_in_parts(
        &mut self,
        raw_rewards: &[f64],
        dones: &[bool],
        scaled_out: &mut [f64],
        split: Split<'_>,
    ) {
        let n = self.returns.len();
        assert!(n > 0, "RewardScaler::process: no envs");
        assert_eq!(
            raw_rewards.len() % n,
            0,
            "RewardScaler::process: ragged rollout"
        );
        assert_eq!(
            dones.len(),
            raw_rewards.len(),
            "RewardScaler::process: dones length"
        );
        assert_eq!(
            scaled_out.len(),
            raw_rewards.len(),
            "RewardScaler::process: out length"
        );
        let mut recorded = Vec::with_capacity(raw_rewards.len());
        for (rs, ds) in raw_rewards.chunks_exact(n).zip(dones.chunks_exact(n)) {
            for ((ret, &r), &d) in self.returns.iter_mut().zip(rs).zip(ds) {
                *ret = *ret * self.gamma + r;
                recorded.push(*ret);
                if d {
                    *ret = 0.0;
                }
            }
        }
        if !self.frozen {
            self.rms.update_in_parts(&recorded, split);
        }
        for (o, &r) in scaled_out.iter_mut().zip(raw_rewards) {
            *o = self.scale(r);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Rng, Stream};

    /// Two-pass population mean and variance of `[rows, dim]` data.
    fn direct_stats(data: &[f64], dim: usize) -> (Vec<f64>, Vec<f64>) {
        let rows = (data.len() / dim) as f64;
        let mean: Vec<f64> = (0..dim)
            .map(|k| data.iter().skip(k).step_by(dim).sum::<f64>() / rows)
            .collect();
        let var = (0..dim)
            .map(|k| {
                let it = data.iter().skip(k).step_by(dim);
                it.map(|x| (x - mean[k]).powi(2)).sum::<f64>() / rows
            })
            .collect();
        (mean, var)
    }

    /// Merging batches of 7 and 13 rows (dim 3) equals one update with their concatenation, both
    /// from the gym prior and, from a zero prior, the direct statistics of the concatenation;
    /// tolerance 1e-12. Also round-trips the flat state exactly.
    /// The statistics merged from 1, 2 or 5 parts of a batch are the batch's, to rounding; one
    /// part is `update`'s bits.
    #[test]
    fn parts_merge_to_the_statistics_of_the_batch() {
        let mut rng = Rng::new(4, Stream::Init, 2);
        let (rows, dim) = (23, 3);
        let data: Vec<f64> = (0..rows * dim)
            .map(|k| 3.0 * rng.normal() + k as f64 * 0.1)
            .collect();
        let mut whole = RunningMeanStd::new(dim);
        whole.update(&data);
        let mut one = RunningMeanStd::new(dim);
        one.update_in_parts(&data, Split::here(1));
        assert_eq!(one, whole);
        for shards in [2, 5] {
            let mut got = RunningMeanStd::new(dim);
            got.update_in_parts(&data, Split::here(shards));
            assert!((got.count - whole.count).abs() < 1e-12);
            for k in 0..dim {
                assert!(
                    (got.mean[k] - whole.mean[k]).abs() < 1e-12,
                    "{shards}: mean {k}"
                );
                assert!(
                    (got.var[k] - whole.var[k]).abs() < 1e-11,
                    "{shards}: var {k}"
                );
            }
        }
    }

    #[test]
    fn merge_equals_statistics_of_concatenation() {
        let mut rng = Rng::new(9, Stream::Env, 0);
        let dim = 3;
        let a: Vec<f64> = (0..7 * dim).map(|_| 2.0 + 3.0 * rng.normal()).collect();
        let b: Vec<f64> = (0..13 * dim).map(|_| -1.0 + 0.5 * rng.normal()).collect();
        let ab: Vec<f64> = a.iter().chain(&b).copied().collect();

        let mut seq = RunningMeanStd::new(dim);
        seq.update(&a);
        seq.update(&b);
        let mut once = RunningMeanStd::new(dim);
        once.update(&ab);
        assert!((seq.count - once.count).abs() < 1e-12 && (seq.count - 20.0001).abs() < 1e-12);
        for k in 0..dim {
            assert!((seq.mean[k] - once.mean[k]).abs() < 1e-12);
            assert!((seq.var[k] - once.var[k]).abs() < 1e-12);
        }

        let mut zero = RunningMeanStd {
            mean: vec![0.0; dim],
            var: vec![0.0; dim],
            count: 0.0,
        };
        zero.update(&a);
        zero.update(&b);
        let (mean, var) = direct_stats(&ab, dim);
        for k in 0..dim {
            assert!((zero.mean[k] - mean[k]).abs() < 1e-12, "mean {k}");
            assert!((zero.var[k] - var[k]).abs() < 1e-12, "var {k}");
        }
        assert_eq!(RunningMeanStd::from_slice(&seq.to_vec()), Some(seq));
        assert_eq!(RunningMeanStd::from_slice(&[1.0, 2.0]), None);
    }

    /// mean [1, −2], var [4, 0.25]: x = [3, −1.5] → [2/2, 0.5/0.5] = [1, 1] with eps = 0 (exact,
    /// 1e-12) and [2/sqrt(4 + 1e-8), 0.5/sqrt(0.25 + 1e-8)] with the default eps (1e-12). Two rows
    /// at once use the same statistics per column.
    #[test]
    fn normalize_hand_values() {
        let mut n = ObsNormalizer::new(2);
        n.rms.mean = vec![1.0, -2.0];
        n.rms.var = vec![4.0, 0.25];
        let x = [3.0, -1.5, 1.0, -3.0];
        let mut out = [0.0; 4];
        n.normalize(&x, &mut out);
        let expected = [
            2.0 / (4.0f64 + 1e-8).sqrt(),
            0.5 / (0.25f64 + 1e-8).sqrt(),
            0.0,
            -1.0 / (0.25f64 + 1e-8).sqrt(),
        ];
        for (o, e) in out.iter().zip(expected) {
            assert!((o - e).abs() < 1e-12);
        }
        n.eps = 0.0;
        n.normalize(&x, &mut out);
        for (o, e) in out.iter().zip([1.0, 1.0, 0.0, -2.0]) {
            assert!((o - e).abs() < 1e-12);
        }
    }

    /// With mean 0 and var 1, inputs ±25 clip to exactly ±10 and 9.5 passes (1e-7: the eps);
    /// a frozen normaliser ignores updates (exact).
    #[test]
    fn normalize_clips_and_freezes() {
        let mut n = ObsNormalizer::new(3);
        let mut out = [0.0; 3];
        n.normalize(&[25.0, -25.0, 9.5], &mut out);
        assert_eq!(out[..2], [10.0, -10.0]);
        assert!((out[2] - 9.5).abs() < 1e-7);
        n.frozen = true;
        let before = n.clone();
        n.update(&[1.0, 2.0, 3.0]);
        assert_eq!(n, before);
        n.frozen = false;
        n.update(&[1.0, 2.0, 3.0]);
        assert_ne!(n, before);
    }

    /// One env, γ = 0.5, rewards [1, 2, 3, 4], episode ends after step 1; tolerance 1e-12.
    #[test]
    fn reward_scaler_hand_sequence_with_reset() {
        let mut s = RewardScaler::new(1, 0.5);
        let mut out = [0.0; 4];
        s.process(
            &[1.0, 2.0, 3.0, 4.0],
            &[false, true, false, false],
            &mut out,
        );
        // ret: 1; 0.5·1 + 2 = 2.5 (then reset); 3; 0.5·3 + 4 = 5.5 (carried on).
        // Batch moments: mean 12/4 = 3, var (4 + 0.25 + 0 + 6.25)/4 = 2.625, count 4.
        // Merge with the prior (mean 0, var 1, count 1e-4), n = 4.0001:
        //   mean = 3·4/n, var = (1e-4 + 2.625·4 + 9·1e-4·4/n)/n ≈ 2.625184
        let n = 4.0001;
        let var = (1e-4 + 2.625 * 4.0 + 9.0 * 1e-4 * 4.0 / n) / n;
        assert!((s.rms.mean[0] - 12.0 / n).abs() < 1e-12);
        assert!((s.rms.var[0] - var).abs() < 1e-12);
        assert!((s.rms.var[0] - 2.625184).abs() < 1e-6);
        assert!((s.rms.count - n).abs() < 1e-12);
        assert_eq!(s.returns, vec![5.5]);
        for (o, r) in out.iter().zip([1.0, 2.0, 3.0, 4.0]) {
            assert!((o - r / (var + 1e-8).sqrt()).abs() < 1e-12);
        }
        // Clipping with these statistics: ±1e3/1.62 → ±10 exactly.
        assert_eq!(s.scale(1e3), 10.0);
        assert_eq!(s.scale(-1e3), -10.0);
        // The next rollout continues the accumulator: 0.5·5.5 + 1 = 3.75 is recorded, then reset.
        let mut out = [0.0; 2];
        s.process(&[1.0, 7.0], &[true, false], &mut out);
        assert_eq!(s.returns, vec![7.0]);
        let mut check = RunningMeanStd::new(1);
        check.update(&[1.0, 2.5, 3.0, 5.5]);
        check.update(&[3.75, 7.0]);
        assert_eq!(s.rms, check);
    }

    /// Two envs interleaved give each env its own accumulator (exact): env 0 ends at t = 0.
    #[test]
    fn reward_scaler_envs_have_separate_accumulators() {
        let mut s = RewardScaler::new(2, 0.5);
        s.frozen = true;
        let mut out = [0.0; 4];
        // rows: t0 = [1, 10], t1 = [2, 20]; env 0 done at t0.
        s.process(
            &[1.0, 10.0, 2.0, 20.0],
            &[true, false, false, false],
            &mut out,
        );
        // env 0: 1, reset, then 2; env 1: 10, then 5 + 20 = 25.
        assert_eq!(s.returns, vec![2.0, 25.0]);
        assert_eq!(s.rms, RunningMeanStd::new(1));
    }
}
