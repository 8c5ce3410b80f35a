//! How a failed command ends: one message, and an exit code that says what kind of failure.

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
    use std::io::Write;
    let line = format!("error: {message}\n");
    // Nothing better to do if stderr itself is gone.
    let _ = std::io::stderr().lock().write_all(line.as_bytes());
}

/// The exit code for an error returned by [`crate::run`].
pub fn exit_code(e: &anyhow::Error) -> u8 {
    if let Some(Quiet(code)) = e.downcast_ref::<Quiet>() {
        *code
    } else if e.downcast_ref::<Interrupted>().is_some() {
        130
    } else if e.downcast_ref::<UsageError>().is_some()
        || e.downcast_ref::<crate::config::ConfigError>().is_some()
        || e.downcast_ref::<crate::checkpoint::CheckpointError>()
            .is_some()
        || bad_model(e)
    {
        2
    } else {
        1
    }
}

/// Whether `e` is a model file that cannot be used (bad input, not a failure of the run).
fn bad_model(e: &anyhow::Error) -> bool {
    use crate::env::EnvError;
    use crate::mujoco::MujocoError;
    matches!(
        e.downcast_ref::<EnvError>(),
        Some(EnvError::UnsuitableModel { .. } | EnvError::Mujoco(MujocoError::Load { .. }))
    ) || matches!(
        e.downcast_ref::<MujocoError>(),
        Some(MujocoError::Load { .. })
    )
}
