//! Integration tests: run the real `walker` binary in a temporary directory.

mod bridges;
mod cli_configs;
mod cli_errors;
mod cli_fd;
mod cli_gait;
mod cli_issue27;
mod cli_nac;
mod cli_overrides;
mod cli_render;
mod cli_seeds;
mod cli_shell;
mod cli_sweep;
mod cli_train;
mod cli_train_eval;
mod cli_watch;
mod compat;
mod docs;
mod hostile;
mod hostile_commands;
mod layers;
mod learning;
mod mpi;
mod support;
