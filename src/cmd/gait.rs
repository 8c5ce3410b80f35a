//! `walker gait`: measured gait figures of checkpoints (contact, weight, strides, symmetry,
//! phase lag) and a one-word class for each, as a table, JSON or a plot over training
//! (`docs/gait.md`).

use std::path::{Path, PathBuf};

use crate::error::UsageError;
use crate::experiment::group::{self, Target};
use crate::figure::Lines;
use crate::gait::{measure, GaitResult};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Checkpoint files, run directories (their final checkpoint; with --checkpoints every
    /// checkpoint in order) or groups of runs (every finished run's final checkpoint).
    #[arg(required = true, value_name = "PATH")]
    pub checkpoints: Vec<PathBuf>,
    /// A run directory stands for all its checkpoints (periodic ones, then final), e.g. to see
    /// the gait change over training.
    #[arg(long = "checkpoints")]
    pub every_checkpoint: bool,
    /// Episodes per checkpoint (deterministic: the policy's mean action).
    #[arg(long, short = 'n', default_value_t = 10, value_parser = super::bounds::GAIT_EPISODES)]
    pub episodes: usize,
    /// Seed of the episodes' reset noise, as in `walker eval` (the same seed, the same episodes).
    #[arg(long, default_value_t = 0, value_parser = super::bounds::GAIT_SEED)]
    pub seed: u64,
    /// Worker threads (default: one per core); the figures do not depend on it.
    #[arg(long, value_parser = super::bounds::GAIT_THREADS)]
    pub threads: Option<usize>,
    /// Print the figures as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Draw each leg's contact fraction and weight share against training steps to this SVG or
    /// PNG file.
    #[arg(long, value_name = "FILE")]
    pub plot: Option<PathBuf>,
}

pub(crate) fn run(a: Args) -> anyhow::Result<()> {
    // Outputs never overwrite inputs (issue 28); a bad name fails before any episode runs.
    if let Some(out) = &a.plot {
        let inputs: Vec<&Path> = a.checkpoints.iter().map(PathBuf::as_path).collect();
        crate::checkpoint::refuse_clobber(out, "--plot", &inputs)?;
        crate::figure::Format::of(out).map_err(UsageError)?;
    }
    let threads = crate::parallel::threads_or_cores(a.threads);
    let mut checkpoints = Vec::new();
    for p in &a.checkpoints {
        match group::resolve(p, a.every_checkpoint)? {
            Target::Checkpoints(c) => checkpoints.extend(c),
            Target::Group {
                finals, unfinished, ..
            } => {
                for u in unfinished {
                    errln!("{}: not finished, left out", u.display());
                }
                checkpoints.extend(finals);
            }
        }
    }
    let mut results = Vec::new();
    for c in &checkpoints {
        results.push(measure(c, a.episodes, a.seed, threads)?);
    }
    if let Some(path) = &a.plot {
        plot(&results, path)?;
    }
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&results)?);
        return Ok(());
    }
    // Every line fits 80 columns but the checkpoint's own path (issue 27 #10).
    outln!(
        "{} deterministic episodes per checkpoint, seed {}\n\
         SI: symmetry index (0 symmetric, 2 one-sided); docs/gait.md defines each figure",
        a.episodes,
        a.seed
    );
    for r in &results {
        out!("{}", block(r));
    }
    if let Some(p) = &a.plot {
        let n = results.len();
        outln!(
            "wrote {}: contact fraction and weight share per leg over {n} checkpoint{}",
            p.display(),
            if n == 1 { "" } else { "s" }
        );
    }
    Ok(())
}

/// A figure to two decimals, or `-` where it is undefined.
fn opt(x: Option<f64>) -> String {
    x.map_or("-".into(), |v| format!("{v:.2}"))
}

/// One checkpoint's block of the table.
fn block(r: &GaitResult) -> String {
    use std::fmt::Write;
    let f = &r.figures;
    let [right, left] = &f.feet;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "\n{}: {}, {} at {:+.2} m/s\n  {}",
        crate::render::label(&r.checkpoint, r.env_steps),
        r.class.name(),
        f.direction,
        f.speed,
        r.checkpoint.display(),
    );
    let _ = writeln!(
        s,
        "  {} episodes, mean return {:.1}, mean length {:.0} steps\n  fell in {} ({} before a \
         stride)",
        f.episodes, f.mean_return, f.mean_length, f.fell, f.fell_before_a_stride
    );
    let _ = writeln!(s, "  {:<24}{:>8}{:>8}{:>8}", "", "right", "left", "SI");
    let mut row = |name: &str, r: String, l: String, si: Option<f64>| {
        let si = si.map_or(String::new(), |v| format!("{v:.2}"));
        let line = format!("  {name:<24}{r:>8}{l:>8}{si:>8}");
        let _ = writeln!(s, "{}", line.trim_end());
    };
    row(
        "contact fraction",
        format!("{:.2}", right.contact_fraction),
        format!("{:.2}", left.contact_fraction),
        f.symmetry.contact_fraction,
    );
    row(
        "weight share",
        opt(right.weight_share),
        opt(left.weight_share),
        None,
    );
    row(
        "touchdowns per episode",
        format!("{:.1}", right.touchdowns_per_episode),
        format!("{:.1}", left.touchdowns_per_episode),
        None,
    );
    row(
        "stance (s)",
        opt(right.stance_seconds),
        opt(left.stance_seconds),
        f.symmetry.stance_seconds,
    );
    row(
        "swing (s)",
        opt(right.swing_seconds),
        opt(left.swing_seconds),
        None,
    );
    row(
        "stride (s)",
        opt(right.stride_seconds),
        opt(left.stride_seconds),
        None,
    );
    row(
        "duty factor",
        opt(right.duty_factor),
        opt(left.duty_factor),
        None,
    );
    for (k, joint) in crate::gait::trace::JOINTS.iter().enumerate() {
        row(
            &format!("{joint} range (rad)"),
            format!("{:.2}", right.range_of_motion[k]),
            format!("{:.2}", left.range_of_motion[k]),
            f.symmetry.range_of_motion[k],
        );
    }
    let stride = match (f.stride_seconds, f.stride_frequency, f.stride_length) {
        (Some(t), Some(hz), Some(len)) => format!("{t:.2} s ({hz:.2} Hz), {len:.2} m"),
        _ => "none".into(),
    };
    let lag = f.phase_lag.as_ref().map_or("-".into(), |p| {
        format!("{:.2} (concentration {:.2})", p.mean, p.concentration)
    });
    let _ = writeln!(
        s,
        "  stride {stride}; duty factor {}\n  double support {:.2}, flight {:.2}, other contact \
         {:.2}\n  phase lag {lag}",
        opt(f.duty_factor),
        f.double_support,
        f.flight,
        f.other_contact
    );
    s
}

/// Each leg's contact fraction and weight share against env steps, a line per run.
fn plot(results: &[GaitResult], path: &Path) -> anyhow::Result<()> {
    // Checkpoints grouped by run, in the order given.
    let mut runs: Vec<(String, Vec<&GaitResult>)> = Vec::new();
    for r in results {
        let run = run_label(&r.checkpoint);
        match runs.iter_mut().find(|(name, _)| *name == run) {
            Some((_, v)) => v.push(r),
            None => runs.push((run, vec![r])),
        }
    }
    let one_run = runs.len() == 1;
    let mut names = Vec::new();
    let mut points: Vec<Vec<(f64, f64)>> = Vec::new();
    for (run, rs) in &runs {
        for (leg, side) in ["right", "left"].iter().enumerate() {
            let contact: Vec<(f64, f64)> = rs
                .iter()
                .map(|r| (r.env_steps as f64, r.figures.feet[leg].contact_fraction))
                .collect();
            let weight: Vec<(f64, f64)> = rs
                .iter()
                .filter_map(|r| {
                    let w = r.figures.feet[leg].weight_share?;
                    Some((r.env_steps as f64, w))
                })
                .collect();
            for (what, mut pts) in [("contact fraction", contact), ("weight share", weight)] {
                pts.sort_by(|a, b| a.0.total_cmp(&b.0));
                names.push(if one_run {
                    format!("{what}, {side} leg")
                } else {
                    format!("{run}: {what}, {side} leg")
                });
                points.push(pts);
            }
        }
    }
    let series: Vec<(&str, &[(f64, f64)])> = names
        .iter()
        .map(String::as_str)
        .zip(points.iter().map(Vec::as_slice))
        .collect();
    let caption = match runs.first() {
        Some((run, _)) if one_run && !run.is_empty() => format!("gait of {run} over training"),
        _ => "gait over training".to_string(),
    };
    let figure = Lines {
        series: &series,
        x: "checkpoint (env steps)",
        y: "fraction",
        caption: &caption,
        x_format: crate::metrics::steps_label,
    };
    crate::figure::write(&figure, path)
}

/// The run a checkpoint belongs to (`runs/x/checkpoints/final.safetensors` → `x`), by the
/// rule eval's box plots use.
fn run_label(checkpoint: &Path) -> String {
    let dir = checkpoint.parent().unwrap_or(Path::new(""));
    let run = if dir.file_name().is_some_and(|n| n == "checkpoints") {
        dir.parent().unwrap_or(dir)
    } else {
        dir
    };
    group::label(run)
}
