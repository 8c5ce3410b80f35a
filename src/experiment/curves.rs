//! Training curves across seeds: at each point, an aggregate over the runs that reach it and
//! its 95% bootstrap interval (docs/statistics.md, "Curves across seeds").
//!
//! Runs are read on the x values of the run that reaches furthest, each run linearly
//! interpolated between its own rows; a run counts at a point only between its first and last
//! row, so where runs are of unequal length the aggregate is over fewer of them, and the
//! per-point run count says how many.

use crate::stats::{Bootstrap, Estimate, Scores};

/// A curve's value at `x`, interpolated between its neighbouring points; `None` outside the
/// curve. The points are in increasing x.
pub(crate) fn value_at(curve: &[(f64, f64)], x: f64) -> Option<f64> {
    let (first, last) = (curve.first()?, curve.last()?);
    if x < first.0 || x > last.0 {
        return None;
    }
    let i = curve.partition_point(|p| p.0 < x);
    let b = curve[i];
    if b.0 == x || i == 0 {
        return Some(b.1);
    }
    let a = curve[i - 1];
    Some(a.1 + (b.1 - a.1) * (x - a.0) / (b.0 - a.0))
}

/// One point of an aggregated curve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Point {
    pub x: f64,
    /// How many runs have data here.
    pub runs: usize,
    pub estimate: Estimate,
}

/// `stat` over the runs at each x of the furthest-reaching run, with its bootstrap interval
/// (runs resampled with replacement).
pub(crate) fn aggregate(
    curves: &[Vec<(f64, f64)>],
    stat: fn(&[f64]) -> f64,
    boot: Bootstrap,
) -> Vec<Point> {
    let Some(longest) = curves
        .iter()
        .filter(|c| !c.is_empty())
        .max_by(|a, b| a[a.len() - 1].0.total_cmp(&b[b.len() - 1].0))
    else {
        return Vec::new();
    };
    longest
        .iter()
        .filter_map(|&(x, _)| {
            let rows: Vec<Vec<f64>> = curves
                .iter()
                .filter_map(|c| value_at(c, x))
                .map(|v| vec![v])
                .collect();
            let scores = Scores::new(&rows).ok()?;
            Some(Point {
                x,
                runs: rows.len(),
                estimate: boot.interval(&scores, stat),
            })
        })
        .collect()
}

/// How an aggregated curve covers its `all` runs: `None` if every point has them all, else
/// the first and last x that do (`None` inside if no point has them all).
pub(crate) fn coverage(points: &[Point], all: usize) -> Option<Option<(f64, f64)>> {
    if points.iter().all(|p| p.runs == all) {
        return None;
    }
    let mut full = points.iter().filter(|p| p.runs == all).map(|p| p.x);
    let first = full.next();
    Some(first.map(|a| (a, full.next_back().unwrap_or(a))))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::mean;

    #[test]
    fn values_interpolate_inside_a_curve_only() {
        let c = [(0.0, 2.0), (20.0, 22.0), (30.0, 0.0)];
        assert_eq!(value_at(&c, 10.0), Some(12.0));
        assert_eq!(value_at(&c, 20.0), Some(22.0));
        assert_eq!(value_at(&c, 0.0), Some(2.0));
        assert_eq!(value_at(&c, 25.0), Some(11.0));
        assert_eq!(value_at(&c, 31.0), None);
        assert_eq!(value_at(&c, -1.0), None);
        assert_eq!(value_at(&[], 0.0), None);
    }

    /// Unequal curves: the grid is the longest run's; the shorter run counts up to its end
    /// (interpolated where its x values differ) and not after; a run that starts later is left
    /// out before its start. Hand-computed means.
    #[test]
    fn curves_of_unequal_length_aggregate_where_runs_have_data() {
        let curves = vec![
            vec![(0.0, 0.0), (10.0, 10.0), (20.0, 20.0), (30.0, 30.0)],
            vec![(0.0, 2.0), (20.0, 22.0)],
            vec![(10.0, 40.0), (20.0, 40.0)],
        ];
        let boot = Bootstrap {
            resamples: 100,
            seed: 0,
        };
        let p = aggregate(&curves, mean, boot);
        let got: Vec<(f64, usize, f64)> =
            p.iter().map(|p| (p.x, p.runs, p.estimate.value)).collect();
        assert_eq!(
            got,
            [
                (0.0, 2, 1.0),
                (10.0, 3, (10.0 + 12.0 + 40.0) / 3.0),
                (20.0, 3, (20.0 + 22.0 + 40.0) / 3.0),
                (30.0, 1, 30.0),
            ]
        );
        assert_eq!(coverage(&p, 3), Some(Some((10.0, 20.0))));
        assert_eq!(coverage(&p[1..3], 3), None);
        assert_eq!(coverage(&p[3..], 3), Some(None));
        // One run at a point: nothing to resample, the interval is the point.
        assert_eq!(p[3].estimate.lo, 30.0);
        assert_eq!(p[3].estimate.hi, 30.0);
        assert!(p[1].estimate.lo < p[1].estimate.value && p[1].estimate.value < p[1].estimate.hi);
    }
}
