//! A sweep's figures ([`crate::figure`], SVG or PNG by extension): the objective against each
//! key, and each trial's objective from rung to rung (its survival under halving).

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;

use super::record::{value_text, Record};
use super::space::{Domain, Space};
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
                Palette99::pick(i).to_rgba().mix(0.7)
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
    for (key, domain) in &space.keys {
        let (x, labels) = match domain {
            Domain::Choice(v) => (key.clone(), Some(v.iter().map(value_text).collect())),
            d if d.is_log() => (format!("{key} (log scale: ln)"), None),
            _ => (key.clone(), None),
        };
        let series = record
            .trials
            .iter()
            .map(|t| vec![(domain.coordinate(&t.params[key]), first(t))])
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
    if record.budgets.len() > 1 {
        let series = record
            .trials
            .iter()
            .map(|t| {
                t.scores
                    .iter()
                    .map(|s| (s.steps as f64, s.objective))
                    .collect()
            })
            .collect();
        let chart = Chart {
            caption: "successive halving: each trial's objective by rung".into(),
            x: "env steps".into(),
            y: record.objective.clone(),
            series,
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
