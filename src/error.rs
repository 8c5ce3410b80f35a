//! How a failed command ends: the kinds of failure the commands tell apart. Which exit code
//! each kind gets is the command layer's (`crate::cmd`); a failure is printed by
//! `crate::say::print_error`.

/// The run was stopped by Ctrl-C after saving its work (exit code 130, as shells expect).
#[derive(Debug, thiserror::Error)]
#[error("interrupted: {0}")]
pub struct Interrupted(pub String);

/// A problem with what the user asked for (bad config, bad arguments): exit code 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// A failure already reported, by this process or by another rank of its MPI job: exit with
/// its code and print nothing more.
#[derive(Debug, thiserror::Error)]
#[error("stopped with exit code {0} (reported by another rank)")]
pub struct Quiet(pub u8);

/// A replicated error: every rank hit it at the same point from the same numbers (a diverged
/// run, ranks that disagree). Rank 0 reports it; the others end quietly with its exit code.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub(crate) struct Unanimous(pub(crate) String);
