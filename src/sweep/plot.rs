//! A sweep's figures ([`crate::figure`], SVG or PNG by extension): the objective against each
//! key; under halving each trial's objective from rung to rung (its survival); under PBT each
//! member's objective by generation, each key's schedule, and the lineage (who copied whom).

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;

use super::record::{value_text, Record};
use super::space::{Domain, SchedulerKind, Space};
use crate::figure::{self, Figure, FAMILY};

/// Points or lines on two axes; the `highlight`ed series drawn thick.
struct Chart {
    caption: String,
    x: String,
    y: String,
    /// One series per trial: its points in order.
    series: Vec<Vec<(f64, f64)>>,
    lines: bool,
    highlight: Option<usize>,
    /// Labels of whole-number x positions (a choice's values), else numbers.
    x_labels: Option<Vec<String>>,
}

impl Figure for Chart {
    fn size(&self) -> (u32, u32) {
        (900, 560)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
        root.fill(&WHITE).map_err(err)?;
        let pts = self.series.iter().flatten().filter(|p| p.1.is_finite());
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(x, y) in pts {
            (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
        }
        if x0 > x1 {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        let (xp, yp) = (((x1 - x0) * 0.05).max(0.5), ((y1 - y0) * 0.05).max(1e-3));
        let mut chart = ChartBuilder::on(root)
            .caption(&self.caption, (FAMILY, figure::CAPTION))
            .margin(15)
            .x_label_area_size(56)
            .y_label_area_size(80)
            .build_cartesian_2d((x0 - xp)..(x1 + xp), (y0 - yp)..(y1 + yp))
            .map_err(err)?;
        let labels = self.x_labels.clone();
        let decimals = if y1 - y0 > 10.0 { 0 } else { 2 };
        chart
            .configure_mesh()
            .label_style((FAMILY, figure::TICKS))
            .axis_desc_style((FAMILY, figure::DESC))
            .x_label_formatter(&|x| match &labels {
                Some(l) if (x - x.round()).abs() < 1e-9 && *x >= 0.0 => {
                    l.get(x.round() as usize).cloned().unwrap_or_default()
                }
                Some(_) => String::new(),
                None => super::record::number(*x),
            })
            .y_label_formatter(&|y| format!("{y:.decimals$}"))
            .x_desc(&self.x)
            .y_desc(&self.y)
            .draw()
            .map_err(err)?;
        for (i, s) in self.series.iter().enumerate() {
            let hot = self.highlight == Some(i);
            let color = if hot {
                RGBColor(200, 40, 40).to_rgba()
            } else {
                crate::figure::series_color(i).mix(0.7)
            };
            let s: Vec<(f64, f64)> = s.iter().copied().filter(|p| p.1.is_finite()).collect();
            if self.lines {
                chart
                    .draw_series(LineSeries::new(
                        s.clone(),
                        color.stroke_width(if hot { 4 } else { 2 }),
                    ))
                    .map_err(err)?;
            }
            chart
                .draw_series(
                    s.iter()
                        .map(|&p| Circle::new(p, if hot { 7 } else { 5 }, color.filled())),
                )
                .map_err(err)?;
        }
        Ok(())
    }
}

/// Writes the sweep's figures into `dir` as `ext` files: `objective-<key>` for every key
/// (each trial at the first rung, which all trained), and `rungs` under halving. Returns
/// their paths.
pub(crate) fn write_all(
    record: &Record,
    space: &Space,
    dir: &Path,
    ext: &str,
) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir)?;
    let mut written = Vec::new();
    let first = |t: &super::record::Trial| t.scores.first().map_or(f64::NAN, |s| s.objective);
    let steps = record.budgets.first().copied().unwrap_or(0);
    // The values each trial scored its first score with (a PBT member's first, not its last).
    let initial = |t: &'_ super::record::Trial| -> super::space::Params {
        t.schedule
            .first()
            .map_or_else(|| t.params.clone(), |s| s.params.clone())
    };
    for (key, domain) in &space.keys {
        let (x, labels) = match domain {
            Domain::Choice(v) => (key.clone(), Some(v.iter().map(value_text).collect())),
            d if d.is_log() => (format!("{key} (log scale: ln)"), None),
            _ => (key.clone(), None),
        };
        let series = record
            .trials
            .iter()
            .map(|t| vec![(domain.coordinate(&initial(t)[key]), first(t))])
            .collect();
        let chart = Chart {
            caption: format!("{} after {} steps, by {key}", record.objective, steps),
            x,
            y: record.objective.clone(),
            series,
            lines: false,
            highlight: record.best,
            x_labels: labels,
        };
        let path = dir.join(format!("objective-{}.{ext}", key.replace('.', "-")));
        figure::write(&chart, &path)?;
        written.push(path);
    }
    let by_steps = record
        .trials
        .iter()
        .map(|t| {
            t.scores
                .iter()
                .map(|s| (s.steps as f64, s.objective))
                .collect()
        })
        .collect();
    if record.scheduler == SchedulerKind::Pbt {
        let chart = Chart {
            caption: "population-based training: each member's objective by generation".into(),
            x: "env steps".into(),
            y: record.objective.clone(),
            series: by_steps,
            lines: true,
            highlight: record.best,
            x_labels: None,
        };
        let path = dir.join(format!("generations.{ext}"));
        figure::write(&chart, &path)?;
        written.push(path);
        for (key, domain) in &space.keys {
            let path = dir.join(format!("schedule-{}.{ext}", key.replace('.', "-")));
            figure::write(&schedule(record, key, domain), &path)?;
            written.push(path);
        }
        let path = dir.join(format!("lineage.{ext}"));
        figure::write(&Lineage::of(record), &path)?;
        written.push(path);
    } else if record.budgets.len() > 1 {
        // A trial stopped at a rung is a point; a promoted one's line joins its rungs.
        let chart = Chart {
            caption: "successive halving: each trial's objective at the rungs it reached".into(),
            x: "env steps".into(),
            y: record.objective.clone(),
            series: by_steps,
            lines: true,
            highlight: record.best,
            x_labels: None,
        };
        let path = dir.join(format!("rungs.{ext}"));
        figure::write(&chart, &path)?;
        written.push(path);
    }
    Ok(written)
}

/// A key's value as a schedule's height: its internal coordinate (ln for the log domains), or
/// for a choice the number itself (else its place in the list).
fn height(domain: &Domain, value: &toml::Value) -> f64 {
    match (domain, value) {
        (Domain::Choice(_), toml::Value::Float(x)) => *x,
        (Domain::Choice(_), toml::Value::Integer(i)) => *i as f64,
        _ => domain.coordinate(value),
    }
}

/// PBT: each member's value of `key` against env steps, a step from each segment's start to
/// the next (or the end of training).
fn schedule(record: &Record, key: &str, domain: &Domain) -> Chart {
    let end = record.budgets.last().copied().unwrap_or(0) as f64;
    let series = record
        .trials
        .iter()
        .map(|t| {
            let mut pts = Vec::new();
            for (k, seg) in t.schedule.iter().enumerate() {
                let y = height(domain, &seg.params[key]);
                let to = t.schedule.get(k + 1).map_or(end, |next| next.steps as f64);
                pts.push((seg.steps as f64, y));
                pts.push((to, y));
            }
            pts
        })
        .collect();
    let y = if domain.is_log() {
        format!("{key} (log scale: ln)")
    } else {
        key.to_string()
    };
    Chart {
        caption: format!("population-based training: each member's {key}"),
        x: "env steps".into(),
        y,
        series,
        lines: true,
        highlight: record.best,
        x_labels: None,
    }
}

/// PBT's lineage: one row per member, one column per generation. A row's colour is the member
/// whose weights it carries (its own until it copies); at a generation's end a copy is a
/// vertical line from the copied member's row to the copying member's, ending in a dot.
struct Lineage {
    members: usize,
    /// Generations' ends in env steps (the x positions 1, 2, …).
    ends: Vec<u64>,
    /// `[generation][member]`: whose weights the member carries during that generation.
    carries: Vec<Vec<usize>>,
    /// `(generation end, member, from)`: the copies.
    copies: Vec<(usize, usize, usize)>,
}

impl Lineage {
    fn of(record: &Record) -> Lineage {
        let members = record.trials.len();
        let mut now: Vec<usize> = (0..members).collect();
        let mut carries = vec![now.clone()];
        let mut copies = Vec::new();
        for (g, generation) in record.generations.iter().enumerate() {
            let before = now.clone();
            for e in &generation.exploits {
                now[e.member] = before[e.from];
                copies.push((g + 1, e.member, e.from));
            }
            carries.push(now.clone());
        }
        carries.truncate(record.budgets.len().max(1));
        Lineage {
            members,
            ends: record.budgets.clone(),
            carries,
            copies,
        }
    }
}

impl Figure for Lineage {
    fn size(&self) -> (u32, u32) {
        (900, (200 + 40 * self.members as u32).min(1600))
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
        root.fill(&WHITE).map_err(err)?;
        let (g, n) = (self.carries.len() as f64, self.members as f64);
        let mut chart = ChartBuilder::on(root)
            .caption(
                "population-based training: who copied whom",
                (FAMILY, figure::CAPTION),
            )
            .margin(15)
            .x_label_area_size(56)
            .y_label_area_size(100)
            .build_cartesian_2d(-0.2..(g + 0.2), -0.5..(n - 0.5))
            .map_err(err)?;
        let ends = &self.ends;
        chart
            .configure_mesh()
            .disable_mesh()
            .label_style((FAMILY, figure::TICKS))
            .axis_desc_style((FAMILY, figure::DESC))
            .x_labels(self.carries.len() + 1)
            .y_labels(self.members.min(40))
            .x_label_formatter(&|x| {
                let k = x.round();
                if (x - k).abs() > 1e-9 || k < 0.0 {
                    return String::new();
                }
                match k as usize {
                    0 => "0".into(),
                    k => ends.get(k - 1).map(|s| s.to_string()).unwrap_or_default(),
                }
            })
            .y_label_formatter(&|y| {
                let k = y.round();
                if (y - k).abs() > 1e-9 || k < 0.0 {
                    String::new()
                } else {
                    format!("trial-{:03}", k as usize)
                }
            })
            .x_desc("env steps at each generation's end")
            .y_desc("member")
            .draw()
            .map_err(err)?;
        let colour = crate::figure::series_color;
        for (k, row) in self.carries.iter().enumerate() {
            for (m, &from) in row.iter().enumerate() {
                let (x0, x1, y) = (k as f64, k as f64 + 1.0, m as f64);
                chart
                    .draw_series(LineSeries::new(
                        [(x0, y), (x1, y)],
                        colour(from).stroke_width(6),
                    ))
                    .map_err(err)?;
            }
        }
        for &(k, member, from) in &self.copies {
            let c = colour(self.carries[k - 1][from]);
            let (x, y0, y1) = (k as f64, from as f64, member as f64);
            chart
                .draw_series(LineSeries::new([(x, y0), (x, y1)], c.stroke_width(2)))
                .map_err(err)?;
            chart
                .draw_series(std::iter::once(Circle::new((x, y1), 6, c.filled())))
                .map_err(err)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sweep::pbt::Exploit;
    use crate::sweep::record::{Generation, Segment};

    /// The lineage follows the weights: a member that copies carries its source's colour
    /// from the next generation on, and a copy of a copier carries the original's.
    #[test]
    fn the_lineage_follows_the_weights() {
        let s = crate::sweep::space::Settings {
            scheduler: SchedulerKind::Pbt,
            ..Default::default()
        };
        let mut r = Record::new("s", &s, vec![1], vec![10, 20, 30]);
        let p = crate::sweep::space::Params::new();
        let ex = |member, from| Exploit {
            member,
            from,
            params: p.clone(),
        };
        let gen = |g: usize, exploits| Generation {
            generation: g,
            steps: 10 * (g as u64 + 1),
            ranking: vec![],
            exploits,
        };
        r.generations = vec![gen(0, vec![ex(2, 0)]), gen(1, vec![ex(1, 2)])];
        r.trials = (0..3)
            .map(|i| crate::sweep::record::Trial {
                trial: i,
                dir: format!("trial-{i:03}"),
                params: p.clone(),
                scores: vec![],
                schedule: vec![Segment {
                    steps: 0,
                    copied: None,
                    params: p.clone(),
                }],
            })
            .collect();
        let l = Lineage::of(&r);
        assert_eq!(l.carries, [vec![0, 1, 2], vec![0, 1, 0], vec![0, 0, 0]]);
        assert_eq!(l.copies, [(1, 2, 0), (2, 1, 2)]);
        let svg = figure::encode(&l, figure::Format::Svg).unwrap();
        assert!(String::from_utf8(svg).unwrap().contains("trial-002"));
    }
}
