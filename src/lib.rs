//! walker: teach a simulated biped to walk with MuJoCo: PPO, the Natural Actor-Critic and
//! finite-difference policy search.
//!
//! The crate is the `walker` binary's library. `run` runs a parsed command line (the commands
//! live in [`cmd`]); the other modules know nothing of the command line.
//!
//! The library's API is what a program reading walker's files or driving its env needs: the
//! command line ([`cmd::Cli`], [`run`], [`cmd::exit_code`]), checkpoints
//! ([`checkpoint::TensorBag`]), the Walker2d env and its MuJoCo model ([`env`], [`mujoco`]) and
//! the seeded random streams ([`rng`]), and the printing of failures that `main` shares ([`say`]). Everything else is `pub(crate)`, so the compiler sees
//! dead code, and the `unreachable_pub` lint keeps it so.

#[macro_use]
pub mod say;

mod algo;
mod bench;
mod budget;
mod builtin_configs;
mod check;
pub mod checkpoint;
pub mod cmd;
mod config;
pub mod env;
pub mod error;
mod eval;
mod experiment;
mod export;
mod figure;
mod gait;
#[cfg(test)]
mod hostile_props;
mod metrics;
pub mod mujoco;
mod nn;
mod npy;
mod onnx;
mod parallel;
mod proto;
mod render;
pub mod rng;
mod run_dir;
mod state;
mod stats;
mod sum;
mod sweep;
mod team;
mod tensorboard;
#[cfg(test)]
mod test_util;
mod train;
mod wire;

/// Runs one command line.
pub fn run(cli: cmd::Cli) -> anyhow::Result<()> {
    mujoco::check_version()?;
    cmd::run(cli.command)
}
