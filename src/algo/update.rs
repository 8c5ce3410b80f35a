//! What one update reports, and what one collect-and-update step did: the two records every
//! learner hands back to the training loop.

use crate::metrics::Columns;

/// What one update reports.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Update {
    /// One value per column of [`super::Learner::columns`].
    pub(crate) metrics: Vec<f64>,
    /// A failure the user should hear about (the update went on without it), or `None`.
    pub(crate) warning: Option<String>,
}

impl Update {
    /// The columns of `stats`, with no warning.
    pub(crate) fn of(stats: &impl Columns) -> Update {
        Update {
            metrics: stats.values(),
            warning: None,
        }
    }
}

/// What one collect-and-update step did, for the loop's report (either kind of learner).
pub(crate) struct Iteration {
    pub update: Update,
    /// The episodes that ended, in order: (return, length).
    pub episodes: Vec<(f64, usize)>,
    pub steps: u64,
    pub diverged: u64,
    pub sim_seconds: f64,
    /// Seconds spent exchanging the collected data between ranks (0 for one process).
    pub comm_seconds: f64,
    pub learn_seconds: f64,
}
