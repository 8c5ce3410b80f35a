//! walker: teach a simulated biped to walk with MuJoCo, PPO and the Natural Actor-Critic.
//!
//! The crate is the `walker` binary's library. `run` runs a parsed command line (the commands
//! live in [`cmd`]); the other modules know nothing of the command line and are usable on their
//! own (the integration tests and benchmarks do).
#![deny(unsafe_code)]

pub mod algo;
pub mod bench;
pub mod builtin_configs;
pub mod check;
pub mod checkpoint;
pub mod cmd;
pub mod config;
pub mod env;
pub mod error;
pub mod eval;
pub mod export;
pub mod metrics;
pub mod mujoco;
pub mod nn;
pub mod npy;
pub mod onnx;
pub mod parallel;
pub(crate) mod proto;
pub mod render;
pub mod rng;
mod run_dir;
pub mod state;
pub mod tensorboard;
#[cfg(test)]
mod test_util;
pub mod train;

/// Runs one command line.
pub fn run(cli: cmd::Cli) -> anyhow::Result<()> {
    mujoco::check_version()?;
    cmd::run(cli.command)
}
