//! The walking task: the env spec, one walker env, and the threaded pool of envs.

mod episodes;
mod gather;
pub mod normalize;
mod pool;
mod spec;
mod walker;

pub use episodes::{Act, Controller, EpisodePlan, EpisodeScore};
pub(crate) use gather::{gather_envs, gather_scores};
pub use pool::{Batch, EnvPool, PoolBalance, PoolCounters, Share};
pub use spec::{EnvConfig, EnvSpec, Preset, ProgressReward};
pub use walker::{
    load_model, EnvError, EnvState, ModelText, Outcome, Step, WalkerEnv, BUILTIN_MODEL_NAME,
    BUILTIN_MODEL_XML,
};
