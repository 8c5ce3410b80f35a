//! Per-update metrics: the CSV row, the writer, and the reward-curve plot.

use std::io::Write;
use std::path::{Path, PathBuf};

/// The columns a learner writes after the shared ones: a struct of f64 fields, each a
/// `metrics.csv` column of the same name. Declare one with [`learner_columns!`].
pub(crate) trait Columns {
    /// Column names, in order.
    const NAMES: &'static [&'static str];
    /// The values, in the order of [`Columns::NAMES`].
    fn values(&self) -> Vec<f64>;
}

/// Declares a learner's metrics struct: every field an `f64` column named after it, NaN by
/// default (a value the update did not compute), with [`Columns`] implemented from the one
/// field list.
macro_rules! learner_columns {
    ($(#[$m:meta])* $vis:vis struct $name:ident { $($(#[$fm:meta])* $field:ident),* $(,)? }) => {
        $(#[$m])*
        #[derive(Clone, Copy, Debug, PartialEq)]
        $vis struct $name {
            $($(#[$fm])* pub(crate) $field: f64,)*
        }
        impl Default for $name {
            fn default() -> Self {
                $name { $($field: f64::NAN,)* }
            }
        }
        impl $crate::metrics::Columns for $name {
            const NAMES: &'static [&'static str] = &[$(stringify!($field)),*];
            fn values(&self) -> Vec<f64> {
                vec![$(self.$field),*]
            }
        }
    };
}
pub(crate) use learner_columns;

/// One row of `metrics.csv`, one per update: the columns every learner shares, with the
/// learner's own columns between the returns and the timings.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct MetricsRow {
    pub update: u64,
    pub env_steps: u64,
    pub wall_seconds: f64,
    /// Episodes finished so far.
    pub episodes: u64,
    /// Over the last `return_window` finished episodes (NaN before the first).
    pub return_mean: f64,
    pub return_min: f64,
    pub return_max: f64,
    pub length_mean: f64,
    /// The learner's columns, in the order of its [`Columns::NAMES`].
    pub learner: Vec<f64>,
    /// Episodes ended by a diverging simulation so far.
    pub diverged: u64,
    /// Env steps per second over this update (collection and learning).
    pub steps_per_s: f64,
    /// Seconds of this update spent collecting (simulation and acting).
    pub sim_seconds: f64,
    /// Seconds of this update spent learning (GAE and the update).
    pub learn_seconds: f64,
    /// Seconds of this update spent exchanging collected data between MPI ranks (0 alone).
    pub comm_seconds: f64,
}

/// The shared columns before the learner's.
const LEADING: &str =
    "update,env_steps,wall_seconds,episodes,return_mean,return_min,return_max,length_mean";
/// The shared columns after the learner's.
const TRAILING: &str = "diverged,steps_per_s,sim_seconds,learn_seconds,comm_seconds";

/// The CSV header for a learner with the columns `learner`.
pub(crate) fn header(learner: &[&str]) -> String {
    let mut h = LEADING.to_string();
    for c in learner {
        h.push(',');
        h.push_str(c);
    }
    h.push(',');
    h.push_str(TRAILING);
    h
}

impl MetricsRow {
    pub(crate) fn to_csv(&self) -> String {
        use std::fmt::Write;
        let mut line = format!(
            "{},{},{:.3},{},{},{},{},{}",
            self.update,
            self.env_steps,
            self.wall_seconds,
            self.episodes,
            self.return_mean,
            self.return_min,
            self.return_max,
            self.length_mean,
        );
        for v in &self.learner {
            write!(line, ",{v}").expect("writing to a String");
        }
        write!(
            line,
            ",{},{:.1},{:.4},{:.4},{:.4}",
            self.diverged,
            self.steps_per_s,
            self.sim_seconds,
            self.learn_seconds,
            self.comm_seconds
        )
        .expect("writing to a String");
        line
    }
}

/// Appends rows to `metrics.csv` and keeps `curve.svg` up to date.
pub(crate) struct MetricsWriter {
    csv: PathBuf,
    svg: PathBuf,
    title: String,
    curve: Vec<(f64, f64)>,
}

impl MetricsWriter {
    /// Opens (or creates) the run's metrics. On resume, rows after `keep_through` are dropped:
    /// they were written after the checkpoint and will be produced again.
    /// `columns` are the learner's own (see [`header`]).
    pub(crate) fn open(
        run_dir: &Path,
        title: &str,
        columns: &[&str],
        keep_through: Option<u64>,
    ) -> std::io::Result<Self> {
        let csv = run_dir.join("metrics.csv");
        let mut curve = Vec::new();
        let head = header(columns);
        let names: Vec<&str> = head.split(',').collect();
        let mut lines = vec![head.clone()];
        if let (Some(keep), Ok(text)) = (keep_through, std::fs::read_to_string(&csv)) {
            let mut rows = text.lines();
            let old: Vec<&str> = rows.next().unwrap_or("").split(',').collect();
            // A file written by an older walker may name its columns otherwise: its rows are
            // kept by column name, NaN where it has no such column.
            let position: Vec<Option<usize>> = names
                .iter()
                .map(|n| old.iter().position(|o| o == n))
                .collect();
            for line in rows {
                let cols: Vec<&str> = line.split(',').collect();
                let update: u64 = match cols.first().and_then(|u| u.parse().ok()) {
                    Some(u) => u,
                    None => continue,
                };
                if update > keep {
                    break;
                }
                let row: Vec<&str> = position
                    .iter()
                    .map(|p| p.and_then(|i| cols.get(i).copied()).unwrap_or("NaN"))
                    .collect();
                if let (Ok(s), Ok(r)) = (row[1].parse::<f64>(), row[4].parse::<f64>()) {
                    if r.is_finite() {
                        curve.push((s, r));
                    }
                }
                lines.push(if old == names {
                    line.to_string()
                } else {
                    row.join(",")
                });
            }
        }
        let mut text = lines.join("\n");
        text.push('\n');
        crate::checkpoint::write_atomic(&csv, text.as_bytes())?;
        Ok(MetricsWriter {
            csv,
            svg: run_dir.join("curve.svg"),
            title: title.to_string(),
            curve,
        })
    }

    /// Appends a row (flushed at once, so a crash loses nothing) and, every `plot_every` rows
    /// or when `force`, redraws the curve.
    pub(crate) fn push(&mut self, row: &MetricsRow, force_plot: bool) -> std::io::Result<()> {
        let mut f = std::fs::OpenOptions::new().append(true).open(&self.csv)?;
        writeln!(f, "{}", row.to_csv())?;
        if row.return_mean.is_finite() {
            self.curve.push((row.env_steps as f64, row.return_mean));
        }
        if force_plot || row.update.is_multiple_of(10) {
            self.plot()?;
        }
        Ok(())
    }

    /// Draws `curve.svg`: recent mean return against env steps.
    pub(crate) fn plot(&self) -> std::io::Result<()> {
        let series = [(self.title.as_str(), self.curve.as_slice())];
        let lines = crate::figure::Lines {
            series: &series,
            x: "env steps",
            y: "mean return (recent episodes)",
            caption: "training return",
            x_format: steps_label,
        };
        let svg = crate::figure::encode(&lines, crate::figure::Format::Svg)
            .map_err(std::io::Error::other)?;
        crate::checkpoint::write_atomic(&self.svg, &svg)
    }
}

/// A step count for an axis: 250000 → "250k", 1500000 → "1.5M".
pub(crate) fn steps_label(x: f64) -> String {
    if x.abs() >= 1e6 {
        format!("{}M", (x / 1e6 * 100.0).round() / 100.0)
    } else if x.abs() >= 1e3 {
        format!("{}k", (x / 1e3).round())
    } else {
        format!("{x:.0}")
    }
}

/// Reads two columns of a run's `metrics.csv` as (x, y) points, skipping rows whose y is not
/// finite (no episode finished yet).
pub(crate) fn read_xy(run_dir: &Path, x: &str, y: &str) -> anyhow::Result<Vec<(f64, f64)>> {
    Ok(read_columns(run_dir, &[x, y])?
        .into_iter()
        .filter(|r| r[1].is_finite())
        .map(|r| (r[0], r[1]))
        .collect())
}

/// Reads the named columns of a run's `metrics.csv`, one `Vec` (in the order of `names`) per
/// row.
pub(crate) fn read_columns(run_dir: &Path, names: &[&str]) -> anyhow::Result<Vec<Vec<f64>>> {
    let path = run_dir.join("metrics.csv");
    let text = std::fs::read_to_string(&path).map_err(|e| {
        anyhow::anyhow!(
            "cannot read {}: {e} (is it a walker run directory?)",
            path.display()
        )
    })?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let cols = names
        .iter()
        .map(|name| {
            header.iter().position(|h| h == name).ok_or_else(|| {
                anyhow::anyhow!(
                    "{}: no `{name}` column (its columns: {})",
                    path.display(),
                    header.join(", ")
                )
            })
        })
        .collect::<anyhow::Result<Vec<usize>>>()?;
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        let fields: Vec<&str> = line.split(',').collect();
        let row: Option<Vec<f64>> = cols
            .iter()
            .map(|&c| fields.get(c).and_then(|v| v.parse::<f64>().ok()))
            .collect();
        match row {
            Some(r) => rows.push(r),
            None => anyhow::bail!("{}, line {}: malformed row", path.display(), i + 2),
        }
    }
    Ok(rows)
}
