//! `walker eval`: return statistics of checkpoints and, for several, a box plot; for groups
//! of runs, a paper's table with bootstrap intervals and the performance profiles.

use std::path::PathBuf;

use crate::error::UsageError;
use crate::eval::{evaluate, EvalResult};
use crate::experiment::group::{self, Target};
use crate::experiment::plot::{BoxData, Boxes};
use crate::experiment::report::{self, Group};
use crate::stats::Bootstrap;

#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct Args {
    /// Checkpoint files, run directories (their final checkpoint) or groups of runs (every
    /// finished run's final checkpoint; see `walker train --seeds`).
    #[arg(required = true, value_name = "PATH")]
    pub checkpoints: Vec<PathBuf>,
    /// A run directory stands for all its checkpoints (periodic ones, then final), e.g. for a
    /// box plot over training.
    #[arg(long = "checkpoints")]
    pub every_checkpoint: bool,
    /// Episodes per checkpoint.
    #[arg(long, short = 'n', default_value_t = 10, value_parser = super::bounds::EVAL_EPISODES)]
    pub episodes: usize,
    /// Sample actions from the policy instead of taking its mean.
    #[arg(long)]
    pub stochastic: bool,
    /// Seed of the evaluation episodes' reset noise (and actions with --stochastic), and of the
    /// bootstrap resamples.
    #[arg(long, default_value_t = 0, value_parser = super::bounds::EVAL_SEED)]
    pub seed: u64,
    /// Groups: bootstrap resamples for the 95% intervals.
    #[arg(long, default_value_t = 2000, value_parser = super::bounds::EVAL_RESAMPLES)]
    pub resamples: usize,
    /// Groups: the return the optimality gap measures the shortfall from.
    #[arg(long, default_value_t = 5000.0, allow_hyphen_values = true, value_parser = super::bounds::EVAL_TARGET)]
    pub target: f64,
    /// Draw the groups' performance profiles to this SVG or PNG file (every argument is then
    /// a group: a run or checkpoint a group of one).
    #[arg(long, value_name = "FILE")]
    pub profile: Option<PathBuf>,
    /// Groups: print the tables as Markdown.
    #[arg(long, conflicts_with = "json")]
    pub markdown: bool,
    /// Worker threads (default: one per core).
    #[arg(long, value_parser = super::bounds::EVAL_THREADS)]
    pub threads: Option<usize>,
    /// Draw a box plot of the checkpoints' returns to this SVG or PNG file.
    #[arg(long, value_name = "FILE")]
    pub plot: Option<PathBuf>,
    /// Print the results as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Also render each checkpoint's first episode to DIR/<run>-<checkpoint>.mp4.
    #[arg(long, value_name = "DIR")]
    pub video: Option<PathBuf>,
}

/// The most episodes one evaluation runs (side by side, one simulation each).
const MAX_EPISODES: usize = 10_000;

pub(crate) fn run(a: Args) -> anyhow::Result<()> {
    if !(1..=MAX_EPISODES).contains(&a.episodes) {
        return Err(UsageError(format!(
            "--episodes must be in [1, {MAX_EPISODES}] (each episode is a simulation run side by side), got {}",
            a.episodes
        ))
        .into());
    }
    // Outputs never overwrite inputs (issue 28).
    let inputs: Vec<&std::path::Path> = a.checkpoints.iter().map(PathBuf::as_path).collect();
    for (flag, out) in [("--plot", &a.plot), ("--profile", &a.profile)] {
        if let Some(out) = out {
            crate::checkpoint::refuse_clobber(out, flag, &inputs)?;
            // Before any episode runs, so a bad name fails at once.
            crate::figure::Format::of(out).map_err(|e| UsageError(format!("{flag} {e}")))?;
        }
    }
    let threads = crate::parallel::threads_or_cores(a.threads);
    let mut targets = Vec::new();
    for p in &a.checkpoints {
        targets.push(group::resolve(p, a.every_checkpoint)?);
    }
    // `--profile` asks for the groups' comparison, of which the profiles are part: each
    // argument is then a group (a run or checkpoint a group of one), as when one is a group.
    if a.profile.is_some() || targets.iter().any(|t| matches!(t, Target::Group { .. })) {
        return run_groups(&a, targets, threads);
    }
    let checkpoints: Vec<PathBuf> = targets
        .into_iter()
        .flat_map(|t| match t {
            Target::Checkpoints(c) => c,
            Target::Group { finals, .. } => finals,
        })
        .collect();
    let mut results = Vec::new();
    for c in &checkpoints {
        results.push(evaluate(c, a.episodes, a.stochastic, a.seed, threads)?);
    }
    // One checkpoint draws one box (issue 27 #2: --plot was silently ignored).
    if let Some(path) = &a.plot {
        let (caption, boxes) = box_labels(&results, false);
        let figure = Boxes {
            boxes: &boxes,
            caption: &caption,
            x: "checkpoint (env steps)",
        };
        crate::figure::write(&figure, path)?;
    }
    if let Some(dir) = &a.video {
        for c in &checkpoints {
            let out = super::render::eval_video(c, dir, a.seed, a.stochastic)?;
            errln!(
                "wrote {}: the first episode of {}",
                out.display(),
                c.display()
            );
        }
    }
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&results)?);
        return Ok(());
    }
    let mode = if a.stochastic {
        "stochastic"
    } else {
        "deterministic"
    };
    outln!(
        "{} episodes per checkpoint, {mode} actions, seed {}",
        a.episodes,
        a.seed
    );
    out!("{}", table(&results));
    if let Some(p) = &a.plot {
        let n = results.len();
        outln!(
            "wrote {}: box plot of {n} checkpoint{}",
            p.display(),
            if n == 1 { "" } else { "s" }
        );
    }
    Ok(())
}

/// The table of checkpoints, each named by run and checkpoint as the boxes of several runs
/// are (`tiny · final (512)`), then their
/// files in the table's order, each on its own line: full paths made the table 97 to 110
/// columns wide (issue 27); now it fits 80 for run names of up to a dozen characters.
fn table(results: &[EvalResult]) -> String {
    use std::fmt::Write;
    let (_, boxes) = box_labels(results, true);
    let w = boxes
        .iter()
        .map(|b| b.label.chars().count())
        .chain(std::iter::once("checkpoint".len()))
        .max()
        .unwrap_or(0);
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<w$} {:>9} {:>8} {:>7} {:>8} {:>8} {:>6}",
        "checkpoint", "env steps", "mean", "std", "min", "max", "length"
    );
    for (r, b) in results.iter().zip(&boxes) {
        let _ = writeln!(
            s,
            "{:<w$} {:>9} {:>8.1} {:>7.1} {:>8.1} {:>8.1} {:>6.0}",
            b.label, r.env_steps, r.mean, r.std, r.min, r.max, r.mean_length
        );
    }
    let _ = writeln!(
        s,
        "{}",
        if results.len() == 1 {
            "file:"
        } else {
            "files, in the table's order:"
        }
    );
    for r in results {
        let _ = writeln!(s, "  {}", r.checkpoint.display());
    }
    s
}

/// The box plot's caption and its boxes, each labelled by its checkpoint (`final (100k)`,
/// `40k`) and, when the checkpoints come from several runs, by its run (issue 27 #1: the boxes
/// were labelled by raw step counts alone), or always by its run `with_run` (the table).
fn box_labels(results: &[EvalResult], with_run: bool) -> (String, Vec<BoxData>) {
    let run_of = |r: &EvalResult| {
        let dir = r.checkpoint.parent().unwrap_or(std::path::Path::new(""));
        let run = if dir.file_name().is_some_and(|n| n == "checkpoints") {
            dir.parent().unwrap_or(dir)
        } else {
            dir
        };
        group::label(run)
    };
    let runs: Vec<String> = results.iter().map(run_of).collect();
    let one_run = runs.windows(2).all(|w| w[0] == w[1]);
    let boxes = results
        .iter()
        .zip(&runs)
        .map(|(r, run)| {
            let stem = r
                .checkpoint
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            let checkpoint = crate::metrics::checkpoint_label(&stem, r.env_steps);
            BoxData {
                label: if one_run && !with_run {
                    checkpoint
                } else {
                    format!("{run} · {checkpoint}")
                },
                returns: r.returns.clone(),
                mean: r.mean,
            }
        })
        .collect();
    let caption = match (one_run, runs.first()) {
        (true, Some(run)) if !run.is_empty() => format!("evaluation return of {run}"),
        _ => "evaluation return per checkpoint".to_string(),
    };
    (caption, boxes)
}

/// Several groups (a lone run or checkpoint is a group of one): every run evaluated on the
/// same episodes, then the comparison.
fn run_groups(a: &Args, targets: Vec<Target>, threads: usize) -> anyhow::Result<()> {
    if a.resamples == 0 {
        return Err(UsageError("--resamples must be at least 1".into()).into());
    }
    if !a.target.is_finite() {
        return Err(UsageError("--target must be a finite return".into()).into());
    }
    if a.video.is_some() {
        return Err(UsageError(
            "--video renders checkpoints, not groups: pass a run's checkpoint".into(),
        )
        .into());
    }
    // The bootstrap's work and memory, checked before any episode is run (issue 28).
    let runs: Vec<usize> = targets
        .iter()
        .map(|t| match t {
            Target::Checkpoints(c) => c.len(),
            Target::Group { finals, .. } => finals.len(),
        })
        .collect();
    let (work, kept) = crate::stats::report_cost(&runs, a.episodes);
    crate::budget::bootstrap_fits("--resamples", a.resamples, work, kept)
        .map_err(crate::budget::flag_error)?;
    if a.plot.is_some() {
        return Err(UsageError(
            "--plot draws a box per checkpoint, not per group: for groups, --profile FILE.svg \
             draws the performance profiles"
                .into(),
        )
        .into());
    }
    let mut groups = Vec::new();
    for (t, path) in targets.into_iter().zip(&a.checkpoints) {
        let (dir, checkpoints) = match t {
            Target::Checkpoints(c) => (path.clone(), c),
            Target::Group {
                dir,
                finals,
                unfinished,
            } => {
                for u in unfinished {
                    errln!("{}: not finished, left out", u.display());
                }
                (dir, finals)
            }
        };
        let mut runs = Vec::new();
        for c in &checkpoints {
            runs.push(evaluate(c, a.episodes, a.stochastic, a.seed, threads)?);
        }
        groups.push(Group {
            name: group::label(&dir),
            dir,
            runs,
        });
    }
    let boot = Bootstrap {
        resamples: a.resamples,
        seed: a.seed,
    };
    let r = report::compare(&groups, boot, a.target).map_err(anyhow::Error::msg)?;
    if let Some(path) = &a.profile {
        // SVG or PNG by the extension, as `--plot` and `walker plot` (checked on entry).
        let format = crate::figure::Format::of(path).map_err(UsageError)?;
        let bytes = r.profile(format).map_err(anyhow::Error::msg)?;
        crate::checkpoint::write_atomic(path, &bytes)
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
    }
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&r)?);
    } else if a.markdown {
        out!("{}", r.markdown());
    } else {
        let mode = if a.stochastic {
            "stochastic"
        } else {
            "deterministic"
        };
        outln!(
            "{} episodes per run, {mode} actions, seed {}",
            a.episodes,
            a.seed
        );
        out!("{}", r.text());
        match &a.profile {
            Some(p) => outln!("wrote {}: performance profiles", p.display()),
            None => outln!("(--profile FILE.svg or FILE.png draws the performance profiles)"),
        }
    }
    Ok(())
}
