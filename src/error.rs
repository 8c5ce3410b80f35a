//! How a failed command ends: the kinds of failure the commands tell apart, and one way to
//! print a failure. Which exit code each kind gets is the command layer's (`crate::cmd`).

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

/// Prints `error: {message}` to stderr as one write, so that a line from one of several
/// processes sharing a pipe (`mpirun` gathers every rank's stderr and adds its own) is never
/// torn apart by another's; `eprintln!` writes its pieces one by one on unbuffered stderr.
pub fn print_error(message: impl std::fmt::Display) {
    print_line(format_args!("error: {message}"));
}

/// Prints one line on stderr; nothing better to do if stderr itself is gone (`src/say.rs`).
pub fn print_line(line: impl std::fmt::Display) {
    use std::io::Write;
    let line = format!("{line}\n");
    let _ = std::io::stderr().lock().write_all(line.as_bytes());
}

/// A replicated error: every rank hit it at the same point from the same numbers (a diverged
/// run, ranks that disagree). Rank 0 reports it; the others end quietly with its exit code.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub(crate) struct Unanimous(pub(crate) String);
