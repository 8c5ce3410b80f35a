//! A comparison of groups as a paper reports it: per group mean, median, IQM and optimality
//! gap with 95% intervals, the probability of improvement between groups, and the
//! performance profiles (docs/statistics.md).

use std::fmt::Write;
use std::path::PathBuf;

use serde::Serialize;

use super::plot::{Axes, Band, Bands};
use crate::eval::EvalResult;
use crate::figure::Format;
use crate::stats::{self, Bootstrap, Estimate, Scores};

/// One group's evaluated runs.
pub(crate) struct Group {
    pub name: String,
    pub dir: PathBuf,
    pub runs: Vec<EvalResult>,
}

/// One run's scores, as evaluated.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct RunScores {
    pub checkpoint: PathBuf,
    pub env_steps: u64,
    pub returns: Vec<f64>,
}

/// One group's figures.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct GroupFigures {
    pub group: String,
    pub dir: PathBuf,
    pub runs: Vec<RunScores>,
    pub mean: Estimate,
    pub median: Estimate,
    pub iqm: Estimate,
    pub optimality_gap: Estimate,
}

/// P(x > y) with its interval.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct Improvement {
    pub x: String,
    pub y: String,
    pub probability: Estimate,
}

/// Every group's performance profile on one grid of returns.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct Profiles {
    pub thresholds: Vec<f64>,
    /// Per group (in the order of [`Report::groups`]), the fraction above each threshold.
    pub fraction_above: Vec<Vec<Estimate>>,
}

/// The whole comparison.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct Report {
    pub episodes: usize,
    pub resamples: usize,
    pub seed: u64,
    /// The optimality gap's target return.
    pub target: f64,
    pub groups: Vec<GroupFigures>,
    /// P(x > y) for every ordered pair of different groups.
    pub improvement: Vec<Improvement>,
    pub profiles: Profiles,
}

/// Points on the performance profiles' grid of returns.
const PROFILE_POINTS: usize = 101;

/// The figures of `groups` (each run evaluated for the same episodes).
pub(crate) fn compare(groups: &[Group], boot: Bootstrap, target: f64) -> Result<Report, String> {
    let mut scores = Vec::new();
    for g in groups {
        let rows: Vec<Vec<f64>> = g.runs.iter().map(|r| r.returns.clone()).collect();
        scores.push(Scores::new(&rows).map_err(|e| format!("{}: {e}", g.name))?);
    }
    let episodes = scores.first().map_or(0, Scores::strata);
    let figures = groups
        .iter()
        .zip(&scores)
        .map(|(g, s)| GroupFigures {
            group: g.name.clone(),
            dir: g.dir.clone(),
            runs: g
                .runs
                .iter()
                .map(|r| RunScores {
                    checkpoint: r.checkpoint.clone(),
                    env_steps: r.env_steps,
                    returns: r.returns.clone(),
                })
                .collect(),
            mean: boot.interval(s, stats::mean),
            median: boot.interval(s, stats::median),
            iqm: boot.interval(s, stats::iqm),
            optimality_gap: boot.interval(s, |xs| stats::optimality_gap(xs, target)),
        })
        .collect();
    let mut improvement = Vec::new();
    for (i, x) in scores.iter().enumerate() {
        for (j, y) in scores.iter().enumerate() {
            if i != j {
                improvement.push(Improvement {
                    x: groups[i].name.clone(),
                    y: groups[j].name.clone(),
                    probability: boot.improvement(x, y),
                });
            }
        }
    }
    let all = scores.iter().flat_map(|s| s.all().iter().copied());
    let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
        (a.min(x), b.max(x))
    });
    let thresholds: Vec<f64> = (0..PROFILE_POINTS)
        .map(|k| lo + (hi - lo) * k as f64 / (PROFILE_POINTS - 1) as f64)
        .collect();
    let fraction_above = scores
        .iter()
        .map(|s| boot.profile(s, &thresholds))
        .collect();
    Ok(Report {
        episodes,
        resamples: boot.resamples,
        seed: boot.seed,
        target,
        groups: figures,
        improvement,
        profiles: Profiles {
            thresholds,
            fraction_above,
        },
    })
}

/// One column of the text report: which of a group's estimates it shows.
type Statistic = fn(&GroupFigures) -> &Estimate;

impl Report {
    /// The caption under the tables: what the numbers are.
    fn caption(&self) -> String {
        format!(
            "Evaluation return over runs × {} episodes; [95% CI] from the stratified bootstrap \
             ({} resamples, seed {}); optimality gap below {}.",
            self.episodes, self.resamples, self.seed, self.target
        )
    }

    /// The table as text, aligned, with P(improvement) below it.
    pub(crate) fn text(&self) -> String {
        let mut out = String::new();
        let w = self
            .groups
            .iter()
            .map(|g| g.group.chars().count())
            .chain(std::iter::once("group".len()))
            .max()
            .unwrap_or(0);
        let cell = |e: &Estimate| format!("{e:.1}");
        let cw = self
            .groups
            .iter()
            .flat_map(|g| [&g.mean, &g.median, &g.iqm, &g.optimality_gap])
            .map(|e| cell(e).chars().count())
            .chain(std::iter::once("optimality gap".len()))
            .max()
            .unwrap_or(0);
        // Two lines of under 80 columns on a terminal (issue 27 #10); Markdown keeps one.
        writeln!(
            out,
            "Evaluation return over runs × {} episodes; optimality gap below {};\n\
             [95% CI] from the stratified bootstrap ({} resamples, seed {}).",
            self.episodes, self.target, self.resamples, self.seed
        )
        .expect("writing to a String");
        // The four statistics side by side when they fit 80 columns, else two tables of two.
        let stats: [(&str, Statistic); 4] = [
            ("IQM", |g| &g.iqm),
            ("mean", |g| &g.mean),
            ("median", |g| &g.median),
            ("optimality gap", |g| &g.optimality_gap),
        ];
        let per_table = if w + 5 + 4 * (cw + 2) <= 80 { 4 } else { 2 };
        for (t, stats) in stats.chunks(per_table).enumerate() {
            if t > 0 {
                out.push('\n');
            }
            let mut head = format!("{:<w$} {:>4}", "group", "runs");
            for (name, _) in stats {
                head.push_str(&format!("  {name:<cw$}"));
            }
            writeln!(out, "{}", head.trim_end()).expect("writing to a String");
            for g in &self.groups {
                let mut line = format!("{:<w$} {:>4}", g.group, g.runs.len());
                for (_, stat) in stats {
                    line.push_str(&format!("  {:<cw$}", cell(stat(g))));
                }
                writeln!(out, "{}", line.trim_end()).expect("writing to a String");
            }
        }
        if !self.improvement.is_empty() {
            writeln!(out, "\nprobability of improvement [95% CI]:").expect("writing to a String");
            for p in &self.improvement {
                writeln!(out, "P({} > {}) = {:.2}", p.x, p.y, p.probability)
                    .expect("writing to a String");
            }
        }
        out
    }

    /// The same as Markdown tables.
    pub(crate) fn markdown(&self) -> String {
        let mut out = String::new();
        out.push_str("| group | runs | IQM [95% CI] | mean [95% CI] | median [95% CI] | optimality gap [95% CI] |\n");
        out.push_str("|---|---|---|---|---|---|\n");
        for g in &self.groups {
            writeln!(
                out,
                "| {} | {} | **{:.0}** [{:.0}, {:.0}] | {:.0} | {:.0} | {:.0} |",
                g.group,
                g.runs.len(),
                g.iqm.value,
                g.iqm.lo,
                g.iqm.hi,
                g.mean,
                g.median,
                g.optimality_gap
            )
            .expect("writing to a String");
        }
        writeln!(out, "\n{}", self.caption()).expect("writing to a String");
        if !self.improvement.is_empty() {
            out.push_str("\n| | P(improvement) [95% CI] |\n|---|---|\n");
            for p in &self.improvement {
                writeln!(out, "| P({} > {}) | {:.2} |", p.x, p.y, p.probability)
                    .expect("writing to a String");
            }
        }
        out
    }

    /// The performance profiles with their bands, as the bytes of a `format` file (SVG or
    /// PNG, [`crate::figure`]).
    pub(crate) fn profile(&self, format: Format) -> Result<Vec<u8>, String> {
        let bands: Vec<Band> = self
            .groups
            .iter()
            .zip(&self.profiles.fraction_above)
            .map(|(g, p)| Band {
                name: format!("{} ({} runs)", g.group, g.runs.len()),
                points: self
                    .profiles
                    .thresholds
                    .iter()
                    .zip(p)
                    .map(|(&t, e)| (t, e.value, e.lo, e.hi))
                    .collect(),
            })
            .collect();
        let axes = Axes {
            x: "return τ",
            y: "fraction of runs × episodes above τ",
            caption: "performance profile (95% bootstrap band)",
            x_format: |x| format!("{x:.0}"),
        };
        crate::figure::encode(
            &Bands {
                bands: &bands,
                axes: &axes,
            },
            format,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(returns: &[f64]) -> EvalResult {
        EvalResult {
            checkpoint: PathBuf::from("final.safetensors"),
            env_steps: 512,
            returns: returns.to_vec(),
            lengths: vec![1; returns.len()],
            mean: stats::mean(returns),
            std: 0.0,
            min: 0.0,
            max: 0.0,
            mean_length: 1.0,
        }
    }

    /// Two groups, the second above the first everywhere: its figures are higher, it improves
    /// on the first surely, and every figure is in the JSON and the tables.
    #[test]
    fn a_better_group_reads_as_better() {
        let groups = [
            Group {
                name: "low".into(),
                dir: "runs/low".into(),
                runs: vec![run(&[1.0, 2.0]), run(&[3.0, 4.0]), run(&[2.0, 2.0])],
            },
            Group {
                name: "high".into(),
                dir: "runs/high".into(),
                runs: vec![run(&[10.0, 12.0]), run(&[11.0, 11.0])],
            },
        ];
        let boot = Bootstrap {
            resamples: 100,
            seed: 0,
        };
        let r = compare(&groups, boot, 10.0).unwrap();
        assert_eq!(r.groups[0].mean.value, 14.0 / 6.0);
        // Six scores: one cut from each end of 1 2 2 2 3 4 leaves 2 2 2 3.
        assert_eq!(r.groups[0].iqm.value, 2.25);
        assert_eq!(r.groups[1].optimality_gap.value, 0.0);
        assert_eq!(r.improvement.len(), 2);
        assert_eq!(r.improvement[1].x, "high");
        assert_eq!(r.improvement[1].probability.value, 1.0);
        assert_eq!(r.improvement[0].probability.value, 0.0);
        let json = serde_json::to_value(&r).unwrap();
        for key in ["mean", "median", "iqm", "optimality_gap"] {
            assert!(json["groups"][1][key]["lo"].is_number(), "{key}");
        }
        assert_eq!(
            json["profiles"]["thresholds"].as_array().unwrap().len(),
            PROFILE_POINTS
        );
        let text = r.text();
        assert!(text.contains("P(high > low) = 1.00 [1.00, 1.00]"), "{text}");
        // The caption takes two lines that fit 80 columns (issue 27 #10).
        for line in text.lines().take(2) {
            assert!(line.chars().count() <= 80, "{line}");
        }
        assert!(
            text.lines().nth(1).unwrap().starts_with("[95% CI] from"),
            "{text}"
        );
        assert!(
            r.markdown().contains("| high | 2 | **11** ["),
            "{}",
            r.markdown()
        );
        let svg = String::from_utf8(r.profile(Format::Svg).unwrap()).unwrap();
        assert_eq!(svg.matches("<polygon").count(), 2);
        assert!(r
            .profile(Format::Png)
            .unwrap()
            .starts_with(b"\x89PNG\r\n\x1a\n"));
    }

    /// Walker2d-sized returns make each cell 23 characters: the table then splits into two
    /// of two statistics, every line within 80 columns and every group in both.
    #[test]
    fn a_wide_table_splits_in_two_under_80_columns() {
        let group = |name: &str, base: f64| Group {
            name: name.into(),
            dir: format!("runs/{name}").into(),
            runs: (0..5)
                .map(|i| run(&[base + 100.0 * i as f64, base + 37.5 * i as f64]))
                .collect(),
        };
        let groups = [group("ppo-best", 3817.25), group("ppo-default", 4133.5)];
        let boot = Bootstrap {
            resamples: 100,
            seed: 0,
        };
        let text = compare(&groups, boot, 5000.0).unwrap().text();
        for line in text.lines() {
            assert!(
                line.chars().count() <= 80,
                "{} columns: {line}",
                line.chars().count()
            );
        }
        let heads: Vec<&str> = text.lines().filter(|l| l.starts_with("group")).collect();
        assert_eq!(heads.len(), 2, "{text}");
        assert!(
            heads[0].contains("IQM") && heads[0].contains("mean"),
            "{text}"
        );
        assert!(
            heads[1].contains("median") && heads[1].contains("optimality gap"),
            "{text}"
        );
        assert_eq!(
            text.lines()
                .filter(|l| l.starts_with("ppo-default "))
                .count(),
            2
        );
        // The same report with small numbers stays one table (a_better_group_reads_as_better).
        let small = [("a", 1.0), ("b", 2.0)].map(|(name, x)| Group {
            name: name.into(),
            dir: name.into(),
            runs: vec![run(&[x, x + 1.0]), run(&[x + 0.5, x])],
        });
        let text = compare(&small, boot, 5.0).unwrap().text();
        assert_eq!(
            text.lines().filter(|l| l.starts_with("group")).count(),
            1,
            "{text}"
        );
    }

    #[test]
    fn groups_with_other_episode_counts_are_refused() {
        let g = Group {
            name: "g".into(),
            dir: "g".into(),
            runs: vec![run(&[1.0]), run(&[1.0, 2.0])],
        };
        let e = compare(
            &[g],
            Bootstrap {
                resamples: 1,
                seed: 0,
            },
            1.0,
        )
        .unwrap_err();
        assert!(e.starts_with("g: run 2 has 2 scores"), "{e}");
    }
}
