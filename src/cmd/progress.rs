//! The terminal progress bar for training: steps, steps/s, recent return, ETA, and the lines
//! that open and close a run. The bar draws only when stderr is a terminal, and fits its width
//! (the bar itself takes what the numbers leave).

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};

use crate::config::Plan;
use crate::metrics::MetricsRow;
use crate::train::Reporter;

/// True when `NO_COLOR` is set to a non-empty value (no-color.org): the bar is drawn plain.
fn no_color() -> bool {
    std::env::var_os("NO_COLOR").is_some_and(|v| !v.is_empty())
}

/// A training speed for people: `950 steps/s`, `16.7k steps/s`, `1.25M steps/s`.
fn rate(per_sec: f64) -> String {
    if !per_sec.is_finite() {
        "- steps/s".to_string()
    } else if per_sec < 1e3 {
        format!("{per_sec:.0} steps/s")
    } else if per_sec < 1e6 {
        format!("{:.1}k steps/s", per_sec / 1e3)
    } else {
        format!("{:.2}M steps/s", per_sec / 1e6)
    }
}

/// The bar's template: the numbers take about 55 columns, so the bar keeps 25 of an 80-column
/// terminal, and shrinks to fit when a group's seed and divergences take more (issue 27 #10:
/// the line was ~101 characters and wrapped).
fn template(plain: bool) -> &'static str {
    if plain {
        "{prefix}{spinner} {wide_bar} {steps}  {rate}  {msg}  ETA {eta}"
    } else {
        "{prefix}{spinner:.green} {wide_bar:.cyan/blue} {steps}  {rate}  {msg}  ETA {eta}"
    }
}

/// Steps done of all, short: `51k/1M` (the rate beside it says they are steps).
fn steps(pos: u64, len: u64) -> String {
    use crate::metrics::steps_label;
    format!("{}/{}", steps_label(pos as f64), steps_label(len as f64))
}

/// `1 thread`, `4 threads`.
fn threads(n: usize) -> String {
    format!("{n} thread{}", if n == 1 { "" } else { "s" })
}

/// The lines that open a run: what it trains, for how long, how wide and where, with a note
/// when `total_steps` was rounded up to whole updates (issue 27 #12: ARS claimed fixed-size
/// updates, a resume counted the updates already done, NAC's rounding went unsaid), and how
/// the run evaluates when `[run] eval_every` is on. `ranks` is the MPI job's size (1 alone).
pub(super) fn start_lines(plan: &Plan, start_steps: u64, ranks: usize) -> Vec<String> {
    let run = &plan.config.run;
    let budget = plan.step_budget;
    let whole_episodes = plan.config.algo.algo() == crate::config::Algo::Fd;
    let length = length(plan, start_steps);
    let from = if start_steps > 0 {
        format!(", from {start_steps} to {budget} env steps")
    } else {
        String::new()
    };
    let width = if ranks > 1 {
        format!(
            "{} envs, {ranks} ranks, {} each",
            run.envs,
            threads(plan.threads)
        )
    } else {
        format!("{} envs, {}", run.envs, threads(plan.threads))
    };
    // The run directory goes below when the line would pass 80 columns, as the closing line's
    // checkpoint does.
    let mut lines = vec![beside_or_below(
        &format!(
            "training {} {length}{from} ({width}) into",
            plan.config.algo_name()
        ),
        &plan.run_dir.display().to_string(),
    )];
    if run.eval_every > 0 {
        let (every, n) = (run.eval_every, run.eval_episodes);
        let unit = if whole_episodes {
            "iteration"
        } else {
            "update"
        };
        let when = match every {
            1 => format!("every {unit}"),
            k => format!("every {k} {unit}s"),
        };
        let what = match n {
            1 => "1 deterministic episode picks".to_string(),
            n => format!("{n} deterministic episodes pick"),
        };
        lines.push(format!("evaluating {when}: {what} best.safetensors"));
    }
    lines.extend(rounding_note(plan));
    lines
}

/// How long a run trains from `start_steps`: `for 10 updates of 2048 steps`, or a policy
/// search's `to 20480 env steps in iterations of whole episodes (…)`.
pub(super) fn length(plan: &Plan, start_steps: u64) -> String {
    let (budget, batch) = (plan.step_budget, plan.batch as u64);
    if plan.config.algo.algo() == crate::config::Algo::Fd {
        format!("to {budget} env steps in iterations of whole episodes (up to {batch} steps each)")
    } else {
        let left = budget.saturating_sub(start_steps).div_ceil(batch);
        format!(
            "for {left} update{} of {batch} steps",
            if left == 1 { "" } else { "s" }
        )
    }
}

/// The note when `total_steps` was rounded up to whole updates, in under 80 columns.
pub(super) fn rounding_note(plan: &Plan) -> Option<String> {
    let (budget, batch, asked) = (plan.step_budget, plan.batch, plan.config.run.total_steps);
    let whole_episodes = plan.config.algo.algo() == crate::config::Algo::Fd;
    (!whole_episodes && budget > asked).then(|| {
        format!("note: total_steps {asked} rounded up to {budget} (whole updates of {batch} steps)")
    })
}

/// The lines that close a run: what it reached, and how to evaluate it (issue 27 #10: one
/// line of ~150 characters that wrapped even at 120 columns).
pub(super) fn done_lines(summary: &crate::train::TrainSummary) -> Vec<String> {
    let last = summary.rows.last();
    let diverged = last.map_or(0, |r| r.diverged);
    let mut done = format!(
        "done: {} env steps, recent return {:.1}",
        last.map_or(0, |r| r.env_steps),
        last.map_or(f64::NAN, |r| r.return_mean),
    );
    if diverged > 0 {
        done += &format!(
            ", {diverged} of {} episodes diverged",
            last.map_or(0, |r| r.episodes)
        );
    }
    let mut lines = vec![done];
    if let Some(best) = summary.best_eval_return {
        let best_file = summary.final_checkpoint.with_file_name("best.safetensors");
        lines.push(format!(
            "best evaluation return {best:.1}: {}",
            best_file.display()
        ));
    }
    if let Some(line) = &summary.learner_summary {
        lines.push(format!("note: {line}"));
    }
    lines.push(beside_or_below(
        "evaluate it with:",
        &format!("walker eval {}", summary.final_checkpoint.display()),
    ));
    lines
}

/// The columns a line walker prints should fit.
pub(super) const COLUMNS: usize = 80;

/// `head tail` on one line if it fits [`COLUMNS`], else `tail` (a path, or a command naming
/// one) on its own indented line below `head`, whole, so it can still be copied (issue 27:
/// these lines passed 80 columns for a run named `walker-ppo`).
pub(super) fn beside_or_below(head: &str, tail: &str) -> String {
    if head.chars().count() + 1 + tail.chars().count() <= COLUMNS {
        format!("{head} {tail}")
    } else {
        format!("{head}\n  {tail}")
    }
}

pub(super) struct ProgressReporter {
    bar: ProgressBar,
    /// When the bar cannot draw (stderr is a pipe, as under `mpirun`), a plain status line at
    /// most this often; `None` stays quiet.
    lines: Option<std::time::Duration>,
    last_line: Option<std::time::Instant>,
}

impl ProgressReporter {
    pub(super) fn new(plan: &Plan, start_steps: u64) -> ProgressReporter {
        let total = plan.step_budget;
        let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
        bar.set_style(
            ProgressStyle::with_template(template(no_color()))
                .expect("valid template")
                .with_key("rate", |s: &ProgressState, w: &mut dyn std::fmt::Write| {
                    let _ = w.write_str(&rate(s.per_sec()));
                })
                .with_key("steps", |s: &ProgressState, w: &mut dyn std::fmt::Write| {
                    let _ = w.write_str(&steps(s.pos(), s.len().unwrap_or(0)));
                }),
        );
        bar.set_position(start_steps);
        bar.reset_eta();
        ProgressReporter {
            bar,
            lines: None,
            last_line: None,
        }
    }

    /// The same bar, saying which seed of a group it shows (issue 27 #4).
    pub(super) fn with_prefix(self, seed: u64) -> ProgressReporter {
        self.bar.set_prefix(format!("seed {seed} "));
        self
    }

    /// The same reporter, printing a status line every `every` when the bar is hidden.
    pub(super) fn with_lines(self, every: std::time::Duration) -> ProgressReporter {
        ProgressReporter {
            lines: Some(every),
            ..self
        }
    }

    pub(super) fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

impl Reporter for ProgressReporter {
    fn update(&mut self, row: &MetricsRow, _plan: &Plan) {
        self.bar.set_position(row.env_steps);
        let diverged = if row.diverged > 0 {
            format!("  {} diverged", row.diverged)
        } else {
            String::new()
        };
        if row.return_mean.is_finite() {
            self.bar
                .set_message(format!("return {:.1}{diverged}", row.return_mean));
        }
        let due = |every| self.last_line.is_none_or(|t| t.elapsed() >= every);
        if self.lines.is_some_and(|e| self.bar.is_hidden() && due(e)) {
            self.last_line = Some(std::time::Instant::now());
            errln!(
                "update {}: {}/{} steps, {}, return {:.1}{diverged}",
                row.update,
                row.env_steps,
                self.bar.length().unwrap_or(0),
                rate(row.steps_per_s),
                row.return_mean
            );
        }
    }

    fn warn(&mut self, message: &str) {
        // Above the bar when it draws; straight to stderr when it is hidden.
        if self.bar.is_hidden() {
            errln!("{message}");
        } else {
            self.bar.println(message);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 14: the rate read `16,663.715037156206/s`.
    #[test]
    fn issue_14_rate_is_short() {
        assert_eq!(rate(16_663.715037156206), "16.7k steps/s");
        assert_eq!(rate(950.2), "950 steps/s");
        assert_eq!(rate(1_254_000.0), "1.25M steps/s");
        assert_eq!(rate(f64::NAN), "- steps/s");
    }

    /// Issue 27 #10: the numbers leave the bar 25 columns of an 80-column terminal, and still
    /// fit at their widest (seed 10 of a group, a four-digit negative return, divergences).
    #[test]
    fn issue_27_10_the_bar_fits_80_columns() {
        let line = |prefix: &str, msg: &str| {
            template(true)
                .replace("{prefix}", prefix)
                .replace("{spinner}", "⠁")
                .replace("{wide_bar}", "")
                .replace("{steps}", &steps(1_250_000, 1_250_000))
                .replace("{rate}", &rate(1_254_000.0))
                .replace("{msg}", msg)
                .replace("{eta}", "59m")
        };
        let typical = line("", "return 1234.5");
        assert!(typical.chars().count() <= 55, "{typical}");
        let widest = line("seed 10 ", "return -1234.5  12 diverged");
        assert!(widest.chars().count() <= 78, "{widest}");
        assert!(template(true).contains("{wide_bar}"));
        assert!(!template(false).contains("elapsed_precise"));
        assert_eq!(threads(1), "1 thread");
    }
}
