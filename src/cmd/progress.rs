//! The terminal progress bar for training: steps, steps/s, recent return, ETA.
//! It draws only when stderr is a terminal.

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
        let template = if no_color() {
            "{spinner} [{elapsed_precise}] {bar:30} {pos:>9}/{len} steps  {rate:>14}  {msg}  ETA {eta}"
        } else {
            "{spinner:.green} [{elapsed_precise}] {bar:30.cyan/blue} {pos:>9}/{len} steps  {rate:>14}  {msg}  ETA {eta}"
        };
        bar.set_style(
            ProgressStyle::with_template(template)
                .expect("valid template")
                .with_key("rate", |s: &ProgressState, w: &mut dyn std::fmt::Write| {
                    let _ = w.write_str(&rate(s.per_sec()));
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
                .set_message(format!("return {:8.1}{diverged}", row.return_mean));
        }
        let due = |every| self.last_line.is_none_or(|t| t.elapsed() >= every);
        if self.lines.is_some_and(|e| self.bar.is_hidden() && due(e)) {
            self.last_line = Some(std::time::Instant::now());
            eprintln!(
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
            eprintln!("{message}");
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
}
