//! Aggregate figures of a group of runs with stratified bootstrap confidence intervals, after
//! Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice" (docs/statistics.md).
//!
//! A group's scores are a `runs × strata` matrix. In walker a stratum is an evaluation
//! episode index: `walker eval` gives episode *j* of every run the same reset noise, so column
//! *j* holds every run's return from one start state, as a column of the paper's matrix holds
//! every run's score on one task. The aggregates (mean, median, interquartile mean, optimality
//! gap) are taken over all the matrix's scores. A bootstrap resample draws, for each column
//! separately, as many runs as there are with replacement (the paper's stratified bootstrap);
//! the 95% interval is the 2.5th to 97.5th percentile of the aggregate over the resamples.
//! Resample *r* draws from the stream `(seed, Bootstrap, r)`, so a seed gives the same
//! intervals on every machine and in any order.

use serde::Serialize;

use crate::rng::{Rng, Stream};

/// A `runs × strata` matrix of scores, row by row.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Scores {
    runs: usize,
    strata: usize,
    values: Vec<f64>,
}

impl Scores {
    /// One row per run, each with a score per stratum (all rows as long, none empty).
    pub(crate) fn new(rows: &[Vec<f64>]) -> Result<Scores, String> {
        let strata = rows.first().map_or(0, Vec::len);
        if strata == 0 {
            return Err("a group needs at least one run with at least one score".into());
        }
        if let Some(r) = rows.iter().position(|r| r.len() != strata) {
            return Err(format!(
                "run {} has {} scores where the first has {strata}; evaluate every run with \
                 the same number of episodes",
                r + 1,
                rows[r].len()
            ));
        }
        Ok(Scores {
            runs: rows.len(),
            strata,
            values: rows.concat(),
        })
    }

    pub(crate) fn strata(&self) -> usize {
        self.strata
    }

    /// Every score, row by row.
    pub(crate) fn all(&self) -> &[f64] {
        &self.values
    }

    fn at(&self, run: usize, stratum: usize) -> f64 {
        self.values[run * self.strata + stratum]
    }

    /// A stratified resample: per stratum, `runs` runs drawn with replacement.
    fn resample(&self, rng: &mut Rng) -> Scores {
        let mut values = vec![0.0; self.values.len()];
        for j in 0..self.strata {
            for i in 0..self.runs {
                let k = rng.below(self.runs as u64) as usize;
                values[i * self.strata + j] = self.at(k, j);
            }
        }
        Scores {
            values,
            ..self.clone()
        }
    }
}

/// The `q` quantile (0 ≤ q ≤ 1) of sorted values, interpolating linearly between neighbours
/// (NumPy's default).
pub(crate) fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

fn sorted(xs: &[f64]) -> Vec<f64> {
    let mut s = xs.to_vec();
    s.sort_by(f64::total_cmp);
    s
}

pub(crate) fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

pub(crate) fn median(xs: &[f64]) -> f64 {
    quantile(&sorted(xs), 0.5)
}

/// The interquartile mean: the mean of the middle half, ⌊n/4⌋ scores cut from each end (as
/// SciPy's `trim_mean(x, 0.25)`, which rliable uses).
pub(crate) fn iqm(xs: &[f64]) -> f64 {
    let s = sorted(xs);
    let cut = s.len() / 4;
    mean(&s[cut..s.len() - cut])
}

/// The optimality gap: how far the scores fall short of `target` on average, a score above
/// the target counting as the target (`target − mean(min(x, target))`). Lower is better.
pub(crate) fn optimality_gap(xs: &[f64], target: f64) -> f64 {
    target - xs.iter().map(|&x| x.min(target)).sum::<f64>() / xs.len() as f64
}

/// The probability that a run of `x` scores higher than a run of `y` on a stratum drawn at
/// random, ties counting half (the Mann–Whitney U statistic over `runs_x × runs_y`, averaged
/// over strata).
pub(crate) fn probability_of_improvement(x: &Scores, y: &Scores) -> f64 {
    let mut total = 0.0;
    for j in 0..x.strata {
        let mut wins = 0.0;
        for a in 0..x.runs {
            for b in 0..y.runs {
                let (u, v) = (x.at(a, j), y.at(b, j));
                wins += if u > v {
                    1.0
                } else if u == v {
                    0.5
                } else {
                    0.0
                };
            }
        }
        total += wins / (x.runs * y.runs) as f64;
    }
    total / x.strata as f64
}

/// A figure and its 95% bootstrap interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub(crate) struct Estimate {
    pub value: f64,
    pub lo: f64,
    pub hi: f64,
}

impl std::fmt::Display for Estimate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p = f.precision().unwrap_or(1);
        write!(f, "{:.p$} [{:.p$}, {:.p$}]", self.value, self.lo, self.hi)
    }
}

/// The stratified bootstrap: how many resamples, from which seed.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Bootstrap {
    pub resamples: usize,
    pub seed: u64,
}

impl Bootstrap {
    /// The generator of resample `r`.
    fn rng(&self, r: usize) -> Rng {
        Rng::new(self.seed, Stream::Bootstrap, r as u64)
    }

    /// `stat` of the scores and its 95% percentile interval over the resamples.
    pub(crate) fn interval(&self, scores: &Scores, stat: impl Fn(&[f64]) -> f64) -> Estimate {
        let draws: Vec<f64> = (0..self.resamples)
            .map(|r| stat(scores.resample(&mut self.rng(r)).all()))
            .collect();
        estimate(stat(scores.all()), draws)
    }

    /// The probability of improvement of `x` over `y` and its interval, both groups resampled
    /// (independently) in each resample.
    pub(crate) fn improvement(&self, x: &Scores, y: &Scores) -> Estimate {
        let draws: Vec<f64> = (0..self.resamples)
            .map(|r| {
                let mut rng = self.rng(r);
                let (a, b) = (x.resample(&mut rng), y.resample(&mut rng));
                probability_of_improvement(&a, &b)
            })
            .collect();
        estimate(probability_of_improvement(x, y), draws)
    }

    /// The performance profile at each of `thresholds`: the fraction of scores above it, with
    /// its interval.
    pub(crate) fn profile(&self, scores: &Scores, thresholds: &[f64]) -> Vec<Estimate> {
        let above =
            |xs: &[f64], t: f64| xs.iter().filter(|&&x| x > t).count() as f64 / xs.len() as f64;
        // One resample at a time, every threshold's draw taken from it: the memory is a draw
        // per threshold and resample, not a copy of the scores per resample.
        let mut draws = vec![Vec::with_capacity(self.resamples); thresholds.len()];
        for r in 0..self.resamples {
            let s = scores.resample(&mut self.rng(r));
            for (d, &t) in draws.iter_mut().zip(thresholds) {
                d.push(above(s.all(), t));
            }
        }
        thresholds
            .iter()
            .zip(draws)
            .map(|(&t, d)| estimate(above(scores.all(), t), d))
            .collect()
    }
}

/// What one resample of `walker eval`'s comparison costs, for groups of `runs[g]` runs of
/// `strata` scores each: (elementary steps, numbers kept). Each group's four figures (a sort
/// each) and its performance profile of about 100 thresholds go over its scores; P(improvement)
/// compares every pair of runs of every ordered pair of groups.
pub(crate) fn report_cost(runs: &[usize], strata: usize) -> (f64, f64) {
    let f = |x: usize| x as f64;
    let mut work = 0.0;
    for (i, &x) in runs.iter().enumerate() {
        let n = f(x) * f(strata);
        work += n * (4.0 * (2.0 + n.max(2.0).log2()) + 101.0);
        for (j, &y) in runs.iter().enumerate() {
            if i != j {
                work += f(x) * f(y) * f(strata);
            }
        }
    }
    let kept = f(runs.len()) * (4.0 + 101.0) + f(runs.len() * runs.len());
    (work, kept)
}

/// What one resample of a plot's band costs for `curves` (one per run): the aggregate over
/// the runs at every point of the longest, a sort each. (Elementary steps, numbers kept.)
pub(crate) fn curve_cost(curves: &[Vec<(f64, f64)>]) -> (f64, f64) {
    let points = curves.iter().map(Vec::len).max().unwrap_or(0) as f64;
    let runs = curves.len().max(2) as f64;
    (points * runs * (2.0 + runs.log2()), points)
}

/// A point value with the 2.5th and 97.5th percentiles of its bootstrap draws (the value
/// itself when there are none).
fn estimate(value: f64, draws: Vec<f64>) -> Estimate {
    if draws.is_empty() {
        return Estimate {
            value,
            lo: value,
            hi: value,
        };
    }
    let s = sorted(&draws);
    Estimate {
        value,
        lo: quantile(&s, 0.025),
        hi: quantile(&s, 0.975),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scores(rows: &[&[f64]]) -> Scores {
        Scores::new(&rows.iter().map(|r| r.to_vec()).collect::<Vec<_>>()).unwrap()
    }

    /// Hand-computed: the middle half of 1..=8 is 3, 4, 5, 6; of five scores one is cut from
    /// each end; fewer than four keep them all.
    #[test]
    fn iqm_trims_a_quarter_from_each_end() {
        assert_eq!(iqm(&[8.0, 1.0, 7.0, 2.0, 6.0, 3.0, 5.0, 4.0]), 4.5);
        assert_eq!(iqm(&[100.0, 2.0, 1.0, 4.0, 3.0]), 3.0);
        assert_eq!(iqm(&[1.0, 2.0, 9.0]), 4.0);
        // n = 12: three cut from each end, the mean of 4..=9.
        let xs: Vec<f64> = (1..=12).rev().map(f64::from).collect();
        assert_eq!(iqm(&xs), 6.5);
    }

    /// Hand-computed: with target 10, scores 4, 10, 16 count as 4, 10, 10: the gap is
    /// 10 − 8 = 2. All at or above the target: no gap.
    #[test]
    fn optimality_gap_counts_only_the_shortfall() {
        assert_eq!(optimality_gap(&[4.0, 10.0, 16.0], 10.0), 2.0);
        assert_eq!(optimality_gap(&[12.0, 30.0], 10.0), 0.0);
        assert_eq!(optimality_gap(&[-5.0, 5.0], 10.0), 10.0);
        assert_eq!(median(&[3.0, 1.0, 2.0, 10.0]), 2.5);
        assert_eq!(mean(&[3.0, 1.0, 2.0, 10.0]), 4.0);
    }

    /// Identical groups: each is as likely to win (0.5); a group above every run of the
    /// other on every stratum wins surely (1), and the other loses surely (0). Hand-computed:
    /// [1, 3] against [2, 2] on one stratum wins 2 of the 4 pairs (3 > 2 twice).
    #[test]
    fn probability_of_improvement_on_known_cases() {
        let a = scores(&[&[1.0, 5.0], &[2.0, 4.0], &[3.0, 3.0]]);
        assert_eq!(probability_of_improvement(&a, &a), 0.5);
        let b = scores(&[&[10.0, 10.0], &[11.0, 12.0]]);
        assert_eq!(probability_of_improvement(&b, &a), 1.0);
        assert_eq!(probability_of_improvement(&a, &b), 0.0);
        let c = scores(&[&[1.0], &[3.0]]);
        let d = scores(&[&[2.0], &[2.0]]);
        assert_eq!(probability_of_improvement(&c, &d), 0.5);
        let e = scores(&[&[2.0], &[3.0]]);
        // 2 vs 2 ties (0.5), 2 vs 2 ties, 3 > 2, 3 > 2: (0.5 + 0.5 + 1 + 1) / 4.
        assert_eq!(probability_of_improvement(&e, &d), 0.75);
        let boot = Bootstrap {
            resamples: 200,
            seed: 1,
        };
        let same = boot.improvement(&a, &a);
        assert_eq!(same.value, 0.5);
        assert!(same.lo <= 0.5 && same.hi >= 0.5, "{same:?}");
        assert_eq!(
            boot.improvement(&b, &a),
            Estimate {
                value: 1.0,
                lo: 1.0,
                hi: 1.0
            }
        );
    }

    /// Over repeated draws from a known distribution, the 95% intervals of the mean and the
    /// IQM hold the true value (3 for both: the normal is symmetric) about 95% of the time.
    /// 400 draws give a binomial standard error of 1.1 points. The percentile bootstrap
    /// covers a little less than nominal at this size: resampling n runs within a stratum
    /// shrinks the variance by (n − 1)/n, so 20 runs × 4 strata give about 94% (10 × 8 gave
    /// 93%).
    #[test]
    fn bootstrap_intervals_cover_95_percent() {
        let (draws, runs, strata) = (400, 20, 4);
        let boot = Bootstrap {
            resamples: 500,
            seed: 11,
        };
        let mut data = Rng::new(5, Stream::Eval, 0);
        let (mut hit_mean, mut hit_iqm) = (0, 0);
        for _ in 0..draws {
            let rows: Vec<Vec<f64>> = (0..runs)
                .map(|_| (0..strata).map(|_| 3.0 + 2.0 * data.normal()).collect())
                .collect();
            let s = Scores::new(&rows).unwrap();
            let m = boot.interval(&s, mean);
            let q = boot.interval(&s, iqm);
            assert!(m.lo <= m.value && m.value <= m.hi, "{m:?}");
            hit_mean += (m.lo <= 3.0 && 3.0 <= m.hi) as usize;
            hit_iqm += (q.lo <= 3.0 && 3.0 <= q.hi) as usize;
        }
        for (name, hits) in [("mean", hit_mean), ("IQM", hit_iqm)] {
            let coverage = hits as f64 / draws as f64;
            eprintln!("{name}: coverage {coverage}");
            assert!((0.91..=0.98).contains(&coverage), "{name}: {coverage}");
        }
    }

    /// Resamples keep each stratum's values: a stratum whose runs all agree never moves, so
    /// the interval of that column alone is a point.
    #[test]
    fn resamples_stay_within_their_stratum() {
        let s = scores(&[&[1.0, 7.0], &[2.0, 7.0], &[3.0, 7.0]]);
        let mut rng = Rng::new(3, Stream::Bootstrap, 0);
        for _ in 0..50 {
            let r = s.resample(&mut rng);
            for i in 0..3 {
                assert!((1.0..=3.0).contains(&r.at(i, 0)));
                assert_eq!(r.at(i, 1), 7.0);
            }
        }
        let boot = Bootstrap {
            resamples: 100,
            seed: 2,
        };
        assert_eq!(boot.interval(&s, mean), boot.interval(&s, mean));
        assert_ne!(
            boot.interval(&s, mean),
            Bootstrap { seed: 3, ..boot }.interval(&s, mean)
        );
    }

    /// The profile falls from 1 to 0 across the scores: hand-computed at three thresholds.
    #[test]
    fn profile_counts_the_scores_above_each_threshold() {
        let s = scores(&[&[1.0, 2.0], &[3.0, 4.0]]);
        let boot = Bootstrap {
            resamples: 50,
            seed: 1,
        };
        let p = boot.profile(&s, &[0.0, 2.5, 4.0]);
        let values: Vec<f64> = p.iter().map(|e| e.value).collect();
        assert_eq!(values, [1.0, 0.5, 0.0]);
        assert!(p.iter().all(|e| e.lo <= e.value && e.value <= e.hi));
    }

    #[test]
    fn ragged_or_empty_groups_are_refused() {
        assert!(Scores::new(&[]).is_err());
        let e = Scores::new(&[vec![1.0, 2.0], vec![3.0]]).unwrap_err();
        assert!(e.contains("same number of episodes"), "{e}");
    }
}
