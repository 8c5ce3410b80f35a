//! `walker plot`: several runs' reward curves in one SVG, or groups' curves across seeds with
//! 95% bootstrap bands.

use std::path::PathBuf;

use crate::error::UsageError;
use crate::experiment::curves::{aggregate, coverage};
use crate::experiment::group;
use crate::experiment::plot::{band_plot_svg, Axes, Band};
use crate::metrics::{line_plot_svg, read_xy, steps_label};
use crate::stats::{self, Bootstrap};

/// What the x axis shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum XAxis {
    /// Env steps.
    Steps,
    /// Wall-clock seconds of training.
    Time,
}

/// The aggregate over a group's runs at each point.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Stat {
    /// Interquartile mean.
    Iqm,
    Mean,
}

#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct Args {
    /// Run directories (each holding a metrics.csv), or groups of runs (`walker train
    /// --seeds`): then one line per group with a 95% bootstrap band.
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// Output SVG file.
    #[arg(long, short, default_value = "curves.svg")]
    pub out: PathBuf,
    /// Plot title.
    #[arg(long, default_value = "training return")]
    pub title: String,
    /// Against env steps or wall time.
    #[arg(long, value_enum, default_value_t = XAxis::Steps)]
    pub x: XAxis,
    /// The metrics.csv column to draw: the training return by default, or any other, such as
    /// `speed_mean` (policy search), `approx_kl` (PPO) or `comm_seconds` (MPI).
    #[arg(long, default_value = "return_mean")]
    pub y: String,
    /// Groups: the aggregate over seeds.
    #[arg(long, value_enum, default_value_t = Stat::Iqm)]
    pub stat: Stat,
    /// Groups: bootstrap resamples for the bands.
    #[arg(long, default_value_t = 2000, value_parser = super::bounds::PLOT_RESAMPLES)]
    pub resamples: usize,
    /// Groups: seed of the bootstrap resamples.
    #[arg(long, default_value_t = 0, value_parser = super::bounds::PLOT_SEED)]
    pub seed: u64,
}

impl XAxis {
    fn column(self) -> &'static str {
        match self {
            XAxis::Steps => "env_steps",
            XAxis::Time => "wall_seconds",
        }
    }

    fn label(self) -> &'static str {
        match self {
            XAxis::Steps => "env steps",
            XAxis::Time => "wall time (s)",
        }
    }
}

pub(crate) fn run(a: Args) -> anyhow::Result<()> {
    // Outputs never overwrite inputs (issue 28).
    let inputs: Vec<PathBuf> = a.runs.iter().map(|r| r.join("metrics.csv")).collect();
    let inputs: Vec<&std::path::Path> = inputs.iter().map(PathBuf::as_path).collect();
    crate::checkpoint::refuse_clobber(&a.out, "--out", &inputs)?;
    let mut members = Vec::new();
    for p in &a.runs {
        members.push(group::runs_of(p)?);
    }
    let grouped = members.iter().zip(&a.runs).any(|(m, p)| {
        m.as_ref()
            .is_some_and(|runs| runs != std::slice::from_ref(p))
    });
    let svg = if grouped {
        groups_svg(&a, members)?
    } else {
        runs_svg(&a)?
    };
    crate::checkpoint::write_atomic(&a.out, svg.as_bytes())
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", a.out.display()))?;
    println!("wrote {}", a.out.display());
    Ok(())
}

/// One line per run.
fn runs_svg(a: &Args) -> anyhow::Result<String> {
    let mut named = Vec::new();
    for run in &a.runs {
        named.push((group::label(run), read_xy(run, a.x.column(), &a.y)?));
    }
    let series: Vec<(&str, &[(f64, f64)])> = named
        .iter()
        .map(|(n, c)| (n.as_str(), c.as_slice()))
        .collect();
    let y = if a.y == "return_mean" {
        "mean return (recent episodes)"
    } else {
        &a.y
    };
    line_plot_svg(&series, a.x.label(), y, &a.title).map_err(anyhow::Error::msg)
}

/// One line per group: the aggregate over its runs and its band.
fn groups_svg(a: &Args, members: Vec<Option<Vec<PathBuf>>>) -> anyhow::Result<String> {
    if a.resamples == 0 {
        return Err(UsageError("--resamples must be at least 1".into()).into());
    }
    let boot = Bootstrap {
        resamples: a.resamples,
        seed: a.seed,
    };
    let (stat, stat_name): (fn(&[f64]) -> f64, &str) = match a.stat {
        Stat::Iqm => (stats::iqm, "IQM"),
        Stat::Mean => (stats::mean, "mean"),
    };
    let format: fn(f64) -> String = match a.x {
        XAxis::Steps => steps_label,
        XAxis::Time => |x| format!("{x:.0}"),
    };
    let mut bands = Vec::new();
    for (path, runs) in a.runs.iter().zip(members) {
        let runs = runs.ok_or_else(|| {
            UsageError(format!(
                "{} is neither a run directory nor a group of runs",
                path.display()
            ))
        })?;
        let mut curves = Vec::new();
        for r in &runs {
            curves.push(read_xy(r, a.x.column(), &a.y)?);
        }
        let (work, kept) = stats::curve_cost(&curves);
        crate::budget::bootstrap_fits("--resamples", a.resamples, work, kept)
            .map_err(crate::budget::flag_error)?;
        let points = aggregate(&curves, stat, boot);
        let n = runs.len();
        let mut name = format!(
            "{}: {stat_name} of {n} run{}",
            group::label(path),
            if n == 1 { "" } else { "s" }
        );
        match coverage(&points, n) {
            None => {}
            Some(Some((from, to))) => {
                name += &format!(
                    " (all {n} from {} to {}, fewer elsewhere)",
                    format(from),
                    format(to)
                )
            }
            Some(None) => name += &format!(" (never all {n} at once)"),
        }
        bands.push(Band {
            name,
            points: points
                .iter()
                .map(|p| (p.x, p.estimate.value, p.estimate.lo, p.estimate.hi))
                .collect(),
        });
    }
    let what = if a.y == "return_mean" {
        "recent training return"
    } else {
        &a.y
    };
    let y = format!("{stat_name} of {what} over seeds (95% band)");
    band_plot_svg(
        &bands,
        &Axes {
            x: a.x.label(),
            y: &y,
            caption: &a.title,
            x_format: format,
        },
    )
    .map_err(anyhow::Error::msg)
}
