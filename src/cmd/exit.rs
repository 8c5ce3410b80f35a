//! Which exit code a failed command ends with: 130 for an interrupted run, 2 for bad input
//! (the user's config, arguments, model or checkpoint), 1 for a failure of the run itself.

/// The exit code for an error returned by [`crate::run`].
pub fn exit_code(e: &anyhow::Error) -> u8 {
    use crate::error::{Interrupted, Quiet, UsageError};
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
