//! The terminal progress bar for training: steps, steps/s, recent return, ETA.
//! It draws only when stderr is a terminal.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::config::Plan;
use crate::metrics::MetricsRow;
use crate::train::Reporter;

pub struct ProgressReporter {
    bar: ProgressBar,
}

impl ProgressReporter {
    pub fn new(plan: &Plan, start_steps: u64) -> ProgressReporter {
        let total = plan.updates * plan.batch as u64;
        let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:30} {pos:>9}/{len} steps  {per_sec:>12}  {msg}  ETA {eta}",
            )
            .expect("valid template"),
        );
        bar.set_position(start_steps);
        bar.reset_eta();
        ProgressReporter { bar }
    }

    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

impl Reporter for ProgressReporter {
    fn update(&mut self, row: &MetricsRow, _plan: &Plan) {
        self.bar.set_position(row.env_steps);
        if row.return_mean.is_finite() {
            self.bar
                .set_message(format!("return {:8.1}", row.return_mean));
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
